//! The rig wire protocol, version 3 (docs/rig-protocol.md): UDP datagrams, little-endian, fixed
//! layouts, a sequence number per sender, and an HMAC-SHA-256 tag on every datagram.
//!
//! A session starts with a handshake tagged with the shared key (`Hello` with the console's
//! nonce, `Welcome` with the rig's); every later datagram is tagged with the session key
//! HMAC(key, "labconsole rig session" ‖ console nonce ‖ rig nonce). So nobody without the key can
//! take a rig or inject into a session, a datagram of another session fails its tag, and within
//! a session the sequence window refuses replays. Encoding, decoding and tagging work on
//! caller-provided byte buffers and never allocate, so the control thread can use them.

use super::drive::{Controlword, DriveFault, DriveState};
use crate::rig::RigKind;
use crate::sensors::{SensorFrame, Timed};
use hmac::{Hmac, Mac};
use sha2::Sha256;

/// Magic bytes at the start of every datagram.
pub const MAGIC: [u8; 4] = *b"LCRG";
/// Protocol version.
pub const VERSION: u8 = 3;
/// Header length, bytes.
pub const HEADER_LEN: usize = 28;
/// The authentication tag at the end of every datagram, bytes (HMAC-SHA-256, truncated).
pub const TAG_LEN: usize = 16;
/// A handshake nonce, bytes.
pub const NONCE_LEN: usize = 16;
/// Command datagram length, bytes.
pub const COMMAND_LEN: usize = HEADER_LEN + 24 + TAG_LEN;
/// Sensors datagram length, bytes.
pub const SENSORS_LEN: usize = HEADER_LEN + 12 + 16 * 8 + TAG_LEN;
/// Heartbeat datagram length, bytes.
pub const HEARTBEAT_LEN: usize = HEADER_LEN + TAG_LEN;
/// Hello datagram length, bytes.
pub const HELLO_LEN: usize = HEADER_LEN + NONCE_LEN + TAG_LEN;
/// Welcome datagram length, bytes.
pub const WELCOME_LEN: usize = HEADER_LEN + 2 * NONCE_LEN + TAG_LEN;
/// The largest datagram.
pub const MAX_LEN: usize = SENSORS_LEN;

/// Sensors flag: the rig applies voltages of its own (a hold, a quick stop) or none (torque
/// off), not the console's.
pub const FLAG_RIG_HOLDING: u8 = 1;
/// Heartbeat flag: the rig serves another console's session (a hello it did not take).
pub const FLAG_BUSY: u8 = 1;

/// Datagram kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Console → rig: the control word and motor voltages.
    Command = 1,
    /// Rig → console: a sensor frame and the drive's state.
    Sensors = 2,
    /// Rig → console, outside a session (tagged with the key): who it is (rig, boot id).
    Heartbeat = 3,
    /// Console → rig: opens a session (the console's nonce).
    Hello = 4,
    /// Rig → console: accepts a session (its nonce, the console's echoed).
    Welcome = 5,
}

/// The header every datagram starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Datagram kind.
    pub kind: Kind,
    /// Which rig.
    pub rig: RigKind,
    /// Kind-specific flags (a command's [`Controlword`] bits).
    pub flags: u8,
    /// Sender's sequence number, +1 per datagram (wraps).
    pub seq: u32,
    /// The last sequence number received from the other side.
    pub ack: u32,
    /// Sender's clock, µs.
    pub t_us: u64,
    /// Sender's boot id: a new value each time the sender starts. A rig whose boot id changes
    /// within a session has restarted (the console faults `rig_restarted`).
    pub boot: u32,
}

