//! Every frame the WebSocket `/ws` sends, as one enum: JSON text frames tagged by `type`.
//! The dashboard's list of frame types (`FRAME_TYPES` in `web/api.js`) mirrors it, and a test
//! compares the two. Telemetry batches are serialised once by the hub and shared by every
//! client; every other frame is an event, delivered in order to each client through its own
//! bounded queue (`crate::stream::clients::Clients`).

use super::{Axis, ChannelInfo, State, Status, Strategy, TrialState};
use serde::ser::SerializeMap;
use serde::Serialize;
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// How an event frame is routed (see [`Frame::route`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Route {
    /// A `status` frame: the status channel and topic.
    Status,
    /// A `gains` frame of a strategy: an event, and Foxglove's parameter updates.
    Gains(Strategy),
    /// Any other frame: the events channel and topic.
    Event,
}

/// A WebSocket frame.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Frame {
    /// The first frame on every connection: the rig, its channels and rates, and the status.
    Hello(Hello),
    /// Every telemetry sample since the last batch, in columns (about 50 batches a second).
    Telemetry(TelemetryBatch),
    /// This client fell behind and lost `missed` whole telemetry batches.
    Lagged {
        /// Batches lost.
        missed: u64,
    },
    /// The status, every half second.
    Status(Status),
    /// The loop's state changed.
    State {
        /// The new state.
        state: State,
        /// The latched fault's sentence in `fault` or `estop`.
        fault: Option<String>,
    },
    /// The loop entered `fault` or `estop`: the sentence saying why (after its `state` frame).
    Fault {
        /// `fault` or `estop`.
        state: State,
        /// What tripped, as a sentence.
        fault: String,
        /// Its stable code (`communication_lost`, `output_chatter`, ...).
        code: &'static str,
    },
    /// The active strategy changed.
    Strategy {
        /// The new strategy.
        strategy: Strategy,
    },
    /// A strategy's gains changed: every gain's new value.
    Gains {
        /// The strategy.
        strategy: Strategy,
        /// Values by gain name (null: not a number).
        gains: BTreeMap<&'static str, Option<f64>>,
    },
    /// A live run started or ended.
    Run {
        /// The run.
        run_id: u64,
        /// What happened.
        event: RunEvent,
        /// The fault's sentence when it ended in a fault.
        fault: Option<String>,
        /// When it ended (`completed`, `stopped`, `fault`): its metrics over what it ran,
        /// `{SOURCE: {AXIS: {"rms", "max"}}}` in edge units, as a trial's (`null` when it
        /// started, or ended before a sample was measured).
        #[schema(value_type = Option<BTreeMap<String, BTreeMap<String, super::trials::Stat>>>)]
        metrics: Option<super::trials::MetricsDoc>,
        /// When a `step` run ended: its step response per source and axis, as
        /// `GET /api/runs/{run}`'s `step` (absent otherwise).
        #[serde(skip_serializing_if = "Option::is_none")]
        step: Option<BTreeMap<String, BTreeMap<String, super::trials::StepDoc>>>,
    },
    /// The control thread refused a command (a run start, a pause with no run, ...).
    Rejected {
        /// The run whose start was refused.
        run_id: Option<u64>,
        /// Why, as a sentence.
        message: String,
    },
    /// A trial was queued, progressed or ended.
    Trial {
        /// The trial.
        id: i64,
        /// Its state.
        state: TrialState,
        /// Its progress, 0..1.
        progress: f64,
        /// Why it failed.
        error: Option<String>,
        /// Repeats completed so far, when known.
        completed_repeats: Option<u32>,
    },
    /// The client's `subscribe` was taken: from the next `telemetry` frame on, only these
    /// channels, at most `rate_hz` samples a second each (each bucket's min and max).
    Subscribed {
        /// The channels of every following batch, with units, in order.
        channels: Vec<ChannelInfo>,
        /// Samples per second per channel (at most the `max_rate_hz` asked).
        rate_hz: f64,
    },
    /// The control lease changed hands, or someone joined or left its queue.
    Lease(super::people::LeaseDoc),
    /// The lease's holder has this long left (sent at 5 and 1 minute before the end).
    LeaseWarning {
        /// The holder.
        name: String,
        /// Seconds left.
        left_s: u64,
    },
    /// A client message was refused; nothing changed.
    Error {
        /// `bad_message`, `unknown_channel`, `bad_channels` or `bad_rate`.
        code: &'static str,
        /// What was wrong, as a sentence.
        message: String,
    },
}

/// What happened to a live run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum RunEvent {
    /// It started (its approach move first).
    Started,
    /// It reached the end of its trajectory.
    Completed,
    /// It was stopped.
    Stopped,
    /// A fault ended it.
    Fault,
}

