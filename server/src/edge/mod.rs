//! The HTTP edge: the router and the connection loop, the REST handlers, the Foxglove
//! endpoint, the OpenAPI document and the dashboard's files. Above every other part; nothing
//! below calls into it.

pub mod api;
pub mod app;
pub mod foxglove;
pub mod net;
pub mod openapi;
pub mod stall;
pub mod web;
