//! `labconsole sweep` from the outside: a local sweep of a few dozen rows, the same spec in
//! four shards merged bit for bit equal to it, a resume that computes only what is missing,
//! the Slurm scripts, and bad specs refused with exit code 2 and the key named.

use crate::sweep_util;

use sweep_util::{column, labconsole, ok, read, results, slurm_scripts, spec_file, SPEC};

#[test]
fn shards_merged_and_a_resume_equal_the_local_run_bit_for_bit() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), SPEC);
    let local = tmp.path().join("local");
    let out = ok(&[
        "sweep",
        &spec,
        "--out",
        local.to_str().unwrap(),
        "--jobs",
        "2",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("24 rows computed (16 trials, 0 rows already there)"),
        "{stderr}"
    );
    let want = results(&local);
    assert_eq!(column(&want, "point").len(), 24);
    let summary = std::fs::read_to_string(local.join("summary.txt")).unwrap();
    assert!(summary.contains("rows: 24 of 24; failed: 0"), "{summary}");
    // A heat map per strategy over the two axes: 4 backlash values × 3 gains.
    for s in ["dual", "double-dual"] {
        let svg = std::fs::read_to_string(local.join(format!("heatmap-{s}.svg"))).unwrap();
        assert_eq!(svg.matches("class=\"cell\"").count(), 12, "{s}");
        assert_eq!(svg.matches("class=\"value\"").count(), 12, "{s}");
    }
    // The gain axis acts on its own strategy only.
    let (strategy, kpo, truth) = (
        column(&want, "strategy"),
        column(&want, "dual.kpo"),
        column(&want, "truth.roll_deg.rms"),
    );
    assert_eq!(&strategy[..2], ["dual", "double-dual"]);
    assert_ne!(kpo[0], kpo[2]);
    assert_ne!(truth[0], truth[2], "dual rows at two kpo values");
    assert_eq!(truth[1], truth[3], "double-dual rows at two kpo values");

    // Four shards, each with its share, merged: the local table, bit for bit.
    let mut parts = Vec::new();
    for i in 0..4 {
        let dir = tmp.path().join(format!("shard{i}"));
        ok(&[
            "sweep",
            &spec,
            "--out",
            dir.to_str().unwrap(),
            "--shard",
            &format!("{i}/4"),
            "--jobs",
            "1",
        ]);
        let points = column(&read(&dir), "point").to_vec();
        assert_eq!(points.len(), 6, "shard {i}");
        assert!(
            points.iter().all(|p| p.parse::<u64>().unwrap() % 4 == i),
            "{points:?}"
        );
        parts.push(dir.to_str().unwrap().to_string());
    }
    let merged = tmp.path().join("merged");
    let mut args = vec!["sweep", "merge", "--out", merged.to_str().unwrap()];
    args.extend(parts.iter().map(String::as_str));
    ok(&args);
    assert_eq!(results(&merged), want);

    // A resume over half of the points computes only the other half and leaves the rows
    // that were there as they were (their wall times too).
    let resumed = tmp.path().join("resumed");
    let r = resumed.to_str().unwrap();
    ok(&["sweep", &spec, "--out", r, "--shard", "0/2"]);
    let before = read(&resumed);
    let out = ok(&["sweep", &spec, "--out", r]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("12 rows computed"), "{stderr}");
    assert!(stderr.contains("12 rows already there"), "{stderr}");
    let after = read(&resumed);
    let (wall0, wall1) = (column(&before, "wall_s"), column(&after, "wall_s"));
    let points1 = column(&after, "point");
    let kept: Vec<&String> = wall1
        .iter()
        .zip(points1)
        .filter(|(_, p)| p.parse::<u64>().unwrap() % 2 == 0)
        .map(|(w, _)| w)
        .collect();
    assert_eq!(kept, wall0.iter().collect::<Vec<_>>());
    assert_eq!(results(&resumed), want);
    // A third run has nothing left to do.
    let out = ok(&["sweep", &spec, "--out", r]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("0 rows computed"));
}

#[test]
fn random_and_lhs_sweeps_draw_the_spec_count() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    for method in ["random", "lhs"] {
        let text = format!(
            "rig = \"rrr3\"\ntrajectory = \"step\"\nstrategies = [\"dual\"]\n[axes]\n\
             \"dual.ki\" = {{ from = 2.0, to = 20.0 }}\nmech_seed = {{ from = 1, to = 3 }}\n\
             [sampling]\nmethod = \"{method}\"\nn = 5\nseed = 7\n"
        );
        let spec = spec_file(tmp.path(), &text);
        let dir = tmp.path().join(method);
        ok(&["sweep", &spec, "--out", dir.to_str().unwrap()]);
        let t = read(&dir);
        assert_eq!(column(&t, "point").len(), 5);
        let seeds = column(&t, "mech_seed");
        for s in seeds {
            let v = f64::from_bits(u64::from_str_radix(s, 16).unwrap());
            assert!(v.fract() == 0.0 && (1.0..=3.0).contains(&v), "{v}");
        }
        assert!(column(&t, "error").iter().all(|e| e == "null"));
    }
}

