//! Properties of the rig wire protocol's decoder, through the public API only (the fuzz
//! target `protocol_decode` checks the same on libFuzzer's inputs; docs/FUZZING.md):
//! `decode` never panics on any bytes; a decoded command or heartbeat re-encodes to exactly
//! the bytes received; a decoded sensor frame re-encodes to a canonical datagram that is a
//! fixed point of decode → encode, and keeps every byte the decoder reads.
//!
//! Deterministic: a fixed number of cases from a fixed seed.

use controller::live::drive::{Controlword, DriveFault, DriveState};
use controller::live::protocol::{
    decode, encode_command, encode_heartbeat, encode_hello, encode_sensors, encode_welcome, Auth,
    DriveReport, Header, Kind, Packet, ProtoError, COMMAND_LEN, HEADER_LEN, HEARTBEAT_LEN,
    HELLO_LEN, MAX_LEN, SENSORS_LEN, TAG_LEN, WELCOME_LEN,
};
use controller::rig::RigKind;
use controller::sensors::{SensorFrame, Timed};
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};

fn config(seed: u64) -> Config {
    Config {
        cases: 1000,
        rng_seed: RngSeed::Fixed(seed),
        failure_persistence: None,
        ..Config::default()
    }
}

/// Encodes a packet as the rig or the console would send it, under a fixed key.
fn encode(p: &Packet) -> Vec<u8> {
    let key = Auth::new(b"properties of the rig protocol");
    let mut buf = [0u8; MAX_LEN];
    let n = match p {
        Packet::Command { header, volts } => {
            encode_command(&mut buf, header, Controlword(header.flags), *volts, &key)
        }
        Packet::Heartbeat { header } => encode_heartbeat(&mut buf, header, &key),
        Packet::Sensors {
            header,
            frame,
            drive,
            fault,
        } => {
            let d = DriveReport {
                state: *drive,
                fault: *fault,
            };
            encode_sensors(&mut buf, header, frame, d, &key)
        }
        Packet::Hello { header, nonce } => encode_hello(&mut buf, header, nonce, &key),
        Packet::Welcome {
            header,
            nonce,
            echo,
        } => encode_welcome(&mut buf, header, nonce, echo, &key),
    };
    buf[..n].to_vec()
}

/// The decoder's contract on one datagram.
fn check(data: &[u8]) -> Result<(), TestCaseError> {
    let packet = match decode(data) {
        Ok(p) => p,
        Err(ProtoError::Length { got, want }) => {
            prop_assert_eq!(got, data.len());
            prop_assert!(want != got);
            return Ok(());
        }
        Err(_) => {
            prop_assert!(data.len() >= HEADER_LEN);
            return Ok(());
        }
    };
    let bytes = encode(&packet);
    prop_assert_eq!(bytes.len(), data.len());
    // The tag is the encoder's key's; everything before it is what was received.
    let body = data.len() - TAG_LEN;
    match packet {
        Packet::Command { .. }
        | Packet::Heartbeat { .. }
        | Packet::Hello { .. }
        | Packet::Welcome { .. } => {
            prop_assert_eq!(
                &bytes[..body],
                &data[..body],
                "re-encodes to the bytes received"
            );
        }
        Packet::Sensors { .. } => {
            let again = decode(&bytes);
            prop_assert!(again.is_ok(), "{:?}", again);
            prop_assert_eq!(encode(&again.unwrap()), bytes.clone(), "a fixed point");
            // The header and the motor readings are always read, so always kept; so is every
            // present group (flags in the low 4 bits of the first payload byte).
            prop_assert_eq!(&bytes[..HEADER_LEN], &data[..HEADER_LEN]);
            let o = HEADER_LEN;
            prop_assert_eq!(bytes[o], data[o] & 0x0f);
            // The drive's state and fault, and the missing channels, are kept.
            prop_assert_eq!(&bytes[o + 1..o + 4], &data[o + 1..o + 4]);
            prop_assert_eq!(&bytes[o + 12..o + 36], &data[o + 12..o + 36]);
            for (bit, words) in [(1u8, 3..6), (2, 6..9)] {
                if data[o] & bit != 0 {
                    let r = o + 12 + 8 * words.start..o + 12 + 8 * words.end;
                    prop_assert_eq!(&bytes[r.clone()], &data[r]);
                }
            }
        }
    }
    Ok(())
}

fn f64_bits() -> impl Strategy<Value = f64> {
    prop_oneof![
        any::<u64>().prop_map(f64::from_bits),
        -20.0f64..20.0,
        Just(f64::NAN),
        Just(f64::INFINITY),
    ]
}

