//! How a recording's EM tracker frame is put onto its CT, and the report of it: from fiducials (paired points),
//! or without them by the tip's tracked path against the airway's centre lines from a rough placement. The CLI
//! and the server's jobs choose the way here, so that both refuse the same inputs with the same reasons.

use nalgebra::{Isometry3, Point3};
use serde::{Deserialize, Serialize};

use super::{FiducialRegistration, ShapeModelFile};
use crate::em::TrackingLog;
use crate::registration::{
    register_tracked_path, target_error_rms, IcpOptions, PairedPointsError, PathRegistrationError,
};

/// How the EM tracker's frame was put onto the CT.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EmToCtReport {
    /// `fiducials` (paired points) or `centre_lines` (the tracked path against the airway).
    pub method: String,
    /// The fit's own residual, mm.
    pub residual_rms_mm: f64,
    /// Against the true transform, where it is known (the phantom): at the airway's points, mm.
    pub tre_rms_mm: Option<f64>,
}

/// The way a recording's EM is registered to its CT.
#[derive(Debug, Clone, Copy)]
pub enum EmToCt<'a> {
    /// Paired points, fiducial by fiducial.
    Fiducials(&'a FiducialRegistration),
    /// The tip's path against the centre lines, from a field generator → CT placement good to a few centimetres
    /// and degrees; fiducials beside it (the phantom's) only measure the fit.
    CentreLines {
        start: &'a Isometry3<f64>,
        fiducials: Option<&'a FiducialRegistration>,
    },
}

impl<'a> EmToCt<'a> {
    /// The way the inputs give: the centre lines where a placement is given (fiducials then only measure the
    /// fit), the fiducials otherwise; neither is [`EmToCtError::NoWay`].
    pub fn choose(
        centre_lines_from: Option<&'a Isometry3<f64>>,
        fiducials: Option<&'a FiducialRegistration>,
    ) -> Result<Self, EmToCtError> {
        match (centre_lines_from, fiducials) {
            (Some(start), fiducials) => Ok(Self::CentreLines { start, fiducials }),
            (None, Some(f)) => Ok(Self::Fiducials(f)),
            (None, None) => Err(EmToCtError::NoWay),
        }
    }
}

/// The tip whose tracked path a centre-line registration follows.
#[derive(Debug, Clone, Copy)]
pub struct TrackedTip<'a> {
    pub log: &'a TrackingLog,
    pub tip: &'a str,
    /// The 6-DoF reference sensor on the chest, where there is one: the path is taken relative to it.
    pub reference: Option<&'a str>,
    /// Samples whose reported error is above this, mm, are left out of the path.
    pub max_error_mm: f64,
}

/// Why EM could not be put onto the CT.
#[derive(Debug, thiserror::Error)]
pub enum EmToCtError {
    #[error("no fiducials and no field generator → CT placement for the centre lines: EM cannot be put onto the CT")]
    NoWay,
    #[error("the registration from the fiducials: {0}")]
    Fiducials(#[source] PairedPointsError),
    #[error("the registration by the centre lines: {0}")]
    CentreLines(#[source] PathRegistrationError),
}

/// Registers `path`'s EM frame to `model`'s CT the given way, with its report: the fit's residual and, where
/// fiducials hold the true transform (the phantom), the error at the model's points (the airway, where the
/// error matters).
pub fn register_em_to_ct(
    way: EmToCt<'_>,
    path: TrackedTip<'_>,
    model: &ShapeModelFile,
) -> Result<(Isometry3<f64>, EmToCtReport), EmToCtError> {
    let targets: Vec<Point3<f64>> = model.mean_points();
    let tre = |fit: &Isometry3<f64>, truth: Option<Isometry3<f64>>| {
        truth.map(|t| target_error_rms(fit, &t, &targets))
    };
    match way {
        EmToCt::Fiducials(fiducials) => {
            let fit = fiducials.register().map_err(EmToCtError::Fiducials)?;
            let tre_rms_mm = tre(&fit.from_to, fiducials.true_fg_to_ct());
            Ok((
                fit.from_to,
                EmToCtReport {
                    method: "fiducials".into(),
                    residual_rms_mm: fit.fre_rms_mm,
                    tre_rms_mm,
                },
            ))
        }
        EmToCt::CentreLines { start, fiducials } => {
            let fit = register_tracked_path(
                path.log,
                path.tip,
                path.reference,
                model,
                start,
                path.max_error_mm,
                &IcpOptions::default(),
            )
            .map_err(EmToCtError::CentreLines)?;
            let tre_rms_mm = tre(&fit.fg_to_ct, fiducials.and_then(|f| f.true_fg_to_ct()));
            Ok((
                fit.fg_to_ct,
                EmToCtReport {
                    method: "centre_lines".into(),
                    residual_rms_mm: fit.residual_rms_mm,
                    tre_rms_mm,
                },
            ))
        }
    }
}
