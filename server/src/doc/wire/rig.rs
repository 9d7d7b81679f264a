//! `GET /api/rig`: axes, units, sensors, strategies, error sources, geometry, plant parameters;
//! and the channel list of the WebSocket hello.

use super::Strategy;
use serde::Serialize;
use std::collections::BTreeMap;
use utoipa::ToSchema;

/// The rig this server runs.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Rig {
    /// `mapaman` or `rrr3`.
    pub rig: &'static str,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Whether the plant is the in-process simulation.
    pub simulated: bool,
    /// The task-space axes, with units.
    pub axes: Vec<Axis>,
    /// The home pose by axis name (edge units).
    #[schema(example = json!({"roll_deg": 0.0, "pitch_deg": 0.0, "heave_mm": 0.0}))]
    pub home: BTreeMap<String, f64>,
    /// The rig's sensors (`motor`, `rocker`, `strut`, `imu`, `tablet`).
    pub sensors: Vec<&'static str>,
    /// The rig's strategies, simplest first.
    pub strategies: Vec<Strategy>,
    /// Who closes the motor loop on this console (`voltage`, `cst`, `csp`: as the status's
    /// `drive_mode`).
    pub drive_mode: &'static str,
    /// The drive modes each strategy runs in, by strategy.
    #[schema(example = json!({"single": ["voltage", "cst", "csp"]}))]
    pub strategy_drive_modes: BTreeMap<&'static str, Vec<&'static str>>,
    /// The error sources of this rig and the metric channels of each.
    pub sources: Sources,
    /// The nominal geometry, mm.
    pub geometry: Geometry,
    /// Every plant parameter, by name (edge units).
    pub plant: BTreeMap<String, PlantParam>,
}

/// A task-space axis.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Axis {
    /// Name with its unit (`roll_deg`, `x_mm`).
    pub name: &'static str,
    /// Its unit (`deg`, `mm`).
    pub unit: &'static str,
}

impl Axis {
    /// The axes of a rig.
    pub fn of(kind: controller::rig::RigKind) -> Vec<Axis> {
        kind.frame()
            .axes
            .iter()
            .map(|a| Axis {
                name: a.name,
                unit: a.unit.name(),
            })
            .collect()
    }
}

/// The error sources a rig has (only those appear), each with its metric channels
/// (`roll_deg`, `path_mm`, ...).
#[derive(Debug, Clone, Default, Serialize, ToSchema)]
pub struct Sources {
    /// FK of the link-side encoders (MaPaMan-I).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub computed: Option<Vec<&'static str>>,
    /// The end-effector IMU (MaPaMan-I).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub imu: Option<Vec<&'static str>>,
    /// The digitiser tablet (3-RRR).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tablet: Option<Vec<&'static str>>,
    /// The simulated plant's true pose.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub truth: Option<Vec<&'static str>>,
}

impl Sources {
    /// The sources of a rig.
    pub fn of(kind: controller::rig::RigKind) -> Self {
        use controller::trial::Source;
        let mut out = Sources::default();
        for (src, chans) in controller::trial::sources(kind) {
            let names = Some(chans.iter().map(|c| c.name).collect());
            match src {
                Source::Computed => out.computed = names,
                Source::Imu => out.imu = names,
                Source::Tablet => out.tablet = names,
                Source::Truth => out.truth = names,
            }
        }
        out
    }
}

/// The nominal geometry of the rig, mm.
#[derive(Debug, Clone, Serialize, ToSchema)]
#[serde(untagged)]
pub enum Geometry {
    /// MaPaMan-I (every leg alike).
    Mapaman {
        /// Radius of the crank (motor) pivots from the base centre.
        r_b_mm: f64,
        /// Crank (= rocker) length.
        l1_mm: f64,
        /// Strut length.
        l2_mm: f64,
        /// Strut pivot offset on the coupler, upwards.
        e_z_mm: f64,
        /// Platform radius.
        r_p_mm: f64,
        /// Platform height at home.
        z0_mm: f64,
    },
    /// The planar 3-RRR.
    Rrr3 {
        /// Architecture parameter of the base (the paper's b).
        b_mm: f64,
        /// Active link length.
        l_mm: f64,
        /// Passive link length.
        r_mm: f64,
        /// Platform side.
        a_mm: f64,
        /// The inverse-kinematics working mode (`+++`).
        working_mode: &'static str,
    },
}

/// A plant parameter's value and meaning.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct PlantParam {
    /// The value (edge unit).
    pub value: Option<f64>,
    /// Its unit.
    pub unit: &'static str,
    /// What it is.
    pub doc: &'static str,
}

/// A telemetry channel of the hello.
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct ChannelInfo {
    /// Name with its unit (`roll_d_deg`, `u1_v`).
    pub name: &'static str,
    /// Its unit.
    pub unit: &'static str,
}

impl ChannelInfo {
    /// The telemetry channels of a rig, in batch order.
    pub fn of(kind: controller::rig::RigKind) -> Vec<ChannelInfo> {
        crate::doc::channels::channels(kind)
            .iter()
            .map(|c| ChannelInfo {
                name: c.name,
                unit: c.unit,
            })
            .collect()
    }
}
