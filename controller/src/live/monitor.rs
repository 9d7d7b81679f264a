//! The output monitor: what a drive's I²t and oscillation supervision see, on the console's own
//! voltages. Per joint, over a 100 ms window (exponential averages, fixed-size state):
//!
//! - the **saturation duty**: the share of ticks at or above [`SATURATED`] of the amplifier's
//!   limit;
//! - the **reversal rate**: how often the voltage swings from one sign to the other with at
//!   least [`SWING`] of the limit on both sides, per second.
//!
//! A loop that chatters (a gain set that makes the rig oscillate: bang-bang between the rails)
//! has both high; a healthy step saturates briefly and does not reverse at tens of hertz. Over a
//! whole run, more than [`RUN_SATURATION`] of its ticks saturated ends it too.

/// A voltage at or above this share of the limit counts as saturated.
pub const SATURATED: f64 = 0.95;
/// A reversal swings at least this share of the limit on both sides of zero.
pub const SWING: f64 = 0.25;
/// The window, s.
pub const WINDOW_S: f64 = 0.1;
/// Trips when the saturation duty reaches this ...
pub const CHATTER_DUTY: f64 = 0.2;
/// ... while the reversal rate is at least this, Hz.
pub const CHATTER_HZ: f64 = 40.0;
/// Largest share of a run's ticks with some joint saturated.
pub const RUN_SATURATION: f64 = 0.2;
/// The run-wide share is judged once the run has lasted this long, s.
pub const RUN_MIN_S: f64 = 0.5;

/// Why the monitor tripped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// A joint chatters: its duty (0..1) and reversal rate (Hz) over the window.
    Chatter {
        /// 0-based joint.
        joint: usize,
        /// Saturation duty over the window.
        duty: f64,
        /// Reversals per second over the window.
        hz: f64,
    },
    /// The run has had too many saturated ticks.
    Saturated {
        /// 0-based joint most often saturated.
        joint: usize,
        /// Share of the run's ticks with some joint saturated.
        share: f64,
    },
}

/// The monitor's state.
#[derive(Debug, Clone, Copy)]
pub struct OutputMonitor {
    alpha: f64,
    dt: f64,
    duty: [f64; 3],
    hz: [f64; 3],
    /// Sign of the last large voltage per joint (0: none yet).
    sign: [i8; 3],
    run_ticks: u64,
    run_saturated: u64,
    joint_saturated: [u64; 3],
}

impl OutputMonitor {
    /// A monitor at period `dt`.
    pub fn new(dt: f64) -> OutputMonitor {
        OutputMonitor {
            alpha: 1.0 - (-dt / WINDOW_S).exp(),
            dt,
            duty: [0.0; 3],
            hz: [0.0; 3],
            sign: [0; 3],
            run_ticks: 0,
            run_saturated: 0,
            joint_saturated: [0; 3],
        }
    }

    /// Forgets everything (a fault, a reset, an enable).
    pub fn restart(&mut self) {
        *self = OutputMonitor::new(self.dt);
    }

    /// A new run: its share starts from zero.
    pub fn new_run(&mut self) {
        self.run_ticks = 0;
        self.run_saturated = 0;
        self.joint_saturated = [0; 3];
    }

    /// One tick's voltages `u` under limit `v_max`; `in_run` counts it towards the run's share.
    pub fn observe(&mut self, u: [f64; 3], v_max: f64, in_run: bool) -> Result<(), Verdict> {
        let mut any = false;
        for k in 0..3 {
            let x = u[k] / v_max;
            let sat = x.abs() >= SATURATED;
            any |= sat;
            if sat && in_run {
                self.joint_saturated[k] += 1;
            }
            let mut reversed = false;
            if x.abs() >= SWING {
                let s = if x > 0.0 { 1 } else { -1 };
                reversed = self.sign[k] == -s;
                self.sign[k] = s;
            }
            let a = self.alpha;
            self.duty[k] += a * (f64::from(u8::from(sat)) - self.duty[k]);
            let r = if reversed { 1.0 / self.dt } else { 0.0 };
            self.hz[k] += a * (r - self.hz[k]);
            if self.duty[k] >= CHATTER_DUTY && self.hz[k] >= CHATTER_HZ {
                return Err(Verdict::Chatter {
                    joint: k,
                    duty: self.duty[k],
                    hz: self.hz[k],
                });
            }
        }
        if in_run {
            self.run_ticks += 1;
            self.run_saturated += u64::from(any);
            let share = self.run_saturated as f64 / self.run_ticks as f64;
            if self.run_ticks as f64 * self.dt >= RUN_MIN_S && share > RUN_SATURATION {
                let joint = (0..3).max_by_key(|&k| self.joint_saturated[k]).unwrap_or(0);
                return Err(Verdict::Saturated { joint, share });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 1e-3;

    #[test]
    fn bang_bang_at_140_hz_trips_within_100_ms_and_a_saturated_step_does_not() {
        let mut m = OutputMonitor::new(DT);
        let mut tripped = None;
        for k in 0..1000 {
            // ±12 V switching every 3.5 ticks: ~140 Hz.
            let s = if (k * 2 / 7) % 2 == 0 { 12.0 } else { -12.0 };
            if let Err(v) = m.observe([s, 0.0, 0.0], 12.0, true) {
                tripped = Some((k, v));
                break;
            }
        }
        let (k, v) = tripped.expect("chatter trips");
        assert!(k < 100, "after {k} ticks");
        assert!(matches!(v, Verdict::Chatter { joint: 0, .. }), "{v:?}");
        // A step: 80 ms at the rail, then a decaying, non-reversing voltage; no trip.
        let mut m = OutputMonitor::new(DT);
        for k in 0..2000 {
            let u = if k < 80 {
                12.0
            } else {
                12.0 * (-(k as f64 - 80.0) / 50.0).exp()
            };
            assert_eq!(m.observe([u, -u, 0.5 * u], 12.0, true), Ok(()), "tick {k}");
        }
        // A slow sine at the rails' edge reverses at 2 Hz: no chatter.
        let mut m = OutputMonitor::new(DT);
        for k in 0..3000 {
            let u = 11.0 * (2.0 * std::f64::consts::PI * k as f64 * DT).sin();
            assert_eq!(m.observe([u; 3], 12.0, false), Ok(()));
        }
    }

    #[test]
    fn a_run_saturated_on_a_fifth_of_its_ticks_ends() {
        let mut m = OutputMonitor::new(DT);
        let mut end = None;
        for k in 0..5000u64 {
            // Saturated on one tick in four, never reversing.
            let u = if k % 4 == 0 { 12.0 } else { 2.0 };
            if let Err(v) = m.observe([0.0, u, 0.0], 12.0, true) {
                end = Some((k, v));
                break;
            }
        }
        let (k, v) = end.expect("the run ends");
        assert_eq!(k, 499, "judged after 0.5 s");
        assert!(matches!(v, Verdict::Saturated { joint: 1, share } if share > 0.2));
        // Outside a run the share is not counted.
        let mut m = OutputMonitor::new(DT);
        for k in 0..5000u64 {
            let u = if k % 4 == 0 { 12.0 } else { 2.0 };
            assert_eq!(m.observe([u; 3], 12.0, false), Ok(()));
        }
    }
}
