//! Binary clean-up on masks: the largest connected piece, and filling enclosed cavities (background not
//! connected to the outside, as noise leaves inside a lumen).

use crate::volume::{MaskRuns, VoxelMask};

/// Union–find over run ids, with path halving.
struct Pieces {
    parent: Vec<u32>,
}

impl Pieces {
    fn new(n: usize) -> Self {
        Self {
            parent: (0..n as u32).collect(),
        }
    }

    fn root(&mut self, mut x: u32) -> u32 {
        while self.parent[x as usize] != x {
            let up = self.parent[self.parent[x as usize] as usize];
            self.parent[x as usize] = up;
            x = up;
        }
        x
    }

    fn join(&mut self, a: u32, b: u32) {
        let (a, b) = (self.root(a), self.root(b));
        if a != b {
            self.parent[a.max(b) as usize] = a.min(b);
        }
    }
}

/// The face-neighbour rows of `row` (j ± 1, k ± 1) that exist on the grid; `None` for one off the grid.
fn neighbour_rows(dims: [usize; 3], row: usize) -> [Option<usize>; 4] {
    let (ny, nz) = (dims[1], dims[2]);
    let (j, k) = (row % ny, row / ny);
    [
        (j > 0).then(|| row - 1),
        (j + 1 < ny).then(|| row + 1),
        (k > 0).then(|| row - ny),
        (k + 1 < nz).then(|| row + ny),
    ]
}

/// Calls `f(a, b)` for each pair of intervals, one from each sorted, disjoint list, that share an x.
fn for_overlaps(a: &[(usize, usize)], b: &[(usize, usize)], mut f: impl FnMut(usize, usize)) {
    let (mut x, mut y) = (0, 0);
    while x < a.len() && y < b.len() {
        if a[x].0 < b[y].1 && b[y].0 < a[x].1 {
            f(x, y);
        }
        if a[x].1 <= b[y].1 {
            x += 1;
        } else {
            y += 1;
        }
    }
}

/// Keeps only the largest 6-connected piece; returns how many voxels were dropped. Pieces are unions of runs
/// that overlap in x in face-neighbouring rows.
pub fn keep_largest_component(mask: &mut VoxelMask) -> usize {
    let runs = MaskRuns::of(mask);
    let table = runs.rows();
    let spans: Vec<(usize, usize)> = runs.runs.iter().map(|r| (r.start, r.end)).collect();
    let mut pieces = Pieces::new(runs.runs.len());
    for (row, range) in &table {
        // Each pair of rows once: look only at the later neighbours (j + 1, k + 1).
        for next in neighbour_rows(runs.dims, *row)[..]
            .iter()
            .skip(1)
            .step_by(2)
            .flatten()
        {
            let Ok(t) = table.binary_search_by_key(next, |(r, _)| *r) else {
                continue;
            };
            let other = table[t].1.clone();
            for_overlaps(&spans[range.clone()], &spans[other.clone()], |x, y| {
                pieces.join((range.start + x) as u32, (other.start + y) as u32)
            });
        }
    }
    let mut size = vec![0usize; runs.runs.len()];
    for (id, r) in runs.runs.iter().enumerate() {
        let root = pieces.root(id as u32) as usize;
        size[root] += r.end - r.start;
    }
    let Some(best) = (0..size.len()).max_by_key(|&i| (size[i], std::cmp::Reverse(i))) else {
        return 0;
    };
    let nx = runs.dims[0];
    let mut dropped = 0;
    for (id, r) in runs.runs.iter().enumerate() {
        if pieces.root(id as u32) as usize != best {
            mask.inside[r.row * nx + r.start..r.row * nx + r.end].fill(false);
            dropped += r.end - r.start;
        }
    }
    dropped
}

/// Fills background pieces that do not reach the outside of the mask's bounding box (grown by one voxel);
/// returns how many voxels were filled. On runs: the candidates are the background gaps between two inside
/// runs of one row (the stretches before the first run and after the last reach the box's side); a gap next
/// to a row with no inside voxel, or next to the part of a row before its first run or after its last, is
/// outside; gaps that overlap in face-neighbouring rows are one piece, and a piece with any gap outside is
/// outside. What is left is enclosed.
pub fn fill_cavities(mask: &mut VoxelMask) -> usize {
    let runs = MaskRuns::of(mask);
    fill_cavities_of(mask, &runs)
}

