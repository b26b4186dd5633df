//! `course-check ch5.8`: claims judged from real runs; failures exit non-zero with the claim,
//! the seed, the figure and the threshold; report.json's shape is pinned.

use crate::common;

use std::process::Command;

fn ch58(out: &std::path::Path, extra: &[&str]) -> std::process::Output {
    Command::new(common::bin())
        .arg("ch5.8")
        .arg("--mirror")
        .arg(common::mirror())
        .arg("--cache")
        .arg(out.join("cache"))
        .arg("--out")
        .arg(out.join("report"))
        .args(extra)
        .output()
        .unwrap()
}

/// Every number replaced by its kind, so the snapshot pins structure, not measurements.
fn shape(v: &serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match v {
        Value::Number(_) => Value::String("<number>".into()),
        Value::Bool(_) => Value::String("<bool>".into()),
        Value::String(_) => Value::String("<string>".into()),
        Value::Array(items) => Value::Array(items.iter().take(1).map(shape).collect()),
        Value::Object(map) => Value::Object(map.iter().map(|(k, v)| (k.clone(), shape(v))).collect()),
        other => other.clone(),
    }
}

#[test]
fn a_weak_clone_fails_direction_naming_claim_seed_figure_and_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let out = ch58(dir.path(), &["--seeds", "0,1", "--demos", "2", "--epochs", "1", "--eval-episodes", "10"]);
    let err = String::from_utf8_lossy(&out.stderr);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{err}");
    let line =
        err.lines().find(|l| l.contains("claim 'direction' failed")).unwrap_or_else(|| panic!("{err}"));
    assert!(line.contains("seed 0: clone"), "{line}");
    assert!(line.contains("clone >= 0.9"), "{line}");

    // The report says the same, per seed and per claim.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report/report.json")).unwrap())
            .unwrap();
    assert_eq!(report["passed"], false);
    let direction = report["claims"].as_array().unwrap().iter().find(|c| c["id"] == "direction").unwrap();
    assert_eq!(direction["verdict"], "failed");
    assert_eq!(report["per_seed"].as_array().unwrap().len(), 2);
    // The registry's named runs are made on the first seed only.
    let runs =
        |i: usize| report["per_seed"][i]["runs"].as_object().unwrap().keys().cloned().collect::<Vec<_>>();
    assert_eq!(runs(0), ["obs_swap", "raw", "repeat"]);
    assert!(report["per_seed"][0]["runs"]["obs_swap"]["final_loss"].is_number());
    assert!(runs(1).is_empty());
    assert!(dir.path().join("report/seed-0-raw/metrics.json").is_file());

    // Nothing computed twice. Four runs share (the repeat makes its own), five evaluations
    // each: the no-op and the expert are made once for both seeds, the random baseline once a
    // seed, the clone clean and swapped by each seed and by the raw run; the obs_swap run
    // deploys seed 0's very weights, so all it evaluates is taken, like the raw run's baselines.
    // The raw run's demos are the seed-0 clean run's (whichever records first); the obs_swap
    // run records again, as its claim compares training from a recording made again, and the
    // repeat makes everything.
    assert!(
        stdout.contains(
            "10 evaluations made, 10 taken from a run that had made the same one (same inputs); 2 recordings made, 1 taken likewise"
        ),
        "{stdout}"
    );
    // Pooled, an evaluation made on both seeds counts once.
    let pooled = &report["pooled"];
    let episodes = |k: &str| pooled[format!("{k}_episodes")].as_u64().unwrap();
    assert_eq!(
        ["clone", "noop", "random", "expert", "obs_swap_clone"].map(episodes),
        [20, 10, 20, 10, 20],
        "{pooled}"
    );
    // What a run took from another is what it makes alone: the same metrics.json, to the bit.
    let without_seconds = |p: std::path::PathBuf| {
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap();
        v.as_object_mut().unwrap().remove("seconds");
        v
    };
    for (name, flags) in [("obs_swap", ["--break", "obs_swap"]), ("raw", ["--loss", "raw"])] {
        let alone = dir.path().join(format!("alone-{name}"));
        let out = Command::new(common::bin())
            .args(["run", "--seed", "0", "--demos", "2", "--epochs", "1", "--eval-episodes", "10"])
            .args(flags)
            .arg("--mirror")
            .arg(common::mirror())
            .arg("--cache")
            .arg(dir.path().join("cache"))
            .arg("--out")
            .arg(&alone)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(
            without_seconds(dir.path().join(format!("report/seed-0-{name}/metrics.json"))),
            without_seconds(alone.join("metrics.json")),
            "the check's {name} run"
        );
    }
}

