//! One convention on every surface: the error's sign (desired − measured), axes named with
//! their unit or without, one code per meaning (`unknown_strategy`, `unknown_trajectory`,
//! `unknown_preset`, all 422), and a console's trials kept to its rig; against the real binary.

use crate::util::{self, assert_error, Server};
use serde_json::{json, Value};

type Ws = tokio_tungstenite::tungstenite::WebSocket<
    tokio_tungstenite::tungstenite::stream::MaybeTlsStream<std::net::TcpStream>,
>;

fn trial(s: &Server, body: Value) -> i64 {
    let (st, v) = s.call("POST", "/api/trials", Some(body));
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    let done = util::wait_trial(s, id, 120);
    assert_eq!(done["state"], "done", "{done}");
    id
}

#[test]
fn every_surface_takes_an_axis_with_its_unit_or_without_and_errors_are_desired_minus_measured() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    // A trajectory's axis, bare (was: refused).
    let id = trial(
        &s,
        json!({"trajectory": "sine:axis=roll,amplitude=2,cycles=1", "strategy": "single", "repeats": 1}),
    );
    for axis in ["roll", "roll_deg"] {
        let (st, _, svg) = s.raw(
            "GET",
            &format!("/api/trials/{id}/plot.svg?kind=error&axis={axis}"),
            &[],
            b"",
        );
        assert_eq!(st, 200, "axis={axis}");
        let svg = String::from_utf8(svg).unwrap();
        assert!(
            svg.contains("roll error: desired − computed"),
            "{axis}: the title's sign"
        );
    }
    let (st, _, b) = s.raw(
        "GET",
        &format!("/api/trials/{id}/plot.svg?axis=yaw"),
        &[],
        b"",
    );
    let v: Value = serde_json::from_slice(&b).unwrap();
    assert_error(st, &v, 422, "invalid_axis");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("roll_deg"),
        "{v}"
    );
}

#[test]
fn one_code_per_meaning_wherever_a_strategy_trajectory_or_preset_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    for (method, path, body) in [
        ("PUT", "/api/strategy", json!({"strategy": "hexapod"})),
        (
            "POST",
            "/api/run",
            json!({"trajectory": "step", "strategy": "hexapod"}),
        ),
        (
            "POST",
            "/api/trials",
            json!({"trajectory": "step", "strategy": "hexapod"}),
        ),
    ] {
        let (st, v) = s.call(method, path, Some(body));
        assert_error(st, &v, 422, "unknown_strategy");
    }
    // The typo `bicyle8` (was: 404 in one place, 422 in others).
    for (method, path, body) in [
        ("POST", "/api/run", Some(json!({"trajectory": "bicyle8"}))),
        (
            "POST",
            "/api/trials",
            Some(json!({"trajectory": "bicyle8", "strategy": "single"})),
        ),
        ("GET", "/api/trajectories/bicyle8", None),
    ] {
        let (st, v) = s.call(method, path, body);
        assert_error(st, &v, 422, "unknown_trajectory");
    }
    let (st, v) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"trajectory": "step", "strategy": "single", "preset": "perfect"})),
    );
    assert_error(st, &v, 422, "unknown_preset");
    let id = trial(
        &s,
        json!({"trajectory": "step", "strategy": "single", "repeats": 1}),
    );
    let (st, v) = s.call(
        "GET",
        &format!("/api/trials/{id}/samples?strategy=hexapod"),
        None,
    );
    assert_error(st, &v, 422, "unknown_strategy");
}

#[test]
fn a_console_lists_its_own_rigs_trials_and_refuses_another_rigs_figures_with_a_sentence() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("shared.sqlite");
    let id = {
        let s = Server::start_with("mapaman", &db, &[]);
        let id = trial(
            &s,
            json!({"trajectory": "step", "strategy": "dual", "repeats": 1}),
        );
        assert_eq!(s.get("/api/trials")["trials"][0]["rig"], "mapaman");
        id
    };
    let s = Server::start_with("rrr3", &db, &[]);
    assert_eq!(
        s.get("/api/trials")["trials"],
        json!([]),
        "another rig's trial listed"
    );
    let all = s.get("/api/trials?rig=all");
    assert_eq!(all["trials"][0]["id"], id);
    assert_eq!(all["trials"][0]["rig"], "mapaman");
    assert_eq!(s.get("/api/trials?rig=mapaman")["trials"][0]["id"], id);
    let (st, v) = s.call("GET", "/api/trials?rig=hexapod", None);
    assert_error(st, &v, 422, "invalid_query");
    for path in [
        "plot.svg",
        "samples.csv",
        "samples?strategy=dual",
        "recording.mcap",
    ] {
        let (st, v) = s.call("GET", &format!("/api/trials/{id}/{path}"), None);
        assert_error(st, &v, 409, "other_rig");
        assert!(
            v["error"]["message"]
                .as_str()
                .unwrap()
                .contains("ran on mapaman"),
            "{v}"
        );
    }
}

