//! Tags on projects, subjects, sessions and assets, and the search that finds records by text and tags.

use axum::extract::State;
use axum::http::StatusCode;
use axum::Json;
use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::access::Caller;
use super::bodies::Time;
use super::extract::{Actor, ApiPath, ApiQuery};
use super::problem::{ApiResult, Problem};
use super::AppState;
use crate::domain::{AssetId, Invalid, ProjectId, SessionId, SubjectId, Tag, UserName};
use crate::store::{SearchQuery, Tagged};

/// The record's id, checked as the id of its kind.
fn record_id(kind: Tagged, raw: &str) -> ApiResult<String> {
    Ok(match kind {
        Tagged::Project => ProjectId::parse(raw)?.to_string(),
        Tagged::Subject => SubjectId::parse(raw)?.to_string(),
        Tagged::Session => SessionId::parse(raw)?.to_string(),
        Tagged::Asset => AssetId::parse(raw)?.to_string(),
    })
}

async fn change(
    state: &AppState,
    kind: Tagged,
    id: &str,
    tag: &str,
    by: &UserName,
    add: bool,
) -> ApiResult<StatusCode> {
    let id = record_id(kind, id)?;
    let tag = Tag::parse(tag)?;
    if add {
        state.tags.add_tag(kind, &id, &tag, by).await?;
    } else {
        state.tags.remove_tag(kind, &id, &tag, by).await?;
    }
    Ok(StatusCode::NO_CONTENT)
}

macro_rules! tag_routes {
    ($add:ident, $remove:ident, $kind:expr, $path:literal) => {
        /// Put a tag on the record (again: no change).
        #[utoipa::path(put, path = $path, tag = "data sets",
            responses((status = 204), (status = 404, body = Problem), (status = 422, body = Problem)))]
        pub async fn $add(
            State(state): State<AppState>,
            Actor(user): Actor,
            ApiPath((id, tag)): ApiPath<(String, String)>,
        ) -> ApiResult<StatusCode> {
            change(&state, $kind, &id, &tag, &user, true).await
        }

        /// Take a tag off the record.
        #[utoipa::path(delete, path = $path, tag = "data sets",
            responses((status = 204), (status = 404, body = Problem), (status = 422, body = Problem)))]
        pub async fn $remove(
            State(state): State<AppState>,
            Actor(user): Actor,
            ApiPath((id, tag)): ApiPath<(String, String)>,
        ) -> ApiResult<StatusCode> {
            change(&state, $kind, &id, &tag, &user, false).await
        }
    };
}

tag_routes!(
    tag_project,
    untag_project,
    Tagged::Project,
    "/api/v1/projects/{id}/tags/{tag}"
);
tag_routes!(
    tag_subject,
    untag_subject,
    Tagged::Subject,
    "/api/v1/subjects/{id}/tags/{tag}"
);
tag_routes!(
    tag_session,
    untag_session,
    Tagged::Session,
    "/api/v1/sessions/{id}/tags/{tag}"
);
tag_routes!(
    tag_asset,
    untag_asset,
    Tagged::Asset,
    "/api/v1/assets/{id}/tags/{tag}"
);

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct SearchParams {
    /// Text looked for (case aside) in names, labels, descriptions, file names and asset kinds.
    pub q: Option<String>,
    /// Comma-separated tags the record must all carry.
    pub tags: Option<String>,
    /// `project`, `subject`, `session` or `asset`.
    pub entity: Option<String>,
    pub project_id: Option<String>,
    /// At most this many (default 100, up to 500).
    pub limit: Option<u32>,
}

/// A record a search found.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct SearchHit {
    /// `project`, `subject`, `session` or `asset`.
    pub entity: String,
    pub id: String,
    #[schema(value_type = String)]
    pub project_id: ProjectId,
    /// Its name, label or file name.
    pub title: String,
    #[schema(value_type = Vec<String>)]
    pub tags: Vec<Tag>,
    pub created_at: Time,
}

/// Find the caller's projects' records by text and tags, newest first.
#[utoipa::path(get, path = "/api/v1/search", tag = "data sets", params(SearchParams),
    responses((status = 200, body = Vec<SearchHit>), (status = 422, body = Problem)))]
pub async fn search(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(params): ApiQuery<SearchParams>,
) -> ApiResult<Json<Vec<SearchHit>>> {
    let tags = params
        .tags
        .as_deref()
        .unwrap_or("")
        .split(',')
        .filter(|t| !t.trim().is_empty())
        .map(Tag::parse)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|mut e| {
            e.field = "tags";
            e
        })?;
    let entity = params
        .entity
        .as_deref()
        .map(|e| {
            Tagged::parse(e)
                .ok_or_else(|| Invalid::new("entity", "is project, subject, session or asset"))
        })
        .transpose()?;
    let project = params
        .project_id
        .as_deref()
        .map(ProjectId::parse)
        .transpose()?;
    let limit = params.limit.unwrap_or(100);
    if !(1..=500).contains(&limit) {
        return Err(Invalid::new("limit", "must be 1 to 500").into());
    }
    let found = state
        .tags
        .search(
            &SearchQuery {
                text: params.q,
                tags,
                entity,
                project,
                limit,
            },
            &caller.reach,
        )
        .await?;
    Ok(Json(
        found
            .into_iter()
            .map(|f| SearchHit {
                entity: f.entity.as_str().to_owned(),
                id: f.id,
                project_id: f.project_id,
                title: f.title,
                tags: f.tags,
                created_at: Time::from_millis(f.created_at),
            })
            .collect(),
    ))
}
