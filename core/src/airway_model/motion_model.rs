//! Stages 5–7 over the phases of one subject: correspondence, the shape model with its measures, and the RBF
//! deformation basis that turns any b into a mesh.

use nalgebra::{Point3, Vector3};

use super::volume_analysis::{AirwayAnalysis, AirwayError};
use crate::deformation::rbf::{spread_subset, Kernel, RbfInterpolant, RbfWeights};
use crate::mesh::triangle_grid::{vertex_distances, TriangleGrid};
use crate::mesh::TriangleMesh;
use crate::model_files::model_report::{
    CorrespondenceReport, Fold, ModeShare, ModelReport, RbfReport,
};
use crate::progress::{Progress, Stopped};
use crate::shape_model::active_shape_model::{align_rigidly, mean_point_distance};
use crate::shape_model::control_points::{self, PointLabel, RingOptions};
use crate::shape_model::correspondence::{self, Correspondence, MatchOptions};
use crate::shape_model::{quality, ShapeModel};
use crate::skeleton::{AirwaySkeleton, SkeletonBranch};

#[derive(Debug, Clone, Copy)]
pub struct ModelOptions {
    /// The phase whose mesh is deformed and whose tree the others are matched to.
    pub reference: usize,
    pub procrustes: bool,
    pub kernel: Kernel,
    /// At most this many control points become RBF centres (spread evenly).
    pub max_rbf_centres: usize,
    pub rings: RingOptions,
    pub matching: MatchOptions,
    pub specificity_samples: usize,
    pub seed: u64,
    /// Branches of the reference phase narrower than this (median radius, mm, as the skeleton measures it)
    /// carry no rings of control points, only their junctions; their surface follows the points around them.
    /// 1.5 mm: on the paper phantom the first mode explains 77 % with every branch, 90 % without these (the
    /// demo phantom, whose branches are wider, 97.8 % and 98.3 %).
    pub min_ring_radius_mm: f64,
}

impl Default for ModelOptions {
    fn default() -> Self {
        Self {
            reference: 0,
            procrustes: false,
            kernel: Kernel::ThinPlate,
            max_rbf_centres: 1200,
            rings: RingOptions::default(),
            matching: MatchOptions::default(),
            specificity_samples: 20,
            seed: 1,
            min_ring_radius_mm: 1.5,
        }
    }
}

/// Per-vertex displacement fields of the reference mesh: deforming to b is `vertex + offset + Σ b_k modes[k]`.
pub struct DeformationBasis {
    pub offset: Vec<Vector3<f64>>,
    pub modes: Vec<Vec<Vector3<f64>>>,
    /// Indices of the control points used as RBF centres.
    pub centres: Vec<usize>,
}

pub struct MotionModel {
    pub model: ShapeModel,
    pub labels: Vec<PointLabel>,
    pub reference: usize,
    /// The phases' shape vectors (after alignment, if any).
    pub shapes: Vec<Vec<f64>>,
    pub reference_mesh: TriangleMesh,
    pub basis: DeformationBasis,
    pub correspondence: Correspondence,
    /// The measures and choices, without the phases' own reports (the pipeline adds those).
    pub report: ModelReport,
}

impl MotionModel {
    /// The reference mesh deformed to shape coefficients `b` (missing ones are 0).
    pub fn deform(&self, b: &[f64]) -> TriangleMesh {
        deform_with(&self.reference_mesh, &self.basis, b)
    }
}

fn to_points(shape: &[f64]) -> Vec<Point3<f64>> {
    shape
        .chunks_exact(3)
        .map(|c| Point3::new(c[0], c[1], c[2]))
        .collect()
}

/// Phase `p`'s skeleton re-cut to the matched branches: branch k is matched branch k (its path joined into one
/// centre line), with the reference's parent links.
fn matched_skeleton(
    skeleton: &AirwaySkeleton,
    reference: &AirwaySkeleton,
    correspondence: &Correspondence,
    p: usize,
) -> AirwaySkeleton {
    let r = correspondence.reference;
    let index_of = |ref_id: usize| {
        correspondence
            .matched
            .iter()
            .position(|ids| ids[r] == ref_id)
    };
    let mut branches: Vec<SkeletonBranch> = correspondence
        .paths
        .iter()
        .enumerate()
        .map(|(k, path)| {
            let parts: Vec<&SkeletonBranch> =
                path[p].iter().map(|&b| &skeleton.branches[b]).collect();
            let mut points: Vec<[f64; 3]> = Vec::new();
            let mut radii = Vec::new();
            for part in &parts {
                let skip = usize::from(!points.is_empty());
                points.extend(part.points.iter().skip(skip));
                radii.extend(part.radii_mm.iter().skip(skip));
            }
            let ref_id = correspondence.matched[k][r];
            SkeletonBranch {
                id: k,
                parent: reference.branches[ref_id].parent.and_then(index_of),
                children: Vec::new(),
                generation: reference.branches[ref_id].generation,
                start_node: parts.first().map_or(0, |b| b.start_node),
                end_node: parts.last().map_or(0, |b| b.end_node),
                length_mm: points
                    .windows(2)
                    .map(|w| (Vector3::from(w[1]) - Vector3::from(w[0])).norm())
                    .sum(),
                points,
                radii_mm: radii,
            }
        })
        .collect();
    for k in 0..branches.len() {
        if let Some(parent) = branches[k].parent {
            branches[parent].children.push(k);
        }
    }
    AirwaySkeleton {
        coordinates: skeleton.coordinates.clone(),
        nodes: skeleton.nodes.clone(),
        branches,
        bifurcations: Vec::new(),
        root_node: skeleton.root_node,
        carina: skeleton.carina,
    }
}

