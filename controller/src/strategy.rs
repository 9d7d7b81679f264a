//! The papers' control strategies, each a composition of small loops (pure algorithms, no I/O).
//!
//! - [`InnerPd`]: V = K_p e_m + K_d ė_m on the motor encoders (MaPaMan-I eq. 1, 3-RRR eq. 7).
//! - [`JointPd`]: θ_c = θ_ref + K_po e_r + K_do ė_r on the rocker encoders (MaPaMan-I eqs. 2, 5).
//! - [`Integral`]: a clamped integral K_i ∫e dt (MaPaMan-I eq. 4's I part; 3-RRR eq. 6).
//!
//! [`Controller::tick`] composes them per strategy. Integrators store the accumulated
//! *correction* (∫K_i e dt), not ∫e dt: a gain change alters only what accumulates from then on,
//! never the correction already applied, so changing K_i on a running rig causes no step.
//! Derivatives are backward differences, low-passed (first order) at `deriv_cutoff_hz`.

use crate::mapaman::{Geometry, IkMemo};
use crate::rig::{Kinematics, RigKind, Strategy};
use crate::sensors::SensorFrame;
use crate::KinError;

/// Gains of one strategy. Units: K_p V/rad, K_d V·s/rad (inner); K_po, K_p1 dimensionless;
/// K_do s; K_i 1/s.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Gains {
    /// Inner PD proportional gain, V/rad at the link.
    pub kp: f64,
    /// Inner PD derivative gain, V·s/rad.
    pub kd: f64,
    /// Outer joint-loop proportional gain on the rocker error (MaPaMan dual: K_po; double-dual:
    /// K_p2), dimensionless.
    pub kpo: f64,
    /// Outer joint-loop derivative gain, s.
    pub kdo: f64,
    /// Task-space proportional gains (roll, pitch, heave), dimensionless (double-dual K_p1).
    pub kp_task: [f64; 3],
    /// Integral gains, 1/s: task-space per axis (double-dual K_i), or per joint (3-RRR dual,
    /// the same on all three).
    pub ki: [f64; 3],
    /// Clamp on each integral correction: rad for angles, m for heave.
    pub i_limit: [f64; 3],
    /// Cut-off of the derivative low-pass filters, Hz.
    pub deriv_cutoff_hz: f64,
}

/// The inner loop of every strategy (MODELS.md §4.2: ω_n ≈ 60 rad/s, ζ ≈ 1 with back-EMF).
const INNER_KP: f64 = 70.0;
const INNER_KD: f64 = 0.10;

/// The least inner stiffness a real rig takes, as a share of the default inner K_p: below it
/// the joints hang limp (every loop acts through the inner PD).
pub const LIMP_SHARE: f64 = 0.25;

impl Gains {
    /// Whether these gains leave the joints limp: an inner K_p below [`LIMP_SHARE`] of the
    /// default (all-zero gains among them), or not a number.
    pub fn limp(&self) -> bool {
        self.kp.is_nan() || self.kp < LIMP_SHARE * INNER_KP
    }

    /// Defaults, tuned once on the simulated rigs (see ARCHITECTURE.md, "Gains").
    pub fn default_for(kind: RigKind, s: Strategy) -> Gains {
        let zero = Gains {
            kp: INNER_KP,
            kd: INNER_KD,
            kpo: 0.0,
            kdo: 0.0,
            kp_task: [0.0; 3],
            ki: [0.0; 3],
            i_limit: [0.0; 3],
            deriv_cutoff_hz: 200.0,
        };
        let deg = std::f64::consts::PI / 180.0;
        // The paper keeps K_do = 2 √K_po in per-sample units; at its 1 kHz loop that is
        // 2 √K_po milliseconds here.
        let kdo = |kpo: f64| 2.0 * f64::sqrt(kpo) * 1e-3;
        match (kind, s) {
            (_, Strategy::Single) => zero,
            (RigKind::Mapaman, Strategy::Dual) => Gains {
                kpo: 0.5,
                kdo: kdo(0.5),
                ..zero
            },
            // The paper's per-axis ratios (MaPaMan-I: K_p1 10:10:1, K_i 10:2:2 for roll, pitch,
            // heave). Each axis's gain maps that axis's error to its own correction (K_p
            // dimensionless, K_i in 1/s), so the ratios are unit-free and carry over; scaled to
            // the first release's roll gains (K_p1 0.2, K_i 10/s).
            (RigKind::Mapaman, Strategy::DoubleDual) => Gains {
                kpo: 0.5,
                kdo: kdo(0.5),
                kp_task: [0.2, 0.2, 0.02],
                ki: [10.0, 2.0, 2.0],
                i_limit: [5.0 * deg, 5.0 * deg, 0.01],
                ..zero
            },
            (RigKind::Rrr3, _) => Gains {
                ki: [10.0; 3],
                i_limit: [5.0 * deg; 3],
                ..zero
            },
        }
    }
}

