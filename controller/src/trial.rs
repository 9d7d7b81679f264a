//! Trials on the simulated plant, as fast as the machine allows, with the papers' metrics.
//!
//! A trial is `repeats` runs of one strategy on one trajectory. Each run gets a fresh plant of
//! the same build (same fabrication errors) and its own seed (noise, encoder phases, IMU bias).
//! Before the trajectory's clock starts the rig holds its start pose for [`SETTLE_S`] with the
//! controller running, as a real rig holds position before a run. Metrics per error source and
//! axis are max |e| and RMS e over the trajectory's measure window, then averaged over runs,
//! as the papers report them.

use crate::params::PlantParams;
use crate::plant::{Plant, PlantError, Truth};
use crate::rig::{Plan, RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::strategy::{ControlOutput, Controller, Gains};
use trajectories::Unit;

/// Hold time before each run, s.
pub const SETTLE_S: f64 = 1.0;

/// An error source: where the "measured" pose comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Source {
    /// FK of the link-side encoders (MaPaMan-I rocker + strut).
    Computed,
    /// The end-effector IMU (MaPaMan-I).
    Imu,
    /// The digitiser tablet (3-RRR).
    Tablet,
    /// The simulated plant's true pose.
    Truth,
}

impl Source {
    /// The public name.
    pub fn name(self) -> &'static str {
        match self {
            Source::Computed => "computed",
            Source::Imu => "imu",
            Source::Tablet => "tablet",
            Source::Truth => "truth",
        }
    }
}

/// A metric channel: an axis (or the path error) of a source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Channel {
    /// Public name with unit (`roll_deg`, `path_mm`).
    pub name: &'static str,
    /// Edge unit.
    pub unit: Unit,
}

const fn ch(name: &'static str, unit: Unit) -> Channel {
    Channel { name, unit }
}

/// The error sources of a rig and their channels, in report order.
pub fn sources(kind: RigKind) -> &'static [(Source, &'static [Channel])] {
    const RP: [Channel; 3] = [
        ch("roll_deg", Unit::Deg),
        ch("pitch_deg", Unit::Deg),
        ch("heave_mm", Unit::Mm),
    ];
    const XY: [Channel; 4] = [
        ch("x_mm", Unit::Mm),
        ch("y_mm", Unit::Mm),
        ch("alpha_deg", Unit::Deg),
        ch("path_mm", Unit::Mm),
    ];
    const TAB: [Channel; 3] = [
        ch("x_mm", Unit::Mm),
        ch("y_mm", Unit::Mm),
        ch("path_mm", Unit::Mm),
    ];
    const IMU: [Channel; 2] = [ch("roll_deg", Unit::Deg), ch("pitch_deg", Unit::Deg)];
    const MAPAMAN: [(Source, &[Channel]); 3] = [
        (Source::Computed, &RP),
        (Source::Imu, &IMU),
        (Source::Truth, &RP),
    ];
    const RRR3: [(Source, &[Channel]); 2] = [(Source::Tablet, &TAB), (Source::Truth, &XY)];
    match kind {
        RigKind::Mapaman => &MAPAMAN,
        RigKind::Rrr3 => &RRR3,
    }
}

/// Max and RMS of an error, SI.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Stat {
    /// max |e|.
    pub max: f64,
    /// √(mean e²).
    pub rms: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Acc {
    sum_sq: f64,
    max: f64,
    n: u64,
}

impl Acc {
    #[inline]
    fn add(&mut self, e: f64) {
        self.sum_sq += e * e;
        self.max = self.max.max(e.abs());
        self.n += 1;
    }
    fn stat(&self) -> Stat {
        Stat {
            max: self.max,
            rms: if self.n > 0 {
                (self.sum_sq / self.n as f64).sqrt()
            } else {
                0.0
            },
        }
    }
}

/// Accumulates the metrics of one run, tick by tick. Fixed size, `Copy`, no allocation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MetricsAcc {
    kind: RigKind,
    acc: [[Acc; 4]; 3],
    imu_seq: u64,
    tablet_seq: u64,
}

impl MetricsAcc {
    /// An empty accumulator.
    pub fn new(kind: RigKind) -> Self {
        MetricsAcc {
            kind,
            acc: [[Acc::default(); 4]; 3],
            imu_seq: 0,
            tablet_seq: 0,
        }
    }

