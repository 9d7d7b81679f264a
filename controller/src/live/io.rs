//! The rig's I/O behind one trait: the in-process simulated plant here, or a rig over UDP
//! speaking the rig protocol (`udp.rs`, docs/rig-protocol.md). Both are non-blocking and allocation-free per tick,
//! and both have the drive of [`super::drive`]: the control word goes with every command.

use super::drive::{Controlword, DriveFault, DriveModel, DriveState};
use super::inject::{InjectSpec, Injector};
use super::safety::Fault;
use crate::params::PlantParams;
use crate::plant::{Plant, PlantError, Truth};
use crate::rig::RigKind;
use crate::sensors::SensorFrame;

/// A rig as the control loop sees it. Every method returns at once.
pub trait RigIo: Send {
    /// Which rig.
    fn kind(&self) -> RigKind;
    /// The newest sensor frame, if one arrived since the last call.
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault>;
    /// Sends this tick's control word and motor voltages (which the drive applies only in
    /// `operation_enabled` without [`Controlword::HOLD`]).
    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault>;
    /// The loop missed `n` periods: no command reached the drive meanwhile.
    fn skipped(&mut self, _n: u32) -> Result<(), Fault> {
        Ok(())
    }
    /// The true state, where the rig is a simulation.
    fn truth(&self) -> Option<Truth> {
        None
    }
    /// The voltages the drives apply now, where the rig can tell (a simulation can; under its
    /// own hold or quick stop a drive applies its own, not the console's).
    fn applied(&self) -> Option<[f64; 3]> {
        None
    }
    /// After the rig itself failed: start over at home if it can (a simulation can, by
    /// rebuilding its plant outside the hot path of a tick; hardware cannot).
    fn recover(&mut self) -> Result<(), Fault> {
        Err(Fault::NonFiniteOutput)
    }
    /// A short description (`sim`, `udp://127.0.0.1:9000`).
    fn describe(&self) -> String;
    /// What the rig says of its drive and the link.
    fn link(&self) -> LinkStatus {
        LinkStatus::default()
    }
    /// Forget the sequence tracking (after a reset): the next frame is accepted; a rig that
    /// restarted gets a new session.
    fn resync(&mut self) {}
    /// Adds a sensor fault (Err: this rig cannot, or the table is full).
    fn inject(&mut self, _spec: InjectSpec) -> Result<(), InjectSpec> {
        Err(_spec)
    }
    /// Clears every injected fault.
    fn clear_injected(&mut self) {}
    /// Datagrams or frames rejected so far.
    fn rejected(&self) -> u64 {
        0
    }
    /// Whether this is the in-process simulated plant (not a rig a person can stand next to).
    fn simulated(&self) -> bool {
        false
    }
    /// Who closes the motor loop: the console through voltages (the in-process plant and the
    /// rig protocol), or an EtherCAT drive's mode.
    fn drive_mode(&self) -> DriveMode {
        DriveMode::Voltage
    }
    /// This tick's motor-loop position target θ_cmd (rad at the link), given just before
    /// [`RigIo::command`] while the console drives the rig. A rig whose drives close the motor
    /// loop ([`DriveMode::Csp`]) follows it; a command without one holds where the motor is.
    /// The others ignore it.
    fn target(&mut self, _theta: [f64; 3]) {}
}

/// Who closes the motor loop (`status.drive_mode`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriveMode {
    /// The console sends motor voltages and closes every loop (`voltage`).
    #[default]
    Voltage,
    /// EtherCAT cyclic synchronous torque: the console closes every loop; its voltages become
    /// target torques through the nominal motor model (`cst`).
    Cst,
    /// EtherCAT cyclic synchronous position: the drive closes the motor loop on its own gains
    /// and the console runs the outer loops on its position target, as the papers' Galil
    /// did (`csp`).
    Csp,
}

impl DriveMode {
    /// The mode's name.
    pub fn name(self) -> &'static str {
        match self {
            DriveMode::Voltage => "voltage",
            DriveMode::Cst => "cst",
            DriveMode::Csp => "csp",
        }
    }

    /// The modes strategy `s` runs in: every one, for the papers' strategies. Each ends in
    /// the motor-loop command θ_cmd; under [`DriveMode::Csp`] the drive's own position loop
    /// takes the place of the inner PD (whose gains then do nothing) and the outer loops act
    /// on its target, as the papers' Galil closed the motor loop.
    pub fn of_strategy(s: crate::rig::Strategy) -> &'static [DriveMode] {
        use crate::rig::Strategy as S;
        match s {
            S::Single | S::Dual | S::DoubleDual => {
                &[DriveMode::Voltage, DriveMode::Cst, DriveMode::Csp]
            }
        }
    }

    /// `--drive-mode`'s value: `cst` or `csp` (the modes of an EtherCAT drive).
    pub fn parse_fieldbus(s: &str) -> Option<DriveMode> {
        match s {
            "cst" => Some(DriveMode::Cst),
            "csp" => Some(DriveMode::Csp),
            _ => None,
        }
    }
}