/// A decoded datagram (its tag not yet checked: see [`Auth::verify`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Packet {
    /// Motor voltages, V, under a control word.
    Command {
        /// Header.
        header: Header,
        /// Voltages.
        volts: [f64; 3],
    },
    /// A sensor frame (its `seq` and `t` come from the header) and the drive's state.
    Sensors {
        /// Header.
        header: Header,
        /// The frame.
        frame: SensorFrame,
        /// The drive's state.
        drive: DriveState,
        /// The drive's latched fault.
        fault: Option<DriveFault>,
    },
    /// Who the rig is.
    Heartbeat {
        /// Header.
        header: Header,
    },
    /// A console opens a session.
    Hello {
        /// Header.
        header: Header,
        /// The console's nonce.
        nonce: [u8; NONCE_LEN],
    },
    /// The rig accepts it.
    Welcome {
        /// Header.
        header: Header,
        /// The rig's nonce.
        nonce: [u8; NONCE_LEN],
        /// The console's nonce, echoed.
        echo: [u8; NONCE_LEN],
    },
}

impl Packet {
    /// The header.
    pub fn header(&self) -> &Header {
        match self {
            Packet::Command { header, .. }
            | Packet::Sensors { header, .. }
            | Packet::Heartbeat { header }
            | Packet::Hello { header, .. }
            | Packet::Welcome { header, .. } => header,
        }
    }
}

/// Why a datagram was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum ProtoError {
    /// Too short, or not the length its kind has.
    #[error("datagram of {got} bytes, expected {want}")]
    Length {
        /// Bytes received.
        got: usize,
        /// Bytes its kind needs.
        want: usize,
    },
    /// Not our magic.
    #[error("not a rig-protocol datagram (bad magic)")]
    Magic,
    /// Another protocol version.
    #[error("rig protocol version {0}, this console speaks {VERSION}")]
    Version(u8),
    /// Unknown kind byte.
    #[error("unknown datagram kind {0}")]
    Kind(u8),
    /// Unknown rig byte.
    #[error("unknown rig {0}")]
    Rig(u8),
    /// Unknown drive state byte.
    #[error("unknown drive state {0}")]
    Drive(u8),
    /// Unknown drive fault code.
    #[error("unknown drive fault code {0}")]
    DriveFault(u8),
}

/// A shared key's HMAC, ready to tag and verify datagrams (no allocation per use).
#[derive(Clone)]
pub struct Auth {
    mac: Hmac<Sha256>,
}

impl std::fmt::Debug for Auth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Auth(..)")
    }
}

/// The label the session key is derived under.
const SESSION_LABEL: &[u8] = b"labconsole rig session";

impl Auth {
    /// The HMAC of a key (any length; [`super::key::RigKey`] reads one from a file).
    pub fn new(key: &[u8]) -> Auth {
        Auth {
            // HMAC takes a key of any length: this cannot fail.
            mac: Hmac::<Sha256>::new_from_slice(key).unwrap_or_else(|_| unreachable!()),
        }
    }

    /// The full HMAC of `parts`, in order.
    pub fn digest(&self, parts: &[&[u8]]) -> [u8; 32] {
        let mut m = self.mac.clone();
        for p in parts {
            m.update(p);
        }
        m.finalize().into_bytes().into()
    }

    /// The session key's HMAC for these nonces.
    pub fn session(&self, console: &[u8; NONCE_LEN], rig: &[u8; NONCE_LEN]) -> Auth {
        Auth::new(&self.digest(&[SESSION_LABEL, console, rig]))
    }

    /// A nonce: the HMAC of `seed` and `counter` (unpredictable without the key, unique per
    /// counter), for the thread that cannot read the OS's random source.
    pub fn nonce(&self, seed: &[u8; 32], counter: u64) -> [u8; NONCE_LEN] {
        let d = self.digest(&[b"nonce", seed, &counter.to_le_bytes()]);
        let mut n = [0u8; NONCE_LEN];
        n.copy_from_slice(&d[..NONCE_LEN]);
        n
    }

    /// Writes the tag of `buf[..n - TAG_LEN]` into its last [`TAG_LEN`] bytes.
    fn seal(&self, buf: &mut [u8], n: usize) {
        let d = self.digest(&[&buf[..n - TAG_LEN]]);
        buf[n - TAG_LEN..n].copy_from_slice(&d[..TAG_LEN]);
    }

    /// Whether a datagram's tag is this key's (compared in constant time).
    pub fn verify(&self, data: &[u8]) -> bool {
        if data.len() < HEADER_LEN + TAG_LEN {
            return false;
        }
        let (body, tag) = data.split_at(data.len() - TAG_LEN);
        let mut m = self.mac.clone();
        m.update(body);
        m.verify_truncated_left(tag).is_ok()
    }
}

