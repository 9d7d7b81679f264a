//! A validated experiment: rig, planned trajectory, strategies with their gains, plant
//! parameters, repeats and seed. The command line and the REST API build it the same way, from
//! the same names, so both refuse the same things with the same sentences.

use crate::params::PlantParams;
use crate::rig::{Kinematics, Plan, RigKind, Strategy};
use crate::strategy::Gains;
use crate::trial::{run_trial, TrialError, TrialResult, TrialSpec};
use trajectories::{Spec, Trajectory};

/// Largest number of repeats per strategy.
pub const MAX_REPEATS: u32 = 100;

/// What an experiment is made of, before validation. Names are the public ones.
#[derive(Debug, Clone)]
pub struct ExperimentInput<'a> {
    /// The rig.
    pub kind: RigKind,
    /// The trajectory, already built (from a spec, a file or an upload).
    pub traj: Trajectory,
    /// Its spec, where it came from one (for the papers' reference values).
    pub spec: Option<Spec>,
    /// One strategy, or `None` for every strategy of the rig.
    pub strategy: Option<&'a str>,
    /// Several named strategies (takes precedence over `strategy` when not empty).
    pub strategies: &'a [String],
    /// Runs per strategy.
    pub repeats: u32,
    /// Base seed.
    pub seed: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Overrides: a plant parameter (`backlash_deg`), `STRATEGY.GAIN`, or (with one strategy)
    /// a bare gain name.
    pub overrides: &'a [(String, f64)],
    /// The gains the overrides apply to (`None`: the rig's defaults).
    pub base_gains: Option<crate::strategy::GainSet>,
    /// Whether every strategy sees the same sensor draws (the same run seeds).
    pub paired: bool,
    /// The plant preset the overrides apply to (`None`: [`crate::presets::DEFAULT_PRESET`]).
    pub preset: Option<&'a str>,
}

/// A validated experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The rig.
    pub kind: RigKind,
    /// The trajectory's spec, where it has one.
    pub spec: Option<Spec>,
    /// The trajectory, checked and planned; shared, so the variants a sweep or a tuning makes
    /// with [`Experiment::with_overrides`] do not copy its samples (megabytes on a long one).
    pub plan: std::sync::Arc<Plan>,
    /// The strategies to run, with their gains.
    pub strategies: Vec<(Strategy, Gains)>,
    /// The plant preset, by name.
    pub preset: &'static str,
    /// Plant parameters: the preset's, overrides applied.
    pub params: PlantParams,
    /// Runs per strategy.
    pub repeats: u32,
    /// Base seed.
    pub seed: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Whether every strategy sees the same sensor draws: paired (the default), repeat k of
    /// every strategy runs on the same seed, so strategies differ only by their control; not
    /// paired, each strategy has its own seeds, as separate sessions on a real rig would.
    pub paired: bool,
}

/// The default trajectory of a rig.
pub fn default_trajectory(kind: RigKind) -> &'static str {
    match kind {
        RigKind::Mapaman => "bicycle8",
        RigKind::Rrr3 => "circle:radius_mm=80,speed_mm_s=21",
    }
}

