//! The live rig from the outside: `labconsole run` in real time on the in-process plant and over
//! UDP against `labconsole emulate`, including the emulator dying mid-run.

use crate::util;

use serde_json::Value;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

/// An emulator process, killed when dropped (also when a test fails).
pub(crate) struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

use util::rig::key_path;

/// Starts an emulator on a free loopback port; returns it and its address.
pub(crate) fn emulator(rig: &str) -> (Emulator, String) {
    emulator_with(rig, &[])
}

/// Starts an emulator with extra options.
fn emulator_with(rig: &str, extra: &[&str]) -> (Emulator, String) {
    let mut cmd = bin();
    cmd.args(["emulate", "--listen", "127.0.0.1:0", "--rig", rig])
        .arg("--rig-key-file")
        .arg(key_path())
        .args(extra);
    let (child, line) = util::first_line(cmd);
    (Emulator(child), util::udp_address(&line).to_string())
}

#[test]
fn a_short_live_run_on_the_simulated_rig_completes_in_real_time() {
    let _guard = util::timing_bound();
    let t0 = Instant::now();
    let out = bin()
        .args([
            "run",
            "--rig",
            "rrr3",
            "--plant",
            "sim",
            "--strategy",
            "dual",
            "--trajectory",
            "sine:axis=x_mm,amplitude=10,freq_hz=1,cycles=2",
            "--json",
        ])
        .output()
        .unwrap();
    let wall = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["outcome"], "completed");
    assert_eq!(doc["plant"], "sim");
    // Real time: a 2 s trajectory takes 2 s.
    assert!((2.0..6.0).contains(&wall), "{wall} s");
    let l = &doc["loop"];
    assert_eq!(l["rate_hz"], 1000.0);
    // Every period ran or was counted as missed (a loaded test machine may stall the thread).
    let accounted = l["ticks"].as_u64().unwrap() + l["missed"].as_u64().unwrap();
    assert!(accounted >= 1900, "{l}");
    assert!(l["period_us"]["p50"].as_f64().unwrap() > 900.0, "{l}");
    let rms = doc["strategies"]["dual"]["metrics"]["truth"]["path_mm"]["rms"]
        .as_f64()
        .unwrap();
    assert!(rms > 0.0 && rms < 5.0, "{rms}");
}

#[test]
fn killing_the_emulator_faults_the_run_within_a_second() {
    let _guard = util::timing_bound();
    let (mut emu, addr) = emulator("mapaman");
    let plant = format!("udp://{addr}");
    let run = bin()
        .args([
            "run",
            "--rig",
            "mapaman",
            "--plant",
            &plant,
            "--rig-key-file",
            key_path().to_str().unwrap(),
            "--strategy",
            "dual",
            "--trajectory",
            "bicycle8:duration_s=20",
            "--json",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(2));
    emu.0.kill().unwrap();
    let killed = Instant::now();
    let _ = emu.0.wait();
    let out = run.wait_with_output().unwrap();
    let after = killed.elapsed();
    assert!(
        after < Duration::from_secs(1),
        "exited {after:?} after the kill"
    );
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("No sensor data from the rig"), "{err}");
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["outcome"], "fault");
    assert!(doc["fault"].as_str().unwrap().contains("No sensor data"));
    // Metrics up to the fault, from the rig's own sensors (no truth over the wire).
    let m = &doc["strategies"]["dual"]["metrics"];
    assert!(
        m["computed"]["roll_deg"]["rms"].as_f64().unwrap() > 0.0,
        "{m}"
    );
    assert!(m["truth"].is_null(), "{m}");
}

#[test]
fn a_live_run_over_udp_matches_the_rig_and_completes() {
    let _guard = util::timing_bound();
    let (emu, addr) = emulator("rrr3");
    let plant = format!("udp://{addr}");
    // The wrong rig is refused before anything moves.
    let out = bin()
        .args(["run", "--rig", "mapaman", "--plant", &plant])
        .arg("--rig-key-file")
        .arg(key_path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("is a rrr3"));
    let out = bin()
        .args([
            "run",
            "--rig",
            "rrr3",
            "--plant",
            &plant,
            "--rig-key-file",
            key_path().to_str().unwrap(),
            "--trajectory",
            "sine:axis=y_mm,amplitude=5,freq_hz=1,cycles=1",
            "--json",
        ])
        .output()
        .unwrap();
    drop(emu);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["outcome"], "completed");
    let tab = doc["strategies"]["dual"]["metrics"]["tablet"]["path_mm"]["rms"]
        .as_f64()
        .unwrap();
    assert!(tab > 0.0 && tab < 5.0, "{tab}");
}

