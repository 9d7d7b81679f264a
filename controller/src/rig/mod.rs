//! The two rigs behind one enum: names, task axes, strategies, nominal kinematics.

use crate::{mapaman, rrr3, KinError};

pub mod limits;
use trajectories::{Axis, TaskFrame, Trajectory, Unit};

/// Which rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum RigKind {
    /// MaPaMan-I-like roll–pitch–heave platform.
    Mapaman,
    /// Planar 3-RRR manipulator.
    Rrr3,
}

/// A control strategy of the papers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Strategy {
    /// PD on the motor encoders (MaPaMan-I eq. 1; 3-RRR without the outer loop).
    Single,
    /// MaPaMan-I: outer PD on the rocker encoders (eq. 2). 3-RRR: integral outer loop on the
    /// joint error from inverse kinematics of the tablet's (x, y) (eqs. 6–7).
    Dual,
    /// MaPaMan-I: task-space PI on FK(rocker, strut), through IK, then the dual loop (eqs. 3–5).
    DoubleDual,
}

impl Strategy {
    /// Every strategy, in the papers' order: what documents and tables list them in.
    pub const ALL: [Strategy; 3] = [Strategy::Single, Strategy::Dual, Strategy::DoubleDual];

    /// The public name (`single`, `dual`, `double-dual`).
    pub fn name(self) -> &'static str {
        match self {
            Strategy::Single => "single",
            Strategy::Dual => "dual",
            Strategy::DoubleDual => "double-dual",
        }
    }
}

impl RigKind {
    /// Every rig.
    pub const ALL: [RigKind; 2] = [RigKind::Mapaman, RigKind::Rrr3];

    /// The public name (`mapaman`, `rrr3`).
    pub fn name(self) -> &'static str {
        match self {
            RigKind::Mapaman => "mapaman",
            RigKind::Rrr3 => "rrr3",
        }
    }

    /// Parses a public rig name.
    pub fn from_name(s: &str) -> Option<RigKind> {
        RigKind::ALL.into_iter().find(|r| r.name() == s)
    }

    /// The strategies this rig supports, simplest first.
    pub fn strategies(self) -> &'static [Strategy] {
        match self {
            RigKind::Mapaman => &[Strategy::Single, Strategy::Dual, Strategy::DoubleDual],
            RigKind::Rrr3 => &[Strategy::Single, Strategy::Dual],
        }
    }

    /// Parses a strategy name of this rig, or says which names it has.
    pub fn strategy(self, name: &str) -> Result<Strategy, crate::spec::SpecError> {
        self.strategies()
            .iter()
            .copied()
            .find(|s| s.name() == name)
            .ok_or_else(|| {
                let names: Vec<&str> = self.strategies().iter().map(|s| s.name()).collect();
                crate::spec::SpecError::UnknownStrategy {
                    name: name.to_string(),
                    rig: self.name(),
                    has: names.join(", "),
                }
            })
    }

    /// Task axes and home, for trajectory generators.
    pub fn frame(self) -> TaskFrame {
        match self {
            RigKind::Mapaman => TaskFrame {
                rig: "mapaman",
                axes: [
                    Axis {
                        name: "roll_deg",
                        unit: Unit::Deg,
                    },
                    Axis {
                        name: "pitch_deg",
                        unit: Unit::Deg,
                    },
                    Axis {
                        name: "heave_mm",
                        unit: Unit::Mm,
                    },
                ],
                home: mapaman::Geometry::default().home(),
            },
            RigKind::Rrr3 => TaskFrame {
                rig: "rrr3",
                axes: [
                    Axis {
                        name: "x_mm",
                        unit: Unit::Mm,
                    },
                    Axis {
                        name: "y_mm",
                        unit: Unit::Mm,
                    },
                    Axis {
                        name: "alpha_deg",
                        unit: Unit::Deg,
                    },
                ],
                home: rrr3::Geometry::default().home(),
            },
        }
    }
}

