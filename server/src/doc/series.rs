//! A recorded sample series, one repeat of one strategy, in columns: `t_s` (run time, f64, so
//! long runs keep their sample times exact) and every channel of [`crate::doc::channels`] in edge
//! units as f32 (seven significant digits, more than any sensor here resolves; the metrics are
//! computed in f64 from the run itself, never from these columns). A missing value (no IMU
//! sample yet, NaN) is a null.
//!
//! The store keeps each series as a small Parquet file, in fixed point: every channel as an
//! integer count of [`QUANTUM`] edge units (10⁻⁵ ° or mm or V, the resolution the CSV text
//! always had, far below any encoder's), time as integer nanoseconds, both DELTA_BINARY_PACKED
//! (successive samples of a 100 Hz series differ by little, so each delta takes a few bits)
//! and zstd-compressed, several times smaller than the CSV text of the same samples (`cargo
//! bench --bench store` measures the ratio). The same library writes the `samples.parquet` download (f32 columns there), so there
//! is one binary format for samples, readable by pandas, polars and pyarrow, rather than one of
//! our own.

use crate::doc::channels::{channels, ChannelDef};
use arrow_array::{Array, ArrayRef, Float32Array, Float64Array, Int64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema};
use controller::live::Telemetry;
use controller::rig::RigKind;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::{ArrowWriter, ProjectionMask};
use parquet::basic::{Compression, Encoding, ZstdLevel};
use parquet::file::properties::WriterProperties;
use parquet::schema::types::ColumnPath;
use std::sync::Arc;

/// Why a series cannot be made into a batch, stored or read back.
#[derive(Debug, thiserror::Error)]
pub enum SeriesError {
    /// Its columns do not make an Arrow batch (a bug).
    #[error("a sample batch: {0}")]
    Batch(arrow_schema::ArrowError),
    /// Parquet refused to write it.
    #[error("encoding samples: {0}")]
    Encode(parquet::errors::ParquetError),
    /// The stored bytes are not a Parquet series.
    #[error("a stored sample series: {0}")]
    Decode(parquet::errors::ParquetError),
    /// A stored batch does not decode.
    #[error("a stored sample series: {0}")]
    Read(arrow_schema::ArrowError),
    /// A stored column that is not fixed point.
    #[error("a stored sample series has a column that is not i64")]
    NotI64,
    /// No time column first.
    #[error("a stored sample series has no time column")]
    NoTime,
    /// A column no channel of the rig has.
    #[error("a stored sample series has an unknown column")]
    UnknownColumn,
}

/// The stored resolution of every channel, in its edge unit.
pub const QUANTUM: f64 = 1e-5;
/// Quanta per edge unit (divided by, not multiplied with the quantum, so that decimal values
/// come back as the nearest f64).
const PER_UNIT: f64 = 1e5;

/// One repeat's samples, in columns.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Run time of each sample, s.
    pub t_s: Vec<f64>,
    /// Channel names, in column order.
    pub names: Vec<&'static str>,
    /// One column per name; NaN where there was no value.
    pub cols: Vec<Vec<f32>>,
}

impl Series {
    /// An empty series with every channel of the rig.
    pub fn new(kind: RigKind) -> Series {
        let names: Vec<&'static str> = channels(kind).iter().map(|c| c.name).collect();
        Series {
            t_s: Vec::new(),
            cols: vec![Vec::new(); names.len()],
            names,
        }
    }

    /// Samples in the series.
    pub fn len(&self) -> usize {
        self.t_s.len()
    }

    /// Whether it has no sample.
    pub fn is_empty(&self) -> bool {
        self.t_s.is_empty()
    }

    /// Appends one telemetry sample (every channel of the rig, in order).
    pub fn push(&mut self, kind: RigKind, t: &Telemetry) {
        self.t_s.push(t.run_t_s);
        for (col, c) in self.cols.iter_mut().zip(channels(kind)) {
            col.push((c.get)(t) as f32);
        }
    }

