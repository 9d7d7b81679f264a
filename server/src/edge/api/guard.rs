//! The access middleware in front of every route: `crate::guard::security`'s rules (the host, the
//! origin, the operator token) and `crate::guard::limits`' rate limit, applied to each request with
//! the server's state.

use crate::error::ApiError;
use crate::guard::security::{csp, mutating};
use crate::service::state::AppState;
use axum::extract::{ConnectInfo, Request, State};
use axum::http::{header, HeaderValue, Method, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::SocketAddr;

/// The access middleware, in order: the host (421), the origin (403), CORS preflights, the
/// rate limit of mutating requests (429, never the e-stop), the operator token (401); then
/// CORS and the page's CSP on the answer.
pub async fn guard(State(s): State<AppState>, req: Request, next: Next) -> Response {
    let host = match s.access.check_host(req.uri(), req.headers()) {
        Ok(h) => h,
        Err(e) => return e.into_response(),
    };
    let origin = req.headers().get(header::ORIGIN).cloned();
    if !s.access.origin_allowed(req.headers()) {
        return ApiError::new(
            StatusCode::FORBIDDEN,
            "forbidden_origin",
            "this origin may not use the console",
        )
        .into_response();
    }
    let method = req.method().clone();
    if method == Method::OPTIONS {
        let mut r = StatusCode::NO_CONTENT.into_response();
        finish(&mut r, origin.as_ref(), &host);
        return r;
    }
    let estop = req.uri().path() == "/api/estop";
    // `GET /api/auth` is the token's probe: checked and rate-limited as a mutation is, so it
    // is no faster an oracle for guessing the token than a mutation.
    if (mutating(&method) && !estop) || req.uri().path() == "/api/auth" {
        if let Some(ConnectInfo(peer)) = req.extensions().get::<ConnectInfo<SocketAddr>>() {
            if let Err(r) = s.rate.check(peer.ip()) {
                return r;
            }
        }
        if !s.access.token_ok(req.headers().get(header::AUTHORIZATION)) {
            return ApiError::new(
                StatusCode::UNAUTHORIZED,
                "unauthorized",
                "this request needs the operator token: Authorization: Bearer TOKEN",
            )
            .into_response();
        }
    }
    let mut r = next.run(req).await;
    finish(&mut r, origin.as_ref(), &host);
    r
}

/// CORS for an allowed origin, and the CSP naming our own WebSocket origin.
fn finish(r: &mut Response, origin: Option<&HeaderValue>, host: &str) {
    let h = r.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&csp(Some(host))) {
        h.insert(header::CONTENT_SECURITY_POLICY, v);
    }
    if let Some(o) = origin {
        h.insert(header::ACCESS_CONTROL_ALLOW_ORIGIN, o.clone());
        h.insert(
            header::ACCESS_CONTROL_ALLOW_HEADERS,
            HeaderValue::from_static("authorization, content-type"),
        );
        h.insert(
            header::ACCESS_CONTROL_ALLOW_METHODS,
            HeaderValue::from_static("GET, POST, PUT, DELETE, OPTIONS"),
        );
        h.insert(header::VARY, HeaderValue::from_static("origin"));
    }
}
