//! The phantom against its own ground truth: geometric facts, not snapshots.

use std::path::Path;

use carina_core::model_files::PhantomManifest;
use carina_core::phantom::{self, Options, Preset};
use carina_core::progress::Progress;
use nalgebra::{Point3, Vector3};

fn generate(seed: u64, out: &Path) -> PhantomManifest {
    generate_with(seed, out, false)
}

fn generate_with(seed: u64, out: &Path, png_frames: bool) -> PhantomManifest {
    let options = Options {
        max_frames: Some(40),
        png_frames,
        ..Default::default()
    };
    let manifest = phantom::generate(seed, Preset::Demo, out, &options, &Progress::none()).unwrap();
    // What the folder's manifest says is what the generator returned.
    assert_eq!(PhantomManifest::read_from(out).unwrap(), manifest);
    manifest
}

fn csv_rows(path: &Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect()
}

#[test]
fn the_demo_phantom_holds_its_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = generate_with(11, dir.path(), true);
    let at = |p: &str| dir.path().join(p);

    // Every file reads back through carina's own readers.
    let phases = &manifest.ct_phases;
    assert_eq!(phases.len(), 6);
    let volumes: Vec<_> = phases
        .iter()
        .map(|p| {
            carina_core::formats::read_volume(&at(&p.path), &Default::default())
                .unwrap()
                .volume
        })
        .collect();
    let tip = carina_core::em::read_tracking_log(&at(&manifest.em.tip)).unwrap();
    let reference = carina_core::em::read_tracking_log(&at(&manifest.em.reference)).unwrap();
    let plus = carina_core::em::read_tracking_log(&at(&manifest.em.plus_sequence)).unwrap();
    let camera = carina_core::camera::read_calibration(&at(&manifest.calibration.camera)).unwrap();
    let video = carina_core::video::probe(&at(&manifest.video.path)).unwrap();
    assert_eq!(video.frames, 40);
    // The fiducials register the field generator onto the CT within a millimetre at the airway's branch points.
    let registration = carina_core::model_files::FiducialRegistration::read(&at(&manifest
        .calibration
        .registration))
    .unwrap();
    let truth = registration
        .true_fg_to_ct()
        .expect("the phantom knows its transform");
    let fit = registration.register().unwrap();
    let tree = phantom::airway_tree(11, &phantom::Spec::of(Preset::Demo));
    let targets: Vec<Point3<f64>> = tree.branches.iter().map(|b| b.end).collect();
    let tre = carina_core::registration::target_error_rms(&fit.from_to, &truth, &targets);
    eprintln!(
        "registration: FRE {:.2} mm over {} fiducials, TRE {tre:.2} mm over {} branch ends",
        fit.fre_rms_mm,
        registration.fiducials.len(),
        targets.len()
    );
    assert!(tre <= 1.0, "TRE {tre} mm");
    assert!(
        fit.fre_rms_mm > 0.2 && fit.fre_rms_mm < 1.2,
        "FRE {}",
        fit.fre_rms_mm
    );
    assert_eq!((video.width, video.height), (360, 288));
    // The lossless frames are the video's frames before compression: one PNG per frame, and the H.264 frame
    // decoded from the MP4 close to it.
    let frames_dir = at(manifest.video.png_frames.as_deref().unwrap());
    assert_eq!(std::fs::read_dir(&frames_dir).unwrap().count(), 40);
    let times = carina_core::video::frame_times(&at(&manifest.video.path)).unwrap();
    for index in [0usize, 17, 39] {
        let png = image::open(frames_dir.join(format!("{index:05}.png")))
            .unwrap()
            .to_rgb8();
        assert_eq!(png.dimensions(), (360, 288));
        let decoded =
            carina_core::video::frame_rgb(&at(&manifest.video.path), &times, index, None).unwrap();
        let mse = png
            .as_raw()
            .iter()
            .zip(decoded.as_raw())
            .map(|(&a, &b)| (f64::from(a) - f64::from(b)).powi(2))
            .sum::<f64>()
            / png.as_raw().len() as f64;
        let psnr = 10.0 * (255.0f64.powi(2) / mse.max(1e-9)).log10();
        assert!(
            psnr > 30.0,
            "frame {index}: PSNR {psnr:.1} dB between the PNG and the MP4"
        );
    }
    // The video is interlaced as PAL is, top field first: the even rows were exposed 20 ms before the odd ones,
    // from another pose. Each field carina separates is ffmpeg's `field=top|bottom` of that frame, its lines
    // doubled; it matches its own rows of the lossless frame better than the other field's rows (a swap of the
    // fields fails here), and the two fields differ.
    {
        use carina_core::video::{frame_rgb, Deinterlace};
        let video = at(&manifest.video.path);
        let index = 17usize;
        let png = image::open(frames_dir.join(format!("{index:05}.png")))
            .unwrap()
            .to_rgb8();
        let (w, h) = png.dimensions();
        let row = |img: &image::RgbImage, y: u32| -> Vec<f64> {
            (0..w)
                .flat_map(|x| img.get_pixel(x, y).0.map(f64::from))
                .collect()
        };
        // Mean absolute difference between rows `ys` of `a` and rows `ys` shifted by `shift` of `b`.
        let differ = |a: &image::RgbImage, b: &image::RgbImage, parity: u32, shift: i32| {
            let ys: Vec<u32> = (parity..h)
                .step_by(2)
                .filter(|&y| (y as i32 + shift) >= 0 && ((y as i32 + shift) as u32) < h)
                .collect();
            ys.iter()
                .map(|&y| {
                    row(a, y)
                        .iter()
                        .zip(row(b, (y as i32 + shift) as u32))
                        .map(|(p, q)| (p - q).abs())
                        .sum::<f64>()
                })
                .sum::<f64>()
                / (ys.len() as f64 * w as f64 * 3.0)
        };
        for (mode, parity, name) in [
            (Deinterlace::TopField, 0u32, "top"),
            (Deinterlace::BottomField, 1u32, "bottom"),
        ] {
            let field = frame_rgb(&video, &times, index, Some(mode)).unwrap();
            assert_eq!(field.dimensions(), (w, h));
            // What ffmpeg itself gives for that frame and field, by frame number rather than by time.
            let out = std::process::Command::new("ffmpeg")
                .args(["-v", "error", "-nostdin", "-i"])
                .arg(&video)
                .args([
                    "-vf",
                    &format!("select=eq(n\\,{index}),field={name},scale=iw:ih*2:flags=neighbor"),
                    "-frames:v",
                    "1",
                    "-f",
                    "rawvideo",
                    "-pix_fmt",
                    "rgb24",
                    "pipe:1",
                ])
                .output()
                .unwrap();
            assert!(
                out.status.success(),
                "{}",
                String::from_utf8_lossy(&out.stderr)
            );
            assert_eq!(
                field.as_raw(),
                &out.stdout,
                "the {name} field is not ffmpeg's"
            );
            // Doubled lines: each field row stands twice.
            for y in (0..h).step_by(2).take(40) {
                assert_eq!(field.get_pixel(50, y), field.get_pixel(50, y + 1), "{name}");
            }
            let own = differ(&field, &png, parity, 0);
            let other = differ(&field, &png, parity, if parity == 0 { 1 } else { -1 });
            eprintln!("{name} field: {own:.2} from its own rows of the frame, {other:.2} from the other field's");
            assert!(own < 0.8 * other, "{name} field: {own} against {other}");
        }
        let top = frame_rgb(&video, &times, index, Some(Deinterlace::TopField)).unwrap();
        let bottom = frame_rgb(&video, &times, index, Some(Deinterlace::BottomField)).unwrap();
        assert_ne!(
            top.as_raw(),
            bottom.as_raw(),
            "the two fields are the same picture"
        );
    }
    assert_eq!(tip.tools[0].dof, carina_core::em::Dof::Five);
    assert_eq!(reference.tools[0].dof, carina_core::em::Dof::Six);
    assert_eq!(plus.tools.len(), 2);
    let fov = camera.horizontal_fov_degrees().unwrap();
    assert!((fov - 120.0).abs() < 3.0, "{fov}");

    // Bifurcations are air in the CT of their phase (HU near −1000 on the centerline).
    let phase_truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(at(&manifest.ground_truth.phases)).unwrap()).unwrap();
    for (volume, truth) in volumes.iter().zip(phase_truth.as_array().unwrap()) {
        for b in truth["bifurcations"].as_array().unwrap() {
            let p: Vec<f64> = serde_json::from_value(b["position"].clone()).unwrap();
            let v = volume.world_to_voxel(Vector3::new(p[0], p[1], p[2]));
            let hu = volume
                .value(
                    v.x.round() as usize,
                    v.y.round() as usize,
                    v.z.round() as usize,
                )
                .unwrap();
            assert!(hu < -800.0, "bifurcation {} at {p:?}: {hu} HU", b["id"]);
        }
        // The true mesh of the phase: a PLY whose vertices lie on the lumen's edge in that CT (half way
        // between air and wall, so between the two at the nearest voxels).
        let ply = std::fs::read(at(truth["mesh"].as_str().unwrap())).unwrap();
        let header_end = ply.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
        let header = String::from_utf8_lossy(&ply[..header_end]);
        let vertices: usize = header
            .lines()
            .find_map(|l| l.strip_prefix("element vertex "))
            .unwrap()
            .parse()
            .unwrap();
        assert!(vertices > 10_000, "{vertices} vertices");
        let lumen_edge = (0..vertices).step_by(97).filter(|&i| {
            let at = header_end + 12 * i;
            let c = |k: usize| {
                f64::from(f32::from_le_bytes(
                    ply[at + 4 * k..at + 4 * k + 4].try_into().unwrap(),
                ))
            };
            let v = volume.world_to_voxel(Vector3::new(c(0), c(1), c(2)));
            let (lo, hi) = (v.map(|x| x.floor() as usize), v.map(|x| x.ceil() as usize));
            // Among the eight voxels around the vertex, some are air and some are not.
            let mut values = Vec::new();
            for k in [lo.z, hi.z] {
                for j in [lo.y, hi.y] {
                    for i in [lo.x, hi.x] {
                        values.push(volume.value(i, j, k).unwrap());
                    }
                }
            }
            values.iter().any(|&x| x < -500.0) && values.iter().any(|&x| x > -500.0)
        });
        let checked = (0..vertices).step_by(97).count();
        let on_edge = lumen_edge.count();
        // Not all: where a thin wall lets the lung show through, every voxel around is darker than the cut.
        assert!(
            on_edge as f64 >= 0.9 * checked as f64,
            "{on_edge} of {checked}"
        );
        let sensor: Vec<f64> =
            serde_json::from_value(truth["reference_sensor_ct"].clone()).unwrap();
        assert_eq!(sensor.len(), 3);
    }

    // The true camera is inside the lumen at its own instant, in every field of every frame.
    let tree: serde_json::Value =
        serde_json::from_slice(&std::fs::read(at(&manifest.tree)).unwrap()).unwrap();
    let breathing: serde_json::Value =
        serde_json::from_slice(&std::fs::read(at(&manifest.ground_truth.breathing)).unwrap())
            .unwrap();
    let rows = csv_rows(&at(&manifest.ground_truth.frames));
    assert_eq!(rows.len(), 80);
    let branches = tree["branches"].as_array().unwrap();
    for row in &rows {
        let p = Point3::new(
            row[6].parse().unwrap(),
            row[7].parse().unwrap(),
            row[8].parse().unwrap(),
        );
        // Inside the CT's air: the nearest phase's volume has air at the camera (the scope is in the lumen).
        let b1: f64 = row[4].parse().unwrap();
        let nearest = phases
            .iter()
            .enumerate()
            .min_by(|a, b| (a.1.b1 - b1).abs().total_cmp(&(b.1.b1 - b1).abs()))
            .unwrap()
            .0;
        let v = volumes[nearest].world_to_voxel(p.coords);
        let hu = volumes[nearest]
            .value(
                v.x.round() as usize,
                v.y.round() as usize,
                v.z.round() as usize,
            )
            .unwrap();
        assert!(hu < -700.0, "frame {} at {p}: {hu} HU", row[0]);
        let branch: usize = row[5].parse().unwrap();
        assert!(branch < branches.len());
    }

    // EM noise: the tip's positions scatter about the true sensor (the true camera pose through the
    // sensor-to-camera transform, in the field generator's frame) by the configured 1 mm RMS, its axis by 0.5°.
    let sensor_to_camera = camera.sensor_to_camera.unwrap();
    let truth: Vec<(f64, nalgebra::Isometry3<f64>)> = rows
        .iter()
        .map(|r| {
            let f = |k: usize| r[k].parse::<f64>().unwrap();
            let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                f(16),
                f(17),
                f(18),
                f(19),
            ));
            let camera = nalgebra::Isometry3::from_parts(
                nalgebra::Translation3::new(f(13), f(14), f(15)),
                q,
            );
            (f(1), camera * sensor_to_camera)
        })
        .collect();
    let offset = breathing["clock_offset_s"].as_f64().unwrap();
    let burst: Vec<f64> = manifest.ground_truth.em_distortion_burst_s.into();
    let (mut position_sq, mut angle_sq, mut n) = (0.0, 0.0, 0usize);
    for s in tip.tools[0].samples.iter().filter(|s| s.is_valid()) {
        let t = s.time - offset;
        if t >= burst[0] - 0.1 && t <= burst[1] + 0.1 {
            continue;
        }
        let Some(k) = truth.windows(2).position(|w| w[0].0 <= t && t <= w[1].0) else {
            continue;
        };
        let (t0, a) = truth[k];
        let (t1, b) = truth[k + 1];
        let f = (t - t0) / (t1 - t0);
        let true_position = a.translation.vector.lerp(&b.translation.vector, f);
        let true_axis = a.rotation.slerp(&b.rotation, f) * Vector3::z();
        position_sq += (s.position - true_position).norm_squared();
        angle_sq += s.axis().angle(&true_axis).to_degrees().powi(2);
        n += 1;
    }
    assert!(n >= 10, "{n} samples compared");
    let (position_rms, angle_rms) = (
        (position_sq / n as f64).sqrt(),
        (angle_sq / n as f64).sqrt(),
    );
    assert!(
        (0.65..1.35).contains(&position_rms),
        "position RMS {position_rms} mm over {n}"
    );
    assert!(
        (0.3..0.75).contains(&angle_rms),
        "axis RMS {angle_rms}° over {n}"
    );
}

#[test]
fn one_seed_one_phantom_two_seeds_two() {
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    generate(5, a.path());
    generate(5, b.path());
    generate(6, c.path());
    for file in [
        "ct/phase-3.nii.gz",
        "video/bronchoscopy.mp4",
        "em/tip.csv",
        "ground_truth/frames.csv",
        "manifest.json",
        "tree.json",
    ] {
        let (x, y, z) = (
            std::fs::read(a.path().join(file)).unwrap(),
            std::fs::read(b.path().join(file)).unwrap(),
            std::fs::read(c.path().join(file)).unwrap(),
        );
        assert!(x == y, "{file} differs between two runs of one seed");
        assert!(x != z, "{file} is the same for two seeds");
    }
}