/// Gains of every strategy of a rig, indexed by [`Strategy`] (`set[Strategy::Dual]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GainSet {
    single: Gains,
    dual: Gains,
    double_dual: Gains,
}

impl GainSet {
    /// The defaults of every strategy of `kind` ([`Gains::default_for`]).
    pub fn defaults(kind: RigKind) -> GainSet {
        GainSet {
            single: Gains::default_for(kind, Strategy::Single),
            dual: Gains::default_for(kind, Strategy::Dual),
            double_dual: Gains::default_for(kind, Strategy::DoubleDual),
        }
    }
}

impl std::ops::Index<Strategy> for GainSet {
    type Output = Gains;
    fn index(&self, s: Strategy) -> &Gains {
        match s {
            Strategy::Single => &self.single,
            Strategy::Dual => &self.dual,
            Strategy::DoubleDual => &self.double_dual,
        }
    }
}

impl std::ops::IndexMut<Strategy> for GainSet {
    fn index_mut(&mut self, s: Strategy) -> &mut Gains {
        match s {
            Strategy::Single => &mut self.single,
            Strategy::Dual => &mut self.dual,
            Strategy::DoubleDual => &mut self.double_dual,
        }
    }
}

/// One overridable gain, addressed as `strategy.name`.
pub struct GainDef {
    /// Gain name (`kp`, `kd`, `kpo`, `kdo`, `kp_roll`, `ki_heave`, ...).
    pub name: &'static str,
    /// Unit as text.
    pub unit: &'static str,
    /// What it is.
    pub doc: &'static str,
    /// Smallest accepted value.
    pub min: f64,
    /// Largest accepted value.
    pub max: f64,
    /// The field.
    pub field: fn(&mut Gains) -> &mut f64,
}

const KP: GainDef = GainDef {
    name: "kp",
    unit: "V/rad",
    doc: "inner PD proportional gain on the motor encoders",
    min: 0.0,
    max: 1000.0,
    field: |g| &mut g.kp,
};
const KD: GainDef = GainDef {
    name: "kd",
    unit: "V·s/rad",
    doc: "inner PD derivative gain",
    min: 0.0,
    max: 10.0,
    field: |g| &mut g.kd,
};
const KPO: GainDef = GainDef {
    name: "kpo",
    unit: "1",
    doc: "outer loop proportional gain on the rocker error",
    min: 0.0,
    max: 5.0,
    field: |g| &mut g.kpo,
};
const KDO: GainDef = GainDef {
    name: "kdo",
    unit: "s",
    doc: "outer loop derivative gain on the rocker error",
    min: 0.0,
    max: 0.1,
    field: |g| &mut g.kdo,
};
const CUTOFF: GainDef = GainDef {
    name: "deriv_cutoff_hz",
    unit: "Hz",
    doc: "derivative low-pass cut-off (below the Nyquist rate of the 1 kHz loop)",
    min: 1.0,
    max: 400.0,
    field: |g| &mut g.deriv_cutoff_hz,
};

