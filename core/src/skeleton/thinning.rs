//! Topology-preserving 3-D thinning in the manner of Lee, Kashyap & Chu (CVGIP 1994), the method scikit-image's
//! `skeletonize` uses in 3-D: six directional sub-iterations, each removing border voxels of one side that are
//! simple and not line ends, first chosen in parallel and then re-checked one by one so that removing several
//! together cannot break the topology.
//!
//! A voxel is simple (its removal changes no topology, 26-connected object against 6-connected background) when
//! the object in its 26-neighbourhood is one 26-connected piece and the background in its 18-neighbourhood that
//! touches its faces is one 6-connected piece (Bertrand & Malandain 1994): the same test that Lee's Euler
//! table plus connectivity check make, computed here on bit masks. Within a sub-iteration the re-check goes in
//! order of increasing distance to the outside in millimetres, so that on anisotropic voxels the shallower voxel
//! goes first and the curve stays centred.

use std::sync::OnceLock;

use super::distance_transform::DepthMap;
use crate::progress::{Progress, Stopped};
use crate::volume::{BitVolume, MaskRuns, VoxelMask};

/// Position of a neighbour offset in the 3×3×3 cube; 13 is the centre.
#[cfg(test)]
const fn position(dx: i32, dy: i32, dz: i32) -> usize {
    ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)) as usize
}

struct Masks {
    n6: u32,
    n18: u32,
    n26: u32,
}

fn masks() -> &'static Masks {
    static MASKS: OnceLock<Masks> = OnceLock::new();
    MASKS.get_or_init(|| {
        let coords = |p: usize| {
            [
                (p % 3) as i32 - 1,
                ((p / 3) % 3) as i32 - 1,
                (p / 9) as i32 - 1,
            ]
        };
        let mut m = Masks {
            n6: 0,
            n18: 0,
            n26: 0,
        };
        for p in (0..27).filter(|&p| p != 13) {
            let c = coords(p);
            let nonzero = c.iter().filter(|&&x| x != 0).count();
            m.n26 |= 1 << p;
            if nonzero <= 2 {
                m.n18 |= 1 << p;
            }
            if nonzero == 1 {
                m.n6 |= 1 << p;
            }
        }
        m
    })
}

/// Cube positions with x (resp. y, z) = 0 and = 2, for shifting bit sets without wrapping.
const fn plane(axis: usize, value: usize) -> u32 {
    let mut bits = 0u32;
    let mut p = 0;
    while p < 27 {
        let c = [p % 3, (p / 3) % 3, p / 9];
        if c[axis] == value {
            bits |= 1 << p;
        }
        p += 1;
    }
    bits
}
const X0: u32 = plane(0, 0);
const X2: u32 = plane(0, 2);
const Y0: u32 = plane(1, 0);
const Y2: u32 = plane(1, 2);
const Z0: u32 = plane(2, 0);
const Z2: u32 = plane(2, 2);

/// One step along each axis, both ways, of every position in `p` (bits falling off the cube are dropped).
#[inline]
fn steps(p: u32) -> [u32; 3] {
    [
        ((p & !X2) << 1) | ((p & !X0) >> 1),
        ((p & !Y2) << 3) | ((p & !Y0) >> 3),
        ((p & !Z2) << 9) | ((p & !Z0) >> 9),
    ]
}

/// The positions 26-adjacent to `p`, with `p`: a 3 × 3 × 3 dilation, one axis after the other.
#[inline]
fn dilate26(p: u32) -> u32 {
    let x = p | steps(p)[0];
    let y = x | steps(x)[1];
    y | steps(y)[2]
}

#[inline]
fn dilate6(p: u32) -> u32 {
    let [x, y, z] = steps(p);
    p | x | y | z
}

/// The piece of `set` connected to `seed` (a subset of it) under the adjacency `dilate` gives.
#[inline]
fn grow(seed: u32, set: u32, dilate: fn(u32) -> u32) -> u32 {
    let mut piece = seed;
    loop {
        let grown = dilate(piece) & set;
        if grown == piece {
            return piece;
        }
        piece = grown;
    }
}

/// Is the centre of this neighbourhood (bit p set when position p is object) a simple voxel? The object in the
/// 26-neighbourhood is one 26-connected piece, and the background in the 18-neighbourhood that meets the six
/// faces is one 6-connected piece; both grown as bit sets, a whole layer at a time.
pub fn is_simple(neighbourhood: u32) -> bool {
    let m = masks();
    let object = neighbourhood & m.n26;
    if object == 0 || grow(object & object.wrapping_neg(), object, dilate26) != object {
        return false;
    }
    let background = !neighbourhood & m.n18;
    let faces = background & m.n6;
    if faces == 0 {
        return false;
    }
    let piece = grow(faces & faces.wrapping_neg(), background, dilate6);
    faces & !piece == 0
}

/// The six directional sub-iterations: the face neighbour that must be background.
const DIRECTIONS: [(i32, i32, i32); 6] = [
    (0, 0, 1),
    (0, 0, -1),
    (0, -1, 0),
    (0, 1, 0),
    (1, 0, 0),
    (-1, 0, 0),
];

