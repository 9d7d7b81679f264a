//! The tuning documents: a tuning's result (`labconsole tune --json` prints the same type),
//! and a queued, running or finished tuning of `POST /api/tunes`.

use controller::tune::{truth_rms_name, TuneConfig, Tuned, Variant};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// A tuned gain: where the search started and what it proposes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct GainChange {
    /// The start value.
    pub start: f64,
    /// The proposed value.
    pub tuned: f64,
}

/// The objective: how the variants combine, and of what.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Objective {
    /// `worst` or `mean`.
    pub aggregate: String,
    /// The truth RMS it is taken of, with its unit.
    pub of: String,
}

/// The held-out check.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct HeldOut {
    /// The objective's aggregate over them at the start gains (`null`: they fault).
    pub before: Option<f64>,
    /// ... and at the proposed gains.
    pub after: f64,
    /// The variants: each parameter's value and the runs' `seed`.
    pub variants: Vec<BTreeMap<String, f64>>,
}

/// One evaluation of the search.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneStep {
    /// The candidate's tuned gains.
    pub gains: BTreeMap<String, f64>,
    /// Its objective (`null`: infeasible).
    pub objective: Option<f64>,
    /// Why it is infeasible: the fault's sentence and the variant (`null`: feasible).
    pub infeasible: Option<String>,
}

/// A tuning's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneResult {
    /// The rig.
    pub rig: String,
    /// The strategy tuned.
    pub strategy: String,
    /// The trajectory spec.
    pub trajectory: String,
    /// The objective.
    pub objective: Objective,
    /// The tuned gains, by name.
    pub gains: BTreeMap<String, GainChange>,
    /// The objective over the search's variants at the start gains (`null`: they fault).
    pub before: Option<f64>,
    /// ... and at the proposed gains.
    pub after: f64,
    /// The held-out check.
    pub held_out: HeldOut,
    /// The search's variants.
    pub training: Vec<BTreeMap<String, f64>>,
    /// Every evaluation of the search, in order.
    pub trace: Vec<TuneStep>,
}

fn variant(cfg: &TuneConfig, v: &Variant) -> BTreeMap<String, f64> {
    let mut o: BTreeMap<String, f64> = cfg
        .robust
        .iter()
        .zip(&v.values)
        .map(|(r, x)| (r.def.name.to_string(), *x))
        .collect();
    o.insert("seed".into(), v.seed as f64);
    o
}

impl TuneResult {
    /// The document of a tuning of `trajectory`.
    pub fn of(cfg: &TuneConfig, trajectory: &str, t: &Tuned) -> TuneResult {
        let names: Vec<&str> = cfg.gains.iter().map(|d| d.name).collect();
        let by_name = |values: &[f64]| -> BTreeMap<String, f64> {
            names
                .iter()
                .zip(values)
                .map(|(n, v)| (n.to_string(), *v))
                .collect()
        };
        TuneResult {
            rig: cfg.kind.name().into(),
            strategy: cfg.strategy.name().into(),
            trajectory: trajectory.into(),
            objective: Objective {
                aggregate: cfg.aggregate.name().into(),
                of: truth_rms_name(cfg.kind).into(),
            },
            gains: names
                .iter()
                .zip(t.start_values.iter().zip(&t.values))
                .map(|(n, (s, v))| {
                    (
                        n.to_string(),
                        GainChange {
                            start: *s,
                            tuned: *v,
                        },
                    )
                })
                .collect(),
            before: t.before,
            after: t.after,
            held_out: HeldOut {
                before: t.held_before,
                after: t.held_after,
                variants: t.held.iter().map(|v| variant(cfg, v)).collect(),
            },
            training: t.training.iter().map(|v| variant(cfg, v)).collect(),
            trace: t
                .trace
                .iter()
                .map(|s| TuneStep {
                    gains: by_name(&s.values),
                    objective: s.objective,
                    infeasible: s.fault.clone(),
                })
                .collect(),
        }
    }
}

/// Where a tuning is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TuneState {
    /// Waiting for the one before it.
    Queued,
    /// Searching.
    Running,
    /// Finished: `result` holds it.
    Done,
    /// Failed: `error` says why.
    Failed,
}

impl TuneState {
    /// Every tuning state.
    pub const ALL: [TuneState; 4] = [
        TuneState::Queued,
        TuneState::Running,
        TuneState::Done,
        TuneState::Failed,
    ];

    /// The wire name (`queued`, `running`, `done`, `failed`), as the store records it too.
    pub fn name(self) -> &'static str {
        match self {
            TuneState::Queued => "queued",
            TuneState::Running => "running",
            TuneState::Done => "done",
            TuneState::Failed => "failed",
        }
    }

    /// The state of a wire name.
    pub fn from_name(name: &str) -> Option<TuneState> {
        TuneState::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// A tuning of `POST /api/tunes`, as `GET /api/tunes/{id}` answers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneDoc {
    /// Its id in the store (ids continue across restarts).
    pub id: u64,
    /// Where it is.
    pub state: TuneState,
    /// Evaluations of the search so far.
    pub evaluations: usize,
    /// The search's iterations (each takes about one or two evaluations).
    pub iterations: u64,
    /// Why it failed.
    pub error: Option<String>,
    /// The result, when done.
    pub result: Option<TuneResult>,
}

/// `GET /api/tunes`: the newest 32 tunings in the store, newest first.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneList {
    /// The tunings.
    pub tunes: Vec<TuneDoc>,
}

/// `DELETE /api/tunes/{id}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct TuneDeleted {
    /// The id deleted.
    pub deleted: u64,
}
