use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Deserializer};
use utoipa::ToSchema;

use super::bodies::Session;
use super::extract::{Actor, ApiJson, ApiPath, ApiQuery, DeleteQuery, ListQuery, Listing};
use super::preconditions::{IfMatch, Tagged};
use super::problem::{ApiResult, Problem};
use super::subjects::subject_id;
use super::AppState;
use crate::domain::{Description, Invalid, Label, SessionId};
use crate::store::{NewSession, SessionPatch};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateSession {
    /// Unique within the subject, e.g. `2026-03-02-bronchoscopy`.
    pub label: String,
    /// `YYYY-MM-DD`.
    pub acquired_on: Option<String>,
    #[serde(default)]
    pub description: String,
}

/// Distinguishes a field left out (keep) from one set to null (clear).
fn present<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Option<String>>, D::Error> {
    Option::<String>::deserialize(d).map(Some)
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateSession {
    pub label: Option<String>,
    /// `YYYY-MM-DD`, or null to clear.
    #[serde(default, deserialize_with = "present")]
    #[schema(value_type = Option<String>)]
    pub acquired_on: Option<Option<String>>,
    pub description: Option<String>,
}

fn date(raw: &str) -> Result<chrono::NaiveDate, Invalid> {
    chrono::NaiveDate::parse_from_str(raw, "%Y-%m-%d")
        .map_err(|_| Invalid::new("acquired_on", format!("{raw:?} is not a date (YYYY-MM-DD)")))
}

pub fn session_id(raw: &str) -> ApiResult<SessionId> {
    Ok(SessionId::parse(raw)?)
}

/// Add a session (one acquisition) to a subject.
#[utoipa::path(post, path = "/api/v1/subjects/{id}/sessions", tag = "lab", request_body = CreateSession,
    responses((status = 201, body = Session), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(subject): ApiPath<String>,
    ApiJson(body): ApiJson<CreateSession>,
) -> ApiResult<(StatusCode, Tagged<Session>)> {
    let new = NewSession {
        subject_id: subject_id(&subject)?,
        label: Label::parse(&body.label)?,
        acquired_on: body.acquired_on.as_deref().map(date).transpose()?,
        description: Description::parse(&body.description)?,
        created_by: user,
    };
    Ok((
        StatusCode::CREATED,
        Tagged(state.meta.create_session(new).await?.into()),
    ))
}

/// List a subject's sessions.
#[utoipa::path(get, path = "/api/v1/subjects/{id}/sessions", tag = "lab", params(ListQuery),
    responses((status = 200, body = Listing<Session>), (status = 404, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(subject): ApiPath<String>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<Session>>> {
    let page = query.page()?;
    let items = state
        .meta
        .list_sessions(subject_id(&subject)?, &page)
        .await?;
    Ok(Json(Listing::from_page(items, &page, |s| s.id.to_string())))
}

/// Get a session.
#[utoipa::path(get, path = "/api/v1/sessions/{id}", tag = "lab",
    responses((status = 200, body = Session), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Tagged<Session>> {
    Ok(Tagged(
        state.meta.get_session(session_id(&id)?).await?.into(),
    ))
}

/// Change a session's label, date or description.
#[utoipa::path(patch, path = "/api/v1/sessions/{id}", tag = "lab", request_body = UpdateSession,
    responses((status = 200, body = Session), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
    IfMatch(expected): IfMatch,
    ApiJson(body): ApiJson<UpdateSession>,
) -> ApiResult<Tagged<Session>> {
    let patch = SessionPatch {
        label: body.label.as_deref().map(Label::parse).transpose()?,
        acquired_on: body
            .acquired_on
            .map(|d| d.as_deref().map(date).transpose())
            .transpose()?,
        description: body
            .description
            .as_deref()
            .map(Description::parse)
            .transpose()?,
    };
    Ok(Tagged(
        state
            .meta
            .update_session(session_id(&id)?, patch, expected, &user)
            .await?
            .into(),
    ))
}

/// Delete a session; with `cascade=true` also its assets and jobs.
#[utoipa::path(delete, path = "/api/v1/sessions/{id}", tag = "lab", params(DeleteQuery),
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
        .delete_session(session_id(&id)?, query.cascade, expected, &user)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}
