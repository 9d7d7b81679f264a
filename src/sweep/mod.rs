//! `labconsole sweep`: a spec's points × strategies run on all cores, one Parquet table of
//! results and a summary, resumable; `--shard I/N` runs one slice, `--slurm` writes the job
//! array that runs them all on a cluster, `sweep merge` joins the slices.

pub mod error;
mod exec;
mod figure;
mod slurm;
pub mod spec;
mod summary;
pub mod table;

use crate::args::{failed, usage, CliError, SweepArgs, SweepCommand, SweepMergeArgs};
use error::SweepError;
use spec::{Point, SweepSpec};
use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use table::{Row, Table};

/// The version written into every row and checked on resume and merge.
pub const VERSION: &str = server::VERSION;

/// A slice of the points: those whose index is `index` modulo `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// 0-based.
    pub index: u64,
    /// How many slices.
    pub count: u64,
}

impl Shard {
    /// Every point.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Parses `I/N`.
    pub fn parse(s: &str) -> Result<Shard, SweepError> {
        let bad = || SweepError::Shard(trajectories::quote(s).to_string());
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count): (u64, u64) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }

    /// Whether point `p` is in this slice.
    pub fn has(&self, p: u64) -> bool {
        p % self.count == self.index
    }
}

/// `labconsole sweep`.
pub fn run(a: &SweepArgs) -> Result<ExitCode, CliError> {
    if let Some(SweepCommand::Merge(m)) = &a.command {
        return merge(m);
    }
    let path = a
        .spec
        .as_ref()
        .ok_or_else(|| usage("sweep takes a SPEC.toml (or `sweep merge --out DIR PART_DIR...`)"))?;
    let out = a
        .out
        .as_ref()
        .ok_or_else(|| usage("sweep: --out DIR is required (where results.parquet goes)"))?;
    let text = read_spec(path)?;
    let spec = SweepSpec::parse(&text).map_err(|e| usage(format!("{}: {e}", path.display())))?;
    let shard = a
        .shard
        .as_deref()
        .map(Shard::parse)
        .transpose()
        .map_err(usage)?
        .unwrap_or(Shard::ALL);
    let jobs = match a.jobs {
        Some(0) => return Err(usage("--jobs must be at least 1")),
        Some(n) => n,
        None => controller::experiment::workers(),
    };
    if a.slurm {
        return write_slurm(a.shards, out, &text, &spec);
    }
    run_local(out, &text, &spec, shard, jobs)
}

/// `sweep --slurm`: the scripts of a sweep in `shards` jobs, written into `out`.
fn write_slurm(
    shards: u32,
    out: &Path,
    text: &str,
    spec: &SweepSpec,
) -> Result<ExitCode, CliError> {
    no_control_chars(out)?;
    if shards == 0 || u64::from(shards) > spec.points_total() {
        return Err(usage(format!(
            "--shards must be between 1 and the sweep's {} points, not {}",
            spec.points_total(),
            shards
        )));
    }
    // The same refusals as a local run: a directory of another sweep is not rewritten
    // (checked before anything is created, and again under the lock).
    let ours = |dir: &Path| -> Result<(), CliError> {
        if let Some(t) = Table::read(dir).map_err(usage)? {
            same_sweep(&t, &spec.hash, &dir.display().to_string())?;
        }
        let copy = dir.join("spec.toml");
        if copy.exists() {
            let theirs = read_spec(&copy)?;
            if SweepSpec::parse(&theirs).map(|s| s.hash) != Ok(spec.hash.clone()) {
                return Err(usage(format!(
                    "{} holds the scripts of another sweep spec; use another --out",
                    dir.display()
                )));
            }
        }
        Ok(())
    };
    ours(out)?;
    let dir = prepare_dir(out)?;
    let _lock = lock_dir(&dir)?;
    ours(&dir)?;
    let script = slurm::write(&dir, text, spec, shards).map_err(failed)?;
    println!(
        "sweep {}: wrote {} ({} shards, {} points); submit with: sh {}",
        spec.hash,
        script.display(),
        shards,
        spec.points_total(),
        slurm::quote(&script.display().to_string())
    );
    Ok(ExitCode::SUCCESS)
}

