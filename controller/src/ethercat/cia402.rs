//! CiA 402's drive state machine as an EtherCAT drive runs it (IEC 61800-7-201): the
//! controlword (0x6040) commands, the statusword (0x6041) of each state, fault reset on a
//! rising edge of bit 7, and the objects of a drive's dictionary in cyclic synchronous torque
//! (CST, mode 10) and position (CSP, mode 8).

use super::od::{Access, Dictionary};
use crate::live::drive::DriveState;

/// Objects of a CiA 402 drive.
pub mod obj {
    /// Error code (u16).
    pub const ERROR_CODE: u16 = 0x603F;
    /// Controlword (u16).
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword (u16).
    pub const STATUSWORD: u16 = 0x6041;
    /// Quick stop option code (i16): 2, stop on the quick-stop ramp, then switch-on disabled.
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation (i8).
    pub const MODES: u16 = 0x6060;
    /// Modes of operation display (i8).
    pub const MODES_DISPLAY: u16 = 0x6061;
    /// Position actual value (i32, increments of the motor encoder).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value (i32, increments/s).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque (i16, per mille of the rated torque).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Rated torque (u32, mN·m).
    pub const RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value (i16, per mille).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Target position (i32, increments).
    pub const TARGET_POSITION: u16 = 0x607A;
    /// Position encoder resolution: :01 increments per :02 motor revolutions (u32).
    pub const ENCODER_RESOLUTION: u16 = 0x608F;
    /// Gear ratio: :01 motor revolutions per :02 shaft revolutions (u32).
    pub const GEAR_RATIO: u16 = 0x6091;
    /// Identity: :01 vendor, :02 product, :03 revision, :04 serial (u32).
    pub const IDENTITY: u16 = 0x1018;
}

/// Modes of operation.
pub mod mode {
    /// Cyclic synchronous position.
    pub const CSP: u8 = 8;
    /// Cyclic synchronous torque.
    pub const CST: u8 = 10;
}

/// The statusword of a state (with bit 4, voltage enabled, and bit 9, remote).
pub fn statusword(s: DriveState) -> u16 {
    let base = match s {
        DriveState::NotReady => 0x0000,
        DriveState::SwitchOnDisabled => 0x0040,
        DriveState::ReadyToSwitchOn => 0x0021,
        DriveState::SwitchedOn => 0x0023,
        DriveState::OperationEnabled => 0x0027,
        DriveState::QuickStopActive => 0x0007,
        DriveState::FaultReactionActive => 0x000F,
        DriveState::Fault => 0x0008,
    };
    base | 0x0010 | 0x0200
}

/// Whether a drive in this state has its torque on (enabled, or stopping on its own).
pub fn torque_on(s: DriveState) -> bool {
    matches!(
        s,
        DriveState::OperationEnabled
            | DriveState::QuickStopActive
            | DriveState::FaultReactionActive
    )
}

/// The state a statusword shows (CiA 402's masks; `None` for one no state has).
pub fn state_of(sw: u16) -> Option<DriveState> {
    use DriveState as S;
    Some(match (sw & 0x4F, sw & 0x6F) {
        (0x00, _) => S::NotReady,
        (0x40, _) => S::SwitchOnDisabled,
        (_, 0x21) => S::ReadyToSwitchOn,
        (_, 0x23) => S::SwitchedOn,
        (_, 0x27) => S::OperationEnabled,
        (_, 0x07) => S::QuickStopActive,
        (0x0F, _) => S::FaultReactionActive,
        (0x08, _) => S::Fault,
        _ => return None,
    })
}

/// Controlword commands (CiA 402 table 34).
pub mod cw {
    /// Shutdown: to ready-to-switch-on.
    pub const SHUTDOWN: u16 = 0x0006;
    /// Switch on.
    pub const SWITCH_ON: u16 = 0x0007;
    /// Enable operation.
    pub const ENABLE_OPERATION: u16 = 0x000F;
    /// Disable voltage: torque off at once.
    pub const DISABLE_VOLTAGE: u16 = 0x0000;
    /// Quick stop.
    pub const QUICK_STOP: u16 = 0x0002;
    /// Fault reset (bit 7, on its rising edge).
    pub const FAULT_RESET: u16 = 0x0080;
}

