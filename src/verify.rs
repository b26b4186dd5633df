//! `course-check ch5.8`: every claim of the chapter, measured over seeds, in parallel.
//!
//! Each seed is trained once; clean, obs_swap, no-op, random and expert are all evaluated
//! from those weights. Only the claims that need it run more: on the first seed a repeat
//! (determinism), a full `--break obs_swap` run (loss to the bit) and a `--loss raw` run.

use std::collections::{BTreeMap, VecDeque};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result};
use mujoco_rs::prelude::MjModel;
use serde::{Deserialize, Serialize};

use crate::claims::{
    ClaimResult, CleanRates, Pooled, RawLoss, Registry, Repeat, SeedFigures, SwapRates, Verdict, judge,
    pooled,
};
use crate::config::{Break, LossSpace, RunConfig};
use crate::files::StagedDir;
use crate::pipeline::{self, Event, RunOutput, Stage};
use crate::report::{Metrics, write_json};

pub struct VerifyOptions {
    pub seeds: Vec<u64>,
    pub jobs: usize,
    pub base: RunConfig,
    pub out: PathBuf,
    pub registry: PathBuf,
    pub tier: String,
    pub menagerie_ref: String,
    pub progress: bool,
    /// Run the repeat alone after the others, so its time is one run on a quiet machine
    /// (what `--record-wallclock` records); otherwise it shares the pool.
    pub time_one_run_alone: bool,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Task {
    Clean(u64),
    ObsSwapRun(u64),
    RawLoss(u64),
    Repeat(u64),
}

impl Task {
    fn dir(&self, out: &Path) -> PathBuf {
        match self {
            Task::Clean(s) => out.join(format!("seed-{s}")),
            Task::ObsSwapRun(s) => out.join(format!("seed-{s}-obs_swap")),
            Task::RawLoss(s) => out.join(format!("seed-{s}-raw")),
            Task::Repeat(s) => out.join(format!("seed-{s}-repeat")),
        }
    }

    fn config(&self, base: &RunConfig) -> RunConfig {
        match *self {
            Task::Clean(seed) | Task::Repeat(seed) => RunConfig { seed, ..base.clone() },
            Task::ObsSwapRun(seed) => RunConfig { seed, break_: Some(Break::ObsSwap), ..base.clone() },
            Task::RawLoss(seed) => RunConfig { seed, loss: LossSpace::Raw, ..base.clone() },
        }
    }