    /// The column of a channel.
    pub fn col(&self, name: &str) -> Option<&[f32]> {
        let i = self.names.iter().position(|n| *n == name)?;
        Some(&self.cols[i])
    }

    /// The Arrow schema of the series: `t_s` then the channels.
    fn schema(&self) -> Arc<Schema> {
        let mut fields = vec![Field::new("t_s", DataType::Float64, false)];
        fields.extend(
            self.names
                .iter()
                .map(|n| Field::new(*n, DataType::Float32, true)),
        );
        Arc::new(Schema::new(fields))
    }

    /// The series as one Arrow batch (NaN as null).
    pub fn batch(&self) -> Result<RecordBatch, SeriesError> {
        let mut arrays: Vec<ArrayRef> = vec![Arc::new(Float64Array::from(self.t_s.clone()))];
        for col in &self.cols {
            arrays.push(Arc::new(Float32Array::from_iter(
                col.iter().map(|v| v.is_finite().then_some(*v)),
            )));
        }
        RecordBatch::try_new(self.schema(), arrays).map_err(SeriesError::Batch)
    }

    /// The stored form: a Parquet file of the columns in fixed point (see the module doc).
    pub fn encode(&self) -> Result<Vec<u8>, SeriesError> {
        let mut fields = vec![Field::new("t_ns", DataType::Int64, false)];
        fields.extend(
            self.names
                .iter()
                .map(|n| Field::new(*n, DataType::Int64, true)),
        );
        let schema = Arc::new(Schema::new(fields));
        let mut arrays: Vec<ArrayRef> = vec![Arc::new(Int64Array::from_iter_values(
            self.t_s.iter().map(|t| (t * 1e9).round() as i64),
        ))];
        for col in &self.cols {
            arrays.push(Arc::new(Int64Array::from_iter(col.iter().map(|v| {
                // `as` saturates: a value beyond ±9e13 units is nonsense, and stays finite.
                v.is_finite()
                    .then(|| (f64::from(*v) * PER_UNIT).round() as i64)
            }))));
        }
        let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(SeriesError::Batch)?;
        let mut props = WriterProperties::builder()
            .set_compression(Compression::ZSTD(ZstdLevel::try_new(6).unwrap_or_default()))
            .set_dictionary_enabled(false)
            .set_encoding(Encoding::DELTA_BINARY_PACKED)
            .set_statistics_enabled(parquet::file::properties::EnabledStatistics::None);
        props = props.set_key_value_metadata(Some(vec![parquet::file::metadata::KeyValue::new(
            "labconsole.quantum".into(),
            QUANTUM.to_string(),
        )]));
        let mut out = Vec::new();
        let mut w = ArrowWriter::try_new(&mut out, schema, Some(props.build()))
            .map_err(SeriesError::Encode)?;
        w.write(&batch)
            .and_then(|_| w.close().map(|_| ()))
            .map_err(SeriesError::Encode)?;
        Ok(out)
    }

