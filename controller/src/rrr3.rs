//! Kinematics of the planar 3-RRR manipulator of the 3-RRR paper (MODELS.md §3).
//!
//! Base triangle side b = 0.50 m, active links l = 0.22 m, passive links r = 0.17 m, platform
//! triangle side a = 0.125 m. Origin at the base centroid (where the paper centres its circles).
//! Task pose `[x, y, alpha]` (m, m, rad). Working mode σ = (+,+,+): every passive link turns
//! counter-clockwise from its active link; it is the best-conditioned mode over both circles.

use crate::math::{arr, v3, Mat3, Vec2, Vec3};
use crate::KinError;

/// Vertex angles β_i of the base and platform triangles, rad (−150°, −30°, 90°).
const BETA_DEG: [f64; 3] = [-150.0, -30.0, 90.0];

/// One leg's dimensions, m. The plant perturbs them per leg; the controller uses nominal ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// Base pivot b_i in the world, m.
    pub base: [f64; 2],
    /// Active (motor) link length l, m (0.22).
    pub l: f64,
    /// Passive link length r, m (0.17).
    pub r: f64,
    /// Distance from the platform centre to vertex p_i, m (a/√3 = 0.0722).
    pub p_radius: f64,
}

/// The whole mechanism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// The three legs.
    pub legs: [Leg; 3],
    /// Working mode σ_i = ±1 per leg.
    pub mode: [f64; 3],
}

/// Architecture parameters of the paper, m.
pub const B: f64 = 0.50;
/// Active link length, m.
pub const L: f64 = 0.22;
/// Passive link length, m.
pub const R: f64 = 0.17;
/// Platform side, m.
pub const A: f64 = 0.125;

impl Default for Geometry {
    fn default() -> Self {
        let legs = BETA_DEG.map(|b: f64| {
            let (s, c) = b.to_radians().sin_cos();
            let rb = B / 3f64.sqrt();
            Leg {
                base: [rb * c, rb * s],
                l: L,
                r: R,
                p_radius: A / 3f64.sqrt(),
            }
        });
        Geometry {
            legs,
            mode: [1.0; 3],
        }
    }
}

/// Smallest |Π sin(φ_i − θ_i)| accepted on a path (type-I, leg singularity margin).
pub const MIN_LEG_PRODUCT: f64 = 0.2;
/// Smallest normalised |det J_ηx| accepted on a path (type-II, platform singularity margin).
pub const MIN_PLATFORM_DET: f64 = 0.3;

impl Geometry {
    /// Home pose: platform centred on the base centroid, parallel to the base.
    pub fn home(&self) -> [f64; 3] {
        [0.0, 0.0, 0.0]
    }

    /// Platform vertex p_i for pose `x`, and its derivative with respect to α.
    fn vertex(&self, i: usize, x: &[f64; 3]) -> (Vec2, Vec2) {
        let (s, c) = (x[2] + BETA_DEG[i].to_radians()).sin_cos();
        let k = self.legs[i].p_radius;
        (
            Vec2::new(x[0] + k * c, x[1] + k * s),
            Vec2::new(-k * s, k * c),
        )
    }

    /// Loop-closure coefficients (A_i, B_i, C_i) of η_i = A cos θ + B sin θ + C (§3.1).
    pub fn coefficients(&self, x: [f64; 3]) -> [[f64; 3]; 3] {
        [0, 1, 2].map(|i| {
            let leg = &self.legs[i];
            let (p, _) = self.vertex(i, &x);
            let d = Vec2::new(leg.base[0], leg.base[1]) - p;
            [
                2.0 * leg.l * d.x,
                2.0 * leg.l * d.y,
                d.norm_squared() + leg.l * leg.l - leg.r * leg.r,
            ]
        })
    }

