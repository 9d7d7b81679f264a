//! The router (its access middleware and headers are in `security`), request counts, the
//! WebSocket, the OpenAPI route (the document is in `openapi`), and `serve` (its connection
//! loop is in `net`). The Prometheus exposition is in `metrics`.

use crate::doc::wire::{self, Frame};
use crate::edge::api;
use crate::error::ApiError;
use crate::service::catalog;
use crate::service::state::{hub, AppState, Config, Counters, Inner};
use crate::stream::clients::{EventFrame, FrameBytes};
use crate::stream::streams::Client;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{MatchedPath, Request, State};
use axum::http::{HeaderMap, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::Router;
use controller::live::io::{RigIo, SimRig};
use controller::live::udp::UdpRig;
use controller::live::{LiveConfig, LiveHandle, PlantSpec};
use controller::params::PlantParams;
use futures_util::{SinkExt, StreamExt};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;

/// The application router over `state`.
pub fn app(state: AppState) -> Router {
    let api = Router::new()
        .route("/api/health", get(api::health))
        .route("/api/auth", get(api::auth))
        .route(
            "/api/session",
            get(api::people::get_session)
                .post(api::people::sign_in)
                .delete(api::people::sign_out),
        )
        .route(
            "/api/lease",
            get(api::people::get_lease)
                .post(api::people::ask_lease)
                .delete(api::people::leave_lease),
        )
        .route("/api/lease/handoff", post(api::people::hand_off))
        .route("/api/lease/force", post(api::people::force_lease))
        .route("/api/audit", get(api::people::audit))
        .route("/api/audit.csv", get(api::people::audit_csv))
        .route("/api/audit.jsonl", get(api::people::audit_jsonl))
        .route("/api/status", get(api::status))
        .route("/api/rig", get(api::rig))
        .route("/api/gains", get(api::get_gains).put(api::put_gains))
        .route(
            "/api/strategy",
            get(api::get_strategy).put(api::put_strategy),
        )
        .route(
            "/api/trajectories",
            get(api::trajectories::list_trajectories).post(api::trajectories::post_trajectory),
        )
        .route(
            "/api/trajectories/{name}",
            get(api::trajectories::get_trajectory).delete(api::trajectories::delete_trajectory),
        )
        .route("/api/run", post(api::post_run))
        .route("/api/run/stop", post(api::run_stop))
        .route("/api/run/pause", post(api::run_pause))
        .route("/api/run/resume", post(api::run_resume))
        .route(
            "/api/faults",
            get(crate::edge::api::faults::list_faults)
                .post(crate::edge::api::faults::post_fault)
                .delete(crate::edge::api::faults::clear_faults),
        )
        .route("/api/estop", post(api::estop))
        .route("/api/reset", post(api::reset))
        .route("/api/trials", get(api::list_trials).post(api::post_trial))
        .route(
            "/api/trials/{id}",
            get(api::get_trial).delete(api::delete_trial),
        )
        .route("/api/trials/{id}/cancel", post(api::cancel_trial))
        .route("/api/trials/{id}/samples.csv", get(api::samples_csv))
        .route(
            "/api/trials/{id}/samples.parquet",
            get(api::samples_parquet),
        )
        .route("/api/trials/{id}/samples", get(api::samples_json))
        .route("/api/trials/{id}/recording.mcap", get(api::trial_recording))
        .route("/api/recordings", get(api::list_recordings))
        .route("/api/identify/backlash", get(api::identify_backlash))
        .route(
            "/api/identify/frequency",
            post(api::identify::post_frequency),
        )
        .route(
            "/api/identify/frequency/{id}",
            get(api::identify::get_frequency),
        )
        .route(
            "/api/identify/frequency/{id}/cancel",
            post(api::identify::cancel_frequency),
        )
        .route(
            "/api/identify/frequency/{id}/points.parquet",
            get(api::identify::frequency_parquet),
        )
        .route("/api/runs", get(api::runs::list_runs))
        .route("/api/runs/{run}", get(api::runs::get_run))
        .route(
            "/api/runs/{run}/samples.csv",
            get(api::runs::run_samples_csv),
        )
        .route(
            "/api/runs/{run}/samples.parquet",
            get(api::runs::run_samples_parquet),
        )
        .route("/api/runs/{run}/plot.svg", get(api::runs::run_plot_svg))
        .route("/api/runs/{run}/plot.png", get(api::runs::run_plot_png))
        .route("/api/runs/{run}/recording.mcap", get(api::run_recording))
        .route(
            "/api/runs/{run}/recording",
            axum::routing::delete(api::delete_recording),
        )
        .route("/api/trials/{id}/plot.svg", get(api::plot_svg))
        .route("/api/trials/{id}/plot.png", get(api::plot_png))
        .route("/api/tunes", get(api::list_tunes).post(api::post_tune))
        .route(
            "/api/tunes/{id}",
            get(api::get_tune).delete(api::delete_tune),
        )
        .route("/api/openapi.json", get(crate::edge::openapi::openapi_json))
        .route("/ws", get(ws))
        .route("/metrics", get(crate::service::metrics::metrics))
        .fallback(fallback)
        .method_not_allowed_fallback(method_not_allowed);
    let router = crate::edge::web::routes(api)
        .layer(axum::extract::DefaultBodyLimit::max(state.cfg.body_limit))
        // Inner to outer: the control thread must be alive for a mutation (503), after the
        // access rules (421/403/401/429) have passed.
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::edge::api::faults::control_alive,
        ))
        .layer(middleware::from_fn_with_state(
            state.clone(),
            crate::edge::api::guard::guard,
        ))
        .layer(middleware::from_fn_with_state(state.clone(), count));
    crate::guard::security::headers(router).with_state(state)
}

