use nalgebra::{Isometry3, Point2, Vector2};

/// How the lens bends rays. Coefficients are OpenCV's, applied to normalised image coordinates (x/z, y/z).
#[derive(Debug, Clone, PartialEq)]
pub enum LensModel {
    /// Radial-tangential (Brown–Conrady): k1, k2, p1, p2, k3 and, for the rational model, k4, k5, k6.
    RadialTangential { k: [f64; 6], p: [f64; 2] },
    /// Kannala–Brandt equidistant fisheye (OpenCV `cv::fisheye`): θ_d = θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸).
    Fisheye { k: [f64; 4] },
}

impl LensModel {
    pub fn name(&self) -> &'static str {
        match self {
            Self::RadialTangential { .. } => "pinhole_radial_tangential",
            Self::Fisheye { .. } => "fisheye",
        }
    }

    /// The coefficients in OpenCV's order.
    pub fn coefficients(&self) -> Vec<f64> {
        match self {
            Self::RadialTangential { k, p } => {
                let mut c = vec![k[0], k[1], p[0], p[1], k[2]];
                if k[3] != 0.0 || k[4] != 0.0 || k[5] != 0.0 {
                    c.extend([k[3], k[4], k[5]]);
                }
                c
            }
            Self::Fisheye { k } => k.to_vec(),
        }
    }

    /// Ideal normalised coordinates → distorted normalised coordinates.
    pub fn distort(&self, ideal: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (ideal.x, ideal.y);
        match self {
            Self::RadialTangential { k, p } => {
                let r2 = x * x + y * y;
                let radial = (1.0 + k[0] * r2 + k[1] * r2 * r2 + k[2] * r2 * r2 * r2)
                    / (1.0 + k[3] * r2 + k[4] * r2 * r2 + k[5] * r2 * r2 * r2);
                Vector2::new(
                    x * radial + 2.0 * p[0] * x * y + p[1] * (r2 + 2.0 * x * x),
                    y * radial + p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * x * y,
                )
            }
            Self::Fisheye { k } => {
                let r = (x * x + y * y).sqrt();
                if r < 1e-12 {
                    return ideal;
                }
                let theta = r.atan();
                let t2 = theta * theta;
                let theta_d = theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))));
                ideal * (theta_d / r)
            }
        }
    }

    /// Distorted normalised coordinates → ideal ones, by Newton iteration on `distort` (numerical Jacobian);
    /// `None` where it does not converge (outside the lens's valid field).
    pub fn undistort(&self, distorted: Vector2<f64>) -> Option<Vector2<f64>> {
        let mut u = distorted;
        for _ in 0..50 {
            let f = self.distort(u) - distorted;
            if f.norm() < 1e-12 {
                return Some(u);
            }
            let h = 1e-7;
            let jx = (self.distort(u + Vector2::new(h, 0.0)) - self.distort(u)) / h;
            let jy = (self.distort(u + Vector2::new(0.0, h)) - self.distort(u)) / h;
            let j = nalgebra::Matrix2::from_columns(&[jx, jy]);
            let step = j.try_inverse()? * f;
            u -= step;
            if !u.x.is_finite() || !u.y.is_finite() {
                return None;
            }
        }
        ((self.distort(u) - distorted).norm() < 1e-9).then_some(u)
    }
}

/// A calibrated camera: OpenCV intrinsics, lens model, image size, and optionally the rigid transform from the
/// EM sensor's frame to the camera's (OpenCV camera frame: x right, y down, z along the view).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraCalibration {
    pub image_size: [u32; 2],
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub skew: f64,
    pub lens: LensModel,
    pub sensor_to_camera: Option<Isometry3<f64>>,
}

impl CameraCalibration {
    /// A camera without lens distortion, skew or EM sensor: focal lengths and principal point in pixels.
    pub fn pinhole(image_size: [u32; 2], [fx, fy]: [f64; 2], [cx, cy]: [f64; 2]) -> Self {
        Self {
            image_size,
            fx,
            fy,
            cx,
            cy,
            skew: 0.0,
            lens: LensModel::RadialTangential {
                k: [0.0; 6],
                p: [0.0; 2],
            },
            sensor_to_camera: None,
        }
    }

    /// Pixel of a point given in camera coordinates, or `None` behind the camera.
    pub fn project(&self, point: nalgebra::Point3<f64>) -> Option<Point2<f64>> {
        if point.z <= 0.0 {
            return None;
        }
        let d = self
            .lens
            .distort(Vector2::new(point.x / point.z, point.y / point.z));
        Some(Point2::new(
            self.fx * d.x + self.skew * d.y + self.cx,
            self.fy * d.y + self.cy,
        ))
    }

    /// Ideal (undistorted) normalised coordinates of a pixel.
    pub fn normalise(&self, pixel: Point2<f64>) -> Option<Vector2<f64>> {
        let y = (pixel.y - self.cy) / self.fy;
        let x = (pixel.x - self.cx - self.skew * y) / self.fx;
        self.lens.undistort(Vector2::new(x, y))
    }

    /// Horizontal field of view in degrees, through the lens model, at the image's left and right edges.
    pub fn horizontal_fov_degrees(&self) -> Option<f64> {
        let left = self.normalise(Point2::new(0.0, self.cy))?;
        let right = self.normalise(Point2::new(f64::from(self.image_size[0]), self.cy))?;
        Some((left.x.abs().atan() + right.x.abs().atan()).to_degrees())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undistortion_inverts_distortion() {
        let lenses = [
            LensModel::RadialTangential {
                k: [-0.117, 0.104, -1.54, 0.0, 0.0, 0.0],
                p: [0.023, 0.0028],
            },
            LensModel::RadialTangential {
                k: [-0.3, 0.1, 0.0, 0.01, 0.0, 0.0],
                p: [0.0, 0.0],
            },
            LensModel::Fisheye {
                k: [-0.02, 0.01, -0.003, 0.0005],
            },
        ];
        for lens in lenses {
            for (x, y) in [(0.0, 0.0), (0.1, -0.2), (-0.35, 0.25), (0.3, 0.3)] {
                let ideal = Vector2::new(x, y);
                let back = lens.undistort(lens.distort(ideal)).unwrap();
                assert!((back - ideal).norm() < 1e-9, "{lens:?} at {ideal}: {back}");
            }
        }
    }

    #[test]
    fn a_120_degree_fisheye_sees_its_field() {
        // An equidistant lens (k = 0) maps θ linearly to radius: 60° to either side fills 720 pixels.
        let f = 360.0 / 60f64.to_radians();
        let camera = CameraCalibration {
            image_size: [720, 576],
            fx: f,
            fy: f,
            cx: 360.0,
            cy: 288.0,
            skew: 0.0,
            lens: LensModel::Fisheye { k: [0.0; 4] },
            sensor_to_camera: None,
        };
        assert!((camera.horizontal_fov_degrees().unwrap() - 120.0).abs() < 1e-6);
        let edge = camera
            .project(nalgebra::Point3::new(60f64.to_radians().tan(), 0.0, 1.0))
            .unwrap();
        assert!((edge.x - 720.0).abs() < 1e-6);
    }
}
