//! The command handlers of [`LoopCore`]: one method per [`Command`], each a state-machine
//! transition or a refusal ([`Rejection`]) — never a partial change.

use super::core::{LoopCore, Ramp, RANGE_MARGIN, RETURN_SLACK};
use super::inject::InjectSpec;
use super::messages::{Command, Event, LiveRun, Rejection, RunOutcome, State};
use super::safety::Fault;
use crate::rig::Strategy;
use crate::sensors::SensorFrame;
use crate::strategy::Gains;
use crate::trial::MetricsAcc;
use std::sync::atomic::Ordering;

impl LoopCore {
    pub(super) fn handle(&mut self, c: Command) -> bool {
        match c {
            Command::Start(run) => self.start(run),
            Command::Stop => self.stop(),
            Command::Pause => match self.state {
                State::Running => {
                    self.hold = (self.x_seed, self.last_out.theta_d);
                    self.set_state(State::Paused);
                }
                _ => self.reject(Rejection::NotRunning),
            },
            Command::Resume => match self.state {
                State::Paused => self.set_state(State::Running),
                _ => self.reject(Rejection::NotPaused),
            },
            Command::SetStrategy(s) => self.set_strategy(s),
            Command::SetGains(s, g) => self.set_gains(s, g),
            Command::SetAllGains(set) => {
                if self.safe_state() {
                    self.reject(Rejection::Stopped);
                } else {
                    for &s in self.cfg.kind.strategies() {
                        self.gains[s] = set[s];
                        self.emit(Event::Gains(s, set[s]));
                    }
                    let s = self.ctl.strategy();
                    self.ctl.set_gains(self.gains[s]);
                }
                self.shelve(set);
            }
            Command::Reset { estops_seen } => self.reset(estops_seen),
            Command::Inject(spec) => self.inject(spec),
            Command::ClearInjected => self.io.clear_injected(),
            Command::Shutdown => return false,
        }
        true
    }

    fn start(&mut self, run: Box<LiveRun>) {
        let why = if self.state != State::Idle {
            Some(Rejection::NotIdle)
        } else if self.awaiting_fresh || self.recovery.is_some() {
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
        } else {
            if let Some(s) = run.strategy.filter(|s| *s != self.ctl.strategy()) {
                self.ctl.set_strategy(s, self.gains[s]);
                self.emit(Event::Strategy(s));
                self.status_due = true;
            }
            self.approach = Ramp::between(self.hold.1, run.plan.joints[0]);
            self.metrics = MetricsAcc::new(self.cfg.kind);
            self.run_t = 0.0;
            let id = run.id;
            self.run = Some(run);
            self.set_state(State::Running);
            self.emit(Event::RunStarted { id });
        }
    }

    fn stop(&mut self) {
        match self.state {
            State::Running | State::Paused => {
                self.hold = (self.x_seed, self.last_out.theta_d);
                self.end_run(RunOutcome::Stopped);
                self.set_state(State::Idle);
            }
            _ => self.reject(Rejection::NotRunning),
        }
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
        } else if self.cfg.kind.strategies().contains(&s) {
            self.gains[s] = g;
            if self.ctl.strategy() == s {
                self.ctl.set_gains(g);
            }
            self.emit(Event::Gains(s, g));
        } else {
            self.reject(Rejection::UnknownStrategy);
        }
    }

    /// Leaves `fault` or `estop` unless an e-stop was requested after the reset was issued;
    /// the loop then holds (0 V, the rig's own hold) until a fresh frame passes every check.
    fn reset(&mut self, estops_seen: u64) {
        if !self.safe_state() {
            self.reject(Rejection::NotStopped);
            return;
        }
        if self.shared.estop_requests.load(Ordering::SeqCst) > estops_seen {
            self.reject(Rejection::EstopPending);
            return;
        }
        if matches!(self.fault, Some(Fault::Plant(_))) {
            // A simulation that broke down is re-homed; a real rig cannot be.
            let _ = self.io.recover();
        }
        self.io.resync();
        self.checker.restart();
        self.frame = None;
        self.awaiting_fresh = true;
        self.recovery = None;
        self.fault = None;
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

    /// The first fresh frame after a reset passed every check: hold where the rig is, and ramp
    /// any joint outside its range back in (the following error is measured against the ramp).
    pub(super) fn resume_after_reset(&mut self, f: &SensorFrame) {
        self.awaiting_fresh = false;
        let at = f.rocker.unwrap_or(f.motor);
        let mut target = at;
        for k in 0..3 {
            let (lo, hi) = self.cfg.limits.joint[k];
            target[k] = at[k].clamp(lo + RANGE_MARGIN, hi - RANGE_MARGIN);
        }
        self.recovery = Ramp::between(at, target);
        // Seed the forward kinematics from where the rig is seen to be (the tablet), not from
        // the setpoint before the fault, which may be far away.
        if let Some(t) = f.tablet {
            self.x_seed = [t.value[0], t.value[1], 0.0];
        }
        let x = self.fk(at);
        self.hold = (x, if self.recovery.is_some() { at } else { target });
        self.x_seed = x;
        self.ctl.restart_from(f.motor);
    }

    fn inject(&mut self, spec: InjectSpec) {
        if self.io.inject(spec).is_err() {
            self.reject(Rejection::Inject);
        }
    }
}
