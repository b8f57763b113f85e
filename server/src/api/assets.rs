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
use super::preconditions::{IfMatch, Tagged};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::sessions::session_id;
use super::AppState;
use crate::domain::{AssetId, AssetKind, FileName, Invalid, MediaType};
use crate::services::ingest::{ingest, Incoming, IngestError, IngestPolicy};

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
    /// Replaces the asset's metadata object, except `format` (the reader's summary) and `client_file_name`,
    /// which carina wrote on upload: they are kept, and a different value for either is refused.
    #[schema(value_type = Object)]
    pub metadata: serde_json::Value,
}

pub fn asset_id(raw: &str) -> ApiResult<AssetId> {
    Ok(AssetId::parse(raw)?)
}

/// `filename` from a Content-Disposition header (RFC 6266; `filename*`, RFC 8187, is preferred). Parameter
/// values may be quoted strings with backslash escapes, so `;` and `"` inside quotes belong to the name.
fn disposition_file_name(headers: &HeaderMap) -> Option<String> {
    let value = headers.get(header::CONTENT_DISPOSITION)?.to_str().ok()?;
    let mut plain = None;
    for (name, value) in disposition_parameters(value) {
        match name.as_str() {
            "filename*" => {
                if let Some((_, rest)) = value.split_once("''") {
                    if let Ok(decoded) = percent_encoding::percent_decode_str(rest).decode_utf8() {
                        return Some(decoded.into_owned());
                    }
                }
            }
            "filename" => plain = Some(value),
            _ => {}
        }
    }
    plain
}

/// The `name=value` parameters after a Content-Disposition's type, names lower-cased, quoted values unquoted.
fn disposition_parameters(header: &str) -> Vec<(String, String)> {
    let mut parameters = Vec::new();
    let mut chars = header.chars().peekable();
    // The disposition type itself.
    for c in chars.by_ref() {
        if c == ';' {
            break;
        }
    }
    loop {
        let name: String = chars
            .by_ref()
            .take_while(|&c| c != '=')
            .collect::<String>()
            .trim()
            .to_ascii_lowercase();
        if name.is_empty() {
            break;
        }
        while chars.next_if(|c| c.is_whitespace()).is_some() {}
        let mut value = String::new();
        if chars.next_if_eq(&'"').is_some() {
            while let Some(c) = chars.next() {
                match c {
                    '\\' => value.extend(chars.next()),
                    '"' => break,
                    _ => value.push(c),
                }
            }
            for c in chars.by_ref() {
                if c == ';' {
                    break;
                }
            }
        } else {
            for c in chars.by_ref() {
                if c == ';' {
                    break;
                }
                value.push(c);
            }
            value = value.trim().to_owned();
        }
        parameters.push((name, value));
    }
    parameters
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
) -> ApiResult<(StatusCode, Tagged<Asset>)> {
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
    let media_type = upload_media_type(&headers)?;
    let limit = state.config.max_upload_bytes;
    if let Some(length) = headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
    {
        if length > limit {
            // Refused from the declared length, before a byte of the body is read: a client that sent
            // `Expect: 100-continue` gets the 413 instead of the go-ahead, and none of the body is staged.
            return Err(ApiError::from(crate::store::BlobError::TooLarge { limit })
                .with_field("content-length")
                .with_header(header::CONNECTION, HeaderValue::from_static("close")));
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
        &IngestPolicy::of_config(&state.config),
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
    Ok((StatusCode::CREATED, Tagged(asset.into())))
}

/// The media type an upload declares. It must be declared, and not as one of the types a web page may send to
/// any site without asking (a form's or plain text, the Fetch standard's CORS-safelisted request types): a
/// file sent from a page elsewhere then needs the browser's preflight, which carina does not grant.
fn upload_media_type(headers: &HeaderMap) -> ApiResult<MediaType> {
    let unsupported = |detail: &str| {
        ApiError::new(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            Code::UnsupportedMediaType,
            detail.to_owned(),
        )
        .with_field("content-type")
    };
    let Some(value) = headers.get(header::CONTENT_TYPE) else {
        return Err(unsupported(
            "send the file's bytes with Content-Type: application/octet-stream (or the file's own media type)",
        ));
    };
    let text = value
        .to_str()
        .map_err(|_| Invalid::new("content-type", "must be ASCII"))?;
    let media_type = MediaType::parse(text)?;
    let essence = media_type
        .as_str()
        .split(';')
        .next()
        .unwrap_or_default()
        .trim();
    match essence {
        "multipart/form-data" => Err(unsupported(
            "send the file's bytes as the request body, not as a multipart form",
        )),
        "application/x-www-form-urlencoded" | "text/plain" => Err(unsupported(
            "a form's or plain text's media type is not taken for uploads: send the file with \
             Content-Type: application/octet-stream (or the file's own media type, such as text/csv)",
        )),
        _ => Ok(media_type),
    }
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
) -> ApiResult<Tagged<Asset>> {
    Ok(Tagged(state.meta.get_asset(asset_id(&id)?).await?.into()))
}

/// Replace an asset's metadata.
#[utoipa::path(patch, path = "/api/v1/assets/{id}", tag = "assets", request_body = UpdateAsset,
    responses((status = 200, body = Asset), (status = 404, body = Problem), (status = 422, body = Problem)))]
