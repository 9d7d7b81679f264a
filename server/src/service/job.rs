//! A queued trial, as the handlers hand it to the trial worker (the validated experiment,
//! where it runs, its cancel flag), and the queue between them ([`TrialQueue`]). Its own module
//! so that the shared state can hold the queue without knowing the worker
//! (`state` → `job` ← `trials` → `state`).

use crate::doc::wire::TrialOn;
use crate::sync::lock;
use controller::experiment::Experiment;
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc::Sender;
use std::sync::{Arc, Mutex};

/// A queued trial.
pub struct Job {
    /// Its id in the store.
    pub id: i64,
    /// The validated experiment.
    pub exp: Experiment,
    /// Where.
    pub on: TrialOn,
    /// Sample-series rate, Hz (every n-th control tick is stored).
    pub sample_hz: f64,
    /// Set by `POST /api/trials/{id}/cancel`; the worker stops at the next sample.
    pub cancel: Arc<AtomicBool>,
}

/// The trial queue, a service of its own: the worker's channel, the places taken (trials
/// queued or running, at most `max`) and the cancel flags by id. Handlers and the worker go
/// through these methods; no one reaches its fields.
pub struct TrialQueue {
    tx: Mutex<Sender<Job>>,
    pending: AtomicUsize,
    cancels: Mutex<HashMap<i64, Arc<AtomicBool>>>,
    max: usize,
}

impl TrialQueue {
    /// A queue feeding `tx` (the worker's receiver), of at most `max` trials.
    pub fn new(tx: Sender<Job>, max: usize) -> TrialQueue {
        TrialQueue {
            tx: Mutex::new(tx),
            pending: AtomicUsize::new(0),
            cancels: Mutex::new(HashMap::new()),
            max,
        }
    }

    /// Trials queued or running.
    pub fn pending(&self) -> usize {
        self.pending.load(Ordering::Relaxed)
    }

    /// Takes a place for a new trial, or answers how many are taken and the limit.
    pub fn reserve(&self) -> Result<(), (usize, usize)> {
        let taken = self.pending.fetch_add(1, Ordering::Relaxed);
        if taken >= self.max {
            self.release();
            return Err((taken, self.max));
        }
        Ok(())
    }

    /// Gives back a place (a trial that will not run, or one the worker finished).
    pub fn release(&self) {
        self.pending.fetch_sub(1, Ordering::Relaxed);
    }

    /// Hands a stored trial (its place reserved) to the worker: registers its cancel flag,
    /// calls `announce` before the worker can see it (so that `queued` comes before
    /// `running`), then queues it. `Err` if the worker has stopped: nothing stays registered
    /// and the place is given back.
    pub fn submit(&self, job: Job, announce: impl FnOnce()) -> Result<(), Stopped> {
        let id = job.id;
        lock(&self.cancels).insert(id, job.cancel.clone());
        announce();
        if lock(&self.tx).send(job).is_err() {
            lock(&self.cancels).remove(&id);
            self.release();
            return Err(Stopped);
        }
        Ok(())
    }

    /// The cancel flag of a queued or running trial.
    pub fn cancel_flag(&self, id: i64) -> Option<Arc<AtomicBool>> {
        lock(&self.cancels).get(&id).cloned()
    }

    /// The worker is done with trial `id` (run, failed or skipped): its flag and place go.
    pub fn finished(&self, id: i64) {
        lock(&self.cancels).remove(&id);
        self.release();
    }

    /// Closes the queue: the worker ends after its current trial.
    pub fn close(&self) {
        let (dead, _) = std::sync::mpsc::channel();
        *lock(&self.tx) = dead;
    }
}

/// The trial worker has stopped: the queue takes no more trials.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
#[error("the trial worker has stopped")]
pub struct Stopped;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn places_are_bounded_and_given_back_and_a_stopped_worker_keeps_nothing() {
        let (tx, rx) = std::sync::mpsc::channel();
        let q = TrialQueue::new(tx, 2);
        assert_eq!(q.reserve(), Ok(()));
        assert_eq!(q.reserve(), Ok(()));
        assert_eq!(q.reserve(), Err((2, 2)));
        assert_eq!(q.pending(), 2);
        q.release();
        assert_eq!(q.pending(), 1);
        drop(rx);
        let exp = Experiment::new(controller::experiment::ExperimentInput {
            kind: controller::rig::RigKind::Rrr3,
            traj: controller::experiment::build_spec(controller::rig::RigKind::Rrr3, "step")
                .unwrap()
                .1,
            spec: None,
            strategy: Some("single"),
            strategies: &[],
            repeats: 1,
            seed: 1,
            rate_hz: 1000.0,
            overrides: &[],
            base_gains: None,
            paired: true,
            preset: None,
        })
        .unwrap();
        let job = Job {
            id: 7,
            exp,
            on: TrialOn::Sim,
            sample_hz: 100.0,
            cancel: Arc::new(AtomicBool::new(false)),
        };
        let mut told = false;
        assert_eq!(q.submit(job, || told = true), Err(Stopped));
        assert!(told);
        assert!(q.cancel_flag(7).is_none());
        assert_eq!(q.pending(), 0);
    }
}