#[test]
fn bad_specs_exit_2_naming_the_key_and_write_nothing() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    for (text, key) in [
        (
            "rig = \"mapaman\"\n[axes]\n\"dual.kpo\" = [0.3, 99]",
            "axes.dual.kpo",
        ),
        ("[axes]\nbacklash = [1]", "axes.backlash"),
        ("trajectory = \"step\"\nrepeats = \"five\"", "repeats"),
        (
            "trajectory = \"step\"\n[sampling]\nmethod = \"lhs\"",
            "sampling.n",
        ),
        ("trajectory = \"circle\"", "trajectory"),
        ("rig = [", "TOML"),
    ] {
        let spec = spec_file(tmp.path(), text);
        let dir = tmp.path().join("never");
        let out = labconsole(&["sweep", &spec, "--out", dir.to_str().unwrap()]);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {stderr}");
        assert!(stderr.contains(key), "{text}: {stderr}");
        assert!(!dir.exists(), "{text}: the output directory was created");
    }
    let spec = spec_file(tmp.path(), SPEC);
    for (args, msg) in [
        (vec!["--shard", "4/4"], "--shard"),
        (vec!["--shard", "x"], "--shard"),
        (vec!["--jobs", "0"], "--jobs"),
    ] {
        let dir = tmp.path().join("never");
        let mut a = vec!["sweep", &spec, "--out", dir.to_str().unwrap()];
        a.extend(args);
        let out = labconsole(&a);
        assert_eq!(out.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&out.stderr).contains(msg));
        assert!(!dir.exists());
    }
    let out = labconsole(&["sweep", "/nonexistent/spec.toml", "--out", "x"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn parts_of_other_specs_are_not_merged_or_resumed_into() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    let small = |kp: &str| {
        format!(
            "trajectory = \"step\"\nstrategies = [\"single\"]\n[axes]\n\"single.kp\" = [{kp}]\n"
        )
    };
    let a_spec = spec_file(tmp.path(), &small("60"));
    let a = tmp.path().join("a");
    ok(&["sweep", &a_spec, "--out", a.to_str().unwrap()]);
    let b_spec = spec_file(tmp.path(), &small("80"));
    let b = tmp.path().join("b");
    ok(&["sweep", &b_spec, "--out", b.to_str().unwrap()]);
    let before = read(&a);
    // Resuming spec B into A's directory.
    let out = labconsole(&["sweep", &b_spec, "--out", a.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("another sweep spec"));
    assert_eq!(read(&a), before);
    let m = tmp.path().join("m");
    let out = labconsole(&[
        "sweep",
        "merge",
        "--out",
        m.to_str().unwrap(),
        a.to_str().unwrap(),
        b.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("another sweep spec"));
    assert!(!m.join("results.parquet").exists());
}

#[test]
fn slurm_scripts_submit_the_array_and_a_dependent_merge() {
    let _guard = crate::util::cpu_hungry();
    let tmp = tempfile::tempdir().unwrap();
    let spec = spec_file(tmp.path(), SPEC);
    // A directory whose name the shell would split: the line to copy quotes it.
    let dir = tmp.path().join("the cluster; x");
    let out = slurm_scripts(&spec, &dir, 3);
    let said = String::from_utf8_lossy(&out.stdout);
    let quoted = format!("submit with: sh '{}'", dir.join("submit.sh").display());
    assert!(said.contains(&quoted), "{said}");
    let submit = std::fs::read_to_string(dir.join("submit.sh")).unwrap();
    assert!(submit.contains("--dependency=afterok:"), "{submit}");
    let shard = std::fs::read_to_string(dir.join("shard.sbatch")).unwrap();
    assert!(shard.contains("#SBATCH --array=0-2"), "{shard}");
    assert!(
        shard.contains("--shard \"$SLURM_ARRAY_TASK_ID/3\""),
        "{shard}"
    );
    let merge = std::fs::read_to_string(dir.join("merge.sbatch")).unwrap();
    assert!(merge.contains("sweep merge --out"), "{merge}");
    assert_eq!(
        std::fs::read_to_string(dir.join("spec.toml")).unwrap(),
        SPEC
    );
    // Nothing ran.
    assert!(!dir.join("results.parquet").exists());
    let out = labconsole(&["sweep", &spec, "--out", "x", "--slurm", "--shards", "13"]);
    assert_eq!(out.status.code(), Some(2));
}
