//! The service's one error type. Every failure a client can see becomes
//! `{"error": {"code", "message", ...}}` with a stable `code`; internal
//! details are logged, never sent.

use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::core::bvh::ParseError;
use crate::store::StoreError;

#[derive(Debug, Clone, Serialize)]
pub struct ErrorBody {
    pub code: &'static str,
    pub message: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub line: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub column: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint: Option<String>,
    /// The multipart file the error is about.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub file: Option<String>,
    /// The request parameter or settings field at fault.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// A finer, stable reason within `code` (e.g. the BVH parse error kind).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<&'static str>,
}

/// The body is boxed so that a `Result<_, AppError>` stays small (clippy's
/// `result_large_err`): errors are rare, `Ok` values are passed everywhere.
#[derive(Debug, Clone)]
pub struct AppError {
    pub status: StatusCode,
    pub body: Box<ErrorBody>,
}

impl AppError {
    pub fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> AppError {
        AppError {
            status,
            body: Box::new(ErrorBody {
                code,
                message: message.into(),
                line: None,
                column: None,
                joint: None,
                file: None,
                field: None,
                reason: None,
            }),
        }
    }

    pub fn bad_request(code: &'static str, message: impl Into<String>) -> AppError {
        AppError::new(StatusCode::BAD_REQUEST, code, message)
    }

    pub fn invalid_parameter(field: &str, message: impl Into<String>) -> AppError {
        let mut e = AppError::bad_request("invalid_parameter", message);
        e.body.field = Some(field.to_owned());
        e
    }

    pub fn not_found(code: &'static str, message: impl Into<String>) -> AppError {
        AppError::new(StatusCode::NOT_FOUND, code, message)
    }

    pub fn internal(context: &str, err: impl std::fmt::Display) -> AppError {
        tracing::error!(%err, context, "internal error");
        AppError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            "internal error; the server log has the details",
        )
    }

    pub fn with_file(mut self, file: impl Into<String>) -> AppError {
        self.body.file = Some(file.into());
        self
    }

    pub fn with_joint(mut self, joint: impl Into<String>) -> AppError {
        self.body.joint = Some(joint.into());
        self
    }

    pub fn with_reason(mut self, reason: &'static str) -> AppError {
        self.body.reason = Some(reason);
        self
    }

    /// A skeleton that does not map onto the canonical body: 422 with the
    /// rig's message, which names the canonical joints not found.
    pub fn unmapped(message: &str) -> AppError {
        AppError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            "skeleton_unmapped",
            message.to_owned(),
        )
    }

    /// A BVH file that does not parse: 400 with where and why.
    pub fn invalid_bvh(e: &ParseError) -> AppError {
        let mut err = AppError::bad_request("invalid_bvh", e.to_string());
        err.body.line = Some(e.line);
        err.body.column = Some(e.column);
        err.body.joint = e.joint.clone();
        err.body.reason = Some(e.kind.code());
        err
    }
}

impl From<StoreError> for AppError {
    fn from(e: StoreError) -> AppError {
        match e {
            StoreError::SkeletonMismatch { difference, .. } => AppError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "skeleton_mismatch",
                format!(
                    "the clip's skeleton differs from the collection's at joint {}: {} ({SINGLE_RIG})",
                    difference.joint, difference.reason
                ),
            )
            .with_joint(difference.joint),
            StoreError::Unmapped { message, .. } => AppError::unmapped(&message),
            e @ StoreError::MixedRigs => {
                AppError::new(StatusCode::CONFLICT, "mixed_rigs", e.to_string())
            }
            other => AppError::internal("store", other),
        }
    }
}

impl IntoResponse for AppError {
    fn into_response(self) -> Response {
        (
            self.status,
            axum::Json(serde_json::json!({ "error": self.body })),
        )
            .into_response()
    }
}

pub type AppResult<T> = Result<T, AppError>;

/// Why a collection refuses another skeleton, for `skeleton_mismatch`.
pub const SINGLE_RIG: &str = "this collection's features are skeleton-bound (the paper preset, or features.body = skeleton), so it holds clips of one skeleton; the default preset takes every rig that maps onto the canonical body";
