//! Training on a small recorded dataset: a pure function of its config, the loss falls, and a
//! learning rate that blows up stops with a one-line error instead of a NaN policy.

use crate::common;

use course_check::config::{LossSpace, RunConfig};
use course_check::dataset::LoadedDataset;
use course_check::fetch;
use course_check::pipeline::{record_dataset, train_config};
use course_check::train::{Engine, TrainConfig, Trained, train};

/// Eight demos of the scripted expert on the real arm (480 frames: one short last batch).
fn small_dataset(dir: &std::path::Path) -> LoadedDataset {
    let (model, _) = fetch::fetch_and_load(
        Some(&dir.join("cache")),
        Some(common::mirror().to_str().unwrap()),
        fetch::DEFAULT_REF,
    )
    .unwrap();
    let cfg = RunConfig { demos: 8, ..RunConfig::default() };
    record_dataset(&model, &cfg, &dir.join("dataset"), &mut |x, y| Ok(course_check::expert::target(x, y)))
        .unwrap()
}

fn small_config(loss: LossSpace) -> TrainConfig {
    TrainConfig { epochs: 20, loss, ..train_config(&RunConfig::default()) }
}

fn first_weights(t: &Trained, dir: &std::path::Path, name: &str) -> Vec<u8> {
    let path = dir.join(name);
    t.policy.save(&path).unwrap();
    std::fs::read(&path).unwrap()
}

#[test]
fn training_repeats_bit_for_bit_and_the_loss_falls() {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_dataset(dir.path());
    assert_eq!(ds.len(), 8 * 60);
    let cfg = small_config(LossSpace::Normalised);
    let (a, b) = (train(&ds, &cfg).unwrap(), train(&ds, &cfg).unwrap());
    assert_eq!(a.final_loss.to_bits(), b.final_loss.to_bits());
    let bits = |t: &Trained| t.step_loss.iter().map(|l| l.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a), bits(&b), "step losses differ between two trainings of one config");
    assert_eq!(
        first_weights(&a, dir.path(), "a.safetensors"),
        first_weights(&b, dir.path(), "b.safetensors")
    );

    // One loss per minibatch step: 480 frames in batches of 256 is 2 steps per epoch, and the
    // epoch loss is the mean of its steps.
    assert_eq!(a.step_loss.len(), cfg.epochs * 2);
    assert_eq!(a.epoch_loss.len(), cfg.epochs);
    let mean = (a.step_loss[2] + a.step_loss[3]) / 2.0;
    assert!((a.epoch_loss[1] - mean).abs() <= 1e-12 * mean.abs(), "{} vs {mean}", a.epoch_loss[1]);

    // Learning happens: the last epoch's loss is far under the first's, and the final
    // whole-dataset loss agrees with the last epoch's minibatches to within a factor.
    let (first, last) = (a.epoch_loss[0], *a.epoch_loss.last().unwrap());
    assert!(last < first / 5.0, "loss went {first} -> {last}");
    assert!(a.final_loss < first / 5.0, "final loss {} vs first epoch {first}", a.final_loss);

    // Another seed is another run.
    let other = train(&ds, &TrainConfig { seed: 1, ..cfg.clone() }).unwrap();
    assert_ne!(other.final_loss.to_bits(), a.final_loss.to_bits());
}

#[test]
fn the_raw_space_loss_trains_and_is_in_radians() {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_dataset(dir.path());
    let norm = train(&ds, &small_config(LossSpace::Normalised)).unwrap();
    let raw = train(&ds, &small_config(LossSpace::Raw)).unwrap();
    assert!(raw.final_loss.is_finite() && raw.final_loss > 0.0);
    assert!(raw.epoch_loss.last().unwrap() < &raw.epoch_loss[0]);
    // Same init and batches: the first step's raw loss is the normalised errors scaled by
    // each joint's half-range squared, so the two differ.
    assert_ne!(raw.step_loss[0].to_bits(), norm.step_loss[0].to_bits());
}

#[test]
fn a_huge_learning_rate_stops_with_a_one_line_error() {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_dataset(dir.path());
    let cfg = TrainConfig { lr: 1e9, ..small_config(LossSpace::Normalised) };
    let err = match train(&ds, &cfg) {
        Ok(t) => panic!("lr 1e9 trained to loss {}", t.final_loss),
        Err(e) => e.to_string(),
    };
    assert!(err.starts_with("training diverged at epoch "), "{err}");
    assert!(err.ends_with("(loss is NaN/inf); lower --lr"), "{err}");
    assert!(!err.contains('\n'), "{err}");
}

/// What a GPU tier trains with (libtorch's autograd and Adam, on the device), here on the
/// CPU: the same run as the fused path in both loss spaces, step for step up to float
/// rounding, with the same weights at the end; and a pure function of its config too.
#[test]
fn libtorchs_autograd_engine_trains_the_fused_paths_run() {
    let dir = tempfile::tempdir().unwrap();
    let ds = small_dataset(dir.path());
    for loss in [LossSpace::Normalised, LossSpace::Raw] {
        let fused = small_config(loss);
        assert_eq!(fused.engine, Engine::Fused, "the CPU's default engine");
        let tch = TrainConfig { engine: Engine::Autograd(tch::Device::Cpu), ..fused.clone() };
        let (a, b) = (train(&ds, &fused).unwrap(), train(&ds, &tch).unwrap());
        assert_eq!(a.step_loss.len(), b.step_loss.len());
        for (i, (x, y)) in a.step_loss.iter().zip(&b.step_loss).enumerate() {
            assert!((x - y).abs() <= 1e-3 * x.abs(), "{loss:?} step {i}: fused {x}, autograd {y}");
        }
        assert!((a.final_loss - b.final_loss).abs() <= 1e-3 * a.final_loss, "{loss:?}");
        assert_ne!(a.final_loss.to_bits(), b.final_loss.to_bits(), "{loss:?}: the engines are one engine");
        let theirs = b.policy.vs.variables();
        for (name, w) in a.policy.vs.variables() {
            let t = &theirs[&name];
            assert_eq!(t.device(), tch::Device::Cpu, "{name}: trained weights come back to the CPU");
            let err = (&w - t).abs().max().double_value(&[]);
            assert!(err < 1e-3, "{loss:?}: {name} differs by {err}");
        }
        let again = train(&ds, &tch).unwrap();
        assert_eq!(again.final_loss.to_bits(), b.final_loss.to_bits(), "{loss:?}: autograd run repeated");
    }
}

/// The test binary, like the CLI, answers MKL's vendor check itself (src/mkl.rs, exported by
/// build.rs): the training these tests run takes the same kernels as `course-check run`.
#[test]
fn mkl_sees_the_executables_answer_to_its_vendor_check() {
    assert!(course_check::mkl::picks_by_features());
}
