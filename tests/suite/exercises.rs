//! The learner's exercises through the real binary, each in a throw-away course root
//! (COURSE_CHECK_ROOT) holding a copy of the chapter (chapter.toml, exercises, solutions), so
//! the real learner state and files are never touched. Runs of the loop use small settings.

use std::io::BufRead;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc::{Receiver, channel};
use std::time::Duration;

use tempfile::TempDir;

const CHAPTER: &str = "chapters/ch5.8_real_loop";
/// The learner's workspace of the chapter: working copies, state, backups, builds.
const WORKSPACE: &str = "out/exercises/ch5.8";
/// Enough to train a clone that reaches (a few seconds per run), not the chapter's settings.
const SMALL: [&str; 4] = ["--epochs", "40", "--eval-episodes", "10"];
/// The pan line of the reference solution; the planted mistakes replace it.
const PAN_LINE: &str = "let pan = -box_y.atan2(box_x) / PAN_GAIN;";

fn manifest() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn mirror() -> String {
    std::env::var("COURSE_CHECK_MIRROR")
        .unwrap_or_else(|_| manifest().join("../shared/menagerie").to_string_lossy().into_owned())
}

/// A course root with the chapter's chapter.toml, exercises and solutions, and nothing else.
fn project() -> TempDir {
    let root = tempfile::tempdir().unwrap();
    std::fs::copy(manifest().join("course.toml"), root.path().join("course.toml")).unwrap();
    std::fs::create_dir_all(root.path().join(CHAPTER)).unwrap();
    // The chapter's regions.sources folder: a course without it is refused as broken.
    std::fs::create_dir_all(root.path().join("src")).unwrap();
    std::fs::copy(
        manifest().join(CHAPTER).join("chapter.toml"),
        root.path().join(CHAPTER).join("chapter.toml"),
    )
    .unwrap();
    for sub in ["exercises", "solutions"] {
        let from = manifest().join(CHAPTER).join(sub);
        let to = root.path().join(CHAPTER).join(sub);
        std::fs::create_dir_all(&to).unwrap();
        for entry in std::fs::read_dir(&from).unwrap() {
            let entry = entry.unwrap();
            if entry.file_type().unwrap().is_file() {
                std::fs::copy(entry.path(), to.join(entry.file_name())).unwrap();
            }
        }
    }
    root
}

struct Run {
    code: i32,
    stdout: String,
    stderr: String,
}

fn course_check(root: &Path, args: &[&str]) -> Run {
    // From inside the course the variable names, as a learner works (from elsewhere in
    // another course, the checker adds a note saying which course it works on).
    let Output { status, stdout, stderr } = Command::new(env!("CARGO_BIN_EXE_course-check"))
        .args(args)
        .env("COURSE_CHECK_ROOT", root)
        .current_dir(root)
        .env("COURSE_CHECK_MIRROR", mirror())
        .output()
        .unwrap();
    let run = Run {
        code: status.code().expect("course-check was killed"),
        stdout: String::from_utf8(stdout).unwrap(),
        stderr: String::from_utf8(stderr).unwrap(),
    };
    // Never a stack trace, whatever the learner wrote.
    assert!(!run.stderr.contains("panicked") && !run.stdout.contains("RUST_BACKTRACE"), "{}", run.stderr);
    run
}

fn with(args: &[&str], extra: &[&str]) -> Vec<String> {
    args.iter().chain(extra).map(|s| s.to_string()).collect()
}

fn run_args(root: &Path, args: &[String]) -> Run {
    course_check(root, &args.iter().map(String::as_str).collect::<Vec<_>>())
}

fn metrics(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

/// The path after `label` on the first line that has it, resolved against the root.
fn path_after(root: &Path, stdout: &str, label: &str) -> PathBuf {
    let line =
        stdout.lines().find(|l| l.contains(label)).unwrap_or_else(|| panic!("no {label:?} in\n{stdout}"));
    let rest = line.split(label).nth(1).unwrap().trim().trim_end_matches(':');
    root.join(rest.split_whitespace().next().unwrap())
}

/// The first number after `name` on the line that starts with it.
fn number_after(stdout: &str, start: &str) -> String {
    let line =
        stdout.lines().find(|l| l.starts_with(start)).unwrap_or_else(|| panic!("no {start:?} in\n{stdout}"));
    line[start.len()..].split_whitespace().next().unwrap().to_string()
}

fn rate(m: &serde_json::Value, key: &str) -> String {
    format!("{:.3}", m[format!("{key}_success_rate")].as_f64().unwrap())
}

// ---- ex3 -------------------------------------------------------------------------------

#[test]
fn ex3_on_the_stub_says_not_yet_implemented() {
    let root = project();
    let stub = root.path().join(CHAPTER).join("exercises/ex3_expert.rs");
    let before = std::fs::read_to_string(&stub).unwrap();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    assert!(!learner.exists());
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    // The first run makes the learner's copy from the chapter's stub, and says where.
    assert_eq!(path_after(root.path(), &r.stdout, "Created your copy of the exercise at "), learner);
    assert_eq!(std::fs::read_to_string(&learner).unwrap(), before);
    assert!(r.stdout.contains(&format!("Your file: {WORKSPACE}/ex3_expert.rs")), "{}", r.stdout);
    assert!(
        r.stdout.contains("ex3 step 1/3: compiling your file on its own (rustc --edition 2021 -O)... ok")
    );
    assert!(r.stdout.contains("against the reference... not yet implemented"), "{}", r.stdout);
    assert!(r.stdout.contains("Your expert still hits the todo!()"), "{}", r.stdout);
    assert!(!r.stdout.contains("step 3/3"), "no loop runs for an unfinished expert");
    assert_eq!(std::fs::read_to_string(&stub).unwrap(), before, "the chapter's stub is never written");
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex3"]["last_result"], "not yet implemented");

    // The learner's edits are kept: a second run checks the copy as it is, and makes nothing.
    std::fs::write(&learner, before.replace("todo!(", "let _ = (box_x, box_y); unimplemented!(")).unwrap();
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 1);
    assert!(!r.stdout.contains("Created your copy"), "{}", r.stdout);
    assert!(r.stdout.contains("against the reference... panics"), "{}", r.stdout);
}

#[test]
fn ex3_reference_solution_passes_end_to_end() {
    let root = project();
    let r = run_args(root.path(), &with(&["ex3", "--solution"], &SMALL));
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(
        r.stdout.contains(
            "checking your expert at 25 grid and 25 random box positions against the reference... ok"
        ),
        "{}",
        r.stdout
    );
    assert!(
        r.stdout.contains("ex3 step 3/3: closing the loop with your expert (seed 0: 64 demos, 40 epochs")
    );
    assert!(
        r.stdout.contains("The loop closes") && r.stdout.trim_end().ends_with("ex3 passed."),
        "{}",
        r.stdout
    );
    let m = metrics(&root.path().join(WORKSPACE).join("run/ex3/metrics.json"));
    assert_eq!(m["config"]["epochs"], 40);
    assert_eq!(number_after(&r.stdout, "  clone "), rate(&m, "clone"));
    assert!(m["clone_success_rate"].as_f64().unwrap() >= 0.9);
}

