//! A queued trial, as the handlers hand it to the trial worker: the validated experiment,
//! where it runs, and its cancel flag. Its own module so that the shared state can hold the
//! queue without knowing the worker (`state` → `job` ← `trials` → `state`).

use crate::wire::TrialOn;
use controller::experiment::Experiment;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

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
