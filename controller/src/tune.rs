//! Auto-tuning of a strategy's gains: a robust objective (the worst or the mean `truth` RMS
//! over a set of plant variants) minimised by Nelder–Mead (`argmin`) in log-scaled gain
//! coordinates, where a candidate that would trip the live rig's safety checks on any variant
//! is infeasible ([`crate::guarded`]). The result is checked on held-out variants that the
//! search never saw.

use crate::guarded::{run_guarded, Guarded};
use crate::params::{ParamDef, PlantParams};
use crate::rig::{Plan, RigKind, Strategy};
use crate::spec::SpecError;
use crate::strategy::{gain_defs, GainDef, Gains};
use crate::trial::{sources, Metrics, Source, TrialSpec};
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use rand::{Rng, SeedableRng};
use std::sync::Mutex;

/// The `truth` channels whose RMS (edge units) is the headline figure: MaPaMan-I roll and
/// pitch (deg), the 3-RRR path (mm).
pub fn truth_channels(kind: RigKind) -> &'static [&'static str] {
    match kind {
        RigKind::Mapaman => &["roll_deg", "pitch_deg"],
        RigKind::Rrr3 => &["path_mm"],
    }
}

/// The headline `truth` RMS of a trial, edge units: the mean over [`truth_channels`] of
/// their RMS. A sweep's summary ranks by it; the tuner minimises it. `None` without truth.
pub fn truth_rms(kind: RigKind, m: &Metrics) -> Option<f64> {
    let chans = sources(kind)
        .iter()
        .find(|(s, _)| *s == Source::Truth)
        .map(|(_, c)| *c)?;
    let names = truth_channels(kind);
    let mut sum = 0.0;
    for name in names {
        let ch = chans.iter().find(|c| c.name == *name)?;
        sum += ch.unit.from_si(m.get(Source::Truth, name)?.rms);
    }
    Some(sum / names.len() as f64)
}

/// What [`truth_rms`] measures, for reports.
pub fn truth_rms_name(kind: RigKind) -> &'static str {
    match kind {
        RigKind::Mapaman => "truth RMS, mean of roll and pitch (deg)",
        RigKind::Rrr3 => "truth RMS of the path error (mm)",
    }
}

/// How the variants' values combine into the objective.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Aggregate {
    /// The largest.
    Worst,
    /// The mean.
    Mean,
}

impl Aggregate {
    /// The public name.
    pub fn name(self) -> &'static str {
        match self {
            Aggregate::Worst => "worst",
            Aggregate::Mean => "mean",
        }
    }

    fn of(self, v: &[f64]) -> f64 {
        match self {
            Aggregate::Worst => v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            Aggregate::Mean => v.iter().sum::<f64>() / v.len() as f64,
        }
    }
}

/// One robustness axis: a plant parameter over a closed range (edge units).
#[derive(Clone, Copy)]
pub struct Robust {
    /// The parameter.
    pub def: &'static ParamDef,
    /// Lower end.
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
}

/// Plant parameters whose values are whole numbers: their levels and draws are too.
const INTEGER_PARAMS: [&str; 3] = ["mech_seed", "motor_encoder_on_output", "physics_hz"];

impl Robust {
    fn integer(&self) -> bool {
        INTEGER_PARAMS.contains(&self.def.name)
    }

    /// How many levels [`Robust::levels`] gives, without making them.
    fn level_count(&self) -> u64 {
        if self.lo == self.hi {
            1
        } else if self.integer() && self.hi - self.lo < 5.0 {
            (self.hi - self.lo) as u64 + 1
        } else if self.integer() {
            3
        } else {
            2
        }
    }

    /// The levels the search uses: every whole number of a short integer range (at most
    /// five), otherwise the two ends (and the middle of an integer range).
    fn levels(&self) -> Vec<f64> {
        if self.lo == self.hi {
            return vec![self.lo];
        }
        if self.integer() {
            let n = (self.hi - self.lo) as u64 + 1;
            if n <= 5 {
                return (0..n).map(|i| self.lo + i as f64).collect();
            }
            return vec![self.lo, ((self.lo + self.hi) / 2.0).round(), self.hi];
        }
        vec![self.lo, self.hi]
    }

