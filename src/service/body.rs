//! Reading request bodies, and what a body that cannot be read answers:
//! a declared or actual size past the limit is 413, a body that stops
//! arriving for the idle timeout is 408, anything else broken is 400.
//! axum alone reports the idle timeout as a broken body (400, or 500 inside
//! multipart), and refuses an oversized `Content-Length` only after waiting
//! for bytes that may never come.

use std::error::Error;

use axum::body::Bytes;
use axum::extract::{FromRequest, Request};
use axum::http::{HeaderMap, StatusCode, header};

use super::AppState;
use super::error::AppError;

pub fn too_large(limit: usize) -> AppError {
    AppError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
        format!("request body is larger than the limit of {limit} bytes"),
    )
}

/// 413 at once when `Content-Length` already says the body is too large.
pub fn check_declared_length(headers: &HeaderMap, limit: usize) -> Result<(), AppError> {
    let declared = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    match declared {
        Some(n) if n > u64::try_from(limit).unwrap_or(u64::MAX) => Err(too_large(limit)),
        _ => Ok(()),
    }
}

fn is_idle_timeout(err: &(dyn Error + 'static)) -> bool {
    let mut cur = Some(err);
    while let Some(e) = cur {
        if e.is::<tower_http::timeout::TimeoutError>() {
            return true;
        }
        cur = e.source();
    }
    false
}

/// The API's error for a body read that failed with `err` (whose own
/// status is `status`); `other` is the error for a body that is malformed.
pub fn read_error(
    err: &(dyn Error + 'static),
    status: StatusCode,
    limit: usize,
    other: impl FnOnce() -> AppError,
) -> AppError {
    if is_idle_timeout(err) {
        AppError::new(
            StatusCode::REQUEST_TIMEOUT,
            "timeout",
            "the request body stopped arriving (no data for the body idle timeout)",
        )
    } else if status == StatusCode::PAYLOAD_TOO_LARGE {
        too_large(limit)
    } else {
        other()
    }
}

/// The whole body as bytes, with the errors above as JSON.
pub struct WholeBody(pub Bytes);

impl FromRequest<AppState> for WholeBody {
    type Rejection = AppError;
    async fn from_request(req: Request, state: &AppState) -> Result<Self, AppError> {
        let limit = state.config.max_body_bytes;
        check_declared_length(req.headers(), limit)?;
        Bytes::from_request(req, state)
            .await
            .map(WholeBody)
            .map_err(|e| {
                read_error(&e, e.status(), limit, || {
                    AppError::bad_request("invalid_body", e.body_text())
                })
            })
    }
}
