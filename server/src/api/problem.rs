//! Every error the API returns is an RFC 9457 problem document (`application/problem+json`) with a stable
//! `code` that clients may match on. Errors from the store, the blob store, validation and axum's extractors
//! are mapped here, once.

use axum::extract::rejection::PathRejection;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use crate::domain::Invalid;
use crate::store::{BlobError, StoreError};

#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Problem {
    /// A URI reference naming the problem type; `/problems/<code>`.
    #[serde(rename = "type")]
    pub problem_type: String,
    pub title: String,
    pub status: u16,
    pub detail: String,
    /// Stable, machine-readable name of the problem.
    pub code: String,
    /// The request field at fault, when one is.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
}

/// Declares [`Code`]: every `code` a problem document can carry, so that none escapes the documented table
/// (`docs/api.md`, checked by a test).
macro_rules! problem_codes {
    ($($variant:ident => $text:literal,)*) => {
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum Code {
            $($variant,)*
        }

        impl Code {
            pub const ALL: &'static [Code] = &[$(Code::$variant,)*];

            pub fn as_str(self) -> &'static str {
                match self {
                    $(Code::$variant => $text,)*
                }
            }
        }
    };
}

problem_codes! {
    InvalidField => "invalid_field",
    InvalidQuery => "invalid_query",
    InvalidPath => "invalid_path",
    MalformedJson => "malformed_json",
    UnreadableBody => "unreadable_body",
    UnsupportedMediaType => "unsupported_media_type",
    NotFound => "not_found",
    RouteNotFound => "route_not_found",
    MethodNotAllowed => "method_not_allowed",
    Deleted => "deleted",
    Conflict => "conflict",
    InUse => "in_use",
    PreconditionFailed => "precondition_failed",
    PayloadTooLarge => "payload_too_large",
    UploadInterrupted => "upload_interrupted",
    RangeNotSatisfiable => "range_not_satisfiable",
    UnreadableFile => "unreadable_file",
    BurnedInAnnotation => "burned_in_annotation",
    IdentifyingLabel => "identifying_label",
    BundleDamaged => "bundle_damaged",
    TusVersion => "tus_version",
    UploadOffset => "upload_offset",
    QuotaExceeded => "quota_exceeded",
    RateLimited => "rate_limited",
    NotAVolume => "not_a_volume",
    NotAVideo => "not_a_video",
    NotATrackingLog => "not_a_tracking_log",
    NotARegistration => "not_a_registration",
    NotATrack => "not_a_track",
    JobNotFinished => "job_not_finished",
    NoPose => "no_pose",
    NoRecording => "no_recording",
    UnusableInputs => "unusable_inputs",
    Unauthenticated => "unauthenticated",
    LoginFailed => "login_failed",
    TooManyAttempts => "too_many_attempts",
    CsrfFailed => "csrf_failed",
    ReadOnlyToken => "read_only_token",
    Forbidden => "forbidden",
    TokenOutOfScope => "token_out_of_scope",
    HostNotAllowed => "host_not_allowed",
    CrossOriginRequest => "cross_origin_request",
    Internal => "internal",
    DatabaseUnavailable => "database_unavailable",
}

#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub code: Code,
    pub detail: String,
    pub field: Option<String>,
    headers: Vec<(header::HeaderName, HeaderValue)>,
}

impl ApiError {
    pub fn new(status: StatusCode, code: Code, detail: impl Into<String>) -> Self {
        Self {
            status,
            code,
            detail: detail.into(),
            field: None,
            headers: Vec::new(),
        }
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    pub fn with_header(mut self, name: header::HeaderName, value: HeaderValue) -> Self {
        self.headers.push((name, value));
        self
    }

    pub fn not_found(detail: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, Code::NotFound, detail)
    }

    pub fn internal(detail: impl std::fmt::Display) -> Self {
        tracing::error!("internal error: {detail}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            Code::Internal,
            "the server failed to handle the request; the error is in its log",
        )
    }

