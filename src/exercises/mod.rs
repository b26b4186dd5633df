//! A chapter's exercises, rustlings-style, described as data in the chapter's
//! `exercises/exercises.json` ([`spec`]): predict-then-run questions decided by an evidence
//! kind ([`evidence`], [`predict`]) and code completions checked by the code ([`code`]).
//! The CLI calls [`Context::new`], then [`run`] or [`list`].
//!
//! Exit codes everywhere: 0 the learner's answer is right, 1 it is wrong or not done yet
//! ([`Outcome`]), 2 a usage or tool error (an `Err` from these functions). Whether a right
//! answer counted (not at practice settings, not after a reveal) is the state's, not the code's.
//!
//! Files: descriptions and stubs in `<chapter>/exercises/`, answers and reference solutions in
//! `<chapter>/solutions/`. Everything the learner's work writes is under the git-ignored
//! `<root>/out/exercises/`: `<chapter id>/` holds the learner's working copies, state.json,
//! backups and builds; `runs/` the cached runs of the loop (shared: a run is keyed by its
//! settings, not by who asked for it).

pub mod code;
pub mod evidence;
pub mod expert_check;
pub mod harness;
pub mod predict;
pub mod runs;
pub mod spec;
pub mod state;
pub mod watch;
pub mod workspace;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, bail};
use mujoco_rs::prelude::MjModel;

use crate::chapter::Chapter;
use crate::config::RunConfig;
use crate::fetch;
use spec::{Catalog, Kind};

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

/// Where one chapter's exercises read and write.
#[derive(Clone, Debug)]
pub struct Context {
    pub root: PathBuf,
    pub chapter_id: String,
    /// `<chapter>/exercises`: exercises.json and the stubs.
    pub exercises: PathBuf,
    /// `<chapter>/solutions`: answers.json and the reference files.
    pub solutions: PathBuf,
    /// `out/exercises/<chapter id>`: the learner's working copies, state, backups, builds.
    pub workspace: PathBuf,
    pub runs: runs::RunCache,
    /// The chapter's own settings and model ref: only a result at these counts toward progress.
    pub settings: RunConfig,
    pub menagerie_ref: String,
}

impl Context {
    pub fn new(chapter: &Chapter) -> Context {
        Context {
            root: chapter.root.clone(),
            chapter_id: chapter.id.clone(),
            exercises: chapter.exercises_dir(),
            solutions: chapter.solutions_dir(),
            workspace: chapter.root.join("out").join("exercises").join(&chapter.id),
            runs: runs::RunCache::new(&chapter.root),
            settings: chapter.run.clone(),
            menagerie_ref: chapter.model.menagerie_ref.clone(),
        }
    }

    /// Whether `outcome` at `cfg` marks the exercise done: a pass, at the chapter's settings
    /// (the seed and thread count aside), since smaller ones can make a wrong answer look
    /// right. A pass that does not count is told to the learner as practice.
    pub fn earned(
        &self,
        outcome: Outcome,
        req: &Request,
        name: &str,
        command: &str,
        out: &mut dyn Write,
    ) -> Result<bool> {
        if outcome != Outcome::Pass {
            return Ok(false);
        }
        let mut differ: Vec<String> = crate::config::differences(&req.config, &self.settings)
            .into_iter()
            .filter(|d| !["seed ", "torch_threads ", "device "].iter().any(|p| d.starts_with(p)))
            .collect();
        // Another ref is another model of the arm (a mirror serves whatever ref it is given).
        if req.model.menagerie_ref != self.menagerie_ref {
            differ
                .push(format!("menagerie ref {} instead of {}", req.model.menagerie_ref, self.menagerie_ref));
        }
        if differ.is_empty() {
            return Ok(true);
        }
        // A predict-then-run answer is shown once: after a practice reveal it is known.
        let then = if req.predict.is_some() {
            "This run showed the answer, so a later prediction will not count either.".to_string()
        } else {
            format!("Run `{command}` without those flags for it to count.")
        };
        writeln!(out)?;
        wrapped(
            out,
            "",
            &format!(
                "Practice only: this ran with settings other than the chapter's ({}), so {name} is not marked \
                 done. {then}",
                differ.join(", ")
            ),
        )?;
        Ok(false)
    }

    /// A path as the learner should read it: relative to the course root when inside it.
    pub fn show(&self, path: &Path) -> String {
        crate::root::show(&self.root, path)
    }

