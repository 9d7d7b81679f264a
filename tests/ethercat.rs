//! EtherCAT end to end: `labconsole run` and `serve` with `--plant ethercat://IFACE` drive,
//! through ethercrab, the chain that `labconsole emulate --ethercat` serves on the other end of
//! a veth pair. The emulator's end lives in a network namespace of its own, the console's in
//! the test's, so the frames never leave the pair. A live run completes on SYNC0 of the
//! distributed clocks and matches the in-process twin; the strategies keep their order; a SubDevice that drops out of OP and a
//! pulled cable fault the run, naming what failed; an e-stop quick-stops every drive; cyclic
//! synchronous position runs the outer loops on a chain a rig description gives in another
//! order, and a console expecting another chain refuses it. Each test
//! runs alone (`cpu_hungry`): a console, its fieldbus thread and the emulator are three
//! real-time loops, which made the timing-bound tests beside them stall in a full suite.

use crate::util;

use serde_json::Value;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

fn ip(args: &[&str]) {
    let out = Command::new("ip")
        .args(args)
        .output()
        .expect("iproute2's ip");
    assert!(
        out.status.success(),
        "ip {}: {} (the EtherCAT tests need root, or CAP_NET_ADMIN and CAP_NET_RAW)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A veth pair: `console` in this namespace, `rig` in namespace `ns`. Removed when dropped.
struct Veth {
    ns: String,
    console: String,
    rig: String,
}

impl Veth {
    fn new() -> Veth {
        static N: AtomicU32 = AtomicU32::new(0);
        let id = format!(
            "{}{}",
            std::process::id() % 100_000,
            N.fetch_add(1, Ordering::SeqCst)
        );
        let v = Veth {
            ns: format!("lcec{id}"),
            console: format!("lce{id}a"),
            rig: format!("lce{id}b"),
        };
        ip(&["netns", "add", &v.ns]);
        ip(&[
            "link", "add", &v.console, "type", "veth", "peer", "name", &v.rig, "netns", &v.ns,
        ]);
        ip(&["link", "set", &v.console, "up"]);
        ip(&["-n", &v.ns, "link", "set", &v.rig, "up"]);
        v
    }

    /// The rig's end down (a pulled cable) or up.
    fn cable(&self, up: bool) {
        ip(&[
            "-n",
            &self.ns,
            "link",
            "set",
            &self.rig,
            if up { "up" } else { "down" },
        ]);
    }
}

impl Drop for Veth {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["link", "del", &self.console])
            .output();
        let _ = Command::new("ip").args(["netns", "del", &self.ns]).output();
    }
}

/// The emulator in the rig's namespace, killed when dropped.
struct Emulator(Child);

impl Drop for Emulator {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn emulator(v: &Veth, rig: &str, extra: &[&str]) -> Emulator {
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &v.ns])
        .arg(env!("CARGO_BIN_EXE_labconsole"))
        .args(["emulate", "--rig", rig, "--ethercat", &v.rig])
        .args(["--duration-s", "120"])
        .args(extra);
    let (child, line) = util::first_line(cmd);
    assert!(line.contains("ethercat://"), "{line}");
    Emulator(child)
}

/// `labconsole run` against the chain. A run the console ended because its own loop stalled
/// (the VM this suite runs on was descheduled for longer than the command timeout: the
/// console's correct answer to a stall, but not what these tests are about) is run again, twice
/// at most; any other outcome is the run's.
fn run(v: &Veth, rig: &str, extra: &[&str]) -> (std::process::Output, Value) {
    let mut tries = 0;
    loop {
        let out = bin()
            .args([
                "run",
                "--rig",
                rig,
                "--plant",
                &format!("ethercat://{}", v.console),
                "--json",
            ])
            .args(extra)
            .output()
            .unwrap();
        let doc: Value = serde_json::from_slice(&out.stdout).unwrap_or(Value::Null);
        let stalled = doc["fault_code"] == "communication_lost"
            && doc["fault"]
                .as_str()
                .is_some_and(|f| f.contains("its loop stalled"));
        tries += 1;
        if !stalled || tries == 3 {
            return (out, doc);
        }
        eprintln!("the console's loop stalled (a descheduled VM): running it again");
    }
}

fn rms(doc: &Value, strategy: &str, source: &str, axis: &str) -> f64 {
    doc["strategies"][strategy]["metrics"][source][axis]["rms"]
        .as_f64()
        .unwrap_or_else(|| panic!("{strategy} {source} {axis}: {doc}"))
}

