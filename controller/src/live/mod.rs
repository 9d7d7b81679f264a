//! The live rig: a real-time control thread driving the simulated plant or a rig over UDP.
//!
//! The thread owns an explicit state machine ([`State`]), the controller and the safety checks.
//! The outside talks to it only through lock-free bounded queues: [`Command`]s in, telemetry
//! samples, [`Event`]s and [`Status`] snapshots out, and an atomic e-stop flag that no full
//! queue can delay. After start the thread never allocates, locks, logs, awaits or blocks: when
//! an outgoing queue is full it drops and counts; heap objects it is done with (finished runs'
//! plans) go back through a trash queue, so it never frees either.
//!
//! Safety, as a motion controller does it: joint position and rate limits, a following-error
//! trip, implausible or non-finite readings, a watchdog on the rig link; each fault latches
//! (state `fault`, with a [`Fault`] that reads as a sentence) and puts the motors in a safe hold
//! (the inner PD on the motor encoders at the position where the fault happened, and the hold
//! flag to the rig). E-stop latches within one tick of the request. Only an explicit
//! [`Command::Reset`] leaves `fault` or `estop`.

pub mod emulator;
pub mod io;
pub mod os;
pub mod protocol;
pub mod stats;

use crate::params::PlantParams;
use crate::plant::PlantError;
use crate::rig::{Kinematics, Plan, RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::strategy::{ControlOutput, Controller, Gains, InnerPd};
use crate::trial::MetricsAcc;
use crate::KinError;
use crossbeam_queue::ArrayQueue;
use io::RigIo;
use stats::{LoopSnapshot, LoopStats};
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};

/// The control thread's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// Holding position, ready for a run.
    Idle,
    /// Following a trajectory (or the approach move to its start).
    Running,
    /// A run is paused: holding its current setpoint, its clock stopped.
    Paused,
    /// A fault tripped: safe hold, latched until reset.
    Fault,
    /// Emergency stop: safe hold, latched until reset.
    Estop,
}

impl State {
    /// The public name.
    pub fn name(self) -> &'static str {
        match self {
            State::Idle => "idle",
            State::Running => "running",
            State::Paused => "paused",
            State::Fault => "fault",
            State::Estop => "estop",
        }
    }
}

/// Which sensor.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SensorKind {
    /// Motor encoders.
    Motor,
    /// Rocker encoders.
    Rocker,
    /// Strut encoders.
    Strut,
    /// IMU.
    Imu,
    /// Tablet.
    Tablet,
}

impl SensorKind {
    fn name(self) -> &'static str {
        match self {
            SensorKind::Motor => "motor encoder",
            SensorKind::Rocker => "rocker encoder",
            SensorKind::Strut => "strut encoder",
            SensorKind::Imu => "IMU",
            SensorKind::Tablet => "tablet",
        }
    }
}

/// Why the loop stopped. `Copy` and allocation-free; [`fmt::Display`] gives the sentence.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Fault {
    /// An emergency stop was requested.
    EStop,
    /// A reading is NaN or infinite.
    NonFinite {
        /// Which sensor.
        sensor: SensorKind,
        /// 0-based joint or axis.
        index: usize,
    },
    /// A reading jumped further in one tick than the mechanism can move.
    Implausible {
        /// Which sensor.
        sensor: SensorKind,
        /// 0-based joint.
        joint: usize,
        /// The jump, rad.
        jump: f64,
    },
    /// A joint left its range.
    JointLimit {
        /// 0-based joint.
        joint: usize,
        /// Its angle, rad.
        angle: f64,
        /// The range, rad.
        lo: f64,
        /// The range, rad.
        hi: f64,
    },
    /// A joint moved faster than its limit.
    RateLimit {
        /// 0-based joint.
        joint: usize,
        /// Its rate, rad/s.
        rate: f64,
        /// The limit, rad/s.
        limit: f64,
    },
    /// The link-side reading is too far from the desired joint angle.
    FollowingError {
        /// 0-based joint.
        joint: usize,
        /// The error, rad.
        error: f64,
        /// The limit, rad.
        limit: f64,
    },
    /// No fresh sensor frame for too long.
    Watchdog {
        /// How long, ms.
        ms: f64,
    },
    /// The controller's kinematics failed.
    Control(KinError),
    /// The simulated plant could not go on.
    Plant(PlantError),
    /// The controller computed a non-finite voltage.
    NonFiniteOutput,
    /// The rig link failed.
    Io(std::io::ErrorKind),
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let deg = |r: f64| r.to_degrees();
        match *self {
            Fault::EStop => write!(f, "Emergency stop requested; reset to resume."),
            Fault::NonFinite { sensor, index } => write!(
                f,
                "The {} of joint {} read a non-finite value.",
                sensor.name(),
                index + 1
            ),
            Fault::Implausible {
                sensor,
                joint,
                jump,
            } => write!(
                f,
                "The {} of joint {} jumped {:.1}° in one tick, more than the mechanism can move.",
                sensor.name(),
                joint + 1,
                deg(jump)
            ),
            Fault::JointLimit {
                joint,
                angle,
                lo,
                hi,
            } => write!(
                f,
                "Joint {} reached {:.1}°, outside its range [{:.1}°, {:.1}°].",
                joint + 1,
                deg(angle),
                deg(lo),
                deg(hi)
            ),
            Fault::RateLimit { joint, rate, limit } => write!(
                f,
                "Joint {} moved at {:.0}°/s, above its limit of {:.0}°/s.",
                joint + 1,
                deg(rate),
                deg(limit)
            ),
            Fault::FollowingError {
                joint,
                error,
                limit,
            } => write!(
                f,
                "Following error on joint {}: {:.2}° between command and link, limit {:.2}°.",
                joint + 1,
                deg(error),
                deg(limit)
            ),
            Fault::Watchdog { ms } => write!(f, "No sensor data from the rig for {ms:.0} ms."),
            Fault::Control(e) => write!(f, "The controller's kinematics failed: {e}."),
            Fault::Plant(e) => write!(f, "The simulated rig stopped: {e}."),
            Fault::NonFiniteOutput => write!(f, "The controller computed a non-finite voltage."),
            Fault::Io(k) => write!(f, "The rig link failed: {k}."),
        }
    }
}

