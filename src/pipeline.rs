//! The whole loop in one call: record -> dataset on disk -> train -> deploy -> eval -> report.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context as _, Result};
use mujoco_rs::prelude::MjModel;

use crate::config::{FPS, REPO_ID, ROBOT_TYPE, RunConfig};
use crate::dataset::{self, DatasetMeta, Episode, LoadedDataset};
use crate::eval::{BatchPolicy, Deployed, Evaluation, Evaluations, evaluate_all};
use crate::expert;
use crate::files::StagedDir;
use crate::memo::{Lookup, Memo};
use crate::policy::Policy;
use crate::record::{Expert, record_parallel};
use crate::report::{Intervals, Metrics, Rates, Versions, loss_bits, write_json, write_rollouts};
use crate::sim::{JOINTS, OBS_NAMES};
use crate::train::{TrainConfig, Trained, train_watched};

/// Where a run writes, under its `--out` folder.
pub struct RunPaths {
    pub out: PathBuf,
    pub dataset: PathBuf,
    pub policy: PathBuf,
    pub metrics: PathBuf,
    pub rollouts: PathBuf,
    pub onnx: PathBuf,
}

impl RunPaths {
    pub fn new(out: &Path) -> RunPaths {
        RunPaths {
            out: out.to_path_buf(),
            dataset: out.join("dataset"),
            policy: out.join("bc_policy.safetensors"),
            metrics: out.join("metrics.json"),
            rollouts: out.join("rollouts.json"),
            onnx: out.join(ONNX_FILE),
        }
    }
}

/// What a run writes next to `bc_policy.safetensors` (`onnx::FILE_NAME`).
pub const ONNX_FILE: &str = "bc_policy.onnx";

/// The stages a progress display can show.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    Record,
    Train,
    Eval,
    Report,
    Done,
}

impl Stage {
    /// The word a progress line prints as the stage starts (empty for the last two).
    pub fn verb(self) -> &'static str {
        match self {
            Stage::Record => "record",
            Stage::Train => "train",
            Stage::Eval => "deploy+eval",
            Stage::Report | Stage::Done => "",
        }
    }
}

/// What a run reports while it goes: stage starts, and finer steps within them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Event {
    Stage(Stage),
    /// An epoch of training finished, with its mean minibatch loss.
    Epoch {
        epoch: usize,
        epochs: usize,
        loss: f64,
    },
    /// One of the evaluations (clone, obs_swap clone, no-op, random, expert) finished.
    Evaluated {
        done: usize,
        total: usize,
    },
}

pub struct RunOutput {
    pub metrics: Metrics,
    pub policy: Policy,
    pub clone: Evaluation,
    pub noop: Evaluation,
    pub random: Evaluation,
    pub expert: Evaluation,
    pub obs_swap: Evaluation,
    /// Which of the five evaluations (in `eval::EVALUATIONS` order) were taken from a check's
    /// memo instead of made (`Extras::evaluations`).
    pub taken: [bool; crate::eval::EVALUATIONS],
    /// Whether the demos were taken from another run's recording (`Extras::recordings`).
    pub recording_taken: bool,
}

pub fn dataset_meta() -> DatasetMeta {
    DatasetMeta {
        repo_id: REPO_ID.to_string(),
        robot_type: ROBOT_TYPE.to_string(),
        fps: FPS,
        state_names: OBS_NAMES.iter().map(|s| s.to_string()).collect(),
        action_names: JOINTS.iter().map(|s| s.to_string()).collect(),
        chunks_size: 1000,
        data_files_size_in_mb: 100.0,
    }
}

pub fn versions(menagerie_ref: &str) -> Versions {
    Versions {
        course_check: env!("CARGO_PKG_VERSION").to_string(),
        mujoco: crate::sim::mujoco_version(),
        libtorch: env!("COURSE_CHECK_LIBTORCH_VERSION").to_string(),
        menagerie_ref: menagerie_ref.to_string(),
    }
}

