//! From skeleton voxels to the airway tree: end points and junctions as nodes (touching junction voxels are one
//! node), the voxel curves between them as branches; loops broken by keeping the widest spanning tree; spurs
//! pruned; the tree rooted at the trachea's upper end, generations counted from there, the carina being the
//! trachea's lower node.

use std::collections::{HashMap, HashSet, VecDeque};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::volume::neighbourhood::for_26_neighbours;
use crate::volume::VoxelMask;

#[derive(Debug, Clone, Copy)]
pub struct PruningOptions {
    /// A terminal branch shorter than this many times the radius at its junction is a spur…
    pub relative_length: f64,
    /// …or shorter than this, mm…
    pub min_length_mm: f64,
    /// …or leaves its parent's direction by more than this angle, degrees…
    pub spur_angle_deg: f64,
    /// …and is shorter than this many times the radius at its junction.
    pub spur_relative_length: f64,
}

impl Default for PruningOptions {
    fn default() -> Self {
        Self {
            relative_length: 1.5,
            min_length_mm: 3.0,
            spur_angle_deg: 60.0,
            spur_relative_length: 3.5,
        }
    }
}

/// What a node of the tree is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NodeKind {
    /// The trachea's upper end.
    Root,
    /// Two or more children.
    Bifurcation,
    /// A branch's distal tip.
    End,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SkeletonNode {
    pub id: usize,
    pub position: [f64; 3],
    /// Inscribed radius at the node, mm.
    pub radius_mm: f64,
    pub kind: NodeKind,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SkeletonBranch {
    pub id: usize,
    pub parent: Option<usize>,
    pub children: Vec<usize>,
    /// 0 for the trachea, 1 for the main bronchi, …
    pub generation: u32,
    pub start_node: usize,
    pub end_node: usize,
    /// The centre line from the proximal node to the distal one, mm.
    pub points: Vec<[f64; 3]>,
    /// Inscribed radius at each point, mm.
    pub radii_mm: Vec<f64>,
    pub length_mm: f64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Bifurcation {
    /// The node's id.
    pub id: usize,
    pub position: [f64; 3],
    /// The generation of the branch that divides here: 0 at the carina.
    pub generation: u32,
    /// The dividing branch and its children.
    pub parent_branch: usize,
    pub child_branches: Vec<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AirwaySkeleton {
    pub coordinates: String,
    pub nodes: Vec<SkeletonNode>,
    pub branches: Vec<SkeletonBranch>,
    pub bifurcations: Vec<Bifurcation>,
    pub root_node: usize,
    /// The carina's node, when the trachea divides.
    pub carina: Option<usize>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SkeletonReport {
    pub skeleton_voxels: usize,
    pub branches: usize,
    pub bifurcations: Vec<Bifurcation>,
    pub total_length_mm: f64,
    pub spurs_pruned: usize,
    pub loops_broken: usize,
    /// Skeleton pieces not connected to the trachea's (dropped), in voxels.
    pub detached_voxels: usize,
    pub max_generation: u32,
    pub choices: Vec<String>,
}

/// How far below the highest end point another end may lie and still be taken for the trachea's, mm.
const ROOT_BAND_MM: f64 = 15.0;

/// An edge of the working graph.
#[derive(Debug, Clone)]
struct Edge {
    a: usize,
    b: usize,
    /// Voxel centres from node a's side to node b's, excluding the nodes.
    path: Vec<Vector3<f64>>,
    radii: Vec<f64>,
    alive: bool,
}

#[derive(Debug, Clone)]
struct Node {
    position: Vector3<f64>,
    radius: f64,
    alive: bool,
}

struct Graph {
    nodes: Vec<Node>,
    edges: Vec<Edge>,
    /// Per node, every edge that has ever ended at it (dead ones and ones since moved included).
    touching: Vec<Vec<usize>>,
}

impl Graph {
    fn new(nodes: Vec<Node>, edges: Vec<Edge>) -> Self {
        let mut touching = vec![Vec::new(); nodes.len()];
        for (e, edge) in edges.iter().enumerate() {
            touching[edge.a].push(e);
            touching[edge.b].push(e);
        }
        Self {
            nodes,
            edges,
            touching,
        }
    }

    /// The live edges at node `n`, ascending.
    fn incident(&self, n: usize) -> Vec<usize> {
        let mut out: Vec<usize> = self.touching[n]
            .iter()
            .copied()
            .filter(|&e| self.edges[e].alive && (self.edges[e].a == n || self.edges[e].b == n))
            .collect();
        out.sort_unstable();
        out.dedup();
        out
    }

    /// The edge's centre line from node a to node b, both nodes included.
    fn polyline(&self, e: usize) -> Vec<Vector3<f64>> {
        let edge = &self.edges[e];
        let mut pts = vec![self.nodes[edge.a].position];
        pts.extend(edge.path.iter().copied());
        pts.push(self.nodes[edge.b].position);
        pts
    }

    fn length(&self, e: usize) -> f64 {
        self.polyline(e)
            .windows(2)
            .map(|w| (w[1] - w[0]).norm())
            .sum()
    }

    /// Edges between each node and `root` (usize::MAX where unreachable).
    fn hops_from(&self, root: usize) -> Vec<usize> {
        let mut hops = vec![usize::MAX; self.nodes.len()];
        hops[root] = 0;
        let mut queue = VecDeque::from([root]);
        while let Some(n) = queue.pop_front() {
            for e in self.incident(n) {
                let far = if self.edges[e].a == n {
                    self.edges[e].b
                } else {
                    self.edges[e].a
                };
                if hops[far] == usize::MAX {
                    hops[far] = hops[n] + 1;
                    queue.push_back(far);
                }
            }
        }
        hops
    }

    /// The point `distance` mm along edge `e` from its node `from` (or its far node, if shorter).
    fn point_from(&self, e: usize, from: usize, distance: f64) -> Vector3<f64> {
        let mut pts = self.polyline(e);
        if self.edges[e].a != from {
            pts.reverse();
        }
        let mut left = distance;
        for w in pts.windows(2) {
            let step = (w[1] - w[0]).norm();
            if step >= left {
                return w[0] + (w[1] - w[0]) * (left / step.max(1e-12));
            }
            left -= step;
        }
        pts[pts.len() - 1]
    }

    fn mean_radius(&self, e: usize) -> f64 {
        let edge = &self.edges[e];
        if edge.radii.is_empty() {
            0.5 * (self.nodes[edge.a].radius + self.nodes[edge.b].radius)
        } else {
            edge.radii.iter().sum::<f64>() / edge.radii.len() as f64
        }
    }

    /// Joins the two edges at every live node with exactly two, so that branches run junction to junction.
    fn merge_through(&mut self, keep: usize) {
        loop {
            let mut merged = false;
            for n in 0..self.nodes.len() {
                if !self.nodes[n].alive || n == keep {
                    continue;
                }
                let inc = self.incident(n);
                if inc.len() != 2 || inc[0] == inc[1] {
                    continue;
                }
                let (e1, e2) = (inc[0], inc[1]);
                // Orient e1 to end at n and e2 to start at n.
                let mut first = self.edges[e1].clone();
                if first.a == n {
                    first.path.reverse();
                    first.radii.reverse();
                    std::mem::swap(&mut first.a, &mut first.b);
                }
                let mut second = self.edges[e2].clone();
                if second.b == n {
                    second.path.reverse();
                    second.radii.reverse();
                    std::mem::swap(&mut second.a, &mut second.b);
                }
                if first.a == second.b {
                    // A loop through n alone: leave it to the spanning tree.
                    continue;
                }
                first.path.push(self.nodes[n].position);
                first.radii.push(self.nodes[n].radius);
                first.path.extend(second.path);
                first.radii.extend(second.radii);
                first.b = second.b;
                self.touching[second.b].push(e1);
                self.edges[e1] = first;
                self.edges[e2].alive = false;
                self.nodes[n].alive = false;
                merged = true;
            }
            if !merged {
                break;
            }
        }
    }
}

/// Builds the tree from skeleton voxels. `squared_depth` is the squared distance to the outside, mm², per
/// grid voxel (the radius the skeleton carries).
pub fn build(
    mask: &VoxelMask,
    skeleton: &[usize],
    squared_depth: &super::distance_transform::DepthMap,
    pruning: &PruningOptions,
) -> Option<(AirwaySkeleton, SkeletonReport)> {
    let grid = &mask.grid;
    let half_voxel = grid.spacing.mean() / 2.0;
    let radius_at = |n: usize| (f64::from(squared_depth.at(n)).sqrt() - half_voxel).max(half_voxel);
    let set: HashSet<usize> = skeleton.iter().copied().collect();
    let degree = |n: usize| {
        let mut d = 0;
        for_26_neighbours(grid.dims, n, |m| d += usize::from(set.contains(&m)));
        d
    };
    // Node voxels (not exactly two neighbours), grouped into touching clusters.
    let node_voxels: Vec<usize> = skeleton
        .iter()
        .copied()
        .filter(|&n| degree(n) != 2)
        .collect();
    let mut cluster_of: HashMap<usize, usize> = HashMap::new();
    let mut nodes: Vec<Node> = Vec::new();
    let node_set: HashSet<usize> = node_voxels.iter().copied().collect();
    for &start in &node_voxels {
        if cluster_of.contains_key(&start) {
            continue;
        }
        let id = nodes.len();
        let mut members = vec![start];
        cluster_of.insert(start, id);
        let mut head = 0;
        while head < members.len() {
            let v = members[head];
            head += 1;
            for_26_neighbours(grid.dims, v, |m| {
                if node_set.contains(&m) && !cluster_of.contains_key(&m) {
                    cluster_of.insert(m, id);
                    members.push(m);
                }
            });
        }
        let position = members
            .iter()
            .map(|&v| grid.position(v))
            .sum::<Vector3<f64>>()
            / members.len() as f64;
        let radius = members.iter().map(|&v| radius_at(v)).fold(0.0, f64::max);
        nodes.push(Node {
            position,
            radius,
            alive: true,
        });
    }
    if nodes.is_empty() {
        return None;
    }
    // Trace the curves between nodes.
    let mut edges: Vec<Edge> = Vec::new();
    let mut visited: HashSet<usize> = HashSet::new();
    let mut direct: HashSet<(usize, usize)> = HashSet::new();
    for &v in &node_voxels {
        let from = cluster_of[&v];
        let mut next = Vec::new();
        for_26_neighbours(grid.dims, v, |m| {
            if set.contains(&m) {
                next.push(m);
            }
        });
        for w in next {
            if let Some(&to) = cluster_of.get(&w) {
                if to != from && direct.insert((from.min(to), from.max(to))) {
                    edges.push(Edge {
                        a: from,
                        b: to,
                        path: Vec::new(),
                        radii: Vec::new(),
                        alive: true,
                    });
                }
                continue;
            }
            if visited.contains(&w) {
                continue;
            }
            let (mut prev, mut cur) = (v, w);
            let mut path = Vec::new();
            let mut radii = Vec::new();
            let end = loop {
                visited.insert(cur);
                path.push(grid.position(cur));
                radii.push(radius_at(cur));
                let mut onward = None;
                let mut at_node = None;
                for_26_neighbours(grid.dims, cur, |m| {
                    if m == prev || !set.contains(&m) {
                        return;
                    }
                    if let Some(&c) = cluster_of.get(&m) {
                        at_node = Some(c);
                    } else if !visited.contains(&m) {
                        onward = Some(m);
                    }
                });
                match (at_node, onward) {
                    (Some(c), _) if path.len() > 1 || c != from => break Some(c),
                    (_, Some(m)) => {
                        prev = cur;
                        cur = m;
                    }
                    (Some(c), None) => break Some(c),
                    (None, None) => break None,
                }
            };
            if let Some(to) = end {
                if to != from || path.len() > 2 {
                    edges.push(Edge {
                        a: from,
                        b: to,
                        path,
                        radii,
                        alive: true,
                    });
                }
            }
        }
    }
    let mut g = Graph::new(nodes, edges);
    let mut choices = Vec::new();

    // Root: the highest end point (the trachea's upper end), else the highest node.
    let ends: Vec<usize> = (0..g.nodes.len())
        .filter(|&n| g.incident(n).len() == 1)
        .collect();
    let highest = |list: &[usize]| {
        list.iter()
            .copied()
            .max_by(|&a, &b| g.nodes[a].position.z.total_cmp(&g.nodes[b].position.z))
    };
    let top = highest(&ends).or_else(|| highest(&(0..g.nodes.len()).collect::<Vec<_>>()))?;
    // Of the ends nearly as high as the highest, the widest: a scan cut through the trachea (a chest crop, a
    // scan that starts below the larynx) cuts upper-lobe bronchi at the same slice, and the trachea is the
    // widest airway there is. Measured along the end's branch: at a cut end the inscribed radius is the
    // distance to the scan's edge.
    let branch_width = |n: usize| {
        g.incident(n).first().map_or(g.nodes[n].radius, |&e| {
            let mut r = g.edges[e].radii.clone();
            r.sort_by(f64::total_cmp);
            r.get(r.len() / 2).copied().unwrap_or(g.nodes[n].radius)
        })
    };
    let top_z = g.nodes[top].position.z;
    let root = ends
        .iter()
        .copied()
        .filter(|&n| g.nodes[n].position.z >= top_z - ROOT_BAND_MM)
        .max_by(|&a, &b| branch_width(a).total_cmp(&branch_width(b)))
        .unwrap_or(top);

    // Loops: keep the maximum spanning tree by mean radius (Kruskal), from the root's piece only.
    let mut order: Vec<usize> = (0..g.edges.len()).collect();
    order.sort_by(|&a, &b| g.mean_radius(b).total_cmp(&g.mean_radius(a)));
    let mut parent: Vec<usize> = (0..g.nodes.len()).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    let mut loops_broken = 0;
    for e in order {
        let (ra, rb) = (
            find(&mut parent, g.edges[e].a),
            find(&mut parent, g.edges[e].b),
        );
        if ra == rb {
            g.edges[e].alive = false;
            loops_broken += 1;
        } else {
            parent[ra] = rb;
        }
    }
    let root_set = find(&mut parent, root);
    let mut detached_voxels = 0;
    for n in 0..g.nodes.len() {
        if find(&mut parent, n) != root_set {
            g.nodes[n].alive = false;
        }
    }
    for e in 0..g.edges.len() {
        if g.edges[e].alive && !g.nodes[g.edges[e].a].alive {
            g.edges[e].alive = false;
            detached_voxels += g.edges[e].path.len();
        }
    }
    choices.push(format!(
        "skeleton voxels with other than two neighbours are nodes (touching ones merged); {loops_broken} loops \
         broken by keeping the widest spanning tree; {detached_voxels} voxels not connected to the trachea dropped"
    ));
    g.merge_through(root);

    // Spurs: the shortest too-short terminal branch at each junction, round after round.
    let mut pruned = 0;
    let mut twins = 0;
    loop {
        let hops = g.hops_from(root);
        let mut cut: HashMap<usize, (f64, usize)> = HashMap::new();
        for e in 0..g.edges.len() {
            if !g.edges[e].alive {
                continue;
            }
            let (a, b) = (g.edges[e].a, g.edges[e].b);
            let (da, db) = (g.incident(a).len(), g.incident(b).len());
            let (tip, junction) = if da == 1 && db >= 3 {
                (a, b)
            } else if db == 1 && da >= 3 {
                (b, a)
            } else {
                continue;
            };
            if tip == root {
                continue;
            }
            let length = g.length(e);
            // The radius of the airway the spur leaves: the widest other branch at the junction, along its
            // length (a spur's junction node often sits off the centre, where the inscribed ball is small).
            let local = g
                .incident(junction)
                .into_iter()
                .filter(|&o| o != e)
                .map(|o| g.mean_radius(o))
                .fold(g.nodes[junction].radius, f64::max);
            let limit = (pruning.relative_length * local).max(pruning.min_length_mm);
            // A spur also shows by its direction: it leaves the airway across it, towards the wall, where a
            // real child runs on at a branching angle (measured on the phantom: spurs 63–121° from the
            // parent's direction, real children at most 53°), and it stays short.
            let parent_dir = g
                .incident(junction)
                .into_iter()
                .filter(|&o| o != e)
                .find(|&o| {
                    let far = if g.edges[o].a == junction {
                        g.edges[o].b
                    } else {
                        g.edges[o].a
                    };
                    hops[far] < hops[junction]
                })
                .map(|o| g.nodes[junction].position - g.point_from(o, junction, 5.0));
            let heading = g.point_from(e, junction, 5.0) - g.nodes[junction].position;
            let across =
                parent_dir.is_some_and(|d| d.angle(&heading).to_degrees() > pruning.spur_angle_deg);
            let spur = length < limit || (across && length < pruning.spur_relative_length * local);
            if spur && cut.get(&junction).is_none_or(|&(l, _)| length < l) {
                cut.insert(junction, (length, e));
            }
        }
        // Twin tips: a junction whose two terminal branches end within a couple of radii of each other is a
        // flat or forked end of one tube (thinning leaves a fork where a thin tube's end is not round), not a
        // bifurcation, whose children diverge; the shorter arm goes.
        for n in 0..g.nodes.len() {
            if !g.nodes[n].alive || cut.contains_key(&n) {
                continue;
            }
            let inc = g.incident(n);
            let terminal: Vec<(usize, usize)> = inc
                .iter()
                .filter_map(|&e| {
                    let other = if g.edges[e].a == n {
                        g.edges[e].b
                    } else {
                        g.edges[e].a
                    };
                    (other != root && g.incident(other).len() == 1).then_some((e, other))
                })
                .collect();
            if inc.len() != 3 || terminal.len() != 2 {
                continue;
            }
            let gap = (g.nodes[terminal[0].1].position - g.nodes[terminal[1].1].position).norm();
            let local = inc
                .iter()
                .map(|&e| g.mean_radius(e))
                .fold(g.nodes[n].radius, f64::max);
            if gap < 2.5 * local {
                let shorter = if g.length(terminal[0].0) <= g.length(terminal[1].0) {
                    terminal[0].0
                } else {
                    terminal[1].0
                };
                cut.insert(n, (g.length(shorter), shorter));
                twins += 1;
            }
        }
        if cut.is_empty() {
            break;
        }
        for (_, (_, e)) in cut {
            g.edges[e].alive = false;
            let (a, b) = (g.edges[e].a, g.edges[e].b);
            for n in [a, b] {
                if g.incident(n).is_empty() {
                    g.nodes[n].alive = false;
                }
            }
            pruned += 1;
        }
        g.merge_through(root);
    }
    choices.push(format!(
        "{pruned} spurs pruned: terminal branches shorter than {} × the radius at their junction or {} mm, or \
         leaving their parent's direction by more than {}° and shorter than {} × that radius, and \
         the shorter arm of {twins} twin tips (two terminal branches ending within 2.5 junction radii of each other)",
        pruning.relative_length,
        pruning.min_length_mm,
        pruning.spur_angle_deg,
        pruning.spur_relative_length
    ));

    // Root the tree and number it.
    let mut node_id: HashMap<usize, usize> = HashMap::new();
    let mut out_nodes: Vec<SkeletonNode> = Vec::new();
    let mut out_branches: Vec<SkeletonBranch> = Vec::new();
    let mut add_node = |n: usize, g: &Graph, out_nodes: &mut Vec<SkeletonNode>| -> usize {
        *node_id.entry(n).or_insert_with(|| {
            out_nodes.push(SkeletonNode {
                id: out_nodes.len(),
                position: g.nodes[n].position.into(),
                radius_mm: g.nodes[n].radius,
                kind: NodeKind::End,
            });
            out_nodes.len() - 1
        })
    };
    let root_id = add_node(root, &g, &mut out_nodes);
    // (graph node, branch arriving at it, generation of branches leaving it)
    let mut queue = VecDeque::from([(root, None::<usize>, 0u32)]);
    let mut used_edges: HashSet<usize> = HashSet::new();
    while let Some((n, arriving, generation)) = queue.pop_front() {
        for e in g.incident(n) {
            if !used_edges.insert(e) {
                continue;
            }
            let edge = &g.edges[e];
            let (far, mut path, mut radii) = if edge.a == n {
                (edge.b, edge.path.clone(), edge.radii.clone())
            } else {
                let mut p = edge.path.clone();
                let mut r = edge.radii.clone();
                p.reverse();
                r.reverse();
                (edge.a, p, r)
            };
            let start_node = add_node(n, &g, &mut out_nodes);
            let end_node = add_node(far, &g, &mut out_nodes);
            path.insert(0, g.nodes[n].position);
            radii.insert(0, g.nodes[n].radius);
            path.push(g.nodes[far].position);
            radii.push(g.nodes[far].radius);
            let id = out_branches.len();
            out_branches.push(SkeletonBranch {
                id,
                parent: arriving,
                children: Vec::new(),
                generation,
                start_node,
                end_node,
                length_mm: path.windows(2).map(|w| (w[1] - w[0]).norm()).sum(),
                points: path.iter().map(|p| (*p).into()).collect(),
                radii_mm: radii,
            });
            if let Some(p) = arriving {
                out_branches[p].children.push(id);
            }
            queue.push_back((far, Some(id), generation + 1));
        }
    }
    let refined = refine_junctions(&mut out_nodes, &mut out_branches, mask);
    choices.push(format!(
        "{refined} junctions moved to the point nearest the centre lines of their branches (lines fitted beyond \
         the junction's own radius, where thinning leaves the curves straight)"
    ));
    smooth_centre_lines(&mut out_branches);
    out_nodes[root_id].kind = NodeKind::Root;
    let mut bifurcations = Vec::new();
    for b in &out_branches {
        if b.children.len() >= 2 {
            out_nodes[b.end_node].kind = NodeKind::Bifurcation;
            bifurcations.push(Bifurcation {
                id: b.end_node,
                position: out_nodes[b.end_node].position,
                generation: b.generation,
                parent_branch: b.id,
                child_branches: b.children.clone(),
            });
        }
    }
    let carina = out_branches
        .first()
        .filter(|b| b.children.len() >= 2)
        .map(|b| b.end_node);
    let total_length_mm = out_branches.iter().map(|b| b.length_mm).sum();
    let max_generation = out_branches.iter().map(|b| b.generation).max().unwrap_or(0);
    let report = SkeletonReport {
        skeleton_voxels: skeleton.len(),
        branches: out_branches.len(),
        bifurcations: bifurcations.clone(),
        total_length_mm,
        spurs_pruned: pruned,
        loops_broken,
        detached_voxels,
        max_generation,
        choices,
    };
    Some((
        AirwaySkeleton {
            coordinates: "CT LPS mm".into(),
            nodes: out_nodes,
            branches: out_branches,
            bifurcations,
            root_node: root_id,
            carina,
        },
        report,
    ))
}

/// Thinning puts a junction where the largest ball fits, which at a Y lies off the point where the branches'
/// centre lines meet, by up to about a radius. Each junction is moved to the least-squares point nearest the
/// lines fitted to its branches' centre lines, from one to four junction radii away from it: each line through
/// the centroids of the lumen's cross-sections there (one voxel thick), refitted three times.
fn refine_junctions(
    nodes: &mut [SkeletonNode],
    branches: &mut [SkeletonBranch],
    mask: &VoxelMask,
) -> usize {
    let mut moved = 0;
    #[allow(clippy::needless_range_loop)]
    // n is a node id that branches refer to, not only an index
    for n in 0..nodes.len() {
        let arriving: Vec<usize> = (0..branches.len())
            .filter(|&b| branches[b].end_node == n)
            .collect();
        let leaving: Vec<usize> = (0..branches.len())
            .filter(|&b| branches[b].start_node == n)
            .collect();
        if arriving.len() + leaving.len() < 3 {
            continue;
        }
        let at = Vector3::from(nodes[n].position);
        let r = nodes[n].radius_mm.max(0.5);
        let mut normal = nalgebra::Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        let mut lines = 0;
        for (b, from_end) in arriving
            .iter()
            .map(|&b| (b, true))
            .chain(leaving.iter().map(|&b| (b, false)))
        {
            let mut pts: Vec<Vector3<f64>> = branches[b]
                .points
                .iter()
                .map(|&p| Vector3::from(p))
                .collect();
            if from_end {
                pts.reverse();
            }
            let length: f64 = branches[b].length_mm;
            // From one junction radius (clear of the junction's own bulge) to four (or most of a short branch).
            let (near, far) = (r.min(0.3 * length), (4.0 * r).min(0.6 * length));
            let run: Vec<Vector3<f64>> = pts
                .iter()
                .copied()
                .filter(|p| {
                    let d = (p - at).norm();
                    d >= near && d <= far
                })
                .collect();
            if run.len() < 3 {
                continue;
            }
            let (mut centre, mut d) = principal_axis(&run);
            // The voxel curve sits up to half a voxel off the centre; the lumen's own voxels around the line
            // do not.
            let mut radii: Vec<f64> = branches[b].radii_mm.clone();
            radii.sort_by(f64::total_cmp);
            // Wide enough that the lumen's edge, not this cylinder, bounds each cross-section.
            let rho = radii[radii.len() / 2] + mask.grid.spacing.max();
            let t_of = |p: &Vector3<f64>, c: &Vector3<f64>, d: &Vector3<f64>| (p - c).dot(d);
            for _ in 0..3 {
                let t_junction = t_of(&at, &centre, &d);
                let sign = if t_of(&run[run.len() - 1], &centre, &d) >= t_junction {
                    1.0
                } else {
                    -1.0
                };
                // Cross-section centroids of the lumen in slabs one voxel thick along the line, and the line
                // through them.
                let step = mask.grid.spacing.min();
                let slabs = ((far - near) / step).floor().max(1.0) as usize;
                let mut sums = vec![(Vector3::zeros(), 0usize); slabs];
                let ends = [near, far].map(|x| centre + d * (t_junction + sign * x));
                for p in voxels_near_segment(mask, &centre, &d, rho, ends, |p| {
                    let t = sign * (t_of(p, &centre, &d) - t_junction);
                    t >= near && t < far
                }) {
                    let t = sign * (t_of(&p, &centre, &d) - t_junction);
                    let k = (((t - near) / step) as usize).min(slabs - 1);
                    sums[k].0 += p;
                    sums[k].1 += 1;
                }
                let centroids: Vec<Vector3<f64>> = sums
                    .iter()
                    .filter(|s| s.1 >= 3)
                    .map(|s| s.0 / s.1 as f64)
                    .collect();
                if centroids.len() < 3 {
                    break;
                }
                let (c, dir) = principal_axis(&centroids);
                centre = c;
                d = dir;
            }
            let proj = nalgebra::Matrix3::identity() - d * d.transpose();
            normal += proj;
            rhs += proj * centre;
            lines += 1;
        }
        if lines < 3 {
            continue;
        }
        let Some(x) = normal.try_inverse().map(|inv| inv * rhs) else {
            continue;
        };
        // A fit that lands far away (nearly parallel branches) is worse than the voxel junction.
        if (x - at).norm() > 2.0 * r {
            continue;
        }
        nodes[n].position = x.into();
        for &b in &arriving {
            if let Some(last) = branches[b].points.last_mut() {
                *last = x.into();
            }
        }
        for &b in &leaving {
            if let Some(first) = branches[b].points.first_mut() {
                *first = x.into();
            }
        }
        moved += 1;
    }
    for b in branches.iter_mut() {
        b.length_mm = b
            .points
            .windows(2)
            .map(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm())
            .sum();
    }
    moved
}

/// Centroid and principal direction of points.
fn principal_axis(points: &[Vector3<f64>]) -> (Vector3<f64>, Vector3<f64>) {
    let centre = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let cov = points
        .iter()
        .map(|p| (p - centre) * (p - centre).transpose())
        .sum::<nalgebra::Matrix3<f64>>();
    let eig = cov.symmetric_eigen();
    let d = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    (centre, d)
}

/// Positions of the mask's voxels within `radius` of the line through `centre` along `d` that `keep` accepts.
fn voxels_near_segment(
    mask: &VoxelMask,
    centre: &Vector3<f64>,
    d: &Vector3<f64>,
    radius: f64,
    ends: [Vector3<f64>; 2],
    keep: impl Fn(&Vector3<f64>) -> bool,
) -> Vec<Vector3<f64>> {
    let g = &mask.grid;
    let reach = 4.0 * radius + 8.0;
    let lo = g.world_to_voxel(centre - Vector3::repeat(reach));
    let hi = g.world_to_voxel(centre + Vector3::repeat(reach));
    // Only the voxels within `radius` of the segment between `ends` can be kept: its box, grown by the radius
    // and a voxel, cut down the search (every corner mapped, for grids not aligned with the patient axes).
    let pad = Vector3::repeat(radius + g.spacing.max());
    let (wlo, whi) = (ends[0].inf(&ends[1]) - pad, ends[0].sup(&ends[1]) + pad);
    let mut tight = [(f64::INFINITY, f64::NEG_INFINITY); 3];
    for c in 0..8 {
        let corner = Vector3::new(
            if c & 1 == 0 { wlo.x } else { whi.x },
            if c & 2 == 0 { wlo.y } else { whi.y },
            if c & 4 == 0 { wlo.z } else { whi.z },
        );
        let v = g.world_to_voxel(corner);
        for a in 0..3 {
            tight[a] = (tight[a].0.min(v[a]), tight[a].1.max(v[a]));
        }
    }
    let range = |a: usize| {
        let (x, y) = (
            lo[a].min(hi[a]).max(tight[a].0).floor().max(0.0),
            lo[a].max(hi[a]).min(tight[a].1).ceil(),
        );
        (x as usize)..((y.max(0.0) as usize + 1).min(g.dims[a]))
    };
    let mut out = Vec::new();
    for k in range(2) {
        for j in range(1) {
            for i in range(0) {
                let n = g.index([i, j, k]);
                if !mask.inside[n] {
                    continue;
                }
                let p = g.position(n);
                let v = p - centre;
                if (v - d * v.dot(d)).norm() <= radius && keep(&p) {
                    out.push(p);
                }
            }
        }
    }
    out
}

/// A moving average over five points (about ±2.5 mm on 1 mm voxels), twice, with the nodes held: the voxel
/// curve's zigzag is not the airway's.
fn smooth_centre_lines(branches: &mut [SkeletonBranch]) {
    for b in branches.iter_mut() {
        let n = b.points.len();
        if n < 5 {
            continue;
        }
        for _ in 0..2 {
            let pts: Vec<Vector3<f64>> = b.points.iter().map(|&p| p.into()).collect();
            let radii = b.radii_mm.clone();
            for i in 1..n - 1 {
                let w = 2.min(i).min(n - 1 - i);
                let span = (i - w)..=(i + w);
                let count = (2 * w + 1) as f64;
                b.points[i] = (span.clone().map(|j| pts[j]).sum::<Vector3<f64>>() / count).into();
                b.radii_mm[i] = span.map(|j| radii[j]).sum::<f64>() / count;
            }
        }
        b.length_mm = b
            .points
            .windows(2)
            .map(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm())
            .sum();
    }
}
