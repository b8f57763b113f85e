//! People: everyone logged in may look up who can be added to a project; administrators add people, make
//! them administrators and set their passwords.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::access::Caller;
use super::bodies::User;
use super::extract::{ApiJson, ApiPath};
use super::problem::{ApiResult, Problem};
use super::AppState;
use crate::domain::UserId;
use crate::services::accounts::{add_user, hash_password};
use crate::store::accounts::UserPatch;

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateUser {
    pub name: String,
    /// At least 12 characters.
    pub password: String,
    #[serde(default)]
    pub is_admin: bool,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateUser {
    pub is_admin: Option<bool>,
    /// A new password; the person's log-in sessions end with the old one.
    pub password: Option<String>,
}

/// Everyone who can log in, by name.
#[utoipa::path(get, path = "/api/v1/users", tag = "people",
    responses((status = 200, body = Vec<User>), (status = 401, body = Problem)))]
pub async fn list(State(state): State<AppState>) -> ApiResult<Json<Vec<User>>> {
    let users = state.accounts.list_users().await?;
    Ok(Json(users.into_iter().map(User::from).collect()))
}

/// Add a person (administrators only).
#[utoipa::path(post, path = "/api/v1/users", tag = "people", request_body = CreateUser,
    responses((status = 201, body = User), (status = 403, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(body): ApiJson<CreateUser>,
) -> ApiResult<(StatusCode, Json<User>)> {
    let user = add_user(
        state.accounts.as_ref(),
        &body.name,
        &body.password,
        body.is_admin,
        &caller.name,
    )
    .await?;
    Ok((StatusCode::CREATED, Json(user.into())))
}

/// Make someone an administrator or not, or set their password (administrators only).
#[utoipa::path(patch, path = "/api/v1/users/{id}", tag = "people", request_body = UpdateUser,
    responses((status = 200, body = User), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 422, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiJson(body): ApiJson<UpdateUser>,
) -> ApiResult<Json<User>> {
    let id = UserId::parse(&id)?;
    let password_hash = match &body.password {
        Some(password) => {
            crate::services::accounts::checked_password(password)?;
            let password = password.clone();
            Some(
                tokio::task::spawn_blocking(move || hash_password(&password))
                    .await
                    .map_err(|e| super::problem::ApiError::internal(e.to_string()))??,
            )
        }
        None => None,
    };
    let user = state
        .accounts
        .update_user(
            id,
            UserPatch {
                is_admin: body.is_admin,
                password_hash,
            },
            &caller.name,
        )
        .await?;
    Ok(Json(user.into()))
}
