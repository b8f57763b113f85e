//! tus 1.0 over HTTP: `POST /sessions/{id}/uploads` makes an upload (the creation extension), `HEAD` on it says
//! how much has arrived, `PATCH` appends at that offset, `DELETE` gives it up (termination); `GET` tells, as JSON,
//! the asset it became. Uploads expire a week after their last byte arrived unless finished (expiration).

use axum::body::Body;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderName, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use base64::Engine;

use super::access::Caller;
use super::bodies::ResumableUpload as UploadBody;
use super::extract::ApiPath;
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::AppState;
use crate::domain::{AssetKind, FileName, Invalid, MediaType, SessionId, UploadId};
use crate::services::ingest::IngestPolicy;
use crate::services::resumable_uploads::{UploadError, Uploads};
use crate::store::{NewResumableUpload, ResumableUpload};

const TUS_VERSION: &str = "1.0.0";
const EXTENSIONS: &str = "creation,termination,expiration";
/// How long an upload that does not move is kept.
pub const EXPIRY_MS: i64 = 7 * 24 * 3600 * 1000;

fn tus(name: &'static str) -> HeaderName {
    HeaderName::from_static(name)
}

fn with_tus(mut response: Response) -> Response {
    let h = response.headers_mut();
    h.insert(tus("tus-resumable"), HeaderValue::from_static(TUS_VERSION));
    h.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
    response
}

fn number(value: u64) -> HeaderValue {
    HeaderValue::from_str(&value.to_string()).expect("digits")
}

fn expires(upload: &ResumableUpload) -> HeaderValue {
    let at = chrono::DateTime::<chrono::Utc>::from_timestamp_millis(upload.updated_at + EXPIRY_MS)
        .unwrap_or_default();
    HeaderValue::from_str(&at.format("%a, %d %b %Y %H:%M:%S GMT").to_string()).expect("ASCII")
}

pub(crate) fn uploads(state: &AppState) -> Uploads<'_> {
    Uploads {
        meta: state.meta.as_ref(),
        uploads: state.uploads.as_ref(),
        blobs: &state.blobs,
        policy: IngestPolicy::of_config(&state.config),
    }
}

/// A client speaking another version of the protocol gets 412 with the version carina speaks.
fn speaks_tus(headers: &HeaderMap) -> ApiResult<()> {
    match headers.get("tus-resumable").and_then(|v| v.to_str().ok()) {
        Some(TUS_VERSION) => Ok(()),
        _ => Err(ApiError::new(
            StatusCode::PRECONDITION_FAILED,
            Code::TusVersion,
            "send Tus-Resumable: 1.0.0 (carina speaks tus 1.0.0)",
        )
        .with_field("tus-resumable")
        .with_header(tus("tus-version"), HeaderValue::from_static(TUS_VERSION))),
    }
}

fn header_number(headers: &HeaderMap, name: &'static str) -> ApiResult<u64> {
    headers
        .get(name)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok())
        .ok_or_else(|| Invalid::new(name, "must be a number of bytes").into())
}

/// `Upload-Metadata`: comma-separated `key base64(value)` pairs.
fn metadata(headers: &HeaderMap) -> ApiResult<Vec<(String, String)>> {
    let Some(raw) = headers.get("upload-metadata") else {
        return Ok(Vec::new());
    };
    let raw = raw
        .to_str()
        .map_err(|_| Invalid::new("upload-metadata", "must be ASCII"))?;
    raw.split(',')
        .filter(|pair| !pair.trim().is_empty())
        .map(|pair| {
            let mut parts = pair.trim().splitn(2, ' ');
            let key = parts.next().unwrap_or_default().to_owned();
            let value = match parts.next() {
                Some(encoded) => base64::engine::general_purpose::STANDARD
                    .decode(encoded.trim())
                    .ok()
                    .and_then(|b| String::from_utf8(b).ok())
                    .ok_or_else(|| {
                        Invalid::new(
                            "upload-metadata",
                            format!("{key}'s value is not base64 of UTF-8 text"),
                        )
                    })?,
                None => String::new(),
            };
            Ok((key, value))
        })
        .collect()
}

