//! Identification: plant parameters fitted to a table of metrics (the papers' or a trial's).
//!
//! A [`Target`] is a list of cells — (trajectory, strategy, error source, channel, max or RMS)
//! with a value in edge units. [`fit`] runs the fitted strategies on the simulated plant for a
//! candidate set of parameters and minimises the **residual**: the RMS over the fitted cells of
//! ln(simulated / target), so that a cell off by ×1.2 counts as much as one off by ÷1.2 and
//! degrees and millimetres weigh alike (exp(residual) is the typical factor a cell is off by).
//! The optimiser is Nelder–Mead (`argmin`) in coordinates scaled to each parameter's range, for
//! a bounded number of iterations; every candidate runs its repeats on all cores. Seeds are
//! fixed, so the objective, and so the fit, is deterministic: the same command gives the same
//! values on any machine and any number of cores.

use crate::params::{ParamDef, PlantParams};
use crate::rig::{Plan, RigKind, Strategy};
use crate::strategy::Gains;
use crate::trial::{run_trial, sources, Channel, Source, TrialSpec};
use argmin::core::{CostFunction, Executor};
use argmin::solver::neldermead::NelderMead;
use trajectories::Spec;

/// Max or RMS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StatKind {
    /// Largest absolute error.
    Max,
    /// Root mean square.
    Rms,
}

impl StatKind {
    /// `max` or `rms`.
    pub fn name(self) -> &'static str {
        match self {
            StatKind::Max => "max",
            StatKind::Rms => "rms",
        }
    }
}

/// One value of a metrics table.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    /// Index into [`Target::trajectories`].
    pub traj: usize,
    /// The strategy.
    pub strategy: Strategy,
    /// The error source.
    pub source: Source,
    /// The channel (`roll_deg`), one of the source's.
    pub channel: &'static str,
    /// Max or RMS.
    pub stat: StatKind,
    /// The value, edge units (positive).
    pub value: f64,
}

/// A metrics table to fit: the trajectories (planned) and the cells on them.
#[derive(Debug, Clone)]
pub struct Target {
    /// The rig.
    pub kind: RigKind,
    /// The trajectories: their name and their plan.
    pub trajectories: Vec<(String, Plan)>,
    /// The cells.
    pub cells: Vec<Cell>,
}

/// The channel of a source on a rig, by name.
pub fn channel(kind: RigKind, source: Source, name: &str) -> Option<Channel> {
    sources(kind)
        .iter()
        .find(|(s, _)| *s == source)
        .and_then(|(_, chans)| chans.iter().find(|c| c.name == name))
        .copied()
}

/// Why an identification cannot run.
#[derive(Debug, thiserror::Error)]
pub enum IdentifyError {
    /// A target's trajectory does not build or plan on the rig.
    #[error(transparent)]
    Experiment(#[from] crate::experiment::ExperimentError),
    /// A simulated trial of a cell failed.
    #[error("{trajectory}, {strategy}: {why}")]
    Trial {
        /// The trajectory's text.
        trajectory: String,
        /// The strategy.
        strategy: &'static str,
        /// Why.
        why: crate::trial::TrialError,
    },
    /// No parameter named.
    #[error("nothing to fit: name at least one plant parameter")]
    NothingToFit,
    /// The target has no cell of the fitted strategies.
    #[error("the target has no values for the fitted strategies")]
    NoValues,
    /// The optimiser itself failed.
    #[error("the optimiser failed: {0}")]
    Optimiser(argmin::core::Error),
}

impl Target {
    /// The papers' table of a rig (MaPaMan-I Tables III–V; 3-RRR Table 1), every strategy.
    pub fn paper(kind: RigKind) -> Result<Target, IdentifyError> {
        let mut t = Target {
            kind,
            trajectories: Vec::new(),
            cells: Vec::new(),
        };
        for text in crate::reference::paper_trajectories(kind) {
            let (spec, traj) = crate::experiment::build_spec(kind, text)?;
            let plan = crate::experiment::plan(kind, &traj)?;
            let i = t.trajectories.len();
            t.trajectories.push((text.to_string(), plan));
            t.add_paper_cells(i, &spec);
        }
        Ok(t)
    }