#[test]
fn ex3_planted_mistakes_each_fail_with_their_own_message() {
    let root = project();
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    assert!(solution.contains(PAN_LINE));
    let mistakes: &[(&str, &str, &[&str])] = &[
        ("sign flip", "let pan = box_y.atan2(box_x) / PAN_GAIN;", &["mirrored reach", "the wrong sign"]),
        (
            "constant pan",
            "let pan = 0.25;",
            &["constant pan (every demo drives to one spot)", "= 0.25 for every box"],
        ),
        (
            "gain 1.0",
            "let pan = -box_y.atan2(box_x);",
            &["wrong gain (1.0000 instead of 0.87)", "division by PAN_GAIN is missing"],
        ),
        (
            "multiplied gain",
            "let pan = -box_y.atan2(box_x) * PAN_GAIN;",
            &["wrong gain (1.1494 instead of 0.87)", "multiplied"],
        ),
        ("swapped atan2", "let pan = -box_x.atan2(box_y) / PAN_GAIN;", &["swapped box_x and box_y"]),
        (
            "a panic",
            "assert!(box_x > 0.28, \"box at x = {box_x} is out of reach\"); let pan = -box_y.atan2(box_x) / PAN_GAIN;",
            &["... panics", "box at x = 0.26 is out of reach", "ex3_expert.rs:"],
        ),
        (
            "a compile error",
            "let pan = -atan2(box_y, box_x) / PAN_GAIN;",
            &["... does not compile", "rustc says:", "cannot find function `atan2`"],
        ),
        (
            "NaN",
            "let pan = (box_y - box_y) / (box_x - box_x);",
            &["NaN or infinite (NaN)", "shoulder_pan target is NaN"],
        ),
        (
            "wrong length",
            "let pan = -box_y.atan2(box_x) / PAN_GAIN; return vec![pan];",
            &["wrong length (1 values, not 6)"],
        ),
        (
            "wrong constant joint",
            "let pan = -box_y.atan2(box_x) / PAN_GAIN; return vec![pan, 0.2, 0.0, 0.7, 0.0, 0.3];",
            &["wrong constant joint: elbow_flex", "elbow_flex must be 0.3 at every box"],
        ),
        (
            "single precision",
            "let pan = (-(box_y as f32).atan2(box_x as f32) / PAN_GAIN as f32) as f64;",
            &["computed in single precision (f32), not f64", "drop any `as f32`"],
        ),
        (
            "process exit",
            "if box_y > 0.1 { std::process::exit(3) } let pan = -box_y.atan2(box_x) / PAN_GAIN;",
            &["stopped answering", "exited with code 3"],
        ),
    ];
    let renamed = solution.replace("pub fn expert_target", "pub fn expert");
    let mut cases: Vec<(String, String, Vec<&str>)> = mistakes
        .iter()
        .map(|(name, line, expect)| (name.to_string(), solution.replace(PAN_LINE, line), expect.to_vec()))
        .collect();
    cases.push(("renamed function".into(), renamed, vec!["does not compile", "keep the function's name"]));
    let dir = tempfile::tempdir().unwrap();
    let mut headlines = std::collections::BTreeSet::new();
    for (i, (name, text, expect)) in cases.iter().enumerate() {
        let file = dir.path().join(format!("mistake{i}_ex3_expert.rs"));
        std::fs::write(&file, text).unwrap();
        let r = course_check(root.path(), &["ex3", "--file", file.to_str().unwrap()]);
        assert_eq!(r.code, 1, "{name}: {}{}", r.stdout, r.stderr);
        // Messages are wrapped to the terminal: compare with the line breaks flattened.
        let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
        for e in expect {
            assert!(flat.contains(e), "{name}: expected {e:?} in\n{}", r.stdout);
        }
        assert!(!r.stdout.contains("step 3/3"), "{name}: the loop must not run");
        assert!(r.stdout.contains("Stuck? course-check ex3 --hint"), "{name}");
        let headline = r.stdout.lines().find(|l| l.starts_with("ex3 step") && !l.ends_with(" ok")).unwrap();
        headlines.insert(headline.rsplit("...").next().unwrap().trim().to_string());
    }
    // Only the two compile errors share their headline.
    assert_eq!(headlines.len(), cases.len() - 1, "{headlines:?}");
    let state = root.path().join(WORKSPACE).join("state.json");
    assert!(!state.exists(), "--file checks do not count as the learner's attempts");
    assert!(!root.path().join(WORKSPACE).join("ex3_expert.rs").exists(), "--file makes no copy");
}

/// `ex3 --file` on the reference solution with its pan line replaced by `line`.
fn ex3_with_pan_line(line: &str) -> Run {
    let root = project();
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let changed = solution.replace(PAN_LINE, line);
    assert_ne!(changed, solution);
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("changed_ex3_expert.rs");
    std::fs::write(&file, changed).unwrap();
    // `course_check` asserts the checker exited (not killed by a signal) and printed no panic.
    course_check(root.path(), &["ex3", "--file", file.to_str().unwrap()])
}

/// A learner's process gets a CPU budget (RLIMIT_CPU): an expert that leaves a thread
/// spinning behind every call answers each in time, and once stalled a check for minutes.
/// The expert here reads its own limit and reports it through a panic.
#[cfg(target_os = "linux")]
#[test]
fn ex3_experts_run_with_a_cpu_budget() {
    let r = ex3_with_pan_line(
        r#"let limits = std::fs::read_to_string("/proc/self/limits").unwrap(); let cpu = limits.lines().find(|l| l.starts_with("Max cpu time")).unwrap().split_whitespace().collect::<Vec<_>>().join(" "); panic!("limit: {cpu}"); let pan = -box_y.atan2(box_x) / PAN_GAIN;"#,
    );
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("limit: Max cpu time 20 25 seconds"), "{}", r.stdout);
}

/// A file whose compile never ends: before, the check (and a watch with it) hung for good
/// in rustc. Here rustc waits on a FIFO nobody writes (a constant evaluated without end, with
/// `long_running_const_eval` allowed, is the same but spins a core).
#[cfg(unix)]
#[test]
fn ex3_a_compile_that_never_ends_is_stopped() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("never");
    let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let started = std::time::Instant::now();
    let r = ex3_with_pan_line(&format!(
        "let _ = include_str!({:?}); let pan = -box_y.atan2(box_x) / PAN_GAIN;",
        fifo.to_str().unwrap()
    ));
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("does not finish compiling"), "{}", r.stdout);
    assert!(flat.contains("rustc was still compiling your file after 60 s, and was stopped"), "{}", r.stdout);
    assert!(started.elapsed() >= std::time::Duration::from_secs(60));
}

