//! A rig over UDP speaking the rig protocol v3 (docs/rig-protocol.md): the console's end of an
//! authenticated session — the handshake, a bounded non-blocking read per tick, tags, the
//! sequence window, the drive's state, acknowledgements and the rig's boot id.

use super::drive::Controlword;
use super::inject::{InjectSpec, Injector};
use super::io::{LinkStatus, RigIo};
use super::key::{random_seed, RigKey};
use super::protocol::{self, Auth, Header, Kind, Packet, SeqTracker, FLAG_RIG_HOLDING, MAX_LEN};
use super::safety::Fault;
use crate::rig::RigKind;
use crate::sensors::SensorFrame;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// Most datagrams read in one tick: a flood cannot hold the control thread.
pub const DATAGRAMS_PER_TICK: usize = 16;

/// A rig over UDP, in an authenticated session (rig protocol v3).
pub struct UdpRig {
    kind: RigKind,
    addr: SocketAddr,
    socket: UdpSocket,
    seq: u32,
    boot: u32,
    rx: SeqTracker,
    start: Instant,
    buf: [u8; MAX_LEN],
    link: LinkStatus,
    acked: bool,
    injector: Injector,
    key: Auth,
    session: Auth,
    /// The rig's boot id in this session.
    rig_boot: u32,
    /// A handshake under way (after a reset that followed a restart): its nonce.
    hello: Option<[u8; protocol::NONCE_LEN]>,
    seed: [u8; 32],
    nonces: u64,
    /// While connecting: the rig said it serves another console.
    busy: bool,
    /// Datagrams dropped as malformed, unauthenticated, foreign or stale.
    pub rejected: u64,
}

/// Why a UDP rig could not be connected: one sentence naming the address.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct ConnectError(String);

impl UdpRig {
    /// Connects to the rig at `addr`: opens a session under `key` (hello, welcome) and waits up
    /// to `timeout` for its first sensor frame, which must be from a `kind` rig. Sends only
    /// `DISABLE` meanwhile: connecting never enables a drive. Not for the real-time thread.
    pub fn connect(
        kind: RigKind,
        addr: SocketAddr,
        key: &RigKey,
        timeout: Duration,
    ) -> Result<Self, ConnectError> {
        let fail = |s: String| ConnectError(s);
        let bind: SocketAddr = if addr.is_ipv4() {
            SocketAddr::from(([0, 0, 0, 0], 0))
        } else {
            SocketAddr::from(([0u16; 8], 0))
        };
        let socket =
            UdpSocket::bind(bind).map_err(|e| fail(format!("cannot open a UDP socket: {e}")))?;
        socket
            .connect(addr)
            .map_err(|e| fail(format!("cannot reach the rig at {addr}: {e}")))?;
        socket
            .set_read_timeout(Some(Duration::from_millis(20)))
            .map_err(|e| fail(e.to_string()))?;
        let key = key.auth();
        let seed = random_seed();
        let mut rig = UdpRig {
            kind,
            addr,
            socket,
            // A random start: the numbers a rig's heartbeats echo cannot be collected ahead.
            seq: u32::from_le_bytes([seed[0], seed[1], seed[2], seed[3]]),
            boot: boot_id(),
            rx: SeqTracker::default(),
            start: Instant::now(),
            buf: [0; MAX_LEN],
            link: LinkStatus::default(),
            acked: false,
            injector: Injector::default(),
            session: key.clone(),
            key,
            rig_boot: 0,
            hello: None,
            seed,
            nonces: 0,
            busy: false,
            rejected: 0,
        };
        rig.begin_handshake();
        let deadline = Instant::now() + timeout;
        let mut welcomed = false;
        for attempt in 0u32.. {
            if welcomed {
                rig.send_command([0.0; 3], Controlword(Controlword::DISABLE))
            } else if attempt % 5 == 4 {
                // A rig of protocol version 2 ignores a v3 hello: a v2 heartbeat (which
                // commands nothing) makes it answer, so that it can be named.
                let n = protocol::encode_v2_probe(&mut rig.buf, rig.kind);
                rig.send(n)
            } else {
                rig.send_hello()
            }
            .map_err(|e| fail(format!("cannot send to the rig at {addr}: {e}")))?;
            let mut b = [0u8; MAX_LEN + 1];
            match rig.socket.recv(&mut b) {
                Ok(n) => match rig.connecting(&b[..n])? {
                    Some(true) => break,
                    Some(false) => welcomed = true,
                    None => {}
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::ConnectionRefused
                    ) => {}
                Err(e) => return Err(fail(format!("the rig at {addr}: {e}"))),
            }
            if Instant::now() > deadline {
                return Err(fail(if rig.busy {
                    format!(
                        "the rig at {addr} serves another console; it takes a new one once that \
                         one has been silent for {:.0} ms",
                        super::drive::COMMAND_TIMEOUT_S * 1e3
                    )
                } else {
                    format!(
                        "no rig answered at {addr} within {:.1} s (is it running, and does it \
                         have the same --rig-key-file?)",
                        timeout.as_secs_f64()
                    )
                }));
            }
        }
        rig.socket
            .set_nonblocking(true)
            .map_err(|e| fail(e.to_string()))?;
        Ok(rig)
    }

