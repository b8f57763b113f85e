//! Who is in a project: members list for anyone in it; owners add, change and remove them.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::access::Caller;
use super::bodies::Member;
use super::extract::{ApiJson, ApiPath};
use super::problem::{ApiResult, Problem};
use super::projects::project_id;
use super::AppState;
use crate::domain::{ProjectRole, UserId};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SetRole {
    /// owner, curator, reviewer or viewer.
    pub role: String,
}

/// The project's members, owners first.
#[utoipa::path(get, path = "/api/v1/projects/{id}/members", tag = "people",
    responses((status = 200, body = Vec<Member>), (status = 403, body = Problem), (status = 404, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<Vec<Member>>> {
    let members = state.memberships.members(project_id(&id)?).await?;
    Ok(Json(members.into_iter().map(Member::from).collect()))
}

/// Give someone a role in the project, or another role. A project keeps at least one owner (409).
#[utoipa::path(put, path = "/api/v1/projects/{id}/members/{user_id}", tag = "people", request_body = SetRole,
    responses((status = 200, body = Member), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn set(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, user)): ApiPath<(String, String)>,
    ApiJson(body): ApiJson<SetRole>,
) -> ApiResult<Json<Member>> {
    let role = ProjectRole::parse(&body.role)?;
    let member = state
        .memberships
        .set_role(project_id(&id)?, UserId::parse(&user)?, role, &caller.name)
        .await?;
    Ok(Json(member.into()))
}

/// Take someone out of the project. The last owner stays (409).
#[utoipa::path(delete, path = "/api/v1/projects/{id}/members/{user_id}", tag = "people",
    responses((status = 204), (status = 403, body = Problem), (status = 404, body = Problem),
              (status = 409, body = Problem)))]
pub async fn remove(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath((id, user)): ApiPath<(String, String)>,
) -> ApiResult<StatusCode> {
    state
        .memberships
        .remove_member(project_id(&id)?, UserId::parse(&user)?, &caller.name)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
