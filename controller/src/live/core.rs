//! [`LoopCore`]: one control period's work, as a short list of named phases (see
//! [`LoopCore::tick`]). It owns the state machine, the controller, the safety checks and the
//! control thread's ends of the rings; it never allocates, frees, locks or blocks.

use super::io::RigIo;
use super::messages::{Event, LiveRun, Rejection, RunOutcome, State, Status, Telemetry};
use super::os;
use super::safety::{Checker, Fault, Limits, SafeHold};
use super::stats::{LoopCounters, LoopSnapshot, TickTime};
use super::thread::{Rings, Shared};
use crate::params::PlantParams;
use crate::rig::{Kinematics, RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::strategy::{ControlOutput, Controller, GainSet};
use crate::trial::MetricsAcc;
use std::sync::atomic::Ordering;
use std::sync::Arc;

/// How to run the control thread.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// The rig.
    pub kind: RigKind,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Initial strategy.
    pub strategy: Strategy,
    /// Gains of every strategy of the rig.
    pub gains: GainSet,
    /// Safety limits.
    pub limits: Limits,
    /// Amplifier voltage limit, V.
    pub v_max: f64,
    /// Telemetry ring capacity, samples.
    pub telemetry_capacity: usize,
    /// SCHED_FIFO priority to ask for (0: do not ask).
    pub rt_priority: i32,
    /// Core to pin to.
    pub rt_core: Option<usize>,
}

impl LiveConfig {
    /// Defaults for a rig: 1 kHz, dual loop, default gains and limits.
    pub fn for_rig(kind: RigKind) -> LiveConfig {
        LiveConfig {
            kind,
            rate_hz: 1000.0,
            strategy: Strategy::Dual,
            gains: GainSet::defaults(kind),
            limits: Limits::for_rig(kind),
            v_max: PlantParams::for_rig(kind).drive.v_max,
            telemetry_capacity: 1 << 14,
            rt_priority: 80,
            rt_core: None,
        }
    }
}

/// A joint-space move with cubic time scaling: the approach to a run's start, or the return of
/// joints into their range after a reset.
#[derive(Debug, Clone, Copy)]
pub(super) struct Ramp {
    from: [f64; 3],
    to: [f64; 3],
    duration: f64,
    t: f64,
}

impl Ramp {
    /// From `from` to `to` at most [`APPROACH_SPEED`] on average; none for a short distance.
    pub(super) fn between(from: [f64; 3], to: [f64; 3]) -> Option<Ramp> {
        let dist = (0..3).map(|k| (to[k] - from[k]).abs()).fold(0.0, f64::max);
        (dist > 0.2f64.to_radians()).then(|| Ramp {
            from,
            to,
            duration: (1.5 * dist / APPROACH_SPEED).max(1.0),
            t: 0.0,
        })
    }

    /// The joints now; advances by `dt`. True in `.1` when the ramp is done.
    fn step(&mut self, dt: f64) -> ([f64; 3], bool) {
        let tau = (self.t / self.duration).clamp(0.0, 1.0);
        let s = tau * tau * (3.0 - 2.0 * tau);
        let th = [0, 1, 2].map(|k| self.from[k] + s * (self.to[k] - self.from[k]));
        self.t += dt;
        (th, self.t > self.duration)
    }
}

/// Fastest joint speed of a ramp, rad/s (20°/s on average).
const APPROACH_SPEED: f64 = 0.35;
/// Ticks between status snapshots (at 1 kHz: 50 Hz).
const STATUS_EVERY: u64 = 20;
/// Commands handled per tick at most (the rest wait for the next tick).
const COMMANDS_PER_TICK: usize = 8;
/// How far inside its range a joint is held after a reset, rad.
pub(super) const RANGE_MARGIN: f64 = 0.5 * std::f64::consts::PI / 180.0;
/// How much further out a joint beyond its range may sag while it returns (the load taken
/// over from the drive's hold by the inner PD: its gravity droop), rad.
pub(super) const RETURN_SLACK: f64 = 2.0 * std::f64::consts::PI / 180.0;