    /// One datagram while connecting: `Some(false)` welcomed, `Some(true)` the first frame.
    fn connecting(&mut self, data: &[u8]) -> Result<Option<bool>, ConnectError> {
        let addr = self.addr;
        match protocol::decode(data) {
            Err(protocol::ProtoError::Version(v)) => Err(ConnectError(format!(
                "the rig at {addr} speaks rig protocol version {v}; this console speaks {} \
                 (an authenticated session per run: update the rig's agent)",
                protocol::VERSION
            ))),
            Ok(Packet::Heartbeat { header })
                if self.key.verify(data) && header.rig != self.kind =>
            {
                Err(ConnectError(format!(
                    "the rig at {addr} is a {}, not a {}",
                    header.rig.name(),
                    self.kind.name()
                )))
            }
            Ok(Packet::Heartbeat { header })
                if self.key.verify(data) && header.flags & protocol::FLAG_BUSY != 0 =>
            {
                self.busy = true;
                Ok(None)
            }
            Ok(Packet::Welcome { .. }) => Ok(self.welcome(data).then_some(false)),
            Ok(Packet::Sensors { .. }) if self.hello.is_none() => {
                let first = self.sensors(data).is_some();
                Ok(first.then_some(true))
            }
            _ => {
                self.rejected += 1;
                Ok(None)
            }
        }
    }

    fn begin_handshake(&mut self) {
        self.nonces += 1;
        self.hello = Some(self.key.nonce(&self.seed, self.nonces));
    }

    /// A welcome to our hello: the session starts. Whether it was one.
    fn welcome(&mut self, data: &[u8]) -> bool {
        let Ok(Packet::Welcome {
            header,
            nonce,
            echo,
        }) = protocol::decode(data)
        else {
            return false;
        };
        let ok = self.hello == Some(echo) && header.rig == self.kind && self.key.verify(data);
        if ok {
            self.session = self.key.session(&echo, &nonce);
            self.rig_boot = header.boot;
            self.hello = None;
            self.rx.resync();
            self.acked = false;
            self.link = LinkStatus::default();
        } else {
            self.rejected += 1;
        }
        ok
    }

    /// A sensors datagram of this session: its frame, or `None` (counted as rejected, or a
    /// restart noted).
    fn sensors(&mut self, data: &[u8]) -> Option<SensorFrame> {
        let Ok(Packet::Sensors {
            header,
            frame,
            drive,
            fault,
        }) = protocol::decode(data)
        else {
            return None;
        };
        if self.hello.is_some() || header.rig != self.kind || !self.session.verify(data) {
            // (While a new session opens, frames of the old one are not taken.)
            self.rejected += 1;
            return None;
        }
        if header.boot != self.rig_boot {
            self.link.restarted = true;
            return None;
        }
        if !self.rx.accept(header.seq) {
            self.rejected += 1;
            return None;
        }
        self.link.rig_holding = header.flags & FLAG_RIG_HOLDING != 0;
        self.link.drive = drive;
        self.link.drive_fault = fault;
        if header.ack != 0 {
            self.acked = true;
            self.link.unacked = self.seq.wrapping_sub(header.ack);
        }
        Some(frame)
    }

