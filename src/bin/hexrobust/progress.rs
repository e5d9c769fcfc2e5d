//! The progress bar every long command shows on standard error: the stage (instances,
//! a search's generation, a subset simulation's level, a shard, …), how far it is and
//! the time elapsed. Drawn only when standard error is a terminal and the command does
//! not print JSON; otherwise nothing is written, so logs and pipes stay clean.

use hexrobust::analysis::Progress;
use std::io::IsTerminal;

/// Whether a bar may draw: standard error is a terminal and the output is not JSON.
pub fn wanted(json: bool) -> bool {
    !json && std::io::stderr().is_terminal()
}

/// A progress bar, or nothing where [`wanted`] says no.
pub struct Bar {
    bar: Option<indicatif::ProgressBar>,
    enabled: bool,
}

impl Bar {
    /// A bar for a command that prints JSON when `json` (then it stays quiet).
    pub fn new(json: bool) -> Bar {
        Bar {
            bar: None,
            enabled: wanted(json),
        }
    }

    /// Shows `done` of `total` in `stage`.
    pub fn set(&mut self, stage: &str, done: u64, total: u64) {
        if !self.enabled {
            return;
        }
        let bar = self.bar.get_or_insert_with(|| {
            let pb = indicatif::ProgressBar::new(total);
            pb.set_style(
                indicatif::ProgressStyle::with_template(
                    "{msg} {bar:32} {pos}/{len}  elapsed {elapsed_precise}  ETA {eta}",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            pb
        });
        if bar.message() != stage {
            bar.set_message(stage.to_string());
        }
        // the length and the position together, so that no frame shows one stage's
        // count against another's length
        bar.update(|s| {
            s.set_len(total);
            s.set_pos(done);
        });
    }

    /// Shows a library's [`Progress`].
    pub fn show(&mut self, p: &Progress) {
        self.set(&p.stage, p.done, p.total);
    }

    /// Runs `f` (which prints lines) with the bar out of the way.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.bar {
            Some(b) => b.suspend(f),
            None => f(),
        }
    }
}

impl Drop for Bar {
    /// The bar is cleared when the command ends, or fails.
    fn drop(&mut self) {
        if let Some(b) = self.bar.take() {
            b.finish_and_clear();
        }
    }
}
