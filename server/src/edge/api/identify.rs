//! `GET /api/identify/backlash`: the backlash of each joint, from motor-side against link-side
//! encoders (`controller::backlash`), for the last live run or a stored trial.

use super::ApiResult;
use crate::doc::wire::identify::{FrequencyJob, FrequencyRequest};
use crate::doc::wire::BacklashReport;
use crate::error::{ApiError, Query};
use crate::service::state::AppState;
use axum::extract::State;
use axum::Json;
use serde::Deserialize;

/// `GET /api/identify/backlash?trial=ID` or `?run=ID`.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct BacklashQuery {
    /// A stored trial (every committed repeat of every strategy); without it, the last live
    /// run (or the one running now).
    pub trial: Option<i64>,
    /// A stored live run (its kept samples, `GET /api/runs/{run}`), with the console's plant
    /// as the nominal model; not with `trial`.
    pub run: Option<u64>,
}

#[utoipa::path(get, path = "/api/identify/backlash", params(BacklashQuery),
    responses((status = 200, description = "Per joint: backlash and its uncertainty (degrees), the measured lost motion, the flank-changing reversals used; `null` values where a joint's load never reversed", body = BacklashReport),
              (status = 400, description = "`bad_request`: an unknown or malformed parameter, or both `trial` and `run`", body = Object),
              (status = 404, description = "No live run since the server started, no such trial or run, or a run whose samples are no longer kept", body = Object),
              (status = 409, description = "`no_link_encoders`: the rig has no link-side joint encoders (3-RRR)", body = Object)))]
/// The backlash of each joint, estimated from the encoders' hysteresis at reversals.
pub async fn identify_backlash(
    State(s): State<AppState>,
    Query(q): Query<BacklashQuery>,
) -> ApiResult<Json<BacklashReport>> {
    let kind = s.kind();
    if let Some(why) = crate::service::backlash::unsupported(kind) {
        return Err(ApiError::conflict("no_link_encoders", why));
    }
    match (q.trial, q.run) {
        (Some(_), Some(_)) => Err(ApiError::bad_request(
            "give trial or run, not both: each is its own estimate",
        )),
        (None, None) => s.backlash.report().map(Json).ok_or_else(|| {
            ApiError::not_found(
                "no live run since the server started: start one (POST /api/run), then ask again",
            )
        }),
        (Some(id), None) => {
            // A stored series that cannot be read is the server's failure: 500.
            let r = s
                .store
                .call(move |st| crate::service::backlash::of_trial(st, kind, id))
                .await
                .map_err(|e| ApiError::internal(e.to_string()))?;
            r.map(Json)
                .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))
        }
        (None, Some(id)) => {
            use crate::service::backlash::RunEstimate;
            let params = s.cfg.params;
            let r = s
                .store
                .call(move |st| crate::service::backlash::of_run(st, kind, &params, id))
                .await
                .map_err(|e| ApiError::internal(e.to_string()))?;
            match r {
                RunEstimate::Report(r) => Ok(Json(r)),
                RunEstimate::NoRun => Err(ApiError::not_found(format!("no run {id}"))),
                RunEstimate::NoSamples => Err(ApiError::not_found(format!(
                    "run {id} is stored without its samples (only the newest {} runs of a rig \
                     keep theirs)",
                    crate::store::runs::KEEP_SAMPLES
                ))),
            }
        }
    }
}

#[utoipa::path(post, path = "/api/identify/frequency", request_body = FrequencyRequest,
    responses((status = 202, description = "Queued: `{id, state, progress}`; poll `GET /api/identify/frequency/{id}`", body = FrequencyJob),
              (status = 422, description = "A bad joint, strategy, excitation, band, amplitude or margin target (`invalid_frequency`, `unknown_strategy`), or an excitation the rig's motion checks refuse; nothing queued", body = Object),
              (status = 429, description = "Too many frequency responses queued or running (`busy`)", body = Object)))]