/// The learner's copy taking the reference solution in: a scan of the text for `#[path = "`
/// was got round with a raw string, and the exercise was listed done. rustc's list of the
/// files it read names the solution.
#[test]
fn ex3_a_file_taking_in_the_solution_is_not_done() {
    let root = project();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    let solution = root.path().join(CHAPTER).join("solutions/ex3_expert.rs");
    std::fs::write(
        &learner,
        format!("#[path = r\"{}\"]\nmod sol;\npub use sol::expert_target;\n", solution.display()),
    )
    .unwrap();
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("takes another file into its compile"), "{}", r.stdout);
    assert!(flat.contains(&format!("({CHAPTER}/solutions/ex3_expert.rs)")), "{}", r.stdout);
    let list = course_check(root.path(), &["exercises", "ch5.8"]);
    assert!(!list.stdout.contains("Every exercise"), "{}", list.stdout);
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex3"]["passed"], false);
}

/// The learner's copy as a link to the reference solution (symbolic or hard) passed and was
/// listed done: rustc reads the link's name, which is the learner's.
#[cfg(unix)]
#[test]
fn ex3_a_copy_linked_to_the_solution_is_refused() {
    let root = project();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    let solution = root.path().join(CHAPTER).join("solutions/ex3_expert.rs");
    let links: [fn(&Path, &Path) -> std::io::Result<()>; 2] =
        [|a, b| std::os::unix::fs::symlink(a, b), |a, b| std::fs::hard_link(a, b)];
    for link in links {
        std::fs::remove_file(&learner).unwrap();
        link(&solution, &learner).unwrap();
        let r = course_check(root.path(), &["ex3"]);
        assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
        assert_eq!(r.stdout, "", "{}", r.stdout);
        let expected = format!(
            "error: {WORKSPACE}/ex3_expert.rs is the chapter's reference solution {CHAPTER}/solutions/ex3_expert.rs, not a file of your own; `course-check ex3 --solution` checks that one\n"
        );
        assert_eq!(r.stderr, expected);
        let state = root.path().join(WORKSPACE).join("state.json");
        assert!(!state.exists() || metrics(&state)["exercises"]["ex3"]["passed"] == false);
    }
    let list = course_check(root.path(), &["exercises", "ch5.8"]);
    assert!(!list.stdout.contains("Every exercise"), "{}", list.stdout);
}

/// `--root` after an exercise's short form: clap left it among the alias's words, and the
/// command said "no course.toml ... pass --root DIR" with --root given.
#[test]
fn an_alias_takes_root_after_its_name() {
    let root = project();
    let elsewhere = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_course-check"))
        .current_dir(elsewhere.path())
        .env_remove("COURSE_CHECK_ROOT")
        .args(["ex3", "--root", root.path().to_str().unwrap(), "--hint"])
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(0), "{stdout}{stderr}");
    assert!(stdout.starts_with("ex3 · Write the scripted expert"), "{stdout}");
}

