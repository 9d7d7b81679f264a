//! The topics of recordings and of the Foxglove endpoint: which channels go into which JSON
//! message, nested by error source and by leg, and each topic's JSON schema — both from one
//! table, so a message can never disagree with its schema.
//!
//! Values come from the rig's channel table (`crate::doc::channels`), by name: a live sample and a
//! stored series row (the same channels, as `f32`) fill the same [`Row`], and one writer turns a
//! row into each topic's message. Errors are given where the source is sampled every tick
//! (`computed`, `truth`: desired − measured, the sign of the trial metrics); the IMU and the
//! tablet are delayed samples, whose metric compares them with the desired pose at their own
//! sample time, so a per-tick difference would misstate it and is left to the reader.

use crate::doc::channels::channels;
use controller::live::Telemetry;
use controller::rig::RigKind;
use serde_json::{json, Map, Value};
use std::fmt::Write as _;

/// The task-space topic.
pub const TASK: &str = "/labconsole/task";
/// The joint-space topic.
pub const JOINTS: &str = "/labconsole/joints";
/// The controller's internals.
pub const CONTROLLER: &str = "/labconsole/controller";
/// The console's status (the `/ws` status frame).
pub const STATUS: &str = "/labconsole/status";
/// Events (the `/ws` event frames).
pub const EVENTS: &str = "/labconsole/events";

/// Where a field's value comes from.
#[derive(Clone, Copy)]
enum Val {
    /// A channel of the rig, by name.
    Ch(&'static str),
    /// The difference of two channels (a − b).
    Diff(&'static str, &'static str),
}

/// A field of a sample topic: a dotted path in the message (its last part ends in the unit:
/// `_deg`, `_mm`, `_v`) and its value.
struct FieldDef {
    path: &'static str,
    val: Val,
}

const fn f(path: &'static str, val: Val) -> FieldDef {
    FieldDef { path, val }
}

/// The unit a field's name ends in.
fn unit_of(leaf: &str) -> &'static str {
    if leaf.ends_with("_mm") {
        "mm"
    } else if leaf.ends_with("_v") {
        "V"
    } else {
        "deg"
    }
}
use Val::{Ch, Diff};

const MAPAMAN_TASK: &[FieldDef] = &[
    f("desired.roll_deg", Ch("roll_d_deg")),
    f("desired.pitch_deg", Ch("pitch_d_deg")),
    f("desired.heave_mm", Ch("heave_d_mm")),
    f("computed.roll_deg", Ch("roll_fb_deg")),
    f("computed.pitch_deg", Ch("pitch_fb_deg")),
    f("computed.heave_mm", Ch("heave_fb_mm")),
    f("imu.roll_deg", Ch("roll_imu_deg")),
    f("imu.pitch_deg", Ch("pitch_imu_deg")),
    f("truth.roll_deg", Ch("roll_true_deg")),
    f("truth.pitch_deg", Ch("pitch_true_deg")),
    f("truth.heave_mm", Ch("heave_true_mm")),
    f("error.computed.roll_deg", Diff("roll_d_deg", "roll_fb_deg")),
    f(
        "error.computed.pitch_deg",
        Diff("pitch_d_deg", "pitch_fb_deg"),
    ),
    f("error.computed.heave_mm", Diff("heave_d_mm", "heave_fb_mm")),
    f("error.truth.roll_deg", Diff("roll_d_deg", "roll_true_deg")),
    f(
        "error.truth.pitch_deg",
        Diff("pitch_d_deg", "pitch_true_deg"),
    ),
    f("error.truth.heave_mm", Diff("heave_d_mm", "heave_true_mm")),
];

const RRR3_TASK: &[FieldDef] = &[
    f("desired.x_mm", Ch("x_d_mm")),
    f("desired.y_mm", Ch("y_d_mm")),
    f("desired.alpha_deg", Ch("alpha_d_deg")),
    f("tablet.x_mm", Ch("x_tab_mm")),
    f("tablet.y_mm", Ch("y_tab_mm")),
    f("truth.x_mm", Ch("x_true_mm")),
    f("truth.y_mm", Ch("y_true_mm")),
    f("truth.alpha_deg", Ch("alpha_true_deg")),
    f("error.truth.x_mm", Diff("x_d_mm", "x_true_mm")),
    f("error.truth.y_mm", Diff("y_d_mm", "y_true_mm")),
    f(
        "error.truth.alpha_deg",
        Diff("alpha_d_deg", "alpha_true_deg"),
    ),
];

