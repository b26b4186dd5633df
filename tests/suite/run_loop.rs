//! The chapter's loop end to end, on the real arm, with the chapter's default settings.

use crate::common;

use std::path::Path;

use course_check::config::{Break, RunConfig};
use course_check::fetch;
use course_check::pipeline::{self, RunOutput};
use course_check::verify::dataset_files;

fn run(cfg: &RunConfig, out: &Path) -> RunOutput {
    let cache = out.join("cache");
    let (model, _) =
        fetch::fetch_and_load(Some(&cache), Some(common::mirror().to_str().unwrap()), fetch::DEFAULT_REF)
            .unwrap();
    pipeline::run(cfg, &model, fetch::DEFAULT_REF, &out.join("run"), &mut |_| {}).unwrap()
}

#[test]
fn seed_0_clone_far_above_baselines_and_repeats_bit_for_bit() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = RunConfig::default();
    let first = run(&cfg, a.path());
    let r = &first.metrics.rates;
    assert!(r.clone >= 0.9, "clone {}", r.clone);
    assert!(r.noop <= 0.2, "no-op {}", r.noop);
    assert!(r.random <= 0.2, "random {}", r.random);
    assert_eq!(first.metrics.frames, 64 * 60);

    // The files a user reads say the same.
    let on_disk: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.path().join("run/metrics.json")).unwrap()).unwrap();
    // The chapter's keys, at the top level, with their intervals.
    assert_eq!(on_disk["clone_success_rate"].as_f64(), Some(r.clone));
    for key in
        ["noop_success_rate", "random_success_rate", "final_train_loss", "eval_episodes", "success_tol"]
    {
        assert!(on_disk[key].is_number(), "metrics.json lacks a number '{key}'");
    }
    assert_eq!(on_disk["break"], serde_json::Value::Null);
    let ci = on_disk["clone_success_ci95"].as_array().unwrap();
    let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
    assert!(lo <= r.clone && r.clone <= hi && hi - lo > 0.0, "[{lo}, {hi}] around {}", r.clone);
    assert_eq!(on_disk["versions"]["mujoco"], "3.17.0");
    let rollouts: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.path().join("run/rollouts.json")).unwrap()).unwrap();
    assert_eq!(rollouts["clone"]["tip"].as_array().unwrap().len(), 61);
    assert_eq!(rollouts["obs_swap"]["tip"].as_array().unwrap().len(), 61);
    assert!(a.path().join("run/bc_policy.safetensors").is_file());

    let second = run(&cfg, b.path());
    assert_eq!(first.metrics.without_timings(), second.metrics.without_timings());
    let (da, db) = (
        dataset_files(&a.path().join("run/dataset")).unwrap(),
        dataset_files(&b.path().join("run/dataset")).unwrap(),
    );
    assert!(!da.is_empty());
    assert_eq!(da, db, "the dataset's data files differ between two runs of one seed");
}

/// However many cores a run is given (recording and evaluation split their episodes, training
/// runs on two lanes), it writes the same bits: the budget changes the schedule only.
#[test]
fn a_run_writes_the_same_bits_on_one_core_and_on_two() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let cfg = RunConfig { demos: 6, epochs: 4, eval_episodes: 7, ..RunConfig::default() };
    let one = course_check::budget::with(1, || run(&cfg, a.path()));
    let two = course_check::budget::with(2, || run(&cfg, b.path()));
    assert_eq!(one.metrics.without_timings(), two.metrics.without_timings());
    let files = |d: &Path| dataset_files(&d.join("run/dataset")).unwrap();
    assert!(!files(a.path()).is_empty());
    assert_eq!(files(a.path()), files(b.path()));
    let read = |d: &Path| std::fs::read(d.join("run/rollouts.json")).unwrap();
    assert_eq!(read(a.path()), read(b.path()), "rollouts.json differs");
}

