//! Known answers first: on the linear twin the measured response is the analytic linearised
//! model's; then what a servo engineer expects of a measurement: more K_p, less phase margin
//! and more bandwidth; a command delay, less phase margin; backlash, a gap between the two
//! encoders' responses.

use super::excite::{Design, Signal};
use super::margins::TARGETS;
use super::*;
use crate::params::PlantParams;
use crate::plant::Plant;

const RATE: f64 = 1000.0;

fn design(signal: Signal) -> Design {
    Design {
        signal,
        f_min_hz: 1.0,
        f_max_hz: 300.0,
        amplitude: 1f64.to_radians(),
        rate_limit: crate::rig::limits::JOINT_RATE,
        dt: 1.0 / RATE,
    }
}

/// The twin with no backlash, no friction, a lossless gear and encoders far finer than any
/// motion here: linear about home.
fn linear(kind: RigKind) -> PlantParams {
    let mut p = PlantParams::ideal(kind);
    p.drive.backlash = 0.0;
    p.drive.tau_cm = 0.0;
    p.drive.eta = 1.0;
    p.link.tau_cl = 0.0;
    p.link.tau_sl = 0.0;
    p.sensors.motor_counts = 1e9;
    p.sensors.link_res = 1e-9;
    p
}

fn spec(kind: RigKind, s: Strategy, gains: Gains, params: PlantParams) -> TrialSpec {
    TrialSpec {
        kind,
        strategy: s,
        gains,
        params,
        rate_hz: RATE,
        repeats: 1,
        seed: 3,
    }
}

fn measure(sp: &TrialSpec, joint: usize, signal: Signal) -> Measurement {
    measure_sim(sp, joint, design(signal), TARGETS[0], |_| true).unwrap()
}

#[test]
fn on_the_linear_twin_the_measured_plant_is_the_linearised_model() {
    let kind = RigKind::Mapaman;
    let p = linear(kind);
    let g = Gains::default_for(kind, Strategy::Single);
    let sp = spec(kind, Strategy::Single, g, p);
    let mass = Plant::new(kind, p, 3, RATE).unwrap().mass_matrix();
    for joint in [1, 3] {
        let m = measure(&sp, joint, Signal::Multisine);
        assert!(m.rig_time_s < 30.0, "{}", m.rig_time_s);
        for (k, f) in m.responses.f_hz.iter().enumerate() {
            let (want_m, want_l) =
                model::closed_loop_plants(kind, &p, &mass, &g, 1.0 / RATE, 0.0, joint, *f);
            // The link side falls by 40 dB a decade above the gear's mode (~100 Hz): it is
            // compared up to 200 Hz, the motor side over the whole band.
            let mut pairs = vec![("motor", m.responses.motor[k].h, want_m)];
            if *f <= 200.0 {
                pairs.push(("link", m.responses.link[k].h, want_l));
            }
            for (what, got, want) in pairs {
                let db = 20.0 * (got.norm() / want.norm()).log10();
                let deg = (got / want).arg().to_degrees();
                assert!(
                    db.abs() < 1.0 && deg.abs() < 5.0,
                    "joint {joint} {what} at {f:.1} Hz: {db:.2} dB, {deg:.1}° from the model"
                );
            }
        }
        // The margins of the measured loop are the model's.
        let model_l: Vec<estimate::Line> = m
            .responses
            .f_hz
            .iter()
            .map(|f| {
                let (pm, _) =
                    model::closed_loop_plants(kind, &p, &mass, &g, 1.0 / RATE, 0.0, joint, *f);
                let (c, _) = margins::controller(kind, Strategy::Single, &g, 1.0 / RATE, *f);
                estimate::Line {
                    h: c * pm,
                    sigma_rel: 0.0,
                    coherence: 1.0,
                }
            })
            .collect();
        let want = margins::margins(&m.responses.f_hz, &model_l, &m.responses.closed_motor);
        let (got_pm, want_pm) = (
            m.margins.phase_margin_deg.unwrap(),
            want.phase_margin_deg.unwrap(),
        );
        assert!(
            (got_pm.value - want_pm.value).abs() < 2.0 + 3.0 * got_pm.sigma,
            "PM {got_pm:?} vs the model's {want_pm:?}"
        );
        assert!(got_pm.sigma.is_finite() && got_pm.sigma < 5.0, "{got_pm:?}");
    }
}

