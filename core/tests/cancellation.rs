//! Every long stage stops when asked: the airway pipeline over two phases of the `paper` phantom, and the
//! phantom's own generation, are asked to stop part-way through each stage they report, from another thread as
//! a job's cancellation would arrive, and must return `Stopped` promptly, having reported no later stage.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use carina_core::airway_model::{self, PhaseInput, PipelineError, PipelineOptions};
use carina_core::model_files::airway_report::PhaseSource;
use carina_core::phantom::{self, airway_geometry::AirwayGeometry, ct_phase, Preset, Spec};
use carina_core::progress::{Progress, ProgressSink};
use carina_core::CtVolume;

/// The bound for a job; the stages here answer far sooner.
const PROMPT: Duration = Duration::from_secs(2);

fn paper_phase(n: usize) -> CtVolume {
    let spec = Spec::of(Preset::Paper);
    let tree = phantom::airway_tree(1, &spec);
    let field = phantom::breathing_field(&tree);
    let grid = phantom::ct_grid(&tree, &spec);
    let b1 = phantom::phase_b1(&spec, phantom::CT_PHASES[n]);
    ct_phase::rasterise(
        &AirwayGeometry::at(&tree, &field, b1),
        &grid,
        spec.ct_noise_hu,
        n as u64,
    )
}

/// Records each stage as it begins, and asks for a stop `delay` after `target` begins, from a thread of its own
/// (at once, from the stage's own report, when `delay` is zero).
struct StopDuring {
    target: Option<String>,
    delay: Duration,
    stop: Arc<AtomicBool>,
    seen: Mutex<Vec<(String, Instant)>>,
    asked_at: Arc<Mutex<Option<Instant>>>,
    after_stop: Mutex<Vec<String>>,
    armed: Arc<(Mutex<Option<Instant>>, Condvar)>,
}

impl StopDuring {
    fn new(target: Option<&str>, delay: Duration) -> Arc<Self> {
        let sink = Arc::new(Self {
            target: target.map(str::to_owned),
            delay,
            stop: Arc::new(AtomicBool::new(false)),
            seen: Mutex::new(Vec::new()),
            asked_at: Arc::new(Mutex::new(None)),
            after_stop: Mutex::new(Vec::new()),
            armed: Arc::new((Mutex::new(None), Condvar::new())),
        });
        let (stop, asked_at, armed, delay) = (
            sink.stop.clone(),
            sink.asked_at.clone(),
            sink.armed.clone(),
            sink.delay,
        );
        std::thread::spawn(move || {
            let (lock, ready) = &*armed;
            let mut began = lock.lock().unwrap();
            while began.is_none() {
                began = ready.wait(began).unwrap();
            }
            let began = began.unwrap();
            std::thread::sleep((began + delay).saturating_duration_since(Instant::now()));
            if !stop.load(Ordering::SeqCst) {
                *asked_at.lock().unwrap() = Some(Instant::now());
                stop.store(true, Ordering::SeqCst);
            }
        });
        sink
    }

    fn stages(&self) -> Vec<(String, Instant)> {
        self.seen.lock().unwrap().clone()
    }
}

impl ProgressSink for StopDuring {
    fn report(&self, stage: &str, _: f64) {
        if self.stop.load(Ordering::SeqCst) {
            self.after_stop.lock().unwrap().push(stage.to_owned());
            return;
        }
        let mut seen = self.seen.lock().unwrap();
        if seen.last().is_none_or(|(s, _)| s != stage) {
            seen.push((stage.to_owned(), Instant::now()));
            if self.target.as_deref() == Some(stage) {
                // "At its start" is asked here and now: a thread woken for it could come after a short stage's
                // last check on a loaded machine.
                if self.delay.is_zero() {
                    *self.asked_at.lock().unwrap() = Some(Instant::now());
                    self.stop.store(true, Ordering::SeqCst);
                }
                let (lock, ready) = &*self.armed;
                *lock.lock().unwrap() = Some(Instant::now());
                ready.notify_all();
            }
        }
    }

