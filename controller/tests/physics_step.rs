//! The physics step a sweep may take: the plant's discretisation (exact current update,
//! implicit friction projections) keeps every RMS error within 1 % of the 10 kHz reference at
//! a 3 kHz physics rate (`[set] physics_hz = 3000` in a sweep spec), on the calibrated plant of
//! both rigs, for each strategy. (2 kHz held it with the first double-dual gains; with the
//! paper's per-axis ratios, K_i 2/s on pitch, it is off by 2.0 % on the true pitch, so 3 kHz,
//! whose largest difference is 0.24 %.)

use controller::experiment::{build_spec, plan};
use controller::params::PlantParams;
use controller::rig::{RigKind, Strategy};
use controller::strategy::Gains;
use controller::trial::{run_trial, Metrics, TrialSpec};

fn metrics(kind: RigKind, strategy: Strategy, traj: &str, physics_hz: f64) -> Metrics {
    let (_, t) = build_spec(kind, traj).unwrap();
    let plan = plan(kind, &t).unwrap();
    let mut params: PlantParams = controller::presets::preset("paper").unwrap().params(kind);
    params.set("physics_hz", physics_hz).unwrap();
    let spec = TrialSpec {
        kind,
        strategy,
        gains: Gains::default_for(kind, strategy),
        params,
        rate_hz: 1000.0,
        repeats: 1,
        seed: 1,
    };
    run_trial(&spec, &plan, 1, |_, _| {}).unwrap().metrics
}

#[test]
fn a_3_khz_physics_step_keeps_every_rms_within_1_percent_of_10_khz() {
    let cases = [
        (
            RigKind::Mapaman,
            Strategy::DoubleDual,
            "bicycle8:duration_s=20",
        ),
        (RigKind::Mapaman, Strategy::Dual, "bicycle8:duration_s=20"),
        (RigKind::Mapaman, Strategy::Single, "bicycle8:duration_s=20"),
        (
            RigKind::Rrr3,
            Strategy::Dual,
            "circle:radius_mm=80,speed_mm_s=42",
        ),
        (
            RigKind::Rrr3,
            Strategy::Single,
            "circle:radius_mm=80,speed_mm_s=42",
        ),
    ];
    for (kind, strategy, traj) in cases {
        let reference = metrics(kind, strategy, traj, 10_000.0);
        let coarse = metrics(kind, strategy, traj, 3_000.0);
        for ((src, chans), (_, chans2)) in reference.sources.iter().zip(&coarse.sources) {
            for ((c, s), (_, s2)) in chans.iter().zip(chans2) {
                let rel = (s2.rms - s.rms).abs() / s.rms;
                assert!(
                    rel < 0.01,
                    "{kind:?} {strategy:?} {}.{}: {:.5} at 3 kHz, {:.5} at 10 kHz ({:.2} %)",
                    src.name(),
                    c.name,
                    s2.rms,
                    s.rms,
                    rel * 100.0
                );
            }
        }
    }
}
