//! The real lerobot 0.4.4 loads the dataset the chapter records: `len`, the task string,
//! `delta_timestamps` padding at an episode's end, `episodes=[1]`, a DataLoader batch, and
//! stats equal to what lerobot itself computes (all asserted by tests/lerobot_check.py).

use crate::common;

use std::path::Path;

use course_check::config::RunConfig;
use course_check::dataset::{self, Episode};
use course_check::{expert, pipeline};

#[test]
fn lerobot_loads_the_chapters_recording() {
    let Some(py) = common::lerobot_python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let root = dir.path().join("so101_reach");
    let ds =
        pipeline::record_dataset(&model, &RunConfig::default(), &root, &mut |x, y| Ok(expert::target(x, y)))
            .unwrap();
    assert_eq!((ds.len(), ds.episodes.len()), (64 * 60, 64));
    let text = lerobot_check(&py, &root);
    assert!(text.contains("3840 frames, 64 episodes"), "{text}");
    assert!(text.contains("ds[0].task='Reach the box with the SO-101 gripper.'"), "{text}");
    assert!(text.contains("stats match lerobot"), "{text}");
}

fn lerobot_check(py: &Path, root: &Path) -> String {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lerobot_check.py");
    let out = std::process::Command::new(py).arg(script).arg(root).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{}: {text}", root.display());
    text
}

/// Shapes the chapter never records: one- and two-frame episodes (lerobot's n == 1 and n == 2
/// stats paths), uneven lengths and two tasks, and enough episodes for numpy's pairwise sums.
#[test]
fn lerobot_loads_uneven_datasets_from_our_writer() {
    let Some(py) = common::lerobot_python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let meta = pipeline::dataset_meta();
    for (name, lengths) in [("edge", vec![60, 1, 37, 2, 60]), ("many", vec![20; 12])] {
        let episodes: Vec<Episode> = lengths
            .iter()
            .enumerate()
            .map(|(e, &n)| Episode {
                task: if e % 2 == 0 { "Reach the box with the SO-101 gripper." } else { "Push the box." }
                    .to_string(),
                state: (0..n * 9).map(|k| ((k * 7 + e) as f32 * 0.37).sin()).collect(),
                action: (0..n * 6).map(|k| ((k * 3 + e) as f32 * 0.21).cos()).collect(),
            })
            .collect();
        let root = dir.path().join(name);
        dataset::write_dataset(&root, &meta, &episodes).unwrap();
        let text = lerobot_check(&py, &root);
        assert!(text.contains("2 tasks") && text.contains("stats match lerobot"), "{text}");
    }
}

/// A console script of the lerobot venv (`bin/` next to its python), run offline with its
/// caches in `home`; returns stdout+stderr, failing the test on a non-zero exit.
fn lerobot_tool(py: &Path, tool: &str, args: &[&str], home: &Path) -> String {
    let exe = py.parent().unwrap().join(tool);
    let out = std::process::Command::new(&exe)
        .args(args)
        .env("HF_HUB_OFFLINE", "1")
        .env("HF_LEROBOT_HOME", home.join("lerobot"))
        .env("HF_HOME", home.join("hf"))
        .output()
        .unwrap_or_else(|e| panic!("{}: {e}", exe.display()));
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{tool} {args:?}: {text}");
    text
}

/// Episode `e`'s state rows, bit for bit.
fn state_bits(ds: &dataset::LoadedDataset, e: usize) -> Vec<u32> {
    let r = ds.episode_rows(e).unwrap();
    ds.state[r.start * ds.state_dim..r.end * ds.state_dim].iter().map(|x| x.to_bits()).collect()
}

/// `dataset check` finds no error; the only warnings allowed are the bookkeeping stats
/// (index, episode_index) lerobot-edit-dataset copies unchanged when it renumbers.
fn checks_clean(root: &Path) {
    use dataset::check::{Severity, check};
    let findings = check(root);
    let all: Vec<String> = findings.iter().map(|f| f.to_string()).collect();
    for f in &findings {
        match f.severity {
            Severity::Error => panic!("{}: {all:#?}", root.display()),
            Severity::Warning => assert!(
                f.rule.starts_with("stats-")
                    && (f.message.contains("index:") || f.message.contains("episode_index:")),
                "{}: unexpected warning {f}",
                root.display()
            ),
            Severity::Note => {}
        }
    }
}

