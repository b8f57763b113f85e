//! A mask on anisotropic voxels resampled to cubes of its smallest spacing, for thinning.
//!
//! The field is the mask's trilinear interpolation, blurred by [1 2 1]/4 twice along each axis (σ ≈ 1 voxel,
//! which rounds off the steps a thick-slice mask leaves at every slice) and cut at 0.5. An airway fills a few
//! per cent of its box at most, so the field is computed row by row only where it can be non-zero: every row
//! keeps the range of x it covers, each blur widens the ranges by one voxel, and the rest of the box is never
//! touched (the buffers are allocated zeroed, so untouched pages cost nothing). Each value is the same sum, in
//! the same order, as the dense definition in this module's tests, so the result is identical to it.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::volume::{MaskRuns, VoxelGrid, VoxelMask};

/// An x range `start..end` of a row; empty when `start >= end`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Span {
    start: u32,
    end: u32,
}

impl Span {
    fn is_empty(self) -> bool {
        self.start >= self.end
    }

    fn hull(self, other: Span) -> Span {
        match (self.is_empty(), other.is_empty()) {
            (true, _) => other,
            (_, true) => self,
            _ => Span {
                start: self.start.min(other.start),
                end: self.end.max(other.end),
            },
        }
    }

    /// One voxel more on each side, within `0..len`.
    fn widened(self, len: usize) -> Span {
        if self.is_empty() {
            return self;
        }
        Span {
            start: self.start.saturating_sub(1),
            end: (self.end + 1).min(len as u32),
        }
    }

    fn range(self) -> std::ops::Range<usize> {
        self.start as usize..self.end.max(self.start) as usize
    }
}

/// Along one axis, for each output coordinate: the source voxel below it and the fraction towards the next.
struct Taps {
    below: Vec<usize>,
    fraction: Vec<f64>,
}

impl Taps {
    fn new(count: usize, first: usize, cube: f64, spacing: f64) -> Self {
        let (mut below, mut fraction) = (Vec::with_capacity(count), Vec::with_capacity(count));
        for c in 0..count {
            let at = first as f64 + (c as f64 * cube) / spacing;
            let b = at.floor();
            below.push(b as usize);
            fraction.push(at - b);
        }
        Self { below, fraction }
    }
}

/// One pass of the [1 2 1]/4 blur at one voxel, outside the grid counting as 0.
#[inline]
fn blur(before: f32, here: f32, after: f32) -> f32 {
    0.25 * before + 0.5 * here + 0.25 * after
}

/// The mask on cubic voxels of its smallest spacing, over its box (plus a voxel), same origin convention;
/// `None` when the mask is empty.
pub fn resample(mask: &VoxelMask) -> Option<VoxelMask> {
    let g = &mask.grid;
    let runs = MaskRuns::of(mask);
    let (lo, grid) = cubic_grid(g, runs.bounding_box()?);
    let (h, dims) = (grid.spacing.x, grid.dims);
    let taps = [0, 1, 2].map(|a| Taps::new(dims[a], lo[a], h, g.spacing[a]));
    let [nx, ny, nz] = dims;
    let slice = nx * ny;

    // Where each source row has inside voxels.
    let mut source_spans = vec![Span::default(); g.dims[1] * g.dims[2]];
    for r in &runs.runs {
        let s = &mut source_spans[r.row];
        *s = s.hull(Span {
            start: r.start as u32,
            end: r.end as u32,
        });
    }

    let mut field = vec![0f32; grid.len()];
    let mut spans = vec![Span::default(); ny * nz];
    // Interpolation and the blur along x and y, one output slice at a time.
    planes(&mut field, &mut spans, slice, ny).for_each(|(k, (plane, plane_spans))| {
        let mut scratch = Vec::new();
        for (j, span) in plane_spans.iter_mut().enumerate() {
            let row = &mut plane[j * nx..(j + 1) * nx];
            *span = interpolate_row(mask, &source_spans, &taps, [j, k], row);
            for _ in 0..2 {
                *span = blur_along_row(row, *span, &mut scratch);
            }
        }
        for _ in 0..2 {
            blur_across_rows(plane, plane_spans, nx);
        }
    });

    // The blur along z, from one buffer to the other and back: a slice needs its neighbours as they were.
    let mut other = vec![0f32; grid.len()];
    for _ in 0..2 {
        let mut widened = vec![Span::default(); ny * nz];
        planes(&mut other, &mut widened, slice, ny).for_each(|(k, (plane, plane_spans))| {
            for (j, span) in plane_spans.iter_mut().enumerate() {
                let at = |kk: usize| spans[j + ny * kk];
                let mut s = at(k);
                if k > 0 {
                    s = s.hull(at(k - 1));
                }
                if k + 1 < nz {
                    s = s.hull(at(k + 1));
                }
                *span = s;
                for i in s.range() {
                    let n = i + nx * j;
                    let before = if k > 0 {
                        field[n + slice * (k - 1)]
                    } else {
                        0.0
                    };
                    let after = if k + 1 < nz {
                        field[n + slice * (k + 1)]
                    } else {
                        0.0
                    };
                    plane[n] = blur(before, field[n + slice * k], after);
                }
            }
        });
        std::mem::swap(&mut field, &mut other);
        spans = widened;
    }
    drop(other);

    let mut out = VoxelMask::empty(grid);
    out.inside
        .par_chunks_mut(slice)
        .zip(field.par_chunks(slice))
        .zip(spans.par_chunks(ny))
        .for_each(|((inside, values), plane_spans)| {
            for (j, span) in plane_spans.iter().enumerate() {
                for i in span.range() {
                    inside[i + nx * j] = values[i + nx * j] >= 0.5;
                }
            }
        });
    Some(out)
}

