//! Times the sub-steps of airway stages 1–3 on the bench's two cases, best of N rounds, and prints checksums
//! of every output (and, for the paper phantom, Dice against its true lumen), so that a speed change can be
//! shown to change nothing else. The CT is cached under /tmp/carina-profile.
//!
//!     cargo run --release -p carina-core --example profile_airway -- paper|big [ROUNDS]
use std::time::Instant;

use carina_core::mesh::{lumen_field, taubin};
use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
use carina_core::segmentation::{self, morphology, partial_volume, region_growing, trachea_seed};
use carina_core::skeleton::{distance_transform, thinning, tree_graph};

type Segmented = (
    carina_core::volume::VoxelMask,
    segmentation::SegmentationReport,
);

thread_local! {
    static KEPT: std::cell::RefCell<Option<Segmented>> = const { std::cell::RefCell::new(None) };
    static BEST: std::cell::RefCell<Vec<(&'static str, f64)>> = const { std::cell::RefCell::new(Vec::new()) };
}

fn t<R>(what: &'static str, f: impl FnOnce() -> R) -> R {
    let s = Instant::now();
    let r = f();
    let ms = s.elapsed().as_secs_f64() * 1e3;
    BEST.with(|b| {
        let mut b = b.borrow_mut();
        match b.iter_mut().find(|(w, _)| *w == what) {
            Some(e) => e.1 = e.1.min(ms),
            None => b.push((what, ms)),
        }
    });
    r
}

fn main() {
    let case = std::env::args().nth(1).unwrap_or("paper".into());
    let spec = Spec::of(Preset::Paper);
    let dir = std::path::Path::new("/tmp/carina-profile");
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join(format!("{case}.nii"));
    let truth = (case == "paper").then(|| {
        let tree = phantom::airway_tree(1, &spec);
        let field = phantom::breathing_field(&tree);
        let geometry = AirwayGeometry::at(&tree, &field, 0.0);
        ct_phase::true_masks(&geometry, &phantom::ct_grid(&tree, &spec)).0
    });
    let ct = if path.exists() {
        carina_core::formats::nifti::read(&path, &Default::default())
            .unwrap()
            .volume
    } else {
        let tree = phantom::airway_tree(1, &spec);
        let field = phantom::breathing_field(&tree);
        let geometry = AirwayGeometry::at(&tree, &field, 0.0);
        let grid = if case == "paper" {
            phantom::ct_grid(&tree, &spec)
        } else {
            let (lo, hi) = tree.bounds();
            let dims = [512usize, 512, 400];
            let spacing = (0..3)
                .map(|a| (hi[a] - lo[a] + 16.0) / dims[a] as f64)
                .fold(0.0, f64::max);
            let centre = nalgebra::center(&lo, &hi);
            let origin = centre - nalgebra::Vector3::new(512.0, 512.0, 400.0) * (spacing / 2.0);
            ct_phase::CtGrid {
                origin,
                dims,
                spacing,
            }
        };
        let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 7);
        carina_core::formats::nifti::write(&path, &ct).unwrap();
        ct
    };
    let rounds: usize = std::env::args().nth(2).map_or(5, |r| r.parse().unwrap());
    for round in 0..rounds {
        let all = Instant::now();
        let mut opts = segmentation::SegmentationOptions::default();
        if let Some(v) = std::env::var("FRONT_SHARE")
            .ok()
            .and_then(|v| v.parse().ok())
        {
            opts.growth.leak_front_share = v;
        }
        // As `carina bench` times it: the last run's result still held while the next runs.
        let kept = t("segment_airway, whole", || {
            segmentation::segment_airway(&ct, &opts, &carina_core::progress::Progress::none())
                .unwrap()
        });
        KEPT.with(|k| *k.borrow_mut() = Some(kept));
        let seed = t("trachea", || {
            trachea_seed::find_trachea(&ct, &opts.seed).unwrap()
        });
        let grid = carina_core::volume::VoxelGrid::of(&ct);
        let (mut mask, growth, state) = t("grow", || {
            region_growing::grow(
                &ct,
                grid.index(seed.voxel),
                seed.air_level_hu,
                seed.diameter_mm,
                &opts.growth,
                &carina_core::progress::Progress::none(),
            )
            .unwrap()
        });
        let rim = state.rim();
        let edge = t("half height", || {
            partial_volume::add_half_height_edge(&mut mask, &ct, seed.air_level_hu, rim)
        });
        if round == 0 {
            println!(
                "rim {} dark {} edge {}",
                rim.len(),
                rim.iter()
                    .filter(|r| r.1 < 0.5 * (seed.air_level_hu + 100.0))
                    .count(),
                edge.len()
            );
        }
        let filled = t("fill cavities", || {
            let runs = carina_core::volume::MaskRuns::of_voxels(
                grid.dims,
                state.region().chain(edge.iter().copied()),
            );
            morphology::fill_cavities_of(&mut mask, &runs)
        });
        if round == 0 {
            let undone: f64 = growth.steps.iter().map(|s| s.undone_ml).sum();
            println!("leaks {} undone {undone:.1} ml", growth.leaks_undone);
            if std::env::var_os("STEPS").is_some() {
                for s in &growth.steps {
                    println!(
                        "  {} HU: +{:.3} ml, {} leaks, {:.2} ml followed",
                        s.threshold_hu, s.added_ml, s.leaks_undone, s.undone_ml
                    );
                }
            }
        }
        if let (Some(truth), 0) = (&truth, round) {
            let both = (0..mask.inside.len())
                .filter(|&n| mask.inside[n] && truth.inside[n])
                .count();
            println!(
                "dice {:.4} (mask {} truth {} both {both})",
                mask.dice(truth),
                mask.count(),
                truth.count()
            );
        }
        if std::env::var_os("ONLY_SEGMENTATION").is_some() {
            if round + 1 == rounds {
                BEST.with(|b| {
                    for (w, ms) in b.borrow().iter() {
                        eprintln!("  {w:<28} {ms:8.1} ms");
                    }
                });
            }
            continue;
        }
        let depth = t("distance", || {
            distance_transform::squared_distance_to_outside(&mask)
        });
        let voxels = t("thin", || {
            thinning::thin(&mask, &depth, &carina_core::progress::Progress::none()).unwrap()
        });
        let tree = t("tree", || {
            tree_graph::build(&mask, &voxels, &depth, &Default::default())
        });
        let f = t("lumen field", || {
            lumen_field::from_ct(&ct, &mask, seed.air_level_hu)
        });
        let mut m = t("marching cubes", || f.surface(&mask.grid));
        t("taubin", || taubin::smooth(&mut m, &Default::default()));
        let total = all.elapsed().as_secs_f64() * 1e3;
        BEST.with(|b| {
            let mut b = b.borrow_mut();
            match b.iter_mut().find(|(w, _)| *w == "total") {
                Some(e) => e.1 = e.1.min(total),
                None => b.push(("total", total)),
            }
        });
        if round + 1 < rounds {
            continue;
        }
        BEST.with(|b| {
            for (w, ms) in b.borrow().iter() {
                eprintln!("  {w:<28} {ms:8.1} ms");
            }
        });
        let depth_sum: f64 = (0..mask.inside.len())
            .filter(|&n| mask.inside[n])
            .map(|n| f64::from(depth.at(n)))
            .sum();
        let skel_hash = voxels
            .iter()
            .fold(0u64, |h, &v| h.wrapping_mul(1000003).wrapping_add(v as u64));
        let vsum: f64 = m.vertices.iter().map(|p| p.x + 2.0 * p.y + 3.0 * p.z).sum();
        let (_, rep) = tree.unwrap();
        let bsum: f64 = rep
            .bifurcations
            .iter()
            .map(|b| b.position[0] + 2.0 * b.position[1] + 3.0 * b.position[2])
            .sum();
        println!("bifurcations {bsum:.9} length {:.9}", rep.total_length_mm);
        println!(
            "seed {:?} air {} mask {} filled {filled} depth {depth_sum:.3} skeleton {} #{skel_hash:x} branches {} bif {} mesh {} {} {vsum:.6}",
            seed.voxel, seed.air_level_hu, mask.count(), voxels.len(), rep.branches, rep.bifurcations.len(), m.vertices.len(), m.triangles.len()
        );
    }
}
