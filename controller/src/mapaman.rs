//! Kinematics of the MaPaMan-I-like roll–pitch–heave platform (MODELS.md §2).
//!
//! Three radial leg planes at 120°. Per leg a crank (motor) and a rocker of equal length form a
//! parallelogram whose coupler translates, so the rocker encoder reads the link-side crank angle
//! θ_i. An R–S strut runs from the coupler to a spherical joint on the platform. The platform is a
//! 3-RRS: roll, pitch and heave are independent; yaw and x, y are parasitic, in closed form.
//!
//! Frames: world at the base centre, z up, leg 1 on +x. Task pose `[roll, pitch, heave]` (rad,
//! rad, m); platform rotation `world_from_platform = Rz(yaw)·Ry(pitch)·Rx(roll)`.
//!
//! No public source gives MaPaMan-I's real dimensions: the defaults are MODELS.md's plausible
//! proposal (r_b 0.27, L₁ 0.12, L₂ 0.20, r_p 0.15 m, strut pivot 20 mm above the crank pin).

use crate::math::{arr, v3, AngleNear, Mat3, SinCosNear, Vec3};
use crate::KinError;

/// Dimensions of one leg, m. The plant perturbs these per leg; the controller uses nominal ones.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Leg {
    /// Radius of the crank (motor) pivot from the base centre, m (0.27).
    pub r_b: f64,
    /// Height of the crank pivot, m (0).
    pub h_a: f64,
    /// Crank (= rocker) length, m (0.12).
    pub l1: f64,
    /// Strut pivot offset on the coupler along the inward direction, m (0).
    pub e_v: f64,
    /// Strut pivot offset on the coupler upwards, m (0.02).
    pub e_z: f64,
    /// Strut length, m (0.20).
    pub l2: f64,
}

/// The whole mechanism.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// The three legs, at ψ_1, ψ_1 + 120°, ψ_1 + 240°.
    pub legs: [Leg; 3],
    /// Radius of the platform's spherical-joint centres, m (0.15).
    pub r_p: f64,
    /// Home heave, m (0.22: cranks horizontal, struts vertical).
    pub z0: f64,
}

impl Default for Geometry {
    fn default() -> Self {
        let leg = Leg {
            r_b: 0.27,
            h_a: 0.0,
            l1: 0.12,
            e_v: 0.0,
            e_z: 0.02,
            l2: 0.20,
        };
        Geometry {
            legs: [leg; 3],
            r_p: 0.15,
            z0: 0.22,
        }
    }
}

/// The full 6-DOF platform pose that a task pose implies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FullPose {
    /// Roll, rad.
    pub roll: f64,
    /// Pitch, rad.
    pub pitch: f64,
    /// Platform centre in the world, m (x, y parasitic; z = heave).
    pub centre: Vec3,
    /// `world_from_platform` rotation.
    pub rot: Mat3,
}

impl FullPose {
    /// The parasitic yaw, rad.
    pub fn yaw(&self) -> f64 {
        self.rot[(1, 0)].atan2(self.rot[(0, 0)])
    }
}

/// One leg's inverse-kinematics solution.
#[derive(Debug, Clone, Copy)]
struct LegSolution {
    /// (cos θ, sin θ) of the crank.
    crank_cs: (f64, f64),
    /// Strut vector in the leg plane (inward, up), length L₂.
    strut_xz: (f64, f64),
}

impl LegSolution {
    /// The crank angle θ, rad.
    #[inline]
    fn theta(&self) -> f64 {
        self.crank_cs.1.atan2(self.crank_cs.0)
    }

    /// The joint angles of three solved legs (libm's `atan2`).
    fn joints(legs: &[LegSolution; 3]) -> Joints {
        Joints {
            crank: legs.map(|l| l.theta()),
            strut: legs.map(|l| l.strut_xz.1.atan2(l.strut_xz.0)),
        }
    }
}

/// A pose the kinematics can take: every coordinate finite.
fn finite(x: [f64; 3]) -> Result<(), KinError> {
    if x.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(KinError::NonFinite)
    }
}

/// What [`Geometry::ik_crank_near`] and [`Geometry::solve_both_near`] keep from one call to the
/// next: the anchors of the roll and pitch sines and of the crank and strut angles. Fixed size.
#[derive(Debug, Clone, Copy)]
pub struct IkMemo {
    roll: SinCosNear,
    pitch: SinCosNear,
    crank: [AngleNear; 3],
    strut: [AngleNear; 3],
}

impl IkMemo {
    /// No anchors yet.
    pub const NEW: IkMemo = IkMemo {
        roll: SinCosNear::NEW,
        pitch: SinCosNear::NEW,
        crank: [AngleNear::NEW; 3],
        strut: [AngleNear::NEW; 3],
    };
}

