//! Fault injection: sensor faults applied to a rig's frames (in-process plant, UDP rig, the
//! emulator) and link faults applied by the emulator to its datagrams. An [`InjectSpec`] is
//! parsed and checked off the control thread; the [`Injector`] is a fixed table, so applying
//! it allocates nothing. docs/SAFETY.md gives the reaction to every kind.

use super::safety::SensorKind;
use crate::rig::RigKind;
use crate::sensors::{missing_bit, SensorFrame};

/// What goes wrong.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum InjectKind {
    /// The reading freezes at its value when the fault starts (times keep advancing).
    Stuck,
    /// No fresh readings: an encoder channel marked missing in the frame; IMU or tablet, no new
    /// sample.
    Dropout,
    /// The reading is NaN.
    Nan,
    /// The reading steps by `size` (rad, or m for the tablet) and stays there.
    Jump(f64),
    /// Gaussian noise of σ (rad, or m).
    Noise(f64),
    /// A constant offset (rad, or m).
    Bias(f64),
    /// Link: each sensor datagram is lost with probability `p`.
    Loss(f64),
    /// Link: sensor datagrams arrive this many seconds late.
    Delay(f64),
    /// Link: each sensor datagram is sent twice with probability `p`.
    Duplicate(f64),
    /// Link: a sensor datagram is held back and sent after the next one, with probability `p`.
    Reorder(f64),
    /// Link: the rig reboots: a new boot id, its sequence numbers start again.
    Restart,
    /// The control thread itself fails (the in-process plant's driver panics): proves the
    /// panic guard (the hold, `loop.alive` false, 503 `control_down`). Ends the console's loop.
    Panic,
}

impl InjectKind {
    /// The wire name.
    pub fn name(&self) -> &'static str {
        match self {
            InjectKind::Stuck => "stuck",
            InjectKind::Dropout => "dropout",
            InjectKind::Nan => "nan",
            InjectKind::Jump(_) => "jump",
            InjectKind::Noise(_) => "noise",
            InjectKind::Bias(_) => "bias",
            InjectKind::Loss(_) => "loss",
            InjectKind::Delay(_) => "delay",
            InjectKind::Duplicate(_) => "duplicate",
            InjectKind::Reorder(_) => "reorder",
            InjectKind::Restart => "restart",
            InjectKind::Panic => "panic",
        }
    }

    /// Whether it acts on the link rather than on a sensor.
    pub fn is_link(&self) -> bool {
        matches!(
            self,
            InjectKind::Loss(_)
                | InjectKind::Delay(_)
                | InjectKind::Duplicate(_)
                | InjectKind::Reorder(_)
                | InjectKind::Restart
        )
    }
}

/// Every kind's name, sensor kinds first.
pub const KINDS: [&str; 12] = [
    "stuck",
    "dropout",
    "nan",
    "jump",
    "noise",
    "bias",
    "loss",
    "delay",
    "duplicate",
    "reorder",
    "restart",
    "panic",
];

/// One injected fault. Times are rig seconds from when it is handed over.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InjectSpec {
    /// What.
    pub kind: InjectKind,
    /// Which sensor (sensor kinds).
    pub sensor: Option<SensorKind>,
    /// 0-based joint, or axis of the IMU or the tablet.
    pub joint: usize,
    /// Starts this long from now, s.
    pub at_s: f64,
    /// Lasts this long, s (for good when `None`).
    pub duration_s: Option<f64>,
}

