//! Backlash estimates (`GET /api/identify/backlash`, `labconsole identify --backlash --json`).

use controller::backlash::JointEstimate;
use serde::{Deserialize, Serialize};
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

/// A response at one frequency: magnitude and phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Bode {
    /// Magnitude, dB (of rad/V for a plant, of 1 for a loop).
    pub mag_db: Option<f64>,
    /// Phase, degrees, unwrapped along the lines.
    pub phase_deg: Option<f64>,
    /// One standard uncertainty of the magnitude, dB.
    pub sigma_db: Option<f64>,
}

/// One line of a frequency response.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrequencyPoint {
    /// Frequency, Hz.
    pub f_hz: f64,
    /// Coherence of the motor encoder with the excitation, 0..1.
    pub coherence: Option<f64>,
    /// Coherence of the link-side encoder with the excitation, 0..1.
    pub link_coherence: Option<f64>,
    /// The plant seen by the motor encoder (rad/V).
    pub motor: Bode,
    /// The plant seen by the link-side encoder: the rocker, or the tablet's joint (rad/V).
    pub link: Bode,
    /// The open loop at the joint's voltage, from the known controller.
    pub open_loop: Bode,
    /// The closed loop, target offset to motor encoder.
    pub closed_loop: Bode,
}

/// Margins (predicted or measured).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct MarginsDoc {
    /// Closed-loop bandwidth (−3 dB, motor encoder), Hz (null: above the band).
    pub bandwidth_hz: Option<f64>,
    /// Phase margin, degrees (null: no gain crossover in the band).
    pub phase_margin_deg: Option<f64>,
    /// Gain margin, dB (null: the phase stays above −180° in the band).
    pub gain_margin_db: Option<f64>,
    /// Peak sensitivity |1/(1 + L)|, dB.
    pub peak_sensitivity_db: Option<f64>,
    /// The gain crossover, Hz.
    pub crossover_hz: Option<f64>,
}

/// Gains for a margin target, with the margins they are predicted to give.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SuggestedGains {
    /// The target's name (`optimal`, `moderate`, `soft`, `softest`).
    pub target: String,
    /// Its phase margin, degrees.
    pub target_phase_margin_deg: f64,
    /// Its gain margin, dB.
    pub target_gain_margin_db: f64,
    /// The strategy's gains to set (`PUT /api/gains {STRATEGY: gains}`), by name.
    #[schema(value_type = std::collections::BTreeMap<String, f64>)]
    pub gains: indexmap::IndexMap<String, f64>,
    /// What the measured plant predicts with them.
    pub predicted: MarginsDoc,
}

/// A frequency response of one joint (`identify --frequency --json`, a job's `result`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FrequencyDoc {
    /// The rig.
    pub rig: String,
    /// The strategy under test.
    pub strategy: String,
    /// The joint, from 1.
    pub joint: usize,
    /// `sim` (the twin) or `rig` (the live rig).
    pub on: String,
    /// The excitation (`chirp`, `prbs`, `multisine`) and its band and window.
    pub excitation: String,
    /// Lowest frequency, Hz.
    pub f_min_hz: f64,
    /// Highest frequency, Hz.
    pub f_max_hz: f64,
    /// The travel window, degrees.
    pub amplitude_deg: f64,
    /// Rig time the excitation took, s.
    pub rig_time_s: f64,
    /// Closed-loop bandwidth, Hz.
    pub bandwidth_hz: Option<f64>,
    /// Phase margin, degrees.
    pub phase_margin_deg: Option<f64>,
    /// Gain margin, dB.
    pub gain_margin_db: Option<f64>,
    /// Peak sensitivity, dB.
    pub peak_sensitivity_db: Option<f64>,
    /// The gain crossover, Hz.
    pub crossover_hz: Option<f64>,
    /// One standard uncertainty of each of the four, same units.
    #[schema(value_type = std::collections::BTreeMap<String, Option<f64>>)]
    pub uncertainty: indexmap::IndexMap<String, Option<f64>>,
    /// The gains under test, by name.
    #[schema(value_type = std::collections::BTreeMap<String, f64>)]
    pub gains: indexmap::IndexMap<String, f64>,
    /// Gains for the margin target (null: see `no_suggestion`).
    pub suggested_gains: Option<SuggestedGains>,
    /// Why there are no suggested gains, when there are none (no crossover, too uncertain, none
    /// in range).
    pub no_suggestion: Option<String>,
    /// The responses, line by line.
    pub points: Vec<FrequencyPoint>,
}

/// `POST /api/identify/frequency`: what to measure (every field but `joint` has a default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FrequencyRequest {
    /// The joint, 1 to 3.
    pub joint: usize,
    /// The strategy under test (default: the active one), with its live gains.
    #[serde(default)]
    pub strategy: Option<String>,
    /// `sim` (the twin, the default). `rig` is refused for now (see docs/API.md).
    #[serde(default)]
    pub on: Option<String>,
    /// `multisine` (default), `chirp` or `prbs`.
    #[serde(default)]
    pub excitation: Option<String>,
    /// Lowest frequency, Hz (default 1).
    #[serde(default)]
    pub f_min_hz: Option<f64>,
    /// Highest frequency, Hz (default 300, at most a third of the loop rate).
    #[serde(default)]
    pub f_max_hz: Option<f64>,
    /// The travel window, degrees (default 1, 0.05 to 5).
    #[serde(default)]
    pub amplitude_deg: Option<f64>,
    /// The margin target of the suggested gains (default `optimal`).
    #[serde(default)]
    pub margins: Option<String>,
}

/// A frequency-response job.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct FrequencyJob {
    /// Its id.
    pub id: i64,
    /// `queued`, `running`, `done`, `failed`, `cancelled` or `aborted`.
    pub state: String,
    /// 0 to 1.
    pub progress: f64,
    /// The response when done.
    pub result: Option<FrequencyDoc>,
    /// Why it failed.
    pub error: Option<String>,
}