fn rig_byte(r: RigKind) -> u8 {
    match r {
        RigKind::Mapaman => 1,
        RigKind::Rrr3 => 2,
    }
}

fn put_header(buf: &mut [u8], h: &Header, kind: Kind) {
    buf[0..4].copy_from_slice(&MAGIC);
    buf[4] = VERSION;
    buf[5] = kind as u8;
    buf[6] = rig_byte(h.rig);
    buf[7] = h.flags;
    buf[8..12].copy_from_slice(&h.seq.to_le_bytes());
    buf[12..16].copy_from_slice(&h.ack.to_le_bytes());
    buf[16..24].copy_from_slice(&h.t_us.to_le_bytes());
    buf[24..28].copy_from_slice(&h.boot.to_le_bytes());
}

fn put_f64s(buf: &mut [u8], at: usize, v: &[f64]) -> usize {
    let mut o = at;
    for x in v {
        buf[o..o + 8].copy_from_slice(&x.to_le_bytes());
        o += 8;
    }
    o
}

fn get_f64(buf: &[u8], at: usize) -> f64 {
    let mut b = [0u8; 8];
    b.copy_from_slice(&buf[at..at + 8]);
    f64::from_le_bytes(b)
}

fn get_u32(buf: &[u8], at: usize) -> u32 {
    let mut b = [0u8; 4];
    b.copy_from_slice(&buf[at..at + 4]);
    u32::from_le_bytes(b)
}

fn nonce_at(buf: &[u8], at: usize) -> [u8; NONCE_LEN] {
    let mut n = [0u8; NONCE_LEN];
    n.copy_from_slice(&buf[at..at + NONCE_LEN]);
    n
}

/// Encodes a command under `auth`; returns its length. `header.flags` is the control word.
pub fn encode_command(
    buf: &mut [u8; MAX_LEN],
    header: &Header,
    word: Controlword,
    volts: [f64; 3],
    auth: &Auth,
) -> usize {
    let h = Header {
        flags: word.0,
        ..*header
    };
    put_header(buf, &h, Kind::Command);
    put_f64s(buf, HEADER_LEN, &volts);
    auth.seal(buf, COMMAND_LEN);
    COMMAND_LEN
}

/// Encodes a heartbeat under `auth` (the shared key's); returns its length.
pub fn encode_heartbeat(buf: &mut [u8; MAX_LEN], header: &Header, auth: &Auth) -> usize {
    put_header(buf, header, Kind::Heartbeat);
    auth.seal(buf, HEARTBEAT_LEN);
    HEARTBEAT_LEN
}

/// Encodes a hello under the shared key; returns its length.
pub fn encode_hello(
    buf: &mut [u8; MAX_LEN],
    header: &Header,
    nonce: &[u8; NONCE_LEN],
    auth: &Auth,
) -> usize {
    put_header(buf, header, Kind::Hello);
    buf[HEADER_LEN..HEADER_LEN + NONCE_LEN].copy_from_slice(nonce);
    auth.seal(buf, HELLO_LEN);
    HELLO_LEN
}

/// Encodes a welcome under the shared key; returns its length.
pub fn encode_welcome(
    buf: &mut [u8; MAX_LEN],
    header: &Header,
    nonce: &[u8; NONCE_LEN],
    echo: &[u8; NONCE_LEN],
    auth: &Auth,
) -> usize {
    put_header(buf, header, Kind::Welcome);
    buf[HEADER_LEN..HEADER_LEN + NONCE_LEN].copy_from_slice(nonce);
    buf[HEADER_LEN + NONCE_LEN..HEADER_LEN + 2 * NONCE_LEN].copy_from_slice(echo);
    auth.seal(buf, WELCOME_LEN);
    WELCOME_LEN
}

