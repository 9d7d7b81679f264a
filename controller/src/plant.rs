//! The simulated plant: three geared DC drives with a backlash dead zone, the coupled
//! mechanism with the rig's true (perturbed) geometry, and its sensors (MODELS.md §4).
//!
//! Integration (MODELS.md §4.5): semi-implicit Euler at `physics_hz` (10 kHz), the controller's
//! voltages held over each controller period. Per physics step: backlash torque; the exact
//! current update (removes the 0.11 ms electrical stiffness); motor and link accelerations; Coulomb
//! friction by implicit projection (true stick, unconditionally stable); positions from the new
//! rates. The true pose is refreshed once per controller period (in 1 ms the cranks move at most
//! 0.06°): on MaPaMan-I exactly every [`EXACT_EVERY`] periods (chord Newton on the rig's own IK,
//! with both Jacobians), to first order in between; the mass matrix M(q) and gravity g(q) are
//! refreshed with each exact solve. A test bounds the first-order error (2.5e-6 rad measured).
//! Velocity product (Coriolis) terms are neglected: at the bicycle's peak rates they are about
//! M·q̇² ≈ 0.01 N·m against 0.78 N·m of gravity.
//!
//! Architecture invariant: after [`Plant::new`], nothing here allocates: `step` and `sense` work
//! on fixed-size state, so the plant can run inside the real-time loop.

use crate::math::{v3, Mat3, Vec3};
use crate::params::PlantParams;
use crate::rig::{Kinematics, RigKind};
use crate::sensors::{gauss, quantise_round, DelayedSampler, Encoder, SensorFrame};
use crate::{mapaman, rrr3, KinError};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Residual of the plant's pose solve, rad of crank angle (1/2000 of a 0.25° encoder count;
/// the residual is corrected every tick, so it never accumulates).
const POSE_TOL: f64 = 2e-6;

/// The MaPaMan plant solves its pose exactly every this many control ticks, and in between
/// moves it to first order with the Jacobians of the last solve (see `refresh`).
const EXACT_EVERY: u32 = 8;

/// One drive's state.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Drive {
    /// Armature current, A.
    i: f64,
    /// Motor shaft angle, rad (motor side).
    q_m: f64,
    /// Motor shaft rate, rad/s.
    w_m: f64,
}

/// What only a simulation knows: the true state, for metrics and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Truth {
    /// Rig time, s.
    pub t: f64,
    /// True task pose (roll, pitch, heave or x, y, alpha), SI.
    pub pose: [f64; 3],
    /// True link-side joint angles, rad.
    pub link: [f64; 3],
    /// True motor angles at the link (÷ N), rad.
    pub motor: [f64; 3],
    /// Link rates, rad/s.
    pub link_rate: [f64; 3],
    /// Armature currents, A.
    pub current: [f64; 3],
}

/// Why the plant cannot go on.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum PlantError {
    /// The mechanism left its workspace (a kinematic solution failed).
    #[error("the simulated mechanism left its workspace: {0}")]
    Kinematics(#[from] KinError),
    /// A state variable became NaN or infinite (quarantined, never propagated).
    #[error("the simulation diverged (a state became non-finite)")]
    Diverged,
    /// The controller rate does not divide the physics rate.
    #[error("the control rate {0} Hz must divide the physics rate and be at most it")]
    Rate(f64),
}

