//! One error type for the API: every client error is a 4xx with
//! `{"error": {"code": "snake_case", "message": "sentence"}}`, including malformed JSON, a wrong
//! content type, unknown fields and bodies over the limit.

use axum::extract::rejection::{BytesRejection, FailedToBufferBody, JsonRejection};
use axum::extract::{FromRequest, Request};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::de::DeserializeOwned;

/// An API error: a status, a machine code and a sentence.
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    /// HTTP status.
    pub status: StatusCode,
    /// snake_case code.
    pub code: &'static str,
    /// Human sentence.
    pub message: String,
}

impl ApiError {
    /// An error with status, code and message (a sentence, or a typed error's `Display`).
    pub fn new(status: StatusCode, code: &'static str, message: impl std::fmt::Display) -> Self {
        ApiError {
            status,
            code,
            message: message.to_string(),
        }
    }

    /// 400 `bad_request`.
    pub fn bad_request(message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::BAD_REQUEST, "bad_request", message)
    }

    /// 422 with a code.
    pub fn invalid(code: &'static str, message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, message)
    }

    /// 404 `not_found`.
    pub fn not_found(message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::NOT_FOUND, "not_found", message)
    }

    /// 409 with a code.
    pub fn conflict(code: &'static str, message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::CONFLICT, code, message)
    }

    /// 429 `busy`: one of the bounded queues clients fill (the control thread's commands,
    /// trials, tunings, trajectory builds, figures) is full; try again shortly. A 429, not a
    /// 503: the server is up and answering, the clients asked for more than it queues (503 is
    /// for the server's own state: a stopped control thread, no font, its connection limits).
    pub fn busy(message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::TOO_MANY_REQUESTS, "busy", message)
    }

    /// 500 `internal` (a bug or the store failed); the message says what.
    pub fn internal(message: impl std::fmt::Display) -> Self {
        Self::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", message)
    }
}

impl From<controller::experiment::ExperimentError> for ApiError {
    /// An experiment refused: its own stable code; 422 for the input, 500 for a failed run.
    fn from(e: controller::experiment::ExperimentError) -> Self {
        let status = match &e {
            e if e.is_input() => StatusCode::UNPROCESSABLE_ENTITY,
            _ => StatusCode::INTERNAL_SERVER_ERROR,
        };
        ApiError::new(status, e.code(), e.to_string())
    }
}

impl From<crate::store::StoreError> for ApiError {
    /// The store failing is the server's fault: a 500 that says what failed.
    fn from(e: crate::store::StoreError) -> Self {
        ApiError::internal(e.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let refusal = Refusal {
            code: self.code,
            message: self.message.clone(),
        };
        let body = ErrorBody {
            error: ErrorDetail {
                code: self.code.to_string(),
                message: self.message,
            },
        };
        let mut r = (self.status, axum::Json(body)).into_response();
        r.extensions_mut().insert(refusal);
        r
    }
}

/// An error answer's code and sentence, kept in the response's extensions for the audit trail
/// (the body is already bytes by then).
#[derive(Debug, Clone)]
pub struct Refusal {
    /// The code.
    pub code: &'static str,
    /// The sentence.
    pub message: String,
}

/// What a handler tells the audit trail of what it did (a gains diff, a run's trajectory), in
/// the response's extensions.
#[derive(Debug, Clone)]
pub struct AuditNote(pub String);

/// The error body of every 4xx and 5xx: `{"error": {"code", "message"}}`.
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
#[schema(example = json!({"error": {"code": "unknown_strategy", "message": "unknown strategy `hexapod` for rig mapaman; it has: single, dual, double-dual"}}))]
pub struct ErrorBody {
    /// The error.
    pub error: ErrorDetail,
}

/// Code and sentence.
#[derive(Debug, Clone, serde::Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// snake_case code (`not_found`, `unknown_strategy`, `rate_limited`, ...).
    pub code: String,
    /// Human sentence.
    pub message: String,
}

