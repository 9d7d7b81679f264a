//! The trial store against the real binary: every finished repeat is committed as it finishes
//! (kill -9 keeps them), cancel, the decimated columnar series, the streamed CSV with bounded
//! server memory, Parquet read back by pyarrow, and trial events in order.

use crate::util;

use serde_json::{json, Value};
use std::io::{Read, Write};
use std::process::Command;
use std::time::{Duration, Instant};
use util::Server;

/// A comparison long enough to be caught running: every MaPaMan-I strategy, 100 repeats of
/// the paper's 126 s ride (each repeat takes a fraction of a second here).
fn long_trial() -> Value {
    json!({"repeats": 100, "seed": 3})
}

fn post(s: &Server, body: Value) -> i64 {
    let (code, doc) = s.call("POST", "/api/trials", Some(body));
    assert_eq!(code, 202, "{doc}");
    doc["id"].as_i64().unwrap()
}

/// Polls until the trial has committed at least `n` repeats.
fn wait_completed(s: &Server, id: i64, n: u64) -> Value {
    let t0 = Instant::now();
    loop {
        let t = s.get(&format!("/api/trials/{id}"));
        if t["completed_repeats"].as_u64().unwrap_or(0) >= n {
            return t;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "trial {id}: {t}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The body of a GET, raw.
fn get_bytes(s: &Server, path: &str) -> (u16, Vec<(String, String)>, Vec<u8>) {
    s.raw("GET", path, &[], b"")
}

/// Regression: samples and metrics were written only at the end, so a crash at 30 % of a
/// 100-repeat trial lost every finished repeat. After kill -9 the restarted server shows the
/// trial `aborted` with a reason, `completed_repeats`, every committed repeat's metrics and
/// their samples.
#[test]
fn kill_9_during_a_trial_keeps_every_finished_repeat() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("trials.sqlite");
    let id;
    {
        let mut s = Server::start_with("mapaman", &db, &[]);
        id = post(&s, long_trial());
        wait_completed(&s, id, 3);
        s.child.kill().unwrap(); // SIGKILL: no shutdown path runs
        s.child.wait().unwrap();
    }
    let s = Server::start_with("mapaman", &db, &[]);
    let t = s.get(&format!("/api/trials/{id}"));
    assert_eq!(t["state"], "aborted", "{t}");
    let done = t["completed_repeats"].as_u64().unwrap();
    assert!((3..300).contains(&done), "{t}");
    assert!(
        t["error"]
            .as_str()
            .unwrap()
            .contains("finished repeats were kept"),
        "{t}"
    );
    let runs = t["runs"].as_array().unwrap();
    assert_eq!(runs.len() as u64, done, "{t}");
    for r in runs {
        let rms = r["metrics"]["truth"]["roll_deg"]["rms"].as_f64();
        assert!(rms.is_some_and(|v| v > 0.0 && v < 5.0), "{r}");
        assert_eq!(r["samples"], 12601, "{r}");
    }
    let (code, _, csv) = get_bytes(&s, &format!("/api/trials/{id}/samples.csv"));
    assert_eq!(code, 200);
    let rows = csv.iter().filter(|b| **b == b'\n').count() as u64;
    assert_eq!(rows, 1 + 12601 * done);
}

/// `POST /api/trials/{id}/cancel`: a queued trial never runs, a running one stops and keeps
/// what it finished, an ended one is a 409, an unknown one a 404; the queue goes on.
#[test]
fn cancel_stops_a_trial_and_keeps_its_finished_repeats() {
    let s = Server::start("mapaman");
    let a = post(&s, long_trial());
    let b = post(&s, json!({"strategy": "single", "repeats": 1}));
    wait_completed(&s, a, 2);
    let (code, doc) = s.call("POST", &format!("/api/trials/{b}/cancel"), None);
    assert_eq!(code, 200, "{doc}");
    assert_eq!(doc["state"], "cancelled", "{doc}");
    let (code, doc) = s.call("POST", &format!("/api/trials/{a}/cancel"), None);
    assert_eq!(code, 200, "{doc}");
    assert_eq!(doc["state"], "cancelled", "{doc}");
    let kept = doc["completed_repeats"].as_u64().unwrap();
    assert!((2..300).contains(&kept), "{doc}");
    let (code, doc) = s.call("POST", &format!("/api/trials/{a}/cancel"), None);
    util::assert_error(code, &doc, 409, "trial_ended");
    let (code, doc) = s.call("POST", "/api/trials/99999/cancel", None);
    util::assert_error(code, &doc, 404, "not_found");
    let (code, doc) = s.call_as("POST", &format!("/api/trials/{a}/cancel"), None, None);
    assert_eq!(code, 401, "{doc}");
    // The worker goes on with the next trial; the cancelled one never ran.
    let c = post(&s, json!({"strategy": "single", "repeats": 1}));
    assert_eq!(util::wait_trial(&s, c, 60)["state"], "done");
    let tb = s.get(&format!("/api/trials/{b}"));
    assert_eq!(tb["state"], "cancelled");
    assert_eq!(tb["completed_repeats"], 0);
    let ta = s.get(&format!("/api/trials/{a}"));
    assert_eq!(ta["runs"].as_array().unwrap().len() as u64, kept, "{ta}");
}

/// `GET /api/trials/{id}/samples`: chosen channels in columns, at most `max_points` per
/// channel, each bucket's extremes kept (the decimated series has the full one's min and max);
/// bad queries are 4xx with the error shape.
#[test]
fn the_decimated_series_keeps_the_envelope() {
    let s = Server::start("rrr3");
    let id = post(
        &s,
        json!({"strategy": "dual", "repeats": 2, "sample_hz": 1000,
               "trajectory": "sine:axis=x_mm,amplitude=5,freq_hz=1,cycles=3"}),
    );
    assert_eq!(util::wait_trial(&s, id, 60)["state"], "done");
    let full = s.get(&format!(
        "/api/trials/{id}/samples?strategy=dual&repeat=1&channels=x_tab_mm,u1_v&max_points=200000"
    ));
    let n = full["samples"].as_u64().unwrap() as usize;
    assert!(n > 3000, "{}", full["samples"]);
    assert_eq!(full["decimated"], false);
    let d = s.get(&format!(
        "/api/trials/{id}/samples?strategy=dual&repeat=1&channels=u1_v,x_tab_mm&max_points=100"
    ));
    assert_eq!(d["decimated"], true);
    assert_eq!(d["samples"].as_u64().unwrap() as usize, n);
    let chans = d["channels"].as_object().unwrap();
    assert_eq!(chans.len(), 2);
    let t: Vec<f64> = d["t_s"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert!(t.len() <= 100 && t.len() >= 90, "{}", t.len());
    assert!(t.windows(2).all(|w| w[0] <= w[1]));
    for name in ["u1_v", "x_tab_mm"] {
        let vals = |doc: &Value| -> Vec<f64> {
            doc["channels"][name]
                .as_array()
                .unwrap()
                .iter()
                .filter_map(Value::as_f64)
                .collect()
        };
        let (f, g) = (vals(&full), vals(&d));
        assert_eq!(g.len(), t.len());
        let mm = |v: &[f64]| {
            v.iter()
                .fold((f64::MAX, f64::MIN), |(a, b), x| (a.min(*x), b.max(*x)))
        };
        assert_eq!(mm(&f), mm(&g), "{name}");
    }
    // Defaults: the first strategy, repeat 0, every channel.
    let all = s.get(&format!("/api/trials/{id}/samples"));
    assert_eq!(all["strategy"], "dual");
    assert_eq!(all["repeat"], 0);
    assert!(all["channels"].as_object().unwrap().len() > 10);
    for (q, status, code) in [
        ("channels=nope", 422, "invalid_channels"),
        ("channels=,", 422, "invalid_channels"),
        ("max_points=1", 422, "invalid_max_points"),
        ("max_points=999999999", 422, "invalid_max_points"),
        ("strategy=double-dual", 422, "unknown_strategy"),
        ("repeat=7", 404, "not_found"),
        ("limit=3", 400, "bad_request"),
        ("max_points=x", 400, "bad_request"),
    ] {
        let (st, doc) = s.call("GET", &format!("/api/trials/{id}/samples?{q}"), None);
        util::assert_error(st, &doc, status, code);
    }
    let (st, doc) = s.call("GET", "/api/trials/4242/samples", None);
    util::assert_error(st, &doc, 404, "not_found");
}

/// Resident memory of a process, bytes.
fn rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: u64 = status
        .lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|v| v.parse().ok())
        .unwrap();
    kb * 1024
}

/// Regression: `samples.csv` was built in memory per download. Streamed, a ~100 MB download
/// raises the server's resident memory by a small fraction of its size.
#[test]
fn samples_csv_streams_with_bounded_server_memory() {
    let s = Server::start("mapaman");
    let id = post(&s, json!({"strategy": "single", "repeats": 30}));
    let t = util::wait_trial(&s, id, 120);
    assert_eq!(t["state"], "done", "{t}");
    let pid = s.child.id();
    let before = rss(pid);
    let mut conn = std::net::TcpStream::connect(&s.addr).unwrap();
    write!(
        conn,
        "GET /api/trials/{id}/samples.csv HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
        s.addr
    )
    .unwrap();
    let (mut total, mut peak, mut lines) = (0u64, before, 0u64);
    let mut buf = vec![0u8; 64 * 1024];
    let mut k = 0;
    loop {
        let n = conn.read(&mut buf).unwrap();
        if n == 0 {
            break;
        }
        total += n as u64;
        lines += buf[..n].iter().filter(|b| **b == b'\n').count() as u64;
        k += 1;
        if k % 16 == 0 {
            peak = peak.max(rss(pid));
            // A slow reader: the server must wait, not buffer.
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    assert!(total > 90_000_000, "{total} bytes");
    // Response head lines + the header row + every sample.
    assert!(lines > 30 * 12601, "{lines}");
    let grown = peak.saturating_sub(before);
    assert!(
        grown < 24 * 1024 * 1024,
        "the server grew by {grown} bytes while streaming {total}"
    );
}

/// `samples.parquet` read back by pyarrow: the same rows and columns as the CSV, for pandas
/// and polars.
#[test]
fn samples_parquet_is_read_back_by_pyarrow() {
    let ok = Command::new("python3")
        .args(["-c", "import pyarrow"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "pyarrow is missing: pip install pyarrow (scripts/test installs it)"
    );
    let s = Server::start("rrr3");
    let id = post(
        &s,
        json!({"repeats": 2, "trajectory": "sine:axis=y_mm,amplitude=4,freq_hz=1,cycles=2"}),
    );
    let t = util::wait_trial(&s, id, 60);
    assert_eq!(t["state"], "done", "{t}");
    let total: u64 = t["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["samples"].as_u64().unwrap())
        .sum();
    let (code, headers, body) = get_bytes(&s, &format!("/api/trials/{id}/samples.parquet"));
    assert_eq!(code, 200);
    assert!(headers
        .iter()
        .any(|(k, v)| k == "content-type" && v == "application/vnd.apache.parquet"));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.parquet");
    std::fs::write(&path, &body).unwrap();
    let (_, _, csv) = get_bytes(&s, &format!("/api/trials/{id}/samples.csv"));
    let csv = String::from_utf8(csv).unwrap();
    let second: Vec<&str> = csv.lines().nth(1).unwrap().split(',').collect();
    let script = r#"
import json, sys
import pyarrow.parquet as pq
t = pq.read_table(sys.argv[1])
first = {c: t.column(c)[0].as_py() for c in t.column_names}
print(json.dumps({"rows": t.num_rows, "columns": t.column_names,
                  "strategies": sorted(set(t.column("strategy").to_pylist())),
                  "repeats": sorted(set(t.column("repeat").to_pylist())),
                  "first": first, "row_groups": pq.ParquetFile(sys.argv[1]).num_row_groups}))
"#;
    let doc = util::json_of(Command::new("python3").args(["-c", script]).arg(&path));
    assert_eq!(doc["rows"].as_u64().unwrap(), total, "{doc}");
    assert_eq!(doc["strategies"], json!(["dual", "single"]));
    assert_eq!(doc["repeats"], json!([0, 1]));
    assert_eq!(doc["row_groups"], 4);
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    assert_eq!(
        doc["columns"],
        json!(header),
        "the CSV and Parquet columns agree"
    );
    // The first row agrees with the CSV's (to the CSV's printed precision).
    for (i, name) in header.iter().enumerate().skip(2) {
        let p = doc["first"][name].as_f64();
        let c: Option<f64> = second[i].parse().ok();
        match (p, c) {
            (Some(p), Some(c)) => assert!((p - c).abs() < 1e-4, "{name}: {p} vs {c}"),
            (None, None) => {}
            other => panic!("{name}: {other:?}"),
        }
    }
}

/// Regression: trial events arrived out of order (`running` before `queued`). A client sees
/// queued, then running with progress and completed repeats never going back, then done.
#[test]
fn trial_events_arrive_in_order() {
    let s = Server::start("rrr3");
    let url = format!("ws://{}/ws", s.addr);
    let (mut ws, _) = tokio_tungstenite::tungstenite::connect(&url).unwrap();
    if let tokio_tungstenite::tungstenite::stream::MaybeTlsStream::Plain(t) = ws.get_ref() {
        t.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    }
    let id = post(
        &s,
        json!({"strategy": "single", "repeats": 4,
               "trajectory": "sine:axis=x_mm,amplitude=2,freq_hz=2,cycles=1"}),
    );
    let mut seen: Vec<Value> = Vec::new();
    let t0 = Instant::now();
    while seen.last().is_none_or(|f| f["state"] != "done") {
        assert!(t0.elapsed() < Duration::from_secs(60), "{seen:?}");
        let msg = ws.read().unwrap();
        let Ok(text) = msg.to_text() else { continue };
        let f: Value = serde_json::from_str(text).unwrap_or(Value::Null);
        if f["type"] == "trial" && f["id"] == id {
            seen.push(f);
        }
    }
    let states: Vec<&str> = seen.iter().map(|f| f["state"].as_str().unwrap()).collect();
    assert_eq!(states.first(), Some(&"queued"), "{states:?}");
    assert_eq!(states.last(), Some(&"done"), "{states:?}");
    assert!(states[1..states.len() - 1].iter().all(|s| *s == "running"));
    let p: Vec<f64> = seen
        .iter()
        .map(|f| f["progress"].as_f64().unwrap())
        .collect();
    assert!(p.windows(2).all(|w| w[0] <= w[1]), "{p:?}");
    let c: Vec<u64> = seen
        .iter()
        .map(|f| f["completed_repeats"].as_u64().unwrap())
        .collect();
    assert!(c.windows(2).all(|w| w[0] <= w[1]), "{c:?}");
    assert_eq!(c.last(), Some(&4));
}

/// Regression: uploads were unbounded in count and size (four 3600 s uploads took 800 MB).
/// An upload longer than 3600 s is a 422, one past the count or the total memory a 409; each
/// names the limit and stores nothing, and replacing an upload of the same name is not a new
/// one.
#[test]
fn uploads_are_bounded_in_count_duration_and_total_size() {
    let s = Server::start("mapaman");
    let up = |name: &str, spec: &str| {
        s.call(
            "POST",
            "/api/trajectories",
            Some(json!({"name": name, "spec": spec})),
        )
    };
    let long = "sine:axis=roll_deg,amplitude=1,freq_hz=0.01,cycles=37"; // 3700 s
                                                                        // The text form of an upload's spec never reads a file, in any spelling.
    for spec in [
        "file:path=/etc/passwd",
        " FILE :path=x",
        "%66ile:path=x",
        "%2566ile:path=x",
    ] {
        let (code, doc) = up("f", spec);
        util::assert_error(code, &doc, 422, "file_not_allowed");
        assert!(!doc.to_string().contains("root:"), "{doc}");
    }
    for bad in ["", ":", "sine:amplitude=nope", "\u{1b}[2Jsine"] {
        let (code, doc) = up("bad", bad);
        util::assert_error(code, &doc, 422, "invalid_trajectory");
    }
    let (code, doc) = up("long", long);
    util::assert_error(code, &doc, 422, "invalid_trajectory");
    assert!(
        doc["error"]["message"].as_str().unwrap().contains("3600"),
        "{doc}"
    );
    // 3000 s fits once; a second one does not fit beside it (4 M samples in all).
    let big = "sine:axis=roll_deg,amplitude=1,freq_hz=0.01,cycles=30";
    let (code, doc) = up("big1", big);
    assert_eq!(code, 201, "{doc}");
    let (code, doc) = up("big2", big);
    util::assert_error(code, &doc, 409, "uploads_full");
    let (code, doc) = s.call("GET", "/api/trajectories/big2", None);
    util::assert_error(code, &doc, 422, "unknown_trajectory");
    // Replacing big1 with itself is no new upload.
    let (code, doc) = up("big1", big);
    assert_eq!(code, 201, "{doc}");
    let (code, _) = s.call("DELETE", "/api/trajectories/big1", None);
    assert_eq!(code, 204);
    let small = "sine:axis=roll_deg,amplitude=1,freq_hz=1,cycles=1";
    for k in 0..32 {
        let (code, doc) = up(&format!("u{k}"), small);
        assert_eq!(code, 201, "{k}: {doc}");
    }
    let (code, doc) = up("u32", small);
    util::assert_error(code, &doc, 409, "too_many_uploads");
    let list = s.get("/api/trajectories");
    let uploaded = list["trajectories"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["builtin"] == false)
        .count();
    assert_eq!(uploaded, 32, "{list}");
}

/// Cancelling a trial on the live rig stops the rig's run (the rig holds, idle), keeps the
/// repeats it finished, and gives the operator's gains and strategy back.
#[test]
fn cancelling_a_rig_trial_stops_the_run_and_gives_the_rig_back() {
    let s = Server::start("rrr3");
    let (code, _) = s.call("PUT", "/api/gains", Some(json!({"dual": {"ki": 12.0}})));
    assert_eq!(code, 200);
    let (code, _) = s.call("PUT", "/api/strategy", Some(json!({"strategy": "single"})));
    assert_eq!(code, 200);
    let id = post(
        &s,
        json!({"on": "rig", "strategy": "dual", "repeats": 20, "gains": "defaults",
               "trajectory": "sine:axis=x_mm,amplitude=5,freq_hz=1,cycles=1"}),
    );
    wait_completed(&s, id, 1);
    // Wait until the next repeat's run is under way on the rig.
    let t0 = Instant::now();
    while s.get("/api/status")["state"] != "running" {
        assert!(t0.elapsed() < Duration::from_secs(20));
        std::thread::sleep(Duration::from_millis(10));
    }
    let (code, doc) = s.call("POST", &format!("/api/trials/{id}/cancel"), None);
    assert_eq!(code, 200, "{doc}");
    assert_eq!(doc["state"], "cancelled", "{doc}");
    let kept = doc["completed_repeats"].as_u64().unwrap();
    assert!((1..20).contains(&kept), "{doc}");
    let t0 = Instant::now();
    loop {
        let st = s.get("/api/status");
        if st["state"] == "idle" && st["strategy"] == "single" {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "{st}");
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(s.get("/api/gains")["gains"]["dual"]["ki"], 12.0);
    let (code, doc) = s.call("PUT", "/api/strategy", Some(json!({"strategy": "dual"})));
    assert_eq!(code, 200, "the rig is the operator's again: {doc}");
    let t = s.get(&format!("/api/trials/{id}"));
    assert_eq!(t["runs"].as_array().unwrap().len() as u64, kept, "{t}");
}