const SINGLE: &[GainDef] = &[KP, KD, CUTOFF];
const MAPAMAN_DUAL: &[GainDef] = &[KP, KD, KPO, KDO, CUTOFF];
const MAPAMAN_DOUBLE: &[GainDef] = &[
    KP,
    KD,
    GainDef {
        name: "kp2",
        doc: "outer joint loop proportional gain on the rocker error (K_p2)",
        ..KPO
    },
    KDO,
    GainDef {
        name: "kp_roll",
        unit: "1",
        doc: "task-space proportional gain, roll",
        min: 0.0,
        max: 5.0,
        field: |g| &mut g.kp_task[0],
    },
    GainDef {
        name: "kp_pitch",
        unit: "1",
        doc: "task-space proportional gain, pitch",
        min: 0.0,
        max: 5.0,
        field: |g| &mut g.kp_task[1],
    },
    GainDef {
        name: "kp_heave",
        unit: "1",
        doc: "task-space proportional gain, heave",
        min: 0.0,
        max: 5.0,
        field: |g| &mut g.kp_task[2],
    },
    GainDef {
        name: "ki_roll",
        unit: "1/s",
        doc: "task-space integral gain, roll",
        min: 0.0,
        max: 200.0,
        field: |g| &mut g.ki[0],
    },
    GainDef {
        name: "ki_pitch",
        unit: "1/s",
        doc: "task-space integral gain, pitch",
        min: 0.0,
        max: 200.0,
        field: |g| &mut g.ki[1],
    },
    GainDef {
        name: "ki_heave",
        unit: "1/s",
        doc: "task-space integral gain, heave",
        min: 0.0,
        max: 200.0,
        field: |g| &mut g.ki[2],
    },
    CUTOFF,
];
const RRR3_DUAL: &[GainDef] = &[
    KP,
    KD,
    GainDef {
        name: "ki",
        unit: "1/s",
        doc: "integral gain of the outer loop on the joint error from the tablet (all joints)",
        min: 0.0,
        max: 200.0,
        field: |g| &mut g.ki[0],
    },
    CUTOFF,
];

/// The gains a strategy of a rig has, in display order.
pub fn gain_defs(kind: RigKind, s: Strategy) -> &'static [GainDef] {
    match (kind, s) {
        (_, Strategy::Single) => SINGLE,
        (RigKind::Mapaman, Strategy::Dual) => MAPAMAN_DUAL,
        (RigKind::Mapaman, Strategy::DoubleDual) => MAPAMAN_DOUBLE,
        (RigKind::Rrr3, _) => RRR3_DUAL,
    }
}

impl Gains {
    /// Reads a gain by name.
    pub fn get(&self, kind: RigKind, s: Strategy, name: &str) -> Option<f64> {
        let mut g = *self;
        gain_defs(kind, s)
            .iter()
            .find(|d| d.name == name)
            .map(|d| *(d.field)(&mut g))
    }

    /// Sets a gain by name with its range check; nothing changes on error.
    pub fn set(
        &mut self,
        kind: RigKind,
        s: Strategy,
        name: &str,
        v: f64,
    ) -> Result<(), crate::spec::SpecError> {
        let d = gain_defs(kind, s)
            .iter()
            .find(|d| d.name == name)
            .ok_or_else(|| crate::spec::SpecError::UnknownGain {
                strategy: s.name(),
                name: name.into(),
            })?;
        crate::params::check_range(name, v, d.min, d.max, d.unit)?;
        *(d.field)(self) = v;
        if kind == RigKind::Rrr3 && name == "ki" {
            self.ki = [v; 3];
        }
        Ok(())
    }
}

/// A backward difference, first-order low-passed.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Derivative {
    prev: f64,
    filtered: f64,
    primed: bool,
}

impl Derivative {
    /// The filtered rate of `e`; the first call returns 0 (no derivative kick).
    pub fn update(&mut self, e: f64, dt: f64, alpha: f64) -> f64 {
        if self.primed {
            let raw = (e - self.prev) / dt;
            self.filtered += alpha * (raw - self.filtered);
        } else {
            self.primed = true;
        }
        self.prev = e;
        self.filtered
    }

    /// Forgets the history (next update starts anew).
    pub fn reset(&mut self) {
        *self = Derivative::default();
    }

    /// Moves the remembered value by `delta`, so a deliberate jump of the input by `delta`
    /// (a bumpless transfer) reads as no rate at all.
    pub fn shift(&mut self, delta: f64) {
        self.prev += delta;
    }
}

/// V = K_p e + K_d ė on the motor encoders, saturated at ±V_max.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct InnerPd {
    d: [Derivative; 3],
}

impl InnerPd {
    /// Motor voltages for motor-position errors `e` (rad at the link).
    pub fn update(&mut self, e: [f64; 3], g: &Gains, dt: f64, alpha: f64, v_max: f64) -> [f64; 3] {
        let mut u = [0.0; 3];
        for k in 0..3 {
            let de = self.d[k].update(e[k], dt, alpha);
            u[k] = (g.kp * e[k] + g.kd * de).clamp(-v_max, v_max);
        }
        u
    }
}

