//! Plant presets: named sets of plant parameters over the first release's plant.
//!
//! - `ideal`: the first release's plant, every calibration parameter neutral (no link-side
//!   Stribeck friction, perfect homing, a registered tablet, the IMU's 10 ms lag).
//! - `paper`: calibrated on the papers' single-loop results only (MaPaMan-I Table III single
//!   row; 3-RRR Table 1 single column) by `labconsole identify`; the values below are what
//!   `identify --rig R --target paper --strategies single --fit ...` prints (the command for
//!   each rig is in [`PAPER_FITS`]); a test in `tests/identify.rs` reruns it and compares.
//!
//! Overrides (`--set`, REST `overrides`) apply on top of a preset.

use crate::params::PlantParams;
use crate::rig::RigKind;

/// The preset used when none is named: the calibrated plant (README, "What the calibrated
/// model says"). The live loop's frozen-rocker check compares with the motor encoder's motion
/// and its IMU cross-check lags the FK pose as the IMU lags, so its friction and its slow IMU
/// filter do not trip a healthy rig (`live::tests_faults`).
pub const DEFAULT_PRESET: &str = "paper";

/// A named set of plant parameters (edge units, as `--set` takes them) over [`PlantParams::ideal`].
pub struct Preset {
    /// Its name.
    pub name: &'static str,
    /// What it is.
    pub doc: &'static str,
    /// The values it sets on each rig, by parameter name (edge units).
    pub values: fn(RigKind) -> &'static [(&'static str, f64)],
}

/// The parameters `identify` fits for the `paper` preset, per rig.
pub const PAPER_FITS: [(RigKind, &[&str]); 2] = [
    (
        RigKind::Mapaman,
        &["link_coulomb_nm", "backlash_deg", "imu_lag_s"],
    ),
    (
        RigKind::Rrr3,
        &["link_coulomb_nm", "tablet_scale", "tablet_rotation_deg"],
    ),
];

/// Runs per strategy and candidate of the `paper` fits.
pub const PAPER_REPEATS: u32 = 3;

/// Nelder–Mead iterations of the `paper` fits (bounded, so the fit is quick and reproducible).
pub const PAPER_ITERATIONS: u64 = 30;

/// The calibrated values: `identify`'s output, to its printed precision.
const PAPER_MAPAMAN: &[(&str, f64)] = &[
    ("link_coulomb_nm", 1.1235),
    ("backlash_deg", 0.2141),
    ("imu_lag_s", 0.1939),
];
const PAPER_RRR3: &[(&str, f64)] = &[
    ("link_coulomb_nm", 0.0269),
    ("tablet_scale", 1.0574),
    ("tablet_rotation_deg", -0.0025),
];

/// Every preset.
pub const PRESETS: &[Preset] = &[
    Preset {
        name: "ideal",
        doc: "the first release's plant: every calibration parameter neutral",
        values: |_| &[],
    },
    Preset {
        name: "paper",
        doc: "calibrated on the papers' single-loop results (identify --target paper)",
        values: |k| match k {
            RigKind::Mapaman => PAPER_MAPAMAN,
            RigKind::Rrr3 => PAPER_RRR3,
        },
    },
];

/// The preset of a name, or a sentence naming the presets.
pub fn preset(name: &str) -> Result<&'static Preset, crate::spec::SpecError> {
    PRESETS.iter().find(|p| p.name == name).ok_or_else(|| {
        let names: Vec<&str> = PRESETS.iter().map(|p| p.name).collect();
        crate::spec::SpecError::UnknownPreset {
            name: trajectories::quote(name),
            has: names.join(", "),
        }
    })
}

impl Preset {
    /// The plant of this preset on a rig.
    pub fn params(&self, kind: RigKind) -> PlantParams {
        let mut p = PlantParams::ideal(kind);
        for (name, v) in (self.values)(kind) {
            // Constant data, checked for every preset and rig by a test below.
            p.set(name, *v)
                .unwrap_or_else(|e| panic!("preset {}: {e}", self.name));
        }
        p
    }
}

impl PlantParams {
    /// The default plant of a rig: the default preset ([`DEFAULT_PRESET`]). Here, not in
    /// `params`, so that the presets build on the parameters and not the other way round.
    pub fn for_rig(kind: RigKind) -> PlantParams {
        default_params(kind)
    }
}

/// The plant of the default preset.
pub fn default_params(kind: RigKind) -> PlantParams {
    PRESETS
        .iter()
        .find(|p| p.name == DEFAULT_PRESET)
        .map_or_else(|| PlantParams::ideal(kind), |p| p.params(kind))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_preset_applies_on_every_rig() {
        for p in PRESETS {
            for kind in RigKind::ALL {
                let params = p.params(kind);
                assert_eq!(params.kind, kind);
            }
        }
        assert!(preset(DEFAULT_PRESET).is_ok());
    }

    #[test]
    fn ideal_is_the_first_release_plant() {
        for kind in RigKind::ALL {
            assert_eq!(
                preset("ideal").unwrap().params(kind),
                PlantParams::ideal(kind)
            );
        }
    }

    #[test]
    fn unknown_presets_are_refused_with_the_names() {
        let e = preset("perfect\n").err().unwrap().to_string();
        assert!(e.contains("ideal, paper") && !e.contains('\n'), "{e}");
    }

    #[test]
    fn the_paper_fit_names_only_parameters_of_its_rig() {
        for (kind, names) in PAPER_FITS {
            for n in names {
                let d = crate::params::plant_param(n).unwrap();
                assert!(d.only.is_none_or(|r| r == kind), "{n}");
            }
        }
    }
}
