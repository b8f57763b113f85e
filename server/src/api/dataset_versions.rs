//! Data set versions of a project, their bundles, and bundles imported as new projects.

use axum::body::Body;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Deserialize;
use utoipa::{IntoParams, ToSchema};

use super::access::Caller;
use super::bodies::{DatasetVersion, ImportedBundle};
use super::extract::{ApiJson, ApiPath, ApiQuery, ListQuery, Listing};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::projects::project_id;
use super::AppState;
use crate::domain::{AssetId, Description, Invalid, Name, ProjectId, SessionId, VersionId};
use crate::services::dataset_bundles::{self, ExportError, ImportContext, ImportError};
use crate::services::dataset_versions::{self, Selection, Stores, VersionError};
use crate::services::dicom_deidentification::DicomPolicy;
use crate::services::ingest::{IngestPolicy, Quotas};

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateVersion {
    /// Unique within the project.
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Whole sessions to include; with `assets` empty too, the whole project.
    #[serde(default)]
    pub sessions: Vec<String>,
    /// Single assets to include.
    #[serde(default)]
    pub assets: Vec<String>,
}

fn stores(state: &AppState) -> Stores<'_> {
    Stores {
        meta: state.meta.as_ref(),
        queue: state.queue.as_ref(),
        labels: state.labels.as_ref(),
        datasets: state.datasets.as_ref(),
    }
}

impl From<VersionError> for ApiError {
    fn from(e: VersionError) -> Self {
        match e {
            VersionError::Store(e) => e.into(),
            VersionError::NotInProject(detail) => Invalid::new("selection", detail).into(),
            VersionError::Empty => Invalid::new("selection", "holds no asset").into(),
        }
    }
}

/// Make a version: an immutable snapshot of the selection (the manifest of its assets with their SHA-256, and
/// the labels of its tracked videos as they stand).
#[utoipa::path(post, path = "/api/v1/projects/{id}/versions", tag = "data sets", request_body = CreateVersion,
    responses((status = 201, body = DatasetVersion), (status = 404, body = Problem), (status = 409, body = Problem),
              (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(id): ApiPath<String>,
    ApiJson(body): ApiJson<CreateVersion>,
) -> ApiResult<(StatusCode, Json<DatasetVersion>)> {
    let project = project_id(&id)?;
    let selection = Selection {
        sessions: body
            .sessions
            .iter()
            .map(|s| SessionId::parse(s))
            .collect::<Result<_, _>>()?,
        assets: body
            .assets
            .iter()
            .map(|a| AssetId::parse(a))
            .collect::<Result<_, _>>()?,
    };
    let version = dataset_versions::create_version(
        &stores(&state),
        project,
        Name::parse(&body.name)?,
        Description::parse(&body.description)?,
        &selection,
        &caller.name,
        None,
    )
    .await?;
    Ok((StatusCode::CREATED, Json(version.into())))
}

/// List a project's versions, oldest first.
#[utoipa::path(get, path = "/api/v1/projects/{id}/versions", tag = "data sets", params(ListQuery),
    responses((status = 200, body = Listing<DatasetVersion>), (status = 404, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<ListQuery>,
) -> ApiResult<Json<Listing<DatasetVersion>>> {
    let project = project_id(&id)?;
    state.meta.get_project(project).await?;
    let page = query.page()?;
    let after = page
        .after
        .as_deref()
        .map(VersionId::parse)
        .transpose()
        .map_err(|mut e| {
            e.field = "cursor";
            e
        })?;
    let items = state
        .datasets
        .list_versions(project, after, page.limit + 1)
        .await?;
    Ok(Json(Listing::from_page(items, &page, |v| v.id.to_string())))
}

async fn version_of(
    state: &AppState,
    project: &str,
    version: &str,
) -> ApiResult<crate::store::DatasetVersion> {
    let project: ProjectId = project_id(project)?;
    let id = VersionId::parse(version)?;
    let version = state.datasets.get_version(id).await?;
    if version.project_id != project {
        return Err(ApiError::not_found(format!(
            "dataset version {id} does not exist"
        )));
    }
    Ok(version)
}

/// Get a version with its manifest.
#[utoipa::path(get, path = "/api/v1/projects/{id}/versions/{version_id}", tag = "data sets",
    responses((status = 200, body = DatasetVersion), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath((id, version)): ApiPath<(String, String)>,
) -> ApiResult<Json<DatasetVersion>> {
    Ok(Json(version_of(&state, &id, &version).await?.into()))
}

impl From<ExportError> for ApiError {
    fn from(e: ExportError) -> Self {
        match e {
            ExportError::Blob(e) => e.into(),
            ExportError::Store(e) => e.into(),
            ExportError::Corrupt(e) => Self::internal(e),
        }
    }
}

/// Download a version as one tar: `manifest.json` (its SHA-256 is the version's `manifest_sha256`), every asset
/// at the path the manifest gives, `labels/{job}.csv` and `audit.jsonl`. Streamed as it is written.
#[utoipa::path(get, path = "/api/v1/projects/{id}/versions/{version_id}/bundle", tag = "data sets",
    responses((status = 200, content_type = "application/x-tar"), (status = 404, body = Problem)))]