/// Why an injected fault's spec is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InjectError {
    /// A parameter that is not `key=value`.
    #[error("expected key=value, not {0:?}")]
    NotKeyValue(String),
    /// A kind of fault there is not.
    #[error("unknown fault {kind:?}; the kinds are {kinds}")]
    UnknownKind {
        /// The kind given.
        kind: String,
        /// The kinds, comma-separated.
        kinds: String,
    },
    /// A parameter the kind does not take.
    #[error("fault {kind} takes no parameter {key:?}")]
    UnknownParameter {
        /// The kind.
        kind: String,
        /// The parameter.
        key: String,
    },
    /// A value that is not a number.
    #[error("{key} must be a number, not {text:?}")]
    NotNumber {
        /// The parameter.
        key: String,
        /// Its text.
        text: String,
    },
    /// A number out of its range.
    #[error("{key} must be between {lo} and {hi}, not {text}")]
    OutOfRange {
        /// The parameter.
        key: String,
        /// Its least value.
        lo: f64,
        /// Its greatest value.
        hi: f64,
        /// Its text.
        text: String,
    },
    /// A size (`NAME_deg` or `NAME_mm`) missing.
    #[error("{kind} needs {deg} (or {mm} for the tablet)")]
    NeedsSize {
        /// The kind.
        kind: String,
        /// The size in degrees' name.
        deg: String,
        /// The size in millimetres' name.
        mm: String,
    },
    /// Both sizes given.
    #[error("give {deg} or {mm}, not both")]
    BothSizes {
        /// The size in degrees' name.
        deg: String,
        /// The size in millimetres' name.
        mm: String,
    },
    /// No `sensor=`.
    #[error("fault {0} needs sensor=motor|rocker|strut|imu|tablet")]
    NeedsSensor(String),
    /// A sensor there is not.
    #[error("unknown sensor {0:?}; the sensors are motor, rocker, strut, imu, tablet")]
    UnknownSensor(String),
    /// No `joint=`.
    #[error("fault {0} needs joint=1..3")]
    NeedsJoint(String),
    /// A joint that is not 1, 2 or 3.
    #[error("joint must be 1, 2 or 3, not {0}")]
    Joint(String),
    /// A tablet axis past y.
    #[error("the tablet has two axes: joint=1 (x) or joint=2 (y)")]
    TabletAxis,
    /// A sensor the rig does not have.
    #[error("the {rig} rig has no {sensor}")]
    NoSensor {
        /// The rig.
        rig: &'static str,
        /// The sensor.
        sensor: &'static str,
    },
}

fn num(key: &str, v: &str, lo: f64, hi: f64) -> Result<f64, InjectError> {
    let x: f64 = v.trim().parse().map_err(|_| InjectError::NotNumber {
        key: key.into(),
        text: v.into(),
    })?;
    if !x.is_finite() || x < lo || x > hi {
        return Err(InjectError::OutOfRange {
            key: key.into(),
            lo,
            hi,
            text: v.into(),
        });
    }
    Ok(x)
}

