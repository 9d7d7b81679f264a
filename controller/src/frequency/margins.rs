//! The loop of one joint from its measured plant and the known controller, and what a servo
//! engineer reads off it: bandwidth, phase and gain margins, peak sensitivity, and gains for a
//! margin target.
//!
//! **The open loop** is broken at the plant's input (the joint's voltage), the other joints'
//! loops closed (one loop at a time): the inner PD sees the motor encoder, the outer loop the
//! link side, so with the measured plants `P_m` (motor) and `P_l` (link),
//! `L = C_in (P_m + C_out P_l)`, where `C_in = K_p + K_d D(z)` and `C_out` is the strategy's
//! outer joint loop: MaPaMan-I's dual `K_po + K_do D(z)`, the 3-RRR's dual integral
//! `K_i T / (1 − z⁻¹)`; `D(z) = (1 − z⁻¹)/T · α / (1 − (1 − α) z⁻¹)` is the controller's own
//! filtered difference (`strategy::Derivative`). The double-dual law's task-space PI acts
//! through the inverse kinematics on every joint at once; it is left out of `L` (its integral
//! is slow beside the inner loop's crossover; the outer joint loop is in).

use super::estimate::{Line, Responses, C};
use crate::rig::{RigKind, Strategy};
use crate::strategy::Gains;
use std::f64::consts::PI;

/// A margin target: Kollmorgen's "optimal" and softer presets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Its name.
    pub name: &'static str,
    /// Phase margin at least, degrees.
    pub pm_deg: f64,
    /// Gain margin at least, dB.
    pub gm_db: f64,
}

/// The presets, stiffest first.
pub const TARGETS: [Target; 4] = [
    Target {
        name: "optimal",
        pm_deg: 45.0,
        gm_db: 8.0,
    },
    Target {
        name: "moderate",
        pm_deg: 55.0,
        gm_db: 12.0,
    },
    Target {
        name: "soft",
        pm_deg: 60.0,
        gm_db: 20.0,
    },
    Target {
        name: "softest",
        pm_deg: 65.0,
        gm_db: 35.0,
    },
];

/// A number with its standard uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Est {
    /// The value.
    pub value: f64,
    /// Its standard uncertainty (same unit).
    pub sigma: f64,
}

/// What the loop's response says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margins {
    /// Closed-loop bandwidth (motor encoder, −3 dB), Hz; None if above the band.
    pub bandwidth_hz: Option<Est>,
    /// Phase margin at the gain crossover, degrees; None without a crossover in the band.
    pub phase_margin_deg: Option<Est>,
    /// The gain crossover, Hz.
    pub crossover_hz: Option<f64>,
    /// Gain margin at the phase crossover (−180°), dB; None when the phase stays above −180°
    /// in the band.
    pub gain_margin_db: Option<Est>,
    /// Peak of the sensitivity |1/(1 + L)|, dB.
    pub peak_sensitivity_db: Est,
}

/// The controller's filtered difference D(e^{jωT}).
fn d_of(z_inv: C, dt: f64, alpha: f64) -> C {
    (C::new(1.0, 0.0) - z_inv) / dt * alpha / (C::new(1.0, 0.0) - z_inv * (1.0 - alpha))
}

/// The known controller of one joint at `f` Hz: (C_in, C_out).
pub fn controller(kind: RigKind, s: Strategy, g: &Gains, dt: f64, f: f64) -> (C, C) {
    let z_inv = C::from_polar(1.0, -2.0 * PI * f * dt);
    let alpha = 1.0 - (-2.0 * PI * g.deriv_cutoff_hz * dt).exp();
    let d = d_of(z_inv, dt, alpha);
    let c_in = g.kp + d * g.kd;
    let c_out = match (kind, s) {
        (RigKind::Mapaman, Strategy::Single) => C::new(0.0, 0.0),
        (RigKind::Mapaman, _) => g.kpo + d * g.kdo,
        (RigKind::Rrr3, Strategy::Dual) => C::new(g.ki[0] * dt, 0.0) / (C::new(1.0, 0.0) - z_inv),
        (RigKind::Rrr3, _) => C::new(0.0, 0.0),
    };
    (c_in, c_out)
}

