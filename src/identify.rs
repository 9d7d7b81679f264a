//! `labconsole identify`: plant parameters fitted to a metrics table (`controller::identify`),
//! the table being the papers' (`--target paper`) or a `compare --json` document.

use crate::args::{failed, usage, CliError, IdentifyArgs};
use controller::experiment::{build_spec, plan, workers, MAX_REPEATS};
use controller::identify::{channel, fit, Cell, Compared, Fit, FitConfig, StatKind, Target};
use controller::params::plant_param;
use controller::rig::{RigKind, Strategy};
use controller::trial::{sources, Source};
use server::doc::wire::trials::MetricsDoc;
use std::collections::BTreeMap;
use std::io::Read;
use std::process::ExitCode;

/// Largest target document read, bytes.
const MAX_DOC: u64 = 16 << 20;

/// Most Nelder–Mead iterations.
const MAX_ITERATIONS: u64 = 1000;

/// `labconsole identify`.
pub fn run(a: &IdentifyArgs) -> Result<ExitCode, CliError> {
    if a.backlash {
        return crate::backlash::run(a);
    }
    if a.frequency {
        return crate::frequency::run(a);
    }
    if a.recording.is_some() || a.db.is_some() || a.json {
        return Err(usage(
            "--recording, --db and --json go with --backlash (a fit prints tables)",
        ));
    }
    let kind = a.setup.kind()?;
    crate::args::in_range("repeats", a.repeats, 1, MAX_REPEATS)?;
    crate::args::in_range("iterations", a.iterations, 1, MAX_ITERATIONS)?;
    let preset = a.setup.preset.as_deref().unwrap_or("ideal");
    let base = a.setup.plant(kind, preset)?;
    let defs = fitted_params(a, kind)?;
    let mut strategies = Vec::new();
    for s in &a.strategies {
        let s = kind
            .strategy(s.trim())
            .map_err(|e| usage(format!("--strategies: {e}")))?;
        if !strategies.contains(&s) {
            strategies.push(s);
        }
    }
    let target = if a.target == "paper" {
        Target::paper(kind).map_err(failed)?
    } else {
        target_file(kind, &a.target).map_err(|e| usage(format!("--target {}: {e}", a.target)))?
    };
    if !target
        .cells
        .iter()
        .any(|c| strategies.contains(&c.strategy))
    {
        return Err(usage(format!(
            "--target {}: it has no values for --strategies {}",
            a.target,
            a.strategies.join(",")
        )));
    }
    let cfg = FitConfig {
        base,
        names: defs,
        strategies,
        repeats: a.repeats,
        seed: a.seed,
        rate_hz: 1000.0,
        iterations: a.iterations,
        workers: workers(),
    };
    let r = fit(&target, &cfg).map_err(failed)?;
    print(a, preset, &target, &cfg, &r);
    Ok(ExitCode::SUCCESS)
}

/// The plant parameters `--fit` names (the rig's paper fit when none), each once, continuous
/// and of this rig.
fn fitted_params(
    a: &IdentifyArgs,
    kind: RigKind,
) -> Result<Vec<&'static controller::params::ParamDef>, CliError> {
    let names: Vec<&str> = if a.fit.is_empty() {
        controller::presets::PAPER_FITS
            .iter()
            .find(|(k, _)| *k == kind)
            .map(|(_, n)| n.to_vec())
            .unwrap_or_default()
    } else {
        a.fit.iter().map(|s| s.trim()).collect()
    };
    let mut defs = Vec::new();
    for n in &names {
        let d = plant_param(n).ok_or_else(|| {
            usage(format!(
                "--fit: `{}` is not a plant parameter (see docs/CLI.md)",
                trajectories::quote(n)
            ))
        })?;
        if d.only.is_some_and(|r| r != kind) {
            return Err(usage(format!(
                "--fit: `{n}` is not a parameter of the {} rig",
                kind.name()
            )));
        }
        if d.name == "mech_seed" || d.name == "physics_hz" || d.name == "motor_encoder_on_output" {
            return Err(usage(format!("--fit: `{n}` is not a continuous parameter")));
        }
        if defs
            .iter()
            .any(|x: &&controller::params::ParamDef| x.name == d.name)
        {
            return Err(usage(format!("--fit: `{n}` is named twice")));
        }
        defs.push(d);
    }
    Ok(defs)
}

/// The fit's tables: the values, the residuals, the fitted and the predicted cells.
fn print(a: &IdentifyArgs, preset: &str, target: &Target, cfg: &FitConfig, r: &Fit) {
    let kind = target.kind;
    let fitted_names: Vec<&str> = cfg.strategies.iter().map(|s| s.name()).collect();
    println!(
        "identify: rig {}, base preset {preset}, target {}, fitted on {} ({} values), {} runs per \
         strategy, seed {}, {} iterations, {} evaluations",
        kind.name(),
        a.target,
        fitted_names.join(","),
        r.fitted.len(),
        cfg.repeats,
        cfg.seed,
        cfg.iterations,
        r.evaluations
    );
    println!("fitted values:");
    for (d, v) in cfg.names.iter().zip(&r.values) {
        println!("  {} = {:.4}", d.name, v);
    }
    println!(
        "residual: RMS of ln(simulated / target) over the {} fitted values: {:.4} (typically off \
         by x{:.3}); at the start {:.4} (x{:.3})",
        r.fitted.len(),
        r.residual,
        r.residual.exp(),
        r.start_residual,
        r.start_residual.exp()
    );
    print!("{}", table("fitted", target, &r.fitted));
    if !r.predicted.is_empty() {
        print!("{}", table("predicted (not fitted)", target, &r.predicted));
        let p = controller::identify::residual(&r.predicted);
        println!(
            "prediction residual over the {} predicted values: {p:.4} (x{:.3})",
            r.predicted.len(),
            p.exp()
        );
    }
}

