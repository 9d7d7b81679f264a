//! The step response of a stored `step` trial's repeats (`runs[].step` of
//! `GET /api/trials/{id}`): each repeat's series read back and handed, axis by axis and source
//! by source, to [`controller::step::response`].

use crate::doc::wire::trials::StepDoc;
use crate::store::{Store, StoreError};
use controller::step::{response, SETTLING_BAND};
use controller::trial::{sources, Source};
use std::collections::BTreeMap;

/// Step metrics by source, then axis (`roll_deg`).
pub type StepMetrics = BTreeMap<String, BTreeMap<String, StepDoc>>;

/// Whether a trajectory name is a step's (`step`, or a `step:...` spec): the runs whose
/// samples have a step response.
pub fn is_step(trajectory: &str) -> bool {
    trajectory == "step" || trajectory.starts_with("step:")
}

/// How a source's measured channels are named (`roll_fb_deg`, `x_tab_mm`, ...).
fn suffix(src: Source) -> &'static str {
    match src {
        Source::Computed => "fb",
        Source::Imu => "imu",
        Source::Tablet => "tab",
        Source::Truth => "true",
    }
}

/// The step response of one stored series, or None when it has no step.
pub fn of_series(
    kind: controller::rig::RigKind,
    series: &crate::doc::series::Series,
) -> Option<StepMetrics> {
    let t = &series.t_s;
    let widen = |c: &[f32]| c.iter().map(|&v| f64::from(v)).collect::<Vec<f64>>();
    let mut out = StepMetrics::new();
    for (src, chans) in sources(kind) {
        for ch in chans.iter().filter(|c| c.name != "path_mm") {
            let Some((base, unit)) = ch.name.rsplit_once('_') else {
                continue;
            };
            let (Some(d), Some(m)) = (
                series.col(&format!("{base}_d_{unit}")),
                series.col(&format!("{base}_{}_{unit}", suffix(*src))),
            ) else {
                continue;
            };
            if let Some(r) = response(t, &widen(d), &widen(m), SETTLING_BAND) {
                let num = crate::doc::wire::num;
                out.entry(src.name().to_string()).or_default().insert(
                    ch.name.to_string(),
                    StepDoc {
                        amplitude: num(r.amplitude),
                        rise_s: r.rise_s.and_then(num),
                        overshoot_pct: num(r.overshoot_pct),
                        settling_s: r.settling_s.and_then(num),
                        final_value: num(r.final_value),
                        steady_state_error: num(r.steady_state_error),
                        peak_pct: num(r.peak_pct),
                        reason: r.rise_s.is_none().then(|| short_of(&r, unit)),
                    },
                );
            }
        }
    }
    (!out.is_empty()).then_some(out)
}

/// Why a response has no rise time, in a sentence: how far it got and where it ended.
fn short_of(r: &controller::step::StepResponse, unit: &str) -> String {
    let end_pct = 100.0 * (r.amplitude - r.steady_state_error) / r.amplitude;
    format!(
        "never reached 90 % of the step: at most {:.0} %, and {:.0} % at the end of the hold \
         (final value {:.2} {unit}, steady-state error {:.2} {unit})",
        r.peak_pct, end_pct, r.final_value, r.steady_state_error
    )
}

/// The step metrics of each repeat `(strategy, repeat)` of trial `id`, in order.
pub fn of_repeats(
    store: &Store,
    kind: controller::rig::RigKind,
    id: i64,
    keys: &[(String, u32)],
) -> Result<Vec<Option<StepMetrics>>, StoreError> {
    keys.iter()
        .map(|(strategy, repeat)| {
            Ok(store
                .series(kind, id, strategy, *repeat, None)?
                .and_then(|series| of_series(kind, &series)))
        })
        .collect()
}
