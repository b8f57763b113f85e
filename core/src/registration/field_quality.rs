//! Whether a video field can be registered at all: real bronchoscopy loses frames to mucus bubbles, blur when the
//! scope moves or touches the wall, the light's automatic gain clipping, and views that show nothing but dark
//! lumen or wall pressed against the lens. Registering such a field would only drag the pose astray, so each
//! field gets a quality score and, when it fails, the reason, for the tracker to lean on the EM sensor instead.

use serde::{Deserialize, Serialize};

/// Why a field is not registered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Refusal {
    /// Too much of the view clipped by the sensor.
    Saturated,
    /// Too much of the view whiter than the mucosa: bubbles, mucus, specular sheen.
    Specular,
    /// The shading has lost its fine detail: motion blur or defocus.
    Blurred,
    /// Too little of the view lit well enough to shade: the scope looks down a long dark lumen, is out of the
    /// tree, or the view is empty.
    TooLittleSurface,
}

impl Refusal {
    pub fn name(self) -> &'static str {
        match self {
            Refusal::Saturated => "saturated",
            Refusal::Specular => "specular",
            Refusal::Blurred => "blurred",
            Refusal::TooLittleSurface => "too_little_surface",
        }
    }
}

/// When a field is refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityLimits {
    pub max_saturated: f64,
    /// Of the view whiter than the mucosa or clipped (a bubble's rim and glint are both).
    pub max_specular: f64,
    /// The least fine-detail contrast (the median absolute difference, in ln E, between the image and itself
    /// smoothed) a sharp field shows.
    pub min_sharpness: f64,
    pub min_weighted: f64,
}

impl Default for QualityLimits {
    /// Set on the phantom's video, where undamaged fields show no clipping and no white, and a sharp field's
    /// detail is 0.025–0.027 against 0.017–0.018 blurred.
    fn default() -> Self {
        Self {
            max_saturated: 0.1,
            max_specular: 0.025,
            min_sharpness: 0.021,
            min_weighted: 0.25,
        }
    }
}

/// The measures behind a field's verdict, each a fraction of the pixels the lens sees (sharpness in ln E).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FieldQuality {
    pub saturated: f64,
    /// Whiter than the mucosa, or clipped.
    pub specular: f64,
    pub sharpness: f64,
    /// The mean reliability weight of the field's pq-space.
    pub weighted: f64,
    /// 0 (useless) to 1: the weighted fraction, reduced by how far any measure is past its limit.
    pub score: f64,
    pub refusal: Option<Refusal>,
}

impl FieldQuality {
    pub(crate) fn judge(
        saturated: f64,
        specular: f64,
        sharpness: f64,
        weighted: f64,
        limits: &QualityLimits,
    ) -> Self {
        let refusal = if saturated > limits.max_saturated {
            Some(Refusal::Saturated)
        } else if specular > limits.max_specular {
            Some(Refusal::Specular)
        } else if weighted < limits.min_weighted {
            Some(Refusal::TooLittleSurface)
        } else if sharpness < limits.min_sharpness {
            Some(Refusal::Blurred)
        } else {
            None
        };
        let within = |value: f64, limit: f64| (1.0 - value / limit).clamp(0.0, 1.0);
        let score = weighted.clamp(0.0, 1.0)
            * within(saturated, limits.max_saturated).sqrt()
            * within(specular, limits.max_specular).sqrt()
            * (sharpness / limits.min_sharpness).min(1.0);
        Self {
            saturated,
            specular,
            sharpness,
            weighted,
            score,
            refusal,
        }
    }
}