    /// Inverse kinematics in the working mode: both branches exist where A² + B² ≥ C².
    pub fn ik(&self, x: [f64; 3]) -> Result<[f64; 3], KinError> {
        if !x.iter().all(|v| v.is_finite()) {
            return Err(KinError::NonFinite);
        }
        let co = self.coefficients(x);
        let mut th = [0.0; 3];
        for i in 0..3 {
            let [a, b, c] = co[i];
            let k = -c / a.hypot(b);
            if k.is_nan() || k.abs() > 1.0 {
                return Err(KinError::Unreachable { leg: i + 1 });
            }
            th[i] = b.atan2(a) + self.mode[i] * k.acos();
            th[i] = (th[i] + std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI)
                - std::f64::consts::PI;
        }
        Ok(th)
    }

    /// Elbow a_i for active-link angle θ_i.
    fn elbow(&self, i: usize, theta: f64) -> Vec2 {
        let leg = &self.legs[i];
        let (s, c) = theta.sin_cos();
        Vec2::new(leg.base[0] + leg.l * c, leg.base[1] + leg.l * s)
    }

    /// Loop-closure residuals η_i(θ, x) = |a_i − p_i|² − r_i².
    pub fn eta(&self, theta: [f64; 3], x: [f64; 3]) -> Vec3 {
        Vec3::from_fn(|i, _| {
            let (p, _) = self.vertex(i, &x);
            (self.elbow(i, theta[i]) - p).norm_squared() - self.legs[i].r.powi(2)
        })
    }

    /// J_ηθ = ∂η/∂θ (diagonal) and J_ηx = ∂η/∂(x, y, α) (§3.3).
    pub fn jacobians(&self, theta: [f64; 3], x: [f64; 3]) -> (Mat3, Mat3) {
        let mut jt = Mat3::zeros();
        let mut jx = Mat3::zeros();
        for i in 0..3 {
            let leg = &self.legs[i];
            let (p, dp) = self.vertex(i, &x);
            let e = self.elbow(i, theta[i]) - p;
            let (s, c) = theta[i].sin_cos();
            jt[(i, i)] = 2.0 * leg.l * (-e.x * s + e.y * c);
            jx[(i, 0)] = -2.0 * e.x;
            jx[(i, 1)] = -2.0 * e.y;
            jx[(i, 2)] = -2.0 * e.dot(&dp);
        }
        (jt, jx)
    }

    /// Task-from-joint velocity Jacobian J_xθ = −J_ηx⁻¹ J_ηθ (the paper's eq. 4).
    pub fn jacobian_x_theta(&self, theta: [f64; 3], x: [f64; 3]) -> Result<Mat3, KinError> {
        let (jt, jx) = self.jacobians(theta, x);
        let inv = jx.try_inverse().ok_or(KinError::NearSingular {
            leg: 0,
            what: "the platform is at a type-II singularity",
        })?;
        Ok(-inv * jt)
    }

    /// Forward kinematics by Newton's method, x ← x − J_ηx⁻¹ η(θ, x), seeded from `seed`.
    /// Returns the pose and the number of iterations.
    pub fn fk(&self, theta: [f64; 3], seed: [f64; 3]) -> Result<([f64; 3], u32), KinError> {
        let mut x = v3(seed);
        for it in 0..30 {
            let e = self.eta(theta, arr(&x));
            if e.amax() < 1e-15 {
                return Ok((arr(&x), it));
            }
            let (_, jx) = self.jacobians(theta, arr(&x));
            let dx = jx.lu().solve(&e).ok_or(KinError::NoConvergence)?;
            x -= dx;
            if !x.iter().all(|v| v.is_finite()) {
                return Err(KinError::NoConvergence);
            }
        }
        Err(KinError::NoConvergence)
    }