/// A rig's kinematics (nominal for the controller, perturbed inside the plant).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Kinematics {
    /// MaPaMan-I-like platform.
    Mapaman(mapaman::Geometry),
    /// Planar 3-RRR.
    Rrr3(rrr3::Geometry),
}

/// Task-space soft limits of the MaPaMan rig around home: roll, pitch (rad), heave (m).
pub const MAPAMAN_TASK_LIMITS: [f64; 3] = [
    20.0 * std::f64::consts::PI / 180.0,
    15.0 * std::f64::consts::PI / 180.0,
    0.03,
];

/// Why a trajectory is refused for a rig.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("at t = {t_s:.3} s ({axis}): {reason}")]
pub struct PathError {
    /// Time of the first offending sample, s.
    pub t_s: f64,
    /// The axis or leg concerned, as a user reads it (e.g. `roll_deg = 25.0`, `leg 2`).
    pub axis: String,
    /// Why, as a sentence fragment.
    pub reason: String,
}

impl Kinematics {
    /// The nominal kinematics of a rig.
    pub fn nominal(kind: RigKind) -> Kinematics {
        match kind {
            RigKind::Mapaman => Kinematics::Mapaman(mapaman::Geometry::default()),
            RigKind::Rrr3 => Kinematics::Rrr3(rrr3::Geometry::default()),
        }
    }

    /// Which rig.
    pub fn kind(&self) -> RigKind {
        match self {
            Kinematics::Mapaman(_) => RigKind::Mapaman,
            Kinematics::Rrr3(_) => RigKind::Rrr3,
        }
    }

    /// Joint (motor-side link) targets for a task pose, unchecked.
    pub fn ik(&self, x: [f64; 3]) -> Result<[f64; 3], KinError> {
        match self {
            Kinematics::Mapaman(g) => g.ik_crank(x),
            Kinematics::Rrr3(g) => g.ik(x),
        }
    }

    /// The task pose of joint angles `theta` (Newton from `seed`, a pose near it).
    pub fn fk_near(&self, theta: [f64; 3], seed: [f64; 3]) -> Result<[f64; 3], KinError> {
        match self {
            Kinematics::Mapaman(g) => g.fk_crank(theta, seed).map(|(x, _)| x),
            Kinematics::Rrr3(g) => g.fk(theta, seed).map(|(x, _)| x),
        }
    }

    /// Home pose.
    pub fn home(&self) -> [f64; 3] {
        match self {
            Kinematics::Mapaman(g) => g.home(),
            Kinematics::Rrr3(g) => g.home(),
        }
    }

    /// Checks one pose against the workspace, its limits and singularities.
    pub fn check_pose(&self, x: [f64; 3]) -> Result<[f64; 3], String> {
        let frame = self.kind().frame();
        let err = |e: KinError| e.to_string();
        match self {
            Kinematics::Mapaman(g) => {
                for k in 0..3 {
                    let off = x[k] - g.home()[k];
                    if off.abs() > MAPAMAN_TASK_LIMITS[k] {
                        let unit = frame.axes[k].unit;
                        return Err(format!(
                            "{} is {:.1} {} from home, beyond the rig's ±{:.0} {}",
                            frame.axes[k].name,
                            unit.from_si(off),
                            unit.name(),
                            unit.from_si(MAPAMAN_TASK_LIMITS[k]),
                            unit.name()
                        ));
                    }
                }
                g.ik_checked(x).map(|j| j.crank).map_err(err)
            }
            Kinematics::Rrr3(g) => g.ik_checked(x).map_err(err),
        }
    }