/// The evaluations cut over threads give each episode exactly what one evaluation alone gives.
#[test]
fn evaluation_outcomes_do_not_depend_on_the_thread_count() {
    use course_check::eval::{Controller, Scripted, evaluate, evaluate_all};
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let policy = small_policy(3);
    let deployed = deployed(&policy);
    let cfg = RunConfig { eval_episodes: 7, steps: 20, seed: 4, ..RunConfig::default() };
    let all = |threads| {
        let mut told = Vec::new();
        let e =
            evaluate_all(&model, &deployed, &cfg, threads, None, &mut |done, total| told.push((done, total)))
                .unwrap();
        (e, told)
    };
    let ((one, told_one), (three, told_three)) = (all(1), all(3));
    let json = |e: &course_check::eval::Evaluation| serde_json::to_string(&e.episodes).unwrap();
    for (a, b) in [
        (&one.clean, &three.clean),
        (&one.obs_swap, &three.obs_swap),
        (&one.noop, &three.noop),
        (&one.random, &three.random),
        (&one.expert, &three.expert),
    ] {
        assert_eq!(a.episodes.len(), 7);
        assert_eq!((a.rate, json(a)), (b.rate, json(b)));
    }
    assert_eq!(told_one, told_three);
    assert_eq!(told_one.last(), Some(&(5, 5)));
    let random = Controller::Scripted(Scripted::Random { seed: cfg.seed });
    let alone = evaluate(&model, &random, 7, 20, cfg.success_tol).unwrap();
    assert_eq!(json(&alone), json(&three.random), "pieces of episodes differ from one whole evaluation");
}

fn small_policy(seed: u64) -> course_check::policy::Policy {
    use course_check::policy::{MinMax, Policy};
    let norm = |d: usize| MinMax { min: vec![-1.0; d], max: vec![1.0; d] };
    Policy::new(16, norm(9), norm(6), seed)
}

fn deployed(policy: &course_check::policy::Policy) -> course_check::eval::Deployed<'_> {
    course_check::eval::Deployed::of_policy(policy)
}

/// What a run takes from the check's memo is what it would have made itself; a policy with
/// other weights, or other placements, takes nothing but what does not depend on them.
#[test]
fn evaluations_taken_from_the_memo_are_the_ones_made_without_it() {
    use course_check::config::Break;
    use course_check::eval::{Evaluations, evaluate_all};
    use course_check::memo::Memo;
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let (a, b) = (small_policy(3), small_policy(5));
    let cfg = RunConfig { eval_episodes: 6, steps: 15, seed: 4, ..RunConfig::default() };
    let memo = Memo::<course_check::eval::Evaluation>::default();
    let eval =
        |p, cfg: &RunConfig, memo| evaluate_all(&model, &deployed(p), cfg, 1, memo, &mut |_, _| {}).unwrap();
    let json = |e: &Evaluations| {
        [&e.clone, &e.clean, &e.obs_swap, &e.noop, &e.random, &e.expert]
            .map(|x| serde_json::to_string(&x.episodes).unwrap())
    };
    let first = eval(&a, &cfg, Some(&memo));
    assert_eq!(memo.counts(), (5, 0));
    // The same weights with the break set: every evaluation is one made already.
    let broken = RunConfig { break_: Some(Break::ObsSwap), ..cfg.clone() };
    let taken = eval(&a, &broken, Some(&memo));
    assert_eq!(memo.counts(), (5, 5));
    assert_eq!(json(&taken), json(&eval(&a, &broken, None)), "taken from the memo != made afresh");
    assert_eq!(taken.keys["clone"], first.keys["obs_swap_clone"]);
    // Other weights: the clone's two are made; no-op, random and the expert are taken.
    let other = eval(&b, &cfg, Some(&memo));
    assert_eq!(memo.counts(), (7, 8));
    assert_ne!(other.keys["clone"], first.keys["clone"]);
    assert_eq!(json(&other), json(&eval(&b, &cfg, None)));
    // Another seed's random baseline, or other placements, are other evaluations.
    eval(&a, &RunConfig { seed: 5, ..cfg.clone() }, Some(&memo));
    assert_eq!(memo.counts(), (8, 12), "only the random baseline depends on the seed");
    eval(&a, &RunConfig { eval_episodes: 5, ..cfg.clone() }, Some(&memo));
    assert_eq!(memo.counts(), (13, 12));
}

