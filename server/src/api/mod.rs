//! REST handlers under `/api`. Every request is validated at this edge; a refused request
//! changes nothing.

use crate::catalog::{resolve, TrajectoryRef};
use crate::error::{ApiError, Json};
use crate::state::{lock, AppState};
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use controller::live::{Command, LiveRun};
use controller::params::PLANT_PARAMS;
use controller::rig::{Kinematics, Plan};
use controller::strategy::gain_defs;
use controller::trial::sources;
use serde::Deserialize;
use serde_json::{json, Map, Value};
use std::collections::BTreeMap;
use std::sync::atomic::Ordering;
use utoipa::ToSchema;

pub(crate) type ApiResult<T> = Result<T, ApiError>;

pub mod samples;
pub mod trials;
pub use samples::*;
pub use trials::*;

#[utoipa::path(get, path = "/api/health", responses((status = 200, description = "The server is up", body = Object)))]
/// Liveness.
pub async fn health() -> axum::Json<Value> {
    axum::Json(json!({"status": "ok"}))
}

#[utoipa::path(get, path = "/api/status", responses((status = 200, description = "Rig, plant, strategy, state, fault, trajectory, progress and loop statistics", body = Object)))]
/// The live rig's status.
pub async fn status(State(s): State<AppState>) -> axum::Json<Value> {
    axum::Json(s.status_json())
}

#[utoipa::path(get, path = "/api/rig", responses((status = 200, description = "Axes, units, sensors, strategies, geometry and plant parameters", body = Object)))]
/// The rig.
pub async fn rig(State(s): State<AppState>) -> axum::Json<Value> {
    let kind = s.kind();
    let frame = kind.frame();
    let mut srcs = Map::new();
    for (src, chans) in sources(kind) {
        srcs.insert(
            src.name().into(),
            Value::Array(chans.iter().map(|c| json!(c.name)).collect()),
        );
    }
    let params = controller::params::PlantParams::for_rig(kind);
    let mut plant = Map::new();
    for d in PLANT_PARAMS {
        plant.insert(
            d.name.into(),
            json!({"value": crate::channels::num((d.get)(&params)), "unit": d.unit, "doc": d.doc}),
        );
    }
    let geometry = match Kinematics::nominal(kind) {
        Kinematics::Mapaman(g) => json!({
            "r_b_mm": g.legs[0].r_b * 1e3, "l1_mm": g.legs[0].l1 * 1e3,
            "l2_mm": g.legs[0].l2 * 1e3, "e_z_mm": g.legs[0].e_z * 1e3,
            "r_p_mm": g.r_p * 1e3, "z0_mm": g.z0 * 1e3,
        }),
        Kinematics::Rrr3(_) => json!({
            "b_mm": controller::rrr3::B * 1e3, "l_mm": controller::rrr3::L * 1e3,
            "r_mm": controller::rrr3::R * 1e3, "a_mm": controller::rrr3::A * 1e3,
            "working_mode": "+++",
        }),
    };
    let sensors: &[&str] = match kind {
        controller::rig::RigKind::Mapaman => &["motor", "rocker", "strut", "imu"],
        controller::rig::RigKind::Rrr3 => &["motor", "tablet"],
    };
    axum::Json(json!({
        "rig": kind.name(),
        "rate_hz": s.live.rate_hz(),
        "simulated": s.live.plant() == "sim",
        "axes": frame.axes.iter().map(|a| json!({"name": a.name, "unit": a.unit.name()})).collect::<Vec<_>>(),
        "home": frame.axes.iter().zip(frame.home).map(|(a, h)| (a.name.to_string(), json!(a.unit.from_si(h)))).collect::<Map<_, _>>(),
        "sensors": sensors,
        "strategies": kind.strategies().iter().map(|s| s.name()).collect::<Vec<_>>(),
        "sources": srcs,
        "geometry": geometry,
        "plant": plant,
    }))
}

fn gains_doc(s: &AppState) -> Value {
    let kind = s.kind();
    let gains = *lock(&s.gains);
    let mut values = Map::new();
    let mut schema = Map::new();
    for &st in kind.strategies() {
        let g = gains[st];
        let (mut v, mut sc) = (Map::new(), Map::new());
        for d in gain_defs(kind, st) {
            v.insert(
                d.name.into(),
                crate::channels::num(g.get(kind, st, d.name).unwrap_or(f64::NAN)),
            );
            sc.insert(
                d.name.into(),
                json!({"unit": d.unit, "min": d.min, "max": d.max, "doc": d.doc}),
            );
        }
        values.insert(st.name().into(), Value::Object(v));
        schema.insert(st.name().into(), Value::Object(sc));
    }
    let active = s.live.status().map(|st| st.strategy.name());
    json!({"active": active, "gains": values, "schema": schema})
}

#[utoipa::path(get, path = "/api/gains", responses((status = 200, description = "Gains of every strategy, with units and ranges", body = Object)))]
/// Gains of every strategy.
pub async fn get_gains(State(s): State<AppState>) -> axum::Json<Value> {
    axum::Json(gains_doc(&s))
}

