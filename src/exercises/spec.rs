//! The exercise descriptions (`exercises/exercises.json`) and the answers of the
//! predict-then-run questions (`solutions/answers.json`). An exercise is data: its kind, and
//! for a prediction the evidence kind that decides it and which letter each finding of that
//! evidence supports; for code completion the learner's file and the check it must pass. The
//! code knows the evidence kinds and the checks, never an exercise or a chapter by name.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context as _, Result, anyhow, bail};
use serde::Deserialize;
use serde_json::{Map, Value};

/// What exercises.json holds, validated.
#[derive(Clone, Debug)]
pub struct Catalog {
    pub title: String,
    pub exercises: Vec<Exercise>,
}

#[derive(Clone, Debug)]
pub struct Exercise {
    pub name: String,
    pub title: String,
    pub objective: String,
    /// Estimated time in minutes.
    pub minutes: u32,
    pub hint: String,
    pub kind: Kind,
}

#[derive(Clone, Debug)]
pub enum Kind {
    Predict(Predict),
    Code(Code),
}

/// Predict, then run: nothing is revealed before the learner commits to a letter.
#[derive(Clone, Debug)]
pub struct Predict {
    pub question: String,
    pub options: Vec<Choice>,
    pub evidence: Evidence,
    /// The letter each finding supports; a finding without one supports no option.
    pub letters: BTreeMap<Finding, char>,
}

/// Code completion: the learner fills in `file` (the stub is `exercises/<file>`, the
/// reference `solutions/<file>`), and `check` judges it.
#[derive(Clone, Debug)]
pub struct Code {
    pub file: String,
    pub check: CodeCheck,
}

/// The checks the code knows for a learner's file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CodeCheck {
    /// `pub fn expert_target(box_x: f64, box_y: f64) -> Vec<f64>`: the scripted expert's
    /// joint targets, compared with the reference, then the loop closed with it.
    ExpertTarget,
}

impl CodeCheck {
    const ALL: [(&'static str, CodeCheck); 1] = [("expert_target", CodeCheck::ExpertTarget)];
}

/// The runs of the loop that answer a question, and how they are judged.
#[derive(Clone, Debug, PartialEq)]
pub enum Evidence {
    /// One run at the resolved settings; judged by how clone, no-op and random order.
    Rates,
    /// The clean run against one with these settings overridden (`{"break": "obs_swap"}`);
    /// judged by the success drop and whether the final loss keeps its bits.
    Break { run: Map<String, Value> },
}

impl Evidence {
    /// The runs it reads, as their settings over the exercise's: the clean run is `{}`.
    pub fn runs(&self) -> Vec<Map<String, Value>> {
        match self {
            Evidence::Rates => vec![Map::new()],
            Evidence::Break { run } => vec![Map::new(), run.clone()],
        }
    }

    /// Whether showing this evidence shows every run `other` reads, and so its answer.
    pub fn shows_all_of(&self, other: &Evidence) -> bool {
        let mine = self.runs();
        other.runs().iter().all(|r| mine.contains(r))
    }
}

/// What the measurements of an evidence kind can show, each named in exercises.json.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub enum Finding {
    CloneFarAbove,
    AllAboutEqual,
    NoopAboveClone,
    SuccessCollapsesLossChanges,
    SuccessUnchangedLossSame,
    SuccessCollapsesLossSame,
    SuccessUnchangedLossChanges,
}

impl Finding {
    pub fn name(self) -> &'static str {
        match self {
            Finding::CloneFarAbove => "clone_far_above",
            Finding::AllAboutEqual => "all_about_equal",
            Finding::NoopAboveClone => "noop_above_clone",
            Finding::SuccessCollapsesLossChanges => "success_collapses_loss_changes",
            Finding::SuccessUnchangedLossSame => "success_unchanged_loss_same",
            Finding::SuccessCollapsesLossSame => "success_collapses_loss_same",
            Finding::SuccessUnchangedLossChanges => "success_unchanged_loss_changes",
        }
    }
}

impl Evidence {
    pub fn name(&self) -> &'static str {
        match self {
            Evidence::Rates => "rates",
            Evidence::Break { .. } => "break",
        }
    }

    /// The findings this evidence can show.
    pub fn findings(&self) -> &'static [Finding] {
        match self {
            Evidence::Rates => &[Finding::CloneFarAbove, Finding::AllAboutEqual, Finding::NoopAboveClone],
            Evidence::Break { .. } => &[
                Finding::SuccessCollapsesLossChanges,
                Finding::SuccessUnchangedLossSame,
                Finding::SuccessCollapsesLossSame,
                Finding::SuccessUnchangedLossChanges,
            ],
        }
    }
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Choice {
    pub letter: char,
    pub text: String,
}