/// Everything the control thread owns; [`LoopCore::tick`] is one period's work.
pub struct LoopCore {
    pub(super) cfg: LiveConfig,
    pub(super) io: Box<dyn RigIo>,
    pub(super) rings: Rings,
    pub(super) shared: Arc<Shared>,
    pub(super) kin: Kinematics,
    pub(super) ctl: Controller,
    pub(super) gains: GainSet,
    pub(super) dt: f64,
    pub(super) state: State,
    pub(super) fault: Option<Fault>,
    pub(super) run: Option<Box<LiveRun>>,
    pub(super) run_t: f64,
    pub(super) approach: Option<Ramp>,
    /// After a reset: joints returning into their range.
    pub(super) recovery: Option<Ramp>,
    /// After a reset: hold until a fresh frame has passed every check.
    pub(super) awaiting_fresh: bool,
    /// Setpoint held while idle or paused: (pose, joints).
    pub(super) hold: ([f64; 3], [f64; 3]),
    pub(super) safe: SafeHold,
    /// The safe hold's target (pose, joints): what the desired traces show in fault and
    /// e-stop; NaN when the hold is at 0 V.
    pub(super) safe_target: ([f64; 3], [f64; 3]),
    /// The newest frame that passed every check.
    pub(super) frame: Option<SensorFrame>,
    /// The newest frame with finite motor readings (for the safe hold).
    pub(super) hold_frame: Option<SensorFrame>,
    /// Polls of the rig so far (ticks executed; missed periods poll nothing).
    pub(super) polls: u64,
    /// The poll that brought the newest fresh frame.
    pub(super) last_fresh_poll: u64,
    pub(super) checker: Checker,
    pub(super) metrics: MetricsAcc,
    /// Ticks since start, executed or skipped.
    pub(super) tick: u64,
    /// Loop counters (ticks, overruns, missed periods).
    pub counters: LoopCounters,
    pub(super) estops_seen: u64,
    /// Since when (tick) the rig has reported holding while commanded.
    pub(super) rig_holding_since: Option<u64>,
    pub(super) sent_hold: bool,
    pub(super) status_due: bool,
    pub(super) telemetry_dropped: u64,
    pub(super) events_dropped: u64,
    pub(super) deferred_trash: [Option<Box<LiveRun>>; 4],
    /// What the real-time setup obtained.
    pub rt: os::RtSetup,
    pub(super) last_out: ControlOutput,
    pub(super) x_seed: [f64; 3],
}