/// A run handed to the control thread.
#[derive(Debug, Clone)]
pub struct LiveRun {
    /// Caller's id, echoed in events.
    pub id: u64,
    /// The checked, planned trajectory.
    pub plan: Plan,
}

/// Inputs to the control thread: a closed set.
#[derive(Debug)]
pub enum Command {
    /// Start a run (idle only): an approach move to its start, then the trajectory.
    Start(Box<LiveRun>),
    /// Stop the run; hold where it was.
    Stop,
    /// Pause the run.
    Pause,
    /// Resume a paused run.
    Resume,
    /// Switch strategy, bumplessly.
    SetStrategy(Strategy),
    /// Replace one strategy's gains (they act on the next tick if it is active).
    SetGains(Strategy, Gains),
    /// Leave `fault` or `estop`, holding where the rig is.
    Reset,
    /// End the thread (after a hold command).
    Shutdown,
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunOutcome {
    /// The trajectory completed.
    Completed,
    /// Stopped by a command.
    Stopped,
    /// A fault or e-stop ended it.
    Faulted,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Start needs `idle`.
    NotIdle,
    /// Stop or pause needs a run.
    NotRunning,
    /// Resume needs `paused`.
    NotPaused,
    /// Reset needs `fault` or `estop`.
    NotStopped,
    /// The strategy is not one of this rig's.
    UnknownStrategy,
    /// The run's plan is for another rig.
    WrongRig,
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Rejection::NotIdle => "a run can start only when the rig is idle",
            Rejection::NotRunning => "there is no run to stop or pause",
            Rejection::NotPaused => "the run is not paused",
            Rejection::NotStopped => "reset clears only a fault or an e-stop",
            Rejection::UnknownStrategy => "this rig has no such strategy",
            Rejection::WrongRig => "the trajectory was planned for another rig",
        })
    }
}

/// What the control thread reports, as its own frames.
// `RunEnded` carries the run's metric accumulators by value: boxing them would allocate on the
// control thread.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The state changed (with the fault while `fault` or `estop`).
    State {
        /// New state.
        state: State,
        /// The fault.
        fault: Option<Fault>,
    },
    /// The active strategy changed.
    Strategy(Strategy),
    /// A strategy's gains changed.
    Gains(Strategy),
    /// A run started (its approach move first).
    RunStarted {
        /// Its id.
        id: u64,
    },
    /// A run ended; its metrics up to the end.
    RunEnded {
        /// Its id.
        id: u64,
        /// How.
        outcome: RunOutcome,
        /// Trajectory time reached, s.
        t_s: f64,
        /// Metrics accumulated so far (call `finish`).
        metrics: MetricsAcc,
        /// The fault that ended it.
        fault: Option<Fault>,
    },
    /// A command was refused.
    Rejected(Rejection),
}

/// A status snapshot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// State.
    pub state: State,
    /// The latched fault in `fault` or `estop`.
    pub fault: Option<Fault>,
    /// Active strategy.
    pub strategy: Strategy,
    /// The run in progress.
    pub run_id: Option<u64>,
    /// Its trajectory time, s (negative during the approach move).
    pub t_s: f64,
    /// Its progress, 0..1.
    pub progress: f64,
    /// Rig time since the thread started, s.
    pub rig_time_s: f64,
    /// Loop statistics.
    pub loop_stats: LoopSnapshot,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Telemetry samples dropped because the ring was full.
    pub telemetry_dropped: u64,
    /// Events dropped because their queue was full.
    pub events_dropped: u64,
    /// What the real-time setup obtained.
    pub rt: os::RtSetup,
}

