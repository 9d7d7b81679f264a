//! A hardware emulator: the simulated plant behind the rig wire protocol, in real time.
//!
//! It listens on a UDP address, steps the plant at its own rate on absolute deadlines, serves one
//! client (the first to speak, until it has been silent for [`COMMAND_TIMEOUT_S`]; others are
//! ignored meanwhile), applies that client's newest command, and sends it a sensor frame every
//! tick. Like a drive with a position hold, it holds the motors where they are (a PD on its own
//! motor encoders) when a command carries the hold flag or no command has come for
//! [`COMMAND_TIMEOUT_S`]. Injected faults (`--inject`) act on its sensor frames and on its link.

use super::inject::{InjectSpec, Injector};
use super::io::{boot_id, send_dropped, DriveHold};
use super::os;
use super::protocol::{
    self, Header, Kind, Packet, SeqTracker, FLAG_HOLD, FLAG_RIG_HOLDING, MAX_LEN,
};
use crate::params::PlantParams;
use crate::plant::Plant;
use crate::rig::RigKind;
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};

/// How long the last command stays valid, s.
pub const COMMAND_TIMEOUT_S: f64 = 0.05;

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
    /// Datagrams from a second client, ignored while the first one is served.
    pub foreign: u64,
    /// Reboots (injected `restart`).
    pub restarts: u64,
}

/// Serves `kind`'s simulated plant on `socket` at `rate_hz` until `stop` returns true (checked
/// every tick), with the faults of `inject` (rig seconds from the start). Returns what it did,
/// or why the plant stopped.
pub fn serve(
    socket: UdpSocket,
    kind: RigKind,
    params: PlantParams,
    seed: u64,
    rate_hz: f64,
    inject: &[InjectSpec],
    mut stop: impl FnMut() -> bool,
) -> Result<EmulatorStats, String> {
    let mut plant = Plant::new(kind, params, seed, rate_hz).map_err(|e| e.to_string())?;
    socket.set_nonblocking(true).map_err(|e| e.to_string())?;
    let mut injector = Injector::default();
    for spec in inject {
        spec.check_rig(kind)?;
        injector
            .add(*spec)
            .map_err(|_| "too many injected faults".to_string())?;
    }
    let dt = 1.0 / rate_hz;
    let period = (1e9 / rate_hz).round() as u64;
    let timeout_ticks = (COMMAND_TIMEOUT_S / dt).ceil() as u64;
    let mut stats = EmulatorStats::default();
    let mut client: Option<SocketAddr> = None;
    let mut last_heard: u64 = 0;
    let mut rx = SeqTracker::default();
    let mut boot = boot_id();
    let mut seq: u32 = 0;
    let mut volts = [0.0; 3];
    let mut last_command_tick: Option<u64> = None;
    let mut hold_flag = true;
    let mut drive = DriveHold::default();
    let mut rbuf = [0u8; MAX_LEN + 1];
    let mut sbuf = [0u8; MAX_LEN];
    // Datagrams held back by an injected delay or reordering: (due tick, bytes).
    let mut late: VecDeque<(u64, Vec<u8>)> = VecDeque::new();
    let mut held_back: Option<Vec<u8>> = None;
    let t0 = os::now_ns();
    let mut next = t0 + period;
    while !stop() {
        os::sleep_until(next);
        let now = os::now_ns();
        let missed = now.saturating_sub(next) / period;
        stats.overruns += missed;
        next += (missed + 1) * period;
        let tick = stats.ticks;
        // The client: whoever speaks first, until it has been silent for the command timeout.
        if client.is_some() && tick - last_heard > timeout_ticks {
            client = None;
        }
        // Commands: the newest valid one of the client wins.
        for _ in 0..64 {
            match socket.recv_from(&mut rbuf) {
                Ok((n, from)) => match protocol::decode(&rbuf[..n]) {
                    Ok(Packet::Command { header, volts: v }) if header.rig == kind => {
                        if client.is_some_and(|c| c != from) {
                            stats.foreign += 1;
                            continue;
                        }
                        if client.is_none() {
                            client = Some(from);
                            rx.resync();
                        }
                        last_heard = tick;
                        if rx.accept(header.boot, header.seq) {
                            stats.commands += 1;
                            volts = v;
                            hold_flag = header.flags & FLAG_HOLD != 0;
                            last_command_tick = Some(tick);
                        }
                    }
                    Ok(Packet::Heartbeat { header }) if header.rig == kind => {
                        if client.is_none() || client == Some(from) {
                            client = Some(from);
                            last_heard = tick;
                        } else {
                            stats.foreign += 1;
                        }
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
                            boot,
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
        let fresh = last_command_tick.is_some_and(|t| tick - t <= timeout_ticks);
        let truth = plant.truth();
        let holding = hold_flag || !fresh || !volts.iter().all(|v| v.is_finite());
        let u = if holding {
            drive.volts(truth.motor, dt)
        } else {
            drive.release(truth.motor);
            volts
        };
        let frame = plant.sense();
        let link = injector.link(frame.t);
        if link.restart {
            // A reboot: a new boot id, numbers from the start, the client forgotten.
            boot = boot.wrapping_add(0x9E37_79B9) | 1;
            seq = 0;
            rx.resync();
            stats.restarts += 1;
        }
        let frame = injector.apply(frame);
        if let (Some(to), Some(frame)) = (client, frame) {
            seq = seq.wrapping_add(1);
            let h = Header {
                kind: Kind::Sensors,
                rig: kind,
                flags: if holding { FLAG_RIG_HOLDING } else { 0 },
                seq,
                ack: rx.last(),
                t_us: (frame.t * 1e6).round() as u64,
                boot,
            };
            let n = protocol::encode_sensors(&mut sbuf, &h, &frame);
            let bytes = &sbuf[..n];
            let mut out: [Option<Vec<u8>>; 3] = [None, None, None];
            if link.loss > 0.0 && injector.uniform() < link.loss {
                // lost
            } else if link.delay_s > 0.0 {
                late.push_back((tick + (link.delay_s / dt).round() as u64, bytes.to_vec()));
            } else if link.reorder > 0.0 && held_back.is_none() && injector.uniform() < link.reorder
            {
                held_back = Some(bytes.to_vec());
            } else {
                out[0] = Some(bytes.to_vec());
                if link.duplicate > 0.0 && injector.uniform() < link.duplicate {
                    out[1] = Some(bytes.to_vec());
                }
                out[2] = held_back.take();
            }
            while late.front().is_some_and(|(due, _)| *due <= tick) {
                if let Some((_, b)) = late.pop_front() {
                    send(&socket, &b, to)?;
                }
            }
            for b in out.iter().flatten() {
                send(&socket, b, to)?;
            }
        }
        plant.step(u).map_err(|e| e.to_string())?;
        stats.ticks += 1;
    }
    Ok(stats)
}

fn send(socket: &UdpSocket, b: &[u8], to: SocketAddr) -> Result<(), String> {
    match socket.send_to(b, to) {
        Ok(_) => Ok(()),
        Err(e) if send_dropped(&e) => Ok(()),
        Err(e) => Err(format!("the emulator cannot send: {e}")),
    }
}