    /// A value drawn from the range (whole numbers for integer parameters).
    fn draw(&self, u: f64) -> f64 {
        if self.integer() {
            (self.lo + (u * (self.hi - self.lo + 1.0)).floor()).min(self.hi)
        } else {
            self.lo + u * (self.hi - self.lo)
        }
    }
}

/// A plant variant: one value per robustness axis and the runs' seed.
#[derive(Debug, Clone, PartialEq)]
pub struct Variant {
    /// Values, in the order of [`TuneConfig::robust`].
    pub values: Vec<f64>,
    /// Base seed of its runs.
    pub seed: u64,
}

/// What to tune and how.
#[derive(Clone)]
pub struct TuneConfig {
    /// The rig.
    pub kind: RigKind,
    /// The strategy whose gains are tuned.
    pub strategy: Strategy,
    /// The planned trajectory.
    pub plan: Plan,
    /// The plant the variants vary.
    pub base: PlantParams,
    /// The gains the search starts from (the others stay as they are).
    pub start: Gains,
    /// The gains tuned (each with a positive start value).
    pub gains: Vec<&'static GainDef>,
    /// The robustness set's axes.
    pub robust: Vec<Robust>,
    /// Worst or mean over the variants.
    pub aggregate: Aggregate,
    /// Nelder–Mead iterations.
    pub iterations: u64,
    /// Runs per variant.
    pub repeats: u32,
    /// Seed of the search's runs (held-out runs get other seeds).
    pub seed: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Held-out variants drawn at random in the ranges.
    pub held_out: usize,
    /// Worker threads.
    pub workers: usize,
}

/// The gains a strategy's tuning varies by default: its own loops' gains that start above 0
/// in `start` (not the shared inner PD nor the filter cut-off); for the single loop, or when
/// none of its own starts above 0, the inner PD's (the search scales gains from a positive
/// start).
pub fn default_gains(kind: RigKind, s: Strategy, start: &Gains) -> Vec<&'static GainDef> {
    let g = *start;
    let defs = gain_defs(kind, s);
    let positive = |d: &&GainDef| g.get(kind, s, d.name).is_some_and(|v| v > 0.0);
    let own: Vec<&GainDef> = defs
        .iter()
        .filter(|d| !matches!(d.name, "kp" | "kd" | "deriv_cutoff_hz"))
        .filter(positive)
        .collect();
    if !own.is_empty() {
        return own;
    }
    defs.iter()
        .filter(|d| matches!(d.name, "kp" | "kd"))
        .filter(positive)
        .collect()
}