pub async fn update(
    State(state): State<AppState>,
    Actor(user): Actor,
    ApiPath(id): ApiPath<String>,
    IfMatch(expected): IfMatch,
    ApiJson(body): ApiJson<UpdateAsset>,
) -> ApiResult<Tagged<Asset>> {
    let serde_json::Value::Object(mut metadata) = body.metadata else {
        return Err(Invalid::new("metadata", "must be a JSON object").into());
    };
    let id = asset_id(&id)?;
    let stored = state.meta.get_asset(id).await?;
    for key in MEASURED_METADATA {
        let kept = stored.metadata.get(key);
        match (metadata.get(key), kept) {
            (None, Some(value)) => {
                metadata.insert(key.to_owned(), value.clone());
            }
            (Some(given), _) if Some(given) != kept => {
                return Err(ApiError::from(Invalid::new(
                    "metadata",
                    format!("metadata.{key} is what carina found on upload and cannot be changed"),
                ))
                .with_field(format!("metadata.{key}")));
            }
            _ => {}
        }
    }
    Ok(Tagged(
        state
            .meta
            .update_asset_metadata(id, serde_json::Value::Object(metadata), expected, &user)
            .await?
            .into(),
    ))
}

/// Metadata carina wrote itself on upload: the reader's summary of the file and the name as the client sent
/// it. An update keeps them as they are; the rest of the object is the users'.
const MEASURED_METADATA: [&str; 2] = ["format", "client_file_name"];

/// Delete an asset. Its content is removed by garbage collection once no asset refers to it. An asset that
/// finished jobs used stays as a tombstone, so that those jobs still name their inputs (reads of it answer
/// 410); one that a queued or running job is to read is not deleted (409 naming the jobs).
#[utoipa::path(delete, path = "/api/v1/assets/{id}", tag = "assets",
    responses((status = 204), (status = 404, body = Problem), (status = 409, body = Problem)))]
pub async fn delete(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    Actor(user): Actor,
    IfMatch(expected): IfMatch,
) -> ApiResult<StatusCode> {
    state
        .meta
        .delete_asset(asset_id(&id)?, &user, expected)
        .await?;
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

/// The media type a download is served with: the uploader's, unless a browser could run it (a page, a script,
/// an SVG image), which is served as plain bytes whatever the uploader said it was.
fn download_media_type(declared: &MediaType) -> HeaderValue {
    let essence = declared
        .as_str()
        .split(';')
        .next()
        .unwrap_or_default()
        .trim()
        .to_ascii_lowercase();
    let active = essence.contains("html")
        || essence.contains("xml")
        || essence.contains("javascript")
        || essence.contains("ecmascript")
        || essence == "text/css"
        || essence == "application/pdf"
        || essence.starts_with("multipart/");
    if active {
        return HeaderValue::from_static("application/octet-stream");
    }
    HeaderValue::from_str(declared.as_str())
        .unwrap_or_else(|_| HeaderValue::from_static("application/octet-stream"))
}

fn content_disposition(file_name: &str) -> HeaderValue {
    // Names stored before bidirectional controls were refused still lose them here.
    let file_name: String = file_name
        .chars()
        .filter(|&c| !crate::domain::is_bidi_control(c))
        .collect();
    let file_name = file_name.as_str();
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
    asset_content(&state, asset, &headers).await
}

/// [`content`] of an asset already found.
pub(super) async fn asset_content(
    state: &AppState,
    asset: crate::store::Asset,
    headers: &HeaderMap,
) -> ApiResult<Response> {
    let sha256 = asset.sha256.clone();
    let size = asset.size_bytes;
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

    response_headers.insert(header::CONTENT_TYPE, download_media_type(&asset.media_type));
    response_headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(super::security_headers::DOWNLOAD_POLICY),
    );
    response_headers.insert(
        header::CONTENT_DISPOSITION,
        content_disposition(asset.file_name.as_str()),
    );

    let (status, range) = match range {
        RangeRequest::Unsatisfiable => {
            return Err(ApiError::new(
                StatusCode::RANGE_NOT_SATISFIABLE,
                Code::RangeNotSatisfiable,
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
        h.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_static(r#"form-data; name="file"; filename="say \"hi\"; now.csv""#),
        );
        assert_eq!(
            disposition_file_name(&h).as_deref(),
            Some(r#"say "hi"; now.csv"#)
        );
        h.insert(
            header::CONTENT_DISPOSITION,
            HeaderValue::from_static("attachment; FileName = plain.txt ; size=3"),
        );
        assert_eq!(disposition_file_name(&h).as_deref(), Some("plain.txt"));
    }

    #[test]
    fn pages_and_scripts_download_as_bytes() {
        let served = |t: &str| download_media_type(&MediaType::parse(t).unwrap());
        assert_eq!(
            served("text/html; charset=utf-8"),
            "application/octet-stream"
        );
        assert_eq!(served("image/svg+xml"), "application/octet-stream");
        assert_eq!(served("application/javascript"), "application/octet-stream");
        assert_eq!(served("application/dicom"), "application/dicom");
        assert_eq!(served("video/mp4"), "video/mp4");
    }
}
