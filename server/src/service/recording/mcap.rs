//! MCAP files: a trial's stored repeats, or a live run as it was streamed. One writer for
//! both, with the topics and schemas of [`super::layout`], zstd-compressed chunks, and the
//! trial's or run's context (gains, plant parameters, version) as metadata records.
//!
//! Files are written front to back without seeking ([`NoSeek`]), so a download streams while
//! it is written and only the chunk being filled is held in memory.

use super::layout::{frame_schema, sample_topics, Row, SampleTopic, EVENTS, STATUS};
use ::mcap::records::{MessageHeader, Metadata};
use ::mcap::write::{NoSeek, WriteOptions, Writer};
use ::mcap::Compression;
use controller::rig::RigKind;
use std::collections::BTreeMap;
use std::io::Write;

/// Message encoding of every channel.
const ENCODING: &str = "json";
/// Bytes of messages per chunk before it is compressed and written.
const CHUNK_BYTES: u64 = 1 << 20;

/// A sample topic's channel in a file.
struct Chan {
    id: u16,
    seq: u32,
}

/// An MCAP file being written.
pub struct McapOut<W: Write> {
    w: Writer<NoSeek<W>>,
    topics: Vec<SampleTopic>,
    schema_ids: Vec<u16>,
    frame_schema: (u16, u16),
    buf: String,
}

/// A set of channels for one series: task, joints, controller (topic names with a prefix).
pub struct Series3(Vec<Chan>);

/// A channel of whole frames (events or status).
pub struct FrameChan(Chan);

/// Nanoseconds of a time in seconds, for log times (0 for NaN or a negative time).
pub fn ns(t_s: f64) -> u64 {
    if t_s.is_finite() && t_s > 0.0 {
        (t_s * 1e9).round().min(u64::MAX as f64) as u64
    } else {
        0
    }
}

fn err(e: ::mcap::McapError) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

impl<W: Write> McapOut<W> {
    /// Starts a file for a rig.
    pub fn new(kind: RigKind, out: W) -> std::io::Result<Self> {
        let opts = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(CHUNK_BYTES))
            .use_chunks(true)
            .disable_seeking(true)
            .library(format!("labconsole {}", crate::VERSION));
        let mut w = opts.create(NoSeek::new(out)).map_err(err)?;
        let topics = sample_topics(kind);
        let mut schema_ids = Vec::new();
        for t in &topics {
            let text = t.schema().to_string();
            schema_ids.push(
                w.add_schema(t.schema_name, "jsonschema", text.as_bytes())
                    .map_err(err)?,
            );
        }
        let ev = frame_schema("labconsole.Event").to_string();
        let st = frame_schema("labconsole.Status").to_string();
        let frame_schema = (
            w.add_schema("labconsole.Event", "jsonschema", ev.as_bytes())
                .map_err(err)?,
            w.add_schema("labconsole.Status", "jsonschema", st.as_bytes())
                .map_err(err)?,
        );
        Ok(McapOut {
            w,
            topics,
            schema_ids,
            frame_schema,
            buf: String::with_capacity(1024),
        })
    }

    /// Adds the sample channels of one series: `PREFIX/task` ... with `PREFIX` empty for a
    /// live run (`/labconsole/task`); `meta` goes into each channel's metadata.
    pub fn series(
        &mut self,
        prefix: &str,
        meta: &BTreeMap<String, String>,
    ) -> std::io::Result<Series3> {
        let mut chans = Vec::new();
        for (t, schema) in self.topics.iter().zip(&self.schema_ids) {
            let topic = match prefix {
                "" => t.topic.to_string(),
                p => format!("{}{p}/{}", "/labconsole/", topic_leaf(t.topic)),
            };
            let id = self
                .w
                .add_channel(*schema, &topic, ENCODING, meta)
                .map_err(err)?;
            chans.push(Chan { id, seq: 0 });
        }
        Ok(Series3(chans))
    }

    /// Adds the events channel (`/labconsole/events`) or the status channel.
    pub fn frames(&mut self, status: bool) -> std::io::Result<FrameChan> {
        let (topic, schema) = if status {
            (STATUS, self.frame_schema.1)
        } else {
            (EVENTS, self.frame_schema.0)
        };
        let id = self
            .w
            .add_channel(schema, topic, ENCODING, &BTreeMap::new())
            .map_err(err)?;
        Ok(FrameChan(Chan { id, seq: 0 }))
    }

    /// Writes one sample: a message on each of the series' channels.
    pub fn row(&mut self, s: &mut Series3, row: &Row, log_ns: u64) -> std::io::Result<()> {
        for (t, c) in self.topics.iter().zip(s.0.iter_mut()) {
            t.message(row, &mut self.buf);
            write_msg(&mut self.w, c, log_ns, self.buf.as_bytes())?;
        }
        Ok(())
    }

    /// Writes a frame (JSON text) on an events or status channel.
    pub fn frame(&mut self, c: &mut FrameChan, json: &str, log_ns: u64) -> std::io::Result<()> {
        write_msg(&mut self.w, &mut c.0, log_ns, json.as_bytes())
    }

    /// Writes a metadata record.
    pub fn metadata(
        &mut self,
        name: &str,
        entries: BTreeMap<String, String>,
    ) -> std::io::Result<()> {
        self.w
            .write_metadata(&Metadata {
                name: name.into(),
                metadata: entries,
            })
            .map_err(err)
    }

    /// Ends the file (summary, footer) and gives back the writer.
    pub fn finish(mut self) -> std::io::Result<W> {
        self.w.finish().map_err(err)?;
        Ok(self.w.into_inner().into_inner())
    }
}

fn write_msg<W: Write>(
    w: &mut Writer<NoSeek<W>>,
    c: &mut Chan,
    log_ns: u64,
    data: &[u8],
) -> std::io::Result<()> {
    let header = MessageHeader {
        channel_id: c.id,
        sequence: c.seq,
        log_time: log_ns,
        publish_time: log_ns,
    };
    c.seq = c.seq.wrapping_add(1);
    w.write_to_known_channel(&header, data).map_err(err)
}

/// `task` of `/labconsole/task`.
fn topic_leaf(topic: &str) -> &str {
    topic.rsplit('/').next().unwrap_or(topic)
}

/// A JSON value as a metadata string: text as itself, anything else as compact JSON.
pub fn meta_text(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}
