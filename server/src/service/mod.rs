//! The services the edge calls: the shared state that holds them ([`state::AppState`]),
//! the trial queue and its worker, tunings, recordings, uploads, faults, the live backlash
//! estimate, the step metrics and the Prometheus counters.

pub mod audit;
pub mod backlash;
pub mod catalog;
pub mod console;
pub mod control;
pub mod faults;
pub mod frequency;
pub mod job;
pub mod lease;
pub mod measure;
pub mod metrics;
pub mod people;
pub mod recording;
pub mod state;
pub mod step;
pub mod tape;
pub mod trials;
pub mod tunes;
pub mod uploads;
