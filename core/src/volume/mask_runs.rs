//! A mask as runs of inside voxels along x, row by row.
//!
//! An airway fills one or two per cent of a chest CT and even of its own bounding box, so the stages that only
//! care about the airway (distance transform, cavity filling, thinning, the surface) walk its runs instead of
//! the grid: one pass over the grid finds them, skipping empty stretches 32 voxels at a time, and everything
//! after that costs in proportion to the airway.

use super::VoxelMask;
use crate::par_chunks;

/// Inside voxels `start..end` (x indices) of row `row` (= j + ny·k).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Run {
    pub row: usize,
    pub start: usize,
    pub end: usize,
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MaskRuns {
    pub dims: [usize; 3],
    /// In grid order: by row, then by start.
    pub runs: Vec<Run>,
}

/// Is any of these voxels inside? Written as a bitwise fold so that it vectorises (no early exit).
pub(crate) fn any_inside(voxels: &[bool]) -> bool {
    voxels.iter().fold(false, |a, &b| a | b)
}

/// The runs of consecutive rows of `nx` voxels, the first being row `first`.
fn runs_of_rows(inside: &[bool], nx: usize, first: usize) -> Vec<Run> {
    let mut runs = Vec::new();
    for (r, voxels) in inside.chunks_exact(nx).enumerate() {
        if !any_inside(voxels) {
            continue;
        }
        let row = first + r;
        let mut i = 0;
        while i < nx {
            if !voxels[i] {
                // Skip outside stretches a block at a time.
                const BLOCK: usize = 32;
                if i % BLOCK == 0 && i + BLOCK <= nx && !any_inside(&voxels[i..i + BLOCK]) {
                    i += BLOCK;
                } else {
                    i += 1;
                }
                continue;
            }
            let start = i;
            while i < nx && voxels[i] {
                i += 1;
            }
            runs.push(Run { row, start, end: i });
        }
    }
    runs
}

impl MaskRuns {
    pub fn of(mask: &VoxelMask) -> Self {
        let dims = mask.grid.dims;
        let nx = dims[0];
        if nx == 0 {
            return Self {
                dims,
                runs: Vec::new(),
            };
        }
        // The scan is bound by memory: a second core took 7–18 % off the stages that scan on 512 × 512 × 400,
        // and nothing off a volume of a few million voxels.
        let least_rows = (1 << 22) / nx;
        let runs = par_chunks::map_chunks(&mask.inside, nx, least_rows, |first, voxels| {
            runs_of_rows(voxels, nx, first / nx)
        })
        .concat();
        Self { dims, runs }
    }

    /// The runs of a mask known by its voxels' grid indices (any order, repeats allowed): a counting sort by
    /// row, in time proportional to the voxels and the rows, not the grid.
    pub fn of_voxels<I>(dims: [usize; 3], voxels: I) -> Self
    where
        I: IntoIterator<Item = usize>,
        I::IntoIter: Clone,
    {
        let voxels = voxels.into_iter();
        let nx = dims[0].max(1);
        let rows = dims[1] * dims[2];
        // n / nx by a multiplication (an integer division is tens of cycles, and this is done twice for
        // each voxel), corrected for rounding.
        let inverse = 1.0 / nx as f64;
        let row_of = |n: usize| {
            let r = (n as f64 * inverse) as usize;
            if r * nx > n {
                r - 1
            } else if (r + 1) * nx <= n {
                r + 1
            } else {
                r
            }
        };
        let mut first = vec![0usize; rows + 1];
        for n in voxels.clone() {
            first[row_of(n) + 1] += 1;
        }
        for r in 0..rows {
            first[r + 1] += first[r];
        }
        let mut next = first.clone();
        let mut xs = vec![0usize; first[rows]];
        for n in voxels {
            let r = row_of(n);
            xs[next[r]] = n - r * nx;
            next[r] += 1;
        }
        let mut runs = Vec::new();
        for row in 0..rows {
            let xs = &mut xs[first[row]..first[row + 1]];
            if xs.is_empty() {
                continue;
            }
            xs.sort_unstable();
            let mut run = Run {
                row,
                start: xs[0],
                end: xs[0] + 1,
            };
            for &x in &xs[1..] {
                if x > run.end {
                    runs.push(run);
                    run = Run {
                        row,
                        start: x,
                        end: x + 1,
                    };
                } else {
                    run.end = x + 1;
                }
            }
            runs.push(run);
        }
        Self { dims, runs }
    }

