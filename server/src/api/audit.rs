//! The audit log as the API serves it: every change to a project's records, or to one record, newest first.

use axum::extract::State;
use axum::Json;

use super::assets::asset_id;
use super::bodies::AuditEntry;
use super::extract::{ApiPath, ApiQuery, ListQuery, Listing};
use super::problem::{ApiResult, Problem};
use super::projects::project_id;
use super::AppState;
use crate::store::AuditFilter;

/// Every change to a project and to what it holds (subjects, sessions, assets), newest first. The log stays
/// after the records it describes are deleted.
#[utoipa::path(get, path = "/api/v1/projects/{id}/audit", tag = "lab", params(ListQuery),
    responses((status = 200, body = Listing<AuditEntry>), (status = 422, body = Problem)))]
pub async fn project(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<AuditEntry>>> {
    let filter = AuditFilter::Project(project_id(&id)?);
    listed(&state, filter, &query).await
}

/// Every change to one asset (upload, metadata edits, deletion), newest first; readable after it is gone.
#[utoipa::path(get, path = "/api/v1/assets/{id}/audit", tag = "assets", params(ListQuery),
    responses((status = 200, body = Listing<AuditEntry>), (status = 422, body = Problem)))]
pub async fn asset(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<AuditEntry>>> {
    let filter = AuditFilter::Entity(asset_id(&id)?.to_string());
    listed(&state, filter, &query).await
}

/// Every change on the server, newest first: all projects' and people's accounts (administrators only).
#[utoipa::path(get, path = "/api/v1/audit", tag = "people", params(ListQuery),
    responses((status = 200, body = Listing<AuditEntry>), (status = 403, body = Problem), (status = 422, body = Problem)))]
pub async fn everything(
    State(state): State<AppState>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<AuditEntry>>> {
    listed(&state, AuditFilter::All, &query).await
}

async fn listed(
    state: &AppState,
    filter: AuditFilter,
    query: &ListQuery,
) -> ApiResult<Json<Listing<AuditEntry>>> {
    let page = query.page()?;
    let items = state.meta.audit_log(&filter, &page).await?;
    Ok(Json(Listing::from_page(items, &page, |e| e.id.clone())))
}