/// A FIFO in the learner's file's place blocked the check for good in its read.
#[cfg(unix)]
#[test]
fn ex3_a_fifo_for_the_learners_file_is_one_line() {
    let root = project();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    std::fs::remove_file(&learner).unwrap();
    let c = std::ffi::CString::new(learner.to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert_eq!(
        r.stderr.trim_end(),
        format!("error: cannot read {WORKSPACE}/ex3_expert.rs: not a regular file")
    );
    let r = course_check(root.path(), &["ex3", "--file", learner.to_str().unwrap()]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("not a regular file; name the .rs file to check"), "{}", r.stderr);
    // --reset read it to keep a backup, and hung on it for good.
    let r = course_check(root.path(), &["ex3", "--reset"]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert_eq!(
        r.stderr.trim_end(),
        format!("error: cannot read {WORKSPACE}/ex3_expert.rs: not a regular file")
    );
}

/// An expert whose process closes its end of the pipe the checker writes to: before, main()'s
/// default SIGPIPE killed the checker itself on its next question (exit 141, no message).
#[cfg(unix)]
#[test]
fn ex3_an_expert_closing_its_input_stops_the_check_not_the_checker() {
    let r = ex3_with_pan_line(
        "{ use std::os::fd::FromRawFd; drop(unsafe { std::fs::File::from_raw_fd(0) }); } let pan = -box_y.atan2(box_x) / PAN_GAIN;",
    );
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("stopped answering"), "{}", r.stdout);
}

#[test]
fn ex3_hint_and_reset_keep_a_backup() {
    let root = project();
    let r = course_check(root.path(), &["ex3", "--hint"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("Hint:") && r.stdout.contains("atan2 takes y first"), "{}", r.stdout);
    assert!(r.stdout.contains(&format!("Your file: {WORKSPACE}/ex3_expert.rs")), "{}", r.stdout);

    let chapter_stub = root.path().join(CHAPTER).join("exercises/ex3_expert.rs");
    let stub = std::fs::read_to_string(&chapter_stub).unwrap();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    // Without a copy yet, reset makes one and has nothing to back up.
    let r = course_check(root.path(), &["ex3", "--reset"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.starts_with("Restored the stub"), "{}", r.stdout);
    assert_eq!(std::fs::read_to_string(&learner).unwrap(), stub);

    let work = stub.replace("todo!(", "let _ = (box_x, box_y); unimplemented!(");
    std::fs::write(&learner, &work).unwrap();
    let r = course_check(root.path(), &["ex3", "--reset"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    let backup = path_after(root.path(), &r.stdout, "Kept your file as ");
    assert!(backup.starts_with(root.path().join(WORKSPACE).join("backup")), "{}", backup.display());
    assert!(backup.file_name().unwrap().to_str().unwrap().starts_with("ex3_expert.rs."));
    assert_eq!(std::fs::read_to_string(&backup).unwrap(), work);
    assert_eq!(std::fs::read_to_string(&learner).unwrap(), stub);
    assert!(
        r.stdout.contains(&format!("Restored the stub ({CHAPTER}/exercises/ex3_expert.rs)")),
        "{}",
        r.stdout
    );
    let r = course_check(root.path(), &["ex3", "--reset"]);
    assert!(r.stdout.contains("already the untouched stub"), "{}", r.stdout);
    assert_eq!(std::fs::read_dir(backup.parent().unwrap()).unwrap().count(), 1);
    assert_eq!(std::fs::read_to_string(&chapter_stub).unwrap(), stub, "the chapter's stub is never written");
}

#[test]
fn ex3_usage_errors_exit_2() {
    let root = project();
    let r = course_check(root.path(), &["ex3", "--file", "/no/such/file.rs"]);
    assert_eq!(r.code, 2);
    assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
    let r = course_check(root.path(), &["ex3", "--solution", "--file", "x.rs"]);
    assert_eq!(r.code, 2);
}

/// `course-check ex3 --watch`, killed if the test fails before it exits.
struct Watch {
    child: Child,
    lines: Receiver<String>,
    seen: Vec<String>,
}

impl Watch {
    fn start(root: &Path) -> Watch {
        let mut child = Command::new(env!("CARGO_BIN_EXE_course-check"))
            .args(["ex3", "--watch"])
            .env("COURSE_CHECK_ROOT", root)
            .current_dir(root)
            .env("COURSE_CHECK_MIRROR", mirror())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, lines) = channel();
        for stream in [
            Box::new(child.stdout.take().unwrap()) as Box<dyn std::io::Read + Send>,
            Box::new(child.stderr.take().unwrap()),
        ] {
            let tx = tx.clone();
            std::thread::spawn(move || {
                for line in std::io::BufReader::new(stream).lines() {
                    let Ok(line) = line else { break };
                    if tx.send(line).is_err() {
                        break;
                    }
                }
            });
        }
        Watch { child, lines, seen: Vec::new() }
    }

    /// Every line up to and including the next one that contains `needle`. The limit only
    /// keeps a hung watch from hanging the suite; nothing here measures time.
    fn until(&mut self, needle: &str) -> String {
        let mut got = Vec::new();
        loop {
            match self.lines.recv_timeout(Duration::from_secs(900)) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    let done = line.contains(needle);
                    got.push(line);
                    if done {
                        return got.join("\n");
                    }
                }
                Err(e) => panic!("no {needle:?} ({e}) in\n{}", self.seen.join("\n")),
            }
        }
    }
}

impl Drop for Watch {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

#[test]
fn ex3_watch_checks_again_on_every_save_and_exits_0_when_it_passes() {
    let root = project();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let mut watch = Watch::start(root.path());
    let first = watch.until("Watching ");
    assert!(first.contains("Created your copy of the exercise at"), "{first}");
    assert!(first.contains("against the reference... not yet implemented"), "{first}");
    assert!(
        first.contains(&format!("Watching {WORKSPACE}/ex3_expert.rs: save it to check again")),
        "{first}"
    );

    // A compile error is reported, and the watch goes on.
    std::fs::write(&learner, solution.replace(PAN_LINE, "let pan = -atan2(box_y, box_x) / PAN_GAIN;"))
        .unwrap();
    let second = watch.until("Watching ");
    assert!(second.contains("ex3_expert.rs changed; checking it again"), "{second}");
    assert!(
        second.contains("... does not compile") && second.contains("cannot find function `atan2`"),
        "{second}"
    );
    assert!(second.contains("and save it: the watch checks it again."), "{second}");

    // A mistake that compiles: its own message, and the watch still goes on.
    std::fs::write(&learner, solution.replace(PAN_LINE, "let pan = box_y.atan2(box_x) / PAN_GAIN;")).unwrap();
    let third = watch.until("Watching ");
    assert!(third.contains("mirrored reach"), "{third}");

    std::fs::write(&learner, &solution).unwrap();
    let last = watch.until("the watch ends");
    assert!(last.contains("The loop closes") && last.contains("ex3 passed."), "{last}");
    let status = watch.child.wait().unwrap();
    assert_eq!(status.code(), Some(0), "{}", watch.seen.join("\n"));
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex3"]["passed"], true);
    assert!(state["exercises"]["ex3"]["attempts"].as_u64().unwrap() >= 4, "{state}");
}

#[test]
fn ex3_watch_does_not_go_with_reset_or_solution() {
    let root = project();
    for other in ["--reset", "--solution"] {
        let r = course_check(root.path(), &["ex3", "--watch", other]);
        assert_eq!(r.code, 2, "{}", r.stderr);
    }
}

/// A file holding the reference's 25 pans at the grid, bilinear in between, no atan2: it
/// passed step 2 and the exercise, until step 2 also drew boxes no file can know.
fn lookup_table_file() -> String {
    use course_check::exercises::expert_check::{GRID, grid};
    let points = grid();
    let row = |i: usize| -> String {
        let pans: Vec<String> = (0..GRID)
            .map(|j| {
                format!(
                    "{:?}",
                    course_check::expert::target(points[i * GRID + j].0, points[i * GRID + j].1)[0]
                )
            })
            .collect();
        format!("[{}]", pans.join(", "))
    };
    let xs: Vec<String> = (0..GRID).map(|i| format!("{:?}", points[i * GRID].0)).collect();
    let ys: Vec<String> = (0..GRID).map(|j| format!("{:?}", points[j].1)).collect();
    let pans: Vec<String> = (0..GRID).map(row).collect();
    format!(
        r#"pub const REACH_POSE: [f64; 5] = [0.2, 0.3, 0.7, 0.0, 0.3];
const XS: [f64; {GRID}] = [{xs}];
const YS: [f64; {GRID}] = [{ys}];
const PAN: [[f64; {GRID}]; {GRID}] = [{pans}];

fn cell(v: f64, axis: &[f64; {GRID}]) -> (usize, f64) {{
    let mut i = 0;
    while i + 2 < axis.len() && v > axis[i + 1] {{
        i += 1;
    }}
    (i, (v - axis[i]) / (axis[i + 1] - axis[i]))
}}

pub fn expert_target(box_x: f64, box_y: f64) -> Vec<f64> {{
    for i in 0..XS.len() {{
        for j in 0..YS.len() {{
            if XS[i] == box_x && YS[j] == box_y {{
                let mut v = vec![PAN[i][j]];
                v.extend_from_slice(&REACH_POSE);
                return v;
            }}
        }}
    }}
    let ((i, u), (j, w)) = (cell(box_x, &XS), cell(box_y, &YS));
    let pan = (1.0 - u) * ((1.0 - w) * PAN[i][j] + w * PAN[i][j + 1])
        + u * ((1.0 - w) * PAN[i + 1][j] + w * PAN[i + 1][j + 1]);
    let mut v = vec![pan];
    v.extend_from_slice(&REACH_POSE);
    v
}}
"#,
        xs = xs.join(", "),
        ys = ys.join(", "),
        pans = pans.join(", ")
    )
}

#[test]
fn ex3_a_lookup_table_of_the_grid_fails_at_random_boxes_naming_one() {
    let root = project();
    let file = root.path().join("table_ex3_expert.rs");
    std::fs::write(&file, lookup_table_file()).unwrap();
    let r = course_check(root.path(), &["ex3", "--file", file.to_str().unwrap()]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        flat.contains("against the reference... right at the grid only (a lookup table?)"),
        "{}",
        r.stdout
    );
    assert!(flat.contains("matches the reference at the grid's 25 boxes"), "{}", r.stdout);
    assert!(flat.contains("one of the boxes drawn at random for this check"), "{}", r.stdout);
    // The box is given in full, so the learner can try it.
    let call = flat.split("call expert_target(").nth(1).unwrap_or_else(|| panic!("{}", r.stdout));
    let args: Vec<f64> = call.split(')').next().unwrap().split(", ").map(|a| a.parse().unwrap()).collect();
    assert_eq!(args.len(), 2, "{call}");
    assert!(!r.stdout.contains("step 3/3"), "the loop must not run");
}

/// Every box the loop records at is checked too: a file right at every box step 2 can ask
/// about, and wrong where the box is an f32 (as every recorded one is), fails in step 3.
#[test]
fn ex3_an_expert_wrong_only_at_recorded_boxes_fails_in_step_3() {
    let root = project();
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let file = root.path().join("sly_ex3_expert.rs");
    let sly = "let pan = -box_y.atan2(box_x) / PAN_GAIN; let pan = if box_x as f32 as f64 == box_x { pan + 0.01 } else { pan };";
    std::fs::write(&file, solution.replace(PAN_LINE, sly)).unwrap();
    let r = run_args(root.path(), &with(&["ex3", "--file", file.to_str().unwrap()], &SMALL));
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("random box positions against the reference... ok"), "{}", r.stdout);
    assert!(flat.contains("right at the grid only (a lookup table?)"), "{}", r.stdout);
    assert!(flat.contains("a box the loop recorded a demonstration at"), "{}", r.stdout);
    assert!(flat.contains("call expert_target("), "{}", r.stdout);
    assert!(!r.stdout.contains("The loop closes"), "{}", r.stdout);
}

/// A debug `print!` with no newline once glued the reply to the learner's text: a right
/// expert was reported as "does not answer (an endless loop?)" after a 10 s wait.
#[test]
fn ex3_an_expert_that_prints_is_still_heard_and_told_it_printed() {
    let root = project();
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let file = root.path().join("chatty_ex3_expert.rs");
    let chatty = format!("print!(\"pan for {{box_x}},{{box_y}}: \"); {PAN_LINE}");
    std::fs::write(&file, solution.replace(PAN_LINE, &chatty)).unwrap();
    let r = run_args(root.path(), &with(&["ex3", "--file", file.to_str().unwrap()], &SMALL));
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("random box positions against the reference... ok"), "{}", r.stdout);
    assert!(
        flat.contains("Your expert printed 50 lines (the first: \"pan for 0.26,-0.14: \")"),
        "{}",
        r.stdout
    );
    // Passed, and told that a --file check is not the learner's progress.
    assert!(
        r.stdout.contains("\nex3 passed.\n")
            && flat.ends_with("your progress records only checks of your copy."),
        "{}",
        r.stdout
    );
    assert!(!r.stdout.contains("does not answer"), "{}", r.stdout);

    // A mistake in a printing expert: its own diagnosis, and the same plain note.
    std::fs::write(&file, solution.replace(PAN_LINE, &chatty.replace("-box_y", "box_y"))).unwrap();
    let r = course_check(root.path(), &["ex3", "--file", file.to_str().unwrap()]);
    assert_eq!(r.code, 1);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        flat.contains("... mirrored reach") && flat.contains("Your expert printed 25 lines"),
        "{}",
        r.stdout
    );
}

