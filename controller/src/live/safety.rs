//! Safety: the faults, the limits, and the checks every fresh sensor frame must pass.
//!
//! A motion controller trusts no reading. Each frame is checked before use (docs/SAFETY.md lists
//! every check, its threshold and how fast it trips):
//!
//! - **values**: every reading finite; rig time finite and advancing; IMU and tablet samples not
//!   from the future and not older than [`Limits::stale_s`];
//! - **plausibility**: no encoder moves further in one period than the mechanism can;
//! - **limits**: joint range (with a recovery slack after a reset), joint rate;
//! - **a frozen world**: effort with no motor motion (stall, or a frozen motor encoder), the
//!   motor side and the link side disagreeing by more than the backlash can explain, the IMU or
//!   the tablet disagreeing with the forward kinematics of the encoders.
//!
//! The tick checks the following error (command vs link) itself, since it needs the setpoint.
//! Everything here is fixed-size state: no allocation, no locks.

use super::drive::{DriveFault, DriveState};
use crate::plant::PlantError;
use crate::rig::RigKind;
use crate::sensors::{missing_bit, SensorFrame};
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
        }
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

/// Safety limits. Thresholds in SI; docs/SAFETY.md gives each with its reason.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Joint ranges, rad: (low, high) per joint.
    pub joint: [(f64, f64); 3],
    /// Joint rate limit, rad/s (link side).
    pub rate: f64,
    /// Following-error limit, rad.
    pub following: f64,
    /// Largest plausible change of a reading in one tick, rad.
    pub jump: f64,
    /// Watchdog: longest time without a fresh sensor frame, s.
    pub watchdog_s: f64,
    /// Stall: effort at or above this fraction of the amplifier limit ...
    pub stall_effort: f64,
    /// ... for this long, s ...
    pub stall_s: f64,
    /// ... with less motor-encoder motion than this, rad.
    pub stall_motion: f64,
    /// Frozen encoder: a motor-encoder reading that has not changed while the joint was
    /// commanded this far, rad ...
    pub frozen_motor: f64,
    /// ... or a rocker-encoder reading that has not changed while the joint's motor encoder
    /// moved this far (more than the backlash the motor crosses while its link rests), rad. Not
    /// against the command: link friction can hold a healthy crank (and its motor) while the
    /// command moves on, which is a following error, not a frozen encoder.
    pub frozen_rocker: f64,
    /// Largest motor-vs-rocker difference, rad (backlash plus deflection plus margin).
    pub disagree: f64,
    /// Largest IMU-vs-FK roll/pitch difference, rad.
    pub disagree_imu: f64,
    /// The IMU's own lag (its attitude filter's time constant), s: the FK pose it is checked
    /// against goes through the same first-order lag, so that a healthy IMU behind a slow
    /// filter (the `paper` preset's 0.19 s) does not disagree on a fast move.
    pub imu_lag_s: f64,
    /// Largest tablet-vs-FK position difference, m.
    pub disagree_tablet: f64,
    /// How long a disagreement must last before it trips, s (filters single noisy samples).
    pub disagree_s: f64,
    /// Oldest acceptable IMU or tablet sample, s.
    pub stale_s: f64,
    /// Longest the rig may report holding on its own while commanded, s.
    pub rig_holding_s: f64,
    /// Most commands the rig may leave unacknowledged, as time, s.
    pub unacked_s: f64,
    /// Longest run of consecutive missed periods before a fault, s: the drive's command
    /// timeout. A console that sent nothing for that long has lost the rig, which has stopped
    /// on its own; it never resumes from the frames of before.
    pub max_missed_s: f64,
}

impl Limits {
    /// Defaults for a rig: the joint ranges, rate, following-error, jump and watchdog limits that
    /// plans are checked against too ([`crate::limits`]), and the frozen-world checks
    /// (docs/SAFETY.md).
    pub fn for_rig(kind: RigKind) -> Limits {
        use crate::limits;
        Limits {
            joint: limits::joint_ranges(kind),
            rate: limits::JOINT_RATE,
            following: limits::FOLLOWING_ERROR,
            jump: limits::READING_JUMP,
            watchdog_s: limits::WATCHDOG_S,
            stall_effort: 0.6,
            stall_s: 0.15,
            stall_motion: 0.2f64.to_radians(),
            frozen_motor: 1f64.to_radians(),
            frozen_rocker: 2.5f64.to_radians(),
            disagree: 3f64.to_radians(),
            disagree_imu: 6f64.to_radians(),
            imu_lag_s: crate::params::PlantParams::for_rig(kind).sensors.imu_lag,
            disagree_tablet: 0.015,
            disagree_s: 0.02,
            stale_s: 0.25,
            rig_holding_s: 0.05,
            unacked_s: 0.1,
            max_missed_s: super::drive::COMMAND_TIMEOUT_S,
        }
    }
}

/// A timed sample's time and values.
type TimedRef<'a> = (f64, &'a [f64]);

