//! The lab console's server: REST and WebSocket over the live rig, the trial queue and store,
//! and the wire formats (edge units) shared with the command line.
//!
//! Architecture invariant: serialization lives here, at the edge; `controller` and
//! `trajectories` have plain structs in SI units. No handler ever waits on the control thread:
//! they talk to it through its lock-free queues.

#![warn(missing_docs)]

pub mod api;
pub mod app;
pub mod backlash;
pub mod catalog;
pub mod channels;
pub mod clients;
pub mod error;
pub mod faults;
pub mod figures;
pub mod foxglove;
pub mod job;
pub mod limits;
pub mod metrics;
pub mod net;
pub mod openapi;
pub mod recording;
pub mod report;
pub mod report_html;
pub mod security;
pub mod series;
pub mod state;
pub mod step;
pub mod store;
pub mod subscribe;
pub mod sync;
pub mod trials;
pub mod tunes;
pub mod web;
pub mod wire;

pub use app::{app, serve, ServeError};

/// The console's version as stored with every trial: the crate version and the git commit it
/// was built from (`unknown` outside a git checkout), embedded at build time by `build.rs`.
pub const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "+", env!("LABCONSOLE_COMMIT"));
pub use state::Config;
