//! Trajectory specs: what the user asks for, as `NAME[:key=value,...]` on the command line or
//! as `{"kind": NAME, key: value, ...}` in REST, and how they become [`Trajectory`]s.
//!
//! Parameters are in the edge units their names say (`_mm`, `_s`, `_hz`; a sine's or step's
//! `amplitude` is in the unit of its axis, degrees or millimetres). They are converted to SI
//! here, once.

use std::fmt;
use std::io::Read as _;
use std::str::FromStr;

use crate::csv::{from_csv, quote};
use crate::{bicycle8, shapes, TaskFrame, Trajectory, TrajectoryError};

/// The built-in trajectory kinds, as `(kind, one-line description)`. `file` is not listed: it
/// is the way in for the user's own CSV trajectories.
pub const BUILTIN: &[(&str, &str)] = &[
    (
        "bicycle8",
        "MaPaMan-I: the papers' 126 s bicycle '8' ride, mostly roll, some pitch, constant heave, \
         with disturbances (seed, duration_s)",
    ),
    (
        "circle",
        "3-RRR: a circle about the base centroid at alpha = 0 with cubic time scaling, after an \
         approach move from home (radius_mm, speed_mm_s, approach_s, dwell_s)",
    ),
    (
        "sine",
        "any rig: a sine on one axis, faded in and out (axis, amplitude, freq_hz, cycles)",
    ),
    (
        "step",
        "any rig: a step on one axis with minimum-jerk edges, held, then back home \
         (axis, amplitude, hold_s, rise_s)",
    ),
];

/// Longest trajectory any spec may produce, s.
const MAX_DURATION_S: f64 = 3600.0;
/// Largest trajectory file `file:PATH` reads, bytes.
const MAX_FILE_BYTES: u64 = 256 << 20;

const BICYCLE8_SEED: u64 = 7;
const BICYCLE8_DURATION_S: f64 = 126.0;
const CIRCLE_RADIUS_MM: f64 = 80.0;
const CIRCLE_SPEED_MM_S: f64 = 21.0;
const CIRCLE_APPROACH_S: f64 = 3.0;
const CIRCLE_DWELL_S: f64 = 1.0;
const SINE_AMPLITUDE: f64 = 10.0;
const SINE_FREQ_HZ: f64 = 0.2;
const SINE_CYCLES: f64 = 3.0;
const STEP_AMPLITUDE: f64 = 5.0;
const STEP_HOLD_S: f64 = 2.0;
/// Default rise (and fall) time of a step's minimum-jerk edges, s: short against the 2 s hold
/// and the papers' step tests, long enough that the default step keeps inside the rigs' rate
/// and following-error limits on every strategy (`controller/tests/step_default.rs`).
const STEP_RISE_S: f64 = 0.3;
/// Longest rise of a step's edges, s.
const MAX_RISE_S: f64 = 10.0;
/// Largest |amplitude| of a sine or step, in the axis' edge unit.
const MAX_AMPLITUDE: f64 = 1000.0;

/// A trajectory as the user specifies it. Parse one with [`str::parse`] or
/// [`Spec::from_params`], turn it into samples with [`Spec::build`]; its [`Display`](fmt::Display)
/// form is the canonical spec text, which parses back to the same `Spec`.
///
/// The fields are public so that callers may build specs directly; [`Spec::build`] validates
/// them exactly as the parsers do.
#[derive(Debug, Clone, PartialEq)]
pub enum Spec {
    /// The bicycle "8" ride for MaPaMan-I (MODELS.md §5.1).
    Bicycle8 {
        /// Seed of the random parts (lap variation is fixed; noise and bumps are random).
        /// Default 7.
        seed: u64,
        /// Duration, s, in [10, 3600]. Default 126.
        duration_s: f64,
    },
    /// The 3-RRR circle about the base centroid (MODELS.md §5.2), preceded by an approach move
    /// from home to its start point `(R, 0)` and a dwell, followed by another dwell.
    Circle {
        /// Radius, mm, in (0, 200]. Default 80.
        radius_mm: f64,
        /// Average path speed, mm/s, in (0, 500]; the peak is 1.5 times this. Default 21.
        speed_mm_s: f64,
        /// Duration of the approach move from home, s, in (0, 60]. Default 3.
        approach_s: f64,
        /// Dwell at the start point before and after the circle, s, in [0, 60]. Default 1.
        dwell_s: f64,
    },
    /// A sine on one axis, faded in and out, from and back to home.
    Sine {
        /// Axis name, e.g. `roll_deg`; empty means the rig's first axis (the default).
        axis: String,
        /// Amplitude in the axis' edge unit (deg or mm), |A| ≤ 1000. Default 10.
        amplitude: f64,
        /// Frequency, Hz, in (0, 20]. Default 0.2.
        freq_hz: f64,
        /// Number of periods, in (0, 10000], lasting at most 3600 s in all. Default 3.
        cycles: f64,
    },
    /// A step on one axis: home for 0.5 s, `home + amplitude` for `hold_s`, home for `hold_s`.
    /// Each edge is a minimum-jerk (quintic) transition of `rise_s` that starts where the sharp
    /// step's edge would be: still a step response test, but one the rig can follow.
    Step {
        /// Axis name, e.g. `heave_mm`; empty means the rig's first axis (the default).
        axis: String,
        /// Step height in the axis' edge unit (deg or mm), |A| ≤ 1000. Default 5.
        amplitude: f64,
        /// Time held up and then back at home, s, in (0, 600]. Default 2.
        hold_s: f64,
        /// Duration of each edge, s, in [0, 10] and at most `hold_s`; 0 is the sharp step of
        /// one sample. Default 0.3.
        rise_s: f64,
    },
    /// A CSV trajectory file (format in [`crate::from_csv`]).
    File {
        /// Path of the file, as given.
        path: String,
    },
}

/// The kinds of spec, with their parameters in canonical order.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Bicycle8,
    Circle,
    Sine,
    Step,
    File,
}

impl Kind {
    fn parse(name: &str) -> Option<Kind> {
        match name {
            "bicycle8" => Some(Kind::Bicycle8),
            "circle" => Some(Kind::Circle),
            "sine" => Some(Kind::Sine),
            "step" => Some(Kind::Step),
            "file" => Some(Kind::File),
            _ => None,
        }
    }

    fn keys(self) -> &'static [&'static str] {
        match self {
            Kind::Bicycle8 => &["seed", "duration_s"],
            Kind::Circle => &["radius_mm", "speed_mm_s", "approach_s", "dwell_s"],
            Kind::Sine => &["axis", "amplitude", "freq_hz", "cycles"],
            Kind::Step => &["axis", "amplitude", "hold_s", "rise_s"],
            Kind::File => &["path"],
        }
    }
}