/// Encodes a heartbeat of protocol version 2 (a 28-byte header, no tag), as the console sends
/// one while it connects: a rig of that version answers it (and is then named in the error),
/// and it commands nothing. Returns its length.
pub fn encode_v2_probe(buf: &mut [u8; MAX_LEN], rig: RigKind) -> usize {
    buf[..HEADER_LEN].fill(0);
    buf[0..4].copy_from_slice(&MAGIC);
    buf[4] = 2;
    buf[5] = Kind::Heartbeat as u8;
    buf[6] = rig_byte(rig);
    HEADER_LEN
}

const HAS_ROCKER: u8 = 1;
const HAS_STRUT: u8 = 2;
const HAS_IMU: u8 = 4;
const HAS_TABLET: u8 = 8;

/// What a rig says of its drive in a sensors datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DriveReport {
    /// The drive's state.
    pub state: DriveState,
    /// Its latched fault.
    pub fault: Option<DriveFault>,
}

/// Encodes a sensor frame (its `seq` and `t` are taken from the header) and the drive's state
/// under `auth`; returns its length.
pub fn encode_sensors(
    buf: &mut [u8; MAX_LEN],
    header: &Header,
    f: &SensorFrame,
    drive: DriveReport,
    auth: &Auth,
) -> usize {
    put_header(buf, header, Kind::Sensors);
    let mut present = 0u8;
    let nan3 = [f64::NAN; 3];
    if f.rocker.is_some() {
        present |= HAS_ROCKER;
    }
    if f.strut.is_some() {
        present |= HAS_STRUT;
    }
    if f.imu.is_some() {
        present |= HAS_IMU;
    }
    if f.tablet.is_some() {
        present |= HAS_TABLET;
    }
    let o = HEADER_LEN;
    buf[o] = present;
    buf[o + 1] = drive.state.byte();
    // The drive fault rides in the top bits of the missing mask's word: 9 bits of mask, 7 of
    // fault code.
    let code = u16::from(drive.fault.map_or(0, |d| d.byte())) << 9;
    let word = (f.missing & 0x1FF) | code;
    buf[o + 2..o + 4].copy_from_slice(&word.to_le_bytes());
    let imu = f.imu.unwrap_or_default();
    let tab = f.tablet.unwrap_or_default();
    buf[o + 4..o + 8].copy_from_slice(&(imu.seq as u32).to_le_bytes());
    buf[o + 8..o + 12].copy_from_slice(&(tab.seq as u32).to_le_bytes());
    let mut p = o + 12;
    p = put_f64s(buf, p, &f.motor);
    p = put_f64s(buf, p, &f.rocker.unwrap_or(nan3));
    p = put_f64s(buf, p, &f.strut.unwrap_or(nan3));
    p = put_f64s(buf, p, &imu.value);
    p = put_f64s(buf, p, &[imu.t]);
    p = put_f64s(buf, p, &tab.value);
    p = put_f64s(buf, p, &[tab.t]);
    debug_assert_eq!(p + TAG_LEN, SENSORS_LEN);
    auth.seal(buf, SENSORS_LEN);
    SENSORS_LEN
}

/// Decodes a datagram, checking magic, version, kind, rig and length (not its tag).
pub fn decode(buf: &[u8]) -> Result<Packet, ProtoError> {
    if buf.len() < HEADER_LEN {
        return Err(ProtoError::Length {
            got: buf.len(),
            want: HEADER_LEN,
        });
    }
    if buf[0..4] != MAGIC {
        return Err(ProtoError::Magic);
    }
    if buf[4] != VERSION {
        return Err(ProtoError::Version(buf[4]));
    }
    let kind = match buf[5] {
        1 => Kind::Command,
        2 => Kind::Sensors,
        3 => Kind::Heartbeat,
        4 => Kind::Hello,
        5 => Kind::Welcome,
        k => return Err(ProtoError::Kind(k)),
    };
    let rig = match buf[6] {
        1 => RigKind::Mapaman,
        2 => RigKind::Rrr3,
        r => return Err(ProtoError::Rig(r)),
    };
    let mut t = [0u8; 8];
    t.copy_from_slice(&buf[16..24]);
    let header = Header {
        kind,
        rig,
        flags: buf[7],
        seq: get_u32(buf, 8),
        ack: get_u32(buf, 12),
        t_us: u64::from_le_bytes(t),
        boot: get_u32(buf, 24),
    };
    let want = match kind {
        Kind::Command => COMMAND_LEN,
        Kind::Sensors => SENSORS_LEN,
        Kind::Heartbeat => HEARTBEAT_LEN,
        Kind::Hello => HELLO_LEN,
        Kind::Welcome => WELCOME_LEN,
    };
    if buf.len() != want {
        return Err(ProtoError::Length {
            got: buf.len(),
            want,
        });
    }
    Ok(match kind {
        Kind::Command => Packet::Command {
            header,
            volts: [0, 1, 2].map(|k| get_f64(buf, HEADER_LEN + 8 * k)),
        },
        Kind::Heartbeat => Packet::Heartbeat { header },
        Kind::Hello => Packet::Hello {
            header,
            nonce: nonce_at(buf, HEADER_LEN),
        },
        Kind::Welcome => Packet::Welcome {
            header,
            nonce: nonce_at(buf, HEADER_LEN),
            echo: nonce_at(buf, HEADER_LEN + NONCE_LEN),
        },
        Kind::Sensors => decode_sensors(buf, header)?,
    })
}

