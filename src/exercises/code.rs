//! Code completion: the learner fills in their working copy of the chapter's stub (see
//! [`super::workspace`]), and the exercise's check judges it in three steps: compile the file
//! on its own (see [`super::harness`]), compare its answers with the reference without MuJoCo
//! ([`super::expert_check`]), then record with it, train, deploy and evaluate, and say whether
//! the loop closes. `--watch` repeats the check on every save ([`super::watch`]).

use std::fmt;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result, bail};

use super::evidence::FAR_ABOVE;
use super::expert_check::{
    CLONE_MIN, Mistake, RANDOM_POINTS, TOL, check_answers, check_off_grid, fresh_seed, grid, off_reference,
    random_points,
};
use super::harness::{self, Build, Harness, Printed, Reply};
use super::runs::describe;
use super::spec::{Code, CodeCheck, Exercise};
use super::{Context, LazyModel, Outcome, Request, header, state, watch, workspace, wrapped};
use crate::expert::PAN_GAIN;
use crate::pipeline;

/// The last result a passing check records in the state file.
pub const PASSED: &str = "passed";

/// One check of one file: what it needs besides the file.
struct Check<'a> {
    ctx: &'a Context,
    ex: &'a Exercise,
    req: &'a Request,
    /// What the failure message tells the learner to do next.
    again: String,
    /// How to get the stub back, for a file found empty.
    restore: String,
}

pub fn run(ctx: &Context, ex: &Exercise, code: &Code, req: &Request, out: &mut dyn Write) -> Result<Outcome> {
    // The one check there is; a second kind of learner file would dispatch here.
    match code.check {
        CodeCheck::ExpertTarget => {}
    }
    let name = ex.name.as_str();
    let command = req.command_for(ctx, name);
    let stub = ctx.exercises.join(&code.file);
    let learner = ctx.workspace.join(&code.file);
    if req.hint {
        header(out, ex)?;
        writeln!(out, "Hint:")?;
        wrapped(out, "  ", &ex.hint)?;
        writeln!(out, "Your file: {}", ctx.show(&learner))?;
        return Ok(Outcome::Pass);
    }
    if req.reset {
        return reset(ctx, name, &stub, &learner, req.file.as_deref(), &command, out);
    }
    if req.config.break_.is_some() {
        bail!("{name} closes the clean loop with your expert; --break does not apply");
    }
    req.config.validate()?;
    req.config.check_device()?;
    let mut model = LazyModel::new(&req.model);
    if req.solution {
        let path = ctx.solutions.join(&code.file);
        if !path.is_file() {
            bail!("{} is missing: the reference solution of {name}", ctx.show(&path));
        }
        // The solution builds in the same folder as the learner's copy: a watch on the stub
        // in another terminal once ran this build's harness, and passed.
        let _lock = lock_exercise(ctx, name)?;
        header(out, ex)?;
        writeln!(out, "Checking the reference solution: {}", ctx.show(&path))?;
        writeln!(out)?;
        let restore = format!("Restore the reference solution {} from the course's git.", ctx.show(&path));
        let check = Check { ctx, ex, req, again: format!("run `{command} --solution` again"), restore };
        return Ok(check_file(&check, &path, &mut model, out)?.0);
    }
    let (path, is_learners) = match &req.file {
        Some(f) if f.is_dir() => bail!("--file {} is a folder; name the .rs file to check", f.display()),
        Some(f) if !f.exists() => bail!("--file {}: no such file", f.display()),
        Some(f) if !f.is_file() => {
            bail!("--file {}: not a regular file; name the .rs file to check", f.display())
        }
        // Your own copy named with --file is still yours: its check counts.
        Some(f) => (f.clone(), crate::files::same_file(f, &learner)),
        None => {
            workspace::ensure(ctx, &stub, &learner, out)?;
            (learner.clone(), true)
        }
    };
    let again = match (&req.file, req.watch) {
        (_, true) => "save it: the watch checks it again".to_string(),
        (Some(f), false) => format!("run `{command} --file {}` again", f.display()),
        (None, false) => format!("run `{command}` again"),
    };
    let restore = match &req.file {
        Some(f) if workspace::resettable(ctx, &stub, f).is_err() => {
            format!("To start it from the chapter's stub, copy {} into it.", ctx.show(&stub))
        }
        Some(f) => format!("To get the chapter's stub back, run `{command} --reset --file {}`.", f.display()),
        None => format!("To get the chapter's stub back, run `{command} --reset`."),
    };
    let check = Check { ctx, ex, req, again, restore };
    let mut once = |out: &mut dyn Write| -> Result<Outcome> {
        // One check of this exercise at a time: they share the build and run folders, and a
        // second one would run the first one's harness (a stub could pass on another's build).
        // Taken before anything is printed, so a refusal is the one line it says it is.
        let _lock = lock_exercise(ctx, name)?;
        // Checked on every save: a link to the reference solution in their copy's place
        // passed and was listed as done.
        let solution = ctx.solutions.join(&code.file);
        if crate::files::same_file(&path, &solution) {
            bail!(
                "{} is the chapter's reference solution {}, not a file of your own; `{command} --solution` checks that one",
                ctx.show(&path),
                ctx.show(&solution)
            );
        }
        header(out, ex)?;
        writeln!(out, "Your file: {}", ctx.show(&path))?;
        writeln!(out)?;
        let (outcome, word) = check_file(&check, &path, &mut model, out)?;
        if !is_learners {
            writeln!(out)?;
            wrapped(
                out,
                "",
                &format!(
                    "This checked {} (--file), not your copy {}: your progress records only checks of your copy.",
                    path.display(),
                    ctx.show(&learner)
                ),
            )?;
        }
        if is_learners {
            let earned = ctx.earned(outcome, req, name, &command, out)?;
            state::update(&ctx.state_file(), name, |s| {
                s.attempts = s.attempts.saturating_add(1);
                s.passed |= earned;
                s.last_result = Some(word);
            })?;
        }
        Ok(outcome)
    };
    if req.watch { watch::watch(&path, &ctx.show(&path), out, &mut once) } else { once(out) }
}

