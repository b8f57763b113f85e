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
    if bench
        .only
        .as_ref()
        .is_none_or(|o| "real-shaped mask".starts_with(o.as_str()))
    {
        cases.push(real_shaped_mask(&geometry, &tree, work.path(), bench.runs)?);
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

/// The `carina airway --mask` path on a mask shaped like those LIDC-based data sets ship: the `paper` phantom's
/// airway at 0.55 × 0.55 × 0.7 mm on a grid of about 500 × 330 × 512, its surface roughened by half a voxel of
/// smooth noise (segmentation tools leave ragged, stair-stepped edges), written as gzipped NIfTI. Timed whole as
/// the command runs it: reading the file, the ready-made mask's clean-up, skeleton, mesh, control points, and
/// writing every output file.
fn real_shaped_mask(
    geometry: &carina_core::phantom::airway_geometry::AirwayGeometry,
    tree: &carina_core::phantom::airway_tree::AirwayTree,
    work: &Path,
    runs: usize,
) -> anyhow::Result<serde_json::Value> {
    use carina_core::airway_model::{self, PhaseInput, PipelineOptions};
    use carina_core::model_files::airway_report::PhaseSource;
    use carina_core::model_files::output_files::write_to_folder;
    use carina_core::progress::{Progress, ReportTo};
    use carina_core::segmentation::MaskLabels;
    use carina_core::volume::{VoxelGrid, VoxelMask};
    use nalgebra::{Matrix3, Point3, Vector3};
    use noise::NoiseFn;
    let spacing = Vector3::new(0.55, 0.55, 0.7);
    let (lo, hi) = tree.bounds();
    let margin = Vector3::repeat(6.0);
    let extent: Vector3<f64> = hi - lo + 2.0 * margin;
    let dims = [0, 1, 2].map(|a| (extent[a] / spacing[a]).ceil() as usize);
    let grid = VoxelGrid {
        dims,
        spacing,
        origin: lo.coords - margin,
        direction: Matrix3::identity(),
    };
    eprintln!("real-shaped mask: rasterising {dims:?} voxels of 0.55 × 0.55 × 0.7 mm");
    let rough = noise::Perlin::new(11);
    let mut mask = VoxelMask::empty(grid.clone());
    carina_core::par_chunks::fill_chunks(&mut mask.inside, dims[0] * dims[1], 1, |first, chunk| {
        for (k, inside) in chunk.iter_mut().enumerate() {
            let p = Point3::from(grid.position(first + k));
            let bump = 0.3 * rough.get([p.x / 1.5, p.y / 1.5, p.z / 1.5]);
            *inside = geometry.lumen_distance(&p) + bump < 0.0;
        }
    });
    let voxels = mask.count();
    let file = work.join("real_shaped_mask.nii.gz");
    carina_core::formats::nifti::write(&file, &mask.to_volume())?;
    let out = work.join("real_shaped_out");
    let mut best: Option<(f64, serde_json::Value)> = None;
    // One untimed run first, as for the other cases.
    for round in 0..=runs {
        let started = Instant::now();
        let phase = PhaseInput {
            source: PhaseSource {
                name: file.display().to_string(),
                asset: None,
            },
            read: Box::new(|| {
                Ok(carina_core::formats::read_volume(&file, &Default::default())?.volume)
            }),
        };
        // Each stage's time from when the pipeline first names it to when it names the next.
        let entered = std::sync::Mutex::new(Vec::<(String, Instant)>::new());
        let sink = ReportTo::new(|stage: &str, _| {
            let mut entered = entered.lock().unwrap_or_else(|e| e.into_inner());
            if entered.last().is_none_or(|(last, _)| last != stage) {
                entered.push((stage.to_owned(), Instant::now()));
            }
        });
        let output = airway_model::run(
            vec![phase],
            &PipelineOptions {
                mask: Some(MaskLabels::Any),
                ..Default::default()
            },
            &Progress::new(&sink),
        )?;
        let processed = started.elapsed().as_secs_f64();
        let entered = entered.into_inner().unwrap_or_else(|e| e.into_inner());
        let mut sub_stages = serde_json::Map::new();
        for (n, (stage, at)) in entered.iter().enumerate() {
            let until = entered.get(n + 1).map_or(
                started + std::time::Duration::from_secs_f64(processed),
                |e| e.1,
            );
            let seconds = until.duration_since(*at).as_secs_f64();
            let total = sub_stages
                .get(stage)
                .and_then(|v| v.as_f64())
                .unwrap_or(0.0);
            sub_stages.insert(stage.clone(), (total + seconds).into());
        }
        write_to_folder(&out, &output.files())?;
        let whole = started.elapsed().as_secs_f64();
        let report = &output.phases[0].report;
        let stages: f64 = report.timings_s.values().sum();
        let figures = serde_json::json!({
            "case": "real-shaped mask",
            "dims": dims,
            "spacing_mm": [0.55, 0.55, 0.7],
            "mask_voxels": voxels,
            "mask_ml": report.segmentation.volume_ml,
            "branches": report.skeleton.branches,
            "triangles": report.mesh.topology.triangles,
            "carina_s": {
                "whole_mask_path": whole,
                "reading": processed - stages,
                "stages": report.timings_s,
                "writing_outputs": whole - processed,
                "sub_stages": sub_stages,
            },
        });
        if round > 0 && best.as_ref().is_none_or(|(t, _)| whole < *t) {
            best = Some((whole, figures));
        }
    }
    Ok(best.map(|b| b.1).unwrap_or_default())
}