/// Why a tuning is refused or fails.
#[derive(Debug, thiserror::Error)]
pub enum TuneError {
    /// A robustness item that is not `KEY=LO..HI`.
    #[error("`{0}` is not KEY=LO..HI")]
    NotRange(String),
    /// A robustness key that names no plant parameter.
    #[error("`{0}` is not a plant parameter (see docs/CLI.md)")]
    NotParameter(String),
    /// A range's end that is not a number.
    #[error("{key}: `{text}` is not a number")]
    NotNumber {
        /// The parameter.
        key: String,
        /// The end's text.
        text: String,
    },
    /// A range whose top is below its bottom.
    #[error("{key}: the range {lo}..{hi} is empty")]
    EmptyRange {
        /// The parameter.
        key: String,
        /// Bottom.
        lo: f64,
        /// Top.
        hi: f64,
    },
    /// A whole-number parameter given fractions.
    #[error("{key} takes whole numbers, not {lo}..{hi}")]
    NotWhole {
        /// The parameter.
        key: String,
        /// Bottom.
        lo: f64,
        /// Top.
        hi: f64,
    },
    /// A range's end that the parameter refuses.
    #[error("{key}: {why}")]
    Parameter {
        /// The parameter.
        key: String,
        /// Why.
        why: SpecError,
    },
    /// A parameter named twice.
    #[error("{0} is named twice")]
    Twice(String),
    /// An empty robustness set.
    #[error("name at least one KEY=LO..HI")]
    NoRange,
    /// No gain of the strategy starts above 0.
    #[error("every gain of {0} that a tuning varies starts at 0; name the gains to tune")]
    AllZero(&'static str),
    /// A gain the strategy does not have.
    #[error("strategy {strategy} has no gain `{gain}`")]
    NoGain {
        /// The strategy.
        strategy: &'static str,
        /// The name given.
        gain: String,
    },
    /// A named gain that starts at 0.
    #[error("{0} starts at 0; the search scales gains from a positive start")]
    ZeroStart(&'static str),
    /// A variant whose parameters the plant refuses.
    #[error("{what} {{{variant}}}: {why}")]
    Variant {
        /// "a search variant" or "a held-out variant".
        what: &'static str,
        /// The variant, `KEY=V,...`.
        variant: String,
        /// Why.
        why: SpecError,
    },
    /// A variant whose plant cannot be built.
    #[error("{what} {{{variant}}} cannot run: {why}")]
    CannotRun {
        /// "a search variant" or "a held-out variant".
        what: &'static str,
        /// The variant, `KEY=V,...`.
        variant: String,
        /// Why.
        why: crate::plant::PlantError,
    },
    /// Nothing to tune.
    #[error("no gains to tune (each needs a positive start value)")]
    NoGains,
    /// The optimiser itself failed (or the tuning was cancelled).
    #[error("the optimiser failed: {0}")]
    Optimiser(argmin::core::Error),
    /// No candidate, not even the start, is feasible everywhere.
    #[error("no candidate is feasible on every variant, the start gains included ({0})")]
    NoneFeasible(String),
}

/// Parses a robustness set, `KEY=LO..HI,KEY=V`, each parameter and end checked on the rig as
/// `--set` checks it.
pub fn parse_robust(kind: RigKind, text: &str) -> Result<Vec<Robust>, TuneError> {
    let mut out: Vec<Robust> = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (key, range) = item
            .split_once('=')
            .ok_or_else(|| TuneError::NotRange(trajectories::quote(item).to_string()))?;
        let key = key.trim();
        let def = crate::params::plant_param(key)
            .ok_or_else(|| TuneError::NotParameter(trajectories::quote(key).to_string()))?;
        let (lo, hi) = match range.split_once("..") {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (range.trim(), range.trim()),
        };
        let num = |s: &str| {
            s.parse::<f64>().map_err(|_| TuneError::NotNumber {
                key: key.into(),
                text: trajectories::quote(s).to_string(),
            })
        };
        let (lo, hi) = (num(lo)?, num(hi)?);
        if hi < lo {
            return Err(TuneError::EmptyRange {
                key: key.into(),
                lo,
                hi,
            });
        }
        if INTEGER_PARAMS.contains(&def.name) && (lo.fract() != 0.0 || hi.fract() != 0.0) {
            return Err(TuneError::NotWhole {
                key: key.into(),
                lo,
                hi,
            });
        }
        let mut p = PlantParams::for_rig(kind);
        let at = |e| TuneError::Parameter {
            key: key.into(),
            why: e,
        };
        p.set(key, lo).map_err(at)?;
        p.set(key, hi).map_err(at)?;
        if out.iter().any(|r| r.def.name == def.name) {
            return Err(TuneError::Twice(key.into()));
        }
        out.push(Robust { def, lo, hi });
    }
    if out.is_empty() {
        return Err(TuneError::NoRange);
    }
    Ok(out)
}

/// The gains to tune by name (none: [`default_gains`]), each a gain of the strategy with a
/// positive start value.
pub fn resolve_gains(
    kind: RigKind,
    s: Strategy,
    start: &Gains,
    names: &[String],
) -> Result<Vec<&'static GainDef>, TuneError> {
    if names.is_empty() {
        let d = default_gains(kind, s, start);
        if d.is_empty() {
            return Err(TuneError::AllZero(s.name()));
        }
        return Ok(d);
    }
    let mut out: Vec<&'static GainDef> = Vec::new();
    for n in names {
        let d = gain_defs(kind, s)
            .iter()
            .find(|d| d.name == n.trim())
            .ok_or_else(|| TuneError::NoGain {
                strategy: s.name(),
                gain: trajectories::quote(n).to_string(),
            })?;
        if start.get(kind, s, d.name).is_none_or(|v| v <= 0.0) {
            return Err(TuneError::ZeroStart(d.name));
        }
        if !out.iter().any(|x| x.name == d.name) {
            out.push(d);
        }
    }
    Ok(out)
}

