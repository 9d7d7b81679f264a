//! The rig wire protocol decoder (`controller::live::protocol::decode`, protocol v3) on
//! arbitrary datagrams: it never panics; a decoded command, heartbeat, hello or welcome
//! re-encodes to exactly the bytes received except the 16-byte tag, which is the encoder's key's
//! (a fixed key here: fuzzed bytes never carry a valid tag, and `decode` does not check it); a
//! decoded sensor frame re-encodes to a canonical datagram that is a fixed point of decode →
//! encode and keeps every byte the decoder reads (the header, the presence bits, the drive's
//! state, its fault code and the missing channels, the motor readings and the present encoder
//! groups; the reserved bits and the payload of absent sensors are not kept, so the bytes can
//! differ there). The decoded frame then goes where a live loop sends it, with whatever times
//! and values the datagram carries: the plan's setpoint and metrics window, the metrics, and
//! the controller of its rig. None of them may panic.
//!
//! `controller/tests/protocol_props.rs` checks the same properties with bounded, seeded cases.

#![no_main]

use std::sync::OnceLock;

use controller::live::drive::Controlword;
use controller::live::protocol::{
    decode, encode_command, encode_heartbeat, encode_hello, encode_sensors, encode_welcome, Auth,
    DriveReport, Packet, HEADER_LEN, MAX_LEN, TAG_LEN,
};
use controller::rig::{Kinematics, Plan, RigKind};
use controller::strategy::{Controller, Gains};
use controller::trial::MetricsAcc;
use libfuzzer_sys::fuzz_target;

/// A short plan per rig, built once.
fn plans() -> &'static [Plan; 2] {
    static PLANS: OnceLock<[Plan; 2]> = OnceLock::new();
    PLANS.get_or_init(|| {
        RigKind::ALL.map(|kind| {
            let spec: trajectories::Spec = "sine:amplitude=2,freq_hz=1,cycles=1".parse().unwrap();
            let traj = spec.build(&kind.frame()).unwrap();
            Kinematics::nominal(kind).plan(&traj).unwrap()
        })
    })
}

/// The fixed key the re-encoded datagrams are tagged with.
fn key() -> &'static Auth {
    static KEY: OnceLock<Auth> = OnceLock::new();
    KEY.get_or_init(|| Auth::new(b"fuzzing the rig protocol"))
}

/// Encodes a packet as the rig or the console would send it, under [`key`]; returns its length.
fn encode(buf: &mut [u8; MAX_LEN], p: &Packet) -> usize {
    let key = key();
    match p {
        Packet::Command { header, volts } => {
            encode_command(buf, header, Controlword(header.flags), *volts, key)
        }
        Packet::Heartbeat { header } => encode_heartbeat(buf, header, key),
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
            encode_sensors(buf, header, frame, d, key)
        }
        Packet::Hello { header, nonce } => encode_hello(buf, header, nonce, key),
        Packet::Welcome {
            header,
            nonce,
            echo,
        } => encode_welcome(buf, header, nonce, echo, key),
    }
}

fuzz_target!(|data: &[u8]| {
    let Ok(packet) = decode(data) else {
        return;
    };
    let mut buf = [0u8; MAX_LEN];
    let n = encode(&mut buf, &packet);
    assert_eq!(n, data.len(), "a datagram re-encodes to its length");
    assert!(key().verify(&buf[..n]), "the re-encoded tag is the key's");
    // The tag is the encoder's key's; everything before it is what was received.
    let body = n - TAG_LEN;
    match packet {
        Packet::Command { .. }
        | Packet::Heartbeat { .. }
        | Packet::Hello { .. }
        | Packet::Welcome { .. } => {
            assert_eq!(
                &buf[..body],
                &data[..body],
                "re-encodes to the bytes received"
            );
        }
        Packet::Sensors { header, frame, .. } => {
            // The canonical datagram is a fixed point: decode and encode again, same bytes.
            let Ok(again) = decode(&buf[..n]) else {
                panic!("a re-encoded sensor frame does not decode");
            };
            assert!(matches!(again, Packet::Sensors { .. }));
            assert_eq!(*again.header(), header);
            let mut twice = [0u8; MAX_LEN];
            let m = encode(&mut twice, &again);
            assert_eq!(&twice[..m], &buf[..n], "re-encoding is stable");
            // The bytes the decoder reads are the bytes it was given: the header, the presence
            // bits (the low four of the first payload byte), the drive's state, its fault code
            // and the missing channels, the motor readings, and every present encoder group.
            assert_eq!(
                &buf[..HEADER_LEN],
                &data[..HEADER_LEN],
                "the header is kept"
            );
            let o = HEADER_LEN;
            assert_eq!(buf[o], data[o] & 0x0f, "the presence bits are kept");
            assert_eq!(
                &buf[o + 1..o + 4],
                &data[o + 1..o + 4],
                "the drive report is kept"
            );
            assert_eq!(
                &buf[o + 12..o + 36],
                &data[o + 12..o + 36],
                "the motor readings are kept"
            );
            for (bit, words) in [(1u8, 3..6), (2, 6..9)] {
                if data[o] & bit != 0 {
                    let r = o + 12 + 8 * words.start..o + 12 + 8 * words.end;
                    assert_eq!(&buf[r.clone()], &data[r], "a present encoder group is kept");
                }
            }

            let kind = header.rig;
            let plan = &plans()[kind as usize];
            for t in [
                frame.t,
                frame.imu.map_or(0.0, |i| i.t),
                frame.tablet.map_or(0.0, |i| i.t),
            ] {
                let _ = plan.setpoint(t);
                let _ = plan.traj.at(t);
                let _ = plan.traj.in_measure(t);
            }
            let (x_d, theta_d) = plan.setpoint(frame.t);
            for &strategy in kind.strategies() {
                let mut ctl = Controller::new(
                    kind,
                    strategy,
                    Gains::default_for(kind, strategy),
                    1000.0,
                    12.0,
                );
                if let Ok(out) = ctl.tick(x_d, theta_d, &frame) {
                    let mut acc = MetricsAcc::new(kind);
                    acc.add(x_d, &frame, &out, None, |t| plan.traj.at(t));
                    let _ = acc.finish();
                }
            }
        }
    }
});
