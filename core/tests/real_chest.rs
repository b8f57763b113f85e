//! The whole airway pipeline on a real chest CT (`shared/data/ct/totalseg_chest_crop.nii.gz`: 1.5 mm, cropped
//! around the trachea, carina, main and lobar bronchi, the trachea cut by the top slice). No ground truth comes
//! with it, so the test holds what any airway must be: the trachea found without a seed, nothing of the lungs
//! taken, an airway's volume, a tree with the anatomy's known asymmetries, a watertight mesh.

use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
use carina_core::progress::Progress;
use carina_core::volume::{VoxelGrid, Voxels};
use nalgebra::Vector3;

#[test]
fn the_real_chest_gives_an_airway_tree_and_nothing_of_the_lungs() {
    let path = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../shared/data/ct/totalseg_chest_crop.nii.gz");
    let ct = carina_core::formats::read_volume(&path, &Default::default())
        .unwrap()
        .volume;
    let a = analyse(
        AirwayInput::Ct(&ct),
        &AirwayOptions::default(),
        &Progress::none(),
    )
    .unwrap();
    let seg = &a.segmentation;
    let grid = VoxelGrid::of(&ct);

    // The trachea, found by its round air column with lung on both sides, near the top of the crop.
    let trachea = seg.trachea.as_ref().expect("found without a seed");
    assert!(
        (13.0..22.0).contains(&trachea.diameter_mm),
        "trachea {:.1} mm across",
        trachea.diameter_mm
    );
    let top = (0..grid.len())
        .map(|n| grid.position(n).z)
        .fold(f64::MIN, f64::max);
    assert!(
        top - trachea.position_mm[2] < 20.0,
        "the seed lies {:.0} mm below the top slice",
        top - trachea.position_mm[2]
    );

    // No lung: an airway's volume (the crop holds the tree to the segmental bronchi, measured 45 ml), and the
    // mask is air: its voxels' median is near the air level, and hardly any is parenchyma-bright.
    let ml = seg.volume_ml;
    assert!((35.0..60.0).contains(&ml), "{ml:.1} ml");
    let Voxels::I16(hu) = ct.voxels() else {
        panic!("the sample is int16")
    };
    let mut inside: Vec<i16> = (0..grid.len())
        .filter(|&n| a.mask.inside[n])
        .map(|n| hu[n])
        .collect();
    inside.sort_unstable();
    let median = inside[inside.len() / 2];
    assert!(median < -850, "median {median} HU inside the mask");
    let bright = inside.iter().filter(|&&v| v > -400).count() as f64 / inside.len() as f64;
    assert!(
        bright < 0.12,
        "{:.1} % of the mask above −400 HU",
        100.0 * bright
    );

    // A tree: the root is the trachea's cut end (the widest), it divides at the carina into two main bronchi,
    // the right one shorter and wider than the left (x is the patient's left in LPS), and the bronchi divide
    // on to at least the segmental generation.
    let skel = &a.skeleton;
    let root = &skel.branches[0];
    assert_eq!(root.generation, 0);
    let width = |b: &carina_core::skeleton::SkeletonBranch| {
        let mut r = b.radii_mm.clone();
        r.sort_by(f64::total_cmp);
        2.0 * r[r.len() / 2]
    };
    assert!(width(root) > 12.0, "the root is {:.1} mm wide", width(root));
    assert!(skel.carina.is_some());
    assert_eq!(root.children.len(), 2, "{:?}", root.children);
    let [first, second] = [root.children[0], root.children[1]].map(|c| &skel.branches[c]);
    let heading = |b: &carina_core::skeleton::SkeletonBranch| {
        Vector3::from(*b.points.last().unwrap()) - Vector3::from(b.points[0])
    };
    let (right, left) = if heading(first).x < heading(second).x {
        (first, second)
    } else {
        (second, first)
    };
    assert!(
        right.length_mm < left.length_mm && width(right) > width(left),
        "right main bronchus {:.0} mm long, {:.1} mm wide; left {:.0} mm, {:.1} mm",
        right.length_mm,
        width(right),
        left.length_mm,
        width(left)
    );
    let report = &a.skeleton_report;
    assert!(
        report.bifurcations.len() >= 20 && report.max_generation >= 4,
        "{} bifurcations, generations to {}",
        report.bifurcations.len(),
        report.max_generation
    );

    // A watertight, manifold surface in one piece, enclosing the mask's volume.
    let t = &a.mesh_report.topology;
    assert!(t.watertight && t.manifold && t.components == 1, "{t:?}");
    let mesh_ml = a.mesh_report.volume_ml;
    assert!(
        (mesh_ml - ml).abs() < 0.1 * ml,
        "the mesh encloses {mesh_ml:.1} ml, the mask is {ml:.1} ml"
    );
    eprintln!(
        "real chest: trachea {:.1} mm at {:?}, {ml:.1} ml (median {median} HU, {:.1} % above −400), {} branches, \
         {} bifurcations, generations to {}, right main bronchus {:.0} mm × {:.1} mm, left {:.0} mm × {:.1} mm, \
         mesh {} triangles, χ = {}, {:.1} ml",
        trachea.diameter_mm,
        trachea.position_mm,
        100.0 * bright,
        report.branches,
        report.bifurcations.len(),
        report.max_generation,
        right.length_mm,
        width(right),
        left.length_mm,
        width(left),
        t.triangles,
        t.euler_characteristic,
        mesh_ml
    );
}
