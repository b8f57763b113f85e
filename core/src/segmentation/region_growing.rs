//! 3-D region growing from the tracheal seed with a rising threshold and local explosion control.
//!
//! The threshold rises in steps from just above the airway's own air level. At each step the voxels newly
//! admitted from the region's frontier are grouped into 6-connected pieces, each followed breadth first from
//! where it touches the region. A piece is a leak (through a thin or partial-volumed wall into the lung, which is
//! all connected below the cut) when its wave front grows wider than the trachea's cross-section (an airway piece
//! is tubes, whose front is their cross-section; lung entered through a hole spreads as a half-ball whose front
//! grows as the square of its depth, so it is known within a few ml), when it grows larger than a set share of the
//! region, or when it reaches a leak already undone. A leak is undone and its voxels barred from later steps,
//! while the other pieces are kept. This is the volume-growth explosion control of the EXACT'09 methods (Lo et al.,
//! IEEE TMI 2012), applied per piece so that one leak does not stop the growth everywhere else, with the
//! front-width test of the wave-propagation methods (Schlathölter et al., SPIE Medical Imaging 2002) so that a
//! leak is known before it has walked far into the lung. 6-connectivity keeps the air from slipping between
//! voxels of a wall.

use serde::{Deserialize, Serialize};

use crate::progress::{Progress, Stopped};
use crate::volume::{CtVolume, VoxelGrid, VoxelMask, Voxels};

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
    /// A piece whose wave front (its voxels one step further from where it started) grows wider than this share
    /// of the trachea's cross-section is a leak.
    pub leak_front_share: f64,
    /// The trachea's width where it was not measured (a seed given by hand), mm: an adult's is 13–25 mm.
    pub trachea_diameter_mm: f64,
    /// No trachea is wider than this, mm: the section through the seed is looked for within half of it.
    pub widest_trachea_mm: f64,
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
            leak_front_share: 1.0,
            trachea_diameter_mm: 20.0,
            widest_trachea_mm: 32.0,
            max_airway_ml: 1000.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct GrowthStep {
    pub threshold_hu: f32,
    pub volume_ml: f64,
    pub added_ml: f64,
    pub leaks_undone: usize,
    /// Volume of the undone pieces (as far as they were followed before they passed the limit), ml.
    pub undone_ml: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Growth {
    pub steps: Vec<GrowthStep>,
    pub leaks_undone: usize,
    pub final_threshold_hu: f32,
    /// Voxels in the grown region.
    pub voxels: usize,
    /// The trachea's width the wave-front test used, mm: as measured (or assumed), or its section through the
    /// seed in the first region where that is wider.
    pub trachea_mm: f64,
    /// Voxels of air outside the body barred before the first region was grown (0 unless the air joined to the
    /// seed ran beyond an airway's size: an open tracheostomy or mouth joins the airway to the outside).
    pub outside_air_voxels: usize,
}

const OUTSIDE: u8 = 0;
const REGION: u8 = 1;
const BARRED: u8 = 2;
const FRONTIER: u8 = 3;
const PIECE: u8 = 4;
/// The layer around the grid in the padded state: never entered, so that neighbours need no bounds checks.
const WALL: u8 = 5;

/// The growth's state per voxel, on the grid with one layer of wall around it.
#[derive(Debug, Clone)]
pub struct GrowthState {
    dims: [usize; 3],
    state: Vec<u8>,
    /// The grown region's voxels, in the order they were taken.
    region: Vec<At>,
    /// The voxels outside the region with a face on it that were not barred as leaks, with their HU.
    rim: Vec<(usize, f32)>,
}

impl GrowthState {
    /// The walls across y and z are whole rows and planes, cheap to write; the walls at the two ends of each
    /// row are not written (that would touch every page of the volume): steps along x check the voxel's x
    /// instead, carried with it.
    fn new(dims: [usize; 3]) -> Self {
        let p = [dims[0] + 2, dims[1] + 2, dims[2] + 2];
        let mut state = vec![OUTSIDE; p[0] * p[1] * p[2]];
        let plane = p[0] * p[1];
        state[..plane].fill(WALL);
        let len = state.len();
        state[len - plane..].fill(WALL);
        for k in 1..p[2] - 1 {
            for j in [0, p[1] - 1] {
                let row = (j + p[1] * k) * p[0];
                state[row..row + p[0]].fill(WALL);
            }
        }
        Self {
            dims,
            state,
            region: Vec::new(),
            rim: Vec::new(),
        }
    }

    /// The padded index of grid voxel `n`.
    fn padded(&self, n: usize) -> usize {
        let [nx, ny, _] = self.dims;
        padded_index(self.dims, [n % nx, (n / nx) % ny, n / (nx * ny)])
    }

    /// Was grid voxel `n` barred as a leak?
    pub fn is_barred(&self, n: usize) -> bool {
        self.state[self.padded(n)] == BARRED
    }

    /// The grown region's voxels (grid indices), in the order they were taken.
    pub fn region(&self) -> impl Iterator<Item = usize> + Clone + '_ {
        self.region.iter().map(|at| at.n)
    }

    /// The voxels outside the region with a face on it that were not barred as leaks (grid index and HU, each
    /// once): where its partial-volumed edge may lie.
    pub fn rim(&self) -> &[(usize, f32)] {
        &self.rim
    }

    /// ((padded step, grid step), x step) to the six face neighbours.
    fn steps(&self) -> [((isize, isize), isize); 6] {
        let [nx, ny, _] = self.dims;
        let (px, pxy) = ((nx + 2) as isize, ((nx + 2) * (ny + 2)) as isize);
        let (gx, gxy) = (nx as isize, (nx * ny) as isize);
        [
            ((-1, -1), -1),
            ((1, 1), 1),
            ((-px, -gx), 0),
            ((px, gx), 0),
            ((-pxy, -gxy), 0),
            ((pxy, gxy), 0),
        ]
    }
}

