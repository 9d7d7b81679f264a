//! The trial queue: one worker thread (never the control thread) takes trials in order. A trial
//! `on: sim` runs faster than real time on fresh simulated plants, its repeats on all cores; a
//! trial `on: rig` runs in real time on the live rig, repeat after repeat, each starting with
//! the approach move home, queued behind any live run. Each finished repeat is committed to
//! the store at once (its metrics and its series), so a trial holds at most one series per
//! worker in memory and a crash keeps every finished repeat.

use crate::doc::channels;
use crate::doc::series::Series;
use crate::doc::wire::{Frame, TrialOn, TrialState};
use crate::service::console::HubMsg;
use crate::service::console::QueueFull;
use crate::service::job::Job;
use crate::service::state::AppState;
use controller::experiment::workers;
use controller::live::{Command, LiveRun, RunOutcome, State};
use controller::trial::{run_trial_recorded, Metrics, TrialError, TrialResult};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// How a trial ended without finishing.
enum End {
    /// A client cancelled it.
    Cancelled,
    /// The server is stopping.
    Stopped,
    /// It failed: why.
    Failed(String),
}

impl From<crate::store::StoreError> for End {
    fn from(e: crate::store::StoreError) -> End {
        End::Failed(e.to_string())
    }
}

/// Where a trial is: counts its committed repeats and tells the store and the clients.
struct Progress<'a> {
    state: &'a AppState,
    id: i64,
    done: u32,
    total: u32,
}

impl Progress<'_> {
    fn fraction(&self) -> f64 {
        f64::from(self.done) / f64::from(self.total.max(1))
    }

    /// Commits one finished repeat and tells the clients.
    fn commit(
        &mut self,
        ord: usize,
        strategy: &str,
        repeat: u32,
        m: &Metrics,
        series: &Series,
    ) -> Result<(), crate::store::StoreError> {
        let p = f64::from(self.done + 1) / f64::from(self.total.max(1));
        // String keys and numbers only: serialising cannot fail.
        let metrics =
            serde_json::to_string(&crate::doc::report::metrics_doc(m)).unwrap_or_default();
        self.state
            .store
            .commit_repeat(self.id, ord as u32, strategy, repeat, &metrics, series, p)?;
        self.done += 1;
        emit(self.state, self.id, TrialState::Running, p, self.done, None);
        Ok(())
    }
}

/// A `trial` frame to every client.
fn emit(state: &AppState, id: i64, ts: TrialState, p: f64, completed: u32, error: Option<&str>) {
    state.broadcast(Frame::Trial {
        id,
        state: ts,
        progress: p,
        error: error.map(str::to_string),
        completed_repeats: Some(completed),
    });
}

/// The worker thread's body.
pub fn worker(state: AppState, rx: std::sync::mpsc::Receiver<Job>) {
    for job in rx {
        if state.stopping.load(Ordering::Relaxed) {
            break;
        }
        let id = job.id;
        // A trial cancelled while queued is already `cancelled` in the store: skip it.
        match state.store.start(id) {
            Ok(true) => run_job(&state, &job),
            Ok(false) => {}
            Err(e) => tracing::error!("trial {id}: {e}"),
        }
        state.trials.finished(id);
    }
}

fn run_job(state: &AppState, job: &Job) {
    let id = job.id;
    emit(state, id, TrialState::Running, 0.0, 0, None);
    let mut progress = Progress {
        state,
        id,
        done: 0,
        total: job.exp.repeats * job.exp.strategies.len() as u32,
    };
    let r = match job.on {
        TrialOn::Sim => run_sim(job, &mut progress),
        TrialOn::Rig => run_rig(job, &mut progress),
    };
    let (done, p) = (progress.done, progress.fraction());
    let end = |st: TrialState, why: &str| {
        if let Err(e) = state.store.end(id, st, why) {
            tracing::error!("trial {id}: {e}");
        }
        emit(state, id, st, p, done, Some(why));
    };
    match r {
        Ok(results) => {
            let mut result = crate::doc::report::result(&job.exp, &results);
            result.on = Some(job.on);
            // The stored result is the type the API reads back (`TrialDoc::result`); string
            // keys and numbers only, so serialising cannot fail.
            let text = serde_json::to_string(&result).unwrap_or_default();
            match state.store.finish(id, &text) {
                Ok(()) => {
                    state.counters.trials_done.fetch_add(1, Ordering::Relaxed);
                    emit(state, id, TrialState::Done, 1.0, done, None);
                }
                Err(e) => tracing::error!("trial {id}: {e}"),
            }
        }
        Err(End::Cancelled) => end(
            TrialState::Cancelled,
            &format!("cancelled by a client; {done} finished repeats were kept"),
        ),
        // Stopped with the server: the same as a trial the server died under.
        Err(End::Stopped) => end(
            TrialState::Aborted,
            &format!("the server stopped during the trial; {done} finished repeats were kept"),
        ),
        Err(End::Failed(e)) => {
            state.counters.trials_failed.fetch_add(1, Ordering::Relaxed);
            end(TrialState::Failed, &e);
        }
    }
}

/// Why the job should stop now, if it should.
fn interrupted(state: &AppState, job: &Job) -> Option<End> {
    if state.stopping.load(Ordering::Relaxed) {
        Some(End::Stopped)
    } else if job.cancel.load(Ordering::Relaxed) {
        Some(End::Cancelled)
    } else {
        None
    }
}

type Results = Vec<(controller::rig::Strategy, TrialResult)>;

