//! `POST /api/tunes` on the running console: queued, its progress, the result (gains that
//! improve the held-out truth RMS, never an infeasible candidate), the result applied to the
//! live gains with `PUT /api/gains`, and refusals (422, 404, 401 without the token).

use crate::util;

use serde_json::{json, Value};
use util::{assert_error, Server};

fn wait_tune(s: &Server, id: u64) -> Value {
    for _ in 0..1200 {
        let d = s.get(&format!("/api/tunes/{id}"));
        match d["state"].as_str() {
            Some("done") | Some("failed") => return d,
            _ => std::thread::sleep(std::time::Duration::from_millis(250)),
        }
    }
    panic!("tuning {id} did not finish");
}

#[test]
fn a_tuning_is_queued_run_and_applied_to_the_live_gains() {
    let _guard = util::cpu_hungry();
    let s = Server::start("mapaman");
    let (st, q) = s.call(
        "POST",
        "/api/tunes",
        Some(json!({
            "strategy": "dual",
            "trajectory": "step",
            "robust": "backlash_deg=0.8..1.8",
            "iterations": 4,
            "held_out": 2,
        })),
    );
    assert_eq!(st, 202, "{q}");
    assert_eq!(q["state"], "queued");
    let id = q["id"].as_u64().unwrap();
    let d = wait_tune(&s, id);
    assert_eq!(d["state"], "done", "{d}");
    assert!(d["evaluations"].as_u64().unwrap() >= 4, "{d}");
    let r = &d["result"];
    assert_eq!(r["strategy"], "dual");
    assert!(
        r["after"].as_f64().unwrap() <= r["before"].as_f64().unwrap(),
        "{r}"
    );
    assert!(r["held_out"]["after"].is_number(), "{r}");
    let gains = r["gains"].as_object().unwrap();
    assert!(gains.contains_key("kpo"), "{r}");
    // The proposal is a feasible point of the trace.
    let trace = r["trace"].as_array().unwrap();
    assert!(trace.iter().any(|step| step["infeasible"].is_null()
        && gains.iter().all(|(k, v)| step["gains"][k] == v["tuned"])));
    assert!(s.get("/api/tunes")["tunes"][0]["id"] == id);
    // One click: the tuned gains onto the live rig.
    let apply: serde_json::Map<String, Value> = gains
        .iter()
        .map(|(k, v)| (k.clone(), v["tuned"].clone()))
        .collect();
    let (st, g) = s.call("PUT", "/api/gains", Some(json!({ "dual": apply })));
    assert_eq!(st, 200, "{g}");
    let live = s.get("/api/gains");
    for (k, v) in gains {
        let got = live["gains"]["dual"][k].as_f64().unwrap();
        assert!(
            (got - v["tuned"].as_f64().unwrap()).abs() < 1e-5,
            "{k}: {got}"
        );
    }
}

/// `KEY=MIN..MAX` over every MaPaMan-I float plant parameter.
fn every_parameter() -> String {
    controller::params::PLANT_PARAMS
        .iter()
        .filter(|d| {
            !matches!(
                d.name,
                "mech_seed" | "motor_encoder_on_output" | "physics_hz"
            ) && d.min < d.max
                && d.only
                    .is_none_or(|k| k == controller::rig::RigKind::Mapaman)
        })
        .map(|d| format!("{}={}..{}", d.name, d.min, d.max))
        .collect::<Vec<_>>()
        .join(",")
}