/// The index in the padded state of the grid voxel at `c`.
fn padded_index(dims: [usize; 3], [i, j, k]: [usize; 3]) -> usize {
    (i + 1) + (dims[0] + 2) * ((j + 1) + (dims[1] + 2) * (k + 1))
}

/// A voxel: padded index, grid index, x.
#[derive(Debug, Clone, Copy)]
struct At {
    p: usize,
    n: usize,
    i: usize,
}

/// Off the grid along x: the first padded cell, a wall.
const OFF: At = At { p: 0, n: 0, i: 0 };

/// The face neighbour of `at` one of [`GrowthState::steps`] leads to, or [`OFF`].
#[inline]
fn step(at: At, ((dp, dn), dx): ((isize, isize), isize), nx: usize) -> At {
    let i = at.i.wrapping_add_signed(dx);
    if i >= nx {
        return OFF;
    }
    At {
        p: at.p.wrapping_add_signed(dp),
        n: at.n.wrapping_add_signed(dn),
        i,
    }
}

/// Grows the airway from `seed`. `air_level` is the trachea's median HU, `trachea_diameter_mm` its width.
pub fn grow(
    volume: &CtVolume,
    seed: usize,
    air_level: f32,
    trachea_diameter_mm: f64,
    options: &GrowthOptions,
    progress: &Progress<'_>,
) -> Result<(VoxelMask, Growth, GrowthState), GrowthError> {
    let grid = VoxelGrid::of(volume);
    // The output mask, a byte a voxel, is cleared on another thread of the pool while this one grows.
    let (blank, grown) = rayon::join(
        || VoxelMask::empty(grid.clone()),
        || match volume.voxels() {
            Voxels::I16(v) => grow_on(
                &grid,
                |n| f32::from(v[n]),
                seed,
                air_level,
                trachea_diameter_mm,
                options,
                progress,
            ),
            Voxels::F32(v) => grow_on(
                &grid,
                |n| v[n],
                seed,
                air_level,
                trachea_diameter_mm,
                options,
                progress,
            ),
        },
    );
    let mut mask = blank;
    let (growth, state) = grown?;
    for n in state.region() {
        mask.inside[n] = true;
    }
    Ok((mask, growth, state))
}