/// Records with `expert` into a fresh dataset folder and reads it back from disk.
pub fn record_dataset(
    model: &Arc<MjModel>,
    cfg: &RunConfig,
    dir: &Path,
    expert: &mut Expert,
) -> Result<LoadedDataset> {
    let episodes = record_parallel(model, cfg.seed, cfg.demos, cfg.steps, expert, crate::budget::cores())?;
    dataset::write_dataset(dir, &dataset_meta(), &episodes)?;
    dataset::read_dataset(dir)
}

pub fn train_config(cfg: &RunConfig) -> TrainConfig {
    TrainConfig {
        seed: cfg.seed,
        epochs: cfg.epochs,
        batch_size: cfg.batch_size,
        lr: cfg.lr,
        hidden_dim: cfg.hidden_dim,
        loss: cfg.loss,
        // Lanes beside libtorch's own threads would only fight them for the cores.
        lanes: if cfg.torch_threads > 1 { Some(1) } else { None },
        engine: match cfg.device {
            crate::config::Device::Cpu => crate::train::Engine::Fused,
            device => crate::train::Engine::Autograd(device.tch()),
        },
    }
}

/// One full run of the chapter's loop with the scripted expert.
pub fn run(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    progress: &mut dyn FnMut(Event),
) -> Result<RunOutput> {
    run_sharing(cfg, model, menagerie_ref, out, Extras::default(), progress)
}

/// [`run`], taking from `extras` (and adding to them) the evaluations and the recording that
/// other runs of a check share.
pub fn run_sharing(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    extras: Extras,
    progress: &mut dyn FnMut(Event),
) -> Result<RunOutput> {
    run_from(cfg, model, menagerie_ref, out, Data::Scripted, extras, progress)
}

/// The scripted expert's demos shared between runs: what [`record_parallel`] returns.
pub type Recording = Arc<Vec<Episode>>;

/// The name of a scripted recording: the sha256 of everything it reads (the expert is the
/// scripted one, fixed in this binary; the seed, demos and steps; the model's pinned ref).
fn recording_key(cfg: &RunConfig, menagerie_ref: &str) -> String {
    let inputs = format!(
        "expert::target\nseed {}\ndemos {}\nsteps {}\nmenagerie {menagerie_ref}\n",
        cfg.seed, cfg.demos, cfg.steps
    );
    crate::files::sha256_hex(inputs.as_bytes())
}

/// The scripted expert's demos as a dataset in `dir`: recorded, or taken from `recordings` when
/// another run has recorded the same ones, and written by the same writer either way. Returns
/// the dataset read back from disk and whether the demos were taken.
fn record_scripted(
    model: &Arc<MjModel>,
    cfg: &RunConfig,
    menagerie_ref: &str,
    dir: &Path,
    recordings: Option<&Memo<Recording>>,
) -> Result<(LoadedDataset, bool)> {
    let record = || -> Result<Recording> {
        let expert = &mut |x, y| Ok(expert::target(x, y));
        Ok(Arc::new(record_parallel(model, cfg.seed, cfg.demos, cfg.steps, expert, crate::budget::cores())?))
    };
    let (episodes, taken) = match recordings {
        None => (record()?, false),
        Some(memo) => {
            let key = recording_key(cfg, menagerie_ref);
            // A run records before it claims anything else, so waiting here never waits on a
            // run that waits on this one.
            loop {
                match memo.lookup(&key) {
                    Lookup::Made(episodes) => break (episodes, true),
                    Lookup::Mine(claim) => {
                        let episodes = record()?;
                        claim.fill(&episodes);
                        break (episodes, false);
                    }
                    Lookup::Making => {
                        if let Some(episodes) = memo.wait(&key) {
                            break (episodes, true);
                        }
                    }
                }
            }
        }
    };
    dataset::write_dataset(dir, &dataset_meta(), &episodes)?;
    Ok((dataset::read_dataset(dir)?, taken))
}

/// A folder a run wrote: it has the metrics.json a run writes last.
pub fn is_run_dir(dir: &Path) -> bool {
    dir.join("metrics.json").is_file()
}

