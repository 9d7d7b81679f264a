//! The analytic linearised twin at home, for the known answers: with no backlash, no friction
//! and a lossless gear (η = 1), the plant of MODELS.md §4 is linear about a pose: per joint the
//! armature `L i' = u − R i − k_t ω_m`, the motor `J_m ω_m' = k_t i − b_m ω_m − τ_g / N`, the
//! gear `τ_g = k_g (θ_m/N − q) + c_g (ω_m/N − q')`, and the links `M q'' = τ_g − b_l q'` with
//! the mass matrix at home. Each joint's voltage is held over a period (a zero-order hold, as
//! the loop commands it), delayed by the command path.
//!
//! [`closed_loop_plants`] gives what the measurement estimates: the plant seen by joint J's
//! encoders with every joint under its inner PD (the loops of the others closed), so a test
//! compares the measurement with this model at the same lines.

use super::estimate::C;
use super::margins::controller;
use crate::params::PlantParams;
use crate::rig::{RigKind, Strategy};
use crate::strategy::Gains;
use nalgebra::{Matrix3, SMatrix, SVector};
use std::f64::consts::PI;

type M15 = SMatrix<C, 15, 15>;

/// The 3×3 responses (motor angle at the link, link angle) per volt at `f` Hz of the linear
/// twin with mass matrix `m`: column k is joint k's voltage.
pub fn open_plants(p: &PlantParams, m: &Matrix3<f64>, f: f64) -> (Matrix3<C>, Matrix3<C>) {
    let d = p.drive;
    let (n, bl) = (d.n, p.link.b_l);
    let s = C::new(0.0, 2.0 * PI * f);
    let one = C::new(1.0, 0.0);
    // State per joint k: i (3k), θ_m/N (3k+1), ω_m/N (3k+2); links q (9..12), q' (12..15).
    // Rows: (s E − A) x = B u, written directly as the residuals of the equations.
    let mut a = M15::zeros();
    for k in 0..3 {
        let (i, th, w) = (3 * k, 3 * k + 1, 3 * k + 2);
        let (q, qd) = (9 + k, 12 + k);
        // L s i + R i + k_t N ω = u   (ω_m = N·(ω_m/N))
        a[(i, i)] = s * d.l + d.r;
        a[(i, w)] = one * (d.k_t * n);
        // s θ − ω = 0
        a[(th, th)] = s;
        a[(th, w)] = -one;
        // J_m N s ω = k_t i − b_m N ω − τ_g/N, τ_g = k_g (θ − q) + c_g (ω − q')
        a[(w, w)] = s * (d.j_m * n) + d.b_m * n + d.c_g / n;
        a[(w, i)] = -one * d.k_t;
        a[(w, th)] = one * (d.k_g / n);
        a[(w, q)] = -one * (d.k_g / n);
        a[(w, qd)] = -one * (d.c_g / n);
        // s q − q' = 0
        a[(q, q)] = s;
        a[(q, qd)] = -one;
        // Σ_j M_kj s q'_j + b_l q'_k − τ_g,k = 0
        for j in 0..3 {
            a[(qd, 12 + j)] += s * m[(k, j)];
        }
        a[(qd, qd)] += one * (bl + d.c_g);
        a[(qd, q)] += one * d.k_g;
        a[(qd, th)] -= one * d.k_g;
        a[(qd, w)] -= one * d.c_g;
    }
    let lu = a.lu();
    let (mut pm, mut pl) = (Matrix3::<C>::zeros(), Matrix3::<C>::zeros());
    for col in 0..3 {
        let mut b = SVector::<C, 15>::zeros();
        b[3 * col] = one;
        if let Some(x) = lu.solve(&b) {
            for row in 0..3 {
                pm[(row, col)] = x[3 * row + 1];
                pl[(row, col)] = x[9 + row];
            }
        }
    }
    (pm, pl)
}

/// The plants joint `joint` (1-based) sees in closed loop, as the measurement estimates them:
/// every joint under `gains`' inner PD (single loop), voltages held and delayed by
/// `delay_s`; (motor, link) angle per volt of joint J.
#[allow(clippy::too_many_arguments)]
pub fn closed_loop_plants(
    kind: RigKind,
    p: &PlantParams,
    m: &Matrix3<f64>,
    gains: &Gains,
    dt: f64,
    delay_s: f64,
    joint: usize,
    f: f64,
) -> (C, C) {
    let (pm, pl) = open_plants(p, m, f);
    let w = 2.0 * PI * f;
    // The hold and the command path: the mean of a period's held voltage comes T/2 late.
    let zoh = if w * dt > 1e-12 {
        (C::new(1.0, 0.0) - C::from_polar(1.0, -w * dt)) / C::new(0.0, w * dt)
    } else {
        C::new(1.0, 0.0)
    };
    // The twin integrates with semi-implicit Euler at `physics_hz` (the rate first, then the
    // position with the new rate): its positions answer one substep earlier than the
    // continuous equations' (a lead of h, a property of the twin).
    let h = 1.0 / p.physics_hz;
    let lag = zoh * C::from_polar(1.0, -w * (delay_s - h));
    let (pm, pl) = (pm * lag, pl * lag);
    let (c_in, _) = controller(kind, Strategy::Single, gains, dt, f);
    // u = C (r e_J − P_m u)  →  u = (I + C P_m)⁻¹ C e_J r.
    let k = Matrix3::<C>::identity() + pm * c_in;
    let mut e = nalgebra::Vector3::<C>::zeros();
    e[joint - 1] = c_in;
    let u = k.lu().solve(&e).unwrap_or_else(nalgebra::Vector3::zeros);
    let (ym, yl) = (pm * u, pl * u);
    let j = joint - 1;
    (ym[j] / u[j], yl[j] / u[j])
}
