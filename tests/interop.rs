//! The real lerobot 0.4.4 loads the dataset the chapter records: `len`, the task string,
//! `delta_timestamps` padding at an episode's end, `episodes=[1]`, a DataLoader batch, and
//! stats equal to what lerobot itself computes (all asserted by tests/lerobot_check.py).

mod common;

use std::path::{Path, PathBuf};

use course_check::config::RunConfig;
use course_check::{expert, fetch, pipeline};

fn lerobot_python() -> Option<PathBuf> {
    if std::env::var_os("COURSE_CHECK_SKIP_INTEROP").is_some() {
        return None;
    }
    let py = std::env::var_os("COURSE_CHECK_LEROBOT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".native/lerobot-venv/bin/python"));
    assert!(
        py.exists(),
        "no lerobot venv at {}: run `make lerobot` (or set COURSE_CHECK_SKIP_INTEROP=1)",
        py.display()
    );
    Some(py)
}

#[test]
fn lerobot_loads_the_chapters_recording() {
    let Some(py) = lerobot_python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let (model, _) = fetch::fetch_and_load(
        Some(&dir.path().join("cache")),
        Some(common::mirror().to_str().unwrap()),
        fetch::DEFAULT_REF,
    )
    .unwrap();
    let root = dir.path().join("so101_reach");
    let ds =
        pipeline::record_dataset(&model, &RunConfig::default(), &root, &mut |x, y| Ok(expert::target(x, y)))
            .unwrap();
    assert_eq!((ds.len(), ds.episodes.len()), (64 * 60, 64));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/lerobot_check.py");
    let out = std::process::Command::new(py).arg(script).arg(&root).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{text}");
    assert!(text.contains("3840 frames, 64 episodes"), "{text}");
    assert!(text.contains("ds[0].task='Reach the box with the SO-101 gripper.'"), "{text}");
    assert!(text.contains("stats match lerobot"), "{text}");
}