/// What a run writes in its folder, by its path there (folders with a final `/`): the
/// files of [`RunPaths`], and the dataset's meta/ and data/ with their JSON and parquet files.
pub fn run_entry(rel: &str) -> bool {
    let p = RunPaths::new(Path::new(""));
    let files = [&p.policy, &p.metrics, &p.rollouts, &p.onnx];
    match rel.split_once('/') {
        None => files.iter().any(|f| f.as_os_str() == rel),
        Some((top, rest)) => p.dataset.as_os_str() == top && dataset_entry(rest),
    }
}

fn dataset_entry(rel: &str) -> bool {
    let Some((top, rest)) = rel.split_once('/') else { return rel.is_empty() };
    matches!(top, "meta" | "data")
        && (rest.is_empty() || rest.ends_with('/') || rest.ends_with(".json") || rest.ends_with(".parquet"))
}

/// Where a run's training data comes from.
pub enum Data<'a> {
    /// Record the scripted expert's demonstrations into the run's `dataset/`, or take them from
    /// a run that recorded the same ones (`Extras::recordings`).
    Scripted,
    /// Record demonstrations with this expert into the run's `dataset/` (ex3: the learner's).
    Record(&'a mut Expert<'a>),
    /// Train on a LeRobotDataset v3.0 someone else recorded (`--dataset DIR`), after checking
    /// that its state and action fit the environment.
    Dataset(&'a Path),
}

/// What a run may use or write besides its folder.
#[derive(Default, Clone, Copy)]
pub struct Extras<'a> {
    /// A Rerun recording of the training loss per step and the clone's rollouts.
    pub rerun: Option<&'a Path>,
    /// Evaluations shared with the other runs of a check ([`crate::memo`]).
    pub evaluations: Option<&'a Memo<Evaluation>>,
    /// The scripted expert's recordings shared likewise (only [`Data::Scripted`] reads them).
    pub recordings: Option<&'a Memo<Recording>>,
}

/// The files a run reads or writes beside its output, as `run`'s flags name them.
#[derive(Clone, Copy, Default)]
pub struct Inputs<'a> {
    pub dataset: Option<&'a Path>,
    pub policy: Option<&'a Path>,
    pub rerun: Option<&'a Path>,
}

