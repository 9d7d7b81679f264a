//! Recordings of live runs (`GET /api/recordings`).

use serde::Serialize;
use utoipa::ToSchema;

/// A stored recording of a live run.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"run_id": 3, "created": "2026-12-16T20:00:00Z", "trajectory": "step",
    "bytes": 181234, "url": "/api/runs/3/recording.mcap"}))]
pub struct RecordingDoc {
    /// The run's id.
    pub run_id: u64,
    /// When it was stored (RFC 3339).
    pub created: String,
    /// The run's trajectory.
    pub trajectory: String,
    /// Size of the MCAP file, bytes.
    pub bytes: u64,
    /// Who started the run (`null`: a console without people).
    pub by: Option<String>,
    /// Where to download it.
    pub url: String,
}

/// The stored recordings, newest first.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RecordingList {
    /// The recordings.
    pub recordings: Vec<RecordingDoc>,
    /// The run being recorded now, if any.
    pub recording_now: Option<u64>,
    /// How many recordings the store keeps (`"record": true` beyond it is a 409).
    pub max_recordings: usize,
}

/// `DELETE /api/runs/{run}/recording`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct RecordingDeleted {
    /// The run.
    pub run_id: u64,
    /// Always true.
    pub deleted: bool,
}
