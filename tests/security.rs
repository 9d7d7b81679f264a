//! The network hardening against the real server on port 0: REST never reads files, DNS
//! rebinding (Host and Origin), slow and stalled clients, connection and WebSocket caps, heavy
//! trajectory builds off the async workers, the operator token, security headers, the error
//! shape of 404/405, the mutation rate limit and bounded metric labels (TLS: tests/tls.rs).

use crate::util;

use futures_util::StreamExt;
use serde_json::{json, Value};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use util::{assert_error, parse_response, Server, TOKEN};

/// A request to `addr` with a raw head (the Host header is the caller's).
fn send(addr: &str, req: &str) -> (u16, Vec<(String, String)>, Value) {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    s.write_all(req.as_bytes()).unwrap();
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).unwrap();
    let (st, h, b) = parse_response(&buf);
    (st, h, serde_json::from_slice(&b).unwrap_or(Value::Null))
}

fn header<'a>(h: &'a [(String, String)], name: &str) -> Option<&'a str> {
    h.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
}

/// p99 of the latencies, ms.
fn p99(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() as f64 * 0.99).ceil() as usize).clamp(1, v.len()) - 1]
}

/// Probes `GET /api/health` every 10 ms until `stop`; returns the latencies in ms.
fn probe_health(
    addr: String,
    stop: Arc<AtomicBool>,
    count: Arc<AtomicUsize>,
) -> std::thread::JoinHandle<Vec<f64>> {
    std::thread::spawn(move || {
        let mut lat = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            let t0 = Instant::now();
            let req =
                format!("GET /api/health HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
            let (st, _, _) = send(&addr, &req);
            assert_eq!(st, 200);
            lat.push(t0.elapsed().as_secs_f64() * 1e3);
            count.fetch_add(1, Ordering::Relaxed);
            std::thread::sleep(Duration::from_millis(10));
        }
        lat
    })
}

fn ws_clients(s: &Server) -> u64 {
    let (_, _, body) = s.raw("GET", "/metrics", &[], b"");
    let text = String::from_utf8_lossy(&body).to_string();
    text.lines()
        .find_map(|l| l.strip_prefix("labconsole_ws_clients "))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no ws gauge in {text}"))
}

fn percent_encode(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.' {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

#[test]
fn rest_never_reads_a_file_in_any_spelling() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("pipe");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let secret = dir.path().join("secret.csv");
    std::fs::write(&secret, "SECRET-FIRST-LINE\n0,0,0,220\n").unwrap();
    let s = Server::start_with("mapaman", &dir.path().join("db.sqlite"), &[]);
    let fifo = fifo.to_str().unwrap().to_string();
    let secret = secret.to_str().unwrap().to_string();
    let paths = [
        fifo.as_str(),
        "/proc/self/environ",
        "/proc/self/cmdline",
        secret.as_str(),
    ];
    let check = |what: &str, st: u16, v: &Value, took: Duration| {
        assert_error(st, v, 422, "file_not_allowed");
        let text = v.to_string();
        for leak in [TOKEN, "SECRET", "RUST_LOG", "--bind", "127.0.0.1:0"] {
            assert!(
                !text.contains(leak),
                "{what}: the answer quotes `{leak}`: {text}"
            );
        }
        assert!(took < Duration::from_secs(2), "{what} took {took:?}");
    };
    for p in paths {
        let spellings = [
            format!("file:{p}"),
            format!("FILE:{p}"),
            format!(" file :{p}"),
            format!("File\t: {p}"),
            format!("fIlE :{p}"),
        ];
        for sp in &spellings {
            // The path parameter, percent-encoded in full and with only the spaces encoded.
            for path in [
                format!("/api/trajectories/{}", percent_encode(sp)),
                format!(
                    "/api/trajectories/{}",
                    sp.replace(' ', "%20")
                        .replace('\t', "%09")
                        .replace('/', "%2F")
                ),
            ] {
                let t0 = Instant::now();
                let (st, v) = s.call("GET", &path, None);
                check(&path, st, &v, t0.elapsed());
            }
            for (route, body) in [
                ("/api/run", json!({"trajectory": sp})),
                ("/api/trials", json!({"trajectory": sp, "repeats": 1})),
            ] {
                let t0 = Instant::now();
                let (st, v) = s.call("POST", route, Some(body.clone()));
                check(&format!("{route} {body}"), st, &v, t0.elapsed());
            }
        }
        for kind in ["file", "FILE", " File "] {
            let obj = json!({"kind": kind, "path": p});
            for (route, body) in [
                ("/api/trajectories", json!({"name": "leak", "spec": obj})),
                ("/api/run", json!({"trajectory": obj})),
                ("/api/trials", json!({"trajectory": obj, "repeats": 1})),
            ] {
                let t0 = Instant::now();
                let (st, v) = s.call("POST", route, Some(body.clone()));
                check(&format!("{route} {body}"), st, &v, t0.elapsed());
            }
        }
    }
    // Nothing was queued, stored or started; the server still answers.
    assert_eq!(s.get("/api/trials")["trials"], json!([]));
    assert_eq!(s.get("/api/status")["state"], "idle");
    assert!(!s.get("/api/trajectories").to_string().contains("\"leak\""));
    // The object form of a spec is accepted where a trajectory is named.
    let (st, v) = s.call(
        "POST",
        "/api/run",
        Some(json!({"trajectory": {"kind": "step", "amplitude": 2}})),
    );
    assert_eq!(st, 202, "{v}");
}

