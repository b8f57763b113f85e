//! `render`: virtual bronchoscopy (depth and normals at every pixel) on the paper phantom's airway mesh from
//! poses inside its bronchi, against Embree through Open3D's `RaycastingScene` (bench/render_peers.py installs
//! open3d-cpu with pip) on the same mesh and the same rays, in the same run.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Instant;

use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};

pub fn render(dir: &Path, runs: usize, peers: bool) -> anyhow::Result<()> {
    use carina_core::airway_model::{analyse, AirwayInput, AirwayOptions};
    use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
    use carina_core::progress::Progress;
    use carina_core::render::{LensLight, Pinhole, RenderScene};
    let work = tempfile::Builder::new()
        .prefix("carina-bench-render-")
        .tempdir_in(dir)?;
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let geometry = AirwayGeometry::at(&tree, &phantom::breathing_field(&tree), 0.0);
    eprintln!("render: the paper phantom's CT and its airway mesh");
    let ct = ct_phase::rasterise(
        &geometry,
        &phantom::ct_grid(&tree, &spec),
        spec.ct_noise_hu,
        7,
    );
    let mesh = analyse(
        AirwayInput::Ct(&ct),
        &AirwayOptions::default(),
        &Progress::none(),
    )?
    .mesh;
    // A camera a third of the way along each branch of the first four generations, looking along it.
    let poses: Vec<Isometry3<f64>> = tree
        .branches
        .iter()
        .filter(|b| b.generation <= 3)
        .map(|b| {
            let axis = (b.end - b.start).normalize();
            let side = if axis.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            let across = axis.cross(&side).normalize();
            let rotation = Rotation3::from_basis_unchecked(&[across.cross(&axis), across, axis]);
            Isometry3::from_parts(
                Translation3::from((b.start + (b.end - b.start) / 3.0).coords),
                UnitQuaternion::from_rotation_matrix(&rotation),
            )
        })
        .collect();
    let started = Instant::now();
    let scene = RenderScene::new(mesh.clone());
    let build_s = started.elapsed().as_secs_f64();
    let started = Instant::now();
    let mut refitted = scene.clone();
    refitted.deform(&mesh.vertices)?;
    let refit_s = started.elapsed().as_secs_f64();
    let reach = 200.0;
    let mut sizes = serde_json::Map::new();
    let mut rays_file =
        std::io::BufWriter::new(std::fs::File::create(work.path().join("rays.f32"))?);
    let mut carina_hits =
        std::io::BufWriter::new(std::fs::File::create(work.path().join("carina_hits.f32"))?);
    for size in [128usize, 256] {
        let camera = Pinhole::centred(size, size, size as f64 / 2.0);
        // One untimed pass, then the best of `runs` over all poses.
        let mut renders = Vec::new();
        let mut best = f64::INFINITY;
        for round in 0..=runs {
            let started = Instant::now();
            renders = poses
                .iter()
                .map(|pose| scene.render(&camera, pose, &LensLight::default(), reach))
                .collect();
            if round > 0 {
                best = best.min(started.elapsed().as_secs_f64());
            }
        }
        let seen: usize = renders
            .iter()
            .map(|r| r.seen.iter().filter(|&&s| s).count())
            .sum();
        sizes.insert(
            size.to_string(),
            serde_json::json!({
                "carina_ms_per_frame": 1e3 * best / poses.len() as f64,
                "pixels_seen_fraction": seen as f64 / (poses.len() * size * size) as f64,
            }),
        );
        // The same rays for the peer, in CT coordinates, and carina's distance along each (0 where none).
        for (pose, render) in poses.iter().zip(&renders) {
            let origin = pose.translation.vector;
            for j in 0..size {
                for i in 0..size {
                    let ray = (pose.rotation * camera.ray(i, j)).normalize();
                    for x in origin.iter().chain(ray.iter()) {
                        rays_file.write_all(&(*x as f32).to_le_bytes())?;
                    }
                    let n = j * size + i;
                    let along = if render.seen[n] {
                        render.depth[n] * camera.ray(i, j).norm()
                    } else {
                        0.0
                    };
                    carina_hits.write_all(&(along as f32).to_le_bytes())?;
                }
            }
        }
    }
    rays_file.flush()?;
    carina_hits.flush()?;
    drop((rays_file, carina_hits));
    std::fs::write(
        work.path().join("mesh.ply"),
        carina_core::mesh::export::ply(&mesh),
    )?;
    let peer = if peers {
        eprintln!("render: carina done; timing Open3D's RaycastingScene (Embree) on the same rays");
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/render_peers.py");
        let output = Command::new("python3")
            .arg(script)
            .arg(work.path())
            .arg(poses.len().to_string())
            .arg(reach.to_string())
            .env("CARINA_BENCH_RUNS", runs.to_string())
            .stderr(Stdio::inherit())
            .output()?;
        anyhow::ensure!(
            output.status.success(),
            "render_peers.py failed: {}",
            String::from_utf8_lossy(&output.stdout)
        );
        serde_json::from_slice::<serde_json::Value>(&output.stdout)?
    } else {
        serde_json::Value::Null
    };
    let report = serde_json::json!({
        "mesh": {"vertices": mesh.vertices.len(), "triangles": mesh.triangles.len()},
        "poses": poses.len(),
        "carina_index_build_s": build_s,
        "carina_index_refit_s": refit_s,
        "sizes": sizes,
        "open3d": peer,
        "machine": {"cores": std::thread::available_parallelism().map_or(1, |n| n.get())},
    });
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
