//! What crosses the control thread's boundary: the state, the commands in, the events,
//! status snapshots and telemetry out. All `Copy` or boxed by the sender, so the thread never
//! allocates to handle them.

use super::drive::DriveState;
use super::inject::InjectSpec;
use super::os;
use super::safety::Fault;
use super::stats::LoopSnapshot;
use crate::rig::{Plan, Strategy};
use crate::strategy::{GainSet, Gains};
use crate::trial::MetricsAcc;
use std::fmt;

/// The control thread's state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum State {
    /// No run: the drive disabled (brake applied) until a run enables it, or holding where a
    /// run ended.
    Idle,
    /// Following a trajectory (or the approach move to its start).
    Running,
    /// A run is paused: its clock decelerated to standstill, holding on the path.
    Paused,
    /// A fault tripped: the drive's quick stop then torque off (at once for a motor-encoder
    /// fault), latched until reset.
    Fault,
    /// Emergency stop: the drive's quick stop then torque off, latched until reset.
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

/// A run handed to the control thread.
#[derive(Debug, Clone)]
pub struct LiveRun {
    /// Caller's id, echoed in events.
    pub id: u64,
    /// The checked, planned trajectory.
    pub plan: Plan,
    /// The strategy to run it with (switched bumplessly as the run starts), or the active one.
    pub strategy: Option<Strategy>,
}

impl LiveRun {
    /// A run of `plan` under the active strategy.
    pub fn new(id: u64, plan: Plan) -> LiveRun {
        LiveRun {
            id,
            plan,
            strategy: None,
        }
    }
}

/// Inputs to the control thread: a closed set.
#[derive(Debug)]
pub enum Command {
    /// Start a run (idle only): an approach move to its start, then the trajectory.
    Start(Box<LiveRun>),
    /// Stop the run: decelerate along the path, then hold there.
    Stop,
    /// Pause the run.
    Pause,
    /// Resume a paused run.
    Resume,
    /// Switch strategy, bumplessly.
    SetStrategy(Strategy),
    /// Replace one strategy's gains (they act on the next tick if it is active).
    SetGains(Strategy, Gains),
    /// Replace every strategy's gains at once.
    SetAllGains(Box<GainSet>),
    /// Leave `fault` or `estop` (the drive stays disabled until a run enables it). Built by
    /// [`Endpoint::reset`](super::Endpoint::reset): `estop_seq` is the e-stop count of the
    /// status its sender acted on; a reset never clears an e-stop requested after that, and
    /// without it is refused while an e-stop is latched.
    Reset {
        /// E-stops the sender has seen (`estop_seq` of a status), if it says.
        estop_seq: Option<u64>,
    },
    /// Inject a fault into the rig's readings or link (rig seconds from now).
    Inject(InjectSpec),
    /// Clear every injected fault.
    ClearInjected,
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
    /// Gains and strategy do not change in `fault` or `estop`.
    Stopped,
    /// An e-stop was requested after the status the reset acted on, or the reset did not say
    /// which e-stops it saw while one is latched: it stands.
    EstopPending,
    /// The reset's `estop_seq` is more than the e-stops the console has counted.
    EstopSeqAhead,
    /// Limp gains (every stiffness zero) on a rig that is not the simulated plant.
    LimpGains,
    /// Gains change on a real rig only while no run moves it.
    GainsWhileRunning,
    /// The rig is still returning into range or waiting for a fresh frame after a reset.
    NotReady,
    /// This rig cannot take that fault injection (or the table of injections is full).
    Inject,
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
            Rejection::Stopped => "gains and strategy cannot change in fault or e-stop",
            Rejection::EstopPending => {
                "an e-stop was requested after the status this reset acted on (or the reset did \
                 not say which e-stops it saw: send the estop_seq of the status); it stands"
            }
            Rejection::EstopSeqAhead => {
                "the reset's estop_seq is more than the e-stops the console has counted"
            }
            Rejection::LimpGains => {
                "gains with every stiffness at zero leave a real rig's joints limp; refused"
            }
            Rejection::GainsWhileRunning => "a real rig's gains change only while no run moves it",
            Rejection::NotReady => {
                "the rig is returning into range or waiting for fresh sensor data after a reset"
            }
            Rejection::Inject => "this rig cannot take that fault injection now",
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
    /// A strategy's gains changed (the new values).
    Gains(Strategy, Gains),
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
    /// A start was refused (its id, and why).
    RunRefused {
        /// The run's id.
        id: u64,
        /// Why.
        why: Rejection,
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
    /// Whether the control thread is alive (false once it stopped for any reason).
    pub alive: bool,
    /// Sensor datagrams or frames rejected (malformed, foreign, stale).
    pub rejected: u64,
    /// The rig's drive state (CiA 402).
    pub drive: DriveState,
    /// Who closes the motor loop.
    pub drive_mode: super::io::DriveMode,
    /// E-stops latched so far (a reset names the count it saw).
    pub estop_seq: u64,
    /// The loop's delay to the rig, ticks: commands sent since the one the newest frame
    /// acknowledges (0 for the in-process plant).
    pub loop_delay_ticks: u32,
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
