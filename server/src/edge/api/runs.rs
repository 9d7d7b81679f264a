//! `GET /api/runs` and `GET /api/runs/{run}`: the live runs that ended, with their metrics, as
//! a trial's; the newest first, paged.

use super::plots::PlotQuery;
use super::samples::Tapes;
use super::ApiResult;
use crate::doc::figures::Figure;
use crate::doc::wire::{RunPage, RunSummary};
use crate::error::{ApiError, Path, Query};
use crate::service::state::AppState;
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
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

/// The stored run `run` of this rig and its samples (404 when there is none, or no samples).
async fn stored(s: &AppState, run: u64) -> ApiResult<(RunSummary, Tapes)> {
    let rig = s.kind().name();
    let text = s
        .store
        .call(move |st| st.run_doc(run, rig))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no run {run} that has ended")))?;
    let doc = read(&text)?;
    if doc.samples == 0 {
        return Err(no_samples(run));
    }
    let tapes = Tapes::Run {
        id: run,
        strategy: doc.strategy.clone(),
    };
    Ok((doc, tapes))
}

fn no_samples(run: u64) -> ApiError {
    ApiError::new(
        axum::http::StatusCode::NOT_FOUND,
        "no_samples",
        format!(
            "run {run} has no samples kept (it ended before a sample, or it is older than the \
             newest {} runs, whose samples the store keeps)",
            crate::store::runs::KEEP_SAMPLES
        ),
    )
}

#[utoipa::path(get, path = "/api/runs/{run}/samples.csv", params(("run" = u64, Path, description = "Run id")),
    responses((status = 200, description = "The run's samples (100 Hz at first, every channel), as a trial's `samples.csv`: strategy, repeat (0), t_s, then the channels", content_type = "text/csv", body = String),
              (status = 404, description = "No such run (`not_found`), or no samples kept of it (`no_samples`)", body = Object)))]
/// A live run's samples as CSV.
pub async fn run_samples_csv(
    State(s): State<AppState>,
    Path(run): Path<u64>,
) -> ApiResult<Response> {
    let (_, tapes) = stored(&s, run).await?;
    Ok(super::samples::csv_response(s, tapes))
}

#[utoipa::path(get, path = "/api/runs/{run}/samples.parquet", params(("run" = u64, Path, description = "Run id")),
    responses((status = 200, description = "The run's samples as one Parquet file, as a trial's `samples.parquet`", content_type = "application/vnd.apache.parquet", body = Vec<u8>),
              (status = 404, description = "No such run (`not_found`), or no samples kept of it (`no_samples`)", body = Object)))]
/// A live run's samples as Parquet.
pub async fn run_samples_parquet(
    State(s): State<AppState>,
    Path(run): Path<u64>,
) -> ApiResult<Response> {
    let (_, tapes) = stored(&s, run).await?;
    Ok(super::samples::parquet_response(s, tapes))
}

/// The run's figure as SVG text.
async fn run_figure(s: AppState, run: u64, q: PlotQuery) -> ApiResult<String> {
    let kind = s.kind();
    let fig = Figure::parse(kind, q.kind.as_deref(), q.axis.as_deref())
        .map_err(|(code, msg)| ApiError::invalid(code, msg))?;
    if let Some(r) = q.repeat.filter(|r| *r != 0) {
        return Err(ApiError::invalid(
            "invalid_repeat",
            format!("a live run has one series, repeat 0, not {r}"),
        ));
    }
    let (doc, tapes) = stored(&s, run).await?;
    let title = format!(
        "run {run} · {} · {}",
        trajectories::quote(doc.trajectory.as_deref().unwrap_or("?")),
        fig.describe(kind)
    );
    super::plots::draw(s, fig, title, tapes, vec![(doc.strategy, 0)]).await
}

#[utoipa::path(get, path = "/api/runs/{run}/plot.svg", params(("run" = u64, Path, description = "Run id"), PlotQuery),
    responses((status = 200, description = "The run's figure, as a trial's `plot.svg` (one trace: the run's strategy)", content_type = "image/svg+xml", body = String),
              (status = 404, description = "No such run (`not_found`), or no samples kept of it (`no_samples`)", body = Object),
              (status = 422, description = "Unknown kind or axis, or a repeat other than 0 (`invalid_kind`, `invalid_axis`, `invalid_repeat`)", body = Object),
              (status = 429, description = "The figure pool is busy (`busy`)", body = Object)))]
/// A live run's figure as SVG.
pub async fn run_plot_svg(
    State(s): State<AppState>,
    Path(run): Path<u64>,
    Query(q): Query<PlotQuery>,
) -> ApiResult<Response> {
    let svg = run_figure(s, run, q).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[utoipa::path(get, path = "/api/runs/{run}/plot.png", params(("run" = u64, Path, description = "Run id"), PlotQuery),
    responses((status = 200, description = "The same figure as the run's `plot.svg`, rendered", content_type = "image/png", body = Vec<u8>),
              (status = 404, description = "No such run (`not_found`), or no samples kept of it (`no_samples`)", body = Object),
              (status = 422, description = "Unknown kind or axis, or a repeat other than 0 (`invalid_kind`, `invalid_axis`, `invalid_repeat`)", body = Object),
              (status = 429, description = "The figure pool is busy (`busy`)", body = Object),
              (status = 503, description = "The machine has no font for the text (`no_font`)", body = Object)))]
/// A live run's figure as PNG.
pub async fn run_plot_png(
    State(s): State<AppState>,
    Path(run): Path<u64>,
    Query(q): Query<PlotQuery>,
) -> ApiResult<Response> {
    let svg = run_figure(s.clone(), run, q).await?;
    super::plots::png_of(&s, svg).await
}
