//! Rigid registration of paired points (Umeyama 1991, without scale): the rotation and translation that carry one
//! set of points onto its partners with the least sum of squared distances, and how well they fit.
//!
//! FRE is the fit's own residual at the fiducials; TRE, the error at points that took no part in the fit, needs
//! the true transform and is what a navigator cares about (Fitzpatrick, West & Maurer 1998: a small FRE does not
//! promise a small TRE away from the fiducials).

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PairedPointsError {
    #[error("{from} points to register against {to}: the sets must pair up")]
    Unpaired { from: usize, to: usize },
    #[error("{0} points: a rigid registration needs at least three")]
    TooFew(usize),
    #[error("the points lie on a line (or on one point): the rotation about that line is not determined")]
    Collinear,
}

/// The transform from the `from` frame to the `to` frame and its residuals.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedPointRegistration {
    pub from_to: Isometry3<f64>,
    /// Root mean square of the residual distances at the fiducials, mm.
    pub fre_rms_mm: f64,
    /// Each fiducial's residual distance, mm, in the order given.
    pub residuals_mm: Vec<f64>,
}

/// Registers `from[i]` onto `to[i]`.
pub fn register(
    from: &[Point3<f64>],
    to: &[Point3<f64>],
) -> Result<PairedPointRegistration, PairedPointsError> {
    if from.len() != to.len() {
        return Err(PairedPointsError::Unpaired {
            from: from.len(),
            to: to.len(),
        });
    }
    let n = from.len();
    if n < 3 {
        return Err(PairedPointsError::TooFew(n));
    }
    let mean = |p: &[Point3<f64>]| p.iter().map(|x| x.coords).sum::<Vector3<f64>>() / n as f64;
    let (mf, mt) = (mean(from), mean(to));
    let covariance = from.iter().zip(to).fold(Matrix3::zeros(), |acc, (f, t)| {
        acc + (t.coords - mt) * (f.coords - mf).transpose()
    }) / n as f64;
    let svd = covariance.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(PairedPointsError::Collinear);
    };
    let mut singular = svd.singular_values.as_slice().to_vec();
    singular.sort_by(|a, b| b.total_cmp(a));
    // Two directions of spread are needed; the third may vanish (coplanar points are fine).
    if singular[1] <= 1e-12 * singular[0].max(1e-300) {
        return Err(PairedPointsError::Collinear);
    }
    // A reflection is never a rigid motion: flip the axis of least spread if the fit wants one.
    let mut s = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        let least = (0..3)
            .min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))
            .unwrap_or(2);
        s[(least, least)] = -1.0;
    }
    let rotation = u * s * v_t;
    let translation = mt - rotation * mf;
    let from_to = Isometry3::from_parts(
        Translation3::from(translation),
        UnitQuaternion::from_matrix(&rotation),
    );
    let residuals_mm: Vec<f64> = from
        .iter()
        .zip(to)
        .map(|(f, t)| (from_to * f - t).norm())
        .collect();
    let fre_rms_mm = (residuals_mm.iter().map(|r| r * r).sum::<f64>() / n as f64).sqrt();
    Ok(PairedPointRegistration {
        from_to,
        fre_rms_mm,
        residuals_mm,
    })
}

/// The target registration error: the root mean square distance, at each of `targets` (points in the `to`
/// frame, e.g. the airway in the CT), between the target and where `estimate` carries the point that `truth`
/// carries onto it, mm.
pub fn target_error_rms(
    estimate: &Isometry3<f64>,
    truth: &Isometry3<f64>,
    targets: &[Point3<f64>],
) -> f64 {
    if targets.is_empty() {
        return 0.0;
    }
    let back = truth.inverse();
    let sum: f64 = targets
        .iter()
        .map(|t| (estimate * (back * t) - t).norm_squared())
        .sum();
    (sum / targets.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn truth() -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(-12.0, 180.0, -95.0),
            UnitQuaternion::from_euler_angles(1.4, -0.3, 0.7),
        )
    }

    #[test]
    fn exact_pairs_give_the_transform_back_and_no_residual() {
        let from = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(100.0, 0.0, 0.0),
            Point3::new(0.0, 80.0, 10.0),
            Point3::new(30.0, -20.0, 60.0),
        ];
        let to: Vec<_> = from.iter().map(|p| truth() * p).collect();
        let fit = register(&from, &to).unwrap();
        assert!(fit.fre_rms_mm < 1e-9, "{}", fit.fre_rms_mm);
        let probe = Point3::new(-50.0, 40.0, 200.0);
        assert!((fit.from_to * probe - truth() * probe).norm() < 1e-9);
        // Three coplanar points are enough; a reflected pairing still gives a rotation.
        let fit = register(&from[..3], &to[..3]).unwrap();
        assert!(
            fit.from_to
                .rotation
                .to_rotation_matrix()
                .matrix()
                .determinant()
                > 0.0
        );
        assert!(fit.fre_rms_mm < 1e-9);
    }

    #[test]
    fn noisy_fiducials_leave_a_residual_and_a_small_target_error() {
        // Six fiducials on a chest-sized spread with 0.4 mm of localisation noise per axis, as the phantom's.
        let fiducials = [
            Point3::new(0.0, -60.0, 60.0),
            Point3::new(0.0, -75.0, -120.0),
            Point3::new(-110.0, -40.0, -110.0),
            Point3::new(110.0, -40.0, -110.0),
            Point3::new(-140.0, 10.0, 20.0),
            Point3::new(140.0, 10.0, 20.0),
        ];
        let mut state = 17u64;
        let mut noise = || {
            // Sums of uniforms: near enough Gaussian for a residual check, with a standard deviation of 0.4.
            let mut s = 0.0;
            for _ in 0..12 {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                s += (state >> 11) as f64 / (1u64 << 53) as f64;
            }
            0.4 * (s - 6.0)
        };
        let ct_to_fg = truth().inverse();
        let measured: Vec<Point3<f64>> = fiducials
            .iter()
            .map(|p| ct_to_fg * p + Vector3::new(noise(), noise(), noise()))
            .collect();
        let fit = register(&measured, &fiducials).unwrap();
        assert!(
            fit.fre_rms_mm > 0.1 && fit.fre_rms_mm < 1.2,
            "FRE {}",
            fit.fre_rms_mm
        );
        // Targets in the airway, among the fiducials.
        let targets = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(-30.0, 10.0, -40.0),
            Point3::new(35.0, 5.0, -50.0),
        ];
        let tre = target_error_rms(&fit.from_to, &truth(), &targets);
        assert!(tre < 1.0, "TRE {tre}");
    }

    #[test]
    fn too_few_unpaired_and_collinear_points_are_refused() {
        let p = |x: f64| Point3::new(x, 2.0 * x, -x);
        assert_eq!(
            register(&[p(0.0), p(1.0)], &[p(0.0), p(1.0)]),
            Err(PairedPointsError::TooFew(2))
        );
        assert_eq!(
            register(&[p(0.0), p(1.0), p(2.0)], &[p(0.0), p(1.0)]),
            Err(PairedPointsError::Unpaired { from: 3, to: 2 })
        );
        assert_eq!(
            register(&[p(0.0), p(1.0), p(2.0)], &[p(0.0), p(1.0), p(2.0)]),
            Err(PairedPointsError::Collinear)
        );
    }
}