    pub fn state_file(&self) -> PathBuf {
        self.workspace.join("state.json")
    }

    pub fn catalog(&self) -> Result<Catalog> {
        Catalog::load(&self.exercises, &|p| self.show(p))
    }
}

/// What the learner asked of one exercise. The caller resolves `config` (the chapter's run
/// settings with the flags over them); which flags fit depends on the exercise's kind.
#[derive(Clone, Debug)]
pub struct Request {
    /// Predict-then-run: the learner's letter as typed.
    pub predict: Option<String>,
    pub hint: bool,
    /// Code completion: restore the stub in the learner's copy (or `file`), keeping a backup.
    pub reset: bool,
    /// Code completion: check the reference solution (for CI and authors).
    pub solution: bool,
    /// Code completion: check this file instead of the learner's copy.
    pub file: Option<PathBuf>,
    /// Code completion: re-check on every save until it passes.
    pub watch: bool,
    pub model: ModelSpec,
    pub config: RunConfig,
    /// How the learner runs this exercise, for the messages (`course-check ex3`); `None`
    /// means `course-check exercise <chapter id> <name>`.
    pub command: Option<String>,
}

impl Request {
    /// A request with no flags set.
    pub fn new(model: ModelSpec, config: RunConfig) -> Request {
        Request {
            predict: None,
            hint: false,
            reset: false,
            solution: false,
            file: None,
            watch: false,
            model,
            config,
            command: None,
        }
    }

    /// The command that runs exercise `name` again, as messages show it.
    pub(crate) fn command_for(&self, ctx: &Context, name: &str) -> String {
        self.command.clone().unwrap_or_else(|| default_command(ctx, name))
    }
}

fn default_command(ctx: &Context, name: &str) -> String {
    format!("course-check exercise {} {name}", ctx.chapter_id)
}

