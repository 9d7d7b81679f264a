//! Simple shapes: the 3-RRR circle (MODELS.md §5.2), a faded sine and a step on one axis, and
//! the sampling helpers the other generators share.
//!
//! Everything here is SI. The generators trust their arguments: [`crate::Spec::build`] has
//! validated them (finite, in range, a known axis) before it calls in.

use std::f64::consts::PI;

use crate::{TaskFrame, Trajectory, SAMPLE_DT};

/// Cubic time scaling `s = 3τ² − 2τ³`, clamped to `[0, 1]` outside `τ ∈ [0, 1]`.
/// Starts and stops with zero slope.
/// NaN counts as 0.
pub(crate) fn cubic(tau: f64) -> f64 {
    let t = if tau.is_nan() {
        0.0
    } else {
        tau.clamp(0.0, 1.0)
    };
    t * t * (3.0 - 2.0 * t)
}

/// Raised-cosine ramp `½(1 − cos πu)` from 0 at `u ≤ 0` to 1 at `u ≥ 1`, with zero slope at
/// both ends. NaN counts as 0 (a zero-length fade of a zero-length trajectory).
pub(crate) fn raised_cosine(u: f64) -> f64 {
    let u = if u.is_nan() { 0.0 } else { u.clamp(0.0, 1.0) };
    0.5 - 0.5 * (PI * u).cos()
}

/// Number of sample intervals that cover `duration_s`: the last sample lies at or (by less than
/// one period) after the end, and there is at least one interval, so at least two samples.
pub(crate) fn intervals(duration_s: f64) -> usize {
    // The small tolerance keeps 10.0 s at 10 000 intervals despite rounding in 10.0 / 1e-3.
    let n = (duration_s / SAMPLE_DT - 1e-6).ceil();
    if n >= 1.0 {
        n as usize
    } else {
        1
    }
}

/// Samples `pose(t)` at `t = k · SAMPLE_DT` for `k = 0..=intervals(duration_s)`, with `t`
/// clamped to `duration_s` and the last sample taken at exactly `duration_s`, so that it is the
/// pose at the end.
pub(crate) fn sample(duration_s: f64, mut pose: impl FnMut(f64) -> [f64; 3]) -> Vec<[f64; 3]> {
    let n = intervals(duration_s);
    (0..=n)
        .map(|k| {
            let t = if k == n {
                duration_s
            } else {
                (k as f64 * SAMPLE_DT).min(duration_s)
            };
            pose(t)
        })
        .collect()
}

/// Parameters of the 3-RRR circle, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Circle {
    /// Indices of the x, y and alpha axes in the frame.
    pub axes: [usize; 3],
    /// Radius, m.
    pub radius: f64,
    /// Average path speed on the circle, m/s.
    pub speed: f64,
    /// Duration of the move from home to the circle's start point, s (> 0).
    pub approach_s: f64,
    /// Dwell at the start point before and after the circle, s (≥ 0).
    pub dwell_s: f64,
}

impl Circle {
    /// Time to go once round the circle, `T = 2πR / v_avg`, s.
    pub(crate) fn period(&self) -> f64 {
        2.0 * PI * self.radius / self.speed
    }
}

/// The 3-RRR circle of MODELS.md §5.2: centred on the base centroid (the frame's origin),
/// `alpha = 0`, starting at `(R, 0)` and going once round counter-clockwise with cubic time
/// scaling over `T = 2πR / v_avg`.
///
/// Timeline: a cubic-scaled straight move from `frame.home` to `(R, 0, 0)` over `approach_s`,
/// a dwell of `dwell_s`, the circle, and another dwell of `dwell_s`. The trajectory therefore
/// ends at rest at the circle's start point, not at home. The metrics window is the circle
/// alone: `(approach_s + dwell_s, approach_s + dwell_s + T)`.
pub(crate) fn circle(frame: &TaskFrame, c: &Circle, name: String) -> Trajectory {
    let [ix, iy, ia] = c.axes;
    let home = frame.home;
    let mut start = home;
    start[ix] = c.radius;
    start[iy] = 0.0;
    start[ia] = 0.0;
    let period = c.period();
    let t_circle = c.approach_s + c.dwell_s;
    let t_after = t_circle + period;
    let duration = t_after + c.dwell_s;
    let samples = sample(duration, |t| {
        if t < c.approach_s {
            let s = cubic(t / c.approach_s);
            std::array::from_fn(|i| home[i] + s * (start[i] - home[i]))
        } else if t <= t_circle || t >= t_after {
            start
        } else {
            let angle = 2.0 * PI * cubic((t - t_circle) / period);
            let mut p = start;
            p[ix] = c.radius * angle.cos();
            p[iy] = c.radius * angle.sin();
            p
        }
    });
    Trajectory {
        name,
        dt: SAMPLE_DT,
        samples,
        measure: (t_circle, t_after),
    }
}

