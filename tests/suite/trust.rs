//! What makes the checker believable: it checks the checkout it is run in, a run killed at any
//! moment never leaves a mix of two runs, and a diverged training is an error, not a result.

use crate::common;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use course_check::verify::dataset_files;

fn course_check(cwd: &Path) -> Command {
    let mut c = Command::new(common::bin());
    c.current_dir(cwd).env_remove("COURSE_CHECK_ROOT");
    c
}

/// The files `regions` reads, copied as a second checkout of the course would have them.
fn copy_checkout(to: &Path) {
    let from = Path::new(env!("CARGO_MANIFEST_DIR"));
    for dir in ["src", "chapters", "checks"] {
        common::copy_dir(&from.join(dir), &to.join(dir));
    }
    std::fs::copy(from.join("course.toml"), to.join("course.toml")).unwrap();
}

#[test]
fn the_binary_checks_the_checkout_it_runs_in_not_the_one_it_was_built_in() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("other-checkout");
    copy_checkout(&copy);
    let ok = course_check(&copy.join("chapters")).arg("regions").output().unwrap();
    assert!(
        ok.status.success(),
        "an unchanged copy matches its lock: {}",
        String::from_utf8_lossy(&ok.stderr)
    );

    // Edit a line inside the `train` region of the copy only.
    let train = copy.join("src/train.rs");
    let text = std::fs::read_to_string(&train).unwrap();
    let edited =
        text.replacen("// ANCHOR: train\n", "// ANCHOR: train\n// an edit the lock has not seen\n", 1);
    assert_ne!(text, edited);
    std::fs::write(&train, edited).unwrap();

    let from_subfolder =
        course_check(&copy.join("chapters/ch5.8_real_loop")).arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&from_subfolder.stderr);
    assert_eq!(from_subfolder.status.code(), Some(1), "{err}");
    assert!(err.contains("region 'train' drifted: src/train.rs:"), "{err}");

    // The chapter's check and its page refuse the drifted copy too, before any run.
    let check = course_check(&copy)
        .args(["check", "ch5.8", "--seeds", "0", "--demos", "2", "--epochs", "2", "--eval-episodes", "2"])
        .arg("--mirror")
        .arg(common::mirror())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&check.stderr);
    assert_eq!(check.status.code(), Some(1), "{err}");
    assert!(err.contains("region 'train' drifted") && err.contains("check ch5.8 stopped"), "{err}");
    assert!(!copy.join("out").exists(), "a run was made before the drift was caught");
    let page = course_check(&copy).args(["page", "ch5.8"]).output().unwrap();
    let err = String::from_utf8_lossy(&page.stderr);
    assert_eq!(page.status.code(), Some(1), "{err}");
    assert!(err.contains("region 'train' drifted") && err.contains("page ch5.8 stopped"), "{err}");

    // Pointed at the copy from elsewhere, by flag or by variable: the same verdict.
    let by_flag = course_check(dir.path()).arg("--root").arg(&copy).arg("regions").output().unwrap();
    assert_eq!(by_flag.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&by_flag.stderr).contains("region 'train' drifted"));
    let by_env = course_check(dir.path()).env("COURSE_CHECK_ROOT", &copy).arg("regions").output().unwrap();
    assert_eq!(by_env.status.code(), Some(1));

    // Outside any course: one line saying what was looked for and where.
    let outside = course_check(dir.path()).arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&outside.stderr);
    assert_eq!(outside.status.code(), Some(2), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(err.contains("no course.toml in ") && err.contains("--root DIR"), "{err}");
    let wrong_root = course_check(dir.path()).arg("--root").arg(dir.path()).arg("regions").output().unwrap();
    assert!(String::from_utf8_lossy(&wrong_root.stderr).contains("has no course.toml"));
    let missing =
        course_check(dir.path()).arg("--root").arg(dir.path().join("nope")).arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(err.trim_end().ends_with("nope: no such folder (from --root or COURSE_CHECK_ROOT)"), "{err}");
    // An empty variable is no variable (before: clap's four lines on a missing value).
    let empty = course_check(dir.path()).env("COURSE_CHECK_ROOT", "").arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&empty.stderr);
    assert!(err.contains("no course.toml in ") && err.lines().count() == 1, "{err}");

    // A variable left set from another checkout is followed, and said, from inside this one.
    let course = dir.path().join("clean-checkout");
    copy_checkout(&course);
    let from_clean =
        course_check(&course.join("src")).env("COURSE_CHECK_ROOT", &copy).arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&from_clean.stderr);
    assert_eq!(from_clean.status.code(), Some(1), "{err}");
    assert!(
        err.starts_with(&format!(
            "note: working on the course at {} (COURSE_CHECK_ROOT), not the one at {} around the working directory\n",
            copy.display(),
            course.display()
        )),
        "{err}"
    );
    // Not said when the variable names the course around the working directory.
    let same =
        course_check(&copy.join("src")).env("COURSE_CHECK_ROOT", &copy).arg("regions").output().unwrap();
    assert!(!String::from_utf8_lossy(&same.stderr).contains("note: working on"));

    // A course.toml with no chapters beside it.
    let bare = dir.path().join("bare");
    std::fs::create_dir_all(&bare).unwrap();
    std::fs::write(bare.join("course.toml"), "").unwrap();
    let r = course_check(&bare).arg("regions").output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        err.contains(
            "has no chapters/ folder: each chapter is a folder chapters/<id>_<slug>/ holding chapter.toml"
        ),
        "{err}"
    );
}

