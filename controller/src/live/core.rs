//! [`LoopCore`]: one control period's work, as a short list of named phases (see
//! [`LoopCore::tick`]). It owns the state machine, the drive's enabling, the controller, the
//! safety checks and the control thread's ends of the rings; it never allocates, frees, locks or
//! blocks.

use super::drive::{Controlword, DriveState};
use super::io::{DriveMode, RigIo};
use super::messages::{Event, LiveRun, Rejection, RunOutcome, State};
use super::monitor::{OutputMonitor, Verdict};
use super::motion::{Clock, Ramp};
use super::os;
use super::rings::{Rings, Shared};
use super::safety::{Checker, Fault, Limits, ENABLE_TIMEOUT_S};
use super::stats::LoopCounters;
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

/// Consecutive `ENABLE` commands a drive needs (CiA 402's shutdown, switch on, enable
/// operation).
const ENABLE_STEPS: u64 = 3;
/// Commands handled per tick at most (the rest wait for the next tick).
const COMMANDS_PER_TICK: usize = 8;
/// How far inside its range a joint is held after a reset, rad.
pub(super) const RANGE_MARGIN: f64 = 0.5 * std::f64::consts::PI / 180.0;
/// How much further out a joint beyond its range may sag while it returns (the load taken
/// over from the drive's hold by the inner PD: its gravity droop), rad.
pub(super) const RETURN_SLACK: f64 = 2.0 * std::f64::consts::PI / 180.0;

/// What the loop does once the drive it is enabling reports `operation_enabled`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum AfterEnable {
    /// Start the run's approach from where the rig is.
    Run,
    /// Bring joints back into their range (after a reset), to these joints.
    Recover([f64; 3]),
}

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
    /// The run clock's speed (pause, stop and resume decelerate and accelerate it).
    pub(super) clock: Clock,
    /// A stop is decelerating the run; it ends at standstill.
    pub(super) stopping: bool,
    /// The run time this tick's setpoint advances by (the clock's scaled period).
    pub(super) run_step: f64,
    /// The loop waits for its first fresh frame after a reset (not after start): a joint out of
    /// range may come back.
    pub(super) after_reset: bool,
    /// The console drives the rig: its drive reported `operation_enabled` to an enable.
    pub(super) enabled: bool,
    /// An enable under way: since when (tick), and what follows it.
    pub(super) enabling: Option<(u64, AfterEnable)>,
    /// The control word of the safe states: a quick stop, or at once torque off.
    pub(super) stop_word: u8,
    /// Ticks left to send a fault reset to the drive (after a reset).
    pub(super) fault_reset: u32,
    /// Ticks left during which a drive fault the rig still reports is the one the reset is
    /// clearing (its fault reset is on its way).
    pub(super) fault_reset_grace: u32,
    /// After a reset: wait until a fresh frame has passed every check.
    pub(super) awaiting_fresh: bool,
    /// Setpoint held while idle or paused: (pose, joints).
    pub(super) hold: ([f64; 3], [f64; 3]),
    /// Where the rig was when a fault or e-stop tripped (pose, joints): what the desired traces
    /// show in fault and e-stop; NaN when the motor readings were what failed.
    pub(super) safe_target: ([f64; 3], [f64; 3]),
    /// The newest frame that passed every check.
    pub(super) frame: Option<SensorFrame>,
    /// The newest frame with finite motor readings (shown while stopped).
    pub(super) hold_frame: Option<SensorFrame>,
    /// Polls of the rig so far (ticks executed; missed periods poll nothing).
    pub(super) polls: u64,
    /// The poll that brought the newest fresh frame.
    pub(super) last_fresh_poll: u64,
    pub(super) checker: Checker,
    pub(super) monitor: OutputMonitor,
    pub(super) metrics: MetricsAcc,
    /// Ticks since start, executed or skipped.
    pub(super) tick: u64,
    /// Loop counters (ticks, overruns, missed periods).
    pub counters: LoopCounters,
    pub(super) estops_seen: u64,
    /// Since when (tick) the rig has reported holding while commanded.
    pub(super) rig_holding_since: Option<u64>,
    /// The control word sent last.
    pub(super) word: Controlword,
    pub(super) status_due: bool,
    pub(super) telemetry_dropped: u64,
    pub(super) events_dropped: u64,
    pub(super) deferred_trash: [Option<Box<LiveRun>>; 4],
    /// What the real-time setup obtained.
    pub rt: os::RtSetup,
    pub(super) last_out: ControlOutput,
    /// The desired joints of the tick before, and the setpoint's fastest joint speed between
    /// the two, rad/s (what a pause or stop decelerates from).
    pub(super) prev_theta_d: [f64; 3],
    pub(super) speed: f64,
    pub(super) x_seed: [f64; 3],
}

