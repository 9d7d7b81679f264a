//! The wire types: every document the REST API answers with and every WebSocket frame, as
//! structs deriving `Serialize` and `utoipa::ToSchema`, so that the OpenAPI document, the
//! handlers and the frames cannot disagree. One file per resource; handlers build these
//! instead of `json!`. The JSON field names are the public interface (docs/API.md): the
//! dashboard (`web/`), the tests and `examples/` read them.
//!
//! Numbers that can be NaN (a channel the rig does not have, a gain a strategy lacks) are
//! `Option<f64>` built with [`num`]: `null` on the wire and nullable in the schema.
//!
//! Imports go one way: handlers and the hub use `wire`; `wire` uses only `controller`'s plain
//! types (and [`crate::doc::channels`] for the channel table).

pub mod faults;
pub mod frames;
pub mod gains;
pub mod identify;
pub mod names;
pub mod people;
pub mod recordings;
pub mod rig;
pub mod status;
pub mod trajectories;
pub mod trials;
pub mod tunes;

pub use faults::{FaultListing, InjectedFault};
pub use frames::{Frame, Hello, RunEvent, TelemetryBatch};
pub use gains::{GainRange, GainsDoc, StrategyDoc};
pub use identify::{BacklashJoint, BacklashReport};
pub use names::{Source, State, Strategy, TrialState};
pub use recordings::{RecordingDeleted, RecordingDoc, RecordingList};
pub use rig::{Axis, ChannelInfo, Geometry, PlantParam, Rig, Sources};
pub use status::{
    Auth, Health, LoopStats, OpenApiDocument, Percentiles, Realtime, RunStarted, Status,
};
pub use trajectories::{TrajectoryDoc, TrajectoryList, TrajectorySummary};
pub use trials::{
    GainsFrom, RunDoc, RunPage, RunSummary, SamplesDoc, Stat, StrategyResult, TrialDeleted,
    TrialDoc, TrialOn, TrialPage, TrialQueued, TrialRequest, TrialResult,
};

/// A finite number rounded to 6 decimals (documents stay stable and readable); `None`
/// (`null`) for NaN and the infinities, which JSON cannot carry.
pub fn num(v: f64) -> Option<f64> {
    v.is_finite().then(|| (v * 1e6).round() / 1e6)
}