/// Joint angles of the whole mechanism for one pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joints {
    /// Crank angles θ_i from the inward direction, positive up, rad (= rocker angles).
    pub crank: [f64; 3],
    /// Absolute strut angles γ_i from the inward direction, rad.
    pub strut: [f64; 3],
}

/// (cos ψ_i, sin ψ_i) of the three leg planes, ψ_i = 0°, 120°, 240°.
const LEG_DIRS: [(f64, f64); 3] = [
    (1.0, 0.0),
    (-0.5, 0.866_025_403_784_438_6),
    (-0.5, -0.866_025_403_784_438_6),
];

/// Leg-singularity margin below which a pose is refused: sin(γ_i − θ_i).
pub const MIN_LEG_SIN: f64 = 0.3;
/// Largest crank angle accepted, rad (70°: 20° before the parallelogram change point).
pub const MAX_CRANK: f64 = 70.0 * std::f64::consts::PI / 180.0;
/// Spherical-joint cone half angle, rad (30°).
pub const MAX_BALL_TILT: f64 = 30.0 * std::f64::consts::PI / 180.0;

impl Geometry {
    /// Leg `i`'s plane angle ψ_i (leg 1 on +x, the bicycle's forward axis; then 120° apart).
    pub fn leg_angle(&self, i: usize) -> f64 {
        i as f64 * 2.0 * std::f64::consts::PI / 3.0
    }

    /// Outward radial unit vector u_i of leg `i`.
    #[inline]
    fn u(&self, i: usize) -> Vec3 {
        let (c, s) = LEG_DIRS[i];
        Vec3::new(c, s, 0.0)
    }

    /// Spherical-joint centre p_i in the platform frame.
    pub fn p_in_platform(&self, i: usize) -> Vec3 {
        self.u(i) * self.r_p
    }

    /// Home task pose `[roll, pitch, heave]`.
    pub fn home(&self) -> [f64; 3] {
        [0.0, 0.0, self.z0]
    }

    /// Parasitic yaw, x and y of a (roll, pitch) pair, and the resulting full pose (§2.2).
    pub fn full_pose(&self, x: [f64; 3]) -> FullPose {
        self.full_pose_sc(x, x[0].sin_cos(), x[1].sin_cos())
    }

    /// [`Self::full_pose`] with the (sin, cos) of roll and pitch given.
    fn full_pose_sc(&self, x: [f64; 3], (sr, cr): (f64, f64), (sp, cp): (f64, f64)) -> FullPose {
        let (roll, pitch, heave) = (x[0], x[1], x[2]);
        // tan(yaw) = sin θ sin φ / (cos φ + cos θ); the denominator is positive in the workspace,
        // so sin and cos of the yaw follow without trigonometry.
        let (num, den) = (sp * sr, cr + cp);
        let norm = (num * num + den * den).sqrt();
        let (sy, cy) = (num / norm, den / norm);
        let rot = Mat3::new(
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        );
        // w = x + i y = −r_p e^{i3ψ₁} [(r22 − r11)/2 + i r21], with ψ₁ = 0.
        let cx = 0.5 * self.r_p * (rot[(0, 0)] - rot[(1, 1)]);
        let cy_ = -self.r_p * rot[(1, 0)];
        FullPose {
            roll,
            pitch,
            centre: Vec3::new(cx, cy_, heave),
            rot,
        }
    }

    /// Spherical-joint centres S_i in the world for a full pose.
    pub fn ball_centres(&self, pose: &FullPose) -> [Vec3; 3] {
        [0, 1, 2].map(|i| pose.centre + pose.rot * self.p_in_platform(i))
    }

    /// Inverse kinematics of one leg: the sine and cosine of the crank angle that puts its ball
    /// at `s` (world), and the strut vector (no trigonometric calls).
    #[inline]
    fn ik_leg(&self, i: usize, s: &Vec3) -> Result<LegSolution, KinError> {
        let leg = &self.legs[i];
        let u = self.u(i);
        let x = (leg.r_b - s.dot(&u)) - leg.e_v;
        let z = (s.z - leg.h_a) - leg.e_z;
        let a = -2.0 * leg.l1 * x;
        let b = -2.0 * leg.l1 * z;
        let c = x * x + z * z + leg.l1 * leg.l1 - leg.l2 * leg.l2;
        let rho = (a * a + b * b).sqrt();
        let k = -c / rho;
        if k.is_nan() || k.abs() > 1.0 {
            return Err(KinError::Unreachable { leg: i + 1 });
        }
        // θ = atan2(B, A) + arccos(k), with its sine and cosine by the angle-sum formulas.
        let (c0, s0) = (a / rho, b / rho);
        let sk = (1.0 - k * k).sqrt();
        let (ct, st) = (c0 * k - s0 * sk, s0 * k + c0 * sk);
        let (dx, dz) = (x - leg.l1 * ct, z - leg.l1 * st);
        Ok(LegSolution {
            crank_cs: (ct, st),
            strut_xz: (dx, dz),
        })
    }