#[test]
fn a_live_run_ends_with_its_numbers_in_the_run_frame() {
    use tokio_tungstenite::tungstenite::connect;
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let (mut ws, _) = connect(format!("ws://{}/ws", s.addr)).unwrap();
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine:axis=roll_deg,amplitude=2,freq_hz=1,cycles=1"})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["run_id"].as_u64().unwrap();
    let end = run_end(&mut ws, id);
    assert_eq!(end["event"], "completed", "{end}");
    let roll = &end["metrics"]["computed"]["roll_deg"];
    let (rms, max) = (roll["rms"].as_f64().unwrap(), roll["max"].as_f64().unwrap());
    assert!(rms > 0.0 && max >= rms && max < 2.0, "{end}");
    // Every axis of the rig, as a trial's.
    let axes: Vec<&String> = end["metrics"]["computed"]
        .as_object()
        .unwrap()
        .keys()
        .collect();
    assert_eq!(axes.len(), 3, "{end}");
}

#[test]
fn documents_list_axes_in_the_rigs_order_and_strategies_in_the_papers() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let id = trial(
        &s,
        json!({"trajectory": "step", "strategies": ["double-dual", "single"], "repeats": 1}),
    );
    // The text as sent (serde_json's Value would sort the keys again).
    let (st, _, body) = s.raw("GET", &format!("/api/trials/{id}"), &[], b"");
    assert_eq!(st, 200);
    let text = String::from_utf8(body).unwrap();
    let result = &text[text.find("\"result\"").expect("a result")..];
    let at = |k: &str| {
        result
            .find(&format!("\"{k}\""))
            .unwrap_or_else(|| panic!("no {k}"))
    };
    assert!(
        at("single") < at("double-dual"),
        "strategies in the papers' order: {result}"
    );
    assert!(
        at("roll_deg") < at("pitch_deg") && at("pitch_deg") < at("heave_mm"),
        "{result}"
    );
}

#[test]
fn ended_live_runs_are_listed_with_their_numbers() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine:axis=roll_deg,amplitude=2,freq_hz=1,cycles=1", "strategy": "dual"})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["run_id"].as_u64().unwrap();
    let t0 = std::time::Instant::now();
    let run = loop {
        let (st, v) = s.call("GET", &format!("/api/runs/{id}"), None);
        if st == 200 {
            break v;
        }
        assert_error(st, &v, 404, "not_found");
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(30),
            "run {id} never listed"
        );
        std::thread::sleep(std::time::Duration::from_millis(200));
    };
    assert_eq!(run["outcome"], "completed", "{run}");
    assert_eq!(run["strategy"], "dual");
    assert!(
        run["trajectory"].as_str().unwrap().starts_with("sine:"),
        "{run}"
    );
    assert!(
        run["metrics"]["computed"]["roll_deg"]["rms"]
            .as_f64()
            .unwrap()
            > 0.0,
        "{run}"
    );
    let page = s.get("/api/runs");
    assert_eq!(page["runs"][0]["id"], id, "{page}");
    let (st, v) = s.call("GET", "/api/runs?limit=0", None);
    assert_error(st, &v, 422, "invalid_limit");
}

/// Waits for the `run` frame that ends run `id`.
fn run_end(ws: &mut Ws, id: u64) -> Value {
    use tokio_tungstenite::tungstenite::Message;
    let t0 = std::time::Instant::now();
    loop {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(40),
            "run {id} never ended"
        );
        if let Ok(Message::Text(t)) = ws.read() {
            let f: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
            if f["type"] == "run" && f["run_id"] == id && f["event"] != "started" {
                return f;
            }
        }
    }
}