/// Thins `mask` to curves one voxel thick; `depth` (squared distance to the outside) orders the one-by-one
/// re-check. Returns the skeleton's voxel indices on the mask's grid.
///
/// Works on a bit copy of the mask's box with one voxel of background around it, and keeps a list of the
/// border voxels (those with a background face neighbour): only they can be removed, so each sub-iteration
/// looks at them rather than at the whole object, and a voxel joins the list when a face neighbour goes.
pub fn thin(
    mask: &VoxelMask,
    depth: &DepthMap,
    progress: &Progress<'_>,
) -> Result<Vec<usize>, Stopped> {
    let runs = MaskRuns::of(mask);
    let Some((lo, hi)) = runs.bounding_box() else {
        return Ok(Vec::new());
    };
    let mut img = BitVolume::of_box(&runs, lo, [0, 1, 2].map(|a| hi[a] - lo[a] + 1));
    let pd = img.dims;
    let [gx, gy, _] = mask.grid.dims;
    // Padded row of a grid row, and back.
    let to_padded = |row: usize| {
        let (j, k) = (row % gy, row / gy);
        (j - lo[1] + 1) + pd[1] * (k - lo[2] + 1)
    };
    let to_grid = |row: usize, i: usize| {
        let (j, k) = (row % pd[1], row / pd[1]);
        (i + lo[0] - 1) + gx * ((j + lo[1] - 1) + gy * (k + lo[2] - 1))
    };
    let depth_of = |row: usize, i: usize| depth.at(to_grid(row, i));
    let ny = pd[1];
    let faces = |row: usize, i: usize| {
        [
            (row, i - 1),
            (row, i + 1),
            (row - 1, i),
            (row + 1, i),
            (row - ny, i),
            (row + ny, i),
        ]
    };
    // Border voxels as (depth, row, i); `listed` marks those in the list.
    let mut listed = BitVolume::new(pd);
    let mut border: Vec<(f32, usize, usize)> = Vec::new();
    for r in &runs.runs {
        let row = to_padded(r.row);
        for i in r.start - lo[0] + 1..r.end - lo[0] + 1 {
            if faces(row, i).iter().any(|&(q, x)| !img.get(q, x)) {
                listed.set(row, i, true);
                border.push((depth_of(row, i), row, i));
            }
        }
    }
    // Offsets of the six directions' face neighbour: (row step, x step).
    let side_of =
        |(dx, dy, dz): (i32, i32, i32)| (dy as isize + dz as isize * ny as isize, dx as isize);
    let mut candidates: Vec<(f32, usize, usize)> = Vec::new();
    let mut exposed: Vec<(usize, usize)> = Vec::new();
    loop {
        progress.check()?;
        let mut removed = 0;
        for &direction in &DIRECTIONS {
            let (dr, dx) = side_of(direction);
            candidates.clear();
            for &(d, row, i) in &border {
                if !img.get(row, i) {
                    continue;
                }
                let (sr, si) = ((row as isize + dr) as usize, (i as isize + dx) as usize);
                if img.get(sr, si) {
                    continue;
                }
                let nb = img.neighbourhood(row, i);
                if nb.count_ones() > 1 && is_simple(nb) {
                    candidates.push((d, row, i));
                }
            }
            // The same order as the grid's (row, then x) among equal depths.
            candidates.sort_by(|a, b| a.0.total_cmp(&b.0).then((a.1, a.2).cmp(&(b.1, b.2))));
            for &(_, row, i) in &candidates {
                let nb = img.neighbourhood(row, i);
                if nb.count_ones() > 1 && is_simple(nb) {
                    img.set(row, i, false);
                    removed += 1;
                    for (q, x) in faces(row, i) {
                        if img.get(q, x) && !listed.get(q, x) {
                            listed.set(q, x, true);
                            exposed.push((q, x));
                        }
                    }
                }
            }
            border.extend(exposed.drain(..).map(|(q, x)| (depth_of(q, x), q, x)));
        }
        border.retain(|&(_, row, i)| img.get(row, i));
        if removed == 0 {
            break;
        }
    }
    // Every voxel left, interior ones included should any remain.
    let mut out = Vec::new();
    for row in 0..pd[1] * pd[2] {
        for (w, &word) in img.row_words(row).iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                out.push(to_grid(row, w * 64 + bits.trailing_zeros() as usize));
                bits &= bits - 1;
            }
        }
    }
    out.sort_unstable();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::distance_transform::squared_distance_to_outside;
    use crate::volume::VoxelGrid;
    use nalgebra::{Matrix3, Vector3};

    fn grid(dims: [usize; 3]) -> VoxelGrid {
        VoxelGrid {
            dims,
            spacing: Vector3::repeat(1.0),
            origin: Vector3::zeros(),
            direction: Matrix3::identity(),
        }
    }

    #[test]
    fn simple_points_by_their_textbook_cases() {
        // Alone: not simple (removing it deletes a piece). One neighbour: simple (an end). Between two opposite
        // neighbours on a line: not simple (it would cut the line).
        assert!(!is_simple(0));
        assert!(is_simple(1 << position(1, 0, 0)));
        assert!(!is_simple(1 << position(1, 0, 0) | 1 << position(-1, 0, 0)));
        // Inside a full block: not simple (it would open a cavity).
        assert!(!is_simple(masks().n26));
        // On a flat face of a block: simple.
        let below: u32 = (0..27)
            .filter(|&q| q != 13 && q / 9 <= 1)
            .fold(0, |acc, q| acc | 1 << q);
        assert!(is_simple(below));
    }

    /// Simple-point test by coordinates and a queue, as the textbook states it.
    fn simple_by_flood(nb: u32) -> bool {
        let coords = |p: usize| {
            [
                (p % 3) as i32 - 1,
                ((p / 3) % 3) as i32 - 1,
                (p / 9) as i32 - 1,
            ]
        };
        let pieces = |set: Vec<usize>, six: bool, touch: &dyn Fn(usize) -> bool| {
            let mut left = set.clone();
            let mut count = 0;
            while let Some(s) = left.pop() {
                let mut piece = vec![s];
                let mut head = 0;
                while head < piece.len() {
                    let c = coords(piece[head]);
                    head += 1;
                    let mut k = 0;
                    while k < left.len() {
                        let d = coords(left[k]);
                        let diff: Vec<i32> = (0..3).map(|a| (c[a] - d[a]).abs()).collect();
                        let adjacent =
                            diff.iter().all(|&x| x <= 1) && (!six || diff.iter().sum::<i32>() == 1);
                        if adjacent {
                            piece.push(left.swap_remove(k));
                        } else {
                            k += 1;
                        }
                    }
                }
                if piece.iter().any(|&p| touch(p)) {
                    count += 1;
                }
            }
            count
        };
        let nonzero = |p: usize| coords(p).iter().filter(|&&x| x != 0).count();
        let object: Vec<usize> = (0..27).filter(|&p| p != 13 && nb >> p & 1 == 1).collect();
        let background: Vec<usize> = (0..27)
            .filter(|&p| p != 13 && nb >> p & 1 == 0 && nonzero(p) <= 2)
            .collect();
        pieces(object, false, &|_| true) == 1 && pieces(background, true, &|p| nonzero(p) == 1) == 1
    }

    #[test]
    fn the_bit_set_simple_test_agrees_with_a_flood_by_coordinates() {
        let mut state = 7u64;
        let mut simple = 0;
        for trial in 0..20000 {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let mut nb = (state >> 20) as u32 & ((1 << 27) - 1) & !(1 << 13);
            // Sparse and dense neighbourhoods alike.
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            match trial % 3 {
                0 => nb &= (state >> 22) as u32,
                1 => nb |= (state >> 22) as u32 & !(1 << 13) & ((1 << 27) - 1),
                _ => {}
            }
            assert_eq!(is_simple(nb), simple_by_flood(nb), "{nb:027b}");
            simple += usize::from(is_simple(nb));
        }
        assert!(simple > 1000, "{simple}");
    }

    #[test]
    fn a_solid_bar_thins_to_its_centre_line_and_a_ring_keeps_its_hole() {
        let g = grid([30, 9, 9]);
        let mut bar = VoxelMask::empty(g.clone());
        for n in 0..bar.inside.len() {
            let [i, j, k] = g.coords(n);
            bar.inside[n] = (2..28).contains(&i) && (2..7).contains(&j) && (2..7).contains(&k);
        }
        let skel = thin(&bar, &squared_distance_to_outside(&bar), &Progress::none()).unwrap();
        assert!(skel.len() >= 18, "{}", skel.len());
        for &n in &skel {
            let [_, j, k] = g.coords(n);
            assert!(
                (j as i64 - 4).abs() <= 1 && (k as i64 - 4).abs() <= 1,
                "off centre at {:?}",
                g.coords(n)
            );
        }
        // A square ring: its skeleton is a closed loop, every voxel with two neighbours.
        let g = grid([16, 16, 5]);
        let mut ring = VoxelMask::empty(g.clone());
        for n in 0..ring.inside.len() {
            let [i, j, k] = g.coords(n);
            let outer = (2..14).contains(&i) && (2..14).contains(&j) && (1..4).contains(&k);
            let hole = (5..11).contains(&i) && (5..11).contains(&j);
            ring.inside[n] = outer && !hole;
        }
        let skel = thin(
            &ring,
            &squared_distance_to_outside(&ring),
            &Progress::none(),
        )
        .unwrap();
        let set: std::collections::HashSet<usize> = skel.iter().copied().collect();
        for &n in &skel {
            let mut count = 0;
            crate::volume::neighbourhood::for_26_neighbours(g.dims, n, |m| {
                count += usize::from(set.contains(&m))
            });
            assert!(
                count >= 2,
                "a loop has no ends: {:?} has {count}",
                g.coords(n)
            );
        }
    }
}
