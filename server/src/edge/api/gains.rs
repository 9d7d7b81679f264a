//! `GET`/`PUT /api/gains` and `GET`/`PUT /api/strategy`.

use super::{rig_free, ApiResult};
use crate::doc::wire::{self, GainRange, GainsDoc, StrategyDoc};
use crate::error::{ApiError, Json};
use crate::service::state::AppState;
use axum::extract::State;
use controller::envelope;
use controller::live::State as Loop;
use controller::rig::Strategy;
use controller::strategy::{gain_defs, GainSet, Gains};
use serde::Deserialize;
use std::collections::BTreeMap;
use utoipa::ToSchema;

fn gains_doc(s: &AppState) -> GainsDoc {
    let kind = s.kind();
    let gains = s.console.gains();
    let defaults = GainSet::defaults(kind);
    let (mut values, mut schema) = (BTreeMap::new(), BTreeMap::new());
    for &st in kind.strategies() {
        let g = gains[st];
        let defs = gain_defs(kind, st);
        let v = defs
            .iter()
            .map(|d| {
                (
                    d.name,
                    wire::num(g.get(kind, st, d.name).unwrap_or(f64::NAN)),
                )
            })
            .collect();
        let sc = defs
            .iter()
            .map(|d| {
                let r = GainRange {
                    unit: d.unit,
                    min: d.min,
                    max: d.max,
                    doc: d.doc,
                    default: wire::num(defaults[st].get(kind, st, d.name).unwrap_or(f64::NAN)),
                };
                (d.name, r)
            })
            .collect();
        values.insert(st.name(), v);
        schema.insert(st.name(), sc);
    }
    GainsDoc {
        active: s.live.status().map(|st| st.strategy.into()),
        gains: values,
        schema,
    }
}

#[utoipa::path(get, path = "/api/gains", responses((status = 200, description = "Gains of every strategy, with units and ranges", body = GainsDoc)))]
/// Gains of every strategy.
pub async fn get_gains(State(s): State<AppState>) -> axum::Json<GainsDoc> {
    axum::Json(gains_doc(&s))
}

/// `PUT /api/gains`: `{"dual": {"kpo": 0.8}}`.
#[derive(Deserialize, ToSchema)]
#[schema(example = json!({"dual": {"kpo": 0.8}}))]
pub struct PutGains(pub BTreeMap<String, BTreeMap<String, f64>>);

#[utoipa::path(put, path = "/api/gains", request_body = PutGains,
    responses((status = 200, description = "The gains after the change", body = GainsDoc),
              (status = 409, description = "A trial is running on the rig (`rig_busy`), the rig is in fault or e-stop (`stopped`), or a real rig is running (`running`)"),
              (status = 422, description = "An unknown strategy or gain, or a value outside its range; on a real rig, limp gains (`limp_gains`) or gains unstable on the calibrated twin with the rig's loop delay (`unstable_gains`); nothing changed")))]
/// Changes a subset of the gains; they act on the next control tick.
pub async fn put_gains(
    State(s): State<AppState>,
    Json(body): Json<PutGains>,
) -> ApiResult<axum::response::Response> {
    use axum::response::IntoResponse;
    let before = s.console.gains();
    apply_gains(&s, &body.0)?;
    let diff = gains_diff(s.kind(), &before, &s.console.gains());
    let mut r = axum::Json(gains_doc(&s)).into_response();
    r.extensions_mut().insert(crate::error::AuditNote(diff));
    Ok(r)
}

/// What changed between two gain sets, for the audit trail: `dual.kpo 0.5 -> 0.8, ...`.
pub(crate) fn gains_diff(
    kind: controller::rig::RigKind,
    before: &GainSet,
    after: &GainSet,
) -> String {
    let mut out = Vec::new();
    for &st in kind.strategies() {
        for d in gain_defs(kind, st) {
            let (a, b) = (
                before[st].get(kind, st, d.name),
                after[st].get(kind, st, d.name),
            );
            if a != b {
                let show = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v}"));
                out.push(format!(
                    "{}.{} {} -> {}",
                    st.name(),
                    d.name,
                    show(a),
                    show(b)
                ));
            }
        }
    }
    if out.is_empty() {
        "no gain changed".into()
    } else {
        out.join(", ")
    }
}

