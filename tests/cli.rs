//! The command line as the chapter spells it.

mod common;

#[test]
fn run_takes_break_obs_swap_as_the_chapter_spells_it() {
    let dir = tempfile::tempdir().unwrap();
    // A course of its own, so the clean run it compares with is cached there.
    std::fs::write(dir.path().join("course.toml"), "").unwrap();
    let out = std::process::Command::new(common::bin())
        .env("COURSE_CHECK_ROOT", dir.path())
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
    assert_eq!(stages[..5], ["Fetch", "Record", "Train", "Eval", "Report"], "{err}");

    // Next to a clean run of the same seed: the rate may move, the loss bits may not.
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        stdout.contains("--break obs_swap next to a clean run of seed 0 (out/exercises/runs/"),
        "{stdout}"
    );
    let clean_dir = dir.path().join(
        stdout
            .lines()
            .find_map(|l| l.split_once("(out/"))
            .map(|(_, r)| format!("out/{}", &r[..r.len() - 2]))
            .unwrap(),
    );
    let clean: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(clean_dir.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(clean["break"], serde_json::Value::Null);
    let bits = stdout.lines().find(|l| l.trim_start().starts_with("final_train_loss_bits")).unwrap();
    let cols: Vec<&str> = bits.split_whitespace().collect();
    assert_eq!(
        (cols[1], cols[2]),
        (
            clean["final_train_loss_bits"].as_str().unwrap(),
            metrics["final_train_loss_bits"].as_str().unwrap()
        )
    );
    assert!(bits.contains("identical to the bit"), "{bits}");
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