/// Why an experiment was not built or did not run. Each variant has a stable [`code`], the one
/// the API answers with and the CLI names; the message is a sentence for the user.
///
/// [`code`]: ExperimentError::code
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExperimentError {
    /// A strategy the rig does not have, or a preset that does not exist (the message names
    /// those there are).
    #[error(transparent)]
    Name(crate::spec::SpecError),
    /// Repeats out of 1..=[`MAX_REPEATS`].
    #[error("repeats must be between 1 and {MAX_REPEATS}, not {0}")]
    Repeats(u32),
    /// A control rate out of 100..=10000 Hz, or one that does not divide the physics rate.
    #[error("{0}")]
    Rate(String),
    /// The trajectory spec does not parse or build.
    #[error(transparent)]
    Trajectory(#[from] trajectories::TrajectoryError),
    /// The trajectory leaves the rig's workspace or limits.
    #[error("trajectory {name} is not feasible: {source}")]
    Infeasible {
        /// The trajectory's name.
        name: String,
        /// Where and why.
        source: crate::rig::PathError,
    },
    /// An override's value out of its range, or a name the plant or the strategy lacks.
    #[error(transparent)]
    Override(crate::spec::SpecError),
    /// `STRATEGY.GAIN` of a strategy the experiment does not run.
    #[error("{key}: strategy {strategy} is not part of this experiment")]
    NotRun {
        /// The override's key.
        key: String,
        /// Its strategy.
        strategy: String,
    },
    /// A bare name that is no plant parameter, in an experiment of one strategy that lacks
    /// the gain too.
    #[error("{key}: not a plant parameter, and {source}")]
    NoSuchName {
        /// The override's key.
        key: String,
        /// Why it is no gain either.
        source: crate::spec::SpecError,
    },
    /// A bare name that is no plant parameter, with several strategies.
    #[error("{0}: not a plant parameter; gains are set as STRATEGY.NAME")]
    BareGain(String),
    /// A strategy's runs failed.
    #[error("{strategy} trial failed: {source}")]
    Trial {
        /// The strategy.
        strategy: &'static str,
        /// Why.
        source: TrialError,
    },
}

impl ExperimentError {
    /// The stable code (snake_case).
    pub fn code(&self) -> &'static str {
        match self {
            ExperimentError::Name(e) => e.code(),
            ExperimentError::Repeats(_) => "invalid_repeats",
            ExperimentError::Rate(_) => "invalid_rate",
            ExperimentError::Trajectory(_) => "invalid_trajectory",
            ExperimentError::Infeasible { .. } => "unreachable_trajectory",
            ExperimentError::Override(_)
            | ExperimentError::NotRun { .. }
            | ExperimentError::NoSuchName { .. }
            | ExperimentError::BareGain(_) => "invalid_override",
            ExperimentError::Trial { .. } => "trial_failed",
        }
    }

    /// Whether the input was at fault (every variant but a failed run).
    pub fn is_input(&self) -> bool {
        !matches!(self, ExperimentError::Trial { .. })
    }
}

/// Parses and builds a trajectory spec for a rig.
pub fn build_spec(kind: RigKind, text: &str) -> Result<(Spec, Trajectory), ExperimentError> {
    let spec: Spec = text.parse()?;
    let traj = spec.build(&kind.frame())?;
    Ok((spec, traj))
}

/// Checks a trajectory against the rig and plans it.
pub fn plan(kind: RigKind, traj: &Trajectory) -> Result<Plan, ExperimentError> {
    Kinematics::nominal(kind)
        .plan(traj)
        .map_err(|source| ExperimentError::Infeasible {
            name: traj.name.clone(),
            source,
        })
}

/// The plant at a control rate, or why that rate does not fit it.
fn check_rate(kind: RigKind, params: PlantParams, rate_hz: f64) -> Result<(), ExperimentError> {
    crate::plant::Plant::new(kind, params, 0, rate_hz)
        .map(drop)
        .map_err(|e| ExperimentError::Rate(e.to_string()))
}

impl Experiment {
    /// Validates the input; every error is a sentence for the user, and nothing is built.
    pub fn new(input: ExperimentInput<'_>) -> Result<Experiment, ExperimentError> {
        let kind = input.kind;
        let strategy = |name: &str| kind.strategy(name).map_err(ExperimentError::Name);
        let strategies: Vec<Strategy> = if !input.strategies.is_empty() {
            let mut v = Vec::new();
            for s in input.strategies {
                let s = strategy(s)?;
                if !v.contains(&s) {
                    v.push(s);
                }
            }
            v
        } else {
            match input.strategy {
                Some(s) => vec![strategy(s)?],
                None => kind.strategies().to_vec(),
            }
        };
        if input.repeats == 0 || input.repeats > MAX_REPEATS {
            return Err(ExperimentError::Repeats(input.repeats));
        }
        if !(input.rate_hz.is_finite() && (100.0..=10_000.0).contains(&input.rate_hz)) {
            return Err(ExperimentError::Rate(
                "the control rate must be between 100 and 10000 Hz".into(),
            ));
        }
        let preset = crate::presets::preset(input.preset.unwrap_or(crate::presets::DEFAULT_PRESET))
            .map_err(ExperimentError::Name)?;
        let plan = plan(kind, &input.traj)?;
        let mut params = preset.params(kind);
        let mut gains: Vec<(Strategy, Gains)> = strategies
            .iter()
            .map(|&s| {
                let g = input
                    .base_gains
                    .map_or_else(|| Gains::default_for(kind, s), |set| set[s]);
                (s, g)
            })
            .collect();
        apply_overrides(kind, &mut gains, &mut params, input.overrides)?;
        // The control rate must divide the physics rate.
        check_rate(kind, params, input.rate_hz)?;
        Ok(Experiment {
            kind,
            spec: input.spec,
            plan: std::sync::Arc::new(plan),
            strategies: gains,
            preset: preset.name,
            params,
            repeats: input.repeats,
            seed: input.seed,
            rate_hz: input.rate_hz,
            paired: input.paired,
        })
    }