#[test]
fn bad_tunings_are_refused_and_change_nothing() {
    let s = Server::start("mapaman");
    for (body, code) in [
        (
            json!({"strategy": "dual", "robust": "backlash=1..2"}),
            "invalid_tune",
        ),
        (
            json!({"strategy": "triple", "robust": "backlash_deg=1"}),
            "unknown_strategy",
        ),
        (
            json!({"strategy": "dual", "robust": "backlash_deg=1", "iterations": 500}),
            "invalid_tune",
        ),
        (
            json!({"strategy": "dual", "robust": "backlash_deg=1", "gains": ["ki"]}),
            "invalid_tune",
        ),
        (
            json!({"strategy": "dual", "robust": "backlash_deg=1", "objective": "median"}),
            "invalid_tune",
        ),
        // About 77 000 s of simulation: over the budget of a tuning over REST.
        (
            json!({"strategy": "dual", "robust": "backlash_deg=0.5..2,mech_seed=1..3", "iterations": 50}),
            "invalid_tune",
        ),
        // A physics rate the 1 kHz loop does not divide, as a level or in the held-out draws;
        // fractions of a whole-number parameter.
        (
            json!({"strategy": "dual", "robust": "physics_hz=1500"}),
            "invalid_tune",
        ),
        (
            json!({"strategy": "dual", "robust": "physics_hz=1000..3000"}),
            "invalid_tune",
        ),
        (
            json!({"strategy": "dual", "robust": "mech_seed=1.5..2.5"}),
            "invalid_tune",
        ),
        // Every float parameter over its range: millions of variants, counted, not made.
        (
            json!({"strategy": "dual", "robust": every_parameter()}),
            "invalid_tune",
        ),
    ] {
        let (st, b) = s.call("POST", "/api/tunes", Some(body.clone()));
        assert_error(st, &b, 422, code);
        let m = b["error"]["message"].as_str().unwrap();
        assert!(!m.contains("  "), "{m}");
    }
    assert_eq!(s.get("/api/tunes")["tunes"], json!([]));
    let (st, b) = s.call("GET", "/api/tunes/7", None);
    assert_error(st, &b, 404, "not_found");
    let (st, _) = s.call_as(
        "POST",
        "/api/tunes",
        Some(json!({"strategy": "dual", "robust": "backlash_deg=1"})),
        None,
    );
    assert_eq!(st, 401);
}

/// A tuning is stored with the trials: after a restart on the same store the finished one is
/// served as it was, one that was queued or running when the server stopped is `failed` with
/// the reason, new ids continue after the stored ones, and a finished tuning can be deleted
/// (an active one cannot).
#[test]
fn tunings_are_stored_and_survive_a_restart() {
    let _guard = util::cpu_hungry();
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("trials.sqlite");
    let mut s = Server::start_with("mapaman", &db, &[]);
    let body = json!({"strategy": "dual", "trajectory": "step", "robust": "backlash_deg=0.8..1.8",
                      "iterations": 2, "held_out": 1});
    let (st, q) = s.call("POST", "/api/tunes", Some(body.clone()));
    assert_eq!(st, 202, "{q}");
    let done_id = q["id"].as_u64().unwrap();
    let done = wait_tune(&s, done_id);
    assert_eq!(done["state"], "done", "{done}");
    // A long one, stopped by the server's end while it searches or waits.
    let long = json!({"strategy": "dual", "trajectory": "bicycle8", "robust": "backlash_deg=0.5..2",
                      "iterations": 20, "held_out": 3});
    let (st, q) = s.call("POST", "/api/tunes", Some(long));
    assert_eq!(st, 202, "{q}");
    let cut_id = q["id"].as_u64().unwrap();
    // Not deletable while active.
    let (st, b) = s.call("DELETE", &format!("/api/tunes/{cut_id}"), None);
    assert_error(st, &b, 409, "tune_active");
    s.stop();

    let mut s = Server::start_with("mapaman", &db, &[]);
    assert_eq!(s.get(&format!("/api/tunes/{done_id}")), done);
    let cut = s.get(&format!("/api/tunes/{cut_id}"));
    assert_eq!(cut["state"], "failed", "{cut}");
    assert!(
        cut["error"].as_str().unwrap().contains("server stopped"),
        "{cut}"
    );
    let list = s.get("/api/tunes")["tunes"].clone();
    let ids: Vec<u64> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|d| d["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![cut_id, done_id], "newest first: {list}");
    let (st, q) = s.call("POST", "/api/tunes", Some(body));
    assert_eq!(st, 202, "{q}");
    let new_id = q["id"].as_u64().unwrap();
    assert!(new_id > cut_id, "ids continue: {new_id} after {cut_id}");
    wait_tune(&s, new_id);
    // Deleting: the viewer may not, the operator may; then it is gone.
    let path = format!("/api/tunes/{done_id}");
    let (st, _) = s.call_as("DELETE", &path, None, None);
    assert_eq!(st, 401);
    let (st, b) = s.call("DELETE", &path, None);
    assert_eq!((st, &b), (200, &json!({"deleted": done_id})), "{b}");
    let (st, b) = s.call("GET", &path, None);
    assert_error(st, &b, 404, "not_found");
    let (st, b) = s.call("DELETE", &path, None);
    assert_error(st, &b, 404, "not_found");
    s.stop();
}
