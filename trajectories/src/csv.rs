//! Trajectories from and to CSV text.
//!
//! Format: a header `t_s,<axis>,<axis>,<axis>` with the rig's three task axes in order (e.g.
//! `t_s,roll_deg,pitch_deg,heave_mm`), then one row per pose: time in seconds and the pose in
//! the axes' edge units (degrees, millimetres), as **absolute** coordinates (MaPaMan-I's
//! `heave_mm` is the height, 220 at home). Spaces around fields are allowed; blank lines and
//! lines starting with `#` are skipped anywhere. Rows need not be uniformly spaced: they are
//! resampled onto the 1 ms grid.

use std::fmt::Write as _;

use crate::shapes::intervals;
use crate::{TaskFrame, Trajectory, TrajectoryError, SAMPLE_DT};

/// Most data rows a CSV trajectory may have.
pub const MAX_CSV_ROWS: usize = 1_000_000;

/// Longest time allowed between two successive rows, s.
const MAX_GAP_S: f64 = 1.0;

/// Latest time a row may have, s (the longest trajectory).
const MAX_TIME_S: f64 = 3600.0;

/// Longest piece of user text quoted in an error message, characters.
const QUOTE_CHARS: usize = 60;

/// Parses a CSV trajectory for `frame` and resamples it by linear interpolation onto the uniform
/// [`SAMPLE_DT`] grid from `t = 0`, holding the first row's pose before the first row's time.
/// The result is called `name`; its metrics window runs from the first row's time to the last's.
///
/// Format: a header `t_s,<axis>,<axis>,<axis>` with the frame's three axis names in order (e.g.
/// `t_s,roll_deg,pitch_deg,heave_mm`), then one row per pose: time in seconds and the pose in the
/// axes' edge units (degrees, millimetres) as absolute coordinates (MaPaMan-I's `heave_mm` is
/// the height, 220 at home). Spaces around fields are allowed; blank lines and lines starting
/// with `#` are skipped; a UTF-8 byte-order mark is ignored.
///
/// Every problem is a [`TrajectoryError::Csv`] naming the line (1-based, counting skipped
/// lines) and, for a bad value, the column: a header that is not `t_s` and the frame's axes, a
/// row with the wrong number of fields, a value that is not a finite number, a negative first
/// time, times that do not increase strictly, a gap of more than 1 s between rows, a time after
/// 3600 s, more than [`MAX_CSV_ROWS`] rows, or fewer than two. Never panics.
pub fn from_csv(text: &str, frame: &TaskFrame, name: &str) -> Result<Trajectory, TrajectoryError> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let columns: [&str; 4] = [
        "t_s",
        frame.axes[0].name,
        frame.axes[1].name,
        frame.axes[2].name,
    ];
    let expected_header = columns.join(",");
    // The `csv` crate splits records and fields and counts lines. Quoting stays off: the format
    // is bare numbers, so a `"` is part of a (bad) value as it always was, and the fields of a
    // record joined by `,` are its line again, which the blank-line and comment rule reads.
    let mut reader = ::csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .quoting(false)
        .terminator(::csv::Terminator::Any(b'\n'))
        .from_reader(text.as_bytes());
    let mut records = reader.records().filter_map(|r| match r {
        Ok(rec) => {
            let line = record_line(text, rec.position());
            let joined = rec.iter().collect::<Vec<_>>().join(",");
            let l = joined.trim();
            (!l.is_empty() && !l.starts_with('#')).then_some(Ok((line, rec)))
        }
        Err(e) => {
            let line = e.position().map_or(1, |p| p.line());
            let line = usize::try_from(line).unwrap_or(usize::MAX);
            Some(Err(csv_error(
                line,
                format!("unreadable: {}", quote(&e.to_string())),
            )))
        }
    });

    let Some(first) = records.next() else {
        return Err(csv_error(
            1,
            format!("no header; expected `{expected_header}`"),
        ));
    };
    let (header_line, header) = first?;
    let header_ok = header.iter().map(str::trim).eq(columns.iter().copied());
    if !header_ok {
        let found: Vec<&str> = header.iter().collect();
        return Err(csv_error(
            header_line,
            format!(
                "the header must be `{expected_header}`, found `{}`",
                quote(found.join(",").trim())
            ),
        ));
    }

    let mut times: Vec<f64> = Vec::new();
    let mut poses: Vec<[f64; 3]> = Vec::new();
    let mut last_line = header_line;
    for record in records {
        let (line, row) = record?;
        last_line = line;
        if times.len() == MAX_CSV_ROWS {
            return Err(csv_error(line, format!("more than {MAX_CSV_ROWS} rows")));
        }
        let count = row.len();
        if count != 4 {
            return Err(csv_error(
                line,
                format!("expected 4 fields ({expected_header}), found {count}"),
            ));
        }
        let mut values = [0.0; 4];
        for (j, field) in row.iter().enumerate().take(4) {
            values[j] = number(line, columns[j], field.trim())?;
        }
        let t = values[0];
        match times.last() {
            None if t < 0.0 => {
                return Err(csv_error(
                    line,
                    format!("column `t_s`: the first time must not be negative, found {t}"),
                ));
            }
            None => {}
            Some(&prev) if t <= prev => {
                return Err(csv_error(
                    line,
                    format!(
                        "column `t_s`: time must increase strictly from row to row, \
                         but {t} follows {prev}"
                    ),
                ));
            }
            Some(&prev) if t - prev > MAX_GAP_S => {
                return Err(csv_error(
                    line,
                    format!(
                        "column `t_s`: {} s after the previous row; rows must be at most \
                         {MAX_GAP_S} s apart",
                        t - prev
                    ),
                ));
            }
            Some(_) => {}
        }
        if t > MAX_TIME_S {
            return Err(csv_error(
                line,
                format!(
                    "column `t_s`: time {t} s is past the {MAX_TIME_S} s limit on a \
                     trajectory's duration"
                ),
            ));
        }
        times.push(t);
        poses.push(std::array::from_fn(|i| {
            frame.axes[i].unit.to_si(values[i + 1])
        }));
    }
    if times.len() < 2 {
        return Err(csv_error(
            last_line,
            format!("{} data row(s); a trajectory needs at least 2", times.len()),
        ));
    }

    let (first_t, last_t) = (times[0], times[times.len() - 1]);
    let samples = resample(&times, &poses);
    Ok(Trajectory {
        name: name.to_string(),
        dt: SAMPLE_DT,
        samples,
        measure: (first_t, last_t),
    })
}