    /// Reads a stored series back: every column, or only `only` (channel names; time always
    /// comes). Channels the file has but this console does not know are skipped; channels it
    /// lacks are left out.
    pub fn decode(
        kind: RigKind,
        bytes: Vec<u8>,
        only: Option<&[&str]>,
    ) -> Result<Series, SeriesError> {
        let known = channels(kind);
        let bad = SeriesError::Decode;
        let b = ParquetRecordBatchReaderBuilder::try_new(bytes::Bytes::from(bytes)).map_err(bad)?;
        let wanted: Vec<usize> = b
            .schema()
            .fields()
            .iter()
            .enumerate()
            .filter(|(_, f)| {
                f.name() == "t_ns"
                    || (known.iter().any(|c| c.name == f.name())
                        && only.is_none_or(|o| o.contains(&f.name().as_str())))
            })
            .map(|(i, _)| i)
            .collect();
        let mask = ProjectionMask::roots(b.parquet_schema(), wanted);
        let reader = b
            .with_projection(mask)
            .with_batch_size(65_536)
            .build()
            .map_err(bad)?;
        let ints = |a: &ArrayRef| -> Result<Int64Array, SeriesError> {
            a.as_any()
                .downcast_ref::<Int64Array>()
                .cloned()
                .ok_or(SeriesError::NotI64)
        };
        let mut s = Series::default();
        let mut first = true;
        for batch in reader {
            let batch = batch.map_err(SeriesError::Read)?;
            if first {
                let schema = batch.schema();
                if schema.fields().first().map(|f| f.name().as_str()) != Some("t_ns") {
                    return Err(SeriesError::NoTime);
                }
                for f in schema.fields().iter().skip(1) {
                    let def: &&ChannelDef = known
                        .iter()
                        .find(|c| c.name == f.name())
                        .ok_or(SeriesError::UnknownColumn)?;
                    s.names.push(def.name);
                }
                s.cols = vec![Vec::new(); s.names.len()];
                first = false;
            }
            let t = ints(batch.column(0))?;
            s.t_s.extend(t.values().iter().map(|ns| *ns as f64 / 1e9));
            for (i, col) in s.cols.iter_mut().enumerate() {
                let a = ints(batch.column(i + 1))?;
                col.extend((0..a.len()).map(|k| {
                    if a.is_null(k) {
                        f32::NAN
                    } else {
                        (a.value(k) as f64 / PER_UNIT) as f32
                    }
                }));
            }
        }
        if first {
            // No batch at all: an empty series with the requested channels.
            let mut e = Series::new(kind);
            if let Some(o) = only {
                let keep: Vec<usize> = (0..e.names.len())
                    .filter(|&i| o.contains(&e.names[i]))
                    .collect();
                e.names = keep.iter().map(|&i| e.names[i]).collect();
                e.cols = vec![Vec::new(); e.names.len()];
            }
            return Ok(e);
        }
        Ok(s)
    }

    /// At most `max_points` points per channel, keeping each bucket's minimum and maximum in
    /// the order they occurred (so a plot of the result has the same envelope as the full
    /// series). A bucket's two points carry the times of its first and last sample. Shorter
    /// series come back whole.
    pub fn decimate(&self, max_points: usize) -> Series {
        let n = self.len();
        if n <= max_points || max_points < 2 {
            return self.clone();
        }
        let buckets = max_points / 2;
        let mut out = Series {
            t_s: Vec::with_capacity(2 * buckets),
            names: self.names.clone(),
            cols: vec![Vec::with_capacity(2 * buckets); self.cols.len()],
        };
        for b in 0..buckets {
            let (lo, hi) = (b * n / buckets, (b + 1) * n / buckets);
            if lo >= hi {
                continue;
            }
            out.t_s.push(self.t_s[lo]);
            out.t_s.push(self.t_s[hi - 1]);
            for (src, dst) in self.cols.iter().zip(out.cols.iter_mut()) {
                let (mut imin, mut imax) = (None::<usize>, None::<usize>);
                for k in lo..hi {
                    let v = src[k];
                    if !v.is_finite() {
                        continue;
                    }
                    if imin.is_none_or(|i| v < src[i]) {
                        imin = Some(k);
                    }
                    if imax.is_none_or(|i| v > src[i]) {
                        imax = Some(k);
                    }
                }
                match (imin, imax) {
                    (Some(a), Some(b)) if a <= b => dst.extend([src[a], src[b]]),
                    (Some(a), Some(b)) => dst.extend([src[b], src[a]]),
                    _ => dst.extend([f32::NAN, f32::NAN]),
                }
            }
        }
        out
    }
}

