//! The live run: `POST /api/run`, stop, pause, resume, the e-stop and reset. All but the start
//! answer with the status once the control loop shows the command's effect.

use super::{status_now, ApiResult};
use crate::doc::wire::{RunStarted, Status};
use crate::error::{ApiError, Json};
use crate::service::catalog::{resolve, TrajectoryRef};
use crate::service::state::AppState;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use controller::live::{Command, LiveRun, State as Loop};
use controller::rig::Plan;
use serde::Deserialize;
use utoipa::ToSchema;

/// `POST /api/run`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PostRun {
    /// A trajectory: an upload's name, or a spec as text or as an object.
    pub trajectory: TrajectoryRef,
    /// Switch to this strategy first.
    #[schema(value_type = Option<crate::doc::wire::Strategy>)]
    pub strategy: Option<String>,
    /// Record the run as an MCAP file (`GET /api/runs/{run}/recording.mcap` once it has
    /// ended; default false).
    pub record: Option<bool>,
}

fn require_idle(s: &AppState) -> ApiResult<()> {
    match s.live.status().map(|st| st.state) {
        Some(Loop::Idle) => Ok(()),
        Some(st) => Err(ApiError::conflict(
            "not_idle",
            format!(
                "the rig is {}; a run starts only when it is idle",
                st.name()
            ),
        )),
        None => Err(ApiError::conflict(
            "not_idle",
            "the rig has not reported yet",
        )),
    }
}

#[utoipa::path(post, path = "/api/run", request_body = PostRun,
    responses((status = 202, description = "The run starts on the next tick (after an approach move to its start)", body = RunStarted),
              (status = 404, description = "No trajectory of that name"),
              (status = 409, description = "The rig is not idle, or a trial runs on it (`not_idle`)"),
              (status = 422, description = "Unknown strategy, or an invalid or unreachable trajectory"),
              (status = 429, description = "Trajectory builds or the control thread's command queue are at their limit (`busy`)"),
              (status = 503, description = "The control thread did not answer (`control_busy`) or has stopped (`control_down`)")))]
/// Starts a live run.
pub async fn post_run(
    State(s): State<AppState>,
    caller: Option<axum::Extension<crate::service::people::Caller>>,
    Json(b): Json<PostRun>,
) -> ApiResult<Response> {
    let by = caller.and_then(|c| c.0.name().map(str::to_string));
    let strategy = b
        .strategy
        .as_deref()
        .map(|n| {
            s.kind()
                .strategy(n)
                .map_err(|e| ApiError::invalid("unknown_strategy", e))
        })
        .transpose()?;
    let (_, plan, name) = resolve(&s, &b.trajectory).await?;
    require_idle(&s)?;
    if s.trials.pending() > 0 && s.console.held_by_trial() {
        return Err(ApiError::conflict(
            "not_idle",
            "a trial is running on the rig",
        ));
    }
    // The control thread decides: the start carries its strategy (switched as the run starts),
    // and the answer waits for the thread's acceptance or refusal, so two concurrent starts
    // cannot both be accepted.
    let record = b.record.unwrap_or(false);
    if record {
        super::recordings::room_for_one(&s).await?;
    }
    let id = s.console.next_run_id();
    if record {
        let rec = super::recordings::recorder(&s, id, &name, strategy, by.as_deref())?;
        s.recordings.install(rec);
    }
    let run = LiveRun {
        id,
        plan: Plan::clone(&plan),
        strategy,
    };
    let Ok(rx) = s.console.start(run, name.clone()) else {
        super::recordings::drop_recorder(&s, id);
        return Err(ApiError::busy("the control thread's command queue is full"));
    };
    let answer = tokio::time::timeout(std::time::Duration::from_secs(2), rx).await;
    s.console.forget_start(id);
    match answer {
        Ok(Ok(None)) => {
            if let Some(st) = strategy {
                s.console.started_with(st);
            }
            let started = RunStarted {
                run_id: id,
                trajectory: name,
                recording: record.then(|| format!("/api/runs/{id}/recording.mcap")),
            };
            Ok((StatusCode::ACCEPTED, axum::Json(started)).into_response())
        }
        Ok(Ok(Some(why))) => Err({
            super::recordings::drop_recorder(&s, id);
            ApiError::conflict(
                "not_idle",
                format!("the control thread refused the run: {why}"),
            )
        }),
        _ => Err({
            super::recordings::drop_recorder(&s, id);
            ApiError::new(
                StatusCode::SERVICE_UNAVAILABLE,
                "control_busy",
                "the control thread did not answer the start within 2 s",
            )
        }),
    }
}

async fn command(s: &AppState, c: Command) -> ApiResult<axum::Json<Status>> {
    s.live
        .send(c)
        .map_err(|_| ApiError::busy("the control thread's command queue is full"))?;
    settled_status(s).await
}

/// The status once the control loop has published a snapshot taken after the command was sent
/// (snapshots come every 20 ticks), so the answer shows the command's effect; at most 200 ms.
async fn settled_status(s: &AppState) -> ApiResult<axum::Json<Status>> {
    let sent = s.live.status().map_or(0.0, |st| st.rig_time_s);
    for _ in 0..40 {
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        if s.live
            .status()
            .is_some_and(|st| st.rig_time_s > sent + 0.002)
        {
            break;
        }
    }
    status_now(s).map(axum::Json)
}