/// The same control points, in the same order, from every phase.
fn shape_vectors(
    analyses: &[AirwayAnalysis],
    correspondence: &Correspondence,
    rings: &RingOptions,
    min_ring_radius_mm: f64,
) -> (Vec<Vec<f64>>, Vec<PointLabel>) {
    let reference = &analyses[correspondence.reference].skeleton;
    let skeletons: Vec<AirwaySkeleton> = (0..analyses.len())
        .map(|p| matched_skeleton(&analyses[p].skeleton, reference, correspondence, p))
        .collect();
    let ref_lengths: Vec<f64> = skeletons[correspondence.reference]
        .branches
        .iter()
        .map(|b| b.length_mm)
        .collect();
    // A terminal branch's tip is where thinning stopped, which varies by millimetres from phase to phase; its
    // rings are placed by distance from its proximal junction.
    let terminal: Vec<bool> = skeletons[correspondence.reference]
        .branches
        .iter()
        .map(|b| b.children.is_empty())
        .collect();
    let fractions: Vec<Vec<f64>> = skeletons[correspondence.reference]
        .branches
        .iter()
        .zip(&terminal)
        .map(|(b, &t)| {
            let mut r = b.radii_mm.clone();
            r.sort_by(f64::total_cmp);
            if r.get(r.len() / 2).is_some_and(|&m| m < min_ring_radius_mm) {
                return Vec::new();
            }
            control_points::ring_fractions(
                b.length_mm,
                rings.spacing_mm,
                control_points::stable_span(b.generation, t),
            )
        })
        .collect();
    let names: Vec<usize> = correspondence
        .matched
        .iter()
        .map(|ids| ids[correspondence.reference])
        .collect();
    let mut labels = Vec::new();
    let shapes = skeletons
        .iter()
        .enumerate()
        .map(|(p, skeleton)| {
            let request: Vec<(usize, Vec<f64>)> = fractions
                .iter()
                .enumerate()
                .map(|(k, f)| {
                    let l_p = skeleton.branches[k].length_mm.max(1e-6);
                    let scale = ref_lengths[k] / l_p;
                    let at: Vec<f64> = if k == 0 {
                        // The trachea's upper end is where the scan stops, not anatomy: measure from the carina
                        // up, in millimetres of the reference phase.
                        f.iter().map(|&x| 1.0 - (1.0 - x) * scale).collect()
                    } else if terminal[k] {
                        f.iter().map(|&x| x * scale).collect()
                    } else {
                        f.clone()
                    };
                    (k, at.into_iter().map(|x| x.clamp(0.0, 1.0)).collect())
                })
                .collect();
            let cp = control_points::control_points(skeleton, &analyses[p].mesh, &request, rings);
            let mut shape: Vec<f64> = cp.points.iter().flat_map(|q| [q.x, q.y, q.z]).collect();
            // Points are named by the reference phase's branch ids and fractions.
            let mut phase_labels: Vec<PointLabel> = cp
                .labels
                .iter()
                .map(|l| PointLabel {
                    branch: names[l.branch],
                    fraction: fractions[l.branch]
                        .iter()
                        .copied()
                        .min_by(|a, b| (a - l.fraction).abs().total_cmp(&(b - l.fraction).abs()))
                        .unwrap_or(l.fraction),
                    ring: l.ring,
                })
                .collect();
            // The tree's junctions: each non-terminal matched branch's distal node (not the tips, nor the
            // trachea's upper end, which is where the scan stops).
            for (k, b) in skeleton
                .branches
                .iter()
                .enumerate()
                .filter(|(k, _)| !terminal[*k])
            {
                shape.extend_from_slice(&skeleton.nodes[b.end_node].position);
                phase_labels.push(PointLabel {
                    branch: names[k],
                    fraction: 1.0,
                    ring: None,
                });
            }
            if p == correspondence.reference {
                labels = phase_labels;
            }
            shape
        })
        .collect();
    (shapes, labels)
}