/// The stateful checks of every fresh frame.
#[derive(Debug, Clone)]
pub struct Checker {
    lim: Limits,
    kind: RigKind,
    dt: f64,
    v_max: f64,
    rate_alpha: f64,
    prev: Option<(f64, [f64; 3])>,
    rate: [f64; 3],
    /// Per joint: since when (rig s) effort has been high, and the motor position then.
    stall: [Option<(f64, f64)>; 3],
    /// Per encoder (motor 0..3, rocker 3..6): since when (rig s) the reading has stood still,
    /// the reading, and the desired joint angle then.
    still: [Option<(f64, f64, f64)>; 6],
    /// Since when (rig s) each cross-check has been failing: rocker (3), IMU (2), tablet (2).
    disagree_since: [Option<f64>; 7],
    /// The FK roll and pitch through the IMU's lag (NaN until the first).
    fk_lagged: [f64; 2],
    /// That lag's coefficient per period, 1 − exp(−dt/τ) (1 without a lag), computed once.
    imu_alpha: f64,
    /// Per joint, how far beyond its range a joint may be while it returns after a reset.
    pub slack: [f64; 3],
}

impl Checker {
    /// Checks for rig `kind` at period `dt`.
    pub fn new(kind: RigKind, lim: Limits, dt: f64, v_max: f64) -> Checker {
        Checker {
            lim,
            kind,
            dt,
            v_max,
            rate_alpha: 1.0 - (-2.0 * std::f64::consts::PI * 50.0 * dt).exp(),
            prev: None,
            rate: [0.0; 3],
            stall: [None; 3],
            still: [None; 6],
            disagree_since: [None; 7],
            fk_lagged: [f64::NAN; 2],
            imu_alpha: if lim.imu_lag_s > 0.0 {
                1.0 - (-dt / lim.imu_lag_s).exp()
            } else {
                1.0
            },
            slack: [0.0; 3],
        }
    }

    /// Forgets the history (after a reset): the next frame is the first.
    pub fn restart(&mut self) {
        self.prev = None;
        self.rate = [0.0; 3];
        self.stall = [None; 3];
        self.still = [None; 6];
        self.disagree_since = [None; 7];
        self.fk_lagged = [f64::NAN; 2];
    }

    /// The previous accepted frame's time, s.
    pub fn last_t(&self) -> Option<f64> {
        self.prev.map(|p| p.0)
    }

