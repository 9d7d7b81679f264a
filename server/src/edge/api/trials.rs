//! Trial handlers: queue, list, page, fetch, delete, and the recorded series.

use super::ApiResult;
use crate::doc::wire::trials::{GainValues, NamedGains};
use crate::doc::wire::{
    Frame, GainsFrom, RunDoc, TrialDeleted, TrialDoc, TrialOn, TrialPage, TrialQueued,
    TrialRequest, TrialState,
};
use crate::error::{ApiError, Json, Path, Query};
use crate::service::catalog::{resolve, TrajectoryRef};
use crate::service::job::Job;
use crate::service::state::AppState;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use controller::experiment::{default_trajectory, Experiment, ExperimentInput, MAX_REPEATS};
use controller::rig::Strategy;
use controller::strategy::{gain_defs, Gains};
use serde::Deserialize;
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use utoipa::ToSchema;

/// `POST /api/trials`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PostTrial {
    /// A trajectory: an upload's name, or a spec as text or as an object (default: the rig's
    /// paper trajectory).
    pub trajectory: Option<TrajectoryRef>,
    /// One strategy.
    pub strategy: Option<String>,
    /// Several strategies (default: every strategy of the rig, as `compare`).
    pub strategies: Option<Vec<String>>,
    /// Runs per strategy (default 5, at most 100).
    #[schema(minimum = 1, maximum = 100)]
    pub repeats: Option<u32>,
    /// Base seed (default 1; 0 to 2⁶³−1, the range of a JSON int64).
    #[schema(minimum = 0, maximum = 9_223_372_036_854_775_807_i64)]
    pub seed: Option<u64>,
    /// Plant parameters (`backlash_deg`) or gains (`dual.kpo`); gains only on the rig.
    pub overrides: Option<BTreeMap<String, f64>>,
    /// `sim` (default) or `rig`.
    pub on: Option<TrialOn>,
    /// Stored sample rate, Hz (default 100, at most the control rate).
    pub sample_hz: Option<f64>,
    /// The gains to start from: `"live"` (default: what the console runs now), `"defaults"`,
    /// or `{STRATEGY: {GAIN: value}}` over the defaults. `overrides` apply on top.
    pub gains: Option<GainsFrom>,
    /// Whether every strategy sees the same sensor draws (default true); false gives each
    /// strategy its own, as separate sessions on a real rig would.
    pub paired: Option<bool>,
    /// The simulated plant's preset: `paper` (default, calibrated) or `ideal` (the first
    /// release's plant); plant `overrides` apply on top. Not on the live rig.
    pub preset: Option<String>,
}

/// The base gains a trial request names.
fn trial_gains(
    s: &AppState,
    g: Option<&GainsFrom>,
) -> ApiResult<Option<controller::strategy::GainSet>> {
    let kind = s.kind();
    match g {
        None | Some(GainsFrom::Named(NamedGains::Live)) => Ok(Some(s.console.gains())),
        Some(GainsFrom::Named(NamedGains::Defaults)) => Ok(None),
        Some(GainsFrom::Values(m)) => {
            let mut set = controller::strategy::GainSet::defaults(kind);
            for (sname, gains) in m {
                let st = kind
                    .strategy(sname)
                    .map_err(|e| ApiError::invalid("invalid_gains", e))?;
                for (g, &v) in gains {
                    set[st]
                        .set(kind, st, g, v)
                        .map_err(|e| ApiError::invalid("invalid_gains", format!("{sname}.{e}")))?;
                }
            }
            Ok(Some(set))
        }
    }
}

/// Every gain of each strategy, by name (edge units).
pub(crate) fn gains_map(
    kind: controller::rig::RigKind,
    strategies: &[(Strategy, Gains)],
) -> GainValues {
    strategies
        .iter()
        .map(|(st, g)| {
            let v = gain_defs(kind, *st)
                .iter()
                .filter_map(|d| g.get(kind, *st, d.name).map(|x| (d.name.to_string(), x)))
                .collect();
            (st.name().to_string(), v)
        })
        .collect()
}

