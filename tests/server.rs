//! The real server on port 0, over HTTP and WebSocket: every route's success and failures,
//! access control, telemetry, trials, and persistence across a restart.

use crate::util;

use futures_util::StreamExt;
use serde_json::{json, Value};
use std::time::{Duration, Instant};
use util::{assert_error, wait_trial, Server, TOKEN};

fn wait_state(s: &Server, want: &str) -> Value {
    let t0 = Instant::now();
    loop {
        let st = s.get("/api/status");
        if st["state"] == want {
            return st;
        }
        assert!(t0.elapsed() < Duration::from_secs(20), "still {st}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn reads_describe_the_rig() {
    let s = Server::start("mapaman");
    assert_eq!(s.get("/api/health")["status"], "ok");
    let st = s.get("/api/status");
    assert_eq!(st["rig"], "mapaman");
    assert_eq!(st["plant"], "sim");
    assert_eq!(st["state"], "idle");
    assert_eq!(st["loop"]["rate_hz"], 1000.0);
    assert!(st["loop"]["period_us"]["p50"].is_number());
    let rig = s.get("/api/rig");
    assert_eq!(rig["strategies"], json!(["single", "dual", "double-dual"]));
    assert_eq!(rig["axes"][0]["name"], "roll_deg");
    // The default preset's plant (`paper`), as the simulated rig runs it.
    let backlash = controller::params::PlantParams::for_rig(controller::rig::RigKind::Mapaman)
        .drive
        .backlash
        .to_degrees();
    let shown = rig["plant"]["backlash_deg"]["value"].as_f64().unwrap();
    assert!((shown - backlash).abs() < 1e-6, "{shown} vs {backlash}");
    assert_eq!(controller::presets::DEFAULT_PRESET, "paper");
    assert!((shown - 0.2141).abs() < 1e-9, "{shown}");
    let g = s.get("/api/gains");
    assert_eq!(g["gains"]["dual"]["kpo"], 0.5);
    assert_eq!(g["schema"]["dual"]["kpo"]["max"], 5.0);
    assert_eq!(s.get("/api/strategy")["strategy"], "dual");
    let t = s.get("/api/trajectories");
    assert!(t["trajectories"]
        .as_array()
        .unwrap()
        .iter()
        .any(|x| x["name"] == "bicycle8"));
    let b = s.get("/api/trajectories/bicycle8");
    assert_eq!(b["duration_s"], 126.0);
    assert!(b["preview"]["roll_deg"].as_array().unwrap().len() <= 1001);
    let doc = s.get("/api/openapi.json");
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    for p in [
        "/api/gains",
        "/api/trials",
        "/api/trials/{id}/samples.csv",
        "/api/estop",
    ] {
        assert!(
            doc["paths"][p].is_object(),
            "{p} missing from the OpenAPI document"
        );
    }
    let (st, h, body) = s.raw("GET", "/metrics", &[], b"");
    assert_eq!(st, 200);
    assert!(h
        .iter()
        .any(|(k, v)| k == "content-type" && v.starts_with("application/openmetrics-text")));
    let text = String::from_utf8_lossy(&body);
    assert!(text.contains("\nlabconsole_loop_ticks_total "), "{text}");
    assert!(
        text.contains("# TYPE labconsole_loop_ticks counter\n"),
        "{text}"
    );
    assert!(
        text.contains("labconsole_loop_period_us{quantile=\"0.99\"} "),
        "{text}"
    );
    assert!(
        text.contains("labconsole_trials_total{outcome=\"done\"} "),
        "{text}"
    );
    assert!(text.ends_with("# EOF\n"), "{text}");
    assert!(
        text.contains(
            "labconsole_http_requests_total{method=\"GET\",route=\"/api/rig\",status=\"200\"} 1"
        ),
        "{text}"
    );
    let (st, _, page) = s.raw("GET", "/", &[], b"");
    assert_eq!(st, 200);
    assert!(String::from_utf8_lossy(&page).contains("data-testid"));
    let (st, v) = s.call("GET", "/api/nope", None);
    assert_error(st, &v, 404, "not_found");
}

#[test]
fn bad_requests_get_4xx_and_change_nothing() {
    let s = Server::start("mapaman");
    let before = s.get("/api/gains");
    // Out of range, unknown gain, unknown strategy, non-numbers, non-finite literals.
    for body in [
        json!({"dual": {"kpo": 99}}),
        json!({"dual": {"kpo": -1}}),
        json!({"dual": {"warp": 1}}),
        json!({"hexapod": {"kp": 1}}),
        json!({"dual": {"kpo": 0.7}, "single": {"kp": 1e9}}),
    ] {
        let (st, v) = s.call("PUT", "/api/gains", Some(body.clone()));
        assert!(st == 422, "{body}: {st} {v}");
        assert!(v["error"]["message"].as_str().is_some());
    }
    assert_eq!(
        s.get("/api/gains"),
        before,
        "a refused request changed the gains"
    );
    let auth = format!("Bearer {TOKEN}");
    let h = [
        ("Authorization", auth.as_str()),
        ("Content-Type", "application/json"),
    ];
    for (body, want, code) in [
        (&b"{\"dual\": {\"kpo\": NaN}}"[..], 400, "bad_request"),
        (b"{\"dual\": {\"kpo\": 1e999}}", 400, "bad_request"),
        (b"{not json", 400, "bad_request"),
        (b"[1,2]", 422, "invalid_body"),
    ] {
        let (st, _, b) = s.raw("PUT", "/api/gains", &h, body);
        let v: Value = serde_json::from_slice(&b).unwrap();
        assert_error(st, &v, want, code);
    }
    // Wrong content type, unknown fields, oversize bodies.
    let (st, _, b) = s.raw(
        "PUT",
        "/api/strategy",
        &[("Authorization", &auth), ("Content-Type", "text/plain")],
        b"{\"strategy\":\"dual\"}",
    );
    assert_error(
        st,
        &serde_json::from_slice(&b).unwrap(),
        415,
        "unsupported_media_type",
    );
    let (st, v) = s.call(
        "PUT",
        "/api/strategy",
        Some(json!({"strategy": "dual", "extra": 1})),
    );
    assert_error(st, &v, 422, "invalid_body");
    let (st, v) = s.call("PUT", "/api/strategy", Some(json!({"strategy": "triple"})));
    assert_error(st, &v, 422, "unknown_strategy");
    let big = format!("{{\"name\":\"big\",\"csv\":\"{}\"}}", "x".repeat(2 << 20));
    let (st, _, b) = s.raw("POST", "/api/trajectories", &h, big.as_bytes());
    assert_error(
        st,
        &serde_json::from_slice(&b).unwrap(),
        413,
        "body_too_large",
    );
    // Trajectories: unreachable (names the time and the axis), bad CSV rows, built-in names.
    let (st, v) = s.call(
        "POST",
        "/api/trajectories",
        Some(
            json!({"name": "wide", "spec": {"kind": "sine", "axis": "pitch_deg", "amplitude": 30}}),
        ),
    );
    assert_error(st, &v, 422, "unreachable_trajectory");
    let m = v["error"]["message"].as_str().unwrap();
    assert!(m.contains("t = ") && m.contains("pitch_deg"), "{m}");
    let (st, v) = s.call("POST", "/api/trajectories", Some(json!({"name": "rows", "csv": "t_s,roll_deg,pitch_deg,heave_mm\n0,0,0,220\n0.5,1,x,220\n"})));
    assert_error(st, &v, 422, "invalid_csv");
    assert!(
        v["error"]["message"].as_str().unwrap().contains("line 3"),
        "{v}"
    );
    let (st, v) = s.call(
        "POST",
        "/api/trajectories",
        Some(json!({"name": "sine", "spec": {"kind": "sine"}})),
    );
    assert_error(st, &v, 409, "builtin");
    let (st, v) = s.call(
        "POST",
        "/api/trajectories",
        Some(json!({"name": "a b", "spec": {"kind": "sine"}})),
    );
    assert_error(st, &v, 422, "invalid_name");
    let (st, v) = s.call("GET", "/api/trajectories/circle", None);
    assert_eq!(st, 422, "{v}");
    let (st, v) = s.call("DELETE", "/api/trajectories/bicycle8", None);
    assert_error(st, &v, 409, "builtin");
    let (st, v) = s.call("DELETE", "/api/trajectories/nothing", None);
    assert_error(st, &v, 404, "not_found");
    // Trials: bounds.
    for body in [
        json!({"repeats": 0}),
        json!({"repeats": 101}),
        json!({"strategy": "triple"}),
        json!({"on": "moon"}),
        json!({"overrides": {"backlash_deg": -1}}),
        json!({"overrides": {"backlash_deg": 1}, "on": "rig"}),
        json!({"trajectory": "sine:axis=roll_deg,amplitude=90"}),
        json!({"sample_hz": 0}),
    ] {
        let (st, v) = s.call("POST", "/api/trials", Some(body.clone()));
        assert_eq!(st, 422, "{body}: {v}");
    }
    assert_eq!(s.get("/api/trials")["trials"], json!([]));
    // Run controls out of place.
    let (st, v) = s.call("POST", "/api/run/stop", None);
    assert_error(st, &v, 409, "not_running");
    let (st, v) = s.call("POST", "/api/reset", None);
    assert_error(st, &v, 409, "not_stopped");
    let (st, v) = s.call("POST", "/api/run", Some(json!({"trajectory": "nowhere"})));
    assert!(st == 404 || st == 422, "{st} {v}");
    assert_eq!(s.get("/api/status")["state"], "idle");
}

#[test]
fn mutations_need_the_token_but_estop_does_not() {
    let s = Server::start("rrr3");
    let (st, v) = s.call_as(
        "PUT",
        "/api/strategy",
        Some(json!({"strategy": "single"})),
        None,
    );
    assert_error(st, &v, 401, "unauthorized");
    let (st, v) = s.call_as(
        "PUT",
        "/api/strategy",
        Some(json!({"strategy": "single"})),
        Some("wrong"),
    );
    assert_error(st, &v, 401, "unauthorized");
    let (st, v) = s.call_as(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "sine"})),
        None,
    );
    assert_error(st, &v, 401, "unauthorized");
    assert_eq!(s.get("/api/strategy")["strategy"], "dual");
    // Viewers may stop the rig; only the operator may reset it.
    let (st, v) = s.call_as("POST", "/api/estop", None, None);
    assert_eq!(st, 200, "{v}");
    wait_state(&s, "estop");
    let (st, v) = s.call_as("POST", "/api/reset", None, None);
    assert_error(st, &v, 401, "unauthorized");
    let (st, v) = s.call("POST", "/api/reset", None);
    assert_error(st, &v, 409, "estop_pending");
    let seq = s.get("/api/status")["estop_seq"].clone();
    let (st, _) = s.call("POST", "/api/reset", Some(json!({"estop_seq": seq})));
    assert_eq!(st, 200);
    wait_state(&s, "idle");
    // A foreign browser origin is refused.
    let (st, _, b) = s.raw(
        "GET",
        "/api/status",
        &[("Origin", "http://evil.example")],
        b"",
    );
    assert_error(
        st,
        &serde_json::from_slice(&b).unwrap(),
        403,
        "forbidden_origin",
    );
    let same = format!("http://{}", s.addr);
    let (st, _, _) = s.raw("GET", "/api/status", &[("Origin", &same)], b"");
    assert_eq!(st, 200);
}