/// An unknown path: a dashboard file, or a 404 in the error shape (whatever the method).
async fn fallback(method: Method, uri: axum::http::Uri) -> Response {
    if method == Method::GET || method == Method::HEAD {
        crate::edge::web::file(uri.path())
    } else {
        ApiError::not_found(format!("no route {}", uri.path())).into_response()
    }
}

/// A known path with a method it does not take: 405 in the error shape.
async fn method_not_allowed(method: Method) -> Response {
    let m = if metric_method(&method) == "other" {
        "this method"
    } else {
        method.as_str()
    };
    ApiError::new(
        StatusCode::METHOD_NOT_ALLOWED,
        "method_not_allowed",
        format!("this path does not take {m}"),
    )
    .into_response()
}

/// A method as a metric label: the standard ones by name, every other as `other`, so a client
/// cannot grow the series without bound.
fn metric_method(m: &Method) -> &'static str {
    match *m {
        Method::GET => "GET",
        Method::HEAD => "HEAD",
        Method::POST => "POST",
        Method::PUT => "PUT",
        Method::DELETE => "DELETE",
        Method::OPTIONS => "OPTIONS",
        Method::PATCH => "PATCH",
        _ => "other",
    }
}

/// Counts requests by method, route and status for `/metrics`.
async fn count(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let method = metric_method(req.method()).to_string();
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map_or_else(|| "unmatched".to_string(), |m| m.as_str().to_string());
    let r = next.run(req).await;
    s.counters.request(method, route, r.status().as_u16());
    r
}

/// `GET /ws`: telemetry and events.
async fn ws(State(s): State<AppState>, headers: HeaderMap, up: WebSocketUpgrade) -> Response {
    if !s.access.origin_allowed(&headers) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden_origin",
            "this origin may not open the console's WebSocket",
        )
        .into_response();
    }
    let joined = match s.streams.join() {
        Ok(j) => j,
        Err(e) => return ApiError::from(e).into_response(),
    };
    // Subscribed before the upgrade: nothing sent after the hello's status is missed.
    let rx = s.streams.batches();
    let host = headers
        .get(axum::http::header::HOST)
        .and_then(|h| h.to_str().ok())
        .map(str::to_string);
    up.max_message_size(crate::stream::subscribe::MAX_MESSAGE)
        .max_frame_size(crate::stream::subscribe::MAX_MESSAGE)
        .on_upgrade(move |socket| client(s, socket, rx, joined, host))
}

/// Sends one message; false when the client is gone or its send has been blocked for the
/// timeout (a reader that stalled: it is closed, so it parks nothing and holds no slot).
async fn send(
    tx: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    m: Message,
    timeout: Duration,
) -> bool {
    matches!(tokio::time::timeout(timeout, tx.send(m)).await, Ok(Ok(())))
}

