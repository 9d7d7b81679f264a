//! The trajectory CSV parser (`trajectories::from_csv`) on arbitrary text, for both rigs: it
//! never panics; every error is a `Csv` error on a line of the text, a one-line sentence
//! without control characters and of bounded length; a trajectory it accepts has at least two
//! finite samples on the 1 ms grid, a metrics window inside it, and survives `to_csv` →
//! `from_csv` with the same samples (to rounding).

#![no_main]

use controller::rig::RigKind;
use libfuzzer_sys::fuzz_target;
use trajectories::{from_csv, to_csv, TrajectoryError, SAMPLE_DT};

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    for kind in RigKind::ALL {
        let frame = kind.frame();
        match from_csv(text, &frame, "fuzz") {
            Err(e) => {
                let TrajectoryError::Csv { line, message } = &e else {
                    panic!("not a CSV error: {e:?}");
                };
                let lines = text.lines().count().max(1);
                assert!(*line >= 1 && *line <= lines, "line {line} of {lines}");
                assert!(!message.is_empty());
                let s = e.to_string();
                assert!(
                    !s.chars().any(char::is_control),
                    "an error message with a control character: {s:?}"
                );
                assert!(s.chars().count() < 400, "a long error message: {s:?}");
            }
            Ok(tr) => {
                assert_eq!(tr.dt, SAMPLE_DT);
                assert!(tr.samples.len() >= 2);
                assert!(
                    tr.samples.iter().flatten().all(|v| v.is_finite()),
                    "non-finite samples from finite rows"
                );
                assert!(tr.measure.0 <= tr.measure.1);
                assert!(tr.measure.1 <= tr.duration() + 1e-9);
                let back = from_csv(&to_csv(&tr, &frame, 1), &frame, "fuzz")
                    .expect("to_csv writes what from_csv reads");
                assert_eq!(back.samples.len(), tr.samples.len());
                for (a, b) in tr.samples.iter().zip(&back.samples) {
                    for i in 0..3 {
                        let tol = 1e-9 * a[i].abs().max(1.0);
                        assert!((a[i] - b[i]).abs() <= tol, "{a:?} vs {b:?}");
                    }
                }
            }
        }
    }
});
