use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::Deserialize;
use utoipa::ToSchema;

use super::bodies::Subject;
use super::extract::{Actor, ApiJson, ApiPath, ApiQuery, DeleteQuery, ListQuery, Listing};
use super::preconditions::{IfMatch, Tagged};
use super::problem::{ApiResult, Problem};
use super::projects::project_id;
use super::AppState;
use crate::domain::{Description, Label, SubjectId};
use crate::store::{NewSubject, SubjectPatch};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSubject {
    /// Pseudonymous code, unique within the project.
    pub label: String,
    #[serde(default)]
    pub description: String,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateSubject {
    pub label: Option<String>,
    pub description: Option<String>,
}

pub fn subject_id(raw: &str) -> ApiResult<SubjectId> {
    Ok(SubjectId::parse(raw)?)
}

/// Add a subject to a project.
#[utoipa::path(post, path = "/api/v1/projects/{id}/subjects", tag = "lab", request_body = CreateSubject,
    responses((status = 201, body = Subject), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(project): ApiPath<String>,
    ApiJson(body): ApiJson<CreateSubject>,
) -> ApiResult<(StatusCode, Tagged<Subject>)> {
    let new = NewSubject {
        project_id: project_id(&project)?,
        label: Label::parse(&body.label)?,
        description: Description::parse(&body.description)?,
        created_by: user,
    };
    Ok((
        StatusCode::CREATED,
        Tagged(state.meta.create_subject(new).await?.into()),
    ))
}

/// List a project's subjects.
#[utoipa::path(get, path = "/api/v1/projects/{id}/subjects", tag = "lab", params(ListQuery),
    responses((status = 200, body = Listing<Subject>), (status = 404, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(project): ApiPath<String>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<Subject>>> {
    let page = query.page()?;
    let items = state
        .meta
        .list_subjects(project_id(&project)?, &page)
        .await?;
    Ok(Json(Listing::from_page(items, &page, |s| s.id.to_string())))
}

/// Get a subject.
#[utoipa::path(get, path = "/api/v1/subjects/{id}", tag = "lab",
    responses((status = 200, body = Subject), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Tagged<Subject>> {
    Ok(Tagged(
        state.meta.get_subject(subject_id(&id)?).await?.into(),
    ))
}

/// Relabel or re-describe a subject.
#[utoipa::path(patch, path = "/api/v1/subjects/{id}", tag = "lab", request_body = UpdateSubject,
    responses((status = 200, body = Subject), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
    IfMatch(expected): IfMatch,
    ApiJson(body): ApiJson<UpdateSubject>,
) -> ApiResult<Tagged<Subject>> {
    let patch = SubjectPatch {
        label: body.label.as_deref().map(Label::parse).transpose()?,
        description: body
            .description
            .as_deref()
            .map(Description::parse)
            .transpose()?,
    };
    Ok(Tagged(
        state
            .meta
            .update_subject(subject_id(&id)?, patch, expected, &user)
            .await?
            .into(),
    ))
}

/// Delete a subject; with `cascade=true` also its sessions.
#[utoipa::path(delete, path = "/api/v1/subjects/{id}", tag = "lab", params(DeleteQuery),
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
        .delete_subject(subject_id(&id)?, query.cascade, expected, &user)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
