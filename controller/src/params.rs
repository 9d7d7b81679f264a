//! Plant parameters: every one with a unit, a default and a source, and overridable by name.
//!
//! Names in [`PLANT_PARAMS`] carry their edge unit (`backlash_deg`, `tol_mm`); values set and
//! read through the table are in that unit and converted to SI here, in one place.

use crate::rig::RigKind;
use crate::spec::SpecError;

/// Geared DC motor and gearhead of one joint (MODELS.md §4.2). SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveParams {
    /// Torque constant k_t = back-EMF constant k_e, N·m/A (23.4e-3: maxon RE 25 118743).
    pub k_t: f64,
    /// Terminal resistance, Ω (2.18: datasheet).
    pub r: f64,
    /// Terminal inductance, H (0.238e-3: datasheet).
    pub l: f64,
    /// Rotor + gear-input inertia, kg·m² (1.11e-6: datasheet + assumption).
    pub j_m: f64,
    /// Motor viscous friction, N·m·s/rad (7.9e-7: 65 % of the no-load loss).
    pub b_m: f64,
    /// Motor Coulomb friction, N·m (0.22e-3: 35 % of the no-load loss).
    pub tau_cm: f64,
    /// Gear ratio (66: planetary GP 32 C class, typical).
    pub n: f64,
    /// Gear efficiency (0.70: typical for three stages).
    pub eta: f64,
    /// Total backlash at the output, rad (1.0°: between GP 26 B 1.6° and GP 32 BZ 0.5°).
    pub backlash: f64,
    /// Gear contact stiffness at the output, N·m/rad (1000: assumption, ≈ 100 Hz mode).
    pub k_g: f64,
    /// Gear contact damping at the output, N·m·s/rad (0.5: assumption).
    pub c_g: f64,
    /// Amplifier voltage limit, V (12: the winding's nominal voltage).
    pub v_max: f64,
    /// Latency of the command path (transport plus drive), s: a voltage acts this long after
    /// the loop sent it (0: the in-process twin's ideal path; at most [`MAX_COMMAND_DELAY_S`]).
    pub command_delay: f64,
}

/// The longest command delay the twin models, s.
pub const MAX_COMMAND_DELAY_S: f64 = 0.1;

impl Default for DriveParams {
    fn default() -> Self {
        DriveParams {
            k_t: 23.4e-3,
            r: 2.18,
            l: 0.238e-3,
            j_m: 1.11e-6,
            b_m: 7.9e-7,
            tau_cm: 0.22e-3,
            n: 66.0,
            eta: 0.70,
            backlash: 1.0f64.to_radians(),
            k_g: 1000.0,
            c_g: 0.5,
            v_max: 12.0,
            command_delay: 0.0,
        }
    }
}

/// Link side and payload (assumptions, MODELS.md §4.2).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkParams {
    /// Link inertia per joint about its axis, kg·m² (MaPaMan 5e-3, 3-RRR 3e-3).
    pub j_l: f64,
    /// Link viscous friction, N·m·s/rad (1e-3).
    pub b_l: f64,
    /// Link Coulomb friction, N·m (MaPaMan 0.03, 3-RRR 0.02: the first release's guess; the
    /// `paper` preset fits it, see `presets`).
    pub tau_cl: f64,
    /// Link Stribeck friction: the static friction's excess over `tau_cl`, N·m (0: none). The
    /// friction level is τ_c + τ_s / (1 + (q̇/v_s)²), a rational Stribeck curve (one division
    /// per step instead of an exponential; the same breakaway and the same fall to τ_c).
    pub tau_sl: f64,
    /// Stribeck velocity v_s, rad/s (0.02 rad/s ≈ 1.1°/s: typical for lubricated bearings).
    pub w_s: f64,
    /// Platform mass, kg (MaPaMan 2.0, 3-RRR 0.3).
    pub m_p: f64,
    /// Platform inertia about its first task rotation axis (roll), kg·m² (0.015).
    pub i_xx: f64,
    /// Platform inertia about pitch (MaPaMan) or yaw α (3-RRR), kg·m² (0.015 / 1.6e-3).
    pub i_yy: f64,
    /// Passive link mass (3-RRR), lumped half at each end, kg (0.1).
    pub m_passive: f64,
    /// Gravity, m/s² (9.81 on MaPaMan; the 3-RRR is horizontal, so 0).
    pub g: f64,
}