/// A local sweep (or one shard of it) into `out`, resumed from the rows already there.
fn run_local(
    out: &Path,
    text: &str,
    spec: &SweepSpec,
    shard: Shard,
    jobs: usize,
) -> Result<ExitCode, CliError> {
    if let Some(t) = Table::read(out).map_err(usage)? {
        same_sweep(&t, &spec.hash, &out.display().to_string())?;
    }
    let dir = prepare_dir(out)?;
    // One sweep at a time in a directory; read again under the lock, so that a sweep that
    // finished meanwhile is resumed from, not overwritten.
    let _lock = lock_dir(&dir)?;
    let existing = Table::read(out).map_err(usage)?;
    if let Some(t) = &existing {
        same_sweep(t, &spec.hash, &out.display().to_string())?;
    }
    let mut table = existing.unwrap_or_else(|| Table {
        spec_text: text.to_string(),
        hash: spec.hash.clone(),
        version: VERSION.to_string(),
        rows: Vec::new(),
    });
    let (points, todo, skipped) = todo_rows(spec, &table, shard);
    let t0 = std::time::Instant::now();
    let mut last_write = std::time::Instant::now();
    let mut write_cost = std::time::Duration::ZERO;
    let computed = todo.len();
    let stats = exec::compute(spec, &points, &todo, jobs, |row| {
        table.rows.push(row);
        // A checkpoint now and then, so an interrupted sweep resumes from it; never more than
        // a tenth of the time on writing.
        if last_write.elapsed() > (write_cost * 10).max(std::time::Duration::from_secs(5)) {
            let w = std::time::Instant::now();
            table.sort(spec);
            table.write(spec, &dir)?;
            write_cost = w.elapsed();
            last_write = std::time::Instant::now();
        }
        Ok(())
    })
    .map_err(failed)?;
    table.sort(spec);
    table.write(spec, &dir).map_err(failed)?;
    figure::write(spec, &table, &dir).map_err(failed)?;
    let report = summary::text(spec, &table, Some(shard));
    write_file(&dir, "summary.txt", report.as_bytes()).map_err(failed)?;
    print!("{report}");
    eprintln!(
        "sweep {}: {computed} rows computed ({} trials, {skipped} rows already there) in {:.1} s on {} workers",
        spec.hash,
        stats.trials,
        t0.elapsed().as_secs_f64(),
        stats.workers
    );
    Ok(ExitCode::SUCCESS)
}

/// The spec's points, the rows of `shard` still to compute (point, strategy index), and how
/// many of its rows `table` already has.
fn todo_rows(
    spec: &SweepSpec,
    table: &Table,
    shard: Shard,
) -> (Vec<Point>, Vec<(u64, usize)>, usize) {
    let done: HashSet<(u64, String)> = table
        .rows
        .iter()
        .map(|r| (r.point, r.strategy.clone()))
        .collect();
    let points = spec.points();
    let mut todo = Vec::new();
    for (p, _) in points
        .iter()
        .enumerate()
        .filter(|(p, _)| shard.has(*p as u64))
    {
        for (s, name) in spec.strategies.iter().enumerate() {
            if !done.contains(&(p as u64, name.clone())) {
                todo.push((p as u64, s));
            }
        }
    }
    let skipped = points
        .iter()
        .enumerate()
        .filter(|(p, _)| shard.has(*p as u64))
        .count()
        * spec.strategies.len()
        - todo.len();
    (points, todo, skipped)
}

/// The most a spec file may hold.
const MAX_SPEC_BYTES: u64 = 1 << 20;

/// Reads a spec file, at most [`MAX_SPEC_BYTES`].
fn read_spec(path: &Path) -> Result<String, CliError> {
    use std::io::Read;
    let cannot = |e: std::io::Error| {
        usage(format!(
            "cannot read the sweep spec {}: {e}",
            path.display()
        ))
    };
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SPEC_BYTES + 1).read_to_end(&mut bytes))
        .map_err(cannot)?;
    if bytes.len() as u64 > MAX_SPEC_BYTES {
        return Err(usage(format!(
            "the sweep spec {} is larger than 1 MiB",
            path.display()
        )));
    }
    String::from_utf8(bytes).map_err(|_| {
        usage(format!(
            "the sweep spec {} is not UTF-8 text",
            path.display()
        ))
    })
}

/// Refuses a directory whose path holds control characters: the Slurm scripts name it, and a
/// line break in it would end a comment line and start a command.
fn no_control_chars(out: &Path) -> Result<(), CliError> {
    if out.to_string_lossy().chars().any(char::is_control) {
        return Err(usage(format!(
            "--out {:?}: a path with control characters (a line break, say) cannot go into \
             the Slurm scripts",
            out.display()
        )));
    }
    Ok(())
}

/// Locks `dir` for this process (`DIR/.lock`, an advisory lock the OS drops when the
/// process ends, however it ends); refuses when another sweep or merge holds it.
fn lock_dir(dir: &Path) -> Result<std::fs::File, CliError> {
    let path = dir.join(".lock");
    if std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_symlink()) {
        return Err(usage(format!(
            "--out {}: its .lock is a symbolic link; remove it",
            dir.display()
        )));
    }
    let f = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .map_err(|e| usage(format!("--out {}: cannot lock it ({e})", dir.display())))?;
    match f.try_lock() {
        Ok(()) => Ok(f),
        Err(std::fs::TryLockError::WouldBlock) => Err(usage(format!(
            "--out {}: another sweep or merge is writing there; wait for it or use another \
             --out",
            dir.display()
        ))),
        // A file system without locks (some cluster mounts): go on unlocked, and say so.
        Err(std::fs::TryLockError::Error(e)) => {
            eprintln!(
                "labconsole: warning: --out {}: cannot lock it ({e}); make sure no other sweep \
                 or merge writes there",
                dir.display()
            );
            Ok(f)
        }
    }
}