#[test]
fn the_host_must_be_ours_and_the_origin_too() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--allow-host", "demo.example"],
    );
    let port = s.addr.rsplit(':').next().unwrap().to_string();
    let get = |host: &str, extra: &str| {
        send(
            &s.addr,
            &format!(
                "GET /api/status HTTP/1.1\r\nHost: {host}\r\n{extra}Connection: close\r\n\r\n"
            ),
        )
    };
    for host in [
        s.addr.clone(),
        format!("localhost:{port}"),
        "localhost".into(),
        "LocalHost:1".into(),
        format!("[::1]:{port}"),
        "127.0.0.1".into(),
        "demo.example".into(),
        "demo.example:443".into(),
    ] {
        let (st, _, v) = get(&host, "");
        assert_eq!(st, 200, "Host: {host}: {v}");
    }
    // A rebinding page: its name resolves to us, but it is not one of ours.
    for host in [
        "evil.example",
        "evil.example:8080",
        "127.0.0.1.evil.example",
        "demo.example.evil",
    ] {
        let (st, _, v) = get(host, &format!("Origin: http://{host}\r\n"));
        assert_error(st, &v, 421, "unknown_host");
    }
    let (st, _, v) = send(
        &s.addr,
        "GET /api/status HTTP/1.1\r\nConnection: close\r\n\r\n",
    );
    assert_error(st, &v, 400, "bad_request");
    // The origin is compared with our names, never with the client's Host.
    for origin in [
        "http://evil.example".to_string(),
        format!("http://evil.example:{port}"),
        "http://localhost:1".to_string(),
        "null".to_string(),
    ] {
        let (st, _, v) = get(&s.addr, &format!("Origin: {origin}\r\n"));
        assert_error(st, &v, 403, "forbidden_origin");
    }
    for origin in [
        format!("http://localhost:{port}"),
        format!("http://{}", s.addr),
    ] {
        let (st, h, v) = get(&s.addr, &format!("Origin: {origin}\r\n"));
        assert_eq!(st, 200, "{origin}: {v}");
        assert_eq!(
            header(&h, "access-control-allow-origin"),
            Some(origin.as_str())
        );
    }
}