/// The open loop at each line, with its relative error (the plants', combined).
pub fn open_loop(kind: RigKind, s: Strategy, g: &Gains, dt: f64, r: &Responses) -> Vec<Line> {
    r.f_hz
        .iter()
        .zip(r.motor.iter().zip(&r.link))
        .map(|(f, (m, l))| {
            let (c_in, c_out) = controller(kind, s, g, dt, *f);
            let outer = c_out * l.h;
            let h = c_in * (m.h + outer);
            let plant = (m.h + outer).norm().max(1e-300);
            let sigma_rel =
                ((m.h.norm() * m.sigma_rel).powi(2) + (outer.norm() * l.sigma_rel).powi(2)).sqrt()
                    / plant;
            Line {
                h,
                sigma_rel,
                coherence: m
                    .coherence
                    .min(if c_out.norm() > 0.0 { l.coherence } else { 1.0 }),
            }
        })
        .collect()
}

/// Unwrapped phases of `h`, degrees, starting in (−360, 0] (the margins and the documents'
/// Bode points read the same unwrapping).
pub fn phases(h: &[C]) -> Vec<f64> {
    let mut out = Vec::with_capacity(h.len());
    let mut prev: Option<f64> = None;
    for v in h {
        let mut p = v.arg().to_degrees();
        if let Some(q) = prev {
            while p - q > 180.0 {
                p -= 360.0;
            }
            while p - q < -180.0 {
                p += 360.0;
            }
        } else if p > 0.0 {
            p -= 360.0;
        }
        out.push(p);
        prev = Some(p);
    }
    out
}

/// Interpolation weight of `x` between `a` and `b`.
fn frac(a: f64, b: f64, x: f64) -> f64 {
    if (b - a).abs() < 1e-300 {
        0.0
    } else {
        ((x - a) / (b - a)).clamp(0.0, 1.0)
    }
}

/// Margins of the open loop `l` (and the closed loop `t`, for the bandwidth) at `f_hz`.
pub fn margins(f_hz: &[f64], l: &[Line], t: &[Line]) -> Margins {
    let mag: Vec<f64> = l.iter().map(|x| x.h.norm()).collect();
    let ph = phases(&l.iter().map(|x| x.h).collect::<Vec<_>>());
    let deg = |s: f64| s.min(1.0).to_degrees(); // a relative error as a phase error, degrees
    let mut pm = None;
    let mut crossover = None;
    for k in 1..f_hz.len() {
        if mag[k - 1] >= 1.0 && mag[k] < 1.0 {
            let w = frac(mag[k - 1].log10(), mag[k].log10(), 0.0);
            let p = ph[k - 1] + w * (ph[k] - ph[k - 1]);
            let s = l[k - 1].sigma_rel.max(l[k].sigma_rel);
            pm = Some(Est {
                value: 180.0 + p,
                sigma: deg(s),
            });
            crossover = Some(f_hz[k - 1] * (f_hz[k] / f_hz[k - 1]).powf(w));
            break;
        }
    }
    let mut gm = None;
    for k in 1..f_hz.len() {
        if ph[k - 1] > -180.0 && ph[k] <= -180.0 {
            let w = frac(ph[k - 1], ph[k], -180.0);
            let m = mag[k - 1].log10() + w * (mag[k].log10() - mag[k - 1].log10());
            let s = l[k - 1].sigma_rel.max(l[k].sigma_rel);
            gm = Some(Est {
                value: -20.0 * m,
                sigma: 20.0 * (1.0 + s.min(1.0)).log10(),
            });
            break;
        }
    }
    let mut ms = Est {
        value: f64::NEG_INFINITY,
        sigma: 0.0,
    };
    for x in l {
        let one_plus = C::new(1.0, 0.0) + x.h;
        let db = -20.0 * one_plus.norm().log10();
        if db > ms.value {
            let rel = x.h.norm() * x.sigma_rel / one_plus.norm().max(1e-300);
            ms = Est {
                value: db,
                sigma: 20.0 * (1.0 + rel.min(1.0)).log10(),
            };
        }
    }
    Margins {
        bandwidth_hz: bandwidth(f_hz, t),
        phase_margin_deg: pm,
        crossover_hz: crossover,
        gain_margin_db: gm,
        peak_sensitivity_db: ms,
    }
}

