//! The live rig: a real-time control thread driving the simulated plant or a rig over UDP.
//!
//! The thread owns an explicit state machine ([`State`]), the controller and the safety checks.
//! The outside talks to it only through wait-free bounded rings: [`Command`]s in, telemetry
//! samples, [`Event`]s and [`Status`] snapshots out, and an atomic e-stop flag that no full
//! queue can delay. After start the thread never allocates, locks, logs, awaits or blocks: when
//! an outgoing queue is full it drops and counts; heap objects it is done with (finished runs'
//! plans) go back through a trash queue, so it never frees either.
//!
//! Safety, as a motion controller does it ([`safety`], docs/SAFETY.md): every frame's values and
//! times checked before use, joint position and rate limits, a following-error trip, stall and
//! sensor-disagreement checks, a watchdog on the rig link, the rig's own holding flag and
//! acknowledgements, the drive's own state, a bound on missed periods, the output monitor; each
//! fault latches (state `fault`, with a [`Fault`] that reads as a sentence and has a stable
//! code) and sends the drive its quick stop, then torque off and the brake (at once when the
//! motor readings are what failed). An e-stop latches on the next tick and no reset its sender
//! did not see can clear it. Only a reset leaves `fault` or `estop`; the drive then stays
//! disabled until a run enables it where the rig is.
//!
//! Layout: [`messages`] (what crosses the boundary), [`drive`] (the drive state machine every
//! rig has), [`safety`] (limits and checks; the faults are `fault.rs`), [`monitor`] (the output
//! monitor), [`motion`] (approach, pause and stop profiles), `core` ([`LoopCore`], one tick as
//! named phases; `commands.rs`, `publish.rs`), `thread` (the thread, its panic guard and the
//! [`Endpoint`]), [`io`] (the rigs; `udp.rs`), [`plant`] (the `--plant` spec), [`inject`]
//! (fault injection), [`protocol`], [`key`], [`emulator`], [`stats`], [`os`].

pub mod axis;
mod commands;
mod core;
pub mod drive;
pub mod emulator;
mod fault;
pub mod inject;
pub mod io;
pub mod key;
pub mod messages;
pub mod monitor;
pub mod motion;
pub mod os;
pub mod plant;
pub mod protocol;
mod publish;
mod rings;
pub mod safety;
pub mod stats;
mod thread;
pub mod udp;

pub use self::core::{LiveConfig, LoopCore, StartError};
pub use drive::{Controlword, DriveState};
pub use key::RigKey;
pub use messages::{Command, Event, LiveRun, Rejection, RunOutcome, State, Status, Telemetry};
pub use plant::PlantSpec;
pub use safety::{Fault, FieldbusFault, Limits, SensorKind};
pub use thread::{Endpoint, LiveHandle, COMMAND_QUEUE};

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_drive;
#[cfg(test)]
mod tests_faults;
#[cfg(test)]
mod tests_stop;
