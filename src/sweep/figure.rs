//! The heat maps of a grid sweep: per strategy, the headline truth RMS over the first two gain
//! or plant-parameter axes (mean over the rows that share the pair, when there are more axes),
//! as `DIR/heatmap-STRATEGY.svg`.

use super::error::SweepError;
use super::spec::{numeric_axes, AxisKind, Sampling, SweepSpec, Values};
use super::summary::row_truth_rms;
use super::table::{metric_columns, Table};
use server::doc::figures::heatmap::{svg, HeatMap};
use std::path::{Path, PathBuf};

/// The grid values of axis `k`.
fn grid_values(spec: &SweepSpec, k: usize) -> Vec<f64> {
    let a = &spec.axes[k];
    match &a.values {
        Values::List(v) => v
            .iter()
            .filter_map(|x| match x {
                super::spec::AxisValue::Num(n) => Some(*n),
                super::spec::AxisValue::Text(_) => None,
            })
            .collect(),
        Values::Range { .. } => (0..a.grid_len()).map(|i| a.grid_num(i)).collect(),
    }
}

/// Writes the heat maps of a grid sweep with at least two numeric axes; returns their paths
/// (none for other sweeps).
pub fn write(spec: &SweepSpec, t: &Table, dir: &Path) -> Result<Vec<PathBuf>, SweepError> {
    let numeric: Vec<usize> = numeric_axes(spec).keys().copied().collect();
    if spec.sampling != Sampling::Grid || numeric.len() < 2 {
        return Ok(Vec::new());
    }
    let (kx, ky) = (numeric[0], numeric[1]);
    debug_assert!(spec.axes[kx].kind == AxisKind::Override);
    let (xs, ys) = (grid_values(spec, kx), grid_values(spec, ky));
    let cols = metric_columns(spec.rig);
    let mut out = Vec::new();
    for s in &spec.strategies {
        let mut sum = vec![vec![(0.0, 0u32); xs.len()]; ys.len()];
        for r in t.rows.iter().filter(|r| &r.strategy == s) {
            let (Some(i), Some(j)) = (
                xs.iter().position(|x| x.to_bits() == r.axes[0].to_bits()),
                ys.iter().position(|y| y.to_bits() == r.axes[1].to_bits()),
            ) else {
                continue;
            };
            if let Some(v) = row_truth_rms(spec, &cols, r) {
                sum[j][i].0 += v;
                sum[j][i].1 += 1;
            }
        }
        let cells: Vec<Vec<Option<f64>>> = sum
            .iter()
            .map(|row| {
                row.iter()
                    .map(|&(v, n)| (n > 0).then(|| v / f64::from(n)))
                    .collect()
            })
            .collect();
        let title = format!("{s}, {}", spec.trajectory);
        let text = svg(&HeatMap {
            title: &title,
            x: (&spec.axes[kx].key, &xs),
            y: (&spec.axes[ky].key, &ys),
            value: match spec.rig {
                controller::rig::RigKind::Mapaman => "truth RMS (deg)",
                controller::rig::RigKind::Rrr3 => "truth RMS (mm)",
            },
            cells: &cells,
        })?;
        let name = format!("heatmap-{s}.svg");
        super::write_file(dir, &name, text.as_bytes())?;
        let path = dir.join(name);
        out.push(path);
    }
    Ok(out)
}
