//! `calibration/registration.json`: fiducials located in the CT and touched with the EM pointer in the field
//! generator's frame, for the paired-point registration of the one onto the other; the phantom adds the true
//! transform it was made with.

use nalgebra::{Isometry3, Matrix4, Point3};
use serde::{Deserialize, Serialize};

use super::VersionedJson;
use crate::registration::{self, PairedPointRegistration, PairedPointsError};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fiducial {
    pub name: String,
    /// In the CT, LPS mm.
    pub ct: [f64; 3],
    /// As the tracker measured it, in the field generator's frame, mm.
    pub fg: [f64; 3],
}

/// A 4 × 4 matrix (row by row) as a rigid transform; `None` unless it is one (to 1e-6).
pub fn rigid_transform(rows: &[[f64; 4]; 4]) -> Option<Isometry3<f64>> {
    let m = Matrix4::from_fn(|r, c| rows[r][c]);
    let rotation = m.fixed_view::<3, 3>(0, 0).into_owned();
    let rigid = (rotation.transpose() * rotation - nalgebra::Matrix3::identity()).norm() < 1e-6
        && rotation.determinant() > 0.0
        && (m.row(3) - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0)).norm() < 1e-9;
    rigid.then(|| {
        Isometry3::from_parts(
            nalgebra::Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
            nalgebra::UnitQuaternion::from_matrix(&rotation),
        )
    })
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FiducialRegistration {
    /// The true field generator → CT transform (4 × 4, row by row), where it is known (the phantom).
    pub fg_to_ct: Option<[[f64; 4]; 4]>,
    pub fiducial_localisation_rms_mm: Option<f64>,
    pub fiducials: Vec<Fiducial>,
}

impl VersionedJson for FiducialRegistration {
    const FORMAT: &'static str = "carina-fiducial-registration";
    const VERSION: u32 = 1;
}

impl FiducialRegistration {
    /// Reads and checks the file at `path`.
    pub fn read(path: &std::path::Path) -> Result<Self, crate::FormatError> {
        let file = path.display().to_string();
        let bytes = std::fs::read(path).map_err(|e| crate::FormatError::io(&file, e))?;
        Self::from_json(&file, &bytes)
    }

    /// The true transform, if the file has one and it is rigid (to 1e-6).
    pub fn true_fg_to_ct(&self) -> Option<Isometry3<f64>> {
        rigid_transform(&self.fg_to_ct?)
    }

    /// The field generator → CT transform fitted to the fiducials.
    pub fn register(&self) -> Result<PairedPointRegistration, PairedPointsError> {
        let fg: Vec<Point3<f64>> = self.fiducials.iter().map(|f| f.fg.into()).collect();
        let ct: Vec<Point3<f64>> = self.fiducials.iter().map(|f| f.ct.into()).collect();
        registration::register(&fg, &ct)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_registration_file_round_trips_and_refuses_another_format() {
        let file = FiducialRegistration {
            fg_to_ct: Some([
                [0.0, -1.0, 0.0, 10.0],
                [1.0, 0.0, 0.0, 180.0],
                [0.0, 0.0, 1.0, -90.0],
                [0.0, 0.0, 0.0, 1.0],
            ]),
            fiducial_localisation_rms_mm: Some(0.69),
            fiducials: vec![Fiducial {
                name: "xiphoid".into(),
                ct: [0.0, -75.0, -120.0],
                fg: [1.0, 2.0, 3.0],
            }],
        };
        let back = FiducialRegistration::from_json("registration.json", &file.to_json()).unwrap();
        assert_eq!(back, file);
        let truth = back.true_fg_to_ct().unwrap();
        assert!((truth * Point3::origin() - Point3::new(10.0, 180.0, -90.0)).norm() < 1e-12);
        let other = br#"{"format": "carina-shape-model", "version": 1, "fiducials": []}"#;
        assert!(FiducialRegistration::from_json("registration.json", other).is_err());
    }
}