/// Every plant parameter, by name (edge units).
pub(crate) fn plant_map(p: &controller::params::PlantParams) -> BTreeMap<String, Option<f64>> {
    controller::params::PLANT_PARAMS
        .iter()
        .map(|d| (d.name.to_string(), crate::doc::wire::num((d.get)(p))))
        .collect()
}

#[utoipa::path(post, path = "/api/trials", request_body = PostTrial,
    responses((status = 202, description = "Queued", body = TrialQueued),
              (status = 400, description = "Unknown preset; nothing queued", body = Object),
              (status = 422, description = "Invalid request; nothing queued", body = Object),
              (status = 429, description = "The trial queue is full (`busy`)", body = Object)))]
/// Queues a trial (one strategy, or a whole comparison).
pub async fn post_trial(
    State(s): State<AppState>,
    caller: Option<axum::Extension<crate::service::people::Caller>>,
    Json(b): Json<PostTrial>,
) -> ApiResult<Response> {
    let by = caller.and_then(|c| c.0.name().map(str::to_string));
    let kind = s.kind();
    let rate = s.live.rate_hz();
    let c = checked(&b, rate)?;
    let named = b
        .trajectory
        .clone()
        .unwrap_or_else(|| TrajectoryRef::Name(default_trajectory(kind).to_string()));
    let (spec, plan, name) = resolve(&s, &named).await?;
    let strategies = b.strategies.clone().unwrap_or_default();
    let strategy = b.strategy.clone();
    let base_gains = trial_gains(&s, b.gains.as_ref())?;
    let paired = b.paired.unwrap_or(true);
    let overrides = c.overrides.clone();
    let (repeats, seed, preset) = (c.repeats, c.seed, c.preset.name);
    // Experiment::new plans the trajectory again: off the async workers as well.
    let exp = s
        .builds
        .run(move || {
            Experiment::new(ExperimentInput {
                kind,
                traj: plan.traj.clone(),
                spec,
                strategy: strategy.as_deref(),
                strategies: &strategies,
                repeats,
                seed,
                rate_hz: rate,
                overrides: &overrides,
                base_gains,
                paired,
                preset: Some(preset),
            })
            .map_err(ApiError::from)
        })
        .await?;
    if c.on == TrialOn::Rig && s.live.plant() != "sim" {
        // A trial on a real rig runs its gains there: the same check as PUT /api/gains.
        for &(st, g) in &exp.strategies {
            super::gains::twin_check(&s, st, &g)?;
        }
    }
    let request = request_doc(&b, &c, kind, rate, name, &exp);
    let text = serde_json::to_string(&request).map_err(|e| ApiError::internal(e.to_string()))?;
    let job = Job {
        id: 0,
        exp,
        on: c.on,
        sample_hz: c.sample_hz,
        cancel: std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)),
    };
    let st = s.clone();
    let id = tokio::task::spawn_blocking(move || enqueue(&st, &text, job, by.as_deref()))
        .await
        .map_err(|e| ApiError::internal(format!("the trial could not be queued: {e}")))??;
    Ok((
        StatusCode::ACCEPTED,
        axum::Json(TrialQueued {
            id,
            state: TrialState::Queued,
            request,
        }),
    )
        .into_response())
}

/// A trial request's own fields, checked before anything is resolved or planned.
struct Checked {
    on: TrialOn,
    repeats: u32,
    overrides: Vec<(String, f64)>,
    preset: &'static controller::presets::Preset,
    sample_hz: f64,
    seed: u64,
}

