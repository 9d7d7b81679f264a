//! The portable C agent of the rig protocol (`examples/rig-agent/`), built with the system C
//! compiler and run against the console, through the same checks as `labconsole emulate`:
//! each check below runs once against the emulator and once against the agent. A handshake
//! and a live run; no motion without the key or an explicit enable; one console at a time;
//! a stalled console faults and the drive stays stopped; a quick stop and a disable; hostile
//! datagrams change nothing.

use crate::util;

use controller::live::drive::{Controlword, DriveState};
use controller::live::protocol::{self, Header, Kind};
use controller::rig::RigKind;
use serde_json::Value;
use std::net::{SocketAddr, UdpSocket};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use util::rig::key_path;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
}

/// A rig process (the agent or the emulator), killed when dropped.
struct Rig {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Rig {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `cmd`, which prints its `udp://HOST:PORT` on its first line of standard error.
fn start(cmd: Command) -> Rig {
    let (child, line) = util::first_line(cmd);
    Rig {
        child,
        addr: util::udp_address(&line),
    }
}

/// The agent, built once per test binary with `make` and the system C compiler (warnings are
/// errors, C99, pedantic).
fn agent_binary() -> PathBuf {
    static BUILT: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    BUILT
        .get_or_init(|| {
            let dir = tempfile::tempdir().unwrap();
            let src = concat!(env!("CARGO_MANIFEST_DIR"), "/examples/rig-agent");
            let out = Command::new("make")
                .args(["-C", src, "--no-print-directory"])
                .arg(format!("BUILD={}", dir.path().display()))
                .output()
                .expect("make runs");
            assert!(
                out.status.success(),
                "the agent does not build: {}{}",
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
            let path = dir.path().join("rig-agent");
            (dir, path)
        })
        .1
        .clone()
}

fn agent() -> Rig {
    let mut c = Command::new(agent_binary());
    c.args(["--listen", "127.0.0.1:0", "--rig-key-file"])
        .arg(key_path());
    start(c)
}

fn emulator() -> Rig {
    let mut c = bin();
    c.args(["emulate", "--listen", "127.0.0.1:0", "--rig", "rrr3"])
        .arg("--rig-key-file")
        .arg(key_path());
    start(c)
}

const RIG: RigKind = RigKind::Rrr3;
const CIRCLE: &str = "sine:axis=y_mm,amplitude=5,freq_hz=1,cycles=2";
/// Long enough to be stopped in the middle of.
const LONG: &str = "sine:axis=x_mm,amplitude=5,freq_hz=0.5,cycles=4";

fn run_cmd(rig: &str, addr: SocketAddr, extra: &[&str]) -> Command {
    let mut c = bin();
    c.args(["run", "--rig", rig, "--plant"])
        .arg(format!("udp://{addr}"))
        .arg("--rig-key-file")
        .arg(key_path())
        .args(extra);
    c
}

/// The wrong rig is refused before anything moves; a live run completes, on the path.
fn check_run(addr: SocketAddr) {
    let out = run_cmd("mapaman", addr, &[]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("is a rrr3"));
    let out = run_cmd("rrr3", addr, &["--trajectory", CIRCLE, "--json"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["outcome"], "completed", "{doc}");
    let tab = doc["strategies"]["dual"]["metrics"]["tablet"]["path_mm"]["rms"]
        .as_f64()
        .unwrap();
    assert!(tab > 0.0 && tab < 5.0, "{tab}");
}

fn check_no_motion_without_key_or_enable(addr: SocketAddr) {
    no_motion_without_key_or_enable(RIG, addr);
}

/// Without the key nothing answers; with it, voltages without an enable move nothing (the
/// `rig` at `addr`; `live::` runs it on the MaPaMan-I emulator too).
pub(crate) fn no_motion_without_key_or_enable(rig: RigKind, addr: SocketAddr) {
    let intruder = protocol::Auth::new(b"not the rig's key at all, sorry");
    let volts = [12.0, -12.0, 12.0];
    let every = Controlword(Controlword::ENABLE);
    assert!(util::rig::session_frame(rig, addr, &intruder, every, volts, 300).is_none());
    let key = util::rig::key().auth();
    let (before, d) = util::rig::session_frame(rig, addr, &key, Controlword(0), volts, 100)
        .expect("a keyed console is answered");
    assert_eq!(d.state, DriveState::SwitchOnDisabled);
    let (after, d) = util::rig::session_frame(rig, addr, &key, Controlword(0), volts, 300).unwrap();
    assert_eq!(d.state, DriveState::SwitchOnDisabled);
    for k in 0..3 {
        assert!(
            (after.motor[k] - before.motor[k]).abs() < 0.2f64.to_radians(),
            "{:?} -> {:?}",
            before.motor,
            after.motor
        );
    }
}

/// While one console speaks, another is not served; once it has been silent past the command
/// timeout, the other is.
fn check_one_console_at_a_time(addr: SocketAddr) {
    let word = (Controlword(Controlword::DISABLE), [0.0; 3]);
    let talk = move |s: &UdpSocket, ms, seq: &mut u32| {
        util::rig::converse(RIG, s, addr, &util::rig::key().auth(), word, ms, seq).0
    };
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    let (mut sa, mut sb) = (0, 0);
    assert!(talk(&a, 200, &mut sa) > 50);
    let handle = {
        let a = a.try_clone().unwrap();
        std::thread::spawn(move || talk(&a, 400, &mut sa))
    };
    std::thread::sleep(Duration::from_millis(50));
    let got_b = talk(&b, 250, &mut sb);
    let got_a = handle.join().unwrap();
    assert_eq!(got_b, 0, "the second console was served");
    assert!(got_a > 200, "{got_a}");
    std::thread::sleep(Duration::from_millis(150));
    assert!(talk(&b, 200, &mut sb) > 50);
}

/// Sends one command from `s` under `auth`.
fn send_command(s: &UdpSocket, to: SocketAddr, auth: &protocol::Auth, seq: u32, word: u8) {
    let mut b = [0u8; protocol::MAX_LEN];
    let h = Header {
        kind: Kind::Command,
        rig: RIG,
        flags: word,
        seq,
        ack: 0,
        t_us: 0,
        boot: 1,
    };
    let n = protocol::encode_command(&mut b, &h, Controlword(word), [0.0; 3], auth);
    s.send_to(&b[..n], to).unwrap();
}

/// Opens a session from `s`: its key.
fn open_session(s: &UdpSocket, to: SocketAddr) -> protocol::Auth {
    let key = util::rig::key().auth();
    let nonce = [0x42u8; protocol::NONCE_LEN];
    let h = Header {
        kind: Kind::Hello,
        rig: RIG,
        flags: 0,
        seq: 1,
        ack: 0,
        t_us: 0,
        boot: 1,
    };
    let mut b = [0u8; protocol::MAX_LEN];
    let n = protocol::encode_hello(&mut b, &h, &nonce, &key);
    s.set_read_timeout(Some(Duration::from_millis(200)))
        .unwrap();
    s.send_to(&b[..n], to).unwrap();
    let mut rb = [0u8; 512];
    loop {
        let n = s.recv(&mut rb).expect("a welcome");
        if let Ok(protocol::Packet::Welcome {
            nonce: theirs,
            echo,
            ..
        }) = protocol::decode(&rb[..n])
        {
            if echo == nonce && key.verify(&rb[..n]) {
                return key.session(&nonce, &theirs);
            }
        }
    }
}

/// The newest drive state in the session frames that `s` has received.
fn newest_state(s: &UdpSocket, auth: &protocol::Auth) -> Option<DriveState> {
    let mut rb = [0u8; 512];
    let mut state = None;
    s.set_nonblocking(true).unwrap();
    while let Ok(n) = s.recv(&mut rb) {
        if let Ok(protocol::Packet::Sensors { drive, .. }) = protocol::decode(&rb[..n]) {
            if auth.verify(&rb[..n]) {
                state = Some(drive);
            }
        }
    }
    s.set_nonblocking(false).unwrap();
    state
}

/// Commands under the session's own key from another address (a spoofed or replayed
/// sender) are not obeyed: ENABLEs from B leave A's drive disabled; two from A and then a
/// voltage start the sequence over; three from A enable it.
fn check_spoofed_commands(addr: SocketAddr) {
    let a = UdpSocket::bind("127.0.0.1:0").unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").unwrap();
    let auth = open_session(&a, addr);
    send_command(&a, addr, &auth, 2, Controlword::DISABLE);
    for seq in 3..20 {
        send_command(&b, addr, &auth, seq, Controlword::ENABLE);
        std::thread::sleep(Duration::from_millis(1));
    }
    send_command(&a, addr, &auth, 20, 0);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(newest_state(&a, &auth), Some(DriveState::SwitchOnDisabled));
    // Two ENABLEs and then anything else: the sequence starts over.
    for (seq, word) in [
        (21, Controlword::ENABLE),
        (22, Controlword::ENABLE),
        (23, 0),
    ] {
        send_command(&a, addr, &auth, seq, word);
        std::thread::sleep(Duration::from_millis(3));
    }
    std::thread::sleep(Duration::from_millis(10));
    assert_eq!(newest_state(&a, &auth), Some(DriveState::SwitchOnDisabled));
    for seq in 31..45 {
        send_command(&a, addr, &auth, seq, Controlword::ENABLE);
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(10));
    assert_eq!(newest_state(&a, &auth), Some(DriveState::OperationEnabled));
    send_command(&a, addr, &auth, 46, Controlword::DISABLE);
}

/// Three ENABLEs enable; a quick stop ends in `switch_on_disabled` on the drive's own after
/// its profile; a DISABLE is at once; a console that goes silent leaves a latched `fault`
/// (code 1) that only a FAULT_RESET clears.
fn check_enable_stop_and_timeout(addr: SocketAddr) {
    let key = util::rig::key().auth();
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut seq = 0;
    let mut say = |w: u8, v: f64, ms| {
        util::rig::converse(RIG, &s, addr, &key, (Controlword(w), [v; 3]), ms, &mut seq)
            .1
            .expect("frames")
    };
    let (_, d) = say(Controlword::FAULT_RESET | Controlword::DISABLE, 0.0, 60);
    assert_eq!(d.state, DriveState::SwitchOnDisabled);
    let (_, d) = say(Controlword::ENABLE, 0.0, 60);
    assert_eq!(d.state, DriveState::OperationEnabled);
    let (_, d) = say(Controlword::QUICK_STOP, 5.0, 30);
    assert_eq!(d.state, DriveState::QuickStopActive);
    let (_, d) = say(Controlword::QUICK_STOP, 5.0, 400);
    assert_eq!(d.state, DriveState::SwitchOnDisabled, "the stop ends");
    let (_, d) = say(Controlword::ENABLE, 0.0, 60);
    assert_eq!(d.state, DriveState::OperationEnabled);
    // 50 ms: well inside a quick stop's 0.1 s hold at standstill, so only an immediate
    // disable can be off by then (10 ms left a loaded machine one frame from before it).
    let (_, d) = say(Controlword::DISABLE, 0.0, 50);
    assert_eq!(
        d.state,
        DriveState::SwitchOnDisabled,
        "a disable is at once"
    );
    let (_, d) = say(Controlword::ENABLE, 0.0, 60);
    assert_eq!(d.state, DriveState::OperationEnabled);
    std::thread::sleep(Duration::from_millis(400));
    let (_, d) = say(0, 0.0, 20);
    assert_eq!(d.state, DriveState::Fault, "the timeout latches");
    assert_eq!(d.fault.map(|f| f.byte()), Some(1));
    let (_, d) = say(Controlword::ENABLE, 0.0, 60);
    assert_eq!(d.state, DriveState::Fault, "only a fault reset clears it");
    let (_, d) = say(Controlword::FAULT_RESET, 0.0, 50);
    assert_eq!(d.state, DriveState::SwitchOnDisabled);
    assert_eq!(d.fault, None);
}

/// A stalled console (SIGSTOP 0.24 s) faults as it wakes; the rig stays stopped for the next.
fn check_stalled_console(addr: SocketAddr) {
    let run = |extra: &[&str]| run_cmd("rrr3", addr, extra);
    stalled_console_faults(&run, LONG);
}

/// A stalled console (SIGSTOP for 0.24 s, 2.5 s into a run of `trajectory`) faults as it wakes,
/// within 2 s; the drive stays stopped for the next console. `run` builds `labconsole run`
/// against the rig with extra options (`live::` runs it on the MaPaMan-I emulator too).
pub(crate) fn stalled_console_faults(run: &dyn Fn(&[&str]) -> Command, trajectory: &str) {
    let child = run(&["--trajectory", trajectory, "--json"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(2500));
    let pid = child.id().to_string();
    let sig = |s: &str| {
        let ok = Command::new("kill").args([s, &pid]).status().unwrap();
        assert!(ok.success());
    };
    sig("-STOP");
    std::thread::sleep(Duration::from_millis(240));
    sig("-CONT");
    let woke = Instant::now();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("Communication with the rig was lost"), "{err}");
    assert!(woke.elapsed() < Duration::from_secs(2));
    let doc: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(doc["outcome"], "fault");
    assert_eq!(doc["fault_code"], "communication_lost", "{doc}");
    // A second console gets no run out of the rig without a reset.
    let out = run(&["--trajectory", trajectory]).output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("its drive had no command within its timeout"),
        "{err}"
    );
}

/// Seeded hostile datagrams (random bytes, every valid length with bytes flipped, a v2
/// header) never crash the rig nor reach its drive; a v2 datagram gets a v3 heartbeat; a
/// keyed console is served after them.
fn check_hostile_datagrams(addr: SocketAddr) {
    let s = UdpSocket::bind("127.0.0.1:0").unwrap();
    s.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    let key = util::rig::key().auth();
    let mut b = [0u8; protocol::MAX_LEN];
    let h = Header {
        kind: Kind::Command,
        rig: RIG,
        flags: Controlword::ENABLE,
        seq: 1,
        ack: 0,
        t_us: 0,
        boot: 1,
    };
    let n = protocol::encode_command(&mut b, &h, Controlword(Controlword::ENABLE), [9.0; 3], &key);
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    for i in 0..3000 {
        let mut d = b[..n].to_vec();
        match i % 3 {
            0 => {
                let len = (next() % 200) as usize;
                d = (0..len).map(|_| next() as u8).collect();
            }
            1 => {
                let at = (next() as usize) % d.len();
                d[at] ^= 1 << (next() % 8);
            }
            _ => d.truncate((next() as usize) % d.len()),
        }
        let _ = s.send_to(&d, addr);
    }
    // A version-2 header: the answer is a heartbeat of version 3 under the shared key.
    let mut v2 = [0u8; 28];
    v2[..4].copy_from_slice(b"LCRG");
    v2[4] = 2;
    v2[5] = 3;
    v2[6] = 2;
    std::thread::sleep(Duration::from_millis(150));
    let mut rb = [0u8; 512];
    // The heartbeats that answered the flood (commands without a session) are not the answer.
    s.set_nonblocking(true).unwrap();
    while s.recv(&mut rb).is_ok() {}
    s.set_nonblocking(false).unwrap();
    s.send_to(&v2, addr).unwrap();
    let t0 = Instant::now();
    let hb = loop {
        let n = s.recv(&mut rb).expect("an answer to the v2 datagram");
        if let Ok(protocol::Packet::Heartbeat { header }) = protocol::decode(&rb[..n]) {
            assert!(key.verify(&rb[..n]));
            break header;
        }
        assert!(t0.elapsed() < Duration::from_secs(2));
    };
    assert_eq!(hb.rig, RIG);
    let word = (Controlword(Controlword::DISABLE), [0.0; 3]);
    let (frames, last) = util::rig::converse(RIG, &s, addr, &key, word, 200, &mut 7);
    assert!(frames > 50, "{frames}");
    assert_ne!(last.unwrap().1.state, DriveState::OperationEnabled);
}

/// A key file others may read is refused with a sentence, exit 2; so is one whose text is not a
/// key, and no key at all.
fn check_key_file_refusals(program: &std::path::Path, args: &[&str]) {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let open = dir.path().join("open.key");
    std::fs::write(&open, util::rig::KEY_HEX).unwrap();
    std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o644)).unwrap();
    let out = Command::new(program)
        .args(args)
        .args(["--listen", "127.0.0.1:0", "--rig-key-file"])
        .arg(&open)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("chmod 600"));
    // Owner-only files whose text is not a key: not hexadecimal, too short, too long, odd,
    // empty, binary.
    let texts: [&[u8]; 6] = [
        b"zz0102030405060708090a0b0c0d0e0f1011121314151617",
        b"0102030405060708",
        &[b'a'; 200],
        b"0102030405060708090a0b0c0d0e0f1011121314151617181",
        b"",
        &[
            0xff, 0x00, 0x41, 0x0a, 0xc3, 0x28, 0x30, 0x31, 0x32, 0x33, 0x34, 0x35, 0x36, 0x37,
        ],
    ];
    for (k, text) in texts.iter().enumerate() {
        let bad = dir.path().join(format!("bad{k}.key"));
        std::fs::write(&bad, text).unwrap();
        std::fs::set_permissions(&bad, std::fs::Permissions::from_mode(0o600)).unwrap();
        let out = Command::new(program)
            .args(args)
            .args(["--listen", "127.0.0.1:0", "--rig-key-file"])
            .arg(&bad)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "key text {k}: {err}");
        assert!(err.contains("hexadecimal digits"), "key text {k}: {err}");
    }
    let out = Command::new(program)
        .args(args)
        .args(["--listen", "127.0.0.1:0"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--rig-key-file"));
}

/// Every check, against one rig process started by `rig`.
fn all_checks(rig: impl Fn() -> Rig) {
    let checks: [fn(SocketAddr); 7] = [
        check_run,
        check_no_motion_without_key_or_enable,
        check_one_console_at_a_time,
        check_spoofed_commands,
        check_enable_stop_and_timeout,
        check_stalled_console,
        check_hostile_datagrams,
    ];
    for check in checks {
        let r = rig();
        check(r.addr);
    }
}

#[test]
fn the_c_agent_passes_the_consoles_protocol_checks() {
    let _guard = util::timing_bound();
    all_checks(agent);
    check_key_file_refusals(&agent_binary(), &[]);
}

#[test]
fn the_emulator_passes_the_same_checks() {
    let _guard = util::timing_bound();
    all_checks(emulator);
    check_key_file_refusals(
        std::path::Path::new(env!("CARGO_BIN_EXE_labconsole")),
        &["emulate", "--rig", "rrr3"],
    );
}
