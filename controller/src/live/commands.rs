//! The command handlers of [`LoopCore`]: one method per [`Command`], each a state-machine
//! transition or a refusal ([`Rejection`]) — never a partial change.

use super::core::{AfterEnable, LoopCore, RANGE_MARGIN, RETURN_SLACK};
use super::inject::InjectSpec;
use super::messages::{Command, Event, LiveRun, Rejection, RunOutcome, State};
use super::motion::Ramp;
use super::safety::Fault;
use crate::rig::Strategy;
use crate::sensors::SensorFrame;
use crate::strategy::Gains;
use crate::trial::MetricsAcc;
use std::sync::atomic::Ordering;

/// Ticks a reset sends the drive its fault reset.
const FAULT_RESET_TICKS: u32 = 3;
/// Ticks after a reset during which the drive may still report the fault being reset (the
/// fault reset's round trip over the link, or a fault reaction still under way, which ignores it
/// until it ends): 500 ms at 1 kHz.
const FAULT_RESET_GRACE_TICKS: u32 = 500;

impl LoopCore {
    pub(super) fn handle(&mut self, c: Command) -> bool {
        match c {
            Command::Start(run) => self.start(run),
            Command::Stop => self.stop(),
            Command::Pause => match self.state {
                State::Running if !self.stopping => {
                    let speed = self.setpoint_speed();
                    self.clock.ramp_to(0.0, speed);
                    self.set_state(State::Paused);
                }
                _ => self.reject(Rejection::NotRunning),
            },
            Command::Resume => match self.state {
                State::Paused if !self.stopping => {
                    let speed = self.path_speed();
                    self.clock.ramp_to(1.0, speed);
                    self.set_state(State::Running);
                }
                _ => self.reject(Rejection::NotPaused),
            },
            Command::SetStrategy(s) => self.set_strategy(s),
            Command::SetGains(s, g) => self.set_gains(s, g),
            Command::SetAllGains(set) => {
                if self.safe_state() {
                    self.reject(Rejection::Stopped);
                } else if self.moving_a_real_rig() {
                    self.reject(Rejection::GainsWhileRunning);
                } else if !self.io.simulated()
                    && self.cfg.kind.strategies().iter().any(|&s| set[s].limp())
                {
                    self.reject(Rejection::LimpGains);
                } else {
                    // One event per strategy whose gains changed: a change of `dual.kpo` is
                    // one `gains` frame, not one per strategy.
                    for &s in self.cfg.kind.strategies() {
                        if self.gains[s] != set[s] {
                            self.gains[s] = set[s];
                            self.emit(Event::Gains(s, set[s]));
                        }
                    }
                    let s = self.ctl.strategy();
                    self.ctl.set_gains(self.gains[s]);
                }
                self.shelve(set);
            }
            Command::Reset { estop_seq } => self.reset(estop_seq),
            Command::Inject(spec) => self.inject(spec),
            Command::ClearInjected => self.io.clear_injected(),
            Command::Shutdown => return false,
        }
        true
    }

    fn start(&mut self, run: Box<LiveRun>) {
        let why = if self.state != State::Idle {
            Some(Rejection::NotIdle)
        } else if (self.awaiting_fresh && self.after_reset)
            || self.recovery.is_some()
            || self.enabling.is_some()
        {
            Some(Rejection::NotReady)
        } else if run.plan.joints.is_empty() || run.plan.kind != self.cfg.kind {
            Some(Rejection::WrongRig)
        } else if run
            .strategy
            .is_some_and(|s| !self.cfg.kind.strategies().contains(&s))
        {
            Some(Rejection::UnknownStrategy)
        } else {
            None
        };
        if let Some(why) = why {
            self.emit(Event::RunRefused { id: run.id, why });
            self.discard(run);
            return;
        }
        if let Some(s) = run.strategy.filter(|s| *s != self.ctl.strategy()) {
            self.ctl.set_strategy(s, self.gains[s]);
            self.emit(Event::Strategy(s));
            self.status_due = true;
        }
        if self.enabled {
            // Driving already (holding where a run ended): on from the commanded joints.
            self.approach = Ramp::between(self.hold.1, run.plan.joints[0]);
        } else {
            // Enable first; the approach starts from where the rig is then.
            self.approach = None;
            self.enabling = Some((self.tick, AfterEnable::Run));
        }
        self.metrics = MetricsAcc::new(self.cfg.kind);
        self.monitor.new_run();
        self.clock.restart();
        self.stopping = false;
        self.run_t = 0.0;
        let id = run.id;
        self.run = Some(run);
        self.set_state(State::Running);
        self.emit(Event::RunStarted { id });
    }

    /// Stops a run: it decelerates along its path and ends at standstill (at once if it stands
    /// already, or has not started moving).
    fn stop(&mut self) {
        match self.state {
            State::Running | State::Paused => {
                if self.enabling.is_some() || self.clock.stopped() {
                    self.enabling = None;
                    self.hold = (self.x_seed, self.last_out.theta_d);
                    self.end_run(RunOutcome::Stopped);
                    self.set_state(State::Idle);
                } else if !self.stopping {
                    let speed = self.setpoint_speed();
                    self.clock.ramp_to(0.0, speed);
                    self.stopping = true;
                }
            }
            _ => self.reject(Rejection::NotRunning),
        }
    }

    /// A run moves a rig that is not the simulated plant (whose gains change only between runs:
    /// a step in a gain is a step in the voltage).
    fn moving_a_real_rig(&self) -> bool {
        !self.io.simulated() && matches!(self.state, State::Running | State::Paused)
    }