impl InjectSpec {
    /// Parses the CLI form `KIND:sensor=rocker,joint=1,at_s=2,duration_s=0.5,size_deg=3`.
    pub fn parse(s: &str) -> Result<InjectSpec, InjectError> {
        let (kind, rest) = s.split_once(':').unwrap_or((s, ""));
        let pairs = rest
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| {
                p.split_once('=')
                    .map(|(k, v)| (k.trim(), v.trim()))
                    .ok_or_else(|| InjectError::NotKeyValue(p.into()))
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_pairs(kind.trim(), &pairs)
    }

    /// Builds a spec from its kind and `key=value` parameters (the CLI's and REST's shared
    /// form; values as text). Unknown keys and out-of-range values are refused.
    pub fn from_pairs(kind: &str, pairs: &[(&str, &str)]) -> Result<InjectSpec, InjectError> {
        let get = |k: &str| pairs.iter().find(|(key, _)| *key == k).map(|(_, v)| *v);
        let deg = std::f64::consts::PI / 180.0;
        // A size: `NAME_deg` (angles) or `NAME_mm` (the tablet), in SI.
        let size = |name: &str, lo: f64, hi: f64| -> Result<f64, InjectError> {
            let d = format!("{name}_deg");
            let m = format!("{name}_mm");
            match (get(&d), get(&m)) {
                (Some(v), None) => Ok(num(&d, v, lo, hi)? * deg),
                (None, Some(v)) => Ok(num(&m, v, lo, hi)? * 1e-3),
                (None, None) => Err(InjectError::NeedsSize {
                    kind: kind.into(),
                    deg: d,
                    mm: m,
                }),
                (Some(_), Some(_)) => Err(InjectError::BothSizes { deg: d, mm: m }),
            }
        };
        let p = || num("p", get("p").unwrap_or("1"), 0.0, 1.0);
        let (k, allowed): (InjectKind, &[&str]) = match kind {
            "stuck" => (InjectKind::Stuck, &[]),
            "dropout" => (InjectKind::Dropout, &[]),
            "nan" => (InjectKind::Nan, &[]),
            "jump" => (
                InjectKind::Jump(size("size", -360.0, 360.0)?),
                &["size_deg", "size_mm"],
            ),
            "noise" => (
                InjectKind::Noise(size("sigma", 0.0, 90.0)?),
                &["sigma_deg", "sigma_mm"],
            ),
            "bias" => (
                InjectKind::Bias(size("offset", -360.0, 360.0)?),
                &["offset_deg", "offset_mm"],
            ),
            "loss" => (InjectKind::Loss(p()?), &["p"]),
            "delay" => (
                InjectKind::Delay(num("ms", get("ms").unwrap_or("20"), 0.0, 1000.0)? * 1e-3),
                &["ms"],
            ),
            "duplicate" => (InjectKind::Duplicate(p()?), &["p"]),
            "reorder" => (InjectKind::Reorder(p()?), &["p"]),
            "restart" => (InjectKind::Restart, &[]),
            "panic" => (InjectKind::Panic, &[]),
            other => {
                return Err(InjectError::UnknownKind {
                    kind: other.into(),
                    kinds: KINDS.join(", "),
                })
            }
        };
        let sensorless = k.is_link() || k == InjectKind::Panic;
        let common: &[&str] = if sensorless {
            &["at_s", "duration_s"]
        } else {
            &["sensor", "joint", "at_s", "duration_s"]
        };
        if let Some((key, _)) = pairs
            .iter()
            .find(|(key, _)| !common.contains(key) && !allowed.contains(key))
        {
            return Err(InjectError::UnknownParameter {
                kind: kind.into(),
                key: (*key).into(),
            });
        }
        let sensor = if sensorless {
            None
        } else {
            let s = get("sensor").ok_or_else(|| InjectError::NeedsSensor(kind.into()))?;
            Some(SensorKind::parse(s).ok_or_else(|| InjectError::UnknownSensor(s.into()))?)
        };
        let joint = match get("joint") {
            Some(v) => {
                let j = num("joint", v, 1.0, 3.0)?;
                if j.fract() != 0.0 {
                    return Err(InjectError::Joint(v.into()));
                }
                j as usize - 1
            }
            None if sensorless => 0,
            None => return Err(InjectError::NeedsJoint(kind.into())),
        };
        if sensor == Some(SensorKind::Tablet) && joint > 1 {
            return Err(InjectError::TabletAxis);
        }
        let at_s = num("at_s", get("at_s").unwrap_or("0"), 0.0, 86_400.0)?;
        let duration_s = get("duration_s")
            .map(|v| num("duration_s", v, 1e-3, 86_400.0))
            .transpose()?;
        Ok(InjectSpec {
            kind: k,
            sensor,
            joint,
            at_s,
            duration_s,
        })
    }

    /// Whether rig `kind` has the sensor this fault names.
    pub fn check_rig(&self, kind: RigKind) -> Result<(), InjectError> {
        match self.sensor {
            Some(s) if !s.on(kind) => Err(InjectError::NoSensor {
                rig: kind.name(),
                sensor: s.name(),
            }),
            _ => Ok(()),
        }
    }
}

/// Most faults active at once.
pub const MAX_INJECTED: usize = 8;

#[derive(Debug, Clone, Copy)]
struct Active {
    spec: InjectSpec,
    start: f64,
    end: f64,
    frozen: Option<f64>,
    frozen_sample: Option<(f64, u64)>,
}

/// The active injections of one rig: a fixed table, applied to each frame.
#[derive(Debug, Clone)]
pub struct Injector {
    table: [Option<Active>; MAX_INJECTED],
    now: f64,
    rng: u64,
}

impl Default for Injector {
    fn default() -> Self {
        Injector {
            table: [None; MAX_INJECTED],
            now: 0.0,
            rng: 0x9E37_79B9_7F4A_7C15,
        }
    }
}

impl Injector {
    /// Adds a fault starting `spec.at_s` after the last frame seen. Err when the table is full.
    pub fn add(&mut self, spec: InjectSpec) -> Result<(), InjectSpec> {
        let start = self.now + spec.at_s;
        let end = spec.duration_s.map_or(f64::INFINITY, |d| start + d);
        // Expired entries make room.
        for slot in &mut self.table {
            if slot.is_some_and(|a| a.end <= self.now) {
                *slot = None;
            }
        }
        match self.table.iter_mut().find(|s| s.is_none()) {
            Some(slot) => {
                *slot = Some(Active {
                    spec,
                    start,
                    end,
                    frozen: None,
                    frozen_sample: None,
                });
                Ok(())
            }
            None => Err(spec),
        }
    }