/// Sensors (MODELS.md §4.3).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorParams {
    /// Motor-shaft encoder counts per revolution (1024: 256 CPT quadrature, 0.35° at the motor).
    pub motor_counts: f64,
    /// Quantise the motor encoder at `motor_counts` per revolution of the output instead.
    pub motor_on_output: bool,
    /// Rocker and strut encoder resolution, rad (0.25°: 360 CPR quadrature).
    pub link_res: f64,
    /// IMU resolution, rad (0.05°).
    pub imu_res: f64,
    /// IMU per-run bias standard deviation, rad (0.5°), clipped to ±`imu_bias_max`.
    pub imu_bias_sd: f64,
    /// IMU bias clip, rad (1.0°: the paper's stated accuracy).
    pub imu_bias_max: f64,
    /// IMU white noise, rad (0.1°).
    pub imu_noise: f64,
    /// IMU bias random walk, rad/√s (0.01°/√s).
    pub imu_walk: f64,
    /// IMU first-order lag, s (0.01).
    pub imu_lag: f64,
    /// IMU sample rate, Hz (100).
    pub imu_rate: f64,
    /// Tablet resolution, m (0.025 mm; assumed, the paper gives none).
    pub tablet_res: f64,
    /// Tablet noise, m (0.05 mm; assumed).
    pub tablet_noise: f64,
    /// Tablet sample rate, Hz (100; assumed).
    pub tablet_rate: f64,
    /// Rocker encoder zero errors per joint, rad (0: perfect homing). MaPaMan-I only.
    pub rocker_zero: [f64; 3],
    /// Joint zero errors per joint (the motor encoder's homing offset, at the link), rad.
    /// 3-RRR only.
    pub joint_zero: [f64; 3],
    /// Tablet registration: rotation of the tablet's frame against the task frame, rad (0).
    pub tablet_rot: f64,
    /// Tablet registration: scale of the tablet's readings (1).
    pub tablet_scale: f64,
    /// Tablet registration: offset of the tablet's origin, m (0, 0).
    pub tablet_offset: [f64; 2],
}

impl Default for SensorParams {
    fn default() -> Self {
        SensorParams {
            motor_counts: 1024.0,
            motor_on_output: false,
            link_res: 0.25f64.to_radians(),
            imu_res: 0.05f64.to_radians(),
            imu_bias_sd: 0.5f64.to_radians(),
            imu_bias_max: 1.0f64.to_radians(),
            imu_noise: 0.1f64.to_radians(),
            imu_walk: 0.01f64.to_radians(),
            imu_lag: 0.01,
            imu_rate: 100.0,
            tablet_res: 0.025e-3,
            tablet_noise: 0.05e-3,
            tablet_rate: 100.0,
            rocker_zero: [0.0; 3],
            joint_zero: [0.0; 3],
            tablet_rot: 0.0,
            tablet_scale: 1.0,
            tablet_offset: [0.0; 2],
        }
    }
}

/// Mechanism errors: the plant is built with these, the controller knows only the nominal
/// geometry (MODELS.md §4.4, "error injection").
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MechParams {
    /// Seed of the fabrication errors. A rig is one build: it stays the same across repeats,
    /// while each repeat's seed changes the noise, encoder phases and IMU bias.
    pub seed: u64,
    /// Fabrication tolerance on every length and pivot location, m (0.4 mm), uniform ±.
    pub tol: f64,
    /// Strut-encoder zero error, rad (0.25°), uniform ± per leg.
    pub strut_zero: f64,
}

/// Everything the simulated plant needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantParams {
    /// The rig these parameters describe (some parameters exist on one rig only).
    pub kind: RigKind,
    /// Drives (the same model on every joint).
    pub drive: DriveParams,
    /// Link side and payload.
    pub link: LinkParams,
    /// Sensors.
    pub sensors: SensorParams,
    /// Mechanism errors.
    pub mech: MechParams,
    /// Physics integration rate, Hz (10 000; the controller rate must divide it).
    pub physics_hz: f64,
}