/// Checks what a trial request says by itself, on a loop at `rate` Hz.
fn checked(b: &PostTrial, rate: f64) -> ApiResult<Checked> {
    let on = b.on.unwrap_or(TrialOn::Sim);
    let repeats = b.repeats.unwrap_or(5);
    if repeats == 0 || repeats > MAX_REPEATS {
        return Err(ApiError::invalid(
            "invalid_repeats",
            format!("repeats must be between 1 and {MAX_REPEATS}"),
        ));
    }
    let overrides: Vec<(String, f64)> = b
        .overrides
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    if on == TrialOn::Rig {
        if let Some((k, _)) = overrides
            .iter()
            .find(|(k, _)| controller::params::plant_param(k).is_some())
        {
            return Err(ApiError::invalid(
                "invalid_override",
                format!("`{k}` is a plant parameter; the live rig's plant cannot be overridden"),
            ));
        }
    }
    let preset = match b.preset.as_deref() {
        Some(_) if on == TrialOn::Rig => {
            return Err(ApiError::invalid(
                "invalid_override",
                "a preset names a simulated plant; the live rig's plant cannot be changed",
            ))
        }
        Some(name) => {
            controller::presets::preset(name).map_err(|e| ApiError::invalid("unknown_preset", e))?
        }
        None => controller::presets::preset(controller::presets::DEFAULT_PRESET)
            .map_err(ApiError::internal)?,
    };
    let sample_hz = b.sample_hz.unwrap_or(100.0);
    if !(sample_hz.is_finite() && sample_hz > 0.0 && sample_hz <= rate) {
        return Err(ApiError::invalid(
            "invalid_sample_hz",
            format!("sample_hz must be in (0, {rate}]"),
        ));
    }
    let seed = b.seed.unwrap_or(1);
    if seed > i64::MAX as u64 {
        return Err(ApiError::invalid(
            "invalid_seed",
            format!("seed must be between 0 and {}", i64::MAX),
        ));
    }
    Ok(Checked {
        on,
        repeats,
        overrides,
        preset,
        sample_hz,
        seed,
    })
}

/// The stored request of a planned trial: what was asked and what it resolved to.
fn request_doc(
    b: &PostTrial,
    c: &Checked,
    kind: controller::rig::RigKind,
    rate: f64,
    trajectory: String,
    exp: &Experiment,
) -> TrialRequest {
    TrialRequest {
        rig: Some(kind.name().to_string()),
        rate_hz: Some(rate),
        trajectory,
        strategies: exp.strategies.iter().map(|(st, _)| (*st).into()).collect(),
        repeats: c.repeats,
        seed: exp.seed,
        paired: Some(exp.paired),
        preset: Some(exp.preset.to_string()),
        overrides: b.overrides.clone().unwrap_or_default(),
        on: c.on,
        sample_hz: c.sample_hz,
        gains_from: Some(
            b.gains
                .clone()
                .unwrap_or(GainsFrom::Named(NamedGains::Live)),
        ),
        gains: Some(gains_map(kind, &exp.strategies)),
        plant: Some(plant_map(&exp.params)),
        version: Some(crate::VERSION.to_string()),
    }
}

/// Takes a place in the trial queue, stores the trial, registers its cancel flag, tells the
/// clients and hands it to the worker; returns its id. One blocking task from the first step
/// to the last: a client that goes away meanwhile (its handler dropped at an await) cannot
/// leave a stored `queued` trial no worker runs, nor a queue place taken for good.
fn enqueue(s: &AppState, request: &str, mut job: Job, by: Option<&str>) -> ApiResult<i64> {
    s.trials.reserve().map_err(|(taken, max)| {
        ApiError::busy(format!(
            "{taken} trials are queued or running; the limit is {max}"
        ))
    })?;
    let id = s.store.insert_trial_by(request, by).inspect_err(|_| {
        s.trials.release();
    })?;
    job.id = id;
    let announce = || {
        s.broadcast(Frame::Trial {
            id,
            state: TrialState::Queued,
            progress: 0.0,
            error: None,
            completed_repeats: Some(0),
        })
    };
    if let Err(stopped) = s.trials.submit(job, announce) {
        if let Err(e) = s.store.end(id, TrialState::Failed, &stopped.to_string()) {
            tracing::error!("trial {id}: {e}");
        }
        return Err(ApiError::internal(stopped));
    }
    Ok(id)
}

