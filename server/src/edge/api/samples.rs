//! A trial's recorded series, three ways: `samples.csv` and `samples.parquet` stream every
//! committed repeat (one repeat in memory at a time, however large the trial), and `samples`
//! gives one repeat's chosen channels as columnar JSON, decimated server-side for plots.

use super::ApiResult;
use crate::doc::series::{writer_props, Series, SeriesError};
use crate::doc::wire::SamplesDoc;
use crate::error::{ApiError, Path, Query};
use crate::service::state::AppState;
use crate::store::RepeatRow;
use arrow_array::{ArrayRef, RecordBatch, StringArray, UInt32Array};
use arrow_schema::{DataType, Field, Schema};
use axum::body::{Body, Bytes};
use axum::extract::State;
use axum::http::header;
use axum::response::{IntoResponse, Response};
use controller::rig::RigKind;
use serde::Deserialize;
use std::sync::Arc;
use tokio::sync::mpsc;

/// Bytes per streamed chunk.
const CHUNK: usize = 256 * 1024;
/// Largest `max_points`.
pub const MAX_POINTS: usize = 200_000;

pub(super) type Chunk = Result<Bytes, std::io::Error>;

/// A streamed body fed by a blocking producer (the store is synchronous): at most a few chunks
/// wait in the channel, so memory stays bounded whatever the trial's size; a client that goes
/// away stops the producer at its next chunk.
pub(super) fn stream(produce: impl FnOnce(mpsc::Sender<Chunk>) + Send + 'static) -> Body {
    let (tx, rx) = mpsc::channel::<Chunk>(4);
    tokio::task::spawn_blocking(move || produce(tx));
    Body::from_stream(futures_util::stream::unfold(rx, |mut rx| async move {
        rx.recv().await.map(|c| (c, rx))
    }))
}

/// The trial's repeats, or 404 when there is no such trial.
pub(super) async fn repeats_of(s: &AppState, id: i64) -> ApiResult<Vec<RepeatRow>> {
    let (request, repeats) = s
        .store
        .call(move |st| match st.trial(id)? {
            Some(row) => st.repeats(id).map(|r| Some((row.request, r))),
            None => Ok(None),
        })
        .await?
        .ok_or_else(|| ApiError::not_found(format!("no trial {id}")))?;
    super::trials::this_rigs(s, id, &request)?;
    Ok(repeats)
}

/// The stream's error: the body ends there (the client sees a cut transfer, never a body that
/// looks whole).
pub(super) fn broken(e: impl std::fmt::Display) -> Chunk {
    Err(std::io::Error::other(e.to_string()))
}

#[utoipa::path(get, path = "/api/trials/{id}/samples.csv", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "The recorded series of every committed repeat, streamed: strategy, repeat (0-based), t_s, then the channels (empty where there was no value)", content_type = "text/csv", body = String),
              (status = 404, description = "No such trial", body = Object)))]
/// A trial's recorded series as CSV, streamed.
pub async fn samples_csv(State(s): State<AppState>, Path(id): Path<i64>) -> ApiResult<Response> {
    let repeats = repeats_of(&s, id).await?;
    Ok(csv_response(s, Tapes::Trial { id, repeats }))
}

/// Where a download's series come from: a trial's committed repeats, or a live run's one
/// series (labelled with its strategy, repeat 0).
pub(super) enum Tapes {
    /// A stored trial's repeats.
    Trial { id: i64, repeats: Vec<RepeatRow> },
    /// A stored live run.
    Run { id: u64, strategy: String },
}

impl Tapes {
    /// The `(strategy, repeat)` of each series, in order.
    fn keys(&self) -> Vec<(String, u32)> {
        match self {
            Tapes::Trial { repeats, .. } => repeats
                .iter()
                .map(|r| (r.strategy.clone(), r.repeat))
                .collect(),
            Tapes::Run { strategy, .. } => vec![(strategy.clone(), 0)],
        }
    }

    /// One series, read from the store (`None`: deleted meanwhile).
    pub(super) fn load(
        &self,
        store: &crate::store::Store,
        kind: RigKind,
        strategy: &str,
        repeat: u32,
        only: Option<&[&str]>,
    ) -> Result<Option<Series>, crate::store::StoreError> {
        match self {
            Tapes::Trial { id, .. } => store.series(kind, *id, strategy, repeat, only),
            Tapes::Run { id, .. } => store.run_series(kind, *id, only),
        }
    }
}

/// The CSV download of `tapes`, streamed.
pub(super) fn csv_response(s: AppState, tapes: Tapes) -> Response {
    let kind = s.kind();
    let body = stream(move |tx| {
        let mut buf = crate::doc::channels::csv_header(kind);
        for (strategy, repeat) in tapes.keys() {
            let series = match tapes.load(&s.store, kind, &strategy, repeat, None) {
                Ok(Some(x)) => x,
                Ok(None) => continue, // deleted meanwhile
                Err(e) => {
                    let _ = tx.blocking_send(broken(e));
                    return;
                }
            };
            let full = aligned(kind, &series);
            for k in 0..full.len() {
                csv_row(&mut buf, &strategy, repeat, &full, k);
                if buf.len() >= CHUNK && tx.blocking_send(Ok(take(&mut buf))).is_err() {
                    return;
                }
            }
        }
        let _ = tx.blocking_send(Ok(take(&mut buf)));
    });
    ([(header::CONTENT_TYPE, "text/csv; charset=utf-8")], body).into_response()
}

