//! `POST /api/tunes` (queue a tuning of a strategy's gains on the simulated twin), `GET
//! /api/tunes` and `GET /api/tunes/{id}` (progress and result, from the store), `DELETE
//! /api/tunes/{id}`. The result's gains apply to the live rig through `PUT /api/gains`.

use super::ApiResult;
use crate::doc::wire::tunes::{TuneDeleted, TuneDoc, TuneList};
use crate::error::{ApiError, Json, Path};
use crate::service::catalog::{resolve, TrajectoryRef};
use crate::service::state::AppState;
use crate::service::tunes::{Deleted, SubmitError};
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use controller::experiment::default_trajectory;
use controller::tune::{parse_robust, resolve_gains, Aggregate, TuneConfig};
use serde::Deserialize;
use utoipa::ToSchema;

/// Most iterations a REST tuning may ask for (the CLI allows more).
pub const MAX_ITERATIONS: u64 = 50;
/// Most held-out variants over REST.
pub const MAX_HELD_OUT: usize = 10;
/// Most runs per variant over REST.
pub const MAX_REPEATS: u32 = 5;
/// Most variants in the search over REST.
pub const MAX_VARIANTS: usize = 27;
/// Most simulated time a tuning over REST may ask for, s: (2 × iterations + 2) evaluations of
/// every search variant, and the start and proposal on the held-out ones, each run
/// `repeats` times over the trajectory and its settling second (about a minute of one core).
pub const MAX_SIMULATED_S: f64 = 60_000.0;

/// `POST /api/tunes`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"strategy": "dual", "trajectory": "step", "robust": "backlash_deg=0.5..2,mech_seed=1..3"}))]
pub struct PostTune {
    /// The strategy whose gains are tuned, from the live gains.
    pub strategy: String,
    /// A trajectory: an upload's name, or a spec (default: the rig's paper trajectory).
    pub trajectory: Option<TrajectoryRef>,
    /// The robustness set, `KEY=LO..HI,KEY=V` over plant parameters.
    pub robust: String,
    /// `worst` (default) or `mean`.
    pub objective: Option<String>,
    /// The gains tuned (default: the strategy's outer-loop gains).
    pub gains: Option<Vec<String>>,
    /// Nelder–Mead iterations (default 10, at most 50).
    #[schema(minimum = 1, maximum = 50)]
    pub iterations: Option<u64>,
    /// Runs per variant (default 1, at most 5).
    #[schema(minimum = 1, maximum = 5)]
    pub repeats: Option<u32>,
    /// Seed of the search's runs (default 1).
    #[schema(minimum = 0, maximum = 9_223_372_036_854_775_807_i64)]
    pub seed: Option<u64>,
    /// Held-out variants (default 3, at most 10).
    #[schema(minimum = 1, maximum = 10)]
    pub held_out: Option<usize>,
    /// The simulated plant's preset (default: the default preset).
    pub preset: Option<String>,
}

fn bad(code: &'static str, m: impl std::fmt::Display) -> ApiError {
    ApiError::invalid(code, m)
}

#[utoipa::path(post, path = "/api/tunes", request_body = PostTune,
    responses((status = 202, description = "Queued", body = TuneDoc),
              (status = 400, description = "Unknown preset; nothing queued", body = Object),
              (status = 422, description = "Invalid request; nothing queued", body = Object),
              (status = 429, description = "The tuning queue is full (`busy`)", body = Object)))]
