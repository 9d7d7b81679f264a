//! The control thread and its endpoint. Between them: wait-free single-producer single-consumer
//! rings (rtrb), one per direction and kind, and three atomics (e-stop requests, alive, the
//! heartbeat). The non-real-time side serialises its many senders on its own mutex in front of
//! the one command producer; the control thread never touches a lock.

use super::core::{LiveConfig, LoopCore, StartError};
use super::io::RigIo;
use super::messages::{Command, Event, LiveRun, State, Status, Telemetry};
use super::os;
use super::rings::{Rings, Shared};
use super::safety::Fault;
use super::stats::{Aggregator, TickTime};
use crate::rig::RigKind;
use crate::strategy::GainSet;
use rtrb::{Consumer, Producer, RingBuffer};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The non-real-time side's ends.
struct Far {
    telemetry: Consumer<Telemetry>,
    events: Consumer<Event>,
    trash: Consumer<Box<LiveRun>>,
    spent: Consumer<Box<GainSet>>,
}

struct StatusSide {
    status: Consumer<Status>,
    times: Consumer<TickTime>,
    stats: Aggregator,
    latest: Option<Status>,
    beat: (u64, Instant),
}

/// Capacity of the command ring.
pub const COMMAND_QUEUE: usize = 64;
/// How long the heartbeat may stand still before the loop counts as dead.
const HEARTBEAT_TIMEOUT: Duration = Duration::from_millis(500);

/// The non-real-time side of the rings: send commands, request an e-stop, drain telemetry,
/// events and status. Every method returns at once. Cheap to share behind an `Arc`.
pub struct Endpoint {
    shared: Arc<Shared>,
    commands: Mutex<Producer<Command>>,
    far: Mutex<Far>,
    status: Mutex<StatusSide>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Endpoint {
    /// Queues a command; gives it back when the ring is full.
    pub fn send(&self, c: Command) -> Result<(), Command> {
        lock(&self.commands)
            .push(c)
            .map_err(|rtrb::PushError::Full(c)| c)
    }

    /// Requests an emergency stop: the loop latches it on its next tick, whatever the command
    /// ring holds, and no reset issued before this call can clear it.
    pub fn estop(&self) {
        self.shared.estop_requests.fetch_add(1, Ordering::SeqCst);
    }

    /// E-stop requests so far (the next status's `estop_seq` once the loop has latched them).
    pub fn estop_requests(&self) -> u64 {
        self.shared.estop_requests.load(Ordering::SeqCst)
    }

    /// Queues a reset that clears only the e-stops up to `estop_seq` (the count in the status
    /// its sender acted on); without it, the loop refuses the reset while an e-stop is latched.
    pub fn reset(&self, estop_seq: Option<u64>) -> Result<(), Command> {
        self.send(Command::Reset { estop_seq })
    }

    /// Moves every telemetry sample waiting into `out`.
    pub fn drain_telemetry(&self, out: &mut Vec<Telemetry>) {
        let mut far = lock(&self.far);
        while let Ok(s) = far.telemetry.pop() {
            out.push(s);
        }
    }

    /// Moves every event waiting into `out`, and frees what the loop is done with.
    pub fn drain_events(&self, out: &mut Vec<Event>) {
        let mut far = lock(&self.far);
        while let Ok(e) = far.events.pop() {
            out.push(e);
        }
        // Heap objects the loop handed back are freed here, off the real-time thread.
        while far.trash.pop().is_ok() {}
        while far.spent.pop().is_ok() {}
    }

    /// Whether the control thread is alive: it has not stopped, and (when threaded) its
    /// heartbeat moved within the last 500 ms.
    pub fn alive(&self) -> bool {
        let mut side = lock(&self.status);
        self.alive_locked(&mut side)
    }

    fn alive_locked(&self, side: &mut StatusSide) -> bool {
        if !self.shared.alive.load(Ordering::SeqCst) {
            return false;
        }
        if !self.shared.threaded.load(Ordering::SeqCst) {
            return true;
        }
        let beat = self.shared.heartbeat.load(Ordering::Relaxed);
        let now = Instant::now();
        if beat != side.beat.0 {
            side.beat = (beat, now);
            true
        } else {
            now.duration_since(side.beat.1) < HEARTBEAT_TIMEOUT
        }
    }

    /// The latest status, with the loop percentiles of the recent window. Once the loop is
    /// dead: `alive` false, state `fault`, the fault [`Fault::LoopDown`] unless it had one.
    ///
    /// Call it regularly (the server's hub does every 500 ms, `labconsole run` every 10 ms): the
    /// status ring holds about 5 s of snapshots, and while it is full the loop drops new ones,
    /// so a caller that waits longer than that first sees an old snapshot.
    pub fn status(&self) -> Option<Status> {
        let mut side = lock(&self.status);
        while let Ok(s) = side.status.pop() {
            side.latest = Some(s);
        }
        while let Ok(t) = side.times.pop() {
            side.stats.record(t);
        }
        let (period, exec) = side.stats.percentiles();
        let alive = self.alive_locked(&mut side);
        let mut st = side.latest?;
        st.loop_stats.period = period;
        st.loop_stats.exec = exec;
        if !alive {
            st.alive = false;
            st.state = State::Fault;
            st.run_id = None;
            if st.fault.is_none() || st.fault == Some(Fault::EStop) {
                st.fault = Some(Fault::LoopDown);
            }
        }
        Some(st)
    }
}

impl LoopCore {
    /// A loop core and its endpoint, without a thread: for tests that step it tick by tick,
    /// and for [`LiveHandle::spawn`].
    pub fn detached(
        cfg: LiveConfig,
        io: Box<dyn RigIo>,
    ) -> Result<(LoopCore, Endpoint), StartError> {
        let (cmd_tx, cmd_rx) = RingBuffer::new(COMMAND_QUEUE);
        let (tel_tx, tel_rx) = RingBuffer::new(cfg.telemetry_capacity.max(16));
        let (ev_tx, ev_rx) = RingBuffer::new(1024);
        let (st_tx, st_rx) = RingBuffer::new(256);
        let (trash_tx, trash_rx) = RingBuffer::new(64);
        let (spent_tx, spent_rx) = RingBuffer::new(64);
        // Two seconds of tick times: the endpoint drains them at its status rate.
        let times_cap = ((cfg.rate_hz * 2.0) as usize).clamp(64, 1 << 16);
        let (t_tx, t_rx) = RingBuffer::new(times_cap);
        let shared = Arc::new(Shared {
            estop_requests: AtomicU64::new(0),
            alive: AtomicBool::new(true),
            heartbeat: AtomicU64::new(0),
            threaded: AtomicBool::new(false),
        });
        let rings = Rings {
            commands: cmd_rx,
            telemetry: tel_tx,
            events: ev_tx,
            status: st_tx,
            trash: trash_tx,
            spent: spent_tx,
            times: t_tx,
        };
        let stats = Aggregator::new(cfg.rate_hz, 10);
        let core = LoopCore::new(cfg, io, rings, shared.clone())?;
        let first = core.status();
        Ok((
            core,
            Endpoint {
                shared,
                commands: Mutex::new(cmd_tx),
                far: Mutex::new(Far {
                    telemetry: tel_rx,
                    events: ev_rx,
                    trash: trash_rx,
                    spent: spent_rx,
                }),
                status: Mutex::new(StatusSide {
                    status: st_rx,
                    times: t_rx,
                    stats,
                    latest: Some(first),
                    beat: (0, Instant::now()),
                }),
            },
        ))
    }
}

/// A running control thread and its endpoint (which it derefs to).
pub struct LiveHandle {
    endpoint: Endpoint,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    kind: RigKind,
    rate_hz: f64,
    plant: String,
    drive_mode: super::io::DriveMode,
}

impl std::ops::Deref for LiveHandle {
    type Target = Endpoint;
    fn deref(&self) -> &Endpoint {
        &self.endpoint
    }
}

impl LiveHandle {
    /// Starts the control thread on `io` (a named, dedicated OS thread that asks for real-time
    /// scheduling and runs without it). It starts `idle` with the drive disabled: nothing moves
    /// until a run enables it.
    pub fn spawn(cfg: LiveConfig, io: Box<dyn RigIo>) -> Result<LiveHandle, StartError> {
        let kind = cfg.kind;
        let rate_hz = cfg.rate_hz;
        let plant = io.describe();
        let drive_mode = io.drive_mode();
        let prio = cfg.rt_priority;
        let pin = cfg.rt_core;
        let (mut core, endpoint) = LoopCore::detached(cfg, io)?;
        endpoint.shared.threaded.store(true, Ordering::SeqCst);
        let thread = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || {
                if prio > 0 {
                    core.rt = os::setup_realtime(prio, pin);
                }
                run_loop(&mut core);
            })
            .map_err(StartError::Thread)?;
        Ok(LiveHandle {
            endpoint,
            thread: Mutex::new(Some(thread)),
            kind,
            rate_hz,
            plant,
            drive_mode,
        })
    }