/// One evaluation of the search.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The candidate's tuned gains, in the order of [`TuneConfig::gains`].
    pub values: Vec<f64>,
    /// Its objective, or `None` when it is infeasible.
    pub objective: Option<f64>,
    /// Why it is infeasible (a fault's sentence, with the variant).
    pub fault: Option<String>,
}

/// The result of a tuning.
#[derive(Debug, Clone)]
pub struct Tuned {
    /// The proposed gains (all of the strategy's).
    pub gains: Gains,
    /// The tuned gains' start values.
    pub start_values: Vec<f64>,
    /// Their proposed values.
    pub values: Vec<f64>,
    /// The objective at the start gains over the search's variants (`None`: they fault).
    pub before: Option<f64>,
    /// ... and at the proposed gains.
    pub after: f64,
    /// The same aggregate over the held-out variants, at the start gains ...
    pub held_before: Option<f64>,
    /// ... and at the proposed gains.
    pub held_after: f64,
    /// The search's variants.
    pub training: Vec<Variant>,
    /// The held-out variants.
    pub held: Vec<Variant>,
    /// Every evaluation, in order.
    pub trace: Vec<Step>,
}

impl TuneConfig {
    /// How many variants [`TuneConfig::training`] makes (saturating), so that a caller can
    /// refuse a set too large before any is made.
    pub fn training_len(&self) -> u64 {
        self.robust
            .iter()
            .fold(1u64, |n, r| n.saturating_mul(r.level_count()))
    }

    /// Checks that every variant, of the search and held out, makes a plant that runs (a
    /// physics rate that the control rate divides, say), before anything runs; the error names
    /// the variant. Call after [`TuneConfig::training_len`] is known to be small.
    pub fn check_variants(&self) -> Result<(), TuneError> {
        for (what, v) in self
            .training()
            .into_iter()
            .map(|v| ("a search variant", v))
            .chain(
                self.held_out()
                    .into_iter()
                    .map(|v| ("a held-out variant", v)),
            )
        {
            let p = self.params_of(&v).map_err(|e| TuneError::Variant {
                what,
                variant: self.describe(&v),
                why: e,
            })?;
            crate::plant::Plant::new(self.kind, p, 0, self.rate_hz).map_err(|e| {
                TuneError::CannotRun {
                    what,
                    variant: self.describe(&v),
                    why: e,
                }
            })?;
        }
        Ok(())
    }

    /// The search's variants: every combination of the axes' levels, on the search seed.
    pub fn training(&self) -> Vec<Variant> {
        let mut out = vec![Vec::new()];
        for r in &self.robust {
            out = out
                .into_iter()
                .flat_map(|v: Vec<f64>| {
                    r.levels().into_iter().map(move |x| {
                        let mut v = v.clone();
                        v.push(x);
                        v
                    })
                })
                .collect();
        }
        out.into_iter()
            .map(|values| Variant {
                values,
                seed: self.seed,
            })
            .collect()
    }

