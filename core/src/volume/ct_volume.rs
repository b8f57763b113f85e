use nalgebra::{Matrix3, Matrix4, Vector3};

/// Voxel values: Hounsfield units as `i16` where the source is integral and fits, `f32` otherwise.
#[derive(Debug, Clone, PartialEq)]
pub enum Voxels {
    I16(Vec<i16>),
    F32(Vec<f32>),
}

impl Voxels {
    pub fn len(&self) -> usize {
        match self {
            Self::I16(v) => v.len(),
            Self::F32(v) => v.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn get(&self, index: usize) -> Option<f32> {
        match self {
            Self::I16(v) => v.get(index).map(|&x| f32::from(x)),
            Self::F32(v) => v.get(index).copied(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("dimensions {0:?} hold {1} voxels but {2} values were given")]
    WrongLength([usize; 3], usize, usize),
    #[error("a dimension is zero: {0:?}")]
    EmptyDimension([usize; 3]),
    #[error("voxel spacing must be positive and finite, not {0:?}")]
    BadSpacing([f64; 3]),
    #[error("the direction cosines do not form a rotation (determinant {0:.4})")]
    BadDirection(f64),
    #[error("the origin is not finite: {0:?}")]
    BadOrigin([f64; 3]),
}

/// A CT volume in patient coordinates (DICOM LPS, millimetres).
///
/// Voxel `(i, j, k)` is stored at `i + nx * (j + ny * k)` (i fastest), and its centre lies at
/// `origin + direction * diag(spacing) * (i, j, k)`: the columns of `direction` are the unit vectors of the i, j
/// and k axes in LPS. This is the DICOM and ITK convention; NIfTI's RAS is converted on the way in and out.
#[derive(Debug, Clone, PartialEq)]
pub struct CtVolume {
    dims: [usize; 3],
    spacing: Vector3<f64>,
    origin: Vector3<f64>,
    direction: Matrix3<f64>,
    voxels: Voxels,
}

impl CtVolume {
    /// Checks that the pieces agree: `dims` matches the voxel count, spacing is positive, the direction is a
    /// proper or improper rotation (orthonormal columns to 1e-3; |det| = 1).
    pub fn new(
        dims: [usize; 3],
        spacing: [f64; 3],
        origin: [f64; 3],
        direction: Matrix3<f64>,
        voxels: Voxels,
    ) -> Result<Self, GeometryError> {
        if dims.contains(&0) {
            return Err(GeometryError::EmptyDimension(dims));
        }
        let count = dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d));
        if count != Some(voxels.len()) {
            return Err(GeometryError::WrongLength(
                dims,
                count.unwrap_or(usize::MAX),
                voxels.len(),
            ));
        }
        if !spacing.iter().all(|s| s.is_finite() && *s > 0.0) {
            return Err(GeometryError::BadSpacing(spacing));
        }
        if !origin.iter().all(|o| o.is_finite()) {
            return Err(GeometryError::BadOrigin(origin));
        }
        let gram = direction.transpose() * direction;
        let det = direction.determinant();
        if !det.is_finite() || (gram - Matrix3::identity()).abs().max() > 1e-3 {
            return Err(GeometryError::BadDirection(det));
        }
        Ok(Self {
            dims,
            spacing: Vector3::from(spacing),
            origin: Vector3::from(origin),
            direction,
            voxels,
        })
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    pub fn spacing(&self) -> [f64; 3] {
        self.spacing.into()
    }
    pub fn origin(&self) -> [f64; 3] {
        self.origin.into()
    }
    /// Columns are the i, j, k axes in LPS.
    pub fn direction(&self) -> Matrix3<f64> {
        self.direction
    }
    pub fn voxels(&self) -> &Voxels {
        &self.voxels
    }
    pub fn into_voxels(self) -> Voxels {
        self.voxels
    }

    pub fn voxel_count(&self) -> usize {
        self.voxels.len()
    }

    pub fn index(&self, i: usize, j: usize, k: usize) -> Option<usize> {
        let [nx, ny, nz] = self.dims;
        (i < nx && j < ny && k < nz).then(|| i + nx * (j + ny * k))
    }

    /// The value at voxel `(i, j, k)`, or `None` outside the volume.
    pub fn value(&self, i: usize, j: usize, k: usize) -> Option<f32> {
        self.index(i, j, k).and_then(|n| self.voxels.get(n))
    }

    /// 4×4 homogeneous matrix from continuous voxel index to LPS millimetres.
    pub fn voxel_to_world_matrix(&self) -> Matrix4<f64> {
        let linear = self.direction * Matrix3::from_diagonal(&self.spacing);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&linear);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.origin);
        m
    }

    pub fn voxel_to_world(&self, ijk: Vector3<f64>) -> Vector3<f64> {
        self.origin + self.direction * self.spacing.component_mul(&ijk)
    }

    pub fn world_to_voxel(&self, lps: Vector3<f64>) -> Vector3<f64> {
        // The direction is orthonormal (checked in `new`), so its inverse is its transpose.
        (self.direction.transpose() * (lps - self.origin)).component_div(&self.spacing)
    }

    /// Smallest and largest value, ignoring NaN.
    pub fn value_range(&self) -> (f32, f32) {
        match &self.voxels {
            Voxels::I16(v) => {
                let (lo, hi) = v
                    .iter()
                    .fold((i16::MAX, i16::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
                (f32::from(lo), f32::from(hi))
            }
            Voxels::F32(v) => v
                .iter()
                .filter(|x| !x.is_nan())
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
                    (lo.min(x), hi.max(x))
                }),
        }
    }

    /// Largest distance between where two volumes put the same voxel corners, in mm: the measure that a
    /// reader/writer round trip must keep within 1e-4 mm.
    pub fn geometry_difference(&self, other: &CtVolume) -> f64 {
        let [nx, ny, nz] = self.dims.map(|d| (d - 1) as f64);
        let corners = [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(nx, 0.0, 0.0),
            Vector3::new(0.0, ny, 0.0),
            Vector3::new(0.0, 0.0, nz),
            Vector3::new(nx, ny, nz),
        ];
        corners
            .iter()
            .map(|c| (self.voxel_to_world(*c) - other.voxel_to_world(*c)).norm())
            .fold(0.0, f64::max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn oblique() -> Matrix3<f64> {
        let a = 0.3f64;
        Matrix3::new(a.cos(), -a.sin(), 0.0, a.sin(), a.cos(), 0.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn voxel_and_world_coordinates_invert_each_other() {
        let v = CtVolume::new(
            [4, 3, 2],
            [0.7, 0.8, 2.5],
            [-120.0, 33.5, 1002.25],
            oblique(),
            Voxels::I16(vec![0; 24]),
        )
        .unwrap();
        let p = Vector3::new(1.5, 2.0, 0.25);
        let w = v.voxel_to_world(p);
        assert!((v.world_to_voxel(w) - p).norm() < 1e-12);
        let h = v.voxel_to_world_matrix() * nalgebra::Vector4::new(p.x, p.y, p.z, 1.0);
        assert!((h.xyz() - w).norm() < 1e-12);
        // Moving one voxel along k moves 2.5 mm along the third column of the direction.
        let step =
            v.voxel_to_world(Vector3::new(0.0, 0.0, 1.0)) - v.voxel_to_world(Vector3::zeros());
        assert!((step.norm() - 2.5).abs() < 1e-12);
        assert_eq!(v.index(3, 2, 1), Some(23));
        assert_eq!(v.index(4, 0, 0), None);
    }

    #[test]
    fn inconsistent_geometry_is_refused() {
        let eye = Matrix3::identity();
        assert!(matches!(
            CtVolume::new([2, 2, 2], [1.0; 3], [0.0; 3], eye, Voxels::I16(vec![0; 7])),
            Err(GeometryError::WrongLength(..))
        ));
        assert!(matches!(
            CtVolume::new(
                [2, 2, 2],
                [1.0, 0.0, 1.0],
                [0.0; 3],
                eye,
                Voxels::I16(vec![0; 8])
            ),
            Err(GeometryError::BadSpacing(..))
        ));
        assert!(matches!(
            CtVolume::new(
                [2, 2, 2],
                [1.0; 3],
                [0.0; 3],
                eye * 2.0,
                Voxels::I16(vec![0; 8])
            ),
            Err(GeometryError::BadDirection(..))
        ));
        assert!(matches!(
            CtVolume::new([0, 2, 2], [1.0; 3], [0.0; 3], eye, Voxels::I16(vec![])),
            Err(GeometryError::EmptyDimension(..))
        ));
    }

    #[test]
    fn value_range_ignores_nan() {
        let v = CtVolume::new(
            [3, 1, 1],
            [1.0; 3],
            [0.0; 3],
            Matrix3::identity(),
            Voxels::F32(vec![-1000.0, f32::NAN, 40.0]),
        )
        .unwrap();
        assert_eq!(v.value_range(), (-1000.0, 40.0));
    }
}
