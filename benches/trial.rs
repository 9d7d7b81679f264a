//! Benchmark: one 126 s `bicycle8` trial under `double-dual` (and the other strategies, for
//! ratios in the same run), on one core, on the `ideal` and the calibrated `paper` plant side
//! by side; then double-dual on `paper` at the 3 kHz physics step a sweep may choose
//! (`controller/tests/physics_step.rs`). Prints wall time per trial and the real-time factor.
//!
//! `cargo bench --bench trial` (set `LABCONSOLE_BENCH_RUNS` to change the number of runs, and
//! `LABCONSOLE_BENCH_ONLY` to a preset column's value, e.g. `paper@3k`, to run only those rows:
//! the profile in ARCHITECTURE.md, "Performance", is `perf record` of that).

use controller::rig::{Kinematics, RigKind, Strategy};
use controller::strategy::Gains;
use controller::trial::{run_once, TrialSpec};
use std::time::Instant;

fn main() {
    let runs: u32 = std::env::var("LABCONSOLE_BENCH_RUNS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5);
    let only = std::env::var("LABCONSOLE_BENCH_ONLY").ok();
    let cases = [
        (RigKind::Mapaman, Strategy::DoubleDual, "bicycle8"),
        (RigKind::Mapaman, Strategy::Single, "bicycle8"),
        (
            RigKind::Rrr3,
            Strategy::Dual,
            "circle:radius_mm=80,speed_mm_s=21",
        ),
    ];
    println!(
        "{:<10} {:<12} {:<36} {:<8} {:>10} {:>10} {:>10} {:>10}",
        "rig", "strategy", "trajectory", "preset", "best ms", "median ms", "x median", "x best"
    );
    let presets = ["ideal", "paper"].map(|n| controller::presets::preset(n).expect("a preset"));
    let paper = presets[1];
    let rows = cases
        .into_iter()
        .flat_map(|c| presets.iter().map(move |p| (c, *p, None)))
        .chain([(cases[0], paper, Some(3000.0))]);
    for ((kind, strategy, traj), preset, physics_hz) in rows {
        let label = match physics_hz {
            Some(_) => "paper@3k",
            None => preset.name,
        };
        if only.as_deref().is_some_and(|o| o != label) {
            continue;
        }
        let spec: trajectories::Spec = traj.parse().expect("built-in spec");
        let tr = spec.build(&kind.frame()).expect("built-in trajectory");
        let plan = Kinematics::nominal(kind).plan(&tr).expect("feasible");
        let ts = TrialSpec {
            kind,
            strategy,
            gains: Gains::default_for(kind, strategy),
            params: {
                let mut p = preset.params(kind);
                p.physics_hz = physics_hz.unwrap_or(p.physics_hz);
                p
            },
            rate_hz: 1000.0,
            repeats: 1,
            seed: 1,
        };
        let mut times = Vec::new();
        for r in 0..runs {
            let t0 = Instant::now();
            let m = run_once(&ts, &plan, r, |_| true).expect("trial runs");
            times.push(t0.elapsed().as_secs_f64());
            std::hint::black_box(m);
        }
        times.sort_by(f64::total_cmp);
        let best = times[0];
        let median = times[times.len() / 2];
        println!(
            "{:<10} {:<12} {:<36} {:<8} {:>10.1} {:>10.1} {:>10.0} {:>10.0}",
            kind.name(),
            strategy.name(),
            traj,
            label,
            best * 1e3,
            median * 1e3,
            tr.duration() / median,
            tr.duration() / best
        );
    }
}
