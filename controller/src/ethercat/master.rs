//! The console's EtherCAT MainDevice (`--plant ethercat://IFACE`): ethercrab, unmodified, on a
//! `fieldbus` thread of its own. It scans the chain, checks each SubDevice against the rig's
//! chain (which drive drives which joint, which device is the IMU or the tablet), maps every
//! drive's PDOs over CoE, brings the chain to OP and then exchanges process data every period.
//! The control thread sees [`EthercatRig`], a [`RigIo`]: commands go to the fieldbus thread
//! and readings come back through wait-free rings, so the control thread never waits for the
//! bus. The console's control word becomes each drive's CiA 402 controlword. Under cyclic
//! synchronous torque its voltages become target torques through the nominal motor model;
//! under cyclic synchronous position its θ_cmd becomes each drive's target position and the
//! drive closes the motor loop.

use super::bus::Bus;
pub use super::bus::ConnectError;
use super::description::RigDescription;
use super::pdo::{Cmd, Reading};
use super::timing::BusTiming;
use crate::live::drive::{Controlword, DriveState};
use crate::live::io::{DriveMode, LinkStatus, RigIo};
use crate::live::plant::Iface;
use crate::live::safety::Fault;
use crate::params::PlantParams;
use crate::rig::RigKind;
use crate::sensors::SensorFrame;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// How the console drives a chain: the drives' mode and which SubDevice is which.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Fieldbus {
    /// Cyclic synchronous torque or position (`--drive-mode`).
    pub mode: DriveMode,
    /// The chain (`--rig-description`).
    pub description: RigDescription,
}

impl Fieldbus {
    /// The emulator's chain of `kind` under cyclic synchronous torque.
    pub fn emulated(kind: RigKind) -> Fieldbus {
        Fieldbus {
            mode: DriveMode::Cst,
            description: RigDescription::emulated(kind),
        }
    }
}

/// The rig's EtherCAT chain as the control loop sees it.
pub struct EthercatRig {
    kind: RigKind,
    iface: Iface,
    to_bus: rtrb::Producer<Cmd>,
    from_bus: rtrb::Consumer<Reading>,
    link: LinkStatus,
    mode: DriveMode,
    /// This tick's position target (CSP), taken by the next command.
    target: Option<[f64; 3]>,
    /// The SYNC0 period the chain cycles on, when it has distributed clocks.
    sync0: Option<Duration>,
    /// What the drives report they apply, as voltages of the nominal motor model.
    applied: Option<[f64; 3]>,
    stop: Arc<AtomicBool>,
    recover: Arc<AtomicU32>,
    timing: Arc<BusTiming>,
    /// Resets asked for; readings taken before the fieldbus thread acted on the newest are
    /// dropped (they still show what the reset clears).
    epoch: u32,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl EthercatRig {
    /// Brings the chain on `iface` up as `fb` describes it (its nominal drive model in
    /// `params`) and starts cycling it at `rate_hz`.
    pub fn connect(
        iface: Iface,
        params: PlantParams,
        rate_hz: f64,
        fb: Fieldbus,
    ) -> Result<EthercatRig, ConnectError> {
        let kind = fb.description.kind();
        let mode = match fb.mode {
            DriveMode::Voltage => DriveMode::Cst,
            m => m,
        };
        let (to_bus, cmds) = rtrb::RingBuffer::new(8);
        let (readings, from_bus) = rtrb::RingBuffer::new(8);
        let (ready, up) = std::sync::mpsc::channel();
        let stop = Arc::new(AtomicBool::new(false));
        let recover = Arc::new(AtomicU32::new(0));
        let timing = Arc::new(BusTiming::default());
        let bus = Bus {
            timing: timing.clone(),
            desc: fb.description,
            iface,
            params,
            mode,
            period_ns: (1e9 / rate_hz).round() as u64,
            cmds,
            readings,
            stop: stop.clone(),
            recover: recover.clone(),
        };
        let thread = std::thread::Builder::new()
            .name("fieldbus".into())
            .spawn(move || bus.run(ready))
            .map_err(ConnectError::Thread)?;
        match up.recv_timeout(Duration::from_secs(20)) {
            Ok(Ok(sync0)) => Ok(EthercatRig {
                sync0,
                kind,
                iface,
                to_bus,
                from_bus,
                link: LinkStatus::default(),
                mode,
                target: None,
                applied: None,
                stop,
                recover,
                timing,
                epoch: 0,
                thread: Some(thread),
            }),
            Ok(Err(e)) => Err(e),
            Err(_) => {
                stop.store(true, Ordering::SeqCst);
                Err(ConnectError::Timeout(iface.as_str().into()))
            }
        }
    }
}

impl EthercatRig {
    /// The SYNC0 period the chain cycles on (`None`: no distributed clocks, the fieldbus
    /// thread cycles on its own clock).
    pub fn sync0(&self) -> Option<Duration> {
        self.sync0
    }

