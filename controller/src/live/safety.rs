//! Safety: the limits, and the checks every fresh sensor frame must pass (the faults they
//! raise are `fault.rs`).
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

use crate::rig::RigKind;
use crate::sensors::{missing_bit, SensorFrame};

pub use super::fault::{Fault, FieldbusFault, SensorKind, ENABLE_TIMEOUT_S};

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
    /// plans are checked against too ([`crate::rig::limits`]), and the frozen-world checks
    /// (docs/SAFETY.md).
    pub fn for_rig(kind: RigKind) -> Limits {
        use crate::rig::limits;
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