/// One tick of telemetry. SI units; NaN where the rig has no such signal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Telemetry {
    /// Tick since start.
    pub tick: u64,
    /// Rig time, s.
    pub t_s: f64,
    /// Trajectory time of the run, s (NaN when no run).
    pub run_t_s: f64,
    /// State.
    pub state: State,
    /// Desired task pose.
    pub x_d: [f64; 3],
    /// Desired joints.
    pub theta_d: [f64; 3],
    /// Command to the inner loop.
    pub theta_cmd: [f64; 3],
    /// Motor encoders (at the link).
    pub motor: [f64; 3],
    /// Rocker encoders.
    pub rocker: [f64; 3],
    /// Strut encoders.
    pub strut: [f64; 3],
    /// Pose from the link-side sensors (FK or tablet).
    pub x_fb: [f64; 3],
    /// IMU roll, pitch, yaw (latest).
    pub imu: [f64; 3],
    /// Tablet x, y (latest).
    pub tablet: [f64; 2],
    /// True pose (simulation).
    pub truth: [f64; 3],
    /// Motor voltages.
    pub u: [f64; 3],
}

/// Safety limits.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Joint ranges, rad: (low, high) per joint.
    pub joint: [(f64, f64); 3],
    /// Joint rate limit, rad/s (link side).
    pub rate: f64,
    /// Following-error limit, rad.
    pub following: f64,
    /// Largest plausible change of a reading in one tick, rad.
    pub jump: f64,
    /// Watchdog: longest time without a fresh sensor frame, s.
    pub watchdog_s: f64,
}

impl Limits {
    /// Defaults for a rig: its joint ranges around home, 3 rad/s, 5° following error, 0.1 rad
    /// per tick, 50 ms watchdog.
    pub fn for_rig(kind: RigKind) -> Limits {
        let home = Kinematics::nominal(kind)
            .ik(Kinematics::nominal(kind).home())
            .unwrap_or([0.0; 3]);
        let span = match kind {
            RigKind::Mapaman => 45f64.to_radians(),
            RigKind::Rrr3 => 90f64.to_radians(),
        };
        Limits {
            joint: home.map(|h| (h - span, h + span)),
            rate: 3.0,
            following: 5f64.to_radians(),
            jump: 0.1,
            watchdog_s: 0.05,
        }
    }
}

/// How to run the control thread.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    /// The rig.
    pub kind: RigKind,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Initial strategy.
    pub strategy: Strategy,
    /// Gains of every strategy of the rig, by [`strategy_index`].
    pub gains: [Gains; 3],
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

/// Index of a strategy in [`LiveConfig::gains`].
pub fn strategy_index(s: Strategy) -> usize {
    match s {
        Strategy::Single => 0,
        Strategy::Dual => 1,
        Strategy::DoubleDual => 2,
    }
}

impl LiveConfig {
    /// Defaults for a rig: 1 kHz, dual loop, default gains and limits.
    pub fn for_rig(kind: RigKind) -> LiveConfig {
        let g = |s| Gains::default_for(kind, s);
        LiveConfig {
            kind,
            rate_hz: 1000.0,
            strategy: Strategy::Dual,
            gains: [
                g(Strategy::Single),
                g(Strategy::Dual),
                g(Strategy::DoubleDual),
            ],
            limits: Limits::for_rig(kind),
            v_max: PlantParams::for_rig(kind).drive.v_max,
            telemetry_capacity: 1 << 14,
            rt_priority: 80,
            rt_core: None,
        }
    }
}

/// The queues between the control thread and the rest.
struct Shared {
    commands: ArrayQueue<Command>,
    estop: AtomicBool,
    telemetry: ArrayQueue<Telemetry>,
    events: ArrayQueue<Event>,
    status: ArrayQueue<Status>,
    trash: ArrayQueue<Box<LiveRun>>,
}

/// A joint-space approach move to a run's start, with cubic time scaling.
#[derive(Debug, Clone, Copy)]
struct Approach {
    from: [f64; 3],
    to: [f64; 3],
    duration: f64,
    t: f64,
}

/// Fastest joint speed of an approach move, rad/s (20°/s on average).
const APPROACH_SPEED: f64 = 0.35;
/// Ticks between status snapshots (at 1 kHz: 50 Hz).
const STATUS_EVERY: u64 = 20;
/// Ticks between recomputing the loop percentiles.
const PERCENTILES_EVERY: u64 = 500;
/// Commands handled per tick at most (the rest wait for the next tick).
const COMMANDS_PER_TICK: usize = 8;