/// A run that takes another run's recording (same seed, demos, steps and model) writes the
/// dataset that run wrote and trains on it from disk as if it had recorded; another seed, or
/// another number of demos, is another recording.
#[test]
fn a_recording_taken_from_the_memo_writes_the_dataset_made_without_it() {
    use course_check::config::LossSpace;
    use course_check::memo::Memo;
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let cfg = RunConfig { demos: 4, epochs: 3, eval_episodes: 2, seed: 2, ..RunConfig::default() };
    let recordings = Memo::default();
    let run_in = |name: &str, cfg: &RunConfig, shared: bool| {
        let extras = pipeline::Extras { recordings: shared.then_some(&recordings), ..Default::default() };
        let out = dir.path().join(name);
        let r = pipeline::run_sharing(cfg, &model, fetch::DEFAULT_REF, &out, extras, &mut |_| {}).unwrap();
        (r, dataset_files(&out.join("dataset")).unwrap())
    };
    let (first, made) = run_in("first", &cfg, true);
    assert!(!first.recording_taken);
    assert_eq!(recordings.counts(), (1, 0));
    let raw = RunConfig { loss: LossSpace::Raw, ..cfg.clone() };
    let (taken, copied) = run_in("raw", &raw, true);
    assert!(taken.recording_taken, "the raw-space run records what the clean run recorded");
    assert_eq!(recordings.counts(), (1, 1));
    let (alone, afresh) = run_in("alone", &raw, false);
    assert!(!alone.recording_taken);
    assert!(copied == made && copied == afresh, "a taken recording's dataset differs");
    assert_eq!(taken.metrics.final_loss_bits, alone.metrics.final_loss_bits, "and so does its training");
    assert_ne!(taken.metrics.final_loss_bits, first.metrics.final_loss_bits);
    for other in [RunConfig { seed: 3, ..cfg.clone() }, RunConfig { demos: 3, ..cfg.clone() }] {
        let (r, _) = run_in("other", &other, true);
        assert!(!r.recording_taken, "seed {} demos {}", other.seed, other.demos);
    }
    assert_eq!(recordings.counts(), (3, 1));
}

/// Demos shared out over threads a piece at a time come back in demo order, each the
/// episode one thread alone records.
#[test]
fn recorded_demos_do_not_depend_on_the_thread_count() {
    use course_check::record::{record, record_parallel};
    let dir = tempfile::tempdir().unwrap();
    let model = common::model(dir.path());
    let expert = |x: f64, y: f64| Ok(course_check::expert::target(x, y));
    let alone = record(&model, 3, 11, 12, &mut { expert }).unwrap();
    for threads in [2, 3] {
        let shared = record_parallel(&model, 3, 11, 12, &mut { expert }, threads).unwrap();
        assert_eq!(shared.len(), 11);
        assert!(shared == alone, "{threads} threads recorded other episodes than one");
    }
}

#[test]
fn obs_swap_keeps_the_loss_to_the_bit_and_collapses_success() {
    let (a, b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let clean = run(&RunConfig::default(), a.path());
    let broken = run(&RunConfig { break_: Some(Break::ObsSwap), ..RunConfig::default() }, b.path());
    assert_eq!(clean.metrics.final_loss.to_bits(), broken.metrics.final_loss.to_bits());
    assert_eq!(clean.metrics.final_loss_bits, broken.metrics.final_loss_bits);
    let drop = clean.metrics.rates.clone - broken.metrics.rates.clone;
    assert!(drop >= 0.4, "clean {} broken {}", clean.metrics.rates.clone, broken.metrics.rates.clone);
    // The broken run's deployed clone is the obs_swap one, and it reports both.
    assert_eq!(broken.metrics.rates.clone, broken.metrics.rates.obs_swap_clone);
}

#[test]
fn the_loaded_policy_acts_like_the_trained_one() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = RunConfig { demos: 4, epochs: 3, eval_episodes: 2, ..RunConfig::default() };
    let out = run(&cfg, dir.path());
    let loaded = course_check::policy::Policy::load(&dir.path().join("run/bc_policy.safetensors")).unwrap();
    let obs = [[0.0f32, -1.57, 1.57, 1.0, 0.0, 0.0, 0.28, 0.05, 0.03]];
    assert_eq!(out.policy.act_batch(&obs), loaded.act_batch(&obs));
}
