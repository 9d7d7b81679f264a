//! The rig protocol's layouts, tags and sequence window.

use super::*;

fn header(kind: Kind, rig: RigKind, seq: u32) -> Header {
    Header {
        kind,
        rig,
        flags: 0,
        seq,
        ack: 77,
        t_us: 1_234_567,
        boot: 0xB007,
    }
}

fn key() -> Auth {
    Auth::new(b"0123456789abcdef0123456789abcdef")
}

#[test]
fn command_round_trips_and_carries_its_control_word() {
    let mut buf = [0u8; MAX_LEN];
    let h = header(Kind::Command, RigKind::Mapaman, 5);
    let word = Controlword(Controlword::QUICK_STOP | Controlword::ENABLE);
    let n = encode_command(&mut buf, &h, word, [1.5, -2.25, 12.0], &key());
    assert_eq!(n, COMMAND_LEN);
    assert!(key().verify(&buf[..n]));
    assert_eq!(
        decode(&buf[..n]),
        Ok(Packet::Command {
            header: Header { flags: word.0, ..h },
            volts: [1.5, -2.25, 12.0]
        })
    );
}

#[test]
fn sensors_round_trip_for_both_rigs_with_the_drive_state() {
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
                missing: crate::sensors::missing_bit(1, 2),
            },
            DriveReport {
                state: DriveState::FaultReactionActive,
                fault: Some(DriveFault::CommandTimeout),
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
                missing: 0,
            },
            DriveReport {
                state: DriveState::OperationEnabled,
                fault: None,
            },
        ),
    ];
    for (rig, f, d) in frames {
        let h = header(Kind::Sensors, rig, 9);
        let n = encode_sensors(&mut buf, &h, &f, d, &key());
        assert!(key().verify(&buf[..n]));
        match decode(&buf[..n]).unwrap() {
            Packet::Sensors {
                header,
                frame,
                drive,
                fault,
            } => {
                assert_eq!(header, h);
                assert_eq!(frame, f);
                assert_eq!((drive, fault), (d.state, d.fault));
            }
            p => panic!("{p:?}"),
        }
    }
}

#[test]
fn a_tag_is_the_keys_and_the_sessions_own() {
    let mut buf = [0u8; MAX_LEN];
    let h = header(Kind::Command, RigKind::Rrr3, 1);
    let n = encode_command(&mut buf, &h, Controlword::VOLTS, [12.0; 3], &key());
    assert!(key().verify(&buf[..n]));
    // Another key, a flipped bit anywhere, a cut datagram: refused.
    assert!(!Auth::new(b"another key of the same length!!").verify(&buf[..n]));
    for i in 0..n {
        let mut b = buf;
        b[i] ^= 0x10;
        assert!(!key().verify(&b[..n]), "byte {i}");
    }
    assert!(!key().verify(&buf[..n - 1]));
    assert!(!key().verify(&buf[..4]));
    // Sessions differ by either nonce, and differ from the key itself.
    let (a, b) = ([1u8; NONCE_LEN], [2u8; NONCE_LEN]);
    let s = key().session(&a, &b);
    let n = encode_command(&mut buf, &h, Controlword::VOLTS, [12.0; 3], &s);
    assert!(s.verify(&buf[..n]));
    assert!(!key().verify(&buf[..n]));
    assert!(!key().session(&b, &a).verify(&buf[..n]));
    assert!(!key().session(&a, &a).verify(&buf[..n]));
    // Nonces differ per counter.
    let seed = [7u8; 32];
    assert_ne!(key().nonce(&seed, 1), key().nonce(&seed, 2));
}

#[test]
fn handshakes_round_trip() {
    let mut buf = [0u8; MAX_LEN];
    let h = header(Kind::Hello, RigKind::Mapaman, 0);
    let n = encode_hello(&mut buf, &h, &[3; NONCE_LEN], &key());
    assert_eq!(n, HELLO_LEN);
    assert!(
        matches!(decode(&buf[..n]), Ok(Packet::Hello { nonce, .. }) if nonce == [3; NONCE_LEN])
    );
    let n = encode_welcome(&mut buf, &h, &[4; NONCE_LEN], &[3; NONCE_LEN], &key());
    assert_eq!(n, WELCOME_LEN);
    assert!(matches!(
        decode(&buf[..n]),
        Ok(Packet::Welcome { nonce, echo, .. }) if nonce == [4; NONCE_LEN] && echo == [3; NONCE_LEN]
    ));
}

#[test]
fn malformed_datagrams_are_rejected() {
    let mut buf = [0u8; MAX_LEN];
    let h = header(Kind::Command, RigKind::Rrr3, 1);
    let n = encode_command(&mut buf, &h, Controlword::VOLTS, [0.0; 3], &key());
    assert!(matches!(decode(&buf[..10]), Err(ProtoError::Length { .. })));
    assert!(matches!(
        decode(&buf[..n - 1]),
        Err(ProtoError::Length { .. })
    ));
    let mut b = buf;
    b[0] = b'X';
    assert_eq!(decode(&b[..n]), Err(ProtoError::Magic));
    let mut b = buf;
    b[4] = 2;
    assert_eq!(decode(&b[..n]), Err(ProtoError::Version(2)));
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
    // An unknown drive state.
    let f = SensorFrame::default();
    let d = DriveReport {
        state: DriveState::Fault,
        fault: None,
    };
    let n = encode_sensors(
        &mut buf,
        &header(Kind::Sensors, RigKind::Rrr3, 1),
        &f,
        d,
        &key(),
    );
    let mut b = buf;
    b[HEADER_LEN + 1] = 8;
    assert_eq!(decode(&b[..n]), Err(ProtoError::Drive(8)));
    // Arbitrary bytes never panic.
    for len in 0..MAX_LEN {
        let junk: Vec<u8> = (0..len).map(|i| (i * 37 % 251) as u8).collect();
        let _ = decode(&junk);
        let _ = key().verify(&junk);
    }
}

#[test]
fn stale_duplicate_and_wild_sequence_numbers_are_dropped() {
    let mut s = SeqTracker::default();
    assert!(s.accept(10));
    assert!(!s.accept(10));
    assert!(!s.accept(9));
    assert!(s.accept(12));
    assert!(!s.accept(11));
    // One wild datagram far ahead is dropped and does not blind the tracker.
    assert!(!s.accept(12 + SEQ_WINDOW + 1));
    assert!(!s.accept(1 << 30));
    assert!(s.accept(13));
    // Wrap-around.
    let mut s = SeqTracker::default();
    assert!(s.accept(u32::MAX - 1));
    assert!(s.accept(u32::MAX));
    assert!(s.accept(0));
    assert!(s.accept(1));
    assert!(!s.accept(u32::MAX));
    // After a reset the console resynchronises: any number is accepted once.
    s.resync();
    assert!(s.accept(100_000));
    assert_eq!(s.last(), 100_000);
}