#[test]
fn bad_plant_specs_exit_2() {
    let _guard = util::timing_bound();
    for plant in [
        "tcp://x",
        "udp://",
        "udp://no-such-host.invalid:1",
        "serial",
    ] {
        let out = bin().args(["run", "--plant", plant]).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{plant}");
        assert!(
            String::from_utf8_lossy(&out.stderr).contains("--plant"),
            "{plant}"
        );
    }
}

/// `labconsole run` over UDP with the test key and extra options; its output.
fn run_udp(addr: &str, extra: &[&str]) -> std::process::Output {
    run_udp_cmd(addr, extra).output().unwrap()
}

fn run_udp_cmd(addr: &str, extra: &[&str]) -> Command {
    let mut c = bin();
    c.args(["run", "--rig", "mapaman", "--plant"])
        .arg(format!("udp://{addr}"))
        .arg("--rig-key-file")
        .arg(key_path())
        .args(extra);
    c
}

const SINE: &str = "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=3";

/// Regression: a console that had just started drove a rig left displaced home within 50 ms,
/// and faulted at t = 0 beyond 5°. Now nothing moves until a run is started, and the run
/// enables where the rig is and approaches its start on a profile.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_displaced_rig_is_not_moved_until_a_run_and_then_approaches_without_a_fault() {
    let _guard = util::timing_bound();
    use futures_util::StreamExt;
    let (_emu, addr) = emulator_with("mapaman", &["--initial-joints-deg", "13.5,-19,7"]);
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.sqlite");
    let plant = format!("udp://{addr}");
    let key = key_path();
    let s = util::Server::start_with(
        "mapaman",
        &db,
        &["--plant", &plant, "--rig-key-file", key.to_str().unwrap()],
    );
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", s.addr))
        .await
        .unwrap();
    let names = ["j1_rocker_deg", "j2_rocker_deg", "j3_rocker_deg"];
    let (mut first, mut worst, mut samples) = (None::<[f64; 3]>, 0.0f64, 0usize);
    let mut run_end = None;
    let (mut started, mut retries) = (false, 0);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(60) {
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(2), ws.next()).await else {
            continue;
        };
        let Ok(f) = serde_json::from_str::<Value>(m.to_text().unwrap_or("")) else {
            continue;
        };
        if f["type"] == "telemetry" && !started {
            let cols: Vec<Vec<f64>> = names
                .iter()
                .map(|n| {
                    f["channels"][n]
                        .as_array()
                        .unwrap()
                        .iter()
                        .filter_map(Value::as_f64)
                        .collect()
                })
                .collect();
            for i in 0..cols[0].len().min(cols[1].len()).min(cols[2].len()) {
                let j = [cols[0][i], cols[1][i], cols[2][i]];
                let f0 = *first.get_or_insert(j);
                for k in 0..3 {
                    worst = worst.max((j[k] - f0[k]).abs());
                }
                samples += 1;
            }
            if t0.elapsed() > Duration::from_millis(1500) {
                let st = tokio::task::block_in_place(|| s.get("/api/status"));
                assert_eq!(st["state"], "idle", "{st}");
                assert_eq!(st["drive"], "switch_on_disabled", "{st}");
                let (code, doc) = tokio::task::block_in_place(|| {
                    s.call(
                        "POST",
                        "/api/run",
                        Some(serde_json::json!({"trajectory": SINE})),
                    )
                });
                assert_eq!(code, 202, "{doc}");
                started = true;
            }
        }
        if f["type"] == "run" && f["event"] != "started" {
            // A run the console ended on its own loop's stall (the VM descheduled for longer
            // than the command timeout: the console's right answer, not what this test is
            // about) is reset and started again, twice at most, from where the rig stopped.
            let stalled = f["event"] == "fault"
                && f["fault"]
                    .as_str()
                    .is_some_and(|t| t.contains("its loop stalled"));
            if stalled && retries < 2 {
                retries += 1;
                tokio::task::block_in_place(|| {
                    assert_eq!(s.call("POST", "/api/reset", None).0, 200);
                    let t = Instant::now();
                    while s.get("/api/status")["state"] != "idle" {
                        assert!(t.elapsed() < Duration::from_secs(5), "idle after the reset");
                        std::thread::sleep(Duration::from_millis(20));
                    }
                    let body = serde_json::json!({"trajectory": SINE});
                    let (code, doc) = s.call("POST", "/api/run", Some(body));
                    assert_eq!(code, 202, "{doc}");
                });
                continue;
            }
            run_end = Some(f);
            break;
        }
    }
    assert!(samples > 500, "{samples} samples before the run");
    assert!(worst < 0.2, "a joint moved {worst}° before any run");
    let first = first.unwrap();
    assert!(first[1] < -15.0, "the rig starts displaced: {first:?}");
    let end = run_end.expect("the run ended");
    assert_eq!(end["event"], "completed", "{end}");
}

