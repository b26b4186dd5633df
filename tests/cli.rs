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
    assert_eq!(metrics["config"]["demos"], 2);
}

#[test]
fn an_unknown_break_is_a_usage_error_listing_the_choice() {
    let out = std::process::Command::new(common::bin()).args(["run", "--break", "wires"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("possible values: obs_swap"));
}