/// `PUT /api/gains`: `{"dual": {"kpo": 0.8}}`.
#[derive(Deserialize, ToSchema)]
#[schema(example = json!({"dual": {"kpo": 0.8}}))]
pub struct PutGains(pub BTreeMap<String, BTreeMap<String, f64>>);

#[utoipa::path(put, path = "/api/gains", request_body = PutGains,
    responses((status = 200, description = "The gains after the change", body = Object),
              (status = 422, description = "An unknown strategy or gain, or a value outside its range; nothing changed", body = Object)))]
/// Changes a subset of the gains; they act on the next control tick.
pub async fn put_gains(
    State(s): State<AppState>,
    Json(body): Json<PutGains>,
) -> ApiResult<axum::Json<Value>> {
    let kind = s.kind();
    rig_free(&s)?;
    if let Some(st) = s.live.status() {
        if matches!(
            st.state,
            controller::live::State::Fault | controller::live::State::Estop
        ) {
            return Err(ApiError::conflict(
                "stopped",
                "gains cannot change in fault or e-stop; reset first",
            ));
        }
    }
    {
        // One lock across read, validate, send and write: concurrent PUTs cannot lose updates,
        // and all strategies' changes reach the control thread as one command or not at all.
        let mut current = lock(&s.gains);
        let mut next = *current;
        for (sname, gains) in &body.0 {
            let st = kind
                .strategy(sname)
                .map_err(|e| ApiError::invalid("unknown_strategy", e))?;
            for (g, v) in gains {
                next[st]
                    .set(kind, st, g, *v)
                    .map_err(|e| ApiError::invalid("invalid_gain", format!("{sname}.{e}")))?;
            }
        }
        s.live
            .send(Command::SetAllGains(Box::new(next)))
            .map_err(|_| ApiError::busy("the control thread's command queue is full; try again"))?;
        *current = next;
    }
    Ok(axum::Json(gains_doc(&s)))
}

#[utoipa::path(get, path = "/api/strategy", responses((status = 200, description = "The active strategy and the rig's strategies", body = Object)))]
/// The active strategy.
pub async fn get_strategy(State(s): State<AppState>) -> axum::Json<Value> {
    let active = s.live.status().map(|st| st.strategy.name());
    axum::Json(json!({
        "strategy": active,
        "available": s.kind().strategies().iter().map(|x| x.name()).collect::<Vec<_>>(),
    }))
}

/// `PUT /api/strategy`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PutStrategy {
    /// A strategy of the rig (`single`, `dual`, `double-dual`).
    pub strategy: String,
}

#[utoipa::path(put, path = "/api/strategy", request_body = PutStrategy,
    responses((status = 200, description = "The strategy is switched (bumplessly while running)", body = Object),
              (status = 422, description = "Not a strategy of this rig", body = Object)))]
/// Switches strategy, bumplessly.
pub async fn put_strategy(
    State(s): State<AppState>,
    Json(b): Json<PutStrategy>,
) -> ApiResult<axum::Json<Value>> {
    let st = s
        .kind()
        .strategy(&b.strategy)
        .map_err(|e| ApiError::invalid("unknown_strategy", e))?;
    rig_free(&s)?;
    {
        let mut live = lock(&s.live_strategy);
        s.live
            .send(Command::SetStrategy(st))
            .map_err(|_| ApiError::busy("the control thread's command queue is full; try again"))?;
        *live = Some(st);
    }
    Ok(axum::Json(json!({
        "strategy": st.name(),
        "available": s.kind().strategies().iter().map(|x| x.name()).collect::<Vec<_>>(),
    })))
}

/// `POST /api/run`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PostRun {
    /// A trajectory: an upload's name, or a spec as text or as an object.
    pub trajectory: TrajectoryRef,
    /// Switch to this strategy first.
    pub strategy: Option<String>,
}

fn require_idle(s: &AppState) -> ApiResult<()> {
    match s.live.status().map(|st| st.state) {
        Some(controller::live::State::Idle) => Ok(()),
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
    responses((status = 202, description = "The run starts on the next tick (after an approach move to its start)", body = Object),
              (status = 409, description = "The rig is not idle", body = Object),
              (status = 422, description = "Unknown strategy, or an invalid or unreachable trajectory", body = Object)))]