/// `--reset`: the stub over the learner's copy, or over `file` when it is one of their files
/// in the workspace. Resetting their copy sets the exercise back to pending, as the stub does
/// not pass.
fn reset(
    ctx: &Context,
    name: &str,
    stub: &Path,
    learner: &Path,
    file: Option<&Path>,
    command: &str,
    out: &mut dyn Write,
) -> Result<Outcome> {
    if let Some(f) = file {
        workspace::resettable(ctx, stub, f)?;
    }
    // Not while a check runs: it would record its pass after this reset said "pending".
    let _lock = lock_exercise(ctx, name)?;
    let target = file.unwrap_or(learner);
    let outcome = workspace::reset(ctx, stub, target, command, out)?;
    if crate::files::same_file(target, learner) {
        forget_result(ctx, name, out)?;
    }
    Ok(outcome)
}

/// Clears the learner's pass and last result of `name`, saying so when it had passed.
fn forget_result(ctx: &Context, name: &str, out: &mut dyn Write) -> Result<()> {
    let state = state::State::load(&ctx.state_file());
    let Some(s) = state.exercises.get(name) else { return Ok(()) };
    if !s.passed && s.last_result.is_none() {
        return Ok(());
    }
    let was_passed = s.passed;
    state::update(&ctx.state_file(), name, |s| {
        s.passed = false;
        s.last_result = None;
    })?;
    if was_passed {
        writeln!(out, "{name} is pending again in your progress ({}).", ctx.show(&ctx.state_file()))?;
    }
    Ok(())
}

/// The learner-side failure of a query during the end-to-end run.
#[derive(Debug)]
struct LearnerFault(Mistake);

impl fmt::Display for LearnerFault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "the learner's expert: {}", self.0.headline())
    }
}

impl std::error::Error for LearnerFault {}

fn ask(h: &mut Harness, x: f64, y: f64) -> std::result::Result<Reply, Mistake> {
    h.query(x, y).map_err(|how| Mistake::Stopped { x, y, how })
}

