//! The rig wire protocol decoder (`controller::live::protocol::decode`) on arbitrary datagrams:
//! it never panics; a decoded command or heartbeat re-encodes to exactly the bytes received; a
//! decoded sensor frame re-encodes to a canonical datagram that decodes to the same frame (the
//! reserved bytes and the payload of absent sensors are not kept, so the bytes can differ
//! there). The decoded frame then goes where a live loop sends it, with whatever times and
//! values the datagram carries: the plan's setpoint and metrics window, the metrics, and the
//! controller of its rig. None of them may panic.

#![no_main]

use std::sync::OnceLock;

use controller::live::protocol::{
    decode, encode_command, encode_heartbeat, encode_sensors, Packet, MAX_LEN,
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

fuzz_target!(|data: &[u8]| {
    let Ok(packet) = decode(data) else {
        return;
    };
    let mut buf = [0u8; MAX_LEN];
    match packet {
        Packet::Command { header, volts } => {
            let n = encode_command(&mut buf, &header, volts);
            assert_eq!(&buf[..n], data, "a command re-encodes to its bytes");
        }
        Packet::Heartbeat { header } => {
            let n = encode_heartbeat(&mut buf, &header);
            assert_eq!(&buf[..n], data, "a heartbeat re-encodes to its bytes");
        }
        Packet::Sensors { header, frame } => {
            let n = encode_sensors(&mut buf, &header, &frame);
            assert_eq!(n, data.len());
            // The canonical datagram is a fixed point: decode and encode again, same bytes.
            let Ok(Packet::Sensors {
                header: h2,
                frame: f2,
            }) = decode(&buf[..n])
            else {
                panic!("a re-encoded sensor frame does not decode");
            };
            assert_eq!(h2, header);
            let mut again = [0u8; MAX_LEN];
            let m = encode_sensors(&mut again, &h2, &f2);
            assert_eq!(&again[..m], &buf[..n], "re-encoding is stable");
            // The bytes the decoder reads are the bytes it was given.
            assert_eq!(&buf[..24], &data[..24], "the header is kept");
            assert_eq!(&buf[36..60], &data[36..60], "the motor readings are kept");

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
