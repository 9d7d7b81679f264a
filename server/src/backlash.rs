//! Backlash estimates (`controller::backlash`) at the edge: over a stored trial's series, a
//! CSV of samples (the `samples.csv` download, or any file with its columns), an MCAP
//! recording (a trial's or a live run's), and the live run, which the hub feeds as telemetry
//! arrives ([`LiveBacklash`]). Each series (a repeat, a strategy, a recorded topic) is its own:
//! no reversal pairs across two of them; their estimates combine.

use crate::series::Series;
use crate::store::Store;
use crate::wire::BacklashReport;
use controller::backlash::{Config, Observer};
use controller::live::Telemetry;
use controller::params::PlantParams;
use controller::rig::RigKind;
use std::collections::BTreeMap;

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

/// The nominal plant of a stored trial: its preset with its plant overrides.
fn trial_plant(kind: RigKind, request: &str) -> PlantParams {
    let v: serde_json::Value = serde_json::from_str(request).unwrap_or_default();
    let preset = v["preset"].as_str().unwrap_or("ideal");
    let mut p = controller::presets::preset(preset)
        .map(|p| p.params(kind))
        .unwrap_or_else(|_| PlantParams::ideal(kind));
    if let Some(o) = v["overrides"].as_object() {
        for (k, x) in o {
            if let (false, Some(x)) = (k.contains('.'), x.as_f64()) {
                let _ = p.set(k, x);
            }
        }
    }
    p
}

/// The estimate over every committed repeat of a stored trial (`Ok(None)`: no such trial).
pub fn of_trial(store: &Store, kind: RigKind, id: i64) -> Result<Option<BacklashReport>, String> {
    let Some(row) = store.trial(id).map_err(|e| e.to_string())? else {
        return Ok(None);
    };
    let mut obs = Observer::new(Config::of(&trial_plant(kind, &row.request)));
    let names = needed();
    let only: Vec<&str> = names.iter().map(String::as_str).collect();
    for r in store.repeats(id).map_err(|e| e.to_string())? {
        if let Some(s) = store
            .series(kind, id, &r.strategy, r.repeat, Some(&only))
            .map_err(|e| e.to_string())?
        {
            feed_series(&mut obs, &s);
        }
    }
    Ok(Some(BacklashReport::new(
        format!("trial {id}"),
        obs.samples(),
        &obs.estimate(),
    )))
}

/// Largest CSV file read, bytes.
pub const MAX_FILE: u64 = 1 << 30;

/// The estimate over a CSV of samples: a header row naming `t_s` and the joint channels (as
/// `samples.csv` does); rows split into series by `strategy` and `repeat` when present.
pub fn of_csv(obs: &mut Observer, text: &str) -> Result<(), String> {
    let mut lines = text.lines().enumerate();
    let (_, header) = lines.next().ok_or("the CSV file is empty")?;
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let at = |n: &str| names.iter().position(|x| *x == n);
    let t_col = at("t_s").ok_or("the CSV header has no `t_s` column")?;
    let missing: Vec<String> = needed().into_iter().filter(|n| at(n).is_none()).collect();
    if !missing.is_empty() {
        return Err(format!(
            "the CSV header lacks {} (the samples.csv columns of a MaPaMan-I series)",
            missing.join(", ")
        ));
    }
    let key_cols = [at("strategy"), at("repeat")];
    let idx: Vec<usize> = needed().iter().filter_map(|n| at(n)).collect();
    // Series in order of first appearance, each in its own columns.
    let mut order: Vec<String> = Vec::new();
    let mut series: BTreeMap<String, (Vec<f64>, Vec<Vec<f64>>)> = BTreeMap::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != names.len() {
            return Err(format!(
                "line {}: {} fields where the header has {}",
                i + 1,
                f.len(),
                names.len()
            ));
        }
        let num = |c: usize| -> Result<f64, String> {
            let s = f[c].trim();
            if s.is_empty() {
                return Ok(f64::NAN);
            }
            s.parse::<f64>().map_err(|_| {
                format!(
                    "line {}, column {}: `{}` is not a number",
                    i + 1,
                    names[c],
                    trajectories::quote(s)
                )
            })
        };
        let key: String = key_cols
            .iter()
            .map(|c| c.map_or("", |c| f[c].trim()))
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

/// The estimate over an MCAP recording: every `.../joints` topic with its `.../controller`
/// topic (a trial's strategies and repeats, or a live run's one), matched by log time.
pub fn of_mcap(obs: &mut Observer, bytes: &[u8]) -> Result<(), String> {
    type Row = ([f64; 3], [f64; 3], [f64; 3]);
    let mut series: BTreeMap<String, BTreeMap<u64, Row>> = BTreeMap::new();
    if !bytes.starts_with(mcap::MAGIC) {
        return Err("not an MCAP file (it does not start with MCAP's magic bytes)".into());
    }
    let stream = mcap::MessageStream::new(bytes).map_err(|e| format!("not an MCAP file: {e}"))?;
    for m in stream {
        let m = m.map_err(|e| format!("a broken MCAP file: {e}"))?;
        let topic = m.channel.topic.as_str();
        let (prefix, joints) = if let Some(p) = topic.strip_suffix("/joints") {
            (p, true)
        } else if let Some(p) = topic.strip_suffix("/controller") {
            (p, false)
        } else {
            continue;
        };
        let v: serde_json::Value = serde_json::from_slice(&m.data)
            .map_err(|e| format!("a message on {topic} is not JSON: {e}"))?;
        let row = series
            .entry(prefix.to_string())
            .or_default()
            .entry(m.log_time)
            .or_insert(([f64::NAN; 3], [f64::NAN; 3], [f64::NAN; 3]));
        for k in 0..3 {
            let leg = &v[format!("leg{}", k + 1)];
            let get = |f: &str| leg[f].as_f64().unwrap_or(f64::NAN);
            if joints {
                row.0[k] = get("motor_deg").to_radians();
                row.1[k] = get("rocker_deg").to_radians();
            } else {
                row.2[k] = get("voltage_v");
            }
        }
    }
    if series.is_empty() {
        return Err("the MCAP file has no /joints topic".into());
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
