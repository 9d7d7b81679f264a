//! A hardware emulator: the simulated plant behind the rig wire protocol, in real time.
//!
//! It listens on a UDP address, steps the plant at its own rate on absolute deadlines, applies
//! the newest command of the client that spoke last, and sends that client a sensor frame every
//! tick. Like a drive with a position hold, it holds the motors where they are (a PD on its own
//! motor encoders) when a command carries the hold flag or no command has come for
//! [`COMMAND_TIMEOUT_S`].

use super::os;
use super::protocol::{
    self, Header, Kind, Packet, SeqTracker, FLAG_HOLD, FLAG_RIG_HOLDING, MAX_LEN,
};
use crate::params::PlantParams;
use crate::plant::Plant;
use crate::rig::RigKind;
use std::net::{SocketAddr, UdpSocket};

/// How long the last command stays valid, s.
pub const COMMAND_TIMEOUT_S: f64 = 0.05;
/// Gains of the emulated drive's own position hold (V/rad, V·s/rad at the link).
const HOLD_KP: f64 = 70.0;
const HOLD_KD: f64 = 0.1;

/// What the emulator did, for its log line at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmulatorStats {
    /// Ticks run.
    pub ticks: u64,
    /// Commands applied.
    pub commands: u64,
    /// Datagrams rejected (malformed, foreign rig, stale).
    pub rejected: u64,
    /// Deadlines missed.
    pub overruns: u64,
}

/// Serves `kind`'s simulated plant on `socket` at `rate_hz` until `stop` returns true (checked
/// every tick). Returns what it did, or why the plant stopped.
pub fn serve(
    socket: UdpSocket,
    kind: RigKind,
    params: PlantParams,
    seed: u64,
    rate_hz: f64,
    mut stop: impl FnMut() -> bool,
) -> Result<EmulatorStats, String> {
    let mut plant = Plant::new(kind, params, seed, rate_hz).map_err(|e| e.to_string())?;
    socket.set_nonblocking(true).map_err(|e| e.to_string())?;
    let dt = 1.0 / rate_hz;
    let period = (1e9 / rate_hz).round() as u64;
    let timeout_ticks = (COMMAND_TIMEOUT_S / dt).ceil() as u64;
    let mut stats = EmulatorStats::default();
    let mut client: Option<SocketAddr> = None;
    let mut rx = SeqTracker::default();
    let mut seq: u32 = 0;
    let mut volts = [0.0; 3];
    let mut last_command_tick: Option<u64> = None;
    let mut hold_flag = true;
    let mut hold_at: Option<[f64; 3]> = None;
    let mut prev_motor = plant.truth().motor;
    let mut rbuf = [0u8; MAX_LEN + 1];
    let mut sbuf = [0u8; MAX_LEN];
    let t0 = os::now_ns();
    let mut next = t0 + period;
    while !stop() {
        os::sleep_until(next);
        let now = os::now_ns();
        let missed = now.saturating_sub(next) / period;
        stats.overruns += missed;
        next += (missed + 1) * period;
        // Commands: the newest valid one wins.
        loop {
            match socket.recv_from(&mut rbuf) {
                Ok((n, from)) => match protocol::decode(&rbuf[..n]) {
                    Ok(Packet::Command { header, volts: v }) if header.rig == kind => {
                        if client != Some(from) {
                            client = Some(from);
                            rx = SeqTracker::default();
                        }
                        if rx.accept(header.seq) {
                            stats.commands += 1;
                            volts = v;
                            hold_flag = header.flags & FLAG_HOLD != 0;
                            last_command_tick = Some(stats.ticks);
                        }
                    }
                    Ok(Packet::Heartbeat { header }) if header.rig == kind => {
                        client = Some(from);
                    }
                    Ok(p) => {
                        // Another rig's console: tell it which rig this is, and ignore it.
                        stats.rejected += 1;
                        let ack = match p {
                            Packet::Command { header, .. }
                            | Packet::Sensors { header, .. }
                            | Packet::Heartbeat { header } => header.seq,
                        };
                        let h = Header {
                            kind: Kind::Heartbeat,
                            rig: kind,
                            flags: 0,
                            seq: 0,
                            ack,
                            t_us: 0,
                        };
                        let n = protocol::encode_heartbeat(&mut sbuf, &h);
                        let _ = socket.send_to(&sbuf[..n], from);
                    }
                    Err(_) => stats.rejected += 1,
                },
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(format!("the emulator's socket failed: {e}")),
            }
        }
        let fresh = last_command_tick.is_some_and(|t| stats.ticks - t <= timeout_ticks);
        let truth = plant.truth();
        let holding = hold_flag || !fresh || !volts.iter().all(|v| v.is_finite());
        let u = if holding {
            let at = *hold_at.get_or_insert(truth.motor);
            [0, 1, 2].map(|k| {
                let rate = (truth.motor[k] - prev_motor[k]) / dt;
                HOLD_KP * (at[k] - truth.motor[k]) - HOLD_KD * rate
            })
        } else {
            hold_at = None;
            volts
        };
        prev_motor = truth.motor;
        let frame = plant.sense();
        if let Some(to) = client {
            seq = seq.wrapping_add(1);
            let h = Header {
                kind: Kind::Sensors,
                rig: kind,
                flags: if holding { FLAG_RIG_HOLDING } else { 0 },
                seq,
                ack: rx.last(),
                t_us: (frame.t * 1e6).round() as u64,
            };
            let n = protocol::encode_sensors(&mut sbuf, &h, &frame);
            match socket.send_to(&sbuf[..n], to) {
                Ok(_) => {}
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                    ) => {}
                Err(e) => return Err(format!("the emulator cannot send: {e}")),
            }
        }
        plant.step(u).map_err(|e| e.to_string())?;
        stats.ticks += 1;
    }
    Ok(stats)
}
