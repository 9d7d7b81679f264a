//! The drive state machine every rig has, after CiA 402 (IEC 61800-7-201): its states, the
//! control word the console sends every tick, and [`DriveModel`], the drive itself as the
//! simulated rigs run it (the in-process plant and `labconsole emulate` share it, and a real
//! drive behind the rig protocol is expected to behave the same; docs/rig-protocol.md).
//!
//! What a drive does on its own, whatever the console says: it leaves `switch_on_disabled`
//! only through `ready_to_switch_on` and `switched_on` on three consecutive commands carrying
//! [`Controlword::ENABLE`]; with its brake released it applies the console's voltages; on
//! [`Controlword::QUICK_STOP`] it decelerates on its own motor encoder at
//! [`QUICK_STOP_DECEL`], holds for [`QUICK_STOP_SETTLE_S`] and then switches its torque off
//! and applies the brake; on [`Controlword::DISABLE`] it does that at once; and when no command
//! has come for [`COMMAND_TIMEOUT_S`] it runs the same quick stop as a fault reaction and
//! latches `fault`, which only [`Controlword::FAULT_RESET`] clears. It never enables itself.

use super::axis::{AxisHold, StopProfile};
pub use super::axis::{QUICK_STOP_DECEL, QUICK_STOP_SETTLE_S};

/// How long a drive's last command stays valid, s (its communication watchdog).
pub const COMMAND_TIMEOUT_S: f64 = 0.05;

/// CiA 402's states of a drive (its status word).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum DriveState {
    /// No contact with the drive yet (or it is starting up).
    #[default]
    NotReady,
    /// Torque off, brake applied: a command with [`Controlword::ENABLE`] is needed.
    SwitchOnDisabled,
    /// The first step of enabling.
    ReadyToSwitchOn,
    /// The second step of enabling.
    SwitchedOn,
    /// Torque on, brake released: the console's voltages act.
    OperationEnabled,
    /// Decelerating on the drive's own encoder, then torque off.
    QuickStopActive,
    /// The drive's own fault reaction (a quick stop), then `fault`.
    FaultReactionActive,
    /// Torque off, brake applied, latched until [`Controlword::FAULT_RESET`].
    Fault,
}

impl DriveState {
    /// Every state, in CiA 402's order.
    pub const ALL: [DriveState; 8] = [
        DriveState::NotReady,
        DriveState::SwitchOnDisabled,
        DriveState::ReadyToSwitchOn,
        DriveState::SwitchedOn,
        DriveState::OperationEnabled,
        DriveState::QuickStopActive,
        DriveState::FaultReactionActive,
        DriveState::Fault,
    ];

    /// The public name (`operation_enabled`, ...).
    pub fn name(self) -> &'static str {
        match self {
            DriveState::NotReady => "not_ready",
            DriveState::SwitchOnDisabled => "switch_on_disabled",
            DriveState::ReadyToSwitchOn => "ready_to_switch_on",
            DriveState::SwitchedOn => "switched_on",
            DriveState::OperationEnabled => "operation_enabled",
            DriveState::QuickStopActive => "quick_stop_active",
            DriveState::FaultReactionActive => "fault_reaction_active",
            DriveState::Fault => "fault",
        }
    }

    /// The byte on the wire (0..=7, in [`Self::ALL`]'s order).
    pub fn byte(self) -> u8 {
        Self::ALL.iter().position(|s| *s == self).unwrap_or(0) as u8
    }

    /// The state of a wire byte.
    pub fn from_byte(b: u8) -> Option<DriveState> {
        Self::ALL.get(usize::from(b)).copied()
    }
}

/// Why a drive faulted on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DriveFault {
    /// No command within [`COMMAND_TIMEOUT_S`] while enabled.
    CommandTimeout,
}

impl DriveFault {
    /// The byte on the wire (0 is "none").
    pub fn byte(self) -> u8 {
        match self {
            DriveFault::CommandTimeout => 1,
        }
    }

    /// The fault of a wire byte (`Ok(None)` for 0).
    pub fn from_byte(b: u8) -> Result<Option<DriveFault>, u8> {
        match b {
            0 => Ok(None),
            1 => Ok(Some(DriveFault::CommandTimeout)),
            other => Err(other),
        }
    }
}