/// One exercise as written; checked into an [`Exercise`] by [`Catalog::parse`].
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Raw {
    id: String,
    title: String,
    kind: String,
    objective: String,
    minutes: u32,
    hint: String,
    question: Option<String>,
    #[serde(default)]
    options: Vec<Choice>,
    evidence: Option<String>,
    /// finding name -> letter
    #[serde(default)]
    letters: BTreeMap<String, String>,
    run: Option<Map<String, Value>>,
    file: Option<String>,
    check: Option<String>,
}

pub const PREDICT: &str = "predict-then-run";
pub const CODE: &str = "code-completion";

impl Catalog {
    /// Reads `<exercises_dir>/exercises.json`; `show` is how messages name the file.
    pub fn load(exercises_dir: &Path, show: &dyn Fn(&Path) -> String) -> Result<Catalog> {
        let path = exercises_dir.join("exercises.json");
        let origin = show(&path);
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {origin}"))?;
        Catalog::parse(&text, &origin)
    }

    /// Every error is one line: `<origin>: exercise <name>: what is wrong`.
    pub fn parse(text: &str, origin: &str) -> Result<Catalog> {
        let top: Value = serde_json::from_str(text).map_err(|e| anyhow!("{origin}: not valid JSON ({e})"))?;
        let title = top.get("title").and_then(Value::as_str).unwrap_or_default().to_string();
        let Some(list) = top.get("exercises").and_then(Value::as_array) else {
            bail!("{origin}: needs an \"exercises\" list");
        };
        let mut exercises: Vec<Exercise> = Vec::new();
        for (i, value) in list.iter().enumerate() {
            let label = match value.get("id").and_then(Value::as_str) {
                Some(id) => id.to_string(),
                None => format!("#{}", i + 1),
            };
            let raw: Raw = serde_json::from_value(value.clone())
                .map_err(|e| anyhow!("{origin}: exercise {label}: {e}"))?;
            let ex = exercise(raw).map_err(|e| anyhow!("{origin}: exercise {label}: {e:#}"))?;
            if exercises.iter().any(|e| e.name == ex.name) {
                bail!("{origin}: exercise {label}: the id is used twice");
            }
            exercises.push(ex);
        }
        if exercises.is_empty() {
            bail!("{origin}: the \"exercises\" list is empty");
        }
        Ok(Catalog { title, exercises })
    }

    /// The exercise called `name`; the error lists the chapter's exercises.
    pub fn get(&self, name: &str) -> Result<&Exercise> {
        self.exercises.iter().find(|e| e.name == name).with_context(|| {
            let names: Vec<&str> = self.exercises.iter().map(|e| e.name.as_str()).collect();
            format!("no exercise '{name}' in this chapter (its exercises: {})", names.join(", "))
        })
    }
}