    /// Inverse kinematics (§2.3): task pose → crank and strut angles, with no range checks.
    pub fn ik(&self, x: [f64; 3]) -> Result<Joints, KinError> {
        Ok(LegSolution::joints(&self.ik_legs(x)?))
    }

    fn ik_legs(&self, x: [f64; 3]) -> Result<[LegSolution; 3], KinError> {
        finite(x)?;
        self.ik_legs_of(&self.full_pose(x))
    }

    fn ik_legs_of(&self, pose: &FullPose) -> Result<[LegSolution; 3], KinError> {
        let s = self.ball_centres(pose);
        Ok([
            self.ik_leg(0, &s[0])?,
            self.ik_leg(1, &s[1])?,
            self.ik_leg(2, &s[2])?,
        ])
    }

    /// Crank angles only (the motor targets).
    pub fn ik_crank(&self, x: [f64; 3]) -> Result<[f64; 3], KinError> {
        self.ik_legs(x).map(|l| l.map(|l| l.theta()))
    }

    /// [`Self::ik_crank`] for a pose near the one of the last call with the same `memo`, as a
    /// control loop asks it every tick: the sines and cosines of roll and pitch and the crank
    /// angles are taken from the last libm evaluation and a short series ([`SinCosNear`],
    /// [`AngleNear`], each within about 2 ulp of libm), so the angles agree with [`Self::ik_crank`]
    /// to about 1e-15 rad; the same errors. Does not allocate.
    pub fn ik_crank_near(&self, x: [f64; 3], memo: &mut IkMemo) -> Result<[f64; 3], KinError> {
        finite(x)?;
        let pose = self.full_pose_sc(x, memo.roll.sin_cos(x[0]), memo.pitch.sin_cos(x[1]));
        let legs = self.ik_legs_of(&pose)?;
        let mut theta = [0.0; 3];
        for (k, l) in legs.iter().enumerate() {
            theta[k] = memo.crank[k].unit_angle(l.crank_cs.0, l.crank_cs.1);
        }
        Ok(theta)
    }

    /// Inverse kinematics with the workspace checks: leg singularity margin, crank range,
    /// spherical-joint cone.
    pub fn ik_checked(&self, x: [f64; 3]) -> Result<Joints, KinError> {
        finite(x)?;
        // One pose and one leg solution serve the joints and every check (a plan checks each
        // of its samples): the angles' sines and cosines come from the solution, and the cone
        // test compares cosines instead of taking an arccosine.
        let pose = self.full_pose(x);
        let legs = self.ik_legs_of(&pose)?;
        let j = LegSolution::joints(&legs);
        let normal = pose.rot.column(2).into_owned();
        let cos_max_tilt = MAX_BALL_TILT.cos();
        for (i, l) in legs.iter().enumerate() {
            let leg = i + 1;
            let (ct, st) = l.crank_cs;
            let l2 = self.legs[i].l2;
            let (cg, sg) = (l.strut_xz.0 / l2, l.strut_xz.1 / l2);
            // sin(γ − θ) = sin γ cos θ − cos γ sin θ.
            if sg * ct - cg * st < MIN_LEG_SIN {
                return Err(KinError::NearSingular {
                    leg,
                    what: "strut and crank are close to aligned (leg singularity)",
                });
            }
            let t = j.crank[i];
            if t.abs() > MAX_CRANK {
                return Err(KinError::JointLimit {
                    leg,
                    value_deg: t.to_degrees(),
                    limit_deg: MAX_CRANK.to_degrees(),
                });
            }
            let strut_dir = -self.u(i) * cg + Vec3::z() * sg;
            if strut_dir.dot(&normal) < cos_max_tilt {
                return Err(KinError::NearSingular {
                    leg,
                    what: "the spherical joint would leave its 30° cone",
                });
            }
        }
        Ok(j)
    }

    /// Ball centres from measured crank (rocker) and strut angles (§2.4, leg side only).
    pub fn balls_from_links(&self, crank: [f64; 3], strut: [f64; 3]) -> [Vec3; 3] {
        let cs = |a: f64| {
            let (s, c) = a.sin_cos();
            (c, s)
        };
        self.balls_from_cs(crank.map(cs), strut.map(cs))
    }

