//! The rig's I/O behind one trait: the in-process simulated plant, or a rig over UDP speaking
//! the rig protocol (docs/rig-protocol.md). Both are non-blocking and allocation-free per tick.

use super::protocol::{self, Header, Kind, Packet, SeqTracker, FLAG_HOLD, MAX_LEN};
use super::Fault;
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
    /// After the rig itself failed: start over at home if it can (a simulation can, by
    /// rebuilding its plant outside the hot path of a tick; hardware cannot).
    fn recover(&mut self) -> Result<(), Fault> {
        Err(Fault::NonFiniteOutput)
    }
    /// A short description (`sim`, `udp://127.0.0.1:9000`).
    fn describe(&self) -> String;
}

/// The in-process simulated plant, stepped one control period per command.
pub struct SimRig {
    plant: Plant,
    seed: u64,
    last: [f64; 3],
    fresh: bool,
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
        Ok(Some(self.plant.sense()))
    }

    fn command(&mut self, volts: [f64; 3], _hold: bool) -> Result<(), Fault> {
        // The controller computes the hold itself for the simulated rig.
        self.last = volts;
        self.plant.step(volts).map_err(Fault::Plant)?;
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
}

/// A rig over UDP.
pub struct UdpRig {
    kind: RigKind,
    addr: SocketAddr,
    socket: UdpSocket,
    seq: u32,
    rx: SeqTracker,
    start: Instant,
    buf: [u8; MAX_LEN],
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
            rx: SeqTracker::default(),
            start: Instant::now(),
            buf: [0; MAX_LEN],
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

impl RigIo for UdpRig {
    fn kind(&self) -> RigKind {
        self.kind
    }

    fn poll(&mut self) -> Result<Option<SensorFrame>, Fault> {
        let mut newest = None;
        let mut b = [0u8; MAX_LEN + 1];
        loop {
            match self.socket.recv(&mut b) {
                Ok(n) => match protocol::decode(&b[..n]) {
                    Ok(Packet::Sensors { header, frame })
                        if header.rig == self.kind && self.rx.accept(header.seq) =>
                    {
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
        Ok(newest)
    }

    fn command(&mut self, volts: [f64; 3], hold: bool) -> Result<(), Fault> {
        let h = self.header(Kind::Command, if hold { FLAG_HOLD } else { 0 });
        let n = protocol::encode_command(&mut self.buf, &h, volts);
        match self.socket.send(&self.buf[..n]) {
            Ok(_) => Ok(()),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::ConnectionRefused
                ) =>
            {
                Ok(())
            }
            Err(e) => Err(Fault::Io(e.kind())),
        }
    }

    fn describe(&self) -> String {
        format!("udp://{}", self.addr)
    }
}