fn take(buf: &mut String) -> Bytes {
    Bytes::from(std::mem::take(buf).into_bytes())
}

/// One CSV row of sample `k`.
fn csv_row(out: &mut String, strategy: &str, repeat: u32, s: &Series, k: usize) {
    use std::fmt::Write as _;
    let _ = write!(out, "{strategy},{repeat},{:.4}", s.t_s[k]);
    for col in &s.cols {
        let v = col[k];
        if v.is_finite() {
            let _ = write!(out, ",{v:.5}");
        } else {
            out.push(',');
        }
    }
    out.push('\n');
}

/// The series with every channel of the rig, in order (a channel it lacks is all NaN), so
/// every repeat of a download has the same columns.
fn aligned(kind: RigKind, s: &Series) -> Series {
    let mut full = Series::new(kind);
    full.t_s = s.t_s.clone();
    for (name, col) in full.names.iter().zip(full.cols.iter_mut()) {
        *col = s
            .col(name)
            .map_or_else(|| vec![f32::NAN; s.len()], <[f32]>::to_vec);
    }
    full
}

/// The download's schema: strategy, repeat, then the series' columns.
fn download_schema(kind: RigKind) -> Arc<Schema> {
    let mut fields = vec![
        Field::new("strategy", DataType::Utf8, false),
        Field::new("repeat", DataType::UInt32, false),
        Field::new("t_s", DataType::Float64, false),
    ];
    fields.extend(
        crate::doc::channels::channels(kind)
            .iter()
            .map(|c| Field::new(c.name, DataType::Float32, true)),
    );
    Arc::new(Schema::new(fields))
}

/// A `Write` that hands full chunks to the stream.
pub(super) struct ChunkWriter {
    pub(super) tx: mpsc::Sender<Chunk>,
    pub(super) buf: Vec<u8>,
}

impl std::io::Write for ChunkWriter {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(b);
        if self.buf.len() >= CHUNK {
            self.flush()?;
        }
        Ok(b.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        if self.buf.is_empty() {
            return Ok(());
        }
        let chunk = Bytes::from(std::mem::take(&mut self.buf));
        self.tx
            .blocking_send(Ok(chunk))
            .map_err(|_| std::io::Error::new(std::io::ErrorKind::BrokenPipe, "client gone"))
    }
}

#[utoipa::path(get, path = "/api/trials/{id}/samples.parquet", params(("id" = i64, Path, description = "Trial id")),
    responses((status = 200, description = "The recorded series of every committed repeat as one Parquet file (one row group per repeat; strategy, repeat, t_s (f64), the channels (f32, null where there was no value)), streamed", content_type = "application/vnd.apache.parquet", body = Vec<u8>),
              (status = 404, description = "No such trial", body = Object)))]
/// A trial's recorded series as Parquet, for pandas, polars and pyarrow; streamed.
pub async fn samples_parquet(
    State(s): State<AppState>,
    Path(id): Path<i64>,
) -> ApiResult<Response> {
    let repeats = repeats_of(&s, id).await?;
    Ok(parquet_response(s, Tapes::Trial { id, repeats }))
}

/// The Parquet download of `tapes`, streamed (one row group per series).
pub(super) fn parquet_response(s: AppState, tapes: Tapes) -> Response {
    let kind = s.kind();
    let body = stream(move |tx| {
        let schema = download_schema(kind);
        let props = writer_props(schema.fields().iter().map(|f| f.name().as_str()));
        let out = ChunkWriter {
            tx: tx.clone(),
            buf: Vec::new(),
        };
        let mut w = match parquet::arrow::ArrowWriter::try_new(out, schema.clone(), Some(props)) {
            Ok(w) => w,
            Err(e) => {
                let _ = tx.blocking_send(broken(e));
                return;
            }
        };
        for (strategy, repeat) in tapes.keys() {
            let series = match tapes.load(&s.store, kind, &strategy, repeat, None) {
                Ok(Some(x)) => aligned(kind, &x),
                Ok(None) => continue,
                Err(e) => {
                    let _ = tx.blocking_send(broken(e));
                    return;
                }
            };
            let batch = series.batch().and_then(|b| {
                let n = b.num_rows();
                let mut cols: Vec<ArrayRef> = vec![
                    Arc::new(StringArray::from(vec![strategy.as_str(); n])),
                    Arc::new(UInt32Array::from(vec![repeat; n])),
                ];
                cols.extend(b.columns().iter().cloned());
                RecordBatch::try_new(schema.clone(), cols).map_err(SeriesError::Batch)
            });
            let written = batch
                .map_err(broken)
                .and_then(|b| w.write(&b).and_then(|_| w.flush()).map_err(broken));
            if let Err(chunk) = written {
                let _ = tx.blocking_send(chunk);
                return;
            }
        }
        match w.into_inner() {
            Ok(mut out) => {
                let _ = std::io::Write::flush(&mut out);
            }
            Err(e) => {
                let _ = tx.blocking_send(broken(e));
            }
        }
    });
    (
        [
            (header::CONTENT_TYPE, "application/vnd.apache.parquet"),
            (
                header::CONTENT_DISPOSITION,
                "attachment; filename=\"samples.parquet\"",
            ),
        ],
        body,
    )
        .into_response()
}

