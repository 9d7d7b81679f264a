//! The console's side of the live rig: the gains as last accepted, the strategy the operator
//! chose, the live run (its id and trajectory, the `POST /api/run`s waiting for its start) and
//! a rig trial's hold on the rig. A service with methods: the handlers, the hub and the trial
//! worker call them, and none reaches its fields.
//!
//! **Invariant:** the copy of the gains (and of the chosen strategy) changes only together
//! with the command that changes the control thread's: one lock across read, validate, send
//! and write, so concurrent changes cannot lose one another and a full command queue changes
//! nothing.

use crate::sync::lock;
use controller::live::{Command, LiveHandle, LiveRun, Rejection, RunOutcome, Telemetry};
use controller::rig::Strategy;
use controller::strategy::{GainSet, Gains};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};

/// Tells a `POST /api/run` whether the control thread started its run (`None`) or why not.
pub type RunWaiter = tokio::sync::oneshot::Sender<Option<Rejection>>;

/// The answer a `POST /api/run` waits for.
pub type RunAnswer = tokio::sync::oneshot::Receiver<Option<Rejection>>;

/// What a rig trial waits for from the hub (a stream of samples: by value, not boxed).
#[allow(clippy::large_enum_variant)]
pub enum HubMsg {
    /// A telemetry sample of the live rig.
    Sample(Telemetry),
    /// A run ended.
    Ended {
        /// Run id.
        id: u64,
        /// How.
        outcome: RunOutcome,
        /// Metrics so far.
        metrics: Box<controller::trial::MetricsAcc>,
        /// The fault, as a sentence.
        fault: Option<String>,
    },
}

/// The control thread's command queue is full: nothing was changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the control thread's command queue is full; try again")]
pub struct QueueFull;

impl From<QueueFull> for crate::error::ApiError {
    /// 429 `busy`: the client may try again.
    fn from(e: QueueFull) -> Self {
        crate::error::ApiError::busy(e)
    }
}

/// The run in progress on the live rig.
#[derive(Debug, Clone, Default)]
struct RunInfo {
    id: Option<u64>,
    trajectory: Option<String>,
    /// When it started (RFC 3339).
    started: Option<String>,
}

/// What the console knew of a run that ended: its trajectory and when it started.
#[derive(Debug, Clone, Default)]
pub struct EndedRun {
    /// Its trajectory's name.
    pub trajectory: Option<String>,
    /// When it started (RFC 3339).
    pub started: Option<String>,
}

/// The console's hold on the live rig.
pub struct Console {
    live: Arc<LiveHandle>,
    gains: Mutex<GainSet>,
    chosen: Mutex<Option<Strategy>>,
    run: Mutex<RunInfo>,
    next_run: AtomicU64,
    waiters: Mutex<HashMap<u64, (RunWaiter, String)>>,
    rig_trial: Mutex<Option<Sender<HubMsg>>>,
    /// Who latched the last e-stop (a name, or `anonymous`).
    estop_by: Mutex<Option<String>>,
}

impl Console {
    /// The console over `live`, whose gains are `gains`; run ids start at `first_run`.
    pub fn new(live: Arc<LiveHandle>, gains: GainSet, first_run: u64) -> Console {
        Console {
            live,
            gains: Mutex::new(gains),
            chosen: Mutex::new(None),
            run: Mutex::new(RunInfo::default()),
            next_run: AtomicU64::new(first_run),
            waiters: Mutex::new(HashMap::new()),
            rig_trial: Mutex::new(None),
            estop_by: Mutex::new(None),
        }
    }

    /// Latches the e-stop for `by` (a person's name, or `None`: anonymous).
    pub fn estop(&self, by: Option<&str>) {
        *lock(&self.estop_by) = Some(by.unwrap_or("anonymous").to_string());
        self.live.estop();
    }

    /// Who latched the last e-stop.
    pub fn estop_by(&self) -> Option<String> {
        lock(&self.estop_by).clone()
    }

    /// The gains of every strategy, as last accepted.
    pub fn gains(&self) -> GainSet {
        *lock(&self.gains)
    }

    /// Changes the gains: `next` makes the new set from the current one (its error changes
    /// nothing); the control thread gets the whole set as one command, and the copy changes
    /// only when it was sent.
    pub fn change_gains<E: From<QueueFull>>(
        &self,
        next: impl FnOnce(GainSet) -> Result<GainSet, E>,
    ) -> Result<GainSet, E> {
        let mut current = lock(&self.gains);
        let n = next(*current)?;
        self.live
            .send(Command::SetAllGains(Box::new(n)))
            .map_err(|_| QueueFull)?;
        *current = n;
        Ok(n)
    }

    /// Sets one strategy's gains (a rig trial's repeat).
    pub fn set_strategy_gains(&self, strategy: Strategy, gains: Gains) -> Result<(), QueueFull> {
        let mut current = lock(&self.gains);
        self.live
            .send(Command::SetGains(strategy, gains))
            .map_err(|_| QueueFull)?;
        current[strategy] = gains;
        Ok(())
    }

