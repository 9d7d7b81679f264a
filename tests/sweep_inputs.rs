//! `labconsole sweep` against hostile or broken input: spec values that would run other
//! points than they say, a spec too large, an output directory shared by two sweeps, a
//! results table changed after it was written, a path that would inject commands into the
//! Slurm scripts, and a symbolic link in place of the summary. Each is refused with exit 2
//! and a sentence, and nothing is written.

use crate::sweep_util;

use arrow_array::{Array, ArrayRef, RecordBatch, UInt64Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::properties::WriterProperties;
use std::path::Path;
use std::sync::Arc;
use sweep_util::{labconsole, ok, read};

const SMALL: &str = "trajectory = \"step\"\nstrategies = [\"single\"]\n";

/// Writes a spec file of its own name in `dir`.
fn spec_file(dir: &Path, text: &str) -> String {
    use std::sync::atomic::{AtomicU32, Ordering};
    static N: AtomicU32 = AtomicU32::new(0);
    let p = dir.join(format!("spec-{}.toml", N.fetch_add(1, Ordering::Relaxed)));
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

fn refused(args: &[&str], msg: &str) {
    let out = labconsole(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
    assert!(stderr.contains(msg), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
}

#[test]
fn values_that_would_run_other_points_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    for (axes, key) in [
        // Seeds the list form refuses: negative ones ran as seed 0, huge ones saturated.
        ("seed = { from = -5, to = -1 }", "axes.seed"),
        ("seed = { from = 1e300, to = 1e300 }", "axes.seed"),
        // Fractions of a whole-number parameter ran truncated, labelled as given.
        ("mech_seed = [1.5, 2.5]", "axes.mech_seed[0]"),
        // Five grid steps over 1..2 rounded to 1, 1, 2, 2, 2.
        (
            "mech_seed = { from = 1, to = 2, steps = 5 }",
            "axes.mech_seed.steps",
        ),
        ("backlash_deg = [0.5, -0.0, 0.0]", "axes.backlash_deg[2]"),
    ] {
        let spec = spec_file(tmp.path(), &format!("{SMALL}[axes]\n{axes}\n"));
        let dir = tmp.path().join("never");
        refused(&["sweep", &spec, "--out", dir.to_str().unwrap()], key);
        assert!(!dir.exists(), "{axes}");
    }
    // A [set] value that an axis overrides was silently ignored.
    let spec = spec_file(
        tmp.path(),
        &format!("{SMALL}[set]\nbacklash_deg = 3\n[axes]\nbacklash_deg = [0.5, 1.0]\n"),
    );
    let never = tmp.path().join("never");
    let never = never.to_str().unwrap();
    refused(&["sweep", &spec, "--out", never], "set.backlash_deg");
    // The same with a bare gain name, which is the one strategy's gain.
    let spec = spec_file(
        tmp.path(),
        "trajectory = \"step\"\nstrategies = [\"dual\"]\n[set]\nkpo = 0.4\n[axes]\n\"dual.kpo\" = [0.3, 0.5]\n",
    );
    refused(&["sweep", &spec, "--out", never], "set.kpo");
    // The grid's advice names step counts that work; random and LHS ignore steps.
    let spec = spec_file(
        tmp.path(),
        &format!("{SMALL}[axes]\nmech_seed = {{ from = 1, to = 6, steps = 4 }}\n"),
    );
    refused(&["sweep", &spec, "--out", never], "n - 1 dividing 5");
    let lhs = spec_file(
        tmp.path(),
        &format!(
            "{SMALL}[axes]\nmech_seed = {{ from = 1, to = 5, steps = 4 }}\n[sampling]\nmethod = \"lhs\"\nn = 2\n"
        ),
    );
    ok(&[
        "sweep",
        &lhs,
        "--out",
        tmp.path().join("lhs").to_str().unwrap(),
    ]);
    // A spec larger than 1 MiB (a device of zeros filled memory).
    let big = tmp.path().join("big.toml");
    std::fs::write(&big, format!("{SMALL}#{}\n", "x".repeat(2 << 20))).unwrap();
    refused(&["sweep", big.to_str().unwrap(), "--out", never], "1 MiB");
    assert!(!Path::new(never).exists());
}

/// Rewrites `dir/results.parquet` with its metadata but one seed changed, as an edit would.
fn tamper(dir: &Path) {
    let path = dir.join("results.parquet");
    let b = ParquetRecordBatchReaderBuilder::try_new(std::fs::File::open(&path).unwrap()).unwrap();
    let meta = b
        .metadata()
        .file_metadata()
        .key_value_metadata()
        .cloned()
        .unwrap();
    let batches: Vec<RecordBatch> = b.build().unwrap().map(|b| b.unwrap()).collect();
    let schema = batches[0].schema();
    let seed = schema.index_of("seed").unwrap();
    let props = WriterProperties::builder()
        .set_key_value_metadata(Some(meta))
        .build();
    let mut w = ArrowWriter::try_new(
        std::fs::File::create(&path).unwrap(),
        schema.clone(),
        Some(props),
    )
    .unwrap();
    for batch in batches {
        let mut cols: Vec<ArrayRef> = batch.columns().to_vec();
        let old = cols[seed].as_any().downcast_ref::<UInt64Array>().unwrap();
        let new: UInt64Array = (0..old.len())
            .map(|i| old.value(i) + u64::from(i == 0) * 2_162_688)
            .collect();
        cols[seed] = Arc::new(new);
        w.write(&RecordBatch::try_new(schema.clone(), cols).unwrap())
            .unwrap();
    }
    w.close().unwrap();
}

#[test]
fn a_results_table_changed_after_it_was_written_is_not_resumed_or_merged() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), &format!("{SMALL}[axes]\nseed = [1, 2]\n"));
    let a = tmp.path().join("a");
    ok(&[
        "sweep",
        &spec,
        "--out",
        a.to_str().unwrap(),
        "--shard",
        "0/2",
    ]);
    let b = tmp.path().join("b");
    ok(&[
        "sweep",
        &spec,
        "--out",
        b.to_str().unwrap(),
        "--shard",
        "1/2",
    ]);
    tamper(&a);
    let before = read(&a);
    refused(
        &["sweep", &spec, "--out", a.to_str().unwrap()],
        "changed or damaged",
    );
    assert_eq!(read(&a), before, "the table is left as it was");
    let m = tmp.path().join("m");
    refused(
        &[
            "sweep",
            "merge",
            "--out",
            m.to_str().unwrap(),
            a.to_str().unwrap(),
            b.to_str().unwrap(),
        ],
        "changed or damaged",
    );
    assert!(!m.join("results.parquet").exists());
}

