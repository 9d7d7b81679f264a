//! Command-line parsing into validated configs (exit code 2 with a sentence on bad input).

use crate::report;
use clap::{Args, Parser, Subcommand};
use controller::params::PlantParams;
use controller::rig::{Kinematics, Plan, RigKind, Strategy};
use controller::strategy::Gains;
use controller::trial::{run_trial, TrialResult, TrialSpec};
use std::process::ExitCode;
use trajectories::Spec;

/// How a command failed.
#[derive(Debug)]
pub enum CliError {
    /// The user's input is wrong: exit code 2.
    Usage(String),
    /// The work itself failed: exit code 1.
    Failed(String),
}

/// Largest `--repeats`.
pub const MAX_REPEATS: u32 = 100;

#[derive(Parser, Debug)]
#[command(
    name = "labconsole",
    version,
    about = "Lab console for real-time robot control experiments (MaPaMan-I, planar 3-RRR)"
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run trials of one strategy faster than real time on the simulated plant; print metrics.
    Trial(TrialArgs),
    /// Run every strategy of a rig on one trajectory; print the paper-style tables.
    Compare(CommonArgs),
    /// One live run in real time on the rig (simulated in-process, or over UDP); headless.
    Run(RunArgs),
    /// Serve the simulated plant behind the rig wire protocol (UDP), in real time.
    Emulate(EmulateArgs),
}

#[derive(Args, Debug)]
pub struct RunArgs {
    /// Rig: `mapaman` or `rrr3`.
    #[arg(long, default_value = "mapaman")]
    pub rig: String,
    /// `sim` (in-process simulated plant) or `udp://HOST:PORT` (a rig, or `labconsole emulate`).
    #[arg(long, default_value = "sim")]
    pub plant: String,
    /// Strategy.
    #[arg(long, default_value = "dual")]
    pub strategy: String,
    /// Trajectory spec (default as for `trial`).
    #[arg(long)]
    pub trajectory: Option<String>,
    /// Control-loop rate, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Seed of the simulated plant's sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Plant or gain override, KEY=VALUE (repeatable), as for `trial`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print one JSON document instead of tables.
    #[arg(long)]
    pub json: bool,
}

#[derive(Args, Debug)]
pub struct EmulateArgs {
    /// UDP address to listen on.
    #[arg(long, default_value = "127.0.0.1:9750")]
    pub listen: String,
    /// Rig: `mapaman` or `rrr3`.
    #[arg(long, default_value = "mapaman")]
    pub rig: String,
    /// Physics-tick rate of the emulated rig, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    pub rate_hz: f64,
    /// Seed of the simulated sensors.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Plant override, KEY=VALUE (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Stop after this many seconds (default: run until killed).
    #[arg(long = "duration-s")]
    pub duration_s: Option<f64>,
}

#[derive(Args, Debug, Clone)]
struct CommonArgs {
    /// Rig: `mapaman` (MaPaMan-I) or `rrr3` (planar 3-RRR).
    #[arg(long, default_value = "mapaman")]
    rig: String,
    /// Trajectory spec, NAME[:key=value,...] (default: bicycle8 on mapaman, the 80 mm circle
    /// at 21 mm/s on rrr3).
    #[arg(long)]
    trajectory: Option<String>,
    /// Runs per strategy, averaged (the papers used 5 and 10).
    #[arg(long, default_value_t = 5)]
    repeats: u32,
    /// Base seed of the runs (noise, encoder phases, IMU bias).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Control-loop rate, Hz.
    #[arg(long = "rate-hz", default_value_t = 1000.0)]
    rate_hz: f64,
    /// Plant or gain override, KEY=VALUE (repeatable): a plant parameter (`backlash_deg=1.2`)
    /// or a gain as STRATEGY.NAME (`dual.kpo=0.8`; on `trial`, a bare gain NAME too).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    set: Vec<String>,
    /// Print one JSON document instead of tables.
    #[arg(long)]
    json: bool,
}

#[derive(Args, Debug)]
struct TrialArgs {
    #[command(flatten)]
    common: CommonArgs,
    /// Strategy: `single`, `dual`, `double-dual` (MaPaMan-I) or `single`, `dual` (3-RRR).
    #[arg(long, default_value = "dual")]
    strategy: String,
}

/// A validated experiment: everything needed to run trials.
#[derive(Debug, Clone)]
pub struct Experiment {
    /// The rig.
    pub kind: RigKind,
    /// The trajectory spec as given, canonical.
    pub spec: Spec,
    /// The trajectory, checked and planned.
    pub plan: Plan,
    /// The strategies to run, with their gains.
    pub strategies: Vec<(Strategy, Gains)>,
    /// Plant parameters.
    pub params: PlantParams,
    /// Runs per strategy.
    pub repeats: u32,
    /// Base seed.
    pub seed: u64,
    /// Control rate, Hz.
    pub rate_hz: f64,
}

/// A usage error (exit code 2).
pub fn usage(msg: impl Into<String>) -> CliError {
    CliError::Usage(msg.into())
}

/// Splits a `--set KEY=VALUE` into its key and its number.
pub fn parse_set(kv: &str) -> Result<(&str, f64), CliError> {
    let (key, value) = kv
        .split_once('=')
        .ok_or_else(|| usage(format!("--set takes KEY=VALUE, not `{kv}`")))?;
    let v: f64 = value
        .trim()
        .parse()
        .map_err(|_| usage(format!("--set {key}: `{value}` is not a number")))?;
    Ok((key.trim(), v))
}

/// The default trajectory of a rig.
pub fn default_trajectory(kind: RigKind) -> &'static str {
    match kind {
        RigKind::Mapaman => "bicycle8",
        RigKind::Rrr3 => "circle:radius_mm=80,speed_mm_s=21",
    }
}

