//! The airway stages against the phantom's ground truth: segmentation, skeleton and mesh measured on CT phases
//! the phantom rasterised, compared with the solid it rasterised them from.

use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
use carina_core::segmentation::{self, SegmentationOptions};
use carina_core::volume::VoxelMask;
use carina_core::CtVolume;

struct Phase {
    ct: CtVolume,
    geometry: AirwayGeometry,
    lumen: VoxelMask,
    vessel: VoxelMask,
}

fn phase(seed: u64, n: usize) -> Phase {
    let spec = Spec::of(Preset::Demo);
    let tree = phantom::airway_tree(seed, &spec);
    let field = phantom::breathing_field(&tree);
    let grid = phantom::ct_grid(&tree, &spec);
    let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[n]);
    let geometry = AirwayGeometry::at(&tree, &field, b1);
    let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 77 + n as u64);
    let (lumen, vessel) = ct_phase::true_masks(&geometry, &grid);
    Phase {
        ct,
        geometry,
        lumen,
        vessel,
    }
}

#[test]
fn segmentation_finds_the_true_lumen_without_leaking() {
    for n in [0, 2] {
        let p = phase(5, n);
        let (mask, report) = segmentation::segment_airway(
            &p.ct,
            &SegmentationOptions::default(),
            &carina_core::progress::Progress::none(),
        )
        .unwrap();
        // The report's count is kept as voxels are added, not counted: it must agree with the mask.
        assert_eq!(report.voxels, mask.count());
        let dice = mask.dice(&p.lumen);
        let in_vessels = mask
            .inside
            .iter()
            .zip(&p.vessel.inside)
            .filter(|(&a, &b)| a && b)
            .count();
        eprintln!(
            "phase {n}: Dice {dice:.4}, {} ml vs true {} ml, {in_vessels} voxels in vessels, {} leaks undone\n{}",
            mask.volume_ml(),
            p.lumen.volume_ml(),
            report.leaks_undone,
            report.choices.join("\n")
        );
        // Measured 0.9918 and 0.9916: twice that error.
        assert!(dice >= 0.983, "phase {n}: Dice {dice}");
        assert_eq!(in_vessels, 0, "phase {n}: the mask entered a vessel");
        // The seed is in the trachea: inside the true lumen, above the carina.
        let seed = report.trachea.as_ref().unwrap();
        let probe = p.geometry.probe(&seed.position_mm.into());
        assert!(probe.lumen < 0.0 && probe.branch == 0, "{probe:?}");
        // The two halves give the same mask as the whole; a start off the grid is an error, not a panic.
        let options = SegmentationOptions::default();
        let mut start = segmentation::find_start(&p.ct, &options).unwrap();
        assert_eq!(
            segmentation::segment_from(
                &p.ct,
                &start,
                &options,
                &carina_core::progress::Progress::none()
            )
            .unwrap()
            .0,
            mask
        );
        start.seed = p.ct.voxels().len();
        let err = segmentation::segment_from(
            &p.ct,
            &start,
            &options,
            &carina_core::progress::Progress::none(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("outside the grid"), "{err}");
    }
}

#[test]
fn skeleton_and_mesh_match_the_true_tree_and_surface() {
    use carina_core::mesh::{lumen_field, taubin};
    use carina_core::skeleton::{self, PruningOptions};
    use nalgebra::Point3;
    let spec = Spec::of(Preset::Demo);
    let tree = phantom::airway_tree(5, &spec);
    let field = phantom::breathing_field(&tree);
    let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[0]);
    let p = phase(5, 0);
    let (mask, seg) = segmentation::segment_airway(
        &p.ct,
        &SegmentationOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    let t0 = std::time::Instant::now();
    let (skel, report) = skeleton::skeletonize(
        &mask,
        &PruningOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    eprintln!("skeleton in {:?}: {:#?}", t0.elapsed(), report.choices);
    let truth: Vec<Point3<f64>> = tree
        .bifurcations()
        .map(|b| b.end + field.displacement(&b.end, b1))
        .collect();
    let mut found = 0;
    let mut worst_bifurcation = 0.0f64;
    for (n, t) in truth.iter().enumerate() {
        let d = skel
            .bifurcations
            .iter()
            .map(|b| (Point3::from(b.position) - t).norm())
            .fold(f64::INFINITY, f64::min);
        worst_bifurcation = worst_bifurcation.max(d);
        found += usize::from(d <= 1.5);
        if d > 1.5 {
            let b = tree.bifurcations().nth(n).unwrap();
            let kids: Vec<String> = b
                .children
                .iter()
                .map(|&c| {
                    format!(
                        "{} len {:.1} r {:.1}",
                        c,
                        tree.branches[c].length(),
                        tree.branches[c].radius
                    )
                })
                .collect();
            eprintln!("true bifurcation {n} (branch {} r {:.1}): nearest detected {d:.2} mm; children {kids:?}", b.id, b.radius);
        }
    }
    eprintln!(
        "{found}/{} found; {} branches, {} detected bifurcations, {} true branches, length {:.0} mm",
        truth.len(),
        skel.branches.len(),
        skel.bifurcations.len(),
        tree.branches.len(),
        report.total_length_mm
    );
    // No spurious branch: every detected terminal branch ends near a true distal end (the tip falls short of
    // it by about a radius, where thinning stops).
    let true_ends: Vec<Point3<f64>> = tree
        .branches
        .iter()
        .filter(|b| b.children.is_empty())
        .map(|b| b.end + field.displacement(&b.end, b1))
        .collect();
    for b in skel.branches.iter().filter(|b| b.children.is_empty()) {
        let tip = Point3::from(skel.nodes[b.end_node].position);
        let gap = true_ends
            .iter()
            .map(|e| (e - tip).norm())
            .fold(f64::INFINITY, f64::min);
        assert!(
            gap <= 6.0,
            "branch {} ({:.1} mm long) ends {gap:.1} mm from any true end",
            b.id,
            b.length_mm
        );
    }
    assert_eq!(skel.branches.len(), tree.branches.len());
    let t0 = std::time::Instant::now();
    let f = lumen_field::from_ct(&p.ct, &mask, seg.air_level_hu.unwrap());
    let mut mesh = f.surface(&mask.grid);
    let raw = mesh
        .vertices
        .iter()
        .map(|v| p.geometry.lumen_distance(v).abs())
        .sum::<f64>()
        / mesh.vertices.len() as f64;
    taubin::smooth(&mut mesh, &Default::default());
    let topo = mesh.topology();
    let mean = mesh
        .vertices
        .iter()
        .map(|v| p.geometry.lumen_distance(v).abs())
        .sum::<f64>()
        / mesh.vertices.len() as f64;
    eprintln!(
        "mesh in {:?}: {topo:?}, mean distance raw {raw:.3} smoothed {mean:.3}",
        t0.elapsed()
    );
    // Measured: 0.052 mm, one piece, χ = 2; every bifurcation, the worst 0.55 mm off.
    assert!(topo.watertight && topo.manifold, "{topo:?}");
    assert!(
        topo.components == 1 && topo.euler_characteristic == 2,
        "{topo:?}"
    );
    assert!(mean <= 0.1, "mesh {mean} mm from the true surface");
    assert_eq!(found, truth.len(), "bifurcations within 1.5 mm");
    assert!(
        worst_bifurcation <= 1.1,
        "a bifurcation {worst_bifurcation} mm off"
    );
}

#[test]
fn the_motion_model_of_six_phases_captures_the_breathing() {
    use carina_core::airway_model::{self, AirwayInput, AirwayOptions, ModelOptions};
    use carina_core::shape_model::respiratory_phase::PhaseFromSensor;
    use nalgebra::{Point3, Vector3};
    let spec = Spec::of(Preset::Demo);
    let tree = phantom::airway_tree(5, &spec);
    let field = phantom::breathing_field(&tree);
    let t0 = std::time::Instant::now();
    let phases: Vec<Phase> = (0..6).map(|n| phase(5, n)).collect();
    let analyses: Vec<_> = phases
        .iter()
        .map(|p| {
            airway_model::analyse(
                AirwayInput::Ct(&p.ct),
                &AirwayOptions::default(),
                &carina_core::progress::Progress::none(),
            )
            .unwrap()
        })
        .collect();
    eprintln!("six phases analysed in {:?}", t0.elapsed());
    let t0 = std::time::Instant::now();
    let model = airway_model::build(
        &analyses,
        &ModelOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    eprintln!(
        "model in {:?}: {}",
        t0.elapsed(),
        serde_json::to_string_pretty(&model.report).unwrap()
    );
    let true_b1: Vec<f64> = phantom::CT_PHASES
        .iter()
        .map(|&ph| phantom::phase_b1(&spec, ph))
        .collect();

    // Correspondence: each matched bifurcation is the same true bifurcation in all six phases.
    let truth_ids: Vec<usize> = tree.bifurcations().map(|b| b.id).collect();
    for ids in &model.correspondence.matched {
        let mut seen = Vec::new();
        for (p, a) in analyses.iter().enumerate() {
            let b = &a.skeleton.branches[ids[p]];
            if b.children.len() < 2 {
                continue;
            }
            let pos = Point3::from(a.skeleton.nodes[b.end_node].position);
            let nearest = truth_ids
                .iter()
                .min_by(|&&x, &&y| {
                    let d = |id: usize| {
                        let e = tree.branches[id].end;
                        (e + field.displacement(&e, true_b1[p]) - pos).norm()
                    };
                    d(x).total_cmp(&d(y))
                })
                .copied();
            seen.push(nearest);
        }
        assert!(
            seen.windows(2).all(|w| w[0] == w[1]),
            "branch {ids:?} meets different bifurcations: {seen:?}"
        );
    }
    assert_eq!(model.correspondence.dropped.len(), 0);

    // The first mode is the breathing; one mode reconstructs a held-out phase within 1 mm.
    let explained = model.model.explained();
    // Measured: 98.3 %, 0.14 mm on the points and 0.06 mm on the surfaces; twice those errors.
    assert!(
        explained[0] >= 0.966,
        "first mode explains {}",
        explained[0]
    );
    let g = model.report.generalisation_mm.unwrap();
    assert!(g <= 0.3, "generalisation {g}");
    let gs = model.report.generalisation_surface_mm.unwrap();
    assert!(gs <= 0.12, "surface generalisation {gs}");

    // The RBF-deformed mesh against the true surface of each phase.
    for (p, ph) in phases.iter().enumerate() {
        let b = model.model.project(&model.shapes[p], 1);
        let mesh = model.deform(&b);
        let mean = mesh
            .vertices
            .iter()
            .map(|v| ph.geometry.lumen_distance(v).abs())
            .sum::<f64>()
            / mesh.vertices.len() as f64;
        eprintln!(
            "phase {p}: b1 {:.3} (true {:.3}), deformed mesh to true surface {mean:.3} mm",
            b[0], true_b1[p]
        );
        // Measured 0.060–0.097 mm.
        assert!(mean <= 0.2, "phase {p}: {mean}");
    }

    // The model's files read back as what was written, and deformation.bin deforms as the model does.
    {
        use carina_core::model_files::{
            DeformationFile, ModelReport, ShapeModelFile, VersionedJson,
        };
        let sources: Vec<String> = (0..6).map(|n| format!("phase-{n}.nii.gz")).collect();
        let file = ShapeModelFile::of(&model, &sources);
        let back = ShapeModelFile::from_json("shape_model.json", &file.to_json()).unwrap();
        assert_eq!(back, file);
        let bin = DeformationFile::of(&model.reference_mesh, &model.basis).encode();
        let read = DeformationFile::decode("deformation.bin", &bin, &back.deformation).unwrap();
        let b = [
            2.0 * back.deformation.b_sd[0],
            -0.5 * back.deformation.b_sd[1],
        ];
        let (ours, theirs) = (model.deform(&b), read.deform(&b));
        assert_eq!(ours.triangles, theirs.triangles);
        let worst = ours
            .vertices
            .iter()
            .zip(&theirs.vertices)
            .map(|(a, b)| (a - b).norm())
            .fold(0.0, f64::max);
        assert!(worst < 1e-3, "deformation.bin is {worst} mm off the model");
        let report = ModelReport::from_json("report.json", &model.report.to_json()).unwrap();
        assert_eq!(
            serde_json::to_value(&report).unwrap(),
            serde_json::to_value(&model.report).unwrap()
        );
    }

    // Eq. 4: b1 from the reference sensor on the balloon, against the truth over a breath.
    let fit = {
        let b: Vec<f64> = model.model.training_b.iter().map(|x| x[0]).collect();
        let (mx, my) = (
            true_b1.iter().sum::<f64>() / 6.0,
            b.iter().sum::<f64>() / 6.0,
        );
        let slope = true_b1
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - mx) * (y - my))
            .sum::<f64>()
            / true_b1.iter().map(|x| (x - mx).powi(2)).sum::<f64>();
        move |truth: f64| my + slope * (truth - mx)
    };
    // The sensor as an Aurora reports it: 0.4 mm RMS of noise (the phantom's figure), seeded.
    use rand::SeedableRng;
    use rand_distr::{Distribution, Normal};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let noise = Normal::new(0.0, 0.4 / 3f64.sqrt()).unwrap();
    let mut sensor_at = |b1: f64| {
        let p = tree.carina() + Vector3::new(0.0, -6.0, -14.0);
        p + field.displacement(&p, b1) + Vector3::from_fn(|_, _| noise.sample(&mut rng))
    };
    // A second of readings held still during each CT phase, averaged, calibrates the offset and scale.
    let calibration: Vec<(Point3<f64>, f64)> = true_b1
        .iter()
        .zip(&model.model.training_b)
        .map(|(&t, b)| {
            let mean = (0..40).map(|_| sensor_at(t).coords).sum::<Vector3<f64>>() / 40.0;
            (Point3::from(mean), b[0])
        })
        .collect();
    let typical = sensor_at(2.5);
    let phase = PhaseFromSensor::new(&model.model, &typical, &calibration, &[]).unwrap();
    // Two breaths at 40 Hz, with a dropout.
    let truth_at = |t: f64| {
        spec.amplitude * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * t / spec.period).cos())
    };
    let samples: Vec<(f64, Option<Point3<f64>>)> = (0..(2.0 * spec.period * 40.0) as usize)
        .map(|k| {
            let t = k as f64 / 40.0;
            (t, (k % 97 != 5).then(|| sensor_at(truth_at(t))))
        })
        .collect();
    let series = phase.series(&samples, 0.4);
    let range = (fit(spec.amplitude) - fit(0.0)).abs();
    let errors: Vec<f64> = series
        .iter()
        .filter_map(|&(t, b)| b.map(|b| (b - fit(truth_at(t))).abs() / range))
        .collect();
    assert_eq!(
        series.iter().filter(|s| s.1.is_none()).count(),
        samples.iter().filter(|s| s.1.is_none()).count()
    );
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let worst = errors.iter().copied().fold(0.0, f64::max);
    eprintln!(
        "Eq. 4 with 0.4 mm sensor noise, 0.4 s window: RMS {:.2} %, worst {:.2} % of the range",
        100.0 * rms,
        100.0 * worst
    );
    // Measured: RMS 1.6 %, worst 4.9 %.
    assert!(rms <= 0.032, "RMS error {rms} of the range");
    assert!(worst <= 0.05, "worst error {worst} of the range");
}

