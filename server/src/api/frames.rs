//! Video frames as PNG or JPEG by index: raw, deinterlaced (field separation or yadif), or undistorted with a
//! calibration asset. Each video's frame table is decoded once, through the decode service; its frames are
//! decoded a run at a time and kept, through the video frame service.

use std::io::Cursor;
use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use carina_core::video::{undistort, Deinterlace};
use image::ImageEncoder;
use serde::Deserialize;
use utoipa::IntoParams;

use super::assets::asset_id;
use super::extract::{ApiPath, ApiQuery};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::AppState;
use crate::domain::{AssetKind, Invalid};
use crate::services::video_frames::VideoSource;

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct FrameQuery {
    /// raw (default), top_field, bottom_field, yadif, or undistorted (needs `calibration`).
    pub mode: Option<String>,
    /// A camera_calibration asset of the same session, for `mode=undistorted`.
    pub calibration: Option<String>,
    /// png (default) or jpeg.
    pub format: Option<String>,
}

/// A video asset's file and its frame table (decoded once per content, then kept).
pub async fn frame_table(
    state: &AppState,
    asset: &crate::store::Asset,
) -> ApiResult<(
    std::path::PathBuf,
    Arc<crate::services::decoded_assets::FrameTimes>,
)> {
    Ok(state.decoded.frame_table(asset).await?)
}

/// A video ffmpeg could not read, as the answer says it.
fn unreadable(e: carina_core::FormatError) -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        Code::UnreadableFile,
        e.to_string(),
    )
}

/// Frame `n` of a video asset.
#[utoipa::path(get, path = "/api/v1/assets/{id}/frames/{n}", tag = "assets", params(FrameQuery),
    responses((status = 200, content_type = "image/png"), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn frame(
    State(state): State<AppState>,
    ApiPath((id, n)): ApiPath<(String, String)>,
    ApiQuery(query): ApiQuery<FrameQuery>,
) -> ApiResult<Response> {
    let index: usize = n
        .parse()
        .map_err(|_| Invalid::new("n", format!("{n:?} is not a frame number")))?;
    let mode = query.mode.as_deref().unwrap_or("raw");
    let deinterlace = match mode {
        "raw" | "undistorted" => None,
        "top_field" => Some(Deinterlace::TopField),
        "bottom_field" => Some(Deinterlace::BottomField),
        "yadif" => Some(Deinterlace::Yadif),
        other => {
            return Err(Invalid::new(
                "mode",
                format!("{other:?} is not raw, top_field, bottom_field, yadif or undistorted"),
            )
            .into())
        }
    };
    let jpeg = match query.format.as_deref().unwrap_or("png") {
        "png" => false,
        "jpeg" | "jpg" => true,
        other => {
            return Err(Invalid::new("format", format!("{other:?} is not png or jpeg")).into())
        }
    };
    let asset = state.meta.get_asset(asset_id(&id)?).await?;
    if asset.kind != AssetKind::Video {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NotAVideo,
            format!("asset {} is a {}, not a video", asset.id, asset.kind),
        ));
    }
    let calibration = match (mode, &query.calibration) {
        ("undistorted", Some(c)) => {
            let calibration = state.meta.get_asset(asset_id(c)?).await?;
            if calibration.kind != AssetKind::CameraCalibration {
                return Err(Invalid::new(
                    "calibration",
                    format!("asset {c} is not a camera_calibration"),
                )
                .into());
            }
            Some(state.decoded.calibration(&calibration).await?)
        }
        ("undistorted", None) => {
            return Err(
                Invalid::new("calibration", "mode=undistorted needs a calibration asset").into(),
            )
        }
        (_, Some(_)) => {
            return Err(
                Invalid::new("calibration", "only mode=undistorted uses a calibration").into(),
            )
        }
        _ => None,
    };
    let (path, times) = frame_table(&state, &asset).await?;
    // The size probed at upload saves an ffprobe run.
    let size = match (
        asset.metadata["format"]["width"].as_u64(),
        asset.metadata["format"]["height"].as_u64(),
    ) {
        (Some(w), Some(h)) => (w as u32, h as u32),
        _ => {
            let probed = path.clone();
            let info = tokio::task::spawn_blocking(move || carina_core::video::probe(&probed))
                .await
                .map_err(ApiError::internal)?
                .map_err(unreadable)?;
            (info.width, info.height)
        }
    };
    if index >= times.len() {
        return Err(Invalid::new(
            "n",
            format!(
                "the video has {} frames (0 to {})",
                times.len(),
                times.len() - 1
            ),
        )
        .into());
    }
    let pts = times[index];
    let count = times.len();
    let video = VideoSource {
        sha256: asset.sha256.clone(),
        path,
        times,
        size,
    };
    let decoded = state
        .frames
        .frame(&video, index, deinterlace)
        .await
        .map_err(unreadable)?;
    let encoded = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, String> {
        let undistorted;
        let picture = match &calibration {
            Some(c) => {
                undistorted = undistort(decoded.image(), c);
                &undistorted
            }
            None => decoded.image(),
        };
        let mut out = Cursor::new(Vec::new());
        if jpeg {
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 90)
                .encode_image(picture)
                .map_err(|e| e.to_string())?;
        } else {
            // Fast filtering and compression: a frame is looked at, not archived, and the default level
            // costs several times longer for a few per cent.
            image::codecs::png::PngEncoder::new_with_quality(
                &mut out,
                image::codecs::png::CompressionType::Fast,
                image::codecs::png::FilterType::Sub,
            )
            .write_image(
                picture.as_raw(),
                picture.width(),
                picture.height(),
                image::ExtendedColorType::Rgb8,
            )
            .map_err(|e| e.to_string())?;
        }
        Ok(out.into_inner())
    })
    .await
    .map_err(ApiError::internal)?
    .map_err(ApiError::internal)?;
    let mut response = (
        StatusCode::OK,
        [(
            header::CONTENT_TYPE,
            if jpeg { "image/jpeg" } else { "image/png" },
        )],
        encoded,
    )
        .into_response();
    let h = response.headers_mut();
    for (name, value) in [
        ("x-frame-index", index.to_string()),
        ("x-frame-count", count.to_string()),
        ("x-frame-time", format!("{pts}")),
    ] {
        if let Ok(v) = HeaderValue::from_str(&value) {
            h.insert(name, v);
        }
    }
    Ok(response)
}
