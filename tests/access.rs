//! The access findings of a shared lab's security review, each reproduced against the real
//! binary: the Foxglove endpoint on the network with no token, IP-literal origins, an empty or
//! malformed token, per-address connection caps with the e-stop's own path, a client that
//! reads nothing, anonymous previews against an operator's run, secrets in config errors, the
//! Foxglove endpoint's headers and URL, and a TLS key that never ends (the sweep's quoted
//! `sh` line: tests/sweep.rs).

use crate::util::{self, assert_error, parse_response, Server, TOKEN};
use serde_json::{json, Value};
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn labconsole() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

/// `serve` with these options, expected to refuse them: its exit code and stderr.
fn refused(args: &[&str], env: &[(&str, &str)]) -> (Option<i32>, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut c = labconsole();
    c.arg("serve")
        .args(args)
        .arg("--db")
        .arg(dir.path().join("x.sqlite"));
    for (k, v) in env {
        c.env(k, v);
    }
    let mut child = c
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            let mut err = String::new();
            child
                .stderr
                .take()
                .unwrap()
                .read_to_string(&mut err)
                .unwrap();
            return (st.code(), err);
        }
        if t0.elapsed() > Duration::from_secs(10) {
            let _ = child.kill();
            panic!("serve {args:?} did not refuse within 10 s: it started or hung");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn empty_spaced_or_short_tokens_are_refused_at_start() {
    // An unset variable in a unit or compose file: LABCONSOLE_OPERATOR_TOKEN= (was: no token at all).
    let (code, err) = refused(
        &["--bind", "127.0.0.1:0", "--foxglove", "off"],
        &[("LABCONSOLE_OPERATOR_TOKEN", "")],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("empty"), "{err}");
    let (code, err) = refused(
        &[
            "--bind",
            "127.0.0.1:0",
            "--operator-token",
            " padded-token ",
        ],
        &[],
    );
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("white space"), "{err}");
    let (code, err) = refused(&["--bind", "0.0.0.0:0", "--operator-token", "short"], &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("16"), "{err}");
}

#[test]
fn a_config_error_never_prints_the_token() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("console.toml");
    std::fs::write(&cfg, "operator-token = \"s3cret-value-abcdefgh\" junk\n").unwrap();
    let (code, err) = refused(&["--config", cfg.to_str().unwrap()], &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("line 1"), "{err}");
    assert!(!err.contains("s3cret"), "the token leaked: {err}");
    std::fs::write(&cfg, "operator-token = 12345678901234567\n").unwrap();
    let (code, err) = refused(&["--config", cfg.to_str().unwrap()], &[]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        !err.contains("12345678901234567"),
        "the token leaked: {err}"
    );
}

#[test]
fn a_tls_key_that_never_ends_is_refused_quickly() {
    let dir = tempfile::tempdir().unwrap();
    let cert = dir.path().join("cert.pem");
    std::fs::write(&cert, "not a certificate").unwrap();
    for key in ["/dev/zero", "/dev/null"] {
        let (code, err) = refused(
            &[
                "--tls-cert",
                "/dev/zero",
                "--tls-key",
                key,
                "--bind",
                "127.0.0.1:0",
            ],
            &[],
        );
        assert_eq!(code, Some(2), "{err}");
        assert!(err.contains("not a regular file"), "{err}");
    }
}

/// A console that prints its generated token: (server, token).
fn public(args: &[&str]) -> (Server, String) {
    let dir = tempfile::tempdir().unwrap();
    let mut child = labconsole()
        .args(["serve", "--rig", "mapaman", "--db"])
        .arg(dir.path().join("db.sqlite"))
        .args(args)
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = BufReader::new(child.stdout.take().unwrap());
    let (mut first, mut second) = (String::new(), String::new());
    out.read_line(&mut first).unwrap();
    out.read_line(&mut second).unwrap();
    let port = first.trim().rsplit(':').next().unwrap().to_string();
    let token = second
        .trim()
        .rsplit(' ')
        .next()
        .filter(|_| second.contains("operator token"))
        .unwrap_or_else(|| panic!("no generated token in `{second}`"))
        .to_string();
    let s = Server {
        child,
        addr: format!("127.0.0.1:{port}"),
        db: dir.path().join("db.sqlite"),
        _dir: Some(dir),
    };
    (s, token)
}