impl Spec {
    /// Makes a spec from its kind (`bicycle8`, `circle`, `sine`, `step`, `file`) and
    /// `(key, value)` parameters given as text, as both the command line and REST have them
    /// (REST passes JSON numbers as their text). Missing parameters take their defaults (see
    /// the fields of [`Spec`]); `file` needs `path`.
    ///
    /// Keys and values may have surrounding spaces (except `path`, which is taken verbatim).
    /// Errors: [`TrajectoryError::UnknownKind`], or [`TrajectoryError::Param`] naming the key
    /// for an unknown or repeated key, an empty value, a value that is not a (finite) number,
    /// or one out of its range.
    pub fn from_params(kind: &str, params: &[(String, String)]) -> Result<Spec, TrajectoryError> {
        let kind_name = kind.trim();
        let kind =
            Kind::parse(kind_name).ok_or_else(|| TrajectoryError::UnknownKind(quote(kind_name)))?;
        let keys = kind.keys();
        let mut given: Vec<(&str, &str)> = Vec::with_capacity(keys.len());
        for (key, value) in params {
            let key = key.trim();
            if !keys.contains(&key) {
                return Err(param(
                    &quote(key),
                    format!(
                        "is not a parameter of `{kind_name}`; its parameters are {}",
                        keys.join(", ")
                    ),
                ));
            }
            if given.iter().any(|(k, _)| *k == key) {
                return Err(param(key, "is given more than once".to_string()));
            }
            given.push((key, value.as_str()));
        }
        let spec = match kind {
            Kind::Bicycle8 => Spec::Bicycle8 {
                seed: match lookup(&given, "seed") {
                    Some(v) => parse_seed(v)?,
                    None => BICYCLE8_SEED,
                },
                duration_s: number(&given, "duration_s", BICYCLE8_DURATION_S)?,
            },
            Kind::Circle => Spec::Circle {
                radius_mm: number(&given, "radius_mm", CIRCLE_RADIUS_MM)?,
                speed_mm_s: number(&given, "speed_mm_s", CIRCLE_SPEED_MM_S)?,
                approach_s: number(&given, "approach_s", CIRCLE_APPROACH_S)?,
                dwell_s: number(&given, "dwell_s", CIRCLE_DWELL_S)?,
            },
            Kind::Sine => Spec::Sine {
                axis: axis_param(&given)?,
                amplitude: number(&given, "amplitude", SINE_AMPLITUDE)?,
                freq_hz: number(&given, "freq_hz", SINE_FREQ_HZ)?,
                cycles: number(&given, "cycles", SINE_CYCLES)?,
            },
            Kind::Step => Spec::Step {
                axis: axis_param(&given)?,
                amplitude: number(&given, "amplitude", STEP_AMPLITUDE)?,
                hold_s: number(&given, "hold_s", STEP_HOLD_S)?,
                rise_s: number(&given, "rise_s", STEP_RISE_S)?,
            },
            Kind::File => Spec::File {
                path: lookup(&given, "path").unwrap_or_default().to_string(),
            },
        };
        spec.validate()?;
        Ok(spec)
    }