/// θ_c = θ_ref + K_po e_r + K_do ė_r.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointPd {
    d: [Derivative; 3],
}

impl JointPd {
    /// The correction K_po e + K_do ė for joint errors `e`.
    pub fn update(&mut self, e: [f64; 3], kp: f64, kd: f64, dt: f64, alpha: f64) -> [f64; 3] {
        [0, 1, 2].map(|k| kp * e[k] + kd * self.d[k].update(e[k], dt, alpha))
    }

    /// Forgets the derivative history.
    pub fn reset(&mut self) {
        self.d = [Derivative::default(); 3];
    }

    /// Shifts the remembered errors (see [`Derivative::shift`]).
    pub fn shift(&mut self, delta: [f64; 3]) {
        for k in 0..3 {
            self.d[k].shift(delta[k]);
        }
    }
}

/// A clamped integral of K_i e, per axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Integral {
    /// The accumulated correction.
    pub acc: [f64; 3],
}

impl Integral {
    /// Accumulates K_i e dt, clamped at ±limit, and returns the correction.
    pub fn update(&mut self, e: [f64; 3], ki: [f64; 3], limit: [f64; 3], dt: f64) -> [f64; 3] {
        for k in 0..3 {
            self.acc[k] = (self.acc[k] + ki[k] * e[k] * dt).clamp(-limit[k], limit[k]);
        }
        self.acc
    }
}

/// What the controller computed in one tick (for telemetry and metrics). SI units.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ControlOutput {
    /// Motor voltages, V.
    pub u: [f64; 3],
    /// Desired joint angles θ_d = IK(X_d), rad.
    pub theta_d: [f64; 3],
    /// Command to the inner loop (θ_c, θ_r), rad.
    pub theta_cmd: [f64; 3],
    /// Pose from the link-side sensors: FK(rocker, strut) on MaPaMan-I; (x̂, ŷ, 0) from the
    /// tablet on the 3-RRR (None before its first sample).
    pub x_fb: Option<[f64; 3]>,
}

/// Coefficient of a first-order low-pass at `hz` sampled every `dt`.
fn lowpass_alpha(hz: f64, dt: f64) -> f64 {
    1.0 - (-2.0 * std::f64::consts::PI * hz * dt).exp()
}

/// Depth of the desired-joint history, ticks (for matching delayed tablet samples).
const HISTORY: usize = 128;

/// The controller: nominal kinematics, the active strategy, its loops' states.
#[derive(Debug, Clone)]
pub struct Controller {
    kin: Kinematics,
    strategy: Strategy,
    gains: Gains,
    dt: f64,
    /// Derivative filter coefficient for the gains' cut-off.
    alpha: f64,
    v_max: f64,
    inner: InnerPd,
    outer: JointPd,
    task_i: Integral,
    joint_i: Integral,
    /// Held joint error from the latest tablet sample (3-RRR dual).
    e_tablet: [f64; 3],
    tablet_seq: u64,
    history: [(f64, [f64; 3]); HISTORY],
    head: usize,
    /// The previous tick's command to the inner loop (None before the first tick).
    last_cmd: Option<[f64; 3]>,
    /// A bumpless transfer is due on the next tick.
    transfer_pending: bool,
    /// Transfer offset added to the command, decaying with [`BUMPLESS_TAU_S`].
    offset: [f64; 3],
    offset_decay: f64,
    /// The forward kinematics of the last rocker and strut readings (MaPaMan).
    fk: FkMemo,
    /// The inverse kinematics' anchors for the double-dual law's IK(x_d1) (MaPaMan).
    ik: IkMemo,
    /// A positioning move (an approach, a return into range) is under way: the 3-RRR's tablet
    /// integral is held ([`Controller::set_positioning`]).
    positioning: bool,
}

/// The forward kinematics of rocker and strut readings (MaPaMan), computed again only when a
/// reading changed. Encoder readings move by whole counts, so at 1 kHz most ticks repeat the
/// last six readings, and their pose (a pure function of them and the nominal geometry) is
/// reused bit for bit; each reading's sine and cosine are kept likewise.
#[derive(Debug, Clone)]
struct FkMemo {
    trig: [TrigMemo; 6],
    x: Option<[f64; 3]>,
}