    fn header(&mut self, kind: Kind, flags: u8) -> Header {
        self.seq = self.seq.wrapping_add(1);
        Header {
            kind,
            rig: self.kind,
            flags,
            seq: self.seq,
            ack: self.rx.last(),
            t_us: self.start.elapsed().as_micros() as u64,
            boot: self.boot,
        }
    }

    fn send_hello(&mut self) -> std::io::Result<()> {
        let Some(nonce) = self.hello else {
            return Ok(());
        };
        let h = self.header(Kind::Hello, 0);
        let n = protocol::encode_hello(&mut self.buf, &h, &nonce, &self.key);
        self.send(n)
    }

    fn send_command(&mut self, volts: [f64; 3], word: Controlword) -> std::io::Result<()> {
        let h = self.header(Kind::Command, word.0);
        let n = protocol::encode_command(&mut self.buf, &h, word, volts, &self.session);
        self.send(n)
    }

    fn send(&mut self, n: usize) -> std::io::Result<()> {
        match self.socket.send(&self.buf[..n]) {
            Ok(_) => Ok(()),
            Err(e) if send_dropped(&e) => Ok(()),
            Err(e) => Err(e),
        }
    }
}

/// Whether a failed UDP send only lost this datagram (a full socket buffer, or an ICMP "port
/// unreachable" from a peer that went away) rather than the link: the watchdogs decide then.
pub fn send_dropped(e: &std::io::Error) -> bool {
    matches!(
        e.kind(),
        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
    )
}

/// A boot (session) id for this process's link: different on every start.
pub fn boot_id() -> u32 {
    let t = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    let x = t ^ (u64::from(std::process::id()) << 32);
    ((x >> 32) ^ x) as u32 | 1
}

impl RigIo for UdpRig {
    fn kind(&self) -> RigKind {
        self.kind
    }

    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let mut newest = None;
        let mut b = [0u8; MAX_LEN + 1];
        for _ in 0..DATAGRAMS_PER_TICK {
            match self.socket.recv(&mut b) {
                Ok(n) => {
                    let data = &b[..n];
                    match protocol::decode(data) {
                        Ok(Packet::Sensors { .. }) => {
                            if let Some(f) = self.sensors(data) {
                                newest = Some(f);
                            }
                        }
                        Ok(Packet::Welcome { .. }) => {
                            self.welcome(data);
                        }
                        // A rig without our session says who it is, answering one of our
                        // recent commands: another boot id is a rig that restarted. (Not while
                        // a new session is being opened: heartbeats of before are in flight.)
                        Ok(Packet::Heartbeat { header })
                            if self.key.verify(data) && header.rig == self.kind =>
                        {
                            let recent = header.ack != 0
                                && self.seq.wrapping_sub(header.ack) <= protocol::SEQ_WINDOW;
                            if recent && self.hello.is_none() && header.boot != self.rig_boot {
                                self.link.restarted = true;
                            }
                        }
                        _ => self.rejected += 1,
                    }
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                // An ICMP "port unreachable" from a rig that went away: the watchdog decides.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(Fault::Io(e.kind())),
            }
        }
        if !self.acked {
            self.link.unacked = 0;
        }
        if let Some(f) = &newest {
            self.injector.observe(f.t);
        }
        Ok(match newest {
            Some(f) if !self.injector.is_empty() => Some(self.injector.apply(f)),
            f => f,
        })
    }

    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        let r = if self.hello.is_some() {
            self.send_hello()
        } else {
            self.send_command(volts, word)
        };
        r.map_err(|e| Fault::Io(e.kind()))
    }

    fn describe(&self) -> String {
        format!("udp://{}", self.addr)
    }

    fn link(&self) -> LinkStatus {
        self.link
    }

    fn resync(&mut self) {
        self.rx.resync();
        self.acked = false;
        self.link = LinkStatus::default();
        // Every reset opens a new session: the sequence window starts over, so the old
        // session's datagrams (recorded, replayed) must not pass their tags any more.
        self.begin_handshake();
    }

    fn inject(&mut self, spec: InjectSpec) -> Result<(), InjectSpec> {
        if spec.kind.is_link()
            || spec.kind == super::inject::InjectKind::Panic
            || spec.check_rig(self.kind).is_err()
        {
            return Err(spec);
        }
        self.injector.add(spec)
    }

    fn clear_injected(&mut self) {
        self.injector.clear();
    }

    fn rejected(&self) -> u64 {
        self.rejected
    }
}
