//! Races and half-applied changes in the run and gains API, against the real binary: concurrent
//! gain PUTs lose no update, two concurrent run starts cannot both be accepted, the run's
//! strategy goes with its start, and the status forgets a run's trajectory when it ends.

use crate::util;

use serde_json::json;
use std::time::{Duration, Instant};
use util::Server;

/// Regression: `PUT /api/gains` read, changed and wrote back without one lock, so concurrent
/// PUTs of different gains lost updates.
#[test]
fn concurrent_gain_puts_lose_no_update() {
    let s = Server::start("mapaman");
    let changes: Vec<(&str, &str, f64)> = vec![
        ("single", "kp", 71.0),
        ("single", "kd", 0.11),
        ("dual", "kp", 72.0),
        ("dual", "kd", 0.12),
        ("dual", "kpo", 0.61),
        ("dual", "kdo", 0.0013),
        ("double-dual", "kp", 73.0),
        ("double-dual", "kp2", 0.62),
        ("double-dual", "ki_roll", 9.5),
        ("double-dual", "kp_pitch", 0.25),
    ];
    std::thread::scope(|sc| {
        for &(st, g, v) in &changes {
            let s = &s;
            sc.spawn(move || {
                for _ in 0..3 {
                    let (code, doc) = s.call("PUT", "/api/gains", Some(json!({ st: { g: v } })));
                    assert_eq!(code, 200, "{doc}");
                }
            });
        }
    });
    let doc = s.get("/api/gains");
    for (st, g, v) in changes {
        let got = doc["gains"][st][g].as_f64().unwrap();
        assert!((got - v).abs() < 1e-12, "{st}.{g}: {got} != {v}");
    }
}

/// Regression: `POST /api/run` checked idleness on a status snapshot up to 20 ms old, so two
/// concurrent starts were both answered 202.
#[test]
fn two_concurrent_run_starts_cannot_both_be_accepted() {
    let s = Server::start("mapaman");
    for round in 0..3 {
        let codes: Vec<u16> = std::thread::scope(|sc| {
            let hs: Vec<_> = (0..4)
                .map(|_| {
                    let s = &s;
                    sc.spawn(move || {
                        s.call(
                            "POST",
                            "/api/run",
                            Some(json!({"trajectory": "sine:axis=roll_deg,amplitude=1,freq_hz=0.5,cycles=1"})),
                        )
                        .0
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        });
        let accepted = codes.iter().filter(|c| **c == 202).count();
        assert_eq!(accepted, 1, "round {round}: {codes:?}");
        assert!(codes.iter().all(|c| *c == 202 || *c == 409), "{codes:?}");
        let (code, _) = s.call("POST", "/api/run/stop", None);
        assert_eq!(code, 200);
        wait_idle(&s);
    }
}

fn wait_idle(s: &Server) {
    let t0 = Instant::now();
    while s.get("/api/status")["state"] != "idle" {
        assert!(t0.elapsed() < Duration::from_secs(5), "not idle");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The strategy named with a run goes with its start (one command), and the status's
/// trajectory is cleared when the run ends (it stayed set before).
#[test]
fn a_run_carries_its_strategy_and_the_status_forgets_it_when_it_ends() {
    let s = Server::start("rrr3");
    let (code, doc) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "circle:radius_mm=40,speed_mm_s=42", "strategy": "single"})),
    );
    assert_eq!(code, 202, "{doc}");
    let st = s.get("/api/status");
    assert_eq!(st["strategy"], "single", "{st}");
    assert_eq!(
        st["trajectory"], "circle:radius_mm=40,speed_mm_s=42",
        "{st}"
    );
    let (code, _) = s.call("POST", "/api/run/stop", None);
    assert_eq!(code, 200);
    wait_idle(&s);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(s.get("/api/status")["trajectory"], serde_json::Value::Null);
    // A start refused by the control thread (not idle) says why and changes nothing.
    let (code, _) = s.call("POST", "/api/estop", None);
    assert_eq!(code, 200);
    let (code, doc) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "circle:radius_mm=40,speed_mm_s=42", "strategy": "dual"})),
    );
    util::assert_error(code, &doc, 409, "not_idle");
    assert_eq!(s.get("/api/status")["strategy"], "single");
}

