//! The one handle every long stage takes: it reports a stage and a fraction, and answers "stop".
//!
//! A stage calls [`Progress::check`] between pieces of work that each take well under a second on a chest-sized
//! volume, and returns [`Stopped`] as soon as it says so; the caller (a progress bar, a job) decides what a stop
//! means. Nested stages get a [`Progress::part`] of their parent's span and a prefix for their stage names, so
//! the fractions a sink sees rise from 0 to 1 over the whole call.

use std::sync::atomic::{AtomicBool, Ordering};

/// Where reports go and where a stop comes from: a job's record, a terminal's progress bar, a test.
pub trait ProgressSink: Sync {
    /// `stage` names what is running now (with its callers' prefixes); `fraction` is of the whole call, 0 to 1.
    fn report(&self, stage: &str, fraction: f64);
    /// Whether the work should stop now. Called often, from any thread: keep it to an atomic load.
    fn stop_requested(&self) -> bool;
}

/// The work was asked to stop and did, leaving nothing half-written behind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("stopped on request")]
pub struct Stopped;

/// A sink that reports nowhere and never stops.
struct Silent;

impl ProgressSink for Silent {
    fn report(&self, _: &str, _: f64) {}
    fn stop_requested(&self) -> bool {
        false
    }
}

static SILENT: Silent = Silent;

/// A sink from a closure, with an optional flag that asks for a stop.
pub struct ReportTo<'a, F: Fn(&str, f64) + Sync> {
    report: F,
    stop: Option<&'a AtomicBool>,
}

impl<'a, F: Fn(&str, f64) + Sync> ReportTo<'a, F> {
    pub fn new(report: F) -> Self {
        Self { report, stop: None }
    }

    /// Stops the work once `stop` is set.
    pub fn stopping_on(self, stop: &'a AtomicBool) -> Self {
        Self {
            stop: Some(stop),
            ..self
        }
    }
}

impl<F: Fn(&str, f64) + Sync> ProgressSink for ReportTo<'_, F> {
    fn report(&self, stage: &str, fraction: f64) {
        (self.report)(stage, fraction)
    }
    fn stop_requested(&self) -> bool {
        self.stop.is_some_and(|s| s.load(Ordering::Relaxed))
    }
}

/// A stage's view of its sink: its span of the whole call's fraction and the prefix of its stage names.
#[derive(Clone)]
pub struct Progress<'a> {
    sink: &'a dyn ProgressSink,
    prefix: String,
    start: f64,
    end: f64,
}

impl Default for Progress<'_> {
    fn default() -> Self {
        Self::none()
    }
}

impl std::fmt::Debug for Progress<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("prefix", &self.prefix)
            .field("span", &(self.start..self.end))
            .finish()
    }
}

impl<'a> Progress<'a> {
    pub fn new(sink: &'a dyn ProgressSink) -> Self {
        Self {
            sink,
            prefix: String::new(),
            start: 0.0,
            end: 1.0,
        }
    }

    /// Reports nowhere, never stops: for callers with nobody watching (tests, examples, one-off tools).
    pub fn none() -> Progress<'static> {
        Progress::new(&SILENT)
    }

    /// `stage` has reached `fraction` (0 to 1) of this handle's span.
    pub fn report(&self, stage: &str, fraction: f64) {
        let f = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            0.0
        };
        let at = self.start + f * (self.end - self.start);
        if self.prefix.is_empty() {
            self.sink.report(stage, at);
        } else {
            self.sink.report(&format!("{}{stage}", self.prefix), at);
        }
    }

    /// `Err(Stopped)` once the sink asks for a stop.
    pub fn check(&self) -> Result<(), Stopped> {
        if self.sink.stop_requested() {
            Err(Stopped)
        } else {
            Ok(())
        }
    }

    /// Reports and checks in one call, at the start of a piece of work.
    pub fn enter(&self, stage: &str, fraction: f64) -> Result<(), Stopped> {
        self.report(stage, fraction);
        self.check()
    }

    /// The handle for a sub-stage that runs over `from..to` of this one's span.
    pub fn part(&self, from: f64, to: f64) -> Progress<'a> {
        let span = self.end - self.start;
        Progress {
            sink: self.sink,
            prefix: self.prefix.clone(),
            start: self.start + from.clamp(0.0, 1.0) * span,
            end: self.start + to.clamp(0.0, 1.0) * span,
        }
    }

    /// The same span with `prefix` before every stage name (`"phase 2: "`).
    pub fn named(&self, prefix: &str) -> Progress<'a> {
        Progress {
            prefix: format!("{}{prefix}", self.prefix),
            ..self.clone()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Mutex;

    #[test]
    fn parts_map_into_their_parents_span_with_their_prefixes() {
        let seen = Mutex::new(Vec::new());
        let sink = ReportTo::new(|s: &str, f| seen.lock().unwrap().push((s.to_owned(), f)));
        let top = Progress::new(&sink);
        top.report("start", 0.0);
        let phase = top.part(0.5, 1.0).named("phase 1: ");
        phase.report("mesh", 0.5);
        phase.part(0.0, 0.5).named("step ").report("a", 1.0);
        phase.report("over", 7.0);
        phase.report("nan", f64::NAN);
        let seen = seen.into_inner().unwrap();
        assert_eq!(
            seen,
            vec![
                ("start".into(), 0.0),
                ("phase 1: mesh".into(), 0.75),
                ("phase 1: step a".into(), 0.75),
                ("phase 1: over".into(), 1.0),
                ("phase 1: nan".into(), 0.5),
            ]
        );
    }

    #[test]
    fn a_set_flag_stops_every_handle_made_from_the_sink() {
        let stop = AtomicBool::new(false);
        let sink = ReportTo::new(|_: &str, _| {}).stopping_on(&stop);
        let top = Progress::new(&sink);
        let inner = top.part(0.2, 0.4).named("x: ");
        assert_eq!(inner.check(), Ok(()));
        stop.store(true, Ordering::Relaxed);
        assert_eq!(inner.check(), Err(Stopped));
        assert_eq!(top.enter("y", 0.5), Err(Stopped));
        assert_eq!(Progress::none().check(), Ok(()));
    }
}