#[test]
fn a_live_run_with_strategy_switch_pause_and_stop() {
    let s = Server::start("mapaman");
    let (st, v) = s.call("POST", "/api/run", Some(json!({"trajectory": "sine:axis=roll_deg,amplitude=5,freq_hz=0.5,cycles=10", "strategy": "single"})));
    assert_eq!(st, 202, "{v}");
    let st = wait_state(&s, "running");
    assert_eq!(
        st["trajectory"],
        "sine:axis=roll_deg,amplitude=5,freq_hz=0.5,cycles=10"
    );
    let (code, v) = s.call("POST", "/api/run", Some(json!({"trajectory": "sine"})));
    assert_error(code, &v, 409, "not_idle");
    let (code, _) = s.call(
        "PUT",
        "/api/strategy",
        Some(json!({"strategy": "double-dual"})),
    );
    assert_eq!(code, 200);
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(s.get("/api/status")["strategy"], "double-dual");
    let (code, _) = s.call(
        "PUT",
        "/api/gains",
        Some(json!({"double-dual": {"ki_roll": 5}})),
    );
    assert_eq!(code, 200);
    assert_eq!(s.get("/api/gains")["gains"]["double-dual"]["ki_roll"], 5.0);
    let (code, _) = s.call("POST", "/api/run/pause", None);
    assert_eq!(code, 200);
    wait_state(&s, "paused");
    let (code, _) = s.call("POST", "/api/run/resume", None);
    assert_eq!(code, 200);
    wait_state(&s, "running");
    let (code, _) = s.call("POST", "/api/run/stop", None);
    assert_eq!(code, 200);
    wait_state(&s, "idle");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_hello_telemetry_events_and_origin() {
    let _guard = util::timing_bound();
    let s = Server::start("rrr3");
    let url = format!("ws://{}/ws", s.addr);
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let next = |m: tokio_tungstenite::tungstenite::Message| -> Value {
        // Pings and pongs are not JSON; they read as null here.
        serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null)
    };
    let hello = next(ws.next().await.unwrap().unwrap());
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["rig"], "rrr3");
    assert_eq!(hello["rate_hz"], 1000.0);
    let names: Vec<&str> = hello["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    for c in ["x_d_mm", "x_tab_mm", "x_true_mm", "j1_motor_deg", "u3_v"] {
        assert!(names.contains(&c), "{c} missing: {names:?}");
    }
    // Telemetry: consecutive seq, every sample at the loop rate. The rate is timed from the
    // first batch on, without its samples: that batch may carry what the hub held since the
    // client connected, which made a short window read 1,470 samples/s on a loaded machine.
    let mut seqs = Vec::new();
    let mut samples = 0;
    let mut t0 = None;
    while seqs.len() < 40 {
        let f = next(ws.next().await.unwrap().unwrap());
        if f["type"] == "telemetry" {
            seqs.push(f["seq"].as_u64().unwrap());
            let n = f["t_s"].as_array().unwrap().len();
            assert_eq!(f["channels"]["x_d_mm"].as_array().unwrap().len(), n);
            if t0.is_some() {
                samples += n;
            } else {
                t0 = Some(Instant::now());
            }
        }
    }
    let wall = t0.unwrap().elapsed().as_secs_f64();
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "{seqs:?}");
    }
    let rate = samples as f64 / wall;
    assert!(
        rate > 700.0 && rate < 1400.0,
        "{samples} samples in {wall} s"
    );
    // Events arrive as their own frames.
    let (code, _) = tokio::task::block_in_place(|| {
        s.call("PUT", "/api/strategy", Some(json!({"strategy": "single"})))
    });
    assert_eq!(code, 200);
    let mut saw = false;
    for _ in 0..200 {
        let f = next(ws.next().await.unwrap().unwrap());
        if f["type"] == "strategy" {
            assert_eq!(f["strategy"], "single");
            saw = true;
            break;
        }
    }
    assert!(saw, "no strategy event");
    // A foreign origin may not open the socket.
    let mut req = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
        url.as_str(),
    )
    .unwrap();
    req.headers_mut()
        .insert("Origin", "http://evil.example".parse().unwrap());
    assert!(tokio_tungstenite::connect_async(req).await.is_err());
}

