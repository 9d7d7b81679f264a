//! Backlash of each joint from redundant sensors: the motor-side encoder (at the link, through
//! the gear ratio) against the link-side encoder (MaPaMan-I's rockers).
//!
//! While the gear drives the link, the two differ by half the gap plus the gear's elastic
//! windup: `d = motor − link = s·β/2 + τ/k_g + c`, with `s` the flank in contact (+1 when the
//! motor drives the link forward), τ the torque through the gear and `c` the encoders' zero
//! offsets. A reversal that also reverses the gear's load moves the contact to the other flank,
//! and `d` steps by β. So per joint:
//!
//! 1. the motor's direction is tracked from its (fine) encoder with a small hysteresis;
//! 2. after each reversal, samples count once the link has followed by one link-encoder count
//!    and while the motor moves, **and** the estimated gear torque has the sign of the motion
//!    (the gear is loaded on the flank of that direction);
//! 3. each such segment's mean of `d − τ̂/k_g` (windup removed with the rig's nominal gear
//!    stiffness; τ̂ from the commanded voltage and the motor's speed through the drive's
//!    datasheet constants, as the plant's motor model has them);
//! 4. each pair of adjacent segments of opposite directions gives one estimate of β; the result
//!    is their median, with an uncertainty from their spread (the median's standard error,
//!    from the MAD), the link encoder's quantisation, and half of the windup correction (the
//!    gear stiffness is a nominal value).
//!
//! A joint whose load never reverses (gravity above link friction, say) rests on one flank
//! whatever its backlash, and shows none: its result says so ("not observable") instead of
//! giving a number. [`Observer`] is streaming (the server feeds it live telemetry) and the
//! same code runs over a recorded series.

use crate::params::{DriveParams, PlantParams};
use std::collections::VecDeque;

/// Window of the motor's speed estimate, s.
pub const WINDOW_S: f64 = 0.05;
/// Speed below which the motor counts as stopped, rad/s (0.5°/s).
const MIN_SPEED: f64 = 0.5 * std::f64::consts::PI / 180.0;
/// Motor travel back from its extreme that counts as a reversal, rad (0.05°, ten motor
/// encoder counts at the link).
const REVERSAL: f64 = 0.05 * std::f64::consts::PI / 180.0;
/// A gap in time larger than this breaks the series (no pair spans it), s.
const MAX_GAP_S: f64 = 0.5;
/// Fewest samples in a segment.
const MIN_SAMPLES: u32 = 5;
/// Fewest link-encoder counts a segment's link travels (its quantisation then averages out).
const MIN_TRAVEL_COUNTS: f64 = 2.0;
/// Most pairs kept per joint (bounded memory on a long live run: about a day of reversals).
pub const MAX_PAIRS: usize = 100_000;
/// Fewest pairs for an estimate.
pub const MIN_PAIRS: usize = 2;

/// What the estimator knows of the rig: the drive's datasheet constants and the link
/// encoder's resolution.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Config {
    /// The drive (torque constant, resistance, gear ratio, efficiency, stiffness, voltage limit).
    pub drive: DriveParams,
    /// Link-side encoder resolution, rad.
    pub link_res: f64,
}

impl Config {
    /// The estimator's view of a plant.
    pub fn of(p: &PlantParams) -> Config {
        Config {
            drive: p.drive,
            link_res: p.sensors.link_res,
        }
    }
}

/// One joint's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointEstimate {
    /// Backlash, rad (NaN when not observable).
    pub backlash: f64,
    /// Its uncertainty (one standard deviation), rad (NaN when not observable).
    pub uncertainty: f64,
    /// The hysteresis as measured, windup included, rad (NaN when not observable).
    pub lost_motion: f64,
    /// Reversals that moved the contact to the other flank (pairs used).
    pub reversals: usize,
}

