//! What stops the loop: [`Fault`], a `Copy` value whose [`fmt::Display`] is the sentence a
//! person reads and whose [`Fault::code`] is the stable code a script matches, and
//! [`SensorKind`], the sensor a fault names.

use super::drive::{DriveFault, DriveState};
use crate::plant::PlantError;
use crate::rig::RigKind;
use crate::KinError;
use std::fmt;

/// Which sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SensorKind {
    /// Motor encoders.
    Motor,
    /// Rocker encoders.
    Rocker,
    /// Strut encoders.
    Strut,
    /// IMU.
    Imu,
    /// Tablet.
    Tablet,
}

impl SensorKind {
    /// The name in prose.
    pub fn name(self) -> &'static str {
        match self {
            SensorKind::Motor => "motor encoder",
            SensorKind::Rocker => "rocker encoder",
            SensorKind::Strut => "strut encoder",
            SensorKind::Imu => "IMU",
            SensorKind::Tablet => "tablet",
        }
    }

    /// The name on the wire (`motor`, `rocker`, `strut`, `imu`, `tablet`).
    pub fn key(self) -> &'static str {
        match self {
            SensorKind::Motor => "motor",
            SensorKind::Rocker => "rocker",
            SensorKind::Strut => "strut",
            SensorKind::Imu => "imu",
            SensorKind::Tablet => "tablet",
        }
    }

    /// Parses a wire name.
    pub fn parse(s: &str) -> Option<SensorKind> {
        [
            SensorKind::Motor,
            SensorKind::Rocker,
            SensorKind::Strut,
            SensorKind::Imu,
            SensorKind::Tablet,
        ]
        .into_iter()
        .find(|k| k.key() == s)
    }

    /// Whether rig `kind` has this sensor.
    pub fn on(self, kind: RigKind) -> bool {
        match self {
            SensorKind::Motor => true,
            SensorKind::Rocker | SensorKind::Strut | SensorKind::Imu => kind == RigKind::Mapaman,
            SensorKind::Tablet => kind == RigKind::Rrr3,
        }
    }
}

