//! A stored trial's figures: `plot.svg` and `plot.png` (drawn by [`crate::doc::figures`]), one
//! trace per strategy of the same repeat, built on the bounded blocking pool.

use super::samples::Tapes;
use super::ApiResult;
use crate::doc::figures::{self, Figure, FigureError, Trace};
use crate::doc::wire::TrialRequest;
use crate::error::{ApiError, Path, Query};
use crate::service::state::AppState;
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::Deserialize;

/// `?kind=tracking|error&axis=A&repeat=K`.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct PlotQuery {
    /// `tracking` (desired and measured, default) or `error` (desired − measured).
    pub kind: Option<String>,
    /// MaPaMan-I: `roll` (default), `pitch`, `heave`; 3-RRR: `path` (default), `x`, `y`.
    pub axis: Option<String>,
    /// The 0-based repeat drawn for every strategy (default 0).
    pub repeat: Option<u32>,
}

impl From<FigureError> for ApiError {
    fn from(e: FigureError) -> Self {
        match e {
            FigureError::NoSamples(m) => ApiError::new(StatusCode::NOT_FOUND, "no_samples", m),
            FigureError::NoFont => {
                ApiError::new(StatusCode::SERVICE_UNAVAILABLE, "no_font", e.to_string())
            }
            FigureError::Draw(m) => ApiError::internal(m),
            // The server draws no heat map; a shape error is a bug.
            FigureError::HeatMapShape => ApiError::internal(e.to_string()),
        }
    }
}

/// The figure's SVG text: the query checked, then the repeat's series of every strategy read
/// and drawn on a blocking thread.
async fn figure_svg(s: AppState, id: i64, q: PlotQuery) -> ApiResult<String> {
    let kind = s.kind();
    let fig = Figure::parse(kind, q.kind.as_deref(), q.axis.as_deref())
        .map_err(|(code, msg)| ApiError::invalid(code, msg))?;
    let (row, repeats) = s
        .store
        .call(move |st| -> Result<_, crate::store::StoreError> {
            Ok(match st.trial(id)? {
                Some(row) => Some((row, st.repeats(id)?)),
                None => None,
            })
        })
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))?;
    super::trials::this_rigs(&s, id, &row.request)?;
    let request: Option<TrialRequest> = serde_json::from_str(&row.request).ok();
    let repeat = q.repeat.unwrap_or(0);
    if let Some(r) = &request {
        if repeat >= r.repeats {
            return Err(ApiError::invalid(
                "invalid_repeat",
                format!(
                    "trial {id} has repeats 0 to {}, not {repeat}",
                    r.repeats.saturating_sub(1)
                ),
            ));
        }
    }
    // The strategies with that repeat committed, in the order they ran.
    let mut strategies: Vec<String> = Vec::new();
    for r in repeats {
        if r.repeat == repeat && !strategies.contains(&r.strategy) {
            strategies.push(r.strategy);
        }
    }
    if strategies.is_empty() {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "no_samples",
            format!("trial {id} has no committed repeat {repeat} yet"),
        ));
    }
    let trajectory = request.map_or_else(|| "?".to_string(), |r| r.trajectory);
    let title = format!(
        "trial {id} · {} · {}, repeat {repeat}",
        trajectories::quote(&trajectory),
        fig.describe(kind)
    );
    let keys = strategies.into_iter().map(|st| (st, repeat)).collect();
    let repeats = Vec::new();
    draw(s, fig, title, Tapes::Trial { id, repeats }, keys).await
}

/// Draws `fig` of the series `keys` of `tapes` (one trace per strategy) on the figure pool.
pub(super) async fn draw(
    s: AppState,
    fig: Figure,
    title: String,
    tapes: Tapes,
    keys: Vec<(String, u32)>,
) -> ApiResult<String> {
    let kind = s.kind();
    let s2 = s.clone();
    s.builds
        .run(move || {
            let only = fig.channels();
            let mut series = Vec::new();
            for (st, repeat) in &keys {
                if let Some(x) = tapes.load(&s2.store, kind, st, *repeat, Some(&only))? {
                    series.push((st.as_str(), x));
                }
            }
            let traces: Vec<Trace<'_>> = series
                .iter()
                .map(|(strategy, series)| Trace { strategy, series })
                .collect();
            Ok(figures::svg(fig, &title, &traces)?)
        })
        .await
}

/// The PNG of a figure's SVG text, on the figure pool.
pub(super) async fn png_of(s: &AppState, svg: String) -> ApiResult<Response> {
    let png = s
        .builds
        .run(move || Ok(figures::png::render(&svg, figures::png::system_fonts())?))
        .await?;
    Ok(([(header::CONTENT_TYPE, "image/png")], png).into_response())
}

#[utoipa::path(get, path = "/api/trials/{id}/plot.svg", params(("id" = i64, Path, description = "Trial id"), PlotQuery),
    responses((status = 200, description = "The figure: desired and measured (or the error) of one axis over time, or the 3-RRR path; one trace per strategy (`class=\"trace strategy-NAME\"`), the desired motion (`class=\"desired\"`), units on both axes, a legend", content_type = "image/svg+xml", body = String),
              (status = 404, description = "No such trial (`not_found`), or no committed samples of that repeat (`no_samples`)", body = Object),
              (status = 422, description = "Unknown kind or axis, or a repeat beyond the trial's (`invalid_kind`, `invalid_axis`, `invalid_repeat`)", body = Object),
              (status = 429, description = "The figure pool is busy (`busy`)", body = Object)))]
/// A stored trial's figure as SVG.
pub async fn plot_svg(
    State(s): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<PlotQuery>,
) -> ApiResult<Response> {
    let svg = figure_svg(s, id, q).await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg).into_response())
}

#[utoipa::path(get, path = "/api/trials/{id}/plot.png", params(("id" = i64, Path, description = "Trial id"), PlotQuery),
    responses((status = 200, description = "The same figure as `plot.svg`, rendered at its size", content_type = "image/png", body = Vec<u8>),
              (status = 404, description = "No such trial (`not_found`), or no committed samples of that repeat (`no_samples`)", body = Object),
              (status = 422, description = "Unknown kind or axis, or a repeat beyond the trial's (`invalid_kind`, `invalid_axis`, `invalid_repeat`)", body = Object),
              (status = 429, description = "The figure pool is busy (`busy`)", body = Object),
              (status = 503, description = "The machine has no font for the text (`no_font`)", body = Object)))]
/// A stored trial's figure as PNG.
pub async fn plot_png(
    State(s): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<PlotQuery>,
) -> ApiResult<Response> {
    let svg = figure_svg(s.clone(), id, q).await?;
    png_of(&s, svg).await
}
