//! The rigs' safety limits, in one place: the live loop trips on them while a run moves
//! (`live::Limits::for_rig`) and [`crate::rig::Kinematics::plan`] checks every planned
//! trajectory against them before a run starts, so that a plan the loop would fault on is
//! refused with a sentence instead of tripping half a second in.
//!
//! SI units: rad, rad/s, s.

use crate::rig::{Kinematics, RigKind};

/// Joint range of MaPaMan-I's cranks around their home angle, rad (±45°).
pub const MAPAMAN_JOINT_SPAN: f64 = 45.0 * std::f64::consts::PI / 180.0;
/// Joint range of the 3-RRR's actuated joints around their home angle, rad (±90°).
pub const RRR3_JOINT_SPAN: f64 = 90.0 * std::f64::consts::PI / 180.0;
/// Joint rate limit (link side), rad/s, both rigs.
pub const JOINT_RATE: f64 = 3.0;
/// Following-error limit between the desired joint and the link-side reading, rad (5°).
pub const FOLLOWING_ERROR: f64 = 5.0 * std::f64::consts::PI / 180.0;
/// Largest plausible change of a motor reading in one tick, rad.
pub const READING_JUMP: f64 = 0.1;
/// Watchdog: longest time without a fresh sensor frame, s.
pub const WATCHDOG_S: f64 = 0.05;

/// The joint span of a rig around home, rad.
pub fn joint_span(kind: RigKind) -> f64 {
    match kind {
        RigKind::Mapaman => MAPAMAN_JOINT_SPAN,
        RigKind::Rrr3 => RRR3_JOINT_SPAN,
    }
}

/// The joint ranges of a rig, rad: `(low, high)` per joint, the span around the nominal home
/// joints.
pub fn joint_ranges(kind: RigKind) -> [(f64, f64); 3] {
    let k = Kinematics::nominal(kind);
    let home = k.ik(k.home()).unwrap_or([0.0; 3]);
    let span = joint_span(kind);
    home.map(|h| (h - span, h + span))
}

/// How a planned trajectory's following error is estimated before it runs (see
/// [`FollowingEstimate::error`]). The constants come from the inner loop every strategy
/// shares (inner PD K_p = 70 V/rad, K_d = 0.10 V·s/rad, MODELS.md §4.2) and from what the
/// simulated rigs show on the live loop; the estimate is above the largest following error
/// seen for the default step, bicycle8, the circles and the sines under every strategy
/// (ARCHITECTURE.md, "Plan checks").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FollowingEstimate {
    /// Velocity lag, s: the inner loop's ramp error per unit rate, the motor's back-EMF
    /// damping (≈ 1.09 N·m·s/rad at the output) over the loop's stiffness K_p·k_V
    /// (70 V/rad × 0.496 N·m/V ≈ 34.7 N·m/rad): 0.031 s.
    pub lag_s: f64,
    /// Acceleration lag, s²: the equivalent inertia (≈ 9.8e-3 kg·m², MODELS.md §4.2) over the
    /// same stiffness: 2.8e-4 s².
    pub lag_s2: f64,
    /// Error present even at rest, rad. MaPaMan-I: half the 1° backlash plus the gravity
    /// droop through the inner loop (0.78 N·m / 34.7 N·m/rad ≈ 1.3°), about 2° under the
    /// single loop; 2.5° with a margin. 3-RRR: the dual loop's integral correction of the
    /// mechanism errors, which the loop's check (motor encoder against the desired joint)
    /// sees, up to 2.7° on the 80 mm circle at 42 mm/s; 3°.
    pub at_rest: f64,
}

impl FollowingEstimate {
    /// The estimate for a rig.
    pub fn for_rig(kind: RigKind) -> FollowingEstimate {
        FollowingEstimate {
            lag_s: 0.031,
            lag_s2: 2.8e-4,
            at_rest: match kind {
                RigKind::Mapaman => 2.5f64.to_radians(),
                RigKind::Rrr3 => 3f64.to_radians(),
            },
        }
    }

    /// Estimated following error of a joint moving at `rate` (rad/s) with `accel` (rad/s²):
    /// `at_rest + lag_s·|rate| + lag_s2·|accel|`, rad.
    pub fn error(&self, rate: f64, accel: f64) -> f64 {
        self.at_rest + self.lag_s * rate.abs() + self.lag_s2 * accel.abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Until the live loop takes its limits from here, the two must agree.
    #[test]
    fn the_live_loop_uses_the_same_limits() {
        for kind in RigKind::ALL {
            let live = crate::live::Limits::for_rig(kind);
            assert_eq!(live.joint, joint_ranges(kind), "{kind:?}");
            assert_eq!(live.rate, JOINT_RATE);
            assert_eq!(live.following, FOLLOWING_ERROR);
            assert_eq!(live.jump, READING_JUMP);
            assert_eq!(live.watchdog_s, WATCHDOG_S);
        }
    }

    #[test]
    fn the_estimate_grows_with_rate_and_acceleration() {
        let e = FollowingEstimate::for_rig(RigKind::Mapaman);
        assert_eq!(e.error(0.0, 0.0), e.at_rest);
        assert!((e.error(-1.0, 0.0) - (e.at_rest + 0.031)).abs() < 1e-15);
        assert!((e.error(0.0, 10.0) - (e.at_rest + 2.8e-3)).abs() < 1e-15);
        // The default step on MaPaMan-I: about 0.6 rad/s and 6 rad/s² at its worst.
        assert!(e.error(0.6, 6.0) < FOLLOWING_ERROR);
        // The sharp step of one sample: far beyond.
        assert!(e.error(4.7, 9000.0) > FOLLOWING_ERROR);
    }
}
