//! A queued trial, as the handlers hand it to the trial worker: the validated experiment,
//! where it runs, and its cancel flag. Its own module so that the shared state can hold the
//! queue without knowing the worker (`state` → `job` ← `trials` → `state`).

use controller::experiment::Experiment;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Where a trial runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum On {
    /// Fresh simulated plants, faster than real time.
    Sim,
    /// The live rig, in real time.
    Rig,
}

impl On {
    /// `sim` or `rig`.
    pub fn name(self) -> &'static str {
        match self {
            On::Sim => "sim",
            On::Rig => "rig",
        }
    }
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
    /// Set by `POST /api/trials/{id}/cancel`; the worker stops at the next sample.
    pub cancel: Arc<AtomicBool>,
}
