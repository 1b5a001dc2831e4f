//! The bar import and export draw, apart from them so that they take it as
//! a parameter: on standard error from the CLI, hidden in tests.

use std::io::IsTerminal;

/// A progress bar on standard error (`indicatif`), drawn when standard
/// error is a terminal and silent otherwise (logs and pipes get the summary
/// only).
pub struct Progress {
    enabled: bool,
    bar: indicatif::ProgressBar,
    /// What the bar shows after the position, read when it is drawn (a
    /// message set apart from the position could be drawn a file behind).
    counts: std::sync::Arc<std::sync::Mutex<String>>,
}

impl Progress {
    pub fn stderr() -> Progress {
        Progress {
            enabled: std::io::stderr().is_terminal(),
            ..Progress::hidden()
        }
    }

    pub fn hidden() -> Progress {
        Progress {
            enabled: false,
            bar: indicatif::ProgressBar::hidden(),
            counts: Default::default(),
        }
    }

    pub(super) fn start(&mut self, label: &'static str, total: usize) {
        let total = u64::try_from(total).unwrap_or(u64::MAX);
        self.bar = if self.enabled && total > 0 {
            indicatif::ProgressBar::with_draw_target(
                Some(total),
                indicatif::ProgressDrawTarget::stderr(),
            )
        } else {
            indicatif::ProgressBar::hidden()
        };
        let counts = self.counts.clone();
        let style = indicatif::ProgressStyle::with_template(
            "{prefix} [{bar:30}] {pos}/{len} {counts} ({elapsed}, {rate}, {eta} left)",
        )
        .map(|style| {
            style
                .progress_chars("=> ")
                .with_key(
                    "counts",
                    move |_: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = w.write_str(&counts.lock().unwrap_or_else(|e| e.into_inner()));
                    },
                )
                .with_key(
                    "rate",
                    |s: &indicatif::ProgressState, w: &mut dyn std::fmt::Write| {
                        let _ = write!(w, "{:.0} files/s", s.per_sec());
                    },
                )
        });
        if let Ok(style) = style {
            self.bar.set_style(style);
        }
        self.bar.set_prefix(label);
    }

    pub(super) fn tick(&mut self, counts: &str) {
        counts.clone_into(&mut self.counts.lock().unwrap_or_else(|e| e.into_inner()));
        self.bar.inc(1);
    }

    pub(super) fn finish(&mut self) {
        self.bar.finish();
    }
}