    /// Scale-free singularity functions at pose `x`: (Π sin(φ_i − θ_i), det J_ηx / ((2r)³ a/√3)).
    pub fn singularity(&self, x: [f64; 3]) -> Result<(f64, f64), KinError> {
        let th = self.ik(x)?;
        let (jt, jx) = self.jacobians(th, x);
        let mut prod = 1.0;
        for i in 0..3 {
            let leg = &self.legs[i];
            // J_ηθ,ii = −2 l r sin(φ_i − θ_i).
            prod *= -jt[(i, i)] / (2.0 * leg.l * leg.r);
        }
        let r = self.legs[0].r;
        let norm = jx.determinant() / ((2.0 * r).powi(3) * self.legs[0].p_radius);
        Ok((prod, norm))
    }

    /// Inverse kinematics with the path checks: reachable, away from both singularity kinds,
    /// and on the same side of the type-II singularity as home.
    pub fn ik_checked(&self, x: [f64; 3]) -> Result<[f64; 3], KinError> {
        let th = self.ik(x)?;
        let (prod, det) = self.singularity(x)?;
        let (_, det_home) = self.singularity(self.home())?;
        if prod.abs() < MIN_LEG_PRODUCT {
            return Err(KinError::NearSingular {
                leg: 0,
                what: "a leg is close to a type-I singularity (links nearly aligned)",
            });
        }
        if det.signum() != det_home.signum() || det.abs() < MIN_PLATFORM_DET {
            return Err(KinError::NearSingular {
                leg: 0,
                what: "the platform is close to a type-II singularity",
            });
        }
        Ok(th)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DEG: f64 = std::f64::consts::PI / 180.0;

    fn close(a: f64, b: f64, tol: f64) {
        assert!((a - b).abs() < tol, "{a} vs {b}");
    }

    #[test]
    fn reference_values_of_models_section_7() {
        let g = Geometry::default();
        close(g.legs[0].base[0], -0.25, 1e-12);
        close(g.legs[0].base[1], -0.14434, 1e-5);
        close(g.legs[2].base[1], 0.28868, 1e-5);
        let co = g.coefficients(g.home());
        let want_a = [-0.0825, 0.0825, 0.0];
        let want_b = [-0.047631, -0.047631, 0.095263];
        for i in 0..3 {
            close(co[i][0], want_a[i], 1e-6);
            close(co[i][1], want_b[i], 1e-6);
            close(co[i][2], 0.066375, 1e-6);
        }
        let th = g.ik(g.home()).unwrap();
        for (t, w) in th.iter().zip([-15.83, 104.17, -135.83]) {
            close(t / DEG, w, 0.01);
        }
        let th = g.ik([0.08, 0.0, 0.0]).unwrap();
        for (t, w) in th.iter().zip([-13.93, 84.39, -113.95]) {
            close(t / DEG, w, 0.01);
        }
    }

    #[test]
    fn circle_determinants_match_models_section_7() {
        let g = Geometry::default();
        for (radius, jt_range, jx_range) in [
            (0.08, (-2.877e-4, -2.575e-4), (-5.406e-3, -4.722e-3)),
            (0.04, (-3.097e-4, -3.054e-4), (-6.425e-3, -6.326e-3)),
        ] {
            let (mut jt_lo, mut jt_hi, mut jx_lo, mut jx_hi) = (1.0f64, -1.0f64, 1.0f64, -1.0f64);
            for k in 0..3600 {
                let a = k as f64 * 0.1 * DEG;
                let x = [radius * a.cos(), radius * a.sin(), 0.0];
                let th = g.ik_checked(x).unwrap();
                let (jt, jx) = g.jacobians(th, x);
                let (dt, dx) = (jt.determinant(), jx.determinant());
                jt_lo = jt_lo.min(dt);
                jt_hi = jt_hi.max(dt);
                jx_lo = jx_lo.min(dx);
                jx_hi = jx_hi.max(dx);
            }
            close(jt_lo, jt_range.0, 2e-7);
            close(jt_hi, jt_range.1, 2e-7);
            close(jx_lo, jx_range.0, 2e-6);
            close(jx_hi, jx_range.1, 2e-6);
        }
    }

    #[test]
    fn nearest_type_two_singularity_is_0_149_m_away() {
        let g = Geometry::default();
        let mut nearest = f64::INFINITY;
        let (_, home) = g.singularity(g.home()).unwrap();
        for k in 0..360 {
            let a = (k as f64) * DEG;
            let mut rad = 0.0;
            while rad < 0.2 {
                rad += 0.0005;
                match g.singularity([rad * a.cos(), rad * a.sin(), 0.0]) {
                    Ok((_, d)) if d.signum() == home.signum() => {}
                    Ok(_) => {
                        nearest = nearest.min(rad);
                        break;
                    }
                    Err(_) => break,
                }
            }
        }
        close(nearest, 0.149, 0.002);
    }

    #[test]
    fn other_branch_is_the_mirror_mode() {
        let mut g = Geometry::default();
        let plus = g.ik(g.home()).unwrap();
        g.mode = [-1.0; 3];
        let minus = g.ik(g.home()).unwrap();
        for i in 0..3 {
            assert!((plus[i] - minus[i]).abs() > 1.0 * DEG);
            // Both satisfy the loop closure.
        }
        assert!(g.eta(minus, g.home()).amax() < 1e-15);
    }

    #[test]
    fn unreachable_poses_are_refused() {
        let g = Geometry::default();
        assert!(matches!(
            g.ik([0.4, 0.0, 0.0]),
            Err(KinError::Unreachable { .. })
        ));
        let refused = (0..360)
            .filter(|k| {
                let a = *k as f64 * DEG;
                g.ik_checked([0.155 * a.cos(), 0.155 * a.sin(), 0.0])
                    .is_err()
            })
            .count();
        assert!(refused > 0);
        assert!(g.ik([f64::INFINITY, 0.0, 0.0]).is_err());
    }

    proptest! {
        #[test]
        fn ik_then_fk_round_trips(rho in 0.0..0.1f64, ang in -3.2..3.2f64, alpha in -10.0..10.0f64) {
            let g = Geometry::default();
            let x = [rho * ang.cos(), rho * ang.sin(), alpha * DEG];
            let th = g.ik(x).unwrap();
            prop_assert!(g.eta(th, x).amax() < 1e-15);
            let seed = [x[0] + 0.002, x[1] - 0.002, x[2] + 0.02];
            let (f, it) = g.fk(th, seed).unwrap();
            prop_assert!(it <= 6, "{} iterations", it);
            for k in 0..3 {
                prop_assert!((f[k] - x[k]).abs() < 1e-12);
            }
        }

        #[test]
        fn jacobians_match_finite_differences(rho in 0.0..0.1f64, ang in -3.2..3.2f64) {
            let g = Geometry::default();
            let x = [rho * ang.cos(), rho * ang.sin(), 0.05];
            let th = g.ik(x).unwrap();
            let (jt, jx) = g.jacobians(th, x);
            let h = 1e-6;
            for k in 0..3 {
                let (mut tp, mut tm, mut xp, mut xm) = (th, th, x, x);
                tp[k] += h;
                tm[k] -= h;
                xp[k] += h;
                xm[k] -= h;
                let dt = (g.eta(tp, x) - g.eta(tm, x)) / (2.0 * h);
                let dx = (g.eta(th, xp) - g.eta(th, xm)) / (2.0 * h);
                prop_assert!((dt - jt.column(k)).amax() < 1e-8);
                prop_assert!((dx - jx.column(k)).amax() < 1e-8);
            }
            // The velocity relation θ̇ = J_θx ẋ agrees with a finite step of the IK.
            let jxt = g.jacobian_x_theta(th, x).unwrap();
            let dx = Vec3::new(1e-6, -2e-6, 1e-5);
            let th2 = v3(g.ik(arr(&(v3(x) + dx))).unwrap());
            let dth = th2 - v3(th);
            prop_assert!((jxt * dth - dx).amax() < 1e-9);
        }
    }
}