/// Queues a frequency response of one joint in closed loop, on the twin of this console's rig
/// with the strategy's live gains.
pub async fn post_frequency(
    State(s): State<AppState>,
    crate::error::Json(b): crate::error::Json<FrequencyRequest>,
) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let kind = s.kind();
    let bad = |m: String| ApiError::invalid("invalid_frequency", m);
    let on = match b.on.as_deref() {
        None | Some("sim") => crate::service::frequency::On::Sim,
        Some("rig") => crate::service::frequency::On::Rig,
        Some(o) => {
            return Err(bad(format!(
                "on is sim or rig, not `{}`",
                trajectories::quote(o)
            )))
        }
    };
    let strategy = match &b.strategy {
        Some(n) => kind
            .strategy(n)
            .map_err(|e| ApiError::invalid("unknown_strategy", e))?,
        None => s
            .console
            .chosen_strategy()
            .or_else(|| s.live.status().map(|st| st.strategy))
            .unwrap_or(controller::rig::Strategy::Single),
    };
    let rate_hz = s.live.rate_hz();
    let (design, target) = controller::frequency::Ask {
        joint: b.joint,
        excitation: b.excitation.as_deref().unwrap_or("multisine"),
        f_min_hz: b.f_min_hz.unwrap_or(1.0),
        f_max_hz: b.f_max_hz.unwrap_or(300.0_f64.min(rate_hz / 3.0)),
        amplitude_deg: b.amplitude_deg.unwrap_or(1.0),
        margins: b.margins.as_deref().unwrap_or("optimal"),
        rate_hz,
    }
    .check()
    .map_err(|e| bad(e.to_string()))?;
    // The motion checks before queueing: a refused excitation is the caller's error.
    let e =
        controller::frequency::excite::Excitation::new(design).map_err(|e| bad(e.to_string()))?;
    controller::frequency::plan(kind, b.joint, &e).map_err(|e| bad(e.to_string()))?;
    let spec = controller::trial::TrialSpec {
        kind,
        strategy,
        gains: s.console.gains()[strategy],
        params: s.cfg.params,
        rate_hz,
        repeats: 1,
        seed: 1,
    };
    let work = crate::service::frequency::Work {
        on,
        spec,
        joint: b.joint,
        design,
        target,
    };
    let mut stored = b.clone();
    stored.strategy = Some(strategy.name().to_string());
    let id = s
        .frequency
        .submit(
            s.store.clone(),
            kind.name(),
            &stored,
            crate::service::measure::job(s.clone(), work),
        )
        .map_err(|e| match e {
            crate::service::frequency::QueueError::Busy => ApiError::busy(e),
            crate::service::frequency::QueueError::Store(e) => e.into(),
        })?;
    let job = FrequencyJob {
        id,
        state: "queued".into(),
        progress: 0.0,
        result: None,
        error: None,
    };
    Ok((axum::http::StatusCode::ACCEPTED, Json(job)).into_response())
}

#[utoipa::path(get, path = "/api/identify/frequency/{id}", params(("id" = i64, Path, description = "Job id")),
    responses((status = 200, description = "The job: state, progress and, when done, the response (`result`: margins with uncertainties, suggested gains, the Bode points)", body = FrequencyJob),
              (status = 404, description = "No such job", body = Object)))]
/// A frequency-response job.
pub async fn get_frequency(
    State(s): State<AppState>,
    crate::error::Path(id): crate::error::Path<i64>,
) -> ApiResult<Json<FrequencyJob>> {
    let rig = s.kind().name();
    let s2 = s.clone();
    s.store
        .call(move |st| s2.frequency.doc(st, rig, id))
        .await?
        .map(Json)
        .ok_or_else(|| ApiError::not_found(format!("no frequency response {id}")))
}

#[utoipa::path(post, path = "/api/identify/frequency/{id}/cancel", params(("id" = i64, Path, description = "Job id")),
    responses((status = 200, description = "The job, being cancelled (it ends at its next second of rig time)", body = FrequencyJob),
              (status = 404, description = "No such job", body = Object),
              (status = 409, description = "It has already ended (`job_ended`)", body = Object)))]
/// Cancels a queued or running frequency response.
pub async fn cancel_frequency(
    State(s): State<AppState>,
    crate::error::Path(id): crate::error::Path<i64>,
) -> ApiResult<Json<FrequencyJob>> {
    let rig = s.kind().name();
    let s2 = s.clone();
    let doc = s
        .store
        .call(move |st| s2.frequency.doc(st, rig, id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no frequency response {id}")))?;
    if !s.frequency.cancel(id) {
        return Err(ApiError::conflict(
            "job_ended",
            format!("frequency response {id} has already ended ({})", doc.state),
        ));
    }
    Ok(Json(doc))
}

#[utoipa::path(get, path = "/api/identify/frequency/{id}/points.parquet", params(("id" = i64, Path, description = "Job id")),
    responses((status = 200, description = "A done job's points as one Parquet file: f_hz, coherence, link_coherence, then {motor,link,open_loop,closed_loop}_{mag_db,phase_deg,sigma_db}", content_type = "application/vnd.apache.parquet", body = Vec<u8>),
              (status = 404, description = "No such job, or it ended without a result (`not_found`)", body = Object),
              (status = 409, description = "It is still queued or running (`job_running`)", body = Object)))]
/// A frequency response's points as Parquet, for pandas, polars and pyarrow.
pub async fn frequency_parquet(
    State(s): State<AppState>,
    crate::error::Path(id): crate::error::Path<i64>,
) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let rig = s.kind().name();
    let s2 = s.clone();
    let job = s
        .store
        .call(move |st| s2.frequency.doc(st, rig, id))
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no frequency response {id}")))?;
    let doc = match job.result {
        Some(d) => d,
        None if job.state == "queued" || job.state == "running" => {
            return Err(ApiError::conflict(
                "job_running",
                format!(
                    "frequency response {id} is {}: its points come when it is done",
                    job.state
                ),
            ))
        }
        None => {
            return Err(ApiError::not_found(format!(
                "frequency response {id} has no result ({})",
                job.state
            )))
        }
    };
    let bytes = crate::doc::frequency::points_parquet(&doc)
        .map_err(|e| ApiError::internal(e.to_string()))?;
    Ok((
        [(
            axum::http::header::CONTENT_TYPE,
            "application/vnd.apache.parquet",
        )],
        bytes,
    )
        .into_response())
}
