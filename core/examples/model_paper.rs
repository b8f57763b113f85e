//! The motion model on the `paper` preset's six CT phases (seed 1), rasterised here without the video, with
//! the correspondence's matched and dropped branches by generation: how far the model is from the demo's.
//!
//!     cargo run --release -p carina-core --example model_paper
use carina_core::airway_model::{self, AirwayInput, AirwayOptions, ModelOptions};
use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};

fn main() {
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let field = phantom::breathing_field(&tree);
    let grid = phantom::ct_grid(&tree, &spec);
    let t0 = std::time::Instant::now();
    let analyses: Vec<_> = (0..6)
        .map(|n| {
            let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[n]);
            let geometry = AirwayGeometry::at(&tree, &field, b1);
            let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 77 + n as u64);
            let a = airway_model::analyse(
                AirwayInput::Ct(&ct),
                &AirwayOptions::default(),
                &carina_core::progress::Progress::none(),
            )
            .unwrap();
            eprintln!(
                "phase {n}: {} branches, {} bifurcations (truth {} / {})",
                a.skeleton_report.branches,
                a.skeleton_report.bifurcations.len(),
                tree.branches.len(),
                tree.bifurcations().count()
            );
            a
        })
        .collect();
    eprintln!("six phases in {:?}", t0.elapsed());
    let t0 = std::time::Instant::now();
    let options = ModelOptions {
        min_ring_radius_mm: std::env::var("MIN_RING_RADIUS").map_or(0.0, |v| v.parse().unwrap()),
        ..Default::default()
    };
    let model = airway_model::build(
        &analyses,
        &options,
        &carina_core::progress::Progress::none(),
    )
    .unwrap();
    eprintln!("model in {:?}", t0.elapsed());
    let r = serde_json::to_value(&model.report).unwrap();
    for key in [
        "correspondence",
        "modes",
        "generalisation_mm",
        "specificity_mm",
        "compactness",
    ] {
        let v = serde_json::to_string(&r[key]).unwrap();
        println!("{key}: {}", &v[..v.len().min(600)]);
    }
    let mut by_gen = std::collections::BTreeMap::<u32, (usize, usize)>::new();
    for ids in &model.correspondence.matched {
        by_gen
            .entry(analyses[0].skeleton.branches[ids[0]].generation)
            .or_default()
            .0 += 1;
    }
    let reference = model.correspondence.reference;
    let mut reasons = std::collections::BTreeMap::<String, usize>::new();
    for d in &model.correspondence.dropped {
        by_gen.entry(d.generation).or_default().1 += 1;
        let short: String = d.reason.chars().take(60).collect();
        *reasons.entry(short).or_default() += 1;
    }
    println!("reference phase {reference}; (matched, dropped) by generation: {by_gen:?}");
    for (r, n) in reasons {
        println!("  {n} × {r}");
    }
}
