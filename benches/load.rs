//! Load benchmark of the server while a live run is going: REST latency under a steady request
//! rate, WebSocket batches per second per client with many clients, and the control loop's
//! overruns meanwhile, beside a bare loop measured in the same run (a thread doing nothing but
//! `clock_nanosleep` at the same rate and priority: the floor this machine allows). Everything
//! on loopback, bounded in count and time.
//!
//! Half the WebSocket clients take the full stream, the other half subscribe as the dashboard
//! does ([`DASHBOARD`]); each counts its telemetry bytes, and one of each kind also counts what
//! the same frames would be as permessage-deflate (a DEFLATE stream with context takeover,
//! sync-flushed per message) and as a binary frame (f64 times, f32 values).
//!
//! `cargo bench --bench load` (env `LOAD_CLIENTS` = 100, `LOAD_SECONDS` = 10, `LOAD_RPS` = 200).
//!
//! The lecture hall: `LOAD_HALL=1 LOAD_CLIENTS=1000 cargo bench --bench load` — every viewer
//! subscribes as the dashboard does, and the REST probe is `GET /api/health` (every tenth
//! request a gains change, as an operator tuning in front of the hall). 1000 viewers need some
//! 2100 descriptors in this one process: the bench raises its soft limit to the hard one.

mod common;

use common::env;
use futures_util::StreamExt;
use serde_json::Value;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The dashboard's subscription on MaPaMan-I (`web/scopes.js`: the plotted axes, desired and
/// measured, and the voltages, at 200 samples/s: two per pixel of a 10 s window 1000 px wide).
const DASHBOARD: &str = r#"{"type":"subscribe","channels":["roll_d_deg","pitch_d_deg","heave_d_mm","roll_fb_deg","pitch_fb_deg","heave_fb_mm","u1_v","u2_v","u3_v"],"max_rate_hz":200}"#;

/// What one kind of viewer received: telemetry bytes as sent, as permessage-deflate would send
/// them, and as a binary frame would (8 bytes a time, 4 a value).
#[derive(Default)]
struct Sizes {
    text: AtomicU64,
    deflate: AtomicU64,
    binary: AtomicU64,
}

/// The size of a telemetry frame as binary: 8 bytes per time, 4 per channel value, 16 of header.
fn binary_size(v: &Value) -> u64 {
    let n = v["t_s"].as_array().map_or(0, Vec::len) as u64;
    let cols = v["channels"].as_object().map_or(0, |c| c.len()) as u64;
    16 + 8 * n + 4 * n * cols
}

/// A request with the bench's token; the status and the body as text.
async fn http(addr: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    let (status, b) = common::request(addr, method, path, Some("load"), body).await;
    (status, String::from_utf8_lossy(&b).into_owned())
}

/// What the bare loop measured: ticks, overruns (> 1.5 periods), missed periods, periods (µs).
struct Bare {
    ticks: u64,
    overruns: u64,
    missed: u64,
    periods_us: Vec<f64>,
}

/// A thread that only sleeps to absolute deadlines at `rate_hz`, at the control thread's
/// priority, for `seconds`: the scheduling floor of this machine, measured beside the console.
fn bare_loop(rate_hz: f64, seconds: f64) -> std::thread::JoinHandle<Bare> {
    std::thread::spawn(move || {
        use controller::live::os;
        let _ = os::setup_realtime(80, None);
        let period = (1e9 / rate_hz) as u64;
        let late = period + period / 2;
        let end = os::now_ns() + (seconds * 1e9) as u64;
        let mut b = Bare {
            ticks: 0,
            overruns: 0,
            missed: 0,
            periods_us: Vec::with_capacity((rate_hz * seconds) as usize + 16),
        };
        let mut next = os::now_ns() + period;
        let mut last: Option<u64> = None;
        while next < end {
            os::sleep_until(next);
            let now = os::now_ns();
            let missed = now.saturating_sub(next) / period;
            b.missed += missed;
            next += (missed + 1) * period;
            if let Some(l) = last {
                let p = now - l;
                if p > late {
                    b.overruns += 1;
                }
                b.periods_us.push(p as f64 * 1e-3);
            }
            last = Some(now);
            b.ticks += 1;
        }
        b
    })
}