/// Everything the control thread owns; [`LoopCore::tick`] is one period's work.
pub struct LoopCore {
    cfg: LiveConfig,
    io: Box<dyn RigIo>,
    shared: Arc<Shared>,
    kin: Kinematics,
    ctl: Controller,
    gains: [Gains; 3],
    hold_pd: InnerPd,
    dt: f64,
    state: State,
    fault: Option<Fault>,
    run: Option<Box<LiveRun>>,
    run_t: f64,
    approach: Option<Approach>,
    /// Setpoint held while idle or paused: (pose, joints).
    hold: ([f64; 3], [f64; 3]),
    /// Motor position held in `fault` / `estop`.
    safe_hold: [f64; 3],
    frame: Option<SensorFrame>,
    last_fresh_tick: u64,
    prev_motor: Option<[f64; 3]>,
    rate: [f64; 3],
    metrics: MetricsAcc,
    /// Ticks since start, executed or skipped.
    tick: u64,
    /// Loop statistics.
    pub stats: LoopStats,
    snapshot: LoopSnapshot,
    telemetry_dropped: u64,
    events_dropped: u64,
    deferred_trash: [Option<Box<LiveRun>>; 4],
    /// What the real-time setup obtained.
    pub rt: os::RtSetup,
    last_out: ControlOutput,
    x_seed: [f64; 3],
    /// Per joint, how far beyond its range a joint may be while it returns after a reset.
    limit_slack: [f64; 3],
    /// Coefficient of the rate estimate's 50 Hz low-pass (computed once, not per tick).
    rate_alpha: f64,
}

impl LoopCore {
    fn new(cfg: LiveConfig, io: Box<dyn RigIo>, shared: Arc<Shared>) -> Result<Self, String> {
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
        let kin = Kinematics::nominal(cfg.kind);
        let home = kin.home();
        let theta_home = kin.ik(home).map_err(|e| e.to_string())?;
        let ctl = Controller::new(
            cfg.kind,
            cfg.strategy,
            cfg.gains[strategy_index(cfg.strategy)],
            cfg.rate_hz,
            cfg.v_max,
        );
        Ok(LoopCore {
            dt: 1.0 / cfg.rate_hz,
            gains: cfg.gains,
            stats: LoopStats::new(cfg.rate_hz, 10),
            metrics: MetricsAcc::new(cfg.kind),
            io,
            shared,
            kin,
            ctl,
            hold_pd: InnerPd::default(),
            state: State::Idle,
            fault: None,
            run: None,
            run_t: 0.0,
            approach: None,
            hold: (home, theta_home),
            safe_hold: theta_home,
            frame: None,
            last_fresh_tick: 0,
            prev_motor: None,
            rate: [0.0; 3],
            tick: 0,
            snapshot: LoopSnapshot::default(),
            telemetry_dropped: 0,
            events_dropped: 0,
            deferred_trash: [None, None, None, None],
            rt: os::RtSetup::default(),
            last_out: ControlOutput::default(),
            x_seed: home,
            limit_slack: [0.0; 3],
            rate_alpha: 1.0 - (-2.0 * std::f64::consts::PI * 50.0 / cfg.rate_hz).exp(),
            cfg,
        })
    }

    fn emit(&mut self, e: Event) {
        if self.shared.events.push(e).is_err() {
            self.events_dropped += 1;
        }
    }

    fn set_state(&mut self, s: State) {
        if s != self.state {
            self.state = s;
            let fault = if matches!(s, State::Fault | State::Estop) {
                self.fault
            } else {
                None
            };
            self.emit(Event::State { state: s, fault });
        }
    }