pub async fn bundle(
    State(state): State<AppState>,
    ApiPath((id, version)): ApiPath<(String, String)>,
) -> ApiResult<Response> {
    let version = version_of(&state, &id, &version).await?;
    let name = format!("{}-{}.tar", safe_name(version.name.as_str()), version.id);
    let stream = dataset_bundles::export(state.meta.clone(), state.blobs.clone(), version).await?;
    let mut response = Body::from_stream(stream).into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_TYPE,
        HeaderValue::from_static("application/x-tar"),
    );
    if let Ok(value) = HeaderValue::from_str(&format!("attachment; filename=\"{name}\"")) {
        headers.insert(header::CONTENT_DISPOSITION, value);
    }
    Ok(response)
}

/// A version's name as a file name: letters, digits, `-`, `_` and `.` kept, the rest `_`.
fn safe_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || "-_.".contains(c) {
                c
            } else {
                '_'
            }
        })
        .collect()
}

#[derive(Debug, Deserialize, IntoParams)]
#[serde(deny_unknown_fields)]
pub struct ImportQuery {
    /// The new project's name; by default the version's, with " (imported)".
    pub project_name: Option<String>,
}

impl From<ImportError> for ApiError {
    fn from(e: ImportError) -> Self {
        match e {
            ImportError::Damaged(detail) => Self::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                Code::BundleDamaged,
                detail,
            )
            .with_field("body"),
            ImportError::Refused { path, source } => {
                let mut refused = ApiError::from(source);
                refused.detail = format!("{path}: {}", refused.detail);
                refused
            }
            ImportError::Blob(e) => e.into(),
            ImportError::Store(e) => e.into(),
            ImportError::Internal(e) => Self::internal(e),
        }
    }
}

/// Import a bundle (as `GET …/bundle` gives it, sent as `application/x-tar`) as a new project owned by the
/// caller: its subjects, sessions and assets, byte for byte, and the version made again with `imported_from`.
/// Every file is checked against the manifest first; a refused file leaves nothing behind.
#[utoipa::path(post, path = "/api/v1/bundles", tag = "data sets", params(ImportQuery),
    request_body(content = Vec<u8>, content_type = "application/x-tar"),
    responses((status = 201, body = ImportedBundle), (status = 409, body = Problem), (status = 413, body = Problem),
              (status = 415, body = Problem), (status = 422, body = Problem)))]
pub async fn import(
    State(state): State<AppState>,
    caller: Caller,
    ApiQuery(query): ApiQuery<ImportQuery>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<(StatusCode, Json<ImportedBundle>)> {
    let is_tar = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.split(';').next().unwrap_or("").trim() == "application/x-tar");
    if !is_tar {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Code::UnsupportedMediaType,
            "send the bundle's bytes with Content-Type: application/x-tar",
        )
        .with_field("content-type"));
    }
    let name = query.project_name.as_deref().map(Name::parse).transpose()?;
    let mut stream = body.into_data_stream();
    let staged = state
        .blobs
        .stage(&mut stream, state.config.max_upload_bytes)
        .await?;
    let scratch = state.config.data_dir.join("tmp");
    if let Err(e) = tokio::fs::create_dir_all(&scratch).await {
        state.blobs.discard(staged).await;
        return Err(ApiError::internal(e));
    }
    let cx = ImportContext {
        stores: stores(&state),
        blobs: &state.blobs,
        policy: IngestPolicy {
            dicom: DicomPolicy {
                trust_marked: true,
                ..DicomPolicy::of_config(&state.config)
            },
            quotas: Quotas::of_config(&state.config),
        },
        by: caller.name.clone(),
        owner: caller.id,
        scratch: &scratch,
    };
    let result = dataset_bundles::import(&cx, &staged, name).await;
    state.blobs.discard(staged).await;
    let imported = result?;
    Ok((
        StatusCode::CREATED,
        Json(ImportedBundle {
            project_id: imported.project,
            version: imported.version.into(),
        }),
    ))
}