/// Regression: sim trials ignored the gains the user tuned live, and a stored trial did not say
/// which gains, plant parameters or version it used.
#[test]
fn a_trial_records_the_gains_plant_and_version_it_used() {
    let s = Server::start("mapaman");
    let (code, _) = s.call("PUT", "/api/gains", Some(json!({"dual": {"kpo": 0.8}})));
    assert_eq!(code, 200);
    let trial = |body: serde_json::Value| {
        let (code, doc) = s.call("POST", "/api/trials", Some(body));
        assert_eq!(code, 202, "{doc}");
        doc["id"].as_i64().unwrap()
    };
    let base = json!({"strategy": "dual", "repeats": 1,
                      "trajectory": "sine:axis=roll_deg,amplitude=2,freq_hz=0.5,cycles=1",
                      "overrides": {"backlash_deg": 1.2}});
    let mut live = base.clone();
    live["gains"] = json!("live");
    let mut defaults = base.clone();
    defaults["gains"] = json!("defaults");
    let mut given = base.clone();
    given["gains"] = json!({"dual": {"kpo": 0.3}});
    let ids = [trial(base), trial(live), trial(defaults), trial(given)];
    let docs: Vec<_> = ids.iter().map(|id| util::wait_trial(&s, *id, 60)).collect();
    let kpo = |d: &serde_json::Value| d["request"]["gains"]["dual"]["kpo"].as_f64().unwrap();
    assert_eq!(kpo(&docs[0]), 0.8, "{}", docs[0]);
    assert_eq!(kpo(&docs[1]), 0.8);
    assert_eq!(kpo(&docs[2]), 0.5);
    assert_eq!(kpo(&docs[3]), 0.3);
    for d in &docs {
        assert_eq!(d["state"], "done", "{d}");
        assert_eq!(d["request"]["plant"]["backlash_deg"], 1.2, "{d}");
        assert!(d["request"]["plant"].as_object().unwrap().len() > 5);
        let v = d["request"]["version"].as_str().unwrap();
        assert!(v.starts_with(env!("CARGO_PKG_VERSION")), "{v}");
    }
    // Different gains, different results.
    assert_ne!(docs[0]["result"], docs[2]["result"]);
    // A value the type takes but the rig does not (a strategy or gain it lacks, a value out of
    // range) is `invalid_gains`; a shape the type does not take, `invalid_body`.
    for (bad, want) in [
        (json!("tuned"), "invalid_body"),
        (json!({"dual": {"kpo": -1}}), "invalid_gains"),
        (json!({"dual": {"kpx": 1}}), "invalid_gains"),
        (json!({"triple": {}}), "invalid_gains"),
        (json!({"dual": {"kpo": "1"}}), "invalid_body"),
        (json!(3), "invalid_body"),
    ] {
        let (code, doc) = s.call(
            "POST",
            "/api/trials",
            Some(json!({"strategy": "dual", "repeats": 1, "gains": bad})),
        );
        util::assert_error(code, &doc, 422, want);
    }
}

/// Regression: a rig trial wrote its gains over the operator's and left them; a strategy change
/// in the middle of a rig trial was accepted.
#[test]
fn a_rig_trial_takes_the_rig_and_gives_it_back() {
    let s = Server::start("rrr3");
    let (code, _) = s.call("PUT", "/api/gains", Some(json!({"dual": {"ki": 12.0}})));
    assert_eq!(code, 200);
    let (code, _) = s.call("PUT", "/api/strategy", Some(json!({"strategy": "single"})));
    assert_eq!(code, 200);
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(
            json!({"on": "rig", "strategy": "dual", "repeats": 1, "gains": "defaults",
                    "trajectory": "sine:axis=x_mm,amplitude=5,freq_hz=1,cycles=1"}),
        ),
    );
    assert_eq!(code, 202, "{doc}");
    let id = doc["id"].as_i64().unwrap();
    // While it runs: no strategy or gain changes.
    let t0 = Instant::now();
    loop {
        let t = s.get(&format!("/api/trials/{id}"));
        if t["state"] == "running" {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(10), "{t}");
        std::thread::sleep(Duration::from_millis(20));
    }
    let (code, doc) = s.call("PUT", "/api/strategy", Some(json!({"strategy": "single"})));
    util::assert_error(code, &doc, 409, "rig_busy");
    let (code, doc) = s.call("PUT", "/api/gains", Some(json!({"dual": {"ki": 5.0}})));
    util::assert_error(code, &doc, 409, "rig_busy");
    let done = util::wait_trial(&s, id, 60);
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["request"]["gains"]["dual"]["ki"], 10.0, "{done}");
    std::thread::sleep(Duration::from_millis(200));
    // The operator's gains and strategy are back.
    assert_eq!(s.get("/api/gains")["gains"]["dual"]["ki"], 12.0);
    assert_eq!(s.get("/api/status")["strategy"], "single");
}

