use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::access::Caller;
use super::bodies::Project;
use super::extract::{Actor, ApiJson, ApiPath, ApiQuery, DeleteQuery, ListQuery, Listing};
use super::preconditions::{IfMatch, Tagged};
use super::problem::{ApiResult, Problem};
use super::AppState;
use crate::domain::{Description, Name, ProjectId};
use crate::store::{NewProject, ProjectPatch};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateProject {
    pub name: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateProject {
    pub name: Option<String>,
    pub description: Option<String>,
}

pub fn project_id(raw: &str) -> ApiResult<ProjectId> {
    Ok(ProjectId::parse(raw)?)
}

/// Create a project; its creator becomes its owner.
#[utoipa::path(post, path = "/api/v1/projects", tag = "lab", request_body = CreateProject,
    responses((status = 201, body = Project), (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiJson(body): ApiJson<CreateProject>,
) -> ApiResult<(StatusCode, Tagged<Project>)> {
    let new = NewProject {
        name: Name::parse(&body.name)?,
        description: Description::parse(&body.description)?,
        created_by: caller.name,
        owner: Some(caller.id),
    };
    Ok((
        StatusCode::CREATED,
        Tagged(state.meta.create_project(new).await?.into()),
    ))
}

/// List the projects the caller has a role in (every project, for an administrator).
#[utoipa::path(get, path = "/api/v1/projects", tag = "lab", params(ListQuery),
    responses((status = 200, body = Listing<Project>)))]
pub async fn list(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<Project>>> {
    let page = query.page()?;
    let items = state.meta.list_projects(&caller.reach, &page).await?;
    Ok(Json(Listing::from_page(items, &page, |p| p.id.to_string())))
}

/// Get a project.
#[utoipa::path(get, path = "/api/v1/projects/{id}", tag = "lab",
    responses((status = 200, body = Project), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Tagged<Project>> {
    Ok(Tagged(
        state.meta.get_project(project_id(&id)?).await?.into(),
    ))
}

/// Rename or re-describe a project.
#[utoipa::path(patch, path = "/api/v1/projects/{id}", tag = "lab", request_body = UpdateProject,
    responses((status = 200, body = Project), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
    IfMatch(expected): IfMatch,
    ApiJson(body): ApiJson<UpdateProject>,
) -> ApiResult<Tagged<Project>> {
    let patch = ProjectPatch {
        name: body.name.as_deref().map(Name::parse).transpose()?,
        description: body
            .description
            .as_deref()
            .map(Description::parse)
            .transpose()?,
    };
    Ok(Tagged(
        state
            .meta
            .update_project(project_id(&id)?, patch, expected, &user)
            .await?
            .into(),
    ))
}

/// Delete a project; with `cascade=true` also its subjects, sessions, assets and jobs.
#[utoipa::path(delete, path = "/api/v1/projects/{id}", tag = "lab", params(DeleteQuery),
    responses((status = 204), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn delete(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
    IfMatch(expected): IfMatch,
    ApiQuery(query): ApiQuery<DeleteQuery>,
) -> ApiResult<StatusCode> {
    state
        .meta
        .delete_project(project_id(&id)?, query.cascade, expected, &user)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