#[test]
fn anisotropic_voxels_2_mm_slices() {
    use carina_core::skeleton::{self, PruningOptions};
    use carina_core::volume::{VoxelGrid, Voxels};
    use nalgebra::{Matrix3, Point3, Vector3};
    // The 1 mm phantom with pairs of slices averaged: 1 × 1 × 2 mm voxels, as a thick-slice scanner gives.
    let p = phase(5, 0);
    let [nx, ny, nz] = p.ct.dims();
    let Voxels::I16(v) = p.ct.voxels() else {
        panic!("the phantom is int16")
    };
    let nz2 = nz / 2;
    let thick: Vec<i16> = (0..nx * ny * nz2)
        .map(|n| {
            let (ij, k) = (n % (nx * ny), n / (nx * ny));
            ((i32::from(v[ij + nx * ny * 2 * k]) + i32::from(v[ij + nx * ny * (2 * k + 1)])) / 2)
                as i16
        })
        .collect();
    let origin = Vector3::from(p.ct.origin()) + Vector3::new(0.0, 0.0, 0.5);
    let ct = CtVolume::new(
        [nx, ny, nz2],
        [1.0, 1.0, 2.0],
        origin.into(),
        Matrix3::identity(),
        Voxels::I16(thick),
    )
    .unwrap();
    let (mask, _) = segmentation::segment_airway(
        &ct,
        &SegmentationOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    // Truth on this grid: the voxels more than half air (centre inside the lumen, to within the slab's partial
    // volume).
    let grid = VoxelGrid::of(&ct);
    let mut truth = VoxelMask::empty(grid.clone());
    for n in 0..truth.inside.len() {
        let c = Point3::from(grid.position(n));
        let inside = [-0.5, 0.5]
            .iter()
            .filter(|&&dz| p.geometry.lumen_distance(&(c + Vector3::new(0.0, 0.0, dz))) <= 0.0)
            .count();
        truth.inside[n] = inside == 2;
    }
    let dice = mask.dice(&truth);
    let (skel, _) = skeleton::skeletonize(
        &mask,
        &PruningOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    let spec = Spec::of(Preset::Demo);
    let tree = phantom::airway_tree(5, &spec);
    let found = tree
        .bifurcations()
        .filter(|b| {
            skel.bifurcations
                .iter()
                .any(|d| (Point3::from(d.position) - b.end).norm() <= 2.0)
        })
        .count();
    let total = tree.bifurcations().count();
    eprintln!(
        "2 mm slices: Dice {dice:.3}, {found}/{total} bifurcations within 2 mm, {} branches",
        skel.branches.len()
    );
    // Measured: Dice 0.974, 30/31 bifurcations, 61 branches for the true 63 (77 with thinning on the thick
    // slices directly).
    assert!(dice >= 0.948, "Dice {dice}");
    assert!(found + 2 >= total, "{found}/{total}");
    assert!(
        (59..=65).contains(&skel.branches.len()),
        "{} branches for the true 63",
        skel.branches.len()
    );
}

/// The real CT samples are not chests: the pipeline must stop at segmentation and say why, not grow an airway
/// from bowel gas.
#[test]
fn real_abdominal_ct_stops_with_the_reason() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct/totalseg_example_ct_sm.nii.gz");
    let ct = carina_core::formats::nifti::read(&path, &Default::default())
        .unwrap()
        .volume;
    let err = segmentation::segment_airway(
        &ct,
        &SegmentationOptions::default(),
        &carina_core::progress::Progress::none(),
    )
    .expect_err("an abdomen has no trachea")
    .to_string();
    assert!(
        err.contains("no trachea found") && err.contains("lung") && err.contains("seed"),
        "{err}"
    );
}

/// Odd masks and volumes — a voxel, a plate one voxel thick, pieces touching every face of the grid, noise,
/// thick slices — go through every stage or stop with an error, never a panic.
#[test]
fn odd_masks_and_volumes_never_panic() {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    use carina_core::volume::{VoxelGrid, Voxels};
    use nalgebra::{Matrix3, Vector3};
    let mut state = 2024u64;
    let mut random = move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 33) as u32
    };
    let shapes: Vec<([usize; 3], [f64; 3])> = vec![
        ([1, 1, 1], [1.0, 1.0, 1.0]),
        ([5, 1, 7], [0.7, 1.0, 2.5]),
        ([9, 9, 9], [1.0, 1.0, 1.0]),
        ([70, 3, 4], [0.5, 0.5, 3.0]),
        ([20, 20, 60], [1.0, 1.0, 1.0]),
        ([6, 5, 50], [1.0, 1.0, 1.0]),
        ([64, 65, 45], [0.6, 0.6, 1.0]),
    ];
    for (dims, spacing) in shapes {
        let grid = VoxelGrid {
            dims,
            spacing: Vector3::from(spacing),
            origin: Vector3::new(-3.0, 2.0, 10.0),
            direction: Matrix3::identity(),
        };
        for fill in [0u32, 3, 30, 60, 95, 100] {
            let labels: Vec<i16> = (0..grid.len())
                .map(|_| i16::from(random() % 100 < fill))
                .collect();
            let mask = grid.volume(Voxels::I16(labels));
            let _ = analyse(
                AirwayInput::Mask(&mask, Default::default()),
                &AirwayOptions::default(),
                &carina_core::progress::Progress::none(),
            );
            // The same numbers as HU: air where labelled.
            let hu: Vec<i16> = (0..grid.len())
                .map(|_| if random() % 100 < fill { -1000 } else { 40 })
                .collect();
            let ct = grid.volume(Voxels::I16(hu));
            let _ = analyse(
                AirwayInput::Ct(&ct),
                &AirwayOptions::default(),
                &carina_core::progress::Progress::none(),
            );
            // With a seed by hand (at the centre, and off the grid), so that the growth itself runs.
            for at in [grid.position(grid.len() / 2), Vector3::new(1e6, 0.0, 0.0)] {
                let mut options = AirwayOptions::default();
                options.segmentation.seed_at = Some(at.into());
                let _ = analyse(
                    AirwayInput::Ct(&ct),
                    &options,
                    &carina_core::progress::Progress::none(),
                );
            }
        }
    }
}
