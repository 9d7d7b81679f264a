//! `labconsole identify --frequency`: one joint's frequency response on the twin, in closed
//! loop under a strategy (`controller::frequency`), printed as a table or as the document
//! `POST /api/identify/frequency` stores.

use crate::args::{failed, usage, CliError, IdentifyArgs};
use controller::experiment::{build_spec, Experiment, ExperimentInput};
use controller::frequency::{measure_sim, Ask};
use controller::trial::TrialSpec;
use std::process::ExitCode;

/// The control rate of the measurement, Hz (the console's).
const RATE_HZ: f64 = 1000.0;

/// `labconsole identify --frequency`.
pub fn run(a: &IdentifyArgs) -> Result<ExitCode, CliError> {
    if a.plant != "sim" {
        return Err(usage(format!(
            "--plant {}: identify --frequency runs on the twin (sim); on a rig, the console \
             measures it: POST /api/identify/frequency with \"on\": \"rig\" against \
             `labconsole serve --plant udp://...`",
            trajectories::quote(&a.plant)
        )));
    }
    let kind = a.setup.kind()?;
    let joint = a
        .joint
        .ok_or_else(|| usage("--frequency needs --joint 1, 2 or 3"))?;
    let (design, target) = Ask {
        joint,
        excitation: &a.excitation,
        f_min_hz: a.f_min_hz,
        f_max_hz: a.f_max_hz,
        amplitude_deg: a.amplitude_deg,
        margins: &a.margins,
        rate_hz: RATE_HZ,
    }
    .check()
    .map_err(|e| usage(format!("--frequency: {e}")))?;
    let strategy = a.strategy.as_deref().unwrap_or("single");
    // The strategy's gains and the plant, as every command builds them (--preset, --set).
    let (spec, traj) = build_spec(kind, "step").map_err(usage)?;
    let overrides = a.setup.overrides()?;
    let exp = Experiment::new(ExperimentInput {
        kind,
        traj,
        spec: Some(spec),
        strategy: Some(strategy),
        strategies: &[],
        repeats: 1,
        seed: a.seed,
        rate_hz: RATE_HZ,
        overrides: &overrides,
        base_gains: None,
        paired: true,
        preset: a.setup.preset.as_deref(),
    })
    .map_err(|e| usage(format!("--strategy/--preset/--set: {e}")))?;
    let (s, gains) = exp.strategies[0];
    let spec = TrialSpec {
        kind,
        strategy: s,
        gains,
        params: exp.params,
        rate_hz: RATE_HZ,
        repeats: 1,
        seed: a.seed,
    };
    let m = measure_sim(&spec, joint, design, target, |_| true).map_err(|e| match e {
        controller::frequency::FrequencyError::Path(_) => usage(format!("--frequency: {e}")),
        e => failed(e),
    })?;
    let doc = server::doc::frequency::doc(&m, "sim");
    if a.json {
        println!("{}", server::doc::report::pretty(&doc));
    } else {
        print!("{}", table(&doc));
    }
    Ok(ExitCode::SUCCESS)
}

/// The document as text: the margins with their uncertainties, the suggestion, the lines.
fn table(d: &server::doc::wire::identify::FrequencyDoc) -> String {
    use std::fmt::Write as _;
    let v = |x: Option<f64>, unit: &str| x.map_or("–".to_string(), |x| format!("{x:.2} {unit}"));
    let u = |k: &str| d.uncertainty.get(k).copied().flatten();
    let pm = |x: Option<f64>, s: Option<f64>, unit: &str| match (x, s) {
        (Some(x), Some(s)) => format!("{x:.2} ± {s:.2} {unit}"),
        _ => v(x, unit),
    };
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} joint {} under {} ({}, {}–{} Hz, ±{}°, {:.1} s of rig time)",
        d.rig,
        d.joint,
        d.strategy,
        d.excitation,
        d.f_min_hz,
        d.f_max_hz,
        d.amplitude_deg,
        d.rig_time_s
    );
    let _ = writeln!(
        out,
        "  bandwidth          {}",
        pm(d.bandwidth_hz, u("bandwidth_hz"), "Hz")
    );
    let _ = writeln!(
        out,
        "  phase margin       {}",
        pm(d.phase_margin_deg, u("phase_margin_deg"), "°")
    );
    let _ = writeln!(
        out,
        "  gain margin        {}",
        pm(d.gain_margin_db, u("gain_margin_db"), "dB")
    );
    let _ = writeln!(
        out,
        "  peak sensitivity   {}",
        pm(d.peak_sensitivity_db, u("peak_sensitivity_db"), "dB")
    );
    match &d.suggested_gains {
        Some(s) => {
            let gains: Vec<String> = s.gains.iter().map(|(k, v)| format!("{k}={v:.4}")).collect();
            let _ = writeln!(
                out,
                "  for {} (PM ≥ {}°, GM ≥ {} dB): {} → PM {}, GM {}, bandwidth {}",
                s.target,
                s.target_phase_margin_deg,
                s.target_gain_margin_db,
                gains.join(" "),
                v(s.predicted.phase_margin_deg, "°"),
                v(s.predicted.gain_margin_db, "dB"),
                v(s.predicted.bandwidth_hz, "Hz")
            );
        }
        None => {
            let why = d
                .no_suggestion
                .as_deref()
                .unwrap_or("no gains keep the margin target");
            let _ = writeln!(out, "  no suggested gains: {why}");
        }
    }
    let _ = writeln!(
        out,
        "\n  f Hz   motor dB  motor °   link dB   link °   loop dB   loop °  coherence"
    );
    for p in &d.points {
        let f = |x: Option<f64>| x.map_or("–".into(), |x| format!("{x:8.2}"));
        let _ = writeln!(
            out,
            "{:7.1} {} {} {} {} {} {} {:>9}",
            p.f_hz,
            f(p.motor.mag_db),
            f(p.motor.phase_deg),
            f(p.link.mag_db),
            f(p.link.phase_deg),
            f(p.open_loop.mag_db),
            f(p.open_loop.phase_deg),
            p.coherence.map_or("–".into(), |c| format!("{c:.3}"))
        );
    }
    out
}