macro_rules! legs {
    ($($leg:literal: $($field:literal = $val:expr),*;)*) => {
        &[$($(f(concat!("leg", $leg, ".", $field), $val)),*),*]
    };
}

const MAPAMAN_JOINTS: &[FieldDef] = legs! {
    "1": "desired_deg" = Ch("j1_d_deg"), "motor_deg" = Ch("j1_motor_deg"), "rocker_deg" = Ch("j1_rocker_deg");
    "2": "desired_deg" = Ch("j2_d_deg"), "motor_deg" = Ch("j2_motor_deg"), "rocker_deg" = Ch("j2_rocker_deg");
    "3": "desired_deg" = Ch("j3_d_deg"), "motor_deg" = Ch("j3_motor_deg"), "rocker_deg" = Ch("j3_rocker_deg");
};
const RRR3_JOINTS: &[FieldDef] = legs! {
    "1": "desired_deg" = Ch("j1_d_deg"), "motor_deg" = Ch("j1_motor_deg");
    "2": "desired_deg" = Ch("j2_d_deg"), "motor_deg" = Ch("j2_motor_deg");
    "3": "desired_deg" = Ch("j3_d_deg"), "motor_deg" = Ch("j3_motor_deg");
};
/// Per leg: the inner loop's command, the outer loops' correction of it (command − desired: the
/// integral and PI terms of the dual and double-dual loops; zero in single loop) and the drive
/// voltage.
const CONTROLLER_LEGS: &[FieldDef] = legs! {
    "1": "command_deg" = Ch("j1_cmd_deg"), "correction_deg" = Diff("j1_cmd_deg", "j1_d_deg"), "voltage_v" = Ch("u1_v");
    "2": "command_deg" = Ch("j2_cmd_deg"), "correction_deg" = Diff("j2_cmd_deg", "j2_d_deg"), "voltage_v" = Ch("u2_v");
    "3": "command_deg" = Ch("j3_cmd_deg"), "correction_deg" = Diff("j3_cmd_deg", "j3_d_deg"), "voltage_v" = Ch("u3_v");
};

/// A resolved value: indices into a [`Row`].
#[derive(Clone, Copy)]
enum Idx {
    One(usize),
    Diff(usize, usize),
}

/// A sample topic of a rig, resolved against its channel table.
pub struct SampleTopic {
    /// Topic name.
    pub topic: &'static str,
    /// Schema name.
    pub schema_name: &'static str,
    fields: Vec<(Vec<&'static str>, &'static str, Idx)>,
}

/// One sample's values: rig time, trajectory time, then every channel of the rig (edge units,
/// NaN where there is none).
pub struct Row {
    /// Rig time (live) or trajectory time (trials), s.
    pub t_s: f64,
    /// Trajectory time of the run, s (NaN outside a run).
    pub run_t_s: f64,
    /// Values in channel order.
    pub vals: Vec<f64>,
    /// Whether the values came from `f32` storage (written with `f32` precision).
    pub single: bool,
}

impl Row {
    /// An empty row for a rig.
    pub fn new(kind: RigKind) -> Row {
        Row {
            t_s: f64::NAN,
            run_t_s: f64::NAN,
            vals: vec![f64::NAN; channels(kind).len()],
            single: false,
        }
    }

    /// Fills the row from a live sample.
    pub fn fill(&mut self, kind: RigKind, t: &Telemetry) {
        self.t_s = t.t_s;
        self.run_t_s = t.run_t_s;
        self.single = false;
        for (v, c) in self.vals.iter_mut().zip(channels(kind)) {
            *v = (c.get)(t);
        }
    }
}