/// One axis's state machine.
#[derive(Debug, Clone, Copy)]
pub struct Axis {
    /// Its state.
    pub state: DriveState,
    last_word: u16,
}

impl Default for Axis {
    fn default() -> Self {
        Axis {
            state: DriveState::SwitchOnDisabled,
            last_word: 0,
        }
    }
}

impl Axis {
    /// A controlword received in OP: the next state. A quick stop or fault reaction under
    /// way finishes on its own ([`Axis::stopped`]).
    pub fn command(&mut self, word: u16) {
        use DriveState as S;
        let edge = word & 0x80 != 0 && self.last_word & 0x80 == 0;
        self.last_word = word;
        let shutdown = word & 0x87 == 0x06;
        let switch_on = word & 0x8F == 0x07;
        let enable = word & 0x8F == 0x0F;
        let disable_voltage = word & 0x82 == 0x00;
        let quick_stop = word & 0x86 == 0x02;
        self.state = match self.state {
            S::Fault if edge => S::SwitchOnDisabled,
            s @ (S::Fault | S::FaultReactionActive) => s,
            _ if disable_voltage => S::SwitchOnDisabled,
            S::OperationEnabled if quick_stop => S::QuickStopActive,
            S::QuickStopActive => S::QuickStopActive,
            S::ReadyToSwitchOn | S::SwitchedOn if quick_stop => S::SwitchOnDisabled,
            S::NotReady | S::SwitchOnDisabled if shutdown => S::ReadyToSwitchOn,
            S::ReadyToSwitchOn if switch_on || enable => S::SwitchedOn,
            S::SwitchedOn if enable => S::OperationEnabled,
            S::SwitchedOn | S::OperationEnabled if shutdown => S::ReadyToSwitchOn,
            S::OperationEnabled if switch_on => S::SwitchedOn,
            s => s,
        };
    }

    /// The drive's own stop has ended: torque off (switch-on disabled after a quick stop, the
    /// fault latched after a fault reaction).
    pub fn stopped(&mut self) {
        self.state = match self.state {
            DriveState::QuickStopActive => DriveState::SwitchOnDisabled,
            DriveState::FaultReactionActive => DriveState::Fault,
            s => s,
        };
    }

    /// A fault: its reaction starts (from a state with torque on) or the fault latches.
    pub fn fault(&mut self) {
        self.state = match self.state {
            DriveState::OperationEnabled | DriveState::QuickStopActive => {
                DriveState::FaultReactionActive
            }
            DriveState::FaultReactionActive => DriveState::FaultReactionActive,
            _ => DriveState::Fault,
        };
    }
}

