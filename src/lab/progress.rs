//! Progress on long work: what the lab's runs report as they go ([`Event`] for a run of rows
//! or cases, [`Step`] for a run of stages), and [`Progress`], which shows it on standard error
//! (never standard output, which may carry a JSON report): a bar on a terminal, a line per
//! finished row, case or stage in a log.

use std::io::IsTerminal;
use std::ops::Range;
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// What a run of rows or cases (the bench, the stress suite) reports as it goes.
#[derive(Debug, Clone)]
pub enum Event {
    /// Starting step `index` of `total` (a row, a case, or making rays); sent again with a new
    /// `what` as a long step goes.
    Started {
        /// Which step (from 0).
        index: usize,
        /// Steps in all.
        total: usize,
        /// What it is.
        what: String,
    },
    /// Finished step `index`: a line saying what it measured.
    Finished {
        /// Which step (from 0).
        index: usize,
        /// Steps in all.
        total: usize,
        /// What it measured.
        line: String,
    },
}

/// A step of a run of stages: `done` of `total` units of stage `stage` (a stage is finished
/// when `done == total`), after `seconds` in that stage.
#[derive(Debug, Clone, Copy)]
pub struct Step<'a> {
    /// The stage's name.
    pub stage: &'a str,
    /// Units done.
    pub done: u64,
    /// Units in the stage.
    pub total: u64,
    /// Seconds spent in the stage so far.
    pub seconds: f64,
}

/// How often a log hears from a stage that has not finished.
const LOG_EVERY: Duration = Duration::from_secs(10);

/// Shows progress on standard error: a bar when it is a terminal; otherwise a line per
/// finished row, case or stage, and one every 10 seconds from a long one, each starting with
/// the command's name.
pub struct Progress {
    bar: Option<indicatif::ProgressBar>,
    name: &'static str,
    /// When the log last had a line.
    logged: Mutex<Instant>,
}

impl Progress {
    /// Progress of the command `name`: a bar if standard error is a terminal, else a log.
    pub fn new(name: &'static str) -> Progress {
        if std::io::stderr().is_terminal() {
            Progress::bar(name)
        } else {
            Progress::log(name)
        }
    }

    /// Progress shown as lines, terminal or not.
    pub fn log(name: &'static str) -> Progress {
        Progress {
            bar: None,
            name,
            logged: Mutex::new(Instant::now()),
        }
    }

    fn bar(name: &'static str) -> Progress {
        let bar = indicatif::ProgressBar::new(1);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} {msg}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        let mut progress = Progress::log(name);
        progress.bar = Some(bar);
        progress
    }

    /// At `done` of `total`, doing `what`.
    pub fn at(&self, done: u64, total: u64, what: &str) {
        match &self.bar {
            Some(bar) => {
                bar.set_length(total);
                bar.set_position(done);
                bar.set_message(what.to_string());
            }
            None => {
                let mut logged = self.logged.lock().unwrap_or_else(|e| e.into_inner());
                if logged.elapsed() >= LOG_EVERY {
                    *logged = Instant::now();
                    eprintln!("{}: {what} ({done}/{total})", self.name);
                }
            }
        }
    }

    /// A finished row, case or stage.
    pub fn finished(&self, line: &str) {
        match &self.bar {
            Some(bar) => bar.println(line),
            None => {
                *self.logged.lock().unwrap_or_else(|e| e.into_inner()) = Instant::now();
                eprintln!("{}: {line}", self.name);
            }
        }
    }

    /// Shows an [`Event`]: a finished step as `[k/total] line`.
    pub fn event(&self, event: Event) {
        match event {
            Event::Started { index, total, what } => self.at(index as u64, total as u64, &what),
            Event::Finished { index, total, line } => {
                self.finished(&format!("[{}/{total}] {line}", index + 1));
                self.at(index as u64 + 1, total as u64, "");
            }
        }
    }

    /// Shows a [`Step`]: a finished stage as `stage done in s`.
    pub fn step(&self, step: Step) {
        if step.done == step.total {
            self.finished(&format!("{} done in {:.1} s", step.stage, step.seconds));
        } else {
            self.at(step.done, step.total, step.stage);
        }
    }

    /// Runs `f` with the bar hidden, for `f` to print (to standard output) without a bar in
    /// its lines.
    pub fn suspend<R>(&self, f: impl FnOnce() -> R) -> R {
        match &self.bar {
            Some(bar) => bar.suspend(f),
            None => f(),
        }
    }

    /// Removes the bar.
    pub fn clear(&self) {
        if let Some(bar) = &self.bar {
            bar.finish_and_clear();
        }
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        self.clear();
    }
}

/// Runs `work` over `0..len` in consecutive blocks of `block` (at least 1), reporting stage
/// `stage` to `progress` after each (`done` counts items); returns the time spent in `work`.
pub fn in_blocks(
    len: usize,
    block: usize,
    stage: &str,
    progress: &mut dyn FnMut(Step),
    mut work: impl FnMut(Range<usize>),
) -> Duration {
    let block = block.max(1);
    let start = Instant::now();
    for at in (0..len).step_by(block) {
        let end = (at + block).min(len);
        work(at..end);
        progress(Step {
            stage,
            done: end as u64,
            total: len as u64,
            seconds: start.elapsed().as_secs_f64(),
        });
    }
    start.elapsed()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_cover_the_range_once_in_order_and_report_each() {
        let mut seen = Vec::new();
        let mut steps = Vec::new();
        in_blocks(10, 4, "rows", &mut |s| steps.push((s.done, s.total)), |r| {
            seen.extend(r)
        });
        assert_eq!(seen, (0..10).collect::<Vec<_>>());
        assert_eq!(steps, [(4, 10), (8, 10), (10, 10)]);
        let (mut reported, mut worked) = (0, 0);
        in_blocks(0, 4, "rows", &mut |_| reported += 1, |_| worked += 1);
        assert_eq!((reported, worked), (0, 0));
    }
}
