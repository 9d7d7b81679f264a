//! `/ws` subscriptions: a client's `subscribe` message, checked; the registry of distinct
//! subscriptions the hub feeds; and the streaming min/max decimator behind each.
//!
//! The hub serialises the full stream once per batch for every client that did not subscribe
//! (as before). Clients that subscribed to the same channels at the same rate share one
//! [`Subscription`]: the hub decimates and serialises its frame once per batch, whatever the
//! number of its clients, and fans it out through the subscription's own broadcast channel (the
//! same lag policy as the full stream). A subscription nobody listens to any more is dropped
//! by the hub at its next batch.
//!
//! Decimation works in buckets of `n = ⌊2·rate/R⌋` samples (at least 2): each bucket gives two
//! rows, at its first and last sample time, and each channel's two values are the bucket's
//! minimum and maximum in the order they happened (null when the bucket has no number), so a
//! spike survives and every channel gets at most `R` samples per second. Counting samples
//! rather than rig seconds keeps a glitching clock from changing the rate.

use crate::doc::channels::{self, ChannelDef};
use crate::doc::wire::frames::Columns;
use crate::doc::wire::{ChannelInfo, Frame, TelemetryBatch};
use crate::stream::clients::{FrameBytes, CLIENT_QUEUE};
use crate::sync::lock;
use controller::live::Telemetry;
use controller::rig::RigKind;
use serde::Deserialize;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;

/// Largest client message, bytes (the socket refuses longer ones and closes, 1009).
pub const MAX_MESSAGE: usize = 4096;
/// Client messages allowed in a burst; they come back at [`MESSAGE_REFILL_HZ`] a second.
pub const MESSAGE_BURST: f64 = 16.0;
/// Client messages per second allowed in the long run; a client above it is closed (1008).
pub const MESSAGE_REFILL_HZ: f64 = 4.0;
/// Smallest `max_rate_hz`, samples per second per channel.
pub const MIN_RATE_HZ: f64 = 1.0;

/// A client's message budget: a token bucket of [`MESSAGE_BURST`] refilled at
/// [`MESSAGE_REFILL_HZ`].
#[derive(Debug)]
pub struct Budget {
    tokens: f64,
    last: std::time::Instant,
}

impl Budget {
    /// A full bucket.
    pub fn new() -> Self {
        Budget {
            tokens: MESSAGE_BURST,
            last: std::time::Instant::now(),
        }
    }

    /// Takes one message's token; false when the client is over its budget.
    pub fn take(&mut self) -> bool {
        let now = std::time::Instant::now();
        let refill = now.duration_since(self.last).as_secs_f64() * MESSAGE_REFILL_HZ;
        self.tokens = (self.tokens + refill).min(MESSAGE_BURST);
        self.last = now;
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

impl Default for Budget {
    fn default() -> Self {
        Self::new()
    }
}

/// A message from a `/ws` client.
#[derive(Debug, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
enum ClientMsg {
    Subscribe {
        #[serde(default)]
        channels: Option<Vec<String>>,
        #[serde(default)]
        max_rate_hz: Option<f64>,
    },
}

/// A checked subscription: channel indices into the rig's table (ascending, distinct) and the
/// bucket size. Two clients with the same key share one [`Subscription`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Key {
    /// Channels, as indices into [`channels::channels`], ascending.
    pub channels: Vec<usize>,
    /// Samples per bucket (2: no decimation).
    pub bucket: usize,
}

impl Key {
    /// Whether this is the full stream (every channel, every sample).
    pub fn is_full(&self, kind: RigKind) -> bool {
        self.bucket <= 2 && self.channels.len() == channels::channels(kind).len()
    }

    /// Samples per second per channel this key sends at the control rate `rate_hz`.
    pub fn rate_hz(&self, rate_hz: f64) -> f64 {
        2.0 * rate_hz / self.bucket as f64
    }
}

/// A refused client message: an `error` frame's code and sentence.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// `bad_message`, `unknown_channel`, `bad_channels` or `bad_rate`.
    pub code: &'static str,
    /// What was wrong, as a sentence.
    pub message: String,
}

impl Refusal {
    fn new(code: &'static str, message: impl Into<String>) -> Self {
        Refusal {
            code,
            message: message.into(),
        }
    }

    /// The `error` frame telling the client.
    pub fn frame(&self) -> Frame {
        Frame::Error {
            code: self.code,
            message: self.message.clone(),
        }
    }
}

