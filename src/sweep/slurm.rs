//! `sweep --slurm`: the batch scripts that run a sweep's shards as a Slurm job array and merge
//! them in a job that depends on the array (Slurm schedules; we only write its scripts).
//!
//! `DIR/spec.toml` is a copy of the spec, so the jobs do not depend on where it was;
//! `DIR/shard.sbatch` is the array (task I runs `--shard I/N` into `DIR/shards/I`);
//! `DIR/merge.sbatch` merges them into `DIR`; `DIR/submit.sh` submits both.

use super::error::SweepError;
use super::spec::SweepSpec;
use std::path::{Path, PathBuf};

/// A word for the shell, single-quoted (also the `sh PATH` the sweep prints to copy).
pub fn quote(s: &str) -> String {
    format!("'{}'", s.replace('\'', r"'\''"))
}

fn path_str(p: &Path) -> Result<String, SweepError> {
    p.to_str()
        .filter(|s| !s.chars().any(char::is_control))
        .map(str::to_string)
        .ok_or_else(|| SweepError::ScriptPath(p.to_path_buf()))
}

/// Writes the scripts into `dir`; returns the path of `submit.sh`.
pub fn write(
    dir: &Path,
    spec_text: &str,
    spec: &SweepSpec,
    shards: u32,
) -> Result<PathBuf, SweepError> {
    let dir = dir.canonicalize().map_err(|why| SweepError::Locate {
        path: dir.to_path_buf(),
        why,
    })?;
    let exe = std::env::current_exe().map_err(|why| SweepError::Locate {
        path: "the labconsole binary".into(),
        why,
    })?;
    let (d, exe) = (path_str(&dir)?, path_str(&exe)?);
    let io = |name: &str, text: &str| super::write_file(&dir, name, text.as_bytes());
    let logs = dir.join("logs");
    std::fs::create_dir_all(&logs).map_err(|e| SweepError::Write {
        path: logs,
        why: e.into(),
    })?;
    io("spec.toml", spec_text)?;
    let q = |s: &str| quote(s);
    let last = shards - 1;
    let shard = format!(
        "#!/bin/sh\n\
         # Sweep {hash}: shard $SLURM_ARRAY_TASK_ID of {shards} (written by `labconsole sweep --slurm`).\n\
         #SBATCH --job-name=sweep-{hash}\n\
         #SBATCH --array=0-{last}\n\
         #SBATCH --output={logs}/shard-%a.out\n\
         set -eu\n\
         exec {exe} sweep {spec} --out {d}/shards/\"$SLURM_ARRAY_TASK_ID\" \\\n  \
         --shard \"$SLURM_ARRAY_TASK_ID/{shards}\" --jobs \"${{SLURM_CPUS_PER_TASK:-1}}\"\n",
        hash = spec.hash,
        logs = q(&format!("{d}/logs")),
        exe = q(&exe),
        spec = q(&format!("{d}/spec.toml")),
        d = q(&d),
    );
    let parts: Vec<String> = (0..shards).map(|i| q(&format!("{d}/shards/{i}"))).collect();
    let merge = format!(
        "#!/bin/sh\n\
         # Sweep {hash}: merges the {shards} shards into {dq} (written by `labconsole sweep --slurm`).\n\
         #SBATCH --job-name=sweep-{hash}-merge\n\
         #SBATCH --output={log}\n\
         set -eu\n\
         exec {exe} sweep merge --out {dq} {parts}\n",
        hash = spec.hash,
        dq = q(&d),
        log = q(&format!("{d}/logs/merge.out")),
        exe = q(&exe),
        parts = parts.join(" "),
    );
    let submit = format!(
        "#!/bin/sh\n\
         # Submits sweep {hash} ({points} points) to Slurm: a job array of {shards} shards, then\n\
         # the merge as a job that starts when all of them succeeded. Extra arguments go to both\n\
         # sbatch calls (e.g. --partition=NAME, --cpus-per-task=4, --time=1:00:00).\n\
         # Written by `labconsole sweep --slurm`; results: {d}/results.parquet.\n\
         set -eu\n\
         array=$(sbatch --parsable \"$@\" {shard})\n\
         array=${{array%%;*}}\n\
         merge=$(sbatch --parsable --dependency=afterok:\"$array\" \"$@\" {merge})\n\
         merge=${{merge%%;*}}\n\
         echo \"sweep {hash}: shards in job $array, merge in job $merge\"\n\
         echo \"$array $merge\" > {jobs}\n",
        hash = spec.hash,
        points = spec.points_total(),
        d = d,
        shard = q(&format!("{d}/shard.sbatch")),
        merge = q(&format!("{d}/merge.sbatch")),
        jobs = q(&format!("{d}/jobs")),
    );
    io("shard.sbatch", &shard)?;
    io("merge.sbatch", &merge)?;
    io("submit.sh", &submit)?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        for name in ["shard.sbatch", "merge.sbatch", "submit.sh"] {
            let _ =
                std::fs::set_permissions(dir.join(name), std::fs::Permissions::from_mode(0o755));
        }
    }
    Ok(dir.join("submit.sh"))
}
