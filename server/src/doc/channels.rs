//! Telemetry channels at the edge: names with units (`roll_d_deg`, `j2_motor_deg`, `u1_v`), the
//! WebSocket batches and the CSV sample series both use this one table.

use controller::live::{State, Telemetry};
use controller::rig::RigKind;
use controller::trial::Sample;

/// One channel: name, unit, and how to read it (edge units) from a telemetry sample.
pub struct ChannelDef {
    /// Name with unit.
    pub name: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// Reader.
    pub get: fn(&Telemetry) -> f64,
}

const fn c(name: &'static str, unit: &'static str, get: fn(&Telemetry) -> f64) -> ChannelDef {
    ChannelDef { name, unit, get }
}

fn deg(v: f64) -> f64 {
    v.to_degrees()
}
fn mm(v: f64) -> f64 {
    v * 1e3
}

macro_rules! joints {
    ($field:ident, $a:literal, $b:literal, $c:literal) => {
        [
            c($a, "deg", |t| deg(t.$field[0])),
            c($b, "deg", |t| deg(t.$field[1])),
            c($c, "deg", |t| deg(t.$field[2])),
        ]
    };
}

const MAPAMAN_TASK: [ChannelDef; 13] = [
    c("roll_d_deg", "deg", |t| deg(t.x_d[0])),
    c("pitch_d_deg", "deg", |t| deg(t.x_d[1])),
    c("heave_d_mm", "mm", |t| mm(t.x_d[2])),
    c("roll_fb_deg", "deg", |t| deg(t.x_fb[0])),
    c("pitch_fb_deg", "deg", |t| deg(t.x_fb[1])),
    c("heave_fb_mm", "mm", |t| mm(t.x_fb[2])),
    c("roll_imu_deg", "deg", |t| deg(t.imu[0])),
    c("pitch_imu_deg", "deg", |t| deg(t.imu[1])),
    c("roll_true_deg", "deg", |t| deg(t.truth[0])),
    c("pitch_true_deg", "deg", |t| deg(t.truth[1])),
    c("heave_true_mm", "mm", |t| mm(t.truth[2])),
    c("u1_v", "V", |t| t.u[0]),
    c("u2_v", "V", |t| t.u[1]),
];
const RRR3_TASK: [ChannelDef; 10] = [
    c("x_d_mm", "mm", |t| mm(t.x_d[0])),
    c("y_d_mm", "mm", |t| mm(t.x_d[1])),
    c("alpha_d_deg", "deg", |t| deg(t.x_d[2])),
    c("x_tab_mm", "mm", |t| mm(t.tablet[0])),
    c("y_tab_mm", "mm", |t| mm(t.tablet[1])),
    c("x_true_mm", "mm", |t| mm(t.truth[0])),
    c("y_true_mm", "mm", |t| mm(t.truth[1])),
    c("alpha_true_deg", "deg", |t| deg(t.truth[2])),
    c("u1_v", "V", |t| t.u[0]),
    c("u2_v", "V", |t| t.u[1]),
];
const U3: ChannelDef = c("u3_v", "V", |t| t.u[2]);
const J_D: [ChannelDef; 3] = joints!(theta_d, "j1_d_deg", "j2_d_deg", "j3_d_deg");
const J_CMD: [ChannelDef; 3] = joints!(theta_cmd, "j1_cmd_deg", "j2_cmd_deg", "j3_cmd_deg");
const J_MOTOR: [ChannelDef; 3] = joints!(motor, "j1_motor_deg", "j2_motor_deg", "j3_motor_deg");
const J_ROCKER: [ChannelDef; 3] =
    joints!(rocker, "j1_rocker_deg", "j2_rocker_deg", "j3_rocker_deg");

/// The channels of a rig, in a fixed order.
pub fn channels(kind: RigKind) -> Vec<&'static ChannelDef> {
    let mut v: Vec<&'static ChannelDef> = Vec::new();
    match kind {
        RigKind::Mapaman => v.extend(MAPAMAN_TASK.iter()),
        RigKind::Rrr3 => v.extend(RRR3_TASK.iter()),
    }
    v.push(&U3);
    v.extend(J_D.iter());
    v.extend(J_CMD.iter());
    v.extend(J_MOTOR.iter());
    if kind == RigKind::Mapaman {
        v.extend(J_ROCKER.iter());
    }
    v
}

/// A trial sample as a telemetry sample (so one channel table serves both).
pub fn from_sample(s: &Sample) -> Telemetry {
    let nan3 = [f64::NAN; 3];
    Telemetry {
        tick: 0,
        t_s: s.t,
        run_t_s: s.t,
        state: State::Running,
        x_d: s.x_d,
        theta_d: s.out.theta_d,
        theta_cmd: s.out.theta_cmd,
        motor: s.frame.motor,
        rocker: s.frame.rocker.unwrap_or(nan3),
        strut: s.frame.strut.unwrap_or(nan3),
        x_fb: s.out.x_fb.unwrap_or(nan3),
        imu: s.frame.imu.map_or(nan3, |i| i.value),
        tablet: s.frame.tablet.map_or([f64::NAN; 2], |t| t.value),
        truth: s.truth.pose,
        u: s.out.u,
    }
}

/// The CSV header of sample series: `strategy,repeat,t_s,` then the channels.
pub fn csv_header(kind: RigKind) -> String {
    let mut h = String::from("strategy,repeat,t_s");
    for c in channels(kind) {
        h.push(',');
        h.push_str(c.name);
    }
    h.push('\n');
    h
}
