//! The papers' reference values: MaPaMan-I Tables III–V and 3-RRR Table 1, per strategy, error
//! source and channel, in edge units (degrees, millimetres), with the trajectories they were
//! measured on. The reports print them beside ours; `identify --target paper` fits to them.

use crate::rig::{RigKind, Strategy};
use crate::trial::Source;
use trajectories::Spec;

/// The trajectories of a rig's paper table: MaPaMan-I's 126 s bicycle ride; the 3-RRR's four
/// circles (80 and 40 mm at 21 and 42 mm/s).
pub fn paper_trajectories(kind: RigKind) -> &'static [&'static str] {
    match kind {
        RigKind::Mapaman => &["bicycle8"],
        RigKind::Rrr3 => &[
            "circle:radius_mm=80,speed_mm_s=21",
            "circle:radius_mm=40,speed_mm_s=21",
            "circle:radius_mm=80,speed_mm_s=42",
            "circle:radius_mm=40,speed_mm_s=42",
        ],
    }
}

/// A paper's value for (strategy, source, channel) on a trajectory: (max, rms), edge units;
/// `None` where the paper has none.
// Table V's max heave error is 3.14 mm; it is a measurement, not an approximation of π.
#[allow(clippy::approx_constant)]
pub fn paper(
    kind: RigKind,
    spec: Option<&Spec>,
    s: Strategy,
    src: Source,
    channel: &str,
) -> Option<(f64, f64)> {
    match kind {
        RigKind::Mapaman => {
            // The paper's ride: the default bicycle8 (126 s).
            if !matches!(spec, Some(Spec::Bicycle8 { seed: 7, duration_s }) if *duration_s == 126.0)
            {
                return None;
            }
            // MaPaMan-I paper, Tables III (single), IV (dual), V (double dual).
            let (max, rms): ([f64; 3], [f64; 3]) = match (s, src) {
                (Strategy::Single, Source::Computed) => ([3.01, 2.27, 4.00], [1.32, 0.83, 1.92]),
                (Strategy::Dual, Source::Computed) => ([2.66, 1.91, 3.40], [1.01, 0.60, 1.51]),
                (Strategy::DoubleDual, Source::Computed) => {
                    ([2.19, 2.43, 3.14], [0.49, 0.49, 0.62])
                }
                (Strategy::Single, Source::Imu) => ([5.43, 3.98, f64::NAN], [2.51, 1.02, f64::NAN]),
                (Strategy::Dual, Source::Imu) => ([4.63, 3.89, f64::NAN], [2.13, 1.14, f64::NAN]),
                (Strategy::DoubleDual, Source::Imu) => {
                    ([3.97, 4.22, f64::NAN], [1.66, 1.63, f64::NAN])
                }
                _ => return None,
            };
            let k = ["roll_deg", "pitch_deg", "heave_mm"]
                .iter()
                .position(|c| *c == channel)?;
            Some((max[k], rms[k])).filter(|v| v.0.is_finite())
        }
        RigKind::Rrr3 => {
            let Some(Spec::Circle {
                radius_mm,
                speed_mm_s,
                ..
            }) = spec
            else {
                return None;
            };
            if src != Source::Tablet || channel != "path_mm" {
                return None;
            }
            // 3-RRR paper, Table 1: (radius mm, speed mm/s) -> (no correction, dual loop),
            // each (RMS, max) in mm, averaged over ten runs.
            let table = [
                ((80.0, 21.0), (4.71, 8.69), (0.37, 1.22)),
                ((40.0, 21.0), (2.57, 4.80), (0.45, 1.21)),
                ((80.0, 42.0), (4.72, 8.87), (0.58, 2.11)),
                ((40.0, 42.0), (3.47, 6.32), (1.02, 2.09)),
            ];
            let (_, no, yes) = table
                .iter()
                .find(|((r, v), _, _)| *r == *radius_mm && *v == *speed_mm_s)?;
            let (rms, max) = if s == Strategy::Single { *no } else { *yes };
            Some((max, rms))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_paper_trajectory_has_its_single_loop_values() {
        for kind in RigKind::ALL {
            for t in paper_trajectories(kind) {
                let spec: Spec = t.parse().unwrap();
                let (src, ch) = match kind {
                    RigKind::Mapaman => (Source::Computed, "roll_deg"),
                    RigKind::Rrr3 => (Source::Tablet, "path_mm"),
                };
                assert!(
                    paper(kind, Some(&spec), Strategy::Single, src, ch).is_some(),
                    "{t}"
                );
            }
        }
        assert_eq!(
            paper(
                RigKind::Rrr3,
                None,
                Strategy::Single,
                Source::Tablet,
                "path_mm"
            ),
            None
        );
    }
}
