//! The command line as the chapter spells it.

use crate::common;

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

/// The smallest run there is, into `dir/run`, with one output flag.
fn tiny_run(dir: &std::path::Path, flag: &str) -> std::process::Output {
    std::process::Command::new(common::bin())
        .args(["run", flag, "--demos", "2", "--epochs", "1", "--eval-episodes", "2", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.join("cache"))
        .arg("--out")
        .arg(dir.join("run"))
        .output()
        .unwrap()
}

#[test]
fn json_prints_the_metrics_alone_and_quiet_prints_no_progress() {
    let dir = tempfile::tempdir().unwrap();
    let out = tiny_run(dir.path(), "--json");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let printed: serde_json::Value =
        serde_json::from_slice(&out.stdout).expect("stdout is one JSON document");
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("run/metrics.json")).unwrap()).unwrap();
    assert_eq!(printed, on_disk);
    assert!(printed["clone_success_rate"].is_number());
    assert!(out.stderr.is_empty(), "{}", String::from_utf8_lossy(&out.stderr));

    let quiet = tiny_run(dir.path(), "--quiet");
    assert!(quiet.status.success() && quiet.stderr.is_empty(), "{}", String::from_utf8_lossy(&quiet.stderr));
    assert!(String::from_utf8_lossy(&quiet.stdout).starts_with("seed 0: clone"));
}

#[test]
fn an_unknown_break_is_a_usage_error_listing_the_choice() {
    let out = std::process::Command::new(common::bin()).args(["run", "--break", "wires"]).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("possible values: obs_swap"));
}

/// A device libtorch cannot reach here is one line before anything is fetched or written;
/// a run says in its metrics.json where it trained.
#[test]
fn a_device_this_machine_lacks_is_refused_up_front() {
    let dir = tempfile::tempdir().unwrap();
    for device in ["cuda", "mps"] {
        let out = small_run(dir.path(), "run", &["--device", device]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert_eq!(
            err.trim_end(),
            format!(
                "error: --device {device}: libtorch finds no {device} device on this machine; train on the CPU (--device cpu)"
            )
        );
    }
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0, "nothing fetched or written");
}

