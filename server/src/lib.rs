//! The lab console's server: REST and WebSocket over the live rig, the trial queue and store,
//! and the wire formats (edge units) shared with the command line.
//!
//! Architecture invariant: serialization lives here, at the edge; `controller` and
//! `trajectories` have plain structs in SI units. No handler ever waits on the control thread:
//! they talk to it through its lock-free queues.

#![warn(missing_docs)]

pub mod doc;
#[cfg(feature = "console")]
pub mod edge;
#[cfg(feature = "console")]
pub mod error;
#[cfg(feature = "console")]
pub mod guard;
#[cfg(feature = "console")]
pub mod service;
#[cfg(feature = "console")]
pub mod store;
#[cfg(feature = "console")]
pub mod stream;
#[cfg(feature = "console")]
pub mod sync;

#[cfg(feature = "console")]
pub use edge::app::{app, serve, ServeError};

/// The console's version as stored with every trial: the crate version and the git commit it
/// was built from (`unknown` outside a git checkout), embedded at build time by `build.rs`.
pub const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "+", env!("LABCONSOLE_COMMIT"));
#[cfg(feature = "console")]
pub use service::state::Config;