/// Why growing stopped short of a mask.
#[derive(Debug, thiserror::Error)]
pub enum GrowthError {
    #[error("{0}")]
    Failed(String),
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

fn grow_on(
    grid: &VoxelGrid,
    value: impl Fn(usize) -> f32,
    seed: usize,
    air_level: f32,
    trachea_diameter_mm: f64,
    options: &GrowthOptions,
    progress: &Progress<'_>,
) -> Result<(Growth, GrowthState), GrowthError> {
    let ml = grid.voxel_volume_mm3() / 1000.0;
    let mut st = GrowthState::new(grid.dims);
    let steps = st.steps();
    let nx = grid.dims[0];
    let seed_at = At {
        p: st.padded(seed),
        n: seed,
        i: seed % nx,
    };
    let state = &mut st.state;

    // The first region: everything connected to the seed below the first threshold, lowered while it is too big
    // to be an airway.
    let mut threshold = (air_level + options.start_above_air_hu).min(options.last_hu);
    let max_voxels = (options.max_airway_ml / ml) as usize;
    let mut region: Vec<At> = Vec::new();
    // Every voxel that became the region's frontier (touched by it, not taken), with its HU: the first
    // region's, then each kept piece's. What is still frontier at the end is the region's rim.
    let mut rim: Vec<(At, f32)> = Vec::new();
    let mut runs: Vec<At> = Vec::new();
    let mut outside_air = None;
    loop {
        if value(seed) >= threshold {
            return Err(GrowthError::Failed(format!(
                "the seed voxel ({} HU) is not air below {threshold} HU",
                value(seed)
            )));
        }
        // A scanline flood: whole runs along x, so that the state and the CT are read in order; each run
        // looks at the four rows beside it for the next runs.
        runs.clear();
        runs.push(seed_at);
        while let Some(start) = runs.pop() {
            if state[start.p] != OUTSIDE || region.len() > max_voxels {
                continue;
            }
            let (mut lo, mut hi) = (start, start);
            for (end, s) in [(&mut lo, steps[0]), (&mut hi, steps[1])] {
                loop {
                    let m = step(*end, s, nx);
                    if state[m.p] != OUTSIDE {
                        break;
                    }
                    let hu = value(m.n);
                    if hu >= threshold {
                        state[m.p] = FRONTIER;
                        rim.push((m, hu));
                        break;
                    }
                    *end = m;
                }
            }
            let len = hi.p - lo.p + 1;
            for t in 0..len {
                let at = At {
                    p: lo.p + t,
                    n: lo.n + t,
                    i: lo.i + t,
                };
                state[at.p] = REGION;
                region.push(at);
            }
            for &s in &steps[2..] {
                let mut open = false;
                for &at in &region[region.len() - len..] {
                    let m = step(at, s, nx);
                    if state[m.p] != OUTSIDE {
                        open = false;
                        continue;
                    }
                    let hu = value(m.n);
                    if hu < threshold {
                        if !open {
                            runs.push(m);
                        }
                        open = true;
                    } else {
                        state[m.p] = FRONTIER;
                        rim.push((m, hu));
                        open = false;
                    }
                }
            }
        }
        if region.len() <= max_voxels {
            break;
        }
        for &At { p, .. } in region.iter().chain(rim.iter().map(|(at, _)| at)) {
            state[p] = OUTSIDE;
        }
        region.clear();
        rim.clear();
        // Too big to be an airway. The air outside the body may have been reached (an open tracheostomy or
        // mouth in the scan): barred, the same threshold is tried again before a lower one.
        if outside_air.is_none() {
            let barred = bar_outside_air(state, grid, &value, seed, threshold);
            outside_air = Some(barred);
            if barred > 0 {
                continue;
            }
        }
        threshold -= options.step_hu;
        if threshold < air_level || value(seed) >= threshold {
            return Err(GrowthError::Failed(format!(
                "the air connected to the seed exceeds {} ml at every threshold down to the air level \
                 ({air_level} HU): the seed is not in an airway, or the airway's air is joined to the air \
                 outside the body (an open tracheostomy or mouth in the scan); give a ready-made airway mask",
                options.max_airway_ml
            )));
        }
    }
    // The thresholds still to come, and the frontier by the first of them that admits each voxel: a voxel
    // is looked at in the step that can take it, not again in every step before (the frontier of a chest CT's
    // airway is tens of thousands of voxels scattered over the volume, each read a cache miss).
    let mut thresholds = Vec::new();
    {
        let mut t = threshold;
        while t + options.step_hu <= options.last_hu + 1e-3 {
            t += options.step_hu;
            thresholds.push(t);
        }
    }
    let mut buckets: Vec<Vec<At>> = vec![Vec::new(); thresholds.len()];
    // The first threshold at or after `from` that admits `x`. The thresholds rise evenly, so the index is
    // found by arithmetic and then made exact against the list (a search per frontier voxel was a tenth of the
    // growth's time).
    let bucket_of = |x: f32, from: usize| {
        let count = thresholds.len();
        let first = *thresholds.first()?;
        let mut s = if x < first {
            0
        } else {
            (((x - first) / options.step_hu) as usize)
                .saturating_add(1)
                .min(count)
        };
        while s > 0 && thresholds[s - 1] > x {
            s -= 1;
        }
        while s < count && thresholds[s] <= x {
            s += 1;
        }
        let s = s.max(from);
        (s < count).then_some(s)
    };
    for &(m, hu) in &rim {
        if let Some(b) = bucket_of(hu, 0) {
            buckets[b].push(m);
        }
    }
    let mut growth_steps = vec![GrowthStep {
        threshold_hu: threshold,
        volume_ml: region.len() as f64 * ml,
        added_ml: region.len() as f64 * ml,
        leaks_undone: 0,
        undone_ml: 0.0,
    }];
    let mut leaks_total = 0;
    let mut piece: Vec<At> = Vec::new();
    let mut touched: Vec<(At, f32)> = Vec::new();
    let (sx, sy, sz) = (grid.spacing.x, grid.spacing.y, grid.spacing.z);
    // The trachea as wide as its section through the seed shows it, if that is wider than it was measured: in
    // an intubated patient the search measures the tube's lumen, and the air around the tube is region too.
    let widest_mm = options.widest_trachea_mm;
    let trachea_mm =
        trachea_diameter_mm.max(section_diameter_mm(state, grid, seed, widest_mm / 2.0));
    let front_mm2 = options.leak_front_share * std::f64::consts::PI * (trachea_mm / 2.0).powi(2);
    // In voxels, by the smallest voxel face: with thick slices a tube along the slices' normal shows its
    // cross-section as many small faces, and its front must never count as wider than it is.
    let face_mm2 = (sx * sy).min(sy * sz).min(sz * sx);
    let front_limit = (front_mm2 / face_mm2).max(1.0) as usize;
    for now in 0..thresholds.len() {
        progress.check()?;
        threshold = thresholds[now];
        let limit =
            ((options.leak_share * region.len() as f64).max(options.leak_min_ml / ml)) as usize;
        let (mut added, mut leaks, mut undone) = (0usize, 0usize, 0usize);
        for start in std::mem::take(&mut buckets[now]) {
            if state[start.p] != FRONTIER {
                continue;
            }
            // Follow this piece breadth first, a wave front at a time, until it ends, its front grows wider
            // than the trachea (no airway is: the lung, entered through a wall, is), it passes the volume
            // limit, or it reaches an undone leak through voxels this step admits (then this piece is the way
            // into it, the wall where the leak went through, and is undone with it rather than left as a bulge
            // on the airway).
            piece.clear();
            touched.clear();
            state[start.p] = PIECE;
            piece.push(start);
            let mut front = 0..1;
            let mut leaked = false;
            'piece: while !front.is_empty() {
                for h in front.clone() {
                    let at = piece[h];
                    for s in steps {
                        let m = step(at, s, nx);
                        match state[m.p] {
                            seen @ (OUTSIDE | FRONTIER) => {
                                let hu = value(m.n);
                                if hu < threshold {
                                    state[m.p] = PIECE;
                                    piece.push(m);
                                } else if seen == OUTSIDE {
                                    state[m.p] = FRONTIER;
                                    touched.push((m, hu));
                                }
                            }
                            BARRED if value(m.n) < threshold => {
                                leaked = true;
                                break 'piece;
                            }
                            _ => {}
                        }
                    }
                }
                front = front.end..piece.len();
                if front.len() > front_limit || piece.len() > limit {
                    leaked = true;
                    break;
                }
            }
            leaked |= piece.len() > limit;
            if leaked {
                for &At { p, .. } in &piece {
                    state[p] = BARRED;
                }
                // What the leak reached but did not take goes back to being unseen.
                for &(At { p, .. }, _) in &touched {
                    if state[p] == FRONTIER {
                        state[p] = OUTSIDE;
                    }
                }
                leaks += 1;
                undone += piece.len();
            } else {
                for &At { p, .. } in &piece {
                    state[p] = REGION;
                }
                added += piece.len();
                region.extend_from_slice(&piece);
                for &(m, hu) in &touched {
                    if state[m.p] == FRONTIER {
                        if let Some(b) = bucket_of(hu, now + 1) {
                            buckets[b].push(m);
                        }
                        rim.push((m, hu));
                    }
                }
            }
        }
        leaks_total += leaks;
        growth_steps.push(GrowthStep {
            threshold_hu: threshold,
            volume_ml: region.len() as f64 * ml,
            added_ml: added as f64 * ml,
            leaks_undone: leaks,
            undone_ml: undone as f64 * ml,
        });
    }
    let voxels = region.len();
    let outside_air_voxels = outside_air.unwrap_or(0);
    st.rim = rim
        .into_iter()
        .filter(|(at, _)| st.state[at.p] == FRONTIER)
        .map(|(at, hu)| (at.n, hu))
        .collect();
    st.region = region;
    Ok((
        Growth {
            steps: growth_steps,
            leaks_undone: leaks_total,
            final_threshold_hu: threshold,
            voxels,
            trachea_mm,
            outside_air_voxels,
        },
        st,
    ))
}

