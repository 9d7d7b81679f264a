//! Task frames of the two rigs as the `controller` crate describes them, for this crate's tests.

use crate::{Axis, TaskFrame, Unit};

/// MaPaMan-I: roll, pitch, heave; home at level, 220 mm high.
pub(crate) fn mapaman() -> TaskFrame {
    TaskFrame {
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
        home: [0.0, 0.0, 0.22],
    }
}

/// Planar 3-RRR: x, y, alpha; home at the base centroid.
pub(crate) fn rrr3() -> TaskFrame {
    TaskFrame {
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
        home: [0.0, 0.0, 0.0],
    }
}

/// The property tests' configuration: `cases` cases from a fixed seed, so that every run of
/// the test command checks the same inputs; no failure files written.
pub(crate) fn proptest_config(cases: u32, seed: u64) -> proptest::test_runner::Config {
    proptest::test_runner::Config {
        cases,
        rng_seed: proptest::test_runner::RngSeed::Fixed(seed),
        failure_persistence: None,
        ..proptest::test_runner::Config::default()
    }
}
