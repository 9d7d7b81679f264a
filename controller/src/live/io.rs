//! The rig's I/O behind one trait: the in-process simulated plant, or a rig over UDP speaking
//! the rig protocol (docs/rig-protocol.md). Both are non-blocking and allocation-free per tick.

use super::inject::{InjectSpec, Injector};
use super::protocol::{
    self, Header, Kind, Packet, SeqTracker, FLAG_HOLD, FLAG_RIG_HOLDING, MAX_LEN,
};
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
    /// Sends this tick's motor voltages. With `hold`, the rig is asked to hold position itself
    /// (a drive's own position hold), whatever the voltages.
    fn command(&mut self, volts: [f64; 3], hold: bool) -> Result<(), Fault>;
    /// The loop missed `n` periods: the voltages of the last command kept acting meanwhile.
    fn skipped(&mut self, _n: u32) -> Result<(), Fault> {
        Ok(())
    }
    /// The true state, where the rig is a simulation.
    fn truth(&self) -> Option<Truth> {
        None
    }
    /// The voltages the drives apply now, where the rig can tell (a simulation can; under the
    /// hold flag a drive applies its own, not the console's).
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
    /// What the rig says of the link: whether it holds on its own, and how many of the
    /// console's commands it has not acknowledged. A rig without a link has nothing to say.
    fn link(&self) -> LinkStatus {
        LinkStatus::default()
    }
    /// Forget the sequence tracking (after a reset): the next frame is accepted.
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
}

/// What a rig reports of its link to the console.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkStatus {
    /// The newest frame says the rig holds on its own (it has no fresh command).
    pub rig_holding: bool,
    /// Commands sent since the newest one the rig acknowledged (0 without acknowledgements).
    pub unacked: u32,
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

    /// Releases the hold (the console commands again).
    pub fn release(&mut self, motor: [f64; 3]) {
        self.at = None;
        self.prev = Some(motor);
    }
}

/// The in-process simulated plant, stepped one control period per command.
pub struct SimRig {
    plant: Plant,
    seed: u64,
    last: [f64; 3],
    fresh: bool,
    drive: DriveHold,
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
        Ok(SimRig {
            plant: Plant::new(kind, params, seed, rate_hz)?,
            seed,
            last: [0.0; 3],
            fresh: true,
            drive: DriveHold::default(),
            injector: Injector::default(),
        })
    }

    /// The plant.
    pub fn plant(&self) -> &Plant {
        &self.plant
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
        if self.injector.is_empty() {
            return Ok(Some(f));
        }
        if self.injector.panic_due(f.t) {
            // Injected on purpose: a driver bug, for the panic guard's sake.
            panic!("injected fault: the simulated rig's driver failed");
        }
        Ok(self.injector.apply(f))
    }

    fn command(&mut self, volts: [f64; 3], hold: bool) -> Result<(), Fault> {
        // Like a drive: with the hold flag it holds the motors where they are on its own
        // encoders, whatever the voltages; so do non-finite voltages.
        let motor = self.plant.truth().motor;
        let u = if hold || !volts.iter().all(|v| v.is_finite()) {
            self.drive.volts(motor, self.plant.dt())
        } else {
            self.drive.release(motor);
            volts
        };
        self.last = u;
        self.plant.step(u).map_err(Fault::Plant)?;
        self.fresh = true;
        Ok(())
    }

    fn skipped(&mut self, n: u32) -> Result<(), Fault> {
        for _ in 0..n {
            self.plant.step(self.last).map_err(Fault::Plant)?;
        }
        Ok(())
    }

    fn truth(&self) -> Option<Truth> {
        Some(self.plant.truth())
    }

    fn applied(&self) -> Option<[f64; 3]> {
        Some(self.last)
    }

    fn recover(&mut self) -> Result<(), Fault> {
        // Rebuilds the plant in place from its own parameters. A plant is fixed-size state with
        // nothing on the heap, so this neither allocates nor frees.
        let p = *self.plant.params();
        let rate = 1.0 / self.plant.dt();
        self.plant = Plant::new(self.plant.kind(), p, self.seed, rate).map_err(Fault::Plant)?;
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
}

/// Most datagrams read in one tick: a flood cannot hold the control thread.
pub const DATAGRAMS_PER_TICK: usize = 16;

