//! The server's shared state and the hub thread that drains the control thread's queues.
//!
//! The hub is a plain OS thread (not a tokio task): every 20 ms it drains telemetry, events and
//! status from the control thread's endpoint and turns them into WebSocket frames once
//! ([`crate::doc::wire::Frame`]). Telemetry batches fan out through a `tokio::sync::broadcast`
//! channel, where a slow client loses whole batches (and is told, `lagged`) without slowing
//! anyone; every other frame is an event, put on each client's own bounded queue
//! ([`Clients`]), so a lagging client still gets every event, in order, or is closed with a
//! reason when even that queue overflows. Neither ever blocks the hub or the control thread:
//! the queues between them are lock-free and bounded, and the clients' queues are only ever
//! `try_send`. Clients that subscribed to some channels at a lower rate get their
//! subscription's frames instead ([`crate::stream::subscribe`]), decimated and serialised once per
//! distinct subscription.

use super::console::HubMsg;
use crate::doc::series::Series;
use crate::doc::wire::{self, Frame, RunEvent, TelemetryBatch};
use crate::store::Store;
use crate::stream::clients::{EventFrame, FrameBytes, BATCH_HZ};
use crate::sync::lock;
use controller::live::{Event, LiveHandle, RunOutcome, Telemetry};
use controller::rig::{RigKind, Strategy};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// How `serve` runs. Every field has a command-line option and a TOML key of the same name.
#[derive(Debug, Clone)]
pub struct Config {
    /// Listen address.
    pub bind: SocketAddr,
    /// The rig.
    pub rig: RigKind,
    /// `sim`, `udp://HOST:PORT` or `ethercat://IFACE`.
    pub plant: String,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Trial store path.
    pub db: PathBuf,
    /// Operator token: the single-person mode's credential, required on every mutating
    /// request when set (people have their own tokens, `labconsole users`).
    pub operator_token: Option<crate::guard::security::Secret>,
    /// Whether anonymous requests may watch (status, telemetry, trials) and latch the e-stop
    /// (`--anonymous-viewers on|off`).
    pub anonymous_viewers: bool,
    /// A lease's length (`--lease-s`).
    pub lease: Duration,
    /// A holder without a sign of life this long loses the lease (`--lease-idle-s`).
    pub lease_idle: Duration,
    /// What the gains become at a change of holder when the next holder did not say
    /// (`--lease-gains keep|defaults`).
    pub lease_gains: crate::doc::wire::people::LeaseGains,
    /// Days the audit trail keeps a row (`--audit-keep-days`).
    pub audit_keep_days: u32,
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
    pub limits: crate::guard::limits::Limits,
    /// The Foxglove WebSocket endpoint's address (`None`: off).
    pub foxglove: Option<SocketAddr>,
    /// The simulated plant's parameters (`serve --preset`, `--set`); with a real rig, what the
    /// console takes as its nominal model (the backlash estimate's drive constants).
    pub params: controller::params::PlantParams,
    /// The rig protocol's shared key (`--rig-key-file`), needed for a `udp://` plant.
    pub rig_key: Option<controller::live::RigKey>,
    /// An EtherCAT chain's drive mode and description (`--drive-mode`, `--rig-description`).
    pub fieldbus: controller::ethercat::master::Fieldbus,
}

impl Config {
    /// A console simulating `rig` on loopback (an OS-chosen port), with the store at `db` and
    /// every other setting at its default: what the benches and embedding programs start from.
    pub fn loopback(rig: controller::rig::RigKind, db: PathBuf) -> Config {
        Config {
            bind: std::net::SocketAddr::from(([127, 0, 0, 1], 0)),
            rig,
            plant: "sim".into(),
            rate_hz: 1000.0,
            db,
            operator_token: None,
            anonymous_viewers: true,
            lease: Duration::from_secs(900),
            lease_idle: Duration::from_secs(60),
            lease_gains: crate::doc::wire::people::LeaseGains::Keep,
            audit_keep_days: 365,
            allow_origin: Vec::new(),
            body_limit: 1 << 20,
            max_queued_trials: 16,
            max_csv_rows: 1_000_000,
            allow_host: Vec::new(),
            tls: None,
            limits: crate::guard::limits::Limits::default(),
            foxglove: None,
            params: controller::params::PlantParams::for_rig(rig),
            rig_key: None,
            fieldbus: controller::ethercat::master::Fieldbus::emulated(rig),
        }
    }
}