/// The simulated rig.
#[derive(Debug, Clone)]
pub struct Plant {
    p: PlantParams,
    /// True (perturbed) kinematics of this build.
    kin: Kinematics,
    drive: [Drive; 3],
    q: Vec3,
    w: Vec3,
    pose: [f64; 3],
    strut: [f64; 3],
    /// ∂γ/∂q, strut angles with respect to the cranks, at the last exact solve (MaPaMan).
    strut_q: Mat3,
    /// Link angles at the last refresh.
    q_ref: Vec3,
    /// Refreshes since the last exact pose solve.
    since_exact: u32,
    /// Exact pose solve every this many refreshes ([`EXACT_EVERY`]; 1 in a test).
    exact_every: u32,
    /// The exact solves' trigonometry anchors ([`mapaman::Geometry::solve_both_near`]).
    ik_memo: mapaman::IkMemo,
    imu_angles: [f64; 3],
    /// IMU lag filter coefficient per tick.
    imu_alpha: f64,
    /// Inverse Jacobian ∂θ/∂X of the last refresh (MaPaMan), for the chord-Newton pose update.
    jinv: Mat3,
    minv: Mat3,
    mdiag: Vec3,
    grav: Vec3,
    substeps: u32,
    h: f64,
    dt: f64,
    decay: f64,
    tick: u64,
    rng: ChaCha8Rng,
    enc_motor: [Encoder; 3],
    enc_rocker: [Encoder; 3],
    enc_strut: [Encoder; 3],
    imu_lag: [f64; 3],
    imu_bias: [f64; 3],
    imu: DelayedSampler<[f64; 3]>,
    tablet: DelayedSampler<[f64; 2]>,
    /// The motors' holding brakes are applied.
    brake: bool,
    /// The command path's delay line: the voltages sent, newest at `delay_head`; a voltage
    /// acts `delay_ticks` periods after it was sent (allocated once, at construction).
    delay_line: Box<[[f64; 3]]>,
    delay_head: usize,
    delay_ticks: usize,
}

/// A holding brake's torque on the motor shaft, as a multiple of the motor's stall torque at
/// the amplifier's limit (`k_t·V_max/R`): enough to hold any load the drive can.
const BRAKE_TORQUE_STALLS: f64 = 5.0;

/// Uniform in [−1, 1).
fn sym(rng: &mut ChaCha8Rng) -> f64 {
    2.0 * rng.random::<f64>() - 1.0
}

/// The true geometry of one build: nominal plus fabrication errors from `seed`.
pub fn built_kinematics(kind: RigKind, p: &PlantParams) -> (Kinematics, [f64; 3]) {
    let mut rng = ChaCha8Rng::seed_from_u64(p.mech.seed ^ 0x6d65_6368);
    let tol = p.mech.tol;
    match kind {
        RigKind::Mapaman => {
            let mut g = mapaman::Geometry::default();
            for leg in &mut g.legs {
                leg.r_b += tol * sym(&mut rng);
                leg.h_a += tol * sym(&mut rng);
                leg.l1 += tol * sym(&mut rng);
                leg.e_v += tol * sym(&mut rng);
                leg.e_z += tol * sym(&mut rng);
                leg.l2 += tol * sym(&mut rng);
            }
            g.r_p += tol * sym(&mut rng);
            let zero = [0, 1, 2].map(|_| p.mech.strut_zero * sym(&mut rng));
            (Kinematics::Mapaman(g), zero)
        }
        RigKind::Rrr3 => {
            let mut g = rrr3::Geometry::default();
            for leg in &mut g.legs {
                leg.base[0] += tol * sym(&mut rng);
                leg.base[1] += tol * sym(&mut rng);
                leg.l += tol * sym(&mut rng);
                leg.r += tol * sym(&mut rng);
                leg.p_radius += tol * sym(&mut rng);
            }
            (Kinematics::Rrr3(g), [0.0; 3])
        }
    }
}

/// Coulomb friction by implicit projection: a rate that friction can stop within one step
/// sticks at zero; otherwise friction takes its full step off it.
#[inline]
fn coulomb(w_trial: f64, dw: f64) -> f64 {
    if w_trial.abs() <= dw {
        0.0
    } else {
        w_trial - dw.copysign(w_trial)
    }
}

/// The rate change that link friction takes in one step: Coulomb `dw_c` plus the Stribeck
/// excess `dw_s` shaped by 1 / (1 + (w/v_s)²) at the rate `w` before the step. Used with
/// [`coulomb`]'s implicit projection, stick holds against the full static level (w = 0) and a
/// moving joint is never reversed by friction, whatever the level: the scheme stays stable.
#[inline]
fn friction_step(w: f64, dw_c: f64, dw_s: f64, inv_ws2: f64) -> f64 {
    if dw_s > 0.0 {
        dw_c + dw_s / (1.0 + w * w * inv_ws2)
    } else {
        dw_c
    }
}