    /// Adds one tick: desired pose now, the sensors, the controller's output, the truth.
    /// `desired_at` gives the desired pose at an earlier time (for delayed sensor samples).
    pub fn add(
        &mut self,
        x_d: [f64; 3],
        frame: &SensorFrame,
        out: &ControlOutput,
        truth: Option<&Truth>,
        desired_at: impl Fn(f64) -> [f64; 3],
    ) {
        match self.kind {
            RigKind::Mapaman => {
                if let Some(x) = out.x_fb {
                    for k in 0..3 {
                        self.acc[0][k].add(x_d[k] - x[k]);
                    }
                }
                if let Some(imu) = frame.imu {
                    if imu.seq != self.imu_seq {
                        self.imu_seq = imu.seq;
                        let d = desired_at(imu.t);
                        for k in 0..2 {
                            self.acc[1][k].add(d[k] - imu.value[k]);
                        }
                    }
                }
                if let Some(t) = truth {
                    for k in 0..3 {
                        self.acc[2][k].add(x_d[k] - t.pose[k]);
                    }
                }
            }
            RigKind::Rrr3 => {
                if let Some(tab) = frame.tablet {
                    if tab.seq != self.tablet_seq {
                        self.tablet_seq = tab.seq;
                        let d = desired_at(tab.t);
                        let (ex, ey) = (d[0] - tab.value[0], d[1] - tab.value[1]);
                        self.acc[0][0].add(ex);
                        self.acc[0][1].add(ey);
                        self.acc[0][2].add(ex.hypot(ey));
                    }
                }
                if let Some(t) = truth {
                    let e = [0, 1, 2].map(|k| x_d[k] - t.pose[k]);
                    for k in 0..3 {
                        self.acc[1][k].add(e[k]);
                    }
                    self.acc[1][3].add(e[0].hypot(e[1]));
                }
            }
        }
    }

    /// The run's metrics.
    pub fn finish(&self) -> Metrics {
        let mut m = Metrics::default();
        for (si, (src, chans)) in sources(self.kind).iter().enumerate() {
            let stats = chans
                .iter()
                .enumerate()
                .filter(|_| self.acc[si].iter().any(|a| a.n > 0))
                .map(|(k, c)| (*c, self.acc[si][k].stat()))
                .collect::<Vec<_>>();
            if !stats.is_empty() {
                m.sources.push((*src, stats));
            }
        }
        m
    }
}

/// Metrics of a run or of a trial (averaged over its runs). SI units.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Metrics {
    /// Per source, per channel.
    pub sources: Vec<(Source, Vec<(Channel, Stat)>)>,
}

impl Metrics {
    /// The stat of a source's channel.
    pub fn get(&self, src: Source, channel: &str) -> Option<Stat> {
        self.sources
            .iter()
            .find(|(s, _)| *s == src)
            .and_then(|(_, c)| c.iter().find(|(c, _)| c.name == channel))
            .map(|(_, s)| *s)
    }

    /// The mean of several runs' metrics (each max and RMS averaged, as the papers do).
    pub fn mean(runs: &[Metrics]) -> Metrics {
        let Some(first) = runs.first() else {
            return Metrics::default();
        };
        let mut out = first.clone();
        let n = runs.len() as f64;
        for (si, (_, chans)) in out.sources.iter_mut().enumerate() {
            for (ci, (_, stat)) in chans.iter_mut().enumerate() {
                let (mut mx, mut rms) = (0.0, 0.0);
                for r in runs {
                    let s = r.sources[si].1[ci].1;
                    mx += s.max;
                    rms += s.rms;
                }
                *stat = Stat {
                    max: mx / n,
                    rms: rms / n,
                };
            }
        }
        out
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct TrialSpec {
    /// The rig.
    pub kind: RigKind,
    /// The strategy.
    pub strategy: Strategy,
    /// Its gains.
    pub gains: Gains,
    /// The plant's parameters.
    pub params: PlantParams,
    /// Control rate, Hz.
    pub rate_hz: f64,
    /// Runs.
    pub repeats: u32,
    /// Base seed; run k uses [`run_seed`]`(seed, k)`.
    pub seed: u64,
}

/// One recorded tick of a run (for sample series and plots). SI units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Trajectory time, s.
    pub t: f64,
    /// Desired pose.
    pub x_d: [f64; 3],
    /// The sensors.
    pub frame: SensorFrame,
    /// The controller's output.
    pub out: ControlOutput,
    /// The plant's truth.
    pub truth: Truth,
}

/// Result of a trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialResult {
    /// Averaged metrics.
    pub metrics: Metrics,
    /// Each run's metrics.
    pub runs: Vec<Metrics>,
    /// Simulated time over all runs (settling excluded), s.
    pub simulated_s: f64,
    /// Wall-clock time, s.
    pub wall_s: f64,
}