    /// Hands a heap object back to the non-real-time side instead of freeing it here.
    fn discard(&mut self, run: Box<LiveRun>) {
        let Err(run) = self.shared.trash.push(run) else {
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

    fn retry_trash(&mut self) {
        for k in 0..self.deferred_trash.len() {
            if let Some(run) = self.deferred_trash[k].take() {
                if let Err(run) = self.shared.trash.push(run) {
                    self.deferred_trash[k] = Some(run);
                    return;
                }
            }
        }
    }

    fn end_run(&mut self, outcome: RunOutcome) {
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

    /// Latches a fault or an e-stop: safe hold at the motors' position, the run ends.
    fn trip(&mut self, f: Fault) {
        if matches!(self.state, State::Fault | State::Estop) {
            if f == Fault::EStop && self.state == State::Fault {
                self.fault = Some(f);
                self.set_state(State::Estop);
            }
            return;
        }
        self.fault = Some(f);
        self.safe_hold = self.frame.map_or(self.hold.1, |fr| fr.motor);
        self.hold_pd = InnerPd::default();
        self.end_run(RunOutcome::Faulted);
        self.set_state(if f == Fault::EStop {
            State::Estop
        } else {
            State::Fault
        });
    }

    /// Holds at the current setpoint (after a stop, at the end of a run).
    fn hold_here(&mut self, x: [f64; 3], theta: [f64; 3]) {
        self.hold = (x, theta);
    }

    fn handle(&mut self, c: Command) -> bool {
        match c {
            Command::Start(run) => {
                if self.state != State::Idle {
                    self.emit(Event::Rejected(Rejection::NotIdle));
                    self.discard(run);
                } else if run.plan.joints.is_empty() || run.plan.kind != self.cfg.kind {
                    self.emit(Event::Rejected(Rejection::WrongRig));
                    self.discard(run);
                } else {
                    let to = run.plan.joints[0];
                    let from = self.hold.1;
                    let dist = (0..3).map(|k| (to[k] - from[k]).abs()).fold(0.0, f64::max);
                    self.approach = (dist > 0.2f64.to_radians()).then(|| Approach {
                        from,
                        to,
                        duration: (1.5 * dist / APPROACH_SPEED).max(1.0),
                        t: 0.0,
                    });
                    self.metrics = MetricsAcc::new(self.cfg.kind);
                    self.run_t = 0.0;
                    let id = run.id;
                    self.run = Some(run);
                    self.set_state(State::Running);
                    self.emit(Event::RunStarted { id });
                }
            }
            Command::Stop => match self.state {
                State::Running | State::Paused => {
                    self.hold_here(self.last_x_d(), self.last_out.theta_d);
                    self.end_run(RunOutcome::Stopped);
                    self.set_state(State::Idle);
                }
                _ => self.emit(Event::Rejected(Rejection::NotRunning)),
            },
            Command::Pause => match self.state {
                State::Running => {
                    self.hold_here(self.last_x_d(), self.last_out.theta_d);
                    self.set_state(State::Paused);
                }
                _ => self.emit(Event::Rejected(Rejection::NotRunning)),
            },
            Command::Resume => match self.state {
                State::Paused => self.set_state(State::Running),
                _ => self.emit(Event::Rejected(Rejection::NotPaused)),
            },
            Command::SetStrategy(s) => {
                if self.cfg.kind.strategies().contains(&s) {
                    self.ctl.set_strategy(s, self.gains[strategy_index(s)]);
                    self.emit(Event::Strategy(s));
                } else {
                    self.emit(Event::Rejected(Rejection::UnknownStrategy));
                }
            }
            Command::SetGains(s, g) => {
                if self.cfg.kind.strategies().contains(&s) {
                    self.gains[strategy_index(s)] = g;
                    if self.ctl.strategy() == s {
                        self.ctl.set_gains(g);
                    }
                    self.emit(Event::Gains(s));
                } else {
                    self.emit(Event::Rejected(Rejection::UnknownStrategy));
                }
            }
            Command::Reset => match self.state {
                State::Fault | State::Estop => {
                    self.shared.estop.store(false, Ordering::SeqCst);
                    if matches!(self.fault, Some(Fault::Plant(_))) {
                        // A simulation that broke down is re-homed; a real rig cannot be.
                        if self.io.recover().is_ok() {
                            self.frame = None;
                            self.prev_motor = None;
                            self.rate = [0.0; 3];
                        }
                    }
                    // Hold where the rig is, but inside its range: a joint beyond a limit may
                    // travel back (with the overshoot as slack) and no further.
                    let at = self
                        .frame
                        .map_or(self.safe_hold, |f| f.rocker.unwrap_or(f.motor));
                    let motor = self.frame.map_or(self.safe_hold, |f| f.motor);
                    let margin = 0.5f64.to_radians();
                    let mut theta = motor;
                    for k in 0..3 {
                        let (lo, hi) = self.cfg.limits.joint[k];
                        let beyond = (lo - at[k]).max(at[k] - hi).max(0.0);
                        self.limit_slack[k] = if beyond > 0.0 { beyond + margin } else { 0.0 };
                        theta[k] = motor[k].clamp(lo + margin, hi - margin);
                    }
                    let x = self.fk(theta);
                    self.hold_here(x, theta);
                    self.ctl.restart_from(theta);
                    self.fault = None;
                    self.last_fresh_tick = self.tick;
                    self.set_state(State::Idle);
                }
                _ => self.emit(Event::Rejected(Rejection::NotStopped)),
            },
            Command::Shutdown => return false,
        }
        true
    }

    fn last_x_d(&self) -> [f64; 3] {
        self.x_seed
    }

    /// Forward kinematics of joint angles with the nominal geometry (seeded from the last
    /// pose); the last pose if it fails.
    fn fk(&mut self, theta: [f64; 3]) -> [f64; 3] {
        let r = match &self.kin {
            Kinematics::Mapaman(g) => g.fk_crank(theta, self.x_seed).map(|r| r.0),
            Kinematics::Rrr3(g) => g.fk(theta, self.x_seed).map(|r| r.0),
        };
        r.unwrap_or(self.x_seed)
    }

    /// Checks a fresh frame: finite, plausible, within limits.
    fn check_frame(&mut self, f: &SensorFrame) -> Result<(), Fault> {
        let lim = self.cfg.limits;
        let groups: [(SensorKind, Option<[f64; 3]>); 3] = [
            (SensorKind::Motor, Some(f.motor)),
            (SensorKind::Rocker, f.rocker),
            (SensorKind::Strut, f.strut),
        ];
        for (sensor, v) in groups {
            if let Some(v) = v {
                if let Some(index) = v.iter().position(|x| !x.is_finite()) {
                    return Err(Fault::NonFinite { sensor, index });
                }
            }
        }
        if let Some(i) = f.imu {
            if let Some(index) = i.value.iter().position(|x| !x.is_finite()) {
                return Err(Fault::NonFinite {
                    sensor: SensorKind::Imu,
                    index,
                });
            }
        }
        if let Some(t) = f.tablet {
            if let Some(index) = t.value.iter().position(|x| !x.is_finite()) {
                return Err(Fault::NonFinite {
                    sensor: SensorKind::Tablet,
                    index,
                });
            }
        }
        if let Some(prev) = self.prev_motor {
            // Periods since the previous frame (more than one after an overrun).
            let elapsed = (self.tick - self.last_fresh_tick).max(1) as f64 * self.dt;
            for k in 0..3 {
                let jump = f.motor[k] - prev[k];
                if jump.abs() > lim.jump * elapsed / self.dt {
                    return Err(Fault::Implausible {
                        sensor: SensorKind::Motor,
                        joint: k,
                        jump,
                    });
                }
                // Rate from the motor encoder, low-passed at ≈ 50 Hz.
                self.rate[k] += self.rate_alpha * (jump / elapsed - self.rate[k]);
                if self.rate[k].abs() > lim.rate {
                    return Err(Fault::RateLimit {
                        joint: k,
                        rate: self.rate[k],
                        limit: lim.rate,
                    });
                }
            }
        }
        let link = f.rocker.unwrap_or(f.motor);
        for k in 0..3 {
            let (lo, hi) = lim.joint[k];
            if link[k] >= lo && link[k] <= hi {
                self.limit_slack[k] = 0.0;
            }
            let slack = self.limit_slack[k];
            if link[k] < lo - slack || link[k] > hi + slack {
                return Err(Fault::JointLimit {
                    joint: k,
                    angle: link[k],
                    lo,
                    hi,
                });
            }
        }
        Ok(())
    }

    /// One control period. `skipped` periods were missed before it (overrun). Returns false
    /// when the thread is to end. Does not allocate.
    pub fn tick(&mut self, skipped: u64) -> bool {
        if skipped > 0 {
            self.stats.overruns += skipped;
            self.tick += skipped;
            if let Err(f) = self.io.skipped(skipped.min(u64::from(u32::MAX)) as u32) {
                self.trip(f);
            }
            if self.state == State::Running && self.approach.is_none() {
                self.run_t += skipped as f64 * self.dt;
            }
        }
        self.retry_trash();
        for _ in 0..COMMANDS_PER_TICK {
            let Some(c) = self.shared.commands.pop() else {
                break;
            };
            if !self.handle(c) {
                let _ = self.io.command([0.0; 3], true);
                return false;
            }
        }
        if self.shared.estop.load(Ordering::SeqCst) && self.state != State::Estop {
            self.trip(Fault::EStop);
        }
        // Sensors.
        match self.io.poll() {
            Ok(Some(f)) => {
                if let Err(fault) = self.check_frame(&f) {
                    self.trip(fault);
                }
                self.prev_motor = Some(f.motor);
                self.frame = Some(f);
                self.last_fresh_tick = self.tick;
            }
            Ok(None) => {
                let silent = (self.tick - self.last_fresh_tick) as f64 * self.dt;
                if silent > self.cfg.limits.watchdog_s {
                    self.trip(Fault::Watchdog { ms: silent * 1e3 });
                }
            }
            Err(f) => self.trip(f),
        }
        let Some(frame) = self.frame else {
            // Nothing from the rig yet: ask it to hold.
            let _ = self.io.command([0.0; 3], true);
            self.tick += 1;
            return true;
        };
        // Setpoint.
        let mut finished = false;
        let (x_d, theta_d) = match self.state {
            State::Running => {
                if let Some(ap) = self.approach.as_mut() {
                    let tau = (ap.t / ap.duration).clamp(0.0, 1.0);
                    let s = tau * tau * (3.0 - 2.0 * tau);
                    let th = [0, 1, 2].map(|k| ap.from[k] + s * (ap.to[k] - ap.from[k]));
                    ap.t += self.dt;
                    if ap.t > ap.duration {
                        self.approach = None;
                    }
                    (self.fk(th), th)
                } else if let Some(run) = self.run.as_ref() {
                    let sp = run.plan.setpoint(self.run_t);
                    if self.run_t >= run.plan.traj.duration() {
                        finished = true;
                    }
                    sp
                } else {
                    self.hold
                }
            }
            _ => self.hold,
        };
        self.x_seed = x_d;
        // Control.
        let mut out = ControlOutput {
            theta_d,
            theta_cmd: self.safe_hold,
            ..ControlOutput::default()
        };
        let safe = matches!(self.state, State::Fault | State::Estop);
        if safe {
            out.u = self.safe_hold_volts(&frame);
        } else {
            match self.ctl.tick(x_d, theta_d, &frame) {
                Ok(o) => out = o,
                Err(e) => self.trip(Fault::Control(e)),
            }
            if out.u.iter().any(|v| !v.is_finite()) {
                self.trip(Fault::NonFiniteOutput);
                out.u = [0.0; 3];
            }
            let link = frame.rocker.unwrap_or(frame.motor);
            for k in 0..3 {
                let error = theta_d[k] - link[k];
                if error.abs() > self.cfg.limits.following {
                    self.trip(Fault::FollowingError {
                        joint: k,
                        error,
                        limit: self.cfg.limits.following,
                    });
                    break;
                }
            }
        }
        let hold = matches!(self.state, State::Fault | State::Estop);
        if hold && !safe {
            // Tripped in this tick: hold from now on.
            out.u = self.safe_hold_volts(&frame);
        }
        self.last_out = out;
        let truth = self.io.truth();
        if let Err(f) = self.io.command(out.u, hold) {
            self.trip(f);
        }
        // Metrics and the end of a run.
        let run_t = if self.run.is_some() && self.approach.is_none() {
            self.run_t
        } else {
            f64::NAN
        };
        if self.state == State::Running && self.approach.is_none() {
            if let Some(run) = self.run.as_ref() {
                if run.plan.traj.in_measure(self.run_t) {
                    let traj = &run.plan.traj;
                    // Delayed samples are stamped in rig time: map them onto the run's clock.
                    let offset = self.run_t - frame.t;
                    self.metrics
                        .add(x_d, &frame, &out, truth.as_ref(), |t| traj.at(t + offset));
                }
            }
            self.run_t += self.dt;
        }
        if finished {
            self.hold_here(x_d, theta_d);
            self.end_run(RunOutcome::Completed);
            self.set_state(State::Idle);
        }
        // Telemetry and status.
        let nan3 = [f64::NAN; 3];
        let sample = Telemetry {
            tick: self.tick,
            t_s: self.tick as f64 * self.dt,
            run_t_s: run_t,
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
            u: out.u,
        };
        if self.shared.telemetry.push(sample).is_err() {
            self.telemetry_dropped += 1;
        }
        if self.tick.is_multiple_of(PERCENTILES_EVERY) {
            self.snapshot = self.stats.snapshot();
        }
        if self.tick.is_multiple_of(STATUS_EVERY) {
            let st = self.status();
            let _ = self.shared.status.force_push(st);
        }
        self.tick += 1;
        true
    }

    /// The safe hold: the inner PD on the motor encoders at the position where the loop
    /// stopped; no voltage at all when the readings themselves are not finite.
    fn safe_hold_volts(&mut self, frame: &SensorFrame) -> [f64; 3] {
        if !frame.motor.iter().all(|v| v.is_finite()) {
            return [0.0; 3];
        }
        let e = [0, 1, 2].map(|k| self.safe_hold[k] - frame.motor[k]);
        let g = self.gains[strategy_index(self.ctl.strategy())];
        self.hold_pd.update(e, &g, self.dt, 1.0, self.cfg.v_max)
    }

    /// A status snapshot now.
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
                ticks: self.stats.ticks,
                overruns: self.stats.overruns,
                ..self.snapshot
            },
            rate_hz: self.cfg.rate_hz,
            telemetry_dropped: self.telemetry_dropped,
            events_dropped: self.events_dropped,
            rt: self.rt,
        }
    }
}