impl Inputs<'_> {
    /// Refuses, before anything is fetched or written, what the run would destroy or fail on
    /// only at its end: a dataset or policy inside `out` (deleted with the folder the run
    /// replaces), a recording written there (swapped out with it), an input that is not there,
    /// a `--rerun` that is a folder or someone's file that is not a recording. Returns what
    /// `dataset check` warns of in the dataset, for the caller to say.
    pub fn check(&self, out: &Path) -> Result<Vec<String>> {
        let mut warnings = Vec::new();
        for (flag, path) in [("--dataset", self.dataset), ("--policy", self.policy), ("--rerun", self.rerun)]
        {
            if let Some(p) = path
                && crate::files::lies_within(p, out)
            {
                anyhow::bail!(
                    "{flag} {} lies inside --out {}, which the run replaces; choose another --out",
                    p.display(),
                    out.display()
                );
            }
        }
        if let Some(d) = self.dataset {
            // What the run writes never lands in the dataset someone else recorded.
            for (flag, path) in [("--out", Some(out)), ("--rerun", self.rerun)] {
                if let Some(p) = path
                    && crate::files::lies_within(p, d)
                {
                    anyhow::bail!(
                        "{flag} {} lies inside --dataset {}, which a run only reads; write elsewhere",
                        p.display(),
                        d.display()
                    );
                }
            }
            if let Some(why) = crate::dataset::not_a_root(d) {
                anyhow::bail!("--dataset {}: {why}", d.display());
            }
            // What `dataset check` calls an error is not trained on: a video feature with no
            // video path, a frame_index out of step, stats that are not the data's.
            let findings = crate::dataset::check::check(d);
            let errors: Vec<_> =
                findings.iter().filter(|f| f.severity == crate::dataset::check::Severity::Error).collect();
            // Warnings are trained on, but said: frames 1/30 s apart in a dataset saying 10
            // fps trained without a word.
            warnings.extend(
                findings
                    .iter()
                    .filter(|f| f.severity == crate::dataset::check::Severity::Warning)
                    .map(|w| format!("--dataset {}: {}: [{}] {}", d.display(), w.file, w.rule, w.message)),
            );
            if let Some(first) = errors.first() {
                let more = match errors.len() - 1 {
                    0 => String::new(),
                    n => format!(" (and {n} more)"),
                };
                anyhow::bail!(
                    "--dataset {}: {}: [{}] {}{more}; `course-check dataset check {}` lists every finding",
                    d.display(),
                    first.file,
                    first.rule,
                    first.message,
                    d.display()
                );
            }
        }
        if let Some(p) = self.policy
            && p.is_dir()
        {
            anyhow::bail!("--policy {} is a folder; name its bc_policy.onnx", p.display());
        }
        if let Some(p) = self.policy
            && !p.is_file()
        {
            anyhow::bail!("--policy {}: no such file (give a bc_policy.onnx)", p.display());
        }
        if let Some(r) = self.rerun {
            if r.is_dir() {
                anyhow::bail!("--rerun {} is a folder; name the .rrd file to write", r.display());
            }
            if r.is_file() && !crate::files::starts_with(r, b"RRF2") {
                anyhow::bail!(
                    "--rerun {} exists and is not a Rerun recording; refusing to overwrite it",
                    r.display()
                );
            }
            if r.is_file() && !crate::rerun_log::is_ours(r) {
                anyhow::bail!(
                    "--rerun {} is a Rerun recording of another application than course-check's ({}); refusing to overwrite it (name a new file)",
                    r.display(),
                    crate::rerun_log::APP_ID
                );
            }
        }
        Ok(warnings)
    }
}

/// The loop with any expert (ex3 passes the learner's).
pub fn run_with_expert(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    expert: &mut Expert,
    progress: &mut dyn FnMut(Event),
) -> Result<RunOutput> {
    run_from(cfg, model, menagerie_ref, out, Data::Record(expert), Extras::default(), progress)
}

/// The loop from `data`. Everything is written into a hidden sibling of `out` and moved into
/// place at the end, so `out` holds the previous complete run or this one, whenever the
/// process is killed.
pub fn run_from(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    data: Data,
    extras: Extras,
    progress: &mut dyn FnMut(Event),
) -> Result<RunOutput> {
    cfg.validate()?;
    cfg.check_device()?;
    let dataset = match data {
        Data::Dataset(dir) => Some(dir),
        Data::Scripted | Data::Record(_) => None,
    };
    Inputs { dataset, rerun: extras.rerun, policy: None }.check(out)?;
    tch::set_num_threads(cfg.torch_threads as i32);
    let staged = StagedDir::owning(out, "run folder", is_run_dir, run_entry)?;
    let paths = RunPaths::new(staged.path());
    let mut seconds = BTreeMap::new();
    let total = Instant::now();

    progress(Event::Stage(Stage::Record));
    let t = Instant::now();
    let mut recording_taken = false;
    let (ds, trained_on) = match data {
        Data::Scripted => {
            let (ds, taken) = record_scripted(model, cfg, menagerie_ref, &paths.dataset, extras.recordings)?;
            recording_taken = taken;
            (ds, None)
        }
        Data::Record(expert) => (record_dataset(model, cfg, &paths.dataset, expert)?, None),
        Data::Dataset(dir) => {
            let ds = dataset::read_dataset(dir)?;
            let sha = dataset::sha256(dir)?;
            dataset::fits_env(&ds)?;
            (ds, Some((dir.display().to_string(), sha)))
        }
    };
    seconds.insert("record".to_string(), t.elapsed().as_secs_f64());

    progress(Event::Stage(Stage::Train));
    let t = Instant::now();
    let epochs = cfg.epochs;
    let Trained { policy, final_loss, frames, epoch_loss, step_loss, lanes } =
        train_watched(&ds, &train_config(cfg), &mut |epoch, loss| {
            progress(Event::Epoch { epoch, epochs, loss })
        })?;
    policy.save(&paths.policy)?;
    export_onnx(&policy, &paths.onnx)?;
    seconds.insert("train".to_string(), t.elapsed().as_secs_f64());
    if let Some(lanes) = &lanes {
        crate::report::insert_lane_seconds(&mut seconds, lanes);
    }

    let rerun = extras.rerun.map(|rrd| (rrd, step_loss));
    let trained = Training { final_loss, frames, epoch_loss, trained_on, policy_file: None };
    let deployed = Deployed::of_policy(&policy);
    let (metrics, ev) = deploy_and_report(
        cfg,
        model,
        menagerie_ref,
        &deployed,
        &paths,
        trained,
        extras,
        seconds,
        total,
        progress,
    )?;
    staged.commit()?;
    // After the run folder is in place: written before it, a run that failed later (or was
    // killed) had replaced the last recording with one of a run that never landed.
    if let Some((rrd, step_loss)) = rerun {
        write_rerun(rrd, &step_loss, &ev.clean, &ev.obs_swap, cfg.success_tol)?;
    }
    progress(Event::Stage(Stage::Done));
    let Evaluations { clone, noop, random, expert, obs_swap, taken, .. } = ev;
    Ok(RunOutput { metrics, policy, clone, noop, random, expert, obs_swap, taken, recording_taken })
}

