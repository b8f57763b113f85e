//! A binary volume on a CT volume's grid (an airway mask, a lumen), and the grid geometry on its own so that
//! stages that only need positions do not carry voxels around.

use nalgebra::{Matrix3, Vector3};

use super::{CtVolume, Voxels};

/// Where a volume's voxels lie: the geometry part of [`CtVolume`], same conventions (i fastest, centres at
/// `origin + direction · diag(spacing) · ijk`, LPS millimetres).
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelGrid {
    pub dims: [usize; 3],
    pub spacing: Vector3<f64>,
    pub origin: Vector3<f64>,
    pub direction: Matrix3<f64>,
}

impl VoxelGrid {
    pub fn of(volume: &CtVolume) -> Self {
        Self {
            dims: volume.dims(),
            spacing: volume.spacing().into(),
            origin: volume.origin().into(),
            direction: volume.direction(),
        }
    }

    pub fn len(&self) -> usize {
        self.dims.iter().product()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    pub fn index(&self, ijk: [usize; 3]) -> usize {
        ijk[0] + self.dims[0] * (ijk[1] + self.dims[1] * ijk[2])
    }

    pub fn coords(&self, n: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [n % nx, (n / nx) % ny, n / (nx * ny)]
    }

    pub fn voxel_to_world(&self, ijk: Vector3<f64>) -> Vector3<f64> {
        self.origin + self.direction * self.spacing.component_mul(&ijk)
    }

    pub fn world_to_voxel(&self, lps: Vector3<f64>) -> Vector3<f64> {
        (self.direction.transpose() * (lps - self.origin)).component_div(&self.spacing)
    }

    /// World position of voxel number `n`'s centre.
    pub fn position(&self, n: usize) -> Vector3<f64> {
        let [i, j, k] = self.coords(n);
        self.voxel_to_world(Vector3::new(i as f64, j as f64, k as f64))
    }

    pub fn voxel_volume_mm3(&self) -> f64 {
        self.spacing.product()
    }

    /// Index offsets and lengths (mm) of the 6 face neighbours, in the order −i, +i, −j, +j, −k, +k.
    pub fn face_steps(&self) -> [(isize, f64); 6] {
        let [nx, ny, _] = self.dims;
        let (sx, sy) = (nx as isize, (nx * ny) as isize);
        [
            (-1, self.spacing.x),
            (1, self.spacing.x),
            (-sx, self.spacing.y),
            (sx, self.spacing.y),
            (-sy, self.spacing.z),
            (sy, self.spacing.z),
        ]
    }

    /// Is the voxel on the outermost layer of the grid (where a neighbour step could leave it)?
    pub fn on_border(&self, ijk: [usize; 3]) -> bool {
        (0..3).any(|a| ijk[a] == 0 || ijk[a] + 1 >= self.dims[a])
    }

    /// Which voxel axis runs closest to the patient's head–foot axis, and whether increasing index goes
    /// towards the head.
    pub fn axial_axis(&self) -> (usize, bool) {
        let axis = (0..3)
            .max_by(|&a, &b| {
                self.direction[(2, a)]
                    .abs()
                    .total_cmp(&self.direction[(2, b)].abs())
            })
            .unwrap_or(2);
        (axis, self.direction[(2, axis)] > 0.0)
    }

    /// The two voxel axes across `axis`, in order: those of a slice along it.
    pub fn in_plane_axes(axis: usize) -> (usize, usize) {
        match axis {
            0 => (1, 2),
            1 => (0, 2),
            _ => (0, 1),
        }
    }

    /// A CT volume with this geometry.
    pub fn volume(&self, voxels: Voxels) -> CtVolume {
        CtVolume::new(
            self.dims,
            self.spacing.into(),
            self.origin.into(),
            self.direction,
            voxels,
        )
        .expect("a grid taken from a valid volume is valid")
    }
}

/// A binary volume: `true` inside.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelMask {
    pub grid: VoxelGrid,
    pub inside: Vec<bool>,
}

impl VoxelMask {
    pub fn empty(grid: VoxelGrid) -> Self {
        let inside = vec![false; grid.len()];
        Self { grid, inside }
    }

    /// Voxels whose value is above `level` (a label map: level 0.5 takes every non-zero label).
    pub fn from_volume(volume: &CtVolume, level: f32) -> Self {
        let grid = VoxelGrid::of(volume);
        let inside = match volume.voxels() {
            Voxels::I16(v) => v.iter().map(|&x| f32::from(x) > level).collect(),
            Voxels::F32(v) => v.iter().map(|&x| x > level).collect(),
        };
        Self { grid, inside }
    }

    pub fn count(&self) -> usize {
        self.inside.iter().map(|&b| usize::from(b)).sum()
    }

    pub fn volume_ml(&self) -> f64 {
        self.count() as f64 * self.grid.voxel_volume_mm3() / 1000.0
    }

    /// As a label volume (1 inside, 0 outside) for the volume writers.
    pub fn to_volume(&self) -> CtVolume {
        self.grid.volume(Voxels::I16(
            self.inside.iter().map(|&b| i16::from(b)).collect(),
        ))
    }

    /// Dice overlap 2|A∩B| / (|A|+|B|); 1 when both are empty.
    pub fn dice(&self, other: &VoxelMask) -> f64 {
        let (mut both, mut a, mut b) = (0usize, 0usize, 0usize);
        for (&x, &y) in self.inside.iter().zip(&other.inside) {
            both += usize::from(x && y);
            a += usize::from(x);
            b += usize::from(y);
        }
        if a + b == 0 {
            1.0
        } else {
            2.0 * both as f64 / (a + b) as f64
        }
    }

    /// The smallest box `[lo, hi]` (inclusive voxel indices) holding every inside voxel.
    pub fn bounding_box(&self) -> Option<([usize; 3], [usize; 3])> {
        let [nx, ny, _] = self.grid.dims;
        let mut lo = [usize::MAX; 3];
        let mut hi = [0usize; 3];
        let mut any = false;
        for (row, voxels) in self.inside.chunks_exact(nx.max(1)).enumerate() {
            if !super::mask_runs::any_inside(voxels) {
                continue;
            }
            let first = voxels.iter().position(|&b| b).unwrap_or(0);
            let last = voxels.iter().rposition(|&b| b).unwrap_or(0);
            let (j, k) = (row % ny, row / ny);
            lo = [lo[0].min(first), lo[1].min(j), lo[2].min(k)];
            hi = [hi[0].max(last), hi[1].max(j), hi[2].max(k)];
            any = true;
        }
        any.then_some((lo, hi))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indices_coordinates_and_dice() {
        let grid = VoxelGrid {
            dims: [4, 3, 2],
            spacing: Vector3::new(0.5, 1.0, 2.0),
            origin: Vector3::new(10.0, 0.0, -5.0),
            direction: Matrix3::identity(),
        };
        assert_eq!(grid.coords(grid.index([3, 2, 1])), [3, 2, 1]);
        assert_eq!(
            grid.position(grid.index([2, 1, 1])),
            Vector3::new(11.0, 1.0, -3.0)
        );
        let mut a = VoxelMask::empty(grid.clone());
        let mut b = VoxelMask::empty(grid);
        a.inside[0] = true;
        a.inside[1] = true;
        b.inside[1] = true;
        assert!((a.dice(&b) - 2.0 / 3.0).abs() < 1e-12);
        assert!((a.volume_ml() - 2.0 * 1.0 / 1000.0).abs() < 1e-12);
        assert_eq!(a.bounding_box(), Some(([0, 0, 0], [1, 0, 0])));
    }
}
