//! The results table: one row per point × strategy, written as Parquet (`results.parquet`)
//! with the spec's digest, its text and the version in the file's key/value metadata, so that
//! a resume or a merge can tell whether rows belong together.

use super::error::{SweepError, TableError};
use super::spec::{numeric_axes, SweepSpec};
use arrow_array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use controller::rig::RigKind;
use controller::trial::{sources, Metrics};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::ArrowWriter;
use parquet::file::metadata::KeyValue;
use std::path::Path;
use std::sync::Arc;

/// The results file in an output directory.
pub const RESULTS: &str = "results.parquet";

/// Metadata keys.
const META_HASH: &str = "labconsole.sweep.spec_hash";
const META_VERSION: &str = "labconsole.sweep.version";
const META_SPEC: &str = "labconsole.sweep.spec";
/// SHA-256 of the rows (every column, floats by their bits): a table changed or damaged
/// after it was written is refused, not resumed from or merged.
const META_ROWS: &str = "labconsole.sweep.rows_sha256";

/// One row: a point's inputs, its metrics (edge units; `None` when the trial failed or the
/// source has no such value), the wall time of its trial and the version that ran it.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    /// Point index in the spec's point order.
    pub point: u64,
    /// Strategy name.
    pub strategy: String,
    /// Trajectory spec.
    pub trajectory: String,
    /// Base seed of the runs.
    pub seed: u64,
    /// The gain and plant-parameter axes' values, in axis order.
    pub axes: Vec<f64>,
    /// Every metric column, in [`metric_columns`] order.
    pub metrics: Vec<Option<f64>>,
    /// Why the trial failed, if it did.
    pub error: Option<String>,
    /// Wall time of the trial, s.
    pub wall_s: f64,
    /// The version that computed it.
    pub version: String,
}

/// The metric columns of a rig: `SOURCE.CHANNEL.rms|max`, in report order.
pub fn metric_columns(kind: RigKind) -> Vec<String> {
    let mut out = Vec::new();
    for (src, chans) in sources(kind) {
        for c in chans.iter() {
            for stat in ["rms", "max"] {
                out.push(format!("{}.{}.{stat}", src.name(), c.name));
            }
        }
    }
    out
}

/// A trial's metrics as the row's columns, edge units.
pub fn metric_values(kind: RigKind, m: &Metrics) -> Vec<Option<f64>> {
    let mut out = Vec::new();
    for (src, chans) in sources(kind) {
        for c in chans.iter() {
            let s = m.get(*src, c.name);
            out.push(s.map(|s| c.unit.from_si(s.rms)));
            out.push(s.map(|s| c.unit.from_si(s.max)));
        }
    }
    out
}

/// The table of an output directory: the spec it came from (text, digest), the version, rows.
#[derive(Debug, Clone)]
pub struct Table {
    /// The spec's text.
    pub spec_text: String,
    /// Its digest.
    pub hash: String,
    /// The version that wrote it.
    pub version: String,
    /// Rows, sorted by point and then strategy.
    pub rows: Vec<Row>,
}

fn schema(spec: &SweepSpec) -> Schema {
    let mut fields = vec![
        Field::new("point", DataType::UInt64, false),
        Field::new("strategy", DataType::Utf8, false),
        Field::new("trajectory", DataType::Utf8, false),
        Field::new("seed", DataType::UInt64, false),
    ];
    for key in numeric_axes(spec).values() {
        fields.push(Field::new(*key, DataType::Float64, false));
    }
    for m in metric_columns(spec.rig) {
        fields.push(Field::new(m, DataType::Float64, true));
    }
    fields.push(Field::new("error", DataType::Utf8, true));
    fields.push(Field::new("wall_s", DataType::Float64, false));
    fields.push(Field::new("version", DataType::Utf8, false));
    Schema::new(fields)
}

impl Table {
    /// Sorts rows by point, then by the strategy's place in the spec.
    pub fn sort(&mut self, spec: &SweepSpec) {
        let rank = |s: &str| {
            spec.strategies
                .iter()
                .position(|x| x == s)
                .unwrap_or(usize::MAX)
        };
        self.rows.sort_by_key(|r| (r.point, rank(&r.strategy)));
    }