/// Runs exercise `name` of the context's chapter as `req` asks.
pub fn run(ctx: &Context, name: &str, req: &Request, out: &mut dyn Write) -> Result<Outcome> {
    let catalog = ctx.catalog()?;
    let Some(ex) = catalog.exercises.iter().find(|e| e.name == name) else {
        let names: Vec<&str> = catalog.exercises.iter().map(|e| e.name.as_str()).collect();
        bail!("chapter {} has no exercise '{name}' (its exercises: {})", ctx.chapter_id, names.join(", "));
    };
    let set = |flags: &[(&'static str, bool)]| -> Vec<&'static str> {
        flags.iter().filter(|(_, on)| *on).map(|(f, _)| *f).collect()
    };
    match &ex.kind {
        Kind::Predict(p) => {
            let wrong = set(&[
                ("--reset", req.reset),
                ("--solution", req.solution),
                ("--file", req.file.is_some()),
                ("--watch", req.watch),
            ]);
            if let Some(flag) = wrong.first() {
                bail!(
                    "{name} is a predict-then-run exercise: {flag} does not apply (it takes --predict or --hint)"
                );
            }
            if req.hint && req.predict.is_some() {
                bail!("{name}: --hint shows the question with a hint; drop it to commit to --predict");
            }
            predict::run(ctx, &catalog, ex, p, req, out)
        }
        Kind::Code(c) => {
            if req.predict.is_some() {
                bail!("{name} is a code-completion exercise: --predict does not apply");
            }
            let modes = set(&[("--hint", req.hint), ("--reset", req.reset), ("--solution", req.solution)]);
            if modes.len() > 1 {
                bail!("{name}: {} and {} cannot be used together", modes[0], modes[1]);
            }
            if let Some(&mode) = modes.first() {
                if req.watch {
                    bail!("{name}: --watch re-checks your file; it cannot be used with {mode}");
                }
                if req.file.is_some() && mode != "--reset" {
                    bail!("{name}: --file cannot be used with {mode}");
                }
            }
            code::run(ctx, ex, c, req, out)
        }
    }
}

/// Every exercise of the chapter with its kind, the learner's status and the command to run
/// it, as `rustlings list` shows them.
pub fn list(chapter: &Chapter, out: &mut dyn Write) -> Result<()> {
    let ctx = Context::new(chapter);
    let catalog = ctx.catalog()?;
    let state = state::State::load(&ctx.state_file());
    let status = |ex: &spec::Exercise| Status::of(ex, state.exercises.get(&ex.name));
    let done = |ex: &spec::Exercise| status(ex) == Status::Done;
    let rows: Vec<[String; 4]> = catalog
        .exercises
        .iter()
        .map(|ex| {
            let command = match &ex.kind {
                Kind::Predict(p) => {
                    let letters: Vec<String> = p.letter_list().iter().map(char::to_string).collect();
                    format!("{} --predict <{}>", default_command(&ctx, &ex.name), letters.join("|"))
                }
                Kind::Code(_) => format!("{} [--watch]", default_command(&ctx, &ex.name)),
            };
            [ex.name.clone(), ex.kind_name().to_string(), status(ex).word().to_string(), command]
        })
        .collect();
    let passed = catalog.exercises.iter().filter(|e| done(e)).count();
    writeln!(
        out,
        "{} · {}: {passed} of {} exercises done (progress: {})",
        chapter.id,
        chapter.title,
        catalog.exercises.len(),
        ctx.show(&ctx.state_file())
    )?;
    let header = ["exercise", "kind", "status", "command"].map(String::from);
    let width = |i: usize| rows.iter().chain([&header]).map(|r| r[i].len()).max().unwrap_or(0);
    let (w0, w1, w2) = (width(0), width(1), width(2));
    for r in [&header].into_iter().chain(&rows) {
        writeln!(out, "  {:<w0$}  {:<w1$}  {:<w2$}  {}", r[0], r[1], r[2], r[3])?;
    }
    let open = |ex: &spec::Exercise| matches!(status(ex), Status::Pending | Status::Failing);
    if let Some(next) = catalog.exercises.iter().find(|e| open(e)) {
        writeln!(out, "Next: {} ({})", next.name, next.title)?;
    } else if passed == catalog.exercises.len() {
        writeln!(out, "Every exercise of {} is done.", chapter.id)?;
    } else {
        writeln!(
            out,
            "Nothing left to do in {}: the other answers have been shown without a prediction that counted.",
            chapter.id
        )?;
    }
    Ok(())
}

/// An exercise's status in the list.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Status {
    Pending,
    Done,
    /// A code exercise that passed once, and whose file failed its latest check: the learner
    /// broke it since, and the list should not call it done.
    Failing,
    /// A predict-then-run exercise whose answer a run showed before the learner predicted it
    /// right: it can no longer be done, and the list says so rather than "pending".
    Seen,
    /// The same after a prediction that did not count (wrong, or at practice settings): the
    /// learner did predict (the list said "not predicted").
    Shown,
}

impl Status {
    fn of(ex: &spec::Exercise, s: Option<&state::ExerciseState>) -> Status {
        let Some(s) = s else { return Status::Pending };
        if !s.passed {
            let revealed = matches!(ex.kind, Kind::Predict(_)) && (s.attempts > 0 || s.shown_by.is_some());
            return match (revealed, s.predictions.is_empty()) {
                (false, _) => Status::Pending,
                (true, true) => Status::Seen,
                (true, false) => Status::Shown,
            };
        }
        let failing =
            matches!(ex.kind, Kind::Code(_)) && s.last_result.as_deref().is_some_and(|r| r != code::PASSED);
        if failing { Status::Failing } else { Status::Done }
    }

    fn word(self) -> &'static str {
        match self {
            Status::Pending => "pending",
            Status::Done => "done",
            Status::Failing => "done earlier, now failing",
            Status::Seen => "answer seen, not predicted",
            Status::Shown => "answer shown, not counted",
        }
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
    writeln!(out, "{} · {} ({}, about {} min)", ex.name, ex.title, ex.kind_name(), ex.minutes)?;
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

    /// A course root holding a copy of the shipped chapter, for the library-side tests.
    fn course() -> (tempfile::TempDir, Chapter) {
        let src = Path::new(env!("CARGO_MANIFEST_DIR"));
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join("chapters/ch5.8_real_loop");
        for sub in ["exercises", "solutions"] {
            std::fs::create_dir_all(dir.join(sub)).unwrap();
            for e in std::fs::read_dir(src.join("chapters/ch5.8_real_loop").join(sub)).unwrap() {
                let e = e.unwrap();
                std::fs::copy(e.path(), dir.join(sub).join(e.file_name())).unwrap();
            }
        }
        std::fs::copy(src.join("chapters/ch5.8_real_loop/chapter.toml"), dir.join("chapter.toml")).unwrap();
        let chapter = Chapter::load(root.path(), &dir).unwrap();
        (root, chapter)
    }

    fn model() -> ModelSpec {
        ModelSpec { cache: None, mirror: None, menagerie_ref: "unused".into() }
    }

    /// The code knows evidence kinds and checks; which exercises a chapter has is its data.
    #[test]
    fn no_exercise_or_chapter_is_named_outside_the_tests() {
        let (_root, chapter) = course();
        let mut names: Vec<String> =
            Context::new(&chapter).catalog().unwrap().exercises.into_iter().map(|e| e.name).collect();
        names.push(chapter.id.clone());
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("src/exercises");
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            let text = std::fs::read_to_string(&path).unwrap();
            let code = text.split("#[cfg(test)]").next().unwrap();
            for (i, line) in code.lines().enumerate() {
                if line.trim_start().starts_with("//") {
                    continue;
                }
                for name in &names {
                    assert!(
                        !line.contains(name.as_str()),
                        "{}:{}: names {name}: {line}",
                        path.display(),
                        i + 1
                    );
                }
            }
        }
    }

    #[test]
    fn list_shows_kind_status_and_command_from_the_state() {
        let (_root, chapter) = course();
        let ctx = Context::new(&chapter);
        state::update(&ctx.state_file(), "ex2", |s| s.passed = true).unwrap();
        let mut out = Vec::new();
        list(&chapter, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        let row = |name: &str| text.lines().find(|l| l.trim_start().starts_with(name)).unwrap().to_string();
        let cols = |name: &str| row(name).split_whitespace().map(String::from).collect::<Vec<_>>();
        assert_eq!(cols("ex1")[1..3], ["predict-then-run", "pending"]);
        assert_eq!(cols("ex2")[1..3], ["predict-then-run", "done"]);
        assert_eq!(cols("ex3")[1..3], ["code-completion", "pending"]);
        assert!(row("ex1").ends_with("course-check exercise ch5.8 ex1 --predict <A|B|C>"), "{text}");
        assert!(row("ex3").ends_with("course-check exercise ch5.8 ex3 [--watch]"), "{text}");
        assert!(text.starts_with("ch5.8 · The Real Loop: 1 of 3 exercises done"), "{text}");
        assert!(text.contains("Next: ex1 ("), "{text}");
    }

    /// A code exercise passed once and failing its latest check is not "done": the learner
    /// broke their file since (a predict-then-run answer stays right).
    #[test]
    fn list_tells_a_code_exercise_failing_now_from_one_done() {
        let (_root, chapter) = course();
        let ctx = Context::new(&chapter);
        let set = |name: &str, passed: bool, last: &str| {
            state::update(&ctx.state_file(), name, |s| {
                (s.passed, s.last_result) = (passed, Some(last.into()))
            })
            .unwrap()
        };
        let listed = || {
            let mut out = Vec::new();
            list(&chapter, &mut out).unwrap();
            String::from_utf8(out).unwrap()
        };
        let row = |text: &str, name: &str| {
            text.lines().find(|l| l.trim_start().starts_with(name)).unwrap().to_string()
        };
        set("ex1", true, "wrong");
        set("ex2", true, "right");
        set("ex3", true, code::PASSED);
        let text = listed();
        assert!(
            text.contains("3 of 3 exercises done") && text.contains("Every exercise of ch5.8 is done"),
            "{text}"
        );
        assert!(row(&text, "ex1").contains(" done "), "{text}");
        set("ex3", true, "not yet implemented");
        let text = listed();
        assert!(row(&text, "ex3").contains("  done earlier, now failing  "), "{text}");
        assert!(text.contains("2 of 3 exercises done") && text.contains("Next: ex3 ("), "{text}");
        set("ex3", false, "wrong pan");
        assert!(row(&listed(), "ex3").contains("  pending  "));
    }

    /// A pass counts only at the chapter's settings and on the chapter's model: another
    /// Menagerie ref is another arm.
    #[test]
    fn a_pass_counts_only_at_the_chapters_settings_and_model() {
        let (_root, chapter) = course();
        let ctx = Context::new(&chapter);
        let spec = |r: &str| ModelSpec { cache: None, mirror: None, menagerie_ref: r.to_string() };
        let earned = |req: &Request| {
            let mut out = Vec::new();
            let got = ctx.earned(Outcome::Pass, req, "ex3", "course-check ex3", &mut out).unwrap();
            (got, String::from_utf8(out).unwrap().split_whitespace().collect::<Vec<_>>().join(" "))
        };
        let mut req = Request::new(spec(&chapter.model.menagerie_ref), ctx.settings.clone());
        assert_eq!(earned(&req), (true, String::new()));
        req.config.seed = 3;
        assert!(earned(&req).0, "the seed is the learner's to pick");
        req.model = spec("v0.9");
        let (got, said) = earned(&req);
        assert!(
            !got && said.contains(&format!("menagerie ref v0.9 instead of {}", chapter.model.menagerie_ref)),
            "{said}"
        );
        req.model = spec(&chapter.model.menagerie_ref);
        req.config.epochs = 40;
        let (got, said) = earned(&req);
        assert!(
            !got && said.contains("Run `course-check ex3` without those flags for it to count."),
            "{said}"
        );
        let mut out = Vec::new();
        assert!(
            !ctx.earned(
                Outcome::NotYet,
                &Request::new(spec("x"), ctx.settings.clone()),
                "ex3",
                "c",
                &mut out
            )
            .unwrap()
        );
    }

    /// A predict-then-run exercise whose answer a run showed before it was predicted right
    /// is listed as such, is no one's next, and is not counted done.
    #[test]
    fn list_tells_an_answer_seen_from_one_pending_or_done() {
        let (_root, chapter) = course();
        let ctx = Context::new(&chapter);
        let listed = || {
            let mut out = Vec::new();
            list(&chapter, &mut out).unwrap();
            String::from_utf8(out).unwrap()
        };
        state::update(&ctx.state_file(), "ex1", |s| {
            (s.attempts, s.last_result) = (1, Some("unclear".into()))
        })
        .unwrap();
        let text = listed();
        assert!(text.contains("ex1       predict-then-run  answer seen, not predicted  "), "{text}");
        // A wrong first prediction was a prediction: the list said "not predicted".
        state::update(&ctx.state_file(), "ex1", |s| {
            s.predictions.push(state::Prediction { letter: 'A', at: 1 });
            s.last_result = Some("wrong".into());
        })
        .unwrap();
        let text = listed();
        assert!(text.contains("ex1       predict-then-run  answer shown, not counted  "), "{text}");
        assert!(text.contains("0 of 3 exercises done") && text.contains("Next: ex2 ("), "{text}");
        state::update(&ctx.state_file(), "ex2", |s| s.passed = true).unwrap();
        state::update(&ctx.state_file(), "ex3", |s| {
            (s.passed, s.last_result) = (true, Some(code::PASSED.into()))
        })
        .unwrap();
        let text = listed();
        assert!(
            text.contains("2 of 3 exercises done")
                && text.contains(
                    "Nothing left to do in ch5.8: the other answers have been shown without a prediction that counted."
                ),
            "{text}"
        );
    }

    #[test]
    fn unknown_names_and_flags_that_do_not_fit_are_one_line_errors() {
        let (_root, chapter) = course();
        let ctx = Context::new(&chapter);
        let err = |name: &str, change: &dyn Fn(&mut Request)| {
            let mut req = Request::new(model(), RunConfig::DEFAULT);
            change(&mut req);
            let mut out = Vec::new();
            let e = format!("{:#}", run(&ctx, name, &req, &mut out).unwrap_err());
            assert!(out.is_empty(), "printed before the usage error: {}", String::from_utf8_lossy(&out));
            assert!(!e.contains('\n'), "{e}");
            e
        };
        assert_eq!(err("ex4", &|_| {}), "chapter ch5.8 has no exercise 'ex4' (its exercises: ex1, ex2, ex3)");
        assert_eq!(
            err("ex1", &|r| r.watch = true),
            "ex1 is a predict-then-run exercise: --watch does not apply (it takes --predict or --hint)"
        );
        assert!(err("ex2", &|r| r.reset = true).contains("--reset does not apply"));
        assert_eq!(
            err("ex3", &|r| r.predict = Some("B".into())),
            "ex3 is a code-completion exercise: --predict does not apply"
        );
        assert!(
            err("ex3", &|r| (r.watch, r.solution) = (true, true)).contains("cannot be used with --solution")
        );
        assert!(
            err("ex3", &|r| (r.hint, r.reset) = (true, true))
                .contains("--hint and --reset cannot be used together")
        );
        assert_eq!(err("ex1", &|r| r.predict = Some("D".into())), "--predict takes A, B or C, got \"D\"");
        assert!(!ctx.workspace.exists(), "a usage error writes nothing");
    }
}