/// Linear interpolation of `poses` at `times` (≥ 2 rows, strictly increasing, first ≥ 0) onto
/// the 1 ms grid from 0 to the last time, held before the first row.
fn resample(times: &[f64], poses: &[[f64; 3]]) -> Vec<[f64; 3]> {
    let last_t = times[times.len() - 1];
    let n = intervals(last_t);
    let mut out = Vec::with_capacity(n + 1);
    let mut j = 0;
    for k in 0..=n {
        let t = if k == n {
            last_t
        } else {
            (k as f64 * SAMPLE_DT).min(last_t)
        };
        if t <= times[0] {
            out.push(poses[0]);
            continue;
        }
        // Invariant after the loop: times[j] < t <= times[j + 1].
        while j + 2 < times.len() && times[j + 1] < t {
            j += 1;
        }
        let (t0, t1) = (times[j], times[j + 1]);
        let f = ((t - t0) / (t1 - t0)).clamp(0.0, 1.0);
        let (a, b) = (poses[j], poses[j + 1]);
        out.push(std::array::from_fn(|i| a[i] + f * (b[i] - a[i])));
    }
    out
}

fn number(line: usize, column: &str, field: &str) -> Result<f64, TrajectoryError> {
    match field.parse::<f64>() {
        Ok(v) if v.is_finite() => Ok(v),
        Ok(_) => Err(csv_error(
            line,
            format!(
                "column `{column}`: `{}` is not a finite number",
                quote(field)
            ),
        )),
        Err(_) if field.is_empty() => Err(csv_error(
            line,
            format!("column `{column}`: the value is missing"),
        )),
        Err(_) => Err(csv_error(
            line,
            format!("column `{column}`: `{}` is not a number", quote(field)),
        )),
    }
}