fn small_run(dir: &std::path::Path, out: &str, extra: &[&str]) -> std::process::Output {
    std::process::Command::new(common::bin())
        .args(["run", "--quiet", "--demos", "6", "--epochs", "30", "--eval-episodes", "6", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.join("cache"))
        .arg("--out")
        .arg(dir.join(out))
        .args(extra)
        .output()
        .unwrap()
}

/// `small_run`'s evaluation without its recording and training flags, which `--policy` refuses.
fn deploy_run(
    dir: &std::path::Path,
    out: &str,
    policy: &std::path::Path,
    extra: &[&str],
) -> std::process::Output {
    std::process::Command::new(common::bin())
        .args(["run", "--quiet", "--eval-episodes", "6", "--mirror"])
        .arg(common::mirror())
        .arg("--cache")
        .arg(dir.join("cache"))
        .arg("--out")
        .arg(dir.join(out))
        .arg("--policy")
        .arg(policy)
        .args(extra)
        .output()
        .unwrap()
}

fn metrics_of(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap()
}

#[test]
fn a_run_exports_onnx_and_deploying_that_file_gives_the_same_rates() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("run.rrd");
    let first = small_run(dir.path(), "trained", &["--rerun", rrd.to_str().unwrap()]);
    assert!(first.status.success(), "{}", String::from_utf8_lossy(&first.stderr));
    assert!(rrd.is_file() && std::fs::metadata(&rrd).unwrap().len() > 1000, "the .rrd is written");
    let onnx = dir.path().join("trained/bc_policy.onnx");
    assert!(onnx.is_file());

    let deployed = deploy_run(dir.path(), "deployed", &onnx, &[]);
    assert!(deployed.status.success(), "{}", String::from_utf8_lossy(&deployed.stderr));
    let (a, b) = (metrics_of(&dir.path().join("trained")), metrics_of(&dir.path().join("deployed")));
    assert_eq!(a["config"]["device"], "cpu", "where it trained: {}", a["config"]);
    for key in
        ["clone_success_rate", "obs_swap_clone_success_rate", "noop_success_rate", "random_success_rate"]
    {
        assert_eq!(a[key], b[key], "{key}");
    }
    assert_eq!(b["final_train_loss"], serde_json::Value::Null, "nothing was trained");
    assert_eq!(b["policy_file"], onnx.to_str().unwrap());
    // What was deployed is named by its bytes too, not by a path alone.
    let sha = course_check::files::sha256_hex(&std::fs::read(&onnx).unwrap());
    assert_eq!(b["policy_sha256"], sha.as_str());
    assert!(a.get("policy_sha256").is_none() && a.get("trained_on_sha256").is_none(), "{a}");
    assert!(!dir.path().join("deployed/dataset").exists());
    let stdout = String::from_utf8_lossy(&deployed.stdout);
    assert!(stdout.contains("nothing was recorded or trained"), "{stdout}");

    // A file that is not ONNX is named, in one line.
    let bad = deploy_run(dir.path(), "bad", &dir.path().join("trained/metrics.json"), &[]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(err.contains("metrics.json is not an ONNX model") && err.lines().count() == 1, "{err}");
    // Recording and training flags do nothing with --policy: refused (before, metrics.json's
    // config recorded them for a policy they never made).
    let flags = deploy_run(dir.path(), "flags", &onnx, &["--epochs", "7", "--hidden-dim", "17"]);
    let err = String::from_utf8_lossy(&flags.stderr);
    assert_eq!(flags.status.code(), Some(2), "{err}");
    assert_eq!(
        err.trim_end(),
        "error: --policy deploys a trained policy, so --epochs, --hidden-dim (recording and training) would do nothing; drop them"
    );
    assert!(!dir.path().join("flags").exists());
}

#[test]
fn a_dataset_from_elsewhere_is_checked_then_trained_on() {
    let dir = tempfile::tempdir().unwrap();
    let recorded = small_run(dir.path(), "recorded", &[]);
    assert!(recorded.status.success());
    // Training on the recording read back from another place repeats the run's training exactly.
    let copy = dir.path().join("recording");
    let ds = dir.path().join("recorded/dataset");
    assert!(std::process::Command::new("cp").arg("-r").arg(&ds).arg(&copy).status().unwrap().success());
    let again = small_run(dir.path(), "again", &["--dataset", copy.to_str().unwrap()]);
    assert!(again.status.success(), "{}", String::from_utf8_lossy(&again.stderr));
    let (a, b) = (metrics_of(&dir.path().join("recorded")), metrics_of(&dir.path().join("again")));
    assert_eq!(a["final_train_loss_bits"], b["final_train_loss_bits"]);
    assert_eq!(b["trained_on"], copy.to_str().unwrap());
    // And by the sha256 of the files it read: the recorded folder and its copy hash alike,
    // and one changed byte in any of them changes the hash.
    let tree = course_check::dataset::sha256(&copy).unwrap();
    assert_eq!(b["trained_on_sha256"], tree.as_str());
    assert_eq!(course_check::dataset::sha256(&ds).unwrap(), tree);
    let tasks = copy.join("meta/tasks.parquet");
    let mut bytes = std::fs::read(&tasks).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    let scratch = dir.path().join("scratch");
    common::copy_dir(&copy, &scratch);
    std::fs::write(scratch.join("meta/tasks.parquet"), &bytes).unwrap();
    assert_ne!(course_check::dataset::sha256(&scratch).unwrap(), tree);
    // What the reader never opens is not read to hash it either: a FIFO blocked the run for
    // good, and a link to /dev/zero read until memory ran out.
    let beside = dir.path().join("beside");
    common::copy_dir(&copy, &beside);
    let fifo = std::ffi::CString::new(beside.join("notes.fifo").to_str().unwrap()).unwrap();
    assert_eq!(unsafe { libc::mkfifo(fifo.as_ptr(), 0o600) }, 0);
    std::os::unix::fs::symlink("/dev/zero", beside.join("meta/zero.bin")).unwrap();
    std::os::unix::fs::symlink("/", beside.join("backup")).unwrap();
    let third = small_run(dir.path(), "third", &["--dataset", beside.to_str().unwrap()]);
    assert!(third.status.success(), "{}", String::from_utf8_lossy(&third.stderr));
    assert_eq!(metrics_of(&dir.path().join("third"))["trained_on_sha256"], tree.as_str());
    // What `dataset check` calls an error is not trained on (stats that are not the data's,
    // here none at all, trained silently before).
    std::fs::write(beside.join("meta/stats.json"), "{}").unwrap();
    let refused = small_run(dir.path(), "fourth", &["--dataset", beside.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert_eq!(
        err.trim_end(),
        format!(
            "error: --dataset {b}: meta/stats.json: [stats-global] no stats for feature 'observation.state' (and 1 more); `course-check dataset check {b}` lists every finding",
            b = beside.display()
        )
    );
    assert!(!dir.path().join("fourth").exists());
    // A run's folder names its dataset.
    let run_folder = dir.path().join("recorded");
    let refused = small_run(dir.path(), "fifth", &["--dataset", run_folder.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert!(
        err.contains(&format!("a run's folder, not a dataset; its dataset is {}", ds.display())),
        "{err}"
    );

    // Columns in another order than the environment's: refused, naming the mismatch.
    let info = copy.join("meta/info.json");
    let text = std::fs::read_to_string(&info).unwrap();
    let swapped = text.replacen("\"box_x\"", "\"tmp\"", 1).replacen("\"box_y\"", "\"box_x\"", 1).replacen(
        "\"tmp\"",
        "\"box_y\"",
        1,
    );
    std::fs::write(&info, swapped).unwrap();
    let refused = small_run(dir.path(), "refused", &["--dataset", copy.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(err.contains("observation.state names") && err.contains("'box_y' vs 'box_x'"), "{err}");
    assert!(!dir.path().join("refused").exists(), "nothing is written for a dataset that does not fit");
}

/// COURSE_CHECK_CORES caps a process's cores; a value that is not a core count is one line
/// naming the variable, before any work, and a good one gives the same bits as none.
#[test]
fn a_bad_core_count_is_one_line_and_a_good_one_changes_no_bits() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("course.toml"), "").unwrap();
    // A hundred thousand: each a thread spawned up front, which failed to spawn (a panic).
    for (bad, said) in [
        ("0", "whole number"),
        ("two", "whole number"),
        ("-1", "whole number"),
        ("", "whole number"),
        ("100000", "more cores than this checker spreads over (at most 1024)"),
    ] {
        let out = std::process::Command::new(common::bin())
            .env("COURSE_CHECK_ROOT", dir.path())
            .env("COURSE_CHECK_CORES", bad)
            .args(["run", "--mirror"])
            .arg(common::mirror())
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{bad:?}: {err}");
        assert_eq!(err.lines().count(), 1, "{bad:?}: {err}");
        assert!(err.contains("COURSE_CHECK_CORES") && err.contains(said), "{bad:?}: {err}");
    }
    assert!(!dir.path().join("cache").exists(), "a bad core count still started fetching");
    let run = |cores: &str, out: &str| {
        let o = std::process::Command::new(common::bin())
            .env("COURSE_CHECK_ROOT", dir.path())
            .env("COURSE_CHECK_CORES", cores)
            .args(["run", "--demos", "4", "--epochs", "3", "--eval-episodes", "6", "--mirror"])
            .arg(common::mirror())
            .arg("--out")
            .arg(dir.path().join(out))
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let mut m = metrics_of(&dir.path().join(out));
        m.as_object_mut().unwrap().remove("seconds");
        m
    };
    assert_eq!(run("1", "one"), run("2", "two"));
}

/// `bench` end to end (two runs, no Python venv, and the fixture chapter's check on one seed):
/// each stage's median, best, floor and ratios are numbers that agree with each other, the
/// runs' metrics come out identical, and the check's floor counts every run it made.
#[test]
fn bench_prints_each_stage_against_its_floor_and_the_runs_agree() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("course.toml"), "").unwrap();
    // The tiny chapter (16 demos of 60 steps, 10 held-out episodes) and its registry: one
    // named run on the first seed, none timed alone. Its regions' `src` need only exist.
    let fixtures = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    common::copy_dir(&fixtures.join("chapters"), &dir.path().join("chapters"));
    common::copy_dir(&fixtures.join("checks"), &dir.path().join("checks"));
    std::fs::create_dir(dir.path().join("src")).unwrap();
    let out = std::process::Command::new(common::bin())
        .env("COURSE_CHECK_ROOT", dir.path())
        .env_remove("COURSE_CHECK_LEROBOT_PYTHON")
        .args(["bench", "--runs", "2", "--check-seeds", "0", "--chapter", "ch0.1", "--mirror"])
        .arg(common::mirror())
        .output()
        .unwrap();
    let (stdout, stderr) = (String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "{stderr}");
    assert!(stdout.contains("the 2 runs' metrics apart from timings: identical"), "{stdout}");
    assert!(stdout.contains("python loop side by side: skipped"), "{stdout}");
    // Both engines train the run's dataset to a small loss of the same order (4500 steps of
    // other roundings part their last digits: 4.1e-6 and 7.3e-6 at the defaults on a Zen 4).
    let engines = stdout.lines().find(|l| l.contains("training alone, one thread: fused ")).unwrap_or("");
    let losses: Vec<f64> = engines
        .rsplit("final loss ")
        .next()
        .unwrap_or("")
        .split(" and ")
        .filter_map(|x| x.trim().parse().ok())
        .collect();
    assert!(
        losses.len() == 2
            && losses.iter().all(|l| *l > 0.0 && *l < 1e-4)
            && losses[0].max(losses[1]) < 4.0 * losses[0].min(losses[1]),
        "{engines}"
    );
    // The binary exports its answer to MKL's vendor check (build.rs), so MKL picks its
    // kernels by the CPU's features in the process that trains.
    assert!(stdout.contains("MKL: kernels by the CPU's features"), "{stdout}");
    // Which CPU the figures came from: its model name does not tell generations apart.
    let header = stdout.lines().next().unwrap_or("");
    assert!(header.starts_with("measured on ") && header.contains(", model "), "{header}");
    // The numbers on the line that starts with `key` (units and signs trimmed), and the line.
    let numbers = |key: &str| -> (Vec<f64>, String) {
        let line = stdout
            .lines()
            .find(|l| l.trim_start().starts_with(key))
            .unwrap_or_else(|| panic!("no {key} line in\n{stdout}"));
        let nums = line.split_whitespace().filter_map(|w| w.trim_end_matches(['%', ';', 'x']).parse().ok());
        (nums.collect(), line.to_string())
    };
    // The GEMM peak next to the FMA units' own rate: "peak: P GFLOP/s on one core ..." then
    // "the FMA units at best (...): F GFLOP/s; that peak is R% of it".
    let peak = numbers("peak: ").0[0];
    let [fma, percent] = numbers("the FMA units at best").0[..] else { panic!("{stdout}") };
    assert!(fma > 0.0 && (100.0 * peak / fma - percent).abs() <= 100.0 * 0.5 / fma + 1.0, "{stdout}");
    for stage in ["record", "train", "eval", "total"] {
        let line = stdout
            .lines()
            .find(|l| l.split_whitespace().next() == Some(stage))
            .unwrap_or_else(|| panic!("no {stage} row in\n{stdout}"));
        let f: Vec<f64> = line
            .split_whitespace()
            .skip(1)
            .take(5)
            .map(|w| w.trim_end_matches('x').parse().unwrap_or_else(|_| panic!("{line}")))
            .collect();
        let [median, best, floor, ratio, best_ratio] = f[..] else { panic!("{line}") };
        assert!(
            0.0 < best && best <= median && floor > 0.0 && 0.0 < best_ratio && best_ratio <= ratio,
            "{line}"
        );
    }
    // Where the median round's training went: "the steps' parts ran B0 s on the first lane
    // and B1 s on the second, at R GFLOP/s a lane: Xx their time at the probes' best (P a
    // core), Yx at their pace (Q); the first lane waited W s for the second (S% of the
    // stage); O s went outside the steps" (one lane: "ran B0 s on one lane", no wait).
    let lanes_line = numbers("train, the median round's").1;
    let lanes: Vec<f64> = lanes_line
        .split_whitespace()
        .filter_map(|w| w.trim_matches(['(', ')', '%', ';', ':', ',', 'x']).parse().ok())
        .collect();
    let (b0, b1, rest, wait) = match lanes[..] {
        [b0, ref rest @ .., outside] if rest.len() == 5 => (b0, 0.0, rest.to_vec(), [0.0, 0.0, outside]),
        [b0, b1, ref rest @ .., w, share, outside] if rest.len() == 5 => {
            (b0, b1, rest.to_vec(), [w, share, outside])
        }
        _ => panic!("{lanes_line}"),
    };
    let [rate, at_best, best_rate, at_pace, pace_rate] = rest[..] else { panic!("{lanes_line}") };
    let [waited, share, outside] = wait;
    let train_row = stdout.lines().find(|l| l.split_whitespace().next() == Some("train")).unwrap();
    let train_median: f64 = train_row.split_whitespace().nth(1).unwrap().parse().unwrap();
    let flops: f64 = train_row.split(" FLOPs").next().unwrap().rsplit(' ').next().unwrap().parse().unwrap();
    // Two-decimal seconds, whole GFLOP/s and percentages, from unrounded figures.
    assert!((b0 + waited + outside - train_median).abs() <= 0.03, "{lanes_line} against {train_row}");
    assert!(b0 > 0.0 && outside >= -0.01 && waited >= 0.0, "{lanes_line}");
    assert!((flops / (b0 + b1) / 1e9 - rate).abs() <= 0.5 + 0.01 * rate, "{lanes_line}");
    for (ratio, probe) in [(at_best, best_rate), (at_pace, pace_rate)] {
        assert!((probe / rate - ratio).abs() <= 0.02 + (0.5 / rate + 0.5 / probe) * ratio, "{lanes_line}");
    }
    assert!(pace_rate <= best_rate, "{lanes_line}");
    assert!((100.0 * waited / train_median - share).abs() <= 1.0, "{lanes_line}");
    // Each round's total against the floors probed around it, at best and at the host's pace:
    // "N TOTAL WALL STEAL% | MJ us GFLOPS FLOOR RATIOx | MJ us GFLOPS FLOOR RATIOx".
    let rounds: Vec<Vec<f64>> = stdout
        .lines()
        .filter(|l| l.trim_start().starts_with(|c: char| c.is_ascii_digit()) && l.contains(" | "))
        .map(|l| l.split_whitespace().filter_map(|w| w.trim_end_matches(['x', '%']).parse().ok()).collect())
        .collect();
    assert_eq!(rounds.len(), 2, "{stdout}");
    for (i, r) in rounds.iter().enumerate() {
        let [n, total, wall, steal, _, gflops, floor, ratio, _, pace_gflops, pace_floor, pace_ratio] = r[..]
        else {
            panic!("{r:?} in\n{stdout}")
        };
        assert_eq!(n, (i + 1) as f64);
        assert!((0.0..=100.0).contains(&steal), "{r:?}");
        assert!(total > 0.0 && wall > total, "a whole process outlasts its stages: {r:?}");
        // Printed to two decimals, from unrounded seconds.
        assert!((total / floor - ratio).abs() <= 0.02 * ratio + 0.02, "{r:?}");
        assert!((total / pace_floor - pace_ratio).abs() <= 0.02 * pace_ratio + 0.02, "{r:?}");
        // A median batch is never faster than the best, so the floor at pace is never lower.
        assert!(pace_gflops <= gflops && pace_floor >= floor, "{r:?}");
    }
    // The total row's ratio is the median round's (of two, the higher), its best the lower.
    let total_row: Vec<f64> = numbers("total ").0;
    let by_round: Vec<f64> = rounds.iter().map(|r| r[7]).collect();
    let (low, high) = (by_round[0].min(by_round[1]), by_round[0].max(by_round[1]));
    assert!(total_row[3] == high && total_row[4] == low, "{total_row:?} against rounds {by_round:?}");
    // "  wall W s; ...", then "  floor F s = STEPS physics steps x MJ us / C cores + FLOPS
    // FLOPs / G GFLOP/s: wall is Rx it".
    assert!(
        stdout.contains("ch0.1 over 1 seed (2 runs: one per seed + 1 of the registry's runs"),
        "{stdout}"
    );
    // The check's trainings, summed over its runs: "summed over the N runs (...): record R s,
    // train T s, ..." then "their trainings: the steps' parts ran A s on first lanes and B s
    // on second ones, at G GFLOP/s a lane (...: P at best, Q at pace); the first lanes
    // waited W s; O s of the train stages went outside the steps".
    let train_sum = numbers("summed over the ").0[3];
    let (trainings, line) = numbers("their trainings: ");
    let [first, second, rate, at_best, at_pace, waited, outside] = trainings[..] else { panic!("{line}") };
    assert!(first > 0.0 && second >= 0.0 && waited >= 0.0 && outside >= -0.05, "{line}");
    assert!((first + waited + outside - train_sum).abs() <= 0.15, "{line} against {train_sum}");
    assert!(rate > 0.0 && at_pace <= at_best, "{line}");
    let wall = numbers("wall ").0[0];
    let (floor_line, line) = numbers("floor ");
    let [floor, steps, mj, held, mj_held, cores, flops, gflops, ratio] = floor_line[..] else {
        panic!("{line}")
    };
    // Two runs, each recording 16 x 60 x 10 physics steps. The swapped run deploys the clean
    // run's very weights, so the five evaluations (5 x 10 x 60 x 10 steps) are made once, the
    // no-op's (its servos holding HOME) priced at a held pose's steps.
    assert_eq!((steps, held), (2.0 * 9_600.0 + 24_000.0, 6_000.0), "{line}");
    assert!(mj > 0.0 && mj_held > 0.0, "{line}");
    assert!(
        stdout.contains(
            "evaluations: 5 made, 5 taken from a run that had made the same one; recordings: 1 made, 0 taken likewise (30000 physics steps not stepped again)"
        ),
        "{stdout}"
    );
    assert!(cores >= 1.0 && mj > 0.0 && flops > 0.0 && gflops > 0.0, "{line}");
    let sum = (steps * mj + held * mj_held) * 1e-6 / cores + flops / (gflops * 1e9);
    assert!((sum - floor).abs() <= 0.01 * floor + 0.05, "{line}");
    // The same work at the host's pace around the check can only take longer.
    let (pace, line) = numbers("at the host's pace around it");
    assert!(pace.len() == 4 && pace[2] >= floor - 0.01, "{line}");
    // The ratio is of unrounded seconds; wall is printed to 0.1 s and the floor to 0.01 s.
    let (low, high) = ((wall - 0.05) / (floor + 0.005), (wall + 0.05) / (floor - 0.005));
    assert!(low - 0.01 <= ratio && ratio <= high + 0.01, "{line} (wall {wall})");
    // This registry times no run alone: no "one run alone: 0.0 s" made of nothing.
    assert!(stdout.contains("one run alone: not timed (the registry has no timed_alone run)"), "{stdout}");
}

/// Inputs a run would destroy or fail on are refused before anything is fetched: a dataset,
/// policy or recording inside the `--out` the run replaces, a `--rerun` path holding a file
/// that is not a recording or a folder, inputs that are not there.
#[test]
fn a_run_never_overwrites_its_own_inputs() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("course.toml"), "").unwrap();
    let run = |args: &[&str]| {
        std::process::Command::new(common::bin())
            .env("COURSE_CHECK_ROOT", dir.path())
            .current_dir(dir.path())
            .arg("run")
            .args(args)
            .output()
            .unwrap()
    };
    std::fs::create_dir_all(dir.path().join("r/dataset/meta")).unwrap();
    std::fs::write(dir.path().join("r/dataset/meta/info.json"), "{}").unwrap();
    let r = run(&["--dataset", "r/dataset", "--out", "r"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("--dataset r/dataset lies inside --out r"), "{err}");
    assert!(dir.path().join("r/dataset/meta/info.json").is_file());

    std::fs::write(dir.path().join("notes.txt"), "precious").unwrap();
    let r = run(&["--rerun", "notes.txt", "--out", "elsewhere"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("--rerun notes.txt exists and is not a Rerun recording"), "{err}");
    assert_eq!(std::fs::read_to_string(dir.path().join("notes.txt")).unwrap(), "precious");
    assert!(!dir.path().join("elsewhere").exists());
    // Someone else's Rerun recording (before: replaced, as any .rrd was).
    let theirs = b"RRF2\0\0\0\0\x1a\x12\n\x10my_robot_session".to_vec();
    std::fs::write(dir.path().join("theirs.rrd"), &theirs).unwrap();
    let r = run(&["--rerun", "theirs.rrd", "--out", "elsewhere"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(
        err.contains("--rerun theirs.rrd is a Rerun recording of another application than course-check's (course_check_run)"),
        "{err}"
    );
    assert_eq!(std::fs::read(dir.path().join("theirs.rrd")).unwrap(), theirs);
    assert!(!dir.path().join("elsewhere").exists());

    // A policy or recording inside --out, inputs that are not there, a folder as --rerun.
    std::fs::write(dir.path().join("r/bc_policy.onnx"), "onnx").unwrap();
    for (args, says) in [
        (
            &["--policy", "r/bc_policy.onnx", "--out", "r"][..],
            "--policy r/bc_policy.onnx lies inside --out r",
        ),
        (&["--rerun", "r/run.rrd", "--out", "r"], "--rerun r/run.rrd lies inside --out r"),
        (&["--dataset", "nowhere", "--out", "elsewhere"], "--dataset nowhere: no such folder"),
        (&["--policy", "nowhere.onnx", "--out", "elsewhere"], "--policy nowhere.onnx: no such file"),
        (&["--rerun", "r", "--out", "elsewhere"], "--rerun r is a folder"),
        // Nothing a run writes lands in the dataset it reads (before: both were accepted).
        (
            &["--dataset", "r/dataset", "--out", "r/dataset/x"],
            "--out r/dataset/x lies inside --dataset r/dataset, which a run only reads",
        ),
        (
            &["--dataset", "r/dataset", "--rerun", "r/dataset/x.rrd", "--out", "elsewhere"],
            "--rerun r/dataset/x.rrd lies inside --dataset r/dataset, which a run only reads",
        ),
        (&["--dataset", "notes.txt", "--out", "elsewhere"], "--dataset notes.txt: a file, not a folder"),
        (&["--policy", "r", "--out", "elsewhere"], "--policy r is a folder; name its bc_policy.onnx"),
    ] {
        let r = run(args);
        let err = String::from_utf8_lossy(&r.stderr);
        assert_eq!(r.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says) && err.lines().count() == 1, "{args:?}: {err}");
    }
    assert!(dir.path().join("r/bc_policy.onnx").is_file() && !dir.path().join("r/run.rrd").exists());
    // All of it before the model was fetched.
    assert!(!dir.path().join("cache").exists());

    // Outputs never land among the course's sources.
    let r = run(&["--out", "src/runout"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("is inside the src/ folder of the course at "), "{err}");
    assert!(err.contains(", which holds its sources"), "{err}");
    assert!(!dir.path().join("src").exists());
    // Nor does the model's cache (before, `--cache src/x` was taken).
    let r = run(&["--cache", "src/cachex", "--out", "elsewhere"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("src/cachex is inside the src/ folder of the course at "), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(!dir.path().join("src").exists() && !dir.path().join("elsewhere").exists());
    // Nor among another course's, from outside any course.
    let outside = tempfile::tempdir().unwrap();
    let into = dir.path().join("chapters/runout");
    let r = std::process::Command::new(common::bin())
        .current_dir(outside.path())
        .env_remove("COURSE_CHECK_ROOT")
        .args(["run", "--cache", "c", "--out", into.to_str().unwrap()])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("is inside the chapters/ folder of the course at "), "{err}");
    assert!(!into.exists() && !outside.path().join("c").exists());

    // A run folder someone added a file to is not replaced with it.
    let tiny = ["--demos", "2", "--epochs", "1", "--eval-episodes", "2", "--out", "mine", "--mirror"];
    let mirror = common::mirror();
    let mut args: Vec<&str> = tiny.to_vec();
    args.push(mirror.to_str().unwrap());
    let r = run(&args);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    std::fs::write(dir.path().join("mine/NOTES.txt"), "mine").unwrap();
    let r = run(&args);
    let err = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("holds NOTES.txt, which a course-check run folder never writes"), "{err}");
    assert_eq!(std::fs::read_to_string(dir.path().join("mine/NOTES.txt")).unwrap(), "mine");
}

/// Mistakes in what `page`, `check` and `merge` are pointed at: one line saying what the path
/// is (before: "cannot create /dev/null: File exists", "cannot read .../report.json; run
/// check first" for a shard's folder, and two `--seeds` read as one list of both).
#[test]
fn pointing_page_and_check_at_the_wrong_thing_is_one_line() {
    let dir = tempfile::tempdir().unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let run = |args: &[&str]| {
        let out = std::process::Command::new(common::bin()).current_dir(root).args(args).output().unwrap();
        (out.status.code(), String::from_utf8_lossy(&out.stderr).trim_end().to_string())
    };
    let file = dir.path().join("a-file");
    std::fs::write(&file, "x").unwrap();
    let f = file.to_str().unwrap();
    let (code, err) = run(&["page", "ch5.8", "--report", f]);
    assert_eq!(
        (code, err),
        (
            Some(2),
            format!("error: {f} is a file, not a report folder; give the folder that holds report.json")
        )
    );
    let (code, err) = run(&["page", "ch5.8", "--out", f]);
    assert_eq!(
        (code, err),
        (Some(2), format!("error: --out {f} is not a folder; give the folder to write ch5.8.html into"))
    );
    let shard = dir.path().join("shard");
    std::fs::create_dir(&shard).unwrap();
    std::fs::write(shard.join("shard.json"), "{}").unwrap();
    let (code, err) = run(&["page", "ch5.8", "--report", shard.to_str().unwrap()]);
    assert_eq!(code, Some(2));
    assert!(err.ends_with("is a shard's folder (shard.json): join every shard with `course-check merge DIR...`, then render the merged report"), "{err}");
    let (code, err) = run(&["check", "ch5.8", "--seeds", "0,1", "--seeds", "0,1,2"]);
    assert_eq!(code, Some(2));
    assert!(err.contains("'--seeds <SEEDS>' cannot be used multiple times"), "{err}");
    assert!(!file.with_extension("html").exists() && std::fs::read_to_string(&file).unwrap() == "x");
}
