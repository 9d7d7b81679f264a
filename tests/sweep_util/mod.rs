//! Helpers of the sweep tests: a small spec, the binary, and a results table read back with
//! the Parquet reader, for bit-for-bit comparisons.
#![allow(dead_code)]

use arrow_array::{Array, Float64Array, RecordBatch, StringArray, UInt64Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;
use std::process::{Command, Output};

/// 12 points (4 backlash values × 3 dual-loop gains) × 2 strategies = 24 rows on the short
/// step; 16 trials, since the double-dual rows do not depend on `dual.kpo`.
pub const SPEC: &str = r#"
rig = "mapaman"
trajectory = "step"
strategies = ["dual", "double-dual"]
repeats = 1
seed = 1
[axes]
"dual.kpo" = [0.3, 0.5, 0.8]
backlash_deg = { from = 0.5, to = 2.0, steps = 4 }
"#;

/// Runs the binary.
pub fn labconsole(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_labconsole"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Runs the binary and asserts success.
pub fn ok(args: &[&str]) -> Output {
    let out = labconsole(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A column's values as text, floats as their bits (so equal means bit for bit).
pub type Columns = Vec<(String, Vec<String>)>;

/// The columns of `dir/results.parquet`.
pub fn read(dir: &Path) -> Columns {
    let f = std::fs::File::open(dir.join("results.parquet")).expect("results.parquet");
    let batches: Vec<RecordBatch> = ParquetRecordBatchReaderBuilder::try_new(f)
        .unwrap()
        .build()
        .unwrap()
        .map(|b| b.unwrap())
        .collect();
    let schema = batches[0].schema();
    schema
        .fields()
        .iter()
        .enumerate()
        .map(|(i, field)| {
            let mut vals = Vec::new();
            for b in &batches {
                let c = b.column(i);
                for r in 0..c.len() {
                    vals.push(if c.is_null(r) {
                        "null".to_string()
                    } else if let Some(a) = c.as_any().downcast_ref::<Float64Array>() {
                        format!("{:016x}", a.value(r).to_bits())
                    } else if let Some(a) = c.as_any().downcast_ref::<UInt64Array>() {
                        a.value(r).to_string()
                    } else if let Some(a) = c.as_any().downcast_ref::<StringArray>() {
                        a.value(r).to_string()
                    } else {
                        panic!("unexpected column type {:?}", field.data_type())
                    });
                }
            }
            (field.name().clone(), vals)
        })
        .collect()
}

/// The columns without the wall time (which no two runs share).
pub fn results(dir: &Path) -> Columns {
    read(dir)
        .into_iter()
        .filter(|(n, _)| n != "wall_s")
        .collect()
}

/// A column by name.
pub fn column<'a>(c: &'a Columns, name: &str) -> &'a [String] {
    &c.iter().find(|(n, _)| n == name).expect(name).1
}

/// Writes the spec into `dir/spec.toml` and returns its path.
pub fn spec_file(dir: &Path, text: &str) -> String {
    let p = dir.join("spec.toml");
    std::fs::write(&p, text).unwrap();
    p.to_str().unwrap().to_string()
}

/// `sweep SPEC --out DIR --slurm --shards N`, which must succeed.
pub fn slurm_scripts(spec: &str, dir: &Path, shards: u32) -> Output {
    ok(&[
        "sweep",
        spec,
        "--out",
        dir.to_str().unwrap(),
        "--slurm",
        "--shards",
        &shards.to_string(),
    ])
}