impl PlantParams {
    /// The first release's plant of a rig: every calibration parameter neutral (the `ideal`
    /// preset).
    pub fn ideal(kind: RigKind) -> PlantParams {
        let link = match kind {
            RigKind::Mapaman => LinkParams {
                j_l: 5e-3,
                b_l: 1e-3,
                tau_cl: 0.03,
                tau_sl: 0.0,
                w_s: 0.02,
                m_p: 2.0,
                i_xx: 0.015,
                i_yy: 0.015,
                m_passive: 0.0,
                g: 9.81,
            },
            RigKind::Rrr3 => LinkParams {
                j_l: 3e-3,
                b_l: 1e-3,
                tau_cl: 0.02,
                tau_sl: 0.0,
                w_s: 0.02,
                m_p: 0.3,
                i_xx: 0.0,
                i_yy: 1.6e-3,
                m_passive: 0.1,
                g: 0.0,
            },
        };
        PlantParams {
            kind,
            drive: DriveParams::default(),
            link,
            sensors: SensorParams::default(),
            mech: MechParams {
                seed: 1,
                tol: 0.4e-3,
                strut_zero: 0.25f64.to_radians(),
            },
            physics_hz: 10_000.0,
        }
    }
}

/// One overridable plant parameter.
pub struct ParamDef {
    /// Name with its edge unit, as `--set` and the REST API take it.
    pub name: &'static str,
    /// Edge unit as text.
    pub unit: &'static str,
    /// What it is.
    pub doc: &'static str,
    /// Smallest accepted value (edge unit).
    pub min: f64,
    /// Largest accepted value (edge unit).
    pub max: f64,
    /// Reads the value in the edge unit.
    pub get: fn(&PlantParams) -> f64,
    /// Writes a value given in the edge unit.
    pub set: fn(&mut PlantParams, f64),
    /// The one rig it exists on (`None`: both).
    pub only: Option<RigKind>,
}

/// A per-joint zero error in degrees: `sensors.FIELD[K]`, on one rig.
macro_rules! zero_error {
    ($name:literal, $doc:literal, $field:ident, $k:literal, $rig:expr) => {
        ParamDef {
            name: $name,
            unit: "deg",
            doc: $doc,
            min: -3.0,
            max: 3.0,
            get: |p| p.sensors.$field[$k].to_degrees(),
            set: |p, v| p.sensors.$field[$k] = v.to_radians(),
            only: Some($rig),
        }
    };
}