/// The rig a stored request names (`None`: a request from before it was kept).
pub(crate) fn request_rig(request: &str) -> Option<String> {
    serde_json::from_str::<TrialRequest>(request).ok()?.rig
}

/// 409 `other_rig` for a stored trial of another rig than this console's: its strategies,
/// channels and figures are not this rig's.
pub(crate) fn this_rigs(s: &AppState, id: i64, request: &str) -> ApiResult<()> {
    match request_rig(request) {
        Some(r) if r != s.kind().name() => Err(ApiError::conflict(
            "other_rig",
            format!(
                "trial {id} ran on {r}; this console is {}: open it on a {r} console",
                s.kind().name()
            ),
        )),
        _ => Ok(()),
    }
}

/// A stored trial as a document (without its runs).
fn trial_doc(row: &crate::store::TrialRow) -> TrialDoc {
    TrialDoc {
        id: row.id,
        created: row.created.clone(),
        state: row.state,
        progress: row.progress,
        completed_repeats: row.completed_repeats,
        request: serde_json::from_str(&row.request).ok(),
        result: row
            .result
            .as_deref()
            .and_then(|r| match serde_json::from_str(r) {
                Ok(doc) => Some(doc),
                Err(e) => {
                    // Written as the same type, so only a store edited by hand gets here.
                    tracing::error!(
                        "trial {}: its stored result does not read back: {e}",
                        row.id
                    );
                    None
                }
            }),
        error: row.error.clone(),
        rig: request_rig(&row.request),
        by: row.by.clone(),
        runs: None,
        stored_bytes: None,
    }
}

/// `GET /api/trials?limit=N&before=ID`: a page of trials, newest first.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct TrialsPage {
    /// Trials per page (1..=200, default 50).
    #[param(minimum = 1, maximum = 200)]
    pub limit: Option<u32>,
    /// Only trials with ids below this one (the `next` of the previous page).
    pub before: Option<i64>,
    /// `all`, or a rig's name (default: this console's rig: another rig's trials are of no use
    /// to its strategies and figures).
    pub rig: Option<String>,
}

#[utoipa::path(get, path = "/api/trials", params(TrialsPage),
    responses((status = 200, description = "A page of trials, newest first, and the cursor of the next page (`next`, null on the last)", body = TrialPage),
              (status = 422, description = "limit out of range", body = Object)))]
/// Stored trials, a page at a time.
pub async fn list_trials(
    State(s): State<AppState>,
    Query(q): Query<TrialsPage>,
) -> ApiResult<axum::Json<TrialPage>> {
    let limit = q.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::invalid(
            "invalid_limit",
            format!("limit must be between 1 and 200, not {limit}"),
        ));
    }
    let before = q.before.unwrap_or(i64::MAX);
    let rig = match q.rig.as_deref() {
        None => Some(s.kind().name().to_string()),
        Some("all") => None,
        Some(r) => match controller::rig::RigKind::from_name(r) {
            Some(k) => Some(k.name().to_string()),
            None => {
                return Err(ApiError::invalid(
                    "invalid_query",
                    format!(
                        "rig takes mapaman, rrr3 or all, not `{}`",
                        trajectories::quote(r)
                    ),
                ))
            }
        },
    };
    let rows = s
        .store
        .call(move |st| st.trials_of(rig.as_deref(), before, limit as usize))
        .await?;
    let next = (rows.len() == limit as usize)
        .then(|| rows.last().map(|r| r.id))
        .flatten();
    Ok(axum::Json(TrialPage {
        trials: rows.iter().map(trial_doc).collect(),
        next,
    }))
}

/// A stored trial, or 404.
async fn stored_trial(s: &AppState, id: i64) -> ApiResult<crate::store::TrialRow> {
    s.store
        .call(move |st| st.trial(id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))
}