    /// The spec's kind: `bicycle8`, `circle`, `sine`, `step` or `file`.
    pub fn kind(&self) -> &'static str {
        match self {
            Spec::Bicycle8 { .. } => "bicycle8",
            Spec::Circle { .. } => "circle",
            Spec::Sine { .. } => "sine",
            Spec::Step { .. } => "step",
            Spec::File { .. } => "file",
        }
    }

    /// Every parameter with its value as text, in canonical order, defaults included (but not a
    /// sine's or step's empty `axis`, which means "the rig's first axis"). The inverse of
    /// [`Spec::from_params`]: `Spec::from_params(s.kind(), &s.params())` gives `s` back.
    pub fn params(&self) -> Vec<(String, String)> {
        let mut out: Vec<(String, String)> = Vec::new();
        let mut put = |key: &str, value: String| out.push((key.to_string(), value));
        match self {
            Spec::Bicycle8 { seed, duration_s } => {
                put("seed", seed.to_string());
                put("duration_s", duration_s.to_string());
            }
            Spec::Circle {
                radius_mm,
                speed_mm_s,
                approach_s,
                dwell_s,
            } => {
                put("radius_mm", radius_mm.to_string());
                put("speed_mm_s", speed_mm_s.to_string());
                put("approach_s", approach_s.to_string());
                put("dwell_s", dwell_s.to_string());
            }
            Spec::Sine {
                axis,
                amplitude,
                freq_hz,
                cycles,
            } => {
                if !axis.is_empty() {
                    put("axis", axis.clone());
                }
                put("amplitude", amplitude.to_string());
                put("freq_hz", freq_hz.to_string());
                put("cycles", cycles.to_string());
            }
            Spec::Step {
                axis,
                amplitude,
                hold_s,
                rise_s,
            } => {
                if !axis.is_empty() {
                    put("axis", axis.clone());
                }
                put("amplitude", amplitude.to_string());
                put("hold_s", hold_s.to_string());
                put("rise_s", rise_s.to_string());
            }
            Spec::File { path } => put("path", path.clone()),
        }
        out
    }

    /// Checks every field as [`Spec::from_params`] does (finite, in range, durations at most
    /// 3600 s, an axis name that is a plain identifier, a non-empty path). Whether the axis
    /// exists and the rig is right is checked by [`Spec::build`], which knows the rig.
    pub fn validate(&self) -> Result<(), TrajectoryError> {
        match self {
            Spec::Bicycle8 {
                seed: _,
                duration_s,
            } => within(
                "duration_s",
                *duration_s,
                Lower::Closed(10.0),
                MAX_DURATION_S,
                "s",
            ),
            Spec::Circle {
                radius_mm,
                speed_mm_s,
                approach_s,
                dwell_s,
            } => {
                within("radius_mm", *radius_mm, Lower::Open(0.0), 200.0, "mm")?;
                within("speed_mm_s", *speed_mm_s, Lower::Open(0.0), 500.0, "mm/s")?;
                within("approach_s", *approach_s, Lower::Open(0.0), 60.0, "s")?;
                within("dwell_s", *dwell_s, Lower::Closed(0.0), 60.0, "s")?;
                let period = 2.0 * std::f64::consts::PI * radius_mm / speed_mm_s;
                let total = approach_s + 2.0 * dwell_s + period;
                if total <= MAX_DURATION_S {
                    Ok(())
                } else {
                    Err(param(
                        "speed_mm_s",
                        format!(
                            "{speed_mm_s} mm/s makes the circle take {period:.0} s; with the \
                             approach and dwells the run must not exceed {MAX_DURATION_S} s"
                        ),
                    ))
                }
            }
            Spec::Sine {
                axis,
                amplitude,
                freq_hz,
                cycles,
            } => {
                check_axis_name(axis)?;
                check_amplitude(*amplitude)?;
                within("freq_hz", *freq_hz, Lower::Open(0.0), 20.0, "Hz")?;
                within("cycles", *cycles, Lower::Open(0.0), 10_000.0, "")?;
                let duration = cycles / freq_hz;
                if duration <= MAX_DURATION_S {
                    Ok(())
                } else {
                    Err(param(
                        "cycles",
                        format!(
                            "{cycles} cycles at {freq_hz} Hz take {duration:.0} s; the limit is \
                             {MAX_DURATION_S} s"
                        ),
                    ))
                }
            }
            Spec::Step {
                axis,
                amplitude,
                hold_s,
                rise_s,
            } => {
                check_axis_name(axis)?;
                check_amplitude(*amplitude)?;
                within("hold_s", *hold_s, Lower::Open(0.0), 600.0, "s")?;
                within("rise_s", *rise_s, Lower::Closed(0.0), MAX_RISE_S, "s")?;
                if rise_s <= hold_s {
                    Ok(())
                } else {
                    Err(param(
                        "rise_s",
                        format!(
                            "{rise_s} s is longer than hold_s ({hold_s} s); an edge must end \
                             before the next one starts"
                        ),
                    ))
                }
            }
            Spec::File { path } => {
                if path.is_empty() {
                    Err(param(
                        "path",
                        "is missing; give the file as file:PATH".to_string(),
                    ))
                } else {
                    Ok(())
                }
            }
        }
    }

    /// Makes the trajectory for the rig described by `frame`, named by the canonical spec text
    /// (see [`Display`](fmt::Display)).
    ///
    /// Errors: whatever [`Spec::validate`] finds; [`TrajectoryError::WrongRig`] for `bicycle8`
    /// on a rig other than `mapaman` or `circle` on one other than `rrr3`; a
    /// [`TrajectoryError::Param`] on `axis` for a sine or step on an axis the rig lacks; for
    /// `file`, [`TrajectoryError::Io`] if the file cannot be read (or is over 256 MiB) and the
    /// [`crate::from_csv`] errors.
    pub fn build(&self, frame: &TaskFrame) -> Result<Trajectory, TrajectoryError> {
        self.validate()?;
        let name = self.to_string();
        match self {
            Spec::Bicycle8 { seed, duration_s } => {
                let axes = rig_axes(
                    frame,
                    "bicycle8",
                    "mapaman",
                    ["roll_deg", "pitch_deg", "heave_mm"],
                )?;
                Ok(bicycle8::bicycle8(frame, axes, *seed, *duration_s, name))
            }
            Spec::Circle {
                radius_mm,
                speed_mm_s,
                approach_s,
                dwell_s,
            } => {
                let axes = rig_axes(frame, "circle", "rrr3", ["x_mm", "y_mm", "alpha_deg"])?;
                let circle = shapes::Circle {
                    axes,
                    radius: radius_mm * 1e-3,
                    speed: speed_mm_s * 1e-3,
                    approach_s: *approach_s,
                    dwell_s: *dwell_s,
                };
                Ok(shapes::circle(frame, &circle, name))
            }
            Spec::Sine {
                axis,
                amplitude,
                freq_hz,
                cycles,
            } => {
                let i = axis_index(frame, axis)?;
                let amplitude = frame.axes[i].unit.to_si(*amplitude);
                Ok(shapes::sine(frame, i, amplitude, *freq_hz, *cycles, name))
            }
            Spec::Step {
                axis,
                amplitude,
                hold_s,
                rise_s,
            } => {
                let i = axis_index(frame, axis)?;
                let amplitude = frame.axes[i].unit.to_si(*amplitude);
                Ok(shapes::step(frame, i, amplitude, *hold_s, *rise_s, name))
            }
            Spec::File { path } => from_csv(&read_file(path)?, frame, &name),
        }
    }
}

impl FromStr for Spec {
    type Err = TrajectoryError;

    /// Parses `NAME[:key=value,...]`, e.g. `bicycle8`, `circle:radius_mm=40,speed_mm_s=42`,
    /// `sine:axis=roll_deg,amplitude=10,freq_hz=0.2`. For `file:PATH` everything after the
    /// first `:` is the path, verbatim. Spaces around the name, keys and values are allowed.
    /// Errors as [`Spec::from_params`], plus [`TrajectoryError::Syntax`] for text not of that
    /// form (an empty name, `NAME:` with nothing after it, an item without `=` or without a
    /// key, an empty item such as a trailing comma).
    fn from_str(s: &str) -> Result<Spec, TrajectoryError> {
        let text = s.trim_start();
        let syntax = || TrajectoryError::Syntax(quote(s.trim()));
        let (name, rest) = match text.split_once(':') {
            Some((name, rest)) => (name.trim(), Some(rest)),
            None => (text.trim(), None),
        };
        if name.is_empty() || name.contains(['=', ',']) {
            return Err(syntax());
        }
        let kind = Kind::parse(name).ok_or_else(|| TrajectoryError::UnknownKind(quote(name)))?;
        if kind == Kind::File {
            let spec = Spec::File {
                path: rest.unwrap_or_default().to_string(),
            };
            spec.validate()?;
            return Ok(spec);
        }
        let mut params = Vec::new();
        if let Some(rest) = rest {
            if rest.trim().is_empty() {
                return Err(syntax());
            }
            for item in rest.split(',') {
                let (key, value) = item.split_once('=').ok_or_else(syntax)?;
                let key = key.trim();
                if key.is_empty() {
                    return Err(syntax());
                }
                params.push((key.to_string(), value.trim().to_string()));
            }
        }
        Spec::from_params(name, &params)
    }
}

