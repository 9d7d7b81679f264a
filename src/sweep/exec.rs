//! Runs a sweep's rows on worker threads: each row is a trial of one strategy at one point,
//! one run per worker at a time (a row's repeats on the same worker), with a progress bar and
//! an ETA on a terminal. Rows whose trial would be the same (a gain axis of another strategy)
//! share one trial.

use super::error::{RowError, SweepError};
use super::spec::{inputs, resolve, AxisValue, Point, SweepSpec};
use super::table::{metric_values, Row};
use controller::experiment::{Experiment, ExperimentError};
use controller::rig::Strategy;
use controller::trial::{run_trial, Metrics};
use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};

/// What a computation did.
pub struct Stats {
    /// Trials run (rows computed may be more: see the module doc).
    pub trials: usize,
    /// Worker threads used (no more than there were trials).
    pub workers: usize,
}

/// One trial to run and the rows that take its result.
struct Work {
    strategy: Strategy,
    trajectory: String,
    seed: u64,
    overrides: Vec<(String, f64)>,
    rows: Vec<(u64, usize)>,
}

/// The overrides that act on a strategy's trial: plant parameters and its own gains.
fn acting(strategy: &str, overrides: Vec<(String, f64)>) -> Vec<(String, f64)> {
    overrides
        .into_iter()
        .filter(|(k, _)| k.split_once('.').is_none_or(|(s, _)| s == strategy))
        .collect()
}

/// The rows grouped into trials: rows whose trial would be the same (a gain axis of another
/// strategy) share one.
fn group(spec: &SweepSpec, points: &[Point], rows: &[(u64, usize)]) -> Vec<Work> {
    let mut work: Vec<Work> = Vec::new();
    let mut index: HashMap<String, usize> = HashMap::new();
    for &(p, s) in rows {
        let name = &spec.strategies[s];
        let (overrides, trajectory, seed) = resolve(spec, &points[p as usize]);
        let overrides = acting(name, overrides);
        let key = format!(
            "{name}|{trajectory}|{seed}|{:?}",
            overrides
                .iter()
                .map(|(k, v)| (k, v.to_bits()))
                .collect::<Vec<_>>()
        );
        let i = *index.entry(key).or_insert_with(|| {
            work.push(Work {
                strategy: spec.rig.strategy(name).unwrap_or(Strategy::Single),
                trajectory: trajectory.to_string(),
                seed,
                overrides,
                rows: Vec::new(),
            });
            work.len() - 1
        });
        work[i].rows.push((p, s));
    }
    work
}

/// One planned experiment per trajectory of the work.
fn bases<'w>(
    spec: &SweepSpec,
    work: &'w [Work],
) -> Result<HashMap<&'w str, Experiment>, ExperimentError> {
    let mut bases: HashMap<&str, Experiment> = HashMap::new();
    for w in work {
        if !bases.contains_key(w.trajectory.as_str()) {
            let e = spec.base(&w.trajectory, spec.seed)?;
            bases.insert(&w.trajectory, e);
        }
    }
    Ok(bases)
}

/// Runs `rows` (point, strategy index) of `spec` on `workers` threads; `done(row)` takes each
/// row on the calling thread as it finishes (its error stops the sweep).
pub fn compute(
    spec: &SweepSpec,
    points: &[Point],
    rows: &[(u64, usize)],
    workers: usize,
    mut done: impl FnMut(Row) -> Result<(), SweepError>,
) -> Result<Stats, SweepError> {
    let work = group(spec, points, rows);
    let bases = bases(spec, &work)?;
    let bar = progress(rows.len() as u64);
    let next = AtomicUsize::new(0);
    let (tx, rx) = std::sync::mpsc::channel();
    let workers = workers.clamp(1, work.len().max(1));
    let result = std::thread::scope(|scope| {
        for _ in 0..workers {
            let tx = tx.clone();
            let (next, work, bases) = (&next, &work, &bases);
            scope.spawn(move || loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(w) = work.get(i) else { break };
                let r = trial(&bases[w.trajectory.as_str()], w);
                if tx.send((i, r)).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        for (i, r) in rx {
            let w = &work[i];
            for &(p, s) in &w.rows {
                let row = row(spec, &points[p as usize], p, s, w, &r);
                if let Err(e) = done(row) {
                    // Stop handing out work; the workers finish what they hold.
                    next.store(work.len(), Ordering::Relaxed);
                    return Err(e);
                }
                bar.inc(1);
            }
        }
        Ok(())
    });
    bar.finish_and_clear();
    result.map(|()| Stats {
        trials: work.len(),
        workers,
    })
}

/// The progress bar: on stderr when it is a terminal, hidden otherwise.
fn progress(n: u64) -> indicatif::ProgressBar {
    let bar =
        indicatif::ProgressBar::with_draw_target(Some(n), indicatif::ProgressDrawTarget::stderr());
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "sweep {bar:40} {pos}/{len} rows, {per_sec}, ETA {eta}",
    ) {
        bar.set_style(style);
    }
    bar
}

/// One trial: the base experiment with the point's overrides and seed.
fn trial(base: &Experiment, w: &Work) -> Result<(Metrics, f64), RowError> {
    let mut exp = base.with_overrides(&w.overrides)?;
    exp.seed = w.seed;
    let gains = exp
        .strategies
        .iter()
        .find(|(s, _)| *s == w.strategy)
        .map(|(_, g)| *g)
        .ok_or(RowError::NotInSweep)?;
    let spec = exp.trial_spec(w.strategy, gains);
    let r = run_trial(&spec, &exp.plan, 1, |_, _| {})?;
    Ok((r.metrics, r.wall_s))
}

fn row(
    spec: &SweepSpec,
    point: &[AxisValue],
    p: u64,
    s: usize,
    w: &Work,
    r: &Result<(Metrics, f64), RowError>,
) -> Row {
    let (_, _, axes) = inputs(spec, point);
    let ncols = super::table::metric_columns(spec.rig).len();
    let (metrics, error, wall_s) = match r {
        Ok((m, wall)) => (metric_values(spec.rig, m), None, *wall),
        Err(e) => (vec![None; ncols], Some(e.to_string()), 0.0),
    };
    Row {
        point: p,
        strategy: spec.strategies[s].clone(),
        trajectory: w.trajectory.clone(),
        seed: w.seed,
        axes,
        metrics,
        error,
        wall_s,
        version: super::VERSION.to_string(),
    }
}