/// Writer settings for sample files: zstd, and BYTE_STREAM_SPLIT without a dictionary for
/// the float columns `floats`.
pub fn writer_props<'a>(floats: impl Iterator<Item = &'a str>) -> WriterProperties {
    let mut p = WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(6).unwrap_or_default()))
        .set_statistics_enabled(parquet::file::properties::EnabledStatistics::Chunk);
    for name in floats {
        if name == "strategy" || name == "repeat" {
            continue;
        }
        let path = ColumnPath::from(name);
        p = p
            .set_column_dictionary_enabled(path.clone(), false)
            .set_column_encoding(path, Encoding::BYTE_STREAM_SPLIT);
    }
    p.build()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn series(n: usize) -> Series {
        let mut s = Series::new(RigKind::Mapaman);
        for k in 0..n {
            s.t_s.push(k as f64 * 0.01);
            for (c, col) in s.cols.iter_mut().enumerate() {
                let v = if c == 6 && k < 3 {
                    f32::NAN
                } else {
                    ((k as f32) * 0.01 + c as f32).sin()
                };
                col.push(v);
            }
        }
        s
    }

    /// What the store keeps of a series: time to the nanosecond, values to the quantum.
    fn quantised(s: &Series) -> Series {
        let mut q = s.clone();
        q.t_s = s
            .t_s
            .iter()
            .map(|t| ((t * 1e9).round() as i64) as f64 / 1e9)
            .collect();
        for col in q.cols.iter_mut() {
            for v in col.iter_mut() {
                if v.is_finite() {
                    *v = ((f64::from(*v) * PER_UNIT).round() as i64 as f64 / PER_UNIT) as f32;
                }
            }
        }
        q
    }

    fn same(a: &Series, b: &Series) -> bool {
        a.t_s == b.t_s
            && a.names == b.names
            && a.cols.iter().zip(&b.cols).all(|(x, y)| {
                x.len() == y.len()
                    && x.iter()
                        .zip(y)
                        .all(|(p, q)| p.to_bits() == q.to_bits() || (p.is_nan() && q.is_nan()))
            })
    }

    #[test]
    fn a_series_comes_back_to_the_quantum_and_projected() {
        let s = series(1000);
        let bytes = s.encode().unwrap();
        let back = Series::decode(RigKind::Mapaman, bytes.clone(), None).unwrap();
        assert!(same(&quantised(&s), &back));
        let only = Series::decode(RigKind::Mapaman, bytes, Some(&["u1_v", "roll_d_deg"])).unwrap();
        assert_eq!(only.names, vec!["roll_d_deg", "u1_v"]);
        assert_eq!(
            only.col("u1_v").unwrap(),
            quantised(&s).col("u1_v").unwrap()
        );
        let empty = Series::new(RigKind::Mapaman);
        let back = Series::decode(RigKind::Mapaman, empty.encode().unwrap(), None).unwrap();
        assert!(back.is_empty());
        assert_eq!(back.names, empty.names);
    }

    #[test]
    fn garbage_is_an_error_not_a_panic() {
        for bytes in [
            vec![],
            b"PAR1".to_vec(),
            vec![0u8; 100],
            b"PAR1xxxxPAR1".to_vec(),
        ] {
            assert!(Series::decode(RigKind::Mapaman, bytes, None).is_err());
        }
    }

    #[test]
    fn decimation_keeps_each_buckets_extremes_in_order() {
        let mut s = Series::new(RigKind::Rrr3);
        s.names.truncate(1);
        s.cols.truncate(1);
        // A spike up in bucket 0, a spike down in bucket 1, NaN throughout bucket 2.
        let v = [
            0.0,
            5.0,
            1.0,
            0.0,
            2.0,
            -4.0,
            f32::NAN,
            f32::NAN,
            f32::NAN,
            3.0,
            1.0,
            2.0,
        ];
        s.t_s = (0..12).map(f64::from).collect();
        s.cols[0] = v.to_vec();
        let d = s.decimate(8);
        assert_eq!(d.t_s, vec![0.0, 2.0, 3.0, 5.0, 6.0, 8.0, 9.0, 11.0]);
        let got = &d.cols[0];
        assert_eq!(&got[..4], &[0.0, 5.0, 2.0, -4.0]);
        assert!(got[4].is_nan() && got[5].is_nan());
        assert_eq!(&got[6..], &[3.0, 1.0]);
        // Short enough: whole.
        assert_eq!(s.decimate(12).len(), 12);
    }
}