/// The three steps on one file; returns the outcome and a word for the state file.
fn check_file(
    check: &Check,
    path: &Path,
    model: &mut LazyModel,
    out: &mut dyn Write,
) -> Result<(Outcome, String)> {
    let Check { ctx, ex, req, again, restore } = check;
    let name = ex.name.as_str();
    let command = req.command_for(ctx, name);
    let fail = |out: &mut dyn Write, m: &Mistake, printed: &Printed| -> Result<(Outcome, String)> {
        writeln!(out, " {}", m.headline())?;
        writeln!(out)?;
        for paragraph in m.explain().into_iter().chain(printed.note()) {
            if paragraph.contains('\n') {
                writeln!(out, "{paragraph}")?;
            } else {
                wrapped(out, "  ", &paragraph)?;
            }
        }
        writeln!(out)?;
        writeln!(out, "Edit {} and {again}.", ctx.show(path))?;
        writeln!(out, "Stuck? {command} --hint")?;
        Ok((Outcome::NotYet, m.headline()))
    };

    // Read before the progress line, so an error is a line of its own (a FIFO in the file's
    // place blocked the check for good).
    let source = crate::files::read_bytes(path).with_context(|| format!("cannot read {}", ctx.show(path)))?;
    write!(out, "{name} step 1/3: compiling your file on its own (rustc --edition 2021 -O)...")?;
    out.flush()?;
    let nothing = Printed::default();
    if source.iter().all(u8::is_ascii_whitespace) {
        return fail(out, &Mistake::EmptyFile { restore: restore.clone() }, &nothing);
    }
    let build_dir = build_dir(ctx, name);
    let binary = match harness::build(path, &build_dir)? {
        // rustc's own list of what it read: a scan of the text for `#[path]` and `include!`
        // was got round by raw strings, comments, macros and a linked module file.
        Build::Built { others, .. } if !others.is_empty() => {
            let other = Path::new(&others[0]);
            let how = if other.exists() { ctx.show(other) } else { format!("{:?}", others[0]) };
            return fail(out, &Mistake::PullsInCode { how }, &nothing);
        }
        Build::Built { binary, .. } => binary,
        Build::CompileError(stderr) => {
            let in_harness = stderr.contains("harness.rs");
            let stderr = tidy_compiler_output(&stderr, ctx, path, &build_dir);
            return fail(out, &Mistake::DoesNotCompile { stderr, in_harness }, &nothing);
        }
        Build::TimedOut => return fail(out, &Mistake::CompileTimedOut, &nothing),
    };
    writeln!(out, " ok")?;

    // The fixed grid gives the telling diagnoses; boxes no file can know in advance catch
    // answers fitted to the grid.
    let (points, extra) = (grid(), random_points(RANDOM_POINTS, fresh_seed()));
    write!(
        out,
        "{name} step 2/3: checking your expert at {} grid and {} random box positions against the reference...",
        points.len(),
        extra.len()
    )?;
    out.flush()?;
    let mut h = Harness::start(&binary)?;
    let steps: [(&[(f64, f64)], Judge); 2] = [(&points, check_answers), (&extra, check_off_grid)];
    for (boxes, judge) in steps {
        let replies =
            match boxes.iter().map(|&(x, y)| ask(&mut h, x, y)).collect::<std::result::Result<Vec<_>, _>>() {
                Ok(r) => r,
                Err(m) => return fail(out, &m, &h.printed),
            };
        if let Err(m) = judge(boxes, &replies) {
            return fail(out, &tidy_mistake(m, ctx, path), &h.printed);
        }
    }
    writeln!(out, " ok")?;
    writeln!(
        out,
        "  shoulder_pan matches -atan2(box_y, box_x) / {PAN_GAIN} within {TOL:e} rad, and the five constant joints are REACH_POSE."
    )?;
    if let Some(note) = h.printed.note() {
        wrapped(out, "  ", &note)?;
    }

    let cfg = &req.config;
    write!(out, "{name} step 3/3: closing the loop with your expert ({})...", describe(cfg))?;
    out.flush()?;
    let model = model.get()?;
    // Staged and swapped in by the run: the previous one stays until this one is whole.
    let dir = run_dir(ctx, name);
    let t = Instant::now();
    let mut stage_err = Ok(());
    let mut learner = |x: f64, y: f64| -> Result<[f64; 6]> {
        let fault = |m: Mistake| anyhow::Error::new(LearnerFault(m));
        match ask(&mut h, x, y).map_err(fault)? {
            Reply::Panic(message) => Err(fault(Mistake::Panics { x, y, message: tidy(&message, ctx, path) })),
            Reply::Values(v) if v.len() != 6 => Err(fault(Mistake::WrongLength { x, y, len: v.len() })),
            Reply::Values(v) => match v.iter().position(|a| !a.is_finite()) {
                Some(joint) => Err(fault(Mistake::NotFinite { x, y, joint, value: v[joint] })),
                // Every recorded box is checked too: no check can foresee them all.
                None => match off_reference(x, y, &v, true) {
                    Some(m) => Err(fault(m)),
                    None => Ok([v[0], v[1], v[2], v[3], v[4], v[5]]),
                },
            },
        }
    };
    let result =
        pipeline::run_with_expert(cfg, &model, &req.model.menagerie_ref, &dir, &mut learner, &mut |e| {
            let pipeline::Event::Stage(stage) = e else { return };
            let name = stage.verb();
            if !name.is_empty() && stage_err.is_ok() {
                stage_err = write!(out, " {name}").and_then(|_| out.flush());
            }
        });
    stage_err?;
    let output = match result {
        Ok(o) => o,
        Err(e) => match e.downcast_ref::<LearnerFault>() {
            Some(LearnerFault(m)) => {
                write!(out, "...")?;
                return fail(out, m, &h.printed);
            }
            // The tool's own error goes to stderr on a line of its own, not after " train".
            None => {
                writeln!(out)?;
                return Err(e);
            }
        },
    };
    writeln!(out, "... ok ({:.1} s)", t.elapsed().as_secs_f64())?;
    let r = &output.metrics.rates;
    let n = cfg.eval_episodes;
    let count = |rate: f64| (rate * n as f64).round() as usize;
    writeln!(
        out,
        "  clone {:.3} ({} of {n})   no-op {:.3}   random {:.3}   (metrics: {})",
        r.clone,
        count(r.clone),
        r.noop,
        r.random,
        ctx.show(&dir.join("metrics.json"))
    )?;
    writeln!(out)?;
    let margin = r.clone - r.noop.max(r.random);
    if r.clone >= CLONE_MIN && margin >= FAR_ABOVE {
        wrapped(
            out,
            "",
            &format!(
                "The loop closes: a clone trained only on demonstrations from your expert reached {} of {n} held-out placements ({:.3}, at least {CLONE_MIN} needed), {margin:.3} above the better baseline (at least {FAR_ABOVE}). Your one line of geometry is what every demonstration, every gradient step and every deployed reach rested on.",
                count(r.clone),
                r.clone
            ),
        )?;
        writeln!(out)?;
        writeln!(out, "{name} passed.")?;
        Ok((Outcome::Pass, PASSED.into()))
    } else {
        wrapped(
            out,
            "",
            &format!(
                "The loop does not close: the clone reached {} of {n} held-out placements ({:.3}; the loop closes at {CLONE_MIN} or more, at least {FAR_ABOVE} above the better baseline, here {margin:.3}). Your expert matches the reference at every checked box, so look at the run's settings (for instance far too few --epochs) or run `course-check run` with the same flags.",
                count(r.clone),
                r.clone
            ),
        )?;
        Ok((Outcome::NotYet, "the loop does not close".into()))
    }
}