/// The cells as lines: trajectory, strategy, source.channel.stat, target, simulated, ratio.
fn table(title: &str, target: &Target, cells: &[Compared]) -> String {
    let mut o = format!(
        "{title}:\n  {:<36} {:<12} {:<24} {:>8} {:>8} {:>7}\n",
        "trajectory", "strategy", "value", "target", "sim", "ratio"
    );
    for c in cells {
        let Cell {
            traj,
            strategy,
            source,
            channel,
            stat,
            value,
        } = &c.cell;
        o.push_str(&format!(
            "  {:<36} {:<12} {:<24} {:>8.2} {:>8.2} {:>7.2}\n",
            target.trajectories[*traj].0,
            strategy.name(),
            format!("{}.{}.{}", source.name(), channel, stat.name()),
            value,
            c.sim,
            c.sim / value
        ));
    }
    o
}

/// The part of a `compare --json` (or `trial --json`) document a target reads.
#[derive(serde::Deserialize)]
struct TargetDoc {
    rig: String,
    trajectory: String,
    strategies: BTreeMap<String, TargetStrategy>,
}

#[derive(serde::Deserialize)]
struct TargetStrategy {
    metrics: MetricsDoc,
}

/// Why a target document is refused.
#[derive(Debug, thiserror::Error)]
enum TargetError {
    /// The file cannot be read.
    #[error("cannot read it ({0})")]
    Read(std::io::Error),
    /// Not the document.
    #[error("not a compare --json document ({0})")]
    Json(serde_json::Error),
    /// Another rig's document.
    #[error("its rig is `{found}`, not {rig}")]
    Rig {
        /// The document's rig.
        found: String,
        /// Ours.
        rig: &'static str,
    },
    /// Its trajectory does not build or plan.
    #[error(transparent)]
    Experiment(#[from] controller::experiment::ExperimentError),
    /// A strategy the rig does not have.
    #[error(transparent)]
    Strategy(#[from] controller::spec::SpecError),
    /// A source the rig does not have.
    #[error("`{0}` is not an error source of this rig")]
    Source(String),
    /// A channel the source does not have.
    #[error("`{channel}` is not a channel of {of}")]
    Channel {
        /// The channel.
        channel: String,
        /// The source.
        of: String,
    },
    /// A value that cannot be an error's size.
    #[error("{at} = {value} is not a positive error")]
    Value {
        /// `STRATEGY.SOURCE.CHANNEL.STAT`.
        at: String,
        /// The value.
        value: f64,
    },
}

/// A target from a `compare --json` (or `trial --json`) document.
fn target_file(kind: RigKind, path: &str) -> Result<Target, TargetError> {
    let f = std::fs::File::open(path).map_err(TargetError::Read)?;
    let mut text = String::new();
    f.take(MAX_DOC)
        .read_to_string(&mut text)
        .map_err(TargetError::Read)?;
    let doc: TargetDoc = serde_json::from_str(&text).map_err(TargetError::Json)?;
    if doc.rig != kind.name() {
        return Err(TargetError::Rig {
            found: trajectories::quote(&doc.rig).to_string(),
            rig: kind.name(),
        });
    }
    let (_, traj) = build_spec(kind, &doc.trajectory)?;
    let plan = plan(kind, &traj)?;
    let mut cells = Vec::new();
    for (sname, sdoc) in &doc.strategies {
        let strategy: Strategy = kind.strategy(sname)?;
        for (srcname, chans) in &sdoc.metrics {
            let source: Source = sources(kind)
                .iter()
                .map(|(s, _)| *s)
                .find(|s| s.name() == srcname)
                .ok_or_else(|| TargetError::Source(trajectories::quote(srcname).to_string()))?;
            for (cname, stat) in chans {
                let ch = channel(kind, source, cname).ok_or_else(|| TargetError::Channel {
                    channel: trajectories::quote(cname).to_string(),
                    of: srcname.clone(),
                })?;
                for (kind_, v) in [(StatKind::Max, stat.max), (StatKind::Rms, stat.rms)] {
                    // null (a value that was not a number) is left out of the fit.
                    let Some(v) = v else { continue };
                    if !(v.is_finite() && v > 0.0 && v < 1e6) {
                        return Err(TargetError::Value {
                            at: format!("{sname}.{srcname}.{cname}.{}", kind_.name()),
                            value: v,
                        });
                    }
                    cells.push(Cell {
                        traj: 0,
                        strategy,
                        source,
                        channel: ch.name,
                        stat: kind_,
                        value: v,
                    });
                }
            }
        }
    }
    Ok(Target {
        kind,
        trajectories: vec![(doc.trajectory, plan)],
        cells,
    })
}
