//! The Rerun recording of a real small run, opened by the rerun CLI from PyPI's rerun-sdk.

use crate::common;

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use course_check::config::RunConfig;
use course_check::eval::{Controller, EpisodeOutcome, Evaluation, evaluate};
use course_check::{expert, pipeline, rerun_log, train};

/// The venv's `rerun` (`COURSE_CHECK_RERUN`, set by `make test`). A missing CLI fails the test;
/// `COURSE_CHECK_SKIP_INTEROP=1` skips it on a machine without one.
fn rerun_cli() -> Option<PathBuf> {
    common::interop_tool("COURSE_CHECK_RERUN", ".native/rerun-venv/bin/rerun", "make rerun")
}

/// Runs the CLI with stdin closed (with no path it would read a stream from stdin) and no
/// analytics; returns stdout, failing with its stderr.
fn rerun(cli: &Path, args: &[&str], file: &Path) -> String {
    let out = Command::new(cli)
        .args(args)
        .arg(file)
        .env("RERUN_ANALYTICS", "0")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "rerun {args:?} failed: {}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// The rerun crate's version from Cargo.lock: the CLI must be the same release.
fn crate_version() -> String {
    let lock = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.lock")).unwrap();
    let key = "name = \"rerun\"\nversion = \"";
    let at = lock.find(key).expect("rerun in Cargo.lock") + key.len();
    lock[at..].split('"').next().unwrap().to_string()
}

#[test]
fn a_small_runs_recording_opens_in_the_rerun_cli_with_its_entities() {
    let Some(cli) = rerun_cli() else { return };
    let version = Command::new(&cli)
        .arg("--version")
        .env("RERUN_ANALYTICS", "0")
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let version = String::from_utf8_lossy(&version.stdout).into_owned();
    assert!(
        version.contains(&format!(" {} ", crate_version())),
        "the rerun CLI is {version:?}, the crate {}: run `make rerun`",
        crate_version()
    );

    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let cfg = RunConfig { demos: 4, epochs: 5, eval_episodes: 3, ..RunConfig::default() };
    let ds = pipeline::record_dataset(&model, &cfg, &dir.path().join("dataset"), &mut |x, y| {
        Ok(expert::target(x, y))
    })
    .unwrap();
    let trained = train::train(&ds, &pipeline::train_config(&cfg)).unwrap();
    // Real losses of this training, one row each: until train::Trained carries the loss of
    // every optimiser step, the per-epoch means stand in for them.
    let losses = trained.epoch_loss.clone();
    assert_eq!(losses.len(), cfg.epochs);
    let (n, steps, tol) = (cfg.eval_episodes, cfg.steps, cfg.success_tol);
    let clone =
        evaluate(&model, &Controller::Clone { policy: &trained.policy, obs_swap: false }, n, steps, tol)
            .unwrap();
    let swapped =
        evaluate(&model, &Controller::Clone { policy: &trained.policy, obs_swap: true }, n, steps, tol)
            .unwrap();

    let rrd = dir.path().join("viz/run.rrd");
    rerun_log::write_run(&rrd, &losses, &clone, &swapped, tol).unwrap();
    assert!(rrd.is_file());
    let leftovers: Vec<_> = std::fs::read_dir(rrd.parent().unwrap())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n != "run.rrd")
        .collect();
    assert!(leftovers.is_empty(), "temp files left beside the recording: {leftovers:?}");

    rerun(&cli, &["rrd", "verify"], &rrd);
    let printed = rerun(&cli, &["rrd", "print"], &rrd);
    eprintln!("{printed}");
    let entities: Vec<String> = chunks(&printed).into_iter().map(|(e, _)| e).collect();
    for entity in [
        "/policy/loss/train".to_string(),
        "/eval/clone/episode_0/tip".to_string(),
        format!("/eval/clone/episode_{}/box", n - 1),
        "/eval/obs_swap/episode_0/tip".to_string(),
        format!("/eval/obs_swap/episode_{}/box", n - 1),
        "/eval/clone/success".to_string(),
    ] {
        assert!(entities.contains(&entity), "{entity} missing from `rerun rrd print`:\n{printed}");
    }
    let episodes = |under: &str| {
        let tips: BTreeSet<&String> =
            entities.iter().filter(|e| e.starts_with(under) && e.ends_with("/tip")).collect();
        tips.len()
    };
    assert_eq!(episodes("/eval/clone/"), n, "one clone tip strip per evaluated episode");
    assert_eq!(episodes("/eval/obs_swap/"), n, "one obs_swap tip strip per evaluated episode");
    assert_eq!(loss_rows(&cli, &rrd), losses.len(), "loss rows in the recording");
    // The tip over the `frame` timeline: reset plus one point per env step.
    let tip_now: usize = chunks(&printed)
        .iter()
        .filter(|(e, _)| e == "/eval/obs_swap/episode_0/tip_now")
        .map(|(_, r)| r)
        .sum();
    assert_eq!(tip_now, steps + 1);
}

