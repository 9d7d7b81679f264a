//! `GET /api/health`, `GET /api/auth`, `GET /api/status` (also what run, stop, pause, resume, e-stop and reset
//! answer, and the `status` frame), and `POST /api/run`'s answer.

use super::{num, State, Strategy};
use serde::Serialize;
use utoipa::ToSchema;

/// `GET /api/auth`: the token given is good.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Auth {
    /// Whether the server has an operator token (false: every client may change things).
    pub token_required: bool,
}

/// `GET /api/health`.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Health {
    /// Always `ok` while the server answers.
    #[schema(example = "ok")]
    pub status: &'static str,
}

/// The live rig's status.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"rig": "mapaman", "plant": "sim", "strategy": "dual", "state": "idle",
    "fault": null, "fault_code": null, "drive": "switch_on_disabled", "drive_mode": "voltage", "estop_seq": 0, "estop_by": null, "loop_delay_ticks": 0,
    "trajectory": null, "run_id": null, "t_s": 0.0, "progress": 0.0,
    "rig_time_s": 12.5, "loop": {"rate_hz": 1000.0, "alive": true, "ticks": 12500, "overruns": 0,
    "missed": 0, "period_us": {"p50": 1000.0, "p99": 1012.0, "max": 1090.0},
    "exec_us": {"p50": 9.1, "p99": 21.0, "max": 48.0}, "telemetry_dropped": 0,
    "realtime": {"sched_fifo": false, "memory_locked": false, "core": null}},
    "telemetry_dropped": 0, "auth_required": true}))]
pub struct Status {
    /// The rig (`mapaman`, `rrr3`).
    pub rig: &'static str,
    /// The plant: `sim`, `udp://HOST:PORT` or `ethercat://IFACE`.
    pub plant: String,
    /// The active strategy.
    pub strategy: Strategy,
    /// The loop's state.
    pub state: State,
    /// The latched fault's sentence in `fault` or `estop`.
    pub fault: Option<String>,
    /// The latched fault's stable code (`communication_lost`, `output_chatter`, ...;
    /// docs/SAFETY.md lists them).
    pub fault_code: Option<&'static str>,
    /// The rig's drive state (CiA 402): `not_ready`, `switch_on_disabled`,
    /// `ready_to_switch_on`, `switched_on`, `operation_enabled`, `quick_stop_active`,
    /// `fault_reaction_active` or `fault`.
    pub drive: &'static str,
    /// Who closes the motor loop: `voltage` (the console, through the voltages it sends: the
    /// in-process plant and the rig protocol), `cst` (EtherCAT cyclic synchronous torque: the
    /// console still closes every loop) or `csp` (EtherCAT cyclic synchronous position: the
    /// drive closes the motor loop on its own gains, the console its outer loops).
    pub drive_mode: &'static str,
    /// E-stops latched so far: a reset sends the count of the status it acted on.
    pub estop_seq: u64,
    /// Who latched the e-stop in force (a person's name, `operator`, `local` on an open
    /// console, or `anonymous`); null when no e-stop is latched.
    pub estop_by: Option<String>,
    /// The loop's delay to the rig, control ticks: the commands the rig has not acknowledged
    /// in its newest frame (0 for the in-process plant).
    pub loop_delay_ticks: u32,
    /// The run's trajectory.
    pub trajectory: Option<String>,
    /// The run in progress.
    pub run_id: Option<u64>,
    /// The run's trajectory time, s (negative during the approach move).
    pub t_s: Option<f64>,
    /// The run's progress, 0..1.
    pub progress: Option<f64>,
    /// Rig time since the control thread started, s.
    pub rig_time_s: Option<f64>,
    /// Loop statistics.
    #[serde(rename = "loop")]
    pub loop_stats: LoopStats,
    /// Telemetry samples the control thread dropped because its ring was full.
    pub telemetry_dropped: u64,
    /// Whether mutating requests need the operator token.
    pub auth_required: bool,
    /// The Foxglove WebSocket endpoint (`ws://HOST:PORT`, `wss://` with TLS), or null when it
    /// is off or its port was busy. An endpoint on every interface (`0.0.0.0`, `[::]`) is
    /// given at the host the request named (`GET /api/status`, the `hello` frame), and is null
    /// in the periodic `status` frames, which no one request asked for.
    pub foxglove: Option<String>,
}