/// Starts a live run.
pub async fn post_run(State(s): State<AppState>, Json(b): Json<PostRun>) -> ApiResult<Response> {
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
    if s.trials_pending.load(Ordering::Relaxed) > 0 && lock(&s.rig_trial).is_some() {
        return Err(ApiError::conflict(
            "not_idle",
            "a trial is running on the rig",
        ));
    }
    // The control thread decides: the start carries its strategy (switched as the run starts),
    // and the answer waits for the thread's acceptance or refusal, so two concurrent starts
    // cannot both be accepted.
    let id = s.next_run.fetch_add(1, Ordering::Relaxed);
    let (tx, rx) = tokio::sync::oneshot::channel();
    lock(&s.run_waiters).insert(id, (tx, name.clone()));
    let run = LiveRun {
        id,
        plan: Plan::clone(&plan),
        strategy,
    };
    if s.live.send(Command::Start(Box::new(run))).is_err() {
        lock(&s.run_waiters).remove(&id);
        return Err(ApiError::busy("the control thread's command queue is full"));
    }
    let answer = tokio::time::timeout(std::time::Duration::from_secs(2), rx).await;
    lock(&s.run_waiters).remove(&id);
    match answer {
        Ok(Ok(None)) => {
            if let Some(st) = strategy {
                *lock(&s.live_strategy) = Some(st);
            }
            Ok((
                StatusCode::ACCEPTED,
                axum::Json(json!({"run_id": id, "trajectory": name})),
            )
                .into_response())
        }
        Ok(Ok(Some(why))) => Err(ApiError::conflict(
            "not_idle",
            format!("the control thread refused the run: {why}"),
        )),
        _ => Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "control_busy",
            "the control thread did not answer the start within 2 s",
        )),
    }
}

async fn command(s: &AppState, c: Command) -> ApiResult<axum::Json<Value>> {
    s.live
        .send(c)
        .map_err(|_| ApiError::busy("the control thread's command queue is full"))?;
    Ok(axum::Json(settled_status(s).await))
}

/// The status once the control loop has published a snapshot taken after the command was sent
/// (snapshots come every 20 ticks), so the answer shows the command's effect; at most 200 ms.
async fn settled_status(s: &AppState) -> Value {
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
    s.status_json()
}

#[utoipa::path(post, path = "/api/run/stop", responses((status = 200, description = "Stopping; the status", body = Object), (status = 409, description = "No run", body = Object)))]
/// Stops the live run (the rig holds where it was).
pub async fn run_stop(State(s): State<AppState>) -> ApiResult<axum::Json<Value>> {
    running(&s)?;
    command(&s, Command::Stop).await
}

#[utoipa::path(post, path = "/api/run/pause", responses((status = 200, description = "Paused; the status", body = Object), (status = 409, description = "Not running", body = Object)))]
/// Pauses the live run.
pub async fn run_pause(State(s): State<AppState>) -> ApiResult<axum::Json<Value>> {
    running(&s)?;
    command(&s, Command::Pause).await
}

#[utoipa::path(post, path = "/api/run/resume", responses((status = 200, description = "Resumed; the status", body = Object), (status = 409, description = "Not paused", body = Object)))]
/// Resumes a paused run.
pub async fn run_resume(State(s): State<AppState>) -> ApiResult<axum::Json<Value>> {
    match s.live.status().map(|st| st.state) {
        Some(controller::live::State::Paused) => command(&s, Command::Resume).await,
        _ => Err(ApiError::conflict("not_paused", "the run is not paused")),
    }
}

fn running(s: &AppState) -> ApiResult<()> {
    match s.live.status().map(|st| st.state) {
        Some(controller::live::State::Running | controller::live::State::Paused) => Ok(()),
        _ => Err(ApiError::conflict("not_running", "there is no run")),
    }
}

#[utoipa::path(post, path = "/api/estop", responses((status = 200, description = "E-stop latched (within two control ticks); the status. Open to viewers: anyone who sees danger may stop the rig", body = Object)))]
/// Latches an emergency stop.
pub async fn estop(State(s): State<AppState>) -> axum::Json<Value> {
    s.live.estop();
    axum::Json(settled_status(&s).await)
}

#[utoipa::path(post, path = "/api/reset", responses((status = 200, description = "Cleared; the rig holds where it is", body = Object), (status = 409, description = "Nothing to reset", body = Object)))]
/// Clears a fault or an e-stop.
pub async fn reset(State(s): State<AppState>) -> ApiResult<axum::Json<Value>> {
    match s.live.status().map(|st| st.state) {
        Some(controller::live::State::Fault | controller::live::State::Estop) => {
            s.live.reset().map_err(|_| {
                ApiError::busy("the control thread's command queue is full; try again")
            })?;
            Ok(axum::Json(settled_status(&s).await))
        }
        _ => Err(ApiError::conflict(
            "not_stopped",
            "reset clears only a fault or an e-stop",
        )),
    }
}

/// 409 while a trial runs on the rig: it has taken the rig's strategy and gains.
pub(crate) fn rig_free(s: &AppState) -> ApiResult<()> {
    if lock(&s.rig_trial).is_some() {
        return Err(ApiError::conflict(
            "rig_busy",
            "a trial is running on the rig; its strategy and gains are the trial's until it ends",
        ));
    }
    Ok(())
}

/// The gains a fresh console starts with.
pub fn default_gains(kind: controller::rig::RigKind) -> controller::strategy::GainSet {
    controller::strategy::GainSet::defaults(kind)
}