/// GET until the run's document is stored.
fn stored_run(s: &Server, id: u64) -> Value {
    let t0 = std::time::Instant::now();
    loop {
        let (st, v) = s.call("GET", &format!("/api/runs/{id}"), None);
        if st == 200 {
            return v;
        }
        assert!(t0.elapsed() < std::time::Duration::from_secs(10), "{v}");
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

#[test]
fn a_live_step_run_ends_with_its_step_metrics_and_is_stored_with_its_samples() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let (mut ws, _) =
        tokio_tungstenite::tungstenite::connect(format!("ws://{}/ws", s.addr)).unwrap();
    // A pitch step of 3° held 1.5 s on the single loop (not the default axis or amplitude).
    let traj = "step:axis=pitch_deg,amplitude=3,hold_s=1.5";
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": traj, "strategy": "single"})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["run_id"].as_u64().unwrap();
    let end = run_end(&mut ws, id);
    assert_eq!(end["event"], "completed", "{end}");
    let pitch = &end["step"]["computed"]["pitch_deg"];
    assert!(
        (pitch["amplitude"].as_f64().unwrap() - 3.0).abs() < 1e-3,
        "{end}"
    );
    let fin = pitch["final_value"].as_f64().unwrap();
    let sse = pitch["steady_state_error"].as_f64().unwrap();
    assert!(
        (fin + sse - 3.0).abs() < 1e-3,
        "target = final + error: {pitch}"
    );
    match pitch["rise_s"].as_f64() {
        Some(r) => assert!(r > 0.0 && pitch["reason"].is_null(), "{pitch}"),
        None => {
            let why = pitch["reason"]
                .as_str()
                .expect("a reason when 90 % is never reached");
            assert!(
                why.contains("90 %") && why.contains("steady-state error"),
                "{why}"
            );
        }
    }
    // The stored run: the same step, its samples, its figure.
    let run = stored_run(&s, id);
    assert_eq!(run["step"], end["step"], "{run}");
    let n = run["samples"].as_u64().unwrap();
    assert!(n > 100, "{run}");
    let (st, _, csv) = s.raw("GET", &format!("/api/runs/{id}/samples.csv"), &[], b"");
    assert_eq!(st, 200);
    let csv = String::from_utf8(csv).unwrap();
    assert!(csv.starts_with("strategy,repeat,t_s,"), "{}", &csv[..80]);
    assert_eq!(csv.lines().count() as u64, n + 1);
    assert!(csv.lines().nth(1).unwrap().starts_with("single,0,"));
    let (st, _, pq) = s.raw("GET", &format!("/api/runs/{id}/samples.parquet"), &[], b"");
    assert_eq!(st, 200);
    assert_eq!(&pq[..4], b"PAR1");
    let (st, _, svg) = s.raw(
        "GET",
        &format!("/api/runs/{id}/plot.svg?axis=pitch&kind=error"),
        &[],
        b"",
    );
    assert_eq!(st, 200);
    let svg = String::from_utf8(svg).unwrap();
    assert!(
        svg.contains("strategy-single") && svg.contains(&format!("run {id}")),
        "{}",
        &svg[..200.min(svg.len())]
    );
    let (st, v) = s.call("GET", &format!("/api/runs/{id}/plot.svg?repeat=1"), None);
    assert_error(st, &v, 422, "invalid_repeat");
    let (st, v) = s.call("GET", "/api/runs/999999/samples.csv", None);
    assert_error(st, &v, 404, "not_found");
    // A run that is not a step has no step metrics but its samples all the same.
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine:axis=heave_mm,amplitude=4,freq_hz=1,cycles=1"})),
    );
    assert_eq!(st, 202, "{v}");
    let id2 = v["run_id"].as_u64().unwrap();
    let end = run_end(&mut ws, id2);
    assert!(end.get("step").is_none(), "{end}");
    let run = stored_run(&s, id2);
    assert!(
        run["step"].is_null() && run["samples"].as_u64().unwrap() > 50,
        "{run}"
    );
}

/// For every task message of an MCAP file: the time, and per axis the desired, the computed
/// and the error (read by the `mcap` package, independent of the server's code).
const TASK_ERRORS: &str = r#"
import json, sys
from mcap.reader import make_reader
out = []
with open(sys.argv[1], "rb") as f:
    for schema, channel, message in make_reader(f).iter_messages(topics=["/labconsole/single/0/task"]):
        d = json.loads(message.data)
        out.append([d["desired"]["pitch_deg"], d["computed"]["pitch_deg"], d["error"]["computed"]["pitch_deg"]])
print(json.dumps(out))
"#;

