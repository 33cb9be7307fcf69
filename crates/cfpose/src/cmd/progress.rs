//! The progress bars of the subcommands: one style (prefix, bar, position, message, ETA),
//! drawn on stderr and only on a terminal.

use std::borrow::Cow;

use indicatif::{ProgressBar, ProgressStyle};

/// The one bar template: `PREFIX [=====>    ] POS/LEN MESSAGE ETA 1m`.
pub const BAR_TEMPLATE: &str = "{prefix} [{bar:30}] {pos}/{len} {msg} ETA {eta}";

/// A bar of `len` steps labelled `prefix`, with `msg` (e.g. the unit, `frames`) after the
/// position.
pub fn bar(len: u64, prefix: impl Into<Cow<'static, str>>, msg: &'static str) -> ProgressBar {
    let bar = ProgressBar::new(len);
    bar.set_style(
        ProgressStyle::with_template(BAR_TEMPLATE)
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> "),
    );
    bar.set_prefix(prefix);
    bar.set_message(msg);
    bar
}

/// One progress bar per epoch (prefix, position, message, ETA) and a plain line per finished
/// epoch; shared by the pose and segmentation trainers' observers.
#[derive(Default)]
pub struct EpochBar {
    bar: Option<ProgressBar>,
}

impl EpochBar {
    /// Replaces the bar with a new one of `len` steps.
    pub fn start(&mut self, len: usize, prefix: String) {
        self.clear();
        self.bar = Some(bar(len as u64, prefix, ""));
    }

    /// Moves the bar to `pos` (when `Some`) and shows `msg`.
    pub fn update(&self, pos: Option<usize>, msg: String) {
        if let Some(b) = &self.bar {
            if let Some(p) = pos {
                b.set_position(p as u64);
            }
            b.set_message(msg);
        }
    }

    /// Clears the bar and prints the epoch's line.
    pub fn finish(&mut self, line: &str) {
        self.clear();
        eprintln!("{line}");
    }

    /// Prints a note above the bar.
    pub fn note(&self, s: &str) {
        match &self.bar {
            Some(b) => b.println(s),
            None => eprintln!("{s}"),
        }
    }

    fn clear(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