#[test]
fn more_kp_less_phase_margin_and_more_bandwidth_and_a_delay_costs_phase() {
    let kind = RigKind::Mapaman;
    let p = linear(kind);
    let g = Gains::default_for(kind, Strategy::Single);
    let base = measure(&spec(kind, Strategy::Single, g, p), 2, Signal::Multisine);
    let stiff = measure(
        &spec(
            kind,
            Strategy::Single,
            Gains {
                kp: 2.0 * g.kp,
                ..g
            },
            p,
        ),
        2,
        Signal::Multisine,
    );
    let mut delayed = p;
    delayed.drive.command_delay = 0.005;
    let late = measure(
        &spec(kind, Strategy::Single, g, delayed),
        2,
        Signal::Multisine,
    );
    let pm = |m: &Measurement| m.margins.phase_margin_deg.unwrap().value;
    let bw = |m: &Measurement| m.margins.bandwidth_hz.unwrap().value;
    assert!(
        pm(&stiff) < pm(&base) - 3.0,
        "{} vs {}",
        pm(&stiff),
        pm(&base)
    );
    assert!(bw(&stiff) > bw(&base), "{} vs {}", bw(&stiff), bw(&base));
    assert!(
        pm(&late) < pm(&base) - 5.0,
        "{} vs {}",
        pm(&late),
        pm(&base)
    );
}

/// On the horizontal 3-RRR (no gravity preloads the gears) a backlash opens between the motor
/// encoder and the link side (the tablet's joint); on MaPaMan-I gravity keeps each link on its
/// gear, and a small excitation never crosses the gap.
#[test]
fn backlash_shows_as_a_gap_between_the_encoders() {
    let kind = RigKind::Rrr3;
    let g = Gains::default_for(kind, Strategy::Single);
    let gap = |backlash_deg: f64| {
        let mut p = linear(kind);
        p.drive.backlash = backlash_deg.to_radians();
        let mut d = design(Signal::Multisine);
        d.amplitude = 3f64.to_radians();
        d.f_max_hz = 50.0;
        let m = measure_sim(
            &spec(kind, Strategy::Single, g, p),
            1,
            d,
            TARGETS[0],
            |_| true,
        )
        .unwrap();
        // The worst mismatch of link against motor below 20 Hz, dB.
        m.responses
            .f_hz
            .iter()
            .zip(m.responses.motor.iter().zip(&m.responses.link))
            .filter(|(f, _)| **f < 10.0)
            .map(|(_, (a, b))| (20.0 * (b.h.norm() / a.h.norm()).log10()).abs())
            .fold(0.0f64, f64::max)
    };
    let (tight, loose) = (gap(0.0), gap(0.5));
    assert!(
        loose > tight + 1.0,
        "{loose} dB with backlash, {tight} dB without"
    );
}

#[test]
fn suggested_gains_keep_their_target_on_the_twin_with_a_delay() {
    let kind = RigKind::Mapaman;
    let mut p = linear(kind);
    p.drive.command_delay = 0.002;
    let g = Gains::default_for(kind, Strategy::Single);
    let m = measure(&spec(kind, Strategy::Single, g, p), 1, Signal::Prbs);
    let (tuned, predicted) = m.suggested.expect("gains for the optimal target");
    assert!(predicted.phase_margin_deg.unwrap().value >= 45.0);
    // Measured again with the tuned gains: the target holds (within the measurement's error).
    let check = measure(
        &spec(kind, Strategy::Single, tuned, p),
        1,
        Signal::Multisine,
    );
    let pm = check.margins.phase_margin_deg.unwrap();
    assert!(pm.value + 2.0 * pm.sigma >= 45.0, "{pm:?}");
    if let Some(gm) = check.margins.gain_margin_db {
        assert!(gm.value + 2.0 * gm.sigma >= 8.0, "{gm:?}");
    }
}
