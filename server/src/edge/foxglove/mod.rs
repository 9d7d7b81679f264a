//! The Foxglove WebSocket endpoint (`serve --foxglove ADDR|off`, default 127.0.0.1:8765):
//! live telemetry for Foxglove, Lichtblick and PlotJuggler over `foxglove.websocket.v1`, with
//! the gains as parameters.
//!
//! Written on our own server stack rather than with the Foxglove SDK crate, because the
//! endpoint must keep the console's rules, which the SDK's server does not let us apply: the
//! shared WebSocket client limit (`--max-ws-clients`, a 503 beyond it), the Host and Origin
//! checks, TLS from `--tls-cert` (the SDK brings its own TLS stack and aws-lc), the `/ws`
//! slow-client policy (whole batches lost and the client told, never the control loop slowed),
//! and refusing a parameter set where REST would refuse it. The protocol is small: the part
//! we speak is in [`protocol`]; the topics and schemas are those of the MCAP recordings
//! ([`crate::service::recording::layout`]), so a recording and a live view look the same.
//!
//! Topics: `/labconsole/task`, `/labconsole/joints`, `/labconsole/controller` (one message per
//! control tick, log time = rig time), `/labconsole/status` and `/labconsole/events` (the
//! `/ws` frames). Parameters: `STRATEGY.GAIN`, every gain of the rig; settable by whoever
//! `PUT /api/gains` would take them from (an operator, holding the lease where it is needed;
//! the credential comes with the upgrade: `Authorization: Bearer`, the session cookie, or
//! `?token=` in the URL for clients that cannot set headers), through the same validation and
//! single command, and audited as theirs. Without a credential, sets are taken only on an open
//! console (loopback, no token, no people).
//!
//! A client holds one subscription per channel (a second is refused: subscriptions cannot
//! multiply its bandwidth), its sample messages are held to [`BYTES_PER_S`], and a client that
//! answers no ping for [`PONG_DEADLINE`] is closed.

pub mod protocol;

use crate::doc::wire::frames::Route;
use crate::error::ApiError;
use crate::service::people::Caller;
use crate::service::recording::layout::{
    frame_schema, sample_topics, Row, SampleTopic, EVENTS, STATUS,
};
use crate::service::recording::mcap::ns;
use crate::service::state::AppState;
use crate::stream::clients::EventFrame;
use crate::stream::streams::Client;
use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::State;
use axum::http::{HeaderMap, StatusCode, Uri};
use axum::response::{IntoResponse, Response};
use controller::live::Telemetry;
use controller::strategy::gain_defs;
use futures_util::{SinkExt, StreamExt};
use protocol::{status, ClientMsg, Level, Parameter, ServerMsg, SUBPROTOCOL};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;

/// Channel ids: the three sample topics first, then status and events.
const STATUS_ID: u32 = 4;
const EVENTS_ID: u32 = 5;
/// Requests a client may send per second (a burst as large); more close the connection.
const REQUESTS_PER_S: u32 = 50;
/// Largest request, bytes.
const MAX_REQUEST: usize = 64 * 1024;
/// Subscriptions a client may hold: one per channel.
const MAX_SUBSCRIPTIONS: usize = EVENTS_ID as usize;
/// Sample bytes a client is sent per second at most; beyond, samples wait for the next second
/// (lost, and the client told once a second).
pub const BYTES_PER_S: usize = 8 << 20;
/// How often the endpoint pings.
const PING_EVERY: Duration = Duration::from_secs(10);
/// A client that answered no ping for this long is closed (its slot comes back).
pub const PONG_DEADLINE: Duration = Duration::from_secs(30);

/// The endpoint's router: one WebSocket at `/`, anything else a 404 in the error shape; every
/// answer with the console's security headers.
pub fn router(state: AppState) -> axum::Router {
    let r = axum::Router::new()
        .route("/", axum::routing::get(upgrade))
        .fallback(|| async { ApiError::not_found("the Foxglove endpoint is a WebSocket at /") });
    crate::guard::security::headers(r).with_state(state)
}