/// A sine on one axis: `home + A sin(2πft) w(t)`, lasting `cycles / f`, where `w` is a
/// raised-cosine fade-in and fade-out of `min(1 s, duration / 4)` each, so the trajectory
/// starts and ends at rest at home even for a fractional number of cycles. Metrics over the
/// whole trajectory.
pub(crate) fn sine(
    frame: &TaskFrame,
    axis: usize,
    amplitude: f64,
    freq_hz: f64,
    cycles: f64,
    name: String,
) -> Trajectory {
    let duration = cycles / freq_hz;
    let fade = (duration / 4.0).min(1.0);
    let samples = sample(duration, |t| {
        let w = raised_cosine(t / fade) * raised_cosine((duration - t) / fade);
        let mut p = frame.home;
        p[axis] += amplitude * (2.0 * PI * freq_hz * t).sin() * w;
        p
    });
    let end = (samples.len() - 1) as f64 * SAMPLE_DT;
    Trajectory {
        name,
        dt: SAMPLE_DT,
        samples,
        measure: (0.0, end),
    }
}

/// Time at home before a step, s.
pub(crate) const STEP_LEAD_S: f64 = 0.5;

/// Quintic (minimum-jerk) time scaling `s = 10u³ − 15u⁴ + 6u⁵`, clamped to `[0, 1]` outside
/// `u ∈ [0, 1]`: zero rate and zero acceleration at both ends, bounded jerk (peak rate
/// `1.875/T`, peak acceleration `5.77/T²`, peak jerk `60/T³` for a transition of `T`).
/// NaN counts as 0.
pub(crate) fn quintic(u: f64) -> f64 {
    let u = if u.is_nan() { 0.0 } else { u.clamp(0.0, 1.0) };
    u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
}