/// [`fill_cavities`] with the mask's runs already known.
pub fn fill_cavities_of(mask: &mut VoxelMask, runs: &MaskRuns) -> usize {
    let table = runs.rows();
    // Gaps per row, in the same order as the table.
    let mut gaps: Vec<(usize, usize)> = Vec::new();
    let mut gap_rows: Vec<std::ops::Range<usize>> = Vec::with_capacity(table.len());
    for (_, range) in &table {
        let first = gaps.len();
        for pair in runs.runs[range.clone()].windows(2) {
            gaps.push((pair[0].end, pair[1].start));
        }
        gap_rows.push(first..gaps.len());
    }
    if gaps.is_empty() {
        return 0;
    }
    let mut pieces = Pieces::new(gaps.len());
    let mut outside = vec![false; gaps.len()];
    for (t, (row, _)) in table.iter().enumerate() {
        let mine = gap_rows[t].clone();
        if mine.is_empty() {
            continue;
        }
        for (side, next) in neighbour_rows(runs.dims, *row).into_iter().enumerate() {
            let found = next.and_then(|n| table.binary_search_by_key(&n, |(r, _)| *r).ok());
            let Some(u) = found else {
                // Off the grid or a row with no inside voxel: background end to end, reaching the box's side.
                outside[mine.clone()].iter_mut().for_each(|o| *o = true);
                continue;
            };
            let theirs = &runs.runs[table[u].1.clone()];
            let (first, last) = (theirs[0].start, theirs[theirs.len() - 1].end);
            for g in mine.clone() {
                if gaps[g].0 < first || gaps[g].1 > last {
                    outside[g] = true;
                }
            }
            // Each pair of rows once (the later neighbour, j + 1 or k + 1).
            if side % 2 == 1 {
                let other = gap_rows[u].clone();
                for_overlaps(&gaps[mine.clone()], &gaps[other.clone()], |x, y| {
                    pieces.join((mine.start + x) as u32, (other.start + y) as u32)
                });
            }
        }
    }
    let mut root_outside = vec![false; gaps.len()];
    for (g, &out) in outside.iter().enumerate() {
        if out {
            let r = pieces.root(g as u32) as usize;
            root_outside[r] = true;
        }
    }
    let nx = runs.dims[0];
    let mut filled = 0;
    for (t, (row, _)) in table.iter().enumerate() {
        for g in gap_rows[t].clone() {
            if !root_outside[pieces.root(g as u32) as usize] {
                let (a, b) = gaps[g];
                mask.inside[row * nx + a..row * nx + b].fill(true);
                filled += b - a;
            }
        }
    }
    filled
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::volume::neighbourhood::for_face_neighbours;
    use crate::volume::VoxelGrid;
    use nalgebra::{Matrix3, Vector3};

    fn grid(n: usize) -> VoxelGrid {
        VoxelGrid {
            dims: [n; 3],
            spacing: Vector3::repeat(1.0),
            origin: Vector3::zeros(),
            direction: Matrix3::identity(),
        }
    }

    #[test]
    fn a_hollow_cube_is_filled_and_a_stray_voxel_dropped() {
        let g = grid(9);
        let mut m = VoxelMask::empty(g.clone());
        for k in 1..6 {
            for j in 1..6 {
                for i in 1..6 {
                    let shell = [i, j, k].iter().any(|&x| x == 1 || x == 5);
                    m.inside[g.index([i, j, k])] = shell;
                }
            }
        }
        m.inside[g.index([8, 8, 8])] = true;
        assert_eq!(keep_largest_component(&mut m), 1);
        assert_eq!(fill_cavities(&mut m), 27);
        assert_eq!(m.count(), 125);
    }

    /// The voxel flood the run version replaces: background not 6-connected to the box's outside.
    fn cavities_by_flood(mask: &VoxelMask) -> Vec<usize> {
        let Some((lo, hi)) = mask.bounding_box() else {
            return Vec::new();
        };
        let g = &mask.grid;
        let inside_box =
            |c: [i64; 3]| (0..3).all(|a| c[a] >= lo[a] as i64 - 1 && c[a] <= hi[a] as i64 + 1);
        let on_grid = |c: [i64; 3]| (0..3).all(|a| c[a] >= 0 && c[a] < g.dims[a] as i64);
        let background = |c: [i64; 3]| {
            !on_grid(c) || !mask.inside[g.index([c[0] as usize, c[1] as usize, c[2] as usize])]
        };
        let mut reached = std::collections::HashSet::new();
        let start = [lo[0] as i64 - 1, lo[1] as i64 - 1, lo[2] as i64 - 1];
        let mut stack = vec![start];
        reached.insert(start);
        while let Some(c) = stack.pop() {
            for a in 0..3 {
                for d in [-1, 1] {
                    let mut m = c;
                    m[a] += d;
                    if inside_box(m) && background(m) && reached.insert(m) {
                        stack.push(m);
                    }
                }
            }
        }
        (0..mask.inside.len())
            .filter(|&n| {
                let c = g.coords(n).map(|x| x as i64);
                !mask.inside[n] && inside_box(c) && !reached.contains(&c)
            })
            .collect()
    }

    #[test]
    fn run_filling_and_components_match_a_voxel_flood_on_random_masks() {
        let g = grid(12);
        let mut state = 99u64;
        let mut cavities = 0;
        for trial in 0..40 {
            let mut m = VoxelMask::empty(g.clone());
            let density = 40 + trial;
            for n in 0..m.inside.len() {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                m.inside[n] = (state >> 33) % 100 < density;
            }
            let expected = cavities_by_flood(&m);
            cavities += expected.len();
            let mut filled = m.clone();
            assert_eq!(fill_cavities(&mut filled), expected.len(), "trial {trial}");
            for &n in &expected {
                assert!(filled.inside[n]);
            }
            assert_eq!(filled.count(), m.count() + expected.len());
            // Largest piece by a voxel flood.
            let mut best = Vec::new();
            let mut seen = vec![false; m.inside.len()];
            for s in 0..m.inside.len() {
                if !m.inside[s] || seen[s] {
                    continue;
                }
                let mut piece = vec![s];
                seen[s] = true;
                let mut head = 0;
                while head < piece.len() {
                    let n = piece[head];
                    head += 1;
                    for_face_neighbours(g.dims, n, |q| {
                        if m.inside[q] && !seen[q] {
                            seen[q] = true;
                            piece.push(q);
                        }
                    });
                }
                if piece.len() > best.len() {
                    best = piece;
                }
            }
            let mut kept = m.clone();
            assert_eq!(keep_largest_component(&mut kept), m.count() - best.len());
            assert!(best.iter().all(|&n| kept.inside[n]));
        }
        assert!(
            cavities > 50,
            "the random masks should hold cavities: {cavities}"
        );
    }
}