#[cfg(feature = "onnx")]
fn export_onnx(policy: &Policy, path: &Path) -> Result<()> {
    crate::onnx::export(policy, path)
}

#[cfg(feature = "onnx")]
fn load_onnx(path: &Path) -> Result<Box<dyn BatchPolicy>> {
    Ok(Box::new(crate::onnx::load(path)?))
}

// Builds without ONNX (the fuzz crate's: tract is its slowest build by far) never run the loop.
#[cfg(not(feature = "onnx"))]
fn export_onnx(_: &Policy, path: &Path) -> Result<()> {
    Err(without_onnx("write", path))
}

#[cfg(not(feature = "onnx"))]
fn load_onnx(path: &Path) -> Result<Box<dyn BatchPolicy>> {
    Err(without_onnx("deploy", path))
}

#[cfg(not(feature = "onnx"))]
fn without_onnx(verb: &str, path: &Path) -> anyhow::Error {
    anyhow::anyhow!(
        "cannot {verb} {}: this course-check was built without ONNX (build it with `make build`)",
        path.display()
    )
}

#[cfg(feature = "rerun")]
fn write_rerun(rrd: &Path, steps: &[f64], clean: &Evaluation, swapped: &Evaluation, tol: f64) -> Result<()> {
    crate::rerun_log::write_run(rrd, steps, clean, swapped, tol)
}

#[cfg(not(feature = "rerun"))]
fn write_rerun(rrd: &Path, _: &[f64], _: &Evaluation, _: &Evaluation, _: f64) -> Result<()> {
    anyhow::bail!(
        "cannot write {}: this course-check was built without Rerun (build it with `make build`)",
        rrd.display()
    )
}

/// What training left for the report (nothing much when a policy file was deployed).
struct Training {
    final_loss: f64,
    frames: usize,
    epoch_loss: Vec<f64>,
    /// What the run trained on or deployed when it did not record: the path and its sha256.
    trained_on: Option<(String, String)>,
    policy_file: Option<(String, String)>,
}

