//! Writes small, valid seed files for the fuzz targets in `core/fuzz/` through carina's own writers, so that
//! every run starts from inputs that reach deep into each parser (the real samples are added by `fuzz/run.sh`).
//!
//! `cargo run -p carina-core --example fuzz_seeds -- DIR` writes `DIR/<target>/…`.

use carina_core::em::{
    write_plain_csv, write_plus_sequence, Dof, Sample, SampleStatus, Tool, TrackingLog,
};
use carina_core::formats::{dicom, metaimage, nifti};
use carina_core::{CtVolume, Voxels};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use std::path::Path;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args().nth(1).ok_or("usage: fuzz_seeds DIR")?;
    let out = Path::new(&out);
    let dir = |name: &str| -> std::io::Result<std::path::PathBuf> {
        let d = out.join(name);
        std::fs::create_dir_all(&d)?;
        Ok(d)
    };

    let oblique = Rotation3::from_euler_angles(0.1, -0.2, 0.3).into_inner();
    let volumes = [
        small_volume([4, 3, 2], Matrix3::identity(), false),
        small_volume([5, 4, 3], oblique, true),
    ];
    for (n, volume) in volumes.iter().enumerate() {
        std::fs::write(
            dir("nifti")?.join(format!("{n}.nii")),
            nifti::encode(volume),
        )?;
        nifti::write(&dir("nifti")?.join(format!("{n}.nii.gz")), volume)?;
        for compress in [false, true] {
            let path = dir("metaimage")?.join(format!("{n}-{compress}.mha"));
            metaimage::write(&path, volume, metaimage::WriteOptions { compress })?;
        }
        let series = out.join(format!("series-{n}"));
        dicom::write_series(&series, volume, "fuzz seed")?;
        let mut slices: Vec<_> = std::fs::read_dir(&series)?.collect::<Result<_, _>>()?;
        slices.sort_by_key(|e| e.file_name());
        std::fs::copy(slices[0].path(), dir("dicom")?.join(format!("{n}.dcm")))?;
        std::fs::remove_dir_all(&series)?;
    }
    let nrrd = dir("nrrd")?;
    std::fs::write(
        nrrd.join("raw.nrrd"),
        [
            &b"NRRD0004\ntype: short\ndimension: 3\nsizes: 2 2 2\nspace: left-posterior-superior\n\
space directions: (1,0,0) (0,1,0) (0,0,2.5)\nspace origin: (-10,20,30.5)\nendian: little\nencoding: raw\n\n"[..],
            &[0u8; 16][..],
        ]
        .concat(),
    )?;
    std::fs::write(
        nrrd.join("text.nrrd"),
        "NRRD0005\ntype: float\ndimension: 3\nsizes: 2 1 2\nspace: RAS\nspace directions: (-1,0,0) (0,-1,0) (0,0,1)\n\
space origin: (0,0,0)\nencoding: text\n\n-1000 40.5\n3 7\n",
    )?;

    let log = small_log();
    std::fs::write(
        dir("plus_sequence")?.join("log.igs.mha"),
        write_plus_sequence(&log),
    )?;
    std::fs::write(dir("plain_csv")?.join("log.csv"), write_plain_csv(&log))?;
    std::fs::write(
        dir("ndi_csv")?.join("track.csv"),
        "Tools,Time [sec],Port 0x01: Aurora 5DOF s/n:3AC4,Frame,Face,State,Q0,Qx,Qy,Qz,Tx,Ty,Tz,Error,\
Port 0x02: Reference,Frame,Face,State,Rx,Ry,Rz,Tx,Ty,Tz,Error\n\
2,10.000,,1201,1,OK,1,0,0,0,1.5,2.5,-300.0,0.12,,1201,1,OK,0,0,90,10,20,30,0.2\n\
2,10.025,,1202,1,Missing,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,-3.697314E28,,1202,1,OK,0,0,90,10,20,31,0.2\n",
    )?;
    std::fs::write(
        dir("camera_calibration")?.join("pinhole.yml"),
        "%YAML:1.0\n---\nimage_width: 720\nimage_height: 576\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 300., 0., 360., 0., 300., 288., 0., 0., 1. ]\n\
distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -0.3, 0.1, 0.001, -0.001, 0. ]\n",
    )?;
    std::fs::write(
        dir("camera_calibration")?.join("fisheye.json"),
        r#"{"image_width":720,"image_height":576,"model":"fisheye","camera_matrix":{"type_id":"opencv-matrix","rows":3,"cols":3,"dt":"d","data":[260,0,360,0,260,288,0,0,1]},"distortion_coefficients":{"type_id":"opencv-matrix","rows":1,"cols":4,"dt":"d","data":[0.1,-0.02,0.003,0]}}"#,
    )?;
    println!("seeds written under {}", out.display());
    Ok(())
}

fn small_volume(dims: [usize; 3], direction: Matrix3<f64>, float: bool) -> CtVolume {
    let n = dims.iter().product::<usize>();
    let voxels = if float {
        Voxels::F32((0..n).map(|i| i as f32 * 7.25 - 1000.0).collect())
    } else {
        Voxels::I16((0..n).map(|i| (i as i16) * 37 - 1024).collect())
    };
    CtVolume::new(
        dims,
        [0.7, 0.8, 2.5],
        [-120.5, 33.0, 7.25],
        direction,
        voxels,
    )
    .expect("seed geometry is valid")
}

fn small_log() -> TrackingLog {
    let tool = |name: &str, dof| Tool {
        name: name.into(),
        dof,
        samples: (0..4)
            .map(|i| Sample {
                time: 10.0 + i as f64 * 0.025,
                position: Vector3::new(i as f64, -2.0, 3.5),
                rotation: UnitQuaternion::from_euler_angles(0.1 * i as f64, 0.2, 0.0),
                status: if i == 2 {
                    SampleStatus::Missing
                } else {
                    SampleStatus::Valid
                },
                error: Some(0.12),
            })
            .collect(),
    };
    TrackingLog {
        format: "carina-csv",
        tools: vec![tool("Tip", Dof::Five), tool("Reference", Dof::Six)],
        warnings: vec![],
    }
}
