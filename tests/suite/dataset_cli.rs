//! `course-check dataset check DIR`: one line per finding, a summary, exit 0 / 1 / 2.

use crate::common;

use std::path::{Path, PathBuf};
use std::process::Command;

/// lerobot's datasets beside the checkout, or at their shared home (as the lib's tests find
/// them): a clone elsewhere, e.g. /tmp/x, has no ../shared.
fn fixture(name: &str) -> PathBuf {
    let local = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/lerobot_v3");
    let root = if local.is_dir() { local } else { PathBuf::from("/work/shared/fixtures/lerobot_v3") };
    root.join(name)
}

fn run(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(common::bin()).args(args).output().unwrap();
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn clean_fixture_exits_0() {
    let dir = fixture("so101_reach");
    let (code, out, err) = run(&["dataset", "check", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}{err}");
    assert_eq!(out, format!("{}: 0 errors, 0 warnings, 0 notes\n", dir.display()));
}

#[test]
fn broken_dataset_exits_1_with_one_line_per_finding() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    common::copy_dir(&fixture("chunked_two_tasks"), &root);
    std::fs::remove_file(root.join("meta/stats.json")).unwrap();
    let info = root.join("meta/info.json");
    let text = std::fs::read_to_string(&info)
        .unwrap()
        .replace("\"0:5\"", "\"0:4\"")
        .replace("\"total_tasks\": 2", "\"total_tasks\": 3");
    std::fs::write(&info, text).unwrap();
    let (code, out, err) = run(&["dataset", "check", root.to_str().unwrap()]);
    assert_eq!(code, 1, "{out}{err}");
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(
        lines,
        [
            // The finding names its file once (it was said twice).
            "error: meta/info.json: [read] total_tasks is 3 but meta/tasks.parquet has 2 tasks",
            "warning: meta/info.json: [info] splits.train is \"0:4\" but the dataset has 5 episodes (\"0:5\")",
            // lerobot loads a dataset without stats.json; only its policies' normalisers miss it.
            "warning: meta/stats.json: [meta-files] missing: lerobot loads the dataset without it, but its policies' normalisers read it",
            &format!("{}: 1 errors, 2 warnings, 0 notes", root.display()),
        ]
    );
}

#[test]
fn usage_errors_exit_2() {
    let (code, _, err) = run(&["dataset", "check"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("<DIR>"), "{err}");
    // A path that is not there is the command's mistake: one line, exit 2, no summary line.
    let (code, out, err) = run(&["dataset", "check", "/nonexistent/dataset"]);
    assert_eq!((code, out.as_str()), (2, ""), "{err}");
    assert_eq!(
        err.trim_end(),
        "error: /nonexistent/dataset: no such folder; give the dataset's root (the folder holding meta/ and data/)"
    );
    // A file, and a run's folder (before: "[meta-files] ...: not a directory", exit 1).
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("metrics.json");
    std::fs::write(&file, "{}").unwrap();
    let (code, out, err) = run(&["dataset", "check", file.to_str().unwrap()]);
    assert_eq!((code, out.as_str()), (2, ""), "{err}");
    assert!(
        err.trim_end().ends_with(
            "metrics.json: a file, not a folder; give the dataset's root (the folder holding meta/ and data/)"
        ),
        "{err}"
    );
    std::fs::create_dir_all(dir.path().join("dataset/meta")).unwrap();
    std::fs::write(dir.path().join("dataset/meta/info.json"), "{}").unwrap();
    let (code, _, err) = run(&["dataset", "check", dir.path().to_str().unwrap()]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.trim_end().ends_with(&format!(
            "a run's folder, not a dataset; its dataset is {}/dataset",
            dir.path().display()
        )),
        "{err}"
    );
}
