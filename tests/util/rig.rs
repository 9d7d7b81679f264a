//! Rigs for the integration tests: the rig protocol's key file, and a fake rig over UDP that
//! speaks protocol v3 honestly (handshake, tags, the drive state machine) while a script
//! tampers with its frames.

use controller::live::drive::{Controlword, DriveModel};
use controller::live::protocol::{
    self, Auth, DriveReport, Header, Kind, Packet, FLAG_RIG_HOLDING, MAX_LEN,
};
use controller::live::RigKey;
use controller::params::PlantParams;
use controller::plant::Plant;
use controller::rig::RigKind;
use controller::sensors::SensorFrame;
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The key every test rig and console shares, as hexadecimal digits.
pub const KEY_HEX: &str = "5e1f7e57c0ffee00112233445566778899aabbccddeeff0123456789abcdef01";

/// Writes the test key into `dir/rig.key`, readable by its owner only; its path.
pub fn key_file(dir: &Path) -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let p = dir.join("rig.key");
    std::fs::write(&p, format!("{KEY_HEX}\n")).unwrap();
    std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o600)).unwrap();
    p
}

/// The test key's file, written once per test binary (readers never see it half written).
pub fn key_path() -> PathBuf {
    static KEY: std::sync::OnceLock<(tempfile::TempDir, PathBuf)> = std::sync::OnceLock::new();
    KEY.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let path = key_file(dir.path());
        (dir, path)
    })
    .1
    .clone()
}

/// The test key.
pub fn key() -> RigKey {
    RigKey::from_hex(KEY_HEX.as_bytes(), "test").unwrap()
}

/// What the fake rig does to frame `n` (header and frame), after building it honestly.
pub type Script = Box<dyn FnMut(u64, &mut Header, &mut SensorFrame) + Send>;

/// A fake rig over UDP: a real simulated plant behind the drive model, whose frames a script
/// tampers with. Stops when dropped.
pub struct FakeRig {
    pub addr: SocketAddr,
    stop: Arc<AtomicBool>,
}

impl Drop for FakeRig {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
    }
}

struct Session {
    to: SocketAddr,
    auth: Auth,
    ack: u32,
}

/// Starts a fake `kind` rig on a free loopback port.
pub fn fake_rig(kind: RigKind, mut script: Script) -> FakeRig {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    socket.set_nonblocking(true).unwrap();
    let addr = socket.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let st = stop.clone();
    std::thread::spawn(move || {
        let key = key().auth();
        let mut plant = Plant::new(kind, PlantParams::for_rig(kind), 1, 1000.0).unwrap();
        let mut drive = DriveModel::new(1e-3);
        let mut session: Option<Session> = None;
        let (mut rbuf, mut sbuf) = ([0u8; MAX_LEN + 1], [0u8; MAX_LEN]);
        let mut n = 0u64;
        let t0 = Instant::now();
        while !st.load(Ordering::SeqCst) {
            while let Ok((len, from)) = socket.recv_from(&mut rbuf) {
                let data = &rbuf[..len];
                match protocol::decode(data) {
                    Ok(Packet::Hello { nonce, .. }) if key.verify(data) => {
                        let mine = [n as u8; 16];
                        let h = Header {
                            kind: Kind::Welcome,
                            rig: kind,
                            flags: 0,
                            seq: 0,
                            ack: 0,
                            t_us: 0,
                            boot: 7,
                        };
                        let l = protocol::encode_welcome(&mut sbuf, &h, &mine, &nonce, &key);
                        let _ = socket.send_to(&sbuf[..l], from);
                        session = Some(Session {
                            to: from,
                            auth: key.session(&nonce, &mine),
                            ack: 0,
                        });
                    }
                    Ok(Packet::Command { header, volts }) => {
                        if let Some(s) = session.as_mut().filter(|s| s.auth.verify(data)) {
                            s.ack = header.seq;
                            drive.command(Controlword(header.flags), volts);
                        }
                    }
                    _ => {}
                }
            }
            if let Some(s) = &session {
                n += 1;
                let mut frame = plant.sense();
                let out = drive.step(frame.motor);
                plant.set_brake(out.brake);
                let mut h = Header {
                    kind: Kind::Sensors,
                    rig: kind,
                    flags: if out.own { FLAG_RIG_HOLDING } else { 0 },
                    seq: n as u32,
                    ack: s.ack,
                    t_us: (frame.t * 1e6) as u64,
                    boot: 7,
                };
                script(n, &mut h, &mut frame);
                let report = DriveReport {
                    state: drive.state(),
                    fault: drive.fault(),
                };
                let len = protocol::encode_sensors(&mut sbuf, &h, &frame, report, &s.auth);
                let _ = socket.send_to(&sbuf[..len], s.to);
                let _ = plant.step(out.volts);
            } else {
                std::thread::sleep(Duration::from_millis(1));
                continue;
            }
            // About 1 kHz on absolute time.
            let next = Duration::from_micros(1000 * (n + 1));
            if let Some(d) = next.checked_sub(t0.elapsed()) {
                std::thread::sleep(d.min(Duration::from_millis(2)));
            }
        }
    });
    FakeRig { addr, stop }
}

