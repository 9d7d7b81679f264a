//! `sweep --slurm` on a real single-node Slurm cluster (Debian's slurm-wlm and munge, started by
//! `scripts/slurm-local` with a generated slurm.conf): the generated `submit.sh` runs the
//! shards as a job array and the merge as a dependent job, and the merged table equals the
//! local run's, bit for bit (wall times aside). Needs root, as CI has.

use crate::sweep_util;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};
use sweep_util::{ok, results, slurm_scripts, spec_file, SPEC};

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/slurm-local")
}

/// The daemons, stopped when the test ends (passed or not).
struct Cluster(PathBuf);

impl Cluster {
    fn start(dir: &Path) -> Cluster {
        let out = Command::new("bash")
            .arg(script())
            .args(["start", dir.to_str().unwrap()])
            .output()
            .expect("bash runs");
        let cluster = Cluster(dir.to_path_buf());
        assert!(
            out.status.success(),
            "slurm-local start failed:\n{}\n{}",
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        );
        cluster
    }

    fn conf(&self) -> PathBuf {
        self.0.join("slurm.conf")
    }

    fn logs(&self) -> String {
        ["slurmctld.log", "slurmd.log"]
            .iter()
            .map(|f| std::fs::read_to_string(self.0.join(f)).unwrap_or_default())
            .collect::<Vec<_>>()
            .join("\n")
    }
}

impl Drop for Cluster {
    fn drop(&mut self) {
        let _ = Command::new("bash")
            .arg(script())
            .args(["stop", self.0.to_str().unwrap()])
            .status();
    }
}

#[test]
fn a_sweep_through_sbatch_on_a_real_cluster_equals_the_local_run() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    let cluster = Cluster::start(&tmp.path().join("slurm"));
    let spec = spec_file(tmp.path(), SPEC);
    let local = tmp.path().join("local");
    ok(&["sweep", &spec, "--out", local.to_str().unwrap()]);
    let dir = tmp.path().join("cluster");
    slurm_scripts(&spec, &dir, 4);
    let out = Command::new("sh")
        .arg(dir.join("submit.sh"))
        .env("SLURM_CONF", cluster.conf())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "submit.sh: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let jobs = std::fs::read_to_string(dir.join("jobs")).unwrap();
    let merge_job = jobs.split_whitespace().nth(1).unwrap().to_string();
    // Wait until the merge job has left the queue.
    let t0 = Instant::now();
    loop {
        let q = Command::new("squeue")
            .args(["-h", "-j", &merge_job, "-o", "%T"])
            .env("SLURM_CONF", cluster.conf())
            .output()
            .unwrap();
        let state = String::from_utf8_lossy(&q.stdout).trim().to_string();
        if state.is_empty() || state == "COMPLETED" {
            break;
        }
        assert!(
            !state.contains("FAILED") && !state.contains("CANCELLED"),
            "merge job {state}"
        );
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "the jobs did not finish: {state}\n{}",
            cluster.logs()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let logs: String = (0..4)
        .map(|i| format!("shard-{i}.out"))
        .chain(["merge.out".to_string()])
        .map(|f| std::fs::read_to_string(dir.join("logs").join(f)).unwrap_or_default())
        .collect();
    assert!(
        dir.join("results.parquet").exists(),
        "no merged table; job logs:\n{logs}\n{}",
        cluster.logs()
    );
    for i in 0..4 {
        assert!(dir.join(format!("shards/{i}/results.parquet")).exists());
    }
    assert_eq!(results(&dir), results(&local));
}