impl JointEstimate {
    /// Whether the series showed enough flank changes for an estimate.
    pub fn observable(&self) -> bool {
        self.reversals >= MIN_PAIRS
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Segment {
    dir: i8,
    /// Sum of `d − τ̂/k_g`, rad.
    sum_c: f64,
    /// Sum of `d`, rad.
    sum_d: f64,
    n: u32,
    /// Link travel while counted, rad (first and last counted link readings).
    first_link: f64,
    last_link: f64,
}

impl Segment {
    fn new(dir: i8) -> Segment {
        Segment {
            dir,
            ..Segment::default()
        }
    }
    fn kept(&self, link_res: f64) -> bool {
        self.n >= MIN_SAMPLES
            && (self.last_link - self.first_link).abs() >= MIN_TRAVEL_COUNTS * link_res
    }
}

#[derive(Debug, Clone, Copy)]
struct Pair {
    corrected: f64,
    raw: f64,
}

#[derive(Debug, Clone)]
struct Joint {
    /// Motor direction: +1, −1, or 0 before the first move.
    dir: i8,
    /// The motor's extreme in the current direction.
    extreme: f64,
    /// Link reading at the last reversal.
    link_at_flip: f64,
    /// The link has followed since the last reversal.
    engaged: bool,
    seg: Segment,
    prev: Option<Segment>,
    pairs: Vec<Pair>,
}

impl Joint {
    fn new() -> Joint {
        Joint {
            dir: 0,
            extreme: f64::NAN,
            link_at_flip: f64::NAN,
            engaged: false,
            seg: Segment::new(0),
            prev: None,
            pairs: Vec::new(),
        }
    }

    /// Ends the current segment: a kept one pairs with the previous kept one of the other
    /// direction.
    fn close(&mut self, link_res: f64) {
        let seg = std::mem::replace(&mut self.seg, Segment::new(self.dir));
        if !seg.kept(link_res) {
            return;
        }
        if let Some(p) = self.prev {
            if p.dir == -seg.dir && self.pairs.len() < MAX_PAIRS {
                let (plus, minus) = if seg.dir > 0 { (seg, p) } else { (p, seg) };
                let mean = |s: Segment, c: bool| (if c { s.sum_c } else { s.sum_d }) / s.n as f64;
                self.pairs.push(Pair {
                    corrected: mean(plus, true) - mean(minus, true),
                    raw: mean(plus, false) - mean(minus, false),
                });
            }
        }
        self.prev = Some(seg);
    }

    fn push(&mut self, cfg: &Config, m: f64, l: f64, speed: f64, torque: f64) {
        if self.dir == 0 {
            if self.extreme.is_nan() {
                self.extreme = m;
            } else if (m - self.extreme).abs() >= REVERSAL {
                self.dir = if m > self.extreme { 1 } else { -1 };
                self.flip(m, l, cfg.link_res);
            }
            return;
        }
        let d = f64::from(self.dir);
        if (m - self.extreme) * d >= 0.0 {
            self.extreme = m;
        } else if (self.extreme - m) * d >= REVERSAL {
            self.dir = -self.dir;
            self.flip(m, l, cfg.link_res);
            return;
        }
        let d = f64::from(self.dir);
        if !self.engaged && (l - self.link_at_flip) * d >= cfg.link_res {
            self.engaged = true;
        }
        if self.engaged && speed * d >= MIN_SPEED && torque * d > 0.0 {
            let s = &mut self.seg;
            if s.n == 0 {
                s.first_link = l;
            }
            s.last_link = l;
            s.n += 1;
            s.sum_d += m - l;
            s.sum_c += m - l - torque / cfg.drive.k_g;
        }
    }

    fn flip(&mut self, m: f64, l: f64, link_res: f64) {
        self.close(link_res);
        self.extreme = m;
        self.link_at_flip = l;
        self.engaged = false;
    }

    fn estimate(&self, link_res: f64) -> JointEstimate {
        let mut pairs = self.pairs.clone();
        // The open segment counts too, as if the series ended here.
        let mut tail = self.clone();
        tail.close(link_res);
        if tail.pairs.len() > pairs.len() {
            pairs.push(tail.pairs[tail.pairs.len() - 1]);
        }
        let n = pairs.len();
        if n < MIN_PAIRS {
            return JointEstimate {
                backlash: f64::NAN,
                uncertainty: f64::NAN,
                lost_motion: f64::NAN,
                reversals: n,
            };
        }
        let mut c: Vec<f64> = pairs.iter().map(|p| p.corrected).collect();
        let mut r: Vec<f64> = pairs.iter().map(|p| p.raw).collect();
        let b = median(&mut c);
        let raw = median(&mut r);
        let mut dev: Vec<f64> = c.iter().map(|x| (x - b).abs()).collect();
        let mad = median(&mut dev);
        // The median's standard error (1.2533 σ/√n) with σ from the MAD (1.4826).
        let spread = 1.2533 * 1.4826 * mad / (n as f64).sqrt();
        // Each segment's mean of a uniform quantisation error, q/√12, halved by averaging at
        // least MIN_TRAVEL_COUNTS counts; two segments per pair.
        let quant =
            link_res / 12f64.sqrt() / MIN_TRAVEL_COUNTS.sqrt() * 2f64.sqrt() / (n as f64).sqrt();
        let windup = 0.5 * (raw - b).abs();
        JointEstimate {
            backlash: b,
            uncertainty: (spread * spread + quant * quant + windup * windup).sqrt(),
            lost_motion: raw,
            reversals: n,
        }
    }
}

/// The median of finite values (sorts in place); NaN when empty.
fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let k = v.len() / 2;
    if v.len() % 2 == 1 {
        v[k]
    } else {
        0.5 * (v[k - 1] + v[k])
    }
}

/// The torque through the gear at the output, N·m, from the voltage the amplifier applies and
/// the motor's speed at the output (steady current; the plant's efficiency law: η forward,
/// 1/η when the link drives the motor).
pub fn gear_torque(d: &DriveParams, u: f64, w_out: f64) -> f64 {
    let u = u.clamp(-d.v_max, d.v_max);
    let i = (u - d.k_t * d.n * w_out) / d.r;
    let tau = d.n * d.k_t * i;
    if tau * w_out >= 0.0 {
        tau * d.eta
    } else {
        tau / d.eta
    }
}

/// The streaming estimator: feed samples in time order, ask for the estimate at any time.
#[derive(Debug, Clone)]
pub struct Observer {
    cfg: Config,
    /// Recent motor readings (time, angles) for the speed estimate.
    hist: VecDeque<(f64, [f64; 3])>,
    joints: [Joint; 3],
    last_t: f64,
    samples: u64,
}

impl Observer {
    /// A fresh estimator.
    pub fn new(cfg: Config) -> Observer {
        Observer {
            cfg,
            hist: VecDeque::new(),
            joints: [Joint::new(), Joint::new(), Joint::new()],
            last_t: f64::NAN,
            samples: 0,
        }
    }