/// A JSON body whose every rejection is an [`ApiError`].
pub struct Json<T>(pub T);

impl<S, T> FromRequest<S> for Json<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, Self::Rejection> {
        match axum::Json::<T>::from_request(req, state).await {
            Ok(axum::Json(v)) => Ok(Json(v)),
            Err(r) => Err(rejection(r)),
        }
    }
}

fn rejection(r: JsonRejection) -> ApiError {
    match r {
        JsonRejection::MissingJsonContentType(_) => ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "unsupported_media_type",
            "the body must be JSON, with Content-Type: application/json",
        ),
        JsonRejection::JsonSyntaxError(e) => {
            ApiError::bad_request(format!("the body is not valid JSON: {}", e.body_text()))
        }
        JsonRejection::JsonDataError(e) => ApiError::invalid(
            "invalid_body",
            format!("the body does not fit: {}", e.body_text()),
        ),
        JsonRejection::BytesRejection(BytesRejection::FailedToBufferBody(
            FailedToBufferBody::LengthLimitError(_),
        )) => ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body_too_large",
            "the body is larger than the server's limit",
        ),
        JsonRejection::BytesRejection(e) => {
            ApiError::bad_request(format!("cannot read the body: {}", e.body_text()))
        }
        other => ApiError::bad_request(other.body_text()),
    }
}

/// A path parameter whose rejection is an [`ApiError`].
pub struct Path<T>(pub T);

impl<S, T> axum::extract::FromRequestParts<S> for Path<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, Self::Rejection> {
        match axum::extract::Path::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Path(v)) => Ok(Path(v)),
            Err(e) => Err(ApiError::bad_request(format!(
                "bad path parameter: {}",
                e.body_text()
            ))),
        }
    }
}

/// A query string whose rejection (unknown or malformed parameter) is a 400 [`ApiError`].
pub struct Query<T>(pub T);

impl<S, T> axum::extract::FromRequestParts<S> for Query<T>
where
    T: DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut axum::http::request::Parts,
        state: &S,
    ) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(Query(v)),
            Err(e) => Err(ApiError::bad_request(e.body_text())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use tower::ServiceExt;

    /// The status and code a small router (body limit 64 bytes) answers `body` with.
    async fn answer(body: Body) -> (StatusCode, String) {
        let app = axum::Router::new()
            .route(
                "/",
                axum::routing::post(|Json(v): Json<Vec<u8>>| async move { v.len().to_string() }),
            )
            .layer(axum::extract::DefaultBodyLimit::max(64));
        let req = Request::post("/")
            .header("content-type", "application/json")
            .body(body)
            .unwrap();
        let resp = app.oneshot(req).await.unwrap();
        let status = resp.status();
        let bytes = axum::body::to_bytes(resp.into_body(), 1 << 16)
            .await
            .unwrap();
        let text = String::from_utf8_lossy(&bytes).into_owned();
        (status, text)
    }

    #[tokio::test]
    async fn a_body_over_the_limit_is_413_with_its_length_or_chunked() {
        let big = format!("[{}0]", "0,".repeat(100));
        let (status, text) = answer(Body::from(big.clone())).await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{text}");
        assert!(text.contains("\"body_too_large\""), "{text}");
        // No Content-Length: the limit trips while the body streams in.
        let chunks: Vec<Result<bytes::Bytes, std::io::Error>> = big
            .as_bytes()
            .chunks(16)
            .map(|c| Ok(bytes::Bytes::copy_from_slice(c)))
            .collect();
        let (status, text) = answer(Body::from_stream(futures_util::stream::iter(chunks))).await;
        assert_eq!(status, StatusCode::PAYLOAD_TOO_LARGE, "{text}");
        assert!(text.contains("\"body_too_large\""), "{text}");
        let (status, text) = answer(Body::from("[1,2]")).await;
        assert_eq!((status, text.as_str()), (StatusCode::OK, "2"));
    }
}
