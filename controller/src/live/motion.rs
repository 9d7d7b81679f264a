//! Setpoint profiles of the live loop: [`Ramp`], a joint move limited in rate and
//! acceleration (the approach from where the rig is to a run's start, and the return into range
//! after a reset), and [`Clock`], the run's time scaling that decelerates a run to standstill on
//! pause and stop and accelerates it again on resume (a feed hold, as a CNC does it: the setpoint
//! stays on the path).

/// Fastest joint speed of a ramp, rad/s (20°/s).
pub const RAMP_SPEED: f64 = 0.35;
/// Largest joint acceleration of a ramp, rad/s² (40°/s²).
pub const RAMP_ACCEL: f64 = 0.7;
/// Deceleration of a pause or stop along the path, rad/s² at the fastest joint.
pub const STOP_DECEL: f64 = 2.0;
/// Shortest time a pause, stop or resume takes to change the run's speed, s.
pub const STOP_MIN_S: f64 = 0.05;

/// A joint-space move with minimum-jerk (quintic) time scaling: zero rate and acceleration at
/// both ends, peak rate 1.875·d/T and peak acceleration 5.774·d/T² for the largest distance d,
/// the duration T chosen so that neither exceeds [`RAMP_SPEED`] or [`RAMP_ACCEL`] (and at least
/// 1 s).
#[derive(Debug, Clone, Copy)]
pub struct Ramp {
    from: [f64; 3],
    to: [f64; 3],
    pub(super) duration: f64,
    pub(super) t: f64,
}

impl Ramp {
    /// From `from` to `to`; none for a distance under 0.2°.
    pub fn between(from: [f64; 3], to: [f64; 3]) -> Option<Ramp> {
        let dist = (0..3).map(|k| (to[k] - from[k]).abs()).fold(0.0, f64::max);
        (dist > 0.2f64.to_radians()).then(|| Ramp {
            from,
            to,
            duration: (1.875 * dist / RAMP_SPEED)
                .max((5.774 * dist / RAMP_ACCEL).sqrt())
                .max(1.0),
            t: 0.0,
        })
    }

    /// The joints now; advances by `dt`. True in `.1` when the ramp is done.
    pub fn step(&mut self, dt: f64) -> ([f64; 3], bool) {
        let tau = (self.t / self.duration).clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 + tau * (6.0 * tau - 15.0));
        let th = [0, 1, 2].map(|k| self.from[k] + s * (self.to[k] - self.from[k]));
        self.t += dt;
        (th, self.t > self.duration)
    }
}

/// The run clock's speed: 1 while running, ramped linearly to 0 by a pause or a stop and back
/// to 1 by a resume.
#[derive(Debug, Clone, Copy)]
pub struct Clock {
    rate: f64,
    target: f64,
    /// Change of the rate per second.
    slope: f64,
}

impl Default for Clock {
    fn default() -> Self {
        Clock {
            rate: 1.0,
            target: 1.0,
            slope: 1.0 / STOP_MIN_S,
        }
    }
}

impl Clock {
    /// Ramps the speed to `target` (0 or 1) from the joint speed `speed` (rad/s) the setpoint
    /// has now: over `speed / STOP_DECEL` seconds, at least [`STOP_MIN_S`].
    pub fn ramp_to(&mut self, target: f64, speed: f64) {
        let s = if speed.is_finite() { speed.abs() } else { 0.0 };
        let time = (s / STOP_DECEL).max(STOP_MIN_S);
        self.target = target.clamp(0.0, 1.0);
        self.slope = 1.0 / time;
    }

    /// The run time to advance this tick (`dt` scaled by the speed), and moves the speed on.
    pub fn advance(&mut self, dt: f64) -> f64 {
        let step = self.slope * dt;
        let before = self.rate;
        self.rate = if self.rate < self.target {
            (self.rate + step).min(self.target)
        } else {
            (self.rate - step).max(self.target)
        };
        0.5 * (before + self.rate) * dt
    }

    /// Whether the clock stands still (a pause or stop has decelerated fully).
    pub fn stopped(&self) -> bool {
        self.rate == 0.0 && self.target == 0.0
    }

    /// Back to full speed at once (a new run).
    pub fn restart(&mut self) {
        *self = Clock::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ramp_respects_its_rate_and_acceleration_limits() {
        for d in [0.01f64, 0.1, 0.35, 1.0] {
            let mut r = Ramp::between([0.0; 3], [d, -0.5 * d, 0.0]).unwrap();
            let dt = 1e-3;
            let (mut prev, mut prev_v) = (0.0, 0.0);
            let (mut vmax, mut amax) = (0.0f64, 0.0f64);
            loop {
                let (th, done) = r.step(dt);
                let v = (th[0] - prev) / dt;
                vmax = vmax.max(v.abs());
                amax = amax.max(((v - prev_v) / dt).abs());
                prev = th[0];
                prev_v = v;
                if done {
                    assert!((th[0] - d).abs() < 1e-9);
                    break;
                }
            }
            assert!(vmax <= RAMP_SPEED + 1e-6, "{d}: {vmax}");
            assert!(amax <= RAMP_ACCEL * 1.01 + 1e-3, "{d}: {amax}");
        }
        assert!(Ramp::between([0.0; 3], [0.001; 3]).is_none());
    }

    #[test]
    fn a_stop_decelerates_the_clock_and_a_resume_restores_it() {
        let mut c = Clock::default();
        let dt = 1e-3;
        assert_eq!(c.advance(dt), dt);
        // A setpoint moving at 1 rad/s: 0.5 s to stop at 2 rad/s².
        c.ramp_to(0.0, 1.0);
        let mut t = 0.0;
        let mut n = 0;
        while !c.stopped() {
            t += c.advance(dt);
            n += 1;
        }
        assert!((495..=505).contains(&n), "{n}");
        assert!((t - 0.25).abs() < 2e-3, "run time while stopping: {t}");
        assert_eq!(c.advance(dt), 0.0);
        c.ramp_to(1.0, 0.0);
        for _ in 0..50 {
            c.advance(dt);
        }
        assert_eq!(c.advance(dt), dt);
    }
}