/// The output slices in parallel, each with its rows' spans.
fn planes<'a>(
    field: &'a mut [f32],
    spans: &'a mut [Span],
    slice: usize,
    ny: usize,
) -> impl IndexedParallelIterator<Item = (usize, (&'a mut [f32], &'a mut [Span]))> {
    field
        .par_chunks_mut(slice)
        .zip(spans.par_chunks_mut(ny))
        .enumerate()
}

/// The grid of cubes of `g`'s smallest spacing over the box `[lo, hi]` (inclusive) plus a voxel each way, same
/// origin convention, and the box's first voxel on `g`.
fn cubic_grid(g: &VoxelGrid, (lo, hi): ([usize; 3], [usize; 3])) -> ([usize; 3], VoxelGrid) {
    let lo = lo.map(|x| x.saturating_sub(1));
    let hi = [0, 1, 2].map(|a| (hi[a] + 1).min(g.dims[a] - 1));
    let h = g.spacing.min();
    let extent = Vector3::from_fn(|a, _| (hi[a] - lo[a]) as f64 * g.spacing[a]);
    let grid = VoxelGrid {
        dims: [0, 1, 2].map(|a| (extent[a] / h).floor() as usize + 1),
        spacing: Vector3::repeat(h),
        origin: g.voxel_to_world(Vector3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64)),
        direction: g.direction,
    };
    (lo, grid)
}

/// The trilinear interpolation of the mask along output row `[j, k]`, written into `row`; returns the span it
/// can be non-zero on.
fn interpolate_row(
    mask: &VoxelMask,
    source_spans: &[Span],
    taps: &[Taps; 3],
    [j, k]: [usize; 2],
    row: &mut [f32],
) -> Span {
    let g = &mask.grid;
    let [sx, sy, sz] = g.dims;
    let (bj, fj) = (taps[1].below[j], taps[1].fraction[j]);
    let (bk, fk) = (taps[2].below[k], taps[2].fraction[k]);
    // The four source rows this row lies between, in the order the dense sum visits them.
    let mut rows = [(0usize, 0f64, 0f64, Span::default()); 4];
    let mut covered = Span::default();
    for (n, (dk, wk)) in [(0, 1.0 - fk), (1, fk)].into_iter().enumerate() {
        for (m, (dj, wj)) in [(0, 1.0 - fj), (1, fj)].into_iter().enumerate() {
            let (jj, kk) = ((bj + dj).min(sy - 1), (bk + dk).min(sz - 1));
            let span = source_spans[jj + sy * kk];
            rows[2 * n + m] = (g.index([0, jj, kk]), wj, wk, span);
            covered = covered.hull(span);
        }
    }
    if covered.is_empty() {
        return Span::default();
    }
    // Output voxels whose two source columns can meet the covered range.
    let below = &taps[0].below;
    let first = below.partition_point(|&b| b + 1 < covered.start as usize);
    let end = below.partition_point(|&b| b < covered.end as usize);
    for (i, value) in row.iter_mut().enumerate().take(end).skip(first) {
        let (bi, fi) = (below[i], taps[0].fraction[i]);
        let mut v = 0.0;
        for &(base, wj, wk, span) in &rows {
            if span.is_empty() {
                continue;
            }
            for (di, wi) in [(0, 1.0 - fi), (1, fi)] {
                let w = wi * wj * wk;
                if w > 0.0 && mask.inside[base + (bi + di).min(sx - 1)] {
                    v += w;
                }
            }
        }
        *value = v as f32;
    }
    Span {
        start: first as u32,
        end: end.max(first) as u32,
    }
}

/// One blur pass along a row that is non-zero only on `span`; returns the widened span.
fn blur_along_row(row: &mut [f32], span: Span, scratch: &mut Vec<f32>) -> Span {
    let wide = span.widened(row.len());
    if wide.is_empty() {
        return wide;
    }
    scratch.clear();
    scratch.extend_from_slice(&row[wide.range()]);
    let start = wide.start as usize;
    let was = |i: usize| scratch.get(i.wrapping_sub(start)).copied().unwrap_or(0.0);
    for i in wide.range() {
        let before = if i > 0 { was(i - 1) } else { 0.0 };
        row[i] = blur(before, was(i), was(i + 1));
    }
    wide
}

