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
    if let Some(file) = &a.fit_delay {
        return fit_delay(a, file, spec, joint, target);
    }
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

/// `--fit-delay --json`: the fitted delay.
#[derive(serde::Serialize)]
struct DelayFit {
    /// The delay, ms.
    command_delay_ms: f64,
    /// The phase residual at it, degrees RMS (coherence-weighted).
    phase_rms_deg: f64,
    /// Lines compared.
    lines: usize,
}

/// Largest rig document read, bytes.
const MAX_DOC: u64 = 16 << 20;
/// The delays tried, ms: a grid, then a finer one around its best.
const DELAY_MAX_MS: f64 = 30.0;

/// `--fit-delay FILE.json`: the command delay whose twin response matches the measured one's
/// phase best (the motor-side plant, lines with a coherence of 0.5 or more on both, weighted
/// by it). The measured document names the joint, strategy, gains and excitation; the twin
/// repeats them.
fn fit_delay(
    a: &IdentifyArgs,
    file: &str,
    mut spec: TrialSpec,
    joint: usize,
    target: controller::frequency::margins::Target,
) -> Result<ExitCode, CliError> {
    use server::doc::wire::identify::FrequencyDoc;
    use std::io::Read;
    let bad = |m: String| usage(format!("--fit-delay {}: {m}", trajectories::quote(file)));
    let mut text = String::new();
    std::fs::File::open(file)
        .map_err(|e| bad(e.to_string()))?
        .take(MAX_DOC)
        .read_to_string(&mut text)
        .map_err(|e| bad(e.to_string()))?;
    let rig: FrequencyDoc =
        serde_json::from_str(&text).map_err(|e| bad(format!("not a frequency response: {e}")))?;
    if rig.rig != spec.kind.name() || rig.joint != joint || rig.strategy != spec.strategy.name() {
        return Err(bad(format!(
            "it is {} joint {} under {}, not {} joint {joint} under {}",
            trajectories::quote(&rig.rig),
            rig.joint,
            trajectories::quote(&rig.strategy),
            spec.kind.name(),
            spec.strategy.name()
        )));
    }
    for (name, v) in &rig.gains {
        spec.gains
            .set(spec.kind, spec.strategy, name, *v)
            .map_err(|e| bad(e.to_string()))?;
    }
    // The measured response's excitation, repeated on the twin (the lines then coincide).
    let (design, _) = Ask {
        joint,
        excitation: &rig.excitation,
        f_min_hz: rig.f_min_hz,
        f_max_hz: rig.f_max_hz,
        amplitude_deg: rig.amplitude_deg,
        margins: target.name,
        rate_hz: RATE_HZ,
    }
    .check()
    .map_err(|e| bad(e.to_string()))?;
    let cost = |delay_ms: f64, spec: &mut TrialSpec| -> Result<(f64, usize), CliError> {
        spec.params.drive.command_delay = delay_ms * 1e-3;
        let m = measure_sim(spec, joint, design, target, |_| true).map_err(failed)?;
        let twin = server::doc::frequency::doc(&m, "sim");
        let (mut sum, mut w, mut n) = (0.0, 0.0, 0usize);
        for p in &rig.points {
            let Some(q) = twin.points.iter().find(|q| (q.f_hz - p.f_hz).abs() < 1e-9) else {
                continue;
            };
            let (Some(cp), Some(cq), Some(a), Some(b)) = (
                p.coherence,
                q.coherence,
                p.motor.phase_deg,
                q.motor.phase_deg,
            ) else {
                continue;
            };
            if cp < 0.5 || cq < 0.5 {
                continue;
            }
            let d = (a - b + 180.0).rem_euclid(360.0) - 180.0;
            sum += cp * d * d;
            w += cp;
            n += 1;
        }
        Ok(((sum / w.max(1e-12)).sqrt(), n))
    };
    let mut best = (f64::INFINITY, 0.0, 0usize);
    let mut grid = |from: f64, to: f64, step: f64, best: &mut (f64, f64, usize)| {
        let mut d = from.max(0.0);
        while d <= to.min(DELAY_MAX_MS) + 1e-9 {
            let (c, n) = cost(d, &mut spec)?;
            if n > 0 && c < best.0 {
                *best = (c, d, n);
            }
            d += step;
        }
        Ok::<(), CliError>(())
    };
    grid(0.0, DELAY_MAX_MS, 1.0, &mut best)?;
    let coarse = best.1;
    grid(coarse - 1.0, coarse + 1.0, 0.1, &mut best)?;
    if best.2 == 0 {
        return Err(failed(
            "no line of the measured response has a coherence of 0.5 or more on both",
        ));
    }
    let (rms, delay, lines) = best;
    if a.json {
        let doc = DelayFit {
            command_delay_ms: (delay * 10.0).round() / 10.0,
            phase_rms_deg: (rms * 100.0).round() / 100.0,
            lines,
        };
        println!("{}", server::doc::report::pretty(&doc));
    } else {
        println!(
            "command_delay_ms = {delay:.1} (the twin's motor-side phase within {rms:.2}° RMS of \
             the measured one over {lines} lines); use it as --set command_delay_ms={delay:.1}"
        );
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