    /// This experiment with further overrides (the same names and refusals as in
    /// [`Experiment::new`]) on its plant and gains; the plan is kept, nothing is re-planned.
    pub fn with_overrides(
        &self,
        overrides: &[(String, f64)],
    ) -> Result<Experiment, ExperimentError> {
        let mut out = self.clone();
        apply_overrides(self.kind, &mut out.strategies, &mut out.params, overrides)?;
        check_rate(self.kind, out.params, self.rate_hz)?;
        Ok(out)
    }

    /// Runs every strategy in turn on up to `workers` threads. `progress(done, total)` counts
    /// runs over all strategies; `record(strategy, repeat, sample)` sees every tick (return
    /// false to cancel).
    pub fn run(
        &self,
        workers: usize,
        mut progress: impl FnMut(u32, u32),
    ) -> Result<Vec<(Strategy, TrialResult)>, ExperimentError> {
        let total = self.repeats * self.strategies.len() as u32;
        let mut out = Vec::new();
        for (i, &(strategy, gains)) in self.strategies.iter().enumerate() {
            let spec = self.trial_spec(strategy, gains);
            let base = i as u32 * self.repeats;
            let r = run_trial(&spec, &self.plan, workers, |done, _| {
                progress(base + done, total)
            })
            .map_err(|source| ExperimentError::Trial {
                strategy: strategy.name(),
                source,
            })?;
            out.push((strategy, r));
        }
        Ok(out)
    }

    /// The trial spec of one strategy.
    pub fn trial_spec(&self, strategy: Strategy, gains: Gains) -> TrialSpec {
        TrialSpec {
            kind: self.kind,
            strategy,
            gains,
            params: self.params,
            rate_hz: self.rate_hz,
            repeats: self.repeats,
            seed: self.strategy_seed(strategy),
        }
    }

    /// The base seed of a strategy's runs: the trial's seed when paired; otherwise one of its
    /// own, derived from the trial's seed and the strategy's place among the rig's strategies
    /// (not among the trial's, so a strategy run alone gets the seeds it gets in a comparison).
    pub fn strategy_seed(&self, strategy: Strategy) -> u64 {
        if self.paired {
            return self.seed;
        }
        let k = self
            .kind
            .strategies()
            .iter()
            .position(|s| *s == strategy)
            .unwrap_or(0) as u32;
        crate::trial::run_seed(self.seed ^ 0x756e_7061_6972_6564, 1_000 + k)
    }
}

/// Applies overrides: a plant parameter (`backlash_deg`), `STRATEGY.GAIN`, or (with one
/// strategy) a bare gain name. On error the caller drops what was half-applied.
fn apply_overrides(
    kind: RigKind,
    gains: &mut [(Strategy, Gains)],
    params: &mut PlantParams,
    overrides: &[(String, f64)],
) -> Result<(), ExperimentError> {
    use ExperimentError::Override;
    for (key, v) in overrides {
        let key = key.trim();
        if let Some((sname, gname)) = key.split_once('.') {
            let s = kind.strategy(sname).map_err(Override)?;
            let Some(entry) = gains.iter_mut().find(|(st, _)| *st == s) else {
                return Err(ExperimentError::NotRun {
                    key: key.into(),
                    strategy: sname.into(),
                });
            };
            entry.1.set(kind, s, gname, *v).map_err(Override)?;
        } else if crate::params::plant_param(key).is_some() {
            params.set(key, *v).map_err(Override)?;
        } else if gains.len() == 1 {
            let (s, g) = &mut gains[0];
            g.set(kind, *s, key, *v)
                .map_err(|source| ExperimentError::NoSuchName {
                    key: key.into(),
                    source,
                })?;
        } else {
            return Err(ExperimentError::BareGain(key.into()));
        }
    }
    Ok(())
}

/// Worker threads for trial runs: the machine's cores.
pub fn workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
