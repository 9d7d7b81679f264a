//! The server's shared state and the hub thread that drains the control thread's queues.
//!
//! The hub is a plain OS thread (not a tokio task): every 20 ms it drains telemetry, events and
//! status from the control thread's endpoint, turns them into WebSocket frames once, and fans
//! them out through a `tokio::sync::broadcast` channel, where a slow client loses whole frames
//! (and is told) without slowing anyone. It never blocks the control thread: the queues between
//! them are lock-free and bounded.

use crate::channels;
use crate::store::Store;
use controller::live::{Event, LiveHandle, RunOutcome, Status, Telemetry};
use controller::rig::{Plan, RigKind, Strategy};
use controller::strategy::GainSet;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio::sync::broadcast;

/// How `serve` runs. Every field has a command-line option and a TOML key of the same name.
#[derive(Debug, Clone)]
pub struct Config {
    /// Listen address.
    pub bind: SocketAddr,
    /// The rig.
    pub rig: RigKind,
    /// `sim` or `udp://HOST:PORT`.
    pub plant: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Trial store path.
    pub db: PathBuf,
    /// Operator token: required on every mutating request when set.
    pub operator_token: Option<String>,
    /// Extra browser origins allowed to open WebSockets and call the API.
    pub allow_origin: Vec<String>,
    /// Largest request body, bytes.
    pub body_limit: usize,
    /// Largest number of queued trials.
    pub max_queued_trials: usize,
    /// Largest number of CSV rows in an uploaded trajectory.
    pub max_csv_rows: usize,
    /// Host names a request may name besides the bind address and the loopback names.
    pub allow_host: Vec<String>,
    /// TLS certificate chain and private key (PEM): serve HTTPS and WSS.
    pub tls: Option<TlsFiles>,
    /// Connection, client, rate and build limits.
    pub limits: crate::limits::Limits,
}

/// The PEM files of `--tls-cert` and `--tls-key`.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// Certificate chain.
    pub cert: PathBuf,
    /// Private key.
    pub key: PathBuf,
}

/// A WebSocket text frame, built once and shared by every client (reference-counted bytes).
pub type Frame = axum::extract::ws::Utf8Bytes;

/// Telemetry batches per second to WebSocket clients.
pub const BATCH_HZ: f64 = 50.0;
/// Frames a WebSocket client may fall behind before it loses the oldest.
pub const CLIENT_QUEUE: usize = 128;

/// An uploaded trajectory.
#[derive(Debug, Clone)]
pub struct Uploaded {
    /// Its plan.
    pub plan: Arc<Plan>,
    /// Where it came from: `spec` or `csv`.
    pub source: &'static str,
}

/// What a rig trial waits for from the hub (a stream of samples: by value, not boxed).
#[allow(clippy::large_enum_variant)]
pub enum HubMsg {
    /// A telemetry sample of the live rig.
    Sample(Telemetry),
    /// A run ended.
    Ended {
        /// Run id.
        id: u64,
        /// How.
        outcome: RunOutcome,
        /// Metrics so far.
        metrics: Box<controller::trial::MetricsAcc>,
        /// The fault, as a sentence.
        fault: Option<String>,
    },
}

/// Counters for `/metrics`.
#[derive(Default)]
pub struct Counters {
    /// WebSocket clients connected now.
    pub ws_clients: AtomicUsize,
    /// Frames lost by lagging clients.
    pub ws_dropped: AtomicU64,
    /// Telemetry batches sent by the hub.
    pub batches: AtomicU64,
    /// HTTP requests by (method, route, status).
    pub http: Mutex<BTreeMap<(String, String, u16), u64>>,
    /// Trials finished by outcome.
    pub trials_done: AtomicU64,
    /// Trials failed.
    pub trials_failed: AtomicU64,
}

/// Tells a `POST /api/run` whether the control thread started its run (`None`) or why not.
pub type RunWaiter = tokio::sync::oneshot::Sender<Option<controller::live::Rejection>>;

/// The run in progress on the live rig.
#[derive(Debug, Clone, Default)]
pub struct RunInfo {
    /// Its id.
    pub id: Option<u64>,
    /// Its trajectory's name.
    pub trajectory: Option<String>,
}