/// Closes a client with a reason (1008) through the closing handshake: reads until the
/// client's close (its pongs too, so that no unread data turns the close into a reset), at
/// most 2 s.
async fn close(
    tx: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    inbound: &mut futures_util::stream::SplitStream<WebSocket>,
    reason: String,
    timeout: Duration,
) {
    let close = axum::extract::ws::CloseFrame {
        code: axum::extract::ws::close_code::POLICY,
        reason: reason.into(),
    };
    if send(tx, Message::Close(Some(close)), timeout).await {
        let reply = async {
            while let Some(Ok(m)) = inbound.next().await {
                if matches!(m, Message::Close(_)) {
                    break;
                }
            }
        };
        let _ = tokio::time::timeout(Duration::from_secs(2), reply).await;
    }
}

/// One WebSocket client: the hello, then its events (in order, from its own queue, first)
/// and the telemetry batches (lost whole when it lags, and told so), pings, until it goes,
/// stalls for the send timeout, or overflows its event queue (closed with a reason).
async fn client(
    s: AppState,
    socket: WebSocket,
    mut rx: broadcast::Receiver<FrameBytes>,
    (_client, mut events): (Client, tokio::sync::mpsc::Receiver<EventFrame>),
    host: Option<String>,
) {
    let t = s.cfg.limits.ws_send_timeout;
    let (mut tx, mut inbound) = socket.split();
    let kind = s.kind();
    let rate_hz = s.live.rate_hz();
    let hello = Frame::Hello(wire::Hello {
        rig: kind.name(),
        rate_hz,
        batch_hz: crate::stream::clients::BATCH_HZ,
        channels: wire::ChannelInfo::of(kind),
        strategies: wire::names::strategies(kind),
        axes: wire::Axis::of(kind),
        status: s.status_for(host.as_deref()),
    });
    let mut budget = crate::stream::subscribe::Budget::new();
    let mut ok = send(&mut tx, Message::Text(hello.text().into()), t).await;
    let mut ping = tokio::time::interval(Duration::from_secs(15));
    let mut last_pong = tokio::time::Instant::now();
    while ok {
        tokio::select! {
            biased;
            e = events.recv() => match e {
                Some(frame) => ok = send(&mut tx, Message::Text(frame.text), t).await,
                None => {
                    // The hub dropped this client's queue: it fell a whole queue of events
                    // behind. Closed, with the reason, rather than left missing events.
                    let reason = format!(
                        "more than {} events behind; reconnect",
                        crate::stream::clients::EVENT_QUEUE
                    );
                    close(&mut tx, &mut inbound, reason, t).await;
                    break;
                }
            },
            f = rx.recv() => match f {
                Ok(frame) => ok = send(&mut tx, Message::Text(frame), t).await,
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    s.counters.ws_dropped.fetch_add(n, Ordering::Relaxed);
                    let m = Frame::Lagged { missed: n }.text();
                    ok = send(&mut tx, Message::Text(m.into()), t).await;
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            m = inbound.next() => match m {
                Some(Ok(Message::Pong(_))) => last_pong = tokio::time::Instant::now(),
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(Message::Ping(_))) => {}
                Some(Ok(m)) => {
                    if !budget.take() {
                        let reason = format!(
                            "more than {} messages a second; reconnect",
                            crate::stream::subscribe::MESSAGE_REFILL_HZ
                        );
                        close(&mut tx, &mut inbound, reason, t).await;
                        break;
                    }
                    let text = match &m {
                        Message::Text(text) => text.as_str(),
                        _ => "a binary message",
                    };
                    let reply = match crate::stream::subscribe::parse(text, kind, rate_hz) {
                        Ok(key) => {
                            rx = if key.is_full(kind) {
                                s.streams.batches()
                            } else {
                                s.streams.subscription(kind, &key)
                            };
                            crate::stream::subscribe::confirmation(&key, kind, rate_hz)
                        }
                        Err(refused) => refused.frame(),
                    };
                    ok = send(&mut tx, Message::Text(reply.text().into()), t).await;
                }
            },
            _ = ping.tick() => {
                if last_pong.elapsed() > Duration::from_secs(45) {
                    break;
                }
                ok = send(&mut tx, Message::Ping(Vec::new().into()), t).await;
            }
        }
    }
}

