//! Task-space trajectories for the lab console's rigs.
//!
//! A [`Trajectory`] is a uniformly sampled series of task-space poses in SI units
//! (rad for angles, m for lengths), one `[f64; 3]` per sample, in the order of the rig's
//! [`TaskFrame::axes`]. Edge units (degrees, millimetres) appear only in [`Spec`] parameters,
//! CSV files and the [`Unit`] conversions, which are the one place where they are converted.
//!
//! Architecture invariant: this crate knows nothing of kinematics. Whether a trajectory is
//! reachable is the rig model's business (`controller`); here we only check what can be checked
//! without a robot: finite numbers, monotonic time, sizes, parameter ranges.

#![warn(missing_docs)]

mod bicycle8;
mod csv;
mod shapes;
mod spec;
#[cfg(test)]
mod test_frames;

pub use crate::csv::{from_csv, to_csv, MAX_CSV_ROWS};
pub use crate::spec::{Spec, BUILTIN};

/// Sample period of every generated trajectory, s (1 kHz, the papers' controller rate).
pub const SAMPLE_DT: f64 = 1e-3;

/// A unit at the edge of the console. Inside, everything is SI.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    /// Degrees at the edge, radians inside.
    Deg,
    /// Millimetres at the edge, metres inside.
    Mm,
}

impl Unit {
    /// Converts a value given in this edge unit to SI.
    pub fn to_si(self, v: f64) -> f64 {
        match self {
            Unit::Deg => v.to_radians(),
            Unit::Mm => v * 1e-3,
        }
    }

    /// Converts an SI value to this edge unit.
    pub fn from_si(self, v: f64) -> f64 {
        match self {
            Unit::Deg => v.to_degrees(),
            Unit::Mm => v * 1e3,
        }
    }

    /// The unit's short name at the edge (`deg`, `mm`).
    pub fn name(self) -> &'static str {
        match self {
            Unit::Deg => "deg",
            Unit::Mm => "mm",
        }
    }
}

/// One task-space axis of a rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axis {
    /// Name with its edge unit, as in the public interface: `roll_deg`, `heave_mm`, `x_mm`, ...
    pub name: &'static str,
    /// Edge unit of the axis.
    pub unit: Unit,
}

/// What a trajectory generator needs to know about the rig it is for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskFrame {
    /// Rig name (`mapaman`, `rrr3`).
    pub rig: &'static str,
    /// The three task axes, in sample order.
    pub axes: [Axis; 3],
    /// Home pose, SI.
    pub home: [f64; 3],
}

impl TaskFrame {
    /// Index of the axis called `name` (e.g. `roll_deg`), if the rig has one.
    pub fn axis_index(&self, name: &str) -> Option<usize> {
        self.axes.iter().position(|a| a.name == name)
    }
}

/// A uniformly sampled task-space trajectory, SI units.
#[derive(Debug, Clone, PartialEq)]
pub struct Trajectory {
    /// Name as the user gave it (e.g. `bicycle8` or `circle:radius_mm=80,speed_mm_s=21`).
    pub name: String,
    /// Sample period, s.
    pub dt: f64,
    /// `samples[k]` is the pose at `t = k * dt`; at least two samples.
    pub samples: Vec<[f64; 3]>,
    /// Time window over which tracking metrics are computed, s: `(start, end)`.
    /// Approach moves and dwells lie outside it (e.g. the 3-RRR circle's move from home to the
    /// circle's start point), so that metrics compare like with the papers.
    pub measure: (f64, f64),
}

impl Trajectory {
    /// Duration, s: the time of the last sample.
    pub fn duration(&self) -> f64 {
        (self.samples.len().saturating_sub(1)) as f64 * self.dt
    }

    /// The pose at time `t` (s), linearly interpolated and held at both ends.
    pub fn at(&self, t: f64) -> [f64; 3] {
        let n = self.samples.len();
        if n == 0 {
            return [0.0; 3];
        }
        if t.is_nan() || t <= 0.0 {
            return self.samples[0];
        }
        let x = t / self.dt;
        let k = x.floor();
        let i = k as usize;
        if i + 1 >= n {
            return self.samples[n - 1];
        }
        let f = x - k;
        let (a, b) = (self.samples[i], self.samples[i + 1]);
        [
            a[0] + f * (b[0] - a[0]),
            a[1] + f * (b[1] - a[1]),
            a[2] + f * (b[2] - a[2]),
        ]
    }

    /// Whether `t` lies in the metrics window.
    pub fn in_measure(&self, t: f64) -> bool {
        t >= self.measure.0 && t <= self.measure.1
    }
}

/// Why a trajectory could not be made. Every message is a sentence for a user.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajectoryError {
    /// The spec names no known trajectory kind.
    #[error("unknown trajectory kind `{0}`; known kinds: bicycle8, circle, sine, step, file")]
    UnknownKind(String),
    /// The spec text is not of the form `NAME[:key=value,...]`.
    #[error("trajectory spec `{0}` is not of the form NAME[:key=value,...]")]
    Syntax(String),
    /// A parameter is unknown, not a number, or out of its range.
    #[error("trajectory parameter `{key}`: {reason}")]
    Param {
        /// The parameter's name.
        key: String,
        /// What is wrong with it, as a sentence fragment.
        reason: String,
    },
    /// The trajectory kind is made for another rig.
    #[error("trajectory `{kind}` is for the {wants} rig, not {rig}")]
    WrongRig {
        /// The trajectory kind.
        kind: String,
        /// The rig it is made for.
        wants: String,
        /// The rig it was asked for.
        rig: String,
    },
    /// A CSV file or upload has a bad header or row.
    #[error("CSV line {line}: {message}")]
    Csv {
        /// 1-based line number in the file (the header is line 1).
        line: usize,
        /// What is wrong, as a sentence fragment.
        message: String,
    },
    /// A trajectory file could not be read.
    #[error("cannot read trajectory file {path}: {message}")]
    Io {
        /// The path as given.
        path: String,
        /// The operating system's message.
        message: String,
    },
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line() -> Trajectory {
        Trajectory {
            name: "t".into(),
            dt: 0.5,
            samples: vec![[0.0, 0.0, 0.0], [1.0, 2.0, 3.0], [2.0, 4.0, 6.0]],
            measure: (0.0, 1.0),
        }
    }

    #[test]
    fn at_interpolates_and_holds_the_ends() {
        let tr = line();
        assert_eq!(tr.duration(), 1.0);
        assert_eq!(tr.at(-1.0), [0.0; 3]);
        assert_eq!(tr.at(0.25), [0.5, 1.0, 1.5]);
        assert_eq!(tr.at(0.75), [1.5, 3.0, 4.5]);
        assert_eq!(tr.at(5.0), [2.0, 4.0, 6.0]);
        assert_eq!(tr.at(f64::NAN), [0.0; 3]);
    }

    #[test]
    fn units_round_trip() {
        assert!((Unit::Deg.to_si(180.0) - std::f64::consts::PI).abs() < 1e-15);
        assert!((Unit::Mm.from_si(Unit::Mm.to_si(12.5)) - 12.5).abs() < 1e-12);
    }
}
