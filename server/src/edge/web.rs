//! The dashboard's static files, embedded at build time (see `build.rs`), served at `/`.

use axum::http::{header, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

include!(concat!(env!("OUT_DIR"), "/web_files.rs"));

/// A dashboard file by URL path, or a 404 in the API's error shape.
pub fn file(path: &str) -> Response {
    match WEB_FILES.iter().find(|(p, _, _)| *p == path) {
        Some((_, mime, bytes)) => (
            [
                (header::CONTENT_TYPE, *mime),
                (header::CACHE_CONTROL, "no-cache"),
            ],
            *bytes,
        )
            .into_response(),
        None => crate::error::ApiError::not_found(format!("no file {path}")).into_response(),
    }
}

/// Adds `/` (the page) to a router; its other files are served by path from the fallback.
pub fn routes<S: Clone + Send + Sync + 'static>(r: Router<S>) -> Router<S> {
    r.route("/", get(|| async { file("/index.html") }))
        .route("/favicon.ico", get(|| async { StatusCode::NO_CONTENT }))
}