    /// The runs of the union of two masks on the same grid.
    pub fn union(&self, other: &MaskRuns) -> MaskRuns {
        let (a, b) = (&self.runs, &other.runs);
        let mut runs: Vec<Run> = Vec::with_capacity(a.len() + b.len());
        let (mut i, mut j) = (0, 0);
        while i < a.len() || j < b.len() {
            let take_a =
                j == b.len() || (i < a.len() && (a[i].row, a[i].start) <= (b[j].row, b[j].start));
            let next = if take_a {
                i += 1;
                a[i - 1]
            } else {
                j += 1;
                b[j - 1]
            };
            match runs.last_mut() {
                // Overlapping or touching runs of one row are one run.
                Some(last) if last.row == next.row && next.start <= last.end => {
                    last.end = last.end.max(next.end);
                }
                _ => runs.push(next),
            }
        }
        MaskRuns {
            dims: self.dims,
            runs,
        }
    }

    pub fn count(&self) -> usize {
        self.runs.iter().map(|r| r.end - r.start).sum()
    }

    /// The row's (j, k).
    pub fn row_coords(&self, row: usize) -> (usize, usize) {
        (row % self.dims[1], row / self.dims[1])
    }

    /// The smallest box `[lo, hi]` (inclusive) holding every inside voxel.
    pub fn bounding_box(&self) -> Option<([usize; 3], [usize; 3])> {
        let first = self.runs.first()?;
        let mut lo = [usize::MAX, usize::MAX, self.row_coords(first.row).1];
        let mut hi = [0, 0, self.row_coords(self.runs.last()?.row).1];
        for r in &self.runs {
            let (j, _) = self.row_coords(r.row);
            lo[0] = lo[0].min(r.start);
            hi[0] = hi[0].max(r.end - 1);
            lo[1] = lo[1].min(j);
            hi[1] = hi[1].max(j);
        }
        Some((lo, hi))
    }

    /// The grid indices of the inside voxels, ascending.
    pub fn indices(&self) -> Vec<usize> {
        let nx = self.dims[0];
        let mut out = Vec::with_capacity(self.count());
        for r in &self.runs {
            out.extend(r.row * nx + r.start..r.row * nx + r.end);
        }
        out
    }

    /// The rows that hold runs, ascending, each with its index range in `runs`.
    pub fn rows(&self) -> Vec<(usize, std::ops::Range<usize>)> {
        let mut table: Vec<(usize, std::ops::Range<usize>)> = Vec::new();
        for (i, r) in self.runs.iter().enumerate() {
            match table.last_mut() {
                Some((row, range)) if *row == r.row => range.end = i + 1,
                _ => table.push((r.row, i..i + 1)),
            }
        }
        table
    }

