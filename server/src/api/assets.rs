use std::ops::Range;

use axum::body::Body;
use axum::extract::State;
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use futures::TryStreamExt;
use percent_encoding::{utf8_percent_encode, NON_ALPHANUMERIC};
use serde::Deserialize;
use serde_json::json;
use utoipa::{IntoParams, ToSchema};

use super::bodies::Asset;
use super::extract::{Actor, ApiJson, ApiPath, ApiQuery, ListQuery, Listing};
use super::problem::{ApiError, ApiResult, Problem};
use super::sessions::session_id;
use super::AppState;
use crate::domain::{AssetId, AssetKind, FileName, Invalid, MediaType};
use crate::services::ingest::{ingest, Incoming, IngestError};

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct UploadQuery {
    /// What the file is: ct_volume, video, tracking_log, camera_calibration, mesh, shape_model, report,
    /// annotation or other.
    pub kind: String,
    /// The original file name; otherwise taken from `Content-Disposition`.
    pub file_name: Option<String>,
}

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct AssetListQuery {
    pub limit: Option<u32>,
    pub cursor: Option<String>,
    /// Only assets of this kind.
    pub kind: Option<String>,
}

#[derive(Debug, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct UpdateAsset {
    /// Replaces the asset's metadata object.
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
}

pub fn asset_id(raw: &str) -> ApiResult<AssetId> {
    Ok(AssetId::parse(raw)?)
}

/// `filename` from a Content-Disposition header, quoted or not (RFC 6266; `filename*` is preferred).
fn disposition_file_name(headers: &HeaderMap) -> Option<String> {
    let value = headers.get(header::CONTENT_DISPOSITION)?.to_str().ok()?;
    let mut plain = None;
    for part in value.split(';').map(str::trim) {
        if let Some(encoded) = part.strip_prefix("filename*=") {
            let encoded = encoded.trim_matches('"');
            if let Some((_, rest)) = encoded.split_once("''") {
                if let Ok(decoded) = percent_encoding::percent_decode_str(rest).decode_utf8() {
                    return Some(decoded.into_owned());
                }
            }
        } else if let Some(name) = part.strip_prefix("filename=") {
            plain = Some(name.trim_matches('"').to_owned());
        }
    }
    plain
}

/// Upload a file into a session. The body is the file's bytes, streamed; it is hashed on the way and stored
/// only once complete.
#[utoipa::path(post, path = "/api/v1/sessions/{id}/assets", tag = "assets", params(UploadQuery),
    request_body(content = Vec<u8>, content_type = "application/octet-stream"),
    responses((status = 201, body = Asset), (status = 404, body = Problem), (status = 413, body = Problem),
              (status = 422, body = Problem)))]
