//! Video through ffmpeg, on clips that ffmpeg generates here (lavfi test sources), so that every frame is known.

use std::path::{Path, PathBuf};
use std::process::Command;

use carina_core::video::{frame_rgb, frame_times, frames_rgb_run, probe, Deinterlace};

fn make(dir: &Path, name: &str, args: &[&str]) -> PathBuf {
    let path = dir.join(name);
    let status = Command::new("ffmpeg")
        .args(["-v", "error", "-y", "-f", "lavfi"])
        .args(args)
        .arg(&path)
        .status()
        .expect("ffmpeg runs (apt-get install ffmpeg)");
    assert!(status.success());
    path
}

fn all_frames(path: &Path, width: u32, height: u32) -> Vec<Vec<u8>> {
    let out = Command::new("ffmpeg")
        .args(["-v", "error", "-i"])
        .arg(path)
        .args(["-f", "rawvideo", "-pix_fmt", "rgb24", "pipe:1"])
        .output()
        .unwrap();
    out.stdout
        .chunks((width * height * 3) as usize)
        .map(<[u8]>::to_vec)
        .collect()
}

#[test]
fn h264_mp4_probe_frame_table_and_random_access() {
    let dir = tempfile::tempdir().unwrap();
    let video = make(
        dir.path(),
        "a.mp4",
        &[
            "-i",
            "testsrc2=size=320x240:rate=25",
            "-frames:v",
            "60",
            "-c:v",
            "libx264",
            "-pix_fmt",
            "yuv420p",
        ],
    );
    let info = probe(&video).unwrap();
    assert_eq!((info.width, info.height, info.frames), (320, 240, 60));
    assert_eq!(info.fps, 25.0);
    assert_eq!(info.codec, "h264");
    assert!(!info.interlaced);
    let times = frame_times(&video).unwrap();
    assert_eq!(times.len(), 60);
    for (n, t) in times.iter().enumerate() {
        assert!((t - n as f64 / 25.0).abs() < 1e-6, "frame {n} at {t}");
    }
    let reference = all_frames(&video, 320, 240);
    for n in [0, 1, 37, 59] {
        let frame = frame_rgb(&video, &times, n, None).unwrap();
        assert_eq!(frame.dimensions(), (320, 240));
        assert!(
            frame.as_raw() == &reference[n],
            "random access to frame {n} gives frame {n}"
        );
    }
    let err = frame_rgb(&video, &times, 60, None).unwrap_err();
    assert!(err.problem.contains("there is no frame 60"), "{err}");
    // A run from one decoder is the same frames, and stops where the video does.
    for (first, count, expected) in [(0, 25, 25), (25, 25, 25), (50, 25, 10), (59, 4, 1)] {
        let run = frames_rgb_run(&video, &times, first, count, None, Some((320, 240))).unwrap();
        assert_eq!(run.len(), expected, "frames from {first}");
        for (k, frame) in run.iter().enumerate() {
            assert!(
                frame.as_raw() == &reference[first + k],
                "frame {k} of the run from {first} is frame {}",
                first + k
            );
        }
    }
}

#[test]
fn mjpeg_avi_and_interlaced_pal() {
    let dir = tempfile::tempdir().unwrap();
    let avi = make(
        dir.path(),
        "b.avi",
        &[
            "-i",
            "testsrc2=size=320x240:rate=25",
            "-frames:v",
            "30",
            "-c:v",
            "mjpeg",
        ],
    );
    let info = probe(&avi).unwrap();
    assert_eq!((info.codec.as_str(), info.frames), ("mjpeg", 30));
    let pal = make(
        dir.path(),
        "c.mp4",
        &[
            "-i",
            "testsrc2=size=720x576:rate=25",
            "-frames:v",
            "10",
            "-c:v",
            "libx264",
            "-flags",
            "+ildct+ilme",
            "-x264-params",
            "tff=1",
            "-pix_fmt",
            "yuv420p",
        ],
    );
    let info = probe(&pal).unwrap();
    assert!(info.interlaced);
    assert_eq!(info.field_order, "tt");
    let times = frame_times(&pal).unwrap();
    for mode in [
        Deinterlace::TopField,
        Deinterlace::BottomField,
        Deinterlace::Yadif,
    ] {
        let frame = frame_rgb(&pal, &times, 4, Some(mode)).unwrap();
        assert_eq!(frame.dimensions(), (720, 576), "{mode:?}");
    }
    // Field separation doubles lines: rows 2k and 2k+1 of the top field are equal.
    let top = frame_rgb(&pal, &times, 4, Some(Deinterlace::TopField)).unwrap();
    for y in (0..576).step_by(2).take(50) {
        assert_eq!(top.get_pixel(100, y), top.get_pixel(100, y + 1));
    }
}

#[test]
fn what_is_not_video_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("notes.mp4");
    std::fs::write(&path, "not a video").unwrap();
    let err = probe(&path).unwrap_err();
    assert!(err.file.ends_with("notes.mp4"));
    assert!(err.problem.contains("is not a video"), "{err}");
}
