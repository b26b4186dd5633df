//! `dataset check` and `fits_env`: clean datasets give no errors, each broken rule one finding.

use std::fs;
use std::path::Path;
use std::sync::Arc;

use arrow_array::builder::{Float64Builder, ListBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, Int64Type};
use arrow_array::{Array, Float32Array, Int64Array};
use arrow_schema::{DataType, Field};

use super::check::{Finding, Severity, check, has_errors};
use super::tests::*;
use super::*;

const EPISODES0: &str = "meta/episodes/chunk-000/file-000.parquet";

fn errors_and_warnings(f: &[Finding]) -> Vec<String> {
    f.iter().filter(|f| f.severity != Severity::Note).map(|f| f.to_string()).collect()
}

/// The one finding of `rule`; fails listing everything if there is not exactly one.
fn only<'a>(f: &'a [Finding], rule: &str) -> &'a Finding {
    let of: Vec<&Finding> = f.iter().filter(|x| x.rule == rule).collect();
    let all: Vec<String> = f.iter().map(|x| x.to_string()).collect();
    assert_eq!(of.len(), 1, "one '{rule}' finding expected: {all:#?}");
    for x in f {
        assert!(!x.to_string().contains('\n'), "one line: {x}");
    }
    of[0]
}

#[test]
fn lerobot_fixtures_check_clean() {
    for name in ["so101_reach", "chunked_two_tasks"] {
        let f = check(&fixtures_root().join(name));
        assert_eq!(errors_and_warnings(&f), Vec::<String>::new(), "{name}");
    }
}

#[test]
fn our_writer_checks_clean_and_constant_columns_are_noted() {
    let tmp = tempfile::tempdir().unwrap();
    let meta = so101_meta();
    let mut eps = synth_episodes(&meta, &[30, 1, 12], &[REACH_TASK, PUSH_TASK], 3);
    for ep in &mut eps {
        for row in ep.state.chunks_mut(9) {
            row[8] = 0.03; // box_z: the box rests on the table
        }
    }
    let root = tmp.path().join("ds");
    write_dataset(&root, &meta, &eps).unwrap();
    let f = check(&root);
    assert_eq!(errors_and_warnings(&f), Vec::<String>::new());
    assert!(!has_errors(&f));
    let c = only(&f, "constant");
    assert_eq!(c.severity, Severity::Note);
    assert_eq!(
        c.to_string(),
        "note: meta/stats.json: [constant] observation.state[8] 'box_z' is constant (0.03) over all 43 frames: zero variance, nothing to learn or normalise there"
    );
}

/// A fresh two-episode sample broken by `f`, checked.
fn checked(f: impl Fn(&Path)) -> Vec<Finding> {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[10, 10], &[REACH_TASK]);
    assert_eq!(errors_and_warnings(&check(&root)), Vec::<String>::new(), "clean before breaking");
    f(&root);
    check(&root)
}

fn assert_finding(f: &Finding, severity: Severity, file: &str, what: &str) {
    assert_eq!((f.severity, f.file.as_str()), (severity, file), "{f}");
    assert!(f.message.contains(what), "{f} should say {what:?}");
}

