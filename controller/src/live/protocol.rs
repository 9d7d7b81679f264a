//! The rig wire protocol, version 2 (docs/rig-protocol.md): UDP datagrams, little-endian,
//! fixed layouts, a sequence number per sender. Encoding and decoding work on caller-provided
//! byte buffers and never allocate, so the control thread can use them.

use crate::rig::RigKind;
use crate::sensors::{SensorFrame, Timed};

/// Magic bytes at the start of every datagram.
pub const MAGIC: [u8; 4] = *b"LCRG";
/// Protocol version.
pub const VERSION: u8 = 2;
/// Header length, bytes.
pub const HEADER_LEN: usize = 28;
/// Command datagram length, bytes.
pub const COMMAND_LEN: usize = HEADER_LEN + 24;
/// Sensors datagram length, bytes.
pub const SENSORS_LEN: usize = HEADER_LEN + 12 + 16 * 8;
/// The largest datagram.
pub const MAX_LEN: usize = SENSORS_LEN;

/// Command flag: hold position (the drive holds locally; voltages are ignored).
pub const FLAG_HOLD: u8 = 1;
/// Sensors flag: the rig itself is holding (it has no fresh command).
pub const FLAG_RIG_HOLDING: u8 = 1;

/// Datagram kinds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// Console → rig: motor voltages.
    Command = 1,
    /// Rig → console: a sensor frame.
    Sensors = 2,
    /// Either way: keep-alive and hello, no payload.
    Heartbeat = 3,
}

/// The header every datagram starts with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Header {
    /// Datagram kind.
    pub kind: Kind,
    /// Which rig.
    pub rig: RigKind,
    /// Kind-specific flags.
    pub flags: u8,
    /// Sender's sequence number, +1 per datagram (wraps).
    pub seq: u32,
    /// The last sequence number received from the other side.
    pub ack: u32,
    /// Sender's clock, µs.
    pub t_us: u64,
    /// Sender's boot (session) id: a new value each time the sender starts, so that the other
    /// side resynchronises its sequence tracking when a rig reboots.
    pub boot: u32,
}

/// A decoded datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Packet {
    /// Motor voltages, V.
    Command {
        /// Header.
        header: Header,
        /// Voltages.
        volts: [f64; 3],
    },
    /// A sensor frame (its `seq` and `t` come from the header).
    Sensors {
        /// Header.
        header: Header,
        /// The frame.
        frame: SensorFrame,
    },
    /// Keep-alive.
    Heartbeat {
        /// Header.
        header: Header,
    },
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
}

fn rig_byte(r: RigKind) -> u8 {
    match r {
        RigKind::Mapaman => 1,
        RigKind::Rrr3 => 2,
    }
}

fn put_header(buf: &mut [u8], h: &Header) {
    buf[0..4].copy_from_slice(&MAGIC);
    buf[4] = VERSION;
    buf[5] = h.kind as u8;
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

/// Encodes a command; returns its length.
pub fn encode_command(buf: &mut [u8; MAX_LEN], header: &Header, volts: [f64; 3]) -> usize {
    put_header(
        buf,
        &Header {
            kind: Kind::Command,
            ..*header
        },
    );
    put_f64s(buf, HEADER_LEN, &volts);
    COMMAND_LEN
}

/// Encodes a heartbeat; returns its length.
pub fn encode_heartbeat(buf: &mut [u8; MAX_LEN], header: &Header) -> usize {
    put_header(
        buf,
        &Header {
            kind: Kind::Heartbeat,
            ..*header
        },
    );
    HEADER_LEN
}

const HAS_ROCKER: u8 = 1;
const HAS_STRUT: u8 = 2;
const HAS_IMU: u8 = 4;
const HAS_TABLET: u8 = 8;

/// Encodes a sensor frame (its `seq` and `t` are taken from the header); returns its length.
pub fn encode_sensors(buf: &mut [u8; MAX_LEN], header: &Header, f: &SensorFrame) -> usize {
    put_header(
        buf,
        &Header {
            kind: Kind::Sensors,
            ..*header
        },
    );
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
    buf[o + 1..o + 4].fill(0);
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
    debug_assert_eq!(p, SENSORS_LEN);
    SENSORS_LEN
}

/// Decodes a datagram, checking magic, version, kind, rig and length.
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
        Kind::Heartbeat => HEADER_LEN,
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
        Kind::Sensors => {
            let o = HEADER_LEN;
            let present = buf[o];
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
            };
            Packet::Sensors { header, frame }
        }
    })
}

/// How far ahead of the last accepted sequence number a datagram may be (at 1 kHz, 256 ms of
/// consecutive loss; longer gaps trip the watchdog first).
pub const SEQ_WINDOW: u32 = 256;

/// Accepts sequence numbers in a small forward window after the last accepted one (wrap-around
/// aware), so stale, duplicated and wild datagrams are dropped without moving the window. A new
/// boot id, or [`SeqTracker::resync`], starts over: the next datagram is accepted whatever its
/// number.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SeqTracker {
    last: Option<(u32, u32)>,
}

impl SeqTracker {
    /// Whether `seq` of boot `boot` is new and inside the window; if so it becomes the last.
    pub fn accept(&mut self, boot: u32, seq: u32) -> bool {
        let ok = match self.last {
            Some((b, l)) if b == boot => {
                let d = seq.wrapping_sub(l);
                d != 0 && d <= SEQ_WINDOW
            }
            _ => true,
        };
        if ok {
            self.last = Some((boot, seq));
        }
        ok
    }