fn exercise(raw: Raw) -> Result<Exercise> {
    if !valid_name(&raw.id) {
        bail!("id must be letters, digits, '-' or '_'");
    }
    let unused = |field: &str, set: bool, kind: &str| -> Result<()> {
        if set {
            bail!("\"{field}\" does not apply to a {kind} exercise");
        }
        Ok(())
    };
    let kind = match raw.kind.as_str() {
        PREDICT => {
            unused("file", raw.file.is_some(), PREDICT)?;
            unused("check", raw.check.is_some(), PREDICT)?;
            let question = raw.question.context("needs a \"question\"")?;
            if raw.options.len() < 2 {
                bail!("needs at least two \"options\"");
            }
            for (i, c) in raw.options.iter().enumerate() {
                if !c.letter.is_ascii_uppercase() {
                    bail!("option letter '{}' is not a capital letter", c.letter);
                }
                if raw.options[..i].iter().any(|d| d.letter == c.letter) {
                    bail!("option {} is listed twice", c.letter);
                }
            }
            let evidence = match raw.evidence.as_deref() {
                Some("rates") => {
                    unused("run", raw.run.is_some(), "\"rates\" evidence")?;
                    Evidence::Rates
                }
                Some("break") => {
                    let run =
                        raw.run.context("\"break\" evidence needs \"run\": the settings it overrides")?;
                    if run.is_empty() {
                        bail!("\"run\" overrides nothing; name a setting, e.g. {{\"break\": \"obs_swap\"}}");
                    }
                    crate::config::RunConfig::DEFAULT.with_overrides(&run).context("\"run\"")?;
                    Evidence::Break { run }
                }
                Some(other) => bail!("evidence '{other}' is not one this checker knows (rates, break)"),
                None => bail!("needs \"evidence\" (rates or break)"),
            };
            let mut letters = BTreeMap::new();
            for (name, letter) in &raw.letters {
                let Some(&finding) = evidence.findings().iter().find(|f| f.name() == name) else {
                    let known: Vec<&str> = evidence.findings().iter().map(|f| f.name()).collect();
                    bail!(
                        "letters: '{name}' is not a finding of {} evidence (its findings: {})",
                        evidence.name(),
                        known.join(", ")
                    );
                };
                let mut chars = letter.chars();
                let (Some(c), None) = (chars.next(), chars.next()) else {
                    bail!("letters: {name} maps to \"{letter}\", not one letter");
                };
                if !raw.options.iter().any(|o| o.letter == c) {
                    bail!("letters: {name} maps to {c}, which is not one of the options");
                }
                letters.insert(finding, c);
            }
            if letters.is_empty() {
                bail!("needs \"letters\": the option each finding of the evidence supports");
            }
            Kind::Predict(Predict { question, options: raw.options, evidence, letters })
        }
        CODE => {
            for (field, set) in [
                ("question", raw.question.is_some()),
                ("options", !raw.options.is_empty()),
                ("evidence", raw.evidence.is_some()),
                ("letters", !raw.letters.is_empty()),
                ("run", raw.run.is_some()),
            ] {
                unused(field, set, CODE)?;
            }
            let file = raw.file.context("needs \"file\": the learner's file in exercises/")?;
            if file.is_empty() || file.contains(['/', '\\']) || file.starts_with('.') {
                bail!("file '{file}' must be a plain file name inside exercises/");
            }
            let check = raw.check.context("needs \"check\" (expert_target)")?;
            let Some(&(_, check)) = CodeCheck::ALL.iter().find(|(n, _)| *n == check) else {
                let known: Vec<&str> = CodeCheck::ALL.iter().map(|(n, _)| *n).collect();
                bail!("check '{check}' is not one this checker knows ({})", known.join(", "));
            };
            Kind::Code(Code { file, check })
        }
        other => bail!("kind '{other}' is not {PREDICT} or {CODE}"),
    };
    Ok(Exercise {
        name: raw.id,
        title: raw.title,
        objective: raw.objective,
        minutes: raw.minutes,
        hint: raw.hint,
        kind,
    })
}

fn valid_name(name: &str) -> bool {
    !name.is_empty() && name.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

impl Exercise {
    pub fn kind_name(&self) -> &'static str {
        match self.kind {
            Kind::Predict(_) => PREDICT,
            Kind::Code(_) => CODE,
        }
    }
}

impl Predict {
    pub fn option_text(&self, letter: char) -> &str {
        self.options.iter().find(|c| c.letter == letter).map(|c| c.text.as_str()).unwrap_or("?")
    }

    pub fn letter_list(&self) -> Vec<char> {
        self.options.iter().map(|c| c.letter).collect()
    }

    /// The learner's letter, in any case; anything else is a usage error naming the options.
    pub fn parse_letter(&self, text: &str) -> Result<char> {
        let t = text.trim().to_ascii_uppercase();
        let mut chars = t.chars();
        if let (Some(c), None) = (chars.next(), chars.next())
            && self.options.iter().any(|o| o.letter == c)
        {
            return Ok(c);
        }
        bail!("--predict takes {}, got {text:?}", or_list(&self.letter_list()))
    }
}

/// "A, B or C"
pub fn or_list(letters: &[char]) -> String {
    let s: Vec<String> = letters.iter().map(|c| c.to_string()).collect();
    match s.split_last() {
        Some((last, rest)) if !rest.is_empty() => format!("{} or {last}", rest.join(", ")),
        _ => s.join(""),
    }
}