    /// The rig.
    pub fn kind(&self) -> RigKind {
        self.kind
    }

    /// Control rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    /// The plant, as `sim` or `udp://...`.
    pub fn plant(&self) -> &str {
        &self.plant
    }

    /// Who closes the motor loop.
    pub fn drive_mode(&self) -> super::io::DriveMode {
        self.drive_mode
    }

    /// Ends the control thread (the rig is told to hold) and waits for it.
    pub fn shutdown(&self) {
        let mut c = Command::Shutdown;
        for _ in 0..1000 {
            if !self.endpoint.shared.alive.load(Ordering::SeqCst) {
                break;
            }
            match self.endpoint.send(c) {
                Ok(()) => break,
                Err(back) => {
                    c = back;
                    std::thread::sleep(Duration::from_millis(1));
                }
            }
        }
        let t = lock(&self.thread).take();
        if let Some(t) = t {
            let _ = t.join();
        }
        let mut sink = Vec::new();
        self.endpoint.drain_events(&mut sink);
    }
}

impl Drop for LiveHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The timing loop: absolute deadlines; on overrun skip ahead and count, never burst. Each tick
/// runs under a panic guard: a panic commands the hold, marks the loop dead and ends it.
fn run_loop(core: &mut LoopCore) {
    let period = (1e9 / core.cfg.rate_hz).round() as u64;
    let mut next = os::now_ns() + period;
    let mut last_start: Option<u64> = None;
    loop {
        os::sleep_until(next);
        let start = os::now_ns();
        let missed = start.saturating_sub(next) / period;
        next += missed * period;
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| core.tick(missed)));
        match r {
            Ok(true) => {}
            Ok(false) => break,
            Err(_) => {
                core.die();
                return;
            }
        }
        let end = os::now_ns();
        core.record_time(
            last_start.map_or(0, |l| start - l),
            end.saturating_sub(start),
        );
        last_start = Some(start);
        next += period;
    }
    core.shared.alive.store(false, Ordering::SeqCst);
}
