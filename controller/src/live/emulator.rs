//! A hardware emulator: the simulated plant behind the rig wire protocol, in real time.
//!
//! It listens on a UDP address and steps the plant at its own rate on absolute deadlines. Its
//! drive is the [`DriveModel`] every rig has: switched on disabled with the brake applied at
//! start, enabled only by a console's explicit three-step enable, a quick stop on its own motor
//! encoder (the reading it reports, injected faults included), torque off with the brake on
//! `DISABLE`, and on its own command timeout ([`COMMAND_TIMEOUT_S`]) a fault reaction that
//! latches `fault` until a fault reset. It serves one authenticated session at a time (rig
//! protocol v3: a hello under the shared key opens it; a second console is ignored while the
//! first has been heard within the timeout) and sends its console a sensor frame every tick.
//! Injected faults (`--inject`) act on its sensor frames and on its link; a `restart` is a
//! reboot: a new boot id, the session and the drive's state lost.

use super::drive::{Controlword, DriveModel, COMMAND_TIMEOUT_S};
use super::inject::{InjectSpec, Injector, LinkFaults};
use super::key::{random_seed, RigKey};
use super::os;
use super::protocol::{
    self, Auth, DriveReport, Header, Kind, Packet, SeqTracker, FLAG_BUSY, FLAG_RIG_HOLDING, MAX_LEN,
};
use super::udp::{boot_id, send_dropped};
use crate::params::PlantParams;
use crate::plant::{Plant, PlantError};
use crate::rig::RigKind;
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};

/// What the emulator did, for its log line at the end.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EmulatorStats {
    /// Ticks run.
    pub ticks: u64,
    /// Commands applied.
    pub commands: u64,
    /// Datagrams rejected (malformed, unauthenticated, foreign rig, stale).
    pub rejected: u64,
    /// Deadlines missed.
    pub overruns: u64,
    /// Datagrams from a second console, ignored while the first one is served.
    pub foreign: u64,
    /// Reboots (injected `restart`).
    pub restarts: u64,
    /// Sessions opened.
    pub sessions: u64,
}