type Ws = tokio_tungstenite::WebSocketStream<tokio::net::TcpStream>;

/// A MaPaMan server that keeps a client whose sends block (for 60 s, not the default 5 s after
/// which a stalled client is closed, tests/security.rs), and a client on a small receive
/// buffer, so that a client that stops reading soon falls behind.
async fn slow_reader() -> (Server, tempfile::TempDir, Ws) {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--ws-send-timeout-s", "60"],
    );
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(s.addr.parse().unwrap()).await.unwrap();
    let url = format!("ws://{}/ws", s.addr);
    let (ws, _) = tokio_tungstenite::client_async(url, stream).await.unwrap();
    (s, dir, ws)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_stops_reading_is_told_it_lagged() {
    // It bounds the loop's overruns: never beside a CPU-hungry test.
    let _guard = util::timing_bound();
    let (s, _dir, mut ws) = slow_reader().await;
    // Read nothing for a while: the server's queue for this client overflows.
    tokio::time::sleep(Duration::from_secs(8)).await;
    let mut lagged = None;
    for _ in 0..2000 {
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .unwrap()
            .unwrap()
            .unwrap();
        let f: Value = serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
        if f["type"] == "lagged" {
            lagged = Some(f["missed"].as_u64().unwrap());
            break;
        }
    }
    assert!(lagged.is_some_and(|n| n > 0), "never told it lagged");
    // The control loop did not notice: a loop held up by the stalled client would overrun on
    // most ticks. The bound is 5 %, not less: this binary's other timing-bound tests run their
    // own servers beside it, each with a real-time control thread, on the same two cores
    // (full suites saw 43 overruns in 7964 ticks with no slow client involved, and 157 in
    // 7828 and 160 in 7871 with one, each time from preemptions of a few milliseconds).
    let st = tokio::task::block_in_place(|| s.get("/api/status"));
    let l = &st["loop"];
    assert!(
        l["overruns"].as_u64().unwrap() * 20 <= l["ticks"].as_u64().unwrap(),
        "{l}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_lagging_client_loses_batches_but_keeps_every_event_in_order() {
    let (s, _dir, mut ws) = slow_reader().await;
    // Stop reading; let the socket fill, then change the gains 30 times (each change is one
    // `gains` event, of the strategy that changed, with its values; none is the default 0.5),
    // and stay stalled while telemetry flows on: far more batches than a client's queue holds.
    tokio::time::sleep(Duration::from_secs(1)).await;
    let want: Vec<f64> = (1..=30).map(|i| 0.5 + 0.01 * f64::from(i)).collect();
    for kpo in &want {
        let (code, v) = tokio::task::block_in_place(|| {
            s.call("PUT", "/api/gains", Some(json!({"dual": {"kpo": kpo}})))
        });
        assert_eq!(code, 200, "{v}");
    }
    tokio::time::sleep(Duration::from_secs(7)).await;
    let (mut got, mut missed, mut seqs) = (Vec::new(), 0, Vec::new());
    let t0 = Instant::now();
    while got.len() < want.len() || seqs.len() < 3 {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "events so far {got:?} of {want:?}; lagged {missed}"
        );
        let m = tokio::time::timeout(Duration::from_secs(5), ws.next())
            .await
            .expect("a frame within 5 s")
            .expect("the socket is open")
            .unwrap();
        let f: Value = serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
        match f["type"].as_str() {
            Some("gains") if f["strategy"] == "dual" => {
                got.push(f["gains"]["kpo"].as_f64().unwrap());
            }
            Some("lagged") => {
                missed += f["missed"].as_u64().unwrap();
                seqs.clear();
            }
            Some("telemetry") if missed > 0 => seqs.push(f["seq"].as_u64().unwrap()),
            _ => {}
        }
    }
    let close = |a: &[f64], b: &[f64]| {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9)
    };
    assert!(close(&got, &want), "events lost or out of order: {got:?}");
    assert!(missed > 0, "never told it lagged");
    for w in seqs.windows(2) {
        assert_eq!(w[1], w[0] + 1, "batches after the lag: {seqs:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_more_than_its_event_queue_behind_is_closed_with_the_reason() {
    let (s, _dir, mut ws) = slow_reader().await;
    // Long enough for the socket's buffers to fill and the client's send to block.
    tokio::time::sleep(Duration::from_secs(8)).await;
    // 300 changes of `dual`: 300 gains events, far over the queue of 256.
    for i in 0..300 {
        let kpo = 0.5 + 0.001 * f64::from(i + 1);
        let (code, v) = tokio::task::block_in_place(|| {
            s.call("PUT", "/api/gains", Some(json!({"dual": {"kpo": kpo}})))
        });
        assert_eq!(code, 200, "{v}");
        if i % 40 == 39 {
            // Stay under the rate limit of 100 changes a second.
            tokio::time::sleep(Duration::from_millis(500)).await;
        }
    }
    let t0 = Instant::now();
    let mut n = std::collections::BTreeMap::new();
    let close = loop {
        assert!(t0.elapsed() < Duration::from_secs(30), "never closed {n:?}");
        match tokio::time::timeout(Duration::from_secs(5), ws.next()).await {
            Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Close(c)))) => break c,
            Ok(Some(Ok(m))) => {
                let f: Value =
                    serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
                *n.entry(f["type"].as_str().unwrap_or("?").to_string())
                    .or_insert(0) += 1;
            }
            other => panic!("no close frame: {other:?}"),
        }
    };
    let c = close.expect("a close frame with a reason");
    assert_eq!(u16::from(c.code), 1008, "{c:?}");
    assert!(c.reason.contains("events behind"), "{c:?}");
    let (_, _, m) = tokio::task::block_in_place(|| s.raw("GET", "/metrics", &[], b""));
    let m = String::from_utf8_lossy(&m);
    assert!(m.contains("labconsole_ws_event_overflows_total 1"), "{m}");
}

