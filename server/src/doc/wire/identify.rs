//! Backlash estimates (`GET /api/identify/backlash`, `labconsole identify --backlash --json`).

use controller::backlash::JointEstimate;
use serde::Serialize;
use utoipa::ToSchema;

/// One joint's backlash, from its motor-side against its link-side encoder.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct BacklashJoint {
    /// Joint number, from 1.
    pub joint: u8,
    /// Backlash, degrees (`null` when not observable).
    pub backlash_deg: Option<f64>,
    /// Its uncertainty, one standard deviation, degrees (`null` when not observable).
    pub uncertainty_deg: Option<f64>,
    /// The hysteresis as measured, before the gear's elastic windup is taken out, degrees.
    pub lost_motion_deg: Option<f64>,
    /// Reversals that moved the gear's contact to the other flank (estimates combined).
    pub reversals: usize,
    /// Whether the series had enough of them (at least 2) for an estimate.
    pub observable: bool,
}

impl BacklashJoint {
    /// Joint `k` (from 0) of an estimate.
    pub fn of(k: usize, e: &JointEstimate) -> BacklashJoint {
        let deg = |v: f64| super::num((v.to_degrees() * 1e4).round() / 1e4);
        BacklashJoint {
            joint: k as u8 + 1,
            backlash_deg: deg(e.backlash),
            uncertainty_deg: deg(e.uncertainty),
            lost_motion_deg: deg(e.lost_motion),
            reversals: e.reversals,
            observable: e.observable(),
        }
    }
}

/// The backlash of each joint.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"source": "live run 3", "samples": 16001, "joints": [
    {"joint": 1, "backlash_deg": 1.006, "uncertainty_deg": 0.08, "lost_motion_deg": 1.157,
     "reversals": 8, "observable": true}]}))]
pub struct BacklashReport {
    /// What was analysed: `live run N`, `trial N`, or a file name.
    pub source: String,
    /// Samples used.
    pub samples: u64,
    /// Per joint.
    pub joints: Vec<BacklashJoint>,
}

impl BacklashReport {
    /// The report of an estimate.
    pub fn new(source: String, samples: u64, est: &[JointEstimate; 3]) -> BacklashReport {
        BacklashReport {
            source,
            samples,
            joints: est
                .iter()
                .enumerate()
                .map(|(k, e)| BacklashJoint::of(k, e))
                .collect(),
        }
    }
}
