//! One CT phase of the phantom: the deformed airway rasterised at 1 mm with partial-volume edges (each voxel
//! takes the fraction of it inside each solid, from the signed distance), air near −1000 HU, the airway wall and
//! the arteries as soft tissue, lung parenchyma around them, the mediastinum around the trachea, and noise.

use nalgebra::{Matrix3, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::airway_geometry::AirwayGeometry;
use crate::par_chunks;
use crate::progress::{Progress, Stopped};
use crate::volume::{CtVolume, VoxelGrid, VoxelMask, Voxels};

pub const AIR_HU: f64 = -1000.0;
pub const WALL_HU: f64 = 30.0;
pub const VESSEL_HU: f64 = 40.0;
pub const PARENCHYMA_HU: f64 = -860.0;
pub const MEDIASTINUM_HU: f64 = 35.0;

#[derive(Debug, Clone, Copy)]
pub struct CtGrid {
    pub origin: Point3<f64>,
    pub dims: [usize; 3],
    pub spacing: f64,
}

/// The fraction of a voxel of size `h` inside a surface at signed distance `d` (negative inside).
fn coverage(d: f64, h: f64) -> f64 {
    (0.5 - d / h).clamp(0.0, 1.0)
}

/// Soft tissue around the trachea and main bronchi, lung elsewhere.
fn background(x: &Point3<f64>) -> f64 {
    let medial = (x.x.abs() - 18.0).max(-x.z - 15.0);
    let t = (0.5 - medial / 4.0).clamp(0.0, 1.0);
    PARENCHYMA_HU + t * (MEDIASTINUM_HU - PARENCHYMA_HU)
}

pub fn rasterise(geometry: &AirwayGeometry, grid: &CtGrid, noise_hu: f64, seed: u64) -> CtVolume {
    match rasterise_stopping(geometry, grid, noise_hu, seed, &Progress::none()) {
        Ok(ct) => ct,
        Err(Stopped) => unreachable!("a silent progress handle never stops"),
    }
}

/// [`rasterise`], checking for a stop before each slice.
pub fn rasterise_stopping(
    geometry: &AirwayGeometry,
    grid: &CtGrid,
    noise_hu: f64,
    seed: u64,
    progress: &Progress<'_>,
) -> Result<CtVolume, Stopped> {
    let [nx, ny, nz] = grid.dims;
    let plane = nx * ny;
    let mut voxels = vec![0i16; plane * nz];
    let stopped = par_chunks::fill_chunks(&mut voxels, plane, 1, |first, chunk| {
        for (local_k, slab) in chunk.chunks_mut(plane).enumerate() {
            progress.check()?;
            let k = first / plane + local_k;
            // One generator per slice: the same bytes whatever the number of threads.
            let mut rng =
                ChaCha8Rng::seed_from_u64(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let noise = Normal::new(0.0, noise_hu.max(1e-9)).expect("positive sigma");
            for j in 0..ny {
                for i in 0..nx {
                    let x = grid.origin
                        + nalgebra::Vector3::new(i as f64, j as f64, k as f64) * grid.spacing;
                    let p = geometry.probe(&x);
                    let mut hu = background(&x);
                    hu += coverage(p.vessel, grid.spacing) * (VESSEL_HU - hu);
                    hu += coverage(p.wall, grid.spacing) * (WALL_HU - hu);
                    hu += coverage(p.lumen, grid.spacing) * (AIR_HU - hu);
                    hu += noise.sample(&mut rng);
                    slab[j * nx + i] = hu.round().clamp(-1024.0, 3071.0) as i16;
                }
            }
        }
        Ok(())
    });
    stopped.into_iter().collect::<Result<(), Stopped>>()?;
    Ok(CtVolume::new(
        grid.dims,
        [grid.spacing; 3],
        grid.origin.coords.into(),
        Matrix3::identity(),
        Voxels::I16(voxels),
    )
    .expect("the phantom grid is a valid geometry"))
}

impl CtGrid {
    pub fn voxel_grid(&self) -> VoxelGrid {
        VoxelGrid {
            dims: self.dims,
            spacing: nalgebra::Vector3::repeat(self.spacing),
            origin: self.origin.coords,
            direction: Matrix3::identity(),
        }
    }
}

/// Ground truth on the CT grid: the voxels whose centre lies in the air (those the rasteriser makes more than
/// half air), and those more than half artery.
pub fn true_masks(geometry: &AirwayGeometry, grid: &CtGrid) -> (VoxelMask, VoxelMask) {
    let vg = grid.voxel_grid();
    let mut lumen = VoxelMask::empty(vg.clone());
    let mut vessel = VoxelMask::empty(vg);
    for n in 0..lumen.inside.len() {
        let p = geometry.probe(&Point3::from(lumen.grid.position(n)));
        lumen.inside[n] = p.lumen <= 0.0;
        vessel.inside[n] = p.vessel <= 0.0 && p.wall > 0.0;
    }
    (lumen, vessel)
}

/// The true lumen surface: marching cubes on the exact signed distance to the lumen, sampled at the voxel
/// centres (the distance is smooth, so its zero level lies within a few hundredths of a millimetre of the solid).
pub fn true_surface(geometry: &AirwayGeometry, grid: &CtGrid) -> crate::mesh::TriangleMesh {
    let vg = grid.voxel_grid();
    let values: Vec<f32> = (0..vg.len())
        .map(|n| geometry.lumen_distance(&Point3::from(vg.position(n))) as f32)
        .collect();
    crate::mesh::marching_cubes::marching_cubes(&values, grid.dims, 0.0, |q| {
        vg.voxel_to_world(q).into()
    })
}