#[test]
fn trials_queue_run_store_metrics_and_samples() {
    let s = Server::start("rrr3");
    let (st, v) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"trajectory": "circle:radius_mm=40,speed_mm_s=42", "repeats": 2, "seed": 3})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    let t = wait_trial(&s, id, 120);
    assert_eq!(t["state"], "done", "{t}");
    let r = &t["result"];
    assert_eq!(r["rig"], "rrr3");
    assert_eq!(r["repeats"], 2);
    let single = r["strategies"]["single"]["metrics"]["tablet"]["path_mm"]["rms"]
        .as_f64()
        .unwrap();
    let dual = r["strategies"]["dual"]["metrics"]["tablet"]["path_mm"]["rms"]
        .as_f64()
        .unwrap();
    assert!(dual < 0.3 * single, "{single} {dual}");
    assert!(
        r["strategies"]["dual"]["improvement_pct"]["tablet"]["path_mm"]["rms"]
            .as_f64()
            .unwrap()
            > 70.0
    );
    let (st, h, csv) = s.raw("GET", &format!("/api/trials/{id}/samples.csv"), &[], b"");
    assert_eq!(st, 200);
    assert!(h
        .iter()
        .any(|(k, v)| k == "content-type" && v.starts_with("text/csv")));
    let csv = String::from_utf8(csv).unwrap();
    let mut lines = csv.lines();
    assert!(lines
        .next()
        .unwrap()
        .starts_with("strategy,repeat,t_s,x_d_mm"));
    let rows: Vec<&str> = lines.collect();
    // 2 strategies x 2 repeats x ~10.98 s at 100 Hz.
    assert!(rows.len() > 4 * 1000, "{} rows", rows.len());
    assert!(rows.iter().any(|r| r.starts_with("dual,1,")));
    let list = s.get("/api/trials");
    assert_eq!(list["trials"][0]["id"], id);
    let (st, v) = s.call("GET", "/api/trials/9999", None);
    assert_error(st, &v, 404, "not_found");
}