/// Everything the handlers share.
pub struct Inner {
    /// Configuration.
    pub cfg: Config,
    /// The control thread.
    pub live: Arc<LiveHandle>,
    /// The trial store.
    pub store: Store,
    /// Frames to WebSocket clients (shared bytes: a client's send copies nothing).
    pub frames: broadcast::Sender<Frame>,
    /// Uploaded trajectories by name.
    pub uploaded: Mutex<BTreeMap<String, Uploaded>>,
    /// Gains of every strategy, as last accepted (the control thread has the same).
    pub gains: Mutex<GainSet>,
    /// The live run.
    pub run: Mutex<RunInfo>,
    /// Next live run id.
    pub next_run: AtomicU64,
    /// Trials queued or running.
    pub trials_pending: AtomicUsize,
    /// The trial queue.
    pub trials: Mutex<std::sync::mpsc::Sender<crate::job::Job>>,
    /// Cancel flags of queued and running trials, by id.
    pub trial_cancels: Mutex<std::collections::HashMap<i64, Arc<AtomicBool>>>,
    /// A rig trial's listener, while one runs.
    pub rig_trial: Mutex<Option<std::sync::mpsc::Sender<HubMsg>>>,
    /// Counters.
    pub counters: Counters,
    /// Set when the server stops.
    pub stopping: AtomicBool,
    /// The strategy the operator chose last (`PUT /api/strategy`, or a run's), which a rig trial
    /// gives back when it ends; `None` until one is chosen (the start-up strategy then).
    pub live_strategy: Mutex<Option<controller::rig::Strategy>>,
    /// `POST /api/run` requests waiting for the control thread's answer, by run id, with the
    /// trajectory's name (the hub records it when the run starts).
    pub run_waiters: Mutex<std::collections::HashMap<u64, (RunWaiter, String)>>,
    /// Faults injected over REST (as requested, with their rig times).
    pub injected: Mutex<Vec<serde_json::Value>>,
    /// Host, origin and token rules.
    pub access: crate::security::Access,
    /// WebSocket slots (`--max-ws-clients`).
    pub ws_slots: Arc<tokio::sync::Semaphore>,
    /// The per-address limit of mutating requests.
    pub rate: crate::limits::RateLimit,
    /// The pool and cache of heavy trajectory builds.
    pub builds: crate::limits::Builds,
}

/// Shared state: an `Arc` of [`Inner`]. Locks inside are std Mutexes held for a copy or a short
/// update, never across an `.await`.
#[derive(Clone)]
pub struct AppState(pub Arc<Inner>);

impl std::ops::Deref for AppState {
    type Target = Inner;
    fn deref(&self) -> &Inner {
        &self.0
    }
}

/// Locks a std Mutex, recovering from poisoning (the data are plain values).
pub fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

impl Inner {
    /// The rig.
    pub fn kind(&self) -> RigKind {
        self.cfg.rig
    }

    /// The `GET /api/status` document.
    pub fn status_json(&self) -> Value {
        let st = self.live.status();
        let run = lock(&self.run).clone();
        match st {
            Some(st) => status_doc(self, &st, &run),
            None => json!({"rig": self.kind().name(), "state": "idle"}),
        }
    }

    /// Sends a frame to every WebSocket client.
    pub fn broadcast(&self, frame: Value) {
        let _ = self.frames.send(Frame::from(frame.to_string()));
    }
}

fn status_doc(inner: &Inner, st: &Status, run: &RunInfo) -> Value {
    json!({
        "rig": inner.kind().name(),
        "plant": inner.live.plant(),
        "strategy": st.strategy.name(),
        "state": st.state.name(),
        "fault": st.fault.map(|f| f.to_string()),
        "trajectory": run.trajectory,
        "run_id": st.run_id,
        "t_s": channels::num(st.t_s),
        "progress": channels::num(st.progress),
        "rig_time_s": channels::num(st.rig_time_s),
        "loop": crate::report::loop_json(st),
        "telemetry_dropped": st.telemetry_dropped,
        "auth_required": inner.cfg.operator_token.is_some(),
    })
}