#[test]
fn the_default_check_passes_and_a_planted_threshold_fails_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = ch58(dir.path(), &["--seeds", "0"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("all gating claims held"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("report/report.json")).unwrap())
            .unwrap();
    let verdict = |id: &str| {
        report["claims"].as_array().unwrap().iter().find(|c| c["id"] == id).unwrap()["verdict"].clone()
    };
    for id in
        ["direction", "obs-swap-loss-unchanged", "obs-swap-collapses", "expert-reaches", "deterministic"]
    {
        assert_eq!(verdict(id), "held", "{id}: {stdout}");
    }
    // Measured, not asserted: whichever way it comes out, it is never a gate.
    assert!(
        verdict("normalised-loss-matters") == "held"
            || verdict("normalised-loss-matters") == "not-reproduced"
    );
    assert!(dir.path().join("report/seed-0/rollouts.json").is_file());
    insta::with_settings!({ snapshot_path => "../../golden", prepend_module_to_snapshot => false }, {
        insta::assert_json_snapshot!("ch58__report_shape", shape(&report));
    });

    // The same measurements against a registry whose threshold they do not meet (one no rate
    // can meet, such as 1.01, is refused with the registry): the no-op's rate held to 0.95.
    let registry = dir.path().join("planted.json");
    let text =
        std::fs::read_to_string(std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("checks/ch5.8.json"))
            .unwrap()
            .replace("\"rate\": \"expert\"", "\"rate\": \"noop\"");
    std::fs::write(&registry, text).unwrap();
    let out = ch58(dir.path(), &["--seeds", "0", "--registry", registry.to_str().unwrap(), "--epochs", "30"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("claim 'expert-reaches' failed: seed 0: noop 0.000 < 0.95 (threshold: noop >= 0.95"),
        "{err}"
    );
}

#[test]
fn bad_flags_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = ch58(dir.path(), &["--seeds", "0", "--epochs", "0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2));
    assert!(err.contains("--epochs must be at least 1"), "{err}");
    assert!(!err.contains("panicked"));
    // A seed listed twice: one line, before the header a check prints.
    let out = ch58(dir.path(), &["--seeds", "0,0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(err.trim_end(), "error: --seeds lists seed 0 twice");
    let out = ch58(dir.path(), &["--seeds", "9999"]);
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("held-out"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A wall-clock row is the tier's own hardware: a machine cannot record another tier's.
    let here = course_check::wallclock::detect_tier();
    let other = if here == "4090" { "t4" } else { "4090" };
    let fresh = tempfile::tempdir().unwrap();
    let out = ch58(fresh.path(), &["--tier", other, "--record-wallclock"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(err.contains(&format!("records this machine's tier ({here}), not --tier {other}")), "{err}");
    assert!(!fresh.path().join("cache").exists(), "fetched before refusing");
    // One line, exit 2, and nothing fetched or written.
    let refused_up_front = |args: &[&str], said: &str| {
        let out = ch58(fresh.path(), args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(err.trim_end(), said);
        assert!(!fresh.path().join("cache").exists() && !fresh.path().join("report").exists());
    };
    // Other settings than the chapter's: refused before the check, not after it (before, the
    // whole check ran and wrote report.json first).
    refused_up_front(
        &["--epochs", "5", "--record-wallclock"],
        "error: --record-wallclock records the chapter's default settings only; drop the config flags",
    );
    // Other seeds than the chapter's: the row would be a check the chapter never made (before,
    // it printed "not ch5.8's own check" and then recorded its time).
    refused_up_front(
        &["--seeds", "3", "--record-wallclock"],
        "error: --record-wallclock records the chapter's own check, over its seeds [0, 1, 2, 3, 4]; drop --seeds 3",
    );
    // Another Menagerie ref than the chapter's: the row was recorded over the measured one
    // after a note that this was not the chapter's own check.
    refused_up_front(
        &["--menagerie-ref", "deadbeef", "--record-wallclock"],
        "error: --record-wallclock records the chapter's own check, at its menagerie ref 191a7ba5e6d5ca0af05303bf725a644bcceffb0c; drop --menagerie-ref deadbeef",
    );
    // Sizes past any lesson's are refused before anything runs, not an abort on an allocation
    // or the OOM killer halfway.
    refused_up_front(
        &["--eval-episodes", "1000000000000"],
        "error: --eval-episodes 1000000000000 is more than this checker runs (at most 100000)",
    );
    // clap's own range message for --jobs 0 named 18446744073709551615.
    let out = ch58(fresh.path(), &["--jobs", "0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert_eq!(
        err.lines().next().unwrap(),
        "error: invalid value '0' for '--jobs <JOBS>': give a whole number of runs at once, at least 1"
    );
    // Past 2^63 the batch turned negative on its way to libtorch, which panicked after the
    // whole recording.
    refused_up_front(
        &["--batch-size", "18446744073709551615"],
        "error: --batch-size 18446744073709551615 is more than this checker runs (at most 5000000)",
    );
    refused_up_front(
        &["--hidden-dim", "100000000"],
        "error: --hidden-dim 100000000 is more than this checker runs (at most 8192)",
    );
    refused_up_front(
        &["--eval-episodes", "100000", "--steps", "10000"],
        "error: --eval-episodes 100000 x --steps 10000 is 1000000000 frames to evaluate per policy, more than this checker holds (at most 5000000)",
    );
    refused_up_front(
        &["--demos", "9000", "--steps", "9000"],
        "error: --demos 9000 x --steps 9000 is 81000000 frames to record, more than this checker holds (at most 5000000)",
    );
}

/// A GPU tier's row holds GPU time. On a machine whose nvidia-smi names a 4090 (a stand-in
/// here) the check trains on CUDA by default and says, before anything runs, that libtorch
/// has no CUDA device; and a check told to train on the CPU does not record the 4090's row
/// (before, every run trained on the CPU, so a 4090 machine recorded CPU seconds as its own).
#[test]
fn a_gpu_tier_records_only_time_trained_on_its_gpu() {
    let fake = tempfile::tempdir().unwrap();
    let smi = fake.path().join("nvidia-smi");
    std::fs::write(&smi, "#!/bin/sh\necho 'GPU 0: NVIDIA GeForce RTX 4090 (UUID: GPU-0)'\n").unwrap();
    std::fs::set_permissions(&smi, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let path = format!("{}:{}", fake.path().display(), std::env::var("PATH").unwrap_or_default());
    let csv = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("chapters/ch5.8_real_loop/wallclock.csv");
    let before = std::fs::read(&csv).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let run = |extra: &[&str]| {
        let mut cmd = Command::new(common::bin());
        cmd.env("PATH", &path).arg("ch5.8").arg("--mirror").arg(common::mirror());
        cmd.arg("--cache").arg(dir.path().join("cache")).arg("--out").arg(dir.path().join("report"));
        let out = cmd.args(extra).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{extra:?}: {}", String::from_utf8_lossy(&out.stderr));
        String::from_utf8_lossy(&out.stderr).trim_end().to_string()
    };
    assert_eq!(
        run(&["--record-wallclock"]),
        "error: tier '4090' (detected) trains on cuda, and libtorch finds no cuda device on this machine; check another tier (--tier) or give --device cpu"
    );
    assert_eq!(
        run(&["--record-wallclock", "--device", "cpu"]),
        "error: --record-wallclock: tier '4090' records time trained on cuda, and this check would train on cpu; drop --device (a check trains on its tier's device)"
    );
    assert_eq!(
        run(&["--device", "cuda"]),
        "error: --device cuda: libtorch finds no cuda device on this machine; train on the CPU (--device cpu)"
    );
    assert_eq!(std::fs::read(&csv).unwrap(), before, "wallclock.csv untouched");
    assert!(
        !dir.path().join("cache").exists() && !dir.path().join("report").exists(),
        "work done before refusing"
    );
}

/// A copy of the course's sources, chapters and registries, to edit.
fn course_copy() -> tempfile::TempDir {
    let course = tempfile::tempdir().unwrap();
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    for dir in ["src", "chapters", "checks"] {
        common::copy_dir(&manifest.join(dir), &course.path().join(dir));
    }
    std::fs::copy(manifest.join("course.toml"), course.path().join("course.toml")).unwrap();
    course
}

/// `course-check ch5.8 --record-wallclock` in the course at `root`.
fn record_wallclock(root: &std::path::Path) -> std::process::Output {
    Command::new(common::bin())
        .current_dir(root)
        .env_remove("COURSE_CHECK_ROOT")
        .args(["ch5.8", "--record-wallclock", "--mirror"])
        .arg(common::mirror())
        .output()
        .unwrap()
}

/// A wallclock.csv that `--record-wallclock` could not rewrite (a row of a tier the chapter no
/// longer has) is said before the check runs: before, the check ran whole, wrote report.json,
/// and only then refused to record.
#[test]
fn record_wallclock_refuses_a_stale_file_before_running() {
    let course = course_copy();
    let csv = course.path().join("chapters/ch5.8_real_loop/wallclock.csv");
    let mut text = std::fs::read_to_string(&csv).unwrap();
    text.push_str("a100,1.50,2026-12-01,abc1234,Some GPU,8\n");
    let stale_line = text.lines().count();
    std::fs::write(&csv, &text).unwrap();
    let out = record_wallclock(course.path());
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&format!("wallclock.csv:{stale_line}: tier 'a100' is not one of the chapter's tiers"))
            && err.trim_end().ends_with("; nothing run")
            && err.trim_end().lines().count() == 1,
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), text, "the file is untouched");
    let made: Vec<_> = std::fs::read_dir(course.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(made.len(), 4, "nothing but the copied course: {made:?}");
}

/// A check that failed records no row: before, the row was written and then the verdict said
/// CHECK FAILED. (The chapter here is cut to one seed and small settings, its own settings.)
#[test]
fn a_failed_check_records_no_wallclock_row() {
    let course = course_copy();
    let toml = course.path().join("chapters/ch5.8_real_loop/chapter.toml");
    let text = std::fs::read_to_string(&toml).unwrap().replace("seeds = [0, 1, 2, 3, 4]", "seeds = [0]");
    std::fs::write(&toml, format!("{text}demos = 8\nepochs = 30\neval_episodes = 6\n")).unwrap();
    let registry = course.path().join("checks/ch5.8.json");
    let claims =
        std::fs::read_to_string(&registry).unwrap().replace("\"rate\": \"expert\"", "\"rate\": \"noop\"");
    std::fs::write(&registry, claims).unwrap();
    let csv = course.path().join("chapters/ch5.8_real_loop/wallclock.csv");
    let before = std::fs::read_to_string(&csv).unwrap();
    let out = record_wallclock(course.path());
    let (stdout, err) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert_eq!(out.status.code(), Some(1), "{stdout}{err}");
    assert!(err.contains("expert-reaches"), "{err}");
    assert!(
        stdout.contains(
            "not recorded: a check that failed times no row of chapters/ch5.8_real_loop/wallclock.csv"
        ),
        "{stdout}"
    );
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), before, "the row stays");
}

/// report.json without what differs between machines and schedules: timings and job counts.
fn without_timings(mut v: serde_json::Value) -> serde_json::Value {
    let o = v.as_object_mut().unwrap();
    o.remove("seconds");
    o.remove("jobs");
    for s in o["per_seed"].as_array_mut().unwrap() {
        let s = s.as_object_mut().unwrap();
        s.remove("seconds");
        // A metrics.json holds its run's seconds, so its digest is a timing too; the
        // rollouts' digests stay.
        s["files"].as_object_mut().unwrap().retain(|name, _| !name.ends_with("/metrics.json"));
    }
    v
}

#[test]
fn two_shards_merged_give_the_single_machine_report() {
    let dir = tempfile::tempdir().unwrap();
    let small = ["--demos", "4", "--epochs", "30", "--eval-episodes", "4"];
    let cache = dir.path().join("cache");
    let check = |out: &std::path::Path, extra: &[&str]| {
        Command::new(common::bin())
            .arg("ch5.8")
            .args(["--seeds", "0,1,2"])
            .args(small)
            .args(extra)
            .arg("--mirror")
            .arg(common::mirror())
            .arg("--cache")
            .arg(&cache)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let whole = check(&dir.path().join("whole"), &[]);
    let (s1, s2) = (dir.path().join("shard-1"), dir.path().join("shard-2"));
    for (shard, out) in [("1/2", &s1), ("2/2", &s2)] {
        let r = check(out, &["--shard", shard]);
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        assert!(String::from_utf8_lossy(&r.stdout).starts_with(&format!("shard {shard}: measured seeds")));
    }
    let merge_with = |shards: &[&std::path::Path], out: &str, settings: &[&str]| {
        Command::new(common::bin())
            .arg("merge")
            .args(shards)
            .args(settings)
            .arg("--out")
            .arg(dir.path().join(out))
            .output()
            .unwrap()
    };
    let given: Vec<&str> = small.iter().copied().chain(["--seeds", "0,1,2"]).collect();
    let merge = |shards: &[&std::path::Path], out: &str| merge_with(shards, out, &given);
    let merged = merge(&[&s2, &s1], "merged");
    assert_eq!(merged.status.code(), whole.status.code(), "{}", String::from_utf8_lossy(&merged.stderr));
    // Shards ran apart: the summary gives the slowest shard, not one wall time and job count.
    let said = String::from_utf8_lossy(&merged.stdout);
    assert!(said.contains("merged from shards, the slowest took"), "{said}");
    // A green at small settings over three seeds says it is not the chapter's, check and merge.
    for out in [&whole.stdout, &merged.stdout] {
        let said = String::from_utf8_lossy(out);
        assert!(said.contains("note: this is not ch5.8's own check, and `page ch5.8` will not render it: it covers seeds [0, 1, 2], not the chapter's [0, 1, 2, 3, 4]"), "{said}");
    }
    let read = |p: std::path::PathBuf| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    let (a, b) = (read(dir.path().join("whole/report.json")), read(dir.path().join("merged/report.json")));
    assert_eq!(without_timings(a), without_timings(b));
    assert!(dir.path().join("merged/seed-1/rollouts.json").is_file());
    assert!(dir.path().join("merged/seed-0-repeat/metrics.json").is_file());

    // A note inside one of the report's run folders is someone's: refused, not deleted with
    // the old report (before, only the folder's top level was looked at).
    std::fs::write(dir.path().join("whole/seed-1/dataset/notes.txt"), "mine").unwrap();
    let r = check(&dir.path().join("whole"), &[]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("holds seed-1/dataset/notes.txt, which a course-check report folder never writes"),
        "{err}"
    );
    assert_eq!(std::fs::read_to_string(dir.path().join("whole/seed-1/dataset/notes.txt")).unwrap(), "mine");
    std::fs::remove_file(dir.path().join("whole/seed-1/dataset/notes.txt")).unwrap();

    // A missing shard or one given twice is named, and no report is written.
    let r = merge(&[&s1], "partial");
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("no shard measured seed 1"), "{err}");
    let r = merge(&[&s1, &s1], "twice");
    assert!(String::from_utf8_lossy(&r.stderr).contains("more than one shard"));
    assert!(!dir.path().join("partial").exists() && !dir.path().join("twice").exists());
    let r = check(&dir.path().join("s9"), &["--shard", "3/2"]);
    assert!(String::from_utf8_lossy(&r.stderr).contains("'3/2' is not a shard like 1/3"));

    // The merger states the settings: shards made with others than the chapter's (or than
    // the flags given) are refused, naming the setting.
    let refused = |r: std::process::Output, needle: &str| {
        let err = String::from_utf8_lossy(&r.stderr).into_owned();
        assert_eq!(r.status.code(), Some(2), "expected {needle:?}: {err}");
        assert!(err.contains(needle), "{needle:?} not in: {err}");
        assert_eq!(err.lines().count(), 1, "{err}");
    };
    // A check and a shard share the default folder: each names what the other left there.
    refused(
        check(&s1, &[]),
        "shard-1 holds a shard of `check --shard` (shard.json); give this check another --out",
    );
    refused(
        check(&dir.path().join("whole"), &["--shard", "1/2"]),
        "whole holds a whole check's report (report.json)",
    );
    assert!(s1.join("shard.json").is_file() && dir.path().join("whole/report.json").is_file());
    refused(
        merge_with(&[&s1, &s2], "chapter", &["--seeds", "0,1,2"]),
        "with any settings flags given to merge): demos 4, not 64",
    );
    // Shards of a check over fewer seeds than the chapter's are refused unless merge is told.
    refused(
        merge_with(&[&s1, &s2], "seeds", &small),
        "belongs to a check over seeds [0, 1, 2], not [0, 1, 2, 3, 4] (give merge the --seeds",
    );
    refused(
        merge_with(&[&s1, &s2], "epochs", &["--demos", "4", "--eval-episodes", "4", "--seeds", "0,1,2"]),
        "epochs 30, not 300",
    );
    // A report folder holding something a report never writes is not replaced.
    std::fs::write(dir.path().join("merged/NOTES.txt"), "mine").unwrap();
    refused(
        merge(&[&s1, &s2], "merged"),
        "merged holds NOTES.txt, which a course-check report folder never writes",
    );
    assert_eq!(std::fs::read_to_string(dir.path().join("merged/NOTES.txt")).unwrap(), "mine");
    // A merge never lands inside, or on top of, its own inputs.
    refused(merge(&[&s1, &s2], "shard-1/seed-0/merged"), "would sit inside the shard folder");
    refused(merge(&[&s1, &s2], "shard-2"), "would replace the shard folder");

    // Figures are taken from the run folders, not from shard.json alone: an edited shard.json
    // and a seed folder swapped for another seed's are both named.
    let tampered = dir.path().join("tampered");
    common::copy_dir(&s1, &tampered);
    let shard_json = tampered.join("shard.json");
    let mut doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&shard_json).unwrap()).unwrap();
    let clone = doc["per_seed"][0]["clean"]["clone"].as_f64().unwrap();
    doc["per_seed"][0]["clean"]["clone"] =
        serde_json::json!(if clone >= 0.5 { clone - 0.5 } else { clone + 0.5 });
    std::fs::write(&shard_json, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    refused(merge(&[&tampered, &s2], "t1"), "figures for seed 0 are not what its run folders hold");
    let swapped = dir.path().join("swapped");
    common::copy_dir(&s1, &swapped);
    std::fs::remove_dir_all(swapped.join("seed-0")).unwrap();
    common::copy_dir(&s2.join("seed-1"), &swapped.join("seed-0"));
    refused(merge(&[&swapped, &s2], "t2"), "is not the metrics of seed 0: seed 1, not 0");
    // A file the figures do not hold but the page draws (the obs_swap run's loss curve).
    let curve = dir.path().join("curve");
    common::copy_dir(&s1, &curve);
    let m = curve.join("seed-0-obs_swap/metrics.json");
    let text = std::fs::read_to_string(&m).unwrap();
    let mut doc: serde_json::Value = serde_json::from_str(&text).unwrap();
    doc["epoch_loss"][0] = serde_json::json!(doc["epoch_loss"][0].as_f64().unwrap() * 50.0);
    std::fs::write(&m, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    refused(
        merge(&[&curve, &s2], "t3"),
        "seed-0-obs_swap/metrics.json is not the file the shard's check wrote",
    );
    // A replay taken out of a shard, its digest with it.
    let dropped = dir.path().join("dropped");
    common::copy_dir(&s2, &dropped);
    std::fs::remove_file(dropped.join("seed-1/rollouts.json")).unwrap();
    let shard = dropped.join("shard.json");
    let mut doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&shard).unwrap()).unwrap();
    for s in doc["per_seed"].as_array_mut().unwrap() {
        s["files"].as_object_mut().unwrap().remove("seed-1/rollouts.json");
    }
    std::fs::write(&shard, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    refused(merge(&[&s1, &dropped], "t5"), "seed-1/rollouts.json, which every run writes");
    // A shard's run measured with another MuJoCo (a CI matrix machine set up otherwise).
    let natives = dir.path().join("natives");
    common::copy_dir(&s1, &natives);
    let m = natives.join("seed-0-obs_swap/metrics.json");
    let mut doc: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&m).unwrap()).unwrap();
    doc["versions"]["mujoco"] = serde_json::json!("3.16.0");
    std::fs::write(&m, serde_json::to_string_pretty(&doc).unwrap()).unwrap();
    refused(merge(&[&natives, &s2], "t4"), "MuJoCo 3.16.0");
    refused(merge(&[&natives, &s2], "t4"), "one check's runs share one build and its libraries");
    for out in ["chapter", "seeds", "epochs", "t1", "t2", "t3", "t4", "t5"] {
        assert!(!dir.path().join(out).exists(), "{out} was written");
    }
    // A check's seeds come from --seeds; a --seed it would ignore is refused.
    refused(check(&dir.path().join("s7"), &["--seed", "7"]), "--seed 7 is `run`'s");
}