    /// Ball centres from the (cos, sin) of crank and strut angles.
    fn balls_from_cs(&self, crank: [(f64, f64); 3], strut: [(f64, f64); 3]) -> [Vec3; 3] {
        [0, 1, 2].map(|i| {
            let leg = &self.legs[i];
            let u = self.u(i);
            let radial = leg.l1 * crank[i].0 + leg.e_v + leg.l2 * strut[i].0;
            let up = leg.l1 * crank[i].1 + leg.e_z + leg.l2 * strut[i].1;
            u * (leg.r_b - radial) + Vec3::z() * (leg.h_a + up)
        })
    }

    /// [`Self::fk_links`] from the (cos, sin) of the readings, for callers that keep them
    /// (encoder readings change by whole counts, so their trigonometry can be reused).
    pub fn fk_links_cs(&self, crank: [(f64, f64); 3], strut: [(f64, f64); 3]) -> [f64; 3] {
        self.fit(self.balls_from_cs(crank, strut))
    }

    /// Forward kinematics from rocker and strut angles, X_f = f(φ_f, γ_f) (paper eq. 3).
    ///
    /// A least-squares rigid fit of the platform's three joint centres onto the measured ones,
    /// so that quantised or noisy readings (which no longer form an exact triangle) still give
    /// the best pose. For three points the fit is planar: the platform normal is the measured
    /// triangle's normal, and the in-plane angle is a 2-D Procrustes solution; no SVD per tick.
    /// The unit tests check it against an SVD-based Kabsch fit (agreement to 1e-7 rad for
    /// sub-degree reading errors, far below the encoders' 0.25° resolution).
    pub fn fk_links(&self, crank: [f64; 3], strut: [f64; 3]) -> [f64; 3] {
        self.fit(self.balls_from_links(crank, strut))
    }

    /// The planar least-squares fit of the platform onto three ball centres.
    fn fit(&self, s: [Vec3; 3]) -> [f64; 3] {
        let c = (s[0] + s[1] + s[2]) / 3.0;
        let n = (s[1] - s[0]).cross(&(s[2] - s[0]));
        let n = n / n.norm();
        // The shortest rotation taking e_z to n, then the best in-plane angle.
        let tilt = tilt_to(&n);
        let (mut num, mut den) = (0.0, 0.0);
        for (i, si) in s.iter().enumerate() {
            let q = tilt.transpose() * (si - c);
            let p = self.p_in_platform(i);
            num += p.x * q.y - p.y * q.x;
            den += p.x * q.x + p.y * q.y;
        }
        let norm = (num * num + den * den).sqrt();
        let (sa, ca) = (num / norm, den / norm);
        let rot = tilt * Mat3::new(ca, -sa, 0.0, sa, ca, 0.0, 0.0, 0.0, 1.0);
        let roll = rot[(2, 1)].atan2(rot[(2, 2)]);
        let pitch = (-rot[(2, 0)]).atan2((rot[(0, 0)].powi(2) + rot[(1, 0)].powi(2)).sqrt());
        [roll, pitch, c.z]
    }

    /// Forward kinematics from crank (motor) angles alone (§2.4), by Newton's method on the
    /// inverse kinematics, seeded from `seed` (the previous pose, or home). Returns the pose and
    /// the number of iterations.
    pub fn fk_crank(&self, crank: [f64; 3], seed: [f64; 3]) -> Result<([f64; 3], u32), KinError> {
        let mut x = v3(seed);
        let target = v3(crank);
        for it in 0..20 {
            let r = v3(self.ik_crank(arr(&x))?) - target;
            if r.amax() < 1e-13 {
                return Ok((arr(&x), it));
            }
            let j = self.jacobian(arr(&x))?;
            let dx = j.lu().solve(&r).ok_or(KinError::NoConvergence)?;
            x -= dx;
        }
        Err(KinError::NoConvergence)
    }

    /// Jacobian ∂θ/∂(roll, pitch, heave) of the crank angles (rad/rad, rad/m).
    pub fn jacobian(&self, x: [f64; 3]) -> Result<Mat3, KinError> {
        Ok(self.solve(x)?.1)
    }

    /// Inverse kinematics and the Jacobian at once (what the plant needs every tick).
    pub fn solve(&self, x: [f64; 3]) -> Result<(Joints, Mat3), KinError> {
        let legs = self.ik_legs(x)?;
        let joints = LegSolution::joints(&legs);
        Ok((joints, self.jacobian_at(x, &legs)))
    }

    /// The Jacobian at pose `x` whose legs are already solved.
    ///
    /// Analytic: the total derivatives of the platform's centre and rotation with respect to
    /// roll and pitch (through the parasitic yaw, x and y of §2.2) give each ball's velocity;
    /// a crank then moves at θ̇_i = ŝ_i·Ṡ_i / (L₁ sin(γ_i − θ_i)) (§2.3). The tests check it
    /// against central differences of the inverse kinematics.
    fn jacobian_at(&self, x: [f64; 3], legs: &[LegSolution; 3]) -> Mat3 {
        self.jacobians_at(x, legs).0
    }