/// The sample topics of a rig: task, joints, controller.
pub fn sample_topics(kind: RigKind) -> Vec<SampleTopic> {
    let (task, joints) = match kind {
        RigKind::Mapaman => (MAPAMAN_TASK, MAPAMAN_JOINTS),
        RigKind::Rrr3 => (RRR3_TASK, RRR3_JOINTS),
    };
    let names: Vec<&str> = channels(kind).iter().map(|c| c.name).collect();
    let at = |n: &str| {
        names
            .iter()
            .position(|c| *c == n)
            .unwrap_or_else(|| panic!("channel {n} is not in the channel table"))
    };
    let resolve = |defs: &[FieldDef]| {
        defs.iter()
            .map(|d| {
                let idx = match d.val {
                    Ch(a) => Idx::One(at(a)),
                    Diff(a, b) => Idx::Diff(at(a), at(b)),
                };
                let path: Vec<&'static str> = d.path.split('.').collect();
                let unit = unit_of(path[path.len() - 1]);
                (path, unit, idx)
            })
            .collect()
    };
    vec![
        SampleTopic {
            topic: TASK,
            schema_name: "labconsole.Task",
            fields: resolve(task),
        },
        SampleTopic {
            topic: JOINTS,
            schema_name: "labconsole.Joints",
            fields: resolve(joints),
        },
        SampleTopic {
            topic: CONTROLLER,
            schema_name: "labconsole.Controller",
            fields: resolve(CONTROLLER_LEGS),
        },
    ]
}

/// A number as JSON (`null` for NaN and infinities), shortest round-trip form.
fn num(out: &mut String, v: f64, single: bool) {
    if !v.is_finite() {
        out.push_str("null");
    } else if single {
        out.push_str(ryu::Buffer::new().format_finite(v as f32));
    } else {
        out.push_str(ryu::Buffer::new().format_finite(v));
    }
}

impl SampleTopic {
    /// Writes the topic's message for `row` into `out` (cleared first).
    pub fn message(&self, row: &Row, out: &mut String) {
        out.clear();
        out.push_str("{\"t_s\":");
        num(out, row.t_s, false);
        out.push_str(",\"run_t_s\":");
        num(out, row.run_t_s, false);
        let mut open: &[&str] = &[];
        // Whether the innermost open object has no member yet (the root has the times).
        let mut first = false;
        for (path, _, idx) in &self.fields {
            let (groups, leaf) = path.split_at(path.len() - 1);
            let common = open.iter().zip(groups).take_while(|(a, b)| a == b).count();
            for _ in common..open.len() {
                out.push('}');
                first = false;
            }
            for g in &groups[common..] {
                if !first {
                    out.push(',');
                }
                let _ = write!(out, "\"{g}\":{{");
                first = true;
            }
            if !first {
                out.push(',');
            }
            first = false;
            let _ = write!(out, "\"{}\":", leaf[0]);
            let v = match *idx {
                Idx::One(i) => row.vals[i],
                Idx::Diff(a, b) => row.vals[a] - row.vals[b],
            };
            num(out, v, row.single);
            open = groups;
        }
        for _ in 0..open.len() {
            out.push('}');
        }
        out.push('}');
    }

    /// The topic's JSON schema.
    pub fn schema(&self) -> Value {
        let mut root = Map::new();
        for (path, unit, _) in &self.fields {
            let mut node = &mut root;
            for g in &path[..path.len() - 1] {
                let obj = node
                    .entry(g.to_string())
                    .or_insert_with(|| json!({"type": "object", "properties": {}}));
                node = obj["properties"].as_object_mut().expect("an object node");
            }
            node.insert(
                path[path.len() - 1].to_string(),
                json!({"type": ["number", "null"], "description": format!("{unit}; null where there was no value")}),
            );
        }
        let mut props = Map::new();
        props.insert(
            "t_s".into(),
            json!({"type": "number", "description": "s: rig time (live), trajectory time (trials)"}),
        );
        props.insert(
            "run_t_s".into(),
            json!({"type": ["number", "null"], "description": "s: trajectory time of the run; null outside a run"}),
        );
        props.extend(root);
        json!({"title": self.schema_name, "type": "object", "properties": props})
    }
}