pub async fn upload(
    State(state): State<AppState>,
    ApiPath(session): ApiPath<String>,
    ApiQuery(query): ApiQuery<UploadQuery>,
    Actor(user): Actor,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<(StatusCode, Json<Asset>)> {
    let session_id = session_id(&session)?;
    let kind: AssetKind = query.kind.parse()?;
    let raw_name = query
        .file_name
        .or_else(|| disposition_file_name(&headers))
        .ok_or_else(|| {
            Invalid::new(
                "file_name",
                "give the file name as ?file_name= or in Content-Disposition",
            )
        })?;
    let file_name = FileName::parse(&raw_name)?;
    let media_type = match headers.get(header::CONTENT_TYPE) {
        None => MediaType::octet_stream(),
        Some(v) => {
            let text = v
                .to_str()
                .map_err(|_| Invalid::new("content-type", "must be ASCII"))?;
            if text.starts_with("multipart/form-data") {
                return Err(ApiError::new(
                    StatusCode::UNSUPPORTED_MEDIA_TYPE,
                    "unsupported_media_type",
                    "send the file's bytes as the request body, not as a multipart form",
                ));
            }
            MediaType::parse(text)?
        }
    };
    let limit = state.config.max_upload_bytes;
    if let Some(length) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
    {
        if length > limit {
            drain(body.into_data_stream()).await;
            return Err(crate::store::BlobError::TooLarge { limit }.into());
        }
    }
    let mut metadata = json!({});
    if raw_name != file_name.as_str() {
        metadata["client_file_name"] = json!(raw_name);
    }
    let incoming = Incoming {
        session_id,
        kind,
        file_name,
        media_type,
        created_by: user,
        metadata,
    };
    let mut stream = body.into_data_stream();
    let asset = match ingest(
        state.meta.as_ref(),
        &state.blobs,
        incoming,
        &mut stream,
        limit,
    )
    .await
    {
        Ok(asset) => asset,
        Err(IngestError::Blob(e)) => return Err(refuse(stream, e).await),
        Err(e) => return Err(e.into()),
    };
    metrics::counter!("carina_upload_bytes_total").increment(asset.size_bytes as u64);
    Ok((StatusCode::CREATED, Json(asset.into())))
}

/// How much of a refused body is read and thrown away before answering. Closing a socket with unread data
/// makes TCP reset it, and the client may then lose the 413 it was about to read; past this much, a client
/// should have sent `Expect: 100-continue`.
const DRAIN_BYTES: u64 = 16 * 1024 * 1024;

async fn drain(mut stream: axum::body::BodyDataStream) {
    use futures::StreamExt;
    let mut seen: u64 = 0;
    while let Some(Ok(chunk)) = stream.next().await {
        seen += chunk.len() as u64;
        if seen > DRAIN_BYTES {
            break;
        }
    }
}

/// The error for a failed upload, after draining what the client is still sending if it was too large.
async fn refuse(stream: axum::body::BodyDataStream, e: crate::store::BlobError) -> ApiError {
    if matches!(e, crate::store::BlobError::TooLarge { .. }) {
        drain(stream).await;
    }
    e.into()
}

/// List a session's assets.
#[utoipa::path(get, path = "/api/v1/sessions/{id}/assets", tag = "assets", params(AssetListQuery),
    responses((status = 200, body = Listing<Asset>), (status = 404, body = Problem)))]
pub async fn list(
    State(state): State<AppState>,
    ApiPath(session): ApiPath<String>,
    ApiQuery(query): ApiQuery<AssetListQuery>,
) -> ApiResult<Json<Listing<Asset>>> {
    let page = ListQuery {
        limit: query.limit,
        cursor: query.cursor,
    }
    .page()?;
    let kind = query
        .kind
        .as_deref()
        .map(str::parse::<AssetKind>)
        .transpose()?;
    let items = state
        .meta
        .list_assets(session_id(&session)?, kind, &page)
        .await?;
    Ok(Json(Listing::from_page(items, &page, |a| a.id.to_string())))
}

/// Get an asset's record.
#[utoipa::path(get, path = "/api/v1/assets/{id}", tag = "assets",
    responses((status = 200, body = Asset), (status = 404, body = Problem)))]
pub async fn get(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<Json<Asset>> {
    Ok(Json(state.meta.get_asset(asset_id(&id)?).await?.into()))
}

/// Replace an asset's metadata.
#[utoipa::path(patch, path = "/api/v1/assets/{id}", tag = "assets", request_body = UpdateAsset,
    responses((status = 200, body = Asset), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiJson(body): ApiJson<UpdateAsset>,
) -> ApiResult<Json<Asset>> {
    if !body.metadata.is_object() {
        return Err(Invalid::new("metadata", "must be a JSON object").into());
    }
    Ok(Json(
        state
            .meta
            .update_asset_metadata(asset_id(&id)?, body.metadata)
            .await?
            .into(),
    ))
}

/// Delete an asset. Its content is removed by garbage collection once no asset refers to it.
#[utoipa::path(delete, path = "/api/v1/assets/{id}", tag = "assets",
    responses((status = 204), (status = 404, body = Problem)))]