fn pct(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len()) - 1]
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let clients = env("LOAD_CLIENTS", 100) as usize;
    let hall = env("LOAD_HALL", 0) != 0;
    controller::live::os::raise_fd_limit();
    let seconds = env("LOAD_SECONDS", 10);
    let rps = env("LOAD_RPS", 200);
    let dir = std::env::temp_dir().join(format!("labconsole-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut cfg = server::Config {
        operator_token: Some(server::guard::security::Secret::new("load")),
        ..server::Config::loopback(controller::rig::RigKind::Mapaman, dir.join("load.sqlite"))
    };
    // All viewers come from this one address here; a hall's come from many. The per-address
    // cap would make them join in waves (refused, retried), which is the joining, not the
    // steady state this measures.
    cfg.limits.max_connections_per_address = cfg.limits.max_connections;
    let served = common::serve(cfg).await;
    let addr = served.addr.clone();
    let (st, body) = http(&addr, "POST", "/api/run", r#"{"trajectory":"bicycle8"}"#).await;
    assert_eq!(st, 202, "{body}");
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (_, before) = http(&addr, "GET", "/api/status", "").await;
    let before: Value = serde_json::from_str(&before).expect("status");

    // WebSocket clients, counting telemetry batches and bytes: even ones the full stream, odd
    // ones the dashboard's subscription.
    let batches: Arc<Vec<AtomicU64>> = Arc::new((0..clients).map(|_| AtomicU64::new(0)).collect());
    let bytes: Arc<Vec<AtomicU64>> = Arc::new((0..clients).map(|_| AtomicU64::new(0)).collect());
    let sizes: Arc<[Sizes; 2]> = Arc::new(Default::default());
    let lagged = Arc::new(AtomicU64::new(0));
    let deadline = Instant::now() + Duration::from_secs(seconds);
    // A thousand handshakes take a moment: the measured window starts after them.
    let settle = Duration::from_secs(if hall { 2 } else { 1 });
    let measure_from = Instant::now() + settle;
    let mut tasks = Vec::new();
    for i in 0..clients {
        let (url, batches, bytes, sizes, lagged) = (
            format!("ws://{addr}/ws"),
            batches.clone(),
            bytes.clone(),
            sizes.clone(),
            lagged.clone(),
        );
        tasks.push(tokio::spawn(async move {
            use futures_util::SinkExt;
            // As the dashboard does: a refused connection (a full per-address cap while a
            // thousand join at once) is tried again shortly.
            let mut ws = loop {
                match tokio_tungstenite::connect_async(&url).await {
                    Ok((ws, _)) => break ws,
                    Err(e) if Instant::now() < deadline => {
                        let _ = e;
                        tokio::time::sleep(Duration::from_millis(100 + (i as u64 % 50) * 4)).await;
                    }
                    Err(e) => panic!("ws: {e}"),
                }
            };
            let dashboard = hall || i % 2 == 1;
            if dashboard {
                ws.send(tokio_tungstenite::tungstenite::Message::Text(
                    DASHBOARD.into(),
                ))
                .await
                .expect("subscribe");
            }
            // One viewer of each kind also compresses what it gets.
            let mut deflate =
                (i < 2).then(|| flate2::Compress::new(flate2::Compression::default(), false));
            let mut out = vec![0u8; 1 << 20];
            while Instant::now() < deadline {
                let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(2), ws.next()).await
                else {
                    break;
                };
                if let Ok(t) = m.to_text() {
                    if t.contains("\"type\":\"telemetry\"") {
                        if Instant::now() < measure_from {
                            continue;
                        }
                        batches[i].fetch_add(1, Ordering::Relaxed);
                        bytes[i].fetch_add(t.len() as u64, Ordering::Relaxed);
                        if let Some(z) = deflate.as_mut() {
                            let kind = &sizes[dashboard as usize];
                            kind.text.fetch_add(t.len() as u64, Ordering::Relaxed);
                            let before = z.total_out();
                            let _ = z.compress(t.as_bytes(), &mut out, flate2::FlushCompress::Sync);
                            kind.deflate
                                .fetch_add(z.total_out() - before, Ordering::Relaxed);
                            let v: Value = serde_json::from_str(t).unwrap_or(Value::Null);
                            kind.binary.fetch_add(binary_size(&v), Ordering::Relaxed);
                        }
                    } else if t.contains("\"type\":\"lagged\"") {
                        lagged.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }));
    }
    // Steady REST load: GET /api/status at `rps`, and a PUT /api/gains every 10th request.
    tokio::time::sleep(settle).await;
    let bare = bare_loop(
        1000.0,
        deadline
            .saturating_duration_since(Instant::now())
            .as_secs_f64(),
    );
    let start = Instant::now();
    let mut lat = Vec::new();
    let mut errors = 0;
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rps as f64));
    let mut k = 0u64;
    while Instant::now() < deadline {
        tick.tick().await;
        k += 1;
        let t0 = Instant::now();
        let (st, _) = if k.is_multiple_of(10) {
            http(&addr, "PUT", "/api/gains", r#"{"dual":{"kpo":0.5}}"#).await
        } else if hall {
            http(&addr, "GET", "/api/health", "").await
        } else {
            http(&addr, "GET", "/api/status", "").await
        };
        lat.push(t0.elapsed().as_secs_f64() * 1e3);
        if st != 200 {
            errors += 1;
        }
    }
    let load_s = start.elapsed().as_secs_f64();
    for t in tasks {
        let _ = t.await;
    }
    let mut bare = bare.join().expect("the bare loop");
    bare.periods_us.sort_by(f64::total_cmp);
    let (_, after) = http(&addr, "GET", "/api/status", "").await;
    let after: Value = serde_json::from_str(&after).expect("status");
    served.stop().await;
    let _ = std::fs::remove_dir_all(&dir);

    lat.sort_by(f64::total_cmp);
    let measured = (seconds as f64 - settle.as_secs_f64()).max(1e-9);
    let per_client: Vec<f64> = batches
        .iter()
        .map(|b| b.load(Ordering::Relaxed) as f64 / measured)
        .collect();
    let mut pc = per_client.clone();
    pc.sort_by(f64::total_cmp);
    let ticks = after["loop"]["ticks"].as_u64().unwrap_or(0)
        - before["loop"]["ticks"].as_u64().unwrap_or(0);
    let overruns = after["loop"]["overruns"].as_u64().unwrap_or(0)
        - before["loop"]["overruns"].as_u64().unwrap_or(0);
    let missed = after["loop"]["missed"].as_u64().unwrap_or(0)
        - before["loop"]["missed"].as_u64().unwrap_or(0);
    let probe = if hall {
        "GET /api/health"
    } else {
        "GET /api/status"
    };
    println!("load: {clients} WebSocket clients{}, {rps} REST requests/s for {load_s:.1} s, during a live bicycle8 run", if hall { " (a lecture hall: every one the dashboard's subscription)" } else { "" });
    println!(
        "REST latency ms ({probe}, every tenth a PUT /api/gains): p50 {:.2}  p99 {:.2}  max {:.2}  ({} requests, {errors} not 200)",
        pct(&lat, 0.5),
        pct(&lat, 0.99),
        pct(&lat, 1.0),
        lat.len()
    );
    println!(
        "WebSocket telemetry batches/s per client: min {:.1}  median {:.1}  max {:.1}  (lagged notices: {})",
        pc.first().copied().unwrap_or(0.0),
        pct(&pc, 0.5),
        pc.last().copied().unwrap_or(0.0),
        lagged.load(Ordering::Relaxed)
    );
    for (dashboard, what) in [(false, "full stream"), (true, "dashboard's subscription")] {
        if hall && !dashboard {
            continue; // every viewer of the hall takes the dashboard's subscription
        }
        let mut b: Vec<f64> = (0..clients)
            .filter(|i| (hall || i % 2 == 1) == dashboard)
            .map(|i| bytes[i].load(Ordering::Relaxed) as f64 / measured / 1024.0)
            .collect();
        b.sort_by(f64::total_cmp);
        let kind = &sizes[dashboard as usize];
        let text = kind.text.load(Ordering::Relaxed).max(1) as f64;
        println!(
            "WebSocket KiB/s per viewer, {what}: median {:.1} (min {:.1}, max {:.1}); as permessage-deflate {:.1} ({:.1}x smaller), as binary f32 {:.1} ({:.1}x)",
            pct(&b, 0.5),
            b.first().copied().unwrap_or(0.0),
            b.last().copied().unwrap_or(0.0),
            pct(&b, 0.5) * kind.deflate.load(Ordering::Relaxed) as f64 / text,
            text / kind.deflate.load(Ordering::Relaxed).max(1) as f64,
            pct(&b, 0.5) * kind.binary.load(Ordering::Relaxed) as f64 / text,
            text / kind.binary.load(Ordering::Relaxed).max(1) as f64,
        );
    }
    println!(
        "control loop meanwhile: {ticks} ticks, {overruns} overruns, {missed} missed periods; period us p50 {} p99 {} max {} (last 10 s); exec us p50 {} p99 {} max {}",
        after["loop"]["period_us"]["p50"], after["loop"]["period_us"]["p99"], after["loop"]["period_us"]["max"],
        after["loop"]["exec_us"]["p50"], after["loop"]["exec_us"]["p99"], after["loop"]["exec_us"]["max"],
    );
    println!(
        "bare loop (clock_nanosleep only, same rate and priority, same window): {} ticks, {} overruns, {} missed periods; period us p50 {:.1} p99 {:.1} max {:.1}",
        bare.ticks,
        bare.overruns,
        bare.missed,
        pct(&bare.periods_us, 0.5),
        pct(&bare.periods_us, 0.99),
        pct(&bare.periods_us, 1.0),
    );
}