/// The schema of the status and event topics: the `/ws` frames, tagged by `type`.
pub fn frame_schema(title: &str) -> Value {
    json!({
        "title": title,
        "type": "object",
        "properties": {"type": {"type": "string", "description": "the frame's type, as on /ws"}},
        "required": ["type"],
        "additionalProperties": true
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::live::State;

    fn telemetry() -> Telemetry {
        Telemetry {
            tick: 5,
            t_s: 1.5,
            run_t_s: 0.5,
            state: State::Running,
            x_d: [0.1, -0.05, 0.02],
            theta_d: [0.3, 0.2, 0.1],
            theta_cmd: [0.31, 0.2, 0.1],
            motor: [0.29, 0.2, 0.1],
            rocker: [0.3, f64::NAN, 0.1],
            strut: [0.0; 3],
            x_fb: [0.1, -0.05, 0.019],
            imu: [0.1, -0.05, 0.0],
            tablet: [f64::NAN; 2],
            truth: [0.1, -0.05, 0.02],
            u: [1.0, -2.5, 0.25],
        }
    }

    /// Every key of `msg` (recursively) is in the schema, and every schema leaf in the message.
    fn same_keys(msg: &Value, schema: &Value, path: &str) {
        let props = schema["properties"].as_object().unwrap();
        let obj = msg.as_object().unwrap();
        let (a, b): (Vec<_>, Vec<_>) = (obj.keys().collect(), props.keys().collect());
        assert_eq!(a, b, "keys at {path}");
        for (k, v) in obj {
            if v.is_object() {
                same_keys(v, &props[k], &format!("{path}.{k}"));
            } else {
                assert!(v.is_number() || v.is_null(), "{path}.{k} = {v}");
            }
        }
    }

    #[test]
    fn messages_are_valid_json_matching_their_schemas() {
        for kind in [RigKind::Mapaman, RigKind::Rrr3] {
            let mut row = Row::new(kind);
            row.fill(kind, &telemetry());
            let mut out = String::new();
            for t in sample_topics(kind) {
                t.message(&row, &mut out);
                let msg: Value =
                    serde_json::from_str(&out).unwrap_or_else(|e| panic!("{out}: {e}"));
                same_keys(&msg, &t.schema(), t.topic);
            }
        }
    }

    #[test]
    fn values_are_in_edge_units_with_errors_and_corrections() {
        let kind = RigKind::Mapaman;
        let mut row = Row::new(kind);
        row.fill(kind, &telemetry());
        let mut out = String::new();
        let topics = sample_topics(kind);
        topics[0].message(&row, &mut out);
        let m: Value = serde_json::from_str(&out).unwrap();
        assert!((m["desired"]["roll_deg"].as_f64().unwrap() - 0.1f64.to_degrees()).abs() < 1e-12);
        assert!((m["error"]["computed"]["heave_mm"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        assert_eq!(m["t_s"], 1.5);
        topics[1].message(&row, &mut out);
        let j: Value = serde_json::from_str(&out).unwrap();
        assert!(j["leg2"]["rocker_deg"].is_null(), "NaN is null: {out}");
        topics[2].message(&row, &mut out);
        let c: Value = serde_json::from_str(&out).unwrap();
        assert!(
            (c["leg1"]["correction_deg"].as_f64().unwrap() - 0.01f64.to_degrees()).abs() < 1e-9
        );
        assert_eq!(c["leg2"]["voltage_v"], -2.5);
    }

    #[test]
    fn stored_values_are_written_at_their_own_precision() {
        let kind = RigKind::Rrr3;
        let mut row = Row::new(kind);
        row.fill(kind, &telemetry());
        for v in &mut row.vals {
            *v = f64::from(*v as f32);
        }
        row.single = true;
        let mut out = String::new();
        sample_topics(kind)[2].message(&row, &mut out);
        assert!(out.contains("\"voltage_v\":0.25"), "{out}");
        assert!(!out.contains("00000"), "f32 values printed as f32: {out}");
    }
}