/// Why the loop stopped. `Copy` and allocation-free; [`fmt::Display`] gives the sentence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// An emergency stop was requested.
    EStop,
    /// A reading is NaN or infinite.
    NonFinite {
        /// Which sensor.
        sensor: SensorKind,
        /// 0-based joint or axis.
        index: usize,
    },
    /// A reading jumped further in one tick than the mechanism can move.
    Implausible {
        /// Which sensor.
        sensor: SensorKind,
        /// 0-based joint.
        joint: usize,
        /// The jump, rad.
        jump: f64,
    },
    /// A joint left its range.
    JointLimit {
        /// 0-based joint.
        joint: usize,
        /// Its angle, rad.
        angle: f64,
        /// The range, rad.
        lo: f64,
        /// The range, rad.
        hi: f64,
    },
    /// A joint moved faster than its limit.
    RateLimit {
        /// 0-based joint.
        joint: usize,
        /// Its rate, rad/s.
        rate: f64,
        /// The limit, rad/s.
        limit: f64,
    },
    /// The link-side reading is too far from the desired joint angle.
    FollowingError {
        /// 0-based joint.
        joint: usize,
        /// The error, rad.
        error: f64,
        /// The limit, rad.
        limit: f64,
    },
    /// Effort with no motor-encoder motion: a stalled joint or a frozen motor encoder.
    Stall {
        /// 0-based joint.
        joint: usize,
        /// How long, ms.
        ms: f64,
    },
    /// An encoder's reading stood still while its joint was commanded to move (motor
    /// encoder) or while its motor turned (rocker encoder).
    Frozen {
        /// Which encoder.
        sensor: SensorKind,
        /// 0-based joint.
        joint: usize,
        /// How far the joint was commanded (motor encoder) or its motor encoder moved
        /// (rocker encoder) meanwhile, rad.
        moved: f64,
        /// For how long, ms.
        ms: f64,
    },
    /// Two sensors of one joint (or of the pose) disagree by more than the mechanism explains.
    Disagree {
        /// The sensor compared with the motor encoders (rocker) or with the encoders' forward
        /// kinematics (IMU, tablet).
        sensor: SensorKind,
        /// 0-based joint or axis.
        index: usize,
        /// The difference, rad or m.
        diff: f64,
    },
    /// A sensor's newest sample is too old (it stopped delivering), or from the future.
    Stale {
        /// Which sensor.
        sensor: SensorKind,
        /// Its age, ms (negative: from the future).
        age_ms: f64,
    },
    /// The rig's clock is not a finite time, or went backwards, or jumped.
    RigClock {
        /// The frame's time, s.
        t: f64,
        /// The previous frame's, s.
        prev: f64,
    },
    /// No fresh sensor frame for too long.
    Watchdog {
        /// How long, ms.
        ms: f64,
    },
    /// The rig says it holds on its own while the console commands it: commands do not arrive.
    RigHolding {
        /// How long, ms.
        ms: f64,
    },
    /// The rig acknowledges no recent command: the console→rig link is lost.
    LinkOut {
        /// Commands sent since the last one the rig acknowledged.
        unacked: u32,
    },
    /// The console sent no command for as long as the drive's command timeout (its own loop
    /// stalled), or the drive says it timed out: communication is lost.
    CommunicationLost {
        /// How long the console was silent, ms (NaN when the drive reported it).
        ms: f64,
        /// The drive's own fault, when it reported one.
        drive: Option<DriveFault>,
    },
    /// The rig answered with a new boot id within a session: it restarted and lost its state.
    RigRestarted,
    /// The rig marked an encoder channel as not read.
    Dropout {
        /// Which encoder.
        sensor: SensorKind,
        /// 0-based joint.
        joint: usize,
    },
    /// The drive left `operation_enabled` on its own.
    DriveDisabled {
        /// The state it reports.
        state: DriveState,
    },
    /// The drive did not reach `operation_enabled` when asked.
    EnableFailed {
        /// The state it stayed in.
        state: DriveState,
    },
    /// The loop chatters: voltages between the rails at a high reversal rate.
    OutputChatter {
        /// 0-based joint.
        joint: usize,
        /// Share of the last 100 ms at the voltage limit.
        duty: f64,
        /// Voltage reversals per second over the last 100 ms.
        hz: f64,
    },
    /// Too many of a run's ticks had a joint at the voltage limit.
    OutputSaturated {
        /// 0-based joint most often saturated.
        joint: usize,
        /// Share of the run's ticks.
        share: f64,
    },
    /// The controller's kinematics failed.
    Control(KinError),
    /// The simulated plant could not go on.
    Plant(PlantError),
    /// The controller computed a non-finite voltage.
    NonFiniteOutput,
    /// The rig link failed.
    Io(std::io::ErrorKind),
    /// The control thread itself failed (a bug): it commanded the hold and stopped.
    LoopDown,
    /// The EtherCAT chain: a SubDevice (1-based position) or the whole chain failed.
    Fieldbus {
        /// The SubDevice's position in the chain, 1-based; 0 for the chain as a whole.
        subdevice: u8,
        /// What went wrong.
        what: FieldbusFault,
    },
}

