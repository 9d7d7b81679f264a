//! `labconsole tune`: a strategy's gains tuned for the worst (or mean) truth RMS over a
//! robustness set of plant variants, under the live rig's safety checks
//! (`controller::tune`); prints the tuned gains, the objective before and after, the held-out
//! check and the search's trace.

use crate::args::{failed, in_range, parse_set, usage, CliError, TuneArgs};
use controller::experiment::{build_spec, default_trajectory, plan, workers, MAX_REPEATS};
use controller::params::{plant_param, PlantParams};
use controller::rig::{RigKind, Strategy};
use controller::strategy::Gains;
use controller::tune::{
    parse_robust, resolve_gains, truth_rms_name, tune, Aggregate, TuneConfig, Tuned,
};
use std::process::ExitCode;

/// Most Nelder–Mead iterations.
const MAX_ITERATIONS: u64 = 500;

/// Most held-out variants.
const MAX_HELD_OUT: usize = 100;
/// Most variants in the search (each one runs at every evaluation).
const MAX_VARIANTS: u64 = 4096;

/// `labconsole tune`.
pub fn run(a: &TuneArgs) -> Result<ExitCode, CliError> {
    let (cfg, text) = config(a)?;
    let t = tune(&cfg).map_err(failed)?;
    if a.json {
        let doc = server::doc::wire::tunes::TuneResult::of(&cfg, &text, &t);
        println!("{}", server::doc::report::pretty(&doc));
        return Ok(ExitCode::SUCCESS);
    }
    print(a, &cfg, &text, &t);
    Ok(ExitCode::SUCCESS)
}

/// The tuning the command line asks for, checked (every variant makes a plant that runs), and
/// its trajectory's text.
fn config(a: &TuneArgs) -> Result<(TuneConfig, String), CliError> {
    let kind = a.setup.kind()?;
    let strategy = kind
        .strategy(&a.strategy)
        .map_err(|e| usage(format!("--strategy: {e}")))?;
    in_range("repeats", a.repeats, 1, MAX_REPEATS)?;
    in_range("iterations", a.iterations, 1, MAX_ITERATIONS)?;
    in_range("held-out", a.held_out, 1, MAX_HELD_OUT)?;
    let aggregate = match a.objective.as_str() {
        "worst" => Aggregate::Worst,
        "mean" => Aggregate::Mean,
        other => {
            return Err(usage(format!(
                "--objective is `worst` or `mean`, not `{}`",
                trajectories::quote(other)
            )))
        }
    };
    let robust = parse_robust(kind, &a.robust).map_err(|e| usage(format!("--robust: {e}")))?;
    let text = a
        .trajectory
        .clone()
        .unwrap_or_else(|| default_trajectory(kind).to_string());
    let (_, traj) = build_spec(kind, &text).map_err(|e| usage(format!("--trajectory: {e}")))?;
    let plan = plan(kind, &traj).map_err(|e| usage(format!("--trajectory: {e}")))?;
    let (base, start) = base_and_start(a, kind, strategy)?;
    let gains = resolve_gains(kind, strategy, &start, &a.gains)
        .map_err(|e| usage(format!("--gains: {e}")))?;
    let cfg = TuneConfig {
        kind,
        strategy,
        plan,
        base,
        start,
        gains,
        robust,
        aggregate,
        iterations: a.iterations,
        repeats: a.repeats,
        seed: a.seed,
        rate_hz: 1000.0,
        held_out: a.held_out,
        workers: workers(),
    };
    // Counted before any is made: a robustness set over every parameter has millions.
    let variants = cfg.training_len();
    if variants > MAX_VARIANTS {
        return Err(usage(format!(
            "--robust: {variants} variants is more than the {MAX_VARIANTS} a tuning may search \
             (each runs at every evaluation)"
        )));
    }
    cfg.check_variants()
        .map_err(|e| usage(format!("--robust: {e}")))?;
    Ok((cfg, text))
}

/// The plant (the preset with `--set`'s plant parameters) and the start gains (the strategy's
/// defaults with `--set`'s gains).
fn base_and_start(
    a: &TuneArgs,
    kind: RigKind,
    strategy: Strategy,
) -> Result<(PlantParams, Gains), CliError> {
    let mut base = controller::presets::preset(
        a.setup
            .preset
            .as_deref()
            .unwrap_or(controller::presets::DEFAULT_PRESET),
    )
    .map_err(|e| usage(format!("--preset: {e}")))?
    .params(kind);
    let mut start = Gains::default_for(kind, strategy);
    for kv in &a.setup.set {
        let (k, v) = parse_set(kv)?;
        let gain = k
            .strip_prefix(&format!("{}.", strategy.name()))
            .unwrap_or(k);
        if plant_param(k).is_some() {
            base.set(k, v).map_err(|e| usage(format!("--set: {e}")))?;
        } else {
            start
                .set(kind, strategy, gain, v)
                .map_err(|e| usage(format!("--set {k}: not a plant parameter, and {e}")))?;
        }
    }
    Ok((base, start))
}

/// The tuning's tables: the tuned gains, the objective before and after, held out, the trace.
fn print(a: &TuneArgs, cfg: &TuneConfig, text: &str, t: &Tuned) {
    let (kind, strategy, aggregate) = (cfg.kind, cfg.strategy, cfg.aggregate);
    let names: Vec<&str> = cfg.gains.iter().map(|d| d.name).collect();
    let fmt = |v: Option<f64>| v.map_or("faults".to_string(), |v| format!("{v:.4}"));
    println!(
        "tune: rig {}, strategy {}, trajectory {text}, {} of {} over {} variants ({}), {} \
         run(s) each, {} iterations, {} evaluations ({} infeasible)",
        kind.name(),
        strategy.name(),
        aggregate.name(),
        truth_rms_name(kind),
        t.training.len(),
        a.robust,
        cfg.repeats,
        cfg.iterations,
        t.trace.len(),
        t.trace.iter().filter(|s| s.objective.is_none()).count()
    );
    println!("tuned gains:");
    for ((n, s), v) in names.iter().zip(&t.start_values).zip(&t.values) {
        println!("  {}.{n} = {v:.6} (start {s:.6})", strategy.name());
    }
    println!(
        "objective: {} at the start, {:.4} tuned",
        fmt(t.before),
        t.after
    );
    println!(
        "held out ({} variants not in the search): {} at the start, {:.4} tuned",
        t.held.len(),
        fmt(t.held_before),
        t.held_after
    );
    println!("trace:");
    for (i, s) in t.trace.iter().enumerate() {
        let g: Vec<String> = names
            .iter()
            .zip(&s.values)
            .map(|(n, v)| format!("{n}={v:.5}"))
            .collect();
        match (&s.objective, &s.fault) {
            (Some(o), _) => println!("  {i:>4} {} -> {o:.4}", g.join(" ")),
            (None, Some(f)) => println!("  {i:>4} {} -> infeasible: {f}", g.join(" ")),
            _ => {}
        }
    }
}