#[test]
fn uploads_and_trials_survive_a_restart_and_unfinished_trials_are_aborted() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("keep.sqlite");
    let done_id;
    let running_id;
    {
        let s = Server::start_with("mapaman", &db, &[]);
        let (st, v) = s.call("POST", "/api/trajectories", Some(json!({"name": "gentle", "spec": {"kind": "sine", "axis": "roll_deg", "amplitude": 3, "freq_hz": 0.5, "cycles": 2}})));
        assert_eq!(st, 201, "{v}");
        let csv = "t_s,roll_deg,pitch_deg,heave_mm\n0,0,0,220\n1,2,1,221\n2,0,0,220\n";
        let (st, _, b) = s.raw(
            "POST",
            "/api/trajectories?name=mine",
            &[
                ("Authorization", &format!("Bearer {TOKEN}")),
                ("Content-Type", "text/csv"),
            ],
            csv.as_bytes(),
        );
        assert_eq!(st, 201, "{}", String::from_utf8_lossy(&b));
        let (st, v) = s.call(
            "POST",
            "/api/trials",
            Some(json!({"trajectory": "gentle", "strategy": "dual", "repeats": 1})),
        );
        assert_eq!(st, 202, "{v}");
        done_id = v["id"].as_i64().unwrap();
        assert_eq!(wait_trial(&s, done_id, 60)["state"], "done");
        // A long trial, killed while it runs.
        let (_, v) = s.call(
            "POST",
            "/api/trials",
            Some(json!({"trajectory": "bicycle8", "repeats": 20})),
        );
        running_id = v["id"].as_i64().unwrap();
        let t0 = Instant::now();
        while s.get(&format!("/api/trials/{running_id}"))["state"] != "running" {
            assert!(t0.elapsed() < Duration::from_secs(20));
            std::thread::sleep(Duration::from_millis(20));
        }
        let mut s = s;
        let _ = s.child.kill();
        let _ = s.child.wait();
    }
    let s = Server::start_with("mapaman", &db, &[]);
    let names: Vec<String> = s.get("/api/trajectories")["trajectories"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap().to_string())
        .collect();
    assert!(
        names.contains(&"gentle".to_string()) && names.contains(&"mine".to_string()),
        "{names:?}"
    );
    let t = s.get(&format!("/api/trials/{done_id}"));
    assert_eq!(t["state"], "done");
    assert!(
        t["result"]["strategies"]["dual"]["metrics"]["computed"]["roll_deg"]["rms"].is_number()
    );
    let (_, _, csv) = s.raw(
        "GET",
        &format!("/api/trials/{done_id}/samples.csv"),
        &[],
        b"",
    );
    assert!(String::from_utf8_lossy(&csv).lines().count() > 300);
    let t = s.get(&format!("/api/trials/{running_id}"));
    assert_eq!(t["state"], "aborted", "{t}");
    let (st, _) = s.call("DELETE", "/api/trajectories/gentle", None);
    assert_eq!(st, 204);
}

