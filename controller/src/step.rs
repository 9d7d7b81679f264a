//! Step-response metrics of a run from its samples: rise time (10 % to 90 % of the step),
//! overshoot (beyond the step's target, in percent of the step) and settling time (from the
//! step's start until the response stays within a band of the target), the numbers a tuner
//! reads after a step test.
//!
//! The step is found in the desired trace: it starts where the desired value first leaves its
//! initial value, its target is the desired value furthest from the initial one, and the
//! response is judged until the desired value leaves the target again (a step trajectory goes
//! back home after its hold) or the samples end.

/// A step's response on one axis, in the samples' units and seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResponse {
    /// Target minus initial value (signed).
    pub amplitude: f64,
    /// From 10 % to 90 % of the step, s; `None` if the response never reached 90 %.
    pub rise_s: Option<f64>,
    /// Largest excursion beyond the target, in percent of |amplitude| (0 when none).
    pub overshoot_pct: f64,
    /// From the step's start until the response stays within `band` of the target, s; `None`
    /// if it is still outside when the hold ends.
    pub settling_s: Option<f64>,
    /// The response at the end of the hold: the mean of its last tenth (at least one sample),
    /// in the samples' unit.
    pub final_value: f64,
    /// Target minus final value (desired − measured, the sign of every error here).
    pub steady_state_error: f64,
    /// The furthest the response got towards the target, in percent of the step (100 at the
    /// target; above 100 with overshoot).
    pub peak_pct: f64,
}

/// The settling band: 2 % of the step, the usual choice.
pub const SETTLING_BAND: f64 = 0.02;

/// The step response of `measured` to the step in `desired` (same length as `t`, sorted in
/// time; NaN where there is no value). `None` when the desired trace has no step (it never
/// moves by more than `1e-9` of its scale) or the hold has no finite measured sample.
pub fn response(t: &[f64], desired: &[f64], measured: &[f64], band: f64) -> Option<StepResponse> {
    let n = t.len().min(desired.len()).min(measured.len());
    let first = (0..n).find(|&i| desired[i].is_finite())?;
    let y0 = desired[first];
    // The target: the desired value furthest from the start.
    let (mut target, mut far) = (y0, 0.0);
    for &d in &desired[first..n] {
        if d.is_finite() && (d - y0).abs() > far {
            far = (d - y0).abs();
            target = d;
        }
    }
    let amplitude = target - y0;
    let scale = y0.abs().max(target.abs()).max(1e-12);
    if far <= 1e-9 * scale {
        return None;
    }
    let tol = 1e-3 * far; // "has left" and "has reached" the desired plateau
    let start = (first..n).find(|&i| (desired[i] - y0).abs() > tol)?;
    let reached = (start..n).find(|&i| (desired[i] - target).abs() <= tol)?;
    let end = (reached..n)
        .find(|&i| (desired[i] - target).abs() > tol)
        .unwrap_or(n);
    // Progress of the response towards the target: 0 at the start value, 1 at the target.
    let progress = |i: usize| (measured[i] - y0) / amplitude;
    let crossing =
        |level: f64| (start..end).find(|&i| measured[i].is_finite() && progress(i) >= level);
    let rise_s = match (crossing(0.1), crossing(0.9)) {
        (Some(a), Some(b)) => Some(t[b] - t[a]),
        _ => None,
    };
    let mut peak = f64::NEG_INFINITY;
    let mut last_out = None;
    let mut any = false;
    for i in start..end {
        if !measured[i].is_finite() {
            continue;
        }
        any = true;
        peak = peak.max(progress(i));
        if (measured[i] - target).abs() > band * far {
            last_out = Some(i);
        }
    }
    if !any {
        return None;
    }
    let settling_s = match last_out {
        None => Some(0.0),
        Some(i) if i + 1 < end => Some(t[i + 1] - t[start]),
        Some(_) => None,
    };
    let final_value = tail_mean(&measured[reached..end]).unwrap_or(f64::NAN);
    Some(StepResponse {
        amplitude,
        rise_s,
        overshoot_pct: 100.0 * (peak - 1.0).max(0.0),
        settling_s,
        final_value,
        steady_state_error: target - final_value,
        peak_pct: 100.0 * peak,
    })
}