pub fn build(
    analyses: &[AirwayAnalysis],
    options: &ModelOptions,
    progress: &Progress<'_>,
) -> Result<MotionModel, AirwayError> {
    if analyses.len() < 2 {
        return Err(AirwayError::Model(format!(
            "a motion model needs at least two phases, got {}",
            analyses.len()
        )));
    }
    let reference = options.reference.min(analyses.len() - 1);
    progress.enter("correspondence", 0.0)?;
    let skeletons: Vec<_> = analyses.iter().map(|a| &a.skeleton).collect();
    let correspondence = correspondence::match_trees(&skeletons, reference, &options.matching);
    if correspondence.matched.is_empty() {
        return Err(AirwayError::Model(
            "no branch could be matched across the phases".into(),
        ));
    }
    let (raw_shapes, labels) = shape_vectors(
        analyses,
        &correspondence,
        &options.rings,
        options.min_ring_radius_mm,
    );
    let shapes = if options.procrustes {
        align_rigidly(&raw_shapes)
    } else {
        raw_shapes
    };
    progress.enter("shape model", 0.3)?;
    let model = ShapeModel::fit(&shapes).map_err(|e| AirwayError::Model(e.to_string()))?;

    // The deformation basis on the reference mesh.
    progress.enter("RBF deformation", 0.45)?;
    let reference_points = to_points(&shapes[reference]);
    let centres = spread_subset(&reference_points, options.max_rbf_centres);
    let rbf = RbfInterpolant::new(
        centres.iter().map(|&i| reference_points[i]).collect(),
        options.kernel,
    )
    .map_err(|e| AirwayError::Model(format!("RBF: {e}")))?;
    let field_at_centres = |v: &dyn Fn(usize) -> Vector3<f64>| -> Vec<Vector3<f64>> {
        centres.iter().map(|&i| v(i)).collect()
    };
    let mean = &model.mean;
    let mut fields = vec![field_at_centres(&|i| {
        Vector3::new(mean[3 * i], mean[3 * i + 1], mean[3 * i + 2]) - reference_points[i].coords
    })];
    for mode in &model.modes {
        fields.push(field_at_centres(&|i| {
            Vector3::new(mode[3 * i], mode[3 * i + 1], mode[3 * i + 2])
        }));
    }
    progress.check()?;
    let weights = rbf
        .solve(&fields)
        .map_err(|e| AirwayError::Model(format!("RBF: {e}")))?;
    progress.check()?;
    let reference_mesh = analyses[reference].mesh.clone();
    let mut evaluated = evaluate_in_blocks(&rbf, &weights, &reference_mesh.vertices, progress)?;
    let offset = evaluated.remove(0);
    let basis = DeformationBasis {
        offset,
        modes: evaluated,
        centres: centres.clone(),
    };

    // Measures on the control points and on the surfaces.
    progress.enter("model measures", 0.6)?;
    // The measures call their distances many times, each an RBF solve or a surface distance; once a stop is
    // asked the rest come back as NaN at once and the stop is returned after the call.
    let stopping = || progress.check().is_err();
    // The measures the issue names are for the breathing mode alone.
    let modes_used = 1;
    let generalisation_points = quality::generalisation(&shapes, modes_used, |i, s| {
        mean_point_distance(s, &shapes[i])
    });
    let grids: Vec<TriangleGrid<'_>> = analyses
        .iter()
        .map(|a| TriangleGrid::new(&a.mesh, 1.0))
        .collect();
    let reach = 30.0;
    // A mesh deformed from the reference to a shape vector, through the same interpolant.
    let deform_to = |shape: &[f64]| -> Option<TriangleMesh> {
        let target = to_points(shape);
        let field: Vec<Vector3<f64>> = centres
            .iter()
            .map(|&i| target[i] - reference_points[i])
            .collect();
        let w = rbf.solve(&[field]).ok()?;
        let d = evaluate_in_blocks(&rbf, &w, &reference_mesh.vertices, progress)
            .ok()?
            .remove(0);
        let mut m = reference_mesh.clone();
        for (p, dv) in m.vertices.iter_mut().zip(d) {
            *p += dv;
        }
        Some(m)
    };
    let surface_distance = |m: &TriangleMesh, j: usize| vertex_distances(m, &grids[j], reach, 3).0;
    let generalisation_surface = quality::generalisation(&shapes, modes_used, |i, s| {
        if stopping() {
            return f64::NAN;
        }
        deform_to(s).map_or(f64::NAN, |m| surface_distance(&m, i))
    });
    progress.enter("model measures", 0.8)?;
    let specificity_points = quality::specificity(
        &model,
        shapes.len(),
        modes_used,
        200,
        options.seed,
        |s, j| mean_point_distance(s, &shapes[j]),
    );
    let specificity_surface = quality::specificity(
        &model,
        shapes.len(),
        modes_used,
        options.specificity_samples,
        options.seed,
        |s, j| {
            if stopping() {
                return f64::NAN;
            }
            // A model instance is s̄ + P b, which the basis deforms to exactly.
            let b = model.project(s, usize::MAX);
            surface_distance(&deform_with(&reference_mesh, &basis, &b), j)
        },
    );
    progress.enter("model measures", 0.95)?;
    // Folds: the reference mesh deformed to ±3 σ along each mode.
    let mut folds = Vec::new();
    for (k, v) in model.variances.iter().enumerate() {
        for sign in [-3.0, 3.0] {
            let mut b = vec![0.0; k + 1];
            b[k] = sign * v.sqrt();
            let m = deform_with(&reference_mesh, &basis, &b);
            folds.push(Fold {
                mode: k + 1,
                b_sd: sign,
                folded_triangles: m.folded_against(&reference_mesh),
            });
        }
    }
    progress.check()?;
    progress.report("done", 1.0);
    let explained = model.explained();
    let compactness = quality::compactness(&model);
    let finite = |x: f64| x.is_finite().then_some(x);
    let report = ModelReport {
        phases: analyses.len(),
        reference_phase: reference,
        points: model.points(),
        modes: model
            .variances
            .iter()
            .zip(&explained)
            .map(|(&variance, &explained)| ModeShare {
                variance,
                explained,
            })
            .collect(),
        compactness,
        generalisation_mm: generalisation_points.and_then(finite),
        generalisation_surface_mm: generalisation_surface.and_then(finite),
        specificity_mm: finite(specificity_points),
        specificity_surface_mm: finite(specificity_surface),
        measures_modes: modes_used,
        training_b: model.training_b.clone(),
        correspondence: CorrespondenceReport {
            branches_matched: correspondence.matched.len(),
            junctions_passed: correspondence.junctions_passed,
            branches_dropped: correspondence.dropped.len(),
            dropped: correspondence.dropped.clone(),
        },
        rbf: RbfReport {
            kernel: options.kernel,
            centres: centres.len(),
            folds,
        },
        choices: vec![
            format!("trees matched to phase {reference}'s from the trachea down, children paired by the least total angle (at most {}°)", options.matching.max_angle_deg),
            format!("rings of {} points every {} mm (at the same fractions of each matched branch in every phase), plus the tree's nodes; branches under {} mm median radius (a lumen a few voxels across, whose rings trace the mesh's staircase more than the airway: on the paper phantom they put 16 % of the variance in a second mode) carry only their nodes", options.rings.points_per_ring, options.rings.spacing_mm, options.min_ring_radius_mm),
            if options.procrustes { "rigid Procrustes alignment before PCA".to_string() } else { "no Procrustes alignment: the phases share the scanner's coordinates, and the rigid part of the motion is modelled".to_string() },
            "PCA by the eigen-decomposition of the phases' Gram matrix (the SVD of the data)".to_string(),
            format!("generalisation and specificity with {modes_used} mode(s), on the control points and on the surfaces (reference mesh deformed by the RBF, distance from its vertices to each phase's own mesh)"),
            format!("{:?} RBF on {} control points chosen by farthest-point sampling", options.kernel, centres.len()),
        ],
        phase_reports: Vec::new(),
    };
    Ok(MotionModel {
        model,
        labels,
        reference,
        shapes,
        reference_mesh,
        basis,
        correspondence,
        report,
    })
}