/// The chapter's answer to one predict-then-run question and what it teaches.
#[derive(Clone, Debug, Deserialize)]
pub struct Answer {
    pub answer: char,
    /// Why the chapter's answer holds (shown when the run confirms it).
    pub why: String,
    /// For each wrong letter, what the learner's guess missed.
    #[serde(default)]
    pub wrong: BTreeMap<char, String>,
}

/// `solutions/answers.json`'s entry for `name`.
pub fn load_answer(solutions_dir: &Path, name: &str, show: &dyn Fn(&Path) -> String) -> Result<Answer> {
    let path = solutions_dir.join("answers.json");
    let origin = show(&path);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {origin}"))?;
    let mut all: BTreeMap<String, Answer> =
        serde_json::from_str(&text).map_err(|e| anyhow!("{origin}: not valid ({e})"))?;
    all.remove(name).with_context(|| format!("{origin} has no answer for {name}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chapter() -> std::path::PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("chapters/ch5.8_real_loop")
    }

    fn show(p: &Path) -> String {
        p.display().to_string()
    }

    fn predict(ex: &Exercise) -> &Predict {
        match &ex.kind {
            Kind::Predict(p) => p,
            Kind::Code(_) => panic!("{} is code", ex.name),
        }
    }

    /// ex2 reads the clean run and the broken one, so its reveal shows ex1's runs; ex1 reads
    /// only the clean run, which answers nothing of ex2.
    #[test]
    fn which_reveals_show_another_exercises_runs() {
        let catalog = Catalog::load(&chapter().join("exercises"), &show).unwrap();
        let (ex1, ex2) = (predict(catalog.get("ex1").unwrap()), predict(catalog.get("ex2").unwrap()));
        assert!(ex2.evidence.shows_all_of(&ex1.evidence));
        assert!(!ex1.evidence.shows_all_of(&ex2.evidence));
        assert!(ex1.evidence.shows_all_of(&ex1.evidence));
        let other = Evidence::Break { run: serde_json::json!({"loss": "raw"}).as_object().unwrap().clone() };
        assert!(!other.shows_all_of(&ex2.evidence) && other.shows_all_of(&ex1.evidence));
    }

    #[test]
    fn the_chapter_catalog_describes_every_exercise_as_data() {
        let catalog = Catalog::load(&chapter().join("exercises"), &show).unwrap();
        let names: Vec<&str> = catalog.exercises.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(names, ["ex1", "ex2", "ex3"]);
        for ex in &catalog.exercises {
            assert!(!ex.title.is_empty() && !ex.objective.is_empty() && !ex.hint.is_empty());
            assert!(ex.minutes > 0);
        }
        let ex1 = predict(catalog.get("ex1").unwrap());
        assert_eq!(ex1.evidence, Evidence::Rates);
        assert_eq!(ex1.letters[&Finding::CloneFarAbove], 'B');
        assert_eq!(ex1.letters[&Finding::AllAboutEqual], 'A');
        let ex2 = predict(catalog.get("ex2").unwrap());
        let Evidence::Break { run } = &ex2.evidence else { panic!("{:?}", ex2.evidence) };
        assert_eq!(run["break"], "obs_swap");
        assert_eq!(ex2.letters[&Finding::SuccessCollapsesLossSame], 'C');
        assert!(!ex2.letters.contains_key(&Finding::SuccessUnchangedLossChanges));
        match &catalog.get("ex3").unwrap().kind {
            Kind::Code(c) => {
                assert_eq!((c.file.as_str(), c.check), ("ex3_expert.rs", CodeCheck::ExpertTarget))
            }
            k => panic!("{k:?}"),
        }
        let e = catalog.get("ex9").unwrap_err().to_string();
        assert_eq!(e, "no exercise 'ex9' in this chapter (its exercises: ex1, ex2, ex3)");
    }

    const OTHER: &str = r#"{"title": "Mini", "exercises": [{
        "id": "q1", "title": "t", "kind": "predict-then-run", "objective": "o", "minutes": 2, "hint": "h",
        "question": "Does the clone learn?",
        "options": [{"letter": "X", "text": "yes"}, {"letter": "Y", "text": "no"}],
        "evidence": "rates",
        "letters": {"clone_far_above": "X", "all_about_equal": "Y", "noop_above_clone": "Y"}
    }]}"#;

    #[test]
    fn another_chapter_asks_its_own_question_with_its_own_letters() {
        let c = Catalog::parse(OTHER, "mini/exercises.json").unwrap();
        let q = predict(c.get("q1").unwrap());
        assert_eq!(q.letters[&Finding::NoopAboveClone], 'Y');
        assert_eq!(q.parse_letter(" x ").unwrap(), 'X');
        assert_eq!(q.parse_letter("A").unwrap_err().to_string(), "--predict takes X or Y, got \"A\"");
    }

    #[test]
    fn mistakes_are_one_line_naming_the_file_and_the_exercise() {
        let e = |from: &str, to: &str| {
            let text = OTHER.replace(from, to);
            assert_ne!(text, OTHER, "{from:?} not in the fixture");
            let msg = format!("{:#}", Catalog::parse(&text, "mini/exercises.json").unwrap_err());
            assert!(!msg.contains('\n'), "{msg}");
            msg
        };
        let prefix = "mini/exercises.json: exercise q1: ";
        let cases = [
            ("\"rates\"", "\"vibes\"", "evidence 'vibes' is not one this checker knows (rates, break)"),
            (
                "\"clone_far_above\"",
                "\"clone_wins\"",
                "letters: 'clone_wins' is not a finding of rates evidence (its findings: clone_far_above, all_about_equal, noop_above_clone)",
            ),
            (
                "\"all_about_equal\": \"Y\"",
                "\"all_about_equal\": \"Z\"",
                "letters: all_about_equal maps to Z, which is not one of the options",
            ),
            ("\"evidence\": \"rates\"", "\"evidence\": \"break\"", "\"break\" evidence needs \"run\""),
            (
                "\"evidence\": \"rates\"",
                "\"evidence\": \"break\", \"run\": {\"brake\": 1}",
                "\"run\": unknown setting 'brake'",
            ),
            (
                "\"evidence\": \"rates\"",
                "\"evidence\": \"rates\", \"file\": \"a.rs\"",
                "\"file\" does not apply to a predict-then-run exercise",
            ),
            ("\"minutes\": 2", "\"minutes\": \"two\"", "invalid type"),
            ("\"hint\": \"h\"", "\"hint\": \"h\", \"hnt\": 1", "unknown field `hnt`"),
            (
                "\"kind\": \"predict-then-run\"",
                "\"kind\": \"quiz\"",
                "kind 'quiz' is not predict-then-run or code-completion",
            ),
        ];
        for (from, to, want) in cases {
            let msg = e(from, to);
            assert!(msg.starts_with(prefix) && msg.contains(want), "{msg}\nwanted {want}");
        }
        let code = r#"{"exercises": [{"id": "c1", "title": "t", "kind": "code-completion", "objective": "o",
            "minutes": 2, "hint": "h", "file": "a.rs", "check": "expert_target"}]}"#;
        assert!(Catalog::parse(code, "x").is_ok());
        let bad =
            |from: &str, to: &str| format!("{:#}", Catalog::parse(&code.replace(from, to), "x").unwrap_err());
        assert_eq!(
            bad("a.rs", "../a.rs"),
            "x: exercise c1: file '../a.rs' must be a plain file name inside exercises/"
        );
        assert_eq!(
            bad("expert_target", "lint"),
            "x: exercise c1: check 'lint' is not one this checker knows (expert_target)"
        );
        assert!(bad("\"c1\"", "\"c 1\"").contains("id must be"));
        assert!(Catalog::parse("{", "x").unwrap_err().to_string().starts_with("x: not valid JSON"));
        let twice = code.replace("}]}", "}, ") + &code[code.find("{\"id\"").unwrap()..];
        assert_eq!(
            format!("{:#}", Catalog::parse(&twice, "x").unwrap_err()),
            "x: exercise c1: the id is used twice"
        );
    }

    #[test]
    fn the_answers_are_the_briefs_and_explain_every_wrong_letter() {
        let ex1 = load_answer(&chapter().join("solutions"), "ex1", &show).unwrap();
        let ex2 = load_answer(&chapter().join("solutions"), "ex2", &show).unwrap();
        assert_eq!(ex1.answer, 'B');
        assert_eq!(ex2.answer, 'C');
        assert_eq!(ex1.wrong.keys().collect::<String>(), "AC");
        assert_eq!(ex2.wrong.keys().collect::<String>(), "AB");
    }

    #[test]
    fn or_lists_read_as_english() {
        assert_eq!(or_list(&['A', 'B', 'C']), "A, B or C");
        assert_eq!(or_list(&['X', 'Y']), "X or Y");
    }
}