    fn label(&self) -> String {
        match self {
            Task::Clean(s) => format!("seed {s}"),
            Task::ObsSwapRun(s) => format!("seed {s} --break obs_swap"),
            Task::RawLoss(s) => format!("seed {s} --loss raw"),
            Task::Repeat(s) => format!("seed {s} repeat"),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Report {
    pub chapter: String,
    pub title: String,
    pub seeds: Vec<u64>,
    pub tier: String,
    pub passed: bool,
    pub config: RunConfig,
    pub per_seed: Vec<SeedFigures>,
    /// Every seed's rates pooled, with 95% intervals over all their episodes.
    pub pooled: Pooled,
    pub claims: Vec<ClaimResult>,
    /// Wall seconds of the whole check, and (when timed alone) of one run.
    pub seconds: BTreeMap<String, f64>,
    pub jobs: usize,
}

/// Runs the experiments, judges every claim, writes `out/report.json`.
pub fn verify(model: &Arc<MjModel>, opts: &VerifyOptions) -> Result<Report> {
    let registry = Registry::load(&opts.registry)?;
    opts.base.validate()?;
    anyhow::ensure!(!opts.seeds.is_empty(), "--seeds needs at least one seed");
    for s in &opts.seeds {
        RunConfig { seed: *s, ..opts.base.clone() }.validate().with_context(|| format!("seed {s}"))?;
    }
    // The whole report folder (report.json and every run) appears at once, so a page is never
    // rendered from one check's report and another's rollouts.
    let staged = StagedDir::new(&opts.out, "report folder", |d| d.join("report.json").is_file())?;
    let out = staged.path();
    let started = Instant::now();
    let first = opts.seeds[0];
    let mut tasks: Vec<Task> = vec![Task::ObsSwapRun(first), Task::RawLoss(first)];
    tasks.extend(opts.seeds.iter().map(|s| Task::Clean(*s)));
    tasks.push(Task::Repeat(first));
    let board = Board::new(&tasks, opts.progress);
    let results = if opts.time_one_run_alone {
        let (pooled, alone) = tasks.split_at(tasks.len() - 1);
        let mut r = run_pool(model, opts, out, pooled, &board)?;
        r.extend(run_pool(model, opts, out, alone, &board)?);
        r
    } else {
        run_pool(model, opts, out, &tasks, &board)?
    };
    board.finish();

    let mut per_seed = Vec::new();
    for &seed in &opts.seeds {
        let clean = &results[&Task::Clean(seed)];
        let mut fig = figures_of(seed, &clean.metrics);
        if seed == first {
            let broken = &results[&Task::ObsSwapRun(seed)].metrics;
            fig.final_loss_obs_swap = Some(broken.final_loss);
            fig.final_loss_obs_swap_bits = Some(broken.final_loss_bits.clone());
            let raw = &results[&Task::RawLoss(seed)].metrics;
            fig.raw_loss = Some(RawLoss { clone: raw.rates.clone, final_loss: raw.final_loss });
            let repeat = &results[&Task::Repeat(seed)].metrics;
            fig.repeat = Some(compare_runs(
                &clean.metrics,
                repeat,
                &Task::Clean(seed).dir(out),
                &Task::Repeat(seed).dir(out),
            )?);
        }
        per_seed.push(fig);
    }
    let claims = registry.claims.iter().map(|c| judge(c, &per_seed)).collect::<Result<Vec<_>>>()?;
    let passed = claims.iter().all(|c| !c.gate || c.verdict == Verdict::Held);
    let mut seconds = BTreeMap::new();
    seconds.insert("wall".to_string(), started.elapsed().as_secs_f64());
    let one_run = results[&Task::Repeat(first)].metrics.seconds.get("total").copied().unwrap_or(0.0);
    // Only a run timed alone stands for "one run on this machine".
    if opts.time_one_run_alone {
        seconds.insert("one_run_alone".to_string(), one_run);
    }
    let report = Report {
        chapter: registry.chapter.clone(),
        title: registry.title.clone(),
        seeds: opts.seeds.clone(),
        tier: opts.tier.clone(),
        passed,
        config: opts.base.clone(),
        pooled: pooled(&per_seed),
        per_seed,
        claims,
        seconds,
        jobs: opts.jobs,
    };
    write_json(&out.join("report.json"), &report)?;
    staged.commit()?;
    Ok(report)
}

fn figures_of(seed: u64, m: &Metrics) -> SeedFigures {
    SeedFigures {
        seed,
        clean: CleanRates {
            clone: m.rates.clone,
            noop: m.rates.noop,
            random: m.rates.random,
            expert: m.rates.expert,
        },
        obs_swap: SwapRates { clone: m.rates.obs_swap_clone },
        final_loss: m.final_loss,
        final_loss_bits: m.final_loss_bits.clone(),
        episodes: m.eval_episodes,
        ci95: m.ci95.clone(),
        seconds: m.seconds.clone(),
        ..Default::default()
    }
}

fn run_pool(
    model: &Arc<MjModel>,
    opts: &VerifyOptions,
    out: &Path,
    tasks: &[Task],
    board: &Board,
) -> Result<BTreeMap<Task, RunOutput>> {
    let queue = Mutex::new(tasks.iter().copied().collect::<VecDeque<_>>());
    let done: Mutex<BTreeMap<Task, RunOutput>> = Mutex::new(BTreeMap::new());
    let failed: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    std::thread::scope(|scope| {
        for _ in 0..opts.jobs.max(1).min(tasks.len()) {
            scope.spawn(|| {
                loop {
                    if failed.lock().unwrap().is_some() {
                        return;
                    }
                    let Some(task) = queue.lock().unwrap().pop_front() else { return };
                    let cfg = task.config(&opts.base);
                    let mut progress = |e: Event| {
                        if let Event::Stage(stage) = e {
                            board.set(task, stage)
                        }
                    };
                    match pipeline::run(&cfg, model, &opts.menagerie_ref, &task.dir(out), &mut progress) {
                        Ok(out) => {
                            done.lock().unwrap().insert(task, out);
                        }
                        Err(e) => {
                            *failed.lock().unwrap() = Some(e.context(task.label()));
                            return;
                        }
                    }
                }
            });
        }
    });
    if let Some(e) = failed.into_inner().unwrap() {
        return Err(e);
    }
    Ok(done.into_inner().unwrap())
}

/// Two runs of one seed: metrics without timings, and every byte of the dataset's data files.
fn compare_runs(a: &Metrics, b: &Metrics, dir_a: &Path, dir_b: &Path) -> Result<Repeat> {
    let metrics_identical = a.without_timings() == b.without_timings();
    let (fa, fb) = (data_files(&dir_a.join("dataset"))?, data_files(&dir_b.join("dataset"))?);
    let data_files_identical = !fa.is_empty() && fa == fb;
    let difference = if !metrics_identical {
        Some(format!(
            "metrics differ (clone {} vs {}, loss 0x{} vs 0x{})",
            a.rates.clone, b.rates.clone, a.final_loss_bits, b.final_loss_bits
        ))
    } else if !data_files_identical {
        Some("the dataset's data files differ".to_string())
    } else {
        None
    };
    Ok(Repeat { metrics_identical, data_files_identical, difference })
}

/// Every file under the dataset's data/ folder, with its bytes, sorted by path.
pub fn data_files(dataset: &Path) -> Result<Vec<(PathBuf, Vec<u8>)>> {
    let mut files = Vec::new();
    let mut stack = vec![dataset.join("data")];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).with_context(|| format!("cannot list {}", dir.display()))? {
            let path = entry?.path();
            if path.is_dir() {
                stack.push(path);
            } else {
                let bytes = std::fs::read(&path)?;
                files.push((path.strip_prefix(dataset)?.to_path_buf(), bytes));
            }
        }
    }
    files.sort();
    Ok(files)
}

/// One progress bar per run, redrawn in place on a terminal; silent otherwise.
struct Board {
    rows: Mutex<Vec<(Task, Option<Stage>)>>,
    live: bool,
    drawn: Mutex<usize>,
}

impl Board {
    fn new(tasks: &[Task], enabled: bool) -> Board {
        let rows: Vec<(Task, Option<Stage>)> = tasks.iter().map(|t| (*t, None)).collect();
        let live = enabled && std::io::stderr().is_terminal();
        Board { rows: Mutex::new(rows), live, drawn: Mutex::new(0) }
    }

    fn set(&self, task: Task, stage: Stage) {
        if let Some(row) = self.rows.lock().unwrap().iter_mut().find(|(t, _)| *t == task) {
            row.1 = Some(stage);
        }
        self.draw();
    }

    fn draw(&self) {
        if !self.live {
            return;
        }
        let rows = self.rows.lock().unwrap();
        let mut drawn = self.drawn.lock().unwrap();
        let mut err = std::io::stderr().lock();
        if *drawn > 0 {
            let _ = write!(err, "\x1b[{}A", *drawn);
        }
        for (task, stage) in rows.iter() {
            let (filled, name) = match stage {
                None => (0, "waiting"),
                Some(Stage::Record) => (1, "record"),
                Some(Stage::Train) => (2, "train"),
                Some(Stage::Eval) => (3, "eval"),
                Some(Stage::Report) => (4, "report"),
                Some(Stage::Done) => (5, "done"),
            };
            let bar: String = (0..5).map(|i| if i < filled { '#' } else { '.' }).collect();
            let _ = writeln!(err, "\x1b[2K  {:<28} [{bar}] {name}", task.label());
        }
        *drawn = rows.len();
        let _ = err.flush();
    }

    fn finish(&self) {
        self.draw();
    }
}