/// How step 2 judges the replies at a set of boxes.
type Judge = fn(&[(f64, f64)], &[Reply]) -> std::result::Result<(), Mistake>;

/// A learner's panic message with its paths as the learner knows them.
fn tidy_mistake(m: Mistake, ctx: &Context, path: &Path) -> Mistake {
    match m {
        Mistake::Panics { x, y, message } => Mistake::Panics { x, y, message: tidy(&message, ctx, path) },
        other => other,
    }
}

/// Whether the file holds nothing but whitespace (rustc would compile it, to a module with no
/// expert_target, and blame the signature).
/// Holds `build/<name>.lock` exclusively until dropped, or says who holds it.
fn lock_exercise(ctx: &Context, name: &str) -> Result<std::fs::File> {
    // Beside the exercise's build folder, which is what it guards.
    let build = build_dir(ctx, name);
    let dir = build.parent().unwrap_or(&ctx.workspace);
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let path = dir.join(format!("{name}.lock"));
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(&path)
        .with_context(|| format!("cannot open {}", ctx.show(&path)))?;
    match file.try_lock() {
        Ok(()) => Ok(file),
        Err(std::fs::TryLockError::WouldBlock) => bail!(
            "another check of {name} is running in this course ({} is locked); let it finish, then try again",
            ctx.show(&path)
        ),
        Err(std::fs::TryLockError::Error(e)) => {
            Err(e).with_context(|| format!("cannot lock {}", ctx.show(&path)))
        }
    }
}