/// Gear torque at the output for a dead zone of total width `beta` (MODELS.md §4.1), with
/// δ = q_m/N − q_l: zero inside the gap, a one-sided spring-damper in contact. (`Plant::step`
/// inlines the same law with its constants hoisted; a test checks they agree.)
#[inline]
pub fn backlash_torque(delta: f64, delta_dot: f64, beta: f64, k: f64, c: f64) -> f64 {
    let half = 0.5 * beta;
    if delta > half {
        (k * (delta - half) + c * delta_dot).max(0.0)
    } else if delta < -half {
        (k * (delta + half) + c * delta_dot).min(0.0)
    } else {
        0.0
    }
}

impl Plant {
    /// A plant at rest at home, the links hanging on their gears, run seed `seed` (noise,
    /// encoder phases, IMU bias), controller rate `rate_hz`.
    pub fn new(
        kind: RigKind,
        p: PlantParams,
        seed: u64,
        rate_hz: f64,
    ) -> Result<Plant, PlantError> {
        Self::new_at(kind, p, seed, rate_hz, None)
    }

    /// A plant at rest with its motors at the joint angles `start` (rad, at the link; home when
    /// `None`), the links hanging on their gears: a rig left displaced, as `labconsole emulate
    /// --initial-joints-deg` starts it.
    pub fn new_at(
        kind: RigKind,
        p: PlantParams,
        seed: u64,
        rate_hz: f64,
        start: Option<[f64; 3]>,
    ) -> Result<Plant, PlantError> {
        let ratio = p.physics_hz / rate_hz;
        let substeps = ratio.round();
        if rate_hz.is_nan()
            || rate_hz <= 0.0
            || substeps.is_nan()
            || substeps < 1.0
            || (ratio - substeps).abs() > 1e-9
        {
            return Err(PlantError::Rate(rate_hz));
        }
        let dt = 1.0 / rate_hz;
        let h = dt / substeps;
        let (kin, strut_zero) = built_kinematics(kind, &p);
        let nominal = Kinematics::nominal(kind);
        let home = nominal.home();
        let theta_home = start.map_or_else(|| nominal.ik(home), Ok)?;
        if !theta_home.iter().all(|v| v.is_finite()) {
            return Err(PlantError::Diverged);
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let s = &p.sensors;
        let motor_res = if s.motor_on_output {
            2.0 * std::f64::consts::PI / s.motor_counts * p.drive.n
        } else {
            2.0 * std::f64::consts::PI / s.motor_counts
        };
        let mut enc_motor = [0, 1, 2].map(|_| Encoder::new(motor_res, &mut rng));
        let mut enc_rocker = [0, 1, 2].map(|_| Encoder::new(s.link_res, &mut rng));
        let mut enc_strut = [0, 1, 2].map(|_| Encoder::new(s.link_res, &mut rng));
        for k in 0..3 {
            enc_strut[k].zero = strut_zero[k];
            // Homing errors: the rocker's zero (MaPaMan-I) and the motor encoder's zero (a
            // joint zero error, 3-RRR), the latter in motor-shaft units.
            enc_rocker[k].zero = s.rocker_zero[k];
            enc_motor[k].zero = s.joint_zero[k] * p.drive.n;
        }
        let imu_bias = [0, 1, 2]
            .map(|_| (s.imu_bias_sd * gauss(&mut rng)).clamp(-s.imu_bias_max, s.imu_bias_max));
        let every = |rate: f64| (rate_hz / rate).round().max(1.0) as u64;
        let delay = p
            .drive
            .command_delay
            .clamp(0.0, crate::params::MAX_COMMAND_DELAY_S);
        let delay_ticks = (delay / dt).round() as usize;
        let mut plant = Plant {
            p,
            kin,
            drive: [Drive::default(); 3],
            q: v3(theta_home),
            w: Vec3::zeros(),
            pose: home,
            strut: [0.0; 3],
            strut_q: Mat3::zeros(),
            q_ref: v3(theta_home),
            since_exact: EXACT_EVERY,
            exact_every: EXACT_EVERY,
            ik_memo: mapaman::IkMemo::NEW,
            imu_angles: [0.0; 3],
            imu_alpha: 1.0 - (-dt / s.imu_lag.max(1e-9)).exp(),
            jinv: Mat3::identity(),
            minv: Mat3::identity(),
            mdiag: Vec3::repeat(1.0),
            grav: Vec3::zeros(),
            substeps: substeps as u32,
            h,
            dt,
            decay: (-h * p.drive.r / p.drive.l).exp(),
            tick: 0,
            rng,
            enc_motor,
            enc_rocker,
            enc_strut,
            imu_lag: [0.0; 3],
            imu_bias,
            imu: DelayedSampler::new(every(s.imu_rate)),
            tablet: DelayedSampler::new(every(s.tablet_rate)),
            brake: false,
            delay_line: vec![[0.0; 3]; delay_ticks + 1].into_boxed_slice(),
            delay_head: 0,
            delay_ticks,
        };
        // Solve the pose at the homed cranks from scratch, then hang the links on the gears:
        // each link rests against its gear where the gear torque carries gravity.
        if let Kinematics::Mapaman(g) = &plant.kin {
            let (x, _) = g.fk_crank(theta_home, home)?;
            plant.pose = x;
            plant.jinv = g.jacobian(x)?.try_inverse().ok_or(PlantError::Diverged)?;
        }
        plant.refresh()?;
        for k in 0..3 {
            let sag = if plant.grav[k] > 0.0 {
                0.5 * p.drive.backlash + plant.grav[k] / p.drive.k_g
            } else {
                0.0
            };
            plant.drive[k].q_m = theta_home[k] * p.drive.n;
            plant.q[k] = theta_home[k] - sag;
        }
        plant.since_exact = plant.exact_every;
        plant.refresh()?;
        plant.imu_lag = plant.imu_angles;
        Ok(plant)
    }

    /// The rig.
    pub fn kind(&self) -> RigKind {
        self.kin.kind()
    }

    /// The true kinematics of this build.
    pub fn kinematics(&self) -> &Kinematics {
        &self.kin
    }

    /// The parameters.
    pub fn params(&self) -> &PlantParams {
        &self.p
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Rig time, s.
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.dt
    }

    /// Refreshes the true pose, strut angles, mass matrix and gravity from the link angles.
    fn refresh(&mut self) -> Result<(), PlantError> {
        let q = [self.q.x, self.q.y, self.q.z];
        let lp = &self.p.link;
        let (jxq, m_x, j_l) = match &self.kin {
            Kinematics::Mapaman(g) => {
                let dq = self.q - self.q_ref;
                self.q_ref = self.q;
                if self.since_exact + 1 < self.exact_every {
                    // Between exact solves: first order in the joints' motion since the last
                    // refresh (≤ 0.06° per tick; the error is second order, ~1e-6 rad, and the
                    // next exact solve removes it). Mass matrix and gravity are held.
                    self.since_exact += 1;
                    let dx = self.jinv * dq;
                    let ds = self.strut_q * dq;
                    self.pose = [
                        self.pose[0] + dx.x,
                        self.pose[1] + dx.y,
                        self.pose[2] + dx.z,
                    ];
                    for k in 0..3 {
                        self.strut[k] += ds[k];
                    }
                    self.imu_angles[0] = self.pose[0];
                    self.imu_angles[1] = self.pose[1];
                    return self.check_finite();
                }
                self.since_exact = 0;
                // Exact: chord Newton on IK(x) = q from the predicted pose, then both
                // Jacobians at the solution.
                let mut x = [
                    self.pose[0] + (self.jinv * dq).x,
                    self.pose[1] + (self.jinv * dq).y,
                    self.pose[2] + (self.jinv * dq).z,
                ];
                let (mut joints, mut j, mut jg) = g.solve_both_near(x, &mut self.ik_memo)?;
                for _ in 0..8 {
                    let r = v3(joints.crank) - self.q;
                    if r.amax() < POSE_TOL {
                        break;
                    }
                    let dx = j.try_inverse().ok_or(PlantError::Diverged)? * r;
                    x = [x[0] - dx.x, x[1] - dx.y, x[2] - dx.z];
                    (joints, j, jg) = g.solve_both_near(x, &mut self.ik_memo)?;
                }
                self.pose = x;
                self.strut = joints.strut;
                let (sr, cr) = x[0].sin_cos();
                let (sp, cp) = x[1].sin_cos();
                self.imu_angles = [x[0], x[1], (sp * sr).atan2(cr + cp)];
                self.jinv = j.try_inverse().ok_or(PlantError::Diverged)?;
                self.strut_q = jg * self.jinv;
                (self.jinv, Vec3::new(lp.i_xx, lp.i_yy, lp.m_p), lp.j_l)
            }
            Kinematics::Rrr3(g) => {
                let (x, _) = g.fk(q, self.pose)?;
                self.pose = x;
                let jxq = g.jacobian_x_theta(q, x)?;
                let m = lp.m_p + 1.5 * lp.m_passive;
                let j_l = lp.j_l + 0.5 * lp.m_passive * g.legs[0].l.powi(2);
                (jxq, Vec3::new(m, m, lp.i_yy), j_l)
            }
        };
        let m = Mat3::identity() * j_l + jxq.transpose() * Mat3::from_diagonal(&m_x) * jxq;
        self.minv = m.try_inverse().ok_or(PlantError::Diverged)?;
        self.mdiag = m.diagonal();
        // Gravity acts on heave (MaPaMan's third task coordinate): g_i = m g ∂z/∂θ_i.
        self.grav = match &self.kin {
            Kinematics::Mapaman(_) => jxq.row(2).transpose() * (lp.m_p * lp.g),
            Kinematics::Rrr3(_) => Vec3::zeros(),
        };
        self.check_finite()
    }

    /// Quarantine: a non-finite state stops the plant instead of propagating.
    fn check_finite(&self) -> Result<(), PlantError> {
        let finite = self.q.iter().chain(self.w.iter()).all(|v| v.is_finite())
            && self.minv.iter().all(|v| v.is_finite())
            && self
                .pose
                .iter()
                .chain(self.strut.iter())
                .all(|v| v.is_finite());
        if finite {
            Ok(())
        } else {
            Err(PlantError::Diverged)
        }
    }

    /// The voltages that act now: `u` goes into the command path's delay line and the one sent
    /// `delay_ticks` periods ago comes out (`u` itself without a delay). Does not allocate.
    fn delayed(&mut self, u: [f64; 3]) -> [f64; 3] {
        let n = self.delay_line.len();
        self.delay_head = (self.delay_head + 1) % n;
        self.delay_line[self.delay_head] = u;
        self.delay_line[(self.delay_head + n - self.delay_ticks) % n]
    }

    /// The link-side mass matrix at the last exact pose solve (kg·m², per joint angle).
    pub fn mass_matrix(&self) -> Mat3 {
        self.minv.try_inverse().unwrap_or_else(Mat3::identity)
    }

    /// Applies (`true`) or releases the motors' holding brakes: a brake is a static friction
    /// on the motor shaft of [`BRAKE_TORQUE_STALLS`] stall torques, through the same implicit
    /// projection as the motor's Coulomb friction (a braked shaft sticks; it never reverses).
    pub fn set_brake(&mut self, on: bool) {
        self.brake = on;
    }

    /// Advances one controller period with motor voltages `u` (V), held constant; each is
    /// clipped to the amplifier's ±V_max. Does not allocate.
    pub fn step(&mut self, u: [f64; 3]) -> Result<(), PlantError> {
        let d = self.p.drive;
        let lp = self.p.link;
        let h = self.h;
        let u = self.delayed(u.map(|v| {
            if v.is_finite() {
                v.clamp(-d.v_max, d.v_max)
            } else {
                0.0
            }
        }));
        // Constants of the step, so the inner loop multiplies instead of divides.
        let tau_m = if self.brake {
            d.tau_cm + BRAKE_TORQUE_STALLS * d.k_t * d.v_max / d.r
        } else {
            d.tau_cm
        };
        let dw_m = h * tau_m / d.j_m;
        let dw_l = self.mdiag.map(|m| h * lp.tau_cl / m);
        // Stribeck excess per unit of the level's shape, and 1/v_s² (see `friction_step`).
        let dw_s = self.mdiag.map(|m| h * lp.tau_sl / m);
        let inv_ws2 = 1.0 / (lp.w_s * lp.w_s).max(1e-12);
        let inv_n = 1.0 / d.n;
        let inv_r = 1.0 / d.r;
        let drive_gain = 1.0 / (d.n * d.eta);
        let back_gain = d.eta / d.n;
        let h_jm = h / d.j_m;
        let half_gap = 0.5 * d.backlash;
        // The state in locals for the inner loop (kept in registers), written back after it.
        let mut drive = self.drive;
        let (mut q, mut w) = (self.q, self.w);
        let minv_h = self.minv * h;
        let (grav, decay) = (self.grav, self.decay);
        for _ in 0..self.substeps {
            let mut tau_g = Vec3::zeros();
            for k in 0..3 {
                let dr = &mut drive[k];
                let delta = dr.q_m * inv_n - q[k];
                let delta_dot = dr.w_m * inv_n - w[k];
                let tg = if delta > half_gap {
                    (d.k_g * (delta - half_gap) + d.c_g * delta_dot).max(0.0)
                } else if delta < -half_gap {
                    (d.k_g * (delta + half_gap) + d.c_g * delta_dot).min(0.0)
                } else {
                    0.0
                };
                let i_inf = (u[k] - d.k_t * dr.w_m) * inv_r;
                dr.i = i_inf + (dr.i - i_inf) * decay;
                let tgm = tg
                    * if tg * w[k] >= 0.0 {
                        drive_gain
                    } else {
                        back_gain
                    };
                let wt = dr.w_m + h_jm * (d.k_t * dr.i - d.b_m * dr.w_m - tgm);
                dr.w_m = coulomb(wt, dw_m);
                dr.q_m += h * dr.w_m;
                tau_g[k] = tg;
            }
            let f = tau_g - w * lp.b_l - grav;
            let wt = w + minv_h * f;
            for k in 0..3 {
                w[k] = coulomb(wt[k], friction_step(w[k], dw_l[k], dw_s[k], inv_ws2));
            }
            q += w * h;
        }
        self.drive = drive;
        self.q = q;
        self.w = w;
        self.tick += 1;
        self.refresh()
    }

    /// The sensors' readings now. Takes IMU and tablet samples on their ticks. Does not allocate.
    pub fn sense(&mut self) -> SensorFrame {
        let t = self.time();
        let s = self.p.sensors;
        let n = self.p.drive.n;
        let motor = [0, 1, 2].map(|k| self.enc_motor[k].read(self.drive[k].q_m) / n);
        let mut frame = SensorFrame {
            seq: self.tick,
            t,
            motor,
            ..SensorFrame::default()
        };
        match self.kin {
            Kinematics::Mapaman(_) => {
                frame.rocker = Some([0, 1, 2].map(|k| self.enc_rocker[k].read(self.q[k])));
                frame.strut = Some([0, 1, 2].map(|k| self.enc_strut[k].read(self.strut[k])));
                for k in 0..3 {
                    self.imu_lag[k] += self.imu_alpha * (self.imu_angles[k] - self.imu_lag[k]);
                }
                if self.imu.due(self.tick) {
                    let walk = s.imu_walk * (1.0 / s.imu_rate).sqrt();
                    let mut v = [0.0; 3];
                    for k in 0..3 {
                        self.imu_bias[k] += walk * gauss(&mut self.rng);
                        let raw =
                            self.imu_lag[k] + self.imu_bias[k] + s.imu_noise * gauss(&mut self.rng);
                        v[k] = quantise_round(raw, s.imu_res);
                    }
                    self.imu.take(t, v);
                }
                frame.imu = self.imu.latest();
            }
            Kinematics::Rrr3(_) => {
                if self.tablet.due(self.tick) {
                    // Registration: the tablet's frame is rotated, scaled and offset
                    // against the task frame (identity in the `ideal` preset).
                    let (sn, cs) = s.tablet_rot.sin_cos();
                    let (x, y) = (self.pose[0], self.pose[1]);
                    let reg = [
                        s.tablet_offset[0] + s.tablet_scale * (cs * x - sn * y),
                        s.tablet_offset[1] + s.tablet_scale * (sn * x + cs * y),
                    ];
                    let v = [0, 1].map(|k| {
                        let raw = reg[k] + s.tablet_noise * gauss(&mut self.rng);
                        quantise_round(raw, s.tablet_res)
                    });
                    self.tablet.take(t, v);
                }
                frame.tablet = self.tablet.latest();
            }
        }
        frame
    }

    /// The true state now.
    pub fn truth(&self) -> Truth {
        Truth {
            t: self.time(),
            pose: self.pose,
            link: [self.q.x, self.q.y, self.q.z],
            motor: [0, 1, 2].map(|k| self.drive[k].q_m / self.p.drive.n),
            link_rate: [self.w.x, self.w.y, self.w.z],
            current: [0, 1, 2].map(|k| self.drive[k].i),
        }
    }
}

#[cfg(test)]
#[path = "plant_calib_tests.rs"]
mod calib_tests;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn backlash_dead_zone_and_contact() {
        let beta = 1.0f64.to_radians();
        assert_eq!(backlash_torque(0.0, 5.0, beta, 1000.0, 0.5), 0.0);
        assert_eq!(backlash_torque(0.49 * beta, 0.0, beta, 1000.0, 0.5), 0.0);
        let t = backlash_torque(0.6 * beta, 0.0, beta, 1000.0, 0.5);
        assert!((t - 1000.0 * 0.1 * beta).abs() < 1e-12);
        assert!(backlash_torque(-0.6 * beta, 0.0, beta, 1000.0, 0.5) < 0.0);
        // The damper never pulls: a separating contact gives zero, not a negative torque.
        assert_eq!(backlash_torque(0.51 * beta, -10.0, beta, 1000.0, 0.5), 0.0);
    }

