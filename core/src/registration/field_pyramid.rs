//! A video field at the sizes the pose searches work on, coarse first: each level its undistorted image and its
//! shape from shading, ready to be compared with renders from that level's pinhole.

use image::RgbImage;

use super::pq_space::{pq_from_video, ShadedField, ShadingModel};
use super::roll::SearchLevel;
use super::similarity::Observation;
use super::video_field::{FieldParity, SensorResponse, VideoField};
use crate::camera::CameraCalibration;

#[derive(Debug, Clone, PartialEq)]
pub struct FieldPyramid {
    /// Coarse first.
    pub levels: Vec<(VideoField, ShadedField)>,
}

impl FieldPyramid {
    /// The field `parity` of `frame` at each of `widths` (coarse first).
    pub fn from_frame(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        widths: &[usize],
        response: &SensorResponse,
        model: &ShadingModel,
    ) -> Self {
        let levels = widths
            .iter()
            .map(|&width| {
                let field = VideoField::from_frame(frame, parity, calibration, width, response);
                let shaded = pq_from_video(&field, model);
                (field, shaded)
            })
            .collect();
        Self { levels }
    }

    /// Every level as the searches take it, coarse first.
    pub fn search_levels(&self) -> Vec<SearchLevel<'_>> {
        self.levels
            .iter()
            .map(|(video, shaded)| SearchLevel {
                observed: Observation { video, shaded },
                camera: video.camera,
            })
            .collect()
    }

    /// The finest level's field and its shading (the one whose quality counts).
    pub fn finest(&self) -> Option<&(VideoField, ShadedField)> {
        self.levels.last()
    }
}