/// Sends a request head a byte every 100 ms; returns how long the server kept the connection.
fn slowloris(addr: &str, give_up: Duration) -> Duration {
    let mut c = TcpStream::connect(addr).unwrap();
    let t0 = Instant::now();
    let head = format!("GET /api/health HTTP/1.1\r\nHost: {addr}\r\nX-Slow: ");
    c.write_all(head.as_bytes()).unwrap();
    c.set_read_timeout(Some(Duration::from_millis(100)))
        .unwrap();
    let mut buf = [0u8; 512];
    while t0.elapsed() < give_up {
        match c.read(&mut buf) {
            Ok(0) => return t0.elapsed(),
            Ok(_) => {} // a 408 or similar before the close
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
            Err(_) => return t0.elapsed(),
        }
        if c.write_all(b"a").is_err() {
            return t0.elapsed();
        }
    }
    t0.elapsed()
}

#[test]
fn slow_headers_are_cut_off() {
    let _guard = util::timing_bound();
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--header-read-timeout-s", "1"],
    );
    let kept = slowloris(&s.addr, Duration::from_secs(6));
    assert!(
        kept >= Duration::from_millis(900) && kept < Duration::from_secs(3),
        "a slow head kept its connection for {kept:?}"
    );
    // A connection that sends nothing at all is closed too.
    let mut c = TcpStream::connect(&s.addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(6))).unwrap();
    let t0 = Instant::now();
    let mut buf = Vec::new();
    let _ = c.read_to_end(&mut buf);
    assert!(t0.elapsed() < Duration::from_secs(3), "{:?}", t0.elapsed());
    // An idle keep-alive connection is closed too, once its answer is out.
    let mut c = TcpStream::connect(&s.addr).unwrap();
    c.set_read_timeout(Some(Duration::from_secs(6))).unwrap();
    c.write_all(format!("GET /api/health HTTP/1.1\r\nHost: {}\r\n\r\n", s.addr).as_bytes())
        .unwrap();
    let mut buf = [0u8; 4096];
    let n = c.read(&mut buf).unwrap();
    assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
    let t0 = Instant::now();
    let mut rest = Vec::new();
    let _ = c.read_to_end(&mut rest);
    assert!(
        t0.elapsed() < Duration::from_secs(3),
        "an idle keep-alive stayed {:?}",
        t0.elapsed()
    );
    // A normal request still works.
    assert_eq!(s.get("/api/health")["status"], "ok");
}

