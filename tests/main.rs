//! The integration tests: one binary, so the whole stack is linked once (it was one binary per
//! file, 23 links of the release build). Each file under `tests/` is a module here and keeps
//! its path; `cargo test --release --test integration -- live::` runs one of them.
//!
//! Tests that measure time take `util::timing_bound()`, tests that load both cores take
//! `util::cpu_hungry()`: the two kinds never run at once (see `util::KEEP_APART`).

mod sweep_util;
mod util;

mod access;
mod auth;
mod backlash;
mod cli;
mod conventions;
mod docs;
mod ethercat;
mod foxglove;
mod frequency;
mod identify;
mod live;
mod modules;
mod people;
mod plots;
mod recordings;
mod report;
mod rig_agent;
mod run_api;
mod safety;
mod security;
mod server;
mod slurm;
mod sweep;
mod sweep_inputs;
mod tls;
mod tools;
mod trial_store;
mod tune;
mod tunes_api;
mod ws_subscribe;