    /// Clears every fault.
    pub fn clear(&mut self) {
        self.table = [None; MAX_INJECTED];
    }

    /// Whether any fault is in the table.
    pub fn is_empty(&self) -> bool {
        self.table.iter().all(|s| s.is_none())
    }

    /// Keeps the rig's time: every frame's time is seen here, so that a fault added later starts
    /// its `at_s` from the newest frame, whether or not any fault was active meanwhile.
    pub fn observe(&mut self, t: f64) {
        if t.is_finite() && t > self.now {
            self.now = t;
        }
    }

    /// Uniform in [0, 1) (xorshift64*: fast, allocation-free, deterministic).
    pub fn uniform(&mut self) -> f64 {
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn gauss(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
    }

    /// The link faults active at rig time `t`: (loss p, delay s, duplicate p, reorder p), and
    /// whether a restart falls due (reported once).
    pub fn link(&mut self, t: f64) -> LinkFaults {
        self.now = t;
        let mut l = LinkFaults::default();
        for slot in &mut self.table {
            let Some(a) = slot else { continue };
            if t < a.start || t >= a.end {
                continue;
            }
            match a.spec.kind {
                InjectKind::Loss(p) => l.loss = l.loss.max(p),
                InjectKind::Delay(d) => l.delay_s = l.delay_s.max(d),
                InjectKind::Duplicate(p) => l.duplicate = l.duplicate.max(p),
                InjectKind::Reorder(p) => l.reorder = l.reorder.max(p),
                InjectKind::Restart => {
                    l.restart = true;
                    *slot = None;
                }
                _ => {}
            }
        }
        l
    }

    /// Whether an injected [`InjectKind::Panic`] is due at rig time `t`.
    pub fn panic_due(&self, t: f64) -> bool {
        self.table
            .iter()
            .flatten()
            .any(|a| a.spec.kind == InjectKind::Panic && t >= a.start && t < a.end)
    }

    /// Applies the sensor faults active at the frame's time.
    pub fn apply(&mut self, mut f: SensorFrame) -> SensorFrame {
        self.observe(f.t);
        let t = self.now;
        for k in 0..MAX_INJECTED {
            let Some(mut a) = self.table[k] else { continue };
            if t >= a.end {
                self.table[k] = None;
                continue;
            }
            if t < a.start || a.spec.kind.is_link() {
                continue;
            }
            let Some(sensor) = a.spec.sensor else {
                continue;
            };
            let j = a.spec.joint;
            let noise = match a.spec.kind {
                InjectKind::Noise(s) => s * self.gauss(),
                _ => 0.0,
            };
            // The reading this fault acts on, as a mutable place.
            let value: Option<&mut f64> = match sensor {
                SensorKind::Motor => Some(&mut f.motor[j]),
                SensorKind::Rocker => f.rocker.as_mut().map(|r| &mut r[j]),
                SensorKind::Strut => f.strut.as_mut().map(|r| &mut r[j]),
                SensorKind::Imu => f.imu.as_mut().map(|i| &mut i.value[j]),
                SensorKind::Tablet => f.tablet.as_mut().map(|i| &mut i.value[j.min(1)]),
            };
            if let Some(v) = value {
                match a.spec.kind {
                    InjectKind::Stuck => *v = *a.frozen.get_or_insert(*v),
                    InjectKind::Nan => *v = f64::NAN,
                    InjectKind::Jump(d) | InjectKind::Bias(d) => *v += d,
                    InjectKind::Noise(_) => *v += noise,
                    InjectKind::Dropout => {}
                    _ => {}
                }
            }
            if a.spec.kind == InjectKind::Dropout {
                match sensor {
                    SensorKind::Imu | SensorKind::Tablet => {
                        let (t_s, seq) = match sensor {
                            SensorKind::Imu => f.imu.map(|i| (i.t, i.seq)),
                            _ => f.tablet.map(|i| (i.t, i.seq)),
                        }
                        .unwrap_or((t, 0));
                        let (t0, s0) = *a.frozen_sample.get_or_insert((t_s, seq));
                        // The last sample before the dropout stays the newest one.
                        if let Some(i) = f.imu.as_mut().filter(|_| sensor == SensorKind::Imu) {
                            i.t = t0;
                            i.seq = s0;
                        }
                        if let Some(i) = f.tablet.as_mut().filter(|_| sensor == SensorKind::Tablet)
                        {
                            i.t = t0;
                            i.seq = s0;
                        }
                    }
                    // An encoder channel that delivers nothing: the frame says so.
                    SensorKind::Motor => f.missing |= missing_bit(0, j),
                    SensorKind::Rocker => f.missing |= missing_bit(1, j),
                    SensorKind::Strut => f.missing |= missing_bit(2, j),
                }
            }
            self.table[k] = Some(a);
        }
        f
    }
}

/// The link faults in force at one moment.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkFaults {
    /// Loss probability.
    pub loss: f64,
    /// Delay, s.
    pub delay_s: f64,
    /// Duplication probability.
    pub duplicate: f64,
    /// Reordering probability.
    pub reorder: f64,
    /// A restart is due now.
    pub restart: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_and_bad_ones_are_refused_with_a_sentence() {
        let s = InjectSpec::parse("jump:sensor=rocker,joint=2,at_s=1.5,duration_s=0.5,size_deg=3")
            .unwrap();
        assert_eq!(s.kind, InjectKind::Jump(3f64.to_radians()));
        assert_eq!(s.sensor, Some(SensorKind::Rocker));
        assert_eq!(s.joint, 1);
        assert_eq!(s.at_s, 1.5);
        assert_eq!(s.duration_s, Some(0.5));
        assert_eq!(
            InjectSpec::parse("loss:p=0.3").unwrap().kind,
            InjectKind::Loss(0.3)
        );
        assert_eq!(
            InjectSpec::parse("restart:at_s=2").unwrap().kind,
            InjectKind::Restart
        );
        use InjectError as E;
        let variant = |e: &InjectError| match e {
            E::NotKeyValue(_) => "key=value",
            E::UnknownKind { .. } => "kind",
            E::UnknownParameter { .. } => "parameter",
            E::NotNumber { .. } => "number",
            E::OutOfRange { .. } => "range",
            E::NeedsSize { .. } => "size",
            E::BothSizes { .. } => "both sizes",
            E::NeedsSensor(_) => "needs sensor",
            E::UnknownSensor(_) => "sensor",
            E::NeedsJoint(_) => "needs joint",
            E::Joint(_) => "joint",
            E::TabletAxis => "tablet axis",
            E::NoSensor { .. } => "no sensor",
        };
        for (bad, want) in [
            ("", "kind"),
            ("melt:sensor=motor,joint=1", "kind"),
            ("stuck", "needs sensor"),
            ("stuck:sensor=motor", "needs joint"),
            ("stuck:sensor=elbow,joint=1", "sensor"),
            ("stuck:sensor=motor,joint=4", "range"),
            ("stuck:sensor=motor,joint=1.5", "joint"),
            ("stuck:sensor=motor,joint=0", "range"),
            ("stuck:sensor=motor,joint=1,at_s=-1", "range"),
            ("stuck:sensor=motor,joint=1,at_s=NaN", "range"),
            ("stuck:sensor=motor,joint=1,at_s=inf", "range"),
            ("stuck:sensor=motor,joint=1,duration_s=0", "range"),
            ("stuck:sensor=motor,joint=1,at_s=soon", "number"),
            ("stuck:sensor=motor,joint=1,colour=red", "parameter"),
            ("jump:sensor=motor,joint=1", "size"),
            ("jump:sensor=motor,joint=1,size_deg=1e9", "range"),
            (
                "jump:sensor=motor,joint=1,size_deg=1,size_mm=1",
                "both sizes",
            ),
            ("noise:sensor=imu,joint=1,sigma_deg=-1", "range"),
            ("loss:p=1.5", "range"),
            ("loss:sensor=motor", "parameter"),
            ("delay:ms=5000", "range"),
            ("stuck:sensor=tablet,joint=3", "tablet axis"),
            ("stuck:sensor=motor,joint", "key=value"),
        ] {
            let e = InjectSpec::parse(bad).unwrap_err();
            assert_eq!(variant(&e), want, "{bad}: {e}");
            assert!(!e.to_string().is_empty());
        }
        let imu = InjectSpec::parse("stuck:sensor=imu,joint=1").unwrap();
        assert!(matches!(
            imu.check_rig(RigKind::Rrr3),
            Err(InjectError::NoSensor { rig: "rrr3", .. })
        ));
        assert!(imu.check_rig(RigKind::Mapaman).is_ok());
    }