/// Applies gain changes (`{STRATEGY: {GAIN: value}}`) as one command, all or nothing; the one
/// path of `PUT /api/gains` and the Foxglove endpoint's parameters.
pub(crate) fn apply_gains(
    s: &AppState,
    body: &BTreeMap<String, BTreeMap<String, f64>>,
) -> ApiResult<()> {
    let kind = s.kind();
    rig_free(s)?;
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
    // A real rig's gains are checked on the twin first, outside the lock (a simulation of a
    // few milliseconds per strategy), on the gains as they are now with the body applied.
    let checked = if s.live.plant() != "sim" {
        let proposed = with_body(kind, s.console.gains(), body)?;
        for sname in body.keys() {
            let st = kind
                .strategy(sname)
                .map_err(|e| ApiError::invalid("unknown_strategy", e))?;
            for_real_rig(s, st, &proposed[st])?;
        }
        Some(proposed)
    } else {
        None
    };
    // One lock across read, validate, send and write (the console's): concurrent PUTs cannot
    // lose updates, and all strategies' changes reach the control thread as one command or not
    // at all.
    s.console.change_gains(|current| {
        let next = with_body(kind, current, body)?;
        if checked.is_some_and(|c| c != next) {
            return Err(ApiError::conflict(
                "gains_changed",
                "the gains changed while these were checked on the twin; send them again",
            ));
        }
        Ok(next)
    })?;
    Ok(())
}

/// `current` with the body's changes, each checked against its range.
fn with_body(
    kind: controller::rig::RigKind,
    current: GainSet,
    body: &BTreeMap<String, BTreeMap<String, f64>>,
) -> ApiResult<GainSet> {
    let mut next = current;
    for (sname, gains) in body {
        let st = kind
            .strategy(sname)
            .map_err(|e| ApiError::invalid("unknown_strategy", e))?;
        for (g, v) in gains {
            next[st]
                .set(kind, st, g, *v)
                .map_err(|e| ApiError::invalid("invalid_gain", format!("{sname}.{e}")))?;
        }
    }
    Ok(next)
}

/// A real rig takes gains only while no run moves it, and only gains that are not limp and are
/// stable on the calibrated twin with the rig's measured loop delay
/// (`controller::envelope`: a short simulation of the twin).
fn for_real_rig(s: &AppState, st: Strategy, g: &Gains) -> ApiResult<()> {
    let status = s.live.status();
    if status.is_some_and(|x| matches!(x.state, Loop::Running | Loop::Paused)) {
        return Err(ApiError::conflict(
            "running",
            "a real rig's gains change only while no run moves it: stop the run first",
        ));
    }
    twin_check(s, st, g)
}

/// The twin's check of a gain set for this console's real rig, with the rig's measured loop
/// delay (at least one tick): 422 `limp_gains` or `unstable_gains` with the sentence. Also what
/// a trial on the rig is checked with.
pub(crate) fn twin_check(s: &AppState, st: Strategy, g: &Gains) -> ApiResult<()> {
    let delay = s
        .live
        .status()
        .map_or(1, |x| x.loop_delay_ticks as usize)
        .max(1);
    envelope::check(s.kind(), &s.cfg.params, s.live.rate_hz(), st, g, delay).map_err(|e| {
        let code = match e {
            envelope::GainRefusal::Limp { .. } => "limp_gains",
            envelope::GainRefusal::Unstable { .. } => "unstable_gains",
        };
        ApiError::invalid(code, e.to_string())
    })
}

fn strategy_doc(s: &AppState, active: Option<wire::Strategy>) -> StrategyDoc {
    StrategyDoc {
        strategy: active,
        available: wire::names::strategies(s.kind()),
    }
}

#[utoipa::path(get, path = "/api/strategy", responses((status = 200, description = "The active strategy and the rig's strategies", body = StrategyDoc)))]
/// The active strategy.
pub async fn get_strategy(State(s): State<AppState>) -> axum::Json<StrategyDoc> {
    let active = s.live.status().map(|st| st.strategy.into());
    axum::Json(strategy_doc(&s, active))
}

/// `PUT /api/strategy`.
#[derive(Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct PutStrategy {
    /// A strategy of the rig.
    #[schema(value_type = crate::doc::wire::Strategy)]
    pub strategy: String,
}

#[utoipa::path(put, path = "/api/strategy", request_body = PutStrategy,
    responses((status = 200, description = "The strategy is switched (bumplessly while running)", body = StrategyDoc),
              (status = 409, description = "A trial is running on the rig (`rig_busy`)"),
              (status = 422, description = "Not a strategy of this rig (`unknown_strategy`)")))]
/// Switches strategy, bumplessly.
pub async fn put_strategy(
    State(s): State<AppState>,
    Json(b): Json<PutStrategy>,
) -> ApiResult<axum::Json<StrategyDoc>> {
    let st = s
        .kind()
        .strategy(&b.strategy)
        .map_err(|e| ApiError::invalid("unknown_strategy", e))?;
    rig_free(&s)?;
    s.console.choose_strategy(st)?;
    Ok(axum::Json(strategy_doc(&s, Some(st.into()))))
}