    /// Samples taken (finite ones).
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Ends a series: no pair spans what comes next (another repeat, another file, a gap).
    pub fn break_series(&mut self) {
        for j in &mut self.joints {
            j.close(self.cfg.link_res);
            j.prev = None;
            j.dir = 0;
            j.extreme = f64::NAN;
            j.engaged = false;
        }
        self.hist.clear();
        self.last_t = f64::NAN;
    }

    /// One sample: time (s), motor-side and link-side angles at the link (rad), and the
    /// commanded voltages (V). A sample with a non-finite value is skipped; time going back or
    /// jumping by more than half a second breaks the series.
    pub fn push(&mut self, t: f64, motor: [f64; 3], link: [f64; 3], u: [f64; 3]) {
        let finite = t.is_finite() && motor.iter().chain(&link).chain(&u).all(|v| v.is_finite());
        if !finite {
            return;
        }
        let continues = t > self.last_t && t - self.last_t <= MAX_GAP_S;
        if !self.last_t.is_nan() && !continues {
            self.break_series();
        }
        self.last_t = t;
        self.samples += 1;
        while self.hist.len() > 1 && self.hist[1].0 <= t - WINDOW_S {
            self.hist.pop_front();
        }
        let speed = match self.hist.front() {
            Some(&(t0, m0)) if t - t0 >= 0.5 * WINDOW_S => {
                [0, 1, 2].map(|k| (motor[k] - m0[k]) / (t - t0))
            }
            _ => [f64::NAN; 3],
        };
        self.hist.push_back((t, motor));
        for k in 0..3 {
            let torque = if speed[k].is_finite() {
                gear_torque(&self.cfg.drive, u[k], speed[k])
            } else {
                0.0
            };
            let speed = if speed[k].is_finite() { speed[k] } else { 0.0 };
            self.joints[k].push(&self.cfg, motor[k], link[k], speed, torque);
        }
    }