impl fmt::Display for Spec {
    /// The canonical spec text: `NAME:key=value,...` with the keys in canonical order and
    /// numbers in their shortest exact form. Parameters at their defaults are left out (so the
    /// default ride is just `bicycle8`), except a circle's `radius_mm` and `speed_mm_s`, which
    /// are always written because they identify the papers' circles. `file:PATH` gives the path
    /// verbatim. Parsing the text gives the same spec back.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Spec::File { path } = self {
            return write!(f, "file:{path}");
        }
        let shown = self.params().into_iter().filter(|(key, value)| {
            let is_default = |default: f64| value.parse::<f64>().ok() == Some(default);
            match (self, key.as_str()) {
                (Spec::Bicycle8 { seed, .. }, "seed") => *seed != BICYCLE8_SEED,
                (Spec::Bicycle8 { .. }, "duration_s") => !is_default(BICYCLE8_DURATION_S),
                (Spec::Circle { .. }, "approach_s") => !is_default(CIRCLE_APPROACH_S),
                (Spec::Circle { .. }, "dwell_s") => !is_default(CIRCLE_DWELL_S),
                (Spec::Sine { .. }, "amplitude") => !is_default(SINE_AMPLITUDE),
                (Spec::Sine { .. }, "freq_hz") => !is_default(SINE_FREQ_HZ),
                (Spec::Sine { .. }, "cycles") => !is_default(SINE_CYCLES),
                (Spec::Step { .. }, "amplitude") => !is_default(STEP_AMPLITUDE),
                (Spec::Step { .. }, "hold_s") => !is_default(STEP_HOLD_S),
                (Spec::Step { .. }, "rise_s") => !is_default(STEP_RISE_S),
                _ => true,
            }
        });
        f.write_str(self.kind())?;
        for (i, (key, value)) in shown.enumerate() {
            let sep = if i == 0 { ':' } else { ',' };
            write!(f, "{sep}{key}={value}")?;
        }
        Ok(())
    }
}

fn param(key: &str, reason: String) -> TrajectoryError {
    TrajectoryError::Param {
        key: key.to_string(),
        reason,
    }
}

fn lookup<'a>(given: &[(&str, &'a str)], key: &str) -> Option<&'a str> {
    given.iter().find(|(k, _)| *k == key).map(|(_, v)| *v)
}

/// The number given for `key`, or `default` if it is not given.
fn number(given: &[(&str, &str)], key: &str, default: f64) -> Result<f64, TrajectoryError> {
    let Some(text) = lookup(given, key) else {
        return Ok(default);
    };
    let text = text.trim();
    match text.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(param(
            key,
            format!("must be a finite number, not `{}`", quote(text)),
        )),
        Err(_) if text.is_empty() => Err(param(key, "is empty; give a number".to_string())),
        Err(_) => Err(param(key, format!("`{}` is not a number", quote(text)))),
    }
}

/// A seed: a whole number from 0 to 2⁶⁴ − 1, also accepted in a float's form (`7.0`, `1e3`)
/// if it is exactly a whole number below 2⁵³.
fn parse_seed(text: &str) -> Result<u64, TrajectoryError> {
    let text = text.trim();
    if let Ok(seed) = text.parse::<u64>() {
        return Ok(seed);
    }
    match text.parse::<f64>() {
        Ok(v) if (0.0..9_007_199_254_740_992.0).contains(&v) && v.fract() == 0.0 => Ok(v as u64),
        _ => Err(param(
            "seed",
            format!(
                "must be a whole number from 0 to {}, not `{}`",
                u64::MAX,
                quote(text)
            ),
        )),
    }
}

/// The `axis` parameter: absent means "the rig's first axis" (empty), given must not be empty.
fn axis_param(given: &[(&str, &str)]) -> Result<String, TrajectoryError> {
    match lookup(given, "axis").map(str::trim) {
        None => Ok(String::new()),
        Some("") => Err(param(
            "axis",
            "is empty; give an axis name such as roll_deg or x_mm".to_string(),
        )),
        Some(axis) => Ok(axis.to_string()),
    }
}

/// An axis name is empty (the default) or a plain identifier, so that it cannot break the
/// `key=value,...` syntax.
fn check_axis_name(axis: &str) -> Result<(), TrajectoryError> {
    if axis.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
        Ok(())
    } else {
        Err(param(
            "axis",
            format!(
                "`{}` is not an axis name such as roll_deg or x_mm",
                quote(axis)
            ),
        ))
    }
}

fn check_amplitude(amplitude: f64) -> Result<(), TrajectoryError> {
    if amplitude.abs() <= MAX_AMPLITUDE {
        Ok(())
    } else {
        Err(param(
            "amplitude",
            format!(
                "must be in [-{MAX_AMPLITUDE}, {MAX_AMPLITUDE}] (deg or mm, the axis' unit), \
                 not {amplitude}"
            ),
        ))
    }
}

/// Lower end of a parameter's range.
#[derive(Debug, Clone, Copy)]
enum Lower {
    Open(f64),
    Closed(f64),
}

/// Checks `value` against `(lo, hi]` or `[lo, hi]`; NaN fails.
fn within(key: &str, value: f64, lower: Lower, hi: f64, unit: &str) -> Result<(), TrajectoryError> {
    let (above, range) = match lower {
        Lower::Open(lo) => (value > lo, format!("({lo}, {hi}]")),
        Lower::Closed(lo) => (value >= lo, format!("[{lo}, {hi}]")),
    };
    if above && value <= hi {
        Ok(())
    } else {
        let unit = if unit.is_empty() {
            String::new()
        } else {
            format!(" {unit}")
        };
        Err(param(key, format!("must be in {range}{unit}, not {value}")))
    }
}

/// Indices of the named axes on a frame of rig `wants`, or [`TrajectoryError::WrongRig`].
fn rig_axes(
    frame: &TaskFrame,
    kind: &str,
    wants: &str,
    names: [&str; 3],
) -> Result<[usize; 3], TrajectoryError> {
    let wrong = |rig: String| TrajectoryError::WrongRig {
        kind: kind.to_string(),
        wants: wants.to_string(),
        rig,
    };
    if frame.rig != wants {
        return Err(wrong(frame.rig.to_string()));
    }
    let mut axes = [0; 3];
    for (slot, name) in axes.iter_mut().zip(names) {
        *slot = frame.axis_index(name).ok_or_else(|| {
            wrong(format!(
                "a {} frame with axes {}",
                frame.rig,
                axis_names(frame)
            ))
        })?;
    }
    Ok(axes)
}

/// Index of a sine's or step's axis: the first axis if `axis` is empty.
fn axis_index(frame: &TaskFrame, axis: &str) -> Result<usize, TrajectoryError> {
    if axis.is_empty() {
        return Ok(0);
    }
    frame.axis_index(axis).ok_or_else(|| {
        param(
            "axis",
            format!(
                "`{axis}` is not an axis of the {} rig; use one of {}",
                frame.rig,
                axis_names(frame)
            ),
        )
    })
}

fn axis_names(frame: &TaskFrame) -> String {
    frame.axes.map(|a| a.name).join(", ")
}