#[test]
fn a_foxglove_endpoint_on_the_network_gets_a_token_and_anonymous_sets_are_refused() {
    // `--bind 127.0.0.1 --foxglove 0.0.0.0:PORT`: the console is reachable, so it has a token.
    let (s, token) = public(&["--bind", "127.0.0.1:0", "--foxglove", "0.0.0.0:0"]);
    assert_eq!(token.len(), 32);
    // Its URL names the host this request named, never 0.0.0.0.
    let url = s.call_as("GET", "/api/status", None, None).1["foxglove"]
        .as_str()
        .unwrap()
        .to_string();
    assert!(url.starts_with("ws://127.0.0.1:"), "{url}");
    // REST without the token changes nothing.
    let (st, v) = s.call_as(
        "PUT",
        "/api/gains",
        Some(json!({"dual": {"kpo": 0.7}})),
        None,
    );
    assert_error(st, &v, 401, "unauthorized");
    // A Foxglove set without a credential is refused; with the token in the URL, taken.
    let before = s.call_as("GET", "/api/gains", None, None).1["gains"]["dual"]["kpo"].clone();
    let out = fox_set(&url, "dual.kpo", 0.71);
    assert_eq!(out, before, "an anonymous Foxglove client set a gain");
    let out = fox_set(&format!("{url}/?token={token}"), "dual.kpo", 0.71);
    assert_eq!(out, json!(0.71));
    // The endpoint's answers carry the console's security headers.
    let fox = url.trim_start_matches("ws://").to_string();
    let mut c = TcpStream::connect(&fox).unwrap();
    c.write_all(
        format!("GET /nothing HTTP/1.1\r\nHost: {fox}\r\nConnection: close\r\n\r\n").as_bytes(),
    )
    .unwrap();
    let mut buf = Vec::new();
    c.read_to_end(&mut buf).unwrap();
    let (st, h, _) = parse_response(&buf);
    assert_eq!(st, 404);
    for name in [
        "x-content-type-options",
        "x-frame-options",
        "content-security-policy",
    ] {
        assert!(h.iter().any(|(k, _)| k == name), "no {name}: {h:?}");
    }
}

/// Sets a Foxglove parameter over the protocol (tungstenite), returns its value afterwards as
/// the server answers it.
fn fox_set(url: &str, name: &str, value: f64) -> Value {
    use tokio_tungstenite::tungstenite::{client::IntoClientRequest, connect, Message};
    let mut req = url.into_client_request().unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut ws, _) = connect(req).unwrap();
    let set =
        json!({"op": "setParameters", "id": "t", "parameters": [{"name": name, "value": value}]});
    ws.send(Message::text(set.to_string())).unwrap();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) {
        if let Ok(Message::Text(t)) = ws.read() {
            let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
            if v["op"] == "parameterValues" && v["id"] == "t" {
                return v["parameters"][0]["value"].clone();
            }
        }
    }
    panic!("no parameterValues answer");
}

#[test]
fn a_foxglove_client_holds_one_subscription_per_channel() {
    use tokio_tungstenite::tungstenite::{client::IntoClientRequest, connect, Message};
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_args(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--foxglove", "127.0.0.1:0"],
    );
    let url = s.get("/api/status")["foxglove"]
        .as_str()
        .unwrap()
        .to_string();
    let mut req = url.into_client_request().unwrap();
    req.headers_mut().insert(
        "Sec-WebSocket-Protocol",
        "foxglove.websocket.v1".parse().unwrap(),
    );
    let (mut ws, _) = connect(req).unwrap();
    // 64 subscriptions to one channel (was: 64 copies of every message).
    let subs: Vec<Value> = (1..=64)
        .map(|id| json!({"id": id, "channelId": 1}))
        .collect();
    ws.send(Message::text(
        json!({"op": "subscribe", "subscriptions": subs}).to_string(),
    ))
    .unwrap();
    let (mut refused, mut by_sub) = (0, std::collections::BTreeSet::new());
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(3) {
        match ws.read().unwrap() {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(t.as_str()).unwrap_or(Value::Null);
                if v["op"] == "status"
                    && v["message"]
                        .as_str()
                        .unwrap_or("")
                        .contains("already subscribed")
                {
                    refused += 1;
                }
            }
            // A message's subscription id: bytes 1..5, little-endian.
            Message::Binary(b) if b.len() > 5 && b[0] == 1 => {
                by_sub.insert(u32::from_le_bytes([b[1], b[2], b[3], b[4]]));
            }
            _ => {}
        }
    }
    assert_eq!(refused, 63, "every subscription but the first refused");
    assert_eq!(
        by_sub,
        std::collections::BTreeSet::from([1]),
        "messages only on the one kept"
    );
}