    /// ∂θ/∂X and ∂γ/∂X (strut angles) at pose `x` whose legs are solved: the strut turns at
    /// γ̇_i = n̂_i·(Ṡ_i − Ċ_i)/L₂, with n̂ = ∂ŝ/∂γ and Ċ_i the crank pin's velocity.
    fn jacobians_at(&self, x: [f64; 3], legs: &[LegSolution; 3]) -> (Mat3, Mat3) {
        self.jacobians_at_sc(x[0].sin_cos(), x[1].sin_cos(), legs)
    }

    /// [`Self::jacobians_at`] with the (sin, cos) of roll and pitch given.
    fn jacobians_at_sc(
        &self,
        (sr, cr): (f64, f64),
        (sp, cp): (f64, f64),
        legs: &[LegSolution; 3],
    ) -> (Mat3, Mat3) {
        let (num, den) = (sp * sr, cr + cp);
        let q = num * num + den * den;
        let (sy, cy) = (num / q.sqrt(), den / q.sqrt());
        let yaw_r = (sp * cr * den + num * sr) / q;
        let yaw_p = (cp * sr * den + num * sp) / q;
        let rz = Mat3::new(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0);
        let rz_d = Mat3::new(-sy, -cy, 0.0, cy, -sy, 0.0, 0.0, 0.0, 0.0);
        let ry = Mat3::new(cp, 0.0, sp, 0.0, 1.0, 0.0, -sp, 0.0, cp);
        let ry_d = Mat3::new(-sp, 0.0, cp, 0.0, 0.0, 0.0, -cp, 0.0, -sp);
        let rx = Mat3::new(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr);
        let rx_d = Mat3::new(0.0, 0.0, 0.0, 0.0, -sr, -cr, 0.0, cr, -sr);
        let ryx = ry * rx;
        let r_yaw = rz_d * ryx;
        let dr = [
            rz * ry * rx_d + r_yaw * yaw_r,
            rz * ry_d * rx + r_yaw * yaw_p,
        ];
        let dc = dr.map(|d| {
            Vec3::new(
                0.5 * self.r_p * (d[(0, 0)] - d[(1, 1)]),
                -self.r_p * d[(1, 0)],
                0.0,
            )
        });
        let mut jac = Mat3::zeros();
        let mut jg = Mat3::zeros();
        for (i, leg) in legs.iter().enumerate() {
            let (ct, st) = leg.crank_cs;
            let (l1, l2) = (self.legs[i].l1, self.legs[i].l2);
            let (cg, sg) = (leg.strut_xz.0 / l2, leg.strut_xz.1 / l2);
            let v = -self.u(i);
            let s_hat = v * cg + Vec3::z() * sg;
            let n_hat = v * (-sg) + Vec3::z() * cg;
            let pin = v * (-st) + Vec3::z() * ct;
            // sin(γ − θ) = sin γ cos θ − cos γ sin θ.
            let den = l1 * (sg * ct - cg * st);
            let p = self.p_in_platform(i);
            for k in 0..3 {
                let vs = if k < 2 { dc[k] + dr[k] * p } else { Vec3::z() };
                jac[(i, k)] = s_hat.dot(&vs) / den;
                jg[(i, k)] = n_hat.dot(&(vs - pin * (l1 * jac[(i, k)]))) / l2;
            }
        }
        (jac, jg)
    }

    /// Inverse kinematics with both Jacobians, ∂θ/∂X and ∂γ/∂X (what the plant needs).
    pub fn solve_both(&self, x: [f64; 3]) -> Result<(Joints, Mat3, Mat3), KinError> {
        let legs = self.ik_legs(x)?;
        let joints = LegSolution::joints(&legs);
        let (j, g) = self.jacobians_at(x, &legs);
        Ok((joints, j, g))
    }

    /// [`Self::solve_both`] for a pose near the one of the last call with the same `memo`, with
    /// its trigonometry as in [`Self::ik_crank_near`] (roll and pitch sines computed once for
    /// the IK and the Jacobians). Does not allocate.
    pub fn solve_both_near(
        &self,
        x: [f64; 3],
        memo: &mut IkMemo,
    ) -> Result<(Joints, Mat3, Mat3), KinError> {
        finite(x)?;
        let (sc_r, sc_p) = (memo.roll.sin_cos(x[0]), memo.pitch.sin_cos(x[1]));
        let legs = self.ik_legs_of(&self.full_pose_sc(x, sc_r, sc_p))?;
        let mut joints = Joints {
            crank: [0.0; 3],
            strut: [0.0; 3],
        };
        for (k, l) in legs.iter().enumerate() {
            joints.crank[k] = memo.crank[k].unit_angle(l.crank_cs.0, l.crank_cs.1);
            joints.strut[k] = memo.strut[k].angle(l.strut_xz.0, l.strut_xz.1);
        }
        let (j, g) = self.jacobians_at_sc(sc_r, sc_p, &legs);
        Ok((joints, j, g))
    }
}