/// The 1-based line a record starts on. The reader's position is where it began reading, before
/// the empty lines it skips, so those are counted on top.
fn record_line(text: &str, pos: Option<&::csv::Position>) -> usize {
    let Some(pos) = pos else { return 1 };
    let byte = usize::try_from(pos.byte()).unwrap_or(usize::MAX);
    let skipped = text
        .as_bytes()
        .get(byte..)
        .map_or(0, |rest| rest.iter().take_while(|&&b| b == b'\n').count());
    usize::try_from(pos.line())
        .unwrap_or(usize::MAX)
        .saturating_add(skipped)
}

fn csv_error(line: usize, message: String) -> TrajectoryError {
    TrajectoryError::Csv { line, message }
}

/// `s` as it is quoted in an error message: control characters escaped (`\0`, `\n`,
/// `\u{1b}`), so that user text can neither split the message nor send escape sequences to a
/// terminal, then cut to [`QUOTE_CHARS`] characters (with `...`) so that messages stay
/// readable.
pub fn quote(s: &str) -> String {
    let mut out = String::new();
    let mut shown = 0;
    for c in s.chars() {
        if shown >= QUOTE_CHARS {
            out.push_str("...");
            break;
        }
        if c.is_control() {
            let escaped = c.escape_debug();
            shown += escaped.len();
            out.extend(escaped);
        } else {
            shown += 1;
            out.push(c);
        }
    }
    out
}

