//! MCAP recordings: a stored trial's (`GET /api/trials/{id}/recording.mcap`, written from its
//! stored series as it is downloaded) and live runs' (`"record": true` on `POST /api/run`,
//! stored when the run ends; listed, downloaded and deleted here).

use super::samples::{broken, stream, ChunkWriter};
use super::ApiResult;
use crate::doc::wire::{RecordingDeleted, RecordingDoc, RecordingList};
use crate::error::{ApiError, Path};
use crate::service::recording::live::Recorder;
use crate::service::state::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use controller::rig::Strategy;
use std::collections::BTreeMap;

const MCAP_TYPE: &str = "application/x-mcap";

fn mcap_response(body: axum::body::Body, name: String) -> Response {
    (
        [
            (header::CONTENT_TYPE, MCAP_TYPE.to_string()),
            (
                header::CONTENT_DISPOSITION,
                format!("attachment; filename=\"{name}\""),
            ),
        ],
        body,
    )
        .into_response()
}

#[utoipa::path(get, path = "/api/trials/{id}/recording.mcap", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "Every committed repeat as MCAP (JSON messages with jsonschema schemas: `/labconsole/STRATEGY/REPEAT/task|joints|controller`, `/labconsole/events`; the request, gains, plant parameters and metrics as metadata), streamed", content_type = "application/x-mcap", body = Vec<u8>),
              (status = 404, description = "No such trial", body = Object)))]
/// A trial's recording as MCAP, for Foxglove, Lichtblick and PlotJuggler; streamed.
pub async fn trial_recording(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let row = s
        .store
        .call(move |st| st.trial(id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))?;
    super::trials::this_rigs(&s, id, &row.request)?;
    let kind = s.kind();
    let body = stream(move |tx| {
        let out = ChunkWriter {
            tx: tx.clone(),
            buf: Vec::new(),
        };
        match crate::service::recording::trial::write_trial(&s.store, kind, &row, out) {
            Ok(mut out) => {
                let _ = std::io::Write::flush(&mut out);
            }
            Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
            Err(e) => {
                let _ = tx.blocking_send(broken(e));
            }
        }
    });
    Ok(mcap_response(body, format!("trial-{id}.mcap")))
}

/// 409 when the store holds as many recordings as it keeps.
pub(crate) async fn room_for_one(s: &AppState) -> ApiResult<()> {
    let max = s.cfg.limits.max_recordings;
    if s.store.call(|st| st.recordings()).await?.len() >= max {
        return Err(ApiError::conflict(
            "too_many_recordings",
            format!(
                "the store keeps {max} recordings; delete one (DELETE /api/runs/{{run_id}}/recording) to record another run"
            ),
        ));
    }
    Ok(())
}

/// A recorder for run `id`, with the run's context as metadata: the run, the gains of every
/// strategy, the plant's parameters (the in-process plant's; a remote rig's are its own).
pub(crate) fn recorder(
    s: &AppState,
    id: u64,
    trajectory: &str,
    strategy: Option<Strategy>,
    by: Option<&str>,
) -> ApiResult<Recorder> {
    let kind = s.kind();
    let strategy = strategy
        .or_else(|| s.live.status().map(|st| st.strategy))
        .map_or("", |st| st.name());
    let mut run = BTreeMap::from([
        ("run_id".to_string(), id.to_string()),
        ("rig".to_string(), kind.name().to_string()),
        ("plant".to_string(), s.live.plant().to_string()),
        ("trajectory".to_string(), trajectory.to_string()),
        ("strategy".to_string(), strategy.to_string()),
        ("rate_hz".to_string(), s.cfg.rate_hz.to_string()),
        ("version".to_string(), crate::VERSION.to_string()),
    ]);
    if let Some(by) = by {
        run.insert("by".to_string(), by.to_string());
    }
    let gains = s.console.gains();
    let all: Vec<_> = kind
        .strategies()
        .iter()
        .map(|st| (*st, gains[*st]))
        .collect();
    let gains = super::trials::gains_map(kind, &all)
        .into_iter()
        .map(|(k, v)| (k, serde_json::to_string(&v).unwrap_or_default()))
        .collect();
    let mut meta = vec![("labconsole.run", run), ("labconsole.gains", gains)];
    if s.live.plant() == "sim" {
        let params = s.cfg.params;
        let plant = super::trials::plant_map(&params)
            .into_iter()
            .map(|(k, v)| (k, v.map_or("null".into(), |x| x.to_string())))
            .collect();
        meta.push(("labconsole.plant", plant));
    }
    s.recordings
        .start(id, trajectory.to_string(), meta)
        .map_err(|e| ApiError::internal(format!("the recorder thread did not start: {e}")))
}

