//! Streaming: the WebSocket clients' event queues and the distinct telemetry subscriptions.

pub mod clients;
pub mod subscribe;