    /// Writes the table to `dir/results.parquet`, through a temporary file renamed over it, so
    /// an interrupted write leaves the previous table.
    pub fn write(&self, spec: &SweepSpec, dir: &Path) -> Result<(), SweepError> {
        let schema = Arc::new(schema(spec));
        let mut cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from_iter_values(
                self.rows.iter().map(|r| r.point),
            )),
            Arc::new(StringArray::from_iter_values(
                self.rows.iter().map(|r| &r.strategy),
            )),
            Arc::new(StringArray::from_iter_values(
                self.rows.iter().map(|r| &r.trajectory),
            )),
            Arc::new(UInt64Array::from_iter_values(
                self.rows.iter().map(|r| r.seed),
            )),
        ];
        for k in 0..numeric_axes(spec).len() {
            cols.push(Arc::new(Float64Array::from_iter_values(
                self.rows.iter().map(|r| r.axes[k]),
            )));
        }
        for k in 0..metric_columns(spec.rig).len() {
            cols.push(Arc::new(Float64Array::from_iter(
                self.rows.iter().map(|r| r.metrics[k]),
            )));
        }
        cols.push(Arc::new(StringArray::from_iter(
            self.rows.iter().map(|r| r.error.as_deref()),
        )));
        cols.push(Arc::new(Float64Array::from_iter_values(
            self.rows.iter().map(|r| r.wall_s),
        )));
        cols.push(Arc::new(StringArray::from_iter_values(
            self.rows.iter().map(|r| &r.version),
        )));
        let batch = RecordBatch::try_new(schema.clone(), cols).map_err(|e| SweepError::Write {
            path: dir.join(RESULTS),
            why: e.into(),
        })?;
        let floats: Vec<String> = schema
            .fields()
            .iter()
            .filter(|f| f.data_type() == &DataType::Float64)
            .map(|f| f.name().clone())
            .collect();
        let mut props =
            server::doc::series::writer_props(floats.iter().map(String::as_str)).into_builder();
        props = props.set_key_value_metadata(Some(vec![
            KeyValue::new(META_HASH.into(), self.hash.clone()),
            KeyValue::new(META_VERSION.into(), self.version.clone()),
            KeyValue::new(META_SPEC.into(), self.spec_text.clone()),
            KeyValue::new(META_ROWS.into(), rows_digest(&self.rows)),
        ]));
        let path = dir.join(RESULTS);
        let tmp = dir.join(format!(".{RESULTS}.{}.tmp", std::process::id()));
        let write = || -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
            // A new file: a link planted at the temporary name is not followed.
            let _ = std::fs::remove_file(&tmp);
            let file = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&tmp)?;
            let mut w = ArrowWriter::try_new(file, schema.clone(), Some(props.build()))?;
            w.write(&batch)?;
            w.into_inner()?.sync_all()?;
            std::fs::rename(&tmp, &path)?;
            Ok(())
        };
        write().map_err(|why| {
            let _ = std::fs::remove_file(&tmp);
            SweepError::Write { path, why }
        })
    }

    /// Reads `dir/results.parquet`; `Ok(None)` when there is none.
    pub fn read(dir: &Path) -> Result<Option<Table>, SweepError> {
        let path = dir.join(RESULTS);
        let file = match std::fs::File::open(&path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(why) => return Err(SweepError::Read { path, why }),
        };
        let bad = |why: TableError| SweepError::Table {
            path: path.clone(),
            why,
        };
        let b = ParquetRecordBatchReaderBuilder::try_new(file).map_err(|e| bad(e.into()))?;
        let meta = b
            .metadata()
            .file_metadata()
            .key_value_metadata()
            .cloned()
            .unwrap_or_default();
        let get = |k: &'static str| {
            meta.iter()
                .find(|kv| kv.key == k)
                .and_then(|kv| kv.value.clone())
                .ok_or_else(|| bad(TableError::NoMetadata(k)))
        };
        let (hash, version, spec_text) = (get(META_HASH)?, get(META_VERSION)?, get(META_SPEC)?);
        let digest = get(META_ROWS)?;
        let spec = SweepSpec::parse(&spec_text).map_err(|e| bad(TableError::Spec(e)))?;
        if spec.hash != hash {
            return Err(bad(TableError::Digest));
        }
        let want = schema(&spec);
        let mut rows = Vec::new();
        for batch in b.build().map_err(|e| bad(e.into()))? {
            let batch = batch.map_err(|e| bad(e.into()))?;
            if batch.schema().fields() != want.fields() {
                return Err(bad(TableError::Columns));
            }
            rows.extend(batch_rows(&batch, &spec));
        }
        if rows_digest(&rows) != digest {
            return Err(bad(TableError::Rows));
        }
        belongs(&rows, &spec, &version).map_err(bad)?;
        Ok(Some(Table {
            spec_text,
            hash,
            version,
            rows,
        }))
    }
}

