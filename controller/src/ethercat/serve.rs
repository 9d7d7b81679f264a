//! `labconsole emulate --ethercat IFACE`: the emulated rig's chain on a raw socket. Frames are
//! answered the moment they arrive (a MainDevice waits for each); the drives and the plant
//! step between frames at the rig's rate: on their own clock, or, once the MainDevice started
//! SYNC0 at that period, on each SYNC0 event of the distributed clock (as drives in cyclic
//! synchronous mode take their outputs and latch their inputs on it).

use super::frame::Chain;
use super::rig::EmulatedRig;
use super::socket::RawSocket;
use crate::live::os;
use crate::plant::PlantError;

/// What the emulator counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ServeStats {
    /// Rig ticks.
    pub ticks: u64,
    /// Frames answered.
    pub frames: u64,
    /// Frames that were not EtherCAT datagrams, or cut short.
    pub rejected: u64,
    /// Frames that could not be sent back (the link was down).
    pub unsent: u64,
    /// Missed periods.
    pub overruns: u64,
    /// Ticks on a SYNC0 event.
    pub on_sync0: u64,
}

/// Why the emulator stopped.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The plant failed.
    #[error("the emulated plant stopped: {0}")]
    Plant(#[from] PlantError),
}

/// A SubDevice (1-based) that drops out of OP at `at_s` of emulator time, as a drive whose
/// application failed (AL status code 0x0001, unspecified error).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DropOut {
    /// Its position in the chain, 1-based.
    pub subdevice: usize,
    /// When, s after the emulator started.
    pub at_s: f64,
}

/// Serves `chain` on `socket`, ticking `rig` at `rate_hz`, until `stop` says so; `drops` take
/// SubDevices out of OP on their times. A link that goes down (a pulled cable, `ip link set
/// down`) stops nothing: frames wait for it to return.
pub fn serve(
    socket: &RawSocket,
    rig: &mut EmulatedRig,
    chain: &mut Chain,
    rate_hz: f64,
    drops: &[DropOut],
    mut stop: impl FnMut() -> bool,
) -> Result<ServeStats, ServeError> {
    let period = (1e9 / rate_hz).round() as u64;
    let mut stats = ServeStats::default();
    let mut buf = vec![0u8; 9216];
    let mut next = os::now_ns() + period;
    while !stop() {
        loop {
            let now = os::now_ns();
            if now >= next {
                break;
            }
            if socket.wait(next - now).is_err() {
                os::sleep_until(next);
                break;
            }
            answer(socket, chain, &mut buf, &mut stats);
        }
        let now = os::now_ns();
        let missed = now.saturating_sub(next) / period;
        stats.overruns += missed;
        next += (missed + 1) * period;
        rig.tick(chain)?;
        stats.ticks += 1;
        // SYNC0 at the rig's period: the next tick on its next event (at another period the
        // plant's step would not match the time that passes, so the drives keep their clock).
        if let Some((at, cycle)) = chain.next_sync0(now) {
            if cycle.abs_diff(period) * 100 <= period && at > now && at - now <= 2 * period {
                next = at;
                stats.on_sync0 += 1;
            }
        }
        let t = stats.ticks as f64 / rate_hz;
        for d in drops {
            let due = (t - d.at_s).abs() < 0.5 / rate_hz;
            if let Some(e) = chain
                .escs
                .get_mut(d.subdevice.wrapping_sub(1))
                .filter(|_| due)
            {
                e.fall_to_safe_op(0x0001);
            }
        }
    }
    Ok(stats)
}

/// Answers every frame waiting on the socket.
fn answer(socket: &RawSocket, chain: &mut Chain, buf: &mut [u8], stats: &mut ServeStats) {
    while let Ok(Some(n)) = socket.recv(buf) {
        let f = &mut buf[..n];
        // A frame already through a chain (its source's locally administered bit set) is an
        // answer, not a request.
        if f.len() >= 14 && f[6] & 0x02 != 0 {
            continue;
        }
        match chain.process(f) {
            Ok(()) => match socket.send(f) {
                Ok(()) => stats.frames += 1,
                Err(_) => stats.unsent += 1,
            },
            Err(_) => stats.rejected += 1,
        }
    }
}