/// What a rig reports of its drive and its link to the console.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// The newest frame says the drive applies voltages of its own, or none (not the console's).
    pub rig_holding: bool,
    /// Commands sent since the newest one the rig acknowledged (0 without acknowledgements).
    pub unacked: u32,
    /// The drive's state, as the newest frame says (`not_ready` before any).
    pub drive: DriveState,
    /// The drive's latched fault.
    pub drive_fault: Option<DriveFault>,
    /// The rig answered with another boot id than its session's: it restarted.
    pub restarted: bool,
}

/// Most missed periods the simulated plant steps in one tick.
const SKIPPED_STEPS_MAX: u32 = 1000;

/// The in-process simulated plant, stepped one control period per command, behind the drive
/// model every rig has ([`DriveModel`]: its states, brake, quick stop and command timeout).
pub struct SimRig {
    plant: Plant,
    seed: u64,
    start: Option<[f64; 3]>,
    last: [f64; 3],
    fresh: bool,
    drive: DriveModel,
    /// The motor reading the drive holds on: the one it reported (faults included).
    drive_reading: [f64; 3],
    injector: Injector,
}

impl SimRig {
    /// A simulated rig at home.
    pub fn new(
        kind: RigKind,
        params: PlantParams,
        seed: u64,
        rate_hz: f64,
    ) -> Result<Self, PlantError> {
        Self::new_at(kind, params, seed, rate_hz, None)
    }

    /// A simulated rig with its joints at `start` (rad; home when `None`), its drive switched
    /// on disabled (brake applied).
    pub fn new_at(
        kind: RigKind,
        params: PlantParams,
        seed: u64,
        rate_hz: f64,
        start: Option<[f64; 3]>,
    ) -> Result<Self, PlantError> {
        let mut plant = Plant::new_at(kind, params, seed, rate_hz, start)?;
        plant.set_brake(true);
        let drive_reading = plant.truth().motor;
        Ok(SimRig {
            drive: DriveModel::new(plant.dt()),
            plant,
            seed,
            start,
            last: [0.0; 3],
            fresh: true,
            drive_reading,
            injector: Injector::default(),
        })
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// One drive tick and one plant step.
    fn step(&mut self) -> Result<(), Fault> {
        let out = self.drive.step(self.drive_reading);
        self.plant.set_brake(out.brake);
        self.last = out.volts;
        self.plant.step(out.volts).map_err(Fault::Plant)
    }
}

impl RigIo for SimRig {
    fn kind(&self) -> RigKind {
        self.plant.kind()
    }

    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        if !self.fresh {
            return Ok(None);
        }
        self.fresh = false;
        let f = self.plant.sense();
        // The injector keeps the rig's time on every frame, so a fault's `at_s` counts from
        // when it was handed over, whether or not another fault is active.
        self.injector.observe(f.t);
        let f = if self.injector.is_empty() {
            f
        } else {
            if self.injector.panic_due(f.t) {
                // Injected on purpose: a driver bug, for the panic guard's sake.
                panic!("injected fault: the simulated rig's driver failed");
            }
            self.injector.apply(f)
        };
        self.drive_reading = f.motor;
        Ok(Some(f))
    }

    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.drive.command(word, volts);
        self.step()?;
        self.fresh = true;
        Ok(())
    }

    fn skipped(&mut self, n: u32) -> Result<(), Fault> {
        // No command reaches the drive: its own timeout runs, as on hardware, on the readings
        // of its own encoder meanwhile. At most a second of them in one tick: by then the
        // drive has stopped and braked, and a tick must stay short (a paused VM can miss
        // minutes).
        for _ in 0..n.min(SKIPPED_STEPS_MAX) {
            self.step()?;
            let f = self.plant.sense();
            self.injector.observe(f.t);
            self.drive_reading = self.injector.apply(f).motor;
        }
        Ok(())
    }

    fn truth(&self) -> Option<Truth> {
        Some(self.plant.truth())
    }

    fn applied(&self) -> Option<[f64; 3]> {
        Some(self.last)
    }

    fn link(&self) -> LinkStatus {
        let state = self.drive.state();
        LinkStatus {
            rig_holding: state != DriveState::OperationEnabled,
            unacked: 0,
            drive: state,
            drive_fault: self.drive.fault(),
            restarted: false,
        }
    }

    fn recover(&mut self) -> Result<(), Fault> {
        // Rebuilds the plant in place from its own parameters. A plant is fixed-size state with
        // nothing on the heap, so this neither allocates nor frees. Its brake stays applied.
        let p = *self.plant.params();
        let rate = 1.0 / self.plant.dt();
        self.plant = Plant::new_at(self.plant.kind(), p, self.seed, rate, self.start)
            .map_err(Fault::Plant)?;
        self.plant.set_brake(true);
        self.drive = DriveModel::new(self.plant.dt());
        self.drive_reading = self.plant.truth().motor;
        self.fresh = true;
        Ok(())
    }

    fn describe(&self) -> String {
        "sim".into()
    }

    fn inject(&mut self, spec: InjectSpec) -> Result<(), InjectSpec> {
        if spec.kind.is_link() || spec.check_rig(self.kind()).is_err() {
            return Err(spec);
        }
        self.injector.add(spec)
    }

    fn clear_injected(&mut self) {
        self.injector.clear();
    }

    fn simulated(&self) -> bool {
        true
    }
}