/// `course-check run --policy FILE.onnx`: no recording, no training; the file deployed through
/// tract on the same held-out placements, next to the same baselines, reported the same way
/// (with no training loss).
pub fn run_policy_file(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    policy_file: &Path,
    progress: &mut dyn FnMut(Event),
) -> Result<Metrics> {
    cfg.validate()?;
    Inputs { policy: Some(policy_file), ..Inputs::default() }.check(out)?;
    let started = Instant::now();
    let bytes =
        std::fs::read(policy_file).with_context(|| format!("cannot read {}", policy_file.display()))?;
    let sha = crate::files::sha256_hex(&bytes);
    let policy = load_onnx(policy_file)?;
    let staged = StagedDir::owning(out, "run folder", is_run_dir, run_entry)?;
    let paths = RunPaths::new(staged.path());
    let deployed = Deployed { policy: policy.as_ref(), id: Deployed::onnx_id(&sha) };
    let none = Training {
        final_loss: f64::NAN,
        frames: 0,
        epoch_loss: Vec::new(),
        trained_on: None,
        policy_file: Some((policy_file.display().to_string(), sha)),
    };
    let (metrics, _) = deploy_and_report(
        cfg,
        model,
        menagerie_ref,
        &deployed,
        &paths,
        none,
        Extras::default(),
        BTreeMap::new(),
        started,
        progress,
    )?;
    staged.commit()?;
    progress(Event::Stage(Stage::Done));
    Ok(metrics)
}

/// Deploy and eval, then metrics.json, rollouts.json and any extras: the end of every run.
#[allow(clippy::too_many_arguments)]
fn deploy_and_report(
    cfg: &RunConfig,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    deployed: &Deployed,
    paths: &RunPaths,
    training: Training,
    extras: Extras,
    mut seconds: BTreeMap<String, f64>,
    started: Instant,
    progress: &mut dyn FnMut(Event),
) -> Result<(Metrics, Evaluations)> {
    progress(Event::Stage(Stage::Eval));
    let t = Instant::now();
    let (n, tol) = (cfg.eval_episodes, cfg.success_tol);
    let ev = evaluate_all(
        model,
        deployed,
        cfg,
        crate::budget::cores(),
        extras.evaluations,
        &mut |done, total| progress(Event::Evaluated { done, total }),
    )?;
    let Evaluations { clone, clean, obs_swap, noop, random, expert: expert_eval, keys, .. } = &ev;
    seconds.insert("eval".to_string(), t.elapsed().as_secs_f64());

    progress(Event::Stage(Stage::Report));
    let t = Instant::now();
    let finals = |e: &Evaluation| e.episodes.iter().map(|o| o.final_distance).collect::<Vec<_>>();
    let mut final_distances = BTreeMap::new();
    final_distances.insert("clone".to_string(), finals(clone));
    final_distances.insert("noop".to_string(), finals(noop));
    final_distances.insert("random".to_string(), finals(random));
    final_distances.insert("expert".to_string(), finals(expert_eval));
    final_distances.insert("obs_swap_clone".to_string(), finals(obs_swap));
    write_rollouts(&paths.rollouts, tol, clean, obs_swap)?;
    seconds.insert("report".to_string(), t.elapsed().as_secs_f64());
    seconds.insert("total".to_string(), started.elapsed().as_secs_f64());
    let rates = Rates {
        clone: clone.rate,
        noop: noop.rate,
        random: random.rate,
        expert: expert_eval.rate,
        obs_swap_clone: obs_swap.rate,
    };
    let metrics = Metrics {
        ci95: Intervals::of(&rates, n),
        rates,
        final_loss: training.final_loss,
        final_loss_bits: if training.final_loss.is_nan() {
            "none".to_string()
        } else {
            loss_bits(training.final_loss)
        },
        break_: cfg.break_,
        seed: cfg.seed,
        eval_episodes: n,
        success_tol: tol,
        frames: training.frames,
        config: cfg.clone(),
        final_distances,
        evaluation_keys: keys.clone(),
        epoch_loss: training.epoch_loss,
        trained_on_sha256: training.trained_on.as_ref().map(|(_, sha)| sha.clone()),
        trained_on: training.trained_on.map(|(path, _)| path),
        policy_sha256: training.policy_file.as_ref().map(|(_, sha)| sha.clone()),
        policy_file: training.policy_file.map(|(path, _)| path),
        seconds,
        versions: versions(menagerie_ref),
    };
    write_json(&paths.metrics, &metrics)?;
    Ok((metrics, ev))
}
