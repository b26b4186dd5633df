//! The learner's exercises of chapter 5.8: two predict-then-run questions (ex1, ex2) and one
//! code completion (ex3), rustlings-style.
//!
//! Exit codes everywhere: 0 the learner's answer is right, 1 it is wrong or not done yet
//! ([`Outcome`]), 2 a usage or tool error (an `Err` from these functions).
//!
//! Files: the descriptions live in `chapters/ch5.8_real_loop/exercises/exercises.json`, the
//! answers and reference solution in `chapters/ch5.8_real_loop/solutions/`; the learner's state,
//! cached runs and ex3's build folder under the git-ignored `<project>/out/exercises/`.

pub mod ex3;
pub mod harness;
pub mod predict;
pub mod runs;
pub mod spec;
pub mod state;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use mujoco_rs::prelude::MjModel;

use crate::fetch;

/// The chapter folder, relative to the project root.
pub const CHAPTER_DIR: &str = "chapters/ch5.8_real_loop";

/// How an exercise ended for the learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Right answer, or the exercise passes.
    Pass,
    /// Wrong answer, or not done yet.
    NotYet,
}

impl Outcome {
    pub fn exit_code(self) -> u8 {
        match self {
            Outcome::Pass => 0,
            Outcome::NotYet => 1,
        }
    }
}

/// Where the exercises read and write.
#[derive(Clone, Debug)]
pub struct Context {
    pub root: PathBuf,
    /// `chapters/ch5.8_real_loop/exercises`
    pub exercises: PathBuf,
    /// `chapters/ch5.8_real_loop/solutions`
    pub solutions: PathBuf,
    /// `out/exercises`: learner state, cached runs, ex3's build folder (git-ignored).
    pub state_dir: PathBuf,
}

impl Context {
    pub fn new(root: &Path) -> Context {
        let chapter = root.join(CHAPTER_DIR);
        Context {
            root: root.to_path_buf(),
            exercises: chapter.join("exercises"),
            solutions: chapter.join("solutions"),
            state_dir: root.join("out").join("exercises"),
        }
    }

    /// A path as the learner should read it: relative to the project root when inside it.
    pub fn show(&self, path: &Path) -> String {
        path.strip_prefix(&self.root).unwrap_or(path).display().to_string()
    }

    pub fn runs_dir(&self) -> PathBuf {
        self.state_dir.join("runs")
    }

    pub fn state_file(&self) -> PathBuf {
        self.state_dir.join("state.json")
    }
}

/// Where the SO-101 model comes from; loaded only when an exercise needs to run the loop.
#[derive(Clone, Debug)]
pub struct ModelSpec {
    pub cache: Option<PathBuf>,
    pub mirror: Option<String>,
    pub menagerie_ref: String,
}

impl ModelSpec {
    pub fn load(&self) -> Result<Arc<MjModel>> {
        let (model, _) =
            fetch::fetch_and_load(self.cache.as_deref(), self.mirror.as_deref(), &self.menagerie_ref)?;
        Ok(model)
    }
}

/// The model, fetched and compiled the first time it is asked for.
pub struct LazyModel<'a> {
    spec: &'a ModelSpec,
    model: Option<Arc<MjModel>>,
}

impl<'a> LazyModel<'a> {
    pub fn new(spec: &'a ModelSpec) -> LazyModel<'a> {
        LazyModel { spec, model: None }
    }

    pub fn get(&mut self) -> Result<Arc<MjModel>> {
        if let Some(m) = &self.model {
            return Ok(m.clone());
        }
        let m = self.spec.load()?;
        self.model = Some(m.clone());
        Ok(m)
    }

    pub fn menagerie_ref(&self) -> &str {
        &self.spec.menagerie_ref
    }
}

/// The header every exercise starts with.
pub(crate) fn header(out: &mut dyn Write, ex: &spec::Exercise) -> Result<()> {
    writeln!(out, "{} · {} ({}, about {} min)", ex.id, ex.title, ex.kind, ex.minutes)?;
    wrapped(out, "", &format!("Objective: {}", ex.objective))?;
    writeln!(out)?;
    Ok(())
}

/// Prints `text` wrapped at 92 columns, each line starting with `indent`.
pub(crate) fn wrapped(out: &mut dyn Write, indent: &str, text: &str) -> Result<()> {
    for line in wrap(text, 92 - indent.len().min(60)) {
        writeln!(out, "{indent}{line}")?;
    }
    Ok(())
}

pub(crate) fn wrap(text: &str, width: usize) -> Vec<String> {
    let mut lines = Vec::new();
    let mut line = String::new();
    for word in text.split_whitespace() {
        if !line.is_empty() && line.len() + 1 + word.len() > width {
            lines.push(std::mem::take(&mut line));
        }
        if !line.is_empty() {
            line.push(' ');
        }
        line.push_str(word);
    }
    if !line.is_empty() {
        lines.push(line);
    }
    lines
}

pub(crate) fn unix_time() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_keeps_words_whole_and_lines_short() {
        let text = "one two three four five six seven eight nine ten eleven twelve";
        let lines = wrap(text, 14);
        assert!(lines.iter().all(|l| l.len() <= 14), "{lines:?}");
        assert_eq!(lines.join(" "), text);
    }

    #[test]
    fn outcome_exit_codes() {
        assert_eq!(Outcome::Pass.exit_code(), 0);
        assert_eq!(Outcome::NotYet.exit_code(), 1);
    }
}