#[test]
fn an_ip_origin_must_be_the_address_the_request_reached() {
    let (s, _) = public(&["--bind", "0.0.0.0:0", "--foxglove", "off"]);
    let port = s.addr.rsplit(':').next().unwrap();
    let get = |origin: &str| {
        let (st, _, b) = s.raw("GET", "/api/status", &[("Origin", origin)], b"");
        (
            st,
            serde_json::from_slice::<Value>(&b).unwrap_or(Value::Null),
        )
    };
    // Another machine's page at our port, sending to us (was: let in).
    let (st, v) = get(&format!("http://10.9.8.7:{port}"));
    assert_error(st, &v, 403, "forbidden_origin");
    // Our own page, as reached.
    assert_eq!(get(&format!("http://127.0.0.1:{port}")).0, 200);
}

#[test]
fn one_address_cannot_take_every_connection_and_the_estop_keeps_a_path() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &[
            "--max-connections",
            "6",
            "--max-connections-per-address",
            "3",
        ],
    );
    let idle: Vec<TcpStream> = (0..3)
        .map(|_| TcpStream::connect(&s.addr).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    let (st, _, b) = s.raw("GET", "/api/health", &[], b"");
    let v: Value = serde_json::from_slice(&b).unwrap_or(Value::Null);
    assert_error(st, &v, 503, "too_many_connections");
    // Every slot taken, the e-stop still gets through (was: 503).
    let (st, _, b) = s.raw("POST", "/api/estop", &[], b"");
    assert_eq!(st, 200, "{}", String::from_utf8_lossy(&b));
    assert_eq!(
        serde_json::from_slice::<Value>(&b).unwrap()["state"],
        "estop"
    );
    // ... and only the e-stop.
    let (st, _, _) = s.raw("PUT", "/api/strategy", &[], b"");
    assert_eq!(st, 503);
    drop(idle);
}

#[test]
fn a_client_that_reads_nothing_is_cut_off() {
    let _t = util::timing_bound();
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        // The deadline is never shorter than a WebSocket send's: both at 1 s.
        &["--write-stall-timeout-s", "1", "--ws-send-timeout-s", "1"],
    );
    // A trial's samples, a big answer nobody reads: the server's send blocks, then the
    // connection is closed.
    let (st, v) = s.call(
        "POST",
        "/api/trials",
        Some(json!({"trajectory": "sine:axis=roll_deg,amplitude=5,cycles=8", "strategy": "single", "repeats": 1})),
    );
    assert_eq!(st, 202, "{v}");
    let id = v["id"].as_i64().unwrap();
    util::wait_trial(&s, id, 120);
    let path = format!("/api/trials/{id}/samples.csv");
    let sock = socket2::Socket::new(socket2::Domain::IPV4, socket2::Type::STREAM, None).unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let addr: std::net::SocketAddr = s.addr.parse().unwrap();
    sock.connect(&addr.into()).unwrap();
    let mut c: TcpStream = sock.into();
    write!(
        c,
        "GET {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
        s.addr
    )
    .unwrap();
    std::thread::sleep(Duration::from_secs(4));
    c.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    let mut got = Vec::new();
    let _ = c.read_to_end(&mut got);
    let (st, _, whole) = s.raw("GET", &path, &[], b"");
    assert_eq!(st, 200);
    assert!(
        got.len() < whole.len(),
        "the stalled client got the whole answer ({} bytes): it was never cut off",
        got.len()
    );
}

#[test]
fn anonymous_previews_cannot_starve_an_operators_run() {
    let _h = util::cpu_hungry();
    let dir = tempfile::tempdir().unwrap();
    let s = std::sync::Arc::new(Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &[],
    ));
    let viewers: Vec<_> = (0..10)
        .map(|k| {
            let s = s.clone();
            std::thread::spawn(move || {
                let path = format!("/api/trajectories/bicycle8:duration_s={}", 3000 + k);
                s.call_as("GET", &path, None, None).0
            })
        })
        .collect();
    std::thread::sleep(Duration::from_millis(100));
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": "bicycle8:duration_s=30"})),
    );
    assert_eq!(
        st, 202,
        "the operator's run was refused while viewers previewed: {v}"
    );
    let codes: Vec<u16> = viewers.into_iter().map(|t| t.join().unwrap()).collect();
    assert!(codes.contains(&429), "no preview was held back: {codes:?}");
    assert_eq!(s.call("POST", "/api/run/stop", None).0, 200);
    let _ = TOKEN;
}