/// Writes `tr` as CSV for `frame` in the format [`from_csv`] reads: the header, then every
/// `every`-th sample (`0` counts as `1`) and always the last one, time rounded to the
/// nanosecond, values in the axes' edge units with as many digits as it takes to read them back
/// exactly. With `every = 1`, `from_csv(&to_csv(tr, frame, 1), ..)` gives `tr`'s samples back
/// (to rounding in the unit conversions) when `tr.dt` is [`SAMPLE_DT`].
pub fn to_csv(tr: &Trajectory, frame: &TaskFrame, every: usize) -> String {
    let every = every.max(1);
    let mut out = String::with_capacity(64 + tr.samples.len() / every * 48);
    out.push_str("t_s");
    for axis in &frame.axes {
        out.push(',');
        out.push_str(axis.name);
    }
    out.push('\n');
    let last = tr.samples.len().saturating_sub(1);
    for (k, p) in tr.samples.iter().enumerate() {
        if k % every != 0 && k != last {
            continue;
        }
        let t = (k as f64 * tr.dt * 1e9).round() / 1e9;
        let [a, b, c] = frame.axes;
        // Writing to a String cannot fail.
        let _ = writeln!(
            out,
            "{t},{},{},{}",
            a.unit.from_si(p[0]),
            b.unit.from_si(p[1]),
            c.unit.from_si(p[2])
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_frames::{mapaman, rrr3};
    use proptest::prelude::*;

    const HEADER: &str = "t_s,roll_deg,pitch_deg,heave_mm\n";

    /// Parses `text` for MaPaMan-I and checks that it fails on `line` with a message that
    /// contains `needle`.
    fn check_error(text: &str, line: usize, needle: &str) {
        match from_csv(text, &mapaman(), "x") {
            Err(TrajectoryError::Csv { line: l, message }) => {
                assert_eq!(l, line, "{message}");
                assert!(message.contains(needle), "`{message}` lacks `{needle}`");
            }
            other => panic!("expected a CSV error for {text:?}, got {other:?}"),
        }
    }

    #[test]
    fn reads_absolute_edge_units_and_resamples() {
        let text = "# a comment\n t_s , roll_deg , pitch_deg , heave_mm \r\n\
                    0.5,10,-2,220\n\n# another\n1.5, 20, 0, 230\n2.0,20,0,230\n";
        let tr = from_csv(text, &mapaman(), "up").unwrap();
        assert_eq!(tr.name, "up");
        assert_eq!(tr.dt, SAMPLE_DT);
        assert_eq!(tr.samples.len(), 2001);
        assert_eq!(tr.measure, (0.5, 2.0));
        // Held before the first row.
        assert_eq!(
            tr.samples[0],
            [10f64.to_radians(), (-2f64).to_radians(), 0.22]
        );
        assert_eq!(tr.samples[500], tr.samples[0]);
        // Half-way between the first two rows.
        let mid = tr.samples[1000];
        assert!((mid[0] - 15f64.to_radians()).abs() < 1e-12);
        assert!((mid[1] - (-1f64).to_radians()).abs() < 1e-12);
        assert!((mid[2] - 0.225).abs() < 1e-12);
        assert_eq!(tr.samples[2000], [20f64.to_radians(), 0.0, 0.23]);
    }

    #[test]
    fn uses_the_frames_own_axes() {
        let text = "t_s,x_mm,y_mm,alpha_deg\n0,0,0,0\n0.01,1,2,3\n";
        let tr = from_csv(text, &rrr3(), "r").unwrap();
        assert_eq!(tr.samples.len(), 11);
        let last = tr.samples[10];
        assert!((last[0] - 0.001).abs() < 1e-15 && (last[1] - 0.002).abs() < 1e-15);
        assert!((last[2] - 3f64.to_radians()).abs() < 1e-15);
        // MaPaMan's header is wrong for the 3-RRR.
        assert!(from_csv(&format!("{HEADER}0,0,0,0\n1,0,0,0\n"), &rrr3(), "r").is_err());
    }

    #[test]
    fn rejects_bad_files_naming_line_and_column() {
        check_error("", 1, "no header");
        check_error("# only a comment\n\n", 1, "no header");
        check_error(
            "t_s,roll_deg,heave_mm,pitch_deg\n0,0,0,220\n",
            1,
            "header must be",
        );
        check_error("t_s,roll_deg,pitch_deg\n", 1, "header must be");
        check_error(
            &format!("{HEADER}0,0,0,220\n1,0,0\n"),
            3,
            "expected 4 fields",
        );
        check_error(&format!("{HEADER}0,0,0,220,\n"), 2, "found 5");
        check_error(
            &format!("{HEADER}0,0,abc,220\n"),
            2,
            "column `pitch_deg`: `abc`",
        );
        check_error(
            &format!("{HEADER}0,0,,220\n"),
            2,
            "column `pitch_deg`: the value",
        );
        check_error(
            &format!("{HEADER}0,inf,0,220\n"),
            2,
            "`roll_deg`: `inf` is not a finite",
        );
        check_error(&format!("{HEADER}0,0,0,NaN\n"), 2, "`heave_mm`");
        check_error(&format!("{HEADER}-0.5,0,0,220\n1,0,0,220\n"), 2, "negative");
        check_error(
            &format!("{HEADER}0,0,0,220\n1,0,0,220\n1,0,0,220\n"),
            4,
            "increase",
        );
        check_error(
            &format!("{HEADER}0,0,0,220\n1,0,0,220\n0.5,0,0,220\n"),
            4,
            "increase",
        );
        check_error(
            &format!("{HEADER}0,0,0,220\n\n1.5,0,0,220\n"),
            4,
            "at most 1 s apart",
        );
        // Lines count every skipped line: blank, `\r` alone, comments, before the header too.
        check_error(
            &format!("\n\n{HEADER}\n\n0,0,0,220\n\r\n# c\n\n1.5,0,0,220\n"),
            10,
            "at most 1 s apart",
        );
        check_error(&format!("{HEADER}0,0,0,220\n"), 2, "1 data row");
        check_error(HEADER, 1, "0 data row");
        check_error(
            &format!("{HEADER}3600.5,0,0,220\n3601,0,0,220\n"),
            2,
            "3600 s limit",
        );
    }

    #[test]
    fn rejects_a_trajectory_longer_than_an_hour() {
        let mut text = String::from(HEADER);
        for k in 0..=3601 {
            let _ = writeln!(text, "{k},0,0,220");
        }
        check_error(&text, 3603, "3600 s limit");
    }

    #[test]
    fn rejects_too_many_rows() {
        let mut text = String::from(HEADER);
        for k in 0..=MAX_CSV_ROWS {
            let _ = writeln!(text, "{},0,0,220", k as f64 * 1e-3);
        }
        check_error(&text, MAX_CSV_ROWS + 2, "more than 1000000 rows");
    }

    #[test]
    fn round_trips_through_to_csv() {
        let frame = mapaman();
        let tr = "sine:axis=pitch_deg,amplitude=7,freq_hz=0.7,cycles=2"
            .parse::<crate::Spec>()
            .unwrap()
            .build(&frame)
            .unwrap();
        let text = to_csv(&tr, &frame, 1);
        assert!(text.starts_with(HEADER));
        assert_eq!(text.lines().count(), tr.samples.len() + 1);
        let back = from_csv(&text, &frame, &tr.name).unwrap();
        assert_eq!(back.samples.len(), tr.samples.len());
        assert_eq!(back.measure, (0.0, tr.duration()));
        for (a, b) in tr.samples.iter().zip(&back.samples) {
            for i in 0..3 {
                assert!((a[i] - b[i]).abs() < 1e-12, "{a:?} {b:?}");
            }
        }
        // Every 10th sample, and always the last: linear interpolation in between.
        let text = to_csv(&tr, &frame, 10);
        assert_eq!(
            text.lines().count(),
            1 + (tr.samples.len() - 1).div_ceil(10) + 1
        );
        let back = from_csv(&text, &frame, "x").unwrap();
        assert_eq!(back.samples.len(), tr.samples.len());
        let worst = tr
            .samples
            .iter()
            .zip(&back.samples)
            .map(|(a, b)| (a[1] - b[1]).abs())
            .fold(0.0, f64::max);
        // Chord error h²/8 · max|x''|: (10 ms)² / 8 · 7° (2π 0.7 Hz)², about 3e-5 rad.
        assert!(worst < 6e-5, "{worst}");
    }

    #[test]
    fn to_csv_writes_the_last_sample_and_treats_every_0_as_1() {
        let frame = rrr3();
        let tr = Trajectory {
            name: "t".into(),
            dt: SAMPLE_DT,
            samples: vec![[0.0; 3], [0.001, 0.0, 0.0], [0.002, 0.0, 0.0]],
            measure: (0.0, 0.002),
        };
        assert_eq!(
            to_csv(&tr, &frame, 0),
            "t_s,x_mm,y_mm,alpha_deg\n0,0,0,0\n0.001,1,0,0\n0.002,2,0,0\n"
        );
        assert_eq!(
            to_csv(&tr, &frame, 5),
            "t_s,x_mm,y_mm,alpha_deg\n0,0,0,0\n0.002,2,0,0\n"
        );
    }

    /// Found by the property tests (and the fuzz targets): a header or a value with a control
    /// character was echoed raw into the error message, so an ESC sequence reached the
    /// user's terminal and a NUL or line break split the message.
    #[test]
    fn errors_escape_control_characters() {
        assert_eq!(quote("a\u{1b}[31mb\0c\r\n"), "a\\u{1b}[31mb\\0c\\r\\n");
        assert_eq!(quote("tab\there é"), "tab\\there é");
        let e = from_csv("\0", &mapaman(), "x").unwrap_err().to_string();
        assert!(e.ends_with("found `\\0`"), "{e}");
        let e = from_csv(&format!("{HEADER}0,\u{1b}[2J,0,220\n"), &mapaman(), "x")
            .unwrap_err()
            .to_string();
        assert!(e.contains("`\\u{1b}[2J` is not a number"), "{e}");
        assert!(!e.chars().any(char::is_control));
        // Cut after the escaping, still on a char boundary.
        let long = "\u{7}".repeat(100);
        assert!(quote(&long).ends_with("..."));
        assert!(quote(&long).chars().count() <= QUOTE_CHARS + 3);
    }

    #[test]
    fn quote_cuts_long_text_on_a_char_boundary() {
        assert_eq!(quote("abc"), "abc");
        let long = "é".repeat(100);
        assert_eq!(quote(&long), format!("{}...", "é".repeat(QUOTE_CHARS)));
    }

    /// A token that is sometimes a good number and often not.
    fn token() -> impl Strategy<Value = String> {
        prop_oneof![
            (-1e4f64..1e4).prop_map(|v| v.to_string()),
            Just(String::new()),
            Just("inf".to_string()),
            Just("-0".to_string()),
            Just("1e400".to_string()),
            "[ 0-9eE.+-]{0,8}",
        ]
    }

    /// The CSV parser's contract on any text, as the fuzz target `csv_parse` checks it: a
    /// `Csv` error on a line of the text whose message is one sentence (no control
    /// characters, bounded length), or a trajectory of finite samples that survives
    /// `to_csv` → `from_csv`.
    fn check_contract(text: &str, frame: &crate::TaskFrame) -> Result<(), TestCaseError> {
        match from_csv(text, frame, "x") {
            Err(e) => {
                let TrajectoryError::Csv { line, message } = &e else {
                    return Err(TestCaseError::fail(format!("not a CSV error: {e:?}")));
                };
                prop_assert!(*line >= 1 && *line <= text.lines().count().max(1));
                prop_assert!(!message.is_empty());
                let s = e.to_string();
                prop_assert!(!s.chars().any(char::is_control), "{:?}", s);
                prop_assert!(s.chars().count() < 400, "{:?}", s);
            }
            Ok(tr) => {
                prop_assert!(tr.samples.len() >= 2);
                prop_assert!(tr.samples.iter().flatten().all(|v| v.is_finite()));
                prop_assert!(tr.measure.0 <= tr.measure.1);
                prop_assert!(tr.measure.1 <= tr.duration() + 1e-9);
                let back = from_csv(&to_csv(&tr, frame, 1), frame, "x");
                prop_assert!(back.is_ok(), "{:?}", back);
                let back = back.unwrap();
                prop_assert_eq!(back.samples.len(), tr.samples.len());
                for (a, b) in tr.samples.iter().zip(&back.samples) {
                    for i in 0..3 {
                        prop_assert!((a[i] - b[i]).abs() <= 1e-9 * a[i].abs().max(1.0));
                    }
                }
            }
        }
        Ok(())
    }

    proptest! {
        #![proptest_config(crate::test_frames::proptest_config(512, 0xc5f_0001))]

        #[test]
        fn arbitrary_text_never_panics(text in "(?s).{0,400}") {
            check_contract(&text, &mapaman())?;
            check_contract(&format!("{HEADER}{text}"), &mapaman())?;
            check_contract(&format!("t_s,x_mm,y_mm,alpha_deg\n{text}"), &rrr3())?;
        }

        #[test]
        fn arbitrary_rows_never_panic(rows in prop::collection::vec(
            prop::collection::vec(token(), 0..6), 0..30)
        ) {
            let mut text = String::from(HEADER);
            for row in &rows {
                text.push_str(&row.join(","));
                text.push('\n');
            }
            check_contract(&text, &mapaman())?;
        }

        #[test]
        fn good_rows_resample_within_their_bounds(
            start in 0.0f64..2.0,
            rows in prop::collection::vec((1e-4f64..1.0, -30.0f64..30.0), 2..40)
        ) {
            let mut text = String::from(HEADER);
            let mut t = start;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for (i, (step, roll)) in rows.iter().enumerate() {
                if i > 0 {
                    t += step;
                }
                lo = lo.min(*roll);
                hi = hi.max(*roll);
                let _ = writeln!(text, "{t},{roll},0,220");
            }
            let tr = from_csv(&text, &mapaman(), "x").unwrap();
            prop_assert_eq!(tr.samples.len(), intervals(t) + 1);
            prop_assert_eq!(tr.measure, (start, t));
            for p in &tr.samples {
                let roll = p[0].to_degrees();
                prop_assert!(roll >= lo - 1e-9 && roll <= hi + 1e-9);
                prop_assert!((p[2] - 0.22).abs() < 1e-15);
            }
            let last = rows[rows.len() - 1].1.to_radians();
            prop_assert!((tr.samples[tr.samples.len() - 1][0] - last).abs() < 1e-12);
        }
    }
}