/// Parses and checks a client's text message for the rig `kind` at control rate `rate_hz`.
pub fn parse(text: &str, kind: RigKind, rate_hz: f64) -> Result<Key, Refusal> {
    // An object first: serde would take `["subscribe"]` for a tagged enum too.
    let msg: ClientMsg = serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(text)
        .and_then(|o| serde_json::from_value(serde_json::Value::Object(o)))
        .map_err(|e| {
        Refusal::new(
            "bad_message",
            format!(
                "a client message is a JSON object {{\"type\":\"subscribe\",\"channels\":[...],\"max_rate_hz\":R}}: {}",
                trajectories::quote(&e.to_string())
            ),
        )
    })?;
    let ClientMsg::Subscribe {
        channels: names,
        max_rate_hz,
    } = msg;
    let table = channels::channels(kind);
    let mut idx: Vec<usize> = match names {
        None => (0..table.len()).collect(),
        Some(names) => {
            if names.is_empty() {
                return Err(Refusal::new(
                    "bad_channels",
                    "`channels` names no channel; leave it out for every channel",
                ));
            }
            let mut idx = Vec::with_capacity(names.len());
            for n in &names {
                match table.iter().position(|c| c.name == n.as_str()) {
                    Some(i) => idx.push(i),
                    None => {
                        return Err(Refusal::new(
                            "unknown_channel",
                            format!(
                                "this rig has no channel {} (the hello lists them)",
                                trajectories::quote(n)
                            ),
                        ))
                    }
                }
            }
            idx
        }
    };
    idx.sort_unstable();
    idx.dedup();
    let rate = max_rate_hz.unwrap_or(rate_hz);
    if !(rate.is_finite() && (MIN_RATE_HZ..=rate_hz).contains(&rate)) {
        return Err(Refusal::new(
            "bad_rate",
            format!(
                "`max_rate_hz` must be a number of samples per second from {MIN_RATE_HZ} to {rate_hz} (the control rate), not {rate}"
            ),
        ));
    }
    // Rounded up, so that 2·rate/bucket ≤ R (less a hair for a ratio that is whole).
    let bucket = ((2.0 * rate_hz / rate - 1e-9).ceil() as usize).max(2);
    Ok(Key {
        channels: idx,
        bucket,
    })
}

/// The `subscribed` frame confirming `key`.
pub fn confirmation(key: &Key, kind: RigKind, rate_hz: f64) -> Frame {
    let all = ChannelInfo::of(kind);
    Frame::Subscribed {
        channels: key.channels.iter().map(|&i| all[i].clone()).collect(),
        rate_hz: key.rate_hz(rate_hz),
    }
}

/// One channel's extremes in the bucket so far: (value, position in the bucket).
#[derive(Debug, Clone, Copy, Default)]
struct Extremes {
    min: Option<(f64, usize)>,
    max: Option<(f64, usize)>,
}

impl Extremes {
    fn add(&mut self, v: f64, k: usize) {
        if !v.is_finite() {
            return;
        }
        if self.min.is_none_or(|(m, _)| v < m) {
            self.min = Some((v, k));
        }
        if self.max.is_none_or(|(m, _)| v > m) {
            self.max = Some((v, k));
        }
    }

    /// The two values in the order they happened (nulls when there was no number).
    fn pair(&self) -> [Option<f64>; 2] {
        match (self.min, self.max) {
            (Some((a, i)), Some((b, j))) if i <= j => [Some(a), Some(b)],
            (Some((a, _)), Some((b, _))) => [Some(b), Some(a)],
            _ => [None, None],
        }
    }
}

/// The streaming decimator of one subscription: the bucket being filled, carried across
/// batches.
struct Decimator {
    defs: Vec<&'static ChannelDef>,
    bucket: usize,
    filled: usize,
    t: (f64, f64),
    ext: Vec<Extremes>,
    seq: u64,
}

impl Decimator {
    fn new(kind: RigKind, key: &Key) -> Self {
        let table = channels::channels(kind);
        let defs: Vec<_> = key.channels.iter().map(|&i| table[i]).collect();
        Decimator {
            ext: vec![Extremes::default(); defs.len()],
            defs,
            bucket: key.bucket,
            filled: 0,
            t: (f64::NAN, f64::NAN),
            seq: 0,
        }
    }