pub async fn delete(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
) -> ApiResult<StatusCode> {
    state.meta.delete_asset(asset_id(&id)?).await?;
    Ok(StatusCode::NO_CONTENT)
}

/// What a `Range` header asks for, for a file of `size` bytes (RFC 9110 §14).
#[derive(Debug, PartialEq, Eq)]
enum RangeRequest {
    Whole,
    Part(Range<u64>),
    Unsatisfiable,
}

fn parse_range(header: Option<&str>, size: u64) -> RangeRequest {
    let Some(spec) = header.and_then(|h| h.trim().strip_prefix("bytes=")) else {
        return RangeRequest::Whole;
    };
    // One range is served as asked; several are answered with the whole file, which RFC 9110 allows.
    if spec.contains(',') {
        return RangeRequest::Whole;
    }
    let Some((start, end)) = spec.trim().split_once('-') else {
        return RangeRequest::Whole;
    };
    let (start, end) = (start.trim(), end.trim());
    let range = match (start.parse::<u64>(), end.parse::<u64>()) {
        (Ok(s), Ok(e)) if s <= e => s..(e.saturating_add(1)).min(size),
        (Ok(_), Ok(_)) => return RangeRequest::Whole,
        (Ok(s), Err(_)) if end.is_empty() => s..size,
        (Err(_), Ok(n)) if start.is_empty() => {
            if n == 0 {
                return RangeRequest::Unsatisfiable;
            }
            size.saturating_sub(n)..size
        }
        _ => return RangeRequest::Whole,
    };
    if range.start >= size {
        RangeRequest::Unsatisfiable
    } else {
        RangeRequest::Part(range)
    }
}

fn content_disposition(file_name: &str) -> HeaderValue {
    let ascii: String = file_name
        .chars()
        .map(|c| {
            if c.is_ascii_graphic() && c != '"' && c != '\\' || c == ' ' {
                c
            } else {
                '_'
            }
        })
        .collect();
    let encoded = utf8_percent_encode(file_name, NON_ALPHANUMERIC);
    HeaderValue::from_str(&format!(
        "attachment; filename=\"{ascii}\"; filename*=UTF-8''{encoded}"
    ))
    .unwrap_or_else(|_| HeaderValue::from_static("attachment"))
}

/// Download an asset's content. Supports `Range` (one range), `If-None-Match` and `If-Range`; the ETag is
/// the content's SHA-256, and content never changes under an asset id.
#[utoipa::path(get, path = "/api/v1/assets/{id}/content", tag = "assets",
    responses((status = 200, content_type = "application/octet-stream"), (status = 206), (status = 304),
              (status = 404, body = Problem), (status = 416, body = Problem)))]
