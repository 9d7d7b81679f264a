//! The frequency-response jobs' work (`service::frequency` queues it): on the twin, or on the
//! live rig as a live run. Apart from the queue so that the queue, which the shared state
//! holds, knows nothing of the state.

use crate::service::console::HubMsg;
use crate::service::frequency::{On, Runner, Work};
use crate::service::state::AppState;
use controller::frequency::estimate::Record;
use controller::frequency::excite::Excitation;
use controller::frequency::{measure_sim, FrequencyError, Measurement};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::time::Duration;

/// The job of `w` on `state`'s console.
pub fn job(state: AppState, w: Work) -> Runner {
    Box::new(move |progress, cancel| run(&state, &w, progress, cancel))
}

/// Runs one job: (state, result, error) as stored.
fn run(
    state: &AppState,
    w: &Work,
    progress: &AtomicU32,
    cancel: &AtomicBool,
) -> (&'static str, Option<String>, Option<String>) {
    let outcome = match w.on {
        On::Sim => measure_sim(&w.spec, w.joint, w.design, w.target, |share| {
            progress.store((share * 1000.0) as u32, Ordering::Relaxed);
            !cancel.load(Ordering::Relaxed)
        })
        .map_err(|e| match e {
            FrequencyError::Trial(controller::trial::TrialError::Cancelled) => None,
            e => Some(e.to_string()),
        }),
        On::Rig => on_rig(state, w, progress, cancel),
    };
    match outcome {
        Ok(m) => {
            let on = if w.on == On::Sim { "sim" } else { "rig" };
            let doc = crate::doc::frequency::doc(&m, on);
            ("done", serde_json::to_string(&doc).ok(), None)
        }
        Err(None) => ("cancelled", None, None),
        Err(Some(e)) => ("failed", None, Some(e)),
    }
}

/// Gives the rig back when a measurement on it ends, whatever the outcome: the live gains and
/// strategy as they were.
struct GiveBack<'a> {
    state: &'a AppState,
    gains: controller::strategy::GainSet,
    strategy: Option<controller::rig::Strategy>,
}

impl Drop for GiveBack<'_> {
    fn drop(&mut self) {
        self.state.console.release(self.gains, self.strategy);
    }
}

/// The excitation as a live run on the rig (it takes the rig as a rig trial does: its run
/// starts with an approach, and the live loop's checks stay in charge; a cancel stops it), its
/// telemetry gathered by trajectory time and analysed as the twin's. `Err(None)`: cancelled.
fn on_rig(
    state: &AppState,
    w: &Work,
    progress: &AtomicU32,
    cancel: &AtomicBool,
) -> Result<Measurement, Option<String>> {
    use controller::live::{Command, LiveRun, RunOutcome, State};
    use controller::rig::Kinematics;
    let kind = w.spec.kind;
    let e = Excitation::new(w.design).map_err(|e| Some(e.to_string()))?;
    let plan = controller::frequency::plan(kind, w.joint, &e).map_err(|e| Some(e.to_string()))?;
    let kin = Kinematics::nominal(kind);
    let j = w.joint - 1;
    let theta0 = kin.ik(kin.home()).map_err(|e| Some(e.to_string()))?[j];
    let (tx, rx) = std::sync::mpsc::channel();
    // Until the rig is idle: a live run ahead of us finishes first.
    let t0 = std::time::Instant::now();
    loop {
        if cancel.load(Ordering::Relaxed) {
            return Err(None);
        }
        match state.live.status().map(|s| (s.state, s.fault)) {
            Some((State::Idle, _)) => break,
            Some((State::Fault | State::Estop, f)) => {
                return Err(Some(format!(
                    "the rig is stopped: {}",
                    f.map_or("reset it first".to_string(), |f| f.to_string())
                )))
            }
            _ if t0.elapsed() > Duration::from_secs(600) => {
                return Err(Some("the rig did not become idle in 10 minutes".into()))
            }
            _ => std::thread::sleep(Duration::from_millis(50)),
        }
    }
    let (gains, strategy) = state.rig_setting();
    if !state.console.try_hold(tx) {
        return Err(Some(
            "a rig trial holds the rig; try again when it ends".into(),
        ));
    }
    let before = GiveBack {
        state,
        gains,
        strategy,
    };
    let full = |_| Some("the control thread's command queue is full".to_string());
    state
        .console
        .set_strategy_gains(w.spec.strategy, w.spec.gains)
        .map_err(full)?;
    state
        .live
        .send(Command::SetStrategy(w.spec.strategy))
        .map_err(|_| Some("the control thread's command queue is full".to_string()))?;
    let run_id = state.console.next_run_id();
    let name = plan.traj.name.clone();
    let run = LiveRun {
        id: run_id,
        plan,
        strategy: None,
    };
    state.console.start_trial_run(run, name).map_err(full)?;
    let n = e.samples.len();
    let (mut r, mut u, mut motor, mut link) = (
        vec![f64::NAN; n],
        vec![f64::NAN; n],
        vec![f64::NAN; n],
        vec![f64::NAN; n],
    );
    let dt = w.design.dt;
    let limit = Duration::from_secs_f64(e.duration_s() + 60.0);
    let started = std::time::Instant::now();
    loop {
        if cancel.load(Ordering::Relaxed) || state.stopping.load(Ordering::Relaxed) {
            let _ = state.live.send(Command::Stop);
            return Err(None);
        }
        match rx.recv_timeout(Duration::from_millis(200)) {
            Ok(HubMsg::Sample(t)) if t.run_t_s.is_finite() && t.run_t_s >= 0.0 => {
                let k = (t.run_t_s / dt).round() as usize;
                if k < n {
                    r[k] = t.theta_d[j] - theta0;
                    u[k] = t.u[j];
                    motor[k] = t.motor[j];
                    link[k] = link_of(&kin, &t, j);
                    if k.is_multiple_of(1000) {
                        progress.store((1000 * k / n) as u32, Ordering::Relaxed);
                    }
                }
            }
            Ok(HubMsg::Ended {
                id, outcome, fault, ..
            }) if id == run_id => {
                if outcome != RunOutcome::Completed {
                    return Err(Some(format!(
                        "the excitation's run on the rig ended early: {}",
                        fault.unwrap_or_else(|| "stopped".into())
                    )));
                }
                break;
            }
            Ok(_) | Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(e) => return Err(Some(format!("the measurement lost its hub: {e}"))),
        }
        if started.elapsed() > limit {
            let _ = state.live.send(Command::Stop);
            return Err(Some("the excitation's run did not end in time".into()));
        }
    }
    drop(before);
    // A sample the hub dropped is the one before it (a gap of a tick or two).
    use controller::frequency::estimate::held;
    let (r, u, motor) = (held(&r), held(&u), held(&motor));
    let rec = Record {
        r: &r,
        u: &u,
        motor: &motor,
        link: &link,
    };
    controller::frequency::analyse(
        kind,
        w.spec.strategy,
        &w.spec.gains,
        w.joint,
        &e,
        &rec,
        w.target,
    )
    .map_err(|e| Some(e.to_string()))
}

/// The joint's link-side angle of a telemetry sample: the rocker, or the joint of the tablet's
/// point (NaN without a reading).
fn link_of(kin: &controller::rig::Kinematics, t: &controller::live::Telemetry, j: usize) -> f64 {
    match kin {
        controller::rig::Kinematics::Mapaman(_) => t.rocker[j],
        controller::rig::Kinematics::Rrr3(g) => g
            .ik([t.tablet[0], t.tablet[1], 0.0])
            .map_or(f64::NAN, |q| q[j]),
    }
}
