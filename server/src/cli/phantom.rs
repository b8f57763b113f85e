//! `carina phantom`: the deformable airway phantom generated into a folder, with a progress bar.

use std::path::Path;

use carina_core::model_files::PhantomManifest;
use carina_core::phantom::{Options, PhantomError, Preset};
use carina_core::progress::Progress;

use super::progress_bar::TerminalProgress;

/// Generates a phantom with a progress bar on the terminal; prints each stage's time after.
pub fn generate(
    seed: u64,
    preset: Preset,
    out: &Path,
    options: &Options,
) -> Result<PhantomManifest, PhantomError> {
    let bar = TerminalProgress::new(12);
    let result = carina_core::phantom::generate(seed, preset, out, options, &Progress::new(&bar));
    eprintln!("{}", bar.finish());
    result
}

/// The command: exit 2 with the problem on a bad preset or a failed run.
pub fn run(
    seed: u64,
    preset: &str,
    out: &Path,
    dicom: bool,
    png_frames: bool,
    frames: Option<usize>,
) -> ! {
    let Some(preset) = Preset::parse(preset) else {
        eprintln!("carina phantom: --preset {preset:?} is not `demo` or `paper`");
        std::process::exit(2);
    };
    let options = Options {
        dicom,
        png_frames,
        max_frames: frames,
    };
    let started = std::time::Instant::now();
    match generate(seed, preset, out, &options) {
        Ok(_) => {
            println!(
                "phantom (seed {seed}, {}) written to {} in {:.1} s",
                preset.name(),
                out.display(),
                started.elapsed().as_secs_f64()
            );
            std::process::exit(0);
        }
        Err(e) => {
            eprintln!("carina phantom: {e}");
            std::process::exit(2);
        }
    }
}
