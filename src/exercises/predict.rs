//! Predict, then run. The question is shown until the learner commits to a letter; then the
//! exercise's evidence runs (or cached runs of the same settings are reused), the measured
//! numbers decide which finding they show, and the exercise's data says which letter that
//! finding supports, before it is compared with the prediction. A broken loop therefore gets
//! an honest reveal, not the chapter's letter.

use std::io::Write;

use anyhow::Result;

use super::evidence::{self, Judged};
use super::spec::{self, Catalog, Exercise, Kind, Predict};
use super::state::{self, Prediction, State};
use super::{Context, LazyModel, Outcome, Request, header, wrapped};

/// `catalog`: the chapter's exercises, `ex` among them (a reveal may answer another's).
pub fn run(
    ctx: &Context,
    catalog: &Catalog,
    ex: &Exercise,
    p: &Predict,
    req: &Request,
    out: &mut dyn Write,
) -> Result<Outcome> {
    let name = ex.name.as_str();
    // Usage errors first, before a single line is printed.
    let letter = req.predict.as_deref().map(|t| p.parse_letter(t)).transpose()?;
    req.config.validate()?;
    req.config.check_device()?;
    evidence::refuse(&p.evidence, name, &req.config)?;
    let command = req.command_for(ctx, name);
    let letters: Vec<String> = p.letter_list().iter().map(char::to_string).collect();
    header(out, ex)?;
    ask(out, p)?;
    let before = State::load(&ctx.state_file()).exercises.get(name).cloned().unwrap_or_default();
    let earlier = before.predictions;

    let Some(letter) = letter else {
        if req.hint {
            writeln!(out, "Hint:")?;
            wrapped(out, "  ", &ex.hint)?;
            writeln!(out)?;
        }
        if let Some(first) = earlier.first() {
            writeln!(out, "You committed to {} earlier. To see the evidence again:", first.letter)?;
            writeln!(out, "  {command} --predict {}", first.letter)?;
        } else {
            writeln!(out, "Nothing is revealed until you commit to a prediction. Pick one and run:")?;
            writeln!(out, "  {command} --predict <{}>", letters.join("|"))?;
            if !req.hint {
                writeln!(out, "Stuck? {command} --hint")?;
            }
        }
        return Ok(if req.hint { Outcome::Pass } else { Outcome::NotYet });
    };

    let answer = spec::load_answer(&ctx.solutions, name, &|path| ctx.show(path))?;
    commit(&ctx.state_file(), name, letter)?;
    writeln!(
        out,
        "Your prediction: {letter}) {} (recorded in {})",
        p.option_text(letter),
        ctx.show(&ctx.state_file())
    )?;
    if let Some(first) = earlier.first()
        && first.letter != letter
    {
        writeln!(out, "(your first prediction was {}; the state file keeps both)", first.letter)?;
    }
    writeln!(out)?;

    let mut model = LazyModel::new(&req.model);
    let gathered = evidence::gather(ctx, name, &p.evidence, &req.config, &mut model, out)?;
    // Counted before a number is shown: see `count_reveal`.
    let (not_counted, passed_before) = count_reveal(&ctx.state_file(), name, letter)?;
    let others: Vec<String> = catalog
        .exercises
        .iter()
        .filter(|o| {
            o.name != name && matches!(&o.kind, Kind::Predict(q) if p.evidence.shows_all_of(&q.evidence))
        })
        .map(|o| o.name.clone())
        .collect();
    mark_shown(&ctx.state_file(), name, &others)?;
    let judged = evidence::show(ctx, name, &gathered, out)?;
    let supported = judged.finding.and_then(|f| p.letters.get(&f).copied());
    writeln!(out)?;
    let outcome = reveal(out, p, &answer, letter, supported, &judged)?;
    let earned = if let (Outcome::Pass, Some(why), false) = (outcome, &not_counted, passed_before) {
        writeln!(out)?;
        wrapped(
            out,
            "",
            &format!("Not counted: {why}. `course-check exercises` lists {name} as answer seen."),
        )?;
        false
    } else {
        ctx.earned(outcome, req, name, &command, out)?
    };
    let result = match (supported, outcome) {
        (None, _) => "unclear",
        (_, Outcome::Pass) => "right",
        (_, Outcome::NotYet) => "wrong",
    };
    state::update(&ctx.state_file(), name, |s| {
        s.last_result = Some(result.to_string());
        s.passed |= earned;
    })?;
    Ok(outcome)
}