/// Every plant parameter that can be overridden by name.
pub const PLANT_PARAMS: &[ParamDef] = &[
    ParamDef {
        name: "backlash_deg",
        unit: "deg",
        doc: "total gearhead backlash at the output",
        min: 0.0,
        max: 10.0,
        get: |p| p.drive.backlash.to_degrees(),
        set: |p, v| p.drive.backlash = v.to_radians(),
        only: None,
    },
    ParamDef {
        name: "gear_ratio",
        unit: "1",
        doc: "gear ratio N",
        min: 5.0,
        max: 500.0,
        get: |p| p.drive.n,
        set: |p, v| p.drive.n = v,
        only: None,
    },
    ParamDef {
        name: "gear_efficiency",
        unit: "1",
        doc: "gear efficiency η",
        min: 0.3,
        max: 1.0,
        get: |p| p.drive.eta,
        set: |p, v| p.drive.eta = v,
        only: None,
    },
    ParamDef {
        name: "gear_stiffness_nm_per_rad",
        unit: "N·m/rad",
        doc: "gear contact stiffness at the output",
        min: 50.0,
        max: 20_000.0,
        get: |p| p.drive.k_g,
        set: |p, v| p.drive.k_g = v,
        only: None,
    },
    ParamDef {
        name: "v_max",
        unit: "V",
        doc: "amplifier voltage limit",
        min: 1.0,
        max: 48.0,
        get: |p| p.drive.v_max,
        set: |p, v| p.drive.v_max = v,
        only: None,
    },
    ParamDef {
        name: "command_delay_ms",
        unit: "ms",
        doc: "latency of the command path, transport plus drive (a loop's measured delay: the status's loop_delay_ticks)",
        min: 0.0,
        max: MAX_COMMAND_DELAY_S * 1e3,
        get: |p| p.drive.command_delay * 1e3,
        set: |p, v| p.drive.command_delay = v * 1e-3,
        only: None,
    },
    ParamDef {
        name: "link_inertia_kgm2",
        unit: "kg·m²",
        doc: "link inertia per joint",
        min: 1e-5,
        max: 1.0,
        get: |p| p.link.j_l,
        set: |p, v| p.link.j_l = v,
        only: None,
    },
    ParamDef {
        name: "link_coulomb_nm",
        unit: "N·m",
        doc: "link Coulomb friction",
        min: 0.0,
        max: 2.0,
        get: |p| p.link.tau_cl,
        set: |p, v| p.link.tau_cl = v,
        only: None,
    },
    ParamDef {
        name: "link_stribeck_nm",
        unit: "N·m",
        doc: "link Stribeck friction: static friction's excess over the Coulomb level",
        min: 0.0,
        max: 2.0,
        get: |p| p.link.tau_sl,
        set: |p, v| p.link.tau_sl = v,
        only: None,
    },
    ParamDef {
        name: "stribeck_vel_deg_s",
        unit: "deg/s",
        doc: "Stribeck velocity: the rate at which friction has fallen halfway to Coulomb",
        min: 0.01,
        max: 100.0,
        get: |p| p.link.w_s.to_degrees(),
        set: |p, v| p.link.w_s = v.to_radians(),
        only: None,
    },
    ParamDef {
        name: "payload_kg",
        unit: "kg",
        doc: "platform mass",
        min: 0.01,
        max: 20.0,
        get: |p| p.link.m_p,
        set: |p, v| p.link.m_p = v,
        only: None,
    },
    ParamDef {
        name: "gravity_m_s2",
        unit: "m/s²",
        doc: "gravity (0 on the horizontal 3-RRR)",
        min: 0.0,
        max: 20.0,
        get: |p| p.link.g,
        set: |p, v| p.link.g = v,
        only: None,
    },
    ParamDef {
        name: "motor_counts",
        unit: "1/rev",
        doc: "motor encoder counts per revolution",
        min: 16.0,
        max: 1e7,
        get: |p| p.sensors.motor_counts,
        set: |p, v| p.sensors.motor_counts = v,
        only: None,
    },
    ParamDef {
        name: "motor_encoder_on_output",
        unit: "0/1",
        doc: "1: quantise the motor encoder per output revolution (0.35° at the link)",
        min: 0.0,
        max: 1.0,
        get: |p| f64::from(u8::from(p.sensors.motor_on_output)),
        set: |p, v| p.sensors.motor_on_output = v >= 0.5,
        only: None,
    },
    ParamDef {
        name: "link_encoder_res_deg",
        unit: "deg",
        doc: "rocker and strut encoder resolution",
        min: 0.0001,
        max: 5.0,
        get: |p| p.sensors.link_res.to_degrees(),
        set: |p, v| p.sensors.link_res = v.to_radians(),
        only: None,
    },
    ParamDef {
        name: "imu_noise_deg",
        unit: "deg",
        doc: "IMU white noise (σ)",
        min: 0.0,
        max: 5.0,
        get: |p| p.sensors.imu_noise.to_degrees(),
        set: |p, v| p.sensors.imu_noise = v.to_radians(),
        only: None,
    },
    ParamDef {
        name: "imu_bias_deg",
        unit: "deg",
        doc: "IMU per-run bias σ (clipped at the accuracy)",
        min: 0.0,
        max: 5.0,
        get: |p| p.sensors.imu_bias_sd.to_degrees(),
        set: |p, v| p.sensors.imu_bias_sd = v.to_radians(),
        only: None,
    },
    ParamDef {
        name: "imu_lag_s",
        unit: "s",
        doc: "IMU first-order lag (time constant of its attitude filter)",
        min: 0.0,
        max: 1.0,
        get: |p| p.sensors.imu_lag,
        set: |p, v| p.sensors.imu_lag = v,
        only: Some(RigKind::Mapaman),
    },
    ParamDef {
        name: "imu_random_walk_deg_sqrt_s",
        unit: "deg/√s",
        doc: "IMU bias random walk",
        min: 0.0,
        max: 1.0,
        get: |p| p.sensors.imu_walk.to_degrees(),
        set: |p, v| p.sensors.imu_walk = v.to_radians(),
        only: Some(RigKind::Mapaman),
    },
    zero_error!(
        "rocker_zero_deg_1",
        "rocker encoder 1 zero error (homing)",
        rocker_zero,
        0,
        RigKind::Mapaman
    ),
    zero_error!(
        "rocker_zero_deg_2",
        "rocker encoder 2 zero error (homing)",
        rocker_zero,
        1,
        RigKind::Mapaman
    ),
    zero_error!(
        "rocker_zero_deg_3",
        "rocker encoder 3 zero error (homing)",
        rocker_zero,
        2,
        RigKind::Mapaman
    ),
    zero_error!(
        "joint_zero_deg_1",
        "joint 1 zero error (motor encoder homing)",
        joint_zero,
        0,
        RigKind::Rrr3
    ),
    zero_error!(
        "joint_zero_deg_2",
        "joint 2 zero error (motor encoder homing)",
        joint_zero,
        1,
        RigKind::Rrr3
    ),
    zero_error!(
        "joint_zero_deg_3",
        "joint 3 zero error (motor encoder homing)",
        joint_zero,
        2,
        RigKind::Rrr3
    ),
    ParamDef {
        name: "tablet_rotation_deg",
        unit: "deg",
        doc: "tablet registration: rotation of the tablet's frame",
        min: -10.0,
        max: 10.0,
        get: |p| p.sensors.tablet_rot.to_degrees(),
        set: |p, v| p.sensors.tablet_rot = v.to_radians(),
        only: Some(RigKind::Rrr3),
    },
    ParamDef {
        name: "tablet_scale",
        unit: "1",
        doc: "tablet registration: scale of its readings",
        min: 0.8,
        max: 1.2,
        get: |p| p.sensors.tablet_scale,
        set: |p, v| p.sensors.tablet_scale = v,
        only: Some(RigKind::Rrr3),
    },
    ParamDef {
        name: "tablet_offset_x_mm",
        unit: "mm",
        doc: "tablet registration: x offset of its origin",
        min: -20.0,
        max: 20.0,
        get: |p| p.sensors.tablet_offset[0] * 1e3,
        set: |p, v| p.sensors.tablet_offset[0] = v * 1e-3,
        only: Some(RigKind::Rrr3),
    },
    ParamDef {
        name: "tablet_offset_y_mm",
        unit: "mm",
        doc: "tablet registration: y offset of its origin",
        min: -20.0,
        max: 20.0,
        get: |p| p.sensors.tablet_offset[1] * 1e3,
        set: |p, v| p.sensors.tablet_offset[1] = v * 1e-3,
        only: Some(RigKind::Rrr3),
    },
    ParamDef {
        name: "tablet_noise_mm",
        unit: "mm",
        doc: "digitiser tablet noise (σ)",
        min: 0.0,
        max: 5.0,
        get: |p| p.sensors.tablet_noise * 1e3,
        set: |p, v| p.sensors.tablet_noise = v * 1e-3,
        only: None,
    },
    ParamDef {
        name: "physics_hz",
        unit: "Hz",
        doc: "physics integration rate (a multiple of the control rate)",
        min: 1000.0,
        max: 100_000.0,
        get: |p| p.physics_hz,
        set: |p, v| p.physics_hz = v,
        only: None,
    },
    ParamDef {
        name: "mech_seed",
        unit: "1",
        doc: "seed of the fabrication errors (one build of the rig)",
        min: 0.0,
        max: 4_294_967_295.0,
        get: |p| p.mech.seed as f64,
        set: |p, v| p.mech.seed = v as u64,
        only: None,
    },
    ParamDef {
        name: "tol_mm",
        unit: "mm",
        doc: "fabrication tolerance on lengths and pivots (uniform ±)",
        min: 0.0,
        max: 5.0,
        get: |p| p.mech.tol * 1e3,
        set: |p, v| p.mech.tol = v * 1e-3,
        only: None,
    },
    ParamDef {
        name: "strut_zero_deg",
        unit: "deg",
        doc: "strut encoder zero error (uniform ± per leg)",
        min: 0.0,
        max: 5.0,
        get: |p| p.mech.strut_zero.to_degrees(),
        set: |p, v| p.mech.strut_zero = v.to_radians(),
        only: None,
    },
];

