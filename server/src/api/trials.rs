//! Trial handlers: queue, list, page, fetch, delete, and the recorded series.

use super::ApiResult;
use crate::catalog::{resolve, TrajectoryRef};
use crate::error::{ApiError, Json, Path};
use crate::experiment::{default_trajectory, Experiment, ExperimentInput, MAX_REPEATS};
use crate::state::{lock, AppState};
use crate::trials::{Job, On};
use crate::wire::{Frame, TrialState};
use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use controller::rig::Strategy;
use controller::strategy::{gain_defs, Gains};
use serde::Deserialize;
use serde_json::{json, Map, Value};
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
    /// Base seed (default 1).
    pub seed: Option<u64>,
    /// Plant parameters (`backlash_deg`) or gains (`dual.kpo`); gains only on the rig.
    pub overrides: Option<BTreeMap<String, f64>>,
    /// `sim` (default) or `rig`.
    pub on: Option<String>,
    /// Stored sample rate, Hz (default 100, at most the control rate).
    pub sample_hz: Option<f64>,
    /// The gains to start from: `"live"` (default: what the console runs now), `"defaults"`,
    /// or `{STRATEGY: {GAIN: value}}` over the defaults. `overrides` apply on top.
    #[schema(value_type = Object)]
    pub gains: Option<Value>,
}

/// The base gains a trial request names.
fn trial_gains(
    s: &AppState,
    g: Option<&Value>,
) -> ApiResult<Option<controller::strategy::GainSet>> {
    let kind = s.kind();
    match g {
        None => Ok(Some(*lock(&s.gains))),
        Some(Value::String(w)) if w == "live" => Ok(Some(*lock(&s.gains))),
        Some(Value::String(w)) if w == "defaults" => Ok(None),
        Some(Value::Object(m)) => {
            let mut set = controller::strategy::GainSet::defaults(kind);
            for (sname, gains) in m {
                let st = kind
                    .strategy(sname)
                    .map_err(|e| ApiError::invalid("invalid_gains", e))?;
                let Value::Object(gains) = gains else {
                    return Err(ApiError::invalid(
                        "invalid_gains",
                        format!("gains.{sname} must be an object of gain values"),
                    ));
                };
                for (g, v) in gains {
                    let v = v.as_f64().ok_or_else(|| {
                        ApiError::invalid(
                            "invalid_gains",
                            format!("gains.{sname}.{g} must be a number"),
                        )
                    })?;
                    set[st]
                        .set(kind, st, g, v)
                        .map_err(|e| ApiError::invalid("invalid_gains", format!("{sname}.{e}")))?;
                }
            }
            Ok(Some(set))
        }
        Some(_) => Err(ApiError::invalid(
            "invalid_gains",
            "gains is \"live\", \"defaults\" or {STRATEGY: {GAIN: value}}",
        )),
    }
}

/// Every gain of each strategy, by name (edge units).
fn gains_json(kind: controller::rig::RigKind, strategies: &[(Strategy, Gains)]) -> Value {
    let mut out = Map::new();
    for (st, g) in strategies {
        let v: Map<String, Value> = gain_defs(kind, *st)
            .iter()
            .map(|d| (d.name.to_string(), json!(g.get(kind, *st, d.name))))
            .collect();
        out.insert(st.name().into(), Value::Object(v));
    }
    Value::Object(out)
}

/// Every plant parameter, by name (edge units).
fn plant_json(p: &controller::params::PlantParams) -> Value {
    Value::Object(
        controller::params::PLANT_PARAMS
            .iter()
            .map(|d| (d.name.to_string(), json!((d.get)(p))))
            .collect(),
    )
}

#[utoipa::path(post, path = "/api/trials", request_body = PostTrial,
    responses((status = 202, description = "Queued", body = Object),
              (status = 422, description = "Invalid request; nothing queued", body = Object),
              (status = 503, description = "The trial queue is full", body = Object)))]
