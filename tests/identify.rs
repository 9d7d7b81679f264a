//! `labconsole identify` from the outside: the `paper` preset is what the command prints, known
//! plant parameters are recovered from a trial run on a rig that has them, and bad arguments
//! are refused with exit code 2 and a sentence.

use crate::util;
use controller::presets::preset;
use controller::rig::RigKind;
use std::process::{Command, Output};

fn labconsole(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// The `NAME = VALUE` lines under "fitted values:".
fn fitted(out: &Output) -> Vec<(String, f64)> {
    assert!(
        out.status.success(),
        "identify failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    text.lines()
        .skip_while(|l| !l.starts_with("fitted values:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .map(|l| {
            let (k, v) = l.trim().split_once(" = ").expect("NAME = VALUE");
            (k.to_string(), v.parse().expect("a number"))
        })
        .collect()
}

/// `identify --target paper --strategies single` reproduces the `paper` preset, to the printed
/// precision, on both rigs (the documented command with its default fit, repeats and
/// iteration count).
#[test]
fn the_paper_preset_is_what_identify_prints() {
    let _guard = util::cpu_hungry();
    for kind in RigKind::ALL {
        let out = labconsole(&[
            "identify",
            "--rig",
            kind.name(),
            "--target",
            "paper",
            "--strategies",
            "single",
        ]);
        let got = fitted(&out);
        let want = (preset("paper").unwrap().values)(kind);
        assert_eq!(got.len(), want.len(), "{kind:?}: {got:?}");
        for ((gk, gv), (wk, wv)) in got.iter().zip(want) {
            assert_eq!(gk, wk);
            assert_eq!(format!("{gv:.4}"), format!("{wv:.4}"), "{kind:?} {gk}");
        }
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("predicted (not fitted):"), "{text}");
    }
}

/// A trial on a rig with known link friction, backlash and IMU lag, then the fit from the
/// ideal plant: each comes back within 15 % (the same seeds, so the optimum is exact; the
/// tolerance is the bounded iteration count's).
#[test]
fn identify_recovers_known_parameters_from_a_trial() {
    let _guard = util::cpu_hungry();
    let dir = std::env::temp_dir().join(format!("labconsole-identify-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("target.json");
    let known = [
        ("link_coulomb_nm", 0.6),
        ("backlash_deg", 1.5),
        ("imu_lag_s", 0.08),
    ];
    let mut args = vec![
        "trial".to_string(),
        "--rig".into(),
        "mapaman".into(),
        "--strategy".into(),
        "single".into(),
        "--preset".into(),
        "ideal".into(),
        "--repeats".into(),
        "2".into(),
        "--json".into(),
    ];
    for (k, v) in known {
        args.push("--set".into());
        args.push(format!("{k}={v}"));
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let out = labconsole(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::write(&file, &out.stdout).unwrap();
    let out = labconsole(&[
        "identify",
        "--rig",
        "mapaman",
        "--target",
        file.to_str().unwrap(),
        "--fit",
        "link_coulomb_nm,backlash_deg,imu_lag_s",
        "--repeats",
        "2",
        "--iterations",
        "60",
    ]);
    let got = fitted(&out);
    for ((name, v), (kname, kv)) in got.iter().zip(known) {
        assert_eq!(name, kname);
        assert!(
            (v - kv).abs() <= 0.15 * kv,
            "{name}: fitted {v}, known {kv}\n{}",
            String::from_utf8_lossy(&out.stdout)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_arguments_are_refused_with_a_sentence() {
    for (args, needle) in [
        (&["identify", "--rig", "moon"][..], "unknown rig"),
        (
            &["identify", "--fit", "warp_factor"][..],
            "not a plant parameter",
        ),
        (
            &["identify", "--fit", "tablet_scale"][..],
            "not a parameter of the mapaman rig",
        ),
        (
            &["identify", "--fit", "backlash_deg,backlash_deg"][..],
            "named twice",
        ),
        (
            &["identify", "--fit", "mech_seed"][..],
            "not a continuous parameter",
        ),
        (&["identify", "--strategies", "triple"][..], "--strategies"),
        (&["identify", "--iterations", "0"][..], "--iterations"),
        (&["identify", "--repeats", "1000"][..], "--repeats"),
        (&["identify", "--preset", "perfect"][..], "unknown preset"),
        (
            &["identify", "--target", "/no/such/file.json"][..],
            "cannot read it",
        ),
    ] {
        let out = labconsole(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}");
    }
}

/// A `--target` document that is broken or hostile is refused with exit code 2 and a sentence
/// naming what is wrong, before any simulation runs; `null` values are left out, not refused.
#[test]
fn broken_target_documents_are_refused_with_a_sentence() {
    let dir = tempfile::tempdir().unwrap();
    let good_cell = r#"{"computed": {"roll_deg": {"max": 1.5, "rms": 0.5}}}"#;
    let doc = |rig: &str, traj: &str, strategies: &str| {
        format!(r#"{{"rig": "{rig}", "trajectory": "{traj}", "strategies": {strategies}}}"#)
    };
    let cases: Vec<(String, &str)> = vec![
        ("{not json".into(), "not a compare --json document"),
        ("[1, 2]".into(), "not a compare --json document"),
        (
            r#"{"rig": "mapaman"}"#.into(),
            "not a compare --json document",
        ),
        (
            doc(
                "rrr3",
                "bicycle8",
                &format!(r#"{{"single": {{"metrics": {good_cell}}}}}"#),
            ),
            "its rig is `rrr3`",
        ),
        (
            doc(
                "mapaman",
                "warp:speed=9",
                &format!(r#"{{"single": {{"metrics": {good_cell}}}}}"#),
            ),
            "warp",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                &format!(r#"{{"triple": {{"metrics": {good_cell}}}}}"#),
            ),
            "triple",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"sonar": {"roll_deg": {"max": 1, "rms": 1}}}}}"#,
            ),
            "`sonar` is not an error source",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"computed": {"yaw_deg": {"max": 1, "rms": 1}}}}}"#,
            ),
            "`yaw_deg` is not a channel of computed",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"computed": {"roll_deg": {"max": -1, "rms": 1}}}}}"#,
            ),
            "single.computed.roll_deg.max = -1 is not a positive error",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"computed": {"roll_deg": {"max": 1e9, "rms": 1}}}}}"#,
            ),
            "is not a positive error",
        ),
        (
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"computed": {"roll_deg": {"max": "big", "rms": 1}}}}}"#,
            ),
            "not a compare --json document",
        ),
        (
            // Only nulls: nothing to fit on the strategies asked for.
            doc(
                "mapaman",
                "bicycle8",
                r#"{"single": {"metrics": {"computed": {"roll_deg": {"max": null, "rms": null}}}}}"#,
            ),
            "it has no values for --strategies",
        ),
    ];
    for (i, (text, needle)) in cases.iter().enumerate() {
        let path = dir.path().join(format!("t{i}.json"));
        std::fs::write(&path, text).unwrap();
        let out = labconsole(&[
            "identify",
            "--target",
            path.to_str().unwrap(),
            "--strategies",
            "single",
        ]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{text}: {err}");
        assert!(err.contains(needle), "{text}: {err}");
        assert!(out.stdout.is_empty(), "{text}");
    }
}