    fn add_paper_cells(&mut self, i: usize, spec: &Spec) {
        for &strategy in self.kind.strategies() {
            for (source, chans) in sources(self.kind) {
                for c in chans.iter() {
                    let Some((max, rms)) =
                        crate::reference::paper(self.kind, Some(spec), strategy, *source, c.name)
                    else {
                        continue;
                    };
                    for (stat, value) in [(StatKind::Max, max), (StatKind::Rms, rms)] {
                        self.cells.push(Cell {
                            traj: i,
                            strategy,
                            source: *source,
                            channel: c.name,
                            stat,
                            value,
                        });
                    }
                }
            }
        }
    }
}

/// What to fit and how.
#[derive(Clone)]
pub struct FitConfig {
    /// The plant the fitted parameters are set on (a preset, overrides applied).
    pub base: PlantParams,
    /// The parameters to fit (at least one, each of this rig).
    pub names: Vec<&'static ParamDef>,
    /// The strategies whose cells are fitted; the others' cells are predicted.
    pub strategies: Vec<Strategy>,
    /// Runs per strategy and candidate.
    pub repeats: u32,
    /// Base seed of the runs.
    pub seed: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Nelder–Mead iterations.
    pub iterations: u64,
    /// Worker threads per candidate.
    pub workers: usize,
}

/// A cell with what the simulation gives for it.
#[derive(Debug, Clone, PartialEq)]
pub struct Compared {
    /// The cell (its `value` is the target).
    pub cell: Cell,
    /// The simulated value, edge units.
    pub sim: f64,
}

/// The result of a fit.
#[derive(Debug, Clone)]
pub struct Fit {
    /// The fitted values, edge units, in the order of [`FitConfig::names`].
    pub values: Vec<f64>,
    /// The residual over the fitted cells at the fitted values.
    pub residual: f64,
    /// The residual over the fitted cells at the start (the base plant).
    pub start_residual: f64,
    /// Cost evaluations (each one trial per fitted strategy and trajectory).
    pub evaluations: u64,
    /// The fitted cells at the fitted values.
    pub fitted: Vec<Compared>,
    /// The other cells (strategies not fitted), predicted at the fitted values.
    pub predicted: Vec<Compared>,
}

/// RMS over cells of ln(sim / target); a non-positive or non-finite value counts as off by
/// ×10⁶ (so it is never a minimum).
pub fn residual(cells: &[Compared]) -> f64 {
    if cells.is_empty() {
        return 0.0;
    }
    let sum: f64 = cells
        .iter()
        .map(|c| {
            let r = (c.sim / c.cell.value).ln();
            if r.is_finite() {
                r * r
            } else {
                (1e6f64.ln()).powi(2)
            }
        })
        .sum();
    (sum / cells.len() as f64).sqrt()
}

/// Simulates the cells whose strategy is in `strategies`, on plant `p`.
pub fn simulate(
    target: &Target,
    p: &PlantParams,
    strategies: &[Strategy],
    cfg: &FitConfig,
) -> Result<Vec<Compared>, IdentifyError> {
    let mut out = Vec::new();
    for (i, (name, plan)) in target.trajectories.iter().enumerate() {
        for &strategy in strategies {
            let cells: Vec<&Cell> = target
                .cells
                .iter()
                .filter(|c| c.traj == i && c.strategy == strategy)
                .collect();
            if cells.is_empty() {
                continue;
            }
            let spec = TrialSpec {
                kind: target.kind,
                strategy,
                gains: Gains::default_for(target.kind, strategy),
                params: *p,
                rate_hz: cfg.rate_hz,
                repeats: cfg.repeats,
                seed: cfg.seed,
            };
            let r = run_trial(&spec, plan, cfg.workers, |_, _| {}).map_err(|why| {
                IdentifyError::Trial {
                    trajectory: name.clone(),
                    strategy: strategy.name(),
                    why,
                }
            })?;
            for c in cells {
                let st = r.metrics.get(c.source, c.channel).unwrap_or_default();
                let unit = channel(target.kind, c.source, c.channel).map(|x| x.unit);
                let si = match c.stat {
                    StatKind::Max => st.max,
                    StatKind::Rms => st.rms,
                };
                out.push(Compared {
                    cell: c.clone(),
                    sim: unit.map_or(f64::NAN, |u| u.from_si(si)),
                });
            }
        }
    }
    Ok(out)
}

/// The plant of a point in scaled coordinates (0..1 over each parameter's range, clamped),
/// and how far the point lies outside the box (a penalty that leads Nelder–Mead back in).
fn candidate(cfg: &FitConfig, u: &[f64]) -> (PlantParams, Vec<f64>, f64) {
    let mut p = cfg.base;
    let mut values = Vec::with_capacity(u.len());
    let mut outside = 0.0;
    for (d, &x) in cfg.names.iter().zip(u) {
        let xc = if x.is_finite() {
            x.clamp(0.0, 1.0)
        } else {
            0.0
        };
        outside += (x - xc).abs();
        let v = d.min + xc * (d.max - d.min);
        (d.set)(&mut p, v);
        values.push(v);
    }
    (p, values, outside)
}

struct Objective<'a> {
    target: &'a Target,
    cfg: &'a FitConfig,
    /// Cost evaluations so far.
    evaluations: std::sync::atomic::AtomicU64,
}