/// Queues a trial (one strategy, or a whole comparison).
pub async fn post_trial(
    State(s): State<AppState>,
    Json(b): Json<PostTrial>,
) -> ApiResult<Response> {
    let kind = s.kind();
    let on = match b.on.as_deref() {
        None | Some("sim") => On::Sim,
        Some("rig") => On::Rig,
        Some(o) => {
            return Err(ApiError::invalid(
                "invalid_on",
                format!("`on` is `sim` or `rig`, not `{o}`"),
            ))
        }
    };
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
    if on == On::Rig {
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
    let rate = s.live.rate_hz();
    let sample_hz = b.sample_hz.unwrap_or(100.0);
    if !(sample_hz.is_finite() && sample_hz > 0.0 && sample_hz <= rate) {
        return Err(ApiError::invalid(
            "invalid_sample_hz",
            format!("sample_hz must be in (0, {rate}]"),
        ));
    }
    let named = b
        .trajectory
        .clone()
        .unwrap_or_else(|| TrajectoryRef::Name(default_trajectory(kind).to_string()));
    let (spec, plan, name) = resolve(&s, &named).await?;
    let strategies = b.strategies.clone().unwrap_or_default();
    let strategy = b.strategy.clone();
    let seed = b.seed.unwrap_or(1);
    let base_gains = trial_gains(&s, b.gains.as_ref())?;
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
            })
            .map_err(|e| ApiError::invalid("invalid_trial", e))
        })
        .await?;
    let pending = s.trials_pending.fetch_add(1, Ordering::Relaxed);
    if pending >= s.cfg.max_queued_trials {
        s.trials_pending.fetch_sub(1, Ordering::Relaxed);
        return Err(ApiError::busy(format!(
            "{pending} trials are queued or running; the limit is {}",
            s.cfg.max_queued_trials
        )));
    }
    let request = json!({
        "rig": kind.name(),
        "rate_hz": rate,
        "trajectory": name,
        "strategies": exp.strategies.iter().map(|(st, _)| st.name()).collect::<Vec<_>>(),
        "repeats": repeats,
        "seed": exp.seed,
        "overrides": b.overrides.unwrap_or_default(),
        "on": if on == On::Sim { "sim" } else { "rig" },
        "sample_hz": sample_hz,
        "gains_from": match &b.gains {
            Some(Value::String(w)) => json!(w),
            Some(v) => v.clone(),
            None => json!("live"),
        },
        "gains": gains_json(kind, &exp.strategies),
        "plant": plant_json(&exp.params),
        "version": crate::VERSION,
    });
    let id = match s.store.insert_trial(&request.to_string()) {
        Ok(id) => id,
        Err(e) => {
            s.trials_pending.fetch_sub(1, Ordering::Relaxed);
            return Err(ApiError::internal(e));
        }
    };
    let job = Job {
        id,
        exp,
        on,
        sample_hz,
    };
    if lock(&s.trials).send(job).is_err() {
        s.trials_pending.fetch_sub(1, Ordering::Relaxed);
        let _ = s.store.fail(id, "the trial worker has stopped");
        return Err(ApiError::internal("the trial worker has stopped"));
    }
    s.broadcast(Frame::trial(id, TrialState::Queued, 0.0, None));
    Ok((
        StatusCode::ACCEPTED,
        axum::Json(json!({"id": id, "state": "queued", "request": request})),
    )
        .into_response())
}

fn trial_doc(row: &crate::store::TrialRow) -> Value {
    let mut doc = json!({
        "id": row.id,
        "created": row.created,
        "state": row.state,
        "progress": row.progress,
        "request": serde_json::from_str::<Value>(&row.request).unwrap_or(Value::Null),
    });
    if let Some(r) = &row.result {
        doc["result"] = serde_json::from_str::<Value>(r).unwrap_or(Value::Null);
    }
    if let Some(e) = &row.error {
        doc["error"] = json!(e);
    }
    doc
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
}

#[utoipa::path(get, path = "/api/trials", params(TrialsPage),
    responses((status = 200, description = "A page of trials, newest first, and the cursor of the next page (`next`, null on the last)", body = Object)))]
/// Stored trials, a page at a time.
pub async fn list_trials(
    State(s): State<AppState>,
    q: Result<axum::extract::Query<TrialsPage>, axum::extract::rejection::QueryRejection>,
) -> ApiResult<axum::Json<Value>> {
    let axum::extract::Query(q) = q.map_err(|e| ApiError::bad_request(e.body_text()))?;
    let limit = q.limit.unwrap_or(50);
    if !(1..=200).contains(&limit) {
        return Err(ApiError::invalid(
            "invalid_limit",
            format!("limit must be between 1 and 200, not {limit}"),
        ));
    }
    let rows = s
        .store
        .trials_before(q.before.unwrap_or(i64::MAX), limit as usize)
        .map_err(ApiError::internal)?;
    let next = (rows.len() == limit as usize)
        .then(|| rows.last().map(|r| r.id))
        .flatten();
    Ok(axum::Json(json!({
        "trials": rows.iter().map(trial_doc).collect::<Vec<_>>(),
        "next": next,
    })))
}

/// A stored trial, or 404.
fn stored_trial(s: &AppState, id: i64) -> ApiResult<crate::store::TrialRow> {
    s.store
        .trial(id)
        .map_err(ApiError::internal)?
        .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))
}

#[utoipa::path(delete, path = "/api/trials/{id}", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "Deleted, with its samples", body = Object),
              (status = 404, description = "No such trial", body = Object),
              (status = 409, description = "The trial is queued or running", body = Object)))]
/// Deletes a finished trial and its samples.
pub async fn delete_trial(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<Value>> {
    let row = stored_trial(&s, id)?;
    if matches!(row.state.as_str(), "queued" | "running") {
        return Err(ApiError::conflict(
            "trial_active",
            format!(
                "trial {id} is {}; only a finished trial can be deleted",
                row.state
            ),
        ));
    }
    s.store.delete_trial(id).map_err(ApiError::internal)?;
    Ok(axum::Json(json!({"deleted": id})))
}

#[utoipa::path(get, path = "/api/trials/{id}", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "The trial: state, progress, request, and the result when done", body = Object),
              (status = 404, description = "No such trial", body = Object)))]
/// One trial.
pub async fn get_trial(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<axum::Json<Value>> {
    let row = stored_trial(&s, id)?;
    Ok(axum::Json(trial_doc(&row)))
}

#[utoipa::path(get, path = "/api/trials/{id}/samples.csv", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "The recorded series: strategy, repeat, t_s, then the channels", content_type = "text/csv", body = String),
              (status = 404, description = "No such trial", body = Object)))]
/// A trial's recorded sample series.
pub async fn trial_samples(State(s): State<AppState>, Path(id): Path<i64>) -> ApiResult<Response> {
    if s.store.trial(id).map_err(ApiError::internal)?.is_none() {
        return Err(ApiError::not_found(format!("no trial {id}")));
    }
    let mut body = crate::channels::csv_header(s.kind());
    for chunk in s.store.samples(id).map_err(ApiError::internal)? {
        body.push_str(&chunk);
    }
    Ok(([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], body).into_response())
}
