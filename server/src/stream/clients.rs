//! The WebSocket clients' side of the hub: a frame serialised once and shared by every client,
//! the event frames with their route, and each client's own bounded queue of them
//! ([`Clients`]). Below the shared state (`state` holds a `Clients`; the hub, `/ws` and the
//! Foxglove endpoint use it), so it imports nothing of the server's but the frames' route.

use crate::sync::lock;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

/// A WebSocket text frame, serialised once and shared by every client (reference-counted
/// bytes).
pub type FrameBytes = axum::extract::ws::Utf8Bytes;

/// An event frame on its way to the clients: its text, sent as is to every one, and its route,
/// which the Foxglove endpoint and the recorder split frames by without reading the text.
#[derive(Debug, Clone)]
pub struct EventFrame {
    /// Where it goes.
    pub route: crate::doc::wire::frames::Route,
    /// Its JSON text.
    pub text: FrameBytes,
}

/// Telemetry batches per second to WebSocket clients.
pub const BATCH_HZ: f64 = 50.0;
/// Telemetry batches a WebSocket client may fall behind before it loses the oldest.
pub const CLIENT_QUEUE: usize = 128;
/// Event frames a WebSocket client may fall behind before it is closed (events are never
/// dropped silently).
pub const EVENT_QUEUE: usize = 256;

/// Each WebSocket client's own bounded queue of event frames (everything but telemetry).
#[derive(Default)]
pub struct Clients {
    next: AtomicU64,
    queues: Mutex<Vec<(u64, tokio::sync::mpsc::Sender<EventFrame>)>>,
    /// Clients closed because their event queue overflowed.
    pub overflowed: AtomicU64,
}

impl Clients {
    /// A new client's id and queue. When the queue is closed with nothing left in it, the
    /// client fell [`EVENT_QUEUE`] events behind and must be closed.
    pub fn join(&self) -> (u64, tokio::sync::mpsc::Receiver<EventFrame>) {
        let id = self.next.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = tokio::sync::mpsc::channel(EVENT_QUEUE);
        lock(&self.queues).push((id, tx));
        (id, rx)
    }

    /// Forgets a client.
    pub fn leave(&self, id: u64) {
        lock(&self.queues).retain(|(c, _)| *c != id);
    }

    /// Queues a frame for every client, never waiting: a client whose queue is full loses its
    /// queue (it is closed once it has read what is in it), one that has gone is forgotten.
    pub fn send(&self, frame: &EventFrame) {
        use tokio::sync::mpsc::error::TrySendError;
        lock(&self.queues).retain(|(_, tx)| match tx.try_send(frame.clone()) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.overflowed.fetch_add(1, Ordering::Relaxed);
                false
            }
            Err(TrySendError::Closed(_)) => false,
        });
    }
}