/// The grid seen as axial slices: voxels' padded indices, and their neighbours within the slice.
struct AxialSlices {
    d: [usize; 3],
    /// The axis across the slices, and the two within them.
    axis: usize,
    a: usize,
    b: usize,
}

impl AxialSlices {
    fn of(grid: &VoxelGrid) -> Self {
        let (axis, _) = grid.axial_axis();
        let (a, b) = VoxelGrid::in_plane_axes(axis);
        Self {
            d: grid.dims,
            axis,
            a,
            b,
        }
    }

    fn padded(&self, c: [usize; 3]) -> usize {
        padded_index(self.d, c)
    }

    fn on_border(&self, c: [usize; 3]) -> bool {
        let (a, b, d) = (self.a, self.b, self.d);
        c[a] == 0 || c[b] == 0 || c[a] + 1 == d[a] || c[b] + 1 == d[b]
    }

    /// The face neighbours of `c` within its slice.
    fn around(&self, c: [usize; 3]) -> impl Iterator<Item = [usize; 3]> + '_ {
        [
            (self.a, false),
            (self.a, true),
            (self.b, false),
            (self.b, true),
        ]
        .into_iter()
        .filter_map(move |(axis, up)| {
            let mut m = c;
            m[axis] = if up {
                c[axis] + 1
            } else {
                c[axis].checked_sub(1)?
            };
            (m[axis] < self.d[axis]).then_some(m)
        })
    }
}