/// Finds a plant parameter by name.
pub fn plant_param(name: &str) -> Option<&'static ParamDef> {
    PLANT_PARAMS.iter().find(|d| d.name == name)
}

impl PlantParams {
    /// Sets a parameter by name (edge units), checking range and finiteness; nothing changes
    /// on error.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), SpecError> {
        let d = plant_param(name).ok_or_else(|| SpecError::UnknownParameter(name.into()))?;
        if let Some(rig) = d.only.filter(|r| *r != self.kind) {
            return Err(SpecError::OtherRig {
                name: name.into(),
                of: rig.name(),
                not: self.kind.name(),
            });
        }
        check_range(name, value, d.min, d.max, d.unit)?;
        (d.set)(self, value);
        Ok(())
    }
}

/// The common range check of plant parameters and gains.
pub fn check_range(name: &str, v: f64, min: f64, max: f64, unit: &str) -> Result<(), SpecError> {
    if !v.is_finite() {
        return Err(SpecError::NotFinite(name.into()));
    }
    if v < min || v > max {
        let unit = if unit == "1" {
            String::new()
        } else {
            format!(" {unit}")
        };
        return Err(SpecError::OutOfRange {
            name: name.into(),
            value: v,
            min,
            max,
            unit,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_parameter_round_trips_through_its_edge_unit() {
        for kind in RigKind::ALL {
            for d in PLANT_PARAMS
                .iter()
                .filter(|d| d.only.is_none_or(|r| r == kind))
            {
                let mut p = PlantParams::for_rig(kind);
                let v = (d.get)(&p);
                let target = if v + 1.0 <= d.max {
                    (v + d.min.max(v + 0.5)) / 2.0
                } else {
                    d.min
                };
                let target = target.clamp(d.min, d.max);
                p.set(d.name, target).unwrap();
                let back = (d.get)(&p);
                let tol = if d.name == "motor_encoder_on_output" || d.name == "mech_seed" {
                    1.0
                } else {
                    1e-9 * target.abs().max(1.0)
                };
                assert!(
                    (back - target).abs() <= tol,
                    "{}: {target} -> {back}",
                    d.name
                );
            }
        }
    }

    #[test]
    fn bad_values_change_nothing() {
        let mut p = PlantParams::for_rig(RigKind::Mapaman);
        let before = p;
        assert!(p.set("backlash_deg", f64::NAN).is_err());
        assert!(p.set("backlash_deg", -1.0).is_err());
        assert!(p.set("no_such_thing", 1.0).is_err());
        assert_eq!(p, before);
        // A parameter of the other rig, and out-of-range or non-finite new parameters.
        assert_eq!(
            p.set("tablet_scale", 1.01),
            Err(SpecError::OtherRig {
                name: "tablet_scale".into(),
                of: "rrr3",
                not: "mapaman"
            })
        );
        for (name, bad) in [
            ("link_stribeck_nm", f64::INFINITY),
            ("stribeck_vel_deg_s", 0.0),
            ("imu_lag_s", -0.1),
            ("imu_random_walk_deg_sqrt_s", f64::NAN),
            ("rocker_zero_deg_2", 4.0),
        ] {
            assert!(p.set(name, bad).is_err(), "{name} = {bad}");
        }
        let mut r = PlantParams::ideal(RigKind::Rrr3);
        let r0 = r;
        for (name, bad) in [
            ("joint_zero_deg_1", f64::NAN),
            ("tablet_rotation_deg", 11.0),
            ("tablet_scale", 0.0),
            ("tablet_offset_x_mm", -1e300),
            ("tablet_offset_y_mm", f64::NEG_INFINITY),
            ("rocker_zero_deg_1", 0.5),
        ] {
            assert!(r.set(name, bad).is_err(), "{name} = {bad}");
        }
        assert_eq!(r, r0);
        assert_eq!(p, before);
        p.set("backlash_deg", 1.2).unwrap();
        assert!((p.drive.backlash.to_degrees() - 1.2).abs() < 1e-12);
    }
}