fn header() -> impl Strategy<Value = Header> {
    (
        prop::sample::select(vec![
            Kind::Command,
            Kind::Sensors,
            Kind::Heartbeat,
            Kind::Hello,
            Kind::Welcome,
        ]),
        prop::sample::select(RigKind::ALL.to_vec()),
        any::<u8>(),
        any::<u32>(),
        any::<u32>(),
        any::<u64>(),
        any::<u32>(),
    )
        .prop_map(|(kind, rig, flags, seq, ack, t_us, boot)| Header {
            kind,
            rig,
            flags,
            seq,
            ack,
            t_us,
            boot,
        })
}

fn three() -> impl Strategy<Value = [f64; 3]> {
    [f64_bits(), f64_bits(), f64_bits()]
}

fn packet() -> impl Strategy<Value = Packet> {
    let frame = (
        three(),
        prop::option::of(three()),
        prop::option::of(three()),
        prop::option::of((f64_bits(), any::<u32>(), three())),
        prop::option::of((f64_bits(), any::<u32>(), [f64_bits(), f64_bits()])),
    );
    let drive = (
        prop::sample::select(DriveState::ALL.to_vec()),
        prop::option::of(Just(DriveFault::CommandTimeout)),
        0u16..0x200,
        any::<[u8; 16]>(),
        any::<[u8; 16]>(),
    );
    (header(), three(), frame, drive).prop_map(
        |(header, volts, (motor, rocker, strut, imu, tablet), (drive, fault, missing, n1, n2))| {
            match header.kind {
                Kind::Command => Packet::Command { header, volts },
                Kind::Heartbeat => Packet::Heartbeat { header },
                Kind::Hello => Packet::Hello { header, nonce: n1 },
                Kind::Welcome => Packet::Welcome {
                    header,
                    nonce: n1,
                    echo: n2,
                },
                Kind::Sensors => Packet::Sensors {
                    header,
                    drive,
                    fault,
                    frame: SensorFrame {
                        seq: u64::from(header.seq),
                        t: header.t_us as f64 * 1e-6,
                        motor,
                        rocker,
                        strut,
                        imu: imu.map(|(t, seq, value)| Timed {
                            t,
                            seq: u64::from(seq),
                            value,
                        }),
                        tablet: tablet.map(|(t, seq, value)| Timed {
                            t,
                            seq: u64::from(seq),
                            value,
                        }),
                        missing,
                    },
                },
            }
        },
    )
}

proptest! {
    #![proptest_config(config(0x9a7e_0001))]

    #[test]
    fn arbitrary_bytes_never_panic(data in prop::collection::vec(any::<u8>(), 0..=MAX_LEN + 8)) {
        check(&data)?;
    }

    /// Valid datagrams with a few bytes changed and the length sometimes cut or grown: the
    /// inputs that get past the magic, version and length checks.
    #[test]
    fn mutated_datagrams_never_panic(
        p in packet(),
        edits in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..5),
        resize in prop_oneof![Just(None), (0usize..=MAX_LEN + 4).prop_map(Some)],
    ) {
        let mut data = encode(&p);
        for (at, byte) in edits {
            let i = at.index(data.len());
            data[i] = byte;
        }
        if let Some(n) = resize {
            data.resize(n, 0x5a);
        }
        check(&data)?;
    }

    /// Every packet the encoders write decodes to itself: the same bytes once more.
    #[test]
    fn encoded_packets_decode_to_themselves(p in packet()) {
        let bytes = encode(&p);
        prop_assert_eq!(bytes.len(), match p {
            Packet::Command { .. } => COMMAND_LEN,
            Packet::Heartbeat { .. } => HEARTBEAT_LEN,
            Packet::Sensors { .. } => SENSORS_LEN,
            Packet::Hello { .. } => HELLO_LEN,
            Packet::Welcome { .. } => WELCOME_LEN,
        });
        let back = decode(&bytes);
        prop_assert!(back.is_ok(), "{:?}", back);
        let back = back.unwrap();
        prop_assert_eq!(encode(&back), bytes.clone());
        check(&bytes)?;
        // Present sensor groups come back bit for bit, absent ones stay absent.
        if let (Packet::Sensors { frame: a, .. }, Packet::Sensors { frame: b, .. }) = (p, back) {
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&a.motor), bits(&b.motor));
            prop_assert_eq!(a.rocker.map(|v| bits(&v)), b.rocker.map(|v| bits(&v)));
            prop_assert_eq!(a.strut.map(|v| bits(&v)), b.strut.map(|v| bits(&v)));
            prop_assert_eq!(
                a.imu.map(|i| (i.t.to_bits(), i.seq, bits(&i.value))),
                b.imu.map(|i| (i.t.to_bits(), i.seq, bits(&i.value)))
            );
            prop_assert_eq!(
                a.tablet.map(|i| (i.t.to_bits(), i.seq, bits(&i.value))),
                b.tablet.map(|i| (i.t.to_bits(), i.seq, bits(&i.value)))
            );
        }
    }
}