#[test]
fn default_outputs_and_cache_follow_the_found_root() {
    let dir = tempfile::tempdir().unwrap();
    let course = dir.path().join("course");
    copy_checkout(&course);
    let out = course_check(&course.join("src"))
        .args(["run", "--demos", "2", "--epochs", "2", "--eval-episodes", "2", "--mirror"])
        .arg(common::mirror())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(course.join("out/run/metrics.json").is_file());
    assert!(course.join("cache/menagerie").is_dir());
    assert!(!course.join("src/out").exists(), "nothing lands beside the working directory");
}

const SMALL: [&str; 6] = ["--demos", "4", "--epochs", "60", "--eval-episodes", "4"];

/// What identifies a complete run: its metrics (without timings) and its dataset's bytes.
struct Complete {
    metrics: serde_json::Value,
    data: Vec<(PathBuf, Vec<u8>)>,
}

fn complete(dir: &Path) -> Result<Complete, String> {
    let text = std::fs::read_to_string(dir.join("metrics.json")).map_err(|e| format!("metrics.json: {e}"))?;
    let mut metrics: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| format!("metrics.json: {e}"))?;
    metrics.as_object_mut().unwrap().remove("seconds");
    for f in ["bc_policy.safetensors", "rollouts.json", "dataset/meta/info.json"] {
        if !dir.join(f).is_file() {
            return Err(format!("{f} is missing"));
        }
    }
    let data = dataset_files(&dir.join("dataset")).map_err(|e| e.to_string())?;
    Ok(Complete { metrics, data })
}

fn run_to(seed: u64, out: &Path, cache: &Path) -> Command {
    let mut c = course_check(Path::new(env!("CARGO_MANIFEST_DIR")));
    c.args(["run", "--seed", &seed.to_string()])
        .args(SMALL)
        .arg("--mirror")
        .arg(common::mirror())
        .arg("--cache")
        .arg(cache)
        .arg("--out")
        .arg(out);
    c
}

#[test]
fn a_run_killed_at_any_moment_leaves_the_previous_or_the_new_complete_run() {
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("cache");
    // The two complete runs every killed state must equal one of.
    let mut reference = Vec::new();
    for seed in [1u64, 2] {
        let out = dir.path().join(format!("ref-{seed}"));
        let t = Instant::now();
        let status = run_to(seed, &out, &cache).stderr(Stdio::null()).stdout(Stdio::null()).status().unwrap();
        assert!(status.success());
        reference.push((complete(&out).unwrap(), t.elapsed()));
    }
    let d = dir.path().join("runs/D");
    assert!(run_to(1, &d, &cache).output().unwrap().status.success());
    let mut current = 1u64;

    // Kill points: inside fetch (a fresh cache), and spread over record, train, eval and the
    // final writes, each located by the stage line the run prints as the stage starts.
    let stages = ["Fetch", "Record", "Train", "Eval", "Report"];
    let mut kills_per_stage = [0usize; 5];
    let mut landed_new = 0;
    for i in 0..30 {
        let stage = i % 5;
        let next = 3 - current; // 1 -> 2, 2 -> 1
        let run_cache = if stage == 0 { dir.path().join(format!("cache-{i}")) } else { cache.clone() };
        let mut child =
            run_to(next, &d, &run_cache).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
        let (tx, rx) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let budget = reference[(next - 1) as usize].1;
        if stage > 0 {
            let marker = format!("[course-check] {}", stages[stage]);
            let deadline = Instant::now() + budget * 4 + Duration::from_secs(20);
            while Instant::now() < deadline {
                match rx.recv_timeout(Duration::from_millis(50)) {
                    Ok(line) if line.starts_with(&marker) => break,
                    _ => {}
                }
            }
        }
        // Somewhere inside the stage: a different fraction of a short window each time.
        std::thread::sleep(Duration::from_millis(3 + (i as u64 * 37) % 60));
        let _ = child.kill(); // SIGKILL
        let status = child.wait().unwrap();
        if !status.success() {
            kills_per_stage[stage] += 1;
        }
        let state = complete(&d).unwrap_or_else(|e| {
            panic!("kill {i} in {}: {} is not a complete run: {e}", stages[stage], d.display())
        });
        let seed = state.metrics["seed"].as_u64().unwrap();
        let want = &reference[(seed - 1) as usize].0;
        assert_eq!(
            state.metrics, want.metrics,
            "kill {i}: metrics of seed {seed} differ from its complete run"
        );
        assert!(
            state.data == want.data,
            "kill {i}: dataset bytes of seed {seed} differ from its complete run"
        );
        assert!(seed == current || seed == next);
        if seed == next {
            landed_new += 1;
        }
        current = seed;
    }
    assert!(kills_per_stage.iter().sum::<usize>() >= 20, "killed mid-run {kills_per_stage:?} times");
    for (s, n) in stages.iter().zip(kills_per_stage).take(4) {
        assert!(n >= 1, "no kill landed in {s}: {kills_per_stage:?}");
    }
    eprintln!("kills per stage {kills_per_stage:?}; {landed_new} runs finished before the kill");

    // The next complete run sweeps whatever the killed ones left beside D.
    assert!(run_to(1, &d, &cache).output().unwrap().status.success());
    let beside: Vec<_> =
        std::fs::read_dir(d.parent().unwrap()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(beside, vec![std::ffi::OsString::from("D")], "leftovers beside D: {beside:?}");
}

#[test]
fn a_diverged_training_is_an_error_not_a_result() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let res = course_check(Path::new(env!("CARGO_MANIFEST_DIR")))
        .args(["run", "--demos", "2", "--epochs", "5", "--eval-episodes", "2", "--lr", "1e9", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.path().join("cache"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&res.stderr);
    assert_eq!(res.status.code(), Some(2), "{err}");
    let line = err.lines().find(|l| l.starts_with("error:")).unwrap_or_else(|| panic!("{err}"));
    assert!(line.contains("diverged") && line.contains("--lr"), "{line}");
    assert!(!out.exists(), "no metrics.json for a run that diverged");
}