#[test]
fn ex3_an_empty_file_is_called_empty_with_the_way_back_to_the_stub() {
    let root = project();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    std::fs::write(&learner, "\n  \n").unwrap();
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("(rustc --edition 2021 -O)... your file is empty"), "{}", r.stdout);
    assert!(flat.contains("run `course-check ex3 --reset`"), "{}", r.stdout);
    assert!(!flat.contains("keep the function's name"), "{}", r.stdout);
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex3"]["last_result"], "your file is empty");

    // A file of the learner's elsewhere: --reset does not write there, so copying the stub is the way.
    let other = root.path().join("empty.rs");
    std::fs::write(&other, "").unwrap();
    let r = course_check(root.path(), &["ex3", "--file", other.to_str().unwrap()]);
    assert_eq!(r.code, 1);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        flat.contains("your file is empty")
            && flat.contains(&format!("copy {CHAPTER}/exercises/ex3_expert.rs into it")),
        "{}",
        r.stdout
    );
}

/// `--reset --file src/expert.rs` once wrote the stub over a toolkit source, and
/// `--reset --file /tmp/nonexist.rs` made a file and called it "Restored".
#[test]
fn ex3_reset_file_writes_only_over_a_file_in_the_workspace() {
    let root = project();
    let toolkit = root.path().join("src/expert.rs");
    std::fs::create_dir_all(toolkit.parent().unwrap()).unwrap();
    std::fs::write(&toolkit, "pub fn target() {}\n").unwrap();
    let refused = |file: &Path, why: &str| {
        let r = course_check(root.path(), &["ex3", "--reset", "--file", file.to_str().unwrap()]);
        assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
        assert!(r.stdout.is_empty(), "{}", r.stdout);
        assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
        assert!(r.stderr.contains(why), "{}", r.stderr);
    };
    let outside = format!(
        "--reset only writes the stub over a .rs file of yours in {WORKSPACE}/; to start another file from the stub, copy {CHAPTER}/exercises/ex3_expert.rs yourself"
    );
    refused(&toolkit, &outside);
    assert_eq!(
        std::fs::read_to_string(&toolkit).unwrap(),
        "pub fn target() {}\n",
        "the refused file is untouched"
    );
    let missing = root.path().join("nonexist.rs");
    refused(&missing, &format!("--file {}: no such file", missing.display()));
    assert!(!missing.exists(), "nothing is made");
    assert!(!root.path().join(WORKSPACE).join("backup").exists(), "nothing to back up");
    // A folder given to check is named as one (before: "no such file").
    let folder = root.path().join("chapters");
    let r = course_check(root.path(), &["ex3", "--file", folder.to_str().unwrap()]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert_eq!(
        r.stderr.trim_end(),
        format!("error: --file {} is a folder; name the .rs file to check", folder.display())
    );

    // Inside the workspace: a second attempt file of the learner's is reset, with a backup;
    // the state file is not a Rust file of theirs.
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    let state = root.path().join(WORKSPACE).join("state.json");
    std::fs::write(&state, "{}").unwrap();
    refused(&state, &outside);
    assert_eq!(std::fs::read_to_string(&state).unwrap(), "{}");
    let second = root.path().join(WORKSPACE).join("try2.rs");
    std::fs::write(&second, "// my second try\n").unwrap();
    let r = course_check(root.path(), &["ex3", "--reset", "--file", second.to_str().unwrap()]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(r.stdout.contains("Kept your file as") && r.stdout.contains("Restored the stub"), "{}", r.stdout);
    let stub = std::fs::read_to_string(root.path().join(CHAPTER).join("exercises/ex3_expert.rs")).unwrap();
    assert_eq!(std::fs::read_to_string(&second).unwrap(), stub);
}

/// After a pass, `--reset` then a check left the list saying "done" next to a stub; and a
/// pass followed by an edit that breaks the file said "done" too.
#[test]
fn ex3_a_reset_or_a_broken_file_after_a_pass_is_not_listed_done() {
    use course_check::exercises::state;
    let root = project();
    let solution =
        std::fs::read_to_string(root.path().join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let learner = root.path().join(WORKSPACE).join("ex3_expert.rs");
    let state_file = root.path().join(WORKSPACE).join("state.json");
    let row = |root: &Path| {
        let r = course_check(root, &["exercises", "ch5.8"]);
        assert_eq!(r.code, 0, "{}", r.stderr);
        r.stdout.lines().find(|l| l.trim_start().starts_with("ex3 ")).unwrap().to_string()
    };
    // A pass at the chapter's settings (minutes of training), as the check records it.
    let passed = || {
        state::update(&state_file, "ex3", |s| (s.passed, s.last_result) = (true, Some("passed".into())))
            .unwrap()
    };
    assert_eq!(course_check(root.path(), &["ex3", "--reset"]).code, 0);
    std::fs::write(&learner, &solution).unwrap();
    passed();
    let ex3 = row(root.path());
    assert!(ex3.contains("  done  "), "{ex3}");

    let r = course_check(root.path(), &["ex3", "--reset"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert!(
        r.stdout.contains(&format!("ex3 is pending again in your progress ({WORKSPACE}/state.json)")),
        "{}",
        r.stdout
    );
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 1);
    assert!(r.stdout.contains("not yet implemented"), "{}", r.stdout);
    let ex3 = row(root.path());
    assert!(ex3.contains("  pending  "), "{ex3}");
    let s = metrics(&state_file);
    assert_eq!(
        (&s["exercises"]["ex3"]["passed"], &s["exercises"]["ex3"]["last_result"]),
        (&serde_json::json!(false), &serde_json::json!("not yet implemented"))
    );

    // Passed, then edited into a mistake: passed before, failing now, and next to do.
    std::fs::write(&learner, solution.replace(PAN_LINE, "let pan = box_y.atan2(box_x) / PAN_GAIN;")).unwrap();
    passed();
    assert_eq!(course_check(root.path(), &["ex3"]).code, 1);
    let r = course_check(root.path(), &["exercises", "ch5.8"]);
    assert!(row(root.path()).contains("  done earlier, now failing  "), "{}", r.stdout);
    assert!(r.stdout.contains("0 of 3 exercises done") && r.stdout.contains("Next: ex1"), "{}", r.stdout);
}

/// `--file` naming the learner's own copy was not recorded, and a check of another file
/// did not say that it does not count.
#[test]
fn ex3_file_counts_only_for_the_learners_copy_and_says_so() {
    let root = project();
    let state_file = root.path().join(WORKSPACE).join("state.json");
    let other = root.path().join("other.rs");
    std::fs::copy(root.path().join(CHAPTER).join("exercises/ex3_expert.rs"), &other).unwrap();
    let r = course_check(root.path(), &["ex3", "--file", other.to_str().unwrap()]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(flat.contains("your progress records only checks of your copy"), "{}", r.stdout);
    assert!(!state_file.exists());
    assert_eq!(course_check(root.path(), &["ex3"]).code, 1);
    let mine = root.path().join(WORKSPACE).join("ex3_expert.rs");
    let r = course_check(root.path(), &["ex3", "--file", mine.to_str().unwrap()]);
    assert_eq!(r.code, 1, "{}", r.stderr);
    assert!(!r.stdout.contains("records only checks of your copy"), "{}", r.stdout);
    assert_eq!(metrics(&state_file)["exercises"]["ex3"]["attempts"], 2);
}

/// A hand-edited progress file was set aside without a word: the list showed 0 done, as if
/// the learner's progress were gone.
#[test]
fn a_hand_edited_progress_file_is_set_aside_and_said_so() {
    let root = project();
    let state_file = root.path().join(WORKSPACE).join("state.json");
    std::fs::create_dir_all(state_file.parent().unwrap()).unwrap();
    let edited = r#"{"exercises": {"ex3": {"passed": "yes"}}}"#;
    std::fs::write(&state_file, edited).unwrap();
    let r = course_check(root.path(), &["exercises", "ch5.8"]);
    assert_eq!(r.code, 0, "{}", r.stderr);
    assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
    assert!(
        r.stderr.starts_with("warning: your progress file ")
            && r.stderr.contains("state.json is not readable (invalid type")
            && r.stderr.contains("kept it as ")
            && r.stderr.contains("state.json.unreadable-"),
        "{}",
        r.stderr
    );
    let kept: Vec<PathBuf> = std::fs::read_dir(root.path().join(WORKSPACE))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().contains("unreadable"))
        .collect();
    assert_eq!(kept.len(), 1);
    assert_eq!(std::fs::read_to_string(&kept[0]).unwrap(), edited);
    let r = course_check(root.path(), &["exercises", "ch5.8"]);
    assert!(r.stderr.is_empty(), "said once: {}", r.stderr);
}

// ---- ex1 and ex2 -----------------------------------------------------------------------

fn assert_nothing_revealed(r: &Run) {
    for word in ["Right", "Not this time", "measurements support", "Evidence", "Why", "0.000", "1.000"] {
        assert!(!r.stdout.contains(word), "{word:?} revealed in\n{}", r.stdout);
    }
}

#[test]
fn ex1_and_ex2_reveal_nothing_before_a_prediction() {
    let root = project();
    for ex in ["ex1", "ex2"] {
        let r = course_check(root.path(), &[ex]);
        assert_eq!(r.code, 1, "{}", r.stderr);
        assert!(
            r.stdout.contains("Question:") && r.stdout.contains("    A) ") && r.stdout.contains("    C) ")
        );
        assert!(r.stdout.contains(&format!("course-check {ex} --predict <A|B|C>")), "{}", r.stdout);
        assert_nothing_revealed(&r);
        let r = course_check(root.path(), &[ex, "--hint"]);
        assert_eq!(r.code, 0);
        assert!(r.stdout.contains("Hint:"));
        assert_nothing_revealed(&r);
    }
    assert!(!root.path().join("out/exercises/runs").exists(), "nothing ran");
}

#[test]
fn invalid_predictions_are_a_one_line_usage_error() {
    let root = project();
    for (ex, bad) in [("ex1", "D"), ("ex2", "AB"), ("ex1", "")] {
        let r = course_check(root.path(), &[ex, "--predict", bad]);
        assert_eq!(r.code, 2);
        assert!(r.stdout.is_empty(), "{}", r.stdout);
        assert_eq!(r.stderr.trim().lines().count(), 1, "{}", r.stderr);
        assert!(r.stderr.contains("--predict takes A, B or C"), "{}", r.stderr);
    }
    let r = course_check(root.path(), &["ex2", "--predict", "C", "--break", "obs_swap"]);
    assert_eq!(r.code, 2);
    assert!(r.stderr.contains("drop --break"), "{}", r.stderr);
    // A device this machine lacks is the learner's slip, not their first prediction: before,
    // the prediction was recorded and only then did the run fail.
    let r = course_check(root.path(), &["ex1", "--predict", "B", "--device", "cuda"]);
    assert_eq!(r.code, 2, "{}", r.stdout);
    assert!(r.stdout.is_empty(), "{}", r.stdout);
    assert_eq!(
        r.stderr.trim(),
        "error: --device cuda: libtorch finds no cuda device on this machine; train on the CPU (--device cpu)"
    );
    assert!(!root.path().join(WORKSPACE).join("state.json").exists(), "no prediction recorded");
}

#[test]
fn ex1_right_and_wrong_predictions_from_one_real_run() {
    let root = project();
    let r = run_args(root.path(), &with(&["ex1", "--predict", "B"], &SMALL));
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("ex1 step 1/2: running the loop (seed 0: 64 demos, 40 epochs, 10 held-out"));
    assert!(r.stdout.contains("The measurements support B)"), "{}", r.stdout);
    assert!(r.stdout.contains("Right: you predicted B, and the run shows B."));
    // Right, at settings smaller than the chapter's: practice, not progress, and the answer
    // is out, so the learner is told a later prediction will not count either.
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        flat.contains("Practice only: this ran with settings other than the chapter's")
            && flat.contains("This run showed the answer, so a later prediction will not count either."),
        "{}",
        r.stdout
    );
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex1"]["passed"], false, "{state}");
    let file = path_after(root.path(), &r.stdout, "Evidence, from ");
    assert!(file.starts_with(root.path().join("out/exercises/runs")), "{}", file.display());
    let m = metrics(&file);
    assert_eq!(m["config"]["epochs"], 40);
    assert_eq!(number_after(&r.stdout, "  clone_success_rate "), rate(&m, "clone"));
    assert_eq!(number_after(&r.stdout, "  noop_success_rate "), rate(&m, "noop"));
    assert_eq!(number_after(&r.stdout, "  random_success_rate "), rate(&m, "random"));

    // A wrong prediction, lower case: the same run is reused.
    let r = run_args(root.path(), &with(&["ex1", "--predict", "a"], &SMALL));
    assert_eq!(r.code, 1, "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("reusing the run in"), "{}", r.stdout);
    assert!(r.stdout.contains("Not this time: you predicted A, the run shows B."), "{}", r.stdout);
    assert!(r.stdout.contains("What A missed:"));
    assert_eq!(path_after(root.path(), &r.stdout, "Evidence, from "), file);
    assert_eq!(number_after(&r.stdout, "  clone_success_rate "), rate(&m, "clone"));

    // A cached run whose metrics do not parse is never trusted: the loop runs again.
    std::fs::write(&file, "{").unwrap();
    let r = run_args(root.path(), &with(&["ex1", "--predict", "C"], &SMALL));
    assert_eq!(r.code, 1);
    assert!(r.stdout.contains("running the loop") && !r.stdout.contains("reusing"), "{}", r.stdout);
    assert_eq!(metrics(&file), m.clone().tap_seconds(&metrics(&file)));

    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    let letters: Vec<&str> = state["exercises"]["ex1"]["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["letter"].as_str().unwrap())
        .collect();
    assert_eq!(letters, ["B", "A", "C"]);
}

#[test]
fn ex2_compares_a_clean_and_a_broken_run() {
    let root = project();
    let r = run_args(root.path(), &with(&["ex2", "--predict", "C"], &SMALL));
    assert_eq!(r.code, 0, "{}{}", r.stdout, r.stderr);
    assert!(r.stdout.contains("ex2 step 2/3 (--break obs_swap): running the loop (seed 0: 64 demos, 40 epochs, 10 held-out placements, --break obs_swap)"));
    assert!(r.stdout.contains("Right: you predicted C, and the run shows C."), "{}", r.stdout);
    let clean = metrics(&path_after(root.path(), &r.stdout, "clean run: "));
    let broken = metrics(&path_after(root.path(), &r.stdout, "--break obs_swap: "));
    assert_eq!(clean["config"]["break"], serde_json::Value::Null);
    assert_eq!(broken["config"]["break"], "obs_swap");
    let success = r.stdout.lines().find(|l| l.starts_with("  clone_success_rate")).unwrap();
    let cols: Vec<&str> = success.split_whitespace().collect();
    assert_eq!(
        (cols[1], cols[5]),
        (rate(&clean, "clone").as_str(), rate(&broken, "clone").as_str()),
        "{success}"
    );
    let bits = r.stdout.lines().find(|l| l.starts_with("  final_train_loss_bits")).unwrap();
    let cols: Vec<&str> = bits.split_whitespace().collect();
    assert_eq!(cols[1], clean["final_train_loss_bits"].as_str().unwrap());
    assert_eq!(cols[2], broken["final_train_loss_bits"].as_str().unwrap());
    assert!(bits.ends_with("(identical to the bit)"));

    let r = run_args(root.path(), &with(&["ex2", "--predict", "B"], &SMALL));
    assert_eq!(r.code, 1);
    assert_eq!(r.stdout.matches("reusing the run in").count(), 2, "{}", r.stdout);
    assert!(r.stdout.contains("Not this time: you predicted B, the run shows C."), "{}", r.stdout);

    // ex2's runs hold ex1's whole evidence (the clean run's rates): its answer is seen now,
    // and a right letter for it afterwards is not counted (before, it was, from the cache).
    let list = course_check(root.path(), &["exercises", "ch5.8"]);
    assert!(
        list.stdout.contains("ex1       predict-then-run  answer seen, not predicted"),
        "{}",
        list.stdout
    );
    let r = run_args(root.path(), &with(&["ex1", "--predict", "B"], &SMALL));
    let flat = r.stdout.split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(
        flat.contains("Not counted: the reveal of ex2 already showed every run ex1 reads, and a prediction counts only before its answer is seen"),
        "{}",
        r.stdout
    );
    let state = metrics(&root.path().join(WORKSPACE).join("state.json"));
    assert_eq!(state["exercises"]["ex1"]["passed"], false);
}

trait TapSeconds {
    fn tap_seconds(self, other: &serde_json::Value) -> serde_json::Value;
}

impl TapSeconds for serde_json::Value {
    /// The same metrics with the other run's timings, so two runs compare on what must repeat.
    fn tap_seconds(mut self, other: &serde_json::Value) -> serde_json::Value {
        self["seconds"] = other["seconds"].clone();
        self
    }
}

/// A tool error in step 3 (here a diverged training) ends the progress line first, so on a
/// terminal the error does not run on after " record train".
#[test]
fn ex3_a_tool_error_in_step_3_ends_the_progress_line() {
    let root = project();
    let r = course_check(
        root.path(),
        &["ex3", "--solution", "--lr", "1e9", "--demos", "4", "--epochs", "2", "--eval-episodes", "2"],
    );
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(r.stderr.contains("training diverged"), "{}", r.stderr);
    assert!(r.stdout.ends_with("record train\n"), "{:?}", r.stdout);
}

/// The children of process `pid` that are still alive (not zombies), from /proc.
fn live_children(pid: u32) -> Vec<u32> {
    let mut kids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        // pid (comm) state ppid ...: the comm may hold spaces, so read after its ')'.
        let Some((head, rest)) = stat.rsplit_once(") ") else { continue };
        let fields: Vec<&str> = rest.split_whitespace().collect();
        if fields.get(1) == Some(&pid.to_string().as_str()) && fields[0] != "Z" {
            kids.push(head.split_whitespace().next().unwrap().parse().unwrap());
        }
    }
    kids
}

fn alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|s| s.rsplit_once(") ").is_some_and(|(_, rest)| !rest.starts_with('Z')))
}

/// Whether `pid` is still alive 5 s on (then killed, so a failing test leaves nothing behind).
#[cfg(target_os = "linux")]
fn outlives(pid: u32) -> bool {
    let t = std::time::Instant::now();
    while alive(pid) && t.elapsed().as_secs() < 5 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let still = alive(pid);
    if still {
        unsafe { libc::kill(pid as i32, libc::SIGKILL) };
    }
    still
}

/// `ex3 --file` started on the reference solution with its pan line replaced by `pan_line`,
/// output dropped.
#[cfg(target_os = "linux")]
fn ex3_in_background(root: &Path, name: &str, pan_line: &str) -> Child {
    let solution = std::fs::read_to_string(root.join(CHAPTER).join("solutions/ex3_expert.rs")).unwrap();
    let file = root.join(format!("{name}_ex3_expert.rs"));
    std::fs::write(&file, solution.replace(PAN_LINE, pan_line)).unwrap();
    let mut command = Command::new(env!("CARGO_BIN_EXE_course-check"));
    command
        .args(["ex3", "--file", file.to_str().unwrap()])
        .env("COURSE_CHECK_ROOT", root)
        .current_dir(root)
        .stdout(Stdio::null())
        .stderr(Stdio::null());
    // As a terminal's shell starts it: a CI job run in the background inherits SIGINT ignored,
    // which the checker (rightly) keeps.
    use std::os::unix::process::CommandExt;
    // SAFETY: signal(2) is async-signal-safe and touches only the child.
    unsafe {
        command.pre_exec(|| {
            libc::signal(libc::SIGINT, libc::SIG_DFL);
            Ok(())
        });
    }
    command.spawn().unwrap()
}

/// A checker killed with SIGKILL while the learner's expert loops for ever once left that
/// expert spinning a core for good; it now dies with the checker.
#[cfg(target_os = "linux")]
#[test]
fn ex3_a_checker_killed_midway_leaves_no_expert_running() {
    let root = project();
    let spin = format!("loop {{ std::hint::spin_loop(); }} #[allow(unreachable_code)] {PAN_LINE}");
    let mut checker = ex3_in_background(root.path(), "spin", &spin);
    // rustc first, then the harness: wait for a child that is the compiled expert.
    let started = std::time::Instant::now();
    let harness = loop {
        let found = live_children(checker.id()).into_iter().find(|&k| {
            std::fs::read_link(format!("/proc/{k}/exe")).is_ok_and(|e| e.starts_with(root.path()))
        });
        if let Some(k) = found {
            break k;
        }
        assert!(started.elapsed().as_secs() < 60, "no harness started");
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    checker.kill().unwrap();
    checker.wait().unwrap();
    assert!(!outlives(harness), "the expert harness {harness} outlived its checker");
}

/// Ctrl-C (SIGINT) of a checker whose learner's code had started a process: that process lived
/// on once the learner's code ran in a process group of its own, which the terminal's Ctrl-C
/// does not reach. The checker now ends the group, then dies of the signal.
#[cfg(target_os = "linux")]
#[test]
fn ex3_ctrl_c_ends_what_the_learners_code_started() {
    let root = project();
    let pids = root.path().join("pids");
    let spawn = format!(
        "if !std::path::Path::new({p:?}).exists() {{ let c = std::process::Command::new(\"sleep\").arg(\"60\").spawn().unwrap(); std::fs::write({p:?}, c.id().to_string()).unwrap(); }} std::thread::sleep(std::time::Duration::from_millis(200)); {PAN_LINE}",
        p = pids.to_str().unwrap()
    );
    let mut checker = ex3_in_background(root.path(), "spawn", &spawn);
    let started = std::time::Instant::now();
    let sleep: u32 = loop {
        if let Some(pid) = std::fs::read_to_string(&pids).ok().and_then(|t| t.parse().ok()) {
            break pid;
        }
        assert!(started.elapsed().as_secs() < 60, "the learner's code started nothing");
        std::thread::sleep(std::time::Duration::from_millis(20));
    };
    assert!(alive(sleep));
    unsafe { libc::kill(checker.id() as i32, libc::SIGINT) };
    let status = checker.wait().unwrap();
    use std::os::unix::process::ExitStatusExt;
    assert_eq!(status.signal(), Some(libc::SIGINT), "it dies of the signal, as before");
    assert!(!outlives(sleep), "the learner's sleep {sleep} outlived Ctrl-C of its checker");
}

/// A check refused because another check of the exercise runs says so in one line, before
/// anything else is printed (it once came after the header and "Your file:").
#[test]
fn ex3_while_another_check_runs_is_one_line_and_nothing_else() {
    let root = project();
    let build = root.path().join(WORKSPACE).join("build");
    std::fs::create_dir_all(&build).unwrap();
    let held = std::fs::File::create(build.join("ex3.lock")).unwrap();
    held.lock().unwrap();
    let r = course_check(root.path(), &["ex3"]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(!r.stdout.contains("ex3 ·") && !r.stdout.contains("Your file:"), "{}", r.stdout);
    assert!(
        r.stderr.contains("another check of ex3 is running") && r.stderr.lines().count() == 1,
        "{}",
        r.stderr
    );
    // The reference solution builds in the same folder (before, it took no lock, and a watch
    // on the stub could run its harness and pass).
    let r = course_check(root.path(), &["ex3", "--solution"]);
    assert_eq!(r.code, 2, "{}{}", r.stdout, r.stderr);
    assert!(
        r.stdout.is_empty() && r.stderr.contains("another check of ex3 is running"),
        "{}{}",
        r.stdout,
        r.stderr
    );
    drop(held);
    let r = course_check(root.path(), &["ex3"]);
    assert!(r.code == 1 && r.stdout.contains("not yet implemented"), "{}{}", r.stdout, r.stderr);
}