/// Reads a trajectory file as UTF-8 text, at most [`MAX_FILE_BYTES`].
fn read_file(path: &str) -> Result<String, TrajectoryError> {
    let io = |message: String| TrajectoryError::Io {
        path: path.to_string(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| io(e.to_string()))?;
    let mut bytes = Vec::new();
    file.take(MAX_FILE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| io(e.to_string()))?;
    if bytes.len() as u64 > MAX_FILE_BYTES {
        return Err(io(format!(
            "the file is larger than {} MiB",
            MAX_FILE_BYTES >> 20
        )));
    }
    String::from_utf8(bytes).map_err(|e| {
        io(format!(
            "the file is not UTF-8 text (bad byte at offset {})",
            e.utf8_error().valid_up_to()
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::tests::assert_at_rest;
    use crate::test_frames::{mapaman, rrr3};
    use proptest::prelude::*;

    fn parse(s: &str) -> Spec {
        match s.parse::<Spec>() {
            Ok(spec) => spec,
            Err(e) => panic!("`{s}` should parse: {e}"),
        }
    }

    /// Checks that `s` fails to parse with a `Param` error on `key`.
    fn check_param_error(s: &str, key: &str) {
        match s.parse::<Spec>() {
            Err(TrajectoryError::Param { key: k, reason }) => {
                assert_eq!(k, key, "`{s}`: {reason}");
                assert!(!reason.is_empty());
            }
            other => panic!("`{s}`: expected a parameter error on `{key}`, got {other:?}"),
        }
    }

    fn circle(radius_mm: f64, speed_mm_s: f64) -> Spec {
        Spec::Circle {
            radius_mm,
            speed_mm_s,
            approach_s: 3.0,
            dwell_s: 1.0,
        }
    }

    #[test]
    fn parses_names_alone_with_defaults() {
        assert_eq!(
            parse("bicycle8"),
            Spec::Bicycle8 {
                seed: 7,
                duration_s: 126.0
            }
        );
        assert_eq!(parse("circle"), circle(80.0, 21.0));
        assert_eq!(
            parse("sine"),
            Spec::Sine {
                axis: String::new(),
                amplitude: 10.0,
                freq_hz: 0.2,
                cycles: 3.0
            }
        );
        assert_eq!(
            parse("step"),
            Spec::Step {
                axis: String::new(),
                amplitude: 5.0,
                hold_s: 2.0,
                rise_s: 0.3
            }
        );
    }

    #[test]
    fn parses_parameters() {
        assert_eq!(
            parse("circle:radius_mm=40,speed_mm_s=42"),
            circle(40.0, 42.0)
        );
        assert_eq!(
            parse("  circle : radius_mm = 40 , speed_mm_s=42.0 ,dwell_s=0 "),
            Spec::Circle {
                radius_mm: 40.0,
                speed_mm_s: 42.0,
                approach_s: 3.0,
                dwell_s: 0.0
            }
        );
        assert_eq!(
            parse("sine:axis=roll_deg,amplitude=-10,freq_hz=0.2"),
            Spec::Sine {
                axis: "roll_deg".into(),
                amplitude: -10.0,
                freq_hz: 0.2,
                cycles: 3.0
            }
        );
        assert_eq!(
            parse("bicycle8:seed=18446744073709551615,duration_s=60"),
            Spec::Bicycle8 {
                seed: u64::MAX,
                duration_s: 60.0
            }
        );
        assert_eq!(
            parse("bicycle8:seed=7.0"),
            parse("bicycle8"),
            "JSON may write a seed as 7.0"
        );
        assert_eq!(parse("bicycle8:seed=1e3"), parse("bicycle8:seed=1000"));
    }

    #[test]
    fn file_takes_everything_after_the_colon_verbatim() {
        assert_eq!(
            parse("file:path/to/x.csv"),
            Spec::File {
                path: "path/to/x.csv".into()
            }
        );
        assert_eq!(
            parse("file:C:\\runs\\a,b=c .csv"),
            Spec::File {
                path: "C:\\runs\\a,b=c .csv".into()
            }
        );
        check_param_error("file", "path");
        check_param_error("file:", "path");
    }

    #[test]
    fn rejects_bad_parameters_naming_the_key() {
        for (s, key) in [
            ("circle:radius_mm=0", "radius_mm"),
            ("circle:radius_mm=200.5", "radius_mm"),
            ("circle:radius_mm=-5", "radius_mm"),
            ("circle:speed_mm_s=abc", "speed_mm_s"),
            ("circle:speed_mm_s=inf", "speed_mm_s"),
            ("circle:speed_mm_s=NaN", "speed_mm_s"),
            ("circle:speed_mm_s=", "speed_mm_s"),
            ("circle:speed_mm_s=501", "speed_mm_s"),
            ("circle:speed_mm_s=0.01", "speed_mm_s"),
            ("circle:approach_s=0", "approach_s"),
            ("circle:dwell_s=-1", "dwell_s"),
            ("circle:dwell_s=61", "dwell_s"),
            ("circle:foo=1", "foo"),
            ("circle:seed=1", "seed"),
            ("circle:radius_mm=10,radius_mm=20", "radius_mm"),
            ("bicycle8:duration_s=9.9", "duration_s"),
            ("bicycle8:duration_s=3601", "duration_s"),
            ("bicycle8:seed=-1", "seed"),
            ("bicycle8:seed=1.5", "seed"),
            ("bicycle8:seed=18446744073709551616", "seed"),
            ("bicycle8:seed=x", "seed"),
            ("sine:freq_hz=0", "freq_hz"),
            ("sine:freq_hz=20.5", "freq_hz"),
            ("sine:amplitude=1000.5", "amplitude"),
            ("sine:amplitude=-1e9", "amplitude"),
            ("sine:cycles=0", "cycles"),
            ("sine:cycles=10001", "cycles"),
            ("sine:cycles=10000,freq_hz=0.1", "cycles"),
            ("sine:axis=", "axis"),
            ("sine:axis=roll deg", "axis"),
            ("step:hold_s=0", "hold_s"),
            ("step:hold_s=601", "hold_s"),
            ("step:freq_hz=1", "freq_hz"),
            ("step:rise_s=-0.1", "rise_s"),
            ("step:rise_s=10.5,hold_s=20", "rise_s"),
            ("step:rise_s=1.5,hold_s=1", "rise_s"),
            ("step:rise_s=nan", "rise_s"),
        ] {
            check_param_error(s, key);
        }
    }

    #[test]
    fn rejects_bad_syntax_and_unknown_kinds() {
        for s in [
            "",
            "  ",
            ":",
            ":x=1",
            "circle:",
            "circle: ",
            "circle:radius_mm",
        ] {
            assert!(
                matches!(s.parse::<Spec>(), Err(TrajectoryError::Syntax(_))),
                "`{s}`"
            );
        }
        for s in [
            "circle:=5",
            "circle:radius_mm=80,",
            "circle:,",
            "radius_mm=80",
        ] {
            assert!(
                matches!(s.parse::<Spec>(), Err(TrajectoryError::Syntax(_))),
                "`{s}`"
            );
        }
        for s in ["square", "Circle", "bicycle9:seed=1"] {
            assert!(
                matches!(s.parse::<Spec>(), Err(TrajectoryError::UnknownKind(_))),
                "`{s}`"
            );
        }
        let e = "square".parse::<Spec>().unwrap_err();
        assert!(e
            .to_string()
            .contains("known kinds: bicycle8, circle, sine, step, file"));
    }

    /// Found by the property tests (`arbitrary_text_never_panics`,
    /// `arbitrary_params_never_panic`): user text with control characters was echoed raw into
    /// the error message.
    #[test]
    fn errors_escape_control_characters_in_user_text() {
        let e = "A\0\u{a1}".parse::<Spec>().unwrap_err().to_string();
        assert_eq!(
            e,
            "unknown trajectory kind `A\\0\u{a1}`; known kinds: bicycle8, circle, sine, step, file"
        );
        let e = Spec::from_params("bicycle8", &[("\0".into(), "1".into())])
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("trajectory parameter `\\0`: is not a parameter"),
            "{e}"
        );
        let e = "circle:radius_mm=\u{1b}[2J"
            .parse::<Spec>()
            .unwrap_err()
            .to_string();
        assert!(e.contains("`\\u{1b}[2J` is not a number"), "{e}");
        assert!(!e.chars().any(char::is_control));
    }

    #[test]
    fn from_params_is_the_rest_entry_point() {
        let p = |kv: &[(&str, &str)]| -> Vec<(String, String)> {
            kv.iter()
                .map(|(k, v)| (k.to_string(), v.to_string()))
                .collect()
        };
        assert_eq!(
            Spec::from_params("circle", &p(&[("radius_mm", "40"), ("speed_mm_s", "42")])),
            Ok(circle(40.0, 42.0))
        );
        assert_eq!(
            Spec::from_params("file", &p(&[("path", " a b.csv")])),
            Ok(Spec::File {
                path: " a b.csv".into()
            })
        );
        assert!(matches!(
            Spec::from_params("nope", &[]),
            Err(TrajectoryError::UnknownKind(_))
        ));
        let e = Spec::from_params("step", &p(&[("radius_mm", "1")])).unwrap_err();
        assert_eq!(
            e.to_string(),
            "trajectory parameter `radius_mm`: is not a parameter of `step`; its parameters \
             are axis, amplitude, hold_s, rise_s"
        );
        // kind() and params() invert from_params, defaults included.
        for s in [
            "bicycle8",
            "circle:dwell_s=0",
            "sine:axis=x_mm",
            "step",
            "file:a.csv",
        ] {
            let spec = parse(s);
            assert_eq!(Spec::from_params(spec.kind(), &spec.params()), Ok(spec));
        }
    }

    #[test]
    fn display_is_canonical_and_parses_back() {
        for (s, canonical) in [
            ("bicycle8", "bicycle8"),
            ("bicycle8:seed=7,duration_s=126.0", "bicycle8"),
            (
                "bicycle8:duration_s=60,seed=3",
                "bicycle8:seed=3,duration_s=60",
            ),
            ("circle", "circle:radius_mm=80,speed_mm_s=21"),
            (
                "circle:dwell_s=0,radius_mm=40.0,speed_mm_s=42",
                "circle:radius_mm=40,speed_mm_s=42,dwell_s=0",
            ),
            (
                "sine:axis=roll_deg,amplitude=10,freq_hz=0.2",
                "sine:axis=roll_deg",
            ),
            (
                "sine:cycles=2.5,amplitude=-3",
                "sine:amplitude=-3,cycles=2.5",
            ),
            ("step:hold_s=1,axis=heave_mm", "step:axis=heave_mm,hold_s=1"),
            ("step:rise_s=0.3,hold_s=2", "step"),
            ("step:rise_s=0,amplitude=2", "step:amplitude=2,rise_s=0"),
            ("step", "step"),
            ("file:x,y.csv", "file:x,y.csv"),
        ] {
            let spec = parse(s);
            assert_eq!(spec.to_string(), canonical, "`{s}`");
            assert_eq!(parse(canonical), spec);
        }
    }

    #[test]
    fn builtin_lists_the_four_generators_and_each_builds_on_its_rig() {
        let kinds: Vec<&str> = BUILTIN.iter().map(|(k, _)| *k).collect();
        assert_eq!(kinds, ["bicycle8", "circle", "sine", "step"]);
        for (kind, description) in BUILTIN {
            assert!(!description.is_empty());
            let frame = if *kind == "circle" { rrr3() } else { mapaman() };
            let tr = parse(kind).build(&frame).unwrap();
            assert_eq!(tr.name, parse(kind).to_string());
            assert!(tr.samples.len() >= 2);
            assert!(tr.samples.iter().flatten().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn builds_name_and_duration_from_the_spec() {
        let tr = parse("bicycle8:seed=3,duration_s=30")
            .build(&mapaman())
            .unwrap();
        assert_eq!(tr.name, "bicycle8:seed=3,duration_s=30");
        assert!((tr.duration() - 30.0).abs() < 1e-12);
        let tr = parse("circle:speed_mm_s=21.0,radius_mm=80")
            .build(&rrr3())
            .unwrap();
        assert_eq!(tr.name, "circle:radius_mm=80,speed_mm_s=21");
        assert!((tr.measure.1 - tr.measure.0 - 23.94).abs() < 0.01);
        assert!((tr.measure.0 - 4.0).abs() < 1e-12);
    }

    #[test]
    fn kinds_for_one_rig_refuse_the_other() {
        assert_eq!(
            parse("bicycle8").build(&rrr3()),
            Err(TrajectoryError::WrongRig {
                kind: "bicycle8".into(),
                wants: "mapaman".into(),
                rig: "rrr3".into()
            })
        );
        assert_eq!(
            parse("circle").build(&mapaman()),
            Err(TrajectoryError::WrongRig {
                kind: "circle".into(),
                wants: "rrr3".into(),
                rig: "mapaman".into()
            })
        );
        // A frame that calls itself mapaman but lacks its axes is also refused, not panicked on.
        let mut odd = rrr3();
        odd.rig = "mapaman";
        assert!(matches!(
            parse("bicycle8").build(&odd),
            Err(TrajectoryError::WrongRig { .. })
        ));
    }

    #[test]
    fn sine_and_step_work_on_any_rig_in_the_axis_unit() {
        let m = mapaman();
        let tr = parse("sine:axis=pitch_deg,amplitude=10,freq_hz=1,cycles=2")
            .build(&m)
            .unwrap();
        let peak = tr.samples.iter().map(|p| p[1].abs()).fold(0.0, f64::max);
        assert!((peak - 10f64.to_radians()).abs() < 1e-6, "{peak}");
        assert_at_rest(&tr, m.home, m.home, 1e-15);
        // Default axis: the rig's first.
        let tr = parse("sine").build(&rrr3()).unwrap();
        let peak = tr.samples.iter().map(|p| p[0].abs()).fold(0.0, f64::max);
        assert!((peak - 0.010).abs() < 1e-6, "{peak}");
        assert!((tr.duration() - 15.0).abs() < 1e-12);
        let tr = parse("step:axis=heave_mm,amplitude=-5").build(&m).unwrap();
        assert!((tr.at(1.0)[2] - 0.215).abs() < 1e-12);
        assert!((tr.duration() - 4.5).abs() < 1e-12);
        let tr = parse("step:axis=alpha_deg,amplitude=2")
            .build(&rrr3())
            .unwrap();
        assert!((tr.at(1.0)[2] - 2f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn unknown_axis_lists_the_rigs_axes() {
        let e = parse("sine:axis=x_mm").build(&mapaman()).unwrap_err();
        assert_eq!(
            e,
            TrajectoryError::Param {
                key: "axis".into(),
                reason: "`x_mm` is not an axis of the mapaman rig; use one of roll_deg, \
                         pitch_deg, heave_mm"
                    .into()
            }
        );
    }

    #[test]
    fn build_validates_specs_made_by_hand() {
        let bad = [
            circle(f64::NAN, 21.0),
            circle(80.0, f64::INFINITY),
            Spec::Bicycle8 {
                seed: 1,
                duration_s: f64::NAN,
            },
            Spec::Sine {
                axis: "a,b".into(),
                amplitude: 1.0,
                freq_hz: 1.0,
                cycles: 1.0,
            },
            Spec::Step {
                axis: String::new(),
                amplitude: f64::NEG_INFINITY,
                hold_s: 1.0,
                rise_s: 0.0,
            },
            Spec::Step {
                axis: String::new(),
                amplitude: 1.0,
                hold_s: 1.0,
                rise_s: 1.5,
            },
            Spec::Step {
                axis: String::new(),
                amplitude: 1.0,
                hold_s: 1.0,
                rise_s: f64::NAN,
            },
            Spec::File {
                path: String::new(),
            },
        ];
        for spec in bad {
            assert!(
                matches!(spec.build(&mapaman()), Err(TrajectoryError::Param { .. })),
                "{spec:?}"
            );
        }
    }

    #[test]
    fn extreme_but_valid_specs_build_finite_trajectories_at_rest() {
        for (s, frame) in [
            ("sine:cycles=5e-324,freq_hz=20", mapaman()),
            ("sine:cycles=0.001,freq_hz=20", mapaman()),
            ("sine:amplitude=-1000,freq_hz=20,cycles=100", rrr3()),
            ("step:hold_s=5e-324,amplitude=1000,rise_s=0", mapaman()),
            ("step:hold_s=0.0015,rise_s=0.0015,amplitude=1000", mapaman()),
            ("step:hold_s=600,rise_s=10", rrr3()),
            ("circle:radius_mm=5e-324", rrr3()),
            ("circle:approach_s=5e-324,dwell_s=0", rrr3()),
            (
                "circle:radius_mm=200,speed_mm_s=500,approach_s=60,dwell_s=60",
                rrr3(),
            ),
            ("bicycle8:duration_s=10,seed=0", mapaman()),
        ] {
            let spec = parse(s);
            let tr = spec.build(&frame).unwrap();
            assert!(tr.samples.len() >= 2, "`{s}`");
            assert!(tr.samples.iter().flatten().all(|v| v.is_finite()), "`{s}`");
            assert_eq!(tr.samples[0], frame.home, "`{s}`");
            assert!(tr.measure.0 <= tr.measure.1 && tr.measure.1 <= tr.duration() + 1e-9);
        }
    }

    /// A fresh path in the temporary directory for this test.
    fn temp_path(tag: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!(
            "trajectories-test-{}-{tag}.csv",
            std::process::id()
        ))
    }

    #[test]
    fn file_builds_from_a_csv_file() {
        let path = temp_path("file-builds");
        std::fs::write(
            &path,
            "t_s,roll_deg,pitch_deg,heave_mm\n0,0,0,220\n1,5,0,220\n2,0,0,220\n",
        )
        .unwrap();
        let spec: Spec = format!("file:{}", path.display()).parse().unwrap();
        let tr = spec.build(&mapaman());
        let _ = std::fs::remove_file(&path);
        let tr = tr.unwrap();
        assert_eq!(tr.name, format!("file:{}", path.display()));
        assert_eq!(tr.samples.len(), 2001);
        assert!((tr.at(1.0)[0] - 5f64.to_radians()).abs() < 1e-12);
        assert_eq!(tr.measure, (0.0, 2.0));
    }

    #[test]
    fn file_errors_are_io_or_csv_errors() {
        let missing = temp_path("missing");
        let e = Spec::File {
            path: missing.display().to_string(),
        }
        .build(&mapaman())
        .unwrap_err();
        assert!(matches!(e, TrajectoryError::Io { .. }), "{e:?}");
        let dir = Spec::File {
            path: std::env::temp_dir().display().to_string(),
        };
        assert!(matches!(
            dir.build(&mapaman()),
            Err(TrajectoryError::Io { .. })
        ));

        let path = temp_path("bad-bytes");
        std::fs::write(&path, b"t_s,roll_deg,pitch_deg,heave_mm\n\xff\xfe\n").unwrap();
        let e = Spec::File {
            path: path.display().to_string(),
        }
        .build(&mapaman());
        let path2 = temp_path("bad-row");
        std::fs::write(&path2, "t_s,roll_deg,pitch_deg,heave_mm\n0,0,0\n").unwrap();
        let e2 = Spec::File {
            path: path2.display().to_string(),
        }
        .build(&mapaman());
        let _ = std::fs::remove_file(&path);
        let _ = std::fs::remove_file(&path2);
        assert!(matches!(e, Err(TrajectoryError::Io { .. })), "{e:?}");
        assert!(
            matches!(e2, Err(TrajectoryError::Csv { line: 2, .. })),
            "{e2:?}"
        );
    }

    /// Spec text built from the real keys and a mix of good and bad values.
    fn spec_text() -> impl Strategy<Value = String> {
        let key = prop::sample::select(vec![
            "seed",
            "duration_s",
            "radius_mm",
            "speed_mm_s",
            "approach_s",
            "dwell_s",
            "axis",
            "amplitude",
            "freq_hz",
            "cycles",
            "hold_s",
            "bogus",
        ]);
        let value = prop_oneof![
            (-10.0f64..300.0).prop_map(|v| v.to_string()),
            (0u64..100).prop_map(|v| v.to_string()),
            prop::sample::select(vec!["roll_deg", "x_mm", "", "inf", "-0", "1e3", " 2 "])
                .prop_map(str::to_string),
        ];
        let kind = prop::sample::select(vec!["bicycle8", "circle", "sine", "step", "file"]);
        (kind, prop::collection::vec((key, value), 0..5)).prop_map(|(kind, items)| {
            let items: Vec<String> = items.iter().map(|(k, v)| format!("{k}={v}")).collect();
            if items.is_empty() {
                kind.to_string()
            } else {
                format!("{kind}:{}", items.join(","))
            }
        })
    }

    /// Valid specs of the four generators, anywhere in their ranges.
    fn valid_spec() -> impl Strategy<Value = Spec> {
        let axis =
            prop::sample::select(vec!["", "roll_deg", "heave_mm", "x_mm"]).prop_map(str::to_string);
        prop_oneof![
            (any::<u64>(), 10.0f64..=3600.0)
                .prop_map(|(seed, duration_s)| Spec::Bicycle8 { seed, duration_s }),
            (
                1e-3f64..=200.0,
                10.0f64..=500.0,
                1e-3f64..=60.0,
                0.0f64..=60.0
            )
                .prop_map(|(radius_mm, speed_mm_s, approach_s, dwell_s)| {
                    Spec::Circle {
                        radius_mm,
                        speed_mm_s,
                        approach_s,
                        dwell_s,
                    }
                }),
            (
                axis.clone(),
                -1000.0f64..=1000.0,
                1.0f64..=20.0,
                1e-3f64..=3600.0
            )
                .prop_map(|(axis, amplitude, freq_hz, cycles)| Spec::Sine {
                    axis,
                    amplitude,
                    freq_hz,
                    cycles
                }),
            (axis, -1000.0f64..=1000.0, 1e-3f64..=600.0, 0.0f64..=1.0).prop_map(
                |(axis, amplitude, hold_s, f)| Spec::Step {
                    axis,
                    amplitude,
                    hold_s,
                    rise_s: (f * hold_s).min(10.0),
                }
            ),
            "[^\\s][ -~]{0,30}".prop_map(|path| Spec::File { path }),
        ]
    }

    /// An error is one sentence: no control characters, bounded length.
    fn check_error(e: &TrajectoryError) -> Result<(), TestCaseError> {
        let s = e.to_string();
        prop_assert!(!s.is_empty());
        prop_assert!(!s.chars().any(char::is_control), "{:?}", s);
        prop_assert!(s.chars().count() < 400, "{:?}", s);
        Ok(())
    }

    /// How long a spec's trajectory is, s (None for a file).
    fn duration(spec: &Spec) -> Option<f64> {
        Some(match spec {
            Spec::Bicycle8 { duration_s, .. } => *duration_s,
            Spec::Circle {
                radius_mm,
                speed_mm_s,
                approach_s,
                dwell_s,
            } => approach_s + 2.0 * dwell_s + 2.0 * std::f64::consts::PI * radius_mm / speed_mm_s,
            Spec::Sine {
                freq_hz, cycles, ..
            } => cycles / freq_hz,
            Spec::Step { hold_s, .. } => 0.5 + 2.0 * hold_s,
            Spec::File { .. } => return None,
        })
    }

    /// The spec parser's contract, as the fuzz target `spec_parse` checks it: an error is a
    /// sentence; a spec validates and round-trips through its text and its parameters; one
    /// of at most `max_s` builds on both rigs' frames into finite samples starting at home.
    fn check_contract(
        parsed: Result<Spec, TrajectoryError>,
        max_s: f64,
    ) -> Result<(), TestCaseError> {
        let spec = match parsed {
            Ok(spec) => spec,
            Err(e) => return check_error(&e),
        };
        prop_assert_eq!(spec.validate(), Ok(()));
        let canonical = spec.to_string();
        prop_assert_eq!(canonical.parse::<Spec>(), Ok(spec.clone()));
        prop_assert_eq!(
            Spec::from_params(spec.kind(), &spec.params()),
            Ok(spec.clone())
        );
        if !duration(&spec).is_some_and(|d| d <= max_s) {
            return Ok(());
        }
        for frame in [mapaman(), rrr3()] {
            match spec.build(&frame) {
                Err(e) => check_error(&e)?,
                Ok(tr) => {
                    prop_assert_eq!(&tr.name, &canonical);
                    prop_assert!(tr.samples.len() >= 2);
                    prop_assert!(tr.samples.iter().flatten().all(|v| v.is_finite()));
                    prop_assert!(tr.measure.0 <= tr.measure.1);
                    prop_assert!(tr.measure.1 <= tr.duration() + 1e-9);
                    prop_assert_eq!(tr.samples[0], frame.home);
                }
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(crate::test_frames::proptest_config(512, 0x5bec_0001))]

        #[test]
        fn arbitrary_text_never_panics(s in "(?s).{0,200}") {
            check_contract(s.parse::<Spec>(), 30.0)?;
        }

        #[test]
        fn arbitrary_params_never_panic(
            kind in prop::sample::select(vec!["bicycle8", "circle", "sine", "step", "file", "x"]),
            params in prop::collection::vec(("(?s).{0,12}", "(?s).{0,12}"), 0..4)
        ) {
            check_contract(Spec::from_params(kind, &params), 30.0)?;
        }

        #[test]
        fn near_miss_specs_build_within_bounds(s in spec_text()) {
            check_contract(s.parse::<Spec>(), 20.0)?;
        }

        #[test]
        fn near_miss_specs_never_panic_and_round_trip(s in spec_text()) {
            if let Ok(spec) = s.parse::<Spec>() {
                prop_assert!(spec.validate().is_ok());
                prop_assert_eq!(spec.to_string().parse::<Spec>(), Ok(spec.clone()));
                prop_assert_eq!(Spec::from_params(spec.kind(), &spec.params()), Ok(spec));
            }
        }

        #[test]
        fn valid_specs_round_trip_through_their_text(spec in valid_spec()) {
            prop_assert!(spec.validate().is_ok(), "{:?}", spec);
            prop_assert_eq!(spec.to_string().parse::<Spec>(), Ok(spec.clone()));
            prop_assert_eq!(Spec::from_params(spec.kind(), &spec.params()), Ok(spec));
        }
    }
}
