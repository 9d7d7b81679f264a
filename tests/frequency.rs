//! Frequency responses against the real binary: `POST /api/identify/frequency` queues a job
//! that measures a joint on the twin and stores its document; bad requests are refused with a
//! sentence and queue nothing; `identify --frequency --json` prints the same document.

use crate::util::{assert_error, Server};
use serde_json::{json, Value};

fn wait(s: &Server, id: i64) -> Value {
    let t0 = std::time::Instant::now();
    loop {
        let v = s.get(&format!("/api/identify/frequency/{id}"));
        if ["done", "failed", "cancelled"].contains(&v["state"].as_str().unwrap()) {
            return v;
        }
        assert!(t0.elapsed() < std::time::Duration::from_secs(60), "{v}");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

#[test]
fn a_joint_is_measured_on_the_twin_and_its_margins_stored() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "rrr3",
        &dir.path().join("db.sqlite"),
        &["--preset", "ideal", "--set", "backlash_deg=0"],
    );
    let (st, v) = s.call(
        "POST",
        "/api/identify/frequency",
        Some(json!({"joint": 3, "strategy": "single", "excitation": "chirp", "f_max_hz": 200})),
    );
    assert_eq!(st, 202, "{v}");
    let done = wait(&s, v["id"].as_i64().unwrap());
    assert_eq!(done["state"], "done", "{done}");
    let r = &done["result"];
    assert_eq!(r["joint"], 3);
    assert!(r["rig_time_s"].as_f64().unwrap() < 30.0);
    let pm = r["phase_margin_deg"].as_f64().expect("a phase margin");
    assert!((10.0..120.0).contains(&pm), "{r}");
    assert!(r["uncertainty"]["phase_margin_deg"].as_f64().unwrap() >= 0.0);
    assert!(r["points"].as_array().unwrap().len() > 10);
    assert!(r["points"][0]["motor"]["mag_db"].is_number());
    // Refused, with a sentence, nothing queued.
    for (body, code) in [
        (json!({"joint": 4}), "invalid_frequency"),
        (
            json!({"joint": 1, "excitation": "square"}),
            "invalid_frequency",
        ),
        (
            json!({"joint": 1, "f_min_hz": 50, "f_max_hz": 10}),
            "invalid_frequency",
        ),
        (
            json!({"joint": 1, "amplitude_deg": 30}),
            "invalid_frequency",
        ),
        (json!({"joint": 1, "margins": "tight"}), "invalid_frequency"),
        (
            json!({"joint": 1, "strategy": "double-dual"}),
            "unknown_strategy",
        ),
        (json!({"joint": 1, "on": "moon"}), "invalid_frequency"),
    ] {
        let (st, v) = s.call("POST", "/api/identify/frequency", Some(body.clone()));
        assert_error(st, &v, 422, code);
        assert!(
            v["error"]["message"].as_str().unwrap().len() > 10,
            "{body}: {v}"
        );
    }
    let (st, v) = s.call(
        "POST",
        "/api/identify/frequency",
        Some(json!({"joint": "one"})),
    );
    assert_eq!(st, 422, "{v}");
    let (st, v) = s.call("GET", "/api/identify/frequency/999", None);
    assert_error(st, &v, 404, "not_found");
    let (st, v) = s.call(
        "POST",
        &format!("/api/identify/frequency/{}/cancel", done["id"]),
        None,
    );
    assert_error(st, &v, 409, "job_ended");
}

#[test]
fn identify_frequency_prints_the_document_and_refuses_bad_options_with_exit_2() {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args([
            "identify",
            "--frequency",
            "--joint",
            "1",
            "--preset",
            "ideal",
            "--set",
            "backlash_deg=0",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["rig"], "mapaman");
    assert!(doc["phase_margin_deg"].as_f64().is_some(), "{doc}");
    assert!(
        doc["suggested_gains"]["gains"]["kp"].as_f64().is_some(),
        "{doc}"
    );
    for args in [
        &["identify", "--frequency"][..],
        &["identify", "--frequency", "--joint", "0"],
        &[
            "identify",
            "--frequency",
            "--joint",
            "1",
            "--f-max-hz",
            "1000",
        ],
        &[
            "identify",
            "--frequency",
            "--joint",
            "1",
            "--plant",
            "udp://127.0.0.1:9",
        ],
        &[
            "identify",
            "--frequency",
            "--joint",
            "1",
            "--set",
            "nonsense=1",
        ],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty());
    }
}
