//! Backlash estimates (`controller::backlash`) at the edge: over a stored trial's series, a
//! CSV of samples (the `samples.csv` download, or any file with its columns), an MCAP
//! recording (a trial's or a live run's), and the live run, which the hub feeds as telemetry
//! arrives ([`LiveBacklash`]). Each series (a repeat, a strategy, a recorded topic) is its own:
//! no reversal pairs across two of them; their estimates combine.

use crate::doc::series::Series;
use crate::doc::wire::BacklashReport;
use crate::store::Store;
use controller::backlash::{Config, Observer};
use controller::live::Telemetry;
use controller::params::PlantParams;
use controller::rig::RigKind;
use serde::Deserialize;
use std::collections::BTreeMap;

/// Why an estimate could not be read from a file or a stored trial.
#[derive(Debug, thiserror::Error)]
pub enum BacklashError {
    /// The CSV file has no header.
    #[error("the CSV file is empty")]
    Empty,
    /// The CSV header has no time column.
    #[error("the CSV header has no `t_s` column")]
    NoTime,
    /// The CSV header lacks joint channels.
    #[error("the CSV header lacks {0} (the samples.csv columns of a MaPaMan-I series)")]
    Columns(String),
    /// A row of another length than the header.
    #[error("line {line}: {found} fields where the header has {header}")]
    Fields {
        /// 1-based line.
        line: u64,
        /// Fields in the row.
        found: usize,
        /// Fields in the header.
        header: usize,
    },
    /// A field that is not a number.
    #[error("line {line}, column {column}: `{text}` is not a number")]
    Number {
        /// 1-based line.
        line: u64,
        /// The column's name.
        column: String,
        /// The field, quoted for a terminal.
        text: String,
    },
    /// The CSV reader failed (not UTF-8, a broken quote).
    #[error("a broken CSV file: {0}")]
    Csv(#[from] csv::Error),
    /// Not MCAP.
    #[error("not an MCAP file ({0})")]
    NotMcap(String),
    /// A broken MCAP file.
    #[error("a broken MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A joints or controller message that is not their JSON.
    #[error("a message on {topic} is not the console's JSON: {source}")]
    Message {
        /// Its topic.
        topic: String,
        /// Why.
        source: serde_json::Error,
    },
    /// The recording has no joint topic.
    #[error("the MCAP file has no /joints topic")]
    NoJoints,
    /// The store failed.
    #[error(transparent)]
    Store(#[from] crate::store::StoreError),
}

/// Why a rig has nothing to estimate from.
pub fn unsupported(kind: RigKind) -> Option<String> {
    match kind {
        RigKind::Mapaman => None,
        RigKind::Rrr3 => Some(
            "the 3-RRR has no link-side joint encoders (only the motor encoders and the \
             tablet), so its backlash cannot be read from encoder hysteresis"
                .into(),
        ),
    }
}

/// The channels a series needs, per joint: motor, link (rocker) and voltage.
fn columns(k: usize) -> [String; 3] {
    let j = k + 1;
    [
        format!("j{j}_motor_deg"),
        format!("j{j}_rocker_deg"),
        format!("u{j}_v"),
    ]
}

/// Every column the estimate reads.
pub fn needed() -> Vec<String> {
    (0..3).flat_map(columns).collect()
}

/// Feeds one series of columns (time in s, angles in degrees, voltages in V).
pub fn feed_columns(obs: &mut Observer, t: &[f64], col: impl Fn(&str) -> Option<Vec<f64>>) {
    let cols: Vec<Option<Vec<f64>>> = needed().iter().map(|n| col(n)).collect();
    obs.break_series();
    for i in 0..t.len() {
        let v = |c: usize| {
            cols[c]
                .as_ref()
                .and_then(|x| x.get(i).copied())
                .unwrap_or(f64::NAN)
        };
        let motor = [0, 1, 2].map(|k| v(3 * k).to_radians());
        let link = [0, 1, 2].map(|k| v(3 * k + 1).to_radians());
        let u = [0, 1, 2].map(|k| v(3 * k + 2));
        obs.push(t[i], motor, link, u);
    }
}

/// Feeds a decoded series.
pub fn feed_series(obs: &mut Observer, s: &Series) {
    feed_columns(obs, &s.t_s, |name| {
        s.col(name)
            .map(|c| c.iter().map(|&v| f64::from(v)).collect())
    });
}

/// The nominal plant of a stored trial: its preset with its plant overrides. Only these two
/// members of the stored request are read (a request of any release has them or lacks them);
/// one that cannot be read is the first release's plant.
fn trial_plant(kind: RigKind, request: &str) -> PlantParams {
    #[derive(Deserialize, Default)]
    struct PlantOf {
        preset: Option<String>,
        #[serde(default)]
        overrides: BTreeMap<String, f64>,
    }
    let req: PlantOf = serde_json::from_str(request).unwrap_or_default();
    let mut p = controller::presets::preset(req.preset.as_deref().unwrap_or("ideal"))
        .map(|p| p.params(kind))
        .unwrap_or_else(|_| PlantParams::ideal(kind));
    for (k, x) in &req.overrides {
        // `STRATEGY.GAIN` overrides are gains, not plant parameters.
        if !k.contains('.') {
            let _ = p.set(k, *x);
        }
    }
    p
}

/// The estimate over every committed repeat of a stored trial (`Ok(None)`: no such trial).
pub fn of_trial(
    store: &Store,
    kind: RigKind,
    id: i64,
) -> Result<Option<BacklashReport>, BacklashError> {
    let Some(row) = store.trial(id)? else {
        return Ok(None);
    };
    let mut obs = Observer::new(Config::of(&trial_plant(kind, &row.request)));
    let names = needed();
    let only: Vec<&str> = names.iter().map(String::as_str).collect();
    for r in store.repeats(id)? {
        if let Some(s) = store.series(kind, id, &r.strategy, r.repeat, Some(&only))? {
            feed_series(&mut obs, &s);
        }
    }
    Ok(Some(BacklashReport::new(
        format!("trial {id}"),
        obs.samples(),
        &obs.estimate(),
    )))
}

/// A stored live run's estimate, or why there is none.
#[derive(Debug)]
pub enum RunEstimate {
    /// No run of that id on this rig.
    NoRun,
    /// The run is stored, its samples are not (only the newest runs keep theirs).
    NoSamples,
    /// The estimate over its samples.
    Report(BacklashReport),
}

/// The estimate over a stored live run's samples (the run's tape, 100 Hz at first), with
/// `params` as the nominal plant: a run's document does not store the plant, so the caller
/// gives the one the run ran on (the console's own, as the live estimate takes).
pub fn of_run(
    store: &Store,
    kind: RigKind,
    params: &PlantParams,
    id: u64,
) -> Result<RunEstimate, BacklashError> {
    if store.run_doc(id, kind.name())?.is_none() {
        return Ok(RunEstimate::NoRun);
    }
    let names = needed();
    let only: Vec<&str> = names.iter().map(String::as_str).collect();
    let Some(s) = store.run_series(kind, id, Some(&only))? else {
        return Ok(RunEstimate::NoSamples);
    };
    let mut obs = Observer::new(Config::of(params));
    feed_series(&mut obs, &s);
    Ok(RunEstimate::Report(BacklashReport::new(
        format!("run {id}"),
        obs.samples(),
        &obs.estimate(),
    )))
}

/// Largest CSV file read, bytes.
pub const MAX_FILE: u64 = 1 << 30;

/// The estimate over a CSV of samples: a header row naming `t_s` and the joint channels (as
/// `samples.csv` does); rows split into series by `strategy` and `repeat` when present. An
/// empty field is a missing value (NaN).
pub fn of_csv(obs: &mut Observer, text: &str) -> Result<(), BacklashError> {
    let mut rd = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .flexible(true)
        .from_reader(text.as_bytes());
    let names: Vec<String> = rd.headers()?.iter().map(str::to_string).collect();
    if names.is_empty() {
        return Err(BacklashError::Empty);
    }
    let at = |n: &str| names.iter().position(|x| x == n);
    let t_col = at("t_s").ok_or(BacklashError::NoTime)?;
    let missing: Vec<String> = needed().into_iter().filter(|n| at(n).is_none()).collect();
    if !missing.is_empty() {
        return Err(BacklashError::Columns(missing.join(", ")));
    }
    let key_cols = [at("strategy"), at("repeat")];
    let idx: Vec<usize> = needed().iter().filter_map(|n| at(n)).collect();
    // Series in order of first appearance, each in its own columns.
    let mut order: Vec<String> = Vec::new();
    let mut series: BTreeMap<String, (Vec<f64>, Vec<Vec<f64>>)> = BTreeMap::new();
    let mut lines = Lines::default();
    for rec in rd.records() {
        let rec = rec?;
        // A line of blanks only (trimmed to one empty field) is no row, as an empty line.
        if rec.iter().all(str::is_empty) {
            continue;
        }
        let line = lines.of(text, rec.position());
        if rec.len() != names.len() {
            return Err(BacklashError::Fields {
                line,
                found: rec.len(),
                header: names.len(),
            });
        }
        let num = |c: usize| -> Result<f64, BacklashError> {
            let s = &rec[c];
            if s.is_empty() {
                return Ok(f64::NAN);
            }
            s.parse::<f64>().map_err(|_| BacklashError::Number {
                line,
                column: names[c].clone(),
                text: trajectories::quote(s),
            })
        };
        let key: String = key_cols
            .iter()
            .map(|c| c.map_or("", |c| &rec[c]))
            .collect::<Vec<_>>()
            .join("/");
        let e = series.entry(key.clone()).or_insert_with(|| {
            order.push(key);
            (Vec::new(), vec![Vec::new(); idx.len()])
        });
        e.0.push(num(t_col)?);
        for (j, &c) in idx.iter().enumerate() {
            e.1[j].push(num(c)?);
        }
    }
    let wanted = needed();
    for key in &order {
        let (t, cols) = &series[key];
        feed_columns(obs, t, |n| {
            wanted.iter().position(|w| w == n).map(|j| cols[j].clone())
        });
    }
    Ok(())
}

/// Line numbers of the CSV reader's records. The reader's own `Position::line` does not count
/// the empty lines it skips before a record; its byte offset is where it started reading (those
/// empty lines included), so the record's line is counted from there, past them.
#[derive(Default)]
struct Lines {
    byte: usize,
    line: u64,
}

impl Lines {
    /// The 1-based line the record at `pos` starts on (0 if the reader gave no position).
    fn of(&mut self, text: &str, pos: Option<&csv::Position>) -> u64 {
        let Some(at) = pos.map(|p| p.byte() as usize) else {
            return 0;
        };
        let bytes = text.as_bytes();
        let rest = bytes.get(at..).unwrap_or_default();
        let start = at
            + rest
                .iter()
                .take_while(|&&b| b == b'\n' || b == b'\r')
                .count();
        let from = self.byte.min(start);
        self.line += bytes[from..start].iter().filter(|&&b| b == b'\n').count() as u64;
        self.byte = start;
        self.line + 1
    }
}

/// One leg of a recording's `/joints` or `/controller` message (what a message lacks, or has
/// as null, is a missing value).
#[derive(Deserialize, Default)]
struct Leg {
    motor_deg: Option<f64>,
    rocker_deg: Option<f64>,
    voltage_v: Option<f64>,
}

/// A recording's `/joints` or `/controller` message: its three legs (a leg missing or null
/// is missing values).
#[derive(Deserialize)]
struct Legs {
    #[serde(default)]
    leg1: Option<Leg>,
    #[serde(default)]
    leg2: Option<Leg>,
    #[serde(default)]
    leg3: Option<Leg>,
}

/// The estimate over an MCAP recording: every `.../joints` topic with its `.../controller`
/// topic (a trial's strategies and repeats, or a live run's one), matched by log time.
pub fn of_mcap(obs: &mut Observer, bytes: &[u8]) -> Result<(), BacklashError> {
    type Row = ([f64; 3], [f64; 3], [f64; 3]);
    let mut series: BTreeMap<String, BTreeMap<u64, Row>> = BTreeMap::new();
    if !bytes.starts_with(mcap::MAGIC) {
        return Err(BacklashError::NotMcap(
            "it does not start with MCAP's magic bytes".into(),
        ));
    }
    let stream =
        mcap::MessageStream::new(bytes).map_err(|e| BacklashError::NotMcap(e.to_string()))?;
    for m in stream {
        let m = m?;
        let topic = m.channel.topic.as_str();
        let (prefix, joints) = if let Some(p) = topic.strip_suffix("/joints") {
            (p, true)
        } else if let Some(p) = topic.strip_suffix("/controller") {
            (p, false)
        } else {
            continue;
        };
        let legs: Legs =
            serde_json::from_slice(&m.data).map_err(|source| BacklashError::Message {
                topic: topic.to_string(),
                source,
            })?;
        let row = series
            .entry(prefix.to_string())
            .or_default()
            .entry(m.log_time)
            .or_insert(([f64::NAN; 3], [f64::NAN; 3], [f64::NAN; 3]));
        let none = Leg::default();
        for (k, leg) in [&legs.leg1, &legs.leg2, &legs.leg3].into_iter().enumerate() {
            let leg = leg.as_ref().unwrap_or(&none);
            let get = |v: Option<f64>| v.unwrap_or(f64::NAN);
            if joints {
                row.0[k] = get(leg.motor_deg).to_radians();
                row.1[k] = get(leg.rocker_deg).to_radians();
            } else {
                row.2[k] = get(leg.voltage_v);
            }
        }
    }
    if series.is_empty() {
        return Err(BacklashError::NoJoints);
    }
    for rows in series.values() {
        obs.break_series();
        for (&t, (m, l, u)) in rows {
            obs.push(t as f64 * 1e-9, *m, *l, *u);
        }
    }
    Ok(())
}

/// The live run's estimate, fed by the hub with every telemetry batch; a new run starts a
/// new estimate, which stays after the run until the next one.
#[derive(Debug)]
pub struct LiveBacklash {
    cfg: Config,
    run: Option<(Option<u64>, Observer)>,
    in_run: bool,
    last_run_t: f64,
    /// The id of the run that started last (`POST /api/run`), for the next run seen.
    started: Option<u64>,
}

impl LiveBacklash {
    /// Nothing seen yet.
    pub fn new(params: &PlantParams) -> LiveBacklash {
        LiveBacklash {
            cfg: Config::of(params),
            run: None,
            in_run: false,
            last_run_t: f64::NAN,
            started: None,
        }
    }

    /// A run started (its telemetry may come in the same batch).
    pub fn started(&mut self, id: u64) {
        self.started = Some(id);
    }

    /// A batch of telemetry.
    pub fn feed(&mut self, tel: &[Telemetry]) {
        for t in tel {
            if !t.run_t_s.is_finite() {
                self.in_run = false;
                continue;
            }
            if !self.in_run || t.run_t_s < self.last_run_t || self.run.is_none() {
                self.run = Some((self.started.take(), Observer::new(self.cfg)));
            }
            self.in_run = true;
            self.last_run_t = t.run_t_s;
            if let Some((_, obs)) = self.run.as_mut() {
                obs.push(t.run_t_s, t.motor, t.rocker, t.u);
            }
        }
    }

    /// The estimate of the last (or current) run, if there was one.
    pub fn report(&self) -> Option<BacklashReport> {
        self.run.as_ref().map(|(id, obs)| {
            let source = id.map_or("the live run".into(), |id| format!("live run {id}"));
            BacklashReport::new(source, obs.samples(), &obs.estimate())
        })
    }
}

/// The live run's estimate as a service: the hub feeds it, the handlers read it.
#[derive(Debug)]
pub struct LiveEstimate(std::sync::Mutex<LiveBacklash>);

impl LiveEstimate {
    /// Nothing seen yet.
    pub fn new(params: &PlantParams) -> LiveEstimate {
        LiveEstimate(std::sync::Mutex::new(LiveBacklash::new(params)))
    }

    /// A batch of telemetry, after the runs that started in it.
    pub fn feed(&self, started: impl IntoIterator<Item = u64>, tel: &[Telemetry]) {
        let mut b = crate::sync::lock(&self.0);
        for id in started {
            b.started(id);
        }
        b.feed(tel);
    }

    /// The estimate of the last (or current) run, if there was one.
    pub fn report(&self) -> Option<BacklashReport> {
        crate::sync::lock(&self.0).report()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn observer() -> Observer {
        Observer::new(Config::of(&PlantParams::for_rig(RigKind::Mapaman)))
    }

    const HEADER: &str = "t_s,j1_motor_deg,j2_motor_deg,j3_motor_deg,j1_rocker_deg,\
                          j2_rocker_deg,j3_rocker_deg,u1_v,u2_v,u3_v";

    #[test]
    fn a_csv_reads_with_blank_lines_quotes_and_missing_values() {
        // A row with a missing value is read (its sample is not taken: not finite).
        let text = format!(
            "{HEADER}\n0,1,2,3,4,5,6,7,8,9\n   \n\n\"0.001\", 1 ,2,3,4,5,6,7,8,9\n\
             0.0015,1,2,3,4,5,6,7,8,\n0.002,1,2,3,4,5,6,7,8,9\n"
        );
        let mut obs = observer();
        of_csv(&mut obs, &text).unwrap();
        assert_eq!(obs.samples(), 3);
    }

    #[test]
    fn a_broken_csv_names_its_line_and_column() {
        let bad = |body: &str| of_csv(&mut observer(), &format!("{HEADER}\n{body}")).unwrap_err();
        // Lines counted as an editor counts them: empty and blank lines too.
        for (body, want) in [
            ("0,1,2,3,4,5,6,7,8,9\n\n  \n\r\n0,1,2\n", 6),
            ("0,1,2,3,4,5,6,7,8,9\n\n\n0,1,2,3,4,5,6,7,8,9\n0,1,2\n", 6),
            ("0,1,2\n", 2),
        ] {
            let e = bad(body);
            assert!(
                matches!(e, BacklashError::Fields { line, found: 3, header: 10 } if line == want),
                "{body:?}: {e}"
            );
        }
        let e = bad("0,1,x,3,4,5,6,7,8,9\n");
        assert!(
            matches!(&e, BacklashError::Number { line: 2, column, .. } if column == "j2_motor_deg"),
            "{e}"
        );
        assert!(matches!(
            of_csv(&mut observer(), ""),
            Err(BacklashError::Empty)
        ));
        assert!(matches!(
            of_csv(&mut observer(), "x,y\n1,2\n"),
            Err(BacklashError::NoTime)
        ));
    }
}