fn event_frame(e: &Event, rig: controller::rig::RigKind) -> Option<Value> {
    Some(match e {
        Event::State { state, fault } => {
            json!({"type": "state", "state": state.name(), "fault": fault.map(|f| f.to_string())})
        }
        Event::Strategy(s) => json!({"type": "strategy", "strategy": s.name()}),
        Event::Gains(s, g) => {
            let kind = match s {
                Strategy::DoubleDual => controller::rig::RigKind::Mapaman,
                _ => rig,
            };
            let values: serde_json::Map<String, Value> = controller::strategy::gain_defs(kind, *s)
                .iter()
                .map(|d| {
                    let v = g.get(kind, *s, d.name).unwrap_or(f64::NAN);
                    (d.name.to_string(), channels::num(v))
                })
                .collect();
            json!({"type": "gains", "strategy": s.name(), "gains": values})
        }
        Event::RunStarted { id } => json!({"type": "run", "run_id": id, "event": "started"}),
        Event::RunRefused { id, why } => {
            json!({"type": "rejected", "run_id": id, "message": why.to_string()})
        }
        Event::RunEnded {
            id, outcome, fault, ..
        } => json!({
            "type": "run",
            "run_id": id,
            "event": match outcome {
                RunOutcome::Completed => "completed",
                RunOutcome::Stopped => "stopped",
                RunOutcome::Faulted => "fault",
            },
            "fault": fault.map(|f| f.to_string()),
        }),
        Event::Rejected(r) => json!({"type": "rejected", "message": r.to_string()}),
    })
}

/// The hub thread's body: runs until `stopping`.
pub fn hub(state: AppState) {
    let kind = state.kind();
    let period = Duration::from_secs_f64(1.0 / BATCH_HZ);
    let (mut tel, mut events) = (Vec::with_capacity(4096), Vec::new());
    let mut seq: u64 = 0;
    let mut tick: u64 = 0;
    while !state.stopping.load(Ordering::Relaxed) {
        std::thread::sleep(period);
        tick += 1;
        tel.clear();
        events.clear();
        state.live.drain_telemetry(&mut tel);
        state.live.drain_events(&mut events);
        let listener = lock(&state.rig_trial).clone();
        if !tel.is_empty() {
            seq += 1;
            if state.frames.receiver_count() > 0 {
                let _ = state
                    .frames
                    .send(Frame::from(channels::batch(kind, seq, &tel)));
            }
            state.counters.batches.fetch_add(1, Ordering::Relaxed);
            if let Some(l) = &listener {
                for s in &tel {
                    let _ = l.send(HubMsg::Sample(*s));
                }
            }
        }
        for e in &events {
            match e {
                Event::RunStarted { id } => {
                    let waiter = lock(&state.run_waiters).remove(id);
                    let mut run = lock(&state.run);
                    run.id = Some(*id);
                    if let Some((w, name)) = waiter {
                        run.trajectory = Some(name);
                        let _ = w.send(None);
                    }
                }
                Event::RunRefused { id, why } => {
                    if let Some((w, _)) = lock(&state.run_waiters).remove(id) {
                        let _ = w.send(Some(*why));
                    }
                }
                Event::RunEnded {
                    id,
                    outcome,
                    metrics,
                    fault,
                    ..
                } => {
                    {
                        let mut run = lock(&state.run);
                        if run.id == Some(*id) {
                            run.id = None;
                            run.trajectory = None;
                        }
                    }
                    if let Some(l) = &listener {
                        let _ = l.send(HubMsg::Ended {
                            id: *id,
                            outcome: *outcome,
                            metrics: Box::new(*metrics),
                            fault: fault.map(|f| f.to_string()),
                        });
                    }
                }
                _ => {}
            }
            if let Some(f) = event_frame(e, kind) {
                state.broadcast(f);
            }
            // Entering fault or e-stop is also its own `fault` frame, with the sentence.
            if let Event::State {
                state: st,
                fault: Some(f),
            } = e
            {
                state.broadcast(
                    json!({"type": "fault", "state": st.name(), "fault": f.to_string()}),
                );
            }
        }
        if tick.is_multiple_of(25) {
            let mut doc = state.status_json();
            doc["type"] = json!("status");
            state.broadcast(doc);
        }
    }
}