/// The console's control word: what it asks of the drive this tick (bits on the wire).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Controlword(pub u8);

impl Controlword {
    /// Hold position on the drive's own motor encoder; the voltages are ignored.
    pub const HOLD: u8 = 1;
    /// Quick stop: decelerate, hold, then torque off and brake.
    pub const QUICK_STOP: u8 = 2;
    /// Torque off and brake, at once.
    pub const DISABLE: u8 = 4;
    /// One step of enabling (three consecutive ones enable the drive).
    pub const ENABLE: u8 = 8;
    /// Clear a latched drive fault (to `switch_on_disabled`).
    pub const FAULT_RESET: u8 = 16;

    /// Apply these voltages (operation enabled, nothing else asked).
    pub const VOLTS: Controlword = Controlword(0);

    /// Whether `bit` is set.
    pub fn has(self, bit: u8) -> bool {
        self.0 & bit != 0
    }
}

/// What a drive puts out this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveOutput {
    /// Motor voltages, V (0 with the torque off).
    pub volts: [f64; 3],
    /// Whether the brake is applied.
    pub brake: bool,
    /// Whether these are the drive's own voltages rather than the console's.
    pub own: bool,
}

/// One drive axis group (the rig's three drives move as one: one state for all).
#[derive(Debug, Clone, Copy)]
pub struct DriveModel {
    state: DriveState,
    fault: Option<DriveFault>,
    word: Controlword,
    volts: [f64; 3],
    /// Ticks since the last command (none yet: `u64::MAX`).
    silent: u64,
    timeout_ticks: u64,
    dt: f64,
    hold: [AxisHold; 3],
    /// The quick stop's profile, per joint.
    stop: Option<[StopProfile; 3]>,
    prev_motor: Option<[f64; 3]>,
}

impl DriveModel {
    /// A drive at period `dt` (s), switched on disabled: torque off, brake applied.
    pub fn new(dt: f64) -> DriveModel {
        DriveModel {
            state: DriveState::SwitchOnDisabled,
            fault: None,
            word: Controlword(Controlword::DISABLE),
            volts: [0.0; 3],
            silent: u64::MAX,
            timeout_ticks: (COMMAND_TIMEOUT_S / dt).round().max(1.0) as u64,
            dt,
            hold: [AxisHold::default(); 3],
            stop: None,
            prev_motor: None,
        }
    }

    /// The state now.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The latched fault.
    pub fn fault(&self) -> Option<DriveFault> {
        self.fault
    }

    /// A command arrived (before this tick's [`Self::step`]). State changes happen here.
    pub fn command(&mut self, word: Controlword, volts: [f64; 3]) {
        use DriveState as S;
        self.silent = 0;
        self.word = word;
        self.volts = volts;
        let next = match self.state {
            S::Fault if word.has(Controlword::FAULT_RESET) => {
                self.fault = None;
                S::SwitchOnDisabled
            }
            S::Fault | S::FaultReactionActive => self.state,
            _ if word.has(Controlword::DISABLE) => S::SwitchOnDisabled,
            S::OperationEnabled if word.has(Controlword::QUICK_STOP) => S::QuickStopActive,
            S::QuickStopActive => S::QuickStopActive,
            S::NotReady | S::SwitchOnDisabled if word.has(Controlword::ENABLE) => {
                S::ReadyToSwitchOn
            }
            S::ReadyToSwitchOn if word.has(Controlword::ENABLE) => S::SwitchedOn,
            S::SwitchedOn if word.has(Controlword::ENABLE) => S::OperationEnabled,
            // Enabling is three consecutive steps: anything else starts it over.
            S::ReadyToSwitchOn | S::SwitchedOn => S::SwitchOnDisabled,
            s => s,
        };
        self.enter(next);
    }

    fn enter(&mut self, next: DriveState) {
        if next == self.state {
            return;
        }
        self.state = next;
        self.stop = None;
        self.hold = [AxisHold::default(); 3];
    }