fn decode_sensors(buf: &[u8], header: Header) -> Result<Packet, ProtoError> {
    let o = HEADER_LEN;
    let present = buf[o];
    let drive = DriveState::from_byte(buf[o + 1]).ok_or(ProtoError::Drive(buf[o + 1]))?;
    let word = u16::from_le_bytes([buf[o + 2], buf[o + 3]]);
    let code = (word >> 9) as u8;
    let fault = DriveFault::from_byte(code).map_err(ProtoError::DriveFault)?;
    let imu_seq = u64::from(get_u32(buf, o + 4));
    let tab_seq = u64::from(get_u32(buf, o + 8));
    let f = |k: usize| get_f64(buf, o + 12 + 8 * k);
    let three = |k: usize| [f(k), f(k + 1), f(k + 2)];
    let t = header.t_us as f64 * 1e-6;
    let frame = SensorFrame {
        seq: u64::from(header.seq),
        t,
        motor: three(0),
        rocker: (present & HAS_ROCKER != 0).then(|| three(3)),
        strut: (present & HAS_STRUT != 0).then(|| three(6)),
        imu: (present & HAS_IMU != 0).then(|| Timed {
            t: f(12),
            seq: imu_seq,
            value: three(9),
        }),
        tablet: (present & HAS_TABLET != 0).then(|| Timed {
            t: f(15),
            seq: tab_seq,
            value: [f(13), f(14)],
        }),
        missing: word & 0x1FF,
    };
    Ok(Packet::Sensors {
        header,
        frame,
        drive,
        fault,
    })
}

/// How far ahead of the last accepted sequence number a datagram may be (at 1 kHz, 256 ms of
/// consecutive loss; longer gaps trip the watchdog first).
pub const SEQ_WINDOW: u32 = 256;

/// Accepts sequence numbers in a small forward window after the last accepted one (wrap-around
/// aware), so stale, duplicated and wild datagrams are dropped without moving the window.
/// [`SeqTracker::resync`] starts over: the next datagram is accepted whatever its number. (A
/// session's datagrams all carry one boot id: a change is the rig's restart, which the console
/// faults on before asking the tracker.)
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SeqTracker {
    last: Option<u32>,
}

impl SeqTracker {
    /// Whether `seq` is new and inside the window; if so it becomes the last.
    pub fn accept(&mut self, seq: u32) -> bool {
        let ok = match self.last {
            Some(l) => {
                let d = seq.wrapping_sub(l);
                d != 0 && d <= SEQ_WINDOW
            }
            None => true,
        };
        if ok {
            self.last = Some(seq);
        }
        ok
    }

    /// Forgets the last number: the next datagram is accepted.
    pub fn resync(&mut self) {
        self.last = None;
    }

    /// The last accepted sequence number (0 before any).
    pub fn last(&self) -> u32 {
        self.last.unwrap_or(0)
    }
}

#[cfg(test)]
#[path = "protocol_tests.rs"]
mod tests;