/// The first frame on every connection.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Hello {
    /// `mapaman` or `rrr3`.
    pub rig: &'static str,
    /// Control rate, Hz (samples per second in the batches).
    pub rate_hz: f64,
    /// Telemetry batches per second.
    pub batch_hz: f64,
    /// The channels of every batch, with units, in order.
    pub channels: Vec<ChannelInfo>,
    /// The rig's strategies.
    pub strategies: Vec<Strategy>,
    /// The task-space axes.
    pub axes: Vec<Axis>,
    /// The status now (null only before the control thread's first report).
    pub status: Option<Status>,
}

/// A telemetry batch: `t_s` and one column per channel, all of the same length.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct TelemetryBatch {
    /// Batch number: one more than the last batch sent (a gap is told by `lagged`).
    pub seq: u64,
    /// Rig time of each sample, s.
    pub t_s: Vec<Option<f64>>,
    /// Each channel of the hello by name: its values (edge units; null where the rig has no
    /// such signal).
    #[schema(value_type = BTreeMap<String, Vec<Option<f64>>>)]
    pub channels: Columns,
}

impl TelemetryBatch {
    /// The batch of `samples`, one column per channel of the rig's table
    /// ([`crate::doc::channels::channels`]).
    pub fn of(
        kind: controller::rig::RigKind,
        seq: u64,
        samples: &[controller::live::Telemetry],
    ) -> TelemetryBatch {
        type Get = fn(&controller::live::Telemetry) -> f64;
        let col = |get: Get| samples.iter().map(|s| super::num(get(s))).collect();
        let channels = Columns(
            crate::doc::channels::channels(kind)
                .iter()
                .map(|c| (c.name, col(c.get)))
                .collect(),
        );
        TelemetryBatch {
            seq,
            t_s: col(|s| s.t_s),
            channels,
        }
    }
}

/// Named columns, serialised as a JSON object in the channel table's order.
#[derive(Debug, Clone, Default)]
pub struct Columns(pub Vec<(&'static str, Vec<Option<f64>>)>);

impl Serialize for Columns {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            m.serialize_entry(k, v)?;
        }
        m.end()
    }
}

impl Frame {
    /// Every frame type, as the `type` member names it.
    pub const TYPES: &'static [&'static str] = &[
        "hello",
        "telemetry",
        "lagged",
        "status",
        "state",
        "fault",
        "strategy",
        "gains",
        "run",
        "rejected",
        "trial",
        "subscribed",
        "lease",
        "lease_warning",
        "error",
    ];

    /// This frame's type (an exhaustive match: a new variant must be named here).
    pub fn kind(&self) -> &'static str {
        match self {
            Frame::Hello(_) => "hello",
            Frame::Telemetry(_) => "telemetry",
            Frame::Lagged { .. } => "lagged",
            Frame::Status(_) => "status",
            Frame::State { .. } => "state",
            Frame::Fault { .. } => "fault",
            Frame::Strategy { .. } => "strategy",
            Frame::Gains { .. } => "gains",
            Frame::Run { .. } => "run",
            Frame::Rejected { .. } => "rejected",
            Frame::Trial { .. } => "trial",
            Frame::Subscribed { .. } => "subscribed",
            Frame::Lease(_) => "lease",
            Frame::LeaseWarning { .. } => "lease_warning",
            Frame::Error { .. } => "error",
        }
    }

    /// Where the frame goes among the streams that split event frames: the Foxglove
    /// endpoint's channels and a recording's topics (read off the frame, never its text).
    pub fn route(&self) -> Route {
        match self {
            Frame::Status(_) => Route::Status,
            Frame::Gains { strategy, .. } => Route::Gains(*strategy),
            _ => Route::Event,
        }
    }

    /// A `trial` frame without repeat counts.
    pub fn trial(id: i64, state: TrialState, progress: f64, error: Option<String>) -> Frame {
        Frame::Trial {
            id,
            state,
            progress,
            error,
            completed_repeats: None,
        }
    }

    /// The frame as JSON text.
    pub fn text(&self) -> String {
        // Every member serialises (string keys only, no failing impls); should one ever fail,
        // the client is told so rather than sent nothing.
        serde_json::to_string(self).unwrap_or_else(|e| {
            let told = Frame::Rejected {
                run_id: None,
                message: format!("a frame could not be serialised: {e}"),
            };
            serde_json::to_string(&told).unwrap_or_default()
        })
    }
}

/// The type names the schema of [`Frame`] declares, read from its derived schema (so a new
/// variant shows up here without anyone listing it).
pub fn schema_types() -> Vec<String> {
    let schema =
        serde_json::to_value(<Frame as utoipa::PartialSchema>::schema()).unwrap_or_default();
    let mut out = Vec::new();
    for v in schema["oneOf"].as_array().into_iter().flatten() {
        collect_type_names(v, &mut out);
    }
    out
}