    /// A single drive on a free link, driven back and forth by a constant voltage: the link
    /// lags the motor by the full backlash when the direction reverses (hysteresis).
    #[test]
    fn backlash_hysteresis_on_reversal() {
        let mut p = PlantParams::ideal(RigKind::Rrr3);
        p.link.tau_cl = 0.05;
        let mut plant = Plant::new(RigKind::Rrr3, p, 1, 1000.0).unwrap();
        let n = p.drive.n;
        let gap = |pl: &Plant| pl.drive[0].q_m / n - pl.q[0];
        for _ in 0..300 {
            plant.step([1.0, 0.0, 0.0]).unwrap();
        }
        let forward = gap(&plant);
        for _ in 0..600 {
            plant.step([-1.0, 0.0, 0.0]).unwrap();
        }
        let backward = gap(&plant);
        let beta = p.drive.backlash;
        assert!(
            forward > 0.5 * beta && forward < 0.5 * beta + 0.01,
            "{forward}"
        );
        assert!(
            backward < -0.5 * beta && backward > -0.5 * beta - 0.01,
            "{backward}"
        );
        assert!((forward - backward) > beta);
    }

    #[test]
    fn gravity_preload_rests_the_links_on_their_gears() {
        let p = PlantParams::ideal(RigKind::Mapaman);
        let plant = Plant::new(RigKind::Mapaman, p, 1, 1000.0).unwrap();
        // MODELS.md §2.5: ≈ m g L1 / 3 = 0.78 N·m per crank at home.
        for k in 0..3 {
            assert!((plant.grav[k] - 0.785).abs() < 0.02, "{}", plant.grav[k]);
        }
        let t = plant.truth();
        for k in 0..3 {
            assert!(t.motor[k] - t.link[k] > 0.5 * p.drive.backlash);
        }
    }