fn edit_stats(root: &Path, f: impl Fn(&mut serde_json::Value)) {
    let p = root.join("meta/stats.json");
    let mut v: serde_json::Value = serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

#[test]
fn missing_meta_files_are_errors() {
    // Only lerobot's policies need the stats: a warning, as lerobot loads the dataset.
    let f = checked(|r| fs::remove_file(r.join("meta/stats.json")).unwrap());
    assert_finding(only(&f, "meta-files"), Severity::Warning, "meta/stats.json", "missing: lerobot loads");
    assert!(!has_errors(&f));

    let f = checked(|r| fs::remove_file(r.join("meta/tasks.parquet")).unwrap());
    assert_finding(only(&f, "meta-files"), Severity::Error, "meta/tasks.parquet", "missing");
    assert!(f.iter().all(|x| x.rule != "read"), "reported once: {f:?}");

    let f = checked(|r| fs::remove_file(r.join("meta/info.json")).unwrap());
    assert_eq!(f.len(), 1, "{f:?}");
    assert_finding(&f[0], Severity::Error, "meta/info.json", "missing");

    let f = check(Path::new("/nonexistent/dataset"));
    assert_eq!(f.len(), 1, "{f:?}");
    assert_finding(&f[0], Severity::Error, ".", "/nonexistent/dataset: not a directory");
}

/// meta/ files that are there but not files are named as such, not as missing.
#[cfg(unix)]
#[test]
fn meta_files_that_are_not_files_are_named() {
    let f = checked(|r| {
        fs::remove_file(r.join("meta/info.json")).unwrap();
        fs::create_dir(r.join("meta/info.json")).unwrap();
        fs::remove_file(r.join("meta/stats.json")).unwrap();
        std::os::unix::fs::symlink("../../blobs/gone", r.join("meta/stats.json")).unwrap();
    });
    let of = |file: &str| -> Vec<&Finding> { f.iter().filter(|x| x.file == file).collect() };
    let (info, stats) = (of("meta/info.json"), of("meta/stats.json"));
    assert_eq!((info.len(), stats.len()), (1, 1), "{f:?}");
    assert_finding(
        info[0],
        Severity::Error,
        "meta/info.json",
        "not a regular file (the dataset description)",
    );
    assert_finding(
        stats[0],
        Severity::Error,
        "meta/stats.json",
        "a link to nothing (its target ../../blobs/gone is missing)",
    );
}

#[test]
fn global_stats_are_recomputed() {
    let f = checked(|r| {
        edit_stats(r, |v| {
            let m = v[STATE_KEY]["mean"][4].as_f64().unwrap();
            v[STATE_KEY]["mean"][4] = (m + 0.01).into();
        })
    });
    let x = only(&f, "stats-global");
    assert_finding(
        x,
        Severity::Error,
        "meta/stats.json",
        "observation.state: mean differ (first: mean[4] is ",
    );
    assert!(x.message.contains(", the episodes aggregate to"), "{x}");

    // Bookkeeping stats (never normalised) are a warning.
    let f = checked(|r| edit_stats(r, |v| v["index"]["max"][0] = 99.into()));
    let x = only(&f, "stats-global");
    assert_finding(
        x,
        Severity::Warning,
        "meta/stats.json",
        "index: max differ (bookkeeping stats, never normalised;",
    );
    assert!(x.message.ends_with("(first: max[0] is 99.0, the episodes aggregate to 19.0)"), "{x}");
    assert!(!has_errors(&f));

    let f = checked(|r| edit_stats(r, |v| v[ACTION_KEY]["min"].as_array_mut().unwrap().truncate(5)));
    assert_finding(
        only(&f, "stats-global"),
        Severity::Error,
        "meta/stats.json",
        "action: min differ (first: min has 5 values, the episodes aggregate to 6)",
    );

    let f =
        checked(|r| edit_stats(r, |v| v.as_object_mut().unwrap().remove(ACTION_KEY).map(|_| ()).unwrap()));
    assert_finding(
        only(&f, "stats-global"),
        Severity::Error,
        "meta/stats.json",
        "no stats for feature 'action'",
    );

    // The right numbers in the wrong shape (before: flattened, and passed).
    let f = checked(|r| {
        edit_stats(r, |v| {
            let nested: Vec<serde_json::Value> =
                v[ACTION_KEY]["min"].as_array().unwrap().iter().map(|x| serde_json::json!([x])).collect();
            v[ACTION_KEY]["min"] = nested.into();
        })
    });
    assert_finding(
        only(&f, "stats-global"),
        Severity::Error,
        "meta/stats.json",
        "'action' 'min' is a nested list, not a flat list of numbers",
    );
    let f = checked(|r| edit_stats(r, |v| v["timestamp"]["min"] = v["timestamp"]["min"][0].clone()));
    assert_finding(
        only(&f, "stats-global"),
        Severity::Warning,
        "meta/stats.json",
        "'timestamp' 'min' is a bare number",
    );
}

/// Rewrites one `stats/...` list<double> column of the episodes file, changing episode `e`.
fn edit_episode_stat(root: &Path, col: &str, e: usize, j: usize, delta: f64) {
    rewrite(&root.join(EPISODES0), |b| {
        let old = b.column_by_name(col).unwrap().as_list::<i32>().clone();
        let mut lb = ListBuilder::new(Float64Builder::new());
        for (row, v) in old.iter().enumerate() {
            let mut vals = v.unwrap().as_primitive::<Float64Type>().values().to_vec();
            if row == e {
                vals[j] += delta;
            }
            lb.values().append_slice(&vals);
            lb.append(true);
        }
        let arr = lb.finish();
        let f = Field::new(col, arr.data_type().clone(), true);
        replace_column(b, col, Some((f, Arc::new(arr))))
    });
}

#[test]
fn episode_stats_are_recomputed() {
    let f = checked(|r| edit_episode_stat(r, "stats/action/std", 1, 3, 0.5));
    assert_finding(
        only(&f, "stats-episode"),
        Severity::Error,
        EPISODES0,
        "episode 1 stats/action: std differ (first: std[3] is ",
    );

    let f = checked(|r| edit_episode_stat(r, "stats/timestamp/mean", 0, 0, 1.0));
    let x = only(&f, "stats-episode");
    assert_finding(x, Severity::Warning, EPISODES0, "episode 0 stats/timestamp: mean differ");
    assert!(x.message.contains("lerobot-edit-dataset leaves them stale"), "{x}");

    let f =
        checked(|r| rewrite(&r.join(EPISODES0), |b| replace_column(b, "stats/observation.state/q50", None)));
    assert_finding(
        only(&f, "stats-episode"),
        Severity::Warning,
        EPISODES0,
        "no column 'stats/observation.state/q50'",
    );
    let f =
        checked(|r| rewrite(&r.join(EPISODES0), |b| replace_column(b, "stats/observation.state/mean", None)));
    assert_finding(only(&f, "stats-episode"), Severity::Error, EPISODES0, "stats/observation.state/mean");
}

#[test]
fn frame_index_and_timestamps_follow_the_episode() {
    let f = checked(|r| {
        rewrite(&r.join(DATA0), |b| {
            let n = b.num_rows();
            let fi = Field::new("frame_index", DataType::Int64, true);
            replace_column(b, "frame_index", Some((fi, Arc::new(Int64Array::from(vec![0; n])))))
        })
    });
    assert_finding(
        only(&f, "frame-index"),
        Severity::Error,
        DATA0,
        "global row 1 (frame 1 of episode 0) has frame_index 0",
    );

    let f = checked(|r| {
        rewrite(&r.join(DATA0), |b| {
            let ts = b.column_by_name("timestamp").unwrap().as_primitive::<arrow_array::types::Float32Type>();
            let shifted: Float32Array =
                ts.values().iter().enumerate().map(|(i, t)| t + (i == 13) as u8 as f32 * 0.05).collect();
            let fi = Field::new("timestamp", DataType::Float32, true);
            replace_column(b, "timestamp", Some((fi, Arc::new(shifted))))
        })
    });
    let x = only(&f, "timestamp");
    assert_finding(x, Severity::Warning, DATA0, "global row 13 (frame 3) has timestamp 0.35");
    assert!(!has_errors(&f), "{f:?}");
}

/// `run --dataset` trains on a dataset with warnings, and says them (before: frames 1/30 s
/// apart in a 10 fps dataset trained without a word).
#[test]
fn a_run_on_a_dataset_says_its_warnings() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[10, 10], &[REACH_TASK]);
    let inputs = |r| crate::pipeline::Inputs { dataset: Some(r), ..Default::default() };
    assert_eq!(inputs(root.as_path()).check(&tmp.path().join("out")).unwrap(), Vec::<String>::new());
    rewrite(&root.join(DATA0), |b| {
        let ts = b.column_by_name("timestamp").unwrap().as_primitive::<arrow_array::types::Float32Type>();
        let thirtieths: Float32Array = ts.values().iter().map(|t| t / 3.0).collect();
        let fi = Field::new("timestamp", DataType::Float32, true);
        replace_column(b, "timestamp", Some((fi, Arc::new(thirtieths))))
    });
    let said = inputs(root.as_path()).check(&tmp.path().join("out")).unwrap();
    assert_eq!(said.len(), 1, "{said:?}");
    assert!(
        said[0].contains(&format!("{DATA0}: [timestamp] global row 1 (frame 1) has timestamp 0.0333")),
        "{said:?}"
    );
}