    /// Forgets the last number: the next datagram is accepted.
    pub fn resync(&mut self) {
        self.last = None;
    }

    /// The last accepted sequence number (0 before any).
    pub fn last(&self) -> u32 {
        self.last.map_or(0, |l| l.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header(kind: Kind, rig: RigKind, seq: u32) -> Header {
        Header {
            kind,
            rig,
            flags: FLAG_HOLD,
            seq,
            ack: 77,
            t_us: 1_234_567,
            boot: 0xB007,
        }
    }

    #[test]
    fn command_round_trips() {
        let mut buf = [0u8; MAX_LEN];
        let h = header(Kind::Command, RigKind::Mapaman, 5);
        let n = encode_command(&mut buf, &h, [1.5, -2.25, 12.0]);
        assert_eq!(n, COMMAND_LEN);
        assert_eq!(
            decode(&buf[..n]),
            Ok(Packet::Command {
                header: h,
                volts: [1.5, -2.25, 12.0]
            })
        );
    }

    #[test]
    fn sensors_round_trip_for_both_rigs() {
        let mut buf = [0u8; MAX_LEN];
        let frames = [
            (
                RigKind::Mapaman,
                SensorFrame {
                    seq: 9,
                    t: 1.234567,
                    motor: [0.1, -0.2, 0.3],
                    rocker: Some([0.11, -0.21, 0.31]),
                    strut: Some([1.5, 1.6, 1.7]),
                    imu: Some(Timed {
                        t: 1.2,
                        seq: 3,
                        value: [0.01, 0.02, 0.03],
                    }),
                    tablet: None,
                },
            ),
            (
                RigKind::Rrr3,
                SensorFrame {
                    seq: 9,
                    t: 1.234567,
                    motor: [-0.3, 1.8, -2.4],
                    rocker: None,
                    strut: None,
                    imu: None,
                    tablet: Some(Timed {
                        t: 1.22,
                        seq: 4,
                        value: [0.08, -0.001],
                    }),
                },
            ),
        ];
        for (rig, f) in frames {
            let h = header(Kind::Sensors, rig, 9);
            let n = encode_sensors(&mut buf, &h, &f);
            match decode(&buf[..n]).unwrap() {
                Packet::Sensors { header, frame } => {
                    assert_eq!(header, h);
                    assert_eq!(frame, f);
                }
                p => panic!("{p:?}"),
            }
        }
    }

    #[test]
    fn malformed_datagrams_are_rejected() {
        let mut buf = [0u8; MAX_LEN];
        let n = encode_command(&mut buf, &header(Kind::Command, RigKind::Rrr3, 1), [0.0; 3]);
        assert!(matches!(decode(&buf[..10]), Err(ProtoError::Length { .. })));
        assert!(matches!(
            decode(&buf[..n - 1]),
            Err(ProtoError::Length { .. })
        ));
        let mut b = buf;
        b[0] = b'X';
        assert_eq!(decode(&b[..n]), Err(ProtoError::Magic));
        let mut b = buf;
        b[4] = 1;
        assert_eq!(decode(&b[..n]), Err(ProtoError::Version(1)));
        let mut b = buf;
        b[5] = 9;
        assert_eq!(decode(&b[..n]), Err(ProtoError::Kind(9)));
        let mut b = buf;
        b[6] = 0;
        assert_eq!(decode(&b[..n]), Err(ProtoError::Rig(0)));
        // A heartbeat header with a command's length is malformed too.
        let mut b = buf;
        b[5] = Kind::Heartbeat as u8;
        assert!(matches!(decode(&b[..n]), Err(ProtoError::Length { .. })));
        // Arbitrary bytes never panic.
        for len in 0..MAX_LEN {
            let junk: Vec<u8> = (0..len).map(|i| (i * 37 % 251) as u8).collect();
            let _ = decode(&junk);
        }
    }

    #[test]
    fn stale_duplicate_and_wild_sequence_numbers_are_dropped() {
        let mut s = SeqTracker::default();
        assert!(s.accept(1, 10));
        assert!(!s.accept(1, 10));
        assert!(!s.accept(1, 9));
        assert!(s.accept(1, 12));
        assert!(!s.accept(1, 11));
        // One wild datagram far ahead is dropped and does not blind the tracker.
        assert!(!s.accept(1, 12 + SEQ_WINDOW + 1));
        assert!(!s.accept(1, 1 << 30));
        assert!(s.accept(1, 13));
        // Wrap-around.
        let mut s = SeqTracker::default();
        assert!(s.accept(1, u32::MAX - 1));
        assert!(s.accept(1, u32::MAX));
        assert!(s.accept(1, 0));
        assert!(s.accept(1, 1));
        assert!(!s.accept(1, u32::MAX));
    }

    #[test]
    fn a_reboot_or_a_resync_starts_over() {
        let mut s = SeqTracker::default();
        assert!(s.accept(1, 5000));
        // The rig rebooted: a new boot id, numbers from 1 again.
        assert!(s.accept(2, 1));
        assert!(s.accept(2, 2));
        // After a reset the console resynchronises: any number is accepted once.
        s.resync();
        assert!(s.accept(2, 100_000));
        assert_eq!(s.last(), 100_000);
    }
}
