//! Health under load: `GET /api/health` latency while the store works hardest, beside the same
//! probe on an idle server in the same run. The load, all at once: a 100 MB live-run recording
//! downloaded again and again, a 100-repeat trial committing its repeats, and a stored trial's
//! MCAP export. Every store call is off the async workers (`Store::call`), so the probe should
//! wait for none of them; this bench shows whether it does. The server runs in this process on
//! loopback with a fresh store.
//!
//! `cargo bench --bench health` (env `HEALTH_RECORDING_MB` = 100, `HEALTH_REPEATS` = 100).

mod common;

use common::{env, json};
use std::time::{Duration, Instant};

/// A request without a token (the bench server has none).
async fn request(addr: &str, method: &str, path: &str, body: &str) -> (u16, Vec<u8>) {
    common::request(addr, method, path, None, body).await
}

/// A JSON field of a small response's body.
fn field(body: &[u8], key: &str) -> String {
    match &json(body)[key] {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// Probes `/api/health` every 5 ms until `until` says stop; the latencies, seconds.
async fn probe(addr: &str, until: impl Fn() -> bool) -> Vec<f64> {
    let mut out = Vec::new();
    while !until() {
        let t = Instant::now();
        let (st, _) = request(addr, "GET", "/api/health", "").await;
        assert_eq!(st, 200);
        out.push(t.elapsed().as_secs_f64());
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    out
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

fn row(name: &str, mut v: Vec<f64>) -> f64 {
    let p99 = quantile(&mut v, 0.99);
    println!(
        "{name:<8} {:>6} probes   p50 {:>7.2} ms   p99 {:>7.2} ms   max {:>7.2} ms",
        v.len(),
        quantile(&mut v, 0.5) * 1e3,
        p99 * 1e3,
        quantile(&mut v, 1.0) * 1e3
    );
    p99
}

async fn wait_done(addr: &str, id: &str) {
    loop {
        let (_, b) = request(addr, "GET", &format!("/api/trials/{id}"), "").await;
        match field(&b, "state").as_str() {
            "done" => return,
            "queued" | "running" => tokio::time::sleep(Duration::from_millis(200)).await,
            other => panic!("trial {id} ended {other}"),
        }
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    let mb = env("HEALTH_RECORDING_MB", 100) as usize;
    let repeats = env("HEALTH_REPEATS", 100);
    let dir = std::env::temp_dir().join(format!("labconsole-health-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let db = dir.join("store.sqlite");
    {
        // A live run's recording as large as a long run's: bytes the download cannot guess.
        let store = server::store::Store::open(&db).expect("store");
        let blob: Vec<u8> = (0..mb << 20).map(|i| (i * 31 + i / 977) as u8).collect();
        store.save_recording(1, "bicycle8", &blob).expect("save");
    }
    let cfg = server::Config::loopback(controller::rig::RigKind::Mapaman, db);
    let served = common::serve(cfg).await;
    let addr = served.addr.clone();
    // A stored trial to export while the load runs.
    let (st, b) = request(
        &addr,
        "POST",
        "/api/trials",
        r#"{"repeats":10,"gains":"defaults"}"#,
    )
    .await;
    assert_eq!(st, 202);
    let small = field(&b, "id");
    wait_done(&addr, &small).await;

    let t_idle = Instant::now();
    let idle = probe(&addr, || t_idle.elapsed() > Duration::from_secs(5)).await;

    let busy = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
    let body = format!(r#"{{"repeats":{repeats},"sample_hz":100,"gains":"defaults"}}"#);
    let (st, b) = request(&addr, "POST", "/api/trials", &body).await;
    assert_eq!(st, 202);
    let big = field(&b, "id");
    let spawn_loop = |path: String| {
        let (addr, busy) = (addr.clone(), busy.clone());
        tokio::spawn(async move {
            let mut bytes = 0usize;
            while busy.load(std::sync::atomic::Ordering::Relaxed) {
                let (st, b) = request(&addr, "GET", &path, "").await;
                assert_eq!(st, 200, "{path}");
                bytes += b.len();
            }
            bytes
        })
    };
    let download = spawn_loop("/api/runs/1/recording.mcap".into());
    let export = spawn_loop(format!("/api/trials/{small}/recording.mcap"));
    let t_load = Instant::now();
    let b2 = busy.clone();
    let loaded = {
        let addr = addr.clone();
        tokio::spawn(async move {
            probe(&addr, || !b2.load(std::sync::atomic::Ordering::Relaxed)).await
        })
    };
    wait_done(&addr, &big).await;
    busy.store(false, std::sync::atomic::Ordering::Relaxed);
    let loaded = loaded.await.expect("probe");
    let (down, exp) = (
        download.await.expect("download"),
        export.await.expect("export"),
    );
    let wall = t_load.elapsed().as_secs_f64();
    println!(
        "load: trial of {repeats} repeats x 3 strategies committed in {wall:.1} s, beside {:.0} MB of \
         recording downloads ({mb} MB each) and {:.0} MB of MCAP exports",
        down as f64 / 1e6,
        exp as f64 / 1e6
    );
    let a = row("idle", idle);
    let b = row("loaded", loaded);
    println!("p99 loaded / idle: {:.1}x", b / a);
    served.stop().await;
    let _ = std::fs::remove_dir_all(dir);
}