/// Threads for simulated trials: one fewer than the cores (at least one), so that the live
/// control loop and the server keep a core of their own while a trial runs.
fn sim_workers() -> usize {
    workers().saturating_sub(1).max(1)
}

fn every(job: &Job) -> u64 {
    (job.exp.rate_hz / job.sample_hz).round().max(1.0) as u64
}

fn run_sim(job: &Job, progress: &mut Progress<'_>) -> Result<Results, End> {
    let state = progress.state;
    let exp = &job.exp;
    let kind = exp.kind;
    let every = every(job);
    let mut results = Vec::new();
    for (ord, &(strategy, gains)) in exp.strategies.iter().enumerate() {
        let spec = exp.trial_spec(strategy, gains);
        let name = strategy.name();
        let result = run_trial_recorded(
            &spec,
            &exp.plan,
            sim_workers(),
            |_| (Series::new(kind), 0u64),
            |(series, n): &mut (Series, u64), s| {
                if n.is_multiple_of(every) {
                    series.push(kind, &channels::from_sample(s));
                }
                *n += 1;
                interrupted(state, job).is_none()
            },
            |r, m, (series, _)| {
                progress
                    .commit(ord, name, r, m, &series)
                    .map_err(|e| e.to_string())
            },
        )
        .map_err(|e| match e {
            TrialError::Cancelled => interrupted(state, job).unwrap_or(End::Cancelled),
            e => End::Failed(format!("{name}: {e}")),
        })?;
        results.push((strategy, result));
    }
    Ok(results)
}

fn run_rig(job: &Job, progress: &mut Progress<'_>) -> Result<Results, End> {
    let state = progress.state;
    let exp = &job.exp;
    let kind = exp.kind;
    let every = every(job);
    let (tx, rx) = std::sync::mpsc::channel();
    let (gains, strategy) = state.rig_setting();
    if !state.console.try_hold(tx) {
        return Err(End::Failed(
            "a frequency response holds the rig; queue the trial again when it ends".into(),
        ));
    }
    // The trial takes the rig: strategy and gain changes are refused (409) until it ends, and
    // then the operator's live gains and strategy come back, whatever the outcome.
    let _clear = ClearListener {
        state: state.clone(),
        gains,
        strategy,
    };
    let mut results = Vec::new();
    let t0 = Instant::now();
    for (ord, &(strategy, gains)) in exp.strategies.iter().enumerate() {
        let mut runs = Vec::new();
        for r in 0..exp.repeats {
            wait_idle(state, job)?;
            state
                .console
                .set_strategy_gains(strategy, gains)
                .map_err(full)?;
            send(state, Command::SetStrategy(strategy))?;
            let run_id = state.console.next_run_id();
            let run = LiveRun {
                id: run_id,
                plan: controller::rig::Plan::clone(&exp.plan),
                strategy: None,
            };
            state
                .console
                .start_trial_run(run, exp.plan.traj.name.clone())
                .map_err(full)?;
            let mut series = Series::new(kind);
            let mut n = 0u64;
            let limit = Duration::from_secs_f64(exp.plan.traj.duration() + 60.0);
            let started = Instant::now();
            let metrics = loop {
                if let Some(why) = interrupted(state, job) {
                    // Stop the run: it decelerates to standstill and holds there.
                    let _ = state.live.send(Command::Stop);
                    return Err(why);
                }
                match rx.recv_timeout(Duration::from_millis(200)) {
                    Ok(HubMsg::Sample(s)) => {
                        if s.run_t_s.is_finite() {
                            if n.is_multiple_of(every) {
                                series.push(kind, &s);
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
                            return Err(End::Failed(format!(
                                "{} run {} on the rig ended early: {}",
                                strategy.name(),
                                r + 1,
                                fault.unwrap_or_else(|| "stopped".into())
                            )));
                        }
                        break metrics.finish();
                    }
                    Ok(_) => {}
                    Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
                    Err(e) => return Err(End::Failed(format!("the rig trial lost its hub: {e}"))),
                }
                if started.elapsed() > limit {
                    return Err(End::Failed("a run on the rig did not end in time".into()));
                }
            };
            progress.commit(ord, strategy.name(), r, &metrics, &series)?;
            runs.push(metrics);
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
    Ok(results)
}

/// Gives the rig back when a rig trial ends: the live gains and strategy as they were.
struct ClearListener {
    state: AppState,
    gains: controller::strategy::GainSet,
    strategy: Option<controller::rig::Strategy>,
}

impl Drop for ClearListener {
    fn drop(&mut self) {
        self.state.console.release(self.gains, self.strategy);
    }
}

fn send(state: &AppState, c: Command) -> Result<(), End> {
    state.live.send(c).map_err(|_| full(QueueFull))
}

fn full(e: QueueFull) -> End {
    End::Failed(e.to_string())
}

/// Waits until the live rig is idle (a live run ahead of us finishes); fails on a fault.
fn wait_idle(state: &AppState, job: &Job) -> Result<(), End> {
    loop {
        if let Some(why) = interrupted(state, job) {
            return Err(why);
        }
        match state.live.status().map(|s| (s.state, s.fault)) {
            Some((State::Idle, _)) => return Ok(()),
            Some((State::Fault | State::Estop, f)) => {
                return Err(End::Failed(format!(
                    "the rig is stopped: {}",
                    f.map_or("reset it first".to_string(), |f| f.to_string())
                )))
            }
            _ => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}