/// Drops the recorder of a run that did not start.
pub(crate) fn drop_recorder(s: &AppState, id: u64) {
    s.recordings.discard(id);
}

#[utoipa::path(get, path = "/api/runs/{run}/recording.mcap", params(("run" = u64, Path, description = "Live run id (a run id: `run_id` of POST /api/run)")),
    responses((status = 200, description = "The run's recording as MCAP (`/labconsole/task|joints|controller|status|events`, log time = rig time; the run, gains and plant parameters as metadata)", content_type = "application/x-mcap", body = Vec<u8>),
              (status = 404, description = "The run was not recorded, or its recording was deleted", body = Object),
              (status = 409, description = "The run is still being recorded (`recording_in_progress`)", body = Object)))]
/// A live run's recording.
pub async fn run_recording(
    State(s): State<AppState>,
    Path(run_id): Path<u64>,
) -> ApiResult<Response> {
    let blob = match s.store.recording_stream(run_id).await? {
        Some(b) => b,
        None if s.recordings.writing(run_id) => {
            return Err(ApiError::conflict(
                "recording_in_progress",
                format!("run {run_id} is still being recorded; its file is ready when it ends"),
            ))
        }
        None => {
            return Err(ApiError::not_found(format!(
            "no recording of run {run_id} (runs are recorded when started with \"record\": true)"
        )))
        }
    };
    // Streamed from the store a chunk at a time (a recording can be hundreds of MB); a
    // recording deleted meanwhile cuts the transfer, which its length header shows as short.
    let mut r = mcap_response(
        axum::body::Body::from_stream(blob.chunks),
        format!("run-{run_id}.mcap"),
    );
    r.headers_mut()
        .insert(header::CONTENT_LENGTH, blob.len.into());
    Ok(r)
}

#[utoipa::path(get, path = "/api/recordings",
    responses((status = 200, description = "The stored recordings of live runs, newest first", body = RecordingList)))]
/// The stored recordings.
pub async fn list_recordings(State(s): State<AppState>) -> ApiResult<axum::Json<RecordingList>> {
    let recordings = s
        .store
        .call(|st| st.recordings())
        .await?
        .into_iter()
        .map(|r| RecordingDoc {
            url: format!("/api/runs/{}/recording.mcap", r.run_id),
            run_id: r.run_id,
            created: r.created,
            trajectory: r.trajectory,
            bytes: r.bytes,
            by: r.by,
        })
        .collect();
    Ok(axum::Json(RecordingList {
        recordings,
        recording_now: s.recordings.current_run(),
        max_recordings: s.cfg.limits.max_recordings,
    }))
}

#[utoipa::path(delete, path = "/api/runs/{run}/recording", params(("run" = u64, Path, description = "Live run id (a run id: `run_id` of POST /api/run)")),
    responses((status = 200, description = "Deleted", body = RecordingDeleted),
              (status = 404, description = "No recording of that run", body = Object)))]
/// Deletes a live run's recording.
pub async fn delete_recording(
    State(s): State<AppState>,
    Path(run_id): Path<u64>,
) -> ApiResult<axum::Json<RecordingDeleted>> {
    if !s.store.call(move |st| st.delete_recording(run_id)).await? {
        return Err(ApiError::not_found(format!("no recording of run {run_id}")));
    }
    Ok(axum::Json(RecordingDeleted {
        run_id,
        deleted: true,
    }))
}
