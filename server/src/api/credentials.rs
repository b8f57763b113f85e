//! What a presented credential allows, checked once per request before any handler: a session cookie changes
//! nothing without the session's CSRF token (`X-CSRF-Token`), a read-only API token changes nothing, and a
//! credential carina does not know (expired, revoked, made up) is refused rather than read as no one. The
//! caller found here travels with the request, so handlers need not look it up again.

use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::identity::{identify, Credential, SESSION_COOKIE};
use super::origin::changes_state;
use super::problem::{ApiError, Code};
use super::AppState;

/// The header the pages send the session's CSRF token in.
pub const CSRF_HEADER: &str = "x-csrf-token";

fn presents_credential(headers: &HeaderMap) -> bool {
    headers.contains_key(axum::http::header::AUTHORIZATION)
        || super::identity::cookie(headers, SESSION_COOKIE).is_some()
}

/// Log-in and log-out take whatever cookie the browser still holds: a stale one must not keep anyone out.
fn takes_any_cookie(path: &str) -> bool {
    matches!(path, "/api/v1/login" | "/api/v1/logout")
}

/// Equal without telling, by its timing, how much of a guess was right.
fn same_secret(a: &str, b: &str) -> bool {
    a.len() == b.len()
        && a.bytes()
            .zip(b.bytes())
            .fold(0u8, |acc, (x, y)| acc | (x ^ y))
            == 0
}

pub async fn check(State(state): State<AppState>, mut request: Request, next: Next) -> Response {
    let path = request.uri().path().to_owned();
    // Pages and the health probes answer whoever asks; the API and the metrics act on a credential.
    if !(path.starts_with("/api/") || path == "/metrics")
        || takes_any_cookie(&path)
        || !presents_credential(request.headers())
    {
        return next.run(request).await;
    }
    let identity = match identify(&state, request.headers()).await {
        Ok(Some(identity)) => identity,
        Ok(None) => {
            return ApiError::new(
                StatusCode::UNAUTHORIZED,
                Code::Unauthenticated,
                "the session or API token sent is unknown, expired or revoked; log in again",
            )
            .into_response()
        }
        Err(e) => return ApiError::from(e).into_response(),
    };
    if changes_state(request.method()) {
        match &identity.credential {
            Credential::Session { csrf_token, .. } => {
                let sent = request
                    .headers()
                    .get(CSRF_HEADER)
                    .and_then(|v| v.to_str().ok())
                    .unwrap_or("");
                if !same_secret(sent, csrf_token) {
                    return ApiError::new(
                        StatusCode::FORBIDDEN,
                        Code::CsrfFailed,
                        "a change made under a log-in must carry the session's X-CSRF-Token (GET /api/v1/me gives it)",
                    )
                    .with_field(CSRF_HEADER)
                    .into_response();
                }
            }
            Credential::Token(token) if !token.can_write => {
                return ApiError::new(
                    StatusCode::FORBIDDEN,
                    Code::ReadOnlyToken,
                    format!(
                        "the API token {:?} may only read; issue one with --write to change data",
                        token.name
                    ),
                )
                .into_response();
            }
            Credential::Token(_) => {}
        }
    }
    request.extensions_mut().insert(identity);
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::same_secret;

    #[test]
    fn secrets_compare_whole() {
        assert!(same_secret("abc", "abc"));
        assert!(!same_secret("abc", "abd"));
        assert!(!same_secret("abc", "ab"));
        assert!(!same_secret("", "a"));
    }
}