/// Why the emulator stopped.
#[derive(Debug, thiserror::Error)]
pub enum EmulatorError {
    /// The plant could not be built or could not go on.
    #[error("the emulated plant stopped: {0}")]
    Plant(#[from] PlantError),
    /// The socket failed.
    #[error("the emulator's socket failed: {0}")]
    Socket(#[from] std::io::Error),
    /// An injected fault is not for this rig.
    #[error(transparent)]
    Inject(#[from] super::inject::InjectError),
    /// More injected faults than the table holds.
    #[error("too many injected faults")]
    TooManyFaults,
}

/// How to emulate a rig.
#[derive(Debug, Clone)]
pub struct EmulatorConfig {
    /// The rig.
    pub kind: RigKind,
    /// Its plant.
    pub params: PlantParams,
    /// The plant's seed.
    pub seed: u64,
    /// The emulator's rate, Hz.
    pub rate_hz: f64,
    /// Faults to inject, rig seconds from the start.
    pub inject: Vec<InjectSpec>,
    /// The shared key of the rig protocol.
    pub key: RigKey,
    /// Joint angles to start at, rad (home when `None`).
    pub start: Option<[f64; 3]>,
}

/// The console being served.
struct Session {
    addr: SocketAddr,
    /// Its hello's nonce and ours: a repeated hello is answered with the same welcome.
    nonces: ([u8; protocol::NONCE_LEN], [u8; protocol::NONCE_LEN]),
    auth: Auth,
    rx: SeqTracker,
    last_heard: u64,
}

struct Emulator {
    kind: RigKind,
    socket: UdpSocket,
    key: Auth,
    seed: [u8; 32],
    nonces: u64,
    session: Option<Session>,
    plant: Plant,
    drive: DriveModel,
    /// The motor reading the drive holds on: the one it reports.
    reading: [f64; 3],
    injector: Injector,
    boot: u32,
    seq: u32,
    timeout_ticks: u64,
    dt: f64,
    stats: EmulatorStats,
    /// When (tick) the last unsolicited heartbeat went out: at most ten a second.
    last_heartbeat: Option<u64>,
    /// Datagrams held back by an injected delay or reordering: (due tick, bytes).
    late: VecDeque<(u64, Vec<u8>)>,
    held_back: Option<Vec<u8>>,
    sbuf: [u8; MAX_LEN],
}

/// Serves the configured rig on `socket` until `stop` returns true (checked every tick).
/// Returns what it did, or why the plant stopped.
pub fn serve(
    socket: UdpSocket,
    cfg: &EmulatorConfig,
    mut stop: impl FnMut() -> bool,
) -> Result<EmulatorStats, EmulatorError> {
    let mut emu = Emulator::new(socket, cfg)?;
    let period = (1e9 / cfg.rate_hz).round() as u64;
    let mut next = os::now_ns() + period;
    while !stop() {
        os::sleep_until(next);
        let now = os::now_ns();
        let missed = now.saturating_sub(next) / period;
        emu.stats.overruns += missed;
        next += (missed + 1) * period;
        emu.tick()?;
    }
    Ok(emu.stats)
}

impl Emulator {
    fn new(socket: UdpSocket, cfg: &EmulatorConfig) -> Result<Emulator, EmulatorError> {
        let mut plant = Plant::new_at(cfg.kind, cfg.params, cfg.seed, cfg.rate_hz, cfg.start)?;
        plant.set_brake(true);
        socket.set_nonblocking(true)?;
        let mut injector = Injector::default();
        for spec in &cfg.inject {
            spec.check_rig(cfg.kind).map_err(EmulatorError::Inject)?;
            injector
                .add(*spec)
                .map_err(|_| EmulatorError::TooManyFaults)?;
        }
        let dt = 1.0 / cfg.rate_hz;
        Ok(Emulator {
            kind: cfg.kind,
            socket,
            key: cfg.key.auth(),
            seed: random_seed(),
            nonces: 0,
            session: None,
            reading: plant.truth().motor,
            drive: DriveModel::new(dt),
            plant,
            injector,
            boot: boot_id(),
            seq: 0,
            timeout_ticks: (COMMAND_TIMEOUT_S / dt).round().max(1.0) as u64,
            dt,
            stats: EmulatorStats::default(),
            last_heartbeat: None,
            late: VecDeque::new(),
            held_back: None,
            sbuf: [0; MAX_LEN],
        })
    }

    fn tick(&mut self) -> Result<(), EmulatorError> {
        let tick = self.stats.ticks;
        self.receive(tick)?;
        let out = self.drive.step(self.reading);
        self.plant.set_brake(out.brake);
        let frame = self.plant.sense();
        let link = self.injector.link(frame.t);
        if link.restart {
            self.reboot();
        }
        let frame = self.injector.apply(frame);
        self.reading = frame.motor;
        if let Some(to) = self.session.as_ref().map(|s| s.addr) {
            self.seq = self.seq.wrapping_add(1);
            let h = Header {
                kind: Kind::Sensors,
                rig: self.kind,
                flags: if out.own { FLAG_RIG_HOLDING } else { 0 },
                seq: self.seq,
                ack: self.session.as_ref().map_or(0, |s| s.rx.last()),
                t_us: (frame.t * 1e6).round() as u64,
                boot: self.boot,
            };
            let report = DriveReport {
                state: self.drive.state(),
                fault: self.drive.fault(),
            };
            let auth = self.session.as_ref().map_or(&self.key, |s| &s.auth);
            let n = protocol::encode_sensors(&mut self.sbuf, &h, &frame, report, auth);
            let bytes = self.sbuf[..n].to_vec();
            self.send_frame(bytes, to, link, tick)?;
        }
        self.plant.step(out.volts)?;
        self.stats.ticks += 1;
        Ok(())
    }

    /// A reboot: a new boot id, numbers from the start, the session and the drive's state
    /// lost (it comes up switched on disabled, brake applied).
    fn reboot(&mut self) {
        self.boot = self.boot.wrapping_add(0x9E37_79B9) | 1;
        self.seq = 0;
        self.session = None;
        self.drive = DriveModel::new(self.dt);
        self.stats.restarts += 1;
    }

    /// Every datagram waiting (at most 64): hellos open a session, the session's commands go to
    /// the drive, the rest is counted and, where it helps a console, answered with who this is.
    fn receive(&mut self, tick: u64) -> Result<(), EmulatorError> {
        let mut rbuf = [0u8; MAX_LEN + 1];
        for _ in 0..64 {
            let (n, from) = match self.socket.recv_from(&mut rbuf) {
                Ok(r) => r,
                Err(e) if send_dropped(&e) => break,
                Err(e) => return Err(e.into()),
            };
            let data = &rbuf[..n];
            match protocol::decode(data) {
                Ok(Packet::Hello { header, nonce }) if self.key.verify(data) => {
                    if header.rig == self.kind {
                        self.hello(from, nonce, header.seq, tick)?;
                    } else {
                        self.stats.rejected += 1;
                        self.heartbeat(from, tick, true, 0, header.seq)?;
                    }
                }
                Ok(Packet::Command { header, volts }) => {
                    self.command(data, header, volts, from, tick)?
                }
                Err(protocol::ProtoError::Version(_)) => {
                    // A console of another version: tell it ours.
                    self.stats.rejected += 1;
                    self.heartbeat(from, tick, false, 0, 0)?;
                }
                _ => self.stats.rejected += 1,
            }
        }
        Ok(())
    }

    fn hello(
        &mut self,
        from: SocketAddr,
        nonce: [u8; protocol::NONCE_LEN],
        seq: u32,
        tick: u64,
    ) -> Result<(), EmulatorError> {
        let timeout = self.timeout_ticks;
        let mine = match self.session.as_mut() {
            // The same hello again (a retry, a duplicate): the same welcome, the same session.
            Some(s) if s.addr == from && s.nonces.0 == nonce => {
                s.last_heard = tick;
                s.nonces.1
            }
            Some(s) if s.addr != from && tick.saturating_sub(s.last_heard) <= timeout => {
                // Another console is being served: say so (it may try again once it is gone).
                self.stats.foreign += 1;
                return self.heartbeat(from, tick, true, FLAG_BUSY, seq);
            }
            _ => {
                self.nonces += 1;
                let mine = self.key.nonce(&self.seed, self.nonces);
                self.session = Some(Session {
                    addr: from,
                    nonces: (nonce, mine),
                    auth: self.key.session(&nonce, &mine),
                    rx: SeqTracker::default(),
                    last_heard: tick,
                });
                self.stats.sessions += 1;
                mine
            }
        };
        let h = self.header(Kind::Welcome, 0, seq);
        let n = protocol::encode_welcome(&mut self.sbuf, &h, &mine, &nonce, &self.key);
        send(&self.socket, &self.sbuf[..n], from)
    }

    fn command(
        &mut self,
        data: &[u8],
        header: Header,
        volts: [f64; 3],
        from: SocketAddr,
        tick: u64,
    ) -> Result<(), EmulatorError> {
        let Some(s) = self.session.as_mut() else {
            // No session (never opened, or lost in a reboot): say who this is, echoing the
            // command's number so that an old heartbeat replayed later is not taken as new.
            self.stats.rejected += 1;
            return self.heartbeat(from, tick, false, 0, header.seq);
        };
        if s.addr != from {
            self.stats.foreign += 1;
            return Ok(());
        }
        if header.rig != self.kind || !s.auth.verify(data) {
            self.stats.rejected += 1;
            return Ok(());
        }
        s.last_heard = tick;
        if s.rx.accept(header.seq) {
            self.stats.commands += 1;
            self.drive.command(Controlword(header.flags), volts);
        }
        Ok(())
    }

    /// A heartbeat under the shared key to `to`: this rig and its boot id, `flags`, and in
    /// `ack` the sequence number of the datagram it answers. At most ten a second unless
    /// `always` (the answer to a hello).
    fn heartbeat(
        &mut self,
        to: SocketAddr,
        tick: u64,
        always: bool,
        flags: u8,
        ack: u32,
    ) -> Result<(), EmulatorError> {
        let every = (0.1 / self.dt).ceil() as u64;
        if !always
            && self
                .last_heartbeat
                .is_some_and(|t| tick.saturating_sub(t) < every)
        {
            return Ok(());
        }
        self.last_heartbeat = Some(tick);
        let h = self.header(Kind::Heartbeat, flags, ack);
        let n = protocol::encode_heartbeat(&mut self.sbuf, &h, &self.key);
        send(&self.socket, &self.sbuf[..n], to)
    }

    fn header(&self, kind: Kind, flags: u8, ack: u32) -> Header {
        Header {
            kind,
            rig: self.kind,
            flags,
            seq: 0,
            ack,
            t_us: 0,
            boot: self.boot,
        }
    }

    /// Sends a sensor frame through the injected link faults.
    fn send_frame(
        &mut self,
        bytes: Vec<u8>,
        to: SocketAddr,
        link: LinkFaults,
        tick: u64,
    ) -> Result<(), EmulatorError> {
        let mut out: [Option<Vec<u8>>; 3] = [None, None, None];
        if link.loss > 0.0 && self.injector.uniform() < link.loss {
            // lost
        } else if link.delay_s > 0.0 {
            let due = tick + (link.delay_s / self.dt).round() as u64;
            self.late.push_back((due, bytes));
        } else if link.reorder > 0.0
            && self.held_back.is_none()
            && self.injector.uniform() < link.reorder
        {
            self.held_back = Some(bytes);
        } else {
            if link.duplicate > 0.0 && self.injector.uniform() < link.duplicate {
                out[1] = Some(bytes.clone());
            }
            out[0] = Some(bytes);
            out[2] = self.held_back.take();
        }
        while self.late.front().is_some_and(|(due, _)| *due <= tick) {
            if let Some((_, b)) = self.late.pop_front() {
                send(&self.socket, &b, to)?;
            }
        }
        for b in out.iter().flatten() {
            send(&self.socket, b, to)?;
        }
        Ok(())
    }
}

fn send(socket: &UdpSocket, b: &[u8], to: SocketAddr) -> Result<(), EmulatorError> {
    match socket.send_to(b, to) {
        Ok(_) => Ok(()),
        Err(e) if send_dropped(&e) => Ok(()),
        Err(e) => Err(e.into()),
    }
}
