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
        let (mask, report) =
            segmentation::segment_airway(&p.ct, &SegmentationOptions::default()).unwrap();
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
        assert!(dice >= 0.95, "phase {n}: Dice {dice}");
        assert_eq!(in_vessels, 0, "phase {n}: the mask entered a vessel");
        // The seed is in the trachea: inside the true lumen, above the carina.
        let seed = report.trachea.as_ref().unwrap();
        let probe = p.geometry.probe(&seed.position_mm.into());
        assert!(probe.lumen < 0.0 && probe.branch == 0, "{probe:?}");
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
    let (mask, seg) = segmentation::segment_airway(&p.ct, &SegmentationOptions::default()).unwrap();
    let t0 = std::time::Instant::now();
    let (skel, report) = skeleton::skeletonize(&mask, &PruningOptions::default()).unwrap();
    eprintln!("skeleton in {:?}: {:#?}", t0.elapsed(), report.choices);
    let truth: Vec<Point3<f64>> = tree
        .bifurcations()
        .map(|b| b.end + field.displacement(&b.end, b1))
        .collect();
    let mut found = 0;
    for (n, t) in truth.iter().enumerate() {
        let d = skel
            .bifurcations
            .iter()
            .map(|b| (Point3::from(b.position) - t).norm())
            .fold(f64::INFINITY, f64::min);
        found += usize::from(d <= 1.5);
        eprintln!("true bifurcation {n}: nearest detected {d:.2} mm");
    }
    eprintln!(
        "{found}/{} found; {} branches, {} detected bifurcations, {} true branches, length {:.0} mm",
        truth.len(),
        skel.branches.len(),
        skel.bifurcations.len(),
        tree.branches.len(),
        report.total_length_mm
    );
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
    assert!(topo.watertight && topo.manifold);
    assert!(mean <= 0.3);
    assert!(found as f64 >= 0.95 * truth.len() as f64);
}