    /// The fieldbus cycle's timing, as its thread measures it (while it runs, and after).
    pub fn timing(&self) -> Arc<BusTiming> {
        self.timing.clone()
    }

    /// A sentence on the chain as it came up, for the log.
    pub fn summary(&self) -> String {
        let clock = match self.sync0 {
            Some(p) => format!("distributed clocks: SYNC0 every {} µs", p.as_micros()),
            None => "no distributed clocks: cycling on the console's clock".into(),
        };
        format!(
            "the EtherCAT chain on {} is in OP ({}; {clock})",
            self.iface.as_str(),
            self.mode.name()
        )
    }
}

impl Drop for EthercatRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The state of three drives as one: the least advanced (a fault first), as the console's
/// drive state has one value.
fn combined(s: [DriveState; 3]) -> DriveState {
    use DriveState as S;
    let rank = |d: DriveState| match d {
        S::Fault => 0,
        S::FaultReactionActive => 1,
        S::QuickStopActive => 2,
        S::NotReady => 3,
        S::SwitchOnDisabled => 4,
        S::ReadyToSwitchOn => 5,
        S::SwitchedOn => 6,
        S::OperationEnabled => 7,
    };
    s.into_iter()
        .min_by_key(|&d| rank(d))
        .unwrap_or(S::NotReady)
}

impl RigIo for EthercatRig {
    fn kind(&self) -> RigKind {
        self.kind
    }

    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let mut newest = None;
        while let Ok(r) = self.from_bus.pop() {
            if r.epoch == self.epoch {
                newest = Some(r);
            }
        }
        let Some(r) = newest else {
            return Ok(None);
        };
        let drive = combined(r.drives);
        self.applied = Some(r.applied);
        self.link = LinkStatus {
            rig_holding: matches!(
                drive,
                DriveState::QuickStopActive | DriveState::FaultReactionActive
            ),
            drive,
            ..LinkStatus::default()
        };
        match r.fault {
            Some(f) => Err(f),
            None => Ok(Some(r.frame)),
        }
    }

    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        // A full ring means the fieldbus thread is behind: it takes the newest it finds.
        let target = self.target.take();
        let _ = self.to_bus.push(Cmd {
            volts,
            word,
            target,
        });
        Ok(())
    }

    fn target(&mut self, theta: [f64; 3]) {
        self.target = Some(theta);
    }

    fn drive_mode(&self) -> DriveMode {
        self.mode
    }

    fn applied(&self) -> Option<[f64; 3]> {
        self.applied
    }

    fn describe(&self) -> String {
        format!("ethercat://{}", self.iface.as_str())
    }

    fn link(&self) -> LinkStatus {
        self.link
    }

    fn resync(&mut self) {
        self.epoch = self.epoch.wrapping_add(1);
        self.recover.store(self.epoch, Ordering::SeqCst);
    }
}