    pub fn problem(&self) -> Problem {
        Problem {
            problem_type: format!("/problems/{}", self.code.as_str()),
            title: self.status.canonical_reason().unwrap_or("Error").to_owned(),
            status: self.status.as_u16(),
            detail: self.detail.clone(),
            code: self.code.as_str().to_owned(),
            field: self.field.clone(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let body = serde_json::to_vec(&self.problem()).unwrap_or_default();
        let mut response = (
            self.status,
            [(
                header::CONTENT_TYPE,
                HeaderValue::from_static("application/problem+json"),
            )],
            body,
        )
            .into_response();
        for (name, value) in self.headers {
            response.headers_mut().insert(name, value);
        }
        response
    }
}

impl From<Invalid> for ApiError {
    fn from(e: Invalid) -> Self {
        Self::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            Code::InvalidField,
            e.to_string(),
        )
        .with_field(e.field)
    }
}

impl From<crate::services::accounts::AccountError> for ApiError {
    fn from(e: crate::services::accounts::AccountError) -> Self {
        use crate::services::accounts::AccountError;
        match e {
            AccountError::Invalid(e) => e.into(),
            AccountError::Store(e) => e.into(),
            AccountError::LoginFailed => {
                Self::new(StatusCode::UNAUTHORIZED, Code::LoginFailed, e.to_string())
            }
            AccountError::LockedOut { retry_after_ms } => {
                let seconds = (retry_after_ms + 999) / 1000;
                Self::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    Code::TooManyAttempts,
                    e.to_string(),
                )
                .with_header(
                    header::RETRY_AFTER,
                    HeaderValue::from_str(&seconds.to_string()).expect("digits"),
                )
            }
            AccountError::Hashing(_) => Self::internal(e),
        }
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { .. } => Self::not_found(e.to_string()),
            StoreError::Conflict(detail) => Self::new(StatusCode::CONFLICT, Code::Conflict, detail),
            StoreError::Deleted { .. } => Self::new(StatusCode::GONE, Code::Deleted, e.to_string()),
            StoreError::InUse(detail) => Self::new(StatusCode::CONFLICT, Code::InUse, detail),
            StoreError::Stale { current, .. } => {
                let tag = super::preconditions::etag(current);
                Self::new(
                    StatusCode::PRECONDITION_FAILED,
                    Code::PreconditionFailed,
                    e.to_string(),
                )
                .with_field("if-match")
                .with_header(header::ETAG, tag)
            }
            StoreError::Database(sqlx::Error::PoolTimedOut) => Self::new(
                StatusCode::SERVICE_UNAVAILABLE,
                Code::DatabaseUnavailable,
                "the database did not answer in time",
            ),
            other => Self::internal(other),
        }
    }
}

impl From<BlobError> for ApiError {
    fn from(e: BlobError) -> Self {
        match e {
            BlobError::TooLarge { .. } => Self::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                Code::PayloadTooLarge,
                e.to_string(),
            ),
            BlobError::Interrupted(_) => Self::new(
                StatusCode::BAD_REQUEST,
                Code::UploadInterrupted,
                e.to_string(),
            ),
            BlobError::Missing(_) => Self::internal(e),
            other => Self::internal(other),
        }
    }
}

impl From<crate::services::ingest::IngestError> for ApiError {
    fn from(e: crate::services::ingest::IngestError) -> Self {
        use crate::services::ingest::IngestError;
        match e {
            IngestError::Blob(e) => e.into(),
            IngestError::Store(e) => e.into(),
            IngestError::Unreadable(e) => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Code::UnreadableFile,
                e.to_string(),
            )
            .with_field("body"),
            IngestError::Deidentification(e) => {
                use carina_core::deidentification::DeidentificationError as D;
                let code = match &e {
                    D::Format(_) => Code::UnreadableFile,
                    D::BurnedInAnnotation { .. } => Code::BurnedInAnnotation,
                    D::LabelIdentifies { .. } => Code::IdentifyingLabel,
                };
                Self::new(StatusCode::UNPROCESSABLE_ENTITY, code, e.to_string()).with_field("body")
            }
            IngestError::QuotaExceeded { .. } => Self::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                Code::QuotaExceeded,
                e.to_string(),
            ),
            IngestError::Internal(e) => Self::internal(e),
        }
    }
}

impl From<crate::services::decoded_assets::DecodeError> for ApiError {
    fn from(e: crate::services::decoded_assets::DecodeError) -> Self {
        use crate::services::decoded_assets::DecodeError;
        match e {
            DecodeError::Unreadable(e) => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Code::UnreadableFile,
                e.to_string(),
            ),
            DecodeError::Storage(e) => Self::internal(e),
        }
    }
}

impl From<PathRejection> for ApiError {
    fn from(e: PathRejection) -> Self {
        Self::new(StatusCode::BAD_REQUEST, Code::InvalidPath, e.body_text())
    }
}

pub type ApiResult<T> = Result<T, ApiError>;

#[cfg(test)]
mod tests {
    use super::Code;
    use std::collections::BTreeSet;

    /// The codes in `docs/api.md`'s table: the first cell of each row after the `| code |` header.
    fn documented() -> BTreeSet<String> {
        let page = include_str!("../../../docs/api.md");
        let table = page
            .split_once("| code | status | when |")
            .expect("docs/api.md has the table of problem codes")
            .1;
        table
            .lines()
            .skip(2)
            .take_while(|line| line.starts_with('|'))
            .flat_map(|line| {
                let first = line.split('|').nth(1).unwrap_or("");
                first
                    .split('`')
                    .skip(1)
                    .step_by(2)
                    .map(str::to_owned)
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    #[test]
    fn every_code_is_documented_and_every_documented_code_exists() {
        let codes: BTreeSet<String> = Code::ALL.iter().map(|c| c.as_str().to_owned()).collect();
        let documented = documented();
        let undocumented: Vec<_> = codes.difference(&documented).collect();
        let stale: Vec<_> = documented.difference(&codes).collect();
        assert!(
            undocumented.is_empty() && stale.is_empty(),
            "codes missing from docs/api.md: {undocumented:?}; documented codes carina never sends: {stale:?}"
        );
    }
}