#[test]
fn network_options_come_from_the_config_file_too() {
    let dir = tempfile::tempdir().unwrap();
    let token = dir.path().join("token");
    std::fs::write(&token, "from-the-file\n").unwrap();
    let cfg = dir.path().join("console.toml");
    std::fs::write(
        &cfg,
        format!(
            "allow-host = [\"demo.example\"]\nmutation-rate-limit = 3\nmax-ws-clients = 1\noperator-token-file = {:?}\n",
            token.to_str().unwrap()
        ),
    )
    .unwrap();
    let s = Server::start_args(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--config", cfg.to_str().unwrap()],
    );
    let (st, _, v) = send(
        &s.addr,
        "GET /api/status HTTP/1.1\r\nHost: demo.example\r\nConnection: close\r\n\r\n",
    );
    assert_eq!(st, 200, "{v}");
    let put = || {
        s.raw(
            "PUT",
            "/api/strategy",
            &[
                ("Authorization", "Bearer from-the-file"),
                ("Content-Type", "application/json"),
            ],
            b"{\"strategy\":\"dual\"}",
        )
        .0
    };
    let codes: Vec<u16> = (0..10).map(|_| put()).collect();
    assert_eq!(&codes[..3], &[200, 200, 200], "{codes:?}");
    assert!(codes[3..].contains(&429), "{codes:?}");
    let url = format!("ws://{}/ws", s.addr);
    let _one = tokio_tungstenite::tungstenite::connect(&url).unwrap();
    match tokio_tungstenite::tungstenite::connect(&url) {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 503),
        other => panic!(
            "a second WebSocket with max-ws-clients = 1: {:?}",
            other.map(|_| ())
        ),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_websocket_reader_is_closed_and_others_keep_receiving() {
    let _guard = util::timing_bound();
    let s = Server::start("mapaman");
    // The default header timeout (10 s), checked meanwhile.
    let addr = s.addr.clone();
    let slow = std::thread::spawn(move || slowloris(&addr, Duration::from_secs(16)));
    let url = format!("ws://{}/ws", s.addr);
    let (mut good, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(s.addr.parse().unwrap()).await.unwrap();
    let (_stalled, _) = tokio_tungstenite::client_async(&url, stream).await.unwrap();
    // Both clients counted by the server first (its count follows the upgrade, a moment after
    // the client sees the handshake); only then can a count of one mean "closed".
    let t_reg = Instant::now();
    while tokio::task::block_in_place(|| ws_clients(&s)) < 2 {
        assert!(
            t_reg.elapsed() < Duration::from_secs(5),
            "the clients were never counted"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    let t0 = Instant::now();
    let mut closed_after = None;
    let mut last_seq = 0;
    let mut batches = 0;
    while t0.elapsed() < Duration::from_secs(25) {
        let m = tokio::time::timeout(Duration::from_secs(2), good.next())
            .await
            .expect("the reading client keeps receiving")
            .unwrap()
            .unwrap();
        let f: Value = serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
        if f["type"] == "telemetry" {
            let seq = f["seq"].as_u64().unwrap();
            assert!(seq > last_seq);
            last_seq = seq;
            batches += 1;
        }
        if closed_after.is_none() && batches % 10 == 0 {
            let n = tokio::task::block_in_place(|| ws_clients(&s));
            if n == 1 {
                closed_after = Some(t0.elapsed());
            }
        }
        if closed_after.is_some_and(|c| t0.elapsed() > c + Duration::from_secs(1)) {
            break;
        }
    }
    let closed_after = closed_after.expect("the stalled client was never closed");
    // Its sends block once its buffers are full, then 5 s later it is closed.
    assert!(
        closed_after > Duration::from_secs(5) && closed_after < Duration::from_secs(20),
        "closed after {closed_after:?}"
    );
    assert!(batches > 100, "{batches} batches");
    let kept = slow.join().unwrap();
    assert!(
        kept >= Duration::from_millis(9500) && kept < Duration::from_secs(13),
        "a slow head kept its connection for {kept:?} (limit 10 s)"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn websocket_clients_are_capped_and_health_stays_fast() {
    let _guard = util::timing_bound();
    let dir = tempfile::tempdir().unwrap();
    // Every client here is 127.0.0.1: the per-address cap (64 by default) is not what this
    // measures, and 32 handshakes at once plus the probe sit close to it.
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &[
            "--max-ws-clients",
            "256",
            "--max-connections-per-address",
            "1024",
        ],
    );
    let stop = Arc::new(AtomicBool::new(false));
    let probes = Arc::new(AtomicUsize::new(0));
    let probe = probe_health(s.addr.clone(), stop.clone(), probes.clone());
    let url = format!("ws://{}/ws", s.addr);
    let gate = Arc::new(tokio::sync::Semaphore::new(32));
    let done = Arc::new(tokio::sync::Notify::new());
    let mut tasks = tokio::task::JoinSet::new();
    for _ in 0..1000 {
        let (url, gate, done) = (url.clone(), gate.clone(), done.clone());
        tasks.spawn(async move {
            let permit = gate.acquire_owned().await.unwrap();
            match tokio_tungstenite::connect_async(&url).await {
                Ok((mut ws, _)) => {
                    drop(permit);
                    // Keep it open and read, until the test is done.
                    let wait = done.notified();
                    tokio::pin!(wait);
                    loop {
                        tokio::select! {
                            _ = &mut wait => break,
                            m = ws.next() => if m.is_none() { break },
                        }
                    }
                    Ok(())
                }
                Err(tokio_tungstenite::tungstenite::Error::Http(r)) => {
                    let body: Value = serde_json::from_slice(r.body().as_deref().unwrap_or(b""))
                        .unwrap_or(Value::Null);
                    Err((r.status().as_u16(), body))
                }
                Err(e) => panic!("{e}"),
            }
        });
        // Count how many are open: once every attempt has been answered, stop.
    }
    let t0 = Instant::now();
    let mut refused = Vec::new();
    while refused.len() < 744 && t0.elapsed() < Duration::from_secs(40) {
        match tokio::time::timeout(Duration::from_secs(1), tasks.join_next()).await {
            Ok(Some(r)) => refused.push(r.unwrap().unwrap_err()),
            Ok(None) => break,
            Err(_) => {}
        }
    }
    assert_eq!(refused.len(), 744, "refused upgrades");
    for (st, body) in &refused {
        assert_error(*st, body, 503, "too_many_clients");
    }
    assert_eq!(tokio::task::block_in_place(|| ws_clients(&s)), 256);
    // /api/health keeps answering while the 256 clients take telemetry (and long enough for
    // the p99 of at least 100 probes not to be their maximum).
    let hold = Instant::now();
    while probes.load(Ordering::Relaxed) < 150 && hold.elapsed() < Duration::from_secs(15) {
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    done.notify_waiters();
    while tasks.join_next().await.is_some() {}
    stop.store(true, Ordering::Relaxed);
    let lat = probe.join().unwrap();
    assert!(lat.len() >= 100, "{} probes", lat.len());
    let n = lat.len();
    let p = p99(lat);
    eprintln!("1000 upgrades: /api/health p99 {p:.1} ms over {n} probes");
    assert!(
        p < 100.0,
        "GET /api/health p99 {p:.1} ms under 1000 upgrades"
    );
    // The slots come back.
    let t0 = Instant::now();
    while tokio::task::block_in_place(|| ws_clients(&s)) > 0 {
        assert!(t0.elapsed() < Duration::from_secs(10));
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(tokio_tungstenite::connect_async(&url).await.is_ok());
}

#[test]
fn connections_are_capped() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--max-connections", "4"],
    );
    let idle: Vec<TcpStream> = (0..4)
        .map(|_| TcpStream::connect(&s.addr).unwrap())
        .collect();
    std::thread::sleep(Duration::from_millis(200));
    let (st, _, v) = send(
        &s.addr,
        &format!(
            "GET /api/health HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
            s.addr
        ),
    );
    assert_error(st, &v, 503, "too_many_connections");
    drop(idle);
    let t0 = Instant::now();
    loop {
        let (st, _, _) = send(
            &s.addr,
            &format!(
                "GET /api/health HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n",
                s.addr
            ),
        );
        if st == 200 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(5),
            "the slots never came back"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn heavy_builds_run_off_the_async_workers_and_are_cached() {
    let _guard = util::cpu_hungry();
    const SEEDS: [u32; 6] = [4, 5, 7, 8, 10, 11];
    let s = Server::start("mapaman");
    let stop = Arc::new(AtomicBool::new(false));
    let probes = Arc::new(AtomicUsize::new(0));
    let probe = probe_health(s.addr.clone(), stop.clone(), probes.clone());
    std::thread::sleep(Duration::from_millis(200));
    let t0 = Instant::now();
    let answers: Vec<(u16, Value, Duration)> = std::thread::scope(|sc| {
        // Six 30-minute rides (seeds whose rides pass the plan checks: some long rides carry a
        // disturbance too sharp for the following-error estimate and are refused with 422).
        let hs: Vec<_> = SEEDS
            .into_iter()
            .map(|k| {
                let s = &s;
                sc.spawn(move || {
                    let t = Instant::now();
                    let (st, v) = s.call(
                        "GET",
                        &format!("/api/trajectories/bicycle8:duration_s=1800,seed={k}"),
                        None,
                    );
                    (st, v, t.elapsed())
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let heavy = t0.elapsed();
    stop.store(true, Ordering::Relaxed);
    let lat = probe.join().unwrap();
    let mut built = 0;
    for (st, v, _) in &answers {
        if *st == 200 {
            assert_eq!(v["duration_s"], 1800.0, "{v}");
            built += 1;
        } else {
            assert_error(*st, v, 429, "busy");
        }
    }
    assert!(built >= 1, "{answers:?}");
    let p = p99(lat.clone());
    assert!(
        p < 100.0,
        "GET /api/health p99 {p:.1} ms during six heavy builds ({} probes over {heavy:?})",
        lat.len()
    );
    // The last spec built, again in another spelling, comes from the cache (which holds one
    // plan this long).
    let (k, (_, _, took)) = answers
        .iter()
        .enumerate()
        .filter(|(_, (st, _, _))| *st == 200)
        .max_by_key(|(_, (_, _, took))| *took)
        .unwrap();
    let t = Instant::now();
    let (st, v) = s.call(
        "GET",
        &format!(
            "/api/trajectories/bicycle8:%20seed={},%20duration_s=1800",
            SEEDS[k]
        ),
        None,
    );
    let cached = t.elapsed();
    assert_eq!(st, 200, "{v}");
    eprintln!(
        "six heavy builds: {heavy:?}; /api/health p99 {p:.1} ms over {} probes; cached answer {cached:?}",
        lat.len()
    );
    assert!(
        cached * 4 < *took,
        "the cached answer took {cached:?}, the build {took:?}"
    );
}

#[test]
fn the_operator_token_from_a_file_any_case_any_length() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("token");
    std::fs::write(&file, "  file-secret-token  \nsecond line\n").unwrap();
    let s = Server::start_args(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--operator-token-file", file.to_str().unwrap()],
    );
    let cmdline = std::fs::read(format!("/proc/{}/cmdline", s.child.id())).unwrap();
    assert!(!String::from_utf8_lossy(&cmdline).contains("file-secret-token"));
    let put = |auth: &str| {
        let (st, _, b) = s.raw(
            "PUT",
            "/api/strategy",
            &[
                ("Authorization", auth),
                ("Content-Type", "application/json"),
            ],
            b"{\"strategy\":\"dual\"}",
        );
        (
            st,
            serde_json::from_slice::<Value>(&b).unwrap_or(Value::Null),
        )
    };
    for ok in [
        "Bearer file-secret-token",
        "bearer file-secret-token",
        "BEARER file-secret-token",
        "Bearer   file-secret-token ",
    ] {
        assert_eq!(put(ok).0, 200, "{ok}");
    }
    for bad in [
        "Bearer file-secret-toke",
        "Bearer file-secret-token-and-more",
        "Bearer ",
        "Bearer",
        "Basic file-secret-token",
        "file-secret-token",
        "Bearer  FILE-SECRET-TOKEN",
    ] {
        let (st, v) = put(bad);
        assert_error(st, &v, 401, "unauthorized");
    }
    // An empty or unreadable token file is a usage error.
    let empty = dir.path().join("empty");
    std::fs::write(&empty, "  \n").unwrap();
    for f in [empty.clone(), dir.path().join("missing")] {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_labconsole"))
            .args(["serve", "--bind", "127.0.0.1:0", "--operator-token-file"])
            .arg(&f)
            .arg("--db")
            .arg(dir.path().join("x.sqlite"))
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{f:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--operator-token-file"), "{err}");
    }
}

#[test]
fn responses_carry_security_headers_and_the_error_shape() {
    let s = Server::start("mapaman");
    for (method, path) in [
        ("GET", "/"),
        ("GET", "/app.js"),
        ("GET", "/api/health"),
        ("GET", "/api/nope"),
        ("PUT", "/api/gains"),
        ("DELETE", "/api/health"),
    ] {
        let (_, h, _) = s.raw(method, path, &[], b"");
        assert_eq!(
            header(&h, "x-content-type-options"),
            Some("nosniff"),
            "{path}"
        );
        assert_eq!(header(&h, "x-frame-options"), Some("DENY"), "{path}");
        let csp = header(&h, "content-security-policy").unwrap_or_else(|| panic!("{path}: no CSP"));
        for part in [
            "default-src 'self'",
            "frame-ancestors 'none'",
            "connect-src 'self'",
        ] {
            assert!(csp.contains(part), "{path}: {csp}");
        }
        assert!(
            !csp.contains("unsafe-inline") && !csp.contains('*'),
            "{csp}"
        );
    }
    // A wrong method on a known path, and unknown paths with any method.
    for (method, path) in [
        ("DELETE", "/api/health"),
        ("PATCH", "/api/gains"),
        ("GET", "/api/run"),
        ("PUT", "/api/trials/1"),
    ] {
        let (st, v) = s.call(method, path, None);
        assert_error(st, &v, 405, "method_not_allowed");
    }
    for (method, path) in [("GET", "/api/nope"), ("POST", "/nope"), ("DELETE", "/x/y")] {
        let (st, v) = s.call(method, path, None);
        assert_error(st, &v, 404, "not_found");
    }
}

#[test]
fn mutations_are_rate_limited_per_client() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start_with(
        "mapaman",
        &dir.path().join("db.sqlite"),
        &["--mutation-rate-limit", "5"],
    );
    let mut limited = None;
    for _ in 0..20 {
        let (st, h, b) = s.raw(
            "PUT",
            "/api/strategy",
            &[
                ("Authorization", &format!("Bearer {TOKEN}")),
                ("Content-Type", "application/json"),
            ],
            b"{\"strategy\":\"dual\"}",
        );
        if st == 429 {
            limited = Some((h, serde_json::from_slice::<Value>(&b).unwrap()));
            break;
        }
        assert_eq!(st, 200);
    }
    let (h, v) = limited.expect("20 quick mutations were never limited at 5/s");
    assert_error(429, &v, 429, "rate_limited");
    let after: u64 = header(&h, "retry-after").unwrap().parse().unwrap();
    assert!((1..=2).contains(&after), "Retry-After: {after}");
    // Reads are not limited, nor is the e-stop.
    for _ in 0..20 {
        assert_eq!(s.call("GET", "/api/status", None).0, 200);
    }
    assert_eq!(s.call_as("POST", "/api/estop", None, None).0, 200);
    // After the wait, mutations go through again.
    std::thread::sleep(Duration::from_secs(after));
    let seq = s.get("/api/status")["estop_seq"].clone();
    let (st, v) = s.call("POST", "/api/reset", Some(json!({"estop_seq": seq})));
    assert_eq!(st, 200, "{v}");
}

#[test]
fn metric_labels_stay_bounded() {
    let s = Server::start("mapaman");
    for (i, m) in ["FOO", "BREW", "PROPFIND", "X-Y-Z"].iter().enumerate() {
        let (st, _, _) = s.raw(m, &format!("/unknown-{i}"), &[], b"");
        assert!(st >= 400, "{m}: {st}");
        let (st, _, _) = s.raw(m, "/api/health", &[], b"");
        assert!(st >= 400, "{m}: {st}");
    }
    let (_, _, body) = s.raw("GET", "/metrics", &[], b"");
    let text = String::from_utf8_lossy(&body).to_string();
    for absent in ["FOO", "BREW", "PROPFIND", "X-Y-Z", "unknown-"] {
        assert!(!text.contains(absent), "{absent} in\n{text}");
    }
    assert!(text.contains("method=\"other\""), "{text}");
}
