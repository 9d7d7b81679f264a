//! The rig's I/O behind one trait: the in-process simulated plant, or a rig over UDP speaking
//! the rig protocol (docs/rig-protocol.md). Both are non-blocking and allocation-free per tick,
//! and both have the drive of [`super::drive`]: the control word goes with every command.

use super::drive::{Controlword, DriveFault, DriveModel, DriveState};
use super::inject::{InjectSpec, Injector};
use super::key::{random_seed, RigKey};
use super::protocol::{self, Auth, Header, Kind, Packet, SeqTracker, FLAG_RIG_HOLDING, MAX_LEN};
use super::safety::Fault;
use crate::params::PlantParams;
use crate::plant::{Plant, PlantError, Truth};
use crate::rig::RigKind;
use crate::sensors::SensorFrame;
use std::net::{SocketAddr, UdpSocket};
use std::time::{Duration, Instant};

/// A rig as the control loop sees it. Every method returns at once.
pub trait RigIo: Send {
    /// Which rig.
    fn kind(&self) -> RigKind;
    /// The newest sensor frame, if one arrived since the last call.
    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault>;
    /// Sends this tick's control word and motor voltages (which the drive applies only in
    /// `operation_enabled` without [`Controlword::HOLD`]).
    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault>;
    /// The loop missed `n` periods: no command reached the drive meanwhile.
    fn skipped(&mut self, _n: u32) -> Result<(), Fault> {
        Ok(())
    }
    /// The true state, where the rig is a simulation.
    fn truth(&self) -> Option<Truth> {
        None
    }
    /// The voltages the drives apply now, where the rig can tell (a simulation can; under its
    /// own hold or quick stop a drive applies its own, not the console's).
    fn applied(&self) -> Option<[f64; 3]> {
        None
    }
    /// After the rig itself failed: start over at home if it can (a simulation can, by
    /// rebuilding its plant outside the hot path of a tick; hardware cannot).
    fn recover(&mut self) -> Result<(), Fault> {
        Err(Fault::NonFiniteOutput)
    }
    /// A short description (`sim`, `udp://127.0.0.1:9000`).
    fn describe(&self) -> String;
    /// What the rig says of its drive and the link.
    fn link(&self) -> LinkStatus {
        LinkStatus::default()
    }
    /// Forget the sequence tracking (after a reset): the next frame is accepted; a rig that
    /// restarted gets a new session.
    fn resync(&mut self) {}
    /// Adds a sensor fault (Err: this rig cannot, or the table is full).
    fn inject(&mut self, _spec: InjectSpec) -> Result<(), InjectSpec> {
        Err(_spec)
    }
    /// Clears every injected fault.
    fn clear_injected(&mut self) {}
    /// Datagrams or frames rejected so far.
    fn rejected(&self) -> u64 {
        0
    }
    /// Whether this is the in-process simulated plant (not a rig a person can stand next to).
    fn simulated(&self) -> bool {
        false
    }
}

/// What a rig reports of its drive and its link to the console.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// The newest frame says the drive applies voltages of its own, or none (not the console's).
    pub rig_holding: bool,
    /// Commands sent since the newest one the rig acknowledged (0 without acknowledgements).
    pub unacked: u32,
    /// The drive's state, as the newest frame says (`not_ready` before any).
    pub drive: DriveState,
    /// The drive's latched fault.
    pub drive_fault: Option<DriveFault>,
    /// The rig answered with another boot id than its session's: it restarted.
    pub restarted: bool,
}

/// A drive's own position hold, as servo amplifiers have: a PD on the drive's motor position
/// at the link, engaged where the motor is when the hold starts. Used by the simulated rigs
/// when the console asks them to hold, or when commands stop coming.
#[derive(Debug, Clone, Copy, Default)]
pub struct DriveHold {
    at: Option<[f64; 3]>,
    prev: Option<[f64; 3]>,
    integral: [f64; 3],
}

/// Gains of the drive hold: a PID on the motor position (V/rad, V/(rad·s), V·s/rad at the
/// link). The integral takes up the load (gravity) within about a tenth of a second; it acts
/// on the motor side of the gearhead, so the backlash cannot make it hunt.
const DRIVE_HOLD_KP: f64 = 70.0;
const DRIVE_HOLD_KI: f64 = 700.0;
const DRIVE_HOLD_KD: f64 = 0.1;
/// Clamp of the integral term, V.
const DRIVE_HOLD_I_MAX: f64 = 6.0;

impl DriveHold {
    /// The hold's voltages for the motor position `motor` (rad at the link), period `dt`.
    pub fn volts(&mut self, motor: [f64; 3], dt: f64) -> [f64; 3] {
        if self.at.is_none() {
            self.integral = [0.0; 3];
        }
        let at = *self.at.get_or_insert(motor);
        let prev = self.prev.unwrap_or(motor);
        self.prev = Some(motor);
        [0, 1, 2].map(|k| {
            let e = at[k] - motor[k];
            self.integral[k] = (self.integral[k] + DRIVE_HOLD_KI * e * dt)
                .clamp(-DRIVE_HOLD_I_MAX, DRIVE_HOLD_I_MAX);
            DRIVE_HOLD_KP * e + self.integral[k] - DRIVE_HOLD_KD * (motor[k] - prev[k]) / dt
        })
    }

    /// The voltages that bring the motor position `motor` to `target` (a moving hold: a quick
    /// stop's profile), period `dt`.
    pub fn track(&mut self, target: [f64; 3], motor: [f64; 3], dt: f64) -> [f64; 3] {
        if self.at.is_none() {
            self.integral = [0.0; 3];
        }
        self.at = Some(target);
        self.volts(motor, dt)
    }

