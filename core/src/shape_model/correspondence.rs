//! Stage 5 of the airway model: the same branches in every phase. The tree graphs are matched from the trachea
//! down: a matched branch's children are paired with the other phase's children by direction (the assignment
//! with the smallest total angle, none above a limit), so that topology leads and geometry decides. Branches
//! that cannot be matched in every phase are dropped with their subtrees and reported; the rest are sampled at
//! the same fractions of their length in every phase, which is what makes one shape vector per phase.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::skeleton::centre_line::CentreLine;
use crate::skeleton::AirwaySkeleton;

#[derive(Debug, Clone, Copy)]
pub struct MatchOptions {
    /// Children further apart in direction than this are not the same branch, degrees.
    pub max_angle_deg: f64,
}

impl Default for MatchOptions {
    fn default() -> Self {
        Self {
            max_angle_deg: 40.0,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DroppedBranch {
    /// The branch in the reference phase's skeleton.
    pub branch: usize,
    pub generation: u32,
    /// The phase (index in the input) where it had no match, or where its parent had none.
    pub phase: usize,
    pub reason: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct Correspondence {
    pub reference: usize,
    /// For each kept branch, its id in each phase's skeleton (`matched[b][phase]`), in the reference's order.
    pub matched: Vec<Vec<usize>>,
    /// The same branch as a path of branches in each phase (`paths[b][phase]`): more than one where that
    /// phase's skeleton has an extra junction along it (a spur the pruning kept), which is passed through.
    pub paths: Vec<Vec<Vec<usize>>>,
    /// Junctions passed through this way, over all phases.
    pub junctions_passed: usize,
    pub dropped: Vec<DroppedBranch>,
}

/// The direction a branch leaves its proximal node in: the chord to a point a little way along.
fn heading(skeleton: &AirwaySkeleton, b: usize) -> Vector3<f64> {
    let line = CentreLine::of(&skeleton.branches[b]);
    let reach = (0.5 * line.length()).clamp(0.1, 12.0);
    (line.point(reach) - line.point(0.0))
        .try_normalize(1e-9)
        .unwrap_or_else(Vector3::z)
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
}

/// Pairs `a` (reference children) with `b`; the pairing of least total angle, every pair below the limit.
fn pair_children(
    ra: &AirwaySkeleton,
    a: &[usize],
    rb: &AirwaySkeleton,
    b: &[usize],
    limit: f64,
) -> Vec<Option<usize>> {
    let cost: Vec<Vec<f64>> = a
        .iter()
        .map(|&x| {
            b.iter()
                .map(|&y| angle_deg(&heading(ra, x), &heading(rb, y)))
                .collect()
        })
        .collect();
    let mut best = (f64::INFINITY, vec![None; a.len()]);
    // Few children per node (two, sometimes three): try every assignment.
    fn search(
        i: usize,
        cost: &[Vec<f64>],
        limit: f64,
        used: &mut Vec<bool>,
        current: &mut Vec<Option<usize>>,
        total: f64,
        best: &mut (f64, Vec<Option<usize>>),
    ) {
        if i == cost.len() {
            let matched = current.iter().filter(|c| c.is_some()).count();
            let best_matched = best.1.iter().filter(|c| c.is_some()).count();
            if matched > best_matched || (matched == best_matched && total < best.0) {
                *best = (total, current.clone());
            }
            return;
        }
        for j in 0..cost[i].len() {
            if !used[j] && cost[i][j] <= limit {
                used[j] = true;
                current[i] = Some(j);
                search(i + 1, cost, limit, used, current, total + cost[i][j], best);
                used[j] = false;
                current[i] = None;
            }
        }
        search(i + 1, cost, limit, used, current, total, best);
    }
    if a.len() <= 6 && b.len() <= 6 {
        search(
            0,
            &cost,
            limit,
            &mut vec![false; b.len()],
            &mut vec![None; a.len()],
            0.0,
            &mut best,
        );
    } else {
        // Greedy for unusually wide nodes.
        let mut used = vec![false; b.len()];
        for (i, row) in cost.iter().enumerate() {
            if let Some((j, _)) = row
                .iter()
                .enumerate()
                .filter(|(j, c)| !used[*j] && **c <= limit)
                .min_by(|x, y| x.1.total_cmp(y.1))
            {
                used[j] = true;
                best.1[i] = Some(j);
            }
        }
    }
    best.1.into_iter().map(|m| m.map(|j| b[j])).collect()
}

/// Matches every phase's tree to the reference phase's.
pub fn match_trees(
    skeletons: &[&AirwaySkeleton],
    reference: usize,
    options: &MatchOptions,
) -> Correspondence {
    let r = skeletons[reference];
    let n = r.branches.len();
    // map[phase][reference branch] = branch in that phase
    let mut maps: Vec<Vec<Option<usize>>> = vec![vec![None; n]; skeletons.len()];
    let mut dropped: Vec<DroppedBranch> = Vec::new();
    let mut lost = vec![false; n];
    let mut paths: Vec<Vec<Vec<usize>>> = vec![vec![Vec::new(); n]; skeletons.len()];
    let mut passed = 0;
    for (p, other) in skeletons.iter().enumerate() {
        if other.branches.is_empty() || r.branches.is_empty() {
            continue;
        }
        maps[p][0] = Some(0);
        let mut stack = vec![0usize];
        while let Some(a) = stack.pop() {
            let Some(b) = maps[p][a] else { continue };
            let path = extend(r.branches[a].length_mm, other, b);
            passed += path.len() - 1;
            let last = *path.last().unwrap_or(&b);
            paths[p][a] = path;
            let ca = &r.branches[a].children;
            let cb = &other.branches[last].children;
            let pairs = pair_children(r, ca, other, cb, options.max_angle_deg);
            for (&child, m) in ca.iter().zip(pairs) {
                match m {
                    Some(x) => {
                        maps[p][child] = Some(x);
                        stack.push(child);
                    }
                    None => {
                        // The child and everything below it.
                        let mut sub = vec![child];
                        while let Some(c) = sub.pop() {
                            if !lost[c] {
                                lost[c] = true;
                                dropped.push(DroppedBranch {
                                    branch: c,
                                    generation: r.branches[c].generation,
                                    phase: p,
                                    reason: if c == child {
                                        format!(
                                            "no branch in phase {p} leaves the matched parent within {}° of it",
                                            options.max_angle_deg
                                        )
                                    } else {
                                        format!("its ancestor {child} was not matched in phase {p}")
                                    },
                                });
                            }
                            sub.extend(r.branches[c].children.iter().copied());
                        }
                    }
                }
            }
        }
    }
    let kept: Vec<usize> = (0..n)
        .filter(|&b| !lost[b] && maps.iter().all(|m| m[b].is_some()))
        .collect();
    Correspondence {
        reference,
        matched: kept
            .iter()
            .map(|&b| maps.iter().map(|m| m[b].unwrap_or(0)).collect())
            .collect(),
        paths: kept
            .iter()
            .map(|&b| paths.iter().map(|p| p[b].clone()).collect())
            .collect(),
        junctions_passed: passed,
        dropped,
    }
}

/// The branch `b` of `other`, carried on through junctions while it is much shorter than the reference branch
/// it stands for (`length`) and a child continues its direction: an extra junction on the way, not the end.
fn extend(length: f64, other: &AirwaySkeleton, b: usize) -> Vec<usize> {
    let mut path = vec![b];
    loop {
        let so_far: f64 = path.iter().map(|&x| other.branches[x].length_mm).sum();
        if so_far >= 0.75 * length {
            break;
        }
        let last = *path.last().unwrap_or(&b);
        let line = CentreLine::of(&other.branches[last]);
        let l = line.length();
        let end_dir = (line.point(l) - line.point((l - 6.0).max(0.0)))
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::z);
        let next = other.branches[last]
            .children
            .iter()
            .map(|&c| (c, angle_deg(&end_dir, &heading(other, c))))
            .min_by(|x, y| x.1.total_cmp(&y.1));
        match next {
            Some((c, angle)) if angle <= 35.0 => path.push(c),
            _ => break,
        }
    }
    path
}