    /// The held-out variants: values drawn uniformly in the ranges (seeded) and seeds the
    /// search does not use.
    pub fn held_out(&self) -> Vec<Variant> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(self.seed ^ 0x6865_6c64_2d6f_7574);
        (0..self.held_out)
            .map(|i| Variant {
                values: self.robust.iter().map(|r| r.draw(rng.random())).collect(),
                seed: crate::trial::run_seed(self.seed ^ 0x6865_6c64, 7_000 + i as u32),
            })
            .collect()
    }

    /// The strategy's gains with the tuned ones set to `values` (clamped to their ranges).
    pub fn gains_at(&self, values: &[f64]) -> Gains {
        let mut g = self.start;
        for (d, v) in self.gains.iter().zip(values) {
            let _ = g.set(self.kind, self.strategy, d.name, v.clamp(d.min, d.max));
        }
        g
    }

    fn start_values(&self) -> Vec<f64> {
        self.gains
            .iter()
            .map(|d| {
                self.start
                    .get(self.kind, self.strategy, d.name)
                    .unwrap_or(0.0)
            })
            .collect()
    }

    /// Evaluates gains on variants (in parallel): the aggregate truth RMS, or the first fault
    /// (stopping the other variants).
    pub fn evaluate(&self, gains: Gains, variants: &[Variant]) -> Result<f64, Infeasible> {
        let next = std::sync::atomic::AtomicUsize::new(0);
        let results: Mutex<Vec<(usize, Result<f64, Infeasible>)>> = Mutex::new(Vec::new());
        std::thread::scope(|s| {
            for _ in 0..self.workers.clamp(1, variants.len().max(1)) {
                s.spawn(|| loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some(v) = variants.get(i) else { break };
                    let r = self.evaluate_one(gains, v);
                    if r.is_err() {
                        next.store(variants.len(), std::sync::atomic::Ordering::Relaxed);
                    }
                    if let Ok(mut out) = results.lock() {
                        out.push((i, r));
                    }
                });
            }
        });
        let mut results = results.into_inner().unwrap_or_default();
        results.sort_by_key(|(i, _)| *i);
        let mut values = Vec::new();
        for (_, r) in results {
            values.push(r?);
        }
        Ok(self.aggregate.of(&values))
    }

    /// The base plant with a variant's values.
    fn params_of(&self, v: &Variant) -> Result<PlantParams, crate::spec::SpecError> {
        let mut p = self.base;
        for (r, x) in self.robust.iter().zip(&v.values) {
            p.set(r.def.name, *x)?;
        }
        Ok(p)
    }

    /// A variant as `KEY=V,KEY=V`.
    fn describe(&self, v: &Variant) -> String {
        self.robust
            .iter()
            .zip(&v.values)
            .map(|(r, x)| format!("{}={x}", r.def.name))
            .collect::<Vec<_>>()
            .join(",")
    }

    fn evaluate_one(&self, gains: Gains, v: &Variant) -> Result<f64, Infeasible> {
        let params = self.params_of(v).map_err(|e| Infeasible {
            why: e.to_string(),
            progress: 0.0,
        })?;
        let spec = TrialSpec {
            kind: self.kind,
            strategy: self.strategy,
            gains,
            params,
            rate_hz: self.rate_hz,
            repeats: self.repeats,
            seed: v.seed,
        };
        let what = || self.describe(v);
        match run_guarded(&spec, &self.plan) {
            Guarded::Ok(m) => truth_rms(self.kind, &m).ok_or_else(|| Infeasible {
                why: "the trial has no truth".into(),
                progress: 1.0,
            }),
            g @ Guarded::Fault { progress, .. } => Err(Infeasible {
                why: format!("faults on variant {{{}}}: {g}", what()),
                progress,
            }),
            g @ Guarded::Failed(_) => Err(Infeasible {
                why: format!("fails on variant {{{}}}: {g}", what()),
                progress: 0.0,
            }),
        }
    }
}

/// Why gains are infeasible, and how far the trial got before (0 to 1).
#[derive(Debug, Clone, PartialEq)]
pub struct Infeasible {
    /// The fault's sentence, with the variant.
    pub why: String,
    /// The share of the trial that ran before it.
    pub progress: f64,
}

/// The cost of a point z (log of value over start value per gain): the objective, or a large
/// value for an infeasible candidate, so the simplex moves away from it.
struct Objective<'a> {
    cfg: &'a TuneConfig,
    training: &'a [Variant],
    trace: Mutex<Vec<Step>>,
    on_step: &'a (dyn Fn(usize) -> bool + Sync),
}

/// The cost of infeasible gains: above any truth RMS, and lower the later they fault, so that
/// a simplex of infeasible points still moves towards feasible ones.
const INFEASIBLE: f64 = 1e6;

impl Objective<'_> {
    fn values(&self, z: &[f64]) -> Vec<f64> {
        self.cfg
            .gains
            .iter()
            .zip(self.cfg.start_values())
            .zip(z)
            .map(|((d, v0), z)| {
                let z = if z.is_finite() {
                    z.clamp(-10.0, 10.0)
                } else {
                    0.0
                };
                (v0 * z.exp()).clamp(d.min, d.max)
            })
            .collect()
    }
}