    /// Releases the hold (the console commands again).
    pub fn release(&mut self, motor: [f64; 3]) {
        self.at = None;
        self.prev = Some(motor);
    }
}

/// The in-process simulated plant, stepped one control period per command, behind the drive
/// model every rig has ([`DriveModel`]: its states, brake, quick stop and command timeout).
pub struct SimRig {
    plant: Plant,
    seed: u64,
    start: Option<[f64; 3]>,
    last: [f64; 3],
    fresh: bool,
    drive: DriveModel,
    /// The motor reading the drive holds on: the one it reported (faults included).
    drive_reading: [f64; 3],
    injector: Injector,
}

impl SimRig {
    /// A simulated rig at home.
    pub fn new(
        kind: RigKind,
        params: PlantParams,
        seed: u64,
        rate_hz: f64,
    ) -> Result<Self, PlantError> {
        Self::new_at(kind, params, seed, rate_hz, None)
    }

    /// A simulated rig with its joints at `start` (rad; home when `None`), its drive switched
    /// on disabled (brake applied).
    pub fn new_at(
        kind: RigKind,
        params: PlantParams,
        seed: u64,
        rate_hz: f64,
        start: Option<[f64; 3]>,
    ) -> Result<Self, PlantError> {
        let mut plant = Plant::new_at(kind, params, seed, rate_hz, start)?;
        plant.set_brake(true);
        let drive_reading = plant.truth().motor;
        Ok(SimRig {
            drive: DriveModel::new(plant.dt()),
            plant,
            seed,
            start,
            last: [0.0; 3],
            fresh: true,
            drive_reading,
            injector: Injector::default(),
        })
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// One drive tick and one plant step.
    fn step(&mut self) -> Result<(), Fault> {
        let out = self.drive.step(self.drive_reading);
        self.plant.set_brake(out.brake);
        self.last = out.volts;
        self.plant.step(out.volts).map_err(Fault::Plant)
    }
}

impl RigIo for SimRig {
    fn kind(&self) -> RigKind {
        self.plant.kind()
    }

    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        if !self.fresh {
            return Ok(None);
        }
        self.fresh = false;
        let f = self.plant.sense();
        // The injector keeps the rig's time on every frame, so a fault's `at_s` counts from
        // when it was handed over, whether or not another fault is active.
        self.injector.observe(f.t);
        let f = if self.injector.is_empty() {
            f
        } else {
            if self.injector.panic_due(f.t) {
                // Injected on purpose: a driver bug, for the panic guard's sake.
                panic!("injected fault: the simulated rig's driver failed");
            }
            self.injector.apply(f)
        };
        self.drive_reading = f.motor;
        Ok(Some(f))
    }

    fn command(&mut self, volts: [f64; 3], word: Controlword) -> Result<(), Fault> {
        self.drive.command(word, volts);
        self.step()?;
        self.fresh = true;
        Ok(())
    }

    fn skipped(&mut self, n: u32) -> Result<(), Fault> {
        // No command reaches the drive: its own timeout runs, as on hardware, on the readings
        // of its own encoder meanwhile.
        for _ in 0..n {
            self.step()?;
            let f = self.plant.sense();
            self.injector.observe(f.t);
            self.drive_reading = self.injector.apply(f).motor;
        }
        Ok(())
    }

    fn truth(&self) -> Option<Truth> {
        Some(self.plant.truth())
    }

    fn applied(&self) -> Option<[f64; 3]> {
        Some(self.last)
    }

    fn link(&self) -> LinkStatus {
        let state = self.drive.state();
        LinkStatus {
            rig_holding: state != DriveState::OperationEnabled,
            unacked: 0,
            drive: state,
            drive_fault: self.drive.fault(),
            restarted: false,
        }
    }

    fn recover(&mut self) -> Result<(), Fault> {
        // Rebuilds the plant in place from its own parameters. A plant is fixed-size state with
        // nothing on the heap, so this neither allocates nor frees. Its brake stays applied.
        let p = *self.plant.params();
        let rate = 1.0 / self.plant.dt();
        self.plant = Plant::new_at(self.plant.kind(), p, self.seed, rate, self.start)
            .map_err(Fault::Plant)?;
        self.plant.set_brake(true);
        self.drive = DriveModel::new(self.plant.dt());
        self.drive_reading = self.plant.truth().motor;
        self.fresh = true;
        Ok(())
    }

    fn describe(&self) -> String {
        "sim".into()
    }

    fn inject(&mut self, spec: InjectSpec) -> Result<(), InjectSpec> {
        if spec.kind.is_link() || spec.check_rig(self.kind()).is_err() {
            return Err(spec);
        }
        self.injector.add(spec)
    }

    fn clear_injected(&mut self) {
        self.injector.clear();
    }

    fn simulated(&self) -> bool {
        true
    }
}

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
            seq: 0,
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
        loop {
            if welcomed {
                rig.send_command([0.0; 3], Controlword(Controlword::DISABLE))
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
        if header.rig != self.kind || !self.session.verify(data) {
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
                            let recent = self.seq.wrapping_sub(header.ack) <= protocol::SEQ_WINDOW;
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
        let restarted = self.link.restarted;
        self.link = LinkStatus::default();
        if restarted {
            // The rig lost its session with its state: open a new one.
            self.begin_handshake();
        }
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