/// The first frequency where the closed loop falls 3 dB below its low-frequency gain, with an
/// uncertainty from the lines' spacing and errors there.
fn bandwidth(f_hz: &[f64], t: &[Line]) -> Option<Est> {
    let base = t.first()?.h.norm();
    let edge = base / 2f64.sqrt();
    for k in 1..f_hz.len() {
        let (a, b) = (t[k - 1].h.norm(), t[k].h.norm());
        if a >= edge && b < edge {
            let w = frac(a.log10(), b.log10(), edge.log10());
            let f = f_hz[k - 1] * (f_hz[k] / f_hz[k - 1]).powf(w);
            // A magnitude error moves the crossing along the slope between the lines.
            let slope = (b.log10() - a.log10()) / (f_hz[k] / f_hz[k - 1]).log10();
            let dlog = t[k].sigma_rel.max(t[k - 1].sigma_rel) / std::f64::consts::LN_10;
            let sigma_log = if slope.abs() > 1e-9 {
                dlog / slope.abs()
            } else {
                1.0
            };
            let spacing = 0.5 * (f_hz[k] - f_hz[k - 1]) / 3f64.sqrt();
            let sigma = (f * (10f64.powf(sigma_log.min(1.0)) - 1.0)).hypot(spacing);
            return Some(Est { value: f, sigma });
        }
    }
    None
}

/// Inner gains for a margin target: the largest crossover over a grid of K_p and K_d around
/// the current ones (×¼ to ×4, inside the gains' ranges) whose predicted loop keeps the target,
/// with its predicted margins. The prediction is exact in the model of `L`: L scales with
/// C_in, the measured plants do not change with the gains.
#[allow(clippy::too_many_arguments)]
pub fn suggest(
    kind: RigKind,
    s: Strategy,
    g: &Gains,
    dt: f64,
    r: &Responses,
    target: Target,
    kp_range: (f64, f64),
    kd_range: (f64, f64),
) -> Option<(Gains, Margins)> {
    let l0 = open_loop(kind, s, g, dt, r);
    let mut best: Option<(f64, Gains, Margins)> = None;
    let steps = 17;
    for i in 0..steps {
        for j in 0..steps {
            let fi = 4f64.powf(2.0 * i as f64 / (steps - 1) as f64 - 1.0);
            let fj = 4f64.powf(2.0 * j as f64 / (steps - 1) as f64 - 1.0);
            let mut cand = *g;
            cand.kp = (g.kp * fi).clamp(kp_range.0, kp_range.1);
            cand.kd = (g.kd.max(1e-4) * fj).clamp(kd_range.0, kd_range.1);
            let l: Vec<Line> = r
                .f_hz
                .iter()
                .zip(&l0)
                .map(|(f, x)| {
                    let (old, _) = controller(kind, s, g, dt, *f);
                    let (new, _) = controller(kind, s, &cand, dt, *f);
                    Line {
                        h: x.h * new / old,
                        ..*x
                    }
                })
                .collect();
            // The closed loop T = L / (1 + L) of the candidate, for its bandwidth.
            let t: Vec<Line> = l
                .iter()
                .map(|x| Line {
                    h: x.h / (C::new(1.0, 0.0) + x.h),
                    ..*x
                })
                .collect();
            let m = margins(&r.f_hz, &l, &t);
            let keeps = m.phase_margin_deg.is_some_and(|p| p.value >= target.pm_deg)
                && m.gain_margin_db.is_none_or(|g| g.value >= target.gm_db)
                && m.peak_sensitivity_db.value.is_finite();
            let score = m.crossover_hz.unwrap_or(0.0);
            if keeps && best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, cand, m));
            }
        }
    }
    best.map(|(_, g, m)| (g, m))
}