/// The interpolant's fields at `points`, a block of vertices at a time with a stop checked between: on a chest
/// CT's mesh (a million vertices, 1200 centres) the whole evaluation takes seconds.
fn evaluate_in_blocks(
    rbf: &RbfInterpolant,
    weights: &RbfWeights,
    points: &[Point3<f64>],
    progress: &Progress<'_>,
) -> Result<Vec<Vec<Vector3<f64>>>, Stopped> {
    const BLOCK: usize = 50_000;
    let mut fields: Vec<Vec<Vector3<f64>>> = Vec::new();
    for block in points.chunks(BLOCK) {
        progress.check()?;
        let part = rbf.evaluate(weights, block);
        if fields.is_empty() {
            fields = part;
        } else {
            for (field, more) in fields.iter_mut().zip(part) {
                field.extend(more);
            }
        }
    }
    if fields.is_empty() {
        fields = rbf.evaluate(weights, points);
    }
    Ok(fields)
}

fn deform_with(mesh: &TriangleMesh, basis: &DeformationBasis, b: &[f64]) -> TriangleMesh {
    let mut out = mesh.clone();
    for (v, p) in out.vertices.iter_mut().enumerate() {
        let mut d = basis.offset[v];
        for (k, field) in basis.modes.iter().enumerate() {
            d += field[v] * b.get(k).copied().unwrap_or(0.0);
        }
        *p += d;
    }
    out
}