#[utoipa::path(delete, path = "/api/trials/{id}", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "Deleted, with its samples", body = TrialDeleted),
              (status = 404, description = "No such trial", body = Object),
              (status = 409, description = "The trial is queued or running", body = Object)))]
/// Deletes a finished trial and its samples.
pub async fn delete_trial(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<TrialDeleted>> {
    let row = stored_trial(&s, id).await?;
    if !row.state.finished() {
        return Err(ApiError::conflict(
            "trial_active",
            format!(
                "trial {id} is {}; only a finished trial can be deleted",
                row.state
            ),
        ));
    }
    s.store.call(move |st| st.delete_trial(id)).await?;
    Ok(axum::Json(TrialDeleted { deleted: id }))
}

#[utoipa::path(get, path = "/api/trials/{id}", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "The trial: state, progress, completed repeats with their metrics (`runs`), request, and the result when done", body = TrialDoc),
              (status = 404, description = "No such trial", body = Object)))]
/// One trial, with every committed repeat's metrics.
pub async fn get_trial(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<TrialDoc>> {
    let row = stored_trial(&s, id).await?;
    let mut doc = trial_doc(&row);
    let reps = s.store.call(move |st| st.repeats(id)).await?;
    doc.stored_bytes = Some(reps.iter().map(|r| r.bytes).sum());
    let is_step = doc
        .request
        .as_ref()
        .is_some_and(|r| crate::service::step::is_step(&r.trajectory));
    let steps = if is_step {
        let keys: Vec<(String, u32)> = reps
            .iter()
            .map(|r| (r.strategy.clone(), r.repeat))
            .collect();
        let (store, kind) = (s.store.clone(), s.kind());
        tokio::task::spawn_blocking(move || {
            crate::service::step::of_repeats(&store, kind, id, &keys)
        })
        .await
        .map_err(|e| ApiError::internal(e.to_string()))??
    } else {
        vec![None; reps.len()]
    };
    doc.runs = Some(
        reps.into_iter()
            .zip(steps)
            .map(|(r, step)| RunDoc {
                step,
                metrics: r
                    .metrics
                    .as_deref()
                    .and_then(|m| serde_json::from_str(m).ok()),
                strategy: r.strategy,
                repeat: r.repeat,
                samples: r.n,
                stored_bytes: r.bytes,
            })
            .collect(),
    );
    Ok(axum::Json(doc))
}

#[utoipa::path(post, path = "/api/trials/{id}/cancel", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "Cancelled (its finished repeats are kept); the trial", body = TrialDoc),
              (status = 202, description = "Cancelling: the trial stops at its next sample; the trial as it is now", body = TrialDoc),
              (status = 404, description = "No such trial", body = Object),
              (status = 409, description = "The trial has already ended", body = Object)))]
/// Cancels a queued or running trial; what it finished stays.
pub async fn cancel_trial(State(s): State<AppState>, Path(id): Path<i64>) -> ApiResult<Response> {
    let row = stored_trial(&s, id).await?;
    if row.state.finished() {
        return Err(ApiError::conflict(
            "trial_ended",
            format!("trial {id} has already ended ({})", row.state),
        ));
    }
    let flag = s.trials.cancel_flag(id);
    if let Some(f) = &flag {
        f.store(true, Ordering::Relaxed);
    }
    if s.store.call(move |st| st.cancel_queued(id)).await? {
        s.broadcast(Frame::Trial {
            id,
            state: TrialState::Cancelled,
            progress: 0.0,
            error: Some("cancelled before it started".into()),
            completed_repeats: Some(0),
        });
    }
    // A running trial stops at its next sample (a rig run at its next tick): wait a little
    // for the worker to say so.
    for _ in 0..50 {
        let row = stored_trial(&s, id).await?;
        if row.state.finished() {
            return Ok((StatusCode::OK, axum::Json(trial_doc(&row))).into_response());
        }
        tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    }
    let row = stored_trial(&s, id).await?;
    Ok((StatusCode::ACCEPTED, axum::Json(trial_doc(&row))).into_response())
}
