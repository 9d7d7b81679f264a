//! The live rig from the outside: `labconsole run` in real time on the in-process plant and over
//! UDP against `labconsole emulate`, including the emulator dying mid-run.

use serde_json::Value;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

/// An emulator process, killed when dropped (also when a test fails).
struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts an emulator on a free loopback port; returns it and its address.
fn emulator(rig: &str) -> (Emulator, String) {
    let mut child = bin()
        .args(["emulate", "--listen", "127.0.0.1:0", "--rig", rig])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the emulator starts");
    let mut line = String::new();
    let stderr = child.stderr.take().unwrap();
    BufReader::new(stderr).read_line(&mut line).unwrap();
    let addr = line
        .split("udp://")
        .nth(1)
        .and_then(|s| s.split_whitespace().next())
        .unwrap_or_else(|| panic!("no address in `{line}`"))
        .to_string();
    (Emulator(child), addr)
}

#[test]
fn a_short_live_run_on_the_simulated_rig_completes_in_real_time() {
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
    let (mut emu, addr) = emulator("mapaman");
    let plant = format!("udp://{addr}");
    let run = bin()
        .args([
            "run",
            "--rig",
            "mapaman",
            "--plant",
            &plant,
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
    let (emu, addr) = emulator("rrr3");
    let plant = format!("udp://{addr}");
    // The wrong rig is refused before anything moves.
    let out = bin()
        .args(["run", "--rig", "mapaman", "--plant", &plant])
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