/// Records the prediction.
fn commit(state_file: &std::path::Path, name: &str, letter: char) -> Result<()> {
    state::update(state_file, name, |s| s.predictions.push(Prediction { letter, at: super::unix_time() }))
}

/// Counts a reveal, under the state's lock, before it is shown: counted after it, a run
/// killed while printing it (`| head`, whose exit SIGPIPE ends us) left the answer seen and
/// unrecorded, and the next prediction counted. Returns why this prediction does not count,
/// if it does not, and whether the exercise had passed before.
///
/// Only the first commitment is a prediction: a second letter, committed while the first
/// still ran, once counted when its reveal came first (the same letter again, after a run
/// that failed, is still the first). And none counts after a reveal: the right letter is
/// known then (a run at small settings names the chapter's answer too).
fn count_reveal(state_file: &std::path::Path, name: &str, letter: char) -> Result<(Option<String>, bool)> {
    let mut seen = state::ExerciseState::default();
    state::update(state_file, name, |s| {
        seen = s.clone();
        s.attempts = s.attempts.saturating_add(1);
    })?;
    let why = if seen.attempts > 0 {
        Some(format!(
            "an earlier run of {name} already showed the answer, and a prediction counts only before its first reveal"
        ))
    } else if let Some(other) = &seen.shown_by {
        Some(format!(
            "the reveal of {other} already showed every run {name} reads, and a prediction counts only before its answer is seen"
        ))
    } else {
        seen.predictions.iter().find(|p| p.letter != letter).map(|other| {
            format!(
                "you also predicted {} for {name}, and a prediction counts only when it is the one letter committed",
                other.letter
            )
        })
    };
    Ok((why, seen.passed))
}

/// Marks the exercises in `others` as shown by `name`'s reveal (before it is shown, as
/// [`count_reveal`] counts): ex2 prints the clean run's clone rate and leaves its metrics
/// beside it, and ex1 then counted a prediction made with its answer in view.
/// One already committed to a letter keeps it: that prediction came before this reveal (a
/// run of it stopped before its own, or two terminals at once).
fn mark_shown(state_file: &std::path::Path, name: &str, others: &[String]) -> Result<()> {
    for other in others {
        state::update(state_file, other, |s| {
            if s.predictions.is_empty() {
                s.shown_by.get_or_insert_with(|| name.to_string());
            }
        })?;
    }
    Ok(())
}

fn ask(out: &mut dyn Write, p: &Predict) -> Result<()> {
    writeln!(out, "Question:")?;
    wrapped(out, "  ", &p.question)?;
    for c in &p.options {
        writeln!(out, "    {}) {}", c.letter, c.text)?;
    }
    writeln!(out)?;
    Ok(())
}

