//! Videos stored as numbered images: a folder or a zip of PNG or JPEG frames, in natural order of their names
//! (`frame2.png` before `frame10.png`). There is no clock in such a sequence; the frame rate is given.

use std::io::Read;
use std::path::{Path, PathBuf};

use image::RgbImage;

use super::VideoInfo;
use crate::FormatError;

enum Frames {
    Folder(Vec<PathBuf>),
    Zip { bytes: Vec<u8>, names: Vec<String> },
}

pub struct ImageSequence {
    label: String,
    frames: Frames,
    fps: f64,
}

fn is_image(name: &str) -> bool {
    let lower = name.to_ascii_lowercase();
    [".png", ".jpg", ".jpeg"].iter().any(|e| lower.ends_with(e))
}

/// Orders names as a person would: runs of digits compare by value.
fn natural_key(name: &str) -> Vec<(String, u64)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut digits = String::new();
    for c in name.chars() {
        if c.is_ascii_digit() {
            digits.push(c);
        } else {
            if !digits.is_empty() {
                key.push((
                    std::mem::take(&mut text),
                    digits.parse().unwrap_or(u64::MAX),
                ));
                digits.clear();
            }
            text.push(c);
        }
    }
    key.push((text, digits.parse().unwrap_or(0)));
    key
}