impl Experiment {
    /// An experiment of one live run from `run`'s options.
    pub fn for_run(r: &RunArgs) -> Result<Experiment, CliError> {
        let common = CommonArgs {
            rig: r.rig.clone(),
            trajectory: r.trajectory.clone(),
            repeats: 1,
            seed: r.seed,
            rate_hz: r.rate_hz,
            set: r.set.clone(),
            json: r.json,
        };
        Experiment::from_args(&common, Some(&r.strategy))
    }

    fn from_args(a: &CommonArgs, strategy: Option<&str>) -> Result<Experiment, CliError> {
        let kind = RigKind::from_name(&a.rig)
            .ok_or_else(|| usage(format!("unknown rig `{}`; rigs: mapaman, rrr3", a.rig)))?;
        let strategies: Vec<Strategy> = match strategy {
            Some(s) => vec![kind.strategy(s).map_err(usage)?],
            None => kind.strategies().to_vec(),
        };
        if a.repeats == 0 || a.repeats > MAX_REPEATS {
            return Err(usage(format!(
                "--repeats must be between 1 and {MAX_REPEATS}, not {}",
                a.repeats
            )));
        }
        if !(a.rate_hz.is_finite() && a.rate_hz >= 100.0 && a.rate_hz <= 10_000.0) {
            return Err(usage("--rate-hz must be between 100 and 10000"));
        }
        let text = a
            .trajectory
            .clone()
            .unwrap_or_else(|| default_trajectory(kind).to_string());
        let spec: Spec = text
            .parse()
            .map_err(|e: trajectories::TrajectoryError| usage(e.to_string()))?;
        let traj = spec
            .build(&kind.frame())
            .map_err(|e| usage(e.to_string()))?;
        let plan = Kinematics::nominal(kind)
            .plan(&traj)
            .map_err(|e| usage(format!("trajectory {} is not feasible: {e}", traj.name)))?;
        let mut params = PlantParams::for_rig(kind);
        let mut gains: Vec<(Strategy, Gains)> = strategies
            .iter()
            .map(|&s| (s, Gains::default_for(kind, s)))
            .collect();
        for kv in &a.set {
            let (key, v) = parse_set(kv)?;
            if let Some((sname, gname)) = key.split_once('.') {
                let s = kind.strategy(sname).map_err(usage)?;
                let Some(entry) = gains.iter_mut().find(|(st, _)| *st == s) else {
                    return Err(usage(format!(
                        "--set {key}: strategy {sname} is not part of this command"
                    )));
                };
                entry.1.set(kind, s, gname, v).map_err(usage)?;
            } else if controller::params::plant_param(key).is_some() {
                params.set(key, v).map_err(usage)?;
            } else if strategy.is_some() {
                let (s, g) = &mut gains[0];
                g.set(kind, *s, key, v)
                    .map_err(|e| usage(format!("--set {key}: not a plant parameter, and {e}")))?;
            } else {
                return Err(usage(format!(
                    "--set {key}: not a plant parameter; gains are set as STRATEGY.NAME"
                )));
            }
        }
        // The control rate must divide the physics rate.
        controller::plant::Plant::new(kind, params, 0, a.rate_hz)
            .map_err(|e| usage(e.to_string()))?;
        Ok(Experiment {
            kind,
            spec,
            plan,
            strategies: gains,
            params,
            repeats: a.repeats,
            seed: a.seed,
            rate_hz: a.rate_hz,
        })
    }

    /// Runs every strategy of the experiment in turn.
    pub fn run(&self) -> Result<Vec<(Strategy, TrialResult)>, CliError> {
        self.strategies
            .iter()
            .map(|&(strategy, gains)| {
                let spec = TrialSpec {
                    kind: self.kind,
                    strategy,
                    gains,
                    params: self.params,
                    rate_hz: self.rate_hz,
                    repeats: self.repeats,
                    seed: self.seed,
                };
                run_trial(&spec, &self.plan, workers(), |_, _| {})
                    .map(|r| (strategy, r))
                    .map_err(|e| CliError::Failed(format!("{} trial failed: {e}", strategy.name())))
            })
            .collect()
    }
}

/// Worker threads for trial runs: the machine's cores.
fn workers() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Entry point after `main`.
pub fn main() -> Result<ExitCode, CliError> {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            // clap prints help and version to stdout (exit 0) and usage errors to stderr (2).
            let _ = e.print();
            return Ok(ExitCode::from(e.exit_code() as u8));
        }
    };
    let (exp, compare) = match &cli.command {
        None => {
            use clap::CommandFactory;
            let _ = Cli::command().print_help();
            println!(
                "\nThe console server (`labconsole serve`) is not built yet; `trial`, `compare`, \
                 `run` and `emulate` work now."
            );
            return Ok(ExitCode::SUCCESS);
        }
        Some(Command::Trial(t)) => (Experiment::from_args(&t.common, Some(&t.strategy))?, false),
        Some(Command::Compare(c)) => (Experiment::from_args(c, None)?, true),
        Some(Command::Run(r)) => return crate::live::run(r),
        Some(Command::Emulate(e)) => return crate::live::emulate(e),
    };
    let results = exp.run()?;
    let json = match &cli.command {
        Some(Command::Trial(t)) => t.common.json,
        Some(Command::Compare(c)) => c.json,
        _ => false,
    };
    if json {
        println!("{}", report::pretty(&report::json(&exp, &results)));
    } else {
        print!("{}", report::tables(&exp, &results, compare));
    }
    Ok(ExitCode::SUCCESS)
}
