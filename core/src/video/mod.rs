//! Bronchoscope video through Debian's `ffmpeg` and `ffprobe`, run as subprocesses (the pict-rs way: no
//! FFmpeg bindings to build, and a crash in a decoder cannot take the server down). Image sequences (a folder or zip of PNG/JPEG frames) are read
//! directly. Probing, the exact table
//! of frame presentation times read from the stream, random access to frame N as RGB, deinterlacing (field
//! separation or yadif) and lens undistortion from a calibration.

mod ffmpeg;
mod image_sequence;
mod undistort;

pub use ffmpeg::{
    encoder, frame_rgb, frame_rgb_sized, frame_stream, frame_stream_deinterlaced, frame_times,
    frames_rgb_run, probe, Deinterlace, Encoder, FrameStream, VideoInfo,
};
pub use image_sequence::ImageSequence;
pub use undistort::undistort;

/// Whether `head` starts like a video container carina hands to ffmpeg: MP4/MOV (`ftyp`, `moov`, `mdat`,
/// `wide`), AVI (`RIFF…AVI `), Matroska/WebM (EBML).
pub fn sniff(head: &[u8]) -> bool {
    let at4 = head.get(4..8);
    matches!(
        at4,
        Some(b"ftyp") | Some(b"moov") | Some(b"mdat") | Some(b"wide") | Some(b"free")
    ) || (head.starts_with(b"RIFF") && head.get(8..12) == Some(b"AVI "))
        || head.starts_with(&[0x1a, 0x45, 0xdf, 0xa3])
}