    /// The strategy the operator chose last (`PUT /api/strategy`, or a run's); `None` until
    /// one is chosen (the start-up strategy then).
    pub fn chosen_strategy(&self) -> Option<Strategy> {
        *lock(&self.chosen)
    }

    /// Switches the live strategy (bumplessly while running).
    pub fn choose_strategy(&self, strategy: Strategy) -> Result<(), QueueFull> {
        let mut chosen = lock(&self.chosen);
        self.live
            .send(Command::SetStrategy(strategy))
            .map_err(|_| QueueFull)?;
        *chosen = Some(strategy);
        Ok(())
    }

    /// A new live run id (ids continue after the last recorded run across restarts).
    pub fn next_run_id(&self) -> u64 {
        self.next_run.fetch_add(1, Ordering::Relaxed)
    }

    /// The trajectory of the run in progress.
    pub fn run_trajectory(&self) -> Option<String> {
        lock(&self.run).trajectory.clone()
    }

    /// Asks the control thread to start `run` (named `name`); the answer comes when the thread
    /// accepts or refuses it (see [`Console::run_started`]); a run that starts with a strategy
    /// of its own makes it the chosen one ([`Console::started_with`]).
    pub fn start(&self, run: LiveRun, name: String) -> Result<RunAnswer, QueueFull> {
        let id = run.id;
        let (tx, rx) = tokio::sync::oneshot::channel();
        lock(&self.waiters).insert(id, (tx, name));
        if self.live.send(Command::Start(Box::new(run))).is_err() {
            lock(&self.waiters).remove(&id);
            return Err(QueueFull);
        }
        Ok(rx)
    }

    /// The `POST /api/run` of run `id` stopped waiting.
    pub fn forget_start(&self, id: u64) {
        lock(&self.waiters).remove(&id);
    }

    /// A run started with `strategy`: it is the chosen strategy now.
    pub fn started_with(&self, strategy: Strategy) {
        *lock(&self.chosen) = Some(strategy);
    }

    /// The hub: the control thread started run `id`.
    pub fn run_started(&self, id: u64) {
        let waiter = lock(&self.waiters).remove(&id);
        let mut run = lock(&self.run);
        run.id = Some(id);
        run.started =
            Some(humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string());
        if let Some((w, name)) = waiter {
            run.trajectory = Some(name);
            let _ = w.send(None);
        }
    }

    /// The hub: the control thread refused run `id`.
    pub fn run_refused(&self, id: u64, why: Rejection) {
        if let Some((w, _)) = lock(&self.waiters).remove(&id) {
            let _ = w.send(Some(why));
        }
    }

    /// The hub: run `id` ended; what the console knew of it.
    pub fn run_ended(&self, id: u64) -> EndedRun {
        let mut run = lock(&self.run);
        if run.id != Some(id) {
            return EndedRun::default();
        }
        let ended = std::mem::take(&mut *run);
        EndedRun {
            trajectory: ended.trajectory,
            started: ended.started,
        }
    }

    /// A rig trial or a frequency response takes the rig: the hub sends `listener` its samples
    /// and run ends, and strategy and gain changes are refused until [`Console::release`];
    /// false (and nothing changes) when one holds it already.
    pub fn try_hold(&self, listener: Sender<HubMsg>) -> bool {
        let mut held = lock(&self.rig_trial);
        if held.is_some() {
            return false;
        }
        *held = Some(listener);
        true
    }

    /// Starts a rig trial's run (named after its trajectory).
    pub fn start_trial_run(&self, run: LiveRun, name: String) -> Result<(), QueueFull> {
        // Named before the start, so the status names it from its first tick; a start the
        // queue refused names nothing.
        let mut info = lock(&self.run);
        let before = info.trajectory.replace(name);
        if self.live.send(Command::Start(Box::new(run))).is_err() {
            info.trajectory = before;
            return Err(QueueFull);
        }
        Ok(())
    }

    /// Whether a rig trial holds the rig.
    pub fn held_by_trial(&self) -> bool {
        lock(&self.rig_trial).is_some()
    }

    /// The rig trial's listener, while one holds the rig.
    pub fn trial_listener(&self) -> Option<Sender<HubMsg>> {
        lock(&self.rig_trial).clone()
    }

    /// A rig trial gives the rig back: the gains and strategy as they were before it (best
    /// effort on a full queue: each command retried for up to a second).
    pub fn release(&self, gains: GainSet, strategy: Option<Strategy>) {
        let mut pending = vec![Command::SetAllGains(Box::new(gains))];
        if let Some(st) = strategy {
            pending.push(Command::SetStrategy(st));
        }
        for mut c in pending {
            for _ in 0..100 {
                match self.live.send(c) {
                    Ok(()) => break,
                    Err(back) => {
                        c = back;
                        std::thread::sleep(std::time::Duration::from_millis(10));
                    }
                }
            }
        }
        *lock(&self.gains) = gains;
        *lock(&self.rig_trial) = None;
    }
}