/// The PEM files of `--tls-cert` and `--tls-key`.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// Certificate chain.
    pub cert: PathBuf,
    /// Private key.
    pub key: PathBuf,
}

/// Counters for `/metrics`.
#[derive(Default)]
pub struct Counters {
    /// Frames lost by lagging clients.
    pub ws_dropped: AtomicU64,
    /// Telemetry batches sent by the hub.
    pub batches: AtomicU64,
    /// HTTP requests by (method, route, status).
    http: Mutex<BTreeMap<(String, String, u16), u64>>,
    /// Trials finished by outcome.
    pub trials_done: AtomicU64,
    /// Trials failed.
    pub trials_failed: AtomicU64,
}

impl Counters {
    /// One more request of `method` on `route` answered with `status`.
    pub fn request(&self, method: String, route: String, status: u16) {
        *lock(&self.http).entry((method, route, status)).or_insert(0) += 1;
    }

    /// Requests so far by (method, route, status).
    pub fn requests(&self) -> Vec<((String, String, u16), u64)> {
        lock(&self.http)
            .iter()
            .map(|(k, n)| (k.clone(), *n))
            .collect()
    }
}

/// Everything the handlers share.
pub struct Inner {
    /// The tunings of `POST /api/tunes`.
    pub tunes: crate::service::tunes::Tunes,
    /// The frequency responses of `POST /api/identify/frequency`.
    pub frequency: crate::service::frequency::FrequencyJobs,
    /// Configuration.
    pub cfg: Config,
    /// The control thread.
    pub live: Arc<LiveHandle>,
    /// The trial store.
    pub store: Arc<Store>,
    /// What the WebSocket clients read: batches, samples, event queues, subscriptions, slots.
    pub streams: crate::stream::streams::Streams,
    /// The Foxglove endpoint's Host and Origin rules (`None`: the endpoint is off).
    pub foxglove_access: Option<crate::guard::security::Access>,
    /// The Foxglove endpoint's scheme and address (`None`: off or not bound).
    pub foxglove_url: Option<(&'static str, SocketAddr)>,
    /// Uploaded trajectories by name.
    pub uploads: super::uploads::Uploads,
    /// The gains, the chosen strategy, the live run and a rig trial's hold on the rig.
    pub console: super::console::Console,
    /// The trial queue (places, the worker's channel, cancel flags).
    pub trials: crate::service::job::TrialQueue,
    /// The backlash estimate of the last live run, fed by the hub.
    pub backlash: crate::service::backlash::LiveEstimate,
    /// The live runs' recordings (the one being made, the files still being written).
    pub recordings: crate::service::recording::live::Recordings,

    /// Counters.
    pub counters: Counters,
    /// Set when the server stops.
    pub stopping: AtomicBool,
    /// Faults injected over REST (as requested, with their rig times).
    pub injected: super::faults::Injected,
    /// Host and origin rules.
    pub access: crate::guard::security::Access,
    /// People, their sessions and the operator token: who a request is.
    pub people: super::people::People,
    /// The control lease.
    pub lease: super::lease::Lease,
    /// The per-address limit of mutating requests.
    pub rate: crate::guard::limits::RateLimit,
    /// The pool and cache of heavy trajectory builds.
    pub builds: crate::guard::limits::Builds,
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

impl Inner {
    /// The live gains and the chosen (or running) strategy: what a rig trial or a measurement
    /// on the rig gives back when it ends.
    pub fn rig_setting(&self) -> (controller::strategy::GainSet, Option<Strategy>) {
        (
            self.console.gains(),
            self.console
                .chosen_strategy()
                .or_else(|| self.live.status().map(|s| s.strategy)),
        )
    }

    /// The rig.
    pub fn kind(&self) -> RigKind {
        self.cfg.rig
    }

    /// The `GET /api/status` document (`None` only before the control thread's first report,
    /// which it makes as it starts).
    pub fn status_doc(&self) -> Option<wire::Status> {
        self.status_for(None)
    }

    /// The status document for a request that named `host` (its checked `Host`): an
    /// endpoint bound to every interface is given at that host.
    pub fn status_for(&self, host: Option<&str>) -> Option<wire::Status> {
        let st = self.live.status()?;
        let trajectory = self.console.run_trajectory();
        let mut doc = wire::Status::of(
            self.kind(),
            self.live.plant(),
            &st,
            trajectory,
            self.people.credentials_exist(),
        );
        if st.state == controller::live::State::Estop {
            doc.estop_by = self.console.estop_by();
        }
        doc.foxglove = self.foxglove_url.and_then(|(scheme, a)| {
            if !a.ip().is_unspecified() {
                return Some(format!("{scheme}://{a}"));
            }
            let (name, _) = crate::guard::security::split_host(host?)?;
            Some(format!("{scheme}://{name}:{}", a.port()))
        });
        Some(doc)
    }

    /// The lease's document now.
    pub fn lease_doc(&self) -> crate::doc::wire::people::LeaseDoc {
        let required = self.people.has_people();
        self.lease.with(|b, now| b.doc(now, required))
    }

    /// Sends an event frame to every WebSocket client, in order, through their own queues.
    pub fn broadcast(&self, frame: Frame) {
        let frame = EventFrame {
            route: frame.route(),
            text: FrameBytes::from(frame.text()),
        };
        self.recordings.frame(&frame);
        self.streams.event(&frame);
    }
}

fn event_frame(e: &Event, rig: controller::rig::RigKind) -> Frame {
    match e {
        Event::State { state, fault } => Frame::State {
            state: (*state).into(),
            fault: fault.map(|f| f.to_string()),
        },
        Event::Strategy(s) => Frame::Strategy {
            strategy: (*s).into(),
        },
        Event::Gains(s, g) => {
            let kind = match s {
                Strategy::DoubleDual => controller::rig::RigKind::Mapaman,
                _ => rig,
            };
            let gains = controller::strategy::gain_defs(kind, *s)
                .iter()
                .map(|d| {
                    (
                        d.name,
                        wire::num(g.get(kind, *s, d.name).unwrap_or(f64::NAN)),
                    )
                })
                .collect();
            Frame::Gains {
                strategy: (*s).into(),
                gains,
            }
        }
        Event::RunStarted { id } => Frame::Run {
            run_id: *id,
            event: RunEvent::Started,
            fault: None,
            metrics: None,
            step: None,
        },
        Event::RunRefused { id, why } => Frame::Rejected {
            run_id: Some(*id),
            message: why.to_string(),
        },
        Event::RunEnded {
            id,
            outcome,
            fault,
            metrics,
            ..
        } => Frame::Run {
            run_id: *id,
            event: match outcome {
                RunOutcome::Completed => RunEvent::Completed,
                RunOutcome::Stopped => RunEvent::Stopped,
                RunOutcome::Faulted => RunEvent::Fault,
            },
            fault: fault.map(|f| f.to_string()),
            metrics: Some(crate::doc::report::metrics_doc(&metrics.finish()))
                .filter(|m| !m.is_empty()),
            step: None,
        },
        Event::Rejected(r) => Frame::Rejected {
            run_id: None,
            message: r.to_string(),
        },
    }
}

/// Stores a live run's result (`GET /api/runs`), on a short thread of its own: the hub never
/// waits for the store. A rig trial's runs are the trial's, stored with it, not here.
#[allow(clippy::too_many_arguments)]
fn keep_run(
    state: &AppState,
    id: u64,
    known: super::console::EndedRun,
    outcome: RunOutcome,
    t_s: f64,
    metrics: &controller::trial::MetricsAcc,
    fault: Option<String>,
    taped: Option<Series>,
) -> wire::RunSummary {
    let step = taped
        .as_ref()
        .filter(|_| {
            known
                .trajectory
                .as_deref()
                .is_some_and(super::step::is_step)
        })
        .and_then(|s| super::step::of_series(state.kind(), s));
    let doc = wire::RunSummary {
        id,
        trajectory: known.trajectory,
        strategy: state
            .live
            .status()
            .map_or("", |st| st.strategy.name())
            .to_string(),
        outcome: match outcome {
            RunOutcome::Completed => "completed",
            RunOutcome::Stopped => "stopped",
            RunOutcome::Faulted => "fault",
        }
        .to_string(),
        fault,
        started: known.started,
        ended: humantime::format_rfc3339_seconds(std::time::SystemTime::now()).to_string(),
        t_s: wire::num(t_s),
        metrics: Some(crate::doc::report::metrics_doc(&metrics.finish())).filter(|m| !m.is_empty()),
        step,
        samples: taped.as_ref().map_or(0, Series::len),
        recording: state
            .recordings
            .writing(id)
            .then(|| format!("/api/runs/{id}/recording.mcap")),
    };
    let (store, rig) = (state.store.clone(), state.kind().name());
    let text = serde_json::to_string(&doc).unwrap_or_default();
    let _ = std::thread::Builder::new()
        .name("run-store".into())
        .spawn(move || {
            if let Err(e) = store.save_run(id, rig, &text, taped.as_ref()) {
                tracing::warn!("run {id}'s result was not stored: {e}");
            }
        });
    doc
}

/// The hub thread's body: runs until `stopping`.
pub fn hub(state: AppState) {
    let period = Duration::from_secs_f64(1.0 / BATCH_HZ);
    let (mut tel, mut events) = (Vec::with_capacity(4096), Vec::new());
    let mut seq: u64 = 0;
    let mut tick: u64 = 0;
    let mut tape = super::tape::Tape::new(state.kind());
    while !state.stopping.load(Ordering::Relaxed) {
        std::thread::sleep(period);
        tick += 1;
        tel.clear();
        events.clear();
        state.live.drain_telemetry(&mut tel);
        state.live.drain_events(&mut events);
        let listener = state.console.trial_listener();
        // A live run is taped from its first sample; a rig trial's runs are the trial's.
        for e in &events {
            if let (Event::RunStarted { id }, None) = (e, &listener) {
                tape.start(*id);
            }
        }
        if !tel.is_empty() {
            seq += 1;
            tel.iter().for_each(|t| tape.push(t));
            batch(&state, seq, &tel, &events, listener.as_ref());
        }
        for e in &events {
            event(&state, e, listener.as_ref(), &mut tape);
        }
        if tick.is_multiple_of(25) {
            if let Some(doc) = state.status_doc() {
                state.broadcast(Frame::Status(doc));
            }
            // A control thread that died ends no run: its recording ends here, with the
            // status frames that say so.
            if !state.live.alive() {
                state.recordings.finish();
            }
        }
    }
    // The server stops: a recording in progress is finished and stored before it exits.
    state.recordings.finish();
}

/// The hub hands a batch of telemetry to the streams, the recorder, the live backlash
/// estimate (told of the runs that start in it) and a rig trial's listener.
fn batch(
    state: &AppState,
    seq: u64,
    tel: &[Telemetry],
    events: &[Event],
    listener: Option<&std::sync::mpsc::Sender<HubMsg>>,
) {
    let kind = state.kind();
    state.streams.batch(tel, || {
        Frame::Telemetry(TelemetryBatch::of(kind, seq, tel)).text()
    });
    state.counters.batches.fetch_add(1, Ordering::Relaxed);
    state.recordings.samples(tel);
    let started = events.iter().filter_map(|e| match e {
        Event::RunStarted { id } => Some(*id),
        _ => None,
    });
    state.backlash.feed(started, tel);
    if let Some(l) = listener {
        for s in tel {
            let _ = l.send(HubMsg::Sample(*s));
        }
    }
}

/// The hub hands an event of the control thread to the console, a rig trial's listener, every
/// client (with a `fault` frame of its own on entering fault or e-stop) and the recorder.
fn event(
    state: &AppState,
    e: &Event,
    listener: Option<&std::sync::mpsc::Sender<HubMsg>>,
    tape: &mut super::tape::Tape,
) {
    let mut frame = event_frame(e, state.kind());
    match e {
        Event::RunStarted { id } => state.console.run_started(*id),
        Event::RunRefused { id, why } => state.console.run_refused(*id, *why),
        Event::RunEnded {
            id,
            outcome,
            metrics,
            fault,
            t_s,
        } => {
            let known = state.console.run_ended(*id);
            if listener.is_none() {
                let doc = keep_run(
                    state,
                    *id,
                    known,
                    *outcome,
                    *t_s,
                    metrics,
                    fault.map(|f| f.to_string()),
                    tape.take(*id),
                );
                if let Frame::Run { step, .. } = &mut frame {
                    *step = doc.step;
                }
            }
            if let Some(l) = listener {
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
    state.broadcast(frame);
    if let Event::State {
        state: st,
        fault: Some(f),
    } = e
    {
        state.broadcast(Frame::Fault {
            state: (*st).into(),
            fault: f.to_string(),
            code: f.code(),
        });
    }
    if let Event::RunEnded { id, .. } = e {
        state.recordings.end(*id);
    }
}
