//! Races and half-applied changes in the run and gains API, against the real binary: concurrent
//! gain PUTs lose no update, two concurrent run starts cannot both be accepted, the run's
//! strategy goes with its start, and the status forgets a run's trajectory when it ends.

mod util;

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