/// Where the harness around the learner's file is compiled.
pub fn build_dir(ctx: &Context, name: &str) -> PathBuf {
    ctx.workspace.join("build").join(name)
}

/// Where step 3's run of the loop writes (dataset, policy, metrics.json).
pub fn run_dir(ctx: &Context, name: &str) -> PathBuf {
    ctx.workspace.join("run").join(name)
}

/// Absolute paths in messages, shown as the learner knows them.
fn tidy(text: &str, ctx: &Context, learner: &Path) -> String {
    let mut t = text.to_string();
    if let Ok(abs) = learner.canonicalize() {
        t = t.replace(&abs.to_string_lossy().into_owned(), &ctx.show(learner));
    }
    t
}

/// rustc's error blocks only (warnings dropped), paths tidied, at most 40 lines.
fn tidy_compiler_output(stderr: &str, ctx: &Context, learner: &Path, build_dir: &Path) -> String {
    let blocks: Vec<&str> = stderr.split("\n\n").filter(|b| b.trim_start().starts_with("error")).collect();
    let text = if blocks.is_empty() { stderr.to_string() } else { blocks.join("\n\n") };
    let text = tidy(&text, ctx, learner)
        .replace(&build_dir.join("harness.rs").to_string_lossy().into_owned(), "<checker>/harness.rs");
    let lines: Vec<&str> = text.lines().collect();
    if lines.len() > 40 {
        format!("{}\n... ({} more lines)", lines[..40].join("\n"), lines.len() - 40)
    } else {
        text
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A context over an empty course folder.
    fn scratch(root: &Path) -> Context {
        Context {
            root: root.to_path_buf(),
            chapter_id: "chX".into(),
            exercises: root.join("ex"),
            solutions: root.join("sol"),
            workspace: root.join("out/exercises/chX"),
            runs: super::super::runs::RunCache::new(root),
            settings: crate::config::RunConfig::default(),
            menagerie_ref: crate::fetch::DEFAULT_REF.to_string(),
        }
    }

    /// Two checks of one exercise never share its build folder at once (a stub once passed on
    /// the build of a solution checked in another terminal).
    #[test]
    fn one_check_of_an_exercise_at_a_time() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let ctx = scratch(&root);
        let held = lock_exercise(&ctx, "ex3").unwrap();
        let err = lock_exercise(&ctx, "ex3").unwrap_err().to_string();
        assert!(err.contains("another check of ex3 is running") && err.contains("ex3.lock"), "{err}");
        let _other = lock_exercise(&ctx, "ex4").unwrap();
        drop(held);
        lock_exercise(&ctx, "ex3").unwrap();
    }

    /// A reset during a check (a watch in another terminal) said "pending again", and the
    /// check then recorded its pass: the list said done over the stub.
    #[test]
    fn no_reset_while_a_check_runs() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().to_path_buf();
        let ctx = scratch(&root);
        let (stub, learner) = (root.join("stub.rs"), ctx.workspace.join("mine.rs"));
        std::fs::write(&stub, "// stub\n").unwrap();
        std::fs::create_dir_all(&ctx.workspace).unwrap();
        std::fs::write(&learner, "// mine\n").unwrap();
        let held = lock_exercise(&ctx, "ex3").unwrap();
        let mut out = Vec::new();
        let err = reset(&ctx, "ex3", &stub, &learner, None, "cmd", &mut out).unwrap_err().to_string();
        assert!(err.contains("another check of ex3 is running"), "{err}");
        assert_eq!(std::fs::read_to_string(&learner).unwrap(), "// mine\n");
        drop(held);
        reset(&ctx, "ex3", &stub, &learner, None, "cmd", &mut out).unwrap();
        assert_eq!(std::fs::read_to_string(&learner).unwrap(), "// stub\n");
    }
}
