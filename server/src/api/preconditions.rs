//! Optimistic concurrency for the records people edit (projects, subjects, sessions, assets): each answer
//! carries the record's version as its `ETag`, and an edit or delete sent with `If-Match` is applied only to
//! that version; another gets 412 with the current `ETag`, so that of two people editing the same record the
//! second learns of the first instead of overwriting it.

use axum::extract::FromRequestParts;
use axum::http::request::Parts;
use axum::http::{header, HeaderValue};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;

use super::bodies::{Asset, FrameLabel, Project, Session, Subject};
use super::problem::ApiError;

/// The `ETag` of a record at `version`: strong, since one version has one representation.
pub fn etag(version: i64) -> HeaderValue {
    HeaderValue::from_str(&format!("\"v{version}\"")).expect("digits and quotes are a header value")
}

/// A record with its version.
pub trait Versioned {
    fn version(&self) -> i64;
}

macro_rules! versioned {
    ($($body:ty),*) => {
        $(impl Versioned for $body {
            fn version(&self) -> i64 {
                self.version
            }
        })*
    };
}
versioned!(Project, Subject, Session, Asset, FrameLabel);

/// A record as JSON with its `ETag`.
pub struct Tagged<T>(pub T);

impl<T: Serialize + Versioned> IntoResponse for Tagged<T> {
    fn into_response(self) -> Response {
        let tag = etag(self.0.version());
        let mut response = Json(self.0).into_response();
        response.headers_mut().insert(header::ETAG, tag);
        response
    }
}

/// The version a change was made against, from `If-Match`; `None` when absent or `*` (any current version).
pub struct IfMatch(pub Option<i64>);

impl<S: Send + Sync> FromRequestParts<S> for IfMatch {
    type Rejection = ApiError;
    async fn from_request_parts(parts: &mut Parts, _: &S) -> Result<Self, ApiError> {
        match parts.headers.get(header::IF_MATCH) {
            None => Ok(Self(None)),
            Some(value) => parse_if_match(value.to_str().unwrap_or("")).map(Self),
        }
    }
}

fn parse_if_match(text: &str) -> Result<Option<i64>, ApiError> {
    let text = text.trim();
    if text == "*" {
        return Ok(None);
    }
    text.strip_prefix("\"v")
        .and_then(|rest| rest.strip_suffix('"'))
        .and_then(|digits| digits.parse::<i64>().ok())
        .filter(|version| *version >= 1)
        .map(Some)
        .ok_or_else(|| {
            ApiError::from(crate::domain::Invalid::new(
                "if-match",
                format!(
                    "must be one ETag carina gave for this record (\"v3\") or *, not {}",
                    crate::domain::quoted(text)
                ),
            ))
        })
}

#[cfg(test)]
mod tests {
    use super::parse_if_match;

    #[test]
    fn if_match_takes_carinas_tags_and_star() {
        assert_eq!(parse_if_match("\"v3\"").unwrap(), Some(3));
        assert_eq!(parse_if_match(" \"v12\" ").unwrap(), Some(12));
        assert_eq!(parse_if_match("*").unwrap(), None);
        for bad in [
            "v3",
            "W/\"v3\"",
            "\"v0\"",
            "\"v-1\"",
            "\"3\"",
            "\"v3\", \"v4\"",
            "",
        ] {
            assert!(parse_if_match(bad).is_err(), "{bad}");
        }
    }
}
