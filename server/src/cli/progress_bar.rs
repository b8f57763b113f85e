//! The terminal's view of a long stage: a progress bar with the stage's name, and how long each stage took.

use std::sync::Mutex;
use std::time::Instant;

use carina_core::progress::ProgressSink;

pub struct TerminalProgress {
    bar: indicatif::ProgressBar,
    stages: Mutex<Vec<(String, Instant)>>,
}

impl TerminalProgress {
    /// A bar over 0–1000 with a stage message `message_width` characters wide.
    pub fn new(message_width: usize) -> Self {
        let bar = indicatif::ProgressBar::new(1000);
        let template =
            format!("{{spinner}} {{msg:{message_width}}} [{{bar:40}}] {{percent:>3}}% {{elapsed}}");
        bar.set_style(
            indicatif::ProgressStyle::with_template(&template)
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        Self {
            bar,
            stages: Mutex::new(Vec::new()),
        }
    }

    /// Clears the bar and says how long each stage took (`stage 1.2 s, …`).
    pub fn finish(self) -> String {
        self.bar.finish_and_clear();
        let mut stages = self.stages.into_inner().unwrap_or_default();
        stages.push((String::new(), Instant::now()));
        stages
            .windows(2)
            .map(|w| format!("{} {:.1} s", w[0].0, (w[1].1 - w[0].1).as_secs_f64()))
            .collect::<Vec<_>>()
            .join(", ")
    }
}

impl ProgressSink for TerminalProgress {
    fn report(&self, stage: &str, fraction: f64) {
        if let Ok(mut stages) = self.stages.lock() {
            if stages.last().is_none_or(|(s, _)| s != stage) {
                stages.push((stage.to_owned(), Instant::now()));
            }
        }
        self.bar.set_message(stage.to_owned());
        self.bar.set_position((fraction * 1000.0) as u64);
    }

    /// Ctrl-C ends the process, and the files it writes are renamed into place only when whole.
    fn stop_requested(&self) -> bool {
        false
    }
}
