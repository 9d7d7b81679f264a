//! The streams WebSocket clients read, as one service: the telemetry batches (serialised once,
//! shared by every full-rate `/ws` client), the raw samples (for Foxglove sessions, sent only
//! while one listens), each client's own event queue, the distinct decimated subscriptions, and
//! the client slots (`--max-ws-clients`, shared by `/ws` and the Foxglove endpoint). The hub
//! feeds it; a client joins it and leaves it when its [`Client`] drops.

use super::clients::{Clients, EventFrame, FrameBytes, CLIENT_QUEUE};
use super::subscribe::{Key, Subscriptions};
use controller::live::Telemetry;
use controller::rig::RigKind;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use tokio::sync::{broadcast, mpsc, OwnedSemaphorePermit, Semaphore};

/// Every WebSocket client slot is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the console has {0} WebSocket clients, its limit; try again later")]
pub struct NoSlot(pub usize);

/// The streams.
pub struct Streams {
    frames: broadcast::Sender<FrameBytes>,
    samples: broadcast::Sender<Arc<Vec<Telemetry>>>,
    clients: Arc<Clients>,
    subs: Subscriptions,
    slots: Arc<Semaphore>,
    max_clients: usize,
    connected: Arc<AtomicUsize>,
}

impl From<NoSlot> for crate::error::ApiError {
    /// 503 `too_many_clients`.
    fn from(e: NoSlot) -> Self {
        crate::error::ApiError::new(
            axum::http::StatusCode::SERVICE_UNAVAILABLE,
            "too_many_clients",
            e,
        )
    }
}

/// A connected client: its slot and its event queue, given back when it drops.
pub struct Client {
    id: u64,
    clients: Arc<Clients>,
    connected: Arc<AtomicUsize>,
    _slot: OwnedSemaphorePermit,
}

impl Client {
    /// The client's id (unique while the server runs).
    pub fn id(&self) -> u64 {
        self.id
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        self.clients.leave(self.id);
        self.connected.fetch_sub(1, Ordering::Relaxed);
    }
}

impl Streams {
    /// Streams for at most `max_clients` clients at once.
    pub fn new(max_clients: usize) -> Streams {
        Streams {
            frames: broadcast::channel(CLIENT_QUEUE).0,
            samples: broadcast::channel(CLIENT_QUEUE).0,
            clients: Arc::new(Clients::default()),
            subs: Subscriptions::default(),
            slots: Arc::new(Semaphore::new(max_clients)),
            max_clients,
            connected: Arc::new(AtomicUsize::new(0)),
        }
    }

    /// A new client: a slot and its own event queue (closed with nothing left in it when the
    /// client fell [`super::clients::EVENT_QUEUE`] events behind).
    pub fn join(&self) -> Result<(Client, mpsc::Receiver<EventFrame>), NoSlot> {
        let slot = self
            .slots
            .clone()
            .try_acquire_owned()
            .map_err(|_| NoSlot(self.max_clients))?;
        let (id, events) = self.clients.join();
        self.connected.fetch_add(1, Ordering::Relaxed);
        let client = Client {
            id,
            clients: self.clients.clone(),
            connected: self.connected.clone(),
            _slot: slot,
        };
        Ok((client, events))
    }

    /// Every telemetry batch, at the full rate.
    pub fn batches(&self) -> broadcast::Receiver<FrameBytes> {
        self.frames.subscribe()
    }

    /// The batches of a decimated subscription (shared by the clients with the same key).
    pub fn subscription(&self, kind: RigKind, key: &Key) -> broadcast::Receiver<FrameBytes> {
        self.subs.join(kind, key)
    }

    /// The raw samples of every batch.
    pub fn samples(&self) -> broadcast::Receiver<Arc<Vec<Telemetry>>> {
        self.samples.subscribe()
    }

    /// The hub: a batch of samples, serialised by `text` only when a full-rate client listens.
    pub fn batch(&self, samples: &[Telemetry], text: impl FnOnce() -> String) {
        if self.frames.receiver_count() > 0 {
            let _ = self.frames.send(FrameBytes::from(text()));
        }
        self.subs.feed(samples);
        if self.samples.receiver_count() > 0 {
            let _ = self.samples.send(Arc::new(samples.to_vec()));
        }
    }

    /// The hub: an event frame for every client, in order, through their own queues.
    pub fn event(&self, frame: &EventFrame) {
        self.clients.send(frame);
    }

    /// Clients connected now.
    pub fn connected(&self) -> usize {
        self.connected.load(Ordering::Relaxed)
    }

    /// Clients closed because their event queue overflowed.
    pub fn overflowed(&self) -> u64 {
        self.clients.overflowed.load(Ordering::Relaxed)
    }
}