    fn stop_requested(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }
}

/// How long each stage ran in a full run, in the order they began.
fn durations(stages: &[(String, Instant)], end: Instant) -> Vec<(String, Duration)> {
    stages
        .iter()
        .enumerate()
        .map(|(k, (s, at))| {
            let next = stages.get(k + 1).map_or(end, |n| n.1);
            (s.clone(), next - *at)
        })
        .collect()
}

/// Runs `work` once to completion, then once per stage it reported, stopped half-way through that stage.
fn stops_in_every_stage<E: std::fmt::Debug>(
    what: &str,
    least_stages: usize,
    work: impl Fn(&Progress<'_>) -> Result<(), E>,
    is_stopped: impl Fn(&E) -> bool,
) {
    let full = StopDuring::new(None, Duration::ZERO);
    let sink: &dyn ProgressSink = &*full;
    work(&Progress::new(sink)).expect("the full run succeeds");
    let mut stages = durations(&full.stages(), Instant::now());
    // A "done" is the end of a part, with nothing of its own to stop.
    stages.retain(|(s, _)| !s.ends_with("done"));
    assert!(
        stages.len() >= least_stages,
        "{what}: only {stages:?} reported"
    );
    let mut worst = (Duration::ZERO, String::new());
    for (k, (stage, took)) in stages.iter().enumerate() {
        // A quarter of the way into the stage as the full run timed it; at its start for the last, which a
        // quicker run could otherwise finish before the request.
        let delay = if k + 1 == stages.len() {
            Duration::ZERO
        } else {
            *took / 4
        };
        let sink = StopDuring::new(Some(stage), delay);
        let as_sink: &dyn ProgressSink = &*sink;
        let result = work(&Progress::new(as_sink));
        let returned = Instant::now();
        let asked = sink.asked_at.lock().unwrap().expect("the stop was asked");
        let err = result.expect_err(&format!("{what}: not stopped in {stage:?}"));
        assert!(is_stopped(&err), "{what}: {stage:?} ended with {err:?}");
        let latency = returned - asked;
        if latency > worst.0 {
            worst = (latency, stage.clone());
        }
        assert!(
            latency < PROMPT,
            "{what}: stopped {latency:?} after the request in {stage:?}"
        );
        // At most the stage whose start noticed the stop is reported after it.
        let later = sink.after_stop.lock().unwrap().clone();
        assert!(
            later.len() <= 1,
            "{what}: went on to {later:?} after the stop in {stage:?}"
        );
    }
    eprintln!(
        "{what}: {} stages, each stopped; the slowest answered {:?} after the request, in {:?}",
        stages.len(),
        worst.0,
        worst.1
    );
}

#[test]
fn the_airway_pipeline_stops_in_every_stage() {
    let volumes = [paper_phase(0), paper_phase(3)];
    stops_in_every_stage(
        "pipeline",
        12,
        |progress| {
            let phases = volumes
                .iter()
                .enumerate()
                .map(|(k, v)| PhaseInput {
                    source: PhaseSource {
                        name: format!("phase-{k}"),
                        asset: None,
                    },
                    read: Box::new(move || Ok(v.clone())),
                })
                .collect();
            airway_model::run(phases, &PipelineOptions::default(), progress).map(|_| ())
        },
        |e| matches!(e, PipelineError::Stopped(_)),
    );
}

#[test]
fn phantom_generation_stops_in_every_stage() {
    let options = phantom::Options {
        max_frames: Some(30),
        ..Default::default()
    };
    stops_in_every_stage(
        "phantom",
        4,
        |progress| {
            let dir = tempfile::tempdir().unwrap();
            phantom::generate(1, Preset::Demo, dir.path(), &options, progress).map(|_| ())
        },
        |e| matches!(e, phantom::PhantomError::Stopped(_)),
    );
}