async fn upload_of(state: &AppState, session: &str, upload: &str) -> ApiResult<ResumableUpload> {
    let session = SessionId::parse(session)?;
    let id = UploadId::parse(upload)?;
    let upload = state.uploads.get_upload(id).await?;
    if upload.session_id != session {
        return Err(ApiError::not_found(format!("upload {id} does not exist")));
    }
    Ok(upload)
}

impl From<UploadError> for ApiError {
    fn from(e: UploadError) -> Self {
        match e {
            UploadError::WrongOffset { .. } | UploadError::Busy => {
                Self::new(StatusCode::CONFLICT, Code::UploadOffset, e.to_string())
                    .with_field("upload-offset")
            }
            UploadError::PastEnd { .. } => Self::new(
                StatusCode::PAYLOAD_TOO_LARGE,
                Code::PayloadTooLarge,
                e.to_string(),
            ),
            UploadError::BrokenOff { .. } => Self::new(
                StatusCode::BAD_REQUEST,
                Code::UploadInterrupted,
                e.to_string(),
            ),
            UploadError::Ingest(e) => e.into(),
            UploadError::Store(e) => e.into(),
            UploadError::Blobs(e) => Self::internal(e),
            UploadError::PartsMissing => Self::internal(e),
        }
    }
}

/// What this server speaks of tus.
#[utoipa::path(options, path = "/api/v1/sessions/{id}/uploads", tag = "assets",
    responses((status = 204)))]
pub async fn discover(State(state): State<AppState>) -> Response {
    let mut response = StatusCode::NO_CONTENT.into_response();
    let h = response.headers_mut();
    h.insert(tus("tus-version"), HeaderValue::from_static(TUS_VERSION));
    h.insert(tus("tus-extension"), HeaderValue::from_static(EXTENSIONS));
    h.insert(tus("tus-max-size"), number(state.config.max_upload_bytes));
    with_tus(response)
}

/// Begin a resumable upload (tus creation): `Upload-Length`, and `Upload-Metadata` with `filename`, `kind` (an
/// asset kind) and optionally `filetype` (its media type). Answers 201 with its `Location`.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/uploads", tag = "assets",
    responses((status = 201), (status = 404, body = Problem), (status = 412, body = Problem), (status = 413, body = Problem),
              (status = 422, body = Problem)))]
pub async fn create(
    State(state): State<AppState>,
    caller: Caller,
    ApiPath(session): ApiPath<String>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    speaks_tus(&headers)?;
    if headers.contains_key("upload-defer-length") {
        return Err(Invalid::new(
            "upload-defer-length",
            "is not supported: give Upload-Length",
        )
        .into());
    }
    let length = header_number(&headers, "upload-length")?;
    if length > state.config.max_upload_bytes {
        return Err(ApiError::from(crate::store::BlobError::TooLarge {
            limit: state.config.max_upload_bytes,
        })
        .with_field("upload-length"));
    }
    let fields = metadata(&headers)?;
    let get = |key: &str| {
        fields
            .iter()
            .find(|(k, _)| k == key)
            .map(|(_, v)| v.as_str())
    };
    let file_name = FileName::parse(
        get("filename").ok_or_else(|| Invalid::new("upload-metadata", "names no filename"))?,
    )?;
    let kind: AssetKind = get("kind")
        .ok_or_else(|| Invalid::new("upload-metadata", "names no kind"))?
        .parse()?;
    let media_type = MediaType::parse(
        get("filetype")
            .filter(|t| !t.is_empty())
            .unwrap_or("application/octet-stream"),
    )?;
    let session_id = SessionId::parse(&session)?;
    let upload = state
        .uploads
        .create_upload(NewResumableUpload {
            session_id,
            kind,
            file_name,
            media_type,
            length,
            created_by: caller.name,
        })
        .await?;
    let asset = uploads(&state).begin(&upload).await?;
    let mut response = StatusCode::CREATED.into_response();
    let h = response.headers_mut();
    let location = format!("/api/v1/sessions/{session_id}/uploads/{}", upload.id);
    h.insert(
        header::LOCATION,
        HeaderValue::from_str(&location).expect("ASCII"),
    );
    h.insert(tus("upload-expires"), expires(&upload));
    if let Some(asset) = asset {
        h.insert(
            tus("carina-asset-id"),
            HeaderValue::from_str(&asset.id.to_string()).expect("ASCII"),
        );
    }
    Ok(with_tus(response))
}

