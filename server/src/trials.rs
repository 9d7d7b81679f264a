//! The trial queue: one worker thread (never the control thread) takes trials in order. A trial
//! `on: sim` runs faster than real time on fresh simulated plants, its repeats on all cores; a
//! trial `on: rig` runs in real time on the live rig, repeat after repeat, each starting with
//! the approach move home, queued behind any live run. Both store their request, progress,
//! metrics and sample series.

use crate::channels;
use crate::experiment::{workers, Experiment};
use crate::state::{lock, AppState, HubMsg};
use crate::wire::{Frame, TrialState};
use controller::live::{Command, LiveRun, RunOutcome, State};
use controller::trial::{run_trial_recorded, Metrics, TrialResult};
use serde_json::json;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Where a trial runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum On {
    /// Fresh simulated plants, faster than real time.
    Sim,
    /// The live rig, in real time.
    Rig,
}

/// A queued trial.
pub struct Job {
    /// Its id in the store.
    pub id: i64,
    /// The validated experiment.
    pub exp: Experiment,
    /// Where.
    pub on: On,
    /// Sample-series rate, Hz (every n-th control tick is stored).
    pub sample_hz: f64,
}

fn set_progress(state: &AppState, id: i64, run_state: &str, p: f64) {
    let _ = state.store.set_state(id, run_state, p);
    if let Some(ts) = TrialState::from_name(run_state) {
        state.broadcast(Frame::trial(id, ts, p, None));
    }
}

/// The worker thread's body.
pub fn worker(state: AppState, rx: std::sync::mpsc::Receiver<Job>) {
    for job in rx {
        if state.stopping.load(Ordering::Relaxed) {
            break;
        }
        let id = job.id;
        set_progress(&state, id, "running", 0.0);
        let r = match job.on {
            On::Sim => run_sim(&state, &job),
            On::Rig => run_rig(&state, &job),
        };
        match r {
            Ok((results, samples)) => {
                for (strategy, repeat, csv) in &samples {
                    if let Err(e) = state.store.insert_samples(id, strategy, *repeat, csv) {
                        tracing::error!("trial {id}: {e}");
                    }
                }
                let mut doc = crate::report::json(&job.exp, &results);
                doc["on"] = json!(if job.on == On::Sim { "sim" } else { "rig" });
                match state.store.finish(id, &doc.to_string()) {
                    Ok(()) => {
                        state.counters.trials_done.fetch_add(1, Ordering::Relaxed);
                        state.broadcast(Frame::trial(id, TrialState::Done, 1.0, None));
                    }
                    Err(e) => tracing::error!("trial {id}: {e}"),
                }
            }
            Err(_) if state.stopping.load(Ordering::Relaxed) => {
                // Stopped with the server: the same as a trial the server died under.
                let _ = state.store.set_state(id, "aborted", 0.0);
            }
            Err(e) => {
                let _ = state.store.fail(id, &e);
                state.counters.trials_failed.fetch_add(1, Ordering::Relaxed);
                let p = state
                    .store
                    .trial(id)
                    .ok()
                    .flatten()
                    .map_or(0.0, |r| r.progress);
                state.broadcast(Frame::trial(id, TrialState::Failed, p, Some(e)));
            }
        }
        state.trials_pending.fetch_sub(1, Ordering::Relaxed);
    }
}

type Outcome = (
    Vec<(controller::rig::Strategy, TrialResult)>,
    Vec<(String, u32, String)>,
);

/// Threads for simulated trials: one fewer than the cores (at least one), so that the live
/// control loop and the server keep a core of their own while a trial runs.
fn sim_workers() -> usize {
    workers().saturating_sub(1).max(1)
}

fn every(job: &Job) -> u64 {
    (job.exp.rate_hz / job.sample_hz).round().max(1.0) as u64
}

fn run_sim(state: &AppState, job: &Job) -> Result<Outcome, String> {
    let exp = &job.exp;
    let kind = exp.kind;
    let every = every(job);
    let total = (exp.repeats * exp.strategies.len() as u32) as f64;
    let mut results = Vec::new();
    let mut samples = Vec::new();
    for (i, &(strategy, gains)) in exp.strategies.iter().enumerate() {
        let spec = exp.trial_spec(strategy, gains);
        let name = strategy.name();
        let base = (i as u32 * exp.repeats) as f64;
        let (result, recs) = run_trial_recorded(
            &spec,
            &exp.plan,
            sim_workers(),
            |done, _| set_progress(state, job.id, "running", (base + f64::from(done)) / total),
            |r| (r, 0u64, String::new()),
            |(r, n, buf): &mut (u32, u64, String), s| {
                if n.is_multiple_of(every) {
                    channels::csv_row(buf, kind, name, *r, &channels::from_sample(s));
                }
                *n += 1;
                !state.stopping.load(Ordering::Relaxed)
            },
        )
        .map_err(|e| format!("{name}: {e}"))?;
        for (r, _, csv) in recs {
            samples.push((name.to_string(), r, csv));
        }
        results.push((strategy, result));
    }
    Ok((results, samples))
}