/// Opens the rig's I/O for a `--plant` spec.
pub fn open_rig(
    cfg: &Config,
    params: PlantParams,
    seed: u64,
) -> Result<Box<dyn RigIo>, ServeError> {
    Ok(match cfg.plant.parse::<PlantSpec>()? {
        PlantSpec::Sim => Box::new(SimRig::new(cfg.rig, params, seed, cfg.rate_hz)?),
        PlantSpec::Udp(addr) => {
            let key = cfg.rig_key.as_ref().ok_or(ServeError::NoRigKey)?;
            Box::new(UdpRig::connect(cfg.rig, addr, key, Duration::from_secs(3))?)
        }
        PlantSpec::Ethercat(iface) => {
            use controller::ethercat::master::EthercatRig;
            let rig = EthercatRig::connect(iface, params, cfg.rate_hz, cfg.fieldbus)?;
            eprintln!("labconsole: {}", rig.summary());
            Box::new(rig)
        }
    })
}

/// Why the console cannot start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// The `--plant` spec is refused.
    #[error(transparent)]
    Plant(#[from] controller::live::plant::PlantSpecError),
    /// The simulated plant cannot be built with these parameters.
    #[error(transparent)]
    Sim(#[from] controller::plant::PlantError),
    /// A UDP rig without the protocol's key.
    #[error("--plant udp://... needs --rig-key-file (the rig protocol's shared key)")]
    NoRigKey,
    /// The UDP rig does not answer or refuses.
    #[error(transparent)]
    Udp(#[from] controller::live::udp::ConnectError),
    /// The EtherCAT chain does not come up, or is not the rig's.
    #[error(transparent)]
    Ethercat(#[from] controller::ethercat::master::ConnectError),
    /// The TLS certificate or key.
    #[error(transparent)]
    Tls(#[from] crate::edge::net::TlsError),
    /// The listener has no local address.
    #[error("the listener has no address: {0}")]
    Listener(std::io::Error),
    /// The store cannot be opened or read.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
    /// The control loop cannot start.
    #[error(transparent)]
    Live(#[from] controller::live::StartError),
    /// The operating system refused one of the console's threads.
    #[error("cannot start the {0} thread: {1}")]
    Thread(&'static str, std::io::Error),
}

/// Runs the console: the control thread (idle, holding home) from start-up, the hub, the trial
/// worker and the HTTP server on `listener`, until `shutdown` resolves; then stops them all.
pub async fn serve(
    cfg: Config,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let tls = match &cfg.tls {
        Some(t) => Some(crate::edge::net::tls_acceptor(&t.cert, &t.key)?),
        None => None,
    };
    let local = listener.local_addr().map_err(ServeError::Listener)?;
    let (store, last_run) = open_store(&cfg)?;
    let live = start_live(&cfg)?;
    let fox = bind_foxglove(cfg.foxglove).await;
    let (tx, rx) = std::sync::mpsc::channel();
    let parts = Parts {
        live: live.clone(),
        store: Arc::new(store),
        first_run: last_run + 1,
        local,
        foxglove: fox.as_ref().map(|(_, a)| *a),
        tls: tls.is_some(),
        trials: tx,
    };
    let state = shared_state(cfg, parts);
    catalog::load_uploads(&state);
    // People are read before the first request: a console with people is never open.
    crate::service::control::reload_people(&state).await;
    let clock = tokio::spawn(crate::service::control::clock(state.clone()));
    let s = state.clone();
    let hub_thread = spawn_named("hub", move || hub(s))?;
    let s = state.clone();
    let worker = spawn_named("trials", move || crate::service::trials::worker(s, rx))?;
    let limits = state.cfg.limits.clone();
    let (fox_stop, fox_stopped) = tokio::sync::watch::channel(false);
    let fox_task = fox.map(|(l, _)| {
        let (router, tls, limits) = (
            crate::edge::foxglove::router(state.clone()),
            tls.clone(),
            limits.clone(),
        );
        let mut stopped = fox_stopped.clone();
        tokio::spawn(async move {
            let stop = async move {
                let _ = stopped.wait_for(|s| *s).await;
            };
            crate::edge::net::serve(l, router, tls, &limits, stop).await;
        })
    });
    crate::edge::net::serve(listener, app(state.clone()), tls, &limits, shutdown).await;
    let _ = fox_stop.send(true);
    if let Some(t) = fox_task {
        let _ = t.await;
    }
    state.stopping.store(true, Ordering::SeqCst);
    clock.abort();
    // Close the trial queue so the worker ends after its current trial step.
    state.trials.close();
    let _ = hub_thread.join();
    let _ = worker.join();
    live.shutdown();
    Ok(())
}

/// The store, and the last recorded run's id: run ids continue after it, so a recording is
/// never overwritten.
fn open_store(cfg: &Config) -> Result<(crate::store::Store, u64), ServeError> {
    let store = crate::store::Store::open(&cfg.db)?;
    if store.aborted_on_open > 0 {
        tracing::warn!(
            "{} trials were unfinished when the server last stopped; marked aborted",
            store.aborted_on_open
        );
    }
    let last_run = store.last_recorded_run()?;
    Ok((store, last_run))
}

/// The control thread on the configured rig, idle and disabled.
fn start_live(cfg: &Config) -> Result<Arc<LiveHandle>, ServeError> {
    let io = open_rig(cfg, cfg.params, 1)?;
    let mut live_cfg = LiveConfig::for_rig(cfg.rig);
    live_cfg.rate_hz = cfg.rate_hz;
    live_cfg.gains = api::default_gains(cfg.rig);
    // The IMU cross-check lags the FK pose as the IMU lags (the nominal model's time constant).
    live_cfg.limits.imu_lag_s = cfg.params.sensors.imu_lag;
    Ok(Arc::new(LiveHandle::spawn(live_cfg, io)?))
}

/// The Foxglove endpoint's listener: a busy or refused address is a warning, not a failed
/// start.
async fn bind_foxglove(
    addr: Option<std::net::SocketAddr>,
) -> Option<(tokio::net::TcpListener, std::net::SocketAddr)> {
    let addr = addr?;
    match tokio::net::TcpListener::bind(addr).await {
        Ok(l) => match l.local_addr() {
            Ok(a) => Some((l, a)),
            Err(e) => {
                tracing::warn!("the Foxglove endpoint is off: {e}");
                None
            }
        },
        Err(e) => {
            tracing::warn!("the Foxglove endpoint is off: {addr}: {e}");
            eprintln!("labconsole: warning: the Foxglove endpoint is off ({addr}: {e})");
            None
        }
    }
}

/// What the shared state is made of besides the configuration.
struct Parts {
    live: Arc<LiveHandle>,
    store: Arc<crate::store::Store>,
    first_run: u64,
    local: std::net::SocketAddr,
    foxglove: Option<std::net::SocketAddr>,
    tls: bool,
    trials: std::sync::mpsc::Sender<crate::service::job::Job>,
}

/// The shared state: every service, made once.
fn shared_state(cfg: Config, p: Parts) -> AppState {
    let access =
        |addr| crate::guard::security::Access::new(addr, &cfg.allow_host, &cfg.allow_origin);
    // Open (everyone is the operator) only on loopback without a token; people close it.
    let open = p.local.ip().is_loopback()
        && p.foxglove.is_none_or(|a| a.ip().is_loopback())
        && cfg.operator_token.is_none();
    let scheme = if p.tls { "wss" } else { "ws" };
    AppState(Arc::new(Inner {
        console: crate::service::console::Console::new(
            p.live.clone(),
            api::default_gains(cfg.rig),
            p.first_run,
        ),
        live: p.live,
        recordings: crate::service::recording::live::Recordings::new(
            cfg.rig,
            p.store.clone(),
            cfg.limits.max_recording_bytes,
        ),
        store: p.store,
        streams: crate::stream::streams::Streams::new(cfg.limits.max_ws_clients),
        foxglove_access: p.foxglove.map(access),
        foxglove_url: p.foxglove.map(|a| (scheme, a)),
        uploads: Default::default(),
        backlash: crate::service::backlash::LiveEstimate::new(&cfg.params),
        trials: crate::service::job::TrialQueue::new(p.trials, cfg.max_queued_trials),
        tunes: Default::default(),
        frequency: Default::default(),
        counters: Counters::default(),
        stopping: AtomicBool::new(false),
        injected: Default::default(),
        access: access(p.local),
        people: crate::service::people::People::new(
            cfg.operator_token.as_ref().map(|t| t.expose()),
            cfg.anonymous_viewers,
            open,
        ),
        lease: crate::service::lease::Lease::new(cfg.lease, cfg.lease_idle),
        rate: crate::guard::limits::RateLimit::new(cfg.limits.mutation_rate_limit),
        builds: crate::guard::limits::Builds::new(&cfg.limits),
        cfg,
    }))
}

/// A named thread of the console.
fn spawn_named(
    name: &'static str,
    f: impl FnOnce() + Send + 'static,
) -> Result<std::thread::JoinHandle<()>, ServeError> {
    std::thread::Builder::new()
        .name(name.into())
        .spawn(f)
        .map_err(|e| ServeError::Thread(name, e))
}