    #[test]
    fn step_uses_the_same_backlash_law() {
        // Hold the motor still at a gap beyond the dead zone; the link's first-step
        // acceleration equals M⁻¹ (τ_g − g) with τ_g from `backlash_torque`.
        let p = PlantParams::ideal(RigKind::Rrr3);
        let mut plant = Plant::new(RigKind::Rrr3, p, 1, 10_000.0).unwrap();
        let beta = p.drive.backlash;
        plant.drive[0].q_m += 0.8 * beta * p.drive.n;
        let tg = backlash_torque(0.8 * beta, 0.0, beta, p.drive.k_g, p.drive.c_g);
        let expect = plant.minv * Vec3::new(tg, 0.0, 0.0) * plant.h;
        let fric = plant.mdiag.map(|m| plant.h * p.link.tau_cl / m);
        plant.step([0.0; 3]).unwrap();
        // One physics step of 100 µs: w = h M⁻¹ τ (friction projection aside).
        let got = plant.w;
        for k in 0..3 {
            assert!(
                (got[k] - expect[k]).abs() <= fric[k] + 1e-12,
                "{k}: {got} vs {expect}"
            );
        }
        assert!(got[0] > 0.0);
    }

    /// The first-order pose updates between exact solves stay within 1e-5 rad of roll and pitch
    /// (measured 2.5e-6), 1e-6 m of heave and 5e-5 rad of strut angle (measured 1.9e-5; the
    /// encoders' count is 4.4e-3 rad) of the exact pose of the same link angles.
    #[test]
    fn linear_pose_updates_track_the_exact_solution() {
        let p = PlantParams::ideal(RigKind::Mapaman);
        let mut plant = Plant::new(RigKind::Mapaman, p, 1, 1000.0).unwrap();
        let Kinematics::Mapaman(g) = *plant.kinematics() else {
            unreachable!()
        };
        let (mut worst_angle, mut worst_heave, mut worst_strut) = (0f64, 0f64, 0f64);
        let mut linear_ticks = 0;
        // Closed loop on the bicycle ride (up to ≈ 55°/s at the cranks).
        let spec: trajectories::Spec = "bicycle8:duration_s=30".parse().unwrap();
        let tr = spec.build(&RigKind::Mapaman.frame()).unwrap();
        let plan = Kinematics::nominal(RigKind::Mapaman).plan(&tr).unwrap();
        let s = crate::rig::Strategy::Single;
        let mut ctl = crate::strategy::Controller::new(
            RigKind::Mapaman,
            s,
            crate::strategy::Gains::default_for(RigKind::Mapaman, s),
            1000.0,
            p.drive.v_max,
        );
        for k in 0..30_000 {
            let (x_d, th_d) = plan.setpoint(k as f64 * 1e-3);
            let frame = plant.sense();
            let u = ctl.tick(x_d, th_d, &frame).unwrap().u;
            plant.step(u).unwrap();
            if plant.since_exact > 0 {
                linear_ticks += 1;
            }
            let tr = plant.truth();
            // Newton to 1e-12 from the plant's own pose.
            let mut x = tr.pose;
            for _ in 0..10 {
                let (j, jac) = g.solve(x).unwrap();
                let r = v3(j.crank) - v3(tr.link);
                if r.amax() < 1e-12 {
                    break;
                }
                let dx = jac.try_inverse().unwrap() * r;
                x = [x[0] - dx.x, x[1] - dx.y, x[2] - dx.z];
            }
            let strut = g.ik(x).unwrap().strut;
            worst_angle = worst_angle
                .max((tr.pose[0] - x[0]).abs())
                .max((tr.pose[1] - x[1]).abs());
            worst_heave = worst_heave.max((tr.pose[2] - x[2]).abs());
            for j in 0..3 {
                worst_strut = worst_strut.max((plant.strut[j] - strut[j]).abs());
            }
        }
        assert!(linear_ticks > 20_000, "{linear_ticks}");
        assert!(worst_angle < 1e-5, "{worst_angle}");
        assert!(worst_heave < 1e-6, "{worst_heave}");
        assert!(worst_strut < 5e-5, "{worst_strut}");
    }