impl CostFunction for Objective<'_> {
    type Param = Vec<f64>;
    type Output = f64;

    fn cost(&self, u: &Vec<f64>) -> Result<f64, argmin::core::Error> {
        self.evaluations
            .fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let (p, _, outside) = candidate(self.cfg, u);
        // A candidate whose simulation fails (the mechanism left its workspace) is a bad
        // candidate, not an error of the fit.
        let r = match simulate(self.target, &p, &self.cfg.strategies, self.cfg) {
            Ok(cells) => residual(&cells),
            Err(_) => 1e3,
        };
        Ok(r + 10.0 * outside)
    }
}

/// Fits `cfg.names` to the target's cells of `cfg.strategies`, then predicts the others.
pub fn fit(target: &Target, cfg: &FitConfig) -> Result<Fit, IdentifyError> {
    if cfg.names.is_empty() {
        return Err(IdentifyError::NothingToFit);
    }
    if !target
        .cells
        .iter()
        .any(|c| cfg.strategies.contains(&c.strategy))
    {
        return Err(IdentifyError::NoValues);
    }
    // Start at the base plant's values; the simplex spans a tenth of each range.
    let u0: Vec<f64> = cfg
        .names
        .iter()
        .map(|d| (((d.get)(&cfg.base) - d.min) / (d.max - d.min)).clamp(0.0, 1.0))
        .collect();
    let mut simplex = vec![u0.clone()];
    for i in 0..u0.len() {
        let mut v = u0.clone();
        v[i] += if v[i] + 0.1 <= 1.0 { 0.1 } else { -0.1 };
        simplex.push(v);
    }
    let solver = NelderMead::new(simplex)
        .with_sd_tolerance(1e-4)
        .map_err(IdentifyError::Optimiser)?;
    let objective = Objective {
        target,
        cfg,
        evaluations: 0.into(),
    };
    let res = Executor::new(objective, solver)
        .configure(|s| s.max_iters(cfg.iterations))
        .run()
        .map_err(IdentifyError::Optimiser)?;
    let best = res.state.best_param.clone().unwrap_or(u0.clone());
    let evaluations = res.problem.problem.as_ref().map_or(0, |o| {
        o.evaluations.load(std::sync::atomic::Ordering::Relaxed)
    });
    let (p, values, _) = candidate(cfg, &best);
    let fitted = simulate(target, &p, &cfg.strategies, cfg)?;
    let others: Vec<Strategy> = target
        .kind
        .strategies()
        .iter()
        .copied()
        .filter(|s| !cfg.strategies.contains(s))
        .collect();
    let predicted = simulate(target, &p, &others, cfg)?;
    let (p0, _, _) = candidate(cfg, &u0);
    let start = simulate(target, &p0, &cfg.strategies, cfg)?;
    Ok(Fit {
        values,
        residual: residual(&fitted),
        start_residual: residual(&start),
        evaluations,
        fitted,
        predicted,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cell(value: f64) -> Cell {
        Cell {
            traj: 0,
            strategy: Strategy::Single,
            source: Source::Computed,
            channel: "roll_deg",
            stat: StatKind::Rms,
            value,
        }
    }

    #[test]
    fn the_residual_is_the_rms_of_log_ratios() {
        let c = [
            Compared {
                cell: cell(1.0),
                sim: 2.0,
            },
            Compared {
                cell: cell(2.0),
                sim: 1.0,
            },
        ];
        assert!((residual(&c) - 2f64.ln()).abs() < 1e-12);
        let bad = [Compared {
            cell: cell(1.0),
            sim: 0.0,
        }];
        assert!(residual(&bad) > 10.0);
    }

    #[test]
    fn the_paper_targets_have_the_tables_cells() {
        let m = Target::paper(RigKind::Mapaman).unwrap();
        // Tables III–V: computed roll, pitch, heave and IMU roll, pitch; max and RMS.
        assert_eq!(m.cells.len(), 3 * 10);
        let r = Target::paper(RigKind::Rrr3).unwrap();
        // Table 1: four circles, two strategies, the path's RMS and max.
        assert_eq!((r.trajectories.len(), r.cells.len()), (4, 16));
    }
}