/// Queues a tuning of a strategy's gains for the worst (or mean) truth RMS over a robustness
/// set of simulated plant variants; candidates that would trip the live loop's safety checks
/// are infeasible.
pub async fn post_tune(State(s): State<AppState>, Json(b): Json<PostTune>) -> ApiResult<Response> {
    let kind = s.kind();
    let strategy = kind
        .strategy(&b.strategy)
        .map_err(|e| bad("unknown_strategy", e))?;
    let iterations = b.iterations.unwrap_or(10);
    if !(1..=MAX_ITERATIONS).contains(&iterations) {
        return Err(bad(
            "invalid_tune",
            format!("iterations must be between 1 and {MAX_ITERATIONS}"),
        ));
    }
    let repeats = b.repeats.unwrap_or(1);
    if !(1..=MAX_REPEATS).contains(&repeats) {
        return Err(bad(
            "invalid_tune",
            format!("repeats must be between 1 and {MAX_REPEATS}"),
        ));
    }
    let held_out = b.held_out.unwrap_or(3);
    if !(1..=MAX_HELD_OUT).contains(&held_out) {
        return Err(bad(
            "invalid_tune",
            format!("held_out must be between 1 and {MAX_HELD_OUT}"),
        ));
    }
    let seed = b.seed.unwrap_or(1);
    if seed > i64::MAX as u64 {
        return Err(bad(
            "invalid_seed",
            format!("seed must be between 0 and {}", i64::MAX),
        ));
    }
    let aggregate = match b.objective.as_deref() {
        None | Some("worst") => Aggregate::Worst,
        Some("mean") => Aggregate::Mean,
        Some(o) => {
            return Err(bad(
                "invalid_tune",
                format!(
                    "objective is `worst` or `mean`, not `{}`",
                    trajectories::quote(o)
                ),
            ))
        }
    };
    let robust =
        parse_robust(kind, &b.robust).map_err(|e| bad("invalid_tune", format!("robust: {e}")))?;
    let preset = controller::presets::preset(
        b.preset
            .as_deref()
            .unwrap_or(controller::presets::DEFAULT_PRESET),
    )
    .map_err(|e| ApiError::invalid("unknown_preset", e))?;
    let start = s.console.gains()[strategy];
    let gains = resolve_gains(kind, strategy, &start, &b.gains.clone().unwrap_or_default())
        .map_err(|e| bad("invalid_tune", format!("gains: {e}")))?;
    let named = b
        .trajectory
        .clone()
        .unwrap_or_else(|| TrajectoryRef::Name(default_trajectory(kind).to_string()));
    let (_, plan, name) = resolve(&s, &named).await?;
    let cfg = TuneConfig {
        kind,
        strategy,
        plan: (*plan).clone(),
        base: preset.params(kind),
        start,
        gains,
        robust,
        aggregate,
        iterations,
        repeats,
        seed,
        rate_hz: s.live.rate_hz(),
        held_out,
        // One core stays with the control thread and the server.
        workers: controller::experiment::workers().saturating_sub(1).max(1),
    };
    // Counted before any is made: a robustness set over every parameter has millions.
    let variants = cfg.training_len();
    if variants > MAX_VARIANTS as u64 {
        return Err(bad(
            "invalid_tune",
            format!("robust: {variants} variants is more than the {MAX_VARIANTS} a tuning over REST may search"),
        ));
    }
    let variants = variants as usize;
    cfg.check_variants()
        .map_err(|e| bad("invalid_tune", format!("robust: {e}")))?;
    let runs =
        ((2 * iterations + 2) as usize * variants + 2 * held_out) as f64 * f64::from(repeats);
    let simulated = runs * (cfg.plan.traj.duration() + controller::trial::SETTLE_S);
    if simulated > MAX_SIMULATED_S {
        return Err(bad(
            "invalid_tune",
            format!(
                "this tuning would simulate about {simulated:.0} s (runs × trajectory), more than \
                 the {MAX_SIMULATED_S:.0} s a tuning over REST may; use fewer iterations, \
                 variants or a shorter trajectory, or `labconsole tune`"
            ),
        ));
    }
    // The tuning's row is written on the blocking pool, never on an async worker.
    let st = s.clone();
    let doc =
        tokio::task::spawn_blocking(move || st.tunes.submit(&st.store, kind.name(), cfg, name))
            .await
            .map_err(crate::store::StoreError::Worker)?
            .map_err(|e| match e {
                SubmitError::Busy(m) => ApiError::busy(m),
                SubmitError::Store(e) => e.into(),
            })?;
    Ok((StatusCode::ACCEPTED, axum::Json(doc)).into_response())
}

#[utoipa::path(get, path = "/api/tunes",
    responses((status = 200, description = "The newest 32 tunings in the store, newest first", body = TuneList)))]
/// The newest 32 tunings, queued, running and finished, newest first (older ones by id).
pub async fn list_tunes(State(s): State<AppState>) -> ApiResult<axum::Json<TuneList>> {
    Ok(axum::Json(TuneList {
        tunes: {
            let st = s.clone();
            s.store.call(move |store| st.tunes.list(store)).await?
        },
    }))
}

#[utoipa::path(get, path = "/api/tunes/{id}", params(("id" = u64, Path, description = "Tuning id")),
    responses((status = 200, description = "The tuning: its state, progress and result", body = TuneDoc),
              (status = 404, description = "No such tuning", body = Object)))]
/// One tuning: its state, evaluations so far, and its result when done.
pub async fn get_tune(
    State(s): State<AppState>,
    Path(id): Path<u64>,
) -> ApiResult<axum::Json<TuneDoc>> {
    let st = s.clone();
    s.store
        .call(move |store| st.tunes.get(store, id))
        .await?
        .map(axum::Json)
        .ok_or_else(|| ApiError::not_found(format!("no tuning {id}")))
}

#[utoipa::path(delete, path = "/api/tunes/{id}", params(("id" = u64, Path, description = "Tuning id")),
    responses((status = 200, description = "Deleted", body = TuneDeleted),
              (status = 404, description = "No such tuning", body = Object),
              (status = 409, description = "The tuning is queued or running", body = Object)))]
/// Deletes a finished tuning from the store.
pub async fn delete_tune(
    State(s): State<AppState>,
    Path(id): Path<u64>,
) -> ApiResult<axum::Json<TuneDeleted>> {
    let st = s.clone();
    match s
        .store
        .call(move |store| st.tunes.delete(store, id))
        .await?
    {
        Deleted::Yes => Ok(axum::Json(TuneDeleted { deleted: id })),
        Deleted::NotFound => Err(ApiError::not_found(format!("no tuning {id}"))),
        Deleted::Active => Err(ApiError::conflict(
            "tune_active",
            format!("tuning {id} is queued or running; only a finished tuning can be deleted"),
        )),
    }
}