    /// One tick: `motor` is the drive's own motor encoder (at the link, rad), as the drive reads
    /// it. Returns the voltages and the brake.
    pub fn step(&mut self, motor: [f64; 3]) -> DriveOutput {
        use DriveState as S;
        let rate = match self.prev_motor {
            Some(p) if motor.iter().chain(&p).all(|v| v.is_finite()) => {
                [0, 1, 2].map(|k| (motor[k] - p[k]) / self.dt)
            }
            _ => [0.0; 3],
        };
        self.prev_motor = Some(motor);
        self.silent = self.silent.saturating_add(1);
        if self.silent > self.timeout_ticks {
            match self.state {
                // A quick stop already under way completes on its own.
                S::OperationEnabled => {
                    self.fault = Some(DriveFault::CommandTimeout);
                    self.enter(S::FaultReactionActive);
                }
                S::ReadyToSwitchOn | S::SwitchedOn => self.enter(S::SwitchOnDisabled),
                _ => {}
            }
        }
        let off = DriveOutput {
            volts: [0.0; 3],
            brake: true,
            own: true,
        };
        match self.state {
            S::OperationEnabled => {
                let finite = self.volts.iter().all(|v| v.is_finite());
                // Until the console's first voltages after the enable (it still sends the enable
                // word), the drive holds where it is: commanded = actual, and no sag at 0 V.
                let own = self.word.has(Controlword::HOLD) || self.word.has(Controlword::ENABLE);
                if own || !finite {
                    let dt = self.dt;
                    DriveOutput {
                        volts: [0, 1, 2].map(|k| self.hold[k].volts(motor[k], dt)),
                        brake: false,
                        own: true,
                    }
                } else {
                    for (h, m) in self.hold.iter_mut().zip(motor) {
                        h.release(m);
                    }
                    DriveOutput {
                        volts: self.volts,
                        brake: false,
                        own: false,
                    }
                }
            }
            S::QuickStopActive | S::FaultReactionActive => match self.quick_stop(motor, rate) {
                Some(volts) => DriveOutput {
                    volts,
                    brake: false,
                    own: true,
                },
                None => {
                    let done = if self.state == S::FaultReactionActive {
                        S::Fault
                    } else {
                        S::SwitchOnDisabled
                    };
                    self.enter(done);
                    off
                }
            },
            _ => off,
        }
    }