/// What went wrong on the EtherCAT chain.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldbusFault {
    /// The SubDevice left OP (its AL state now, 0x0130 bits 0..3, bit 4 the error flag).
    NotOp {
        /// The AL state it reports.
        state: u8,
    },
    /// The cycle's working counter was not the chain's.
    WorkingCounter {
        /// What every SubDevice in OP gives.
        expected: u16,
        /// What came back.
        got: u16,
    },
    /// No answer to the cycle's frame (a cable pulled, the chain powered off).
    NoAnswer,
    /// A drive reports a fault with its CiA 402 error code (0x603F).
    DriveError {
        /// The code.
        code: u16,
    },
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let deg = |r: f64| r.to_degrees();
        match *self {
            Fault::EStop => write!(f, "Emergency stop requested; reset to resume."),
            Fault::NonFinite { sensor, index } => write!(
                f,
                "The {} of {} {} read a non-finite value.",
                sensor.name(),
                if matches!(sensor, SensorKind::Imu | SensorKind::Tablet) {
                    "axis"
                } else {
                    "joint"
                },
                index + 1
            ),
            Fault::Implausible {
                sensor,
                joint,
                jump,
            } => write!(
                f,
                "The {} of joint {} jumped {:.1}° in one tick, more than the mechanism can move.",
                sensor.name(),
                joint + 1,
                deg(jump)
            ),
            Fault::JointLimit {
                joint,
                angle,
                lo,
                hi,
            } => write!(
                f,
                "Joint {} reached {:.1}°, outside its range [{:.1}°, {:.1}°].",
                joint + 1,
                deg(angle),
                deg(lo),
                deg(hi)
            ),
            Fault::RateLimit { joint, rate, limit } => write!(
                f,
                "Joint {} moved at {:.0}°/s, above its limit of {:.0}°/s.",
                joint + 1,
                deg(rate),
                deg(limit)
            ),
            Fault::FollowingError {
                joint,
                error,
                limit,
            } => write!(
                f,
                "Following error on joint {}: {:.2}° between command and link, limit {:.2}°.",
                joint + 1,
                deg(error),
                deg(limit)
            ),
            Fault::Stall { joint, ms } => write!(
                f,
                "Joint {} stalled: effort for {ms:.0} ms and its motor encoder did not move \
                 (a blocked joint or a frozen motor encoder).",
                joint + 1
            ),
            Fault::Frozen {
                sensor,
                joint,
                moved,
                ms,
            } => write!(
                f,
                "The {} of joint {} has not changed for {ms:.0} ms while {} {:.1}°: a frozen \
                 encoder.",
                sensor.name(),
                joint + 1,
                if sensor == SensorKind::Rocker {
                    "its motor encoder moved"
                } else {
                    "the joint was commanded"
                },
                deg(moved)
            ),
            Fault::Disagree {
                sensor: SensorKind::Tablet,
                index,
                diff,
            } => write!(
                f,
                "The tablet's {} disagrees with the motor encoders' kinematics by {:.1} mm.",
                if index == 0 { "x" } else { "y" },
                diff * 1e3
            ),
            Fault::Disagree {
                sensor: SensorKind::Imu,
                index,
                diff,
            } => write!(
                f,
                "The IMU's {} disagrees with the encoders' kinematics by {:.1}°.",
                if index == 0 { "roll" } else { "pitch" },
                deg(diff)
            ),
            Fault::Disagree {
                sensor,
                index,
                diff,
            } => write!(
                f,
                "The {} and the motor encoder of joint {} disagree by {:.1}°, more than the \
                 backlash explains.",
                sensor.name(),
                index + 1,
                deg(diff)
            ),
            Fault::Stale { sensor, age_ms } if age_ms < 0.0 => write!(
                f,
                "The {} sent a sample {:.0} ms from the future.",
                sensor.name(),
                -age_ms
            ),
            Fault::Stale { sensor, age_ms } => write!(
                f,
                "The {} delivered no fresh sample for {age_ms:.0} ms.",
                sensor.name()
            ),
            Fault::RigClock { t, prev } => write!(
                f,
                "The rig's clock is not usable: a frame stamped {t} s after one stamped {prev} s."
            ),
            Fault::Watchdog { ms } => write!(f, "No sensor data from the rig for {ms:.0} ms."),
            Fault::RigHolding { ms } => write!(
                f,
                "The rig has held on its own for {ms:.0} ms while commanded: the console's \
                 commands do not reach it."
            ),
            Fault::LinkOut { unacked } => write!(
                f,
                "The rig acknowledged none of the last {unacked} commands: the link to the rig \
                 is lost."
            ),
            Fault::CommunicationLost { ms, drive: None } => write!(
                f,
                "Communication with the rig was lost: the console sent no command for {ms:.0} ms \
                 (its loop stalled), as long as the drive's command timeout. Reset, then start a \
                 run to enable the drive again."
            ),
            Fault::CommunicationLost { drive: Some(_), .. } => write!(
                f,
                "Communication with the rig was lost: its drive had no command within its \
                 timeout of {:.0} ms, stopped and holds braked. Reset, then start a run to enable \
                 it again.",
                super::drive::COMMAND_TIMEOUT_S * 1e3
            ),
            Fault::RigRestarted => write!(
                f,
                "The rig restarted during the session (a new boot id): its drives and incremental \
                 encoders lost their state. Re-home the rig, then reset."
            ),
            Fault::Dropout { sensor, joint } => write!(
                f,
                "The {} of joint {} delivered no reading (the rig marked it missing).",
                sensor.name(),
                joint + 1
            ),
            Fault::DriveDisabled { state } => write!(
                f,
                "The rig's drive left operation on its own (it reports {}).",
                state.name()
            ),
            Fault::EnableFailed { state } => write!(
                f,
                "The rig's drive did not enable within {:.0} ms (it stayed in {}).",
                ENABLE_TIMEOUT_S * 1e3,
                state.name()
            ),
            Fault::OutputChatter { joint, duty, hz } => write!(
                f,
                "Joint {} chatters: its voltage was at the limit {:.0} % of the last 100 ms and \
                 reversed {hz:.0} times a second. The gains shake the rig; lower them.",
                joint + 1,
                duty * 100.0
            ),
            Fault::OutputSaturated { joint, share } => write!(
                f,
                "{:.0} % of the run's ticks had a voltage at the limit (joint {} most often), more \
                 than {:.0} %: the run ended.",
                share * 100.0,
                joint + 1,
                super::monitor::RUN_SATURATION * 100.0
            ),
            Fault::Control(e) => write!(f, "The controller's kinematics failed: {e}."),
            Fault::Plant(e) => write!(f, "The simulated rig stopped: {e}."),
            Fault::NonFiniteOutput => write!(f, "The controller computed a non-finite voltage."),
            Fault::Io(k) => write!(f, "The rig link failed: {k}."),
            Fault::LoopDown => write!(
                f,
                "The control thread stopped after an internal error; the rig was told to hold. \
                 Restart the console."
            ),
            Fault::Fieldbus { subdevice, what } => fieldbus(f, subdevice, what),
        }
    }
}

