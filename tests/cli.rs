//! The `labconsole` binary from the outside: exit codes, the JSON document, and the papers'
//! orderings, which must come from the modelled physics and so hold when the backlash, the
//! build of the rig, the trajectory or the circle change.

use serde_json::Value;
use std::process::{Command, Output};

fn labconsole(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Runs a command that must succeed and print one JSON document.
fn json(args: &[&str]) -> Value {
    let out = labconsole(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is one JSON document")
}

fn rms(doc: &Value, strategy: &str, source: &str, axis: &str) -> f64 {
    doc["strategies"][strategy]["metrics"][source][axis]["rms"]
        .as_f64()
        .unwrap_or_else(|| panic!("no {strategy}/{source}/{axis} in {doc}"))
}

fn check_mapaman_orderings(extra: &[&str]) {
    let mut args = vec!["compare", "--rig", "mapaman", "--repeats", "1", "--json"];
    args.extend_from_slice(extra);
    let doc = json(&args);
    for axis in ["roll_deg", "pitch_deg", "heave_mm"] {
        let s = rms(&doc, "single", "computed", axis);
        let d = rms(&doc, "dual", "computed", axis);
        let dd = rms(&doc, "double-dual", "computed", axis);
        assert!(
            s > d && d > dd,
            "{extra:?}: computed {axis} RMS must fall with each loop: {s} {d} {dd}"
        );
    }
}

#[test]
fn bad_input_exits_2_with_a_sentence_and_no_output() {
    let cases: &[(&[&str], &str)] = &[
        (&["trial", "--rig", "hexapod"], "unknown rig"),
        (
            &["trial", "--rig", "rrr3", "--strategy", "double-dual"],
            "single, dual",
        ),
        (&["trial", "--set", "backlash_deg=lots"], "not a number"),
        (&["trial", "--set", "backlash_deg=-1"], "outside its range"),
        (&["trial", "--set", "backlash_deg=NaN"], "finite"),
        (&["trial", "--set", "warp_drive=1"], "warp_drive"),
        (&["trial", "--set", "backlash_deg"], "KEY=VALUE"),
        (&["compare", "--set", "kpo=1"], "STRATEGY.NAME"),
        (&["trial", "--trajectory", "circle"], "rrr3"),
        (&["trial", "--trajectory", "spiral"], "unknown trajectory"),
        (
            &["trial", "--trajectory", "sine:axis=roll_deg,amplitude=45"],
            "roll_deg",
        ),
        (
            &[
                "trial",
                "--rig",
                "rrr3",
                "--trajectory",
                "circle:radius_mm=170",
            ],
            "not feasible",
        ),
        (&["trial", "--repeats", "0"], "--repeats"),
        (&["trial", "--repeats", "1000"], "--repeats"),
        (&["trial", "--rate-hz", "3000"], "divide"),
        (
            &["trial", "--trajectory", "file:/no/such/file.csv"],
            "cannot read",
        ),
        (&["trial", "--bogus"], "--bogus"),
        (&["trial", "--preset", "perfect"], "unknown preset"),
        (&["emulate", "--preset", "perfect"], "unknown preset"),
        (
            &["compare", "--rig", "rrr3", "--set", "rocker_zero_deg_1=1"],
            "of the mapaman rig",
        ),
        (&["trial", "--set", "tablet_scale=1.01"], "of the rrr3 rig"),
        (&["trial", "--set", "imu_lag_s=inf"], "finite"),
    ];
    for (args, needle) in cases {
        let out = labconsole(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{err}` lacks `{needle}`");
        assert!(out.stdout.is_empty(), "{args:?} printed to stdout");
    }
}

#[test]
fn trial_json_has_the_interface_shape_and_is_deterministic() {
    let args = [
        "trial",
        "--rig",
        "mapaman",
        "--strategy",
        "double-dual",
        "--trajectory",
        "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=2",
        "--repeats",
        "2",
        "--seed",
        "9",
        "--json",
    ];
    let mut a = json(&args);
    assert_eq!(a["rig"], "mapaman");
    assert_eq!(a["repeats"], 2);
    assert_eq!(a["seed"], 9);
    let st = &a["strategies"]["double-dual"];
    for src in ["computed", "imu", "truth"] {
        for (k, v) in st["metrics"][src].as_object().unwrap() {
            assert!(
                v["max"].as_f64().unwrap() >= v["rms"].as_f64().unwrap(),
                "{src}.{k}"
            );
        }
    }
    assert!(
        st["metrics"]["imu"]["heave_mm"].is_null(),
        "the IMU has no heave"
    );
    assert!((st["simulated_s"].as_f64().unwrap() - 2.0 * 4.0).abs() < 1e-9);
    assert!(st["realtime_factor"].as_f64().unwrap() > 1.0);
    // Same seed, same numbers (wall time aside).
    let mut b = json(&args);
    for d in [&mut a, &mut b] {
        let s = d["strategies"]["double-dual"].as_object_mut().unwrap();
        s.remove("wall_s");
        s.remove("realtime_factor");
    }
    assert_eq!(a, b);
}

/// The MaPaMan-I paper's case: computed RMS falls with each loop on every axis (paper:
/// roll 1.32 -> 1.01 -> 0.49, pitch 0.83 -> 0.60 -> 0.49, heave 1.92 -> 1.51 -> 0.62).
#[test]
fn mapaman_bicycle8_each_loop_lowers_the_computed_error() {
    let doc = json(&["compare", "--rig", "mapaman", "--repeats", "2", "--json"]);
    for axis in ["roll_deg", "pitch_deg", "heave_mm"] {
        let v: Vec<f64> = ["single", "dual", "double-dual"]
            .iter()
            .map(|s| rms(&doc, s, "computed", axis))
            .collect();
        assert!(v[0] > v[1] && v[1] > v[2], "computed {axis}: {v:?}");
        // Judged on the plant's true pose, too (the README's caution on `computed`).
        let t: Vec<f64> = ["single", "dual", "double-dual"]
            .iter()
            .map(|s| rms(&doc, s, "truth", axis))
            .collect();
        assert!(t[0] > t[1] && t[1] > t[2], "truth {axis}: {t:?}");
        let imp = doc["strategies"]["double-dual"]["improvement_pct"]["computed"][axis]["rms"]
            .as_f64()
            .unwrap();
        assert!((imp - 100.0 * (v[0] - v[2]) / v[0]).abs() < 1e-3);
    }
}

#[test]
fn mapaman_orderings_hold_when_the_physics_or_the_path_change() {
    for extra in [
        &["--set", "backlash_deg=0.5"][..],
        &["--set", "backlash_deg=1.5"],
        &["--set", "mech_seed=2"],
        &["--set", "payload_kg=4"],
        &["--trajectory", "bicycle8:seed=3"],
        &[
            "--trajectory",
            "sine:axis=pitch_deg,amplitude=8,freq_hz=0.3,cycles=4",
        ],
    ] {
        check_mapaman_orderings(extra);
    }
}

/// The 3-RRR paper's Table 1: dual loop cuts the RMS path error by at least 70 %, more at the
/// lower speed (paper: 92 % and 90 % on the 80 mm circle), for both radii and other backlash.
#[test]
fn rrr3_dual_loop_cuts_the_path_error_more_at_lower_speed() {
    for backlash in ["1.0", "0.5", "1.5"] {
        for radius in ["80", "40"] {
            let mut imp = Vec::new();
            for speed in ["21", "42"] {
                let traj = format!("circle:radius_mm={radius},speed_mm_s={speed}");
                let set = format!("backlash_deg={backlash}");
                let doc = json(&[
                    "compare",
                    "--rig",
                    "rrr3",
                    "--trajectory",
                    &traj,
                    "--repeats",
                    "1",
                    "--set",
                    &set,
                    "--json",
                ]);
                let s = rms(&doc, "single", "tablet", "path_mm");
                let d = rms(&doc, "dual", "tablet", "path_mm");
                let pct = 100.0 * (s - d) / s;
                assert!(pct >= 70.0, "{traj} backlash {backlash}: {pct:.1} %");
                imp.push(pct);
                // The true path improves as much only where the tablet is registered: the
                // default plant's tablet reads 5.7 % large (the `paper` fit), and the outer loop
                // servos that error onto the path (README, "What the calibrated model says").
                if backlash == "1.0" {
                    let registered = json(&[
                        "compare",
                        "--rig",
                        "rrr3",
                        "--trajectory",
                        &traj,
                        "--repeats",
                        "1",
                        "--set",
                        "tablet_scale=1",
                        "--set",
                        "tablet_rotation_deg=0",
                        "--json",
                    ]);
                    let truth = 1.0
                        - rms(&registered, "dual", "truth", "path_mm")
                            / rms(&registered, "single", "truth", "path_mm");
                    assert!(truth >= 0.7, "{traj}: truth improvement {truth}");
                }
            }
            assert!(imp[0] > imp[1], "R {radius}, backlash {backlash}: {imp:?}");
        }
    }
}

#[test]
fn tables_print_the_papers_values_beside_ours() {
    let out = labconsole(&["compare", "--rig", "rrr3", "--repeats", "1"]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("[4.71]") && text.contains("[0.37]"), "{text}");
    assert!(text.contains("dual %"), "{text}");
}

#[test]
fn csv_trajectories_run_and_bad_rows_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.csv");
    let mut text = String::from("t_s,x_mm,y_mm,alpha_deg\n");
    for k in 0..=40 {
        let t = k as f64 * 0.1;
        text += &format!(
            "{t},{},{},0\n",
            10.0 * (t * 0.5).sin(),
            5.0 * (t * 0.5).sin()
        );
    }
    std::fs::write(&good, &text).unwrap();
    let spec = format!("file:{}", good.display());
    let doc = json(&[
        "trial",
        "--rig",
        "rrr3",
        "--strategy",
        "dual",
        "--trajectory",
        &spec,
        "--repeats",
        "1",
        "--json",
    ]);
    assert!(rms(&doc, "dual", "truth", "path_mm") < 1.0);

    let bad = dir.path().join("bad.csv");
    std::fs::write(&bad, "t_s,x_mm,y_mm,alpha_deg\n0,0,0,0\n0.1,1,oops,0\n").unwrap();
    let spec = format!("file:{}", bad.display());
    let out = labconsole(&["trial", "--rig", "rrr3", "--trajectory", &spec]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("line 3") && err.contains("y_mm"), "{err}");
}

#[test]
fn serve_refuses_bad_options_before_starting() {
    let dir = tempfile::tempdir().unwrap();
    let unknown = dir.path().join("unknown.toml");
    std::fs::write(&unknown, "rig = \"mapaman\"\nwarp = 9\n").unwrap();
    let bad_rate = dir.path().join("rate.toml");
    std::fs::write(&bad_rate, "rate-hz = 3000\n").unwrap();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (vec!["--bind".into(), "localhost-ish".into()], "--bind"),
        (vec!["--rig".into(), "hexapod".into()], "unknown rig"),
        (vec!["--plant".into(), "serial".into()], "--plant"),
        (vec!["--rate-hz".into(), "7".into()], "--rate-hz"),
        (
            vec!["--allow-origin".into(), "evil.example".into()],
            "--allow-origin",
        ),
        (
            vec!["--config".into(), "/no/such.toml".into()],
            "cannot read",
        ),
        (
            vec!["--config".into(), unknown.display().to_string()],
            "warp",
        ),
        (
            vec!["--config".into(), bad_rate.display().to_string()],
            "divide",
        ),
    ];
    for (args, needle) in cases {
        let mut a = vec!["serve".to_string()];
        a.extend(args.iter().cloned());
        let refs: Vec<&str> = a.iter().map(String::as_str).collect();
        let out = labconsole(&refs);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: `{err}` lacks `{needle}`");
    }
}