    /// Checks every sample of a trajectory and plans it: the error names the first offending
    /// time and axis; the plan carries the joint targets of every sample, so that no control
    /// tick has to solve the inverse kinematics of the desired pose again.
    ///
    /// Besides the workspace (every pose reachable, away from singularities, no branch flip),
    /// the planned joints are checked against the live loop's limits ([`crate::rig::limits`]), so
    /// that a plan the loop would fault on is refused before it starts: the joint ranges, the
    /// joint rate limit, and an estimate of the following error
    /// ([`crate::rig::limits::FollowingEstimate`]) against the following-error limit. Rates and
    /// accelerations are central differences over ±10 ms ([`MOTION_WINDOW_S`]), the inner
    /// loop's time scale, with the trajectory held at rest before its start and after its end
    /// (as the loop holds it); so a sharp step counts as the fast move it is, while the corners
    /// of a linearly interpolated CSV file do not count as spikes.
    pub fn plan(&self, tr: &Trajectory) -> Result<Plan, PathError> {
        let mut joints = Vec::with_capacity(tr.samples.len());
        let frame = self.kind().frame();
        let describe = |x: &[f64; 3]| -> String {
            frame
                .axes
                .iter()
                .zip(x)
                .map(|(a, v)| format!("{} = {:.2}", a.name, a.unit.from_si(*v)))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let mut prev: Option<[f64; 3]> = None;
        for (k, x) in tr.samples.iter().enumerate() {
            let t_s = k as f64 * tr.dt;
            let th = self.check_pose(*x).map_err(|reason| PathError {
                t_s,
                axis: describe(x),
                reason,
            })?;
            if let Some(p) = prev {
                // A branch flip shows up as a joint jump between neighbouring samples.
                for i in 0..3 {
                    if (th[i] - p[i]).abs() > 0.5 {
                        return Err(PathError {
                            t_s,
                            axis: format!("leg {}", i + 1),
                            reason: "the joint would jump (the path crosses a branch or a \
                                     step is too large for the rig)"
                                .into(),
                        });
                    }
                }
            }
            prev = Some(th);
            joints.push(th);
        }
        check_motion(self.kind(), tr, &joints)?;
        Ok(Plan {
            kind: self.kind(),
            traj: tr.clone(),
            joints,
        })
    }
}

/// Half-width of the window over which [`Kinematics::plan`] takes a plan's joint rates and
/// accelerations, s.
pub const MOTION_WINDOW_S: f64 = 0.010;

/// Checks planned joints against the live loop's joint ranges, rate limit and (estimated)
/// following-error limit; the error names the first offending time and joint.
fn check_motion(kind: RigKind, tr: &Trajectory, joints: &[[f64; 3]]) -> Result<(), PathError> {
    let n = joints.len();
    if n == 0 {
        return Ok(());
    }
    let dt = tr.dt;
    let ranges = limits::joint_ranges(kind);
    let estimate = limits::FollowingEstimate::for_rig(kind);
    let h = ((MOTION_WINDOW_S / dt).round() as usize).max(1);
    let deg = |r: f64| r.to_degrees();
    for k in 0..n {
        let t_s = k as f64 * dt;
        let (before, now, after) = (
            joints[k.saturating_sub(h)],
            joints[k],
            joints[(k + h).min(n - 1)],
        );
        for j in 0..3 {
            let joint = || format!("joint {}", j + 1);
            let (lo, hi) = ranges[j];
            if now[j] < lo || now[j] > hi {
                return Err(PathError {
                    t_s,
                    axis: joint(),
                    reason: format!(
                        "the joint would reach {:.1}°, outside its range [{:.1}°, {:.1}°]",
                        deg(now[j]),
                        deg(lo),
                        deg(hi)
                    ),
                });
            }
            let rate = (after[j] - before[j]) / (2.0 * h as f64 * dt);
            let accel = (after[j] - 2.0 * now[j] + before[j]) / (h as f64 * dt).powi(2);
            if rate.abs() > limits::JOINT_RATE {
                return Err(PathError {
                    t_s,
                    axis: joint(),
                    reason: format!(
                        "the joint would move at {:.0}°/s, above the rate limit of {:.0}°/s; \
                         slow the motion down (for a step: a smaller amplitude or a longer \
                         rise_s)",
                        deg(rate.abs()),
                        deg(limits::JOINT_RATE)
                    ),
                });
            }
            let error = estimate.error(rate, accel);
            if error > limits::FOLLOWING_ERROR {
                return Err(PathError {
                    t_s,
                    axis: joint(),
                    reason: format!(
                        "moving at {:.0}°/s and accelerating at {:.0}°/s², the joint would lag \
                         its target by an estimated {:.1}°, above the following-error limit of \
                         {:.1}°; slow the motion down (for a step: a smaller amplitude or a \
                         longer rise_s)",
                        deg(rate.abs()),
                        deg(accel.abs()),
                        deg(error),
                        deg(limits::FOLLOWING_ERROR)
                    ),
                });
            }
        }
    }
    Ok(())
}

/// A checked trajectory with the joint targets of its samples.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// The rig it was planned for.
    pub kind: RigKind,
    /// The task-space trajectory.
    pub traj: Trajectory,
    /// `joints[k]` = IK(`traj.samples[k]`), nominal kinematics.
    pub joints: Vec<[f64; 3]>,
}

