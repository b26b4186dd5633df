//! The exercise descriptions (`exercises/exercises.json`) and the answers of the
//! predict-then-run questions (`solutions/answers.json`).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result, bail};
use serde::Deserialize;

#[derive(Clone, Debug, Deserialize)]
pub struct Catalog {
    pub chapter: String,
    pub title: String,
    pub exercises: Vec<Exercise>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Exercise {
    pub id: String,
    pub title: String,
    /// "predict-then-run" or "code-completion".
    pub kind: String,
    pub objective: String,
    /// Estimated time in minutes.
    pub minutes: u32,
    pub hint: String,
    /// Predict-then-run only.
    #[serde(default)]
    pub question: Option<String>,
    #[serde(default)]
    pub options: Vec<Choice>,
    /// Code completion only: the learner's file, inside `exercises/`.
    #[serde(default)]
    pub file: Option<String>,
}

#[derive(Clone, Debug, Deserialize)]
pub struct Choice {
    pub letter: char,
    pub text: String,
}

/// The chapter's answer to one predict-then-run question and what it teaches.
#[derive(Clone, Debug, Deserialize)]
pub struct Answer {
    pub answer: char,
    /// Why the chapter's answer holds (shown when the run confirms it).
    pub why: String,
    /// For each wrong letter, what the learner's guess missed.
    pub wrong: BTreeMap<char, String>,
}

pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not valid", path.display()))
}

impl Catalog {
    pub fn load(exercises_dir: &Path) -> Result<Catalog> {
        let catalog: Catalog = read_json(&exercises_dir.join("exercises.json"))?;
        for ex in &catalog.exercises {
            if ex.kind == "predict-then-run" {
                let letters: Vec<char> = ex.options.iter().map(|c| c.letter).collect();
                if ex.question.is_none() || letters != ['A', 'B', 'C'] {
                    bail!("exercises.json: {} needs a question and the options A, B, C", ex.id);
                }
            }
        }
        Ok(catalog)
    }

    pub fn get(&self, id: &str) -> Result<&Exercise> {
        self.exercises.iter().find(|e| e.id == id).with_context(|| format!("exercises.json has no {id}"))
    }
}

impl Exercise {
    pub fn option_text(&self, letter: char) -> &str {
        self.options.iter().find(|c| c.letter == letter).map(|c| c.text.as_str()).unwrap_or("?")
    }
}

pub fn load_answer(solutions_dir: &Path, id: &str) -> Result<Answer> {
    let mut all: BTreeMap<String, Answer> = read_json(&solutions_dir.join("answers.json"))?;
    all.remove(id).with_context(|| format!("solutions/answers.json has no {id}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chapter() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join(super::super::CHAPTER_DIR)
    }

    #[test]
    fn the_chapter_catalog_parses_and_describes_every_exercise() {
        let catalog = Catalog::load(&chapter().join("exercises")).unwrap();
        let ids: Vec<&str> = catalog.exercises.iter().map(|e| e.id.as_str()).collect();
        assert_eq!(ids, ["ex1", "ex2", "ex3"]);
        for ex in &catalog.exercises {
            assert!(!ex.title.is_empty() && !ex.objective.is_empty() && !ex.hint.is_empty());
            assert!(ex.minutes > 0);
        }
        assert_eq!(catalog.get("ex3").unwrap().file.as_deref(), Some("ex3_expert.rs"));
    }

    #[test]
    fn the_answers_are_the_briefs_and_explain_every_wrong_letter() {
        let ex1 = load_answer(&chapter().join("solutions"), "ex1").unwrap();
        let ex2 = load_answer(&chapter().join("solutions"), "ex2").unwrap();
        assert_eq!(ex1.answer, 'B');
        assert_eq!(ex2.answer, 'C');
        assert_eq!(ex1.wrong.keys().collect::<String>(), "AC");
        assert_eq!(ex2.wrong.keys().collect::<String>(), "AB");
    }
}