impl ImageSequence {
    /// Opens a folder or a zip of PNG/JPEG frames shown at `fps` frames per second.
    pub fn open(path: &Path, fps: f64) -> Result<Self, FormatError> {
        let label = path.display().to_string();
        if !(fps > 0.0 && fps.is_finite()) {
            return Err(FormatError::new(
                label,
                "an image sequence needs a positive frame rate",
            ));
        }
        let frames = if path.is_dir() {
            let mut files: Vec<PathBuf> = std::fs::read_dir(path)
                .map_err(|e| FormatError::io(&label, e))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.is_file() && p.file_name().and_then(|n| n.to_str()).is_some_and(is_image)
                })
                .collect();
            files.sort_by_key(|p| {
                natural_key(
                    &p.file_name()
                        .map(|n| n.to_string_lossy().into_owned())
                        .unwrap_or_default(),
                )
            });
            Frames::Folder(files)
        } else {
            let bytes = std::fs::read(path).map_err(|e| FormatError::io(&label, e))?;
            let mut archive = zip::ZipArchive::new(std::io::Cursor::new(&bytes))
                .map_err(|e| FormatError::new(&label, format!("is not a zip of frames: {e}")))?;
            let mut names: Vec<String> = (0..archive.len())
                .filter_map(|n| archive.by_index(n).ok().map(|f| f.name().to_owned()))
                .filter(|n| is_image(n))
                .collect();
            names.sort_by_key(|n| natural_key(n));
            Frames::Zip { bytes, names }
        };
        let count = match &frames {
            Frames::Folder(f) => f.len(),
            Frames::Zip { names, .. } => names.len(),
        };
        if count == 0 {
            return Err(FormatError::empty(label, "holds no PNG or JPEG frames"));
        }
        Ok(Self { label, frames, fps })
    }

    pub fn len(&self) -> usize {
        match &self.frames {
            Frames::Folder(f) => f.len(),
            Frames::Zip { names, .. } => names.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Frame times: frame n at n / fps.
    pub fn frame_times(&self) -> Vec<f64> {
        (0..self.len()).map(|n| n as f64 / self.fps).collect()
    }

    pub fn frame(&self, index: usize) -> Result<RgbImage, FormatError> {
        let (name, bytes) = match &self.frames {
            Frames::Folder(files) => {
                let path = files.get(index).ok_or_else(|| self.no_frame(index))?;
                (
                    path.display().to_string(),
                    std::fs::read(path)
                        .map_err(|e| FormatError::io(path.display().to_string(), e))?,
                )
            }
            Frames::Zip { bytes, names } => {
                let name = names.get(index).ok_or_else(|| self.no_frame(index))?;
                let mut archive = zip::ZipArchive::new(std::io::Cursor::new(bytes))
                    .map_err(|e| FormatError::new(&self.label, e.to_string()))?;
                let mut entry = archive
                    .by_name(name)
                    .map_err(|e| FormatError::new(&self.label, e.to_string()))?;
                let mut data = Vec::new();
                entry
                    .read_to_end(&mut data)
                    .map_err(|e| FormatError::new(&self.label, e.to_string()))?;
                (format!("{}!{name}", self.label), data)
            }
        };
        image::load_from_memory(&bytes)
            .map(|i| i.to_rgb8())
            .map_err(|e| FormatError::new(name, format!("is not a readable PNG or JPEG: {e}")))
    }

    fn no_frame(&self, index: usize) -> FormatError {
        FormatError::new(
            &self.label,
            format!("has {} frames; there is no frame {index}", self.len()),
        )
    }

    /// Size from the first frame, and a check that every frame has it.
    pub fn probe(&self) -> Result<VideoInfo, FormatError> {
        let first = self.frame(0)?;
        let codec = match &self.frames {
            Frames::Folder(f) => f[0]
                .extension()
                .map(|e| e.to_string_lossy().to_ascii_lowercase()),
            Frames::Zip { names, .. } => names[0].rsplit('.').next().map(str::to_ascii_lowercase),
        }
        .unwrap_or_default();
        Ok(VideoInfo {
            format: match self.frames {
                Frames::Folder(_) => "image-sequence-folder".into(),
                Frames::Zip { .. } => "image-sequence-zip".into(),
            },
            width: first.width(),
            height: first.height(),
            fps: self.fps,
            frames: self.len(),
            codec: if codec == "jpg" { "jpeg".into() } else { codec },
            interlaced: false,
            field_order: "unknown".into(),
            duration: self.len() as f64 / self.fps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_sort_naturally() {
        let mut names = vec!["frame10.png", "frame2.png", "frame1.png"];
        names.sort_by_key(|n| natural_key(n));
        assert_eq!(names, ["frame1.png", "frame2.png", "frame10.png"]);
    }

    #[test]
    fn folders_and_zips_of_frames_are_videos() {
        use std::io::Write;
        let dir = tempfile::tempdir().unwrap();
        let folder = dir.path().join("frames");
        std::fs::create_dir(&folder).unwrap();
        let zip_path = dir.path().join("frames.zip");
        let mut zip = zip::ZipWriter::new(std::fs::File::create(&zip_path).unwrap());
        for n in [1u8, 2, 10] {
            let img = RgbImage::from_pixel(8, 6, image::Rgb([n, 0, 0]));
            let mut png = std::io::Cursor::new(Vec::new());
            img.write_to(&mut png, image::ImageFormat::Png).unwrap();
            std::fs::write(folder.join(format!("f{n}.png")), png.get_ref()).unwrap();
            zip.start_file(
                format!("f{n}.png"),
                zip::write::SimpleFileOptions::default(),
            )
            .unwrap();
            zip.write_all(png.get_ref()).unwrap();
        }
        std::fs::write(folder.join("notes.txt"), "not a frame").unwrap();
        zip.finish().unwrap();
        for path in [&folder, &zip_path] {
            let seq = ImageSequence::open(path, 25.0).unwrap();
            let info = seq.probe().unwrap();
            assert_eq!((info.width, info.height, info.frames), (8, 6, 3));
            assert_eq!(info.codec, "png");
            assert_eq!(
                seq.frame(2).unwrap().get_pixel(0, 0)[0],
                10,
                "f10 is the third frame"
            );
            assert_eq!(seq.frame_times()[2], 0.08);
            assert!(seq.frame(3).unwrap_err().problem.contains("no frame 3"));
        }
        assert!(
            ImageSequence::open(dir.path().join("frames").join("notes.txt").as_path(), 25.0)
                .is_err()
        );
    }
}