/// Bars the air outside the body: in each axial slice, the voxels below `threshold` joined to the slice's
/// border through face neighbours in the slice (a tracheostomy runs front to back, a mouth opens forwards: each
/// lies across a few slices, which lose their airway with it; the airway below is joined to them only through
/// the slices above). Nothing is barred when the seed's own slice joins it to the border. Returns how many voxels
/// were barred.
fn bar_outside_air(
    state: &mut [u8],
    grid: &VoxelGrid,
    value: &impl Fn(usize) -> f32,
    seed: usize,
    threshold: f32,
) -> usize {
    let slices = AxialSlices::of(grid);
    let (d, axis, a, b) = (slices.d, slices.axis, slices.a, slices.b);
    // The seed's slice first, flooded from the seed: if that reaches the border, the seed is in outside air.
    let seed_c = grid.coords(seed);
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![seed_c];
    seen.insert(seed_c);
    while let Some(c) = stack.pop() {
        if slices.on_border(c) {
            return 0;
        }
        for m in slices.around(c) {
            if value(grid.index(m)) < threshold && seen.insert(m) {
                stack.push(m);
            }
        }
    }
    let mut barred = 0;
    for s in 0..d[axis] {
        let mut c = [0; 3];
        c[axis] = s;
        let edges = (0..d[a]).flat_map(|u| [(u, 0), (u, d[b] - 1)]);
        let sides = (1..d[b].saturating_sub(1)).flat_map(|v| [(0, v), (d[a] - 1, v)]);
        for (u, v) in edges.chain(sides) {
            c[a] = u;
            c[b] = v;
            stack.push(c);
        }
        while let Some(c) = stack.pop() {
            let p = slices.padded(c);
            if state[p] != OUTSIDE || value(grid.index(c)) >= threshold {
                continue;
            }
            state[p] = BARRED;
            barred += 1;
            stack.extend(slices.around(c));
        }
    }
    barred
}

