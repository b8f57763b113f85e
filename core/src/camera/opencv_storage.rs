//! OpenCV `FileStorage` calibration files, YAML or JSON, as `cv::calibrateCamera` and `cv::fisheye::calibrate`
//! tools save them: `camera_matrix` (3×3), `distortion_coefficients` (1×N), `image_width`, `image_height`,
//! optionally `distortion_model` (`plumb_bob`, `rational_polynomial`, `fisheye`/`equidistant`) and carina's
//! `sensor_to_camera` (4×4, mm): the EM sensor's frame to the camera's.
//!
//! OpenCV's YAML is its own dialect (`%YAML:1.0`, `!!opencv-matrix`) that YAML 1.2 parsers refuse, so the
//! subset FileStorage writes is read here: top-level scalars, flow sequences, and matrices.

use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion};
use serde_json::{json, Map, Value};

use super::{CameraCalibration, LensModel};
use crate::FormatError;

fn scalar(text: &str) -> Value {
    let t = text.trim().trim_matches('"').trim_matches('\'');
    t.parse::<f64>()
        .map(|n| json!(n))
        .unwrap_or_else(|_| json!(t))
}

fn flow_sequence(text: &str) -> Value {
    let inner = text.trim().trim_start_matches('[').trim_end_matches(']');
    Value::Array(
        inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(scalar)
            .collect(),
    )
}

/// Parses the FileStorage YAML subset into the same shape as FileStorage JSON.
fn parse_yaml(file: &str, text: &str) -> Result<Map<String, Value>, FormatError> {
    let mut top = Map::new();
    let lines: Vec<&str> = text.lines().collect();
    let mut n = 0;
    while n < lines.len() {
        let line = lines[n];
        n += 1;
        let trimmed = line.trim_end();
        if trimmed.trim().is_empty()
            || trimmed.starts_with('%')
            || trimmed.starts_with("---")
            || trimmed.trim_start().starts_with('#')
        {
            continue;
        }
        if line.starts_with(' ') {
            continue;
        }
        let Some((key, rest)) = trimmed.split_once(':') else {
            return Err(FormatError::new(
                file,
                format!("line {n} {trimmed:?} is not `key: value`"),
            ));
        };
        let rest = rest.trim();
        if rest.starts_with("!!opencv-matrix") || rest.is_empty() {
            // A block: indented `rows:`, `cols:`, `dt:`, `data: [ … ]` (data may run over several lines).
            let mut block = Map::new();
            while n < lines.len() && (lines[n].starts_with(' ') || lines[n].trim().is_empty()) {
                let inner = lines[n].trim();
                n += 1;
                let Some((k, v)) = inner.split_once(':') else {
                    continue;
                };
                let mut v = v.trim().to_owned();
                if v.starts_with('[') {
                    while !v.contains(']') && n < lines.len() {
                        v.push(' ');
                        v.push_str(lines[n].trim());
                        n += 1;
                    }
                    block.insert(k.trim().to_owned(), flow_sequence(&v));
                } else {
                    block.insert(k.trim().to_owned(), scalar(&v));
                }
            }
            top.insert(key.trim().to_owned(), Value::Object(block));
        } else if rest.starts_with('[') {
            let mut v = rest.to_owned();
            while !v.contains(']') && n < lines.len() {
                v.push(' ');
                v.push_str(lines[n].trim());
                n += 1;
            }
            top.insert(key.trim().to_owned(), flow_sequence(&v));
        } else {
            top.insert(key.trim().to_owned(), scalar(rest));
        }
    }
    Ok(top)
}

fn find<'a>(map: &'a Map<String, Value>, names: &[&str]) -> Option<&'a Value> {
    names.iter().find_map(|n| {
        map.iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(n))
            .map(|(_, v)| v)
    })
}

