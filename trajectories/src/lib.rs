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

pub use crate::csv::{from_csv, quote, to_csv, MAX_CSV_ROWS};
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

impl Axis {
    /// The name without its unit: `roll` for `roll_deg`, `x` for `x_mm`.
    pub fn bare(&self) -> &'static str {
        self.name
            .rsplit_once('_')
            .map_or(self.name, |(bare, _)| bare)
    }
}

impl TaskFrame {
    /// Index of the axis called `name`, with its unit or without (`roll_deg` or `roll`: every
    /// surface takes both and answers with the unit-suffixed name), if the rig has one.
    pub fn axis_index(&self, name: &str) -> Option<usize> {
        self.axes
            .iter()
            .position(|a| a.name == name || a.bare() == name)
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
    ///
    /// Total: any `t` gives a pose. Times before the start (negative, `-inf`) give the first
    /// sample, times at or after the end (`+inf`, `1e300`) the last; **NaN counts as the start**
    /// (a time that means nothing must not move the setpoint). A trajectory built by hand with
    /// no samples gives the origin; one with a sample period that is not a positive finite
    /// number holds its first sample. See [`grid_position`].
    pub fn at(&self, t: f64) -> [f64; 3] {
        if self.samples.is_empty() {
            return [0.0; 3];
        }
        let (i, f) = grid_position(self.samples.len(), self.dt, t);
        if f == 0.0 {
            return self.samples[i];
        }
        let (a, b) = (self.samples[i], self.samples[i + 1]);
        [
            a[0] + f * (b[0] - a[0]),
            a[1] + f * (b[1] - a[1]),
            a[2] + f * (b[2] - a[2]),
        ]
    }

    /// `t` saturated onto the trajectory's time line `[0, duration]`, NaN as 0: the time that
    /// [`Trajectory::at`] and [`Trajectory::in_measure`] actually use.
    pub fn clamp_time(&self, t: f64) -> f64 {
        if t.is_nan() {
            0.0
        } else {
            t.clamp(0.0, self.duration().max(0.0))
        }
    }

    /// Whether `t` lies in the metrics window, with `t` saturated as in
    /// [`Trajectory::clamp_time`] (NaN is the start, `+inf` the end).
    pub fn in_measure(&self, t: f64) -> bool {
        let t = self.clamp_time(t);
        t >= self.measure.0 && t <= self.measure.1
    }
}

/// Where time `t` (s) falls on a grid of `n` samples `dt` apart from 0: `(i, f)` with the point
/// `f` of the way from sample `i` to sample `i + 1`, `0 ≤ f < 1`, and `i + 1 < n` whenever
/// `f > 0`. Saturates: `t ≤ 0`, `-inf` and **NaN** give `(0, 0)`; `t` at or beyond the last
/// sample, `+inf` included, gives `(n − 1, 0)`; `n < 2` or a `dt` that is not a positive finite
/// number gives `(0, 0)`. Never panics, so a time from a malformed sensor datagram cannot
/// index out of bounds. Does not allocate.
pub fn grid_position(n: usize, dt: f64, t: f64) -> (usize, f64) {
    if n < 2 || !(dt > 0.0 && dt.is_finite()) {
        return (0, 0.0);
    }
    let x = t / dt;
    // NaN, the start and before.
    if x.is_nan() || x <= 0.0 {
        return (0, 0.0);
    }
    let last = n - 1;
    if x >= last as f64 {
        return (last, 0.0);
    }
    // 0 < x < last: truncation is the floor (the cast is exact and in range), without the
    // libm call that `f64::floor` is on baseline x86-64 (two per control tick).
    let i = (x as usize).min(last);
    if i >= last {
        return (last, 0.0);
    }
    (i, x - i as f64)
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

    /// A malformed sensor datagram can carry any time at all: every lookup saturates to the
    /// ends instead of indexing out of bounds (NaN counts as the start).
    #[test]
    fn time_lookups_saturate_for_any_time() {
        let tr = line();
        let start = [0.0; 3];
        let end = [2.0, 4.0, 6.0];
        for t in [
            f64::NAN,
            -f64::NAN,
            f64::NEG_INFINITY,
            -1e300,
            f64::MIN,
            -0.0,
            0.0,
        ] {
            assert_eq!(tr.at(t), start, "{t}");
        }
        for t in [
            1.0,
            1.0 + 1e-12,
            1e6,
            1e19,
            1.8446744073709552e19,
            1e300,
            f64::MAX,
            f64::INFINITY,
        ] {
            assert_eq!(tr.at(t), end, "{t}");
        }
        // The metrics window (0, 1] of the whole line: the saturated time decides.
        let mut window = tr.clone();
        window.measure = (0.25, 0.75);
        assert!(!window.in_measure(f64::NAN));
        assert!(!window.in_measure(f64::INFINITY));
        assert!(window.in_measure(0.5));
        assert!(
            tr.in_measure(f64::NAN),
            "NaN is the start, inside a window from 0"
        );
        assert!(
            tr.in_measure(f64::INFINITY),
            "inf is the end, inside a window to the end"
        );
        assert!(tr.in_measure(-5.0));
        // A single sample (or none, for a trajectory built by hand) is held at any time.
        let one = Trajectory {
            samples: vec![[1.0, 2.0, 3.0]],
            ..tr.clone()
        };
        for t in [f64::NAN, f64::INFINITY, -1.0, 0.0, 0.3, 1e300] {
            assert_eq!(one.at(t), [1.0, 2.0, 3.0]);
        }
        let none = Trajectory {
            samples: vec![],
            ..tr.clone()
        };
        assert_eq!(none.at(f64::INFINITY), [0.0; 3]);
        // A bad sample period built by hand holds the start rather than dividing by zero.
        for dt in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let odd = Trajectory { dt, ..tr.clone() };
            for t in [f64::NAN, 0.5, f64::INFINITY] {
                let p = odd.at(t);
                assert!(p == start || p == end, "dt {dt}, t {t}: {p:?}");
            }
        }
    }

    proptest::proptest! {
        #![proptest_config(crate::test_frames::proptest_config(1000, 0x7e57_0001))]

        /// Any bit pattern as a time (NaN, infinities, subnormals, huge) gives a pose inside
        /// the samples' bounds, the one at the saturated time.
        #[test]
        fn at_is_total_and_bounded(bits in proptest::prelude::any::<u64>(), scale in -3i32..3) {
            let tr = line();
            let t = f64::from_bits(bits);
            let t2 = t * 10f64.powi(-300 * scale.signum());
            for t in [t, t2] {
                let p = tr.at(t);
                proptest::prop_assert_eq!(p, tr.at(tr.clamp_time(t)));
                for (i, hi) in [2.0, 4.0, 6.0].into_iter().enumerate() {
                    proptest::prop_assert!(p[i] >= 0.0 && p[i] <= hi, "{} -> {:?}", t, p);
                }
                let (k, f) = grid_position(tr.samples.len(), tr.dt, t);
                proptest::prop_assert!(k < tr.samples.len() && (0.0..1.0).contains(&f));
                proptest::prop_assert!(f == 0.0 || k + 1 < tr.samples.len());
            }
        }
    }

    #[test]
    fn units_round_trip() {
        assert!((Unit::Deg.to_si(180.0) - std::f64::consts::PI).abs() < 1e-15);
        assert!((Unit::Mm.from_si(Unit::Mm.to_si(12.5)) - 12.5).abs() < 1e-12);
    }
}
