//! The console's safety from the outside, against the real binary: a fake rig over UDP that
//! misbehaves (non-finite sample times, a frozen clock, a sequence jump, a reboot), the emulator
//! with a second client and with link faults, fault injection over REST with its reactions and
//! clean resets, and the panic guard (`loop.alive`, 503 `control_down`).

use crate::util;

use controller::live::drive::Controlword;
use controller::rig::RigKind;
use serde_json::{json, Value};
use std::net::{SocketAddr, UdpSocket};
use std::process::Command;
use std::time::{Duration, Instant};
use util::rig::{FakeRig, Script};
use util::{assert_error, Server};

fn fake_rig(script: Script) -> FakeRig {
    util::rig::fake_rig(RigKind::Rrr3, script)
}

fn console_on(rig: &FakeRig) -> Server {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("t.sqlite");
    let plant = format!("udp://{}", rig.addr);
    let key = util::rig::key_file(dir.path());
    let key = key.to_str().unwrap();
    let mut s = Server::start_with("rrr3", &db, &["--plant", &plant, "--rig-key-file", key]);
    s._dir = Some(dir);
    s
}

/// Polls `/api/status` until `pred` holds, at most `secs`; the last status.
fn wait_status(s: &Server, secs: f64, pred: impl Fn(&Value) -> bool) -> Value {
    let t0 = Instant::now();
    loop {
        let st = s.get("/api/status");
        if pred(&st) || t0.elapsed().as_secs_f64() > secs {
            return st;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn faulted(st: &Value) -> bool {
    st["state"] == "fault"
}

/// Regression: a non-finite sample time killed the control thread while the console kept
/// saying `running`. Now it is a fault with a sentence; the loop stays alive; a reset after
/// the rig recovers brings it back.
#[test]
fn a_non_finite_sample_time_faults_and_the_loop_lives() {
    let _guard = util::timing_bound();
    let rig = fake_rig(Box::new(|n, _h, f| {
        if (300..400).contains(&n) {
            if let Some(t) = f.tablet.as_mut() {
                t.t = f64::NAN;
            }
        }
    }));
    let s = console_on(&rig);
    let st = wait_status(&s, 5.0, faulted);
    assert_eq!(st["state"], "fault", "{st}");
    assert_eq!(st["loop"]["alive"], true, "{st}");
    let why = st["fault"].as_str().unwrap();
    assert!(why.contains("tablet"), "{why}");
    std::thread::sleep(Duration::from_millis(200));
    let (code, _) = s.call("POST", "/api/reset", None);
    assert_eq!(code, 200);
    let st = wait_status(&s, 2.0, |st| st["state"] == "idle");
    assert_eq!(st["state"], "idle", "{st}");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(s.get("/api/status")["state"], "idle");
}

/// Regression: frames whose clock stood still were taken as fresh forever.
#[test]
fn a_frozen_rig_clock_trips_the_watchdog() {
    let _guard = util::timing_bound();
    let rig = fake_rig(Box::new(|n, h, _f| {
        if n > 300 {
            h.t_us = 300_000;
        }
    }));
    let s = console_on(&rig);
    let st = wait_status(&s, 5.0, faulted);
    let why = st["fault"].as_str().unwrap_or_default();
    assert!(why.contains("No sensor data"), "{st}");
}

/// Regression: one wild sequence number blinded the console; and a rig that rebooted mid-run
/// was followed without a fault (a new boot id restarted sequence tracking), although a
/// rebooted drive has lost its state and its incremental encoders their zero.
#[test]
fn a_sequence_jump_is_dropped_and_a_reboot_is_a_fault() {
    let _guard = util::timing_bound();
    let rig = fake_rig(Box::new(|n, h, _f| {
        if n == 300 {
            h.seq = h.seq.wrapping_add(1 << 30);
        }
    }));
    let s = console_on(&rig);
    std::thread::sleep(Duration::from_millis(1500));
    let st = s.get("/api/status");
    assert_eq!(st["state"], "idle", "{st}");
    assert!(st["loop"]["ticks"].as_u64().unwrap() > 1000, "{st}");
    let rig = fake_rig(Box::new(|n, h, _f| {
        if n >= 600 {
            // Rebooted: a new boot id, numbers from 1 again.
            h.boot = 8;
            h.seq = (n - 599) as u32;
        }
    }));
    let s = console_on(&rig);
    let st = wait_status(&s, 5.0, faulted);
    assert_eq!(st["fault_code"], "rig_restarted", "{st}");
    assert!(st["fault"].as_str().unwrap().contains("restarted"), "{st}");
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

struct Child(std::process::Child);
impl Drop for Child {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

use util::rig::key_path;

fn emulator(args: &[&str]) -> (Child, SocketAddr) {
    let mut cmd = bin();
    cmd.args(["emulate", "--listen", "127.0.0.1:0", "--rig", "mapaman"])
        .arg("--rig-key-file")
        .arg(key_path())
        .args(args);
    let (child, line) = util::first_line(cmd);
    (Child(child), util::udp_address(&line))
}

/// Opens a session with the rig at `to` from `socket` and sends it `DISABLE` for `ms`; how many
/// sensor frames of the session came back.
fn converse(socket: &UdpSocket, to: SocketAddr, ms: u64, seq: &mut u32) -> usize {
    let word = (Controlword(Controlword::DISABLE), [0.0; 3]);
    util::rig::converse(
        controller::rig::RigKind::Mapaman,
        socket,
        to,
        &util::rig::key().auth(),
        word,
        ms,
        seq,
    )
    .0
}

/// Regression: `labconsole emulate` obeyed whoever sent the last datagram.
#[test]
fn the_emulator_serves_one_client_until_it_is_silent() {
    let _guard = util::timing_bound();
    let (_emu, addr) = emulator(&[]);
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    a.connect(addr).unwrap();
    let (mut sa, mut sb) = (0, 0);
    assert!(converse(&a, addr, 200, &mut sa) > 50);
    // While A speaks, B is ignored.
    let handle = {
        let a = a.try_clone().unwrap();
        std::thread::spawn(move || converse(&a, addr, 400, &mut sa))
    };
    std::thread::sleep(Duration::from_millis(50));
    let got_b = converse(&b, addr, 250, &mut sb);
    let got_a = handle.join().unwrap();
    assert_eq!(got_b, 0, "the second client was served");
    assert!(got_a > 200, "{got_a}");
    // A went silent: after the command timeout, B is served.
    std::thread::sleep(Duration::from_millis(150));
    assert!(converse(&b, addr, 200, &mut sb) > 50);
}

/// Link faults injected by the emulator, and the console's reaction during a real run.
#[test]
fn link_faults_from_the_emulator() {
    let _guard = util::timing_bound();
    let cases: &[(&str, bool, &str)] = &[
        // Loss of a third of the frames, duplicates, reordering, 20 ms of latency: the run
        // completes.
        ("loss:p=0.3,at_s=0.5", true, ""),
        ("duplicate:p=0.5,at_s=0.5", true, ""),
        ("reorder:p=0.3,at_s=0.5", true, ""),
        // A reboot mid-run: the drive lost its state; a fault, named.
        ("restart:at_s=1.5", false, "restarted"),
        ("delay:ms=20,at_s=0.5", true, ""),
        // A link that stops for longer than the watchdog: a fault, named.
        ("loss:p=1,at_s=1.5,duration_s=0.2", false, "No sensor data"),
    ];
    let threads: Vec<_> = cases
        .iter()
        .map(|&(spec, completes, why)| {
            std::thread::spawn(move || {
                let (_emu, addr) = emulator(&["--inject", spec]);
                let out = bin()
                    .args(["run", "--rig", "mapaman", "--plant"])
                    .arg(format!("udp://{addr}"))
                    .arg("--rig-key-file")
                    .arg(key_path())
                    .args([
                        "--trajectory",
                        "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=2",
                        "--json",
                    ])
                    .output()
                    .unwrap();
                let err = String::from_utf8_lossy(&out.stderr).to_string();
                assert_eq!(out.status.success(), completes, "{spec}: {err}");
                if !completes {
                    assert!(err.contains(why), "{spec}: {err}");
                }
            })
        })
        .collect();
    for t in threads {
        t.join().unwrap();
    }
}

/// Every sensor fault kind over REST trips its documented check, names sensor and joint, and
/// a reset after `DELETE /api/faults` brings the console back.
#[test]
fn rest_fault_injection_trips_and_resets() {
    let _guard = util::timing_bound();
    let s = Server::start("mapaman");
    let cases: &[(Value, &str)] = &[
        (
            json!({"fault": "nan", "sensor": "rocker", "joint": 1}),
            "rocker encoder of joint 1",
        ),
        (json!({"fault": "nan", "sensor": "imu", "joint": 2}), "IMU"),
        (
            json!({"fault": "jump", "sensor": "motor", "joint": 3, "size_deg": 10}),
            "jumped",
        ),
        (
            json!({"fault": "dropout", "sensor": "motor", "joint": 1}),
            "motor encoder of joint 1 delivered no reading",
        ),
        (
            json!({"fault": "dropout", "sensor": "strut", "joint": 3}),
            "strut encoder of joint 3 delivered no reading",
        ),
        (
            json!({"fault": "dropout", "sensor": "imu", "joint": 1}),
            "IMU delivered no fresh",
        ),
        (
            json!({"fault": "bias", "sensor": "rocker", "joint": 2, "offset_deg": 4}),
            "disagree",
        ),
        (
            json!({"fault": "noise", "sensor": "motor", "joint": 2, "sigma_deg": 20}),
            "joint 2",
        ),
    ];
    for (body, want) in cases {
        let (code, doc) = s.call("POST", "/api/faults", Some(body.clone()));
        assert_eq!(code, 201, "{body}: {doc}");
        assert_eq!(s.get("/api/faults")["faults"].as_array().unwrap().len(), 1);
        let st = wait_status(&s, 2.0, faulted);
        let why = st["fault"].as_str().unwrap_or_default();
        assert!(why.contains(want), "{body}: {st}");
        let (code, _) = s.call("DELETE", "/api/faults", None);
        assert_eq!(code, 200);
        std::thread::sleep(Duration::from_millis(100));
        let (code, doc) = s.call("POST", "/api/reset", None);
        assert_eq!(code, 200, "{doc}");
        let st = wait_status(&s, 2.0, |st| st["state"] == "idle");
        assert_eq!(st["state"], "idle", "{body}: {st}");
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(s.get("/api/status")["state"], "idle", "{body}");
    }
    // Bad requests change nothing.
    for bad in [
        json!({"fault": "melt", "sensor": "motor", "joint": 1}),
        json!({"fault": "stuck", "sensor": "tablet", "joint": 1}),
        json!({"fault": "stuck", "sensor": "motor", "joint": 4}),
        json!({"fault": "stuck", "sensor": "motor", "joint": 1, "at_s": -1}),
        json!({"fault": "stuck", "sensor": "motor", "joint": 1, "p": 0.5}),
        json!({"fault": "loss", "p": 0.5}),
        json!({"fault": "stuck", "sensor": ["motor"], "joint": 1}),
        json!({"sensor": "motor", "joint": 1}),
    ] {
        let (code, doc) = s.call("POST", "/api/faults", Some(bad.clone()));
        assert_error(code, &doc, 422, "invalid_fault");
    }
    assert!(s.get("/api/faults")["faults"]
        .as_array()
        .unwrap()
        .is_empty());
    let (code, doc) = s.call_as(
        "POST",
        "/api/faults",
        Some(json!({"fault": "nan", "sensor": "motor", "joint": 1})),
        None,
    );
    assert_error(code, &doc, 401, "unauthorized");
    assert_eq!(s.get("/api/status")["state"], "idle");
}

/// The panic guard end to end: the loop dies, the rig is held, the status says so, every
/// mutation answers 503 `control_down`.
#[test]
fn a_dead_control_thread_is_reported_and_refuses_mutations() {
    let _guard = util::timing_bound();
    let s = Server::start("rrr3");
    let (code, doc) = s.call("POST", "/api/faults", Some(json!({"fault": "panic"})));
    assert_eq!(code, 201, "{doc}");
    let st = wait_status(&s, 3.0, |st| st["loop"]["alive"] == false);
    assert_eq!(st["loop"]["alive"], false, "{st}");
    assert_eq!(st["state"], "fault");
    assert!(st["fault"]
        .as_str()
        .unwrap()
        .contains("control thread stopped"));
    for (m, p, b) in [
        ("PUT", "/api/gains", Some(json!({"dual": {"kp": 50}}))),
        ("PUT", "/api/strategy", Some(json!({"strategy": "single"}))),
        ("POST", "/api/reset", None),
        ("POST", "/api/estop", None),
        (
            "POST",
            "/api/run",
            Some(json!({"trajectory": "circle:radius_mm=40,speed_mm_s=21"})),
        ),
    ] {
        let (code, doc) = s.call(m, p, b);
        assert_error(code, &doc, 503, "control_down");
    }
    // Reads still work.
    assert_eq!(s.get("/api/health")["status"], "ok");
}

/// Regression: no `fault` event was ever sent. Entering fault is a `fault` frame with the
/// sentence; the e-stop too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fault_is_its_own_websocket_frame() {
    let _guard = util::timing_bound();
    use futures_util::StreamExt;
    let s = Server::start("mapaman");
    let url = format!("ws://{}/ws", s.addr);
    let (mut ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    // The socket is open: the frame will wait in it while this (short, blocking) call runs.
    let (code, _) = s.call(
        "POST",
        "/api/faults",
        Some(json!({"fault": "nan", "sensor": "strut", "joint": 2})),
    );
    assert_eq!(code, 201);
    let t0 = Instant::now();
    let mut got = None;
    while t0.elapsed() < Duration::from_secs(5) {
        let Ok(Some(Ok(m))) = tokio::time::timeout(Duration::from_secs(1), ws.next()).await else {
            continue;
        };
        let v: Value = serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
        if v["type"] == "fault" {
            got = Some(v);
            break;
        }
    }
    let f = got.expect("a fault frame");
    assert_eq!(f["state"], "fault");
    assert!(
        f["fault"]
            .as_str()
            .unwrap()
            .contains("strut encoder of joint 2"),
        "{f}"
    );
}

/// `--inject` refuses what it cannot do with exit code 2 and a sentence: unknown kinds,
/// sensors the rig lacks, out-of-range values, link faults on `run`, `panic` on `emulate`.
#[test]
fn bad_inject_specs_exit_2() {
    let _guard = util::timing_bound();
    for args in [
        vec![
            "run",
            "--rig",
            "mapaman",
            "--inject",
            "melt:sensor=motor,joint=1",
        ],
        vec![
            "run",
            "--rig",
            "mapaman",
            "--inject",
            "stuck:sensor=tablet,joint=1",
        ],
        vec!["run", "--rig", "rrr3", "--inject", "nan:sensor=imu,joint=1"],
        vec![
            "run",
            "--rig",
            "mapaman",
            "--inject",
            "jump:sensor=motor,joint=9,size_deg=3",
        ],
        vec![
            "run",
            "--rig",
            "mapaman",
            "--inject",
            "noise:sensor=motor,joint=1,sigma_deg=nan",
        ],
        vec!["run", "--rig", "mapaman", "--inject", "loss:p=0.5"],
        vec!["emulate", "--rig", "mapaman", "--inject", "panic"],
        vec!["emulate", "--rig", "mapaman", "--inject", "loss:p=2"],
        vec!["emulate", "--rig", "mapaman", "--inject", "delay:ms=-5"],
    ] {
        let out = bin().args(&args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("--inject"), "{args:?}: {err}");
    }
}

/// Regression: an e-stop pressed 0.1–0.5 ms after a reset sent on another connection was
/// cleared by that reset in 2–3 of 30 tries (the server ordered the two by arrival). A reset
/// names the e-stops its sender has seen (`estop_seq` of the status it acted on); any later one
/// stands.
#[test]
fn a_reset_clears_only_the_estops_its_sender_has_seen() {
    let _guard = util::timing_bound();
    let s = Server::start("rrr3");
    let estop = || assert_eq!(s.call_as("POST", "/api/estop", None, None).0, 200);
    let seq_is = |n: u64| wait_status(&s, 2.0, |st| st["estop_seq"] == n);
    estop();
    let st = seq_is(1);
    assert_eq!(st["state"], "estop", "{st}");
    estop();
    seq_is(2);
    let reset = |body: Option<Value>| s.call("POST", "/api/reset", body);
    let (code, doc) = reset(Some(json!({"estop_seq": 1})));
    assert_error(code, &doc, 409, "estop_pending");
    let (code, doc) = reset(None);
    assert_error(code, &doc, 409, "estop_pending");
    let (code, doc) = reset(Some(json!({"estop_seq": 7})));
    assert_error(code, &doc, 422, "invalid_estop_seq");
    let (code, doc) = reset(Some(json!({"estop_seq": "two"})));
    assert_error(code, &doc, 422, "invalid_body");
    let (code, doc) = reset(Some(json!({"estop_seq": 2, "force": true})));
    assert_error(code, &doc, 422, "invalid_body");
    assert_eq!(s.get("/api/status")["state"], "estop");
    let (code, doc) = reset(Some(json!({"estop_seq": 2})));
    assert_eq!(code, 200, "{doc}");
    assert_eq!(
        wait_status(&s, 2.0, |st| st["state"] == "idle")["state"],
        "idle"
    );
    // The race: a reset that saw N, and an e-stop a fraction of a millisecond later on another
    // connection. Whatever the order they arrive in, an e-stop the reset did not see stands.
    let mut n = 2;
    for k in 0..12u64 {
        estop();
        n += 1;
        seq_is(n);
        let seen = n;
        let delay = Duration::from_micros(100 + 40 * k);
        std::thread::scope(|sc| {
            sc.spawn(|| reset(Some(json!({"estop_seq": seen}))));
            sc.spawn(|| {
                std::thread::sleep(delay);
                estop();
            });
        });
        n += 1;
        let st = seq_is(n);
        assert_eq!(
            st["state"], "estop",
            "try {k}: the later e-stop was cleared: {st}"
        );
        let (code, doc) = reset(Some(json!({"estop_seq": n})));
        assert_eq!(code, 200, "{doc}");
        wait_status(&s, 2.0, |st| st["state"] == "idle");
    }
}