fn collect_type_names(v: &serde_json::Value, out: &mut Vec<String>) {
    if let Some(e) = v["properties"]["type"]["enum"].as_array() {
        out.extend(e.iter().filter_map(|x| x.as_str().map(String::from)));
        return;
    }
    for part in v["allOf"].as_array().into_iter().flatten() {
        collect_type_names(part, out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn web(file: &str) -> String {
        let path = format!("{}/../web/{file}", env!("CARGO_MANIFEST_DIR"));
        std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
    }

    /// The quoted names of a JS array literal that starts after `start`.
    fn js_list(text: &str, start: &str) -> Vec<String> {
        let at = text.find(start).unwrap_or_else(|| panic!("no `{start}`"));
        let rest = &text[at + start.len()..];
        let body = &rest[..rest.find(']').expect("the list ends")];
        body.split(',')
            .map(|x| x.trim().trim_matches('\'').to_string())
            .filter(|x| !x.is_empty())
            .collect()
    }

    #[test]
    fn the_types_are_the_enums_and_the_dashboards() {
        let ours: Vec<String> = Frame::TYPES.iter().map(|t| t.to_string()).collect();
        assert_eq!(
            schema_types(),
            ours,
            "Frame::TYPES is not the enum's variants"
        );
        let page = js_list(&web("api.js"), "export const FRAME_TYPES = [");
        assert_eq!(page, ours, "web/api.js FRAME_TYPES is not the Frame enum");
        let app = web("app.js");
        let on_frame = &app[app.find("function onFrame(").expect("onFrame in app.js")..];
        let on_frame = &on_frame[..on_frame.find("\n}\n").expect("onFrame ends")];
        for t in Frame::TYPES {
            assert!(
                on_frame.contains(&format!("case '{t}':")),
                "onFrame in web/app.js does not handle `{t}` frames"
            );
        }
    }

    #[test]
    fn every_frame_is_tagged_with_its_type() {
        let frames = [
            Frame::Hello(Hello {
                rig: "rrr3",
                rate_hz: 1000.0,
                batch_hz: 50.0,
                channels: ChannelInfo::of(controller::rig::RigKind::Rrr3),
                strategies: super::super::names::strategies(controller::rig::RigKind::Rrr3),
                axes: Axis::of(controller::rig::RigKind::Rrr3),
                status: None,
            }),
            Frame::Telemetry(TelemetryBatch {
                seq: 7,
                t_s: vec![Some(0.001), None],
                channels: Columns(vec![("u1_v", vec![Some(0.5), None])]),
            }),
            Frame::Lagged { missed: 3 },
            Frame::State {
                state: State::Fault,
                fault: Some("stall".into()),
            },
            Frame::Fault {
                state: State::Fault,
                fault: "stall".into(),
                code: "stall",
            },
            Frame::Strategy {
                strategy: Strategy::DoubleDual,
            },
            Frame::Gains {
                strategy: Strategy::Dual,
                gains: [("kpo", Some(0.8)), ("kdo", None)].into_iter().collect(),
            },
            Frame::Run {
                run_id: 2,
                event: RunEvent::Completed,
                fault: None,
                metrics: None,
                step: None,
            },
            Frame::Rejected {
                run_id: Some(2),
                message: "not idle".into(),
            },
            Frame::trial(
                5,
                TrialState::Failed,
                0.5,
                Some("the rig is stopped".into()),
            ),
            Frame::Subscribed {
                channels: ChannelInfo::of(controller::rig::RigKind::Rrr3),
                rate_hz: 50.0,
            },
            Frame::Error {
                code: "unknown_channel",
                message: "no channel `x`".into(),
            },
        ];
        for f in &frames {
            let v: serde_json::Value = serde_json::from_str(&f.text()).unwrap();
            assert_eq!(v["type"], f.kind(), "{v}");
            // The route agrees with the text the clients get.
            match f.route() {
                Route::Status => assert_eq!(v["type"], "status"),
                Route::Gains(st) => {
                    assert_eq!(v["type"], "gains");
                    assert_eq!(v["strategy"], st.name());
                }
                Route::Event => assert!(v["type"] != "status" && v["type"] != "gains", "{v}"),
            }
        }
        let t: serde_json::Value = serde_json::from_str(&frames[1].text()).unwrap();
        assert_eq!(
            t,
            serde_json::json!({"type": "telemetry", "seq": 7, "t_s": [0.001, null],
                "channels": {"u1_v": [0.5, null]}})
        );
        let g: serde_json::Value = serde_json::from_str(&frames[6].text()).unwrap();
        assert_eq!(g["gains"], serde_json::json!({"kdo": null, "kpo": 0.8}));
        assert_eq!(g["strategy"], "dual");
    }
}