/// `GET /api/trials/{id}/samples?strategy=S&repeat=K&channels=a,b&max_points=N`.
#[derive(Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
pub struct SamplesQuery {
    /// The strategy (default: the trial's first).
    pub strategy: Option<String>,
    /// The 0-based repeat (default 0).
    pub repeat: Option<u32>,
    /// Channel names, comma-separated (default: every channel).
    pub channels: Option<String>,
    /// Points per channel at most (2..=200000, default 2000): longer series are decimated,
    /// keeping each bucket's minimum and maximum.
    #[param(minimum = 2, maximum = 200000)]
    pub max_points: Option<usize>,
}

#[utoipa::path(get, path = "/api/trials/{id}/samples", params(("id" = i64, Path, description = "Trial id"), SamplesQuery),
    responses((status = 200, description = "One repeat's channels in columns (`t_s`, `channels`), decimated to `max_points` (min and max per bucket); `samples` is the repeat's full length", body = SamplesDoc),
              (status = 404, description = "No such trial, or that repeat is not committed", body = Object),
              (status = 422, description = "Unknown channel or strategy, or max_points out of range", body = Object)))]
/// One repeat's series, decimated for plotting.
pub async fn samples_json(
    State(s): State<AppState>,
    Path(id): Path<i64>,
    Query(q): Query<SamplesQuery>,
) -> ApiResult<axum::Json<SamplesDoc>> {
    let kind = s.kind();
    let max_points = q.max_points.unwrap_or(2000);
    if !(2..=MAX_POINTS).contains(&max_points) {
        return Err(ApiError::invalid(
            "invalid_max_points",
            format!("max_points must be between 2 and {MAX_POINTS}, not {max_points}"),
        ));
    }
    let known = crate::doc::channels::channels(kind);
    let wanted: Option<Vec<&'static str>> = match q.channels.as_deref() {
        None => None,
        Some(list) => {
            let mut v = Vec::new();
            for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
                let c = known.iter().find(|c| c.name == name).ok_or_else(|| {
                    ApiError::invalid(
                        "invalid_channels",
                        format!(
                            "no channel `{}` on {}; channels: {}",
                            trajectories::quote(name),
                            kind.name(),
                            known.iter().map(|c| c.name).collect::<Vec<_>>().join(", ")
                        ),
                    )
                })?;
                if !v.contains(&c.name) {
                    v.push(c.name);
                }
            }
            if v.is_empty() {
                return Err(ApiError::invalid(
                    "invalid_channels",
                    "channels names at least one channel",
                ));
            }
            Some(v)
        }
    };
    let reps = repeats_of(&s, id).await?;
    let strategy = match &q.strategy {
        Some(st) => kind
            .strategy(st)
            .map_err(|e| ApiError::invalid("unknown_strategy", e))?
            .name()
            .to_string(),
        None => reps
            .first()
            .map(|r| r.strategy.clone())
            .ok_or_else(|| ApiError::not_found(format!("trial {id} has no committed repeat")))?,
    };
    let repeat = q.repeat.unwrap_or(0);
    let series = tokio::task::spawn_blocking(move || {
        s.store
            .series(kind, id, &strategy, repeat, wanted.as_deref())
            .map(|x| x.map(|x| (strategy, x)))
    })
    .await
    .map_err(|e| ApiError::internal(e.to_string()))??;
    let Some((strategy, series)) = series else {
        return Err(ApiError::not_found(format!(
            "trial {id} has no committed repeat {repeat} of {}",
            q.strategy.as_deref().unwrap_or("its first strategy")
        )));
    };
    let d = series.decimate(max_points);
    let num = |v: f32| crate::doc::wire::num(f64::from(v));
    Ok(axum::Json(SamplesDoc {
        id,
        strategy,
        repeat,
        samples: series.len(),
        points: d.len(),
        decimated: d.len() < series.len(),
        t_s: d.t_s.iter().map(|t| crate::doc::wire::num(*t)).collect(),
        channels: d
            .names
            .iter()
            .zip(&d.cols)
            .map(|(name, col)| (name.to_string(), col.iter().map(|v| num(*v)).collect()))
            .collect(),
    }))
}
