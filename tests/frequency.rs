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
        assert!(t0.elapsed() < std::time::Duration::from_secs(90), "{v}");
        std::thread::sleep(std::time::Duration::from_millis(200));
    }
}

#[test]
fn a_joint_is_measured_on_the_twin_and_its_margins_stored() {
    let _one = crate::util::cpu_hungry();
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
    // The points as Parquet, read back by pyarrow.
    let (st, _, pq) = s.raw(
        "GET",
        &format!("/api/identify/frequency/{}/points.parquet", done["id"]),
        &[],
        b"",
    );
    assert_eq!(st, 200);
    let f = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(f.path(), &pq).unwrap();
    let read = std::process::Command::new("python3")
        .args([
            "-c",
            "import sys, pyarrow.parquet as pq; t = pq.read_table(sys.argv[1]); print(t.num_rows, t.column('open_loop_phase_deg')[0])",
        ])
        .arg(f.path())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&read.stdout);
    let rows: usize = text
        .split_whitespace()
        .next()
        .unwrap_or("0")
        .parse()
        .unwrap_or(0);
    assert_eq!(rows, r["points"].as_array().unwrap().len(), "{text}");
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
    let _one = crate::util::cpu_hungry();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args([
            "identify",
            "--frequency",
            "--joint",
            "1",
            "--rig",
            "rrr3",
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
    assert_eq!(doc["rig"], "rrr3");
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

/// The same job on the live rig over UDP, against `labconsole emulate`: a real-time run of the
/// excitation (16 s), the rig given back idle with its gains.
#[test]
fn the_same_job_runs_on_the_rig_over_the_udp_emulator() {
    // Two real-time loops (the console's and the emulator's) for 8 s: alone, so that neither
    // it nor the timing-bound tests beside it see each other's preemptions.
    let _alone = crate::util::cpu_hungry();
    let (_emu, addr) = crate::live::emulator("mapaman");
    let dir = tempfile::tempdir().unwrap();
    let key = crate::util::rig::key_path();
    let plant = format!("udp://{addr}");
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--plant", &plant, "--rig-key-file", key.to_str().unwrap()],
    );
    let gains = s.get("/api/gains");
    let (st, v) = s.call(
        "POST",
        "/api/identify/frequency",
        Some(
            json!({"joint": 1, "strategy": "single", "on": "rig", "f_min_hz": 2, "f_max_hz": 100}),
        ),
    );
    assert_eq!(st, 202, "{v}");
    let done = wait(&s, v["id"].as_i64().unwrap());
    assert_eq!(done["state"], "done", "{done}");
    let r = &done["result"];
    assert_eq!(r["on"], "rig");
    assert!(r["points"].as_array().unwrap().len() > 10, "{r}");
    assert!(r["points"][0]["motor"]["mag_db"].is_number(), "{r}");
    assert!(
        (r["rig_time_s"].as_f64().unwrap() - 8.0).abs() < 0.01,
        "{r}"
    );
    // The rig is given back: idle, the same gains.
    let t0 = std::time::Instant::now();
    while s.get("/api/status")["state"] != "idle" {
        assert!(t0.elapsed() < std::time::Duration::from_secs(10));
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
    assert_eq!(s.get("/api/gains")["gains"], gains["gains"]);
}

/// `--fit-delay`: the twin's command delay fitted to a response measured elsewhere (here a
/// twin of another seed with 3 ms of delay, standing for the rig) comes back within 0.3 ms; a
/// response of another rig or joint is refused with exit 2.
#[test]
fn identify_fits_the_command_delay_to_a_measured_response() {
    // Forty twin measurements on the cores: never beside a real-time test.
    let _one = crate::util::cpu_hungry();
    let bin = || std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"));
    let base = [
        "identify",
        "--frequency",
        "--joint",
        "2",
        "--rig",
        "rrr3",
        "--preset",
        "ideal",
        "--set",
        "backlash_deg=0",
    ];
    let out = bin()
        .args(base)
        .args(["--set", "command_delay_ms=3", "--seed", "7", "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("rig.json");
    std::fs::write(&file, &out.stdout).unwrap();
    let out = bin()
        .args(base)
        .args(["--fit-delay", file.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let fit: Value = serde_json::from_slice(&out.stdout).unwrap();
    let d = fit["command_delay_ms"].as_f64().unwrap();
    assert!((d - 3.0).abs() <= 0.3, "{fit}");
    assert!(fit["lines"].as_u64().unwrap() > 10, "{fit}");
    let out = bin()
        .args(["identify", "--frequency", "--joint", "1", "--fit-delay"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    std::fs::write(&file, b"{\"not\": 1}").unwrap();
    let out = bin()
        .args(base)
        .arg("--fit-delay")
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
}
