//! Streaming: [`streams::Streams`], the one service the hub feeds and every WebSocket client
//! reads, over the clients' event queues and the distinct telemetry subscriptions.

pub mod clients;
pub mod streams;
pub mod subscribe;