/// (entity, rows) of each chunk in `rerun rrd print`'s summary, whose lines read
/// `Chunk(id) with 236 rows (7.0 KiB) - /policy/loss/train - data columns: [Scalars:scalars]`.
fn chunks(printed: &str) -> Vec<(String, usize)> {
    printed
        .lines()
        .filter(|l| l.starts_with("Chunk("))
        .map(|l| {
            let rows =
                l.split(" with ").nth(1).and_then(|r| r.split(' ').next()).and_then(|r| r.parse().ok());
            let entity = l.split(" - ").nth(1);
            match (entity, rows) {
                (Some(e), Some(r)) => (e.to_string(), r),
                _ => panic!("unexpected `rerun rrd print` line: {l}"),
            }
        })
        .collect()
}

/// Rows of `policy/loss/train` over all its chunks (the batcher may split a series).
fn loss_rows(cli: &Path, rrd: &Path) -> usize {
    chunks(&rerun(cli, &["rrd", "print"], rrd))
        .iter()
        .filter(|(e, _)| e == "/policy/loss/train")
        .map(|(_, r)| r)
        .sum()
}

fn outcome(e: u64, success: bool) -> EpisodeOutcome {
    let tip = vec![[0.2, 0.0, 0.2], [0.25, 0.02, 0.1], [0.28, 0.05, 0.03]];
    let final_distance = if success { 0.01 } else { 0.2 };
    EpisodeOutcome {
        env_seed: 10_000 + e,
        box_pos: [0.28, 0.05, 0.03],
        distance: vec![0.3, 0.1, final_distance],
        tip,
        final_distance,
        success,
    }
}

#[test]
fn an_unwritable_path_is_one_line_naming_it_and_leaves_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let eval = Evaluation { rate: 0.5, episodes: vec![outcome(0, true), outcome(1, false)] };
    // The parent "folder" is a file, so neither the folder nor the recording can be made.
    let blocker = dir.path().join("not-a-folder");
    std::fs::write(&blocker, b"x").unwrap();
    let rrd = blocker.join("run.rrd");
    let err = rerun_log::write_run(&rrd, &[1.0, 0.5], &eval, &eval, 0.08).unwrap_err();
    let msg = format!("{err:#}");
    assert!(msg.contains(&rrd.display().to_string()), "{msg}");
    assert!(!msg.contains('\n'), "{msg}");
    assert_eq!(std::fs::read(&blocker).unwrap(), b"x");
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
}

#[test]
fn a_second_recording_replaces_the_first_whole() {
    let dir = tempfile::tempdir().unwrap();
    let eval = Evaluation { rate: 0.5, episodes: vec![outcome(0, true), outcome(1, false)] };
    let rrd = dir.path().join("run.rrd");
    rerun_log::write_run(&rrd, &[1.0, 0.5], &eval, &eval, 0.08).unwrap();
    // `--rerun` replaces only a recording of ours: this one is.
    assert!(rerun_log::is_ours(&rrd));
    let first = std::fs::metadata(&rrd).unwrap().len();
    let losses: Vec<f64> = (0..500).map(|i| 1.0 / (1.0 + i as f64)).collect();
    rerun_log::write_run(&rrd, &losses, &eval, &eval, 0.08).unwrap();
    assert!(std::fs::metadata(&rrd).unwrap().len() > first);
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "temp files left behind");
    if let Some(cli) = rerun_cli() {
        rerun(&cli, &["rrd", "verify"], &rrd);
        assert_eq!(loss_rows(&cli, &rrd), 500);
    }
}

/// A `--rerun` file inside `--out` was written into the old run folder, which the run then
/// swapped out and deleted: "wrote out/run/run.rrd" for a file that was gone. A folder named as
/// the recording failed only after the whole run. Both are now refused before any recording,
/// and the previous run is kept as it was.
#[test]
fn a_recording_inside_the_run_folder_or_at_a_folder_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let cfg = RunConfig { demos: 2, epochs: 1, eval_episodes: 2, ..RunConfig::default() };
    let out = dir.path().join("run");
    let run = |rrd: &Path| {
        let expert = &mut |x: f64, y: f64| Ok(expert::target(x, y));
        let extras = pipeline::Extras { rerun: Some(rrd), ..Default::default() };
        pipeline::run_from(&cfg, &model, "ref", &out, pipeline::Data::Record(expert), extras, &mut |_| {})
    };
    run(&dir.path().join("first.rrd")).unwrap();
    let before = std::fs::read(out.join("metrics.json")).unwrap();

    let inside = out.join("run.rrd");
    let err = format!("{:#}", run(&inside).err().expect("a recording inside --out is refused"));
    assert!(err.contains("lies inside --out"), "{err}");
    assert!(!inside.exists());
    let folder = dir.path().join("viz");
    std::fs::create_dir(&folder).unwrap();
    let err = format!("{:#}", run(&folder).err().expect("a folder as the recording is refused"));
    assert!(err.contains("is a folder"), "{err}");
    assert_eq!(std::fs::read(out.join("metrics.json")).unwrap(), before, "the previous run is kept");
}