/// A matrix's numbers, row-major, with its declared shape checked.
fn matrix(file: &str, key: &str, value: &Value) -> Result<(usize, usize, Vec<f64>), FormatError> {
    let bad = |p: &str| FormatError::new(file, format!("{key}: {p}"));
    let (rows, cols, data) = match value {
        Value::Object(m) => (
            m.get("rows")
                .and_then(Value::as_f64)
                .ok_or_else(|| bad("rows is missing"))? as usize,
            m.get("cols")
                .and_then(Value::as_f64)
                .ok_or_else(|| bad("cols is missing"))? as usize,
            m.get("data")
                .and_then(Value::as_array)
                .ok_or_else(|| bad("data is missing"))?,
        ),
        Value::Array(a) => (1, a.len(), a),
        _ => return Err(bad("is not a matrix")),
    };
    let numbers: Vec<f64> = data
        .iter()
        .map(|v| v.as_f64().filter(|x| x.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| bad("data holds something that is not a number"))?;
    if Some(numbers.len()) != rows.checked_mul(cols) {
        return Err(bad(&format!(
            "has {} numbers for {rows}×{cols}",
            numbers.len()
        )));
    }
    Ok((rows, cols, numbers))
}

fn interpret(file: &str, map: &Map<String, Value>) -> Result<CameraCalibration, FormatError> {
    let k_value = find(
        map,
        &[
            "camera_matrix",
            "cameraMatrix",
            "K",
            "intrinsic",
            "intrinsics",
            "camera_intrinsic",
        ],
    )
    .ok_or_else(|| FormatError::new(file, "has no camera_matrix"))?;
    let (rows, cols, k) = matrix(file, "camera_matrix", k_value)?;
    if (rows, cols) != (3, 3) {
        return Err(FormatError::new(
            file,
            format!("camera_matrix is {rows}×{cols}, not 3×3"),
        ));
    }
    let (fx, skew, cx, fy, cy) = (k[0], k[1], k[2], k[4], k[5]);
    if !(fx > 0.0 && fy > 0.0) {
        return Err(FormatError::new(
            file,
            format!("camera_matrix has focal lengths {fx} and {fy}; they must be positive"),
        ));
    }
    let distortion = match find(
        map,
        &[
            "distortion_coefficients",
            "dist_coeffs",
            "distCoeffs",
            "D",
            "distortion",
        ],
    ) {
        Some(v) => matrix(file, "distortion_coefficients", v)?.2,
        None => Vec::new(),
    };
    let model = find(map, &["distortion_model", "camera_model", "model"])
        .and_then(Value::as_str)
        .unwrap_or("");
    let fisheye = matches!(
        model.to_ascii_lowercase().as_str(),
        "fisheye" | "equidistant" | "kannala_brandt" | "kb4"
    ) || find(map, &["fisheye"]).and_then(Value::as_f64) == Some(1.0);
    let lens = if fisheye {
        if distortion.len() != 4 {
            return Err(FormatError::new(
                file,
                format!(
                    "a fisheye model has 4 coefficients, not {}",
                    distortion.len()
                ),
            ));
        }
        LensModel::Fisheye {
            k: [distortion[0], distortion[1], distortion[2], distortion[3]],
        }
    } else {
        if ![0, 4, 5, 8].contains(&distortion.len()) {
            return Err(FormatError::new(
                file,
                format!(
                    "distortion_coefficients has {} values; radial-tangential takes 4, 5 or 8",
                    distortion.len()
                ),
            ));
        }
        let d = |n: usize| distortion.get(n).copied().unwrap_or(0.0);
        LensModel::RadialTangential {
            k: [d(0), d(1), d(4), d(5), d(6), d(7)],
            p: [d(2), d(3)],
        }
    };
    let size = |names: &[&str]| {
        find(map, names)
            .and_then(Value::as_f64)
            .filter(|v| *v >= 1.0)
            .map(|v| v as u32)
    };
    let (width, height) = match (
        size(&["image_width", "width"]),
        size(&["image_height", "height"]),
    ) {
        (Some(w), Some(h)) => (w, h),
        _ => match find(map, &["image_size", "imageSize"]).and_then(Value::as_array) {
            Some(a) if a.len() == 2 => (
                a[0].as_f64().unwrap_or(0.0) as u32,
                a[1].as_f64().unwrap_or(0.0) as u32,
            ),
            _ => {
                return Err(FormatError::new(
                    file,
                    "has no image size (image_width and image_height)",
                ))
            }
        },
    };
    let sensor_to_camera = match find(map, &["sensor_to_camera", "T_camera_sensor"]) {
        None => None,
        Some(v) => {
            let (r, c, m) = matrix(file, "sensor_to_camera", v)?;
            if (r, c) != (4, 4) {
                return Err(FormatError::new(
                    file,
                    format!("sensor_to_camera is {r}×{c}, not 4×4"),
                ));
            }
            let m = Matrix4::from_row_slice(&m);
            let rotation: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
            if (rotation.transpose() * rotation - Matrix3::identity())
                .abs()
                .max()
                > 1e-4
            {
                return Err(FormatError::new(
                    file,
                    "sensor_to_camera is not a rigid transform",
                ));
            }
            Some(Isometry3::from_parts(
                Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
                UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(rotation)),
            ))
        }
    };
    Ok(CameraCalibration {
        image_size: [width, height],
        fx,
        fy,
        cx,
        cy,
        skew,
        lens,
        sensor_to_camera,
    })
}

pub fn read_calibration(path: &std::path::Path) -> Result<CameraCalibration, FormatError> {
    let file = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| FormatError::io(&file, e))?;
    read_calibration_bytes(&file, &bytes)
}

