//! `labconsole tune`: a strategy's gains tuned for the worst (or mean) truth RMS over a
//! robustness set of plant variants, under the live rig's safety checks
//! (`controller::tune`); prints the tuned gains, the objective before and after, the held-out
//! check and the search's trace.

use crate::args::{in_range, parse_set, rig, usage, CliError, TuneArgs};
use controller::experiment::{build_spec, default_trajectory, plan, workers, MAX_REPEATS};
use controller::params::plant_param;
use controller::rig::RigKind;
use controller::strategy::{gain_defs, Gains};
use controller::tune::{default_gains, truth_rms_name, tune, Aggregate, Robust, TuneConfig};
use serde_json::json;
use std::process::ExitCode;

/// Most Nelder–Mead iterations.
const MAX_ITERATIONS: u64 = 500;

/// Most held-out variants.
const MAX_HELD_OUT: usize = 100;

/// Parses `KEY=LO..HI,KEY=V` into robustness axes of a rig, each checked as `--set` checks it.
pub fn robust(kind: RigKind, text: &str) -> Result<Vec<Robust>, String> {
    let mut out: Vec<Robust> = Vec::new();
    for item in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        let (key, range) = item
            .split_once('=')
            .ok_or_else(|| format!("`{}` is not KEY=LO..HI", trajectories::quote(item)))?;
        let key = key.trim();
        let def = plant_param(key).ok_or_else(|| {
            format!(
                "`{}` is not a plant parameter (see docs/CLI.md)",
                trajectories::quote(key)
            )
        })?;
        let (lo, hi) = match range.split_once("..") {
            Some((a, b)) => (a.trim(), b.trim()),
            None => (range.trim(), range.trim()),
        };
        let num = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| format!("{key}: `{}` is not a number", trajectories::quote(s)))
        };
        let (lo, hi) = (num(lo)?, num(hi)?);
        if hi < lo {
            return Err(format!("{key}: the range {lo}..{hi} is empty"));
        }
        let mut p = controller::params::PlantParams::for_rig(kind);
        p.set(key, lo).map_err(|e| format!("{key}: {e}"))?;
        p.set(key, hi).map_err(|e| format!("{key}: {e}"))?;
        if out.iter().any(|r| r.def.name == def.name) {
            return Err(format!("{key} is named twice"));
        }
        out.push(Robust { def, lo, hi });
    }
    if out.is_empty() {
        return Err("name at least one KEY=LO..HI".into());
    }
    Ok(out)
}

/// `labconsole tune`.
pub fn run(a: &TuneArgs) -> Result<ExitCode, CliError> {
    let kind = rig(&a.rig)?;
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
    let robust = robust(kind, &a.robust).map_err(|e| usage(format!("--robust: {e}")))?;
    let text = a
        .trajectory
        .clone()
        .unwrap_or_else(|| default_trajectory(kind).to_string());
    let (_, traj) = build_spec(kind, &text).map_err(|e| usage(format!("--trajectory: {e}")))?;
    let plan = plan(kind, &traj).map_err(|e| usage(format!("--trajectory: {e}")))?;
    let mut base = controller::presets::preset(
        a.preset
            .as_deref()
            .unwrap_or(controller::presets::DEFAULT_PRESET),
    )
    .map_err(|e| usage(format!("--preset: {e}")))?
    .params(kind);
    let mut start = Gains::default_for(kind, strategy);
    for kv in &a.set {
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
    let gains = if a.gains.is_empty() {
        default_gains(kind, strategy)
    } else {
        let mut out = Vec::new();
        for n in &a.gains {
            let d = gain_defs(kind, strategy)
                .iter()
                .find(|d| d.name == n.trim())
                .ok_or_else(|| {
                    usage(format!(
                        "--gains: strategy {} has no gain `{}`",
                        strategy.name(),
                        trajectories::quote(n)
                    ))
                })?;
            if start.get(kind, strategy, d.name).is_none_or(|v| v <= 0.0) {
                return Err(usage(format!(
                    "--gains: {} starts at 0; the search scales gains from a positive start",
                    d.name
                )));
            }
            out.push(d);
        }
        out
    };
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
    let t = tune(&cfg).map_err(CliError::Failed)?;
    let names: Vec<&str> = cfg.gains.iter().map(|d| d.name).collect();
    let variant = |v: &controller::tune::Variant| {
        let mut o = serde_json::Map::new();
        for (r, x) in cfg.robust.iter().zip(&v.values) {
            o.insert(r.def.name.into(), json!(x));
        }
        o.insert("seed".into(), json!(v.seed));
        serde_json::Value::Object(o)
    };
    if a.json {
        let doc = json!({
            "rig": kind.name(),
            "strategy": strategy.name(),
            "trajectory": text,
            "objective": { "aggregate": aggregate.name(), "of": truth_rms_name(kind) },
            "gains": names.iter().zip(&t.start_values).zip(&t.values)
                .map(|((n, s), v)| (n.to_string(), json!({ "start": s, "tuned": v })))
                .collect::<serde_json::Map<_, _>>(),
            "before": t.before,
            "after": t.after,
            "held_out": { "before": t.held_before, "after": t.held_after,
                          "variants": t.held.iter().map(variant).collect::<Vec<_>>() },
            "training": t.training.iter().map(variant).collect::<Vec<_>>(),
            "trace": t.trace.iter().map(|s| json!({
                "gains": names.iter().zip(&s.values).map(|(n, v)| (n.to_string(), json!(v)))
                    .collect::<serde_json::Map<_, _>>(),
                "objective": s.objective,
                "infeasible": s.fault,
            })).collect::<Vec<_>>(),
        });
        println!("{}", server::report::pretty(&doc));
        return Ok(ExitCode::SUCCESS);
    }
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
    Ok(ExitCode::SUCCESS)
}