/// The mean of the finite values in the last tenth of `v` (at least its last finite value).
fn tail_mean(v: &[f64]) -> Option<f64> {
    let finite: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    let k = (finite.len() / 10).max(1).min(finite.len());
    let tail = &finite[finite.len().checked_sub(k)?..];
    (!tail.is_empty()).then(|| tail.iter().sum::<f64>() / tail.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A step of `a` at 0.5 s, held to 3 s, then home; the response is a second-order system
    /// with damping `zeta` and natural frequency `wn`, sampled at 1 kHz.
    fn second_order(a: f64, zeta: f64, wn: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let dt = 1e-3;
        let n = 4000;
        let t: Vec<f64> = (0..n).map(|k| k as f64 * dt).collect();
        let d: Vec<f64> = t
            .iter()
            .map(|&t| if (0.5..3.0).contains(&t) { a } else { 0.0 })
            .collect();
        let (mut y, mut v) = (0.0, 0.0);
        let mut m = Vec::with_capacity(n);
        for &r in &d {
            m.push(y);
            let acc = wn * wn * (r - y) - 2.0 * zeta * wn * v;
            v += acc * dt;
            y += v * dt;
        }
        (t, d, m)
    }

    #[test]
    fn an_underdamped_response_has_the_textbook_overshoot_and_times() {
        let (zeta, wn) = (0.3, 20.0);
        let (t, d, m) = second_order(5.0, zeta, wn);
        let r = response(&t, &d, &m, SETTLING_BAND).unwrap();
        assert!((r.amplitude - 5.0).abs() < 1e-12);
        // Overshoot of a second-order system: exp(-pi zeta / sqrt(1 - zeta^2)).
        let want = 100.0 * (-std::f64::consts::PI * zeta / (1.0 - zeta * zeta).sqrt()).exp();
        assert!(
            (r.overshoot_pct - want).abs() < 1.0,
            "{} vs {want}",
            r.overshoot_pct
        );
        // Settling within 2 %: about 4 / (zeta wn) = 0.67 s.
        let ts = r.settling_s.unwrap();
        assert!((0.45..0.8).contains(&ts), "{ts}");
        // Rise 10-90 % of an underdamped system is a fraction of its period.
        let tr = r.rise_s.unwrap();
        assert!((0.03..0.1).contains(&tr), "{tr}");
    }

    #[test]
    fn a_negative_step_and_an_overdamped_response() {
        let (t, d, m) = second_order(-2.0, 1.5, 30.0);
        let r = response(&t, &d, &m, SETTLING_BAND).unwrap();
        assert!((r.amplitude + 2.0).abs() < 1e-12);
        assert!(r.overshoot_pct < 1e-6, "{}", r.overshoot_pct);
        assert!(r.rise_s.unwrap() > 0.1, "{:?}", r.rise_s);
        assert!(r.settling_s.unwrap() > r.rise_s.unwrap());
    }

    #[test]
    fn a_response_that_never_gets_there_has_no_rise_and_no_settling() {
        let (t, d, _) = second_order(1.0, 0.7, 10.0);
        let m: Vec<f64> = d.iter().map(|v| 0.5 * v).collect();
        let r = response(&t, &d, &m, SETTLING_BAND).unwrap();
        assert_eq!(r.rise_s, None);
        assert_eq!(r.settling_s, None);
        assert_eq!(r.overshoot_pct, 0.0);
        // Held at half the step: the final value, the error left and how far it got say so.
        assert!((r.final_value - 0.5).abs() < 1e-12, "{}", r.final_value);
        assert!((r.steady_state_error - 0.5).abs() < 1e-12);
        assert!((r.peak_pct - 50.0).abs() < 1e-9, "{}", r.peak_pct);
    }

    #[test]
    fn a_response_that_stalls_and_falls_back_reports_its_peak_and_its_end() {
        // Up to 76 % of a 5-unit step, then back to 20 % by the end of the hold (a loop held
        // by friction whose windup relaxes).
        let t: Vec<f64> = (0..3000).map(|k| k as f64 * 1e-3).collect();
        let d: Vec<f64> = t
            .iter()
            .map(|&t| if t >= 0.5 { 5.0 } else { 0.0 })
            .collect();
        let m: Vec<f64> = t
            .iter()
            .map(|&t| match t {
                t if t < 0.5 => 0.0,
                t if t < 1.0 => 3.8 * (t - 0.5) / 0.5,
                t => 3.8 - 2.8 * ((t - 1.0) / 2.0).min(1.0),
            })
            .collect();
        let r = response(&t, &d, &m, SETTLING_BAND).unwrap();
        assert_eq!(r.rise_s, None);
        assert!((r.peak_pct - 76.0).abs() < 0.5, "{}", r.peak_pct);
        assert!((r.final_value - 1.0).abs() < 0.2, "{}", r.final_value);
        assert!((r.steady_state_error - 4.0).abs() < 0.2);
    }

    #[test]
    fn no_step_no_metrics() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 0.01).collect();
        let flat = vec![3.0; 100];
        assert_eq!(response(&t, &flat, &flat, SETTLING_BAND), None);
        let nan = vec![f64::NAN; 100];
        let (t2, d2, _) = second_order(1.0, 0.7, 10.0);
        assert_eq!(response(&t2, &d2, &nan[..].repeat(40), SETTLING_BAND), None);
        assert_eq!(response(&t, &nan, &flat, SETTLING_BAND), None);
    }
}