/// Writes `dir/name` through a new temporary file renamed over it: a symbolic link there is
/// replaced, never followed, and a reader sees the old file or the new one.
pub fn write_file(dir: &Path, name: &str, bytes: &[u8]) -> Result<(), SweepError> {
    use std::io::Write;
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let _ = std::fs::remove_file(&tmp);
    let r = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&tmp)
        .and_then(|mut f| f.write_all(bytes).and_then(|()| f.sync_all()))
        .and_then(|()| std::fs::rename(&tmp, &path));
    r.map_err(|e| {
        let _ = std::fs::remove_file(&tmp);
        SweepError::Write {
            path,
            why: e.into(),
        }
    })
}

/// Creates the output directory.
fn prepare_dir(out: &Path) -> Result<PathBuf, CliError> {
    std::fs::create_dir_all(out)
        .map_err(|e| usage(format!("--out {}: cannot create it ({e})", out.display())))?;
    Ok(out.to_path_buf())
}

/// Refuses a table of another spec or another version.
fn same_sweep(t: &Table, hash: &str, what: &str) -> Result<(), CliError> {
    if t.hash != hash {
        return Err(usage(format!(
            "{what} holds results of another sweep spec (digest {}, not {hash}); use another --out",
            t.hash
        )));
    }
    if t.version != VERSION {
        return Err(usage(format!(
            "{what} holds results of labconsole {}, not {VERSION}; rows of two versions are not \
             merged (use another --out)",
            t.version
        )));
    }
    Ok(())
}

/// Whether two rows have the same inputs and results (the wall time aside).
fn same_result(a: &Row, b: &Row) -> bool {
    let bits = |v: &[Option<f64>]| v.iter().map(|x| x.map(f64::to_bits)).collect::<Vec<_>>();
    a.trajectory == b.trajectory
        && a.seed == b.seed
        && a.axes
            .iter()
            .map(|x| x.to_bits())
            .eq(b.axes.iter().map(|x| x.to_bits()))
        && bits(&a.metrics) == bits(&b.metrics)
        && a.error == b.error
}

/// `labconsole sweep merge --out DIR PART_DIR...`.
fn merge(m: &SweepMergeArgs) -> Result<ExitCode, CliError> {
    let mut tables = Vec::new();
    for part in &m.parts {
        let t = Table::read(part)
            .map_err(usage)?
            .ok_or_else(|| usage(format!("{} has no {}", part.display(), table::RESULTS)))?;
        tables.push((part.display().to_string(), t));
    }
    // The output's own table is read under its lock (a sweep may be finishing there).
    let existed = m.out.is_dir();
    let held = if existed {
        Some(lock_dir(&m.out)?)
    } else {
        None
    };
    if let Some(t) = Table::read(&m.out).map_err(usage)? {
        tables.push((m.out.display().to_string(), t));
    }
    let (first_name, first) = &tables[0];
    for (name, t) in &tables[1..] {
        if t.hash != first.hash {
            return Err(usage(format!(
                "{name} comes from another sweep spec than {first_name} (digest {}, not {})",
                t.hash, first.hash
            )));
        }
        if t.version != first.version {
            return Err(usage(format!(
                "{name} was computed by labconsole {}, {first_name} by {}; shards of two \
                 versions are not merged",
                t.version, first.version
            )));
        }
    }
    // A table of another version could not be resumed or merged into later.
    same_sweep(first, &first.hash, first_name)?;
    let spec = SweepSpec::parse(&first.spec_text).map_err(usage)?;
    let mut rows: BTreeMap<(u64, String), Row> = BTreeMap::new();
    for (name, t) in &tables {
        for r in &t.rows {
            let key = (r.point, r.strategy.clone());
            match rows.get(&key) {
                Some(prev) if !same_result(prev, r) => {
                    return Err(usage(format!(
                        "{name}: point {} ({}) differs from the same point in another part",
                        r.point, r.strategy
                    )))
                }
                Some(_) => {}
                None => {
                    rows.insert(key, r.clone());
                }
            }
        }
    }
    let mut merged = Table {
        spec_text: first.spec_text.clone(),
        hash: first.hash.clone(),
        version: first.version.clone(),
        rows: rows.into_values().collect(),
    };
    merged.sort(&spec);
    let dir = prepare_dir(&m.out)?;
    let _lock = match held {
        Some(l) => l,
        None => {
            let l = lock_dir(&dir)?;
            if Table::read(&dir).map_err(usage)?.is_some() {
                return Err(usage(format!(
                    "{}: a results table appeared there while merging; merge again",
                    dir.display()
                )));
            }
            l
        }
    };
    merged.write(&spec, &dir).map_err(failed)?;
    figure::write(&spec, &merged, &dir).map_err(failed)?;
    let report = summary::text(&spec, &merged, None);
    write_file(&dir, "summary.txt", report.as_bytes()).map_err(failed)?;
    print!("{report}");
    Ok(ExitCode::SUCCESS)
}
