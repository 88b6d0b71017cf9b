//! Progress of the commands that read a whole recording (`analyze`, `info`, `export`, `allan`,
//! `calibrate`): shown only to a person (stderr is a terminal), only for a large input (at
//! least [`MIN_BYTES`]), never with `--quiet`; a bar over the messages when the file's summary
//! counts them, a counter otherwise.

use rims_record::RecordingReader;
use std::io::IsTerminal;
use std::path::Path;

/// Input size from which progress is shown (as `analyze`).
pub const MIN_BYTES: u64 = 32 << 20;
/// Messages between two updates of the bar.
const STEP: u64 = 4096;

/// Whether progress is shown for an input of `bytes` (see the module docs).
pub fn shown(quiet: bool, bytes: u64) -> bool {
    !quiet && std::io::stderr().is_terminal() && bytes >= MIN_BYTES
}

/// The reading bar: over `total` messages when known, else a counter.
pub fn reading_bar(total: Option<u64>) -> indicatif::ProgressBar {
    let b = match total {
        Some(total) => {
            let b = indicatif::ProgressBar::new(total);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{spinner} reading {bar:30} {percent:>3}% {pos}/{len} messages, ETA {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            b
        }
        None => {
            let b = indicatif::ProgressBar::new_spinner();
            b.set_style(
                indicatif::ProgressStyle::with_template("{spinner} reading {pos} messages")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_spinner()),
            );
            b
        }
    };
    b.set_draw_target(indicatif::ProgressDrawTarget::stderr_with_hz(5));
    b
}

/// The reading progress of one command.
pub struct ReadProgress {
    bar: Option<indicatif::ProgressBar>,
    n: u64,
}

impl ReadProgress {
    /// A bar for reading `path` through `reader`, or nothing (see the module docs).
    pub fn new(path: &Path, reader: &RecordingReader, quiet: bool) -> Self {
        let bytes = std::fs::metadata(path).map_or(0, |m| m.len());
        let bar =
            shown(quiet, bytes).then(|| reading_bar(reader.summary().map(|s| s.message_count)));
        Self { bar, n: 0 }
    }

    /// One message read.
    #[inline]
    pub fn tick(&mut self) {
        self.n += 1;
        if self.n.is_multiple_of(STEP) {
            if let Some(b) = &self.bar {
                b.set_position(self.n);
            }
        }
    }

    /// Reading is over: clear the bar.
    pub fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}
