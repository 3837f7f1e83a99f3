//! The API's one error type. Request bodies are parsed by the handlers with serde, and their
//! errors reported as [`ApiError::BadRequest`] in the same shape.
//!
//! Every error body is `{"error": {"code", "message", "details"}}`. Client errors carry a
//! readable message; internal errors return a generic 500 body and log the detail once, here.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde_json::{Value, json};

use super::dto::{ErrorBody, ErrorCode, ErrorDetail};

/// An API error, mapped to a status code and the error body.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    /// 400: the request is malformed.
    #[error("{message}")]
    BadRequest {
        /// What is wrong.
        message: String,
    },
    /// 401: no valid bearer token.
    #[error("a valid bearer token is required")]
    Unauthorized,
    /// 404: no such resource.
    #[error("{message}")]
    NotFound {
        /// What is missing.
        message: String,
    },
    /// 409: not allowed in the current state.
    #[error("{message}")]
    Conflict {
        /// Why.
        message: String,
        /// Phase, expected events, ...
        details: Value,
    },
    /// 422: well-formed but invalid (a plan with diagnostics).
    #[error("{message}")]
    Unprocessable {
        /// Why.
        message: String,
        /// Per-stitch diagnostics, ...
        details: Value,
    },
    /// 503: the robot is in fault (or the loop is not accepting commands).
    #[error("{message}")]
    Unavailable {
        /// Why.
        message: String,
        /// State details.
        details: Value,
    },
    /// 408: the request took longer than the server allows.
    #[error("the request took longer than {seconds} s")]
    Timeout {
        /// The limit.
        seconds: u64,
    },
    /// 413: the request body is larger than the server accepts.
    #[error("the request body is larger than {limit_bytes} bytes")]
    PayloadTooLarge {
        /// The limit.
        limit_bytes: usize,
    },
    /// 500: a bug or an unexpected failure; the detail is logged, not returned.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ApiError {
    /// A 400.
    pub fn bad_request(message: impl Into<String>) -> Self {
        Self::BadRequest {
            message: message.into(),
        }
    }

    /// A 500 from anything displayable.
    pub fn internal(e: impl std::fmt::Display) -> Self {
        Self::Internal(e.to_string())
    }

    fn parts(&self) -> (StatusCode, ErrorCode, Value) {
        match self {
            ApiError::BadRequest { .. } => {
                (StatusCode::BAD_REQUEST, ErrorCode::BadRequest, Value::Null)
            }
            ApiError::Unauthorized => (
                StatusCode::UNAUTHORIZED,
                ErrorCode::Unauthorized,
                Value::Null,
            ),
            ApiError::NotFound { .. } => (StatusCode::NOT_FOUND, ErrorCode::NotFound, Value::Null),
            ApiError::Conflict { details, .. } => {
                (StatusCode::CONFLICT, ErrorCode::Conflict, details.clone())
            }
            ApiError::Unprocessable { details, .. } => (
                StatusCode::UNPROCESSABLE_ENTITY,
                ErrorCode::Invalid,
                details.clone(),
            ),
            ApiError::Unavailable { details, .. } => (
                StatusCode::SERVICE_UNAVAILABLE,
                ErrorCode::Fault,
                details.clone(),
            ),
            ApiError::Timeout { seconds } => (
                StatusCode::REQUEST_TIMEOUT,
                ErrorCode::Timeout,
                json!({"limit_s": seconds}),
            ),
            ApiError::PayloadTooLarge { limit_bytes } => (
                StatusCode::PAYLOAD_TOO_LARGE,
                ErrorCode::PayloadTooLarge,
                json!({"limit_bytes": limit_bytes}),
            ),
            ApiError::Internal(_) => (
                StatusCode::INTERNAL_SERVER_ERROR,
                ErrorCode::Internal,
                Value::Null,
            ),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let (status, code, details) = self.parts();
        let message = match &self {
            ApiError::Internal(detail) => {
                tracing::error!(%detail, "internal error");
                "internal server error".to_owned()
            }
            other => other.to_string(),
        };
        let body = ErrorBody {
            error: ErrorDetail {
                code,
                message,
                details,
            },
        };
        (status, axum::Json(body)).into_response()
    }
}