impl FkMemo {
    const NEW: FkMemo = FkMemo {
        trig: [TrigMemo::NEW; 6],
        x: None,
    };

    /// The pose of readings `rocker`, `strut` with the geometry `geo` (always the same one).
    fn pose(&mut self, geo: &Geometry, rocker: [f64; 3], strut: [f64; 3]) -> [f64; 3] {
        let mut changed = false;
        for k in 0..3 {
            changed |= self.trig[k].update(rocker[k]);
            changed |= self.trig[3 + k].update(strut[k]);
        }
        match self.x {
            Some(x) if !changed => x,
            _ => {
                let t = &self.trig;
                let x = geo.fk_links_cs([t[0].cs, t[1].cs, t[2].cs], [t[3].cs, t[4].cs, t[5].cs]);
                self.x = Some(x);
                x
            }
        }
    }
}

/// The cosine and sine of the last angle seen.
#[derive(Debug, Clone, Copy, PartialEq)]
struct TrigMemo {
    angle: f64,
    cs: (f64, f64),
}

impl TrigMemo {
    const NEW: TrigMemo = TrigMemo {
        angle: 0.0,
        cs: (1.0, 0.0),
    };

    /// Takes angle `a`; true if it differs (bit for bit) from the last one.
    #[inline]
    fn update(&mut self, a: f64) -> bool {
        if a.to_bits() == self.angle.to_bits() {
            return false;
        }
        let (s, c) = a.sin_cos();
        *self = TrigMemo {
            angle: a,
            cs: (c, s),
        };
        true
    }
}

/// Time constant with which a bumpless-transfer offset fades, s.
pub const BUMPLESS_TAU_S: f64 = 0.2;

impl Controller {
    /// A controller for rig `kind` at `rate_hz`, with the nominal kinematics.
    pub fn new(kind: RigKind, strategy: Strategy, gains: Gains, rate_hz: f64, v_max: f64) -> Self {
        Controller {
            kin: Kinematics::nominal(kind),
            strategy,
            gains,
            dt: 1.0 / rate_hz,
            alpha: lowpass_alpha(gains.deriv_cutoff_hz, 1.0 / rate_hz),
            v_max,
            inner: InnerPd::default(),
            outer: JointPd::default(),
            task_i: Integral::default(),
            joint_i: Integral::default(),
            e_tablet: [0.0; 3],
            tablet_seq: 0,
            history: [(f64::NEG_INFINITY, [0.0; 3]); HISTORY],
            head: 0,
            last_cmd: None,
            transfer_pending: false,
            offset: [0.0; 3],
            offset_decay: (-1.0 / (rate_hz * BUMPLESS_TAU_S)).exp(),
            fk: FkMemo::NEW,
            ik: IkMemo::NEW,
            positioning: false,
        }
    }

    /// Switches strategy (with that strategy's gains) bumplessly: on the next tick the new
    /// law's integrators are seeded so that the command to the inner loop continues where the
    /// old one was, and whatever they cannot express becomes an offset that fades with
    /// [`BUMPLESS_TAU_S`]. Outer-loop derivative filters restart (no derivative kick).
    pub fn set_strategy(&mut self, s: Strategy, gains: Gains) {
        if s != self.strategy {
            self.strategy = s;
            self.task_i = Integral::default();
            self.joint_i = Integral::default();
            self.outer.reset();
            self.transfer_pending = self.last_cmd.is_some();
        }
        self.set_gains(gains);
    }

    /// Restarts the loops from a held command `theta_cmd` (after a stop, a fault or an e-stop):
    /// integrators empty, and a bumpless transfer from `theta_cmd` on the next tick.
    pub fn restart_from(&mut self, theta_cmd: [f64; 3]) {
        self.task_i = Integral::default();
        self.joint_i = Integral::default();
        // The desired joints of before the stop no longer describe the rig: a delayed sample
        // must not be compared with them.
        self.history = [(f64::NEG_INFINITY, [0.0; 3]); HISTORY];
        self.e_tablet = [0.0; 3];
        self.outer.reset();
        self.inner = InnerPd::default();
        self.offset = [0.0; 3];
        self.last_cmd = Some(theta_cmd);
        self.transfer_pending = true;
    }