pub fn read_calibration_bytes(file: &str, bytes: &[u8]) -> Result<CameraCalibration, FormatError> {
    let text = std::str::from_utf8(bytes)
        .map_err(|_| FormatError::new(file, "is not a text calibration file"))?;
    let map = if text.trim_start().starts_with('{') {
        match serde_json::from_str::<Value>(text) {
            Ok(Value::Object(m)) => m,
            Ok(_) => return Err(FormatError::new(file, "is JSON but not an object")),
            Err(e) => return Err(FormatError::new(file, format!("is not valid JSON: {e}"))),
        }
    } else {
        parse_yaml(file, text)?
    };
    interpret(file, &map)
}

/// Writes `calibration` as OpenCV FileStorage YAML, as `cv::FileStorage` does (`%YAML:1.0`, `!!opencv-matrix`),
/// with `distortion_model` naming the lens and carina's `sensor_to_camera` when there is one.
pub fn write_calibration_yaml(calibration: &CameraCalibration) -> String {
    use std::fmt::Write as _;
    let matrix = |out: &mut String, name: &str, rows: usize, cols: usize, data: &[f64]| {
        let values: Vec<String> = data.iter().map(|v| format!("{v:.10e}")).collect();
        let _ = write!(
            out,
            "{name}: !!opencv-matrix\n   rows: {rows}\n   cols: {cols}\n   dt: d\n   data: [ {} ]\n",
            values.join(", ")
        );
    };
    let mut out = String::from("%YAML:1.0\n---\n");
    let _ = writeln!(out, "image_width: {}", calibration.image_size[0]);
    let _ = writeln!(out, "image_height: {}", calibration.image_size[1]);
    let c = calibration;
    matrix(
        &mut out,
        "camera_matrix",
        3,
        3,
        &[c.fx, c.skew, c.cx, 0.0, c.fy, c.cy, 0.0, 0.0, 1.0],
    );
    let (model, coefficients) = match &c.lens {
        LensModel::Fisheye { k } => ("fisheye", k.to_vec()),
        LensModel::RadialTangential { k, p } => (
            "plumb_bob",
            if k[3..].iter().all(|v| *v == 0.0) {
                vec![k[0], k[1], p[0], p[1], k[2]]
            } else {
                vec![k[0], k[1], p[0], p[1], k[2], k[3], k[4], k[5]]
            },
        ),
    };
    let _ = writeln!(out, "distortion_model: {model}");
    matrix(
        &mut out,
        "distortion_coefficients",
        1,
        coefficients.len(),
        &coefficients,
    );
    if let Some(t) = &c.sensor_to_camera {
        let m = t.to_homogeneous();
        let data: Vec<f64> = (0..4)
            .flat_map(|r| (0..4).map(move |k| m[(r, k)]))
            .collect();
        matrix(&mut out, "sensor_to_camera", 4, 4, &data);
    }
    out
}

/// Whether `bytes` look like an OpenCV FileStorage calibration.
pub fn sniff(bytes: &[u8]) -> bool {
    let head = String::from_utf8_lossy(&bytes[..bytes.len().min(4096)]);
    head.starts_with("%YAML")
        || (head.trim_start().starts_with('{') && head.contains("camera_matrix"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn json_fisheye_with_a_sensor_transform() {
        let text = r#"{"image_width": 720, "image_height": 576, "distortion_model": "fisheye",
            "camera_matrix": {"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d",
                              "data": [343.8, 0, 360, 0, 343.8, 288, 0, 0, 1]},
            "distortion_coefficients": {"type_id": "opencv-matrix", "rows": 1, "cols": 4, "dt": "d",
                              "data": [-0.01, 0.002, 0, 0]},
            "sensor_to_camera": {"type_id": "opencv-matrix", "rows": 4, "cols": 4, "dt": "d",
                              "data": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 4.5, 0, 0, 0, 1]}}"#;
        let c = read_calibration_bytes("scope.json", text.as_bytes()).unwrap();
        assert_eq!(c.image_size, [720, 576]);
        assert_eq!(
            c.lens,
            LensModel::Fisheye {
                k: [-0.01, 0.002, 0.0, 0.0]
            }
        );
        assert_eq!(c.sensor_to_camera.unwrap().translation.z, 4.5);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        let no_k = "%YAML:1.0\n---\nimage_width: 10\nimage_height: 10\n";
        assert!(read_calibration_bytes("a.yml", no_k.as_bytes())
            .unwrap_err()
            .problem
            .contains("camera_matrix"));
        let wrong = "%YAML:1.0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 0, 0 ]\nimage_width: 4\nimage_height: 4\n";
        assert!(read_calibration_bytes("b.yml", wrong.as_bytes())
            .unwrap_err()
            .problem
            .contains("3 numbers for 3×3"));
    }
}