/// One blur pass across the rows of a slice (along y), each row non-zero only on its span; widens the spans.
fn blur_across_rows(plane: &mut [f32], spans: &mut [Span], nx: usize) {
    let ny = spans.len();
    // Row j − 1 as it was before this pass, zero outside `before_span`; `here` is all zero between rows.
    let mut before = vec![0f32; nx];
    let mut before_span = Span::default();
    let mut here = vec![0f32; nx];
    let mut previous_own = Span::default();
    for j in 0..ny {
        let own = spans[j];
        let mut s = own.hull(previous_own);
        if j + 1 < ny {
            s = s.hull(spans[j + 1]);
        }
        previous_own = own;
        here[s.range()].copy_from_slice(&plane[j * nx..][s.range()]);
        for i in s.range() {
            let after = if j + 1 < ny {
                plane[(j + 1) * nx + i]
            } else {
                0.0
            };
            plane[j * nx + i] = blur(before[i], here[i], after);
        }
        before[before_span.range()].fill(0.0);
        std::mem::swap(&mut before, &mut here);
        before_span = s;
        spans[j] = s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    /// The resampling as it is defined: every voxel of the box, one pass after the other.
    fn dense(mask: &VoxelMask) -> Option<VoxelMask> {
        let g = &mask.grid;
        let (lo, grid) = cubic_grid(g, mask.bounding_box()?);
        let (h, dims) = (grid.spacing.x, grid.dims);
        let at = |i: usize, j: usize, k: usize| -> f64 {
            let i = i.min(g.dims[0] - 1);
            let j = j.min(g.dims[1] - 1);
            let k = k.min(g.dims[2] - 1);
            f64::from(u8::from(mask.inside[g.index([i, j, k])]))
        };
        let mut field = vec![0f32; grid.len()];
        for k in 0..dims[2] {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let q = Vector3::new(i as f64, j as f64, k as f64) * h;
                    let c = Vector3::from_fn(|a, _| lo[a] as f64 + q[a] / g.spacing[a]);
                    let b = c.map(|x| x.floor());
                    let f = c - b;
                    let (bi, bj, bk) = (b.x as usize, b.y as usize, b.z as usize);
                    let mut v = 0.0;
                    for (dk, wk) in [(0, 1.0 - f.z), (1, f.z)] {
                        for (dj, wj) in [(0, 1.0 - f.y), (1, f.y)] {
                            for (di, wi) in [(0, 1.0 - f.x), (1, f.x)] {
                                let w = wi * wj * wk;
                                if w > 0.0 {
                                    v += w * at(bi + di, bj + dj, bk + dk);
                                }
                            }
                        }
                    }
                    field[grid.index([i, j, k])] = v as f32;
                }
            }
        }
        let strides = [1usize, dims[0], dims[0] * dims[1]];
        for axis in 0..3 {
            for _ in 0..2 {
                let src = field.clone();
                for (n, out) in field.iter_mut().enumerate() {
                    let c = [
                        n % dims[0],
                        (n / dims[0]) % dims[1],
                        n / (dims[0] * dims[1]),
                    ][axis];
                    let before = if c > 0 { src[n - strides[axis]] } else { 0.0 };
                    let after = if c + 1 < dims[axis] {
                        src[n + strides[axis]]
                    } else {
                        0.0
                    };
                    *out = 0.25 * before + 0.5 * src[n] + 0.25 * after;
                }
            }
        }
        let mut out = VoxelMask::empty(grid);
        for (inside, &v) in out.inside.iter_mut().zip(&field) {
            *inside = v >= 0.5;
        }
        Some(out)
    }

    /// Two tilted tubes and a few loose voxels, on the given spacing.
    fn tubes(dims: [usize; 3], spacing: Vector3<f64>) -> VoxelMask {
        let grid = VoxelGrid {
            dims,
            spacing,
            origin: Vector3::new(-3.0, 4.0, 1.5),
            direction: Matrix3::identity(),
        };
        let mut mask = VoxelMask::empty(grid.clone());
        let mut state = 99u64;
        for n in 0..mask.inside.len() {
            let p = grid.position(n) - grid.origin;
            let a = (p.x - 0.4 * p.z - 4.0).hypot(p.y - 6.0 - 0.1 * p.z);
            let b = (p.x - 12.0 + 0.2 * p.z).hypot(p.y - 9.0);
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            mask.inside[n] = a < 2.6 || b < 1.7 || state >> 54 == 0;
        }
        mask
    }

    #[test]
    fn the_row_by_row_field_is_the_dense_one() {
        for spacing in [
            Vector3::new(1.0, 1.0, 2.0),
            Vector3::new(0.55, 0.55, 0.7),
            Vector3::new(0.8, 0.6, 1.25),
        ] {
            let mask = tubes([24, 20, 17], spacing);
            let expected = dense(&mask).unwrap();
            let got = resample(&mask).unwrap();
            assert_eq!(got.grid, expected.grid, "{spacing:?}");
            assert!(expected.count() > 500, "{}", expected.count());
            assert_eq!(got.inside, expected.inside, "{spacing:?}");
        }
        let empty = VoxelMask::empty(tubes([4, 4, 4], Vector3::new(1.0, 1.0, 2.0)).grid);
        assert!(resample(&empty).is_none());
    }
}
