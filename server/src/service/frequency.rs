//! Frequency-response jobs (`POST /api/identify/frequency`): each runs on a thread of its own,
//! one at a time (a lock they queue on), on the twin of the console's rig with the strategy's
//! live gains; the job's state and document are in the store (`store/frequency.rs`), its
//! progress and cancel flag here while it is queued or running. What a job does is
//! `service::measure`'s.

use crate::doc::wire::identify::{FrequencyDoc, FrequencyJob, FrequencyRequest};
use crate::store::{Store, StoreError};
use crate::sync::lock;
use controller::frequency::excite::Design;
use controller::frequency::margins::Target;
use controller::trial::TrialSpec;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

/// Jobs queued or running at most; another is a 429 `busy`.
pub const MAX_ACTIVE: usize = 4;

struct Active {
    /// Per mille done.
    progress: Arc<AtomicU32>,
    cancel: Arc<AtomicBool>,
}

/// The jobs in flight.
#[derive(Default)]
pub struct FrequencyJobs {
    active: Arc<Mutex<BTreeMap<i64, Active>>>,
    /// Held by the job that runs: the others wait for it.
    one_at_a_time: Arc<Mutex<()>>,
}

/// Where a job runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum On {
    /// The twin, as fast as it goes.
    Sim,
    /// The live rig (simulated in process, or over UDP), in real time, as a live run.
    Rig,
}

/// What a job runs.
pub struct Work {
    /// Where.
    pub on: On,
    /// The twin's spec: strategy, gains, plant, rate, seed.
    pub spec: TrialSpec,
    /// The joint, from 1.
    pub joint: usize,
    /// The excitation.
    pub design: Design,
    /// The margin target.
    pub target: Target,
}

/// What a job does, given its progress (per mille) and cancel flag: (state, result, error) as
/// stored (`service::measure` makes it).
pub type Runner = Box<
    dyn FnOnce(&AtomicU32, &AtomicBool) -> (&'static str, Option<String>, Option<String>) + Send,
>;

/// Why a job cannot be queued.
#[derive(Debug, thiserror::Error)]
pub enum QueueError {
    /// Too many in flight.
    #[error("{MAX_ACTIVE} frequency responses are queued or running; wait for one to end")]
    Busy,
    /// The store refused it.
    #[error(transparent)]
    Store(#[from] StoreError),
}

impl FrequencyJobs {
    /// Queues `run` (stored as `request`) and starts its thread; the job's id.
    pub fn submit(
        &self,
        store: Arc<Store>,
        rig: &str,
        request: &FrequencyRequest,
        run: Runner,
    ) -> Result<i64, QueueError> {
        if lock(&self.active).len() >= MAX_ACTIVE {
            return Err(QueueError::Busy);
        }
        let text = serde_json::to_string(request).unwrap_or_default();
        let id = store.new_frequency(rig, &text)?;
        let (progress, cancel) = (
            Arc::new(AtomicU32::new(0)),
            Arc::new(AtomicBool::new(false)),
        );
        lock(&self.active).insert(
            id,
            Active {
                progress: progress.clone(),
                cancel: cancel.clone(),
            },
        );
        let (active, gate) = (self.active.clone(), self.one_at_a_time.clone());
        let _ = std::thread::Builder::new()
            .name("frequency".into())
            .spawn(move || {
                let _turn = lock(&gate);
                let (state, result, error) = if cancel.load(Ordering::Relaxed) {
                    ("cancelled", None, None)
                } else {
                    let _ = store.set_frequency(id, "running", None, None);
                    run(&progress, &cancel)
                };
                if let Err(e) = store.set_frequency(id, state, result.as_deref(), error.as_deref())
                {
                    tracing::warn!("frequency job {id} was not stored: {e}");
                }
                lock(&active).remove(&id);
            });
        Ok(id)
    }

    /// Asks a queued or running job to stop; false when it is not in flight.
    pub fn cancel(&self, id: i64) -> bool {
        lock(&self.active)
            .get(&id)
            .map(|a| a.cancel.store(true, Ordering::Relaxed))
            .is_some()
    }

    /// The job's document: the store's row with the progress of one in flight.
    pub fn doc(
        &self,
        store: &Store,
        rig: &str,
        id: i64,
    ) -> Result<Option<FrequencyJob>, StoreError> {
        let Some((state, _, result, error)) = store.frequency(id, rig)? else {
            return Ok(None);
        };
        let progress = lock(&self.active)
            .get(&id)
            .map(|a| f64::from(a.progress.load(Ordering::Relaxed)) / 1000.0)
            .unwrap_or(if state == "done" { 1.0 } else { 0.0 });
        let result: Option<FrequencyDoc> = result.and_then(|t| serde_json::from_str(&t).ok());
        Ok(Some(FrequencyJob {
            id,
            state,
            progress,
            result,
            error,
        }))
    }
}
