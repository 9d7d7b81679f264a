//! Store benchmark: the server's resident memory while a 100-repeat comparison of every
//! MaPaMan-I strategy on the paper's bicycle8 ride runs and is stored, the bytes stored per
//! repeat beside the CSV text of the same samples, and the memory while the whole `samples.csv`
//! and `samples.parquet` are downloaded, and the size and speed of the trial's MCAP recording. The server runs in this process (so its resident
//! memory is this process's), on loopback, with a fresh store.
//!
//! `cargo bench --bench store` (env `STORE_REPEATS` = 100 per strategy, `STORE_SAMPLE_HZ` = 100).

mod common;

use common::env;
use serde_json::Value;
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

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
    let (status, b) = common::request(addr, method, path, None, body).await;
    (status, common::json(&b))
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
    let cfg = server::Config::loopback(controller::rig::RigKind::Mapaman, dir.join("store.sqlite"));
    let served = common::serve(cfg).await;
    let addr = served.addr.clone();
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
    let _ = tokio::time::timeout(Duration::from_secs(10), served.stop()).await;
    let _ = std::fs::remove_dir_all(&dir);
}