impl CostFunction for Objective<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, z: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        let values = self.values(z);
        let r = self.cfg.evaluate(self.cfg.gains_at(&values), self.training);
        let cost = match &r {
            Ok(v) => *v,
            Err(e) => INFEASIBLE * (2.0 - e.progress),
        };
        let step = Step {
            values,
            objective: r.as_ref().ok().copied(),
            fault: r.err().map(|e| e.why),
        };
        let n = match self.trace.lock() {
            Ok(mut t) => {
                t.push(step);
                t.len()
            }
            Err(_) => 0,
        };
        if !(self.on_step)(n) {
            return Err(argmin::core::Error::msg("cancelled"));
        }
        Ok(cost)
    }
}

/// Tunes the gains. The proposal is the best candidate of the search that is also feasible on
/// every held-out variant (of the five best, else the start gains): the tuner never proposes
/// gains that fault on a variant it ran.
pub fn tune(cfg: &TuneConfig) -> Result<Tuned, TuneError> {
    tune_with(cfg, &|_| true)
}

/// [`tune`], calling `on_step(evaluations so far)` after each evaluation of the search
/// (return false to cancel: the tuning then fails with "cancelled").
pub fn tune_with(
    cfg: &TuneConfig,
    on_step: &(dyn Fn(usize) -> bool + Sync),
) -> Result<Tuned, TuneError> {
    if cfg.gains.is_empty() {
        return Err(TuneError::NoGains);
    }
    let training = cfg.training();
    let held = cfg.held_out();
    let z0 = vec![0.0; cfg.gains.len()];
    let mut simplex = vec![z0.clone()];
    for i in 0..z0.len() {
        let mut v = z0.clone();
        // A step of ×1.5 on each gain.
        v[i] = 1.5f64.ln();
        simplex.push(v);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-4)
        .map_err(TuneError::Optimiser)?;
    let objective = Objective {
        cfg,
        training: &training,
        trace: Mutex::new(Vec::new()),
        on_step,
    };
    let res = Executor::new(objective, solver)
        .configure(|s| s.max_iters(cfg.iterations))
        .run()
        .map_err(TuneError::Optimiser)?;
    let trace = res
        .problem
        .problem
        .map(|o| o.trace.into_inner().unwrap_or_default())
        .unwrap_or_default();
    let start_values = cfg.start_values();
    let before = cfg.evaluate(cfg.start, &training).ok();
    let held_before = cfg.evaluate(cfg.start, &held).ok();
    let mut ranked: Vec<&Step> = trace.iter().filter(|s| s.objective.is_some()).collect();
    ranked.sort_by(|a, b| {
        a.objective
            .unwrap_or(f64::MAX)
            .total_cmp(&b.objective.unwrap_or(f64::MAX))
    });
    ranked.dedup_by(|a, b| a.values == b.values);
    let mut proposal = None;
    for s in ranked.iter().take(5) {
        // Never worse than the start on the search's variants.
        if before.is_some_and(|b| s.objective.is_some_and(|o| o >= b)) {
            break;
        }
        let g = cfg.gains_at(&s.values);
        if let Ok(h) = cfg.evaluate(g, &held) {
            proposal = Some((g, s.values.clone(), s.objective.unwrap_or(f64::MAX), h));
            break;
        }
    }
    let (gains, values, after, held_after) = match proposal {
        Some(p) => p,
        None => {
            let (Some(b), Some(h)) = (before, held_before) else {
                return Err(TuneError::NoneFeasible(
                    cfg.evaluate(cfg.start, &training)
                        .err()
                        .or_else(|| cfg.evaluate(cfg.start, &held).err())
                        .map(|e| e.why)
                        .unwrap_or_default(),
                ));
            };
            (cfg.start, start_values.clone(), b, h)
        }
    };
    Ok(Tuned {
        gains,
        start_values,
        values,
        before,
        after,
        held_before,
        held_after,
        training,
        held,
        trace,
    })
}

#[cfg(test)]
#[path = "tune_tests.rs"]
mod tests;