/// The control loop's statistics over its recent window.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct LoopStats {
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Whether the control thread is alive.
    pub alive: bool,
    /// Ticks executed.
    pub ticks: u64,
    /// Ticks that overran their period.
    pub overruns: u64,
    /// Periods missed entirely.
    pub missed: u64,
    /// Tick period percentiles, µs.
    pub period_us: Percentiles,
    /// Tick execution time percentiles, µs.
    pub exec_us: Percentiles,
    /// Telemetry samples dropped.
    pub telemetry_dropped: u64,
    /// What the real-time setup obtained.
    pub realtime: Realtime,
}

/// Percentiles, µs.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

/// What the real-time setup obtained.
#[derive(Debug, Clone, Copy, Serialize, ToSchema)]
pub struct Realtime {
    /// SCHED_FIFO.
    pub sched_fifo: bool,
    /// Memory locked (mlockall).
    pub memory_locked: bool,
    /// The core the control thread is pinned to.
    pub core: Option<usize>,
}

impl Percentiles {
    fn of(p: &controller::live::stats::Percentiles) -> Self {
        let r = |v: f64| (v * 1e6).round() / 1e6;
        Percentiles {
            p50: r(p.p50),
            p99: r(p.p99),
            max: r(p.max),
        }
    }
}

impl LoopStats {
    /// The statistics of a status snapshot.
    pub fn of(st: &controller::live::Status) -> Self {
        let l = &st.loop_stats;
        LoopStats {
            rate_hz: st.rate_hz,
            alive: st.alive,
            ticks: l.ticks,
            overruns: l.overruns,
            missed: l.missed,
            period_us: Percentiles::of(&l.period),
            exec_us: Percentiles::of(&l.exec),
            telemetry_dropped: st.telemetry_dropped,
            realtime: Realtime {
                sched_fifo: st.rt.fifo,
                memory_locked: st.rt.locked,
                core: st.rt.core,
            },
        }
    }
}

impl Status {
    /// The status document of a snapshot, with what only the server knows.
    pub fn of(
        kind: controller::rig::RigKind,
        plant: &str,
        st: &controller::live::Status,
        trajectory: Option<String>,
        auth_required: bool,
    ) -> Self {
        Status {
            rig: kind.name(),
            plant: plant.to_string(),
            strategy: st.strategy.into(),
            state: st.state.into(),
            fault: st.fault.map(|f| f.to_string()),
            fault_code: st.fault.map(|f| f.code()),
            drive: st.drive.name(),
            drive_mode: st.drive_mode.name(),
            estop_seq: st.estop_seq,
            estop_by: None,
            loop_delay_ticks: st.loop_delay_ticks,
            trajectory,
            run_id: st.run_id,
            t_s: num(st.t_s),
            progress: num(st.progress),
            rig_time_s: num(st.rig_time_s),
            loop_stats: LoopStats::of(st),
            telemetry_dropped: st.telemetry_dropped,
            auth_required,
            foxglove: None,
        }
    }
}

/// `POST /api/run`'s answer: the run is accepted.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[schema(example = json!({"run_id": 3, "trajectory": "step"}))]
pub struct RunStarted {
    /// The run's id (in `run` frames and the status).
    pub run_id: u64,
    /// Its trajectory's name.
    pub trajectory: String,
    /// Where its recording will be (`"record": true`), once the run has ended.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<String>,
}

/// The shape of `GET /api/openapi.json`: an OpenAPI 3.1 document. Its members are described
/// by the OpenAPI specification itself, not repeated here.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct OpenApiDocument {
    /// The OpenAPI version, `3.1.0`.
    pub openapi: String,
    /// Title, description and version.
    #[schema(value_type = Object)]
    pub info: serde_json::Value,
    /// Every route.
    #[schema(value_type = Object)]
    pub paths: serde_json::Value,
    /// Schemas and security schemes.
    #[schema(value_type = Object)]
    pub components: serde_json::Value,
}