    /// The mask's boundary by face neighbours, each list ascending: the inside voxels with an outside face
    /// neighbour, and the outside voxels with an inside one. Found from the runs: along x only a run's two ends
    /// can have one, across it each voxel looks at the four rows beside its own.
    pub fn face_boundary(&self, mask: &VoxelMask) -> (Vec<usize>, Vec<usize>) {
        let [nx, ny, nz] = self.dims;
        let (sy, sz) = (nx, nx * ny);
        let (mut inner, mut outer) = (Vec::new(), Vec::new());
        for r in &self.runs {
            let (j, k) = self.row_coords(r.row);
            let base = r.row * nx;
            for n in base + r.start..base + r.end {
                let i = n - base;
                let around = [
                    (i == r.start && i > 0).then(|| n - 1),
                    (i + 1 == r.end && i + 1 < nx).then(|| n + 1),
                    (j > 0).then(|| n - sy),
                    (j + 1 < ny).then(|| n + sy),
                    (k > 0).then(|| n - sz),
                    (k + 1 < nz).then(|| n + sz),
                ];
                let mut edge = false;
                for m in around.into_iter().flatten() {
                    if !mask.inside[m] {
                        edge = true;
                        outer.push(m);
                    }
                }
                if edge {
                    inner.push(n);
                }
            }
        }
        outer.sort_unstable();
        outer.dedup();
        (inner, outer)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::VoxelGrid;
    use nalgebra::{Matrix3, Vector3};

    #[test]
    fn runs_bounding_box_and_indices_agree_with_the_mask() {
        let grid = VoxelGrid {
            dims: [70, 5, 4],
            spacing: Vector3::repeat(1.0),
            origin: Vector3::zeros(),
            direction: Matrix3::identity(),
        };
        let mut mask = VoxelMask::empty(grid.clone());
        for n in 0..mask.inside.len() {
            let [i, j, k] = grid.coords(n);
            // Runs that start and end at the row ends, cross block boundaries and stand alone.
            mask.inside[n] =
                (j + k) % 3 == 1 && (i < 3 || (30..41).contains(&i) || i == 50 || i >= 68);
        }
        let runs = MaskRuns::of(&mask);
        let expected: Vec<usize> = (0..mask.inside.len()).filter(|&n| mask.inside[n]).collect();
        // From the voxels, shuffled and some twice.
        let mut listed = expected.clone();
        listed.extend(expected.iter().step_by(3));
        listed.reverse();
        listed.swap(0, 7);
        assert_eq!(MaskRuns::of_voxels(grid.dims, listed.iter().copied()), runs);
        assert_eq!(MaskRuns::of_voxels(grid.dims, []).runs, vec![]);
        // A union, against the runs of the or-ed masks: overlapping, touching, inside and apart.
        let mut other = VoxelMask::empty(grid.clone());
        for n in 0..other.inside.len() {
            let [i, j, k] = grid.coords(n);
            other.inside[n] = (j + 2 * k) % 4 == 1
                && ((2..9).contains(&i)
                    || (34..36).contains(&i)
                    || (41..45).contains(&i)
                    || i == 60);
        }
        let mut both = mask.clone();
        for (b, &o) in both.inside.iter_mut().zip(&other.inside) {
            *b |= o;
        }
        let theirs = MaskRuns::of(&other);
        assert_eq!(runs.union(&theirs), MaskRuns::of(&both));
        assert_eq!(theirs.union(&runs), MaskRuns::of(&both));
        assert_eq!(runs.union(&MaskRuns::of_voxels(grid.dims, [])), runs);
        assert_eq!(runs.count(), mask.count());
        assert_eq!(runs.bounding_box(), mask.bounding_box());
        assert_eq!(runs.indices(), expected);
        assert_eq!(
            runs.rows().len(),
            (0..20).filter(|r| (r % 5 + r / 5) % 3 == 1).count()
        );
        // The face boundary, voxel by voxel.
        let (mut inner, mut outer) = (Vec::new(), Vec::new());
        for n in (0..mask.inside.len()).filter(|&n| mask.inside[n]) {
            let mut edge = false;
            crate::volume::neighbourhood::for_face_neighbours(grid.dims, n, |m| {
                if !mask.inside[m] {
                    edge = true;
                    outer.push(m);
                }
            });
            if edge {
                inner.push(n);
            }
        }
        outer.sort_unstable();
        outer.dedup();
        assert!(!inner.is_empty() && !outer.is_empty());
        assert_eq!(runs.face_boundary(&mask), (inner, outer));
        assert!(MaskRuns::of(&VoxelMask::empty(grid))
            .bounding_box()
            .is_none());
    }
}