/// The non-real-time side of the queues: send commands, request an e-stop, drain telemetry,
/// events and status. Every method is non-blocking. Cheap to share behind an `Arc`.
pub struct Endpoint {
    shared: Arc<Shared>,
    latest: Mutex<Option<Status>>,
}

/// Capacity of the command queue.
pub const COMMAND_QUEUE: usize = 64;

impl Endpoint {
    /// Queues a command; gives it back when the queue is full.
    pub fn send(&self, c: Command) -> Result<(), Command> {
        self.shared.commands.push(c)
    }

    /// Requests an emergency stop: the loop latches it on its next tick, whatever the
    /// command queue holds.
    pub fn estop(&self) {
        self.shared.estop.store(true, Ordering::SeqCst);
    }

    /// Moves every telemetry sample waiting into `out`.
    pub fn drain_telemetry(&self, out: &mut Vec<Telemetry>) {
        while let Some(s) = self.shared.telemetry.pop() {
            out.push(s);
        }
    }

    /// Moves every event waiting into `out`, and frees what the loop is done with.
    pub fn drain_events(&self, out: &mut Vec<Event>) {
        while let Some(e) = self.shared.events.pop() {
            out.push(e);
        }
        // Heap objects the loop handed back are freed here, off the real-time thread.
        while self.shared.trash.pop().is_some() {}
    }