/// A step on one axis: home for 0.5 s, then up by `amplitude`, held, and back home. Each edge
/// is a minimum-jerk transition of `rise_s` ([`quintic`]); `rise_s = 0` gives the sharp step
/// of one sample. The up edge starts at 0.5 s, the down edge `hold_s` later, and the
/// trajectory ends `hold_s` after that, at home (so a step lasts `0.5 + 2·hold_s` s whatever
/// its rise). The caller guarantees `0 ≤ rise_s ≤ hold_s`. Edges fall on whole samples.
/// Metrics over the whole trajectory.
pub(crate) fn step(
    frame: &TaskFrame,
    axis: usize,
    amplitude: f64,
    hold_s: f64,
    rise_s: f64,
    name: String,
) -> Trajectory {
    let lead = (STEP_LEAD_S / SAMPLE_DT).round() as usize;
    let hold = ((hold_s / SAMPLE_DT).round() as usize).max(1);
    let rise = ((rise_s / SAMPLE_DT).round() as usize).min(hold);
    // How far up the edge starting at sample `from` is at sample `k`: 0 before, 1 after.
    let edge = |k: usize, from: usize| -> f64 {
        if k < from {
            0.0
        } else if rise == 0 {
            1.0
        } else {
            quintic((k - from) as f64 / rise as f64)
        }
    };
    let samples: Vec<[f64; 3]> = (0..=lead + 2 * hold)
        .map(|k| {
            let mut p = frame.home;
            let up = edge(k, lead) - edge(k, lead + hold);
            if up != 0.0 {
                p[axis] += amplitude * up;
            }
            p
        })
        .collect();
    let end = (samples.len() - 1) as f64 * SAMPLE_DT;
    Trajectory {
        name,
        dt: SAMPLE_DT,
        samples,
        measure: (0.0, end),
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::test_frames::{mapaman, rrr3};

    /// Largest speed between successive samples over the three axes (Euclidean), per second.
    pub(crate) fn max_speed(tr: &Trajectory, axes: &[usize]) -> f64 {
        tr.samples
            .windows(2)
            .map(|w| {
                axes.iter()
                    .map(|&i| (w[1][i] - w[0][i]).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    / tr.dt
            })
            .fold(0.0, f64::max)
    }

    /// Asserts that the trajectory starts at `start` and ends at `end` (to `tol`) at rest: the
    /// rate over the first and last sample periods is below 1 % of the axis' peak rate (a
    /// smooth start from rest has a first difference of order `dt`, not zero).
    pub(crate) fn assert_at_rest(tr: &Trajectory, start: [f64; 3], end: [f64; 3], tol: f64) {
        let n = tr.samples.len();
        assert!(n >= 2);
        for i in 0..3 {
            assert!((tr.samples[0][i] - start[i]).abs() <= tol, "start {i}");
            assert!((tr.samples[n - 1][i] - end[i]).abs() <= tol, "end {i}");
            let peak = max_speed(tr, &[i]);
            let v0 = (tr.samples[1][i] - tr.samples[0][i]) / tr.dt;
            let v1 = (tr.samples[n - 1][i] - tr.samples[n - 2][i]) / tr.dt;
            let limit = 1e-2 * peak;
            assert!(
                v0.abs() <= limit && v1.abs() <= limit,
                "rate {i}: {v0} {v1}, peak {peak}"
            );
        }
    }

    fn paper_circle(radius: f64, speed: f64) -> Circle {
        Circle {
            axes: [0, 1, 2],
            radius,
            speed,
            approach_s: 3.0,
            dwell_s: 1.0,
        }
    }

    #[test]
    fn helpers_have_the_right_ends() {
        assert_eq!(cubic(-1.0), 0.0);
        assert_eq!(cubic(0.5), 0.5);
        assert_eq!(cubic(2.0), 1.0);
        assert_eq!(raised_cosine(0.0), 0.0);
        assert!((raised_cosine(0.5) - 0.5).abs() < 1e-15);
        assert_eq!(raised_cosine(1.0), 1.0);
        assert_eq!(raised_cosine(f64::NAN), 0.0);
        assert_eq!(cubic(f64::NAN), 0.0);
        assert_eq!(intervals(10.0), 10_000);
        assert_eq!(intervals(10.0005), 10_001);
        assert_eq!(intervals(0.0), 1);
        assert_eq!(intervals(1e-12), 1);
        assert_eq!(
            sample(0.0025, |t| [t, 0.0, 0.0]).last(),
            Some(&[0.0025, 0.0, 0.0])
        );
    }

    #[test]
    fn circle_period_matches_the_paper_table() {
        for (r, v, t) in [
            (0.08, 0.021, 23.94),
            (0.08, 0.042, 11.97),
            (0.04, 0.021, 11.97),
            (0.04, 0.042, 5.98),
        ] {
            let tr = circle(&rrr3(), &paper_circle(r, v), "c".into());
            assert!((tr.measure.0 - 4.0).abs() < 1e-12);
            let period = tr.measure.1 - tr.measure.0;
            assert!((period - t).abs() < 0.01, "{r} {v}: {period}");
            assert!((tr.duration() - (5.0 + period)).abs() <= SAMPLE_DT);
        }
    }

    #[test]
    fn circle_is_round_in_its_window_and_peaks_at_one_and_a_half_times_the_average_speed() {
        let c = paper_circle(0.08, 0.021);
        let tr = circle(&rrr3(), &c, "c".into());
        let mut in_window = 0;
        for (k, p) in tr.samples.iter().enumerate() {
            let t = k as f64 * tr.dt;
            if tr.in_measure(t) {
                in_window += 1;
                assert!(((p[0].hypot(p[1])) - 0.08).abs() < 1e-9, "t = {t}");
                assert_eq!(p[2], 0.0);
            }
        }
        assert!(in_window > 23_000);
        let window = Trajectory {
            samples: tr.samples
                [(tr.measure.0 / tr.dt).ceil() as usize..=(tr.measure.1 / tr.dt).floor() as usize]
                .to_vec(),
            ..tr.clone()
        };
        let peak = max_speed(&window, &[0, 1]);
        assert!((peak / 0.021 - 1.5).abs() < 2e-3, "peak speed {peak}");
        // Half-way round, at T/2, the platform is at (-R, 0).
        let mid = tr.at(0.5 * (tr.measure.0 + tr.measure.1));
        assert!((mid[0] + 0.08).abs() < 1e-9 && mid[1].abs() < 1e-9);
    }

    #[test]
    fn circle_approaches_from_home_and_ends_at_rest_at_its_start_point() {
        let mut frame = rrr3();
        frame.home = [0.01, -0.02, 0.05];
        let tr = circle(&frame, &paper_circle(0.04, 0.042), "c".into());
        assert_at_rest(&tr, frame.home, [0.04, 0.0, 0.0], 1e-12);
        // Straight line: the approach stays on the segment from home to the start point.
        for k in 0..3000 {
            let p = tr.samples[k];
            let s = (p[0] - 0.01) / 0.03;
            assert!((-1e-12..=1.0 + 1e-12).contains(&s));
            assert!((p[1] - (-0.02 + 0.02 * s)).abs() < 1e-12);
            assert!((p[2] - (0.05 - 0.05 * s)).abs() < 1e-12);
        }
        // Dwells at the start point before and after the circle.
        assert_eq!(tr.at(3.5), [0.04, 0.0, 0.0]);
        let after = tr.measure.1 + 0.5;
        assert!((tr.at(after)[0] - 0.04).abs() < 1e-12 && tr.at(after)[1].abs() < 1e-12);
    }

    #[test]
    fn sine_moves_one_axis_and_fades_in_and_out() {
        let frame = mapaman();
        let tr = sine(&frame, 1, 0.1, 0.5, 3.0, "s".into());
        assert!((tr.duration() - 6.0).abs() < 1e-12);
        assert_eq!(tr.measure, (0.0, tr.duration()));
        assert_at_rest(&tr, frame.home, frame.home, 1e-15);
        for p in &tr.samples {
            assert_eq!(p[0], 0.0);
            assert_eq!(p[2], 0.22);
            assert!(p[1].abs() <= 0.1 + 1e-15);
        }
        // After the 1 s fade the sine is at full amplitude: peak at t = 1.5 s.
        assert!((tr.at(1.5)[1] + 0.1).abs() < 1e-12);
        let peak = max_speed(&tr, &[1]);
        assert!((peak - 0.1 * 2.0 * PI * 0.5).abs() < 1e-3, "{peak}");
    }

    #[test]
    fn short_sine_fades_over_a_quarter_of_its_duration() {
        let frame = mapaman();
        // 0.5 cycle at 1 Hz: 0.5 s, fades of 0.125 s, ends on a zero of the sine anyway.
        let tr = sine(&frame, 0, 0.2, 1.0, 0.5, "s".into());
        assert_eq!(tr.samples.len(), 501);
        assert_at_rest(&tr, frame.home, frame.home, 1e-15);
        assert!((tr.at(0.25)[0] - 0.2).abs() < 1e-12);
        // A fractional cycle that ends off a zero still ends at rest.
        let tr = sine(&frame, 0, 0.2, 1.0, 2.3, "s".into());
        assert_at_rest(&tr, frame.home, frame.home, 1e-15);
    }

    #[test]
    fn sharp_step_holds_then_returns_home() {
        let frame = mapaman();
        let tr = step(&frame, 2, 0.005, 2.0, 0.0, "st".into());
        assert_eq!(tr.samples.len(), 4501);
        assert!((tr.duration() - 4.5).abs() < 1e-12);
        assert_eq!(tr.samples[499], frame.home);
        assert_eq!(tr.samples[500], [0.0, 0.0, 0.225]);
        assert_eq!(tr.samples[2499], [0.0, 0.0, 0.225]);
        assert_eq!(tr.samples[2500], frame.home);
        assert_at_rest(&tr, frame.home, frame.home, 0.0);
    }

    #[test]
    fn smooth_step_rises_with_bounded_rate_and_acceleration() {
        let frame = mapaman();
        let (a, rise) = (0.1, 0.25);
        let tr = step(&frame, 0, a, 2.0, rise, "st".into());
        assert_eq!(
            tr.samples.len(),
            4501,
            "the rise does not change the duration"
        );
        assert_eq!(tr.samples[500], frame.home);
        assert!(
            (tr.samples[625][0] - 0.05).abs() < 1e-12,
            "half-way at half the rise"
        );
        assert_eq!(tr.samples[750][0], a);
        assert_eq!(tr.samples[2500][0], a);
        assert!((tr.samples[2625][0] - 0.05).abs() < 1e-12);
        assert_eq!(tr.samples[2750], frame.home);
        assert_at_rest(&tr, frame.home, frame.home, 0.0);
        // Peak rate 1.875 A/T and peak acceleration 5.77 A/T² (10/√3 A/T²).
        let v: Vec<f64> = tr
            .samples
            .windows(2)
            .map(|w| (w[1][0] - w[0][0]) / tr.dt)
            .collect();
        let peak_v = v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        assert!((peak_v / (1.875 * a / rise) - 1.0).abs() < 1e-3, "{peak_v}");
        let peak_a = v
            .windows(2)
            .map(|w| ((w[1] - w[0]) / tr.dt).abs())
            .fold(0.0, f64::max);
        let want = 10.0 / 3f64.sqrt() * a / (rise * rise);
        assert!((peak_a / want - 1.0).abs() < 1e-2, "{peak_a} vs {want}");
        // The other axes stay at home.
        assert!(tr.samples.iter().all(|p| p[1] == 0.0 && p[2] == 0.22));
    }

    #[test]
    fn quintic_has_the_right_ends() {
        assert_eq!(quintic(f64::NAN), 0.0);
        assert_eq!(quintic(-1.0), 0.0);
        assert_eq!(quintic(0.5), 0.5);
        assert_eq!(quintic(1.0), 1.0);
        assert_eq!(quintic(7.0), 1.0);
    }
}