/// The rows of a batch whose schema was checked.
/// The SHA-256 of rows, over a length-prefixed encoding of every field.
fn rows_digest(rows: &[Row]) -> String {
    use sha2::Digest;
    let mut h = sha2::Sha256::new();
    let text = |h: &mut sha2::Sha256, s: &str| {
        h.update((s.len() as u64).to_le_bytes());
        h.update(s.as_bytes());
    };
    for r in rows {
        h.update(r.point.to_le_bytes());
        text(&mut h, &r.strategy);
        text(&mut h, &r.trajectory);
        h.update(r.seed.to_le_bytes());
        for a in &r.axes {
            h.update(a.to_bits().to_le_bytes());
        }
        for m in &r.metrics {
            match m {
                Some(v) => {
                    h.update([1]);
                    h.update(v.to_bits().to_le_bytes());
                }
                None => h.update([0]),
            }
        }
        match &r.error {
            Some(e) => {
                h.update([1]);
                text(&mut h, e);
            }
            None => h.update([0]),
        }
        h.update(r.wall_s.to_bits().to_le_bytes());
        text(&mut h, &r.version);
    }
    format!("{:x}", h.finalize())
}

/// Checks that every row is one of the spec's: a point it has, with that point's inputs, a
/// strategy it runs, once, and the table's version.
fn belongs(rows: &[Row], spec: &SweepSpec, version: &str) -> Result<(), TableError> {
    let points = spec.points();
    let mut seen = std::collections::HashSet::new();
    for (i, r) in rows.iter().enumerate() {
        let what = |why: &'static str| TableError::Row {
            index: i,
            point: r.point,
            strategy: r.strategy.clone(),
            why,
        };
        let p = points
            .get(r.point as usize)
            .ok_or_else(|| what("is not a point of its spec"))?;
        if !spec.strategies.contains(&r.strategy) {
            return Err(what("names a strategy its spec does not run"));
        }
        let (trajectory, seed, axes) = super::spec::inputs(spec, p);
        let same_axes = axes.len() == r.axes.len()
            && axes
                .iter()
                .zip(&r.axes)
                .all(|(a, b)| a.to_bits() == b.to_bits());
        if trajectory != r.trajectory || seed != r.seed || !same_axes {
            return Err(what("has inputs that are not its point's"));
        }
        if r.version != version {
            return Err(what("is of another version than its table"));
        }
        if !seen.insert((r.point, r.strategy.as_str())) {
            return Err(what("appears twice"));
        }
    }
    Ok(())
}

fn batch_rows(b: &RecordBatch, spec: &SweepSpec) -> Vec<Row> {
    let col = |i: usize| b.column(i).clone();
    let u64s = |i: usize| col(i).as_any().downcast_ref::<UInt64Array>().cloned();
    let strs = |i: usize| col(i).as_any().downcast_ref::<StringArray>().cloned();
    let f64s = |i: usize| col(i).as_any().downcast_ref::<Float64Array>().cloned();
    let (Some(point), Some(strategy), Some(traj), Some(seed)) =
        (u64s(0), strs(1), strs(2), u64s(3))
    else {
        return Vec::new();
    };
    let na = numeric_axes(spec).len();
    let nm = metric_columns(spec.rig).len();
    let axes: Vec<Float64Array> = (4..4 + na).filter_map(f64s).collect();
    let metrics: Vec<Float64Array> = (4 + na..4 + na + nm).filter_map(f64s).collect();
    let base = 4 + na + nm;
    let (Some(error), Some(wall), Some(version)) = (strs(base), f64s(base + 1), strs(base + 2))
    else {
        return Vec::new();
    };
    (0..b.num_rows())
        .map(|i| Row {
            point: point.value(i),
            strategy: strategy.value(i).to_string(),
            trajectory: traj.value(i).to_string(),
            seed: seed.value(i),
            axes: axes.iter().map(|a| a.value(i)).collect(),
            metrics: metrics
                .iter()
                .map(|m| (!m.is_null(i)).then(|| m.value(i)))
                .collect(),
            error: (!error.is_null(i)).then(|| error.value(i).to_string()),
            wall_s: wall.value(i),
            version: version.value(i).to_string(),
        })
        .collect()
}