/// Regression: a 0.3 s SIGSTOP of `labconsole run` was ridden out and the run jumped ahead on
/// stale frames while the rig silently took the voltages again. Now the drive faults on its own
/// command timeout and stays stopped; the console faults as it wakes; another console finds the
/// rig still stopped.
#[test]
fn a_stalled_console_is_communication_lost_and_the_rig_stays_stopped() {
    let _guard = util::timing_bound();
    let (_emu, addr) = emulator("mapaman");
    let run = |extra: &[&str]| run_udp_cmd(&addr, extra);
    crate::rig_agent::stalled_console_faults(&run, SINE);
}

/// Regression: `single.kp=1000, kd=10, deriv_cutoff_hz=400` switched ±12 V at ~140 Hz over
/// the emulator for a whole run, "completed", and all-zero gains were accepted. Now a gain set
/// for a real rig must be stable on the calibrated twin with the rig's loop delay (`run`
/// refuses it with exit 2 before anything moves; `PUT /api/gains` with 422), limp gains are
/// refused, and gains change only while no run moves the rig.
/// The set checked is stable in-process with a margin: `kp=950, kd=8, deriv_cutoff_hz=380`
/// sat at the in-process edge, where the plant noise's draw (how many idle ticks came before
/// the start) decided whether it chattered, and it did once in a full suite.
#[test]
fn gains_that_would_shake_a_real_rig_are_refused() {
    let _guard = util::timing_bound();
    let (_emu, addr) = emulator("mapaman");
    let hot = [
        "--strategy",
        "single",
        "--set",
        "single.kp=800",
        "--set",
        "single.kd=6",
        "--set",
        "single.deriv_cutoff_hz=300",
        "--trajectory",
        SINE,
    ];
    let out = run_udp(&addr, &hot);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains("refused for a real rig"), "{err}");
    assert!(err.contains("kd = 6") || err.contains("kp = 800"), "{err}");
    // The same set runs on the in-process twin (no command delay), as before.
    let out = bin()
        .args(["run", "--rig", "mapaman", "--plant", "sim"])
        .args(hot)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = run_udp(&addr, &["--set", "dual.kp=0", "--set", "dual.kd=0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("limp"));
    // Over REST.
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.sqlite");
    let key = key_path();
    let plant = format!("udp://{addr}");
    std::thread::sleep(Duration::from_millis(100));
    let s = util::Server::start_with(
        "mapaman",
        &db,
        &["--plant", &plant, "--rig-key-file", key.to_str().unwrap()],
    );
    let put = |g: Value| s.call("PUT", "/api/gains", Some(g));
    let before = s.get("/api/gains")["gains"].clone();
    let (code, doc) =
        put(serde_json::json!({"single": {"kp": 950, "kd": 8, "deriv_cutoff_hz": 380}}));
    util::assert_error(code, &doc, 422, "unstable_gains");
    let (code, doc) = put(serde_json::json!({"dual": {"kp": 0, "kd": 0}}));
    util::assert_error(code, &doc, 422, "limp_gains");
    // A trial on the rig with those gains: the same check.
    let trial = serde_json::json!({"trajectory": SINE, "strategy": "single", "on": "rig",
        "repeats": 1, "gains": {"single": {"kp": 950, "kd": 8, "deriv_cutoff_hz": 380}}});
    let (code, doc) = s.call("POST", "/api/trials", Some(trial));
    util::assert_error(code, &doc, 422, "unstable_gains");
    assert_eq!(s.get("/api/gains")["gains"], before, "nothing changed");
    let (code, doc) = put(serde_json::json!({"dual": {"kp": 60}}));
    assert_eq!(code, 200, "{doc}");
    let (code, doc) = s.call(
        "POST",
        "/api/run",
        Some(serde_json::json!({"trajectory": SINE})),
    );
    assert_eq!(code, 202, "{doc}");
    std::thread::sleep(Duration::from_millis(300));
    let (code, doc) = put(serde_json::json!({"dual": {"kp": 65}}));
    util::assert_error(code, &doc, 409, "running");
}

/// `run --inject` on a rig needs `--allow-inject-on-rig`, and the run's record lists every
/// injection; a key file others may read, a wrong key and a rig of protocol v2 are refused with
/// a sentence.
#[test]
fn injections_keys_and_versions_on_a_rig() {
    let _guard = util::timing_bound();
    let (_emu, addr) = emulator("mapaman");
    let inject = "bias:sensor=motor,joint=1,offset_deg=0.5,at_s=0.5";
    let out = run_udp(&addr, &["--inject", inject]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--allow-inject-on-rig"));
    let out = run_udp(
        &addr,
        &[
            "--inject",
            inject,
            "--allow-inject-on-rig",
            "--trajectory",
            "sine:axis=roll_deg,amplitude=2,freq_hz=1,cycles=1",
            "--json",
        ],
    );
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["injected"], serde_json::json!([inject]), "{doc}");
    // A key file others may read.
    let dir = tempfile::tempdir().unwrap();
    let open = dir.path().join("open.key");
    std::fs::write(&open, util::rig::KEY_HEX).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o644)).unwrap();
    let out = bin()
        .args(["run", "--plant", &format!("udp://{addr}"), "--rig-key-file"])
        .arg(&open)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("chmod 600"));
    // No key at all.
    let out = bin()
        .args(["run", "--plant", &format!("udp://{addr}")])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--rig-key-file"));
    // Another key: the rig never answers.
    let other = dir.path().join("other.key");
    std::fs::write(&other, "ab".repeat(32)).unwrap();
    std::fs::set_permissions(&other, std::fs::Permissions::from_mode(0o600)).unwrap();
    let out = bin()
        .args(["run", "--plant", &format!("udp://{addr}"), "--rig-key-file"])
        .arg(&other)
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("same --rig-key-file"));
    // A rig of protocol version 2: it answers only datagrams of its own version (with a v2
    // header), and drops the v3 hello as a v2 rig does.
    let v2 = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let v2_addr = v2.local_addr().unwrap();
    std::thread::spawn(move || {
        let mut b = [0u8; 512];
        while let Ok((n, from)) = v2.recv_from(&mut b) {
            if n < 28 || &b[..4] != b"LCRG" || b[4] != 2 {
                continue;
            }
            let mut h = [0u8; 28];
            h[..4].copy_from_slice(b"LCRG");
            h[4] = 2;
            h[5] = 3;
            h[6] = 1;
            let _ = v2.send_to(&h, from);
        }
    });
    let out = run_udp(&v2_addr.to_string(), &[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("speaks rig protocol version 2"), "{err}");
}

