//! `summary.txt`: what was swept, how much of it is in the table, and the best row of each
//! strategy by the headline `truth` RMS.

use super::spec::{numeric_axes, AxisValue, Sampling, SweepSpec, Values};
use super::table::{metric_columns, Row, Table};
use super::Shard;
use controller::tune::{truth_channels, truth_rms_name};
use std::fmt::Write;

/// The headline truth RMS of a row, from its metric columns.
pub fn row_truth_rms(spec: &SweepSpec, cols: &[String], r: &Row) -> Option<f64> {
    let names = truth_channels(spec.rig);
    let mut sum = 0.0;
    for n in names {
        let i = cols.iter().position(|c| *c == format!("truth.{n}.rms"))?;
        sum += r.metrics[i]?;
    }
    Some(sum / names.len() as f64)
}

fn values(v: &Values) -> String {
    match v {
        Values::List(l) => l
            .iter()
            .map(|x| match x {
                AxisValue::Num(n) => format!("{n}"),
                AxisValue::Text(t) => t.clone(),
            })
            .collect::<Vec<_>>()
            .join(", "),
        Values::Range {
            from,
            to,
            steps: Some(steps),
        } => format!("{from} to {to} ({steps} grid steps)"),
        Values::Range { from, to, .. } => format!("{from} to {to}"),
    }
}

/// The summary of a table.
pub fn text(spec: &SweepSpec, t: &Table, shard: Option<Shard>) -> String {
    let mut o = String::new();
    let _ = writeln!(o, "sweep {} (labconsole {})", spec.hash, t.version);
    let _ = writeln!(
        o,
        "rig {}, trajectory {}, strategies {}, {} run(s) per row, seed {}, preset {}",
        spec.rig.name(),
        spec.trajectory,
        spec.strategies.join(","),
        spec.repeats,
        spec.seed,
        spec.preset
            .as_deref()
            .unwrap_or(controller::presets::DEFAULT_PRESET)
    );
    let sampling = match spec.sampling {
        Sampling::Grid => "grid".to_string(),
        Sampling::Random { n, seed } => format!("random, n = {n}, seed {seed}"),
        Sampling::Lhs { n, seed } => format!("Latin hypercube, n = {n}, seed {seed}"),
    };
    let _ = writeln!(o, "sampling: {sampling}; {} points", spec.points_total());
    for a in &spec.axes {
        let _ = writeln!(o, "  axis {}: {}", a.key, values(&a.values));
    }
    let expected = spec.points_total() * spec.strategies.len() as u64;
    let failed = t.rows.iter().filter(|r| r.error.is_some()).count();
    let scope = match shard {
        Some(s) if s.count > 1 => format!(" (shard {}/{})", s.index, s.count),
        _ => String::new(),
    };
    let _ = writeln!(
        o,
        "rows: {} of {expected}{scope}; failed: {failed}; trial wall time {:.2} s in all",
        t.rows.len(),
        t.rows.iter().map(|r| r.wall_s).sum::<f64>()
    );
    let cols = metric_columns(spec.rig);
    let axes = numeric_axes(spec);
    let _ = writeln!(
        o,
        "best row of each strategy by {}:",
        truth_rms_name(spec.rig)
    );
    for s in &spec.strategies {
        let best = t
            .rows
            .iter()
            .filter(|r| &r.strategy == s)
            .filter_map(|r| row_truth_rms(spec, &cols, r).map(|v| (v, r)))
            .min_by(|a, b| a.0.total_cmp(&b.0));
        let Some((v, r)) = best else {
            let _ = writeln!(o, "  {s:<12} no rows");
            continue;
        };
        let inputs: Vec<String> = axes
            .values()
            .zip(&r.axes)
            .map(|(k, x)| format!("{k}={x}"))
            .collect();
        let _ = writeln!(
            o,
            "  {s:<12} {v:.4} at point {} ({}trajectory {}, seed {})",
            r.point,
            inputs.iter().map(|i| format!("{i}, ")).collect::<String>(),
            r.trajectory,
            r.seed
        );
    }
    o
}