#[test]
fn a_live_run_through_ethercrab_completes_as_on_the_twin_and_keeps_the_strategies_order() {
    let _guard = util::cpu_hungry();
    let v = Veth::new();
    let _emu = emulator(&v, "mapaman", &[]);
    let sine = "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=2";
    let (out, doc) = run(&v, "mapaman", &["--trajectory", sine]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(doc["outcome"], "completed", "{doc}");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("is in OP (cst; distributed clocks: SYNC0 every 1000 µs)"),
        "{err}"
    );
    let (out, twin) = {
        let o = bin()
            .args([
                "run",
                "--rig",
                "mapaman",
                "--plant",
                "sim",
                "--json",
                "--trajectory",
                sine,
            ])
            .output()
            .unwrap();
        let d: Value = serde_json::from_slice(&o.stdout).unwrap();
        (o, d)
    };
    assert!(out.status.success());
    for axis in ["roll_deg", "pitch_deg", "heave_mm"] {
        let (a, b) = (
            rms(&doc, "dual", "computed", axis),
            rms(&twin, "dual", "computed", axis),
        );
        assert!(
            (a - b).abs() <= 0.05 * b + 0.01,
            "{axis}: EtherCAT {a}, in process {b}"
        );
    }
    // The papers' ride, shortened: the strategies in the twin's order of roll error.
    let ride = "bicycle8:duration_s=10";
    let mut bus = Vec::new();
    for s in ["single", "dual", "double-dual"] {
        let (out, doc) = run(&v, "mapaman", &["--trajectory", ride, "--strategy", s]);
        assert!(
            out.status.success(),
            "{s}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        bus.push((rms(&doc, s, "computed", "roll_deg"), s));
    }
    let trial = bin()
        .args([
            "trial",
            "--rig",
            "mapaman",
            "--trajectory",
            ride,
            "--repeats",
            "1",
            "--json",
        ])
        .output()
        .unwrap();
    let t: Value = serde_json::from_slice(&trial.stdout).unwrap();
    let mut twin: Vec<(f64, &str)> = ["single", "dual", "double-dual"]
        .iter()
        .map(|s| {
            (
                t["strategies"][s]["metrics"]["computed"]["roll_deg"]["rms"]["mean"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                *s,
            )
        })
        .collect();
    bus.sort_by(|a, b| b.0.total_cmp(&a.0));
    twin.sort_by(|a, b| b.0.total_cmp(&a.0));
    let order = |x: &[(f64, &str)]| x.iter().map(|p| p.1.to_string()).collect::<Vec<_>>();
    assert_eq!(order(&bus), order(&twin), "EtherCAT {bus:?}, twin {twin:?}");
}

#[test]
fn a_subdevice_out_of_op_and_a_pulled_cable_fault_the_run_naming_them() {
    let _guard = util::cpu_hungry();
    let v = Veth::new();
    {
        let _emu = emulator(&v, "rrr3", &["--inject", "drop_op:subdevice=2,at_s=2"]);
        let (out, doc) = run(
            &v,
            "rrr3",
            &[
                "--trajectory",
                "sine:axis=x_mm,amplitude=5,freq_hz=0.5,cycles=4",
            ],
        );
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{err}");
        assert_eq!(doc["fault_code"], "fieldbus", "{doc}");
        assert!(err.contains("EtherCAT SubDevice 2 left OP"), "{err}");
    }
    let _emu = emulator(&v, "rrr3", &[]);
    let child = bin()
        .args([
            "run",
            "--rig",
            "rrr3",
            "--plant",
            &format!("ethercat://{}", v.console),
            "--json",
        ])
        .args([
            "--trajectory",
            "sine:axis=x_mm,amplitude=5,freq_hz=0.5,cycles=4",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2000));
    let cut = Instant::now();
    v.cable(false);
    let out = child.wait_with_output().unwrap();
    let ended = cut.elapsed();
    v.cable(true);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    let code = doc["fault_code"].as_str().unwrap_or("");
    assert!(code == "fieldbus" || code == "communication_lost", "{doc}");
    assert!(ended < Duration::from_secs(2), "{ended:?}");
}

/// Polls the status until `pred` holds (5 s at most).
fn wait(s: &util::Server, pred: &dyn Fn(&Value) -> bool, what: &str) -> Value {
    let t0 = Instant::now();
    loop {
        let st = s.get("/api/status");
        if pred(&st) {
            return st;
        }
        assert!(t0.elapsed() < Duration::from_secs(5), "{what}: {st}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Starts a run on the console and waits for its drives to enable.
fn run_enabled(s: &util::Server) {
    let (code, doc) = s.call(
        "POST",
        "/api/run",
        Some(serde_json::json!({"trajectory": "sine:axis=x_mm,amplitude=5,freq_hz=0.5,cycles=4"})),
    );
    assert_eq!(code, 202, "{doc}");
    wait(s, &|st| st["drive"] == "operation_enabled", "enabled");
}

/// Under CSP, an e-stop quick-stops every drive and switches them off; after a reset a run enables them
/// again. A drive whose SubDevice fell out of OP faults the run; a reset brings the SubDevice
/// back to OP and clears the drive's fault, and the next run enables it.
#[test]
fn an_estop_quick_stops_every_drive_and_a_reset_brings_the_chain_back() {
    let _guard = util::cpu_hungry();
    let v = Veth::new();
    let _emu = emulator(&v, "rrr3", &["--inject", "drop_op:subdevice=3,at_s=4"]);
    let dir = tempfile::tempdir().unwrap();
    let plant = format!("ethercat://{}", v.console);
    // Under cyclic synchronous position (the run's test has torque): the status and the rig
    // say so.
    let args = ["--plant", &plant, "--drive-mode", "csp"];
    let s = util::Server::start_with("rrr3", &dir.path().join("t.sqlite"), &args);
    assert_eq!(s.get("/api/rig")["drive_mode"], "csp");
    assert_eq!(s.get("/api/rig")["strategy_drive_modes"]["dual"][2], "csp");
    run_enabled(&s);
    assert_eq!(s.get("/api/status")["drive_mode"], "csp");
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(s.call("POST", "/api/estop", None).0, 200);
    let st = wait(&s, &|st| st["drive"] == "switch_on_disabled", "stopped");
    assert_eq!(st["fault_code"], "estop", "{st}");
    let seq = st["estop_seq"].clone();
    let (code, doc) = s.call(
        "POST",
        "/api/reset",
        Some(serde_json::json!({"estop_seq": seq})),
    );
    assert_eq!(code, 200, "{doc}");
    wait(&s, &|st| st["state"] == "idle", "idle");
    // The emulator takes SubDevice 3 out of OP 4 s after it started.
    run_enabled(&s);
    let st = wait(&s, &|st| st["fault_code"] == "fieldbus", "the drop-out");
    assert!(
        st["fault"].as_str().unwrap_or("").contains("SubDevice 3"),
        "{st}"
    );
    let (code, doc) = s.call("POST", "/api/reset", None);
    assert_eq!(code, 200, "{doc}");
    wait(&s, &|st| st["state"] == "idle", "idle after the reset");
    run_enabled(&s);
}

/// A chain in another order than the emulator's own, its encoders on other objects: the drive
/// of joint 1 third, the IMU second, the link and strut encoders on 0x3000:01 and :02 at 2^18
/// counts, joint 2's drive with no serial (any drive of its product will do).
fn shuffled() -> String {
    let mut doc = String::from("rig = \"mapaman\"\n");
    for (joint, position, serial) in [(1, 3, "serial = 1\n"), (2, 1, ""), (3, 4, "serial = 3\n")] {
        doc += &format!(
            "\n[[drive]]\njoint = {joint}\nposition = {position}\nvendor = 0x4C430001\n\
             product = 0x402\n{serial}\
             link_encoder = {{ index = 0x3000, subindex = 1, counts_per_rev = 262144 }}\n\
             strut_encoder = {{ index = 0x3000, subindex = 2, counts_per_rev = 262144 }}\n\
             encoder_status = {{ index = 0x3001 }}\n"
        );
    }
    doc + "\n[sensor]\nposition = 2\nvendor = 0x4C430001\nproduct = 0x1400\n"
}

/// Cyclic synchronous position on a chain that a rig description gives: the drives close the
/// motor loop, the console its outer loops on their targets (as the papers' Galil did); the
/// dual loops still take out the backlash the motor encoder cannot see, and the run reports
/// the mode. A console that expects the emulator's own chain refuses this one, naming the
/// SubDevice that differs.
#[test]
fn cyclic_synchronous_position_on_a_described_chain_keeps_the_dual_loops_gain() {
    let _guard = util::cpu_hungry();
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("rig.toml");
    std::fs::write(&file, shuffled()).unwrap();
    let file = file.to_str().unwrap();
    let v = Veth::new();
    let _emu = emulator(&v, "mapaman", &["--rig-description", file]);
    let (out, doc) = run(&v, "mapaman", &["--trajectory", "step"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("SubDevice 1 is `labconsole drive j2`") && err.contains("joint 1"),
        "{err}"
    );
    assert_eq!(doc, Value::Null);
    let ride = "bicycle8:duration_s=10";
    let mut roll = Vec::new();
    for s in ["single", "dual", "double-dual"] {
        let args = [
            "--trajectory",
            ride,
            "--strategy",
            s,
            "--drive-mode",
            "csp",
            "--rig-description",
            file,
        ];
        let (out, doc) = run(&v, "mapaman", &args);
        assert!(
            out.status.success(),
            "{s}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert_eq!(doc["drive_mode"], "csp", "{doc}");
        assert_eq!(doc["outcome"], "completed", "{doc}");
        roll.push(rms(&doc, s, "computed", "roll_deg"));
    }
    // Measured (`scripts/ethercat-modes`): single 0.55°, dual 0.41°, double-dual 0.41–0.43°
    // (under CST 1.31°, 0.88°, 0.40°). The drive's own integral takes out the friction error that the task-space
    // integral takes out under CST, so the two outer loops end level under CSP; the link-side
    // loop's gain over the motor encoder alone remains.
    for outer in &roll[1..] {
        assert!(
            *outer < 0.9 * roll[0],
            "single, dual, double-dual: {roll:?}"
        );
    }
}

/// The fieldbus options are checked before any interface is touched: each refusal is exit 2
/// with a sentence naming the option (no root needed, no chain reached).
#[test]
fn bad_fieldbus_options_exit_2_with_a_sentence() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p.to_str().unwrap().to_string()
    };
    let good = write("good.toml", shuffled());
    // The good description with one edit.
    let edit = |name: &str, from: &str, to: &str| write(name, shuffled().replacen(from, to, 1));
    let twice = edit("twice.toml", "joint = 3", "joint = 2");
    let unknown = edit("unknown.toml", "serial = 1", "serail = 1");
    let negative = edit("negative.toml", "product = 0x402", "product = -1");
    let far = edit("far.toml", "position = 4", "position = 9");
    let mapped = edit("mapped.toml", "0x3001", "0x6041");
    let strut = "strut_encoder = { index = 0x3000, subindex = 2, counts_per_rev = 262144 }\n";
    let no_strut = edit("strut.toml", strut, "");
    let chain = ["--plant", "ethercat://lcenone0"];
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["run", "--drive-mode", "csp"],
            "are for an EtherCAT chain",
        ),
        (
            vec!["run", "--rig-description", &good],
            "are for an EtherCAT chain",
        ),
        (vec!["run", "--drive-mode", "cso"], "--drive-mode takes cst"),
        (
            vec!["run", "--rig-description", "/nonexistent/rig.toml"],
            "cannot read it",
        ),
        (vec!["run", "--rig-description", &twice], "joint 2 has two"),
        (
            vec!["run", "--rig-description", &unknown],
            "unknown field `serail`",
        ),
        (vec!["run", "--rig-description", &negative], "invalid value"),
        (
            vec!["run", "--rig-description", &far],
            "positions must be 1 to 4",
        ),
        (vec!["run", "--rig-description", &mapped], "carry already"),
        (
            vec!["run", "--rig-description", &no_strut],
            "needs a link_encoder and a strut_encoder",
        ),
        (
            vec!["run", "--rig", "rrr3", "--rig-description", &good],
            "not this console's `rrr3`",
        ),
        (
            vec!["serve", "--rig-description", &twice],
            "joint 2 has two",
        ),
        (
            vec![
                "emulate",
                "--ethercat",
                "lcenone0",
                "--rig-description",
                &twice,
            ],
            "joint 2 has two",
        ),
    ];
    for (args, says) in &cases {
        let mut cmd = bin();
        cmd.args(args);
        let sim_only = args.iter().any(|a| *a == "csp" || *a == good.as_str())
            && says.contains("EtherCAT chain");
        if args[0] != "emulate" && !sim_only {
            cmd.args(chain);
        }
        let out = cmd.output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // The EtherCAT emulator's injections: only drop_op, with a SubDevice 1 to 4 and a time.
    for inject in [
        "drop_op:subdevice=9,at_s=1",
        "drop_op:subdevice=0,at_s=1",
        "drop_op:subdevice=2,at_s=-1",
        "drop_op:subdevice=2,at_s=nan",
        "drop_op:subdevice=2",
        "drop_op:subdevice=2,at_s=1,extra=3",
        "drop_op:",
        "loss:p=0.2,at_s=1",
    ] {
        let out = bin()
            .args(["emulate", "--ethercat", "lcenone0", "--inject", inject])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{inject}: {err}");
        assert!(
            err.contains("drop_op:subdevice=N,at_s=T"),
            "{inject}: {err}"
        );
    }
    let out = bin()
        .args(["serve", "--drive-mode", "csp", "--bind", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let out = bin()
        .args(["emulate", "--rig-description", &good])
        .output()
        .unwrap();
    assert_eq!(
        out.status.code(),
        Some(2),
        "clap: --rig-description needs --ethercat"
    );
}
