//! A video field at the sizes the pose searches work on, coarse first: each level its undistorted image and its
//! shape from shading, ready to be compared with renders from that level's pinhole.

use image::RgbImage;

use super::pq_space::{pq_from_video, ShadedField, ShadingModel};
use super::roll::SearchLevel;
use super::similarity::Observation;
use super::video_field::{FieldLayout, FieldParity, SensorResponse, VideoField};
use crate::camera::CameraCalibration;

#[derive(Debug, Clone, PartialEq, Default)]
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
        let layouts = PyramidLayout::new(frame, parity, calibration, widths);
        Self::from_layout(&layouts, frame, calibration, response, model)
    }

    /// `frame`'s field at the levels of `layout`.
    pub fn from_layout(
        layout: &PyramidLayout,
        frame: &RgbImage,
        calibration: &CameraCalibration,
        response: &SensorResponse,
        model: &ShadingModel,
    ) -> Self {
        let levels = layout
            .levels
            .iter()
            .map(|level| {
                let field = VideoField::from_layout(level, frame, calibration, response);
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

/// Where every level of a field pyramid samples its frame, for frames of one size and field order: laid out once
/// a video.
#[derive(Debug, Clone, PartialEq)]
pub struct PyramidLayout {
    /// Coarse first.
    pub levels: Vec<FieldLayout>,
}

impl PyramidLayout {
    pub fn new(
        frame: &RgbImage,
        parity: FieldParity,
        calibration: &CameraCalibration,
        widths: &[usize],
    ) -> Self {
        Self {
            levels: widths
                .iter()
                .map(|&width| FieldLayout::new(frame, parity, calibration, width))
                .collect(),
        }
    }

    /// Whether `frame`'s field `parity` is laid out so.
    pub fn fits(&self, frame: &RgbImage, parity: FieldParity) -> bool {
        self.levels.iter().all(|l| l.fits(frame, parity))
    }
}