/// Regression: with no console talking, a script sending 12 V was served at once (the joints
/// reached +65°); now a sender without the key is never heard, and even a keyed one cannot
/// move a drive without the explicit enable.
#[test]
fn nobody_without_the_key_or_an_enable_moves_an_idle_rig() {
    let _guard = util::timing_bound();
    let (_emu, addr) = emulator("mapaman");
    crate::rig_agent::no_motion_without_key_or_enable(
        controller::rig::RigKind::Mapaman,
        addr.parse().unwrap(),
    );
}

/// `--initial-joints-deg` takes three finite angles inside the joint range; anything else exits
/// 2 with a sentence and starts no emulator.
#[test]
fn bad_initial_joints_exit_2() {
    let _guard = util::timing_bound();
    for bad in [
        "",
        "1,2",
        "1,2,3,4",
        "a,b,c",
        "nan,0,0",
        "inf,0,0",
        "0,0,46",
        "-90,0,0",
        "1,,3",
        "1e400,0,0",
    ] {
        let out = bin()
            .args([
                "emulate",
                "--listen",
                "127.0.0.1:0",
                "--rig",
                "mapaman",
                "--duration-s",
                "1",
            ])
            .arg("--rig-key-file")
            .arg(key_path())
            .args(["--initial-joints-deg", bad])
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{bad:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--initial-joints-deg"), "{bad:?}: {err}");
    }
}