    /// The frame of the buckets `samples` complete, or `None` when they complete none.
    fn feed(&mut self, samples: &[Telemetry]) -> Option<Frame> {
        let rows = 2 * (self.filled + samples.len()) / self.bucket;
        let mut t_s = Vec::with_capacity(rows);
        let mut cols: Vec<Vec<Option<f64>>> = vec![Vec::with_capacity(rows); self.defs.len()];
        for s in samples {
            if self.filled == 0 {
                self.t.0 = s.t_s;
            }
            self.t.1 = s.t_s;
            for (e, d) in self.ext.iter_mut().zip(&self.defs) {
                e.add((d.get)(s), self.filled);
            }
            self.filled += 1;
            if self.filled == self.bucket {
                t_s.extend([
                    crate::doc::wire::num(self.t.0),
                    crate::doc::wire::num(self.t.1),
                ]);
                for (e, c) in self.ext.iter_mut().zip(cols.iter_mut()) {
                    c.extend(e.pair());
                    *e = Extremes::default();
                }
                self.filled = 0;
            }
        }
        if t_s.is_empty() {
            return None;
        }
        self.seq += 1;
        Some(Frame::Telemetry(TelemetryBatch {
            seq: self.seq,
            t_s,
            channels: Columns(self.defs.iter().map(|d| d.name).zip(cols).collect()),
        }))
    }
}

/// One distinct subscription: its key, its decimator (only the hub locks it) and the
/// broadcast channel of its frames.
pub struct Subscription {
    key: Key,
    decimator: Mutex<Decimator>,
    tx: broadcast::Sender<FrameBytes>,
}

/// The distinct subscriptions of the connected clients.
#[derive(Default)]
pub struct Subscriptions {
    subs: Mutex<Vec<Arc<Subscription>>>,
}

impl Subscriptions {
    /// A receiver of `key`'s frames: the existing subscription's, or a new one's.
    pub fn join(&self, kind: RigKind, key: &Key) -> broadcast::Receiver<FrameBytes> {
        let mut subs = lock(&self.subs);
        if let Some(s) = subs.iter().find(|s| s.key == *key) {
            return s.tx.subscribe();
        }
        let (tx, rx) = broadcast::channel(CLIENT_QUEUE);
        subs.push(Arc::new(Subscription {
            decimator: Mutex::new(Decimator::new(kind, key)),
            key: key.clone(),
            tx,
        }));
        rx
    }

