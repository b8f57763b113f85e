//! What a file is, by its content: a summary of a CT volume, tracking log, video or camera calibration as one JSON
//! object (what `carina inspect` prints and uploads keep in their metadata), or the problem that stops it being read.

use std::path::Path;

use carina_core::em::{read_tracking_log, TrackingLog};
use carina_core::error::FormatErrorKind;
use carina_core::error::ReadLimits;
use carina_core::formats::{self, VolumeFile};
use carina_core::FormatError;
use serde_json::{json, Value};

/// The summary of a CT volume that `inspect` prints and uploads store in their metadata.
pub fn volume_summary(file: &VolumeFile) -> Value {
    let v = &file.volume;
    let d = v.direction();
    let (lo, hi) = v.value_range();
    json!({
        "kind": "ct_volume",
        "format": file.format,
        "dims": v.dims(),
        "spacing": v.spacing(),
        "origin": v.origin(),
        "direction": (0..3).flat_map(|r| (0..3).map(move |c| d[(r, c)])).collect::<Vec<f64>>(),
        "hu_range": [lo, hi],
        "warnings": file.warnings,
    })
}

/// The summary of a tracking log that `inspect` prints.
pub fn tracking_summary(log: &TrackingLog) -> Value {
    json!({
        "kind": "tracking_log",
        "format": log.format,
        "tools": log.tools.iter().map(|t| json!({
            "name": t.name,
            "samples": t.samples.len(),
            "valid": t.valid_count(),
            "dof": t.dof.count(),
        })).collect::<Vec<_>>(),
        "time_range": log.time_range().map(|(a, b)| vec![a, b]),
        "warnings": log.warnings,
    })
}

/// The summary of a video that `inspect` prints.
pub fn video_summary(info: &carina_core::video::VideoInfo) -> Value {
    json!({
        "kind": "video",
        "format": info.format,
        "width": info.width,
        "height": info.height,
        "fps": info.fps,
        "frames": info.frames,
        "codec": info.codec,
        "interlaced": info.interlaced,
        "field_order": info.field_order,
        "duration": info.duration,
    })
}

/// The summary of a camera calibration that `inspect` prints.
pub fn calibration_summary(c: &carina_core::camera::CameraCalibration) -> Value {
    let mut summary = json!({
        "kind": "camera_calibration",
        "model": c.lens.name(),
        "image_size": c.image_size,
        "fx": c.fx,
        "fy": c.fy,
        "cx": c.cx,
        "cy": c.cy,
        "distortion": c.lens.coefficients(),
        "horizontal_fov_degrees": c.horizontal_fov_degrees(),
    });
    if let Some(t) = &c.sensor_to_camera {
        let m = t.to_homogeneous();
        summary["sensor_to_camera"] = json!((0..4)
            .flat_map(|r| (0..4).map(move |k| m[(r, k)]))
            .collect::<Vec<f64>>());
    }
    summary
}

/// Frame rate assumed for an image sequence, which carries none: PAL, the bronchoscopes' video rate.
const IMAGE_SEQUENCE_FPS: f64 = 25.0;

/// A folder or zip is a DICOM series, or else a sequence of PNG/JPEG frames.
fn volume_or_image_sequence(path: &Path) -> Result<Value, FormatError> {
    match formats::read_volume(path, &ReadLimits::default()) {
        Ok(f) => Ok(volume_summary(&f)),
        Err(dicom) if dicom.kind == FormatErrorKind::Empty => {
            let sequence = carina_core::video::ImageSequence::open(path, IMAGE_SEQUENCE_FPS)
                .map_err(|_| {
                    FormatError::new(
                        &dicom.file,
                        "holds neither a DICOM series nor PNG/JPEG video frames",
                    )
                })?;
            let mut summary = video_summary(&sequence.probe()?);
            summary["fps_assumed"] = json!(true);
            Ok(summary)
        }
        Err(e) => Err(e),
    }
}

pub fn inspect(path: &Path) -> Result<Value, FormatError> {
    let file = path.display().to_string();
    if path.is_dir() {
        return volume_or_image_sequence(path);
    }
    let mut head = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| std::io::Read::read_to_end(&mut std::io::Read::take(f, 1 << 20), &mut head))
        .map_err(|e| FormatError::io(&file, e))?;
    let is_sequence = carina_core::em::is_plus_sequence(&head);
    if is_sequence {
        return read_tracking_log(path).map(|log| tracking_summary(&log));
    }
    if head.starts_with(b"PK\x03\x04") {
        return volume_or_image_sequence(path);
    }
    if formats::detect_volume(&head).is_some() {
        return formats::read_volume(path, &ReadLimits::default()).map(|f| volume_summary(&f));
    }
    if carina_core::video::sniff(&head) {
        return carina_core::video::probe(path).map(|info| video_summary(&info));
    }
    if carina_core::camera::sniff(&head) {
        return carina_core::camera::read_calibration(path).map(|c| calibration_summary(&c));
    }
    if std::str::from_utf8(&head[..head.len().min(4096)]).is_ok() {
        return read_tracking_log(path).map(|log| tracking_summary(&log));
    }
    Err(FormatError::new(
        file,
        "is not a file carina reads (CT: DICOM, NIfTI, MetaImage, NRRD; tracking: NDI CSV, PLUS sequence, carina CSV; OpenCV calibrations)",
    ))
}

/// Reads an uploaded file as the kind it was declared, by its content. The summary goes into the asset's
/// metadata; an error means the upload is refused. Kinds without a reader are accepted as they are.
pub fn validate_upload(
    kind: crate::domain::AssetKind,
    file_name: &str,
    bytes: &[u8],
) -> Result<Option<Value>, FormatError> {
    use crate::domain::AssetKind;
    match kind {
        AssetKind::CtVolume => formats::read_volume_bytes(file_name, bytes, &ReadLimits::default())
            .map(|f| Some(volume_summary(&f))),
        AssetKind::TrackingLog => carina_core::em::read_tracking_log_bytes(file_name, bytes)
            .map(|log| Some(tracking_summary(&log))),
        AssetKind::CameraCalibration => {
            carina_core::camera::read_calibration_bytes(file_name, bytes)
                .map(|c| Some(calibration_summary(&c)))
        }
        _ => Ok(None),
    }
}

/// Whether uploads of this kind are read and checked before they are stored.
pub fn is_validated(kind: crate::domain::AssetKind) -> bool {
    use crate::domain::AssetKind;
    matches!(
        kind,
        AssetKind::CtVolume
            | AssetKind::TrackingLog
            | AssetKind::CameraCalibration
            | AssetKind::Video
    )
}

/// Probes an uploaded video from a file on disk (ffprobe needs to seek, so it cannot read a stream).
pub fn validate_video(file_name: &str, path: &Path) -> Result<Value, FormatError> {
    carina_core::video::probe(path)
        .map(|info| video_summary(&info))
        .map_err(|e| e.for_file(file_name))
}
