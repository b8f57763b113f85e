//! Logging in and out. A log-in answers with an HttpOnly, SameSite=Strict session cookie (Secure when
//! `secure_cookies` is set) and the CSRF token the pages send back as `X-CSRF-Token` with every change.

use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::extract::ApiJson;
use super::identity::{identify, Credential, Identity, SESSION_COOKIE};
use super::problem::{ApiError, ApiResult, Problem};
use super::AppState;
use crate::domain::Invalid;
use crate::services::accounts::{digest, log_in, log_in_with_ticket};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct LogIn {
    pub name: Option<String>,
    pub password: Option<String>,
    /// Instead of a name and a password: the secret of a one-time log-in link (what `carina demo` prints).
    pub ticket: Option<String>,
}

/// The person logged in.
#[derive(Debug, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Me {
    pub name: String,
    pub is_admin: bool,
    /// Send back as `X-CSRF-Token` with every change made under the session cookie; absent for API tokens.
    pub csrf_token: Option<String>,
    /// How the caller proved who they are: `session` or `token`.
    pub via: String,
    /// For an API token: its name, whether it may change data, and the projects it is limited to (absent for
    /// every project its user may reach).
    pub token_name: Option<String>,
    pub can_write: bool,
    #[schema(value_type = Option<Vec<String>>)]
    pub token_projects: Option<Vec<crate::domain::ProjectId>>,
}

impl Me {
    fn of(identity: Identity) -> Self {
        let name = identity.user.name.as_str().to_owned();
        let is_admin = identity.user.is_admin;
        match identity.credential {
            Credential::Session { csrf_token, .. } => Self {
                name,
                is_admin,
                csrf_token: Some(csrf_token),
                via: "session".into(),
                token_name: None,
                can_write: true,
                token_projects: None,
            },
            Credential::Token(token) => Self {
                name,
                is_admin,
                csrf_token: None,
                via: "token".into(),
                token_name: Some(token.name),
                can_write: token.can_write,
                token_projects: token.projects,
            },
        }
    }
}

fn session_cookie(state: &AppState, value: &str, max_age_s: i64) -> HeaderValue {
    let secure = if state.config.secure_cookies {
        "; Secure"
    } else {
        ""
    };
    HeaderValue::from_str(&format!(
        "{SESSION_COOKIE}={value}; HttpOnly; SameSite=Strict; Path=/; Max-Age={max_age_s}{secure}"
    ))
    .expect("a cookie of URL-safe text is a header value")
}

/// Log in with a name and a password, or with a one-time link's ticket. Wrong names and wrong passwords get the same answer; after five
/// failures in a row each further attempt on that name waits (429 with `Retry-After`), doubling to 15 minutes.
#[utoipa::path(post, path = "/api/v1/login", tag = "people", request_body = LogIn,
    responses((status = 200, body = Me), (status = 401, body = Problem), (status = 429, body = Problem)))]
pub async fn login(State(state): State<AppState>, ApiJson(body): ApiJson<LogIn>) -> Response {
    let now = chrono::Utc::now().timestamp_millis();
    let session_ms = state.config.session_ms();
    let accounts = state.accounts.as_ref();
    let started = match (&body.ticket, &body.name, &body.password) {
        (Some(ticket), None, None) => log_in_with_ticket(accounts, ticket, now, session_ms).await,
        (None, Some(name), Some(password)) => {
            log_in(accounts, name, password, now, session_ms).await
        }
        (None, None, _) | (Some(_), _, _) => {
            return ApiError::from(Invalid::new(
                "name",
                "send a name and a password, or a ticket alone",
            ))
            .into_response()
        }
        (None, Some(_), None) => {
            return ApiError::from(Invalid::new("password", "is missing")).into_response()
        }
    };
    match started {
        Ok(started) => {
            let cookie = session_cookie(&state, &started.session_secret, session_ms / 1000);
            let me = Me::of(Identity {
                user: started.user,
                credential: Credential::Session {
                    csrf_token: started.csrf_token,
                    secret: started.session_secret,
                },
            });
            ([(header::SET_COOKIE, cookie)], Json(me)).into_response()
        }
        Err(e) => ApiError::from(e).into_response(),
    }
}

/// End this log-in session; its cookie stops working at once.
#[utoipa::path(post, path = "/api/v1/logout", tag = "people", responses((status = 204)))]
pub async fn logout(State(state): State<AppState>, headers: HeaderMap) -> ApiResult<Response> {
    if let Some(Credential::Session { secret, .. }) = identify(&state, &headers)
        .await?
        .map(|identity| identity.credential)
    {
        state.accounts.end_login_session(&digest(&secret)).await?;
    }
    let cleared = session_cookie(&state, "", 0);
    Ok((StatusCode::NO_CONTENT, [(header::SET_COOKIE, cleared)]).into_response())
}

/// Who the caller is.
#[utoipa::path(get, path = "/api/v1/me", tag = "people",
    responses((status = 200, body = Me), (status = 401, body = Problem)))]
pub async fn me(axum::Extension(identity): axum::Extension<Identity>) -> Json<Me> {
    // The route is for the logged in only: the credentials layer has attached who they are.
    Json(Me::of(identity))
}