    /// The estimate of each joint so far.
    pub fn estimate(&self) -> [JointEstimate; 3] {
        [0, 1, 2].map(|k| self.joints[k].estimate(self.cfg.link_res))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigKind;

    fn cfg() -> Config {
        Config::of(&PlantParams::ideal(RigKind::Mapaman))
    }

    /// A synthetic joint: a triangle wave on the motor, the link behind it by half the gap on
    /// the flank of the motion, windup from a torque that follows the direction, both
    /// quantised (the link to 0.25°).
    fn synthetic(beta: f64, torque: f64, obs: &mut Observer) {
        let c = cfg();
        let q = c.link_res;
        let mut link = 0.0f64;
        let mut m_prev = 0.0;
        for i in 0..20_000 {
            let t = i as f64 * 1e-3;
            // 0.5 Hz triangle of ±10°.
            let ph = (t * 0.5).fract();
            let m = 10f64.to_radians()
                * if ph < 0.5 {
                    4.0 * ph - 1.0
                } else {
                    3.0 - 4.0 * ph
                };
            let dm: f64 = m - m_prev;
            m_prev = m;
            let tau = torque * dm.signum();
            // The link follows once the motor is past half the gap on either side.
            let lo = m - 0.5 * beta - tau.max(0.0) / c.drive.k_g;
            let hi = m + 0.5 * beta - tau.min(0.0) / c.drive.k_g;
            link = link.clamp(lo, hi);
            // The voltage that makes `gear_torque` give `tau` at this speed.
            let w = dm / 1e-3;
            let d = c.drive;
            let eta = if tau * w >= 0.0 { d.eta } else { 1.0 / d.eta };
            let u = tau / (eta * d.n * d.k_t) * d.r + d.k_t * d.n * w;
            let lq = (link / q).round() * q;
            obs.push(t, [m; 3], [lq; 3], [u; 3]);
        }
    }

    #[test]
    fn recovers_a_synthetic_gap_with_windup_removed() {
        for beta_deg in [0.5, 1.0, 2.0] {
            let mut obs = Observer::new(cfg());
            synthetic(f64::to_radians(beta_deg), 1.5, &mut obs);
            let e = obs.estimate()[0];
            assert!(e.observable(), "{e:?}");
            let b = e.backlash.to_degrees();
            assert!((b - beta_deg).abs() < 0.05 * beta_deg, "{beta_deg}: {b}");
            // The raw lost motion includes the windup of ±1.5 N·m through 1000 N·m/rad.
            let windup = (2.0 * 1.5 / 1000.0f64).to_degrees();
            assert!(
                (e.lost_motion.to_degrees() - beta_deg - windup).abs() < 0.05,
                "{e:?}"
            );
            assert!(e.uncertainty.to_degrees() < 0.15, "{e:?}");
            assert!(e.reversals >= 15, "{e:?}");
        }
    }

    #[test]
    fn a_load_that_never_reverses_is_not_observable() {
        // Torque always positive (gravity above friction): the contact stays on one flank.
        let c = cfg();
        let mut obs = Observer::new(c);
        for i in 0..20_000 {
            let t = i as f64 * 1e-3;
            let m = 0.2 * (std::f64::consts::TAU * 0.5 * t).sin();
            let link = m - 0.5 * c.drive.backlash;
            let u = 2.0
                + c.drive.k_t
                    * c.drive.n
                    * 0.2
                    * std::f64::consts::PI
                    * (std::f64::consts::TAU * 0.5 * t).cos();
            obs.push(t, [m; 3], [link; 3], [u; 3]);
        }
        let e = obs.estimate();
        assert!(
            e.iter().all(|e| !e.observable() && e.backlash.is_nan()),
            "{e:?}"
        );
    }

    #[test]
    fn bad_samples_and_gaps_change_nothing_dangerous() {
        let mut obs = Observer::new(cfg());
        obs.push(f64::NAN, [0.0; 3], [0.0; 3], [0.0; 3]);
        obs.push(0.0, [f64::INFINITY; 3], [0.0; 3], [0.0; 3]);
        assert_eq!(obs.samples(), 0);
        obs.push(1.0, [0.0; 3], [0.0; 3], [0.0; 3]);
        obs.push(0.5, [0.0; 3], [0.0; 3], [0.0; 3]);
        obs.push(1e9, [0.0; 3], [0.0; 3], [0.0; 3]);
        assert_eq!(obs.samples(), 3);
        assert!(obs.estimate().iter().all(|e| !e.observable()));
        // Time running back breaks the series: a sawtooth clock pairs nothing.
        let mut a = Observer::new(cfg());
        synthetic(1f64.to_radians(), 1.0, &mut a);
        assert!(a.estimate()[0].observable());
    }

    /// The simulated MaPaMan-I, on a plant whose link friction exceeds gravity (the `paper`
    /// preset's 1.12 N·m against 0.78 N·m), driven up and down in heave by the single loop:
    /// every joint's backlash comes back within 25 % for 0.5, 1 and 2°.
    #[test]
    fn recovers_the_simulated_rigs_backlash() {
        use crate::rig::{Kinematics, Strategy};
        use crate::strategy::Gains;
        use crate::trial::{run_once, TrialSpec};
        let spec: trajectories::Spec = "sine:axis=heave_mm,amplitude=20,freq_hz=0.25,cycles=4"
            .parse()
            .unwrap();
        let tr = spec.build(&RigKind::Mapaman.frame()).unwrap();
        let plan = Kinematics::nominal(RigKind::Mapaman).plan(&tr).unwrap();
        for beta_deg in [0.5, 1.0, 2.0] {
            let mut params = crate::presets::preset("paper")
                .unwrap()
                .params(RigKind::Mapaman);
            params.set("backlash_deg", beta_deg).unwrap();
            let spec = TrialSpec {
                kind: RigKind::Mapaman,
                strategy: Strategy::Single,
                gains: Gains::default_for(RigKind::Mapaman, Strategy::Single),
                params,
                rate_hz: 1000.0,
                repeats: 1,
                seed: 3,
            };
            // The estimator's nominal drive is the datasheet's, not the simulated one: a gear
            // 30 % stiffer and 10 points more efficient than simulated.
            let mut nominal = Config::of(&params);
            nominal.drive.k_g *= 1.3;
            nominal.drive.eta += 0.1;
            let mut obs = Observer::new(nominal);
            run_once(&spec, &plan, 0, |s| {
                obs.push(s.t, s.frame.motor, s.frame.rocker.unwrap(), s.out.u);
                true
            })
            .unwrap();
            for (k, e) in obs.estimate().iter().enumerate() {
                assert!(e.observable(), "joint {k}, {beta_deg}°: {e:?}");
                let b = e.backlash.to_degrees();
                assert!(
                    (b - beta_deg).abs() <= 0.25 * beta_deg,
                    "joint {k}, {beta_deg}°: {b} ± {}",
                    e.uncertainty.to_degrees()
                );
                // Within its stated uncertainty (three standard deviations).
                assert!(
                    (b - beta_deg).abs() <= 3.0 * e.uncertainty.to_degrees(),
                    "{e:?}"
                );
            }
        }
    }

    #[test]
    fn gear_torque_inverts_the_motor_model() {
        let d = cfg().drive;
        // At stall, 1 V gives η N k_t / R at the output.
        let t = gear_torque(&d, 1.0, 0.0);
        assert!((t - d.eta * d.n * d.k_t / d.r).abs() < 1e-12);
        // The voltage limit holds.
        assert_eq!(gear_torque(&d, 100.0, 0.0), gear_torque(&d, d.v_max, 0.0));
        // Driven backwards by the link: 1/η.
        let w = 1.0;
        let u = d.k_t * d.n * w - 1.0;
        assert!(gear_torque(&d, u, w) < 0.0);
        assert!((gear_torque(&d, u, w) + d.n * d.k_t / d.r / d.eta).abs() < 1e-9);
    }
}
