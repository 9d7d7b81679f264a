//! `GET`/`POST /api/trajectories` and `GET /api/trajectories/{name}`.

use serde::Serialize;
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// Built-in and uploaded trajectories.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct TrajectoryList {
    /// The built-ins of the rig first, then the uploads by name.
    pub trajectories: Vec<TrajectorySummary>,
}

/// A trajectory of the list.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct TrajectorySummary {
    /// Its name (a built-in's is a spec: `circle:radius_mm=80,speed_mm_s=21`).
    pub name: String,
    /// Whether it is built in.
    pub builtin: bool,
    /// Duration, s.
    pub duration_s: f64,
    /// A built-in's description.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    /// An upload's source: `spec` or `csv`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub source: Option<&'static str>,
}

/// A trajectory with a preview of at most 1000 points per axis (edge units).
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"name": "step", "builtin": true, "source": "spec", "duration_s": 4.6,
    "measure_s": [0.0, 4.6], "preview": {"t_s": [0.0, 0.005], "roll_deg": [0.0, 0.0]}}))]
pub struct TrajectoryDoc {
    /// Its name or spec.
    pub name: String,
    /// Whether it is built in (or a spec), rather than an upload.
    pub builtin: bool,
    /// `spec` or `csv`.
    pub source: &'static str,
    /// Duration, s.
    pub duration_s: f64,
    /// The window the metrics are measured over, s: [start, end].
    pub measure_s: [f64; 2],
    /// `t_s` and each task axis by name: equal-length columns (null: not a number).
    pub preview: BTreeMap<&'static str, Vec<Option<f64>>>,
}
