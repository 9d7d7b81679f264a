//! A frequency-response measurement as its document ([`FrequencyDoc`]): degrees, decibels and
//! hertz at the edge; the same for the CLI's `--json`, the stored job and the dashboard's Bode
//! view.

use crate::doc::wire::identify::{Bode, FrequencyDoc, FrequencyPoint, MarginsDoc, SuggestedGains};
use crate::doc::wire::num;
use controller::frequency::estimate::Line;
use controller::frequency::margins::Margins;
use controller::frequency::Measurement;
use controller::strategy::{gain_defs, Gains};

/// Rounded to 4 decimals (documents stay readable and stable).
fn r4(v: f64) -> Option<f64> {
    num((v * 1e4).round() / 1e4)
}

/// The Bode points of `lines`, phases unwrapped along them.
fn bode(lines: &[Line]) -> Vec<Bode> {
    let h: Vec<_> = lines.iter().map(|l| l.h).collect();
    let phases = controller::frequency::margins::phases(&h);
    lines
        .iter()
        .zip(phases)
        .map(|(l, p)| Bode {
            mag_db: r4(20.0 * l.h.norm().log10()),
            phase_deg: r4(p),
            sigma_db: r4(20.0 * (1.0 + l.sigma_rel.min(1.0)).log10()),
        })
        .collect()
}

fn margins_doc(m: &Margins) -> MarginsDoc {
    MarginsDoc {
        bandwidth_hz: m.bandwidth_hz.and_then(|e| r4(e.value)),
        phase_margin_deg: m.phase_margin_deg.and_then(|e| r4(e.value)),
        gain_margin_db: m.gain_margin_db.and_then(|e| r4(e.value)),
        peak_sensitivity_db: r4(m.peak_sensitivity_db.value),
        crossover_hz: m.crossover_hz.and_then(r4),
    }
}

/// The strategy's gains by name, in the gain table's order.
pub fn gains_doc(m: &Measurement, g: &Gains) -> indexmap::IndexMap<String, f64> {
    gain_defs(m.kind, m.strategy)
        .iter()
        .filter_map(|d| {
            g.get(m.kind, m.strategy, d.name)
                .map(|v| (d.name.to_string(), v))
        })
        .collect()
}

/// The document of a measurement made `on` the twin (`sim`) or the rig.
pub fn doc(m: &Measurement, on: &str) -> FrequencyDoc {
    let r = &m.responses;
    let (motor, link, open, closed) = (
        bode(&r.motor),
        bode(&r.link),
        bode(&m.open_loop),
        bode(&r.closed_motor),
    );
    let points = (0..r.f_hz.len())
        .map(|k| FrequencyPoint {
            f_hz: r.f_hz[k],
            coherence: r4(r.motor[k].coherence),
            link_coherence: r4(r.link[k].coherence),
            motor: motor[k].clone(),
            link: link[k].clone(),
            open_loop: open[k].clone(),
            closed_loop: closed[k].clone(),
        })
        .collect();
    let mg = &m.margins;
    let d = &m.excitation;
    let sigma = |e: Option<controller::frequency::margins::Est>| e.and_then(|e| r4(e.sigma));
    FrequencyDoc {
        rig: m.kind.name().to_string(),
        strategy: m.strategy.name().to_string(),
        joint: m.joint,
        on: on.to_string(),
        excitation: d.signal.name().to_string(),
        f_min_hz: d.f_min_hz,
        f_max_hz: d.f_max_hz,
        amplitude_deg: (d.amplitude.to_degrees() * 1e4).round() / 1e4,
        rig_time_s: (m.rig_time_s * 1e3).round() / 1e3,
        bandwidth_hz: mg.bandwidth_hz.and_then(|e| r4(e.value)),
        phase_margin_deg: mg.phase_margin_deg.and_then(|e| r4(e.value)),
        gain_margin_db: mg.gain_margin_db.and_then(|e| r4(e.value)),
        peak_sensitivity_db: r4(mg.peak_sensitivity_db.value),
        crossover_hz: mg.crossover_hz.and_then(r4),
        uncertainty: [
            ("bandwidth_hz", sigma(mg.bandwidth_hz)),
            ("phase_margin_deg", sigma(mg.phase_margin_deg)),
            ("gain_margin_db", sigma(mg.gain_margin_db)),
            ("peak_sensitivity_db", r4(mg.peak_sensitivity_db.sigma)),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect(),
        gains: gains_doc(m, &m.gains),
        suggested_gains: m.suggested.as_ref().map(|(g, p)| SuggestedGains {
            target: m.target.name.to_string(),
            target_phase_margin_deg: m.target.pm_deg,
            target_gain_margin_db: m.target.gm_db,
            gains: gains_doc(m, g),
            predicted: margins_doc(p),
        }),
        no_suggestion: m.why_none.clone(),
        points,
    }
}

/// Why the points cannot be written as Parquet (a bug: the columns are built here).
#[derive(Debug, thiserror::Error)]
pub enum PointsError {
    /// Arrow refused the batch.
    #[error("frequency points: {0}")]
    Batch(#[from] arrow_schema::ArrowError),
    /// Parquet refused to write it.
    #[error("frequency points: {0}")]
    Parquet(#[from] parquet::errors::ParquetError),
}

/// The document's points as one Parquet file: `f_hz`, the coherences, then magnitude (dB),
/// phase (degrees) and magnitude uncertainty (dB) of each response (null where there is none).
pub fn points_parquet(d: &FrequencyDoc) -> Result<Vec<u8>, PointsError> {
    use arrow_array::{ArrayRef, Float64Array, RecordBatch};
    use arrow_schema::{DataType, Field, Schema};
    use std::sync::Arc;
    let mut names = vec![
        "f_hz".to_string(),
        "coherence".into(),
        "link_coherence".into(),
    ];
    let mut cols: Vec<Vec<Option<f64>>> = vec![
        d.points.iter().map(|p| Some(p.f_hz)).collect(),
        d.points.iter().map(|p| p.coherence).collect(),
        d.points.iter().map(|p| p.link_coherence).collect(),
    ];
    type Of = fn(&crate::doc::wire::identify::FrequencyPoint) -> &Bode;
    let parts: [(&str, Of); 4] = [
        ("motor", |p| &p.motor),
        ("link", |p| &p.link),
        ("open_loop", |p| &p.open_loop),
        ("closed_loop", |p| &p.closed_loop),
    ];
    for (name, get) in parts {
        for (suffix, field) in [
            ("mag_db", (|b: &Bode| b.mag_db) as fn(&Bode) -> Option<f64>),
            ("phase_deg", |b| b.phase_deg),
            ("sigma_db", |b| b.sigma_db),
        ] {
            names.push(format!("{name}_{suffix}"));
            cols.push(d.points.iter().map(|p| field(get(p))).collect());
        }
    }
    let schema = Arc::new(Schema::new(
        names
            .iter()
            .map(|n| Field::new(n, DataType::Float64, n != "f_hz"))
            .collect::<Vec<_>>(),
    ));
    let arrays: Vec<ArrayRef> = cols
        .into_iter()
        .map(|c| Arc::new(Float64Array::from(c)) as ArrayRef)
        .collect();
    let batch = RecordBatch::try_new(schema.clone(), arrays)?;
    let mut out = Vec::new();
    let mut w = parquet::arrow::ArrowWriter::try_new(&mut out, schema, None)?;
    w.write(&batch)?;
    w.close()?;
    Ok(out)
}