/// A drive's dictionary: identity, the CiA 402 objects, `extra` vendor inputs (a link-side
/// encoder, say: (index, subindex, bits)), and default mappings for CST (RxPDO 0x1600: controlword,
/// target torque, target position, mode; TxPDO 0x1A00: statusword, position, velocity,
/// torque, error code, mode display, then the extra inputs).
pub fn dictionary(id: &super::sii::Identity, extra: &[(u16, u8, u8)]) -> Dictionary {
    use obj::*;
    let mut d = Dictionary::default();
    for (k, v) in [id.vendor, id.product, id.revision, id.serial]
        .into_iter()
        .enumerate()
    {
        d.add(IDENTITY, k as u8 + 1, 32, Access::Ro, false);
        d.set(IDENTITY, k as u8 + 1, v);
    }
    d.add(IDENTITY, 0, 8, Access::Ro, false);
    d.set(IDENTITY, 0, 4);
    let outputs = [
        (CONTROLWORD, 16),
        (TARGET_TORQUE, 16),
        (TARGET_POSITION, 32),
        (MODES, 8),
    ];
    let inputs = [
        (STATUSWORD, 16),
        (POSITION_ACTUAL, 32),
        (VELOCITY_ACTUAL, 32),
        (TORQUE_ACTUAL, 16),
        (ERROR_CODE, 16),
        (MODES_DISPLAY, 8),
    ];
    for (i, b) in outputs {
        d.add(i, 0, b, Access::Rw, true);
    }
    for &(i, b) in &inputs {
        d.add(i, 0, b, Access::Ro, true);
    }
    for &(i, sub, b) in extra {
        d.add(i, sub, b, Access::Ro, true);
    }
    d.add(QUICK_STOP_OPTION, 0, 16, Access::Rw, false);
    d.set(QUICK_STOP_OPTION, 0, 2);
    d.add(RATED_TORQUE, 0, 32, Access::Ro, false);
    for o in [ENCODER_RESOLUTION, GEAR_RATIO] {
        d.add(o, 0, 8, Access::Ro, false);
        d.set(o, 0, 2);
        d.add(o, 1, 32, Access::Ro, false);
        d.add(o, 2, 32, Access::Ro, false);
    }
    d.set(MODES, 0, u32::from(mode::CST));
    d.set(
        STATUSWORD,
        0,
        u32::from(statusword(DriveState::SwitchOnDisabled)),
    );
    let rx: Vec<(u16, u8, u8)> = outputs.iter().map(|&(i, b)| (i, 0, b)).collect();
    let tx: Vec<(u16, u8, u8)> = inputs
        .iter()
        .map(|&(i, b)| (i, 0, b))
        .chain(extra.iter().copied())
        .collect();
    d.add_mapping(0x1600, &rx);
    d.add_mapping(0x1A00, &tx);
    d
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState as S;

    #[test]
    fn the_enable_sequence_stops_and_fault_reset_follow_cia_402() {
        let mut a = Axis::default();
        // Enable operation straight from switch-on disabled is no transition.
        a.command(cw::ENABLE_OPERATION);
        assert_eq!(a.state, S::SwitchOnDisabled);
        for (w, s) in [
            (cw::SHUTDOWN, S::ReadyToSwitchOn),
            (cw::SWITCH_ON, S::SwitchedOn),
            (cw::ENABLE_OPERATION, S::OperationEnabled),
            (cw::QUICK_STOP, S::QuickStopActive),
            (cw::ENABLE_OPERATION, S::QuickStopActive),
        ] {
            a.command(w);
            assert_eq!(a.state, s, "{w:#06x}");
        }
        a.stopped();
        assert_eq!(a.state, S::SwitchOnDisabled);
        for w in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            a.command(w);
        }
        a.command(cw::DISABLE_VOLTAGE);
        assert_eq!(a.state, S::SwitchOnDisabled, "disable voltage is at once");
        for w in [cw::SHUTDOWN, cw::SWITCH_ON, cw::ENABLE_OPERATION] {
            a.command(w);
        }
        a.fault();
        assert_eq!(a.state, S::FaultReactionActive);
        a.stopped();
        assert_eq!(a.state, S::Fault);
        // Only a rising edge of bit 7 resets it; holding the bit does nothing more.
        a.command(cw::ENABLE_OPERATION);
        assert_eq!(a.state, S::Fault);
        a.command(cw::FAULT_RESET);
        assert_eq!(a.state, S::SwitchOnDisabled);
        a.command(cw::FAULT_RESET | cw::SHUTDOWN);
        assert_eq!(
            a.state,
            S::SwitchOnDisabled,
            "bit 7 set: no command is taken"
        );
    }

    #[test]
    fn every_state_round_trips_through_its_statusword() {
        for s in DriveState::ALL {
            assert_eq!(state_of(statusword(s)), Some(s), "{s:?}");
            // Bits a drive may add (target reached, manufacturer bits) change nothing.
            assert_eq!(state_of(statusword(s) | 0x0400 | 0x8000), Some(s), "{s:?}");
        }
    }
}