    /// Seeds the new law's integrators from the jump `r` its command would make, returning the
    /// part of `r` they took up (as a joint-space change of the command).
    fn seed_integrators(&mut self, r: [f64; 3], x_d1: [f64; 3]) -> [f64; 3] {
        let g = self.gains;
        match (&self.kin, self.strategy) {
            (Kinematics::Rrr3(_), Strategy::Dual) => {
                let before = self.joint_i.acc;
                for k in 0..3 {
                    self.joint_i.acc[k] = (before[k] + r[k]).clamp(-g.i_limit[k], g.i_limit[k]);
                }
                [0, 1, 2].map(|k| self.joint_i.acc[k] - before[k])
            }
            (Kinematics::Mapaman(geo), Strategy::DoubleDual) => {
                let Ok(j) = geo.jacobian(x_d1) else {
                    return [0.0; 3];
                };
                let Some(jinv) = j.try_inverse() else {
                    return [0.0; 3];
                };
                // θ_c = IK(x_d1) + K_p2 (IK(x_d1) − φ) + ...: a change δ of IK(x_d1) moves the
                // command by (1 + K_p2) δ.
                let gain = 1.0 + g.kpo;
                let dx = jinv * crate::math::v3(r) / gain;
                let before = self.task_i.acc;
                for k in 0..3 {
                    self.task_i.acc[k] = (before[k] + dx[k]).clamp(-g.i_limit[k], g.i_limit[k]);
                }
                let moved = j * crate::math::Vec3::from_fn(|k, _| self.task_i.acc[k] - before[k]);
                // The rocker error e_r = IK(x_d1) − φ jumps with it: no derivative kick.
                self.outer.shift([moved.x, moved.y, moved.z]);
                let took = moved * gain;
                [took.x, took.y, took.z]
            }
            _ => [0.0; 3],
        }
    }

    /// Marks a positioning move (the live loop's approach to a run's start, or a return into
    /// range): a joint-space move whose poses need not be the experiment's. The 3-RRR's dual law
    /// computes its tablet error as IK(x̂, ŷ, α = 0), the papers' assumption for their paths;
    /// on a move through poses with α ≠ 0 that error is the orientation, not a tracking error,
    /// and integrating it would wind the correction up to its clamp (a 5° following error from a
    /// rig displaced by 5°). Its integral is held meanwhile; every other loop runs.
    pub fn set_positioning(&mut self, on: bool) {
        self.positioning = on;
    }

    /// The active strategy.
    pub fn strategy(&self) -> Strategy {
        self.strategy
    }

    /// The active gains.
    pub fn gains(&self) -> &Gains {
        &self.gains
    }

    /// Sets the gains; they act from the next tick. Integrators keep their accumulated
    /// correction (see the module doc).
    pub fn set_gains(&mut self, g: Gains) {
        self.gains = g;
        self.alpha = lowpass_alpha(g.deriv_cutoff_hz, self.dt);
    }

    /// Desired joints at time `t`, from the history (the oldest kept if `t` is older).
    fn theta_d_at(&self, t: f64) -> [f64; 3] {
        let mut best = self.history[(self.head + HISTORY - 1) % HISTORY];
        for k in 1..=HISTORY {
            let e = self.history[(self.head + HISTORY - k) % HISTORY];
            if e.0 == f64::NEG_INFINITY {
                break;
            }
            best = e;
            if e.0 <= t + 1e-9 {
                break;
            }
        }
        best.1
    }

    /// The controller's (nominal) kinematics: IK(x_d) with them gives the `theta_d` that
    /// [`Controller::tick`] takes.
    pub fn kinematics(&self) -> &Kinematics {
        &self.kin
    }

    /// The measured pose this controller feeds back (the `x_fb` of [`Controller::tick`]) from
    /// a frame, without running the control law: what the loop shows while it holds in a safe
    /// state. `None` without the sensors it needs. Does not allocate.
    pub fn feedback(&mut self, s: &SensorFrame) -> Option<[f64; 3]> {
        match &self.kin {
            Kinematics::Mapaman(geo) => Some(self.fk.pose(geo, s.rocker?, s.strut?)),
            Kinematics::Rrr3(_) => s.tablet.map(|tab| [tab.value[0], tab.value[1], 0.0]),
        }
    }

