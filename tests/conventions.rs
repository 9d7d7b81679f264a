//! One convention on every surface: the error's sign (desired − measured), axes named with
//! their unit or without, one code per meaning (`unknown_strategy`, `unknown_trajectory`,
//! `unknown_preset`, all 422), and a console's trials kept to its rig; against the real binary.

use crate::util::{self, assert_error, Server};
use serde_json::{json, Value};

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
    use tokio_tungstenite::tungstenite::{connect, Message};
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
    let t0 = std::time::Instant::now();
    let end = loop {
        assert!(
            t0.elapsed() < std::time::Duration::from_secs(30),
            "the run never ended"
        );
        if let Ok(Message::Text(t)) = ws.read() {
            let f: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
            if f["type"] == "run" && f["run_id"] == id && f["event"] != "started" {
                break f;
            }
        }
    };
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