    /// The latest status.
    pub fn status(&self) -> Option<Status> {
        // A std Mutex: held for a copy, never across an await.
        let mut latest = self.latest.lock().unwrap_or_else(|e| e.into_inner());
        while let Some(s) = self.shared.status.pop() {
            *latest = Some(s);
        }
        *latest
    }
}

impl LoopCore {
    /// A loop core and its endpoint, without a thread: for tests that step it tick by tick,
    /// and for [`LiveHandle::spawn`].
    pub fn detached(cfg: LiveConfig, io: Box<dyn RigIo>) -> Result<(LoopCore, Endpoint), String> {
        let shared = Arc::new(Shared {
            commands: ArrayQueue::new(COMMAND_QUEUE),
            estop: AtomicBool::new(false),
            telemetry: ArrayQueue::new(cfg.telemetry_capacity.max(16)),
            events: ArrayQueue::new(1024),
            status: ArrayQueue::new(4),
            trash: ArrayQueue::new(64),
        });
        let core = LoopCore::new(cfg, io, shared.clone())?;
        let first = core.status();
        Ok((
            core,
            Endpoint {
                shared,
                latest: Mutex::new(Some(first)),
            },
        ))
    }

    /// The state now.
    pub fn state(&self) -> State {
        self.state
    }

    /// The last control output.
    pub fn last_output(&self) -> ControlOutput {
        self.last_out
    }
}