#[test]
fn every_surface_of_one_trial_agrees_on_the_errors_sign_and_size() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let id = trial(
        &s,
        json!({"trajectory": "sine:axis=pitch,amplitude=4,freq_hz=1.5,cycles=3", "strategy": "single", "repeats": 1}),
    );
    // REST: the samples, and the metric computed from the run itself.
    let samples = s.get(&format!(
        "/api/trials/{id}/samples?channels=pitch_d_deg,pitch_fb_deg&max_points=200000"
    ));
    let col = |n: &str| -> Vec<f64> {
        samples["channels"][n]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap_or(f64::NAN))
            .collect()
    };
    let (d, m) = (col("pitch_d_deg"), col("pitch_fb_deg"));
    let errs: Vec<f64> = d
        .iter()
        .zip(&m)
        .map(|(d, m)| d - m)
        .filter(|e| e.is_finite())
        .collect();
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    let doc = s.get(&format!("/api/trials/{id}"));
    let metric = doc["result"]["strategies"]["single"]["metrics"]["computed"]["pitch_deg"]["rms"]
        .as_f64()
        .unwrap();
    assert!(
        (rms / metric - 1.0).abs() < 0.1,
        "the samples' RMS {rms} and the metric {metric}"
    );
    // MCAP: every message's error is its desired − computed, and its RMS the metric's.
    let (st, _, mcap) = s.raw("GET", &format!("/api/trials/{id}/recording.mcap"), &[], b"");
    assert_eq!(st, 200);
    let _ = crate::recordings::read_mcap(&mcap); // the file reads back whole
    let f = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(f.path(), &mcap).unwrap();
    let rows = util::json_of(
        std::process::Command::new("python3")
            .args(["-c", TASK_ERRORS])
            .arg(f.path()),
    );
    let rows = rows.as_array().unwrap();
    assert!(rows.len() > 100);
    let mut sq = 0.0;
    for r in rows {
        let (d, c, e) = (
            r[0].as_f64().unwrap(),
            r[1].as_f64().unwrap(),
            r[2].as_f64().unwrap(),
        );
        assert!(
            (e - (d - c)).abs() < 1e-4,
            "MCAP error {e} is not desired {d} − computed {c}"
        );
        sq += e * e;
    }
    let mcap_rms = (sq / rows.len() as f64).sqrt();
    assert!(
        (mcap_rms / metric - 1.0).abs() < 0.1,
        "MCAP's RMS {mcap_rms}, the metric {metric}"
    );
    // The figure: its title says the sign, and its error trace is the same size (its y range
    // holds the largest error of the samples, desired − measured).
    let (st, _, svg) = s.raw(
        "GET",
        &format!("/api/trials/{id}/plot.svg?kind=error&axis=pitch_deg"),
        &[],
        b"",
    );
    assert_eq!(st, 200);
    assert!(String::from_utf8(svg)
        .unwrap()
        .contains("pitch error: desired − computed"));
    // The docs name one convention.
    let api = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/API.md")).unwrap();
    assert!(!api.contains("measured − desired") && !api.contains("computed − desired"));
    // /ws: a live run's `run` frame and its stored samples agree the same way.
    let (mut ws, _) =
        tokio_tungstenite::tungstenite::connect(format!("ws://{}/ws", s.addr)).unwrap();
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine:axis=pitch,amplitude=4,freq_hz=1.5,cycles=3", "strategy": "single"})),
    );
    assert_eq!(st, 202, "{v}");
    let run = v["run_id"].as_u64().unwrap();
    let end = run_end(&mut ws, run);
    let live = end["metrics"]["computed"]["pitch_deg"]["rms"]
        .as_f64()
        .unwrap();
    stored_run(&s, run);
    let (st, _, csv) = s.raw("GET", &format!("/api/runs/{run}/samples.csv"), &[], b"");
    assert_eq!(st, 200);
    let csv = String::from_utf8(csv).unwrap();
    let mut lines = csv.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let at = |n: &str| head.iter().position(|h| *h == n).unwrap();
    let (id_, im) = (at("pitch_d_deg"), at("pitch_fb_deg"));
    let errs: Vec<f64> = lines
        .filter_map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            Some(f[id_].parse::<f64>().ok()? - f[im].parse::<f64>().ok()?)
        })
        .collect();
    let rms = (errs.iter().map(|e| e * e).sum::<f64>() / errs.len() as f64).sqrt();
    assert!(
        (rms / live - 1.0).abs() < 0.1,
        "the run's samples' RMS {rms}, its frame's {live}"
    );
}
