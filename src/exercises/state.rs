//! The learner's progress in one chapter, in the git-ignored `out/exercises/<chapter id>/state.json`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::report::write_json;

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct State {
    #[serde(default)]
    pub exercises: BTreeMap<String, ExerciseState>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ExerciseState {
    /// Every prediction committed, oldest first (predict-then-run only).
    #[serde(default)]
    pub predictions: Vec<Prediction>,
    /// How many times the exercise was checked or revealed.
    #[serde(default)]
    pub attempts: u32,
    /// "right", "wrong", "unclear" (predict-then-run); "passed" or the failure (code).
    #[serde(default)]
    pub last_result: Option<String>,
    #[serde(default)]
    pub passed: bool,
    #[serde(default)]
    pub updated_at: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Prediction {
    pub letter: char,
    pub at: u64,
}

impl State {
    /// A missing file is a fresh start; an unreadable one (hand-edited, not UTF-8) is set
    /// aside, never silently lost or overwritten, and the learner is told on stderr.
    pub fn load(path: &Path) -> State {
        let why = match std::fs::read_to_string(path) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return State::default(),
            Err(e) => e.to_string(),
            Ok(text) => match serde_json::from_str(&text) {
                Ok(state) => return state,
                Err(e) => e.to_string(),
            },
        };
        let aside = path.with_extension(format!("json.unreadable-{}", super::unix_time()));
        let kept = match std::fs::rename(path, &aside) {
            Ok(()) => format!("kept it as {}", aside.display()),
            Err(e) => format!("could not set it aside ({e})"),
        };
        eprintln!(
            "warning: your progress file {} is not readable ({why}); {kept}, and progress starts afresh",
            path.display()
        );
        State::default()
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        write_json(path, self)
    }

    pub fn exercise(&mut self, id: &str) -> &mut ExerciseState {
        self.exercises.entry(id.to_string()).or_default()
    }
}

/// Loads, changes and saves the state in one go.
pub fn update(path: &Path, id: &str, change: impl FnOnce(&mut ExerciseState)) -> Result<()> {
    let mut state = State::load(path);
    let ex = state.exercise(id);
    change(ex);
    ex.updated_at = super::unix_time();
    state.save(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_survives_a_corrupt_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        assert_eq!(State::load(&path), State::default());
        update(&path, "ex1", |e| e.predictions.push(Prediction { letter: 'B', at: 1 })).unwrap();
        let state = State::load(&path);
        assert_eq!(state.exercises["ex1"].predictions, vec![Prediction { letter: 'B', at: 1 }]);
        std::fs::write(&path, "{ not json").unwrap();
        assert_eq!(State::load(&path), State::default());
        let aside: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(aside.len(), 1, "the unreadable file is kept under another name");
    }

    /// A file that is not UTF-8 was taken for no file, and the next save overwrote it.
    #[test]
    fn a_file_that_is_not_utf8_is_set_aside_too() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        std::fs::write(&path, b"{\"exercises\": {\"ex1\": {\"passed\": true}}} \xff").unwrap();
        assert_eq!(State::load(&path), State::default());
        assert!(!path.exists());
        let aside: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).collect();
        assert_eq!(aside.len(), 1);
        assert!(std::fs::read(&aside[0]).unwrap().ends_with(b"\xff"), "kept as it was");
    }
}
