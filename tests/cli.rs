//! The command line as the chapter spells it.

mod common;

#[test]
fn run_takes_break_obs_swap_as_the_chapter_spells_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::bin())
        .args([
            "run",
            "--break",
            "obs_swap",
            "--demos",
            "2",
            "--epochs",
            "1",
            "--eval-episodes",
            "2",
            "--mirror",
        ])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.path().join("cache"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["config"]["break"], "obs_swap");
    assert_eq!(metrics["break"], "obs_swap");
    assert_eq!(metrics["config"]["demos"], 2);
    // Off a terminal, one plain line per stage (what logs and scripts watch for).
    let err = String::from_utf8_lossy(&out.stderr);
    let stages: Vec<&str> = err.lines().filter_map(|l| l.strip_prefix("[course-check] ")).collect();
    assert_eq!(stages, ["Fetch", "Record", "Train", "Eval", "Report"], "{err}");
}

#[test]
fn json_prints_the_metrics_alone_and_quiet_prints_no_progress() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(common::bin())
        .args(["run", "--json", "--demos", "2", "--epochs", "1", "--eval-episodes", "2", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.path().join("cache"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/metrics.json")).unwrap()).unwrap();
    assert_eq!(printed, on_disk);
    assert!(printed["clone_success_rate"].is_number());
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));

    let quiet = std::process::Command::new(common::bin())
        .args(["run", "--quiet", "--demos", "2", "--epochs", "1", "--eval-episodes", "2", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.path().join("cache"))
        .arg("--out")
        .arg(dir.path().join("run"))
        .output()
        .unwrap();
    assert!(quiet.status.success() && quiet.stderr.is_empty(), "{}", String::from_utf8_lossy(&quiet.stderr));
    assert!(String::from_utf8_lossy(&quiet.stdout).starts_with("seed 0: clone"));
}

#[test]
fn an_unknown_break_is_a_usage_error_listing_the_choice() {
    let out = std::process::Command::new(common::bin()).args(["run", "--break", "wires"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("possible values: obs_swap"));
}