#[test]
fn two_sweeps_do_not_write_one_directory_at_once() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), &format!("{SMALL}[axes]\nseed = [1, 2]\n"));
    let dir = tmp.path().join("shared");
    ok(&[
        "sweep",
        &spec,
        "--out",
        dir.to_str().unwrap(),
        "--shard",
        "0/2",
    ]);
    let before = read(&dir);
    // Another process holds the directory, as a running sweep does (the same OS lock).
    let held = std::fs::OpenOptions::new()
        .write(true)
        .open(dir.join(".lock"))
        .unwrap();
    held.try_lock().unwrap();
    let d = dir.to_str().unwrap();
    for args in [
        vec!["sweep", &spec, "--out", d],
        vec!["sweep", &spec, "--out", d, "--slurm", "--shards", "2"],
        vec!["sweep", "merge", "--out", d, d],
    ] {
        refused(&args, "another sweep or merge is writing there");
    }
    assert_eq!(read(&dir), before);
    assert!(!dir.join("submit.sh").exists());
    // Released (as when that process ends, however it ends): the resume runs.
    drop(held);
    ok(&["sweep", &spec, "--out", d]);
    assert_eq!(read(&dir)[0].1.len(), 2);
}

#[test]
fn slurm_scripts_refuse_paths_that_would_run_commands_and_other_sweeps_directories() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), &format!("{SMALL}[axes]\nseed = [1, 2]\n"));
    let evil = format!(
        "{}/sl\ntouch {}/PWNED\n#",
        tmp.path().display(),
        tmp.path().display()
    );
    refused(
        &["sweep", &spec, "--out", &evil, "--slurm", "--shards", "2"],
        "control characters",
    );
    assert!(!tmp.path().join("sl\ntouch").exists());
    // A directory with another spec's results or scripts is not rewritten.
    let done = tmp.path().join("done");
    ok(&["sweep", &spec, "--out", done.to_str().unwrap()]);
    let other = spec_file(tmp.path(), &format!("{SMALL}[axes]\nseed = [3]\n"));
    let before = read(&done);
    refused(
        &[
            "sweep",
            &other,
            "--out",
            done.to_str().unwrap(),
            "--slurm",
            "--shards",
            "1",
        ],
        "another sweep spec",
    );
    assert_eq!(read(&done), before);
    assert!(!done.join("submit.sh").exists());
    let scripts = tmp.path().join("scripts");
    ok(&[
        "sweep",
        &spec,
        "--out",
        scripts.to_str().unwrap(),
        "--slurm",
        "--shards",
        "2",
    ]);
    let text = std::fs::read_to_string(scripts.join("spec.toml")).unwrap();
    refused(
        &[
            "sweep",
            &other,
            "--out",
            scripts.to_str().unwrap(),
            "--slurm",
            "--shards",
            "1",
        ],
        "scripts of another sweep spec",
    );
    assert_eq!(
        std::fs::read_to_string(scripts.join("spec.toml")).unwrap(),
        text
    );
}

#[test]
fn a_symbolic_link_in_the_output_is_replaced_not_followed() {
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), &format!("{SMALL}[axes]\nseed = [1]\n"));
    let dir = tmp.path().join("out");
    std::fs::create_dir_all(&dir).unwrap();
    let victim = tmp.path().join("victim.txt");
    std::fs::write(&victim, "keep me").unwrap();
    std::os::unix::fs::symlink(&victim, dir.join("summary.txt")).unwrap();
    ok(&["sweep", &spec, "--out", dir.to_str().unwrap()]);
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "keep me");
    let meta = std::fs::symlink_metadata(dir.join("summary.txt")).unwrap();
    assert!(meta.file_type().is_file());
}
