//! `GET /api/runs` and `GET /api/runs/{run}`: the live runs that ended, with their metrics, as
//! a trial's; the newest first, paged.

use super::ApiResult;
use crate::doc::wire::{RunPage, RunSummary};
use crate::error::{ApiError, Path, Query};
use crate::service::state::AppState;
use axum::extract::State;
use serde::Deserialize;

/// `GET /api/runs?limit=N&before=ID`.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct RunsPage {
    /// Runs per page (1..=200, default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// Only runs with ids below this one (the `next` of the previous page).
    #[param(minimum = 1)]
    pub before: Option<i64>,
}

fn read(text: &str) -> ApiResult<RunSummary> {
    serde_json::from_str(text)
        .map_err(|e| ApiError::internal(format!("a stored run does not read back: {e}")))
}

#[utoipa::path(get, path = "/api/runs", params(RunsPage),
    responses((status = 200, description = "The live runs that ended, newest first: trajectory, strategy, outcome, times, metrics; `next` is the cursor of the next page", body = RunPage),
              (status = 422, description = "limit or before out of range (`invalid_limit`)", body = Object)))]
/// The live runs, a page at a time.
pub async fn list_runs(
    State(s): State<AppState>,
    Query(q): Query<RunsPage>,
) -> ApiResult<axum::Json<RunPage>> {
    let limit = q.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::invalid(
            "invalid_limit",
            format!("limit must be between 1 and 200, not {limit}"),
        ));
    }
    let before = match q.before {
        None => u64::MAX,
        Some(b) if b >= 1 => b as u64,
        Some(b) => {
            return Err(ApiError::invalid(
                "invalid_limit",
                format!("before takes a run id (1 or more), not {b}"),
            ))
        }
    };
    let rig = s.kind().name();
    let rows = s
        .store
        .call(move |st| st.run_docs(rig, before, limit as usize))
        .await?;
    let next = (rows.len() == limit as usize)
        .then(|| rows.last().map(|(id, _)| *id))
        .flatten();
    let runs = rows
        .iter()
        .map(|(_, t)| read(t))
        .collect::<ApiResult<_>>()?;
    Ok(axum::Json(RunPage { runs, next }))
}

#[utoipa::path(get, path = "/api/runs/{run}", params(("run" = u64, Path, description = "Run id")),
    responses((status = 200, description = "One live run's result", body = RunSummary),
              (status = 404, description = "No such run (or it has not ended)", body = Object)))]
/// One live run's result.
pub async fn get_run(
    State(s): State<AppState>,
    Path(run): Path<u64>,
) -> ApiResult<axum::Json<RunSummary>> {
    let rig = s.kind().name();
    let text = s
        .store
        .call(move |st| st.run_doc(run, rig))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no run {run} that has ended")))?;
    Ok(axum::Json(read(&text)?))
}
