//! `airway`: the airway stages (segmentation, skeleton, mesh) on the paper phantom and larger volumes, against
//! scikit-image and VTK (bench/airway_peers.py installs them with pip).

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

pub struct AirwayBench {
    /// Best of this many runs, carina and peers alike.
    pub runs: usize,
    pub peers: bool,
    /// Only the case whose name starts with this.
    pub only: Option<String>,
}

pub fn airway(dir: &Path, bench: &AirwayBench) -> anyhow::Result<()> {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    use carina_core::mesh::{lumen_field, taubin};
    use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
    use carina_core::segmentation;
    use carina_core::skeleton;
    let work = tempfile::Builder::new()
        .prefix("carina-bench-airway-")
        .tempdir_in(dir)?;
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let field = phantom::breathing_field(&tree);
    let geometry = AirwayGeometry::at(&tree, &field, 0.0);
    let paper = phantom::ct_grid(&tree, &spec);
    let big = {
        let (lo, hi) = tree.bounds();
        let dims = [512usize, 512, 400];
        let margin = 8.0;
        let spacing = (0..3)
            .map(|a| (hi[a] - lo[a] + 2.0 * margin) / dims[a] as f64)
            .fold(0.0, f64::max);
        let centre = nalgebra::center(&lo, &hi);
        let origin = centre
            - nalgebra::Vector3::new(dims[0] as f64, dims[1] as f64, dims[2] as f64)
                * (spacing / 2.0);
        ct_phase::CtGrid {
            origin,
            dims,
            spacing,
        }
    };
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/airway_peers.py");
    let mut cases = Vec::new();
    for (name, grid) in [("paper phantom", paper), ("512×512×400", big)] {
        if bench
            .only
            .as_ref()
            .is_some_and(|o| !name.starts_with(o.as_str()))
        {
            continue;
        }
        eprintln!(
            "{name}: rasterising {:?} voxels of {:.2} mm",
            grid.dims, grid.spacing
        );
        let ct = ct_phase::rasterise(&geometry, &grid, spec.ct_noise_hu, 7);
        let options = AirwayOptions::default();
        // One untimed run first, here and in the peers' script: the first run of anything pays for memory the
        // process has not touched yet.
        let time = |f: &mut dyn FnMut()| {
            f();
            (0..bench.runs)
                .map(|_| {
                    let t = Instant::now();
                    f();
                    t.elapsed().as_secs_f64()
                })
                .fold(f64::INFINITY, f64::min)
        };
        // The whole segmentation and its two halves: the trachea search (flood has none: it is given carina's
        // seed), and the growth from that seed, which is what flood does. Timed in turn, round after round, so
        // that none of the three is measured while the process is still settling (the first timed was up to a
        // quarter slower than the same work timed later).
        let (mut seg, mut grown) = (None, None);
        let (mut seg_s, mut search_s, mut from_seed_s) =
            (f64::INFINITY, f64::INFINITY, f64::INFINITY);
        for round in 0..=bench.runs {
            let t = Instant::now();
            seg = Some(segmentation::segment_airway(
                &ct,
                &options.segmentation,
                &carina_core::progress::Progress::none(),
            ));
            let whole = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let start = segmentation::find_start(&ct, &options.segmentation)?;
            let search = t.elapsed().as_secs_f64();
            let t = Instant::now();
            grown = Some(segmentation::segment_from(
                &ct,
                &start,
                &options.segmentation,
                &carina_core::progress::Progress::none(),
            ));
            let from_seed = t.elapsed().as_secs_f64();
            // Round 0 is the untimed first run.
            if round > 0 {
                seg_s = seg_s.min(whole);
                search_s = search_s.min(search);
                from_seed_s = from_seed_s.min(from_seed);
            }
        }
        let (mask, report) = seg.expect("ran")?;
        let (grown, _) = grown.expect("ran")?;
        anyhow::ensure!(
            grown == mask,
            "{name}: the growth from the found seed differs from the whole segmentation"
        );
        let mut skel = None;
        let skel_s = time(&mut || {
            skel = Some(skeleton::skeletonize(
                &mask,
                &options.pruning,
                &carina_core::progress::Progress::none(),
            ))
        });
        let (_, skel_report) = skel
            .expect("ran")
            .map_err(|e| anyhow::anyhow!("{name}: {e}"))?;
        let mut mesh = None;
        let mesh_s = time(&mut || {
            let f = lumen_field::from_ct(&ct, &mask, report.air_level_hu.unwrap_or(-1000.0));
            let mut m = f.surface(&mask.grid);
            taubin::smooth(&mut m, &options.smoothing);
            mesh = Some(m);
        });
        let mesh = mesh.expect("ran");
        // RBF deformation of this mesh: fit to 1200 control points, one mode's field at every vertex (done once
        // per mode when a model is built), then the mesh at a new b (what the viewer and the tracker do).
        let rbf = {
            use carina_core::deformation::rbf::{spread_subset, Kernel, RbfInterpolant};
            let t = Instant::now();
            let picks = spread_subset(&mesh.vertices, 1200);
            let centres: Vec<_> = picks.iter().map(|&i| mesh.vertices[i]).collect();
            let field: Vec<nalgebra::Vector3<f64>> = centres
                .iter()
                .map(|c| nalgebra::Vector3::new((c.z * 0.05).sin(), 0.0, (c.x * 0.03).cos()))
                .collect();
            let interpolant = RbfInterpolant::new(centres, Kernel::ThinPlate)?;
            let weights = interpolant.solve(&[field])?;
            let fit_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mode = interpolant.evaluate(&weights, &mesh.vertices).remove(0);
            let evaluate_s = t.elapsed().as_secs_f64();
            let t = Instant::now();
            let mut deformed = mesh.vertices.clone();
            for _ in 0..10 {
                for (p, (v, d)) in deformed.iter_mut().zip(mesh.vertices.iter().zip(&mode)) {
                    *p = v + d * 1.7;
                }
            }
            let deform_s = t.elapsed().as_secs_f64() / 10.0;
            serde_json::json!({"vertices": mesh.vertices.len(), "centres": 1200, "fit_s": fit_s,
                "mode_field_s": evaluate_s, "deform_to_b_s": deform_s, "checksum": deformed[0].x})
        };
        let mut whole = None;
        let whole_s = time(&mut || {
            whole = Some(analyse(
                AirwayInput::Ct(&ct),
                &options,
                &carina_core::progress::Progress::none(),
            ))
        });
        whole.expect("ran")?;
        let ct_path = work.path().join("ct.nii");
        let mask_path = work.path().join("mask.nii");
        carina_core::formats::nifti::write(&ct_path, &ct)?;
        carina_core::formats::nifti::write(&mask_path, &mask.to_volume())?;
        let seed = report.seed_voxel.unwrap_or([0; 3]);
        let start = report
            .growth
            .as_ref()
            .map_or(-900.0, |g| g.steps[0].threshold_hu);
        // What the peer's flood should reach: carina's first region, grown at that threshold from that seed.
        let first_region_voxels = report.growth.as_ref().map_or(0, |g| {
            (g.steps[0].volume_ml * 1000.0 / mask.grid.voxel_volume_mm3()).round() as usize
        });
        eprintln!("{name}: carina done ({whole_s:.2} s for stages 1–4); timing the peers");
        let run_peers = || {
            Command::new("python3")
                .arg(script)
                .env("CARINA_BENCH_RUNS", bench.runs.to_string())
                .arg(&ct_path)
                .arg(&mask_path)
                .args(seed.iter().map(|x| x.to_string()))
                .arg(start.to_string())
                .stderr(Stdio::inherit())
                .output()
        };
        let peers: serde_json::Value = if !bench.peers {
            serde_json::json!({"skipped": true})
        } else {
            match run_peers() {
                Ok(out) if out.status.success() => {
                    serde_json::from_slice(&out.stdout).unwrap_or_default()
                }
                Ok(out) => {
                    serde_json::json!({"error": format!("{} exited with {}", script, out.status)})
                }
                Err(e) => serde_json::json!({"error": format!("cannot run {script}: {e}")}),
            }
        };
        let ratio = |peer: &str, ours: f64| peers[peer].as_f64().map(|p| p / ours);
        cases.push(serde_json::json!({
            "case": name,
            "dims": grid.dims,
            "spacing_mm": grid.spacing,
            "mask_voxels": mask.count(),
            "first_region_voxels": first_region_voxels,
            "branches": skel_report.branches,
            "triangles": mesh.triangles.len(),
            "rbf": rbf,
            "carina_s": {
                "segmentation": seg_s, "trachea_search": search_s, "segmentation_from_seed": from_seed_s,
                "skeleton": skel_s, "mesh": mesh_s,
                "ct_to_mesh_and_skeleton": seg_s + skel_s + mesh_s, "stages_1_to_4": whole_s,
            },
            "peers_s": peers,
            "speedup": {
                "segmentation_from_seed_vs_flood": ratio("flood_s", from_seed_s),
                "segmentation_with_trachea_search_vs_flood": ratio("flood_s", seg_s),
                "segmentation_from_seed_vs_flood_26": ratio("flood_26_s", from_seed_s),
                "skeleton_vs_skeletonize": ratio("skeletonize_s", skel_s),
                "mesh_vs_marching_cubes": ratio("marching_cubes_s", mesh_s),
                "mesh_vs_flying_edges": ratio("flying_edges_s", mesh_s),
                "ct_to_mesh_and_skeleton": ratio("ct_to_mesh_and_skeleton_s", seg_s + skel_s + mesh_s),
            },
        }));
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "machine": {"cores": std::thread::available_parallelism().map_or(1, |n| n.get())},
            "cases": cases,
        }))?
    );
    Ok(())
}