#[utoipa::path(post, path = "/api/run/stop", responses((status = 200, description = "Stopping; the status", body = Status), (status = 409, description = "No run (`not_running`)")))]
/// Stops the live run: it decelerates along its path and ends at standstill.
pub async fn run_stop(State(s): State<AppState>) -> ApiResult<axum::Json<Status>> {
    running(&s)?;
    command(&s, Command::Stop).await
}

#[utoipa::path(post, path = "/api/run/pause", responses((status = 200, description = "Paused; the status", body = Status), (status = 409, description = "Not running (`not_running`)")))]
/// Pauses the live run.
pub async fn run_pause(State(s): State<AppState>) -> ApiResult<axum::Json<Status>> {
    running(&s)?;
    command(&s, Command::Pause).await
}

#[utoipa::path(post, path = "/api/run/resume", responses((status = 200, description = "Resumed; the status", body = Status), (status = 409, description = "Not paused (`not_paused`)")))]
/// Resumes a paused run.
pub async fn run_resume(State(s): State<AppState>) -> ApiResult<axum::Json<Status>> {
    match s.live.status().map(|st| st.state) {
        Some(Loop::Paused) => command(&s, Command::Resume).await,
        _ => Err(ApiError::conflict("not_paused", "the run is not paused")),
    }
}

fn running(s: &AppState) -> ApiResult<()> {
    match s.live.status().map(|st| st.state) {
        Some(Loop::Running | Loop::Paused) => Ok(()),
        _ => Err(ApiError::conflict("not_running", "there is no run")),
    }
}

#[utoipa::path(post, path = "/api/estop", responses((status = 200, description = "E-stop latched (within two control ticks); the status. Open to viewers: anyone who sees danger may stop the rig, without the token and without the rate limit", body = Status)))]
/// Latches an emergency stop.
pub async fn estop(
    State(s): State<AppState>,
    caller: Option<axum::Extension<crate::service::people::Caller>>,
) -> ApiResult<axum::Json<Status>> {
    s.console.estop(caller.as_ref().and_then(|c| c.0.name()));
    settled_status(&s).await
}

/// `POST /api/reset`: which e-stops the sender has seen.
#[derive(Deserialize, ToSchema, Default)]
#[serde(deny_unknown_fields)]
pub struct PostReset {
    /// The `estop_seq` of the status the sender acted on: the reset clears the e-stops up to it
    /// and no later one. Required while an e-stop is latched; a fault alone clears without it.
    pub estop_seq: Option<u64>,
}

#[utoipa::path(post, path = "/api/reset", request_body(content = Option<PostReset>, description = "Optional: `{\"estop_seq\": N}`, the `estop_seq` of the status acted on"),
    responses((status = 200, description = "Cleared; the drive stays disabled (brake applied) until a run enables it", body = Status),
              (status = 409, description = "Nothing to reset (`not_stopped`), or an e-stop the sender has not seen is latched (`estop_pending`)"),
              (status = 422, description = "`estop_seq` is more than the console has counted (`invalid_estop_seq`), or the body is not the document")))]
/// Clears a fault or the e-stops its sender has seen.
pub async fn reset(
    State(s): State<AppState>,
    body: axum::body::Bytes,
) -> ApiResult<axum::Json<Status>> {
    let b: PostReset = if body.trim_ascii().is_empty() || body.trim_ascii() == b"null" {
        PostReset::default()
    } else {
        serde_json::from_slice(&body)
            .map_err(|e| ApiError::invalid("invalid_body", format!("the reset's body: {e}")))?
    };
    let Some(st) = s.live.status() else {
        return Err(ApiError::conflict(
            "not_stopped",
            "the rig has not reported yet",
        ));
    };
    if !matches!(st.state, Loop::Fault | Loop::Estop) {
        return Err(ApiError::conflict(
            "not_stopped",
            "reset clears only a fault or an e-stop",
        ));
    }
    let requested = s.live.estop_requests();
    match b.estop_seq {
        None if st.state == Loop::Estop || requested > st.estop_seq => {
            return Err(ApiError::conflict(
                "estop_pending",
                format!(
                    "an e-stop is latched: send {{\"estop_seq\": N}} with the estop_seq of the \
                     status you acted on (now {requested}); a reset clears only the e-stops its \
                     sender has seen"
                ),
            ))
        }
        Some(n) if n > requested => {
            return Err(ApiError::invalid(
                "invalid_estop_seq",
                format!(
                    "estop_seq {n} is more than the {requested} e-stops the console has counted"
                ),
            ))
        }
        Some(n) if n < requested => {
            return Err(ApiError::conflict(
                "estop_pending",
                format!(
                    "e-stop {requested} came after the status you acted on (estop_seq {n}); it \
                     stands: look, then reset with estop_seq {requested}"
                ),
            ))
        }
        _ => {}
    }
    s.live
        .reset(b.estop_seq)
        .map_err(|_| ApiError::busy("the control thread's command queue is full; try again"))?;
    let answer = settled_status(&s).await?;
    if matches!(answer.0.state, crate::doc::wire::State::Estop) {
        // An e-stop the thread latched between this check and the reset: it stands.
        return Err(ApiError::conflict(
            "estop_pending",
            "an e-stop came after the status this reset acted on; it stands",
        ));
    }
    Ok(answer)
}