    /// Values and times of a frame: finite readings, an advancing clock, fresh samples.
    /// `Ok(false)`: the frame is not new (its time did not advance) and is to be ignored.
    pub fn values(&self, f: &SensorFrame) -> Result<bool, Fault> {
        let prev_t = self.prev.map_or(f64::NEG_INFINITY, |p| p.0);
        if !f.t.is_finite() || f.t < 0.0 || (self.prev.is_some() && f.t > prev_t + 1.0) {
            return Err(Fault::RigClock {
                t: f.t,
                prev: prev_t,
            });
        }
        if f.t <= prev_t {
            return Ok(false);
        }
        let groups: [(SensorKind, Option<[f64; 3]>); 3] = [
            (SensorKind::Motor, Some(f.motor)),
            (SensorKind::Rocker, f.rocker),
            (SensorKind::Strut, f.strut),
        ];
        for (group, (sensor, v)) in groups.into_iter().enumerate() {
            if let Some(joint) = (0..3).find(|&j| f.missing & missing_bit(group, j) != 0) {
                return Err(Fault::Dropout { sensor, joint });
            }
            if sensor.on(self.kind) && v.is_none() {
                // A rig that stops sending a sensor it has: as good as a dropout.
                return Err(Fault::Stale {
                    sensor,
                    age_ms: self.lim.stale_s * 1e3,
                });
            }
            if let Some(index) = v.and_then(|v| v.iter().position(|x| !x.is_finite())) {
                return Err(Fault::NonFinite { sensor, index });
            }
        }
        let timed: [(SensorKind, Option<TimedRef>); 2] = [
            (SensorKind::Imu, f.imu.as_ref().map(|i| (i.t, &i.value[..]))),
            (
                SensorKind::Tablet,
                f.tablet.as_ref().map(|t| (t.t, &t.value[..])),
            ),
        ];
        for (sensor, s) in timed {
            let Some((t, v)) = s else { continue };
            if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                return Err(Fault::NonFinite { sensor, index });
            }
            let age = f.t - t;
            if !age.is_finite() || age > self.lim.stale_s || age < -self.dt {
                return Err(Fault::Stale {
                    sensor,
                    age_ms: if age.is_finite() {
                        age * 1e3
                    } else {
                        f64::INFINITY
                    },
                });
            }
        }
        Ok(true)
    }

    /// Plausibility, rate and range of a frame that passed [`Self::values`]; then it becomes
    /// the previous frame.
    pub fn motion(&mut self, f: &SensorFrame) -> Result<(), Fault> {
        let lim = self.lim;
        let prev = self.prev;
        self.prev = Some((f.t, f.motor));
        if let Some((pt, pm)) = prev {
            let elapsed = (f.t - pt).max(self.dt);
            let periods = (elapsed / self.dt).round().max(1.0);
            for k in 0..3 {
                let jump = f.motor[k] - pm[k];
                if jump.abs() > lim.jump * periods {
                    return Err(Fault::Implausible {
                        sensor: SensorKind::Motor,
                        joint: k,
                        jump,
                    });
                }
                // Rate from the motor encoder, low-passed at ≈ 50 Hz.
                self.rate[k] += self.rate_alpha * (jump / elapsed - self.rate[k]);
                if self.rate[k].abs() > lim.rate {
                    return Err(Fault::RateLimit {
                        joint: k,
                        rate: self.rate[k],
                        limit: lim.rate,
                    });
                }
            }
        }
        let link = f.rocker.unwrap_or(f.motor);
        for k in 0..3 {
            let (lo, hi) = lim.joint[k];
            if link[k] >= lo && link[k] <= hi {
                self.slack[k] = 0.0;
            }
            let slack = self.slack[k];
            if link[k] < lo - slack || link[k] > hi + slack {
                return Err(Fault::JointLimit {
                    joint: k,
                    angle: link[k],
                    lo,
                    hi,
                });
            }
        }
        Ok(())
    }

    /// The frozen-world checks, after the control law: `theta_d` the desired joints, `u` the
    /// voltages it computed, `x_fb`
    /// the forward kinematics of the link-side encoders (MaPaMan-I), `x_motor` the forward
    /// kinematics of the motor encoders (3-RRR, for the tablet).
    pub fn frozen(
        &mut self,
        f: &SensorFrame,
        theta_d: [f64; 3],
        u: [f64; 3],
        x_fb: Option<[f64; 3]>,
        x_motor: Option<[f64; 3]>,
    ) -> Result<(), Fault> {
        let lim = self.lim;
        let t = f.t;
        // Frozen encoders: quantised readings of a moving joint change; a reading that stands
        // still to the bit while the joint is commanded to move (motor encoder) or while its
        // motor turns (rocker encoder; the redundant sensor) is not being read.
        let encoders = [
            (SensorKind::Motor, Some(f.motor)),
            (SensorKind::Rocker, f.rocker),
        ];
        for (e, (sensor, reading)) in encoders.into_iter().enumerate() {
            let Some(reading) = reading else { continue };
            let (limit, reference) = if sensor == SensorKind::Motor {
                (lim.frozen_motor, theta_d)
            } else {
                (lim.frozen_rocker, f.motor)
            };
            for k in 0..3 {
                let slot = &mut self.still[3 * e + k];
                match *slot {
                    Some((since, r, d0)) if r.to_bits() == reading[k].to_bits() => {
                        let moved = reference[k] - d0;
                        if moved.abs() > limit {
                            return Err(Fault::Frozen {
                                sensor,
                                joint: k,
                                moved,
                                ms: (t - since) * 1e3,
                            });
                        }
                    }
                    _ => *slot = Some((t, reading[k], reference[k])),
                }
            }
        }
        for k in 0..3 {
            if u[k].abs() >= lim.stall_effort * self.v_max {
                let (since, at) = *self.stall[k].get_or_insert((t, f.motor[k]));
                if (f.motor[k] - at).abs() > lim.stall_motion {
                    self.stall[k] = Some((t, f.motor[k]));
                } else if t - since >= lim.stall_s {
                    return Err(Fault::Stall {
                        joint: k,
                        ms: (t - since) * 1e3,
                    });
                }
            } else {
                self.stall[k] = None;
            }
        }
        let mut diffs = [0.0f64; 7];
        let mut limits = [f64::INFINITY; 7];
        if let Some(r) = f.rocker {
            for k in 0..3 {
                diffs[k] = r[k] - f.motor[k];
                limits[k] = lim.disagree;
            }
        }
        if let Some(x) = x_fb {
            // The IMU's first-order lag applied to the FK pose, exactly discretised.
            let a = self.imu_alpha;
            for k in 0..2 {
                let y = &mut self.fk_lagged[k];
                *y = if y.is_finite() {
                    *y + a * (x[k] - *y)
                } else {
                    x[k]
                };
            }
        }
        if let (Some(i), Some(_)) = (f.imu, x_fb) {
            for k in 0..2 {
                diffs[3 + k] = i.value[k] - self.fk_lagged[k];
                limits[3 + k] = lim.disagree_imu;
            }
        }
        if let (Some(tab), Some(x)) = (f.tablet, x_motor) {
            for k in 0..2 {
                diffs[5 + k] = tab.value[k] - x[k];
                limits[5 + k] = lim.disagree_tablet;
            }
        }
        for c in 0..7 {
            if diffs[c].abs() > limits[c] {
                let since = *self.disagree_since[c].get_or_insert(t);
                if t - since >= lim.disagree_s {
                    let (sensor, index) = match c {
                        0..=2 => (SensorKind::Rocker, c),
                        3 | 4 => (SensorKind::Imu, c - 3),
                        _ => (SensorKind::Tablet, c - 5),
                    };
                    return Err(Fault::Disagree {
                        sensor,
                        index,
                        diff: diffs[c],
                    });
                }
            } else {
                self.disagree_since[c] = None;
            }
        }
        Ok(())
    }
}