#[test]
fn features_are_checked() {
    let f = checked(|r| {
        edit_info(r, |v| {
            v["features"][STATE_KEY]["names"].as_array_mut().unwrap().pop();
        })
    });
    assert_finding(
        only(&f, "features"),
        Severity::Error,
        "meta/info.json",
        "'observation.state' has shape [9] but 8 names",
    );

    let f = checked(|r| edit_info(r, |v| v["features"]["index"]["dtype"] = "float32".into()));
    assert!(has_errors(&f));
    assert!(
        f.iter().any(|x| x.rule == "features"
            && x.message.contains("'index' has dtype \"float32\", lerobot writes \"int64\"")),
        "{f:?}"
    );

    let f = checked(|r| edit_info(r, |v| v["splits"]["train"] = "0:5".into()));
    assert_finding(
        only(&f, "info"),
        Severity::Warning,
        "meta/info.json",
        "splits.train is \"0:5\" but the dataset has 2 episodes",
    );
}

#[test]
fn reader_errors_become_one_finding_naming_the_file() {
    let f = checked(|r| {
        rewrite(&r.join(DATA0), |b| {
            let idx = b.column_by_name("index").unwrap().as_primitive::<Int64Type>();
            let shifted: Int64Array = idx.values().iter().map(|x| x + 1).collect::<Vec<_>>().into();
            replace_column(b, "index", Some((Field::new("index", DataType::Int64, true), Arc::new(shifted))))
        })
    });
    let x = only(&f, "read");
    assert_finding(x, Severity::Error, DATA0, "row 0 has index 1 but is global row 0");
    assert!(
        x.to_string().starts_with("error: data/chunk-000/file-000.parquet: [read] row 0 has index 1"),
        "{x}"
    );

    let f = checked(|r| rewrite(&r.join(DATA0), |b| with_state_value(b, 2, 0, f32::NAN)));
    assert_finding(only(&f, "read"), Severity::Error, DATA0, "holds NaN at position 0");
}

