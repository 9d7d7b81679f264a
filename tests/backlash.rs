//! Backlash identification against the real binary: a live run on a simulated rig whose
//! backlash the test sets (`GET /api/identify/backlash`), the same run stored (`?run=ID`,
//! `--recording run:ID`), a stored trial (`?trial=ID`), and the
//! command line over the trial's `samples.csv`, its `recording.mcap` and `trial:ID`; each within
//! 25 % of the set value. Bad recordings exit with 2 and a sentence.

use crate::util;

use serde_json::{json, Value};
use std::process::Command;
use std::time::{Duration, Instant};
use util::{assert_error, json_of, wait_trial, Server};

/// Every joint observable and within 25 % of `want` degrees.
fn check(doc: &Value, want: f64) {
    let joints = doc["joints"].as_array().unwrap();
    assert_eq!(joints.len(), 3, "{doc}");
    for j in joints {
        assert_eq!(j["observable"], true, "{doc}");
        let b = j["backlash_deg"].as_f64().unwrap();
        let u = j["uncertainty_deg"].as_f64().unwrap();
        assert!((b - want).abs() <= 0.25 * want, "{want}: {doc}");
        assert!(u > 0.0 && u < 0.25 * want.max(0.5), "{doc}");
        assert!(j["reversals"].as_u64().unwrap() >= 2, "{doc}");
        // The raw hysteresis includes the gear's windup: larger than the backlash.
        assert!(j["lost_motion_deg"].as_f64().unwrap() > b, "{doc}");
    }
}

/// `identify --backlash --json` with the `paper` plant and `backlash_deg=B` as the nominal one.
fn estimate(backlash_deg: &str, args: &[&str]) -> Value {
    json_of(
        labconsole()
            .args([
                "identify",
                "--backlash",
                "--json",
                "--preset",
                "paper",
                "--set",
            ])
            .arg(format!("backlash_deg={backlash_deg}"))
            .args(args),
    )
}

fn labconsole() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

#[test]
fn the_live_runs_backlash_is_identified() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("t.sqlite"),
        &["--preset", "paper", "--set", "backlash_deg=1.2"],
    );
    let (st, v) = s.call("GET", "/api/identify/backlash", None);
    assert_error(st, &v, 404, "not_found");
    let (st, v) = s.call("GET", "/api/identify/backlash?trial=x", None);
    assert_eq!(st, 400, "{v}");
    let (st, v) = s.call("GET", "/api/identify/backlash?run=1", None);
    assert_error(st, &v, 404, "not_found");
    let (st, v) = s.call("GET", "/api/identify/backlash?run=-1", None);
    assert_eq!(st, 400, "{v}");
    let (st, v) = s.call("GET", "/api/identify/backlash?trial=99", None);
    assert_error(st, &v, 404, "not_found");

    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine:axis=heave_mm,amplitude=20,freq_hz=0.25,cycles=3"})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["run_id"].as_u64().unwrap();
    let t0 = Instant::now();
    loop {
        std::thread::sleep(Duration::from_millis(250));
        let st = s.get("/api/status");
        if st["state"] != "running" {
            assert_eq!(st["state"], "idle", "{st}");
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{st}");
    }
    let doc = s.get("/api/identify/backlash");
    assert_eq!(doc["source"], format!("live run {id}"), "{doc}");
    assert!(doc["samples"].as_u64().unwrap() > 10_000, "{doc}");
    check(&doc, 1.2);

    // The same run once stored: its kept samples (100 Hz) over REST and from the command line
    // (the run's plant given as `--preset` and `--set`, as a file's is).
    let stored = s.get(&format!("/api/identify/backlash?run={id}"));
    assert_eq!(stored["source"], format!("run {id}"), "{stored}");
    let kept = s.get(&format!("/api/runs/{id}"))["samples"]
        .as_u64()
        .unwrap();
    assert_eq!(stored["samples"].as_u64(), Some(kept), "{stored}");
    check(&stored, 1.2);
    let db = dir.path().join("t.sqlite");
    let cli = estimate(
        "1.2",
        &[
            "--db",
            db.to_str().unwrap(),
            "--recording",
            &format!("run:{id}"),
        ],
    );
    assert_eq!(cli["joints"], stored["joints"], "{cli} vs {stored}");
    let (st, v) = s.call(
        "GET",
        &format!("/api/identify/backlash?run={id}&trial=1"),
        None,
    );
    assert_error(st, &v, 400, "bad_request");
    let (st, v) = s.call("GET", "/api/identify/backlash?run=999", None);
    assert_error(st, &v, 404, "not_found");
    for (rec, why) in [
        ("run:999".to_string(), "no run 999"),
        ("run:x".to_string(), "takes a number"),
        (format!("run:{id}"), "no trial store there"),
    ] {
        let db = if why.contains("store") {
            dir.path().join("none.sqlite")
        } else {
            db.clone()
        };
        let out = labconsole()
            .args(["identify", "--backlash", "--db", db.to_str().unwrap()])
            .args(["--recording", &rec])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{rec}: {err}");
        assert!(err.contains(why), "{rec}: {err}");
        assert!(out.stdout.is_empty(), "{rec}");
    }
}