    #[test]
    fn non_finite_input_is_quarantined() {
        let p = PlantParams::ideal(RigKind::Mapaman);
        let mut plant = Plant::new(RigKind::Mapaman, p, 1, 1000.0).unwrap();
        plant.step([f64::NAN, f64::INFINITY, 0.0]).unwrap();
        assert!(plant.truth().link.iter().all(|v| v.is_finite()));
    }

    #[test]
    fn rate_must_divide_the_physics_rate() {
        let p = PlantParams::ideal(RigKind::Rrr3);
        assert!(Plant::new(RigKind::Rrr3, p, 1, 3000.0).is_err());
        assert!(Plant::new(RigKind::Rrr3, p, 1, 0.0).is_err());
        assert!(Plant::new(RigKind::Rrr3, p, 1, 2000.0).is_ok());
    }

    #[test]
    fn same_seed_same_readings() {
        let p = PlantParams::ideal(RigKind::Mapaman);
        let run = |seed| {
            let mut pl = Plant::new(RigKind::Mapaman, p, seed, 1000.0).unwrap();
            let mut out = Vec::new();
            for k in 0..200 {
                let f = pl.sense();
                out.push(f);
                pl.step([0.5 * (k as f64 * 0.05).sin(), 0.0, -0.3]).unwrap();
            }
            out
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }
}
