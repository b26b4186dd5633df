//! The learner's progress in one chapter, in the git-ignored `out/exercises/<chapter id>/state.json`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result};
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
    /// Another exercise whose reveal showed every run this one's evidence reads (ex2's clean
    /// and broken runs hold ex1's rates): its answer is seen, predicted or not.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shown_by: Option<String>,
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

/// Loads, changes and saves the state in one go, holding `state.json.lock` meanwhile: two
/// commands at once (ex1 in one terminal, ex3 in another) once each saved over the other's
/// change, losing a prediction, a pass, or a reset's return to pending.
pub fn update(path: &Path, id: &str, change: impl FnOnce(&mut ExerciseState)) -> Result<()> {
    let lock_path = path.with_extension("json.lock");
    if let Some(dir) = lock_path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let lock = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&lock_path)
        .with_context(|| format!("cannot open {}", lock_path.display()))?;
    lock.lock().with_context(|| format!("cannot lock {}", lock_path.display()))?;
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
        let aside: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .filter(|e| e.as_ref().unwrap().file_name().to_string_lossy().contains("unreadable"))
            .collect();
        assert_eq!(aside.len(), 1, "the unreadable file is kept under another name");
    }

    #[test]
    fn updates_at_once_all_land() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("state.json");
        let threads: Vec<_> = (0..6)
            .map(|t| {
                let path = path.clone();
                std::thread::spawn(move || {
                    for _ in 0..15 {
                        update(&path, if t % 2 == 0 { "ex1" } else { "ex2" }, |e| e.attempts += 1).unwrap();
                    }
                })
            })
            .collect();
        threads.into_iter().for_each(|t| t.join().unwrap());
        let state = State::load(&path);
        assert_eq!((state.exercises["ex1"].attempts, state.exercises["ex2"].attempts), (45, 45));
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
