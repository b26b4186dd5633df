//! What `course-check run` shows while it works: a live line on a terminal (stage, a bar,
//! the epoch and its loss), one plain line per stage otherwise (logs, CI, tests that watch
//! for a stage), nothing with `--quiet`.

use std::io::{IsTerminal, Write};

use crate::pipeline::{Event, Stage};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    Live,
    Lines,
    Quiet,
}

impl Mode {
    /// Live on a terminal, plain lines elsewhere, nothing when asked for quiet.
    pub fn detect(quiet: bool) -> Mode {
        if quiet {
            Mode::Quiet
        } else if std::io::stderr().is_terminal() {
            Mode::Live
        } else {
            Mode::Lines
        }
    }
}

pub struct RunProgress {
    mode: Mode,
    stage: &'static str,
    drawn: bool,
}

const BAR: usize = 24;

impl RunProgress {
    pub fn new(mode: Mode) -> RunProgress {
        RunProgress { mode, stage: "", drawn: false }
    }

    /// A stage that happens before the loop proper (fetching the model).
    pub fn begin(&mut self, name: &'static str) {
        self.stage = name;
        match self.mode {
            Mode::Quiet => {}
            Mode::Lines => eprintln!("[course-check] {name}"),
            Mode::Live => self.draw(0.0, ""),
        }
    }

    pub fn event(&mut self, e: Event) {
        match (self.mode, e) {
            (Mode::Quiet, _) => {}
            (_, Event::Stage(Stage::Done)) => self.finish(),
            (_, Event::Stage(s)) => self.begin(name(s)),
            (Mode::Lines, _) => {}
            (Mode::Live, Event::Epoch { epoch, epochs, loss }) => self.draw(
                epoch as f64 / epochs.max(1) as f64,
                &format!("epoch {epoch}/{epochs}  loss {loss:.3e}"),
            ),
            (Mode::Live, Event::Evaluated { done, total }) => {
                self.draw(done as f64 / total.max(1) as f64, &format!("{done}/{total} policies evaluated"))
            }
        }
    }

    /// A model file being verified or fetched (live mode only: a line per file would drown logs).
    pub fn file(&mut self, done: usize, total: usize, path: &str) {
        if self.mode == Mode::Live {
            self.draw(done as f64 / total.max(1) as f64, &format!("{done}/{total} {path}"));
        }
    }

    /// Clears the live line, so the summary that follows starts on a clean line.
    pub fn finish(&mut self) {
        if self.mode == Mode::Live && self.drawn {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K");
            let _ = err.flush();
            self.drawn = false;
        }
    }

    fn draw(&mut self, fraction: f64, detail: &str) {
        let filled = ((fraction.clamp(0.0, 1.0) * BAR as f64).round() as usize).min(BAR);
        let bar: String = (0..BAR).map(|i| if i < filled { '#' } else { '.' }).collect();
        let mut err = std::io::stderr().lock();
        let _ = write!(err, "\r\x1b[2K  {:<11} [{bar}] {detail}", self.stage);
        let _ = err.flush();
        self.drawn = true;
    }
}

impl Drop for RunProgress {
    fn drop(&mut self) {
        self.finish();
    }
}

/// The names the plain lines use (`[course-check] Train`), stable for scripts that watch them.
fn name(s: Stage) -> &'static str {
    match s {
        Stage::Record => "Record",
        Stage::Train => "Train",
        Stage::Eval => "Eval",
        Stage::Report => "Report",
        Stage::Done => "Done",
    }
}
