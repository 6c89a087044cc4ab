//! A progress bar around any frame sink, for long replays on a terminal.

use deformstream::pipeline::{FrameOutput, FrameSink, LiveStats, SkippedFrame};
use indicatif::{ProgressBar, ProgressStyle};

/// Wraps a sink and advances a progress bar per frame (hidden when stderr is not a terminal).
pub struct Progress<S> {
    inner: S,
    bar: ProgressBar,
}

impl<S: FrameSink> Progress<S> {
    /// `total` = expected frames; 0 = unknown (looping): a spinner instead of a bar.
    pub fn new(inner: S, total: u64) -> Self {
        let bar = if total > 0 {
            ProgressBar::new(total)
        } else {
            ProgressBar::new_spinner()
        };
        bar.set_style(
            ProgressStyle::with_template(
                "{spinner} [{elapsed_precise}] {bar:30} {pos}/{len} frames {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        Self { inner, bar }
    }

    /// Clears the bar.
    pub fn finish(&mut self) {
        self.bar.finish_and_clear();
    }
}

impl<S: FrameSink> FrameSink for Progress<S> {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        self.inner.frame(out, live);
        self.bar.inc(1);
        let passed = if live.passed_over > 0 {
            format!(", {} passed over", live.passed_over)
        } else {
            String::new()
        };
        self.bar.set_message(format!(
            "{:.0} fps, {} pts, {} skipped{passed}",
            live.fps,
            out.scan.points.len(),
            live.skipped
        ));
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        self.bar.suspend(|| {});
        self.inner.skipped(skip);
    }
}

/// A bar counting `total` items of `what` with elapsed time and ETA (shared by the commands
/// that render, load or evaluate many items).
pub fn counter(total: u64, what: &str) -> ProgressBar {
    let bar = ProgressBar::new(total);
    let template = format!(
        "{{spinner}} [{{elapsed_precise}}] {{bar:30}} {{pos}}/{{len}} {what} (eta {{eta}})"
    );
    bar.set_style(
        ProgressStyle::with_template(&template).unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar
}