// ------------------------------------------------------------------ fits_env

fn loaded_with(state: Vec<&str>, action: Vec<&str>) -> (LoadedDataset, tempfile::TempDir) {
    let tmp = tempfile::tempdir().unwrap();
    let mut meta = so101_meta();
    meta.state_names = state.iter().map(|s| s.to_string()).collect();
    meta.action_names = action.iter().map(|s| s.to_string()).collect();
    let eps = synth_episodes(&meta, &[5], &[REACH_TASK], 1);
    let root = tmp.path().join("ds");
    write_dataset(&root, &meta, &eps).unwrap();
    (read_dataset(&root).unwrap(), tmp)
}

#[test]
fn env_datasets_fit() {
    let (ds, _t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), crate::sim::JOINTS.to_vec());
    fits_env(&ds).unwrap();
    fits_env(&read_dataset(&fixtures_root().join("so101_reach")).unwrap()).unwrap();
    // lerobot-record's names for motor readings.
    let pos: Vec<String> = crate::sim::JOINTS.iter().map(|j| format!("{j}.pos")).collect();
    let action: Vec<&str> = pos.iter().map(String::as_str).collect();
    let (ds, _t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), action);
    fits_env(&ds).unwrap();
}

#[test]
fn mismatched_datasets_do_not_fit() {
    let mut swapped = crate::sim::OBS_NAMES.to_vec();
    swapped.swap(6, 7);
    let (ds, t) = loaded_with(swapped, crate::sim::JOINTS.to_vec());
    let e = err_of(fits_env(&ds));
    let info = t.path().join("ds/meta/info.json");
    assert_eq!(
        e,
        format!(
            "{}: observation.state names [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper, box_y, box_x, box_z] differ from the environment's [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper, box_x, box_y, box_z] at position 6: 'box_y' vs 'box_x'",
            info.display()
        )
    );

    // A real arm's state: the six joints, no box.
    let (ds, _t) = loaded_with(crate::sim::JOINTS.to_vec(), crate::sim::JOINTS.to_vec());
    let e = err_of(fits_env(&ds));
    assert!(e.contains("observation.state is 6 wide but the environment's is 9 wide (shoulder_pan,"), "{e}");
    assert!(!e.contains('\n'));

    let mut action = crate::sim::JOINTS.to_vec();
    action[5] = "jaw";
    let (ds, _t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), action);
    let e = err_of(fits_env(&ds));
    assert!(e.contains("action names [") && e.contains("at position 5: 'jaw' vs 'gripper'"), "{e}");

    // No names at all: nothing says what the columns are.
    let (mut ds, _t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), crate::sim::JOINTS.to_vec());
    for (k, f) in ds.info.features.0.iter_mut() {
        if k == STATE_KEY {
            f.names = None;
        }
    }
    let e = err_of(fits_env(&ds));
    assert!(e.contains("observation.state declares no component names"), "{e}");

    // No frames at all (files of zero rows read as this).
    let (mut ds, t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), crate::sim::JOINTS.to_vec());
    (ds.state, ds.action) = (Vec::new(), Vec::new());
    let e = err_of(fits_env(&ds));
    assert_eq!(
        e,
        format!("{}: holds no frames, so there is nothing to train on", t.path().join("ds/data").display())
    );
}

