//! `labconsole tune` from the outside: on a simulated rig whose parameters the test picks, the
//! tuned gains improve the held-out truth RMS over the default gains, and the live loop runs
//! them on every held-out variant without a fault; bad arguments exit with code 2.

use crate::util;
use serde_json::Value;
use std::process::{Command, Output};

fn labconsole(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// The rig the test picks: MaPaMan-I built to ±0.3 mm, the dual loop, the short step.
const RIG: [&str; 8] = [
    "--rig",
    "mapaman",
    "--strategy",
    "dual",
    "--trajectory",
    "step",
    "--set",
    "tol_mm=0.3",
];

#[test]
fn tune_improves_the_held_out_truth_rms_and_its_gains_do_not_fault_live() {
    let _guard = util::cpu_hungry();
    let mut args = vec!["tune"];
    args.extend(RIG);
    args.extend([
        "--robust",
        "backlash_deg=0.8..1.8,mech_seed=2..3",
        "--iterations",
        "6",
        "--held-out",
        "2",
        "--json",
    ]);
    let out = labconsole(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    let held = &doc["held_out"];
    let (before, after) = (
        held["before"].as_f64().unwrap(),
        held["after"].as_f64().unwrap(),
    );
    assert!(after < before, "held out: {before} -> {after}");
    assert!(doc["after"].as_f64().unwrap() < doc["before"].as_f64().unwrap());
    assert_eq!(doc["training"].as_array().unwrap().len(), 4);
    let trace = doc["trace"].as_array().unwrap();
    assert!(trace.len() >= 6, "{trace:?}");
    let gains = doc["gains"].as_object().unwrap();
    let tuned: Vec<(String, f64)> = gains
        .iter()
        .map(|(k, v)| (k.clone(), v["tuned"].as_f64().unwrap()))
        .collect();
    // The proposal is a feasible point of the search.
    assert!(trace.iter().any(|s| {
        s["objective"].is_number()
            && tuned
                .iter()
                .all(|(k, v)| s["gains"][k].as_f64() == Some(*v))
    }));
    // The live loop runs the tuned gains on each held-out plant without a fault.
    for v in held["variants"].as_array().unwrap() {
        let mut args: Vec<String> = ["run", "--json"].map(String::from).to_vec();
        args.extend(RIG.map(String::from));
        for (k, x) in &tuned {
            args.push("--set".into());
            args.push(format!("dual.{k}={x}"));
        }
        for key in ["backlash_deg", "mech_seed"] {
            args.push("--set".into());
            args.push(format!("{key}={}", v[key].as_f64().unwrap()));
        }
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let run = labconsole(&a);
        let text = String::from_utf8_lossy(&run.stdout);
        assert!(run.status.success(), "{args:?}: {text}");
        let r: Value = serde_json::from_str(&text).unwrap();
        assert!(r["fault"].is_null(), "{r}");
    }
}

#[test]
fn bad_tune_arguments_exit_2() {
    for (args, key) in [
        (vec!["--robust", "backlash=1..2"], "backlash"),
        (vec!["--robust", "backlash_deg=2..1"], "backlash_deg"),
        (vec!["--robust", "backlash_deg=0.5..99"], "backlash_deg"),
        (vec!["--robust", "tablet_scale=1..1.01"], "tablet_scale"),
        (
            vec!["--robust", "backlash_deg=1", "--gains", "ki"],
            "--gains",
        ),
        (
            vec!["--robust", "backlash_deg=1", "--objective", "median"],
            "--objective",
        ),
        (
            vec!["--robust", "backlash_deg=1", "--iterations", "0"],
            "--iterations",
        ),
        (
            vec!["--robust", "backlash_deg=1", "--strategy", "triple"],
            "--strategy",
        ),
        // Refused before the search, not after it: a physics rate the loop does not divide
        // (as a level, or in the held-out draws), a fraction of a whole-number parameter.
        (vec!["--robust", "physics_hz=1500"], "physics_hz=1500"),
        (
            vec!["--robust", "physics_hz=1000..3000"],
            "held-out variant",
        ),
        (vec!["--robust", "mech_seed=1.5..2.5"], "whole numbers"),
    ] {
        let mut a = vec!["tune", "--trajectory", "step"];
        a.extend(args.iter().copied());
        let out = labconsole(&a);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(key), "{args:?}: {stderr}");
    }
}
