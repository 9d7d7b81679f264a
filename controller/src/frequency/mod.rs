//! Frequency-response tuning: one joint excited in closed loop (the strategy under test keeps
//! running), its plant seen by the motor encoder and by the link-side encoder, the open loop
//! from the known controller, the margins with their uncertainties, and gains for a margin
//! target. `excite` builds the signal, `estimate` the responses, `margins` the rest; here the
//! excitation becomes a plan (a trajectory of the joint, checked like any other) and a run on
//! the twin.
//!
//! The same analysis serves a live rig: the server runs the plan as a live run and hands the
//! telemetry to [`analyse`] as a [`estimate::Record`].

pub mod estimate;
pub mod excite;
pub mod margins;
pub mod model;

use crate::rig::{Kinematics, PathError, Plan, RigKind, Strategy};
use crate::strategy::Gains;
use crate::trial::{run_once, TrialError, TrialSpec};
use estimate::{Line, Record, Responses};
use excite::{Design, DesignError, Excitation};
use margins::{Margins, Target};

/// Why a measurement cannot be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrequencyError {
    /// The excitation's design is out of range.
    #[error(transparent)]
    Design(#[from] DesignError),
    /// A joint that the rig does not have.
    #[error("joint must be 1, 2 or 3, not {0}")]
    Joint(usize),
    /// The excited motion fails the plan's checks (range, rate, following error).
    #[error("the excitation does not pass the rig's motion checks: {0}")]
    Path(#[from] PathError),
    /// The excited joint's forward kinematics failed.
    #[error("the excited pose cannot be solved: {0}")]
    Kinematics(#[from] crate::KinError),
    /// The twin's run failed.
    #[error(transparent)]
    Trial(#[from] TrialError),
    /// Fewer samples than the excitation's measured periods (a run cut short).
    #[error("the run ended before the excitation's measured periods")]
    Short,
}

/// The plan of `e` on joint `joint` (1-based): the joint's target is its home angle plus the
/// excitation, the others hold home; the task pose is the forward kinematics of those joints,
/// and the plan is checked against the workspace and the loop's limits like any trajectory.
pub fn plan(kind: RigKind, joint: usize, e: &Excitation) -> Result<Plan, FrequencyError> {
    if !(1..=3).contains(&joint) {
        return Err(FrequencyError::Joint(joint));
    }
    let kin = Kinematics::nominal(kind);
    let home = kin.home();
    let theta0 = kin.ik(home)?;
    let mut seed = home;
    let mut samples = Vec::with_capacity(e.samples.len());
    for v in &e.samples {
        let mut th = theta0;
        th[joint - 1] += v;
        seed = kin.fk_near(th, seed)?;
        samples.push(seed);
    }
    let d = &e.design;
    let traj = trajectories::Trajectory {
        name: format!(
            "frequency:joint={joint},excitation={},f_min_hz={},f_max_hz={},amplitude_deg={:.3}",
            d.signal.name(),
            d.f_min_hz,
            d.f_max_hz,
            d.amplitude.to_degrees()
        ),
        dt: d.dt,
        measure: (0.0, (samples.len() - 1) as f64 * d.dt),
        samples,
    };
    Ok(kin.plan(&traj)?)
}

/// What a measurement found.
#[derive(Debug, Clone, PartialEq)]
pub struct Measurement {
    /// The rig, strategy and joint (1-based).
    pub kind: RigKind,
    /// The strategy under test.
    pub strategy: Strategy,
    /// Its gains.
    pub gains: Gains,
    /// The joint.
    pub joint: usize,
    /// Rig time the excitation took, s.
    pub rig_time_s: f64,
    /// The excitation's design.
    pub excitation: Design,
    /// The responses.
    pub responses: Responses,
    /// The open loop at each line.
    pub open_loop: Vec<Line>,
    /// Its margins.
    pub margins: Margins,
    /// The margin target of the suggestion.
    pub target: Target,
    /// Inner gains for the target, with their predicted margins (None: see `why_none`).
    pub suggested: Option<(Gains, Margins)>,
    /// Why there is no suggestion, when there is none.
    pub why_none: Option<String>,
}

/// The largest phase-margin uncertainty a suggestion is made on, degrees: beyond it the loop
/// is too far from linear at this amplitude (friction, backlash) or too noisy to predict.
pub const MAX_PM_SIGMA_DEG: f64 = 10.0;

/// The analysis of a recorded excitation of `joint` under `strategy` with `gains`.
#[allow(clippy::too_many_arguments)]
pub fn analyse(
    kind: RigKind,
    strategy: Strategy,
    gains: &Gains,
    joint: usize,
    e: &Excitation,
    rec: &Record<'_>,
    target: Target,
) -> Result<Measurement, FrequencyError> {
    let dt = e.design.dt;
    let responses = estimate::responses(e, rec).ok_or(FrequencyError::Short)?;
    let open_loop = margins::open_loop(kind, strategy, gains, dt, &responses);
    let m = margins::margins(&responses.f_hz, &open_loop, &responses.closed_motor);
    let range = |name: &str| {
        crate::strategy::gain_defs(kind, strategy)
            .iter()
            .find(|d| d.name == name)
            .map_or((0.0, f64::INFINITY), |d| (d.min, d.max))
    };
    let (suggested, why_none) = match m.phase_margin_deg {
        None => (
            None,
            Some(
                "the loop has no gain crossover in the band: friction or backlash may hold the \
                 joint against an excitation the loop's rate and following-error limits keep \
                 small"
                    .to_string(),
            ),
        ),
        Some(pm) if pm.sigma > MAX_PM_SIGMA_DEG => (
            None,
            Some(format!(
                "the phase margin is uncertain by ±{:.0}° (more than ±{MAX_PM_SIGMA_DEG:.0}°): the \
                 loop is far from linear at this amplitude or the readings are too coarse; \
                 no gains are predicted from it",
                pm.sigma
            )),
        ),
        Some(_) => {
            let s = margins::suggest(
                kind,
                strategy,
                gains,
                dt,
                &responses,
                target,
                range("kp"),
                range("kd"),
            );
            let why = s.is_none().then(|| {
                format!(
                    "no inner gains within ×¼ to ×4 of these (and their ranges) keep PM ≥ {}° and \
                     GM ≥ {} dB",
                    target.pm_deg, target.gm_db
                )
            });
            (s, why)
        }
    };
    Ok(Measurement {
        kind,
        strategy,
        gains: *gains,
        joint,
        rig_time_s: e.duration_s(),
        excitation: e.design,
        responses,
        open_loop,
        margins: m,
        target,
        suggested,
        why_none,
    })
}

/// The joint's link-side angle of a sensor frame: the rocker (MaPaMan-I), or the joint of the
/// tablet's point by the inverse kinematics (3-RRR); None without a reading.
pub fn link_angle(kin: &Kinematics, s: &crate::sensors::SensorFrame, joint: usize) -> Option<f64> {
    match kin {
        Kinematics::Mapaman(_) => s.rocker.map(|r| r[joint - 1]),
        Kinematics::Rrr3(g) => {
            let tab = s.tablet?;
            g.ik([tab.value[0], tab.value[1], 0.0])
                .ok()
                .map(|j| j[joint - 1])
        }
    }
}

/// Measures joint `joint` on the twin of `spec` (its strategy, gains, plant and seed) with
/// excitation `design`; `each(done_share)` is told the progress and may cancel (false).
pub fn measure_sim(
    spec: &TrialSpec,
    joint: usize,
    design: Design,
    target: Target,
    mut progress: impl FnMut(f64) -> bool,
) -> Result<Measurement, FrequencyError> {
    let e = Excitation::new(design)?;
    let plan = plan(spec.kind, joint, &e)?;
    let kin = Kinematics::nominal(spec.kind);
    let theta0 = kin.ik(kin.home())?[joint - 1];
    let n = e.samples.len();
    let (mut r, mut u, mut motor, mut link) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    let mut last_link = f64::NAN;
    run_once(spec, &plan, 0, |s| {
        r.push(s.out.theta_d[joint - 1] - theta0);
        u.push(s.out.u[joint - 1]);
        motor.push(s.frame.motor[joint - 1]);
        if let Some(l) = link_angle(&kin, &s.frame, joint) {
            last_link = l;
        }
        link.push(last_link);
        r.len() % 1000 != 0 || progress(r.len() as f64 / n as f64)
    })?;
    let rec = Record {
        r: &r,
        u: &u,
        motor: &motor,
        link: &link,
    };
    analyse(
        spec.kind,
        spec.strategy,
        &spec.gains,
        joint,
        &e,
        &rec,
        target,
    )
}

#[cfg(test)]
mod tests;

/// A measurement asked for by name (the CLI's options, a REST body), before validation.
#[derive(Debug, Clone, PartialEq)]
pub struct Ask<'a> {
    /// The joint, 1 to 3.
    pub joint: usize,
    /// `multisine`, `chirp` or `prbs`.
    pub excitation: &'a str,
    /// Lowest frequency, Hz.
    pub f_min_hz: f64,
    /// Highest frequency, Hz.
    pub f_max_hz: f64,
    /// The travel window, degrees.
    pub amplitude_deg: f64,
    /// The margin target's name.
    pub margins: &'a str,
    /// The loop rate, Hz.
    pub rate_hz: f64,
}

/// Why an [`Ask`] is refused, in a sentence naming the bad value.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AskError {
    /// Not a signal.
    #[error("excitation must be chirp, prbs or multisine, not `{0}`")]
    Excitation(String),
    /// Not a target.
    #[error("margins must be optimal, moderate, soft or softest, not `{0}`")]
    Margins(String),
    /// The joint.
    #[error("joint must be 1, 2 or 3, not {0}")]
    Joint(usize),
    /// The design.
    #[error(transparent)]
    Design(#[from] DesignError),
}

impl Ask<'_> {
    /// The checked design and target.
    pub fn check(&self) -> Result<(Design, Target), AskError> {
        let signal = excite::Signal::parse(self.excitation)
            .ok_or_else(|| AskError::Excitation(trajectories::quote(self.excitation)))?;
        let target = margins::TARGETS
            .into_iter()
            .find(|t| t.name == self.margins)
            .ok_or_else(|| AskError::Margins(trajectories::quote(self.margins)))?;
        if !(1..=3).contains(&self.joint) {
            return Err(AskError::Joint(self.joint));
        }
        let design = Design {
            signal,
            f_min_hz: self.f_min_hz,
            f_max_hz: self.f_max_hz,
            amplitude: self.amplitude_deg.to_radians(),
            rate_limit: crate::rig::limits::JOINT_RATE,
            dt: 1.0 / self.rate_hz,
        };
        Excitation::new(design)?;
        Ok((design, target))
    }
}