/// Who opens the session: the upgrade's `Authorization`, session cookie or `?token=`.
fn caller(
    s: &AppState,
    uri: &Uri,
    headers: &HeaderMap,
    peer: Option<std::net::IpAddr>,
) -> Result<Caller, ApiError> {
    let bad = |e: crate::service::people::BadToken| {
        ApiError::new(StatusCode::UNAUTHORIZED, "unauthorized", e)
    };
    let token = uri
        .query()
        .into_iter()
        .flat_map(|q| q.split('&'))
        .find_map(|kv| kv.strip_prefix("token="));
    if let Some(t) = token {
        let t = percent_decoded(t).ok_or_else(|| bad(crate::service::people::BadToken))?;
        let (person, _) = s
            .people
            .by_token(&t)
            .ok_or_else(|| bad(crate::service::people::BadToken))?;
        return Ok(Caller {
            person: Some(person),
            via: crate::service::people::Via::Token,
            from: peer,
        });
    }
    s.people.caller(headers, peer).map_err(bad)
}

/// A query value with `%XX` escapes decoded (`None` when malformed or not UTF-8).
fn percent_decoded(v: &str) -> Option<String> {
    let b = v.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        if b[i] == b'%' {
            let hex = std::str::from_utf8(b.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(b[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// The upgrade: the Host and Origin rules of `/ws`, the subprotocol, a client slot.
async fn upgrade(
    State(s): State<AppState>,
    uri: Uri,
    headers: HeaderMap,
    peer: Option<axum::Extension<axum::extract::ConnectInfo<std::net::SocketAddr>>>,
    up: Result<WebSocketUpgrade, axum::extract::ws::rejection::WebSocketUpgradeRejection>,
) -> Response {
    let Some(access) = s.foxglove_access.as_ref() else {
        return ApiError::not_found("the Foxglove endpoint is off").into_response();
    };
    if let Err(e) = access.check_host(&uri, &headers) {
        return e.into_response();
    }
    if !access.origin_allowed(&headers) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden_origin",
            "this origin may not open the console's Foxglove endpoint (see --allow-origin)",
        )
        .into_response();
    }
    let who = match caller(&s, &uri, &headers, peer.map(|p| p.0 .0.ip())) {
        Ok(c) => c,
        Err(e) => return e.into_response(),
    };
    if who.person.is_none() && !s.people.anonymous_viewers() {
        return ApiError::new(
            StatusCode::UNAUTHORIZED,
            "unauthorized",
            "sign in first: this console needs a person's token (?token=TOKEN in the URL)",
        )
        .into_response();
    }
    let up = match up {
        Ok(u) => u,
        Err(e) => {
            return ApiError::bad_request(format!("the Foxglove endpoint is a WebSocket: {e}"))
                .into_response()
        }
    };
    let offered = headers
        .get_all(axum::http::header::SEC_WEBSOCKET_PROTOCOL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .any(|p| p.trim() == SUBPROTOCOL);
    if !offered {
        return ApiError::bad_request(format!(
            "the Foxglove endpoint speaks the WebSocket subprotocol {SUBPROTOCOL}; ask for it"
        ))
        .into_response();
    }
    let joined = match s.streams.join() {
        Ok(j) => j,
        Err(e) => return ApiError::from(e).into_response(),
    };
    let samples = s.streams.samples();
    up.protocols([SUBPROTOCOL])
        .max_message_size(MAX_REQUEST)
        .max_frame_size(MAX_REQUEST)
        .on_upgrade(move |socket| session(s, socket, samples, joined, who))
}

/// Every parameter name of the rig, `STRATEGY.GAIN`.
fn all_parameters(s: &AppState) -> Vec<String> {
    let kind = s.kind();
    kind.strategies()
        .iter()
        .flat_map(|st| {
            gain_defs(kind, *st)
                .iter()
                .map(move |d| format!("{}.{}", st.name(), d.name))
        })
        .collect()
}

/// The current value of a parameter, if it names a gain of the rig.
fn parameter(s: &AppState, name: &str) -> Option<Parameter> {
    let kind = s.kind();
    let (sname, gain) = name.split_once('.')?;
    let st = kind.strategy(sname).ok()?;
    let v = s.console.gains()[st].get(kind, st, gain)?;
    Some(Parameter {
        name: name.to_string(),
        value: serde_json::json!(v),
        kind: Some("float64".into()),
    })
}

/// Applies a `setParameters` request as `PUT /api/gains` would, for whom it would: all or
/// nothing.
fn set_parameters(s: &AppState, who: &Caller, params: &[Parameter]) -> Result<(), SetError> {
    crate::edge::api::guard::may_command(s, who).map_err(SetError::NotAllowed)?;
    let mut body: BTreeMap<String, BTreeMap<String, f64>> = BTreeMap::new();
    for p in params {
        let name: String = p.name.chars().take(60).collect();
        let Some((st, gain)) = p.name.split_once('.') else {
            return Err(SetError::NotParameter(name));
        };
        let Some(v) = p.value.as_f64().filter(|v| v.is_finite()) else {
            return Err(SetError::NotNumber(name));
        };
        body.entry(st.to_string())
            .or_default()
            .insert(gain.to_string(), v);
    }
    crate::edge::api::apply_gains(s, &body).map_err(SetError::Gains)
}

/// Why a `setParameters` request changed nothing.
#[derive(Debug, thiserror::Error)]
enum SetError {
    /// This session may not command the rig (REST would refuse too).
    #[error("setting gains is refused: {}", .0.message)]
    NotAllowed(crate::error::ApiError),
    /// A name that is not `STRATEGY.GAIN`.
    #[error("`{0}` is not a parameter; they are STRATEGY.GAIN")]
    NotParameter(String),
    /// A value that is not a finite number.
    #[error("{0} must be a number")]
    NotNumber(String),
    /// The gains were refused as `PUT /api/gains` refuses them.
    #[error("{}", .0.message)]
    Gains(crate::error::ApiError),
}

/// One client's session state.
struct Session {
    /// Subscription ids per channel id.
    subs: HashMap<u32, Vec<u32>>,
    /// Subscription id → channel id.
    by_id: HashMap<u32, u32>,
    /// Parameter names the client wants updates of.
    param_subs: BTreeSet<String>,
    /// Requests in the current second, and when it began.
    window: (tokio::time::Instant, u32),
    /// Who opened the session.
    who: Caller,
    /// Sample bytes sent in the current second, when it began, and whether the client was
    /// told of samples held back in it.
    bytes: (tokio::time::Instant, usize, bool),
    /// A set's audit row, written by the session's loop.
    audit: Option<crate::store::AuditRow>,
}

/// What a session sends next.
enum Out {
    Text(String),
    Binary(Vec<u8>),
    Ping,
}

impl Session {
    fn subscribed(&self, channel: u32) -> &[u32] {
        self.subs.get(&channel).map_or(&[], Vec::as_slice)
    }

    /// One sample as a message on every subscription of each topic (the row filled once, only
    /// when some topic is subscribed).
    fn sample(
        &mut self,
        kind: controller::rig::RigKind,
        topics: &[SampleTopic],
        t: &Telemetry,
        (row, buf): (&mut Row, &mut String),
        out: &mut Vec<Out>,
    ) {
        let at = ns(t.t_s);
        let mut filled = false;
        let now = tokio::time::Instant::now();
        if now.duration_since(self.bytes.0) >= Duration::from_secs(1) {
            self.bytes = (now, 0, false);
        }
        if self.bytes.1 >= BYTES_PER_S {
            if !self.bytes.2 {
                self.bytes.2 = true;
                out.push(Out::Text(status(
                    Level::Warning,
                    &format!("more than {BYTES_PER_S} bytes of samples a second: samples are held back until the next second"),
                )));
            }
            return;
        }
        for (topic, id) in topics.iter().zip(1u32..) {
            let subs = self.subs.get(&id).map_or(&[][..], Vec::as_slice);
            if subs.is_empty() {
                continue;
            }
            if !filled {
                row.fill(kind, t);
                filled = true;
            }
            topic.message(row, buf);
            self.bytes.1 += (buf.len() + 13) * subs.len();
            for sub in subs {
                out.push(Out::Binary(protocol::message_data(
                    *sub,
                    at,
                    buf.as_bytes(),
                )));
            }
        }
    }

    /// Handles a request; what to send back.
    fn request(&mut self, s: &AppState, text: &str, out: &mut Vec<Out>) {
        let m = match ClientMsg::parse(text) {
            Ok(m) => m,
            Err(e) => return out.push(Out::Text(status(Level::Error, &e.to_string()))),
        };
        match m {
            ClientMsg::Subscribe { subscriptions } => {
                for sub in subscriptions {
                    if !(1..=EVENTS_ID).contains(&sub.channel_id) {
                        out.push(Out::Text(status(
                            Level::Error,
                            &format!("no channel {}", sub.channel_id),
                        )));
                    } else if let Some(held) = self.subscribed(sub.channel_id).first() {
                        out.push(Out::Text(status(
                            Level::Error,
                            &format!(
                                "channel {} is already subscribed (subscription {held}): one \
                                 subscription per channel",
                                sub.channel_id
                            ),
                        )));
                    } else if self.by_id.contains_key(&sub.id) {
                        out.push(Out::Text(status(
                            Level::Error,
                            &format!("subscription {} is already in use", sub.id),
                        )));
                    } else if self.by_id.len() >= MAX_SUBSCRIPTIONS {
                        out.push(Out::Text(status(
                            Level::Error,
                            &format!("a client holds at most {MAX_SUBSCRIPTIONS} subscriptions"),
                        )));
                    } else {
                        self.by_id.insert(sub.id, sub.channel_id);
                        self.subs.entry(sub.channel_id).or_default().push(sub.id);
                    }
                }
            }
            ClientMsg::Unsubscribe { subscription_ids } => {
                for id in subscription_ids {
                    if let Some(ch) = self.by_id.remove(&id) {
                        if let Some(v) = self.subs.get_mut(&ch) {
                            v.retain(|x| *x != id);
                        }
                    }
                }
            }
            ClientMsg::GetParameters {
                parameter_names,
                id,
            } => {
                let names = if parameter_names.is_empty() {
                    all_parameters(s)
                } else {
                    parameter_names
                };
                let params: Vec<Parameter> = names.iter().filter_map(|n| parameter(s, n)).collect();
                out.push(Out::Text(
                    ServerMsg::ParameterValues {
                        parameters: &params,
                        id: id.as_deref(),
                    }
                    .text(),
                ));
            }
            ClientMsg::SetParameters { parameters, id } => {
                let r = set_parameters(s, &self.who, &parameters);
                let names: Vec<&str> = parameters
                    .iter()
                    .map(|p| p.name.as_str())
                    .take(20)
                    .collect();
                self.audit = Some(crate::store::AuditRow {
                    at_unix: crate::service::audit::unix_now(),
                    who: self.who.name().map(str::to_string),
                    role: self.who.role(),
                    from: self.who.from.map(|ip| ip.to_string()),
                    action: "gains".into(),
                    status: if r.is_ok() { 200 } else { 409 },
                    detail: match &r {
                        Ok(()) => format!("foxglove: set {}", names.join(", ")),
                        Err(e) => format!("foxglove: refused: {e}"),
                    },
                });
                if let Err(e) = r {
                    out.push(Out::Text(status(Level::Error, &e.to_string())));
                }
                if id.is_some() {
                    let params: Vec<Parameter> = parameters
                        .iter()
                        .filter_map(|p| parameter(s, &p.name))
                        .collect();
                    out.push(Out::Text(
                        ServerMsg::ParameterValues {
                            parameters: &params,
                            id: id.as_deref(),
                        }
                        .text(),
                    ));
                }
            }
            ClientMsg::SubscribeParameterUpdates { parameter_names } => {
                let names = if parameter_names.is_empty() {
                    all_parameters(s)
                } else {
                    parameter_names
                };
                let known = all_parameters(s);
                self.param_subs
                    .extend(names.into_iter().filter(|n| known.contains(n)));
            }
            ClientMsg::UnsubscribeParameterUpdates { parameter_names } => {
                if parameter_names.is_empty() {
                    self.param_subs.clear();
                }
                for n in parameter_names {
                    self.param_subs.remove(&n);
                }
            }
        }
    }

    /// A `/ws` frame: on the status or events channel, and a gains frame as parameter updates.
    fn frame(&self, s: &AppState, frame: &EventFrame, now_ns: u64, out: &mut Vec<Out>) {
        let text = frame.text.as_str();
        let channel = match frame.route {
            Route::Status => STATUS_ID,
            Route::Gains(_) | Route::Event => EVENTS_ID,
        };
        for sub in self.subscribed(channel) {
            out.push(Out::Binary(protocol::message_data(
                *sub,
                now_ns,
                text.as_bytes(),
            )));
        }
        if let Route::Gains(strategy) = frame.route {
            let st = strategy.name();
            let params: Vec<Parameter> = self
                .param_subs
                .iter()
                .filter(|n| n.split_once('.').is_some_and(|(a, _)| a == st))
                .filter_map(|n| parameter(s, n))
                .collect();
            if !params.is_empty() {
                out.push(Out::Text(
                    ServerMsg::ParameterValues {
                        parameters: &params,
                        id: None,
                    }
                    .text(),
                ));
            }
        }
    }
}

/// Sends what is queued, as one flush; false when the client is gone or its send stayed
/// blocked for the timeout (it is closed, like a stalled `/ws` client).
async fn flush(
    tx: &mut futures_util::stream::SplitSink<WebSocket, Message>,
    out: &mut Vec<Out>,
    timeout: Duration,
) -> bool {
    if out.is_empty() {
        return true;
    }
    let send = async {
        for m in out.drain(..) {
            let m = match m {
                Out::Text(t) => Message::Text(t.into()),
                Out::Binary(b) => Message::Binary(b.into()),
                Out::Ping => Message::Ping(Default::default()),
            };
            tx.feed(m).await?;
        }
        tx.flush().await
    };
    matches!(tokio::time::timeout(timeout, send).await, Ok(Ok(())))
}

/// One client: server info and the channels, then its subscriptions' messages, parameter
/// The channels advertised: every sample topic, then the status and the events.
fn channels(topics: &[SampleTopic]) -> Vec<protocol::Channel> {
    let mut channels: Vec<protocol::Channel> = topics
        .iter()
        .zip(1u32..)
        .map(|(t, id)| protocol::Channel {
            id,
            topic: t.topic.to_string(),
            encoding: "json",
            schema_name: t.schema_name.to_string(),
            schema: t.schema().to_string(),
            schema_encoding: "jsonschema",
        })
        .collect();
    for (id, topic, title) in [
        (STATUS_ID, STATUS, "labconsole.Status"),
        (EVENTS_ID, EVENTS, "labconsole.Event"),
    ] {
        channels.push(protocol::Channel {
            id,
            topic: topic.to_string(),
            encoding: "json",
            schema_name: title.to_string(),
            schema: frame_schema(title).to_string(),
            schema_encoding: "jsonschema",
        });
    }
    channels
}

/// A session's first messages: the server's info and its channels.
fn hello(s: &AppState, client: u64, topics: &[SampleTopic]) -> Vec<Out> {
    let kind = s.kind();
    let metadata = BTreeMap::from([
        ("rig".to_string(), kind.name().to_string()),
        ("plant".to_string(), s.live.plant().to_string()),
        ("rate_hz".to_string(), s.live.rate_hz().to_string()),
        ("version".to_string(), crate::VERSION.to_string()),
    ]);
    let session_id = format!("labconsole-{}-{client}", std::process::id());
    vec![
        Out::Text(
            ServerMsg::ServerInfo {
                name: "labconsole",
                capabilities: &["parameters", "parametersSubscribe"],
                supported_encodings: &[],
                metadata: &metadata,
                session_id: &session_id,
            }
            .text(),
        ),
        Out::Text(
            ServerMsg::Advertise {
                channels: &channels(topics),
            }
            .text(),
        ),
    ]
}

/// answers and updates, until it goes, stalls, floods, or falls an event queue behind.
async fn session(
    s: AppState,
    socket: WebSocket,
    mut samples: broadcast::Receiver<Arc<Vec<Telemetry>>>,
    (client, mut events): (Client, tokio::sync::mpsc::Receiver<EventFrame>),
    who: Caller,
) {
    let timeout = s.cfg.limits.ws_send_timeout;
    let kind = s.kind();
    let (mut tx, mut inbound) = socket.split();
    let topics = sample_topics(kind);
    let mut out = hello(&s, client.id(), &topics);
    let mut sess = Session {
        subs: HashMap::new(),
        by_id: HashMap::new(),
        param_subs: BTreeSet::new(),
        window: (tokio::time::Instant::now(), 0),
        who,
        bytes: (tokio::time::Instant::now(), 0, false),
        audit: None,
    };
    let mut ok = flush(&mut tx, &mut out, timeout).await;
    let (mut row, mut buf) = (Row::new(kind), String::with_capacity(1024));
    let mut last_ns = 0;
    let mut ping = tokio::time::interval(PING_EVERY);
    let mut last_pong = tokio::time::Instant::now();
    while ok {
        tokio::select! {
            biased;
            e = events.recv() => match e {
                Some(frame) => sess.frame(&s, &frame, last_ns, &mut out),
                None => {
                    out.push(Out::Text(status(Level::Error, &format!(
                        "more than {} events behind; reconnect", crate::stream::clients::EVENT_QUEUE))));
                    let _ = flush(&mut tx, &mut out, timeout).await;
                    break;
                }
            },
            b = samples.recv() => match b {
                Ok(batch) => {
                    for t in batch.iter() {
                        last_ns = ns(t.t_s);
                        sess.sample(kind, &topics, t, (&mut row, &mut buf), &mut out);
                    }
                }
                Err(broadcast::error::RecvError::Lagged(n)) => {
                    s.counters.ws_dropped.fetch_add(n, Ordering::Relaxed);
                    out.push(Out::Text(status(Level::Warning, &format!(
                        "{n} telemetry batches were lost: this client is slower than the stream"))));
                }
                Err(broadcast::error::RecvError::Closed) => break,
            },
            m = inbound.next() => match m {
                Some(Ok(Message::Text(t))) => {
                    let now = tokio::time::Instant::now();
                    if now.duration_since(sess.window.0) >= Duration::from_secs(1) {
                        sess.window = (now, 0);
                    }
                    sess.window.1 += 1;
                    if sess.window.1 > REQUESTS_PER_S {
                        out.push(Out::Text(status(Level::Error, &format!(
                            "more than {REQUESTS_PER_S} requests in a second; closed"))));
                        let _ = flush(&mut tx, &mut out, timeout).await;
                        break;
                    }
                    sess.request(&s, t.as_str(), &mut out);
                    if let Some(row) = sess.audit.take() {
                        s.audit(row).await;
                    }
                }
                Some(Ok(Message::Pong(_))) => last_pong = tokio::time::Instant::now(),
                Some(Ok(Message::Binary(_))) => out.push(Out::Text(status(
                    Level::Error, "this server takes no client messages (no clientPublish)"))),
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            },
            _ = ping.tick() => {
                if last_pong.elapsed() > PONG_DEADLINE {
                    break;
                }
                out.push(Out::Ping);
            }
        }
        ok = flush(&mut tx, &mut out, timeout).await;
    }
}
