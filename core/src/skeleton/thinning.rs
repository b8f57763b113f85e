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
use crate::volume::VoxelMask;

/// Position of a neighbour offset in the 3×3×3 cube; 13 is the centre.
const fn position(dx: i32, dy: i32, dz: i32) -> usize {
    ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)) as usize
}

struct Masks {
    adj26: [u32; 27],
    adj6: [u32; 27],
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
            adj26: [0; 27],
            adj6: [0; 27],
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
            for q in (0..27).filter(|&q| q != 13 && q != p) {
                let d = coords(q);
                let diff: Vec<i32> = (0..3).map(|a| (c[a] - d[a]).abs()).collect();
                if diff.iter().all(|&x| x <= 1) {
                    m.adj26[p] |= 1 << q;
                    if diff.iter().sum::<i32>() == 1 {
                        m.adj6[p] |= 1 << q;
                    }
                }
            }
        }
        m
    })
}

/// Number of pieces of `set` under adjacency `adj`, counting only those that meet `touch`.
fn components(set: u32, adj: &[u32; 27], touch: u32) -> u32 {
    let mut left = set;
    let mut count = 0;
    while left != 0 {
        let mut piece = left & left.wrapping_neg();
        loop {
            let mut grown = piece;
            let mut bits = piece;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                grown |= adj[b] & set;
            }
            if grown == piece {
                break;
            }
            piece = grown;
        }
        left &= !piece;
        if piece & touch != 0 {
            count += 1;
        }
    }
    count
}

/// Is the centre of this neighbourhood (bit p set when position p is object) a simple voxel?
pub fn is_simple(neighbourhood: u32) -> bool {
    let m = masks();
    let object = neighbourhood & m.n26;
    if components(object, &m.adj26, m.n26) != 1 {
        return false;
    }
    let background = !neighbourhood & m.n18;
    components(background, &m.adj6, m.n6) == 1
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

/// Thins `mask` to curves one voxel thick; `depth` (any per-voxel order key, e.g. squared distance to the
/// outside) orders the one-by-one re-check. Returns the skeleton's voxel indices on the mask's grid.
pub fn thin(mask: &VoxelMask, depth: &DepthMap) -> Vec<usize> {
    let Some((lo, hi)) = mask.bounding_box() else {
        return Vec::new();
    };
    // A copy of the box with one voxel of background around it: neighbours never leave the array.
    let pd = [0, 1, 2].map(|a| hi[a] - lo[a] + 3);
    let (sx, sy) = (1isize, pd[0] as isize);
    let sz = (pd[0] * pd[1]) as isize;
    let to_grid = |p: usize| {
        let (i, j, k) = (p % pd[0], (p / pd[0]) % pd[1], p / (pd[0] * pd[1]));
        mask.grid
            .index([i + lo[0] - 1, j + lo[1] - 1, k + lo[2] - 1])
    };
    let mut img = vec![false; pd.iter().product()];
    let mut object: Vec<usize> = Vec::new();
    for k in 1..pd[2] - 1 {
        for j in 1..pd[1] - 1 {
            for i in 1..pd[0] - 1 {
                let p = i + pd[0] * (j + pd[1] * k);
                if mask.inside[to_grid(p)] {
                    img[p] = true;
                    object.push(p);
                }
            }
        }
    }
    let mut offsets = [0isize; 27];
    for (q, o) in offsets.iter_mut().enumerate() {
        let (dx, dy, dz) = (
            (q % 3) as isize - 1,
            ((q / 3) % 3) as isize - 1,
            (q / 9) as isize - 1,
        );
        *o = dx * sx + dy * sy + dz * sz;
    }
    let neighbourhood = |img: &[bool], p: usize| {
        let mut bits = 0u32;
        for (q, &o) in offsets.iter().enumerate() {
            if q != 13 && img[(p as isize + o) as usize] {
                bits |= 1 << q;
            }
        }
        bits
    };
    let mut candidates = Vec::new();
    loop {
        let mut removed = 0;
        for &(dx, dy, dz) in &DIRECTIONS {
            let side = offsets[position(dx, dy, dz)];
            candidates.clear();
            for &p in &object {
                if !img[p] || img[(p as isize + side) as usize] {
                    continue;
                }
                let nb = neighbourhood(&img, p);
                if nb.count_ones() > 1 && is_simple(nb) {
                    candidates.push(p);
                }
            }
            candidates.sort_by(|&a, &b| {
                depth
                    .at(to_grid(a))
                    .total_cmp(&depth.at(to_grid(b)))
                    .then(a.cmp(&b))
            });
            for &p in &candidates {
                let nb = neighbourhood(&img, p);
                if nb.count_ones() > 1 && is_simple(nb) {
                    img[p] = false;
                    removed += 1;
                }
            }
        }
        object.retain(|&p| img[p]);
        if removed == 0 {
            break;
        }
    }
    let mut out: Vec<usize> = object.into_iter().map(to_grid).collect();
    out.sort_unstable();
    out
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

    #[test]
    fn a_solid_bar_thins_to_its_centre_line_and_a_ring_keeps_its_hole() {
        let g = grid([30, 9, 9]);
        let mut bar = VoxelMask::empty(g.clone());
        for n in 0..bar.inside.len() {
            let [i, j, k] = g.coords(n);
            bar.inside[n] = (2..28).contains(&i) && (2..7).contains(&j) && (2..7).contains(&k);
        }
        let skel = thin(&bar, &squared_distance_to_outside(&bar));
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
        let skel = thin(&ring, &squared_distance_to_outside(&ring));
        let set: std::collections::HashSet<usize> = skel.iter().copied().collect();
        for &n in &skel {
            let mut count = 0;
            crate::segmentation::morphology::for_26_neighbours(g.dims, n, |m| {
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