    /// The setpoint's fastest joint speed now, rad/s.
    fn setpoint_speed(&self) -> f64 {
        self.speed
    }

    /// The path's fastest joint speed at full speed here, rad/s (what a resume accelerates to).
    fn path_speed(&self) -> f64 {
        let h = 0.005;
        if let Some(ap) = self.approach {
            let (mut a, mut b) = (ap, ap);
            let (p0, _) = a.step(0.0);
            b.t += h;
            let (p1, _) = b.step(0.0);
            return (0..3)
                .map(|k| ((p1[k] - p0[k]) / h).abs())
                .fold(0.0, f64::max);
        }
        let Some(run) = self.run.as_ref() else {
            return 0.0;
        };
        let (_, a) = run.plan.setpoint(self.run_t);
        let (_, b) = run.plan.setpoint(self.run_t + h);
        (0..3)
            .map(|k| ((b[k] - a[k]) / h).abs())
            .fold(0.0, f64::max)
    }

    fn set_strategy(&mut self, s: Strategy) {
        if self.safe_state() {
            self.reject(Rejection::Stopped);
        } else if self.cfg.kind.strategies().contains(&s) {
            self.ctl.set_strategy(s, self.gains[s]);
            self.emit(Event::Strategy(s));
            // The status of this tick says so too: one a status period old, read after the
            // event, would contradict it.
            self.status_due = true;
        } else {
            self.reject(Rejection::UnknownStrategy);
        }
    }

    fn set_gains(&mut self, s: Strategy, g: Gains) {
        if self.safe_state() {
            self.reject(Rejection::Stopped);
        } else if !self.cfg.kind.strategies().contains(&s) {
            self.reject(Rejection::UnknownStrategy);
        } else if g.limp() && !self.io.simulated() {
            self.reject(Rejection::LimpGains);
        } else if self.moving_a_real_rig() {
            self.reject(Rejection::GainsWhileRunning);
        } else {
            self.gains[s] = g;
            if self.ctl.strategy() == s {
                self.ctl.set_gains(g);
            }
            self.emit(Event::Gains(s, g));
        }
    }

    /// Leaves `fault` or `estop` unless an e-stop was requested after the status the reset
    /// acted on (`estop_seq`; without one, refused while an e-stop is latched). The drive gets a
    /// fault reset and stays disabled; the loop waits for a fresh frame that passes every check.
    fn reset(&mut self, estop_seq: Option<u64>) {
        if !self.safe_state() {
            self.reject(Rejection::NotStopped);
            return;
        }
        let requests = self.shared.estop_requests.load(Ordering::SeqCst);
        let why = match estop_seq {
            Some(n) if n > self.estops_seen => Some(Rejection::EstopSeqAhead),
            Some(n) if requests > n => Some(Rejection::EstopPending),
            None if self.state == State::Estop || requests > self.estops_seen => {
                Some(Rejection::EstopPending)
            }
            _ => None,
        };
        if let Some(why) = why {
            self.reject(why);
            return;
        }
        if matches!(self.fault, Some(Fault::Plant(_))) {
            // A simulation that broke down is re-homed; a real rig cannot be.
            let _ = self.io.recover();
        }
        self.io.resync();
        self.checker.restart();
        self.monitor.restart();
        self.frame = None;
        self.awaiting_fresh = true;
        self.after_reset = true;
        self.recovery = None;
        self.enabled = false;
        self.enabling = None;
        self.fault = None;
        self.fault_reset = FAULT_RESET_TICKS;
        self.fault_reset_grace = FAULT_RESET_GRACE_TICKS;
        self.last_fresh_poll = self.polls;
        self.set_state(State::Idle);
    }

    /// After a reset, before the range check of the first fresh frame: a joint beyond its range
    /// may travel back (with its overshoot as slack) and no further.
    pub(super) fn allow_return_into_range(&mut self, f: &SensorFrame) {
        let link = f.rocker.unwrap_or(f.motor);
        for k in 0..3 {
            let (lo, hi) = self.cfg.limits.joint[k];
            let beyond = (lo - link[k]).max(link[k] - hi).max(0.0);
            self.checker.slack[k] = if beyond > 0.0 {
                beyond + RETURN_SLACK
            } else {
                0.0
            };
        }
    }

    /// The first fresh frame (after start or a reset) passed every check: the hold is where the
    /// rig is. After a reset, a joint outside its range is brought back in: the drive is
    /// enabled and the joint ramps back (the following error is measured against the ramp).
    pub(super) fn first_fresh_frame(&mut self, f: &SensorFrame) {
        self.awaiting_fresh = false;
        let at = f.rocker.unwrap_or(f.motor);
        let mut target = at;
        for k in 0..3 {
            let (lo, hi) = self.cfg.limits.joint[k];
            target[k] = at[k].clamp(lo + RANGE_MARGIN, hi - RANGE_MARGIN);
        }
        // Seed the forward kinematics from where the rig is seen to be (the tablet), not from
        // the setpoint before the fault, which may be far away.
        if let Some(t) = f.tablet {
            self.x_seed = [t.value[0], t.value[1], 0.0];
        }
        let x = self.fk(f.motor);
        self.hold = (x, f.motor);
        self.x_seed = x;
        if self.after_reset && Ramp::between(at, target).is_some() {
            self.enabling = Some((self.tick, AfterEnable::Recover(target)));
        }
        self.after_reset = false;
        self.ctl.restart_from(f.motor);
    }

    fn inject(&mut self, spec: InjectSpec) {
        if self.io.inject(spec).is_err() {
            self.reject(Rejection::Inject);
        }
    }
}
