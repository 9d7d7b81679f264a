//! The trial documents: the stored request, the result, a trial as listed and as fetched,
//! a page of trials, and one repeat's decimated series.
//!
//! Requests and results are stored as JSON text and read back through these same types
//! (`Deserialize` too), so what the API answers is what the schema says. Members that older
//! consoles did not store are optional.

use super::{Strategy, TrialState};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// Values by strategy, then gain name (edge units).
pub type GainValues = BTreeMap<String, BTreeMap<String, f64>>;

/// Where a trial runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TrialOn {
    /// Fresh simulated plants, faster than real time.
    Sim,
    /// The live rig, in real time.
    Rig,
}

/// The gains a trial starts from (`POST /api/trials`' `gains`, stored as the request's
/// `gains_from`): `"live"`, `"defaults"`, or `{STRATEGY: {GAIN: value}}` over the defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum GainsFrom {
    /// `live` or `defaults`.
    Named(NamedGains),
    /// `{STRATEGY: {GAIN: value}}` over the defaults.
    Values(GainValues),
}

/// A named gain set.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum NamedGains {
    /// What the console runs now.
    Live,
    /// The rig's default gains.
    Defaults,
}

/// A trial's request as stored: what was asked, and what was actually used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrialRequest {
    /// The rig.
    pub rig: Option<String>,
    /// Control rate, Hz.
    pub rate_hz: Option<f64>,
    /// The trajectory: a spec or an upload's name.
    pub trajectory: String,
    /// The strategies, in the order they run.
    pub strategies: Vec<Strategy>,
    /// Runs per strategy.
    pub repeats: u32,
    /// Base seed.
    pub seed: u64,
    /// Whether every strategy saw the same sensor draws.
    pub paired: Option<bool>,
    /// The plant preset the overrides applied to (absent: stored before presets, `ideal`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Plant parameter and `STRATEGY.GAIN` overrides.
    #[serde(default)]
    pub overrides: BTreeMap<String, f64>,
    /// Where it runs.
    pub on: TrialOn,
    /// Stored sample rate, Hz.
    pub sample_hz: f64,
    /// Where the gains came from.
    pub gains_from: Option<GainsFrom>,
    /// The effective gains of every strategy run.
    pub gains: Option<GainValues>,
    /// Every plant parameter, overrides applied (null where a value is not a number).
    pub plant: Option<BTreeMap<String, Option<f64>>>,
    /// The console's version: crate version and git commit.
    pub version: Option<String>,
}

/// Max and RMS of an error, in the channel's edge unit (or in percent for improvements).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Stat {
    /// Largest absolute value.
    pub max: Option<f64>,
    /// Root mean square.
    pub rms: Option<f64>,
}

/// By error source (`computed`, `imu`, `tablet`, `truth`), then channel (`roll_deg`), in
/// that order: the rig's sources, then its axes in the rig's order (`roll_deg`, `pitch_deg`,
/// `heave_mm`; `x_mm`, `y_mm`), as the papers' tables list them. Read back in the order
/// written (an `IndexMap`), so a stored result keeps it too.
pub type MetricsDoc = indexmap::IndexMap<String, indexmap::IndexMap<String, Stat>>;

/// One strategy's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StrategyResult {
    /// Metrics averaged over the repeats.
    #[schema(value_type = BTreeMap<String, BTreeMap<String, Stat>>)]
    pub metrics: MetricsDoc,
    /// Improvement over the single loop, percent (positive: smaller error); absent without a
    /// single-loop run.
    #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, Stat>>>)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub improvement_pct: Option<MetricsDoc>,
    /// The papers' values for the same cells, when the trial is one of the papers' experiments
    /// (MaPaMan-I's 126 s bicycle ride; the 3-RRR's four circles); absent otherwise.
    #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, Stat>>>)]
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub paper: Option<MetricsDoc>,
    /// Simulated (or ridden) time over all repeats, s.
    pub simulated_s: f64,
    /// Wall-clock time, s.
    pub wall_s: f64,
    /// Simulated over wall-clock time.
    pub realtime_factor: f64,
}

/// A finished trial's result (the `compare --json` document, and where it ran).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TrialResult {
    /// The rig.
    pub rig: String,
    /// The trajectory's name.
    pub trajectory: String,
    /// Runs per strategy.
    pub repeats: u32,
    /// Base seed.
    pub seed: u64,
    /// Whether every strategy saw the same sensor draws.
    pub paired: Option<bool>,
    /// The plant preset (absent: stored before presets, `ideal`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub preset: Option<String>,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Where it ran (a trial's result; absent from the CLI's documents).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub on: Option<TrialOn>,
    /// By strategy, in the papers' order (`single`, `dual`, `double-dual`).
    #[schema(value_type = BTreeMap<String, StrategyResult>)]
    pub strategies: indexmap::IndexMap<String, StrategyResult>,
}

