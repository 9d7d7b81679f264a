//! The sweep's errors: a spec refused (naming its key), a results table refused (naming why),
//! and the files and runs of a sweep failing. The CLI turns the first two into usage errors
//! (exit 2) and the rest into failures (exit 1).

use std::path::PathBuf;

/// Why a sweep spec is refused: TOML that does not parse, or the key at fault and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// Not TOML at all.
    #[error("not valid TOML: {0}")]
    Toml(String),
    /// A key's value is refused.
    #[error("`{key}`: {why}")]
    Key {
        /// The key's path, `axes.kp.steps`.
        key: String,
        /// Why, one sentence.
        why: String,
    },
}

/// Why a file is not a sweep's results table.
#[derive(Debug, thiserror::Error)]
pub enum TableError {
    /// Not Parquet, or damaged.
    #[error(transparent)]
    Parquet(#[from] parquet::errors::ParquetError),
    /// A batch that does not decode.
    #[error(transparent)]
    Arrow(#[from] arrow_schema::ArrowError),
    /// A metadata key missing.
    #[error("no `{0}` in its metadata")]
    NoMetadata(&'static str),
    /// Its spec does not parse.
    #[error("its spec: {0}")]
    Spec(SpecError),
    /// Its spec's digest is not the one recorded.
    #[error("its spec does not match its digest")]
    Digest,
    /// Its columns are not its spec's.
    #[error("its columns are not those of its spec")]
    Columns,
    /// Its rows' digest differs.
    #[error("its rows were changed or damaged after it was written (their digest differs)")]
    Rows,
    /// A row that does not belong to its spec.
    #[error("row {index} (point {point}, {strategy}) {why}")]
    Row {
        /// 0-based row.
        index: usize,
        /// Its point.
        point: u64,
        /// Its strategy.
        strategy: String,
        /// What is wrong with it.
        why: &'static str,
    },
}

/// Why a sweep's files or runs failed.
#[derive(Debug, thiserror::Error)]
pub enum SweepError {
    /// A `--shard` that is not `I/N` with `0 <= I < N`.
    #[error("--shard takes I/N with 0 <= I < N, not `{0}`")]
    Shard(String),
    /// A file could not be written.
    #[error("cannot write {}: {why}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        why: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A file could not be read.
    #[error("cannot read {}: {why}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        why: std::io::Error,
    },
    /// A file that is not a results table.
    #[error("{} is not a sweep's results table: {why}", path.display())]
    Table {
        /// The file.
        path: PathBuf,
        /// Why.
        why: TableError,
    },
    /// A trajectory of the sweep does not plan.
    #[error(transparent)]
    Experiment(#[from] controller::experiment::ExperimentError),
    /// A heat map could not be drawn.
    #[error(transparent)]
    Figure(#[from] server::doc::figures::FigureError),
    /// A path that cannot go into a Slurm script.
    #[error(
        "{0:?}: a path with control characters or not in UTF-8 cannot go into the Slurm scripts"
    )]
    ScriptPath(PathBuf),
    /// The output directory or the binary cannot be found.
    #[error("{}: {why}", path.display())]
    Locate {
        /// The path.
        path: PathBuf,
        /// Why.
        why: std::io::Error,
    },
}

/// Why one trial of a sweep failed (stored in its row's `error`).
#[derive(Debug, thiserror::Error)]
pub enum RowError {
    /// The point's overrides are refused.
    #[error(transparent)]
    Experiment(#[from] controller::experiment::ExperimentError),
    /// The trial failed.
    #[error(transparent)]
    Trial(#[from] controller::trial::TrialError),
    /// A strategy the base experiment does not run (a bug of the sweep's grouping).
    #[error("the strategy is not part of the sweep")]
    NotInSweep,
}