    /// One control tick: desired task pose `x_d` (SI) with its joint targets
    /// `theta_d` = IK(x_d) (from a [`Plan`](crate::rig::Plan), or [`Self::kinematics`]), and the
    /// sensors' frame in; voltages out. Does not allocate.
    pub fn tick(
        &mut self,
        x_d: [f64; 3],
        theta_d: [f64; 3],
        s: &SensorFrame,
    ) -> Result<ControlOutput, KinError> {
        let g = self.gains;
        let dt = self.dt;
        let alpha = self.alpha;
        self.history[self.head] = (s.t, theta_d);
        self.head = (self.head + 1) % HISTORY;
        let mut out = ControlOutput {
            theta_d,
            ..ControlOutput::default()
        };
        let mut x_d1 = x_d;
        match &self.kin {
            Kinematics::Mapaman(geo) => {
                let (rocker, strut) = match (s.rocker, s.strut) {
                    (Some(r), Some(st)) => (r, st),
                    _ => return Err(KinError::NonFinite),
                };
                let x_fb = self.fk.pose(geo, rocker, strut);
                out.x_fb = Some(x_fb);
                out.theta_cmd = match self.strategy {
                    Strategy::Single => theta_d,
                    Strategy::Dual => {
                        let e_r = [0, 1, 2].map(|k| theta_d[k] - rocker[k]);
                        let c = self.outer.update(e_r, g.kpo, g.kdo, dt, alpha);
                        [0, 1, 2].map(|k| theta_d[k] + c[k])
                    }
                    Strategy::DoubleDual => {
                        let e_x = [0, 1, 2].map(|k| x_d[k] - x_fb[k]);
                        let i = self.task_i.update(e_x, g.ki, g.i_limit, dt);
                        x_d1 = [0, 1, 2].map(|k| x_d[k] + g.kp_task[k] * e_x[k] + i[k]);
                        let theta_d1 = geo.ik_crank_near(x_d1, &mut self.ik)?;
                        let e_r = [0, 1, 2].map(|k| theta_d1[k] - rocker[k]);
                        let c = self.outer.update(e_r, g.kpo, g.kdo, dt, alpha);
                        [0, 1, 2].map(|k| theta_d1[k] + c[k])
                    }
                };
            }
            Kinematics::Rrr3(geo) => {
                if let Some(tab) = s.tablet {
                    out.x_fb = Some([tab.value[0], tab.value[1], 0.0]);
                    if tab.seq != self.tablet_seq {
                        self.tablet_seq = tab.seq;
                        // θ_c = IK(x̂, ŷ, α = 0), as the experiment assumed; compared with θ_d at
                        // the time the tablet took the sample.
                        if let Ok(theta_c) = geo.ik([tab.value[0], tab.value[1], 0.0]) {
                            let then = self.theta_d_at(tab.t);
                            self.e_tablet = [0, 1, 2].map(|k| then[k] - theta_c[k]);
                        }
                    }
                }
                out.theta_cmd = match self.strategy {
                    Strategy::Dual => {
                        let i = if self.positioning {
                            self.joint_i.acc
                        } else {
                            self.joint_i.update(self.e_tablet, g.ki, g.i_limit, dt)
                        };
                        [0, 1, 2].map(|k| theta_d[k] + i[k])
                    }
                    _ => theta_d,
                };
            }
        }
        if self.transfer_pending {
            self.transfer_pending = false;
            if let Some(old) = self.last_cmd {
                let r = [0, 1, 2].map(|k| old[k] - out.theta_cmd[k]);
                // The seeded integrators act from the next tick; this tick adds what they took
                // directly, so the command continues exactly where it was.
                let took = self.seed_integrators(r, x_d1);
                for k in 0..3 {
                    out.theta_cmd[k] += took[k];
                }
                self.offset = [0, 1, 2].map(|k| r[k] - took[k]);
            }
        }
        for k in 0..3 {
            out.theta_cmd[k] += self.offset[k];
            self.offset[k] *= self.offset_decay;
        }
        self.last_cmd = Some(out.theta_cmd);
        let e_m = [0, 1, 2].map(|k| out.theta_cmd[k] - s.motor[k]);
        out.u = self.inner.update(e_m, &g, dt, alpha, self.v_max);
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn double_dual_defaults_keep_the_papers_per_axis_ratios() {
        let g = Gains::default_for(RigKind::Mapaman, Strategy::DoubleDual);
        let r = |v: [f64; 3]| [v[0] / v[2], v[1] / v[2]];
        assert_eq!(r(g.kp_task), [10.0, 10.0]);
        assert_eq!(r(g.ki), [5.0, 1.0]);
    }

    /// The pose fed back is the forward kinematics of this tick's readings, whether one
    /// reading changed, none did, or one went back to an earlier value.
    #[test]
    fn the_fed_back_pose_follows_every_reading_change() {
        let k = RigKind::Mapaman;
        let mut c = Controller::new(
            k,
            Strategy::DoubleDual,
            Gains::default_for(k, Strategy::DoubleDual),
            1000.0,
            24.0,
        );
        let geo = match Kinematics::nominal(k) {
            Kinematics::Mapaman(g) => g,
            Kinematics::Rrr3(_) => unreachable!(),
        };
        let home = geo.ik(geo.home()).unwrap();
        let count = 0.25f64.to_radians();
        let mut seen = 0;
        for step in 0..40u32 {
            let (mut rocker, mut strut) = (home.crank, home.strut);
            // Readings that hold for a few ticks, then move one count on one encoder, and back.
            let j = (step / 3) as usize % 6;
            let delta = if step % 6 < 3 { count } else { 0.0 };
            if j < 3 {
                rocker[j] += delta
            } else {
                strut[j - 3] += delta
            }
            let s = SensorFrame {
                seq: step as u64,
                t: step as f64 * 1e-3,
                motor: home.crank,
                rocker: Some(rocker),
                strut: Some(strut),
                ..SensorFrame::default()
            };
            let x_d = geo.home();
            let out = c.tick(x_d, home.crank, &s).unwrap();
            assert_eq!(out.x_fb, Some(geo.fk_links(rocker, strut)), "tick {step}");
            assert_eq!(
                c.feedback(&s),
                Some(geo.fk_links(rocker, strut)),
                "tick {step}"
            );
            seen += usize::from(delta != 0.0);
        }
        assert!(seen > 10);
    }

    #[test]
    fn gains_by_name_and_bad_values_change_nothing() {
        let k = RigKind::Mapaman;
        let s = Strategy::DoubleDual;
        let mut g = Gains::default_for(k, s);
        let before = g;
        assert!(g.set(k, s, "ki_roll", f64::NAN).is_err());
        assert!(g.set(k, s, "ki_roll", -1.0).is_err());
        assert!(g.set(k, s, "nope", 1.0).is_err());
        assert_eq!(g, before);
        g.set(k, s, "ki_roll", 3.0).unwrap();
        assert_eq!(g.get(k, s, "ki_roll"), Some(3.0));
        assert_eq!(g.ki[0], 3.0);
        // Every listed gain reads back its default.
        for kind in RigKind::ALL {
            for &st in kind.strategies() {
                let g = Gains::default_for(kind, st);
                for d in gain_defs(kind, st) {
                    let v = g.get(kind, st, d.name).unwrap();
                    assert!(v >= d.min && v <= d.max, "{} {}", st.name(), d.name);
                }
            }
        }
    }

    #[test]
    fn integral_clamps_and_keeps_its_correction_on_gain_change() {
        let mut i = Integral::default();
        let c = i.update([1.0; 3], [10.0; 3], [0.05; 3], 1e-3);
        assert!((c[0] - 0.01).abs() < 1e-15);
        for _ in 0..100 {
            i.update([1.0; 3], [10.0; 3], [0.05; 3], 1e-3);
        }
        assert_eq!(i.acc, [0.05; 3]);
        // A different K_i leaves the accumulated correction where it is.
        let c = i.update([0.0; 3], [99.0; 3], [0.05; 3], 1e-3);
        assert_eq!(c, [0.05; 3]);
    }

    #[test]
    fn derivative_has_no_kick_and_tracks_a_ramp() {
        let mut d = Derivative::default();
        assert_eq!(d.update(5.0, 1e-3, 1.0), 0.0);
        let mut r = 0.0;
        for k in 1..100 {
            r = d.update(5.0 + 2.0 * k as f64 * 1e-3, 1e-3, 0.5);
        }
        assert!((r - 2.0).abs() < 1e-9);
    }
}