/// The sentence of a fieldbus fault.
fn fieldbus(f: &mut fmt::Formatter<'_>, subdevice: u8, what: FieldbusFault) -> fmt::Result {
    let al = |s: u8| match s & 0x0F {
        1 => "INIT",
        2 => "PRE-OP",
        3 => "BOOT",
        4 => "SAFE-OP",
        8 => "OP",
        _ => "an unknown state",
    };
    match what {
        FieldbusFault::NotOp { state } => {
            write!(
            f,
            "EtherCAT SubDevice {subdevice} left OP (it is in {}{}): its drive stopped on its own.",
            al(state),
            if state & 0x10 != 0 { ", with an error" } else { "" }
        )
        }
        FieldbusFault::WorkingCounter { expected, got } => write!(
            f,
            "The EtherCAT cycle's working counter was {got}, not {expected}: a SubDevice did not \
             exchange its process data."
        ),
        FieldbusFault::NoAnswer => write!(
            f,
            "The EtherCAT chain did not answer a cycle (a cable pulled, or the chain powered \
             off); its drives stop on their own watchdog."
        ),
        FieldbusFault::DriveError { code } => write!(
            f,
            "The drive at EtherCAT SubDevice {subdevice} faulted with error code {code:#06x} \
             (0x603F) and stopped."
        ),
    }
}

/// How long an enable may take before it faults, s.
pub const ENABLE_TIMEOUT_S: f64 = 0.2;

impl Fault {
    /// The stable code of the fault (`communication_lost`, `output_chatter`, ...), one meaning
    /// per code: docs/SAFETY.md lists them.
    pub fn code(&self) -> &'static str {
        match self {
            Fault::EStop => "estop",
            Fault::NonFinite { .. } => "non_finite_reading",
            Fault::Implausible { .. } => "implausible_reading",
            Fault::JointLimit { .. } => "joint_limit",
            Fault::RateLimit { .. } => "rate_limit",
            Fault::FollowingError { .. } => "following_error",
            Fault::Stall { .. } => "stall",
            Fault::Frozen { .. } => "frozen_encoder",
            Fault::Disagree { .. } => "sensor_disagreement",
            Fault::Stale { .. } => "stale_sensor",
            Fault::RigClock { .. } => "rig_clock",
            Fault::Watchdog { .. } | Fault::CommunicationLost { .. } => "communication_lost",
            Fault::RigHolding { .. } => "rig_holding",
            Fault::LinkOut { .. } => "link_lost",
            Fault::Control(_) => "kinematics",
            Fault::Plant(_) => "plant",
            Fault::NonFiniteOutput => "non_finite_output",
            Fault::Io(_) => "rig_io",
            Fault::LoopDown => "control_down",
            Fault::Fieldbus { .. } => "fieldbus",
            Fault::RigRestarted => "rig_restarted",
            Fault::Dropout { .. } => "sensor_dropout",
            Fault::DriveDisabled { .. } => "drive_disabled",
            Fault::EnableFailed { .. } => "enable_failed",
            Fault::OutputChatter { .. } => "output_chatter",
            Fault::OutputSaturated { .. } => "output_saturated",
        }
    }

    /// Whether the fault makes the motor encoders unusable for a hold.
    pub fn implicates_motor(&self) -> bool {
        matches!(
            self,
            Fault::NonFinite {
                sensor: SensorKind::Motor,
                ..
            } | Fault::Implausible {
                sensor: SensorKind::Motor,
                ..
            } | Fault::Stall { .. }
                | Fault::Frozen {
                    sensor: SensorKind::Motor,
                    ..
                }
                | Fault::Disagree {
                    sensor: SensorKind::Rocker,
                    ..
                }
                | Fault::RigClock { .. }
                | Fault::Dropout {
                    sensor: SensorKind::Motor,
                    ..
                }
        )
    }
}