    fn frame(t: f64) -> SensorFrame {
        SensorFrame {
            t,
            motor: [0.1 * t, 0.2, 0.3],
            rocker: Some([0.1 * t, 0.2, 0.3]),
            ..SensorFrame::default()
        }
    }

    #[test]
    fn faults_act_in_their_window_only() {
        let mut inj = Injector::default();
        inj.apply(frame(1.0));
        inj.add(InjectSpec::parse("stuck:sensor=motor,joint=1,at_s=1,duration_s=1").unwrap())
            .unwrap();
        assert!((inj.apply(frame(1.5)).motor[0] - 0.15).abs() < 1e-12);
        let frozen = inj.apply(frame(2.0)).motor[0];
        assert!((frozen - 0.2).abs() < 1e-12);
        assert_eq!(inj.apply(frame(2.5)).motor[0], frozen);
        assert!((inj.apply(frame(3.0)).motor[0] - 0.3).abs() < 1e-12);
        assert!(inj.is_empty());
        inj.add(InjectSpec::parse("dropout:sensor=rocker,joint=2").unwrap())
            .unwrap();
        assert_eq!(inj.apply(frame(3.1)).missing, missing_bit(1, 1));
        inj.clear();
        assert_eq!(inj.apply(frame(3.2)).missing, 0);
        for _ in 0..MAX_INJECTED {
            inj.add(InjectSpec::parse("bias:sensor=motor,joint=1,offset_deg=0").unwrap())
                .unwrap();
        }
        assert!(inj
            .add(InjectSpec::parse("nan:sensor=motor,joint=1").unwrap())
            .is_err());
    }
}
