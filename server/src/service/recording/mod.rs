//! Recordings in MCAP, and the topics they share with the Foxglove endpoint.
//!
//! - [`layout`]: the topics, their JSON messages and schemas, from the channel table;
//! - [`mcap`]: the MCAP writer (zstd chunks, metadata), streamed without seeking;
//! - [`trial`]: a stored trial as a file;
//! - [`live`]: a live run recorded as it is streamed (`"record": true`).

pub mod layout;
pub mod live;
pub mod mcap;
pub mod trial;