    /// Distinct subscriptions with at least one client.
    pub fn len(&self) -> usize {
        lock(&self.subs).len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The hub's part, once per batch: forgets subscriptions nobody listens to, then decimates
    /// and serialises each remaining one's frame once and sends it to its clients.
    pub fn feed(&self, samples: &[Telemetry]) {
        let live: Vec<Arc<Subscription>> = {
            let mut subs = lock(&self.subs);
            subs.retain(|s| s.tx.receiver_count() > 0);
            subs.clone()
        };
        for s in live {
            if let Some(frame) = lock(&s.decimator).feed(samples) {
                let _ = s.tx.send(FrameBytes::from(frame.text()));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::live::State;

    const RATE: f64 = 1000.0;

    fn sample(tick: u64, u1: f64) -> Telemetry {
        let z = [0.0; 3];
        Telemetry {
            tick,
            t_s: tick as f64 * 1e-3,
            run_t_s: f64::NAN,
            state: State::Idle,
            x_d: z,
            theta_d: z,
            theta_cmd: z,
            motor: z,
            rocker: z,
            strut: z,
            x_fb: z,
            imu: z,
            tablet: [0.0; 2],
            truth: z,
            u: [u1, 0.0, 0.0],
        }
    }

    fn refusal(text: &str) -> &'static str {
        parse(text, RigKind::Mapaman, RATE).unwrap_err().code
    }

    #[test]
    fn subscriptions_are_checked() {
        let k = parse(
            r#"{"type":"subscribe","channels":["u1_v","roll_d_deg","u1_v"],"max_rate_hz":50}"#,
            RigKind::Mapaman,
            RATE,
        )
        .unwrap();
        let table = channels::channels(RigKind::Mapaman);
        let names: Vec<_> = k.channels.iter().map(|&i| table[i].name).collect();
        assert_eq!(names, ["roll_d_deg", "u1_v"], "table order, no duplicates");
        assert_eq!(k.bucket, 40);
        assert_eq!(k.rate_hz(RATE), 50.0);
        let all = parse(r#"{"type":"subscribe"}"#, RigKind::Mapaman, RATE).unwrap();
        assert!(all.is_full(RigKind::Mapaman));
        // 450 samples/s does not divide 2000: buckets of 5, 400/s (at most the rate asked).
        let odd = parse(
            r#"{"type":"subscribe","max_rate_hz":450}"#,
            RigKind::Rrr3,
            RATE,
        )
        .unwrap();
        assert_eq!((odd.bucket, odd.rate_hz(RATE)), (5, 400.0));

        let e = parse(
            r#"{"type":"subscribe","channels":["roll_d_deg","x_d_mm"]}"#,
            RigKind::Mapaman,
            RATE,
        )
        .unwrap_err();
        assert_eq!(e.code, "unknown_channel");
        assert!(e.message.contains("x_d_mm"), "{}", e.message);
        assert_eq!(
            refusal(r#"{"type":"subscribe","channels":[]}"#),
            "bad_channels"
        );
        for rate in [
            "-5", "0", "0.5", "1000.5", "1e300", "1e999", "\"fast\"", "NaN",
        ] {
            let m = format!(r#"{{"type":"subscribe","max_rate_hz":{rate}}}"#);
            let code = refusal(&m);
            assert!(
                code == "bad_rate" || code == "bad_message",
                "{rate}: {code}"
            );
        }
        assert_eq!(
            refusal(r#"{"type":"subscribe","max_rate_hz":-1}"#),
            "bad_rate"
        );
        for bad in [
            "",
            "null",
            "[]",
            r#"["subscribe"]"#,
            "subscribe",
            r#"{"type":"unsubscribe"}"#,
            r#"{"channels":["u1_v"]}"#,
            r#"{"type":"subscribe","channels":"u1_v"}"#,
            r#"{"type":"subscribe","extra":1}"#,
        ] {
            assert_eq!(refusal(bad), "bad_message", "{bad}");
        }
        // User text is quoted and cut in the sentence.
        let long = format!(
            r#"{{"type":"subscribe","channels":["{}\u001b[31m"]}}"#,
            "x".repeat(500)
        );
        let e = parse(&long, RigKind::Mapaman, RATE).unwrap_err();
        assert!(
            e.message.len() < 200 && !e.message.contains('\u{1b}'),
            "{}",
            e.message
        );
    }

    #[test]
    fn decimation_keeps_each_buckets_extremes_in_order_across_batches() {
        let key = parse(
            r#"{"type":"subscribe","channels":["u1_v"],"max_rate_hz":500}"#,
            RigKind::Mapaman,
            RATE,
        )
        .unwrap();
        assert_eq!(key.bucket, 4);
        let mut d = Decimator::new(RigKind::Mapaman, &key);
        let v: Vec<f64> = "0 5 1 0 2 -4 NaN 1 NaN NaN"
            .split(' ')
            .map(|x| x.parse().unwrap())
            .collect();
        let s: Vec<_> = v
            .iter()
            .enumerate()
            .map(|(i, &x)| sample(i as u64, x))
            .collect();
        // Three samples: no bucket yet.
        assert!(d.feed(&s[..3]).is_none());
        let Some(Frame::Telemetry(b)) = d.feed(&s[3..]) else {
            panic!("a frame")
        };
        assert_eq!(b.seq, 1);
        assert_eq!(
            b.t_s,
            [0.0, 0.003, 0.004, 0.007].map(Some).to_vec(),
            "the first and last time of each bucket"
        );
        let (name, col) = &b.channels.0[0];
        assert_eq!(*name, "u1_v");
        // Bucket 0: its min 0 (first) before its max 5; bucket 1: its max 2 before its
        // min -4.
        assert_eq!(col, &vec![Some(0.0), Some(5.0), Some(2.0), Some(-4.0)]);
        // The last two samples (NaN) wait, then a bucket of NaN only is null.
        let Some(Frame::Telemetry(b)) = d.feed(&[sample(10, f64::NAN), sample(11, f64::NAN)])
        else {
            panic!("a frame")
        };
        assert_eq!(b.seq, 2);
        assert_eq!(b.channels.0[0].1, vec![None, None]);
    }

    #[test]
    fn one_subscription_per_key_dropped_when_nobody_listens() {
        let subs = Subscriptions::default();
        let kind = RigKind::Mapaman;
        let k = parse(
            r#"{"type":"subscribe","channels":["u1_v"],"max_rate_hz":50}"#,
            kind,
            RATE,
        )
        .unwrap();
        let mut a = subs.join(kind, &k);
        let mut b = subs.join(kind, &k);
        assert_eq!(subs.len(), 1);
        let samples: Vec<_> = (0..40).map(|i| sample(i, i as f64)).collect();
        subs.feed(&samples);
        let (fa, fb) = (a.try_recv().unwrap(), b.try_recv().unwrap());
        assert_eq!(fa.as_str(), fb.as_str());
        assert!(
            fa.as_str().contains(r#""u1_v":[0.0,39.0]"#),
            "{}",
            fa.as_str()
        );
        drop((a, b));
        subs.feed(&samples);
        assert!(subs.is_empty());
    }
}