#[test]
fn a_trial_on_the_live_rig_runs_in_real_time_repeat_after_repeat() {
    let _guard = util::timing_bound();
    let s = Server::start("rrr3");
    let t0 = Instant::now();
    let (st, v) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"trajectory": "sine:axis=x_mm,amplitude=5,freq_hz=1,cycles=1", "repeats": 2, "on": "rig"})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    // While it runs, the rig is busy: a live run is refused.
    std::thread::sleep(Duration::from_millis(300));
    let (code, v) = s.call("POST", "/api/run", Some(json!({"trajectory": "sine"})));
    assert_eq!(code, 409, "{v}");
    let t = wait_trial(&s, id, 120);
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(t["state"], "done", "{t}");
    // Two strategies x two repeats of a 1 s trajectory, in real time.
    assert!(wall >= 4.0, "{wall} s is faster than real time");
    let r = &t["result"];
    assert_eq!(r["on"], "rig");
    for st in ["single", "dual"] {
        let rms = r["strategies"][st]["metrics"]["tablet"]["path_mm"]["rms"]
            .as_f64()
            .unwrap();
        assert!(rms > 0.0 && rms < 5.0, "{st}: {rms}");
    }
    let (_, _, csv) = s.raw("GET", &format!("/api/trials/{id}/samples.csv"), &[], b"");
    let csv = String::from_utf8(csv).unwrap();
    assert!(
        csv.lines().any(|l| l.starts_with("dual,1,")),
        "no second dual repeat"
    );
    assert_eq!(s.get("/api/status")["state"], "idle");
}

#[test]
fn options_come_from_a_config_file_and_the_command_line_wins() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("console.toml");
    std::fs::write(
        &cfg,
        format!(
            "rig = \"rrr3\"\nrate-hz = 500\ndb = \"{}\"\n",
            dir.path().join("c.sqlite").display()
        ),
    )
    .unwrap();
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--rate-hz",
            "1000",
            "--config",
        ])
        .arg(&cfg)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    std::io::BufRead::read_line(
        &mut std::io::BufReader::new(child.stdout.take().unwrap()),
        &mut line,
    )
    .unwrap();
    let s = Server {
        child,
        addr: line.split("http://").nth(1).unwrap().trim().to_string(),
        db: dir.path().join("c.sqlite"),
        _dir: None,
    };
    let st = s.get("/api/status");
    assert_eq!(st["rig"], "rrr3", "from the file");
    assert_eq!(st["loop"]["rate_hz"], 1000.0, "the command line wins");
    assert_eq!(st["auth_required"], false);
    assert!(s.db.exists(), "the store from the file");
}
