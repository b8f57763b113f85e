//! The caller's own API tokens: list them, issue one (its secret shown once), revoke one.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::access::Caller;
use super::bodies::{IssuedToken, Token};
use super::extract::{ApiJson, ApiPath};
use super::problem::{ApiResult, Problem};
use super::AppState;
use crate::domain::{Invalid, ProjectId, TokenId};
use crate::services::accounts::issue_token;

/// The longest a token issued here may live.
const MAX_DAYS: u32 = 366;

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    /// What the token is for, unique among the caller's tokens.
    pub name: String,
    /// May change data (default: read only).
    #[serde(default)]
    pub can_write: bool,
    /// Days until it expires, 1 to 366 (default 90).
    pub days: Option<u32>,
    /// Limit it to these projects (default: every project its user may reach).
    pub projects: Option<Vec<String>>,
}

/// The caller's API tokens, revoked and expired ones included.
#[utoipa::path(get, path = "/api/v1/me/tokens", tag = "people",
    responses((status = 200, body = Vec<Token>), (status = 401, body = Problem)))]
pub async fn list(State(state): State<AppState>, caller: Caller) -> ApiResult<Json<Vec<Token>>> {
    let tokens = state.accounts.list_api_tokens(caller.id).await?;
    Ok(Json(tokens.into_iter().map(Token::from).collect()))
}

/// Issue an API token acting as the caller. Its secret is in this answer only.
#[utoipa::path(post, path = "/api/v1/me/tokens", tag = "people", request_body = CreateToken,
    responses((status = 201, body = IssuedToken), (status = 403, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(body): ApiJson<CreateToken>,
) -> ApiResult<(StatusCode, Json<IssuedToken>)> {
    let days = body.days.unwrap_or(90);
    if !(1..=MAX_DAYS).contains(&days) {
        return Err(Invalid::new("days", format!("must be between 1 and {MAX_DAYS}")).into());
    }
    let projects = body
        .projects
        .map(|ids| {
            ids.iter()
                .map(|p| ProjectId::parse(p))
                .collect::<Result<Vec<_>, _>>()
        })
        .transpose()?;
    let expires_at = chrono::Utc::now().timestamp_millis() + i64::from(days) * 86_400_000;
    let (secret, token) = issue_token(
        state.accounts.as_ref(),
        caller.name.as_str(),
        &body.name,
        body.can_write,
        projects,
        expires_at,
    )
    .await?;
    Ok((
        StatusCode::CREATED,
        Json(IssuedToken {
            token: token.into(),
            secret,
        }),
    ))
}

/// Revoke one of the caller's tokens; it stops working at once.
#[utoipa::path(delete, path = "/api/v1/me/tokens/{id}", tag = "people",
    responses((status = 204), (status = 401, body = Problem), (status = 404, body = Problem)))]
pub async fn revoke(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<StatusCode> {
    state
        .accounts
        .revoke_api_token(caller.id, TokenId::parse(&id)?)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
