//! CT slices as PNG for the viewer: axial, coronal or sagittal, at an index or a world position, with a
//! window preset or an explicit centre and width. Volumes are decoded once through the decode service and kept within its memory budget.

use std::io::Cursor;
use std::sync::Arc;

use axum::extract::State;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use carina_core::volume::slice::{display_slice, index_at, pixel_at, slice_count, window, Plane};
use carina_core::CtVolume;
use serde::Deserialize;
use utoipa::IntoParams;

use super::assets::asset_id;
use super::extract::{ApiPath, ApiQuery};
use super::problem::{ApiError, ApiResult, Code, Problem};
use super::AppState;
use crate::domain::{AssetKind, Invalid};

#[derive(Debug, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
#[serde(deny_unknown_fields)]
pub struct SliceQuery {
    /// axial (default), coronal or sagittal.
    pub plane: Option<String>,
    /// Slice index along the volume axis nearest the plane's normal; default the middle slice.
    pub index: Option<i64>,
    /// A point in patient coordinates (LPS mm) as `x,y,z`: the slice through it.
    pub world: Option<String>,
    /// lung (W 1500 / L −600), soft_tissue (W 400 / L 40) or bone (W 1800 / L 400); default soft_tissue.
    pub window: Option<String>,
    /// Explicit window centre (HU), with `width`.
    pub center: Option<f64>,
    pub width: Option<f64>,
    /// Points (LPS mm, `x,y,z;x,y,z;…`, at most 16) to find in the picture: the answer's `X-Mark-Pixels` gives
    /// each one's column and row (`c,r;c,r;…`), so that a viewer can mark the camera and its view direction.
    pub mark: Option<String>,
}

/// `x,y,z` in mm.
fn point(field: &'static str, text: &str) -> Result<nalgebra::Vector3<f64>, Invalid> {
    let not_a_point = || {
        Invalid::new(
            field,
            format!(
                "{} is not x,y,z in mm (three finite numbers)",
                crate::domain::quoted(text)
            ),
        )
    };
    let p: Vec<f64> = text
        .split(',')
        .map(|n| n.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(not_a_point)?;
    match p[..] {
        [x, y, z] => Ok(nalgebra::Vector3::new(x, y, z)),
        _ => Err(not_a_point()),
    }
}

fn preset(name: &str) -> Option<(f64, f64)> {
    match name {
        "lung" => Some((-600.0, 1500.0)),
        "soft_tissue" | "mediastinum" => Some((40.0, 400.0)),
        "bone" => Some((400.0, 1800.0)),
        _ => None,
    }
}

pub async fn load_volume(
    state: &AppState,
    id: &str,
) -> ApiResult<(crate::store::Asset, Arc<CtVolume>)> {
    let asset = state.meta.get_asset(asset_id(id)?).await?;
    if asset.kind != AssetKind::CtVolume {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            Code::NotAVolume,
            format!("asset {} is a {}, not a ct_volume", asset.id, asset.kind),
        ));
    }
    let volume = state.decoded.volume(&asset).await?;
    Ok((asset, volume))
}

/// One slice of a CT volume as an 8-bit PNG. Headers say which slice it is and its pixel size.
#[utoipa::path(get, path = "/api/v1/assets/{id}/slice.png", tag = "assets", params(SliceQuery),
    responses((status = 200, content_type = "image/png"), (status = 404, body = Problem),
              (status = 409, body = Problem), (status = 422, body = Problem)))]
pub async fn slice_png(
    State(state): State<AppState>,
    ApiPath(id): ApiPath<String>,
    ApiQuery(query): ApiQuery<SliceQuery>,
) -> ApiResult<Response> {
    let plane_name = query.plane.as_deref().unwrap_or("axial");
    let plane = Plane::parse(plane_name).ok_or_else(|| {
        Invalid::new(
            "plane",
            format!("{plane_name:?} is not axial, coronal or sagittal"),
        )
    })?;
    let (centre, width) = match (query.center, query.width, query.window.as_deref()) {
        (Some(c), Some(_), None) if !c.is_finite() => {
            return Err(Invalid::new("center", "must be a finite number of HU").into())
        }
        (Some(c), Some(w), None) if w > 0.0 && w.is_finite() => (c, w),
        (Some(_), Some(_), None) => {
            return Err(Invalid::new("width", "must be a positive, finite number of HU").into())
        }
        (None, None, name) => {
            let name = name.unwrap_or("soft_tissue");
            preset(name).ok_or_else(|| {
                Invalid::new(
                    "window",
                    format!("{name:?} is not lung, soft_tissue or bone"),
                )
            })?
        }
        _ => {
            return Err(Invalid::new(
                "window",
                "give either a window preset or both center and width",
            )
            .into())
        }
    };
    let (_, volume) = load_volume(&state, &id).await?;
    let count = slice_count(&volume, plane);
    let index = match (query.index, query.world.as_deref()) {
        (Some(_), Some(_)) => {
            return Err(Invalid::new("index", "give index or world, not both").into())
        }
        (Some(i), None) => i,
        (None, Some(world)) => index_at(&volume, plane, point("world", world)?),
        (None, None) => (count / 2) as i64,
    };
    if index < 0 || index as usize >= count {
        return Err(Invalid::new(
            "index",
            format!("slice {index} is outside 0..{count} of the {plane_name} plane"),
        )
        .into());
    }
    let marks: Vec<nalgebra::Vector3<f64>> = match query.mark.as_deref() {
        None => Vec::new(),
        Some(text) => {
            let points = text
                .split(';')
                .map(|p| point("mark", p))
                .collect::<Result<Vec<_>, _>>()?;
            if points.len() > 16 {
                return Err(Invalid::new("mark", "at most 16 points").into());
            }
            points
        }
    };
    let mark_pixels: Vec<String> = marks
        .iter()
        .map(|&p| {
            let (c, r) = pixel_at(&volume, plane, p);
            format!("{c:.2},{r:.2}")
        })
        .collect();
    let png =
        tokio::task::spawn_blocking(move || -> Result<(Vec<u8>, usize, usize, f64), String> {
            let slice = display_slice(&volume, plane, index as usize);
            let grey = window(&slice.values, centre, width);
            let img = image::GrayImage::from_raw(slice.width as u32, slice.height as u32, grey)
                .ok_or("slice size mismatch")?;
            let mut out = Cursor::new(Vec::new());
            img.write_to(&mut out, image::ImageFormat::Png)
                .map_err(|e| e.to_string())?;
            Ok((out.into_inner(), slice.index, slice.count, slice.pixel_mm))
        })
        .await
        .map_err(ApiError::internal)?
        .map_err(ApiError::internal)?;
    let (bytes, index, count, pixel_mm) = png;
    let mut response =
        (StatusCode::OK, [(header::CONTENT_TYPE, "image/png")], bytes).into_response();
    let headers = response.headers_mut();
    let put = |h: &mut axum::http::HeaderMap, name: &'static str, value: String| {
        if let Ok(v) = HeaderValue::from_str(&value) {
            h.insert(name, v);
        }
    };
    put(headers, "x-slice-index", index.to_string());
    put(headers, "x-slice-count", count.to_string());
    put(headers, "x-pixel-mm", format!("{pixel_mm}"));
    if !mark_pixels.is_empty() {
        put(headers, "x-mark-pixels", mark_pixels.join(";"));
    }
    headers.insert(
        header::CACHE_CONTROL,
        HeaderValue::from_static("private, max-age=3600"),
    );
    Ok(response)
}