pub async fn content(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    headers: HeaderMap,
) -> ApiResult<Response> {
    let asset = state.meta.get_asset(asset_id(&id)?).await?;
    let sha256 = asset.sha256.clone();
    let size = asset.size_bytes as u64;
    let etag = format!("\"{}\"", asset.sha256);
    let etag_matches = |value: &str| {
        value
            .split(',')
            .any(|t| t.trim() == etag || t.trim() == "*")
    };

    let mut response_headers = HeaderMap::new();
    let etag_value = HeaderValue::from_str(&etag).map_err(ApiError::internal)?;
    response_headers.insert(header::ETAG, etag_value);
    response_headers.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    response_headers.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=31536000, immutable"),
    );

    if let Some(inm) = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
    {
        if etag_matches(inm) {
            return Ok((StatusCode::NOT_MODIFIED, response_headers).into_response());
        }
    }
    let if_range_ok = headers
        .get(header::IF_RANGE)
        .and_then(|v| v.to_str().ok())
        .is_none_or(|v| v.trim() == etag);
    let range_header = headers.get(header::RANGE).and_then(|v| v.to_str().ok());
    let range = if if_range_ok {
        parse_range(range_header, size)
    } else {
        RangeRequest::Whole
    };

    let media_type = HeaderValue::from_str(asset.media_type.as_str())
        .unwrap_or_else(|_| HeaderValue::from_static("application/octet-stream"));
    response_headers.insert(header::CONTENT_TYPE, media_type);
    response_headers.insert(
        header::CONTENT_DISPOSITION,
        content_disposition(asset.file_name.as_str()),
    );

    let (status, range) = match range {
        RangeRequest::Unsatisfiable => {
            return Err(ApiError::new(
                StatusCode::RANGE_NOT_SATISFIABLE,
                "range_not_satisfiable",
                format!(
                    "the range {:?} lies outside the {size} bytes of the asset",
                    range_header.unwrap_or("")
                ),
            )
            .with_header(
                header::CONTENT_RANGE,
                HeaderValue::from_str(&format!("bytes */{size}")).map_err(ApiError::internal)?,
            ));
        }
        RangeRequest::Whole => (StatusCode::OK, 0..size),
        RangeRequest::Part(r) => {
            let value = format!("bytes {}-{}/{size}", r.start, r.end - 1);
            response_headers.insert(
                header::CONTENT_RANGE,
                HeaderValue::from_str(&value).map_err(ApiError::internal)?,
            );
            (StatusCode::PARTIAL_CONTENT, r)
        }
    };
    response_headers.insert(
        header::CONTENT_LENGTH,
        HeaderValue::from(range.end - range.start),
    );
    let stream = if range.is_empty() {
        None
    } else {
        Some(state.blobs.read(&sha256, Some(range)).await?)
    };
    let body = match stream {
        Some(s) => Body::from_stream(s.map_err(std::io::Error::other)),
        None => Body::empty(),
    };
    Ok((status, response_headers, body).into_response())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_follow_rfc_9110() {
        use RangeRequest::*;
        assert_eq!(parse_range(None, 100), Whole);
        assert_eq!(parse_range(Some("bytes=0-9"), 100), Part(0..10));
        assert_eq!(parse_range(Some("bytes=90-"), 100), Part(90..100));
        assert_eq!(parse_range(Some("bytes=-5"), 100), Part(95..100));
        assert_eq!(parse_range(Some("bytes=-500"), 100), Part(0..100));
        assert_eq!(parse_range(Some("bytes=50-500"), 100), Part(50..100));
        assert_eq!(parse_range(Some("bytes=100-"), 100), Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=-0"), 100), Unsatisfiable);
        assert_eq!(parse_range(Some("bytes=9-3"), 100), Whole);
        assert_eq!(parse_range(Some("bytes=0-1,5-6"), 100), Whole);
        assert_eq!(parse_range(Some("items=0-1"), 100), Whole);
        assert_eq!(parse_range(Some("bytes=abc"), 100), Whole);
    }

    #[test]
    fn content_disposition_is_safe_and_keeps_unicode() {
        let v = content_disposition("Thorax \"CT\" ü.nii.gz");
        let s = v.to_str().unwrap();
        assert!(
            s.starts_with("attachment; filename=\"Thorax _CT_ _.nii.gz\""),
            "{s}"
        );
        assert!(
            s.contains("filename*=UTF-8''Thorax%20%22CT%22%20%C3%BC%2Enii%2Egz"),
            "{s}"
        );
    }

    #[test]
    fn disposition_names_are_read() {
        let mut h = HeaderMap::new();
        h.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_static("attachment; filename=\"a b.dcm\""),
        );
        assert_eq!(disposition_file_name(&h).as_deref(), Some("a b.dcm"));
        h.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_static("attachment; filename=x; filename*=UTF-8''%C3%BC.nii"),
        );
        assert_eq!(disposition_file_name(&h).as_deref(), Some("ü.nii"));
    }
}