/// Why a trial stopped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrialError {
    /// The plant could not go on.
    #[error("run {run}: {source} (at t = {t_s:.3} s)")]
    Plant {
        /// 0-based run.
        run: u32,
        /// Trajectory time, s.
        t_s: f64,
        /// Why.
        source: PlantError,
    },
    /// The controller's kinematics failed.
    #[error("run {run}: the controller's kinematics failed at t = {t_s:.3} s: {source}")]
    Control {
        /// 0-based run.
        run: u32,
        /// Trajectory time, s.
        t_s: f64,
        /// Why.
        source: crate::KinError,
    },
    /// Cancelled by the caller.
    #[error("cancelled")]
    Cancelled,
    /// The caller could not keep a finished run (its store failed): its error's sentence, so
    /// that the trial's error stays `Clone` whatever the caller's is.
    #[error("{0}")]
    Store(String),
}

/// The seed of run `k` of a trial seeded `seed` (SplitMix64 of the pair, so runs are
/// independent and the same pair always gives the same run).
pub fn run_seed(seed: u64, k: u32) -> u64 {
    let mut z = seed.wrapping_add(0x9e37_79b9_7f4a_7c15u64.wrapping_mul(u64::from(k) + 1));
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Runs one run of a trial; `each` sees every tick inside the trajectory (return `false` to
/// cancel).
pub fn run_once(
    spec: &TrialSpec,
    plan: &Plan,
    run: u32,
    mut each: impl FnMut(&Sample) -> bool,
) -> Result<Metrics, TrialError> {
    let seed = run_seed(spec.seed, run);
    let mut plant = Plant::new(spec.kind, spec.params, seed, spec.rate_hz).map_err(|source| {
        TrialError::Plant {
            run,
            t_s: 0.0,
            source,
        }
    })?;
    let mut ctl = Controller::new(
        spec.kind,
        spec.strategy,
        spec.gains,
        spec.rate_hz,
        spec.params.drive.v_max,
    );
    let mut acc = MetricsAcc::new(spec.kind);
    let dt = 1.0 / spec.rate_hz;
    let settle = (SETTLE_S * spec.rate_hz).round() as u64;
    let traj = &plan.traj;
    let ticks = (traj.duration() * spec.rate_hz).round() as u64 + 1;
    for k in 0..settle + ticks {
        let t = (k as f64 - settle as f64) * dt;
        let (x_d, theta_d) = plan.setpoint(t.max(0.0));
        let mut frame = plant.sense();
        // The controller and the sensors' time stamps run on trajectory time.
        frame.t = t;
        if let Some(i) = frame.imu.as_mut() {
            i.t -= SETTLE_S;
        }
        if let Some(i) = frame.tablet.as_mut() {
            i.t -= SETTLE_S;
        }
        let out = ctl
            .tick(x_d, theta_d, &frame)
            .map_err(|source| TrialError::Control {
                run,
                t_s: t,
                source,
            })?;
        if k >= settle {
            let truth = plant.truth();
            if traj.in_measure(t) {
                acc.add(x_d, &frame, &out, Some(&truth), |ts| traj.at(ts));
            }
            let sample = Sample {
                t,
                x_d,
                frame,
                out,
                truth,
            };
            if !each(&sample) {
                return Err(TrialError::Cancelled);
            }
        }
        plant.step(out.u).map_err(|source| TrialError::Plant {
            run,
            t_s: t,
            source,
        })?;
    }
    Ok(acc.finish())
}

/// Runs a whole trial on up to `workers` threads (runs are independent: each has its own seed,
/// so the result does not depend on the number of workers); `progress(done_runs, total)` is
/// called after each run, from the calling thread.
pub fn run_trial(
    spec: &TrialSpec,
    plan: &Plan,
    workers: usize,
    mut progress: impl FnMut(u32, u32),
) -> Result<TrialResult, TrialError> {
    let total = spec.repeats;
    let mut done = 0;
    run_trial_recorded(
        spec,
        plan,
        workers,
        |_| (),
        |_, _| true,
        |_, _, ()| {
            done += 1;
            progress(done, total);
            Ok::<(), std::convert::Infallible>(())
        },
    )
}

/// [`run_trial`], with a recorder per run: `make(run)` creates it, `each(&mut recorder, sample)`
/// sees every tick of that run (return false to cancel the trial), and `finished(run, metrics,
/// recorder)` takes each run as it finishes, on the calling thread, in the order runs finish
/// (not necessarily run order): the caller can store it and let it go, so a long trial holds
/// at most one recorder per worker. An error from `finished` stops the trial (runs in flight
/// are cancelled) and is returned as [`TrialError::Store`].
pub fn run_trial_recorded<R: Send, E: std::fmt::Display>(
    spec: &TrialSpec,
    plan: &Plan,
    workers: usize,
    make: impl Fn(u32) -> R + Sync,
    each: impl Fn(&mut R, &Sample) -> bool + Sync,
    mut finished: impl FnMut(u32, &Metrics, R) -> Result<(), E>,
) -> Result<TrialResult, TrialError> {
    let t0 = std::time::Instant::now();
    let total = spec.repeats;
    let workers = workers.clamp(1, total.max(1) as usize);
    let next = std::sync::atomic::AtomicU32::new(0);
    let stop = std::sync::atomic::AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel();
    let mut slots: Vec<Option<Metrics>> = (0..total).map(|_| None).collect();
    std::thread::scope(|scope| {
        for _ in 0..workers {
            let tx = tx.clone();
            let (next, make, each, stop) = (&next, &make, &each, &stop);
            scope.spawn(move || loop {
                let r = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if r >= total {
                    break;
                }
                let mut rec = make(r);
                let res = run_once(spec, plan, r, |s| {
                    !stop.load(std::sync::atomic::Ordering::Relaxed) && each(&mut rec, s)
                })
                .map(|m| (m, rec));
                let failed = res.is_err();
                if tx.send((r, res)).is_err() || failed {
                    // Stop handing out runs after a failure.
                    next.store(total, std::sync::atomic::Ordering::Relaxed);
                    break;
                }
            });
        }
        drop(tx);
        let mut first_err = None;
        for (r, res) in rx {
            match res {
                Ok((m, rec)) if first_err.is_none() => {
                    if let Err(e) = finished(r, &m, rec) {
                        first_err = Some(TrialError::Store(e.to_string()));
                        next.store(total, std::sync::atomic::Ordering::Relaxed);
                        stop.store(true, std::sync::atomic::Ordering::Relaxed);
                    }
                    slots[r as usize] = Some(m);
                }
                Ok(_) => {}
                Err(e) => {
                    first_err.get_or_insert(e);
                }
            }
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(()),
        }
    })?;
    let runs: Vec<Metrics> = slots.into_iter().flatten().collect();
    Ok(TrialResult {
        metrics: Metrics::mean(&runs),
        runs,
        simulated_s: plan.traj.duration() * f64::from(spec.repeats),
        wall_s: t0.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::Kinematics;

    fn plan(kind: RigKind, spec: &str) -> Plan {
        let s: trajectories::Spec = spec.parse().unwrap();
        let tr = s.build(&kind.frame()).unwrap();
        Kinematics::nominal(kind).plan(&tr).unwrap()
    }

    fn spec(kind: RigKind, strategy: Strategy, seed: u64) -> TrialSpec {
        TrialSpec {
            kind,
            strategy,
            gains: Gains::default_for(kind, strategy),
            params: PlantParams::for_rig(kind),
            rate_hz: 1000.0,
            repeats: 2,
            seed,
        }
    }

    #[test]
    fn same_seed_gives_bit_identical_runs() {
        let p = plan(
            RigKind::Mapaman,
            "sine:axis=roll_deg,amplitude=8,freq_hz=0.5,cycles=2",
        );
        let s = spec(RigKind::Mapaman, Strategy::DoubleDual, 42);
        let record = |s: &TrialSpec| {
            let mut v = Vec::new();
            let m = run_once(s, &p, 0, |x| {
                v.push(*x);
                true
            })
            .unwrap();
            (m, v)
        };
        let (m1, v1) = record(&s);
        let (m2, v2) = record(&s);
        assert_eq!(m1, m2);
        assert!(v1 == v2, "sample streams differ");
        let (m3, _) = record(&spec(RigKind::Mapaman, Strategy::DoubleDual, 43));
        assert_ne!(m1, m3);
    }

    #[test]
    fn repeats_differ_and_average() {
        let p = plan(RigKind::Rrr3, "circle:radius_mm=40,speed_mm_s=42");
        let s = spec(RigKind::Rrr3, Strategy::Dual, 1);
        let r = run_trial(&s, &p, 2, |_, _| {}).unwrap();
        let r1 = run_trial(&s, &p, 1, |_, _| {}).unwrap();
        assert_eq!(r.runs, r1.runs, "the result does not depend on the workers");
        assert_eq!(r.runs.len(), 2);
        assert_ne!(r.runs[0], r.runs[1]);
        let a = r.runs[0].get(Source::Tablet, "path_mm").unwrap().rms;
        let b = r.runs[1].get(Source::Tablet, "path_mm").unwrap().rms;
        let m = r.metrics.get(Source::Tablet, "path_mm").unwrap().rms;
        assert!((m - (a + b) / 2.0).abs() < 1e-15);
    }

    #[test]
    fn cancelling_stops_a_run() {
        let p = plan(RigKind::Rrr3, "circle:radius_mm=40,speed_mm_s=42");
        let s = spec(RigKind::Rrr3, Strategy::Single, 1);
        let mut n = 0;
        let r = run_once(&s, &p, 0, |_| {
            n += 1;
            n < 100
        });
        assert_eq!(r, Err(TrialError::Cancelled));
    }

    /// The inner PD loop on one joint, with backlash, friction, payload coupling and
    /// saturation off, against the analytic step response of the continuous second-order
    /// loop: J θ̈ = k_V (K_p (r − θ) − K_d θ̇) − B θ̇, with k_V = N k_t / R and
    /// B = N² (k_t k_e / R + b_m) + b_l.
    #[test]
    fn inner_pd_matches_the_analytic_second_order_step_response() {
        let kind = RigKind::Rrr3;
        let mut p = PlantParams::for_rig(kind);
        p.drive.backlash = 0.0;
        p.drive.tau_cm = 0.0;
        p.drive.eta = 1.0;
        p.drive.k_g = 20_000.0;
        p.drive.v_max = 1e6;
        p.link.tau_cl = 0.0;
        p.link.m_p = 0.0;
        p.link.i_yy = 0.0;
        p.link.m_passive = 0.0;
        p.sensors.motor_counts = 1e9;
        p.mech.tol = 0.0;
        let rate = 10_000.0;
        p.physics_hz = 100_000.0;
        let mut g = Gains::default_for(kind, Strategy::Single);
        g.deriv_cutoff_hz = 400.0;
        let mut plant = Plant::new(kind, p, 1, rate).unwrap();
        let mut ctl = Controller::new(kind, Strategy::Single, g, rate, p.drive.v_max);
        let home = plant.truth().link;
        let step = 0.02;
        let target = [home[0] + step, home[1], home[2]];
        let d = p.drive;
        let j = d.n * d.n * d.j_m + p.link.j_l;
        let k_v = d.n * d.k_t / d.r;
        let b = d.n * d.n * (d.k_t * d.k_t / d.r + d.b_m) + p.link.b_l;
        let wn = (g.kp * k_v / j).sqrt();
        let zeta = (b + g.kd * k_v) / (2.0 * j * wn);
        // Step response of ω_n² / (s² + 2ζω_n s + ω_n²) with a zero-rate start.
        let analytic = |t: f64| -> f64 {
            if zeta < 1.0 {
                let wd = wn * (1.0 - zeta * zeta).sqrt();
                1.0 - (-zeta * wn * t).exp() * ((wd * t).cos() + zeta * wn / wd * (wd * t).sin())
            } else if zeta > 1.0 {
                let r = (zeta * zeta - 1.0).sqrt();
                let (s1, s2) = (-wn * (zeta - r), -wn * (zeta + r));
                1.0 + (s2 * (s1 * t).exp() - s1 * (s2 * t).exp()) / (s1 - s2)
            } else {
                1.0 - (1.0 + wn * t) * (-wn * t).exp()
            }
        };
        let mut worst: f64 = 0.0;
        for k in 0..(0.3 * rate) as usize {
            let t = k as f64 / rate;
            let frame = plant.sense();
            let out = ctl.tick([0.0; 3], target, &frame).unwrap();
            let got = (plant.truth().link[0] - home[0]) / step;
            worst = worst.max((got - analytic(t)).abs());
            plant.step(out.u).unwrap();
        }
        // Sampling, the derivative's filter, the 0.11 ms electrical pole and the stiff gear
        // make it a touch slower than the ideal loop (0.2 % of the step as measured); 1 %
        // covers them, while a wrong drive constant (η, N, k_t) is off by far more.
        assert!(
            worst < 0.01,
            "worst deviation {worst:.4} of the step (ζ = {zeta:.2})"
        );
        assert!((0.5..3.0).contains(&zeta));
    }
}