impl Plan {
    /// Desired task pose and joint targets at time `t` (s), linearly interpolated between
    /// samples (exact at the samples), held at both ends. Does not allocate.
    ///
    /// Total, as [`Trajectory::at`]: times before the start (and NaN) give the first sample,
    /// times at or after the end (`+inf` included) the last; a plan without joints gives zero
    /// joints. Never indexes out of bounds, whatever time a malformed datagram carries.
    pub fn setpoint(&self, t: f64) -> ([f64; 3], [f64; 3]) {
        let x = self.traj.at(t);
        let (i, f) = trajectories::grid_position(self.joints.len(), self.traj.dt, t);
        let Some(&a) = self.joints.get(i) else {
            return (x, [0.0; 3]);
        };
        if f == 0.0 {
            return (x, a);
        }
        let b = self.joints.get(i + 1).copied().unwrap_or(a);
        (x, [0, 1, 2].map(|j| a[j] + f * (b[j] - a[j])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn build(kind: RigKind, spec: &str) -> Trajectory {
        let s: trajectories::Spec = spec.parse().unwrap();
        s.build(&kind.frame()).unwrap()
    }

    #[test]
    fn the_papers_trajectories_are_feasible_and_planned() {
        let k = Kinematics::nominal(RigKind::Mapaman);
        let tr = build(RigKind::Mapaman, "bicycle8");
        let plan = k.plan(&tr).unwrap();
        assert_eq!(plan.joints.len(), tr.samples.len());
        let (x, th) = plan.setpoint(12.3456);
        let want = k.ik(x).unwrap();
        for i in 0..3 {
            // Interpolated joints differ from IK of the interpolated pose by O(dt²).
            assert!((th[i] - want[i]).abs() < 1e-7);
        }
        let k = Kinematics::nominal(RigKind::Rrr3);
        for (r, v) in [(80, 21), (40, 21), (80, 42), (40, 42)] {
            let tr = build(
                RigKind::Rrr3,
                &format!("circle:radius_mm={r},speed_mm_s={v}"),
            );
            assert!(k.plan(&tr).is_ok());
        }
    }

    /// A sample time from a malformed datagram (NaN, ±inf, huge) must not index out of bounds:
    /// the setpoint saturates to the plan's ends, NaN to the start.
    #[test]
    fn setpoint_saturates_for_any_time() {
        let k = Kinematics::nominal(RigKind::Mapaman);
        let plan = k
            .plan(&build(
                RigKind::Mapaman,
                "sine:axis=roll_deg,amplitude=5,freq_hz=1,cycles=1",
            ))
            .unwrap();
        let n = plan.joints.len();
        let start = (plan.traj.samples[0], plan.joints[0]);
        let end = (plan.traj.samples[n - 1], plan.joints[n - 1]);
        for t in [f64::NAN, f64::NEG_INFINITY, -1e300, -1.0, 0.0] {
            assert_eq!(plan.setpoint(t), start, "{t}");
        }
        for t in [
            plan.traj.duration(),
            1e6,
            1e19,
            1e300,
            f64::MAX,
            f64::INFINITY,
        ] {
            assert_eq!(plan.setpoint(t), end, "{t}");
        }
        // A plan built by hand with fewer joints than samples, or none, still answers.
        let mut short = plan.clone();
        short.joints.truncate(10);
        assert_eq!(short.setpoint(f64::INFINITY).1, plan.joints[9]);
        assert_eq!(short.setpoint(0.5).1, plan.joints[9]);
        short.joints.clear();
        assert_eq!(short.setpoint(f64::INFINITY).1, [0.0; 3]);
    }

    #[test]
    fn unreachable_paths_are_refused_naming_time_and_axis() {
        let k = Kinematics::nominal(RigKind::Rrr3);
        let tr = build(RigKind::Rrr3, "circle:radius_mm=170,speed_mm_s=40");
        let e = k.plan(&tr).unwrap_err();
        assert!(e.t_s > 0.0 && e.axis.contains("x_mm"), "{e}");
        let k = Kinematics::nominal(RigKind::Mapaman);
        let tr = build(
            RigKind::Mapaman,
            "step:axis=heave_mm,amplitude=35,hold_s=1,rise_s=0",
        );
        let e = k.plan(&tr).unwrap_err();
        assert!((e.t_s - 0.5).abs() < 0.002, "{e}");
        assert!(e.reason.contains("heave_mm"), "{e}");
        let tr = build(
            RigKind::Mapaman,
            "sine:axis=pitch_deg,amplitude=14,freq_hz=0.5",
        );
        assert!(k.plan(&tr).is_ok());
        let tr = build(
            RigKind::Mapaman,
            "sine:axis=pitch_deg,amplitude=16,freq_hz=0.5",
        );
        assert!(k.plan(&tr).unwrap_err().to_string().contains("pitch_deg"));
    }

    #[test]
    fn the_readme_trajectories_and_the_default_step_pass_the_motion_checks() {
        let k = Kinematics::nominal(RigKind::Mapaman);
        for seed in [0, 1, 3, 7, 11, 42, 1234] {
            let tr = build(RigKind::Mapaman, &format!("bicycle8:seed={seed}"));
            if let Err(e) = k.plan(&tr) {
                panic!("bicycle8 seed {seed}: {e}");
            }
        }
        // The sines the CLI, server and live tests run.
        for (kind, spec) in [
            (
                RigKind::Mapaman,
                "sine:axis=roll_deg,amplitude=10,freq_hz=0.5,cycles=2",
            ),
            (
                RigKind::Mapaman,
                "sine:axis=roll_deg,amplitude=5,freq_hz=0.5,cycles=10",
            ),
            (
                RigKind::Mapaman,
                "sine:axis=roll_deg,amplitude=3,freq_hz=0.5,cycles=2",
            ),
            (
                RigKind::Rrr3,
                "sine:axis=x_mm,amplitude=10,freq_hz=1,cycles=2",
            ),
            (
                RigKind::Rrr3,
                "sine:axis=y_mm,amplitude=5,freq_hz=1,cycles=1",
            ),
            (
                RigKind::Rrr3,
                "sine:axis=x_mm,amplitude=5,freq_hz=1,cycles=1",
            ),
        ] {
            if let Err(e) = Kinematics::nominal(kind).plan(&build(kind, spec)) {
                panic!("{kind:?} {spec}: {e}");
            }
        }
        for kind in RigKind::ALL {
            let k = Kinematics::nominal(kind);
            for axis in kind.frame().axes {
                for spec in [
                    format!("step:axis={}", axis.name),
                    format!("sine:axis={}", axis.name),
                    format!("sine:axis={},amplitude=8,freq_hz=0.3,cycles=4", axis.name),
                ] {
                    let tr = build(kind, &spec);
                    if let Err(e) = k.plan(&tr) {
                        panic!("{kind:?} {spec}: {e}");
                    }
                }
            }
        }
    }

    #[test]
    fn too_sharp_steps_are_refused_before_they_start() {
        let k = Kinematics::nominal(RigKind::Mapaman);
        // The sharp step of one sample: far above the rate limit, named at its edge.
        let e = k
            .plan(&build(RigKind::Mapaman, "step:rise_s=0"))
            .unwrap_err();
        assert_eq!(e.axis, "joint 2", "{e}");
        assert!((e.t_s - 0.49).abs() < 0.002, "{e}");
        assert!(e.reason.contains("above the rate limit of 172°/s"), "{e}");
        assert!(
            e.to_string().starts_with("at t = 0.490 s (joint 2): "),
            "{e}"
        );
        // Below the rate limit but too fast to follow within 5°.
        let e = k
            .plan(&build(RigKind::Mapaman, "step:amplitude=5,rise_s=0.1"))
            .unwrap_err();
        assert!(e.reason.contains("following-error limit of 5.0°"), "{e}");
        assert!((0.5..0.6).contains(&e.t_s), "{e}");
        // The same step, slower, is fine; so is a small sharp one.
        assert!(k
            .plan(&build(RigKind::Mapaman, "step:amplitude=5,rise_s=0.2"))
            .is_ok());
        assert!(k
            .plan(&build(RigKind::Mapaman, "step:amplitude=0.5,rise_s=0"))
            .is_ok());
        let k = Kinematics::nominal(RigKind::Rrr3);
        let e = k.plan(&build(RigKind::Rrr3, "step:rise_s=0")).unwrap_err();
        assert!(e.reason.contains("following-error limit"), "{e}");
    }

    #[test]
    fn motion_checks_name_the_joint_and_what_was_exceeded() {
        let kind = RigKind::Rrr3;
        let tr = build(kind, "sine:axis=x_mm,amplitude=1,freq_hz=0.1,cycles=1");
        let k = Kinematics::nominal(kind);
        let plan = k.plan(&tr).unwrap();
        // Joint 3 drifts slowly (10°/s) beyond its range: 100° from home after 10 s.
        let (_, hi) = limits::joint_ranges(kind)[2];
        let mut joints = plan.joints.clone();
        for (i, j) in joints.iter_mut().enumerate() {
            j[2] += i as f64 * tr.dt * 10f64.to_radians();
        }
        let e = check_motion(kind, &tr, &joints).unwrap_err();
        assert_eq!(e.axis, "joint 3");
        assert!(e.reason.contains("outside its range"), "{e}");
        assert!(joints[(e.t_s / tr.dt).round() as usize][2] > hi);
        assert!(joints[(e.t_s / tr.dt).round() as usize - 1][2] <= hi);
        // Joint 1 jumps 0.1 rad at 0.5 s: 5 rad/s over the ±10 ms window, above the rate limit,
        // seen as soon as the window reaches the jump.
        let mut joints = plan.joints.clone();
        for j in joints.iter_mut().skip(500) {
            j[0] += 0.1;
        }
        let e = check_motion(kind, &tr, &joints).unwrap_err();
        assert_eq!(e.axis, "joint 1");
        assert!((e.t_s - 0.49).abs() < 1e-9, "{e}");
        assert!(
            e.reason.contains("286°/s, above the rate limit of 172°/s"),
            "{e}"
        );
        // The plan itself passes.
        assert_eq!(check_motion(kind, &tr, &plan.joints), Ok(()));
    }

    #[test]
    fn names_and_strategies() {
        assert_eq!(RigKind::from_name("rrr3"), Some(RigKind::Rrr3));
        assert_eq!(RigKind::from_name("RRR3"), None);
        assert_eq!(
            RigKind::Mapaman.strategy("double-dual"),
            Ok(Strategy::DoubleDual)
        );
        let e = RigKind::Rrr3.strategy("double-dual").unwrap_err();
        assert_eq!(e.code(), "unknown_strategy");
        assert!(e.to_string().contains("single, dual"), "{e}");
    }
}