/// Rotation taking e_z to the unit vector `n` by the shortest arc.
fn tilt_to(n: &Vec3) -> Mat3 {
    let z = Vec3::z();
    let axis = z.cross(n);
    let s = axis.norm();
    let c = z.dot(n);
    if s < 1e-15 {
        return Mat3::identity();
    }
    let k = axis / s;
    let kx = Mat3::new(0.0, -k.z, k.y, k.z, 0.0, -k.x, -k.y, k.x, 0.0);
    Mat3::identity() + kx * s + kx * kx * (1.0 - c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::zyx_of;
    use proptest::prelude::*;

    /// IK (and the plant's IK with both Jacobians) near the last pose, as a control loop asks
    /// it, agrees with the exact IK along a slow random path with jumps, and fails alike. The
    /// bound is 1e-14 rad (a 1e-12 part of an encoder count); the test prints what it measured
    /// (`-- --nocapture`; 1.7e-15 rad): the roll and pitch sines differ by up to 1.31 ulp, which
    /// the IK amplifies by r_p / (L₁ sin(γ − θ)), as it does libm's own rounding.
    #[test]
    fn ik_near_the_last_pose_is_the_exact_ik() {
        use rand::{Rng, SeedableRng};
        let g = Geometry::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut memo, mut memo2) = (IkMemo::NEW, IkMemo::NEW);
        let mut worst_jac = 0.0f64;
        let mut x = g.home();
        let (lo, hi) = ([-0.2, -0.2, g.z0 - 0.02], [0.2, 0.2, g.z0 + 0.02]);
        let (mut worst, mut failed) = (0.0f64, 0);
        for k in 0..100_000 {
            for i in 0..3 {
                let w = hi[i] - lo[i];
                let step = if k % 1000 == 0 { 0.3 * w } else { 1e-4 * w };
                x[i] = (x[i] + rng.random_range(-step..step)).clamp(lo[i], hi[i]);
            }
            match (g.ik_crank(x), g.ik_crank_near(x, &mut memo)) {
                (Ok(a), Ok(b)) => {
                    for i in 0..3 {
                        worst = worst.max((a[i] - b[i]).abs());
                    }
                    let (ja, ma, ga) = g.solve_both(x).unwrap();
                    let (jb, mb, gb) = g.solve_both_near(x, &mut memo2).unwrap();
                    for i in 0..3 {
                        worst = worst.max((ja.crank[i] - jb.crank[i]).abs());
                        worst = worst.max((ja.strut[i] - jb.strut[i]).abs());
                    }
                    worst_jac = worst_jac.max((ma - mb).amax() / ma.amax());
                    worst_jac = worst_jac.max((ga - gb).amax() / ga.amax());
                }
                (a, b) => {
                    assert_eq!(a, b, "{x:?}");
                    failed += 1;
                }
            }
        }
        eprintln!("IK near the last pose: {worst:e} rad, Jacobians {worst_jac:e} relative");
        assert!(failed < 50_000, "{failed} poses unreachable");
        assert!(worst <= 1e-14, "{worst:e} rad");
        assert!(worst_jac <= 1e-13, "Jacobians: {worst_jac:e} relative");
        let far = [0.0, 0.0, 1.0];
        assert_eq!(g.ik_crank_near(far, &mut memo), g.ik_crank(far));
        assert_eq!(
            g.ik_crank_near([f64::NAN, 0.0, 0.2], &mut memo),
            Err(KinError::NonFinite)
        );
    }

    const DEG: f64 = std::f64::consts::PI / 180.0;

    fn kabsch(g: &Geometry, s: &[Vec3; 3]) -> [f64; 3] {
        let c = (s[0] + s[1] + s[2]) / 3.0;
        let mut h = Mat3::zeros();
        for (i, si) in s.iter().enumerate() {
            h += g.p_in_platform(i) * (si - c).transpose();
        }
        let svd = h.svd(true, true);
        let (u, vt) = (svd.u.unwrap(), svd.v_t.unwrap());
        let v = vt.transpose();
        let d = (v * u.transpose()).determinant().signum();
        let rot = v * Mat3::from_diagonal(&Vec3::new(1.0, 1.0, d)) * u.transpose();
        let (r, p, _) = zyx_of(&rot);
        [r, p, c.z]
    }

    #[test]
    fn home_is_cranks_level_struts_vertical() {
        let g = Geometry::default();
        let j = g.ik_checked(g.home()).unwrap();
        for i in 0..3 {
            assert!(j.crank[i].abs() < 1e-12, "{:?}", j);
            assert!((j.strut[i] - 90.0 * DEG).abs() < 1e-12);
        }
    }

    #[test]
    fn home_jacobian_matches_models_section_7() {
        let g = Geometry::default();
        let j = g.jacobian(g.home()).unwrap();
        let want = Mat3::new(
            0.0, -1.25, 8.333, 1.0825, 0.625, 8.333, -1.0825, 0.625, 8.333,
        );
        assert!((j - want).amax() < 2e-3, "{j}");
    }

    #[test]
    fn parasitic_motion_stays_in_the_leg_planes() {
        let g = Geometry::default();
        let pose = g.full_pose([12.0 * DEG, -7.0 * DEG, 0.21]);
        for (i, s) in g.ball_centres(&pose).iter().enumerate() {
            let (sn, cs) = g.leg_angle(i).sin_cos();
            let n = Vec3::new(-sn, cs, 0.0);
            assert!(n.dot(s).abs() < 1e-15);
        }
        assert!(pose.yaw().abs() < 1.32 * DEG);
    }

    #[test]
    fn workspace_box_matches_models_section_7() {
        let g = Geometry::default();
        let (mut tmin, mut tmax, mut gmin, mut gmax, mut smin) = (9f64, -9f64, 9f64, -9f64, 9f64);
        let (mut yaw, mut px, mut py) = (0f64, 0f64, 0f64);
        let n = 12;
        for a in 0..=n {
            for b in 0..=n {
                for c in 0..=4 {
                    let x = [
                        (-15.0 + 30.0 * a as f64 / n as f64) * DEG,
                        (-10.0 + 20.0 * b as f64 / n as f64) * DEG,
                        g.z0 - 0.02 + 0.04 * c as f64 / 4.0,
                    ];
                    let j = g.ik_checked(x).unwrap();
                    let p = g.full_pose(x);
                    yaw = yaw.max(p.yaw().abs());
                    px = px.max(p.centre.x.abs());
                    py = py.max(p.centre.y.abs());
                    for i in 0..3 {
                        tmin = tmin.min(j.crank[i]);
                        tmax = tmax.max(j.crank[i]);
                        gmin = gmin.min(j.strut[i]);
                        gmax = gmax.max(j.strut[i]);
                        smin = smin.min((j.strut[i] - j.crank[i]).sin());
                    }
                }
            }
        }
        assert!((tmin / DEG - -32.2).abs() < 0.2, "{}", tmin / DEG);
        assert!((tmax / DEG - 35.0).abs() < 0.2, "{}", tmax / DEG);
        assert!((gmin / DEG - 80.6).abs() < 0.2, "{}", gmin / DEG);
        assert!((gmax / DEG - 90.7).abs() < 0.2, "{}", gmax / DEG);
        assert!((smin - 0.715).abs() < 0.005, "{smin}");
        assert!((yaw / DEG - 1.32).abs() < 0.01);
        assert!((px * 1e3 - 2.56).abs() < 0.02 && (py * 1e3 - 3.40).abs() < 0.02);
    }

    #[test]
    fn unreachable_and_singular_poses_are_refused() {
        let g = Geometry::default();
        assert_eq!(g.ik([0.0, 0.0, 0.6]), Err(KinError::Unreachable { leg: 1 }));
        assert!(g.ik_checked([0.0, 0.0, 0.32]).is_err());
        assert!(g.ik_checked([50.0 * DEG, 0.0, 0.22]).is_err());
        assert_eq!(g.ik([f64::NAN, 0.0, 0.22]), Err(KinError::NonFinite));
    }

    #[test]
    fn quantised_fk_error_is_the_models_floor() {
        // 0.25° encoders on rocker and strut: about 0.066° RMS roll/pitch, 0.12 mm heave.
        let g = Geometry::default();
        let q = 0.25 * DEG;
        let quant = |a: f64| (a / q).round() * q;
        let (mut sr, mut sh, mut n) = (0.0, 0.0, 0.0);
        let mut k = 0u64;
        for a in 0..30 {
            for b in 0..30 {
                k += 1;
                let x = [
                    (-15.0 + a as f64 + 0.37 * (k % 7) as f64) * DEG,
                    (-10.0 + 0.7 * b as f64) * DEG,
                    0.21 + 0.0007 * (k % 29) as f64,
                ];
                let j = g.ik(x).unwrap();
                let f = g.fk_links(j.crank.map(quant), j.strut.map(quant));
                sr += (f[0] - x[0]).powi(2) + (f[1] - x[1]).powi(2);
                sh += (f[2] - x[2]).powi(2);
                n += 1.0;
            }
        }
        let rms_rp = (sr / (2.0 * n)).sqrt() / DEG;
        let rms_h = (sh / n).sqrt() * 1e3;
        assert!((0.04..0.09).contains(&rms_rp), "{rms_rp}");
        assert!((0.08..0.16).contains(&rms_h), "{rms_h}");
    }

    #[test]
    fn fk_crank_newton_converges_from_home() {
        let g = Geometry::default();
        let x = [11.0 * DEG, -6.0 * DEG, 0.235];
        let (f, it) = g.fk_crank(g.ik_crank(x).unwrap(), g.home()).unwrap();
        assert!(it <= 6, "{it}");
        for k in 0..3 {
            assert!((f[k] - x[k]).abs() < 1e-11);
        }
    }

    proptest! {
        #[test]
        fn ik_then_fk_links_round_trips(r in -15.0..15.0f64, p in -10.0..10.0f64, h in -0.02..0.02f64) {
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0 + h];
            let j = g.ik_checked(x).unwrap();
            let f = g.fk_links(j.crank, j.strut);
            for k in 0..3 {
                prop_assert!((f[k] - x[k]).abs() < 1e-13);
            }
        }

        #[test]
        fn fk_links_is_the_least_squares_fit(r in -15.0..15.0f64, p in -10.0..10.0f64,
                                              n in proptest::collection::vec(-0.003..0.003f64, 6)) {
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0];
            let j = g.ik(x).unwrap();
            let crank = [j.crank[0] + n[0], j.crank[1] + n[1], j.crank[2] + n[2]];
            let strut = [j.strut[0] + n[3], j.strut[1] + n[4], j.strut[2] + n[5]];
            let fast = g.fk_links(crank, strut);
            let reference = kabsch(&g, &g.balls_from_links(crank, strut));
            for k in 0..3 {
                prop_assert!((fast[k] - reference[k]).abs() < 1e-7, "{:?} {:?}", fast, reference);
            }
        }

        #[test]
        fn fk_crank_round_trips(r in -15.0..15.0f64, p in -10.0..10.0f64, h in -0.02..0.02f64) {
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0 + h];
            let (f, it) = g.fk_crank(g.ik_crank(x).unwrap(), g.home()).unwrap();
            prop_assert!(it <= 6);
            for k in 0..3 {
                prop_assert!((f[k] - x[k]).abs() < 1e-11);
            }
        }

        #[test]
        fn analytic_jacobian_matches_central_differences(r in -15.0..15.0f64, p in -10.0..10.0f64,
                                                         h in -0.02..0.02f64) {
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0 + h];
            let j = g.jacobian(x).unwrap();
            let mut fd = Mat3::zeros();
            for k in 0..3 {
                let step = if k == 2 { 1e-7 } else { 1e-6 };
                let (mut xp, mut xm) = (x, x);
                xp[k] += step;
                xm[k] -= step;
                let d = (v3(g.ik_crank(xp).unwrap()) - v3(g.ik_crank(xm).unwrap())) / (2.0 * step);
                fd.set_column(k, &d);
            }
            prop_assert!((j - fd).amax() < 1e-6, "{} vs {}", j, fd);
        }

        #[test]
        fn strut_jacobian_matches_central_differences(r in -15.0..15.0f64, p in -10.0..10.0f64,
                                                      h in -0.02..0.02f64) {
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0 + h];
            let (_, _, jg) = g.solve_both(x).unwrap();
            for k in 0..3 {
                let step = if k == 2 { 1e-7 } else { 1e-6 };
                let (mut xp, mut xm) = (x, x);
                xp[k] += step;
                xm[k] -= step;
                let d = (v3(g.ik(xp).unwrap().strut) - v3(g.ik(xm).unwrap().strut)) / (2.0 * step);
                prop_assert!((jg.column(k) - d).amax() < 1e-6, "{} vs {}", jg, d);
            }
        }

        #[test]
        fn jacobian_matches_finite_differences_of_fk(r in -12.0..12.0f64, p in -8.0..8.0f64) {
            // dθ/dX from the Jacobian against a step of the crank-only FK: J · dX ≈ dθ.
            let g = Geometry::default();
            let x = [r * DEG, p * DEG, g.z0];
            let j = g.jacobian(x).unwrap();
            let dx = Vec3::new(1e-5, -2e-5, 1e-6);
            let t0 = v3(g.ik_crank(x).unwrap());
            let t1 = v3(g.ik_crank(arr(&(v3(x) + dx))).unwrap());
            prop_assert!(((t1 - t0) - j * dx).amax() < 1e-9);
        }
    }
}