/// Regression: `GET /api/trials` returned the newest 200 with no paging, and nothing could be
/// deleted. A cursor walk through a few hundred trials (300 already in the store, 7 new) sees
/// every trial once, newest first; a finished trial is deleted with its samples.
#[test]
fn trials_are_paged_by_cursor_and_deleted() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("trials.sqlite");
    let mut ids = Vec::new();
    {
        let store = server::store::Store::open(&db).unwrap();
        for k in 0..300 {
            let id = store
                .insert_trial(&json!({"rig": "rrr3", "seed": k}).to_string())
                .unwrap();
            store.finish(id, "{}").unwrap();
            ids.push(id);
        }
    }
    let s = Server::start_with("rrr3", &db, &[]);
    for _ in 0..7 {
        let (code, doc) = s.call(
            "POST",
            "/api/trials",
            Some(json!({"strategy": "single", "repeats": 1,
                        "trajectory": "sine:axis=x_mm,amplitude=2,freq_hz=2,cycles=1"})),
        );
        assert_eq!(code, 202, "{doc}");
        ids.push(doc["id"].as_i64().unwrap());
    }
    for id in &ids {
        util::wait_trial(&s, *id, 60);
    }
    let mut want = ids.clone();
    want.reverse();
    for limit in [3, 50, 200] {
        let mut seen = Vec::new();
        let mut path = format!("/api/trials?limit={limit}");
        loop {
            let page = s.get(&path);
            let rows = page["trials"].as_array().unwrap();
            assert!(rows.len() <= limit);
            seen.extend(rows.iter().map(|r| r["id"].as_i64().unwrap()));
            match page["next"].as_i64() {
                Some(n) => path = format!("/api/trials?limit={limit}&before={n}"),
                None => break,
            }
        }
        assert_eq!(seen, want, "limit {limit}");
    }
    for bad in [
        "/api/trials?limit=0",
        "/api/trials?limit=201",
        "/api/trials?limit=x",
        "/api/trials?page=2",
    ] {
        let (code, doc) = s.call("GET", bad, None);
        assert!(code == 400 || code == 422, "{bad}: {code} {doc}");
        assert!(doc["error"]["code"].is_string(), "{doc}");
    }
    let (code, _) = s.call("DELETE", &format!("/api/trials/{}", ids[0]), None);
    assert_eq!(code, 200);
    let (code, doc) = s.call("GET", &format!("/api/trials/{}", ids[0]), None);
    util::assert_error(code, &doc, 404, "not_found");
    let (code, doc) = s.call("GET", &format!("/api/trials/{}/samples.csv", ids[0]), None);
    assert_eq!(code, 404, "{doc}");
    let (code, doc) = s.call("DELETE", &format!("/api/trials/{}", ids[0]), None);
    util::assert_error(code, &doc, 404, "not_found");
    let (code, doc) = s.call_as("DELETE", &format!("/api/trials/{}", ids[1]), None, None);
    util::assert_error(code, &doc, 401, "unauthorized");
}

/// `labconsole trial --from-trial FILE|URL` re-runs a stored trial's request and reproduces its
/// metrics bit for bit on the simulated plant.
#[test]
fn a_stored_trial_is_reproduced_bit_for_bit_from_its_document() {
    let s = Server::start("mapaman");
    let (code, _) = s.call("PUT", "/api/gains", Some(json!({"dual": {"kpo": 0.7}})));
    assert_eq!(code, 200);
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(
            json!({"strategies": ["single", "dual"], "repeats": 2, "seed": 5,
                    "trajectory": "sine:axis=pitch_deg,amplitude=3,freq_hz=0.5,cycles=1",
                    "overrides": {"backlash_deg": 1.3, "single.kp": 80}}),
        ),
    );
    assert_eq!(code, 202, "{doc}");
    let doc = util::wait_trial(&s, doc["id"].as_i64().unwrap(), 120);
    assert_eq!(doc["state"], "done", "{doc}");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("trial.json");
    std::fs::write(&file, doc.to_string()).unwrap();
    let url = format!("http://{}/api/trials/{}", s.addr, doc["id"]);
    for src in [file.to_str().unwrap(), url.as_str()] {
        let again = util::json_of(
            std::process::Command::new(env!("CARGO_BIN_EXE_labconsole")).args([
                "trial",
                "--from-trial",
                src,
                "--json",
            ]),
        );
        for st in ["single", "dual"] {
            assert_eq!(
                again["strategies"][st]["metrics"], doc["result"]["strategies"][st]["metrics"],
                "{src}: {st}"
            );
        }
    }
    // Bad sources and conflicting options: exit code 2 and a sentence.
    let missing = dir.path().join("none.json");
    let junk = dir.path().join("junk.json");
    std::fs::write(&junk, "{\"request\": {\"rig\": \"mapaman\"}}").unwrap();
    for args in [
        vec!["trial", "--from-trial", missing.to_str().unwrap()],
        vec!["trial", "--from-trial", junk.to_str().unwrap()],
        vec![
            "trial",
            "--from-trial",
            file.to_str().unwrap(),
            "--set",
            "backlash_deg=2",
        ],
    ] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(&args)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        assert!(!out.stderr.is_empty());
    }
}

