//! Store benchmark: the server's resident memory while a 100-repeat comparison of every
//! MaPaMan-I strategy on the paper's bicycle8 ride runs and is stored, the bytes stored per
//! repeat beside the CSV text of the same samples, and the memory while the whole `samples.csv`
//! and `samples.parquet` are downloaded, and the size and speed of the trial's MCAP recording. The server runs in this process (so its resident
//! memory is this process's), on loopback, with a fresh store.
//!
//! `cargo bench --bench store` (env `STORE_REPEATS` = 100 per strategy, `STORE_SAMPLE_HZ` = 100).

use serde_json::Value;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

fn env(name: &str, default: u64) -> u64 {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// This process's resident memory, bytes.
fn rss() -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|v| v.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

fn mb(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

/// A request; the status and the body (small documents only).
async fn http(addr: &str, method: &str, path: &str, body: &str) -> (u16, Value) {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).await.expect("write");
    let mut buf = Vec::new();
    s.read_to_end(&mut buf).await.expect("read");
    let text = String::from_utf8_lossy(&buf).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let body = text.split("\r\n\r\n").nth(1).unwrap_or("");
    (status, serde_json::from_str(body).unwrap_or(Value::Null))
}

/// Downloads `path` without keeping it: (bytes, peak resident memory meanwhile).
async fn download(addr: &str, path: &str) -> (u64, u64) {
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let req = format!("GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n");
    s.write_all(req.as_bytes()).await.expect("write");
    let mut buf = vec![0u8; 256 * 1024];
    let (mut total, mut peak, mut k) = (0u64, rss(), 0u64);
    loop {
        let n = s.read(&mut buf).await.expect("read");
        if n == 0 {
            break;
        }
        total += n as u64;
        k += 1;
        if k.is_multiple_of(8) {
            peak = peak.max(rss());
        }
    }
    (total, peak)
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let repeats = env("STORE_REPEATS", 100);
    let sample_hz = env("STORE_SAMPLE_HZ", 100);
    let dir = std::env::temp_dir().join(format!("labconsole-store-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let cfg = server::Config {
        bind: "127.0.0.1:0".parse().expect("addr"),
        rig: controller::rig::RigKind::Mapaman,
        plant: "sim".into(),
        rate_hz: 1000.0,
        db: dir.join("store.sqlite"),
        operator_token: None,
        allow_origin: Vec::new(),
        body_limit: 1 << 20,
        max_queued_trials: 16,
        max_csv_rows: 1_000_000,
        allow_host: Vec::new(),
        tls: None,
        limits: server::limits::Limits::default(),
        foxglove: None,
        params: controller::params::PlantParams::for_rig(controller::rig::RigKind::Mapaman),
        rig_key: None,
    };
    let listener = tokio::net::TcpListener::bind(cfg.bind).await.expect("bind");
    let addr = listener.local_addr().expect("addr").to_string();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(server::serve(cfg, listener, async {
        let _ = stop_rx.await;
    }));
    tokio::time::sleep(Duration::from_millis(500)).await;
    let idle = rss();
    let body = format!(r#"{{"repeats":{repeats},"sample_hz":{sample_hz},"gains":"defaults"}}"#);
    let (st, doc) = http(&addr, "POST", "/api/trials", &body).await;
    assert_eq!(st, 202, "{doc}");
    let id = doc["id"].as_i64().expect("id");
    let t0 = Instant::now();
    let mut peak = idle;
    let trial = loop {
        tokio::time::sleep(Duration::from_millis(100)).await;
        peak = peak.max(rss());
        let (_, t) = http(&addr, "GET", &format!("/api/trials/{id}"), "").await;
        if ["done", "failed", "aborted", "cancelled"].contains(&t["state"].as_str().unwrap_or("")) {
            break t;
        }
    };
    let wall = t0.elapsed().as_secs_f64();
    assert_eq!(trial["state"], "done", "{}", trial["error"]);
    let runs = trial["runs"].as_array().expect("runs").len() as u64;
    let stored = trial["stored_bytes"].as_u64().expect("stored_bytes");
    let samples: u64 = trial["runs"]
        .as_array()
        .expect("runs")
        .iter()
        .map(|r| r["samples"].as_u64().unwrap_or(0))
        .sum();
    let before_csv = rss();
    let (csv, csv_peak) = download(&addr, &format!("/api/trials/{id}/samples.csv")).await;
    let (pq, pq_peak) = download(&addr, &format!("/api/trials/{id}/samples.parquet")).await;
    let t_mcap = Instant::now();
    let (mcap, mcap_peak) = download(&addr, &format!("/api/trials/{id}/recording.mcap")).await;
    let mcap_s = t_mcap.elapsed().as_secs_f64();

    println!("store benchmark: {repeats} repeats x 3 strategies of bicycle8 (126 s), {sample_hz} Hz series");
    println!("  trial wall time            {wall:8.1} s ({runs} repeats, {samples} samples)");
    println!("  server RSS idle            {:8.1} MB", mb(idle));
    println!(
        "  server RSS peak, trial     {:8.1} MB (target < 150 MB)",
        mb(peak)
    );
    println!(
        "  stored per repeat          {:8.1} KB",
        stored as f64 / runs as f64 / 1024.0
    );
    println!(
        "  CSV text per repeat        {:8.1} KB",
        csv as f64 / runs as f64 / 1024.0
    );
    println!(
        "  CSV / stored               {:8.2} x (target >= 5)",
        csv as f64 / stored as f64
    );
    println!(
        "  Parquet download per repeat{:8.1} KB",
        pq as f64 / runs as f64 / 1024.0
    );
    println!(
        "  RSS peak, CSV download     {:8.1} MB (+{:.1} MB while streaming {:.0} MB)",
        mb(csv_peak),
        mb(csv_peak.saturating_sub(before_csv)),
        mb(csv)
    );
    println!("  RSS peak, Parquet download {:8.1} MB", mb(pq_peak));
    println!(
        "  MCAP recording per repeat  {:8.1} KB (3 JSON topics per sample, zstd chunks)",
        mcap as f64 / runs as f64 / 1024.0
    );
    println!(
        "  MCAP download              {:8.1} s, RSS peak {:.1} MB ({:.0} samples/s written)",
        mcap_s,
        mb(mcap_peak),
        samples as f64 / mcap_s
    );
    let _ = stop_tx.send(());
    let _ = tokio::time::timeout(Duration::from_secs(10), server).await;
    let _ = std::fs::remove_dir_all(&dir);
}
