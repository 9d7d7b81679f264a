//! Benchmark: the sweep command's throughput, in points (rows) per second, on one core and on
//! all cores: a 32-point seed sweep of double-dual on the full 126 s `bicycle8` on the
//! calibrated plant, run by the built binary with `--jobs 1` and `--jobs N` (N: this machine's
//! cores) into fresh directories, three times each (the median is printed). Wall time includes
//! start-up, planning and the Parquet writes.
//!
//! Then the same on one core with `[set] physics_hz = 3000`, the coarsest physics step whose
//! RMS errors stay within 1 % of the 10 kHz reference (`controller/tests/physics_step.rs`),
//! and a one-point sweep of it: the command's fixed start-up (planning, the table).
//!
//! `cargo bench --bench sweep` (set `LABCONSOLE_BENCH_POINTS` to change the number of points).

use std::process::Command;
use std::time::Instant;

fn main() {
    let points: u32 = std::env::var("LABCONSOLE_BENCH_POINTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(32);
    let tmp = std::env::temp_dir().join(format!("labconsole-sweep-bench-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).expect("a temporary directory");
    let spec_text = |set: &str| {
        format!(
            "rig = \"mapaman\"\ntrajectory = \"bicycle8\"\nstrategies = [\"double-dual\"]\n\
             preset = \"paper\"\n{set}[axes]\nseed = {{ from = 1, to = {points} }}\n"
        )
    };
    let spec = tmp.join("spec.toml");
    std::fs::write(&spec, spec_text("")).expect("the spec");
    let coarse = tmp.join("spec-3khz.toml");
    std::fs::write(&coarse, spec_text("[set]\nphysics_hz = 3000\n")).expect("the spec");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "{:<8} {:<10} {:>8} {:>10} {:>10} {:>12}",
        "jobs", "physics", "points", "median s", "points/s", "x realtime"
    );
    let mut rates = Vec::new();
    let runs = [
        (1, &spec, "10 kHz"),
        (cores, &spec, "10 kHz"),
        (1, &coarse, "3 kHz"),
    ];
    // Each sweep three times into fresh directories: the median wall time (a noisy shared
    // machine slows single runs by tens of percent).
    let median_wall = |jobs: usize, spec: &std::path::Path, tag: &str| {
        let mut walls = Vec::new();
        for k in 0..3 {
            let out = tmp.join(format!("out-{tag}-{k}"));
            let t0 = Instant::now();
            let status = Command::new(env!("CARGO_BIN_EXE_labconsole"))
                .arg("sweep")
                .arg(spec)
                .arg("--out")
                .arg(&out)
                .args(["--jobs", &jobs.to_string()])
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .status()
                .expect("the binary runs");
            walls.push(t0.elapsed().as_secs_f64());
            assert!(status.success(), "the sweep failed");
        }
        walls.sort_by(f64::total_cmp);
        walls[1]
    };
    for (jobs, spec, physics) in runs {
        let wall = median_wall(jobs, spec, &format!("{jobs}-{}", rates.len()));
        let rate = f64::from(points) / wall;
        // Simulated time per point: the 126 s trajectory (the 1 s settle not counted).
        println!(
            "{jobs:<8} {physics:<10} {points:>8} {wall:>10.2} {rate:>10.2} {:>12.0}",
            rate * 126.0
        );
        rates.push(rate);
    }
    println!(
        "all cores / one core: {:.2}x on {cores} cores; 3 kHz / 10 kHz on one core: {:.2}x",
        rates[1] / rates[0],
        rates[2] / rates[0]
    );
    // The command's fixed cost: a one-point sweep at 3 kHz on one core, less one point's share
    // of the 3 kHz run above.
    let one = tmp.join("spec-3khz-one.toml");
    let one_text =
        spec_text("[set]\nphysics_hz = 3000\n").replace(&format!("to = {points} }}"), "to = 1 }");
    std::fs::write(&one, one_text).expect("the spec");
    let wall_one = median_wall(1, &one, "one");
    println!(
        "one-point sweep (3 kHz, one core): {wall_one:.3} s; start-up ≈ {:.3} s",
        wall_one - 1.0 / rates[2]
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