/// The equivalent diameter, mm, of the region's section through the seed: its voxels in the seed's axial slice
/// within `radius_mm` of the seed (joined in 3-D, not necessarily within the slice: around an endotracheal tube
/// the air lies in a ring, apart from the tube's lumen).
fn section_diameter_mm(state: &[u8], grid: &VoxelGrid, seed: usize, radius_mm: f64) -> f64 {
    let slices = AxialSlices::of(grid);
    let (a, b) = (slices.a, slices.b);
    let (sa, sb) = (grid.spacing[a], grid.spacing[b]);
    let centre = grid.coords(seed);
    let reach = |s: f64, d: usize, at: usize| {
        let r = (radius_mm / s).ceil() as usize;
        at.saturating_sub(r)..(at + r + 1).min(d)
    };
    let mut inside = 0usize;
    for u in reach(sa, slices.d[a], centre[a]) {
        for v in reach(sb, slices.d[b], centre[b]) {
            let (du, dv) = (
                (u as f64 - centre[a] as f64) * sa,
                (v as f64 - centre[b] as f64) * sb,
            );
            let mut c = centre;
            c[a] = u;
            c[b] = v;
            if du * du + dv * dv <= radius_mm * radius_mm && state[slices.padded(c)] == REGION {
                inside += 1;
            }
        }
    }
    2.0 * (inside as f64 * sa * sb / std::f64::consts::PI).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    const D: [usize; 3] = [120, 120, 140];

    /// A chest in 1 mm voxels: soft tissue, a trachea (16 mm, along z), a side branch (8 mm, along x) behind a
    /// partial-volumed neck, a lung block reached through a pinhole in a wall, and a long narrow tube reached
    /// through another: what each part is, for the assertions.
    #[derive(Clone, Copy, PartialEq, Debug)]
    enum Part {
        Tissue,
        Trachea,
        Branch,
        Lung,
        Tube,
        Pinhole,
    }

    fn part(i: usize, j: usize, k: usize) -> Part {
        let (x, y, z) = (i as f64, j as f64, k as f64);
        let trachea = (x - 60.0).powi(2) + (y - 60.0).powi(2) <= 64.0 && k >= 30;
        if trachea {
            return Part::Trachea;
        }
        if (y - 60.0).powi(2) + (z - 60.0).powi(2) <= 16.0 && (60..116).contains(&i) {
            return Part::Branch;
        }
        if (5..40).contains(&i) && (40..80).contains(&j) && (30..130).contains(&k) {
            return Part::Lung;
        }
        if (10..115).contains(&i) && (25..35).contains(&j) && (60..70).contains(&k) {
            return Part::Tube;
        }
        let to_lung = (40..60).contains(&i) && (59..61).contains(&j) && (99..101).contains(&k);
        let to_tube = (59..61).contains(&i) && (35..60).contains(&j) && (64..66).contains(&k);
        if to_lung || to_tube {
            return Part::Pinhole;
        }
        Part::Tissue
    }

    fn chest() -> CtVolume {
        let mut v = vec![0i16; D[0] * D[1] * D[2]];
        for k in 0..D[2] {
            for j in 0..D[1] {
                for i in 0..D[0] {
                    v[i + D[0] * (j + D[1] * k)] = match part(i, j, k) {
                        Part::Tissue => 40,
                        Part::Trachea => -1000,
                        // The neck where the branch leaves the trachea is partial-volumed.
                        Part::Branch if i < 72 => -800,
                        Part::Branch => -1000,
                        Part::Lung => -850,
                        Part::Tube => -1000,
                        Part::Pinhole => -700,
                    };
                }
            }
        }
        CtVolume::new(D, [1.0; 3], [0.0; 3], Matrix3::identity(), Voxels::I16(v)).unwrap()
    }

    #[test]
    fn the_branch_is_kept_and_both_leaks_undone() {
        let ct = chest();
        let seed = 60 + D[0] * (60 + D[1] * 120);
        let options = GrowthOptions::default();
        let (mask, growth, state) =
            grow(&ct, seed, -1000.0, 16.0, &options, &Progress::none()).unwrap();
        let mut wrong = Vec::new();
        for k in 0..D[2] {
            for j in 0..D[1] {
                for i in 0..D[0] {
                    let n = i + D[0] * (j + D[1] * k);
                    let p = part(i, j, k);
                    let airway = matches!(p, Part::Trachea | Part::Branch);
                    if mask.inside[n] != airway {
                        wrong.push((p, [i, j, k]));
                    }
                }
            }
        }
        assert!(
            wrong.is_empty(),
            "{} voxels wrong, e.g. {:?}",
            wrong.len(),
            &wrong[..wrong.len().min(5)]
        );
        assert_eq!(growth.voxels, mask.count());
        assert_eq!(growth.leaks_undone, 2, "{:#?}", growth.steps);
        // The branch came in as one piece at the step that admits its neck (−800 HU).
        let branch_step = growth.steps[1..].iter().find(|s| s.added_ml > 0.0).unwrap();
        assert!(
            (branch_step.threshold_hu - -799.0).abs() < 21.0,
            "{branch_step:?}"
        );
        assert!(
            branch_step.added_ml > options.leak_min_ml,
            "{branch_step:?}"
        );
        // The lung was followed only until its front outgrew the trachea (a few ml, not the 140 ml block); the
        // tube, whose front never does, until it passed 30 % of the region.
        let leak_step = growth.steps.iter().find(|s| s.leaks_undone > 0).unwrap();
        let region_ml = leak_step.volume_ml;
        assert!(leak_step.undone_ml < 0.3 * region_ml + 3.0, "{leak_step:?}");
        assert!(leak_step.undone_ml > 0.3 * region_ml, "{leak_step:?}");
        // The rim is the region's outer face boundary less the barred voxels, each once, with its HU.
        let (_, outer) = crate::volume::MaskRuns::of(&mask).face_boundary(&mask);
        let expected: Vec<usize> = outer.into_iter().filter(|&n| !state.is_barred(n)).collect();
        let mut rim: Vec<usize> = state.rim().iter().map(|&(n, _)| n).collect();
        rim.sort_unstable();
        assert_eq!(rim, expected);
        let Voxels::I16(hu) = ct.voxels() else {
            unreachable!()
        };
        assert!(state.rim().iter().all(|&(n, v)| v == f32::from(hu[n])));
        assert_eq!(state.region().count(), mask.count());
        assert!(state.region().all(|n| mask.inside[n]));
        // Both pinholes are barred: the half-height edge must not take them.
        assert!(state.is_barred(50 + D[0] * (60 + D[1] * 100)));
        assert!(state.is_barred(60 + D[0] * (40 + D[1] * 64)));
    }

    #[test]
    fn with_thick_slices_a_bronchus_along_the_slice_normal_is_kept() {
        // 0.5 × 0.5 × 2.5 mm: a trachea (16 mm) down to z = 75 mm, a partial-volumed neck, then a bronchus
        // (12 mm) along z for 25 mm. Its front is its cross-section: some 450 in-plane faces, more than the
        // trachea's area spread over the voxels' mean face.
        let d = [80usize, 80, 60];
        let mut v = vec![40i16; d[0] * d[1] * d[2]];
        for k in 18..d[2] {
            for j in 0..d[1] {
                for i in 0..d[0] {
                    let r2 = (i as f64 - 40.0).powi(2) + (j as f64 - 40.0).powi(2);
                    v[i + d[0] * (j + d[1] * k)] = match k {
                        30.. if r2 <= 256.0 => -1000,
                        28..30 if r2 <= 144.0 => -800,
                        ..28 if r2 <= 144.0 => -1000,
                        _ => 40,
                    };
                }
            }
        }
        let ct = CtVolume::new(
            d,
            [0.5, 0.5, 2.5],
            [0.0; 3],
            Matrix3::identity(),
            Voxels::I16(v),
        )
        .unwrap();
        let seed = 40 + d[0] * (40 + d[1] * 50);
        let (mask, growth, _) = grow(
            &ct,
            seed,
            -1000.0,
            16.0,
            &GrowthOptions::default(),
            &Progress::none(),
        )
        .unwrap();
        assert_eq!(growth.leaks_undone, 0, "{:#?}", growth.steps);
        let bronchus_tip = 40 + d[0] * (40 + d[1] * 19);
        assert!(mask.inside[bronchus_tip], "{:#?}", growth.steps);
    }

    #[test]
    fn a_seed_in_the_lung_is_refused() {
        let ct = chest();
        let seed = 20 + D[0] * (60 + D[1] * 80);
        let options = GrowthOptions {
            max_airway_ml: 50.0,
            ..Default::default()
        };
        let err = grow(&ct, seed, -850.0, 16.0, &options, &Progress::none()).unwrap_err();
        assert!(err.to_string().contains("not in an airway"), "{err}");
    }
}
