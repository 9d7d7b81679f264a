//! What the control thread and its endpoint share, on the control thread's side: the atomics
//! both see and the loop's ends of the wait-free rings (`thread.rs` builds them and holds the
//! other ends). Its own module so that the loop core (`core.rs`) and the thread that runs it
//! (`thread.rs`) do not import each other.

use super::messages::{Command, Event, LiveRun, Status, Telemetry};
use super::stats::TickTime;
use crate::strategy::GainSet;
use rtrb::{Consumer, Producer};
use std::sync::atomic::{AtomicBool, AtomicU64};

/// The atomics both sides see.
pub(super) struct Shared {
    /// E-stop requests so far; the loop latches each new one on its next tick.
    pub estop_requests: AtomicU64,
    /// False once the control thread has stopped, for any reason.
    pub alive: AtomicBool,
    /// The tick count, written every tick.
    pub heartbeat: AtomicU64,
    /// Whether a thread runs the loop (a detached core is stepped by hand: no heartbeat watch).
    pub threaded: AtomicBool,
}

/// The control thread's ends of the rings.
pub(super) struct Rings {
    pub commands: Consumer<Command>,
    pub telemetry: Producer<Telemetry>,
    pub events: Producer<Event>,
    pub status: Producer<Status>,
    pub trash: Producer<Box<LiveRun>>,
    pub spent: Producer<Box<GainSet>>,
    pub times: Producer<TickTime>,
}