/// A box position in millimetres (or a metre scale off by any power of ten up) trained without
/// a word, and its clone reached half as often.
#[test]
fn a_box_position_not_in_metres_does_not_fit() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[10, 10], &[REACH_TASK]);
    fits_env(&read_dataset(&root).unwrap()).unwrap();
    rewrite(&root.join(DATA0), |b| with_state_value(b, 3, 7, 140.0));
    let e = err_of(fits_env(&read_dataset(&root).unwrap()));
    assert!(
        e.ends_with("observation.state[7] 'box_y' reaches 140, past 20 m from the arm's base: the environment's box position is in metres; was this recorded in millimetres? Convert it to metres first"),
        "{e}"
    );
}

/// lerobot refuses an episode of no frames, a feature declared twice (its json keeps the
/// last, this reader the first) and a data file with two columns of one name; all three were
/// read, and trained on.
#[test]
fn what_lerobot_refuses_is_refused() {
    let f = checked(|r| {
        let p = r.join("meta/info.json");
        let text = fs::read_to_string(&p).unwrap();
        let at = text.find("\"features\": {").unwrap() + "\"features\": {".len();
        let dup = r#""action": {"dtype": "float32", "shape": [6], "names": null},"#;
        fs::write(&p, format!("{}{dup}{}", &text[..at], &text[at..])).unwrap();
    });
    assert_finding(only(&f, "info"), Severity::Error, "meta/info.json", "feature 'action' is declared twice");

    let f = checked(|r| {
        rewrite(&r.join(DATA0), |b| {
            let mut fields: Vec<Field> = b.schema().fields().iter().map(|f| f.as_ref().clone()).collect();
            let mut cols = b.columns().to_vec();
            let i = b.schema().index_of("index").unwrap();
            fields.push(fields[i].clone());
            cols.push(cols[i].clone());
            arrow_array::RecordBatch::try_new(Arc::new(arrow_schema::Schema::new(fields)), cols).unwrap()
        })
    });
    assert_finding(only(&f, "read"), Severity::Error, DATA0, "column 'index' appears twice");

    let f = checked(|r| {
        rewrite(&r.join(EPISODES0), |b| {
            let len = b.column_by_name("length").unwrap().as_primitive::<Int64Type>();
            let mut v = len.values().to_vec();
            v[1] = 0;
            let col: Int64Array = v.into();
            replace_column(b, "length", Some((Field::new("length", DataType::Int64, true), Arc::new(col))))
        })
    });
    let x = only(&f, "read");
    assert_finding(
        x,
        Severity::Error,
        EPISODES0,
        "episode 1 has length 0: an episode holds at least one frame",
    );
}

/// A 30 fps recording or another arm's, with the environment's names and widths, trained and
/// deployed silently before: the clone replays at 10 fps, or on a body of other lengths.
#[test]
fn another_rate_or_robot_does_not_fit() {
    let (mut ds, t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), crate::sim::JOINTS.to_vec());
    let info = t.path().join("ds/meta/info.json");
    ds.info.fps = 30;
    assert_eq!(
        err_of(fits_env(&ds)),
        format!(
            "{}: fps is 30 but the environment runs its policy at 10 frames per second; resample the recording to 10 fps first",
            info.display()
        )
    );
    ds.info.fps = 10;
    for other in ["koch_follower", "so100_follower", "aloha"] {
        ds.info.robot_type = Some(other.to_string());
        let e = err_of(fits_env(&ds));
        assert!(e.contains(&format!("robot_type is '{other}' but the environment is the SO-101 arm")), "{e}");
    }
    // What lerobot and people write for this arm, and no robot_type at all (or an empty one,
    // which was refused as "another robot"), fit.
    for same in [Some("so101_follower"), Some("so101"), Some("SO-101"), Some("so_101_leader"), Some(""), None]
    {
        ds.info.robot_type = same.map(String::from);
        fits_env(&ds).unwrap();
    }
}

