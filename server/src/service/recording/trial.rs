//! A stored trial as an MCAP file: every committed repeat as its own set of channels
//! (`/labconsole/STRATEGY/REPEAT/task`, `.../joints`, `.../controller`, log time = trajectory
//! time, so a viewer overlays the strategies on one time line), an event per repeat, and the
//! trial's request, gains, plant parameters and metrics as metadata.

use super::layout::Row;
use super::mcap::{meta_text, ns, McapOut};
use crate::doc::channels::channels;
use crate::store::{RepeatRow, Store, TrialRow};
use controller::rig::RigKind;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::io::Write;

/// The metadata records of a trial: `labconsole.trial` (id, state, the request's scalar
/// fields, version), `labconsole.gains` (per strategy, JSON), `labconsole.plant` (per
/// parameter), `labconsole.metrics` (per `STRATEGY/REPEAT`, JSON).
fn trial_metadata(
    kind: RigKind,
    row: &TrialRow,
    reps: &[RepeatRow],
) -> Vec<(&'static str, BTreeMap<String, String>)> {
    let request: Value = serde_json::from_str(&row.request).unwrap_or(Value::Null);
    let mut trial = BTreeMap::from([
        ("id".to_string(), row.id.to_string()),
        ("rig".to_string(), kind.name().to_string()),
        ("created".to_string(), row.created.clone()),
        ("state".to_string(), row.state.name().to_string()),
        (
            "completed_repeats".to_string(),
            row.completed_repeats.to_string(),
        ),
    ]);
    if let Some(e) = &row.error {
        trial.insert("error".into(), e.clone());
    }
    let mut gains = BTreeMap::new();
    let mut plant = BTreeMap::new();
    if let Value::Object(m) = &request {
        for (k, v) in m {
            match (k.as_str(), v) {
                ("gains", Value::Object(g)) => {
                    gains.extend(g.iter().map(|(s, v)| (s.clone(), v.to_string())));
                }
                ("plant", Value::Object(p)) => {
                    plant.extend(p.iter().map(|(n, v)| (n.clone(), meta_text(v))));
                }
                ("rig", _) => {}
                _ => {
                    trial.insert(k.clone(), meta_text(v));
                }
            }
        }
    }
    let metrics = reps
        .iter()
        .map(|r| {
            (
                format!("{}/{}", r.strategy, r.repeat),
                r.metrics.clone().unwrap_or_else(|| "null".into()),
            )
        })
        .collect();
    vec![
        ("labconsole.trial", trial),
        ("labconsole.gains", gains),
        ("labconsole.plant", plant),
        ("labconsole.metrics", metrics),
    ]
}

/// Writes trial `row`'s recording to `out`; stops at the first write error (a client that
/// went away).
pub fn write_trial<W: Write>(
    store: &Store,
    kind: RigKind,
    row: &TrialRow,
    out: W,
) -> std::io::Result<W> {
    let reps = store.repeats(row.id).map_err(std::io::Error::other)?;
    let mut f = McapOut::new(kind, out)?;
    for (name, entries) in trial_metadata(kind, row, &reps) {
        f.metadata(name, entries)?;
    }
    let mut events = f.frames(false)?;
    let chans = channels(kind);
    let mut r = Row::new(kind);
    r.single = true;
    for rep in &reps {
        let Some(series) = store
            .series(kind, row.id, &rep.strategy, rep.repeat, None)
            .map_err(std::io::Error::other)?
        else {
            continue; // deleted meanwhile
        };
        let meta = BTreeMap::from([
            ("strategy".to_string(), rep.strategy.clone()),
            ("repeat".to_string(), rep.repeat.to_string()),
        ]);
        let prefix = format!("{}/{}", rep.strategy, rep.repeat);
        let mut s3 = f.series(&prefix, &meta)?;
        let cols: Vec<Option<&[f32]>> = chans.iter().map(|c| series.col(c.name)).collect();
        let first = series.t_s.first().copied().unwrap_or(0.0);
        let ev = json!({"type": "repeat", "strategy": rep.strategy, "repeat": rep.repeat,
                        "samples": series.len(), "metrics": rep.metrics.as_deref()
                            .and_then(|m| serde_json::from_str::<Value>(m).ok())});
        f.frame(&mut events, &ev.to_string(), ns(first))?;
        for k in 0..series.len() {
            r.t_s = series.t_s[k];
            r.run_t_s = series.t_s[k];
            for (v, c) in r.vals.iter_mut().zip(&cols) {
                *v = c.map_or(f64::NAN, |c| f64::from(c[k]));
            }
            f.row(&mut s3, &r, ns(r.t_s))?;
        }
    }
    f.finish()
}
