//! The trajectory spec parser on arbitrary text: `str::parse::<Spec>` and `Spec::from_params`
//! never panic; a parsed spec validates, its canonical text (`Display`) parses back to the
//! same spec, and `from_params(kind, params)` gives it back; a spec of bounded size (at most
//! 30 s, not a file) builds on both rigs without panicking, into finite samples at rest at
//! their ends, and planning it on its rig never panics. Errors are one-line sentences.
//!
//! Input: UTF-8 text. A first byte `\x01` switches to `from_params`: the first line is the
//! kind, every further line a `key=value` pair.

#![no_main]

use controller::rig::{Kinematics, RigKind};
use libfuzzer_sys::fuzz_target;
use trajectories::{Spec, TrajectoryError};

/// How long the spec's trajectory would be, s (None for a file).
fn duration(spec: &Spec) -> Option<f64> {
    Some(match spec {
        Spec::Bicycle8 { duration_s, .. } => *duration_s,
        Spec::Circle {
            radius_mm,
            speed_mm_s,
            approach_s,
            dwell_s,
        } => approach_s + 2.0 * dwell_s + 2.0 * std::f64::consts::PI * radius_mm / speed_mm_s,
        Spec::Sine {
            freq_hz, cycles, ..
        } => cycles / freq_hz,
        Spec::Step { hold_s, .. } => 0.5 + 2.0 * hold_s,
        Spec::File { .. } => return None,
    })
}

fn check_error(e: &TrajectoryError) {
    let text = e.to_string();
    assert!(!text.is_empty());
    assert!(
        !text.chars().any(char::is_control),
        "an error message with a control character: {text:?}"
    );
    assert!(text.chars().count() < 400, "a long error message: {text:?}");
}

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let parsed = if let Some(rest) = text.strip_prefix('\u{1}') {
        let mut lines = rest.split('\n');
        let kind = lines.next().unwrap_or_default();
        let params: Vec<(String, String)> = lines
            .map(|l| {
                let (k, v) = l.split_once('=').unwrap_or((l, ""));
                (k.to_string(), v.to_string())
            })
            .collect();
        Spec::from_params(kind, &params)
    } else {
        text.parse::<Spec>()
    };
    let spec = match parsed {
        Ok(spec) => spec,
        Err(e) => return check_error(&e),
    };
    assert_eq!(spec.validate(), Ok(()));
    let canonical = spec.to_string();
    assert_eq!(canonical.parse::<Spec>().as_ref(), Ok(&spec), "{canonical}");
    assert_eq!(
        Spec::from_params(spec.kind(), &spec.params()).as_ref(),
        Ok(&spec)
    );
    let Some(d) = duration(&spec) else {
        return;
    };
    if !(d <= 30.0) {
        return;
    }
    for kind in RigKind::ALL {
        let frame = kind.frame();
        match spec.build(&frame) {
            Err(e) => check_error(&e),
            Ok(tr) => {
                assert_eq!(tr.name, canonical);
                assert!(tr.samples.len() >= 2);
                assert!(
                    tr.samples.iter().flatten().all(|v| v.is_finite()),
                    "{canonical}"
                );
                assert!(tr.measure.0 <= tr.measure.1 && tr.measure.1 <= tr.duration() + 1e-9);
                assert_eq!(tr.samples[0], frame.home, "{canonical} starts at home");
                let _ = Kinematics::nominal(kind)
                    .plan(&tr)
                    .map_err(|e| e.to_string());
            }
        }
    }
});