/// Why the control loop cannot start.
#[derive(Debug, thiserror::Error)]
pub enum StartError {
    /// The rig I/O and the configuration are for different rigs.
    #[error("the rig I/O is a {io}, the configuration a {config}")]
    WrongRig {
        /// The I/O's rig.
        io: &'static str,
        /// The configuration's rig.
        config: &'static str,
    },
    /// The configured strategy is not one of the rig's.
    #[error("rig {rig} has no strategy {strategy}")]
    NoStrategy {
        /// The rig.
        rig: &'static str,
        /// The strategy.
        strategy: &'static str,
    },
    /// A control rate that is not a positive number.
    #[error("the control rate must be positive, not {0}")]
    Rate(f64),
    /// The rig's home pose has no inverse kinematics (a broken geometry).
    #[error("the home pose: {0}")]
    Home(crate::KinError),
    /// The operating system refused the thread.
    #[error("cannot start the control thread: {0}")]
    Thread(std::io::Error),
}

impl LoopCore {
    pub(super) fn new(
        cfg: LiveConfig,
        io: Box<dyn RigIo>,
        rings: Rings,
        shared: Arc<Shared>,
    ) -> Result<Self, StartError> {
        if io.kind() != cfg.kind {
            return Err(StartError::WrongRig {
                io: io.kind().name(),
                config: cfg.kind.name(),
            });
        }
        if !cfg.kind.strategies().contains(&cfg.strategy) {
            return Err(StartError::NoStrategy {
                rig: cfg.kind.name(),
                strategy: cfg.strategy.name(),
            });
        }
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
            return Err(StartError::Rate(cfg.rate_hz));
        }
        let kin = Kinematics::nominal(cfg.kind);
        let home = kin.home();
        let theta_home = kin.ik(home).map_err(StartError::Home)?;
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
            monitor: OutputMonitor::new(dt),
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
            clock: Clock::default(),
            stopping: false,
            run_step: 0.0,
            after_reset: false,
            enabled: false,
            enabling: None,
            stop_word: Controlword::DISABLE,
            fault_reset: 0,
            fault_reset_grace: 0,
            // Nothing is commanded until the rig has been seen: then the hold is where it is.
            awaiting_fresh: true,
            hold: (home, theta_home),
            frame: None,
            hold_frame: None,
            polls: 0,
            last_fresh_poll: 0,
            tick: 0,
            estops_seen: 0,
            rig_holding_since: None,
            word: Controlword(Controlword::DISABLE),
            status_due: true,
            telemetry_dropped: 0,
            events_dropped: 0,
            deferred_trash: [None, None, None, None],
            rt: os::RtSetup::default(),
            last_out: ControlOutput::default(),
            prev_theta_d: theta_home,
            speed: 0.0,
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
            // Leaving: the drive stops on its own profile and switches its torque off.
            let _ = self
                .io
                .command([0.0; 3], Controlword(Controlword::QUICK_STOP));
            return false;
        }
        let fresh = self.sense();
        self.check_link();
        let Some(frame) = self.control_frame() else {
            // Nothing usable from the rig: no voltages, only the control word.
            self.actuate([0.0; 3]);
            self.publish_status();
            self.tick += 1;
            return true;
        };
        self.advance_enable(&frame);
        let (x_d, theta_d, finished) = self.setpoint();
        let out = self.control(x_d, theta_d, &frame, fresh);
        self.metrics_and_end(x_d, theta_d, &frame, &out, finished);
        self.publish(x_d, theta_d, &frame, &out);
        self.tick += 1;
        true
    }

    // --- Phases of a tick -----------------------------------------------------------------

    /// Missed periods: no command reached the rig meanwhile. As long as the drive's command
    /// timeout in a row, while the console drives the rig, is communication lost: the drive has
    /// stopped on its own, and the loop never resumes from the frames of before.
    fn account_skipped(&mut self, skipped: u64) {
        self.counters.skipped(skipped);
        if skipped == 0 {
            return;
        }
        self.tick += skipped;
        if let Err(f) = self.io.skipped(skipped.min(u64::from(u32::MAX)) as u32) {
            self.trip(f, None);
        }
        if self.state == State::Running && self.approach.is_none() && self.enabling.is_none() {
            self.run_t += skipped as f64 * self.dt;
        }
        let missed = self.counters.missed_in_a_row;
        let missed_s = missed as f64 * self.dt;
        let driving = self.enabled || self.enabling.is_some();
        if driving && missed_s >= self.cfg.limits.max_missed_s - 0.5 * self.dt {
            let ms = (missed + 1) as f64 * self.dt * 1e3;
            self.trip(Fault::CommunicationLost { ms, drive: None }, None);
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
                    if self.awaiting_fresh && self.after_reset {
                        self.allow_return_into_range(&f);
                    }
                    match self.checker.motion(&f) {
                        Ok(()) => {
                            self.frame = Some(f);
                            fresh = true;
                            if self.awaiting_fresh {
                                self.first_fresh_frame(&f);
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

    /// What the rig says of its drive and the link: a restart, a drive that faulted or left
    /// operation on its own, commands that do not arrive or are not acknowledged.
    fn check_link(&mut self) {
        self.fault_reset_grace = self.fault_reset_grace.saturating_sub(1);
        let link = self.io.link();
        if !self.awaiting_fresh && self.fault_reset == 0 && link.drive_fault.is_none() {
            // A fresh frame says the drive's fault is reset: from now on a fault is new.
            self.fault_reset_grace = 0;
        }
        let lim = self.cfg.limits;
        if link.restarted {
            self.trip(Fault::RigRestarted, None);
        }
        // A drive fault stands until the reset's fault reset has reached the drive.
        if let Some(d) = link.drive_fault.filter(|_| self.fault_reset_grace == 0) {
            self.trip(
                Fault::CommunicationLost {
                    ms: f64::NAN,
                    drive: Some(d),
                },
                None,
            );
        }
        if self.enabled && link.drive != DriveState::OperationEnabled {
            self.trip(Fault::DriveDisabled { state: link.drive }, None);
        }
        if link.rig_holding && self.enabled && self.word == Controlword::VOLTS {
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

    /// An enable under way: once the drive reports `operation_enabled`, every commanded position
    /// is the measured one (the motor encoders: the inner loop's own feedback), and the run's
    /// approach or the return into range starts from there.
    fn advance_enable(&mut self, frame: &SensorFrame) {
        let Some((since, then)) = self.enabling else {
            return;
        };
        if self.resetting_drive() {
            // The enable starts once the drive's fault is reset.
            self.enabling = Some((self.tick, then));
            return;
        }
        let drive = self.io.link().drive;
        // Three enable steps must have gone out: a frame from before them is not an answer.
        if drive == DriveState::OperationEnabled && self.tick >= since + ENABLE_STEPS {
            self.enabling = None;
            self.enabled = true;
            let at = frame.motor;
            self.ctl.restart_from(at);
            self.monitor.restart();
            let x = self.fk(at);
            self.hold = (x, at);
            self.x_seed = x;
            self.prev_theta_d = at;
            match then {
                AfterEnable::Run => {
                    self.approach = self
                        .run
                        .as_ref()
                        .and_then(|r| Ramp::between(at, r.plan.joints[0]));
                }
                AfterEnable::Recover(target) => self.recovery = Ramp::between(at, target),
            }
        } else if self.tick.saturating_sub(since) as f64 * self.dt > ENABLE_TIMEOUT_S {
            self.trip(Fault::EnableFailed { state: drive }, None);
        }
    }

    /// This tick's setpoint: the approach or the run (on the run's clock) while running or
    /// paused, a recovery ramp or the hold otherwise. True in `.2` when the run has reached its
    /// end.
    fn setpoint(&mut self) -> ([f64; 3], [f64; 3], bool) {
        let mut finished = false;
        self.run_step = 0.0;
        let (x_d, theta_d) = match self.state {
            State::Running | State::Paused if self.enabling.is_none() => {
                let dt = self.clock.advance(self.dt);
                if let Some(ap) = self.approach.as_mut() {
                    let (th, done) = ap.step(dt);
                    if done {
                        self.approach = None;
                    }
                    self.ctl.set_positioning(!done);
                    (self.fk(th), th)
                } else if let Some(run) = self.run.as_ref() {
                    self.run_step = dt;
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
                self.ctl.set_positioning(!done);
                (x, th)
            }
            // Fault and e-stop: where the rig was (NaN when its motor readings failed).
            State::Fault | State::Estop => self.safe_target,
            _ => self.hold,
        };
        if x_d.iter().all(|v| v.is_finite()) {
            self.x_seed = x_d;
        }
        (x_d, theta_d, finished)
    }

    /// The control law while the console drives the rig, then the checks that need its output;
    /// otherwise nothing but the control word (the drive holds, stops or is off).
    fn control(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        fresh: bool,
    ) -> ControlOutput {
        let mut out = ControlOutput {
            theta_d,
            theta_cmd: theta_d,
            ..ControlOutput::default()
        };
        if !self.enabled || self.safe_state() {
            out.x_fb = self.ctl.feedback(frame);
            // Nothing commanded: the sensors' cross-checks still watch the rig.
            if fresh && !self.safe_state() {
                self.frozen_checks(frame, theta_d, [0.0; 3], out.x_fb);
            }
            self.actuate([0.0; 3]);
            self.last_out = out;
            return out;
        }
        match self.ctl.tick(x_d, theta_d, frame) {
            Ok(o) => out = o,
            Err(e) => self.trip(Fault::Control(e), Some(frame)),
        }
        if out.u.iter().any(|v| !v.is_finite()) {
            self.trip(Fault::NonFiniteOutput, Some(frame));
        }
        self.check_following(theta_d, frame);
        // Under cyclic synchronous position the drive closes the motor loop: what could stall
        // a joint or chatter is the drive's own output, which it reports, not the console's
        // voltages.
        let watched = match self.io.drive_mode() {
            DriveMode::Csp => self.io.applied().unwrap_or([0.0; 3]),
            DriveMode::Voltage | DriveMode::Cst => out.u,
        };
        if fresh && !self.safe_state() {
            self.frozen_checks(frame, theta_d, watched, out.x_fb);
        }
        self.check_output(watched, frame);
        if !self.safe_state() {
            self.io.target(out.theta_cmd);
        }
        self.actuate(if self.safe_state() { [0.0; 3] } else { out.u });
        self.last_out = out;
        out
    }

    /// The frozen-world checks of a fresh frame (frozen encoders, stalls, the sensors'
    /// cross-checks) with this tick's desired joints, voltages and fed-back pose.
    fn frozen_checks(
        &mut self,
        frame: &SensorFrame,
        theta_d: [f64; 3],
        u: [f64; 3],
        x_fb: Option<[f64; 3]>,
    ) {
        let x_motor = match &self.kin {
            Kinematics::Rrr3(_) => Some(self.fk(frame.motor)),
            Kinematics::Mapaman(_) => None,
        };
        if let Err(f) = self.checker.frozen(frame, theta_d, u, x_fb, x_motor) {
            self.trip(f, Some(frame));
        }
    }

    /// The output monitor: a chattering or saturated loop faults.
    fn check_output(&mut self, u: [f64; 3], frame: &SensorFrame) {
        if self.safe_state() {
            return;
        }
        let in_run = self.state == State::Running && self.run.is_some();
        match self.monitor.observe(u, self.cfg.v_max, in_run) {
            Ok(()) => {}
            Err(Verdict::Chatter { joint, duty, hz }) => {
                self.trip(Fault::OutputChatter { joint, duty, hz }, Some(frame));
            }
            Err(Verdict::Saturated { joint, share }) => {
                self.trip(Fault::OutputSaturated { joint, share }, Some(frame));
            }
        }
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

    /// The control word of this tick: the safe state's stop, an enable step, the console's
    /// voltages, or torque off (with a fault reset for a few ticks after a reset).
    fn control_word(&mut self) -> Controlword {
        if self.safe_state() {
            Controlword(self.stop_word)
        } else if self.resetting_drive() {
            self.fault_reset = self.fault_reset.saturating_sub(1);
            Controlword(Controlword::DISABLE | Controlword::FAULT_RESET)
        } else if self.enabling.is_some() {
            Controlword(Controlword::ENABLE)
        } else if self.enabled {
            Controlword::VOLTS
        } else {
            Controlword(Controlword::DISABLE)
        }
    }

    /// After a reset: the drive's fault reset goes out for a few ticks, and for as long (within
    /// the grace) as the drive still reports its fault (a fault reaction under way ignores it).
    fn resetting_drive(&self) -> bool {
        self.fault_reset > 0 || (self.fault_reset_grace > 0 && self.io.link().drive_fault.is_some())
    }

    fn actuate(&mut self, u: [f64; 3]) {
        let word = self.control_word();
        self.word = word;
        if let Err(f) = self.io.command(u, word) {
            self.trip(f, None);
        }
    }

    /// Metrics of the run, its clock, and its end (completed, or a stop at standstill).
    fn metrics_and_end(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        frame: &SensorFrame,
        out: &ControlOutput,
        finished: bool,
    ) {
        let moving = matches!(self.state, State::Running | State::Paused);
        if moving && self.approach.is_none() && self.enabling.is_none() {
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
            self.run_t += self.run_step;
        }
        self.speed = (0..3)
            .map(|k| ((theta_d[k] - self.prev_theta_d[k]) / self.dt).abs())
            .fold(0.0, f64::max);
        self.prev_theta_d = theta_d;
        if !moving {
            return;
        }
        if finished && self.state == State::Running {
            self.hold = (x_d, theta_d);
            self.end_run(RunOutcome::Completed);
            self.set_state(State::Idle);
        } else if self.stopping && self.clock.stopped() {
            self.hold = (x_d, theta_d);
            self.end_run(RunOutcome::Stopped);
            self.set_state(State::Idle);
        }
    }

    // --- State and faults -----------------------------------------------------------------

    pub(super) fn safe_state(&self) -> bool {
        matches!(self.state, State::Fault | State::Estop)
    }

    /// Latches a fault or an e-stop: the run ends; the drive gets a quick stop (it decelerates
    /// on its own motor encoder, then switches its torque off and applies the brake), or, when
    /// the motor encoders are what failed, torque off and the brake at once. Nothing holds on a
    /// reading that failed.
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
        self.stop_word = if f.implicates_motor() {
            Controlword::DISABLE
        } else {
            Controlword::QUICK_STOP
        };
        let nan3 = [f64::NAN; 3];
        self.safe_target = at.map_or((nan3, nan3), |a| (self.fk(a), a));
        self.enabled = false;
        self.enabling = None;
        self.recovery = None;
        self.stopping = false;
        self.awaiting_fresh = false;
        self.monitor.restart();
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
        self.ctl.set_positioning(false);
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

    /// Forward kinematics of joint angles with the nominal geometry (seeded from the last
    /// pose); the last pose if it fails.
    pub(super) fn fk(&self, theta: [f64; 3]) -> [f64; 3] {
        let r = match &self.kin {
            Kinematics::Mapaman(g) => g.fk_crank(theta, self.x_seed).map(|r| r.0),
            Kinematics::Rrr3(g) => g.fk(theta, self.x_seed).map(|r| r.0),
        };
        r.unwrap_or(self.x_seed)
    }
}