/// A rig over UDP.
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
    /// Datagrams dropped as malformed, foreign or stale.
    pub rejected: u64,
}

impl UdpRig {
    /// Connects to the rig at `addr`, says hello and waits up to `timeout` for its first
    /// sensor frame, which must be from a `kind` rig. Not for the real-time thread.
    pub fn connect(kind: RigKind, addr: SocketAddr, timeout: Duration) -> Result<Self, String> {
        let bind: SocketAddr = if addr.is_ipv4() {
            "0.0.0.0:0".parse().map_err(|e| format!("{e}"))?
        } else {
            "[::]:0".parse().map_err(|e| format!("{e}"))?
        };
        let socket = UdpSocket::bind(bind).map_err(|e| format!("cannot open a UDP socket: {e}"))?;
        socket
            .connect(addr)
            .map_err(|e| format!("cannot reach the rig at {addr}: {e}"))?;
        socket
            .set_read_timeout(Some(Duration::from_millis(50)))
            .map_err(|e| e.to_string())?;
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
            rejected: 0,
        };
        let deadline = Instant::now() + timeout;
        loop {
            rig.send_hold()?;
            let mut b = [0u8; MAX_LEN + 1];
            match rig.socket.recv(&mut b) {
                Ok(n) => match protocol::decode(&b[..n]) {
                    Ok(Packet::Sensors { header, .. }) if header.rig == kind => break,
                    Ok(Packet::Sensors { header, .. } | Packet::Heartbeat { header })
                        if header.rig != kind =>
                    {
                        return Err(format!(
                            "the rig at {addr} is a {}, not a {}",
                            header.rig.name(),
                            kind.name()
                        ))
                    }
                    Err(protocol::ProtoError::Version(v)) => {
                        return Err(format!(
                            "the rig at {addr} speaks rig protocol version {v}; this console \
                             speaks {}",
                            protocol::VERSION
                        ))
                    }
                    _ => rig.rejected += 1,
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(format!("the rig at {addr}: {e}")),
            }
            if Instant::now() > deadline {
                return Err(format!(
                    "no rig answered at {addr} within {:.1} s",
                    timeout.as_secs_f64()
                ));
            }
        }
        rig.socket
            .set_nonblocking(true)
            .map_err(|e| e.to_string())?;
        Ok(rig)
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

    fn send_hold(&mut self) -> Result<(), String> {
        let h = self.header(Kind::Command, FLAG_HOLD);
        let n = protocol::encode_command(&mut self.buf, &h, [0.0; 3]);
        match self.socket.send(&self.buf[..n]) {
            Ok(_) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(format!("cannot send to the rig at {}: {e}", self.addr)),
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
                Ok(n) => match protocol::decode(&b[..n]) {
                    Ok(Packet::Sensors { header, frame })
                        if header.rig == self.kind && self.rx.accept(header.boot, header.seq) =>
                    {
                        self.link.rig_holding = header.flags & FLAG_RIG_HOLDING != 0;
                        if header.ack != 0 {
                            self.acked = true;
                            self.link.unacked = self.seq.wrapping_sub(header.ack);
                        }
                        newest = Some(frame);
                    }
                    Ok(Packet::Heartbeat { .. }) => {}
                    _ => self.rejected += 1,
                },
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                // An ICMP "port unreachable" from a rig that went away: the watchdog decides.
                Err(e) if e.kind() == std::io::ErrorKind::ConnectionRefused => break,
                Err(e) => return Err(Fault::Io(e.kind())),
            }
        }
        if !self.acked {
            self.link.unacked = 0;
        }
        Ok(match newest {
            Some(f) if !self.injector.is_empty() => self.injector.apply(f),
            f => f,
        })
    }

    fn command(&mut self, volts: [f64; 3], hold: bool) -> Result<(), Fault> {
        let h = self.header(Kind::Command, if hold { FLAG_HOLD } else { 0 });
        let n = protocol::encode_command(&mut self.buf, &h, volts);
        match self.socket.send(&self.buf[..n]) {
            Ok(_) => Ok(()),
            Err(e) if send_dropped(&e) => Ok(()),
            Err(e) => Err(Fault::Io(e.kind())),
        }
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
        self.link = LinkStatus::default();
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