fn run_rig(state: &AppState, job: &Job) -> Result<Outcome, String> {
    let exp = &job.exp;
    let kind = exp.kind;
    let every = every(job);
    let total = (exp.repeats * exp.strategies.len() as u32) as f64;
    let (tx, rx) = std::sync::mpsc::channel();
    *lock(&state.rig_trial) = Some(tx);
    // The trial takes the rig: strategy and gain changes are refused (409) until it ends, and
    // then the operator's live gains and strategy come back, whatever the outcome.
    let _clear = ClearListener {
        state: state.clone(),
        gains: *lock(&state.gains),
        strategy: lock(&state.live_strategy).or_else(|| state.live.status().map(|s| s.strategy)),
    };
    let mut results = Vec::new();
    let mut samples = Vec::new();
    let t0 = Instant::now();
    for (i, &(strategy, gains)) in exp.strategies.iter().enumerate() {
        let mut runs = Vec::new();
        for r in 0..exp.repeats {
            wait_idle(state)?;
            lock(&state.gains)[strategy] = gains;
            send(state, Command::SetGains(strategy, gains))?;
            send(state, Command::SetStrategy(strategy))?;
            let run_id = state.next_run.fetch_add(1, Ordering::Relaxed);
            {
                let mut run = lock(&state.run);
                run.trajectory = Some(exp.plan.traj.name.clone());
            }
            send(
                state,
                Command::Start(Box::new(LiveRun {
                    id: run_id,
                    plan: exp.plan.clone(),
                    strategy: None,
                })),
            )?;
            let mut csv = String::new();
            let mut n = 0u64;
            let limit = Duration::from_secs_f64(exp.plan.traj.duration() + 60.0);
            let started = Instant::now();
            let metrics = loop {
                if state.stopping.load(Ordering::Relaxed) {
                    return Err("the server stopped during the trial".into());
                }
                match rx.recv_timeout(Duration::from_millis(200)) {
                    Ok(HubMsg::Sample(s)) => {
                        if s.run_t_s.is_finite() {
                            if n.is_multiple_of(every) {
                                channels::csv_row(&mut csv, kind, strategy.name(), r, &s);
                            }
                            n += 1;
                        }
                    }
                    Ok(HubMsg::Ended {
                        id,
                        outcome,
                        metrics,
                        fault,
                    }) if id == run_id => {
                        if outcome != RunOutcome::Completed {
                            return Err(format!(
                                "{} run {} on the rig ended early: {}",
                                strategy.name(),
                                r + 1,
                                fault.unwrap_or_else(|| "stopped".into())
                            ));
                        }
                        break metrics.finish();
                    }
                    Ok(_) => {}
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                    Err(e) => return Err(format!("the rig trial lost its hub: {e}")),
                }
                if started.elapsed() > limit {
                    return Err("a run on the rig did not end in time".into());
                }
            };
            runs.push(metrics);
            samples.push((strategy.name().to_string(), r, csv));
            let done = (i as u32 * exp.repeats + r + 1) as f64;
            set_progress(state, job.id, "running", done / total);
        }
        results.push((
            strategy,
            TrialResult {
                metrics: Metrics::mean(&runs),
                runs,
                simulated_s: exp.plan.traj.duration() * f64::from(exp.repeats),
                wall_s: t0.elapsed().as_secs_f64(),
            },
        ));
    }
    Ok((results, samples))
}

/// Gives the rig back when a rig trial ends: the live gains and strategy as they were.
struct ClearListener {
    state: AppState,
    gains: controller::strategy::GainSet,
    strategy: Option<controller::rig::Strategy>,
}

impl Drop for ClearListener {
    fn drop(&mut self) {
        let s = &self.state;
        // Best effort on a full queue: retried for up to a second.
        let mut pending = vec![Command::SetAllGains(Box::new(self.gains))];
        if let Some(st) = self.strategy {
            pending.push(Command::SetStrategy(st));
        }
        for c in pending {
            let mut c = c;
            for _ in 0..100 {
                match s.live.send(c) {
                    Ok(()) => break,
                    Err(back) => {
                        c = back;
                        std::thread::sleep(Duration::from_millis(10));
                    }
                }
            }
        }
        *lock(&s.gains) = self.gains;
        *lock(&s.rig_trial) = None;
    }
}

fn send(state: &AppState, c: Command) -> Result<(), String> {
    state
        .live
        .send(c)
        .map_err(|_| "the control thread's command queue is full".to_string())
}

/// Waits until the live rig is idle (a live run ahead of us finishes); fails on a fault.
fn wait_idle(state: &AppState) -> Result<(), String> {
    loop {
        if state.stopping.load(Ordering::Relaxed) {
            return Err("the server stopped during the trial".into());
        }
        match state.live.status().map(|s| (s.state, s.fault)) {
            Some((State::Idle, _)) => return Ok(()),
            Some((State::Fault | State::Estop, f)) => {
                return Err(format!(
                    "the rig is stopped: {}",
                    f.map_or("reset it first".to_string(), |f| f.to_string())
                ))
            }
            _ => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}