fn reveal(
    out: &mut dyn Write,
    p: &Predict,
    answer: &spec::Answer,
    letter: char,
    supported: Option<char>,
    judged: &Judged,
) -> Result<Outcome> {
    let outcome = match supported {
        Some(s) => {
            writeln!(out, "The measurements support {s}) {}:", p.option_text(s))?;
            wrapped(out, "  ", &format!("{}.", judged.reason))?;
            writeln!(out)?;
            if s == letter {
                writeln!(out, "Right: you predicted {letter}, and the run shows {s}.")?;
                Outcome::Pass
            } else {
                writeln!(out, "Not this time: you predicted {letter}, the run shows {s}.")?;
                Outcome::NotYet
            }
        }
        None => {
            let all = spec::or_list(&p.letter_list()).replace(" or ", ", ");
            writeln!(out, "The measurements support none of {all} cleanly:")?;
            wrapped(out, "  ", &format!("{}.", judged.reason))?;
            writeln!(out)?;
            writeln!(out, "Your prediction {letter} cannot be confirmed by this run.")?;
            Outcome::NotYet
        }
    };
    if supported == Some(answer.answer) {
        writeln!(out, "Why:")?;
        wrapped(out, "  ", &answer.why)?;
        if letter != answer.answer
            && let Some(missed) = answer.wrong.get(&letter)
        {
            writeln!(out, "What {letter} missed:")?;
            wrapped(out, "  ", missed)?;
        }
    } else {
        wrapped(
            out,
            "",
            &format!(
                "Be careful with this result: the chapter's answer is {}) {}, and this run does not show it. \
                 A loop that measures like this is broken somewhere, or its settings are too small to train a \
                 clone (for instance far too few epochs). Run `course-check run` with the same flags and look \
                 at each stage.",
                answer.answer,
                p.option_text(answer.answer)
            ),
        )?;
    }
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exercises::spec::{Catalog, Finding, Kind};

    fn ex1() -> Predict {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("chapters/ch5.8_real_loop/exercises");
        let catalog = Catalog::load(&dir, &|p| p.display().to_string()).unwrap();
        match &catalog.get("ex1").unwrap().kind {
            Kind::Predict(p) => p.clone(),
            Kind::Code(_) => unreachable!(),
        }
    }

    fn answer() -> spec::Answer {
        spec::Answer { answer: 'B', why: "because".into(), wrong: [('A', "missed".to_string())].into() }
    }

    fn shown(letter: char, finding: Option<Finding>) -> (Outcome, String) {
        let p = ex1();
        let judged = Judged { finding, reason: "the numbers".into() };
        let supported = finding.and_then(|f| p.letters.get(&f).copied());
        let mut out = Vec::new();
        let o = reveal(&mut out, &p, &answer(), letter, supported, &judged).unwrap();
        (o, String::from_utf8(out).unwrap())
    }

    #[test]
    fn a_reveal_counts_before_it_is_shown_and_only_the_first_prediction_counts() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state.json");
        let attempts = || State::load(&file).exercises["ex1"].attempts;
        // The same letter twice (a first run that failed before its reveal) is one commitment.
        commit(&file, "ex1", 'A').unwrap();
        commit(&file, "ex1", 'A').unwrap();
        assert_eq!(count_reveal(&file, "ex1", 'A').unwrap(), (None, false));
        // Counted already: a run killed from here on, while it prints the reveal, has left
        // the answer seen.
        assert_eq!(attempts(), 1);
        commit(&file, "ex1", 'B').unwrap();
        let (why, _) = count_reveal(&file, "ex1", 'B').unwrap();
        assert!(why.unwrap().starts_with("an earlier run of ex1 already showed the answer"));

        // Two letters committed at once, the second revealed first: neither counts (before,
        // the second did).
        let file = dir.path().join("other.json");
        commit(&file, "ex2", 'A').unwrap();
        commit(&file, "ex2", 'C').unwrap();
        let (why, _) = count_reveal(&file, "ex2", 'C').unwrap();
        assert_eq!(
            why.unwrap(),
            "you also predicted A for ex2, and a prediction counts only when it is the one letter committed"
        );
        let (why, _) = count_reveal(&file, "ex2", 'A').unwrap();
        assert!(why.unwrap().starts_with("an earlier run of ex2 already showed"));
    }

    /// Another exercise's reveal that showed this one's runs: its answer is seen, unless a
    /// letter was committed before (a run of it stopped before its reveal).
    #[test]
    fn a_reveal_marks_the_others_it_answers_unless_they_hold_a_prediction() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state.json");
        commit(&file, "ex9", 'B').unwrap();
        mark_shown(&file, "ex2", &["ex1".to_string(), "ex9".to_string()]).unwrap();
        let state = State::load(&file);
        assert_eq!(state.exercises["ex1"].shown_by.as_deref(), Some("ex2"));
        assert_eq!(state.exercises["ex9"].shown_by, None);
        let (why, _) = count_reveal(&file, "ex1", 'B').unwrap();
        assert_eq!(
            why.unwrap(),
            "the reveal of ex2 already showed every run ex1 reads, and a prediction counts only before its answer is seen"
        );
        assert_eq!(count_reveal(&file, "ex9", 'B').unwrap(), (None, false));
    }

    #[test]
    fn the_reveal_follows_the_letter_the_data_gives_the_finding() {
        let (o, text) = shown('B', Some(Finding::CloneFarAbove));
        assert_eq!(o, Outcome::Pass);
        assert!(
            text.contains("Right: you predicted B, and the run shows B.") && text.contains("Why:"),
            "{text}"
        );
        let (o, text) = shown('A', Some(Finding::CloneFarAbove));
        assert_eq!(o, Outcome::NotYet);
        assert!(text.contains("What A missed:"), "{text}");
        // A loop that learned nothing: the run shows A, and the chapter's B is not claimed.
        let (o, text) = shown('A', Some(Finding::AllAboutEqual));
        assert_eq!(o, Outcome::Pass);
        assert!(text.contains("Be careful with this result") && !text.contains("Why:"), "{text}");
        let (o, text) = shown('B', None);
        assert_eq!(o, Outcome::NotYet);
        assert!(text.contains("support none of A, B, C cleanly"), "{text}");
    }
}