/// How much of the upload has arrived (`Upload-Offset`) of how much (`Upload-Length`).
#[utoipa::path(head, path = "/api/v1/sessions/{id}/uploads/{upload_id}", tag = "assets",
    responses((status = 200), (status = 404, body = Problem)))]
pub async fn offset(
    State(state): State<AppState>,
    ApiPath((session, upload)): ApiPath<(String, String)>,
) -> ApiResult<Response> {
    let upload = upload_of(&state, &session, &upload).await?;
    let mut response = StatusCode::OK.into_response();
    let h = response.headers_mut();
    h.insert(tus("upload-offset"), number(upload.received));
    h.insert(tus("upload-length"), number(upload.length));
    h.insert(tus("upload-expires"), expires(&upload));
    if let Some(asset) = upload.asset_id {
        h.insert(
            tus("carina-asset-id"),
            HeaderValue::from_str(&asset.to_string()).expect("ASCII"),
        );
    }
    Ok(with_tus(response))
}

/// The upload as JSON: its length, how much has arrived, and the asset it became.
#[utoipa::path(get, path = "/api/v1/sessions/{id}/uploads/{upload_id}", tag = "assets",
    responses((status = 200, body = UploadBody), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath((session, upload)): ApiPath<(String, String)>,
) -> ApiResult<Json<UploadBody>> {
    Ok(Json(upload_of(&state, &session, &upload).await?.into()))
}

/// Append to the upload at `Upload-Offset` (`Content-Type: application/offset+octet-stream`); answers the new
/// offset. The request that brings the last byte answers once the asset is stored (`Carina-Asset-Id`), or with
/// the reason the file is refused.
#[utoipa::path(patch, path = "/api/v1/sessions/{id}/uploads/{upload_id}", tag = "assets",
    request_body(content = Vec<u8>, content_type = "application/offset+octet-stream"),
    responses((status = 204), (status = 404, body = Problem), (status = 409, body = Problem), (status = 412, body = Problem),
              (status = 415, body = Problem), (status = 422, body = Problem)))]
pub async fn append(
    State(state): State<AppState>,
    ApiPath((session, upload)): ApiPath<(String, String)>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<Response> {
    speaks_tus(&headers)?;
    let content_type = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok());
    if content_type != Some("application/offset+octet-stream") {
        return Err(ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Code::UnsupportedMediaType,
            "send the bytes as Content-Type: application/offset+octet-stream",
        )
        .with_field("content-type"));
    }
    let claimed = header_number(&headers, "upload-offset")?;
    let upload = upload_of(&state, &session, &upload).await?;
    // On a task of its own: a client that goes away mid-request ends this handler, but what it sent before is
    // still synced and counted.
    let owned = state.clone();
    let (at, asset) = tokio::spawn(async move {
        uploads(&owned)
            .append(&upload, claimed, body.into_data_stream())
            .await
    })
    .await
    .map_err(ApiError::internal)??;
    let mut response = StatusCode::NO_CONTENT.into_response();
    let h = response.headers_mut();
    h.insert(tus("upload-offset"), number(at));
    if let Some(asset) = asset {
        metrics::counter!("carina_upload_bytes_total").increment(asset.size_bytes);
        h.insert(
            tus("carina-asset-id"),
            HeaderValue::from_str(&asset.id.to_string()).expect("ASCII"),
        );
    }
    Ok(with_tus(response))
}

/// Give up an upload (tus termination): what arrived is deleted. An upload that became an asset leaves the asset.
#[utoipa::path(delete, path = "/api/v1/sessions/{id}/uploads/{upload_id}", tag = "assets",
    responses((status = 204), (status = 404, body = Problem)))]
pub async fn terminate(
    State(state): State<AppState>,
    ApiPath((session, upload)): ApiPath<(String, String)>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    speaks_tus(&headers)?;
    let upload = upload_of(&state, &session, &upload).await?;
    uploads(&state).end(upload.id).await?;
    Ok(with_tus(StatusCode::NO_CONTENT.into_response()))
}
