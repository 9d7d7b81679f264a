//! `GET`/`PUT /api/gains` and `GET`/`PUT /api/strategy`.

use super::Strategy;
use serde::Serialize;
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// The gains of every strategy of the rig, with their units and ranges.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"active": "dual",
    "gains": {"single": {"kp": 70.0, "kd": 1.0}, "dual": {"kp": 70.0, "kd": 1.0, "kpo": 0.5, "kdo": 0.0}},
    "schema": {"dual": {"kpo": {"unit": "1", "min": 0.0, "max": 5.0, "doc": "outer-loop proportional gain", "default": 0.5}}}}))]
pub struct GainsDoc {
    /// The active strategy.
    pub active: Option<Strategy>,
    /// Values by strategy name, then gain name (null: a value that is not a number).
    pub gains: BTreeMap<&'static str, BTreeMap<&'static str, Option<f64>>>,
    /// Unit, accepted range and meaning of each gain, by strategy name, then gain name.
    pub schema: BTreeMap<&'static str, BTreeMap<&'static str, GainRange>>,
}

/// A gain's unit, accepted range and meaning.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct GainRange {
    /// Unit as text.
    pub unit: &'static str,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
    /// What it is.
    pub doc: &'static str,
    /// The rig's default value (what `gains-diff` on the dashboard compares against).
    pub default: Option<f64>,
}

/// The active strategy and the rig's strategies.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"strategy": "dual", "available": ["single", "dual", "double-dual"]}))]
pub struct StrategyDoc {
    /// The active strategy.
    pub strategy: Option<Strategy>,
    /// Every strategy of the rig, simplest first.
    pub available: Vec<Strategy>,
}
