//! The lab console's core: rig kinematics, simulated plants with backlash and realistic
//! sensors, the papers' control strategies, and the trial runner.
//!
//! Architecture invariant: this crate knows nothing of HTTP, JSON or tokio. It speaks SI units
//! (rad, m, s); edge units are the callers' business (see `trajectories::Unit`).

#![warn(missing_docs)]

pub mod backlash;
pub mod envelope;
pub mod ethercat;
pub mod experiment;
pub mod frequency;
pub mod guarded;
pub mod identify;
pub mod live;
pub mod mapaman;
pub mod math;
pub mod params;
pub mod plant;
pub mod presets;
pub mod reference;
pub mod rig;
pub mod rrr3;
pub mod sensors;
pub mod spec;
pub mod step;
pub mod strategy;
pub mod trial;
pub mod tune;

/// Why a pose or a path is refused by a rig's kinematics.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum KinError {
    /// A coordinate is NaN or infinite.
    #[error("a coordinate is not a finite number")]
    NonFinite,
    /// No real solution: a leg cannot reach.
    #[error("leg {leg} cannot reach the pose")]
    Unreachable {
        /// 1-based leg number.
        leg: usize,
    },
    /// Too close to a singularity (`leg` 0 when the whole mechanism is concerned).
    #[error("{what} (leg {leg})")]
    NearSingular {
        /// 1-based leg number, or 0 for the whole mechanism.
        leg: usize,
        /// What is near-singular.
        what: &'static str,
    },
    /// A joint would leave its range.
    #[error("crank of leg {leg} would reach {value_deg:.1}°, beyond its ±{limit_deg:.0}° range")]
    JointLimit {
        /// 1-based leg number.
        leg: usize,
        /// The angle it would reach, degrees.
        value_deg: f64,
        /// Its limit, degrees.
        limit_deg: f64,
    },
    /// Newton's method did not converge.
    #[error("forward kinematics did not converge")]
    NoConvergence,
}
