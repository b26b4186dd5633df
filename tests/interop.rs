//! The real lerobot 0.4.4 loads the dataset the chapter records: `len`, the task string,
//! `delta_timestamps` padding at an episode's end, `episodes=[1]`, a DataLoader batch, and
//! stats equal to what lerobot itself computes (all asserted by tests/lerobot_check.py).

mod common;

use std::path::Path;

use course_check::config::RunConfig;
use course_check::dataset::{self, Episode};
use course_check::{expert, fetch, pipeline};

#[test]
fn lerobot_loads_the_chapters_recording() {
    let Some(py) = common::lerobot_python() else { return };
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
