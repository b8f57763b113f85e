//! 3-D region growing from the tracheal seed with a rising threshold and local explosion control.
//!
//! The threshold rises in steps from just above the airway's own air level. At each step the voxels newly
//! admitted from the region's frontier are grouped into 6-connected pieces; a piece larger than a set share of
//! the region (a leak through a thin or partial-volumed wall into the lung, which is all connected below the cut)
//! is undone and its voxels barred from later steps, while the other pieces are kept. This is the volume-growth
//! explosion control of the EXACT'09 methods (Lo et al., IEEE TMI 2012), applied per piece so that one leak does
//! not stop the growth everywhere else. 6-connectivity keeps the air from slipping between voxels of a wall.

use serde::Serialize;

use super::morphology::for_face_neighbours;
use crate::volume::{CtVolume, VoxelGrid, VoxelMask};

#[derive(Debug, Clone, Copy)]
pub struct GrowthOptions {
    /// First threshold, this many HU above the air level.
    pub start_above_air_hu: f32,
    /// Threshold step, HU.
    pub step_hu: f32,
    /// Last threshold, HU: far enough above air to take most partial-volume voxels, below soft tissue.
    pub last_hu: f32,
    /// A piece admitted in one step larger than this share of the region is a leak…
    pub leak_share: f64,
    /// …if it is also larger than this, ml.
    pub leak_min_ml: f64,
    /// An airway tree is never larger than this, ml: a first region above it means the seed is in the lung.
    pub max_airway_ml: f64,
}

impl Default for GrowthOptions {
    fn default() -> Self {
        Self {
            start_above_air_hu: 60.0,
            step_hu: 20.0,
            last_hu: -550.0,
            leak_share: 0.3,
            leak_min_ml: 2.0,
            max_airway_ml: 1000.0,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
pub struct GrowthStep {
    pub threshold_hu: f32,
    pub volume_ml: f64,
    pub added_ml: f64,
    pub leaks_undone: usize,
    /// Volume of the undone pieces (as far as they were followed before they passed the limit), ml.
    pub undone_ml: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct Growth {
    pub steps: Vec<GrowthStep>,
    pub leaks_undone: usize,
    pub final_threshold_hu: f32,
}

const OUTSIDE: u8 = 0;
const REGION: u8 = 1;
const BARRED: u8 = 2;
const FRONTIER: u8 = 3;
const PIECE: u8 = 4;

/// Grows the airway from `seed`. `values` are the CT's HU; `air_level` the trachea's median HU.
pub fn grow(
    volume: &CtVolume,
    seed: usize,
    air_level: f32,
    options: &GrowthOptions,
) -> Result<(VoxelMask, Growth, Vec<u8>), String> {
    let grid = VoxelGrid::of(volume);
    let ml = grid.voxel_volume_mm3() / 1000.0;
    let value = |n: usize| volume.voxels().get(n).unwrap_or(f32::MAX);
    let dims = grid.dims;
    let mut state = vec![OUTSIDE; grid.len()];

    // The first region: everything connected to the seed below the first threshold, lowered while it is too big
    // to be an airway.
    let mut threshold = (air_level + options.start_above_air_hu).min(options.last_hu);
    let max_voxels = (options.max_airway_ml / ml) as usize;
    let mut region: Vec<usize>;
    loop {
        region = Vec::new();
        state.iter_mut().for_each(|s| *s = OUTSIDE);
        if value(seed) >= threshold {
            return Err(format!(
                "the seed voxel ({} HU) is not air below {threshold} HU",
                value(seed)
            ));
        }
        state[seed] = REGION;
        region.push(seed);
        let mut head = 0;
        while head < region.len() && region.len() <= max_voxels {
            let n = region[head];
            head += 1;
            for_face_neighbours(dims, n, |m| {
                if state[m] == OUTSIDE && value(m) < threshold {
                    state[m] = REGION;
                    region.push(m);
                }
            });
        }
        if region.len() <= max_voxels {
            break;
        }
        threshold -= options.step_hu;
        if threshold < air_level {
            return Err(format!(
                "the air connected to the seed exceeds {} ml at every threshold down to the air level \
                 ({air_level} HU): the seed is not in an airway",
                options.max_airway_ml
            ));
        }
    }
    let mut frontier: Vec<usize> = Vec::new();
    for &n in &region {
        for_face_neighbours(dims, n, |m| {
            if state[m] == OUTSIDE {
                state[m] = FRONTIER;
                frontier.push(m);
            }
        });
    }
    let mut volume_voxels = region.len();
    let mut steps = vec![GrowthStep {
        threshold_hu: threshold,
        volume_ml: volume_voxels as f64 * ml,
        added_ml: volume_voxels as f64 * ml,
        leaks_undone: 0,
        undone_ml: 0.0,
    }];
    let mut leaks_total = 0;
    let mut piece = Vec::new();
    let mut touched = Vec::new();
    while threshold + options.step_hu <= options.last_hu + 1e-3 {
        threshold += options.step_hu;
        let limit =
            ((options.leak_share * volume_voxels as f64).max(options.leak_min_ml / ml)) as usize;
        let mut next_frontier = Vec::with_capacity(frontier.len());
        let (mut added, mut leaks, mut undone) = (0usize, 0usize, 0usize);
        for start in std::mem::take(&mut frontier) {
            if state[start] != FRONTIER {
                continue;
            }
            if value(start) >= threshold {
                next_frontier.push(start);
                continue;
            }
            // Follow this piece until it ends or passes the leak limit.
            piece.clear();
            touched.clear();
            state[start] = PIECE;
            piece.push(start);
            let mut head = 0;
            let mut leaked = false;
            while head < piece.len() {
                if piece.len() > limit {
                    leaked = true;
                    break;
                }
                let n = piece[head];
                head += 1;
                for_face_neighbours(dims, n, |m| match state[m] {
                    OUTSIDE | FRONTIER if value(m) < threshold => {
                        state[m] = PIECE;
                        piece.push(m);
                    }
                    OUTSIDE => {
                        state[m] = FRONTIER;
                        touched.push(m);
                    }
                    _ => {}
                });
            }
            if leaked {
                for &n in &piece {
                    state[n] = BARRED;
                }
                // What the leak reached but did not take goes back to being unseen.
                for &n in &touched {
                    if state[n] == FRONTIER {
                        state[n] = OUTSIDE;
                    }
                }
                leaks += 1;
                undone += piece.len();
            } else {
                for &n in &piece {
                    state[n] = REGION;
                }
                added += piece.len();
                next_frontier.extend(touched.iter().copied().filter(|&n| state[n] == FRONTIER));
            }
        }
        frontier = next_frontier;
        volume_voxels += added;
        leaks_total += leaks;
        steps.push(GrowthStep {
            threshold_hu: threshold,
            volume_ml: volume_voxels as f64 * ml,
            added_ml: added as f64 * ml,
            leaks_undone: leaks,
            undone_ml: undone as f64 * ml,
        });
    }
    let mask = VoxelMask {
        inside: state.iter().map(|&s| s == REGION).collect(),
        grid,
    };
    Ok((
        mask,
        Growth {
            steps,
            leaks_undone: leaks_total,
            final_threshold_hu: threshold,
        },
        state,
    ))
}

/// Is voxel state `s` (from [`grow`]) one barred as a leak?
pub fn is_barred(s: u8) -> bool {
    s == BARRED
}