#[test]
fn a_trials_backlash_is_identified_over_rest_and_from_its_files() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.sqlite");
    let s = Server::start_with("mapaman", &db, &[]);
    let (st, v) = s.call(
        "POST",
        "/api/trials",
        Some(json!({
            "trajectory": "sine:axis=heave_mm,amplitude=15,freq_hz=0.3,cycles=3",
            "strategies": ["single", "dual"],
            "repeats": 1,
            "preset": "paper",
            "overrides": {"backlash_deg": 0.6}
        })),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    assert_eq!(wait_trial(&s, id, 120)["state"], "done");
    let rest = s.get(&format!("/api/identify/backlash?trial={id}"));
    assert_eq!(rest["source"], format!("trial {id}"));
    check(&rest, 0.6);

    // The same series as files: the CSV download and the MCAP recording, read by the CLI
    // with the trial's plant as the nominal model.
    for (path, name) in [
        (format!("/api/trials/{id}/samples.csv"), "t.csv"),
        (format!("/api/trials/{id}/recording.mcap"), "t.mcap"),
    ] {
        let (st, _, body) = s.raw("GET", &path, &[], &[]);
        assert_eq!(st, 200);
        let file = dir.path().join(name);
        std::fs::write(&file, body).unwrap();
        let doc = estimate("0.6", &["--recording", file.to_str().unwrap()]);
        check(&doc, 0.6);
        assert_eq!(doc["samples"], rest["samples"], "{name}: {doc}");
        for k in 0..3 {
            let a = doc["joints"][k]["backlash_deg"].as_f64().unwrap();
            let b = rest["joints"][k]["backlash_deg"].as_f64().unwrap();
            // The CSV carries five decimals, the MCAP's JSON the same: the same estimate.
            assert!((a - b).abs() < 0.01, "{name}: {doc} vs {rest}");
        }
    }
    // The MCAP recording damaged after its valid start: cut short (a copy that stopped
    // half-way), or with bytes flipped inside a chunk. Exit 2 with a sentence, no estimate.
    let mcap = std::fs::read(dir.path().join("t.mcap")).unwrap();
    let mut flipped = mcap.clone();
    let mid = mcap.len() / 2;
    for b in &mut flipped[mid..mid + 64] {
        *b ^= 0x5a;
    }
    for (name, bytes, why) in [
        ("cut.mcap", mcap[..mid].to_vec(), "a broken MCAP file"),
        (
            "cut-end.mcap",
            mcap[..mcap.len() - 3].to_vec(),
            "a broken MCAP file",
        ),
        ("flipped.mcap", flipped, "a broken MCAP file"),
    ] {
        let file = dir.path().join(name);
        std::fs::write(&file, bytes).unwrap();
        let out = labconsole()
            .args(["identify", "--backlash", "--json", "--recording"])
            .arg(&file)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{name}: {err}");
        assert!(err.contains(why), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!(
            out.stdout.is_empty(),
            "{name}: no estimate from a damaged file"
        );
    }
    let doc = json_of(labconsole().args([
        "identify",
        "--backlash",
        "--json",
        "--db",
        db.to_str().unwrap(),
        "--recording",
        &format!("trial:{id}"),
    ]));
    assert_eq!(doc["joints"], rest["joints"]);
    let out = labconsole()
        .args(["identify", "--backlash", "--db", db.to_str().unwrap()])
        .arg("--recording")
        .arg(format!("trial:{id}"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success() && text.contains("| joint | backlash °"),
        "{text}"
    );
}

#[test]
fn the_3rrr_says_it_has_no_link_encoders() {
    let s = Server::start("rrr3");
    let (st, v) = s.call("GET", "/api/identify/backlash", None);
    assert_error(st, &v, 409, "no_link_encoders");
    let out = labconsole()
        .args([
            "identify",
            "--rig",
            "rrr3",
            "--backlash",
            "--recording",
            "x.csv",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("no link-side joint encoders"));
}

#[test]
fn bad_recordings_exit_with_2_and_a_sentence() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str, text: &str| {
        let f = dir.path().join(name);
        std::fs::write(&f, text).unwrap();
        f.to_str().unwrap().to_string()
    };
    let header = "t_s,j1_motor_deg,j2_motor_deg,j3_motor_deg,j1_rocker_deg,j2_rocker_deg,\
                  j3_rocker_deg,u1_v,u2_v,u3_v";
    let cases: Vec<(Vec<String>, &str)> = vec![
        (
            vec!["--recording".into(), "/nonexistent/x.csv".into()],
            "cannot read it",
        ),
        (
            vec!["--recording".into(), p("x.txt", "t_s\n")],
            "give a .csv or .mcap file",
        ),
        (vec!["--recording".into(), p("e.csv", "")], "empty"),
        (
            vec!["--recording".into(), p("c.csv", "t_s,j1_motor_deg\n0,1\n")],
            "lacks j1_rocker_deg, u1_v, j2_motor_deg",
        ),
        (
            vec![
                "--recording".into(),
                p(
                    "n.csv",
                    &format!("{header}\n0,1,2,3,4,5,6,7,8,9\n0.1,1,2,x\x1b[2J,4,5,6,7,8,9\n"),
                ),
            ],
            "line 3, column j3_motor_deg",
        ),
        (
            vec![
                "--recording".into(),
                p("f.csv", &format!("{header}\n0,1,2\n")),
            ],
            "line 2: 3 fields",
        ),
        (
            vec!["--recording".into(), p("m.mcap", "not mcap")],
            "not an MCAP file",
        ),
        (
            vec!["--recording".into(), "trial:abc".into()],
            "takes a number",
        ),
        (
            vec![
                "--recording".into(),
                "trial:1".into(),
                "--db".into(),
                "/nonexistent.sqlite".into(),
            ],
            "no trial store there",
        ),
        (vec![], "needs --recording"),
        (
            vec![
                "--recording".into(),
                "x.csv".into(),
                "--fit".into(),
                "backlash_deg".into(),
            ],
            "takes no --fit",
        ),
        (
            vec![
                "--recording".into(),
                "x.csv".into(),
                "--set".into(),
                "backlash_deg=-1".into(),
            ],
            "--set",
        ),
    ];
    for (args, want) in cases {
        let out = labconsole()
            .args(["identify", "--backlash"])
            .args(&args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(want), "{args:?}: {err}");
        assert!(!err.contains('\x1b'), "{args:?}: {err}");
        assert!(out.stdout.is_empty(), "{args:?}");
    }
    // Without --backlash, its options are refused.
    let out = labconsole()
        .args(["identify", "--recording", "x.csv"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}