/// A running control thread and its endpoint (which it derefs to).
pub struct LiveHandle {
    endpoint: Endpoint,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    kind: RigKind,
    rate_hz: f64,
    plant: String,
}

impl std::ops::Deref for LiveHandle {
    type Target = Endpoint;
    fn deref(&self) -> &Endpoint {
        &self.endpoint
    }
}

impl LiveHandle {
    /// Starts the control thread on `io` (a named, dedicated OS thread that asks for real-time
    /// scheduling and runs without it). It starts `idle`, holding home.
    pub fn spawn(cfg: LiveConfig, io: Box<dyn RigIo>) -> Result<LiveHandle, String> {
        let kind = cfg.kind;
        let rate_hz = cfg.rate_hz;
        let plant = io.describe();
        let prio = cfg.rt_priority;
        let pin = cfg.rt_core;
        let (mut core, endpoint) = LoopCore::detached(cfg, io)?;
        let thread = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || {
                if prio > 0 {
                    core.rt = os::setup_realtime(prio, pin);
                }
                run_loop(&mut core);
            })
            .map_err(|e| format!("cannot start the control thread: {e}"))?;
        Ok(LiveHandle {
            endpoint,
            thread: Mutex::new(Some(thread)),
            kind,
            rate_hz,
            plant,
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

    /// Ends the control thread (the rig is told to hold) and waits for it.
    pub fn shutdown(&self) {
        let mut c = Command::Shutdown;
        for _ in 0..1000 {
            match self.endpoint.shared.commands.push(c) {
                Ok(()) => break,
                Err(back) => {
                    c = back;
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            }
        }
        let t = self.thread.lock().unwrap_or_else(|e| e.into_inner()).take();
        if let Some(t) = t {
            let _ = t.join();
        }
        while self.endpoint.shared.trash.pop().is_some() {}
    }
}

impl Drop for LiveHandle {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// The timing loop: absolute deadlines; on overrun skip ahead and count, never burst.
fn run_loop(core: &mut LoopCore) {
    let period = (1e9 / core.cfg.rate_hz).round() as u64;
    let mut next = os::now_ns() + period;
    let mut last_start: Option<u64> = None;
    loop {
        os::sleep_until(next);
        let start = os::now_ns();
        let missed = start.saturating_sub(next) / period;
        next += missed * period;
        if !core.tick(missed) {
            break;
        }
        let end = os::now_ns();
        core.stats
            .record(last_start.map(|l| start - l), end.saturating_sub(start));
        last_start = Some(start);
        next += period;
    }
}

#[cfg(test)]
mod tests;