/// A committed repeat.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RunDoc {
    /// Its strategy.
    pub strategy: String,
    /// 0-based repeat.
    pub repeat: u32,
    /// Samples stored.
    pub samples: u64,
    /// Bytes its stored series takes.
    pub stored_bytes: u64,
    /// Its metrics (none for repeats converted from a first-release store).
    #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, Stat>>>)]
    pub metrics: Option<MetricsDoc>,
    /// A step trajectory's response, by error source then axis (only for `step` trials):
    /// computed from the repeat's samples by `controller::step`.
    #[serde(skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, StepDoc>>>)]
    pub step: Option<BTreeMap<String, BTreeMap<String, StepDoc>>>,
}

/// A step's response on one axis (edge units: the axis' degrees or millimetres, seconds).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct StepDoc {
    /// The step: target minus start.
    pub amplitude: Option<f64>,
    /// 10 % to 90 % rise time, s (null: never reached 90 %).
    pub rise_s: Option<f64>,
    /// Largest excursion beyond the target, % of the step.
    pub overshoot_pct: Option<f64>,
    /// Time from the step's start until it stays within 2 % of the step, s (null: not within
    /// the hold).
    pub settling_s: Option<f64>,
    /// The response at the end of the hold (the mean of its last tenth), in the axis' unit.
    pub final_value: Option<f64>,
    /// Target minus final value (desired − measured), in the axis' unit.
    pub steady_state_error: Option<f64>,
    /// The furthest the response got towards the target, % of the step.
    pub peak_pct: Option<f64>,
    /// Why there is no rise time, when there is none (the response never reached 90 % of the
    /// step: how far it got and where it ended); null when it did.
    pub reason: Option<String>,
}

/// A trial.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialDoc {
    /// Its id.
    pub id: i64,
    /// When it was queued (RFC 3339).
    pub created: String,
    /// Its state.
    pub state: TrialState,
    /// Committed repeats over all, 0..1.
    pub progress: f64,
    /// Repeats committed so far, over all strategies.
    pub completed_repeats: u32,
    /// The request as stored (null if it cannot be read).
    pub request: Option<TrialRequest>,
    /// The result, once done.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub result: Option<TrialResult>,
    /// Why it failed, was aborted or cancelled.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The rig it ran on (`null`: a trial from before this was kept).
    pub rig: Option<String>,
    /// Who asked for it (`null`: a console without people, or a trial from before them).
    pub by: Option<String>,
    /// Every committed repeat (in `GET /api/trials/{id}` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub runs: Option<Vec<RunDoc>>,
    /// Bytes its stored series take (in `GET /api/trials/{id}` only).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stored_bytes: Option<u64>,
}

/// `POST /api/trials`: queued.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialQueued {
    /// Its id.
    pub id: i64,
    /// `queued`.
    pub state: TrialState,
    /// The request as stored.
    pub request: TrialRequest,
}

/// A page of trials, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialPage {
    /// The trials (without their results and runs).
    pub trials: Vec<TrialDoc>,
    /// The `before` of the next page; null on the last.
    pub next: Option<i64>,
}

/// `DELETE /api/trials/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct TrialDeleted {
    /// The trial deleted.
    pub deleted: i64,
}

/// One repeat's series in columns, decimated for plots.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct SamplesDoc {
    /// The trial.
    pub id: i64,
    /// The strategy.
    pub strategy: String,
    /// 0-based repeat.
    pub repeat: u32,
    /// The repeat's full length, samples.
    pub samples: usize,
    /// Points per channel here.
    pub points: usize,
    /// Whether the series was decimated (min and max per bucket).
    pub decimated: bool,
    /// Run time of each point, s.
    pub t_s: Vec<Option<f64>>,
    /// By channel name: one value per point (null where there was no value).
    pub channels: BTreeMap<String, Vec<Option<f64>>>,
}

/// A live run's result: `GET /api/runs/{run}`, an item of `GET /api/runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunSummary {
    /// The run's id (as in `run` frames and the status).
    pub id: u64,
    /// Its trajectory's name.
    pub trajectory: Option<String>,
    /// The strategy it ran.
    pub strategy: String,
    /// `completed`, `stopped` or `fault`.
    pub outcome: String,
    /// The fault's sentence when it ended in one.
    pub fault: Option<String>,
    /// When it started and ended (RFC 3339).
    pub started: Option<String>,
    /// When it ended.
    pub ended: String,
    /// Trajectory time reached, s.
    pub t_s: Option<f64>,
    /// Its metrics, as a trial's (`null`: it ended before a sample was measured).
    #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, Stat>>>)]
    pub metrics: Option<MetricsDoc>,
    /// A step run's response per source and axis (rise, overshoot, settling, final value,
    /// steady-state error; the reason when it never reached 90 %); null for other runs.
    pub step: Option<BTreeMap<String, BTreeMap<String, StepDoc>>>,
    /// Samples kept of the run (100 Hz at first; `samples.csv`, `plot.svg`), 0 when none.
    #[serde(default)]
    pub samples: usize,
    /// Its recording, when it was recorded (`"record": true`).
    pub recording: Option<String>,
}

/// `GET /api/runs`: a page of live runs, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct RunPage {
    /// The runs.
    pub runs: Vec<RunSummary>,
    /// The `before` of the next page; null on the last.
    pub next: Option<u64>,
}
