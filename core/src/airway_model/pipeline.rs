//! The airway model from a subject's volumes to its files, the one function the command line and the job call:
//! each volume is read when its turn comes (one CT in memory at a time besides the analyses), put through the
//! airway stages, and with two phases or more the motion model is built over them.

use crate::error::FormatError;
use crate::model_files::airway_report::PhaseSource;
use crate::model_files::output_files::{airway_files, model_files};
use crate::model_files::{AirwayReport, ModelReport, OutputFile, ShapeModelFile};
use crate::progress::{Progress, Stopped};
use crate::segmentation::MaskLabels;
use crate::CtVolume;

use super::{
    analyse, build, AirwayAnalysis, AirwayError, AirwayInput, AirwayOptions, ModelOptions,
    MotionModel,
};

/// One volume: where it came from, and how to read it when its turn comes.
pub struct PhaseInput<'a> {
    pub source: PhaseSource,
    pub read: Box<dyn FnOnce() -> Result<CtVolume, FormatError> + 'a>,
}

impl<'a> PhaseInput<'a> {
    /// The volume file at `path` (any format carina reads), named by its path.
    pub fn file(path: &'a std::path::Path) -> Self {
        Self {
            source: PhaseSource {
                name: path.display().to_string(),
                asset: None,
            },
            read: Box::new(move || {
                Ok(crate::formats::read_volume(path, &Default::default())?.volume)
            }),
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
pub struct PipelineOptions<'a> {
    pub airway: AirwayOptions,
    pub model: ModelOptions,
    /// The volumes are ready-made masks, with these of their labels airway; `None`: they are CT.
    pub mask: Option<MaskLabels<'a>>,
}

#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    #[error("no volume was given")]
    NoPhases,
    #[error("the reference phase {reference} is not one of the {phases} phases (0-based)")]
    NoSuchReference { reference: usize, phases: usize },
    #[error("phase {phase}")]
    Read {
        phase: usize,
        #[source]
        source: FormatError,
    },
    #[error("phase {phase} ({name})")]
    Phase {
        phase: usize,
        name: String,
        #[source]
        source: AirwayError,
    },
    #[error("motion model")]
    Model(#[source] AirwayError),
    #[error(transparent)]
    Stopped(#[from] Stopped),
}

pub struct PhaseResult {
    pub analysis: AirwayAnalysis,
    pub report: AirwayReport,
}

pub struct BuiltModel {
    pub model: MotionModel,
    pub shape_model: ShapeModelFile,
    /// The model's measures with every phase's report.
    pub report: ModelReport,
}

pub struct PipelineOutput {
    pub phases: Vec<PhaseResult>,
    /// With two phases or more.
    pub model: Option<BuiltModel>,
}

impl PipelineOutput {
    /// Every file: one volume's under their plain names; with several, each phase's under `phase-k-` and the
    /// model's.
    pub fn files(&self) -> Vec<OutputFile> {
        (0..self.parts()).flat_map(|k| self.part_files(k)).collect()
    }

    /// How many parts [`PipelineOutput::part_files`] gives: each phase, and the model if there is one.
    pub fn parts(&self) -> usize {
        self.phases.len() + usize::from(self.model.is_some())
    }

    /// The files of part `k`: phase k's, or after the phases the model's (encoding them takes seconds on a
    /// chest CT, so a caller can store them part by part and stop between).
    pub fn part_files(&self, k: usize) -> Vec<OutputFile> {
        match (self.phases.get(k), &self.model) {
            (Some(p), _) => {
                let prefix = if self.phases.len() == 1 {
                    String::new()
                } else {
                    format!("phase-{k}-")
                };
                airway_files(&p.analysis, &p.report, &prefix)
            }
            (None, Some(m)) if k == self.phases.len() => {
                model_files(&m.model, &m.shape_model, &m.report)
            }
            _ => Vec::new(),
        }
    }
}

/// Runs the airway stages on every phase and, with two or more, builds the motion model. The per-volume stages
/// take 70 % of the progress with several phases (they are most of the time), all of it with one.
pub fn run(
    phases: Vec<PhaseInput<'_>>,
    options: &PipelineOptions<'_>,
    progress: &Progress<'_>,
) -> Result<PipelineOutput, PipelineError> {
    let n = phases.len();
    if n == 0 {
        return Err(PipelineError::NoPhases);
    }
    if n > 1 && options.model.reference >= n {
        return Err(PipelineError::NoSuchReference {
            reference: options.model.reference,
            phases: n,
        });
    }
    let share = if n > 1 { 0.7 } else { 1.0 };
    let mut analyses = Vec::with_capacity(n);
    let mut reports = Vec::with_capacity(n);
    for (k, phase) in phases.into_iter().enumerate() {
        let part = progress
            .part(
                share * k as f64 / n as f64,
                share * (k + 1) as f64 / n as f64,
            )
            .named(&if n > 1 {
                format!("phase {k}: ")
            } else {
                String::new()
            });
        part.enter(&format!("reading {}", phase.source.name), 0.0)?;
        let volume = (phase.read)().map_err(|source| PipelineError::Read { phase: k, source })?;
        let input = match options.mask {
            Some(which) => AirwayInput::Mask(&volume, which),
            None => AirwayInput::Ct(&volume),
        };
        let analysis = analyse(input, &options.airway, &part).map_err(|e| match e {
            AirwayError::Stopped(s) => PipelineError::Stopped(s),
            source => PipelineError::Phase {
                phase: k,
                name: phase.source.name.clone(),
                source,
            },
        })?;
        drop(volume);
        reports.push(analysis.report(phase.source));
        analyses.push(analysis);
    }
    let model = if n < 2 {
        None
    } else {
        let model = build(
            &analyses,
            &options.model,
            &progress.part(share, 1.0).named("model: "),
        )
        .map_err(|e| match e {
            AirwayError::Stopped(s) => PipelineError::Stopped(s),
            e => PipelineError::Model(e),
        })?;
        let sources: Vec<String> = reports.iter().map(|r| r.source.name.clone()).collect();
        let shape_model = ShapeModelFile::of(&model, &sources);
        let mut report = model.report.clone();
        report.phase_reports = reports.clone();
        Some(BuiltModel {
            model,
            shape_model,
            report,
        })
    };
    let results = analyses
        .into_iter()
        .zip(reports)
        .map(|(analysis, report)| PhaseResult { analysis, report })
        .collect();
    Ok(PipelineOutput {
        phases: results,
        model,
    })
}
