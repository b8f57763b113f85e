//! Who is calling: a log-in session's cookie (the pages) or an API token (`Authorization: Bearer carina_…`,
//! scripts). The secrets are looked up by their digest, never kept.

use axum::http::{header, HeaderMap};

use super::state::AppState;
use crate::services::accounts::digest;
use crate::store::accounts::{ApiToken, User};
use crate::store::StoreResult;

/// The session cookie's name.
pub const SESSION_COOKIE: &str = "carina_session";

#[derive(Debug, Clone)]
pub enum Credential {
    /// A log-in session, with the CSRF token its pages must send back on every change.
    Session {
        csrf_token: String,
        secret: String,
    },
    Token(ApiToken),
}

#[derive(Debug, Clone)]
pub struct Identity {
    pub user: User,
    pub credential: Credential,
}

/// The value of cookie `name`, if the request carries it.
pub fn cookie<'a>(headers: &'a HeaderMap, name: &str) -> Option<&'a str> {
    headers
        .get_all(header::COOKIE)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(';'))
        .filter_map(|pair| pair.trim().split_once('='))
        .find(|(key, _)| *key == name)
        .map(|(_, value)| value.trim_matches('"'))
}

fn bearer(headers: &HeaderMap) -> Option<&str> {
    let value = headers.get(header::AUTHORIZATION)?.to_str().ok()?;
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then_some(token.trim())
}

/// The caller, or `None` when the request proves no one (no credential, or one unknown, expired or revoked).
pub async fn identify(state: &AppState, headers: &HeaderMap) -> StoreResult<Option<Identity>> {
    let now = chrono::Utc::now().timestamp_millis();
    if let Some(token) = bearer(headers) {
        return Ok(state
            .accounts
            .api_token(&digest(token), now)
            .await?
            .map(|(user, token)| Identity {
                user,
                credential: Credential::Token(token),
            }));
    }
    if let Some(secret) = cookie(headers, SESSION_COOKIE) {
        return Ok(state
            .accounts
            .login_session(&digest(secret), now)
            .await?
            .map(|session| Identity {
                user: session.user,
                credential: Credential::Session {
                    csrf_token: session.csrf_token,
                    secret: secret.to_owned(),
                },
            }));
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cookies_and_bearer_tokens_are_found_among_others() {
        let mut headers = HeaderMap::new();
        headers.insert(
            header::COOKIE,
            "theme=dark; carina_session=abc123; other=x"
                .parse()
                .unwrap(),
        );
        headers.insert(header::AUTHORIZATION, "Bearer carina_xyz".parse().unwrap());
        assert_eq!(cookie(&headers, SESSION_COOKIE), Some("abc123"));
        assert_eq!(cookie(&headers, "missing"), None);
        assert_eq!(bearer(&headers), Some("carina_xyz"));
        headers.insert(header::AUTHORIZATION, "Basic dXNlcg==".parse().unwrap());
        assert_eq!(bearer(&headers), None);
    }
}