/// A deterministic sweep of the fuzz target's corruptions (tests/fuzz/ explores further):
/// every file truncated at many lengths and patched at many offsets. Reading and checking
/// must give errors, never a panic; read errors are one line naming a file of the dataset.
#[test]
fn corrupt_bytes_never_panic() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[6, 3], &[REACH_TASK, PUSH_TASK]);
    let files = [
        "data/chunk-000/file-000.parquet",
        "meta/info.json",
        "meta/tasks.parquet",
        EPISODES0,
        "meta/stats.json",
    ];
    let pristine: Vec<Vec<u8>> = files.iter().map(|f| fs::read(root.join(f)).unwrap()).collect();
    let mut tried = 0;
    for (which, file) in files.iter().enumerate() {
        let orig = &pristine[which];
        let mut variants: Vec<Vec<u8>> = Vec::new();
        for k in 0..40 {
            variants.push(orig[..orig.len() * k / 40].to_vec());
            let mut patched = orig.clone();
            let at = (k * 7919 + 13) % orig.len();
            patched[at] ^= 0x5a;
            let at2 = orig.len() - 1 - (k * 31) % orig.len();
            patched[at2] = 0xff;
            variants.push(patched);
        }
        for bytes in variants {
            fs::write(root.join(file), &bytes).unwrap();
            if let Err(e) = read_dataset(&root) {
                let msg = format!("{e:#}");
                assert!(!msg.contains('\n') && msg.contains(root.to_str().unwrap()), "{file}: {msg}");
            }
            for f in check(&root) {
                assert!(!f.to_string().contains('\n'), "{f}");
            }
            tried += 1;
        }
        fs::write(root.join(file), orig).unwrap();
    }
    assert_eq!(tried, 5 * 80);
    assert_eq!(errors_and_warnings(&check(&root)), Vec::<String>::new(), "restored");
}

/// A recording in degrees (lerobot's SO-101 follower default) has the environment's names and
/// trained and deployed silently: a clone of 0.000 with nothing said. Now it is one line naming
/// the column and the value.
#[test]
fn a_dataset_in_degrees_does_not_fit() {
    let (mut ds, t) = loaded_with(crate::sim::OBS_NAMES.to_vec(), crate::sim::JOINTS.to_vec());
    fits_env(&ds).unwrap();
    let data = t.path().join("ds/data");
    let original = ds.action.clone();
    for (k, a) in ds.action.iter_mut().enumerate() {
        if k % ds.action_dim == 1 {
            *a = *a * 57.3 + 20.0;
        }
    }
    let e = err_of(fits_env(&ds));
    assert!(e.starts_with(&format!("{}: action[1] 'shoulder_lift' reaches ", data.display())), "{e}");
    assert!(e.contains("past two full turns (4π)") && e.contains("degrees"), "{e}");
    assert!(!e.contains('\n'), "{e}");
    ds.action = original;
    // The box columns are metres, not joints: the turns rule reads only the six joints, and
    // the box's own rule a position past 20 m.
    ds.state[6] = -15.0;
    fits_env(&ds).unwrap();
    ds.state[ds.state_dim + 4] = 180.0;
    let e = err_of(fits_env(&ds));
    assert!(e.contains("observation.state[4] 'wrist_roll' reaches 180"), "{e}");
}

/// A video feature declared in info.json, with no video_path and no `videos/<key>/...` columns
/// in meta/episodes: lerobot's loader stops with a KeyError, and `dataset check` said
/// "0 errors" (one note). Now each missing piece is an error.
#[test]
fn a_video_feature_lerobot_cannot_find_is_an_error() {
    let video = || -> serde_json::Value {
        serde_json::json!({"dtype": "video", "shape": [48, 64, 3], "names": ["height", "width", "channels"]})
    };
    let f = checked(|r| edit_info(r, |v| v["features"]["observation.images.front"] = video()));
    let errors: Vec<&Finding> = f.iter().filter(|x| x.severity == Severity::Error).collect();
    assert_eq!(errors.len(), 2, "{f:?}");
    assert_finding(
        errors[0],
        Severity::Error,
        EPISODES0,
        "video feature 'observation.images.front' has no videos/observation.images.front/chunk_index, videos/observation.images.front/file_index",
    );
    assert_finding(errors[1], Severity::Error, "meta/info.json", "is video but video_path is null");

    let f = checked(|r| {
        edit_info(r, |v| {
            v["features"]["observation.images.front"] = video();
            v["video_path"] = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4".into();
        })
    });
    let errors: Vec<&Finding> = f.iter().filter(|x| x.severity == Severity::Error).collect();
    assert_eq!(errors.len(), 1, "{f:?}");
    assert_eq!(errors[0].file, EPISODES0);
}
