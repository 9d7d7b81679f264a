//! A simulated trial under the live rig's safety checks: every tick's frame and control output
//! go through the live loop's [`Checker`] (values, plausibility, rate, range, frozen-world
//! checks) and its following-error check, with the live limits ([`Limits::for_rig`]). A run
//! that would have tripped the live loop stops there with the typed fault: the tuner counts
//! such gains as infeasible.

use crate::live::safety::{Checker, Fault, Limits};
use crate::rig::{Kinematics, Plan};
use crate::trial::{run_once, Metrics, Sample, TrialError, TrialSpec};

/// How a guarded run ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Guarded {
    /// It ran to the end without a fault: the averaged metrics.
    Ok(Metrics),
    /// The live loop would have faulted: the first fault, where, and how far the trial got
    /// (`progress`, 0 to 1 over its runs), which tells a search which infeasible gains are
    /// nearer to feasible.
    Fault {
        /// The live loop's fault.
        fault: Fault,
        /// The run it happened in (0-based).
        run: u32,
        /// Its time in the run, s.
        t: f64,
        /// The share of the trial that ran before it.
        progress: f64,
    },
    /// The simulation itself failed (the mechanism left its workspace).
    Failed(TrialError),
}

impl std::fmt::Display for Guarded {
    /// The outcome as a sentence: `run 0 at t = 1.234 s: <the fault>` for a fault.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Guarded::Ok(_) => write!(f, "ran to the end"),
            Guarded::Fault { fault, run, t, .. } => write!(f, "run {run} at t = {t:.3} s: {fault}"),
            Guarded::Failed(e) => write!(f, "{e}"),
        }
    }
}

/// The live loop's checks of one tick.
struct Watch {
    checker: Checker,
    lim: Limits,
    kin: Kinematics,
    x_seed: [f64; 3],
}

impl Watch {
    fn new(spec: &TrialSpec) -> Watch {
        let lim = Limits::for_rig(spec.kind);
        Watch {
            checker: Checker::new(spec.kind, lim, 1.0 / spec.rate_hz, spec.params.drive.v_max),
            lim,
            kin: Kinematics::nominal(spec.kind),
            x_seed: [0.0; 3],
        }
    }

    fn check(&mut self, s: &Sample) -> Result<(), Fault> {
        let f = &s.frame;
        let fresh = self.checker.values(f)?;
        if fresh {
            self.checker.motion(f)?;
        }
        let link = f.rocker.unwrap_or(f.motor);
        for k in 0..3 {
            let error = s.out.theta_d[k] - link[k];
            if error.abs() > self.lim.following {
                return Err(Fault::FollowingError {
                    joint: k,
                    error,
                    limit: self.lim.following,
                });
            }
        }
        if fresh {
            self.x_seed = s.x_d;
            let x_motor = match &self.kin {
                Kinematics::Rrr3(g) => {
                    Some(g.fk(f.motor, self.x_seed).map_or(self.x_seed, |r| r.0))
                }
                Kinematics::Mapaman(_) => None,
            };
            self.checker
                .frozen(f, s.out.theta_d, s.out.u, s.out.x_fb, x_motor)?;
        }
        Ok(())
    }
}

/// Runs the trial's runs one after the other under the live checks (the caller parallelises
/// over trials); stops at the first fault.
pub fn run_guarded(spec: &TrialSpec, plan: &Plan) -> Guarded {
    let mut runs = Vec::with_capacity(spec.repeats as usize);
    for run in 0..spec.repeats {
        let mut watch = Watch::new(spec);
        let mut fault = None;
        let duration = plan.traj.duration().max(1e-9);
        let r = run_once(spec, plan, run, |s| match watch.check(s) {
            Ok(()) => true,
            Err(f) => {
                let done = (f64::from(run) + (s.t / duration).clamp(0.0, 1.0))
                    / f64::from(spec.repeats.max(1));
                fault = Some(Guarded::Fault {
                    fault: f,
                    run,
                    t: s.t,
                    progress: done,
                });
                false
            }
        });
        match (r, fault) {
            (Ok(m), _) => runs.push(m),
            (Err(TrialError::Cancelled), Some(faulted)) => return faulted,
            (Err(e), _) => return Guarded::Failed(e),
        }
    }
    Guarded::Ok(Metrics::mean(&runs))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::{RigKind, Strategy};
    use crate::strategy::Gains;

    fn spec(kind: RigKind, gains: Gains) -> TrialSpec {
        TrialSpec {
            kind,
            strategy: Strategy::Dual,
            gains,
            params: crate::params::PlantParams::for_rig(kind),
            rate_hz: 1000.0,
            repeats: 1,
            seed: 1,
        }
    }

    fn step(kind: RigKind) -> Plan {
        let (_, traj) = crate::experiment::build_spec(kind, "step").unwrap();
        crate::experiment::plan(kind, &traj).unwrap()
    }

    #[test]
    fn default_gains_pass_and_a_wild_outer_gain_faults() {
        for kind in RigKind::ALL {
            let plan = step(kind);
            let g = Gains::default_for(kind, Strategy::Dual);
            assert!(
                matches!(run_guarded(&spec(kind, g), &plan), Guarded::Ok(_)),
                "{kind:?}: {:?}",
                run_guarded(&spec(kind, g), &plan)
            );
            // A far too soft inner loop cannot follow the step: the live loop would trip (on
            // the following error, or on an encoder that stands still while commanded: a stall
            // or a frozen encoder).
            let mut soft = g;
            soft.kp = 1.0;
            soft.kd = 0.0;
            match run_guarded(&spec(kind, soft), &plan) {
                Guarded::Fault { fault, .. } => assert!(
                    matches!(
                        fault,
                        Fault::FollowingError { .. } | Fault::Stall { .. } | Fault::Frozen { .. }
                    ),
                    "{kind:?}: {fault}"
                ),
                other => panic!("{kind:?}: {other:?}"),
            }
        }
    }
}