/// Opens a session with the rig at `to` under `key` from a new socket, sends `word` with
/// `volts` for `ms`, and returns the newest sensor frame and drive report of the session (none
/// if it never opened).
pub fn session_frame(
    rig: RigKind,
    to: SocketAddr,
    key: &Auth,
    word: Controlword,
    volts: [f64; 3],
    ms: u64,
) -> Option<(SensorFrame, DriveReport)> {
    let socket = UdpSocket::bind("127.0.0.1:0").unwrap();
    converse(rig, &socket, to, key, (word, volts), ms, &mut 0).1
}

/// From `socket`: a hello to the `rig` at `to` under `key` (its nonce from `seq`), then the
/// command `(word, volts)` every millisecond for `ms`. How many sensor frames of the session
/// came back, and the newest with its drive report. Before the session opens (or while the rig
/// serves another console) nothing comes back.
pub fn converse(
    rig: RigKind,
    socket: &UdpSocket,
    to: SocketAddr,
    key: &Auth,
    (word, volts): (Controlword, [f64; 3]),
    ms: u64,
    seq: &mut u32,
) -> (usize, Option<(SensorFrame, DriveReport)>) {
    socket.set_nonblocking(true).unwrap();
    let nonce = [*seq as u8 ^ 0x5a; 16];
    let (mut b, mut rb) = ([0u8; MAX_LEN], [0u8; MAX_LEN + 1]);
    let mut session: Option<Auth> = None;
    let (mut frames, mut newest) = (0, None);
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(ms) {
        *seq += 1;
        let h = Header {
            kind: Kind::Command,
            rig,
            flags: 0,
            seq: *seq,
            ack: 0,
            t_us: 0,
            boot: 11,
        };
        let n = match &session {
            None => protocol::encode_hello(&mut b, &h, &nonce, key),
            Some(s) => protocol::encode_command(&mut b, &h, word, volts, s),
        };
        let _ = socket.send_to(&b[..n], to);
        while let Ok(n) = socket.recv(&mut rb) {
            match protocol::decode(&rb[..n]) {
                Ok(Packet::Welcome {
                    nonce: theirs,
                    echo,
                    ..
                }) if echo == nonce && key.verify(&rb[..n]) => {
                    session = Some(key.session(&nonce, &theirs));
                }
                Ok(Packet::Sensors {
                    frame,
                    drive,
                    fault,
                    ..
                }) if session.as_ref().is_some_and(|s| s.verify(&rb[..n])) => {
                    frames += 1;
                    newest = Some((
                        frame,
                        DriveReport {
                            state: drive,
                            fault,
                        },
                    ));
                }
                _ => {}
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    (frames, newest)
}