impl LoopCore {
    pub(super) fn new(
        cfg: LiveConfig,
        io: Box<dyn RigIo>,
        rings: Rings,
        shared: Arc<Shared>,
    ) -> Result<Self, String> {
        if io.kind() != cfg.kind {
            return Err(format!(
                "the rig I/O is a {}, the configuration a {}",
                io.kind().name(),
                cfg.kind.name()
            ));
        }
        if !cfg.kind.strategies().contains(&cfg.strategy) {
            return Err(format!(
                "rig {} has no strategy {}",
                cfg.kind.name(),
                cfg.strategy.name()
            ));
        }
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
            return Err(format!(
                "the control rate must be positive, not {}",
                cfg.rate_hz
            ));
        }
        let kin = Kinematics::nominal(cfg.kind);
        let home = kin.home();
        let theta_home = kin.ik(home).map_err(|e| e.to_string())?;
        let ctl = Controller::new(
            cfg.kind,
            cfg.strategy,
            cfg.gains[cfg.strategy],
            cfg.rate_hz,
            cfg.v_max,
        );
        let dt = 1.0 / cfg.rate_hz;
        Ok(LoopCore {
            dt,
            gains: cfg.gains,
            counters: LoopCounters::new(cfg.rate_hz),
            metrics: MetricsAcc::new(cfg.kind),
            checker: Checker::new(cfg.kind, cfg.limits, dt, cfg.v_max),
            safe: SafeHold::new(cfg.kind),
            safe_target: ([f64::NAN; 3], [f64::NAN; 3]),
            io,
            rings,
            shared,
            kin,
            ctl,
            state: State::Idle,
            fault: None,
            run: None,
            run_t: 0.0,
            approach: None,
            recovery: None,
            awaiting_fresh: false,
            hold: (home, theta_home),
            frame: None,
            hold_frame: None,
            polls: 0,
            last_fresh_poll: 0,
            tick: 0,
            estops_seen: 0,
            rig_holding_since: None,
            sent_hold: true,
            status_due: true,
            telemetry_dropped: 0,
            events_dropped: 0,
            deferred_trash: [None, None, None, None],
            rt: os::RtSetup::default(),
            last_out: ControlOutput::default(),
            x_seed: home,
            cfg,
        })
    }

    /// One control period; `skipped` periods were missed before it. Returns false when the
    /// thread is to end. Does not allocate, free, lock or block.
    pub fn tick(&mut self, skipped: u64) -> bool {
        self.account_skipped(skipped);
        self.retry_trash();
        self.latch_estop();
        if !self.handle_commands() {
            let _ = self.io.command([0.0; 3], true);
            return false;
        }
        let fresh = self.sense();
        self.check_link();
        let Some(frame) = self.control_frame() else {
            // Nothing usable from the rig: 0 V and the rig's own hold.
            self.actuate([0.0; 3], true);
            self.publish_status();
            self.tick += 1;
            return true;
        };
        let (x_d, theta_d, finished) = self.setpoint();
        let out = self.control(x_d, theta_d, &frame, fresh);
        self.metrics_and_end(x_d, theta_d, &frame, &out, finished);
        self.publish(x_d, theta_d, &frame, &out);
        self.tick += 1;
        true
    }

    // --- Phases of a tick -----------------------------------------------------------------

    /// Missed periods: the plant ran them with the last voltages; too many in a row trip.
    fn account_skipped(&mut self, skipped: u64) {
        self.counters.skipped(skipped);
        if skipped == 0 {
            return;
        }
        self.tick += skipped;
        if let Err(f) = self.io.skipped(skipped.min(u64::from(u32::MAX)) as u32) {
            self.trip(f, None);
        }
        if self.state == State::Running && self.approach.is_none() {
            self.run_t += skipped as f64 * self.dt;
        }
        let missed_s = self.counters.missed_in_a_row as f64 * self.dt;
        if missed_s >= self.cfg.limits.max_missed_s - 0.5 * self.dt {
            self.trip(
                Fault::Overrun {
                    missed: self.counters.missed_in_a_row,
                },
                None,
            );
        }
    }

    /// Consumes e-stop requests before any command, so none can be lost to a reset.
    fn latch_estop(&mut self) {
        let n = self.shared.estop_requests.load(Ordering::SeqCst);
        if n != self.estops_seen {
            self.estops_seen = n;
            self.trip(Fault::EStop, None);
        }
    }

    fn handle_commands(&mut self) -> bool {
        for _ in 0..COMMANDS_PER_TICK {
            let Ok(c) = self.rings.commands.pop() else {
                break;
            };
            if !self.handle(c) {
                return false;
            }
        }
        true
    }

    /// Polls the rig and checks a fresh frame. Returns whether a fresh frame passed.
    fn sense(&mut self) -> bool {
        self.polls += 1;
        let polled = match self.io.poll() {
            Ok(f) => f,
            Err(f) => {
                self.trip(f, None);
                None
            }
        };
        let mut fresh = false;
        if let Some(f) = polled {
            match self.checker.values(&f) {
                Ok(false) => {} // not new: the rig's clock did not advance
                Ok(true) => {
                    if f.motor.iter().all(|v| v.is_finite()) {
                        self.hold_frame = Some(f);
                    }
                    self.last_fresh_poll = self.polls;
                    if self.awaiting_fresh {
                        self.allow_return_into_range(&f);
                    }
                    match self.checker.motion(&f) {
                        Ok(()) => {
                            self.frame = Some(f);
                            fresh = true;
                            if self.awaiting_fresh {
                                self.resume_after_reset(&f);
                            }
                        }
                        Err(fault) => self.trip(fault, Some(&f)),
                    }
                }
                Err(fault) => {
                    self.last_fresh_poll = self.polls;
                    self.trip(fault, Some(&f));
                }
            }
        }
        // Silence counts the loop's own polls: after the loop itself stalled (missed periods,
        // their own fault), the rig gets its first poll before it counts as silent.
        let silent = (self.polls - self.last_fresh_poll) as f64 * self.dt;
        if silent > self.cfg.limits.watchdog_s {
            self.trip(Fault::Watchdog { ms: silent * 1e3 }, None);
        }
        fresh
    }

    /// What the rig says of the link: it holds on its own, or acknowledges nothing.
    fn check_link(&mut self) {
        let link = self.io.link();
        let lim = self.cfg.limits;
        if link.rig_holding && !self.sent_hold {
            let since = *self.rig_holding_since.get_or_insert(self.tick);
            let ms = (self.tick - since) as f64 * self.dt * 1e3;
            if ms > lim.rig_holding_s * 1e3 {
                self.trip(Fault::RigHolding { ms }, None);
            }
        } else {
            self.rig_holding_since = None;
        }
        if f64::from(link.unacked) * self.dt > lim.unacked_s {
            self.trip(
                Fault::LinkOut {
                    unacked: link.unacked,
                },
                None,
            );
        }
    }

    /// The frame to control from: the newest checked one, or in the safe states the newest with
    /// usable motor readings. `None` until there is one (and after a reset, until a fresh one).
    fn control_frame(&self) -> Option<SensorFrame> {
        if self.safe_state() {
            self.hold_frame
        } else if self.awaiting_fresh {
            None
        } else {
            self.frame
        }
    }

    /// This tick's setpoint: the approach or the run while running, a recovery ramp or the
    /// hold otherwise. True in `.2` when the run has reached its end.
    fn setpoint(&mut self) -> ([f64; 3], [f64; 3], bool) {
        let mut finished = false;
        let (x_d, theta_d) = match self.state {
            State::Running => {
                if let Some(ap) = self.approach.as_mut() {
                    let (th, done) = ap.step(self.dt);
                    if done {
                        self.approach = None;
                    }
                    (self.fk(th), th)
                } else if let Some(run) = self.run.as_ref() {
                    finished = self.run_t >= run.plan.traj.duration();
                    run.plan.setpoint(self.run_t)
                } else {
                    self.hold
                }
            }
            State::Idle if self.recovery.is_some() => {
                let (th, done) = self
                    .recovery
                    .as_mut()
                    .map_or((self.hold.1, true), |r| r.step(self.dt));
                let x = self.fk(th);
                if done {
                    self.recovery = None;
                    self.hold = (x, th);
                }
                (x, th)
            }
            // Fault and e-stop: the safe hold's target (NaN at 0 V: nothing is held).
            State::Fault | State::Estop => self.safe_target,
            _ => self.hold,
        };
        if x_d.iter().all(|v| v.is_finite()) {
            self.x_seed = x_d;
        }
        (x_d, theta_d, finished)
    }

    /// The control law (or the safe hold), then the checks that need its output.
    fn control(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        fresh: bool,
    ) -> ControlOutput {
        let mut out = ControlOutput {
            theta_d,
            theta_cmd: self.safe.at.unwrap_or(theta_d),
            ..ControlOutput::default()
        };
        if !self.safe_state() {
            match self.ctl.tick(x_d, theta_d, frame) {
                Ok(o) => out = o,
                Err(e) => self.trip(Fault::Control(e), Some(frame)),
            }
            if out.u.iter().any(|v| !v.is_finite()) {
                self.trip(Fault::NonFiniteOutput, Some(frame));
            }
            self.check_following(theta_d, frame);
            if fresh && !self.safe_state() {
                let x_motor = match &self.kin {
                    Kinematics::Rrr3(_) => Some(self.fk(frame.motor)),
                    Kinematics::Mapaman(_) => None,
                };
                if let Err(f) = self
                    .checker
                    .frozen(frame, theta_d, out.u, out.x_fb, x_motor)
                {
                    self.trip(f, Some(frame));
                }
            }
        }
        let hold = self.safe_state();
        if hold {
            out.u = self.safe.volts(Some(frame), self.dt, self.cfg.v_max);
            // Shown while holding: the measured pose goes on, from the newest usable frame.
            out.x_fb = self.ctl.feedback(frame);
        }
        self.actuate(out.u, hold);
        self.last_out = out;
        out
    }

    fn check_following(&mut self, theta_d: [f64; 3], frame: &SensorFrame) {
        let link = frame.rocker.unwrap_or(frame.motor);
        let limit = self.cfg.limits.following;
        for k in 0..3 {
            let error = theta_d[k] - link[k];
            if error.abs() > limit {
                self.trip(
                    Fault::FollowingError {
                        joint: k,
                        error,
                        limit,
                    },
                    Some(frame),
                );
                return;
            }
        }
    }

    fn actuate(&mut self, u: [f64; 3], hold: bool) {
        self.sent_hold = hold;
        if let Err(f) = self.io.command(u, hold) {
            self.trip(f, None);
        }
    }

    /// Metrics of the run, its clock, and its end.
    fn metrics_and_end(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        out: &ControlOutput,
        finished: bool,
    ) {
        if self.state == State::Running && self.approach.is_none() {
            if let Some(run) = self.run.as_ref() {
                if run.plan.traj.in_measure(self.run_t) {
                    let truth = self.io.truth();
                    let traj = &run.plan.traj;
                    // Delayed samples are stamped in rig time: map them onto the run's clock.
                    let offset = self.run_t - frame.t;
                    self.metrics
                        .add(x_d, frame, out, truth.as_ref(), |t| traj.at(t + offset));
                }
            }
            self.run_t += self.dt;
        }
        if finished && self.state == State::Running {
            self.hold = (x_d, theta_d);
            self.end_run(RunOutcome::Completed);
            self.set_state(State::Idle);
        }
    }

    fn publish(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        out: &ControlOutput,
    ) {
        let nan3 = [f64::NAN; 3];
        let truth = self.io.truth();
        // Under the hold flag the drives apply their own voltages, not `out.u`: show what they
        // apply where the rig says, nothing where it cannot.
        let u = if self.sent_hold {
            self.io.applied().unwrap_or(nan3)
        } else {
            out.u
        };
        let sample = Telemetry {
            tick: self.tick,
            t_s: self.tick as f64 * self.dt,
            run_t_s: if self.run.is_some() && self.approach.is_none() {
                self.run_t
            } else {
                f64::NAN
            },
            state: self.state,
            x_d,
            theta_d,
            theta_cmd: out.theta_cmd,
            motor: frame.motor,
            rocker: frame.rocker.unwrap_or(nan3),
            strut: frame.strut.unwrap_or(nan3),
            x_fb: out.x_fb.unwrap_or(nan3),
            imu: frame.imu.map_or(nan3, |i| i.value),
            tablet: frame.tablet.map_or([f64::NAN; 2], |t| t.value),
            truth: truth.map_or(nan3, |t| t.pose),
            u,
        };
        if self.rings.telemetry.push(sample).is_err() {
            self.telemetry_dropped += 1;
        }
        self.publish_status();
    }

    fn publish_status(&mut self) {
        self.shared.heartbeat.store(self.tick, Ordering::Relaxed);
        if self.status_due || self.tick.is_multiple_of(STATUS_EVERY) {
            let st = self.status();
            // A full ring (nobody draining) drops this one; the next gets through.
            self.status_due = self.rings.status.push(st).is_err() && self.status_due;
        }
    }

    // --- State and faults -----------------------------------------------------------------

    pub(super) fn safe_state(&self) -> bool {
        matches!(self.state, State::Fault | State::Estop)
    }

    /// Latches a fault or an e-stop: the run ends; the safe hold engages where the rig is (the
    /// newest usable motor reading, `candidate` included), or at 0 V when the motor readings
    /// are what failed.
    pub(super) fn trip(&mut self, f: Fault, candidate: Option<&SensorFrame>) {
        if self.safe_state() {
            if f == Fault::EStop && self.state == State::Fault {
                self.fault = Some(f);
                self.set_state(State::Estop);
            }
            return;
        }
        self.fault = Some(f);
        let at = if f.implicates_motor() {
            None
        } else {
            candidate
                .filter(|c| c.motor.iter().all(|v| v.is_finite()))
                .or(self.hold_frame.as_ref())
                .map(|c| c.motor)
        };
        self.safe.engage(at);
        let nan3 = [f64::NAN; 3];
        self.safe_target = self.safe.at.map_or((nan3, nan3), |a| (self.fk(a), a));
        self.recovery = None;
        self.awaiting_fresh = false;
        self.end_run(RunOutcome::Faulted);
        self.set_state(if f == Fault::EStop {
            State::Estop
        } else {
            State::Fault
        });
    }

    pub(super) fn set_state(&mut self, s: State) {
        if s != self.state {
            self.state = s;
            let fault = if self.safe_state() { self.fault } else { None };
            self.emit(Event::State { state: s, fault });
            self.status_due = true;
        }
    }

    pub(super) fn emit(&mut self, e: Event) {
        if self.rings.events.push(e).is_err() {
            self.events_dropped += 1;
        }
    }

    pub(super) fn reject(&mut self, r: Rejection) {
        self.emit(Event::Rejected(r));
    }

    pub(super) fn end_run(&mut self, outcome: RunOutcome) {
        if let Some(run) = self.run.take() {
            let ev = Event::RunEnded {
                id: run.id,
                outcome,
                t_s: self.run_t,
                metrics: self.metrics,
                fault: self.fault,
            };
            self.emit(ev);
            self.discard(run);
        }
        self.approach = None;
    }

    /// Hands a heap object back to the non-real-time side instead of freeing it here.
    pub(super) fn discard(&mut self, run: Box<LiveRun>) {
        let Err(rtrb::PushError::Full(run)) = self.rings.trash.push(run) else {
            return;
        };
        for slot in &mut self.deferred_trash {
            if slot.is_none() {
                *slot = Some(run);
                return;
            }
        }
        // Every place is full: keep it alive for good rather than free it on this thread.
        std::mem::forget(run);
    }

    /// A gain set handed over by the command is freed off this thread too.
    pub(super) fn shelve(&mut self, set: Box<GainSet>) {
        if let Err(rtrb::PushError::Full(set)) = self.rings.spent.push(set) {
            std::mem::forget(set);
        }
    }

    fn retry_trash(&mut self) {
        for k in 0..self.deferred_trash.len() {
            if let Some(run) = self.deferred_trash[k].take() {
                if let Err(rtrb::PushError::Full(run)) = self.rings.trash.push(run) {
                    self.deferred_trash[k] = Some(run);
                    return;
                }
            }
        }
    }

    /// Forward kinematics of joint angles with the nominal geometry (seeded from the last
    /// pose); the last pose if it fails.
    pub(super) fn fk(&self, theta: [f64; 3]) -> [f64; 3] {
        let r = match &self.kin {
            Kinematics::Mapaman(g) => g.fk_crank(theta, self.x_seed).map(|r| r.0),
            Kinematics::Rrr3(g) => g.fk(theta, self.x_seed).map(|r| r.0),
        };
        r.unwrap_or(self.x_seed)
    }

    // --- Outside views --------------------------------------------------------------------

    /// Counts one tick's timing and hands it to the statistics (off this thread).
    pub fn record_time(&mut self, period_ns: u64, exec_ns: u64) {
        self.counters.record(period_ns);
        let _ = self.rings.times.push(TickTime { period_ns, exec_ns });
    }

    /// A status snapshot now (loop percentiles are filled in by the [`super::Endpoint`]).
    pub fn status(&self) -> Status {
        let (t_s, progress) = match (&self.run, self.approach) {
            (Some(_), Some(ap)) => (ap.t - ap.duration, 0.0),
            (Some(run), None) => (
                self.run_t,
                (self.run_t / run.plan.traj.duration().max(1e-9)).clamp(0.0, 1.0),
            ),
            (None, _) => (0.0, 0.0),
        };
        Status {
            state: self.state,
            fault: self.fault,
            strategy: self.ctl.strategy(),
            run_id: self.run.as_ref().map(|r| r.id),
            t_s,
            progress,
            rig_time_s: self.tick as f64 * self.dt,
            loop_stats: LoopSnapshot {
                ticks: self.counters.ticks,
                overruns: self.counters.overruns,
                missed: self.counters.missed,
                ..LoopSnapshot::default()
            },
            rate_hz: self.cfg.rate_hz,
            telemetry_dropped: self.telemetry_dropped,
            events_dropped: self.events_dropped,
            rt: self.rt,
            alive: true,
            rejected: self.io.rejected(),
        }
    }

    /// The state now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The last control output.
    pub fn last_output(&self) -> ControlOutput {
        self.last_out
    }

    /// The control thread failed: command the hold (guarded: the rig itself may be what
    /// failed), tell everyone, mark the loop dead.
    pub(super) fn die(&mut self) {
        let io = &mut self.io;
        let _ = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _ = io.command([0.0; 3], true);
        }));
        self.shared.alive.store(false, Ordering::SeqCst);
        self.fault = Some(Fault::LoopDown);
        self.state = State::Fault;
        self.emit(Event::State {
            state: State::Fault,
            fault: Some(Fault::LoopDown),
        });
        let mut st = self.status();
        st.alive = false;
        let _ = self.rings.status.push(st);
    }
}