/// `--from-trial` over HTTP: an unknown trial or a server that is not there is a usage error
/// with a sentence, never a panic.
#[test]
fn a_trial_url_that_fails_exits_2() {
    let s = Server::start("rrr3");
    let bad = [
        format!("http://{}/api/trials/999999", s.addr),
        format!("http://{}/", s.addr),
        "http://127.0.0.1:1/api/trials/1".to_string(),
        "http://no-such-host.invalid/api/trials/1".to_string(),
    ];
    for url in bad {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(["trial", "--from-trial", &url])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{url}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--from-trial"),
            "{url}"
        );
    }
}

/// Queues a trial and waits until it is done.
fn done_trial(s: &Server, body: serde_json::Value) -> serde_json::Value {
    let (code, doc) = s.call("POST", "/api/trials", Some(body));
    assert_eq!(code, 202, "{doc}");
    let t = util::wait_trial(s, doc["id"].as_i64().unwrap(), 60);
    assert_eq!(t["state"], "done", "{t}");
    t
}

/// `"paired": false` gives each strategy its own sensor draws, derived from its place among
/// the rig's strategies: a strategy run alone gets the draws it gets in the comparison, and
/// they differ from the paired ones. The stored request and result say which.
#[test]
fn unpaired_trials_give_each_strategy_its_own_draws() {
    let s = Server::start("rrr3");
    let traj = "sine:axis=x_mm,amplitude=3,freq_hz=1,cycles=1";
    let run = |body: serde_json::Value| done_trial(&s, body);
    let both = run(
        json!({"strategies": ["single", "dual"], "repeats": 2, "paired": false,
                          "trajectory": traj}),
    );
    let alone = run(json!({"strategy": "dual", "repeats": 2, "paired": false, "trajectory": traj}));
    let paired = run(json!({"strategy": "dual", "repeats": 2, "trajectory": traj}));
    assert_eq!(both["request"]["paired"], false);
    assert_eq!(both["result"]["paired"], false);
    assert_eq!(paired["request"]["paired"], true);
    let m = |t: &serde_json::Value| t["result"]["strategies"]["dual"]["metrics"].clone();
    assert_eq!(m(&both), m(&alone));
    assert_ne!(m(&alone), m(&paired));
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"strategy": "dual", "paired": "no"})),
    );
    assert!(code == 400 || code == 422, "{code} {doc}");
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"strategy": "dual", "seed": 9_223_372_036_854_775_808u64})),
    );
    util::assert_error(code, &doc, 422, "invalid_seed");
}

/// `"preset"` in a trial: `paper` (the default) runs on the calibrated plant, `ideal` on the
/// first release's (different metrics), and the stored request records the preset and every
/// plant parameter as used, overrides on top; an unknown preset is 422 `unknown_preset` and a
/// preset on the live rig 422, nothing queued either way.
#[test]
fn trials_take_a_plant_preset() {
    let s = Server::start("rrr3");
    let traj = "sine:axis=x_mm,amplitude=3,freq_hz=1,cycles=1";
    let run = |body: serde_json::Value| done_trial(&s, body);
    let default = run(json!({"strategy": "single", "repeats": 1, "trajectory": traj}));
    assert_eq!(default["request"]["preset"], "paper");
    let ideal = run(
        json!({"strategy": "single", "repeats": 1, "trajectory": traj,
                           "preset": "ideal"}),
    );
    let paper = run(
        json!({"strategy": "single", "repeats": 1, "trajectory": traj,
                           "preset": "paper", "overrides": {"tablet_offset_x_mm": 0.5}}),
    );
    assert_eq!(ideal["request"]["preset"], "ideal");
    assert_eq!(paper["request"]["preset"], "paper");
    assert_eq!(paper["result"]["preset"], "paper");
    let plant = &paper["request"]["plant"];
    let want = controller::presets::preset("paper").unwrap().values;
    for (name, v) in want(controller::rig::RigKind::Rrr3) {
        assert_eq!(plant[*name].as_f64(), Some(*v), "{name}: {plant}");
    }
    assert_eq!(plant["tablet_offset_x_mm"].as_f64(), Some(0.5));
    assert_eq!(
        ideal["request"]["plant"]["tablet_scale"].as_f64(),
        Some(1.0)
    );
    let m = |t: &serde_json::Value| t["result"]["strategies"]["single"]["metrics"].clone();
    assert_ne!(m(&ideal), m(&paper));
    let count = || {
        s.get("/api/trials")["trials"]
            .as_array()
            .map_or(0, Vec::len)
    };
    let before = count();
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"strategy": "single", "preset": "perfect"})),
    );
    util::assert_error(code, &doc, 422, "unknown_preset");
    let (code, doc) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"strategy": "single", "preset": "paper", "on": "rig"})),
    );
    util::assert_error(code, &doc, 422, "invalid_override");
    assert_eq!(count(), before);
}
