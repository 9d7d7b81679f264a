//! `GET`/`POST`/`DELETE /api/faults`: the injected faults still in force.

use serde::Serialize;
use serde_json::{Map, Value};
use utoipa::ToSchema;

/// The injected faults still in force, with the rig time they are listed at.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"rig_time_s": 12.5, "faults": [{"fault": "stuck", "sensor": "rocker",
    "joint": 1, "at_s": 0.5, "duration_s": 1.0, "from_rig_s": 13.0, "until_rig_s": 14.0}]}))]
pub struct FaultListing {
    /// Rig time now, s.
    pub rig_time_s: f64,
    /// The faults, oldest first.
    pub faults: Vec<InjectedFault>,
}

/// An injected fault: the request as it was given (`fault`, `sensor`, `joint`, times and the
/// kind's parameters), with the rig times it is in force.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct InjectedFault {
    /// The request's members, as given.
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub request: Map<String, Value>,
    /// Rig time it starts, s.
    pub from_rig_s: f64,
    /// Rig time it ends, s (null: until cleared).
    pub until_rig_s: Option<f64>,
}