    /// The quick stop's voltages: a PID on the motor encoder along a profile decelerating at
    /// [`QUICK_STOP_DECEL`] from the speed it had, then at standstill. `None` once it has held
    /// for [`QUICK_STOP_SETTLE_S`] (or when the encoder gives nothing to hold on).
    fn quick_stop(&mut self, motor: [f64; 3], rate: [f64; 3]) -> Option<[f64; 3]> {
        if !motor.iter().all(|v| v.is_finite()) {
            return None;
        }
        let limit = crate::rig::limits::JOINT_RATE;
        let stops = self
            .stop
            .get_or_insert_with(|| [0, 1, 2].map(|k| StopProfile::start(motor[k], rate[k], limit)));
        // It ends when every axis has stood still for the settle time.
        let targets = stops.each_mut().map(|p| p.step(self.dt));
        if targets.iter().all(Option::is_none) {
            return None;
        }
        let dt = self.dt;
        Some([0, 1, 2].map(|k| {
            let target = targets[k].unwrap_or(stops[k].pos);
            self.hold[k].track(target, motor[k], dt)
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    fn enabled() -> DriveModel {
        let mut d = DriveModel::new(DT);
        for _ in 0..3 {
            d.command(Controlword(Controlword::ENABLE), [0.0; 3]);
            d.step([0.0; 3]);
        }
        assert_eq!(d.state(), DriveState::OperationEnabled);
        d
    }

    #[test]
    fn enabling_takes_three_consecutive_steps_and_nothing_else_enables() {
        let mut d = DriveModel::new(DT);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert!(d.step([0.0; 3]).brake);
        // Voltages alone, a hold, a quick stop or a fault reset never enable.
        for w in [
            0,
            Controlword::HOLD,
            Controlword::QUICK_STOP,
            Controlword::FAULT_RESET,
        ] {
            d.command(Controlword(w), [5.0; 3]);
            let out = d.step([0.0; 3]);
            assert_eq!(d.state(), DriveState::SwitchOnDisabled);
            assert_eq!(out.volts, [0.0; 3]);
            assert!(out.brake);
        }
        d.command(Controlword(Controlword::ENABLE), [5.0; 3]);
        assert_eq!(d.state(), DriveState::ReadyToSwitchOn);
        d.command(Controlword::VOLTS, [5.0; 3]);
        assert_eq!(
            d.state(),
            DriveState::SwitchOnDisabled,
            "a broken sequence starts over"
        );
        let mut d = enabled();
        d.command(Controlword::VOLTS, [3.0, -2.0, 1.0]);
        let out = d.step([0.0; 3]);
        assert_eq!(out.volts, [3.0, -2.0, 1.0]);
        assert!(!out.brake && !out.own);
    }

    #[test]
    fn a_command_timeout_is_a_latched_fault_after_a_quick_stop() {
        let mut d = enabled();
        d.command(Controlword::VOLTS, [1.0; 3]);
        let mut ticks = 0;
        while d.state() == DriveState::OperationEnabled {
            d.step([0.0; 3]);
            ticks += 1;
            assert!(ticks < 1000);
        }
        assert_eq!(ticks, 51, "the 50 ms timeout acts on the 51st silent tick");
        assert_eq!(d.state(), DriveState::FaultReactionActive);
        assert_eq!(d.fault(), Some(DriveFault::CommandTimeout));
        for _ in 0..200 {
            d.step([0.0; 3]);
        }
        assert_eq!(d.state(), DriveState::Fault);
        // Commands of a console that comes back do not move it; only a fault reset clears it,
        // and then it needs enabling again.
        for w in [0, Controlword::ENABLE, Controlword::QUICK_STOP] {
            d.command(Controlword(w), [6.0; 3]);
            assert_eq!(d.step([0.0; 3]).volts, [0.0; 3]);
            assert_eq!(d.state(), DriveState::Fault);
        }
        d.command(Controlword(Controlword::FAULT_RESET), [0.0; 3]);
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert_eq!(d.fault(), None);
    }

    #[test]
    fn a_quick_stop_decelerates_on_its_profile_then_brakes() {
        let mut d = enabled();
        // Moving at 1 rad/s when the quick stop comes.
        let mut m = 0.0;
        for _ in 0..5 {
            d.command(Controlword::VOLTS, [0.0; 3]);
            m += 1.0 * DT;
            d.step([m; 3]);
        }
        d.command(Controlword(Controlword::QUICK_STOP), [9.0; 3]);
        assert_eq!(d.state(), DriveState::QuickStopActive);
        let mut end = None;
        // The motor follows the profile exactly.
        let mut v = 1.0;
        for k in 0..1000 {
            m += v * DT;
            d.command(Controlword(Controlword::QUICK_STOP), [9.0; 3]);
            let out = d.step([m; 3]);
            assert!(out.own);
            if out.brake {
                end = Some(k);
                break;
            }
            let p = d.stop.unwrap()[0];
            assert!(p.vel >= 0.0 && p.vel <= 1.0);
            m = p.pos;
            v = p.vel;
        }
        // 1 rad/s at 20 rad/s²: 50 ms to standstill over 25 mrad, then held for 100 ms.
        let end = end.expect("the quick stop ends");
        assert!((140..=160).contains(&end), "{end}");
        assert_eq!(d.state(), DriveState::SwitchOnDisabled);
        assert!((m - 0.005 - 0.025).abs() < 2e-3, "{m}");
    }

    #[test]
    fn disable_is_at_once_and_states_round_trip_on_the_wire() {
        let mut d = enabled();
        d.command(Controlword(Controlword::DISABLE), [9.0; 3]);
        let out = d.step([0.0; 3]);
        assert!(out.brake);
        assert_eq!(out.volts, [0.0; 3]);
        for s in DriveState::ALL {
            assert_eq!(DriveState::from_byte(s.byte()), Some(s));
        }
        assert_eq!(DriveState::from_byte(8), None);
        assert_eq!(
            DriveFault::from_byte(1),
            Ok(Some(DriveFault::CommandTimeout))
        );
        assert_eq!(DriveFault::from_byte(9), Err(9));
    }
}