/// lerobot's own tools on the chapter's recording: `lerobot-edit-dataset` deletes episodes and
/// splits it, `lerobot-dataset-viz --save 1` renders an episode to a Rerun file; our reader
/// reads what edit-dataset wrote (same rows as the source's episodes) and `dataset check`
/// finds no error in any of them.
#[test]
fn lerobot_tools_accept_our_recording() {
    let Some(py) = common::lerobot_python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let cfg = RunConfig { demos: 6, steps: 30, ..RunConfig::default() };
    let root = dir.path().join("so101_reach");
    let src = pipeline::record_dataset(&model, &cfg, &root, &mut |x, y| Ok(expert::target(x, y))).unwrap();
    assert_eq!((src.len(), src.episodes.len()), (6 * 30, 6));
    checks_clean(&root);
    // The expert holds a fixed reach pose and only pans: check notes exactly the components
    // that never change in the rows (here the five non-pan joint targets).
    let noted: Vec<String> = dataset::check::check(&root)
        .iter()
        .filter(|f| f.rule == "constant")
        .map(|f| f.message.split(" is constant").next().unwrap().to_string())
        .collect();
    let mut constant = Vec::new();
    for (key, values, dim, names) in [
        ("observation.state", &src.state, src.state_dim, &course_check::sim::OBS_NAMES[..]),
        ("action", &src.action, src.action_dim, &course_check::sim::JOINTS[..]),
    ] {
        for j in 0..dim {
            if values.iter().skip(j).step_by(dim).all(|&x| x == values[j]) {
                constant.push(format!("{key}[{j}] '{}'", names[j]));
            }
        }
    }
    assert!(constant.contains(&"action[1] 'shoulder_lift'".to_string()), "{constant:?}");
    assert!(!constant.contains(&"action[0] 'shoulder_pan'".to_string()), "{constant:?}");
    assert_eq!(noted, constant);
    let home = dir.path().join("home");
    let r = root.to_str().unwrap();

    // delete_episodes writes to <root>/<new_repo_id>.
    lerobot_tool(
        &py,
        "lerobot-edit-dataset",
        &[
            "--repo_id=local/so101",
            &format!("--root={r}"),
            "--new_repo_id=course/edited",
            "--operation.type=delete_episodes",
            "--operation.episode_indices=[0, 3]",
        ],
        &home,
    );
    let edited_root = root.join("course/edited");
    let edited = dataset::read_dataset(&edited_root).unwrap();
    assert_eq!((edited.len(), edited.episodes.len()), (4 * 30, 4));
    for (new, old) in [1, 2, 4, 5].into_iter().enumerate() {
        assert_eq!(state_bits(&edited, new), state_bits(&src, old), "edited episode {new} = source {old}");
    }
    assert_eq!(edited.tasks, src.tasks);
    checks_clean(&edited_root);

    // split writes to $HF_LEROBOT_HOME/<repo_id>_<split>.
    lerobot_tool(
        &py,
        "lerobot-edit-dataset",
        &[
            "--repo_id=local/so101",
            &format!("--root={r}"),
            "--operation.type=split",
            r#"--operation.splits={"train": [0, 1, 2, 3], "val": [4, 5]}"#,
        ],
        &home,
    );
    for (split, episodes) in [("train", vec![0, 1, 2, 3]), ("val", vec![4, 5])] {
        let split_root = home.join(format!("lerobot/local/so101_{split}"));
        let ds = dataset::read_dataset(&split_root).unwrap();
        assert_eq!((ds.len(), ds.episodes.len()), (episodes.len() * 30, episodes.len()), "{split}");
        for (new, &old) in episodes.iter().enumerate() {
            assert_eq!(state_bits(&ds, new), state_bits(&src, old), "{split} episode {new} = source {old}");
        }
        checks_clean(&split_root);
    }

    // The viewer's file, written without spawning a viewer; rerun (same venv) verifies it.
    let rrd_dir = dir.path().join("rrd");
    for (dataset_root, episode) in [(r, "1"), (edited_root.to_str().unwrap(), "3")] {
        lerobot_tool(
            &py,
            "lerobot-dataset-viz",
            &[
                "--repo-id=local/so101",
                &format!("--root={dataset_root}"),
                &format!("--episode-index={episode}"),
                "--save=1",
                &format!("--output-dir={}", rrd_dir.display()),
                "--num-workers=0",
            ],
            &home,
        );
        let rrd = rrd_dir.join(format!("local_so101_episode_{episode}.rrd"));
        let rrd = rrd.to_str().unwrap();
        lerobot_tool(&py, "rerun", &["rrd", "verify", rrd], &home);
        let printed = lerobot_tool(&py, "rerun", &["rrd", "print", rrd], &home);
        for entity in ["/state/8", "/action/5"] {
            assert!(printed.contains(entity), "{rrd} lacks {entity}");
        }
    }
}

/// tests/bench_loop.py (the loop `bench` times side by side) runs end to end on a tiny setting:
/// its JSON has every stage, its expert reaches on its env (the same semantics as src/sim.rs),
/// and the dataset it wrote through lerobot's own API passes the same check as ours.
#[test]
fn python_loop_runs_and_writes_a_real_dataset() {
    let Some(py) = common::lerobot_python() else { return };
    let has_mujoco = std::process::Command::new(&py).args(["-c", "import mujoco"]).status().unwrap();
    if !has_mujoco.success() {
        eprintln!("skipped: {} has no mujoco (make lerobot installs it)", py.display());
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let mirror = common::mirror().join("robotstudio_so101");
    let ds = dir.path().join("ds");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/bench_loop.py");
    let out = std::process::Command::new(&py)
        .arg(script)
        .arg(&mirror)
        .args(["--demos", "2", "--epochs", "1", "--eval-episodes", "2", "--out"])
        .arg(&ds)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "bench_loop.py failed: {stderr}");
    let line = String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or("").to_string();
    let v: serde_json::Value = serde_json::from_str(&line).unwrap_or_else(|e| panic!("{e}: {line}"));
    for k in ["startup", "record", "train", "eval", "total"] {
        assert!(v["seconds"][k].as_f64().is_some_and(|s| s > 0.0), "{k}: {line}");
    }
    assert_eq!(v["frames"], 120, "{line}");
    assert_eq!(v["rates"]["expert"], 1.0, "{line}");
    for k in ["clone", "obs_swap", "noop", "random"] {
        assert!(v["rates"][k].as_f64().is_some_and(|r| (0.0..=1.0).contains(&r)), "{k}: {line}");
    }
    let text = lerobot_check(&py, &ds);
    assert!(text.contains("120 frames, 2 episodes"), "{text}");
    assert!(text.contains("stats match lerobot"), "{text}");
}
