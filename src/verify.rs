//! `course-check check <chapter>`: every claim of the chapter, measured over seeds, in parallel.
//!
//! Each seed is trained once; clean, obs_swap, no-op, random and expert are all evaluated
//! from those weights. Only the registry's named runs add more (for chapter 5.8, on the first
//! seed: a repeat, a full `--break obs_swap` run and a `--loss raw` run). An evaluation or a
//! recording whose inputs another run of the check has made already is taken from it
//! (`memo`), but by the runs a claim compares bit for bit (see `Task::records_itself`).

use std::collections::{BTreeMap, VecDeque};
use std::fmt::Write as _;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use mujoco_rs::prelude::MjModel;
use serde::{Deserialize, Serialize};

use crate::claims::{
    ClaimResult, CleanRates, OnSeeds, Pooled, Registry, RunFigures, SeedFigures, SwapRates, Test, Verdict,
    judge, pooled,
};
use crate::config::RunConfig;
use crate::eval::Evaluation;
use crate::files::StagedDir;
use crate::memo::Memo;
use crate::pipeline::Recording;
use crate::pipeline::{self, Event, RunOutput, Stage};
use crate::report::{Metrics, read_metrics, write_json};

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

/// One run of the check: a seed's clean run, or one of the registry's named runs on it.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Task {
    pub seed: u64,
    /// The registry run's name; `None` is the seed's clean run.
    pub run: Option<String>,
}

impl Task {
    fn clean(seed: u64) -> Task {
        Task { seed, run: None }
    }

    fn dir(&self, out: &Path) -> PathBuf {
        match &self.run {
            None => out.join(format!("seed-{}", self.seed)),
            Some(name) => out.join(format!("seed-{}-{name}", self.seed)),
        }
    }

    fn config(&self, base: &RunConfig, registry: &Registry) -> Result<RunConfig> {
        let cfg = RunConfig { seed: self.seed, ..base.clone() };
        match &self.run {
            None => Ok(cfg),
            Some(name) => {
                cfg.with_overrides(&registry.runs[name].settings).with_context(|| format!("run '{name}'"))
            }
        }
    }

    /// Whether the run makes every evaluation itself rather than share them: a run a claim
    /// compares whole with the clean run (the determinism claim's repeat must be a second
    /// computation, not a copy), and the run timed alone (its time is one whole run's).
    fn makes_everything(&self, registry: &Registry) -> bool {
        let Some(name) = &self.run else { return false };
        registry.runs[name].timed_alone || self.compared_by(registry, Test::IdenticalRuns)
    }

    /// Whether the run records its own demos rather than take the clean run's: every run that
    /// makes everything, and a run whose training loss a claim compares bit for bit with the
    /// clean run's (that claim is about training again from a recording made again).
    fn records_itself(&self, registry: &Registry) -> bool {
        self.makes_everything(registry) || self.compared_by(registry, Test::SameLossBits)
    }

    /// Whether a claim of kind `test` compares this named run with the clean run.
    fn compared_by(&self, registry: &Registry, test: Test) -> bool {
        let Some(name) = &self.run else { return false };
        registry.claims.iter().any(|c| c.test == test && c.against.as_ref() == Some(name))
    }

    fn label(&self) -> String {
        match &self.run {
            None => format!("seed {}", self.seed),
            Some(name) => format!("seed {} {name}", self.seed),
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
    /// The sources of the course-check that measured it (`crate::source::sha256`).
    #[serde(default)]
    pub source_sha256: String,
    /// The Menagerie ref its runs fetched the model at (the chapter pins one).
    #[serde(default)]
    pub menagerie_ref: String,
    /// What this process's runs shared (`memo`); not kept in report.json (a merge has
    /// no such count).
    #[serde(skip)]
    pub shared: Option<Shared>,
}

impl Report {
    /// The claims table printed after a check: claim, per-seed figures, verdict.
    pub fn table(&self) -> String {
        let mut out = String::new();
        let _ = writeln!(out, "\n{:<26} {:<15} figures", "claim", "verdict");
        for c in &self.claims {
            let verdict = match c.verdict {
                Verdict::Held => "held",
                Verdict::Failed => "FAILED",
                Verdict::NotReproduced => "not reproduced",
            };
            let mut first = true;
            for f in &c.figures {
                let (id, v) = if first { (c.id.as_str(), verdict) } else { ("", "") };
                let _ = writeln!(out, "{id:<26} {v:<15} seed {}: {}", f.seed, f.text);
                first = false;
            }
            if c.figures.is_empty() {
                let _ = writeln!(out, "{:<26} {verdict:<15} (not measured)", c.id);
            }
            if let Some(p) = &c.pooled {
                let _ = writeln!(out, "{:<26} {:<15} {}", "", "", p.text);
            }
        }
        let verdict = if self.passed { "all gating claims held" } else { "CHECK FAILED" };
        let _ = match self.seconds.get(SLOWEST_SHARD) {
            // Shards ran on machines of their own: no one wall time, no one job count.
            Some(slowest) => {
                writeln!(out, "\n{verdict}; merged from shards, the slowest took {slowest:.1} s")
            }
            None => writeln!(
                out,
                "\n{verdict} in {:.1} s with {} jobs",
                self.seconds.get("wall").copied().unwrap_or(0.0),
                self.jobs
            ),
        };
        if let Some(s) = &self.shared {
            let _ = writeln!(
                out,
                "{} evaluations made, {} taken from a run that had made the same one (same inputs); {} recordings made, {} taken likewise",
                s.made, s.taken, s.recordings_made, s.recordings_taken
            );
        }
        out
    }

    /// One line per failed gating claim, naming claim, seed, figure and threshold.
    pub fn failures(&self) -> Vec<String> {
        self.claims
            .iter()
            .filter(|c| c.gate && c.verdict != Verdict::Held)
            .map(|c| format!("error: claim '{}' failed: {} (threshold: {})", c.id, c.detail, c.threshold))
            .collect()
    }
}

/// One machine's share of the seeds in a CI matrix: `--shard INDEX/COUNT`, 1-based. Seed k of
/// the list goes to shard `k % COUNT + 1`; the first seed's extra runs go with it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(text: &str) -> std::result::Result<Shard, String> {
        let bad = || format!("'{text}' is not a shard like 1/3 (index from 1 to count)");
        let (i, n) = text.split_once('/').ok_or_else(bad)?;
        let (index, count) = (i.trim().parse().map_err(|_| bad())?, n.trim().parse().map_err(|_| bad())?);
        if count == 0 || index == 0 || index > count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

impl Shard {
    pub fn seeds(&self, all: &[u64]) -> Vec<u64> {
        all.iter().enumerate().filter(|(k, _)| k % self.count == self.index - 1).map(|(_, s)| *s).collect()
    }
}

/// What one shard measured: `shard.json` in its folder, joined by [`merge`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ShardReport {
    pub chapter: String,
    /// sha256 of the claims registry the shard was run with; merge refuses a mix.
    pub registry_sha256: String,
    /// Every seed of the check, not only this shard's.
    pub seeds: Vec<u64>,
    pub shard: Shard,
    pub tier: String,
    pub config: RunConfig,
    pub per_seed: Vec<SeedFigures>,
    pub seconds: BTreeMap<String, f64>,
    pub jobs: usize,
    /// The sources of the course-check that ran it; merge refuses a mix, and another build's.
    #[serde(default)]
    pub source_sha256: String,
}

fn check_inputs(opts: &VerifyOptions) -> Result<Registry> {
    let registry = Registry::load_over(&opts.registry, &opts.base)?;
    check_seeds(&opts.base, &opts.seeds)?;
    Ok(registry)
}

/// The settings and seeds of a check, each seed's run valid (the CLI asks before it prints
/// anything, the library again before it runs).
pub fn check_seeds(base: &RunConfig, seeds: &[u64]) -> Result<()> {
    base.validate()?;
    anyhow::ensure!(!seeds.is_empty(), "--seeds needs at least one seed");
    let mut seen = std::collections::BTreeSet::new();
    for s in seeds {
        anyhow::ensure!(seen.insert(s), "--seeds lists seed {s} twice");
        RunConfig { seed: *s, ..base.clone() }
            .validate()
            .with_context(|| format!("--seeds lists {s}, a run it refuses"))?;
    }
    Ok(())
}

/// Runs the experiments, judges every claim, writes `out/report.json`.
pub fn verify(model: &Arc<MjModel>, opts: &VerifyOptions) -> Result<Report> {
    let registry = check_inputs(opts)?;
    // The whole report folder (report.json and every run) appears at once, so a page is never
    // rendered from one check's report and another's rollouts.
    let staged =
        StagedDir::owning(&opts.out, "report folder", |d| d.join("report.json").is_file(), report_entry)?;
    let started = Instant::now();
    let (per_seed, one_run, shared) = measure(model, opts, &registry, &opts.seeds, staged.path())?;
    let mut seconds = BTreeMap::new();
    seconds.insert("wall".to_string(), started.elapsed().as_secs_f64());
    // Only a run timed alone stands for "one run on this machine", and only one that ran.
    if let Some(one_run) = one_run.filter(|_| opts.time_one_run_alone) {
        seconds.insert("one_run_alone".to_string(), one_run);
    }
    let report = assemble(&registry, &opts.seeds, &opts.tier, &opts.base, per_seed, seconds, opts.jobs)?;
    let report = Report { menagerie_ref: opts.menagerie_ref.clone(), ..report };
    write_json(&staged.path().join("report.json"), &report)?;
    staged.commit()?;
    Ok(Report { shared: Some(shared), ..report })
}

/// What a check's runs shared: how many evaluations and recordings the memos made, how many
/// runs took from them instead of making them again, and the physics steps those would have
/// cost.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Shared {
    pub made: usize,
    pub taken: usize,
    pub recordings_made: usize,
    pub recordings_taken: usize,
    pub taken_physics_steps: usize,
    /// Of those, the no-op's held-pose steps.
    pub taken_held_steps: usize,
}

/// Runs one shard's seeds and writes `out/shard.json`; no verdicts (they need every seed).
pub fn verify_shard(model: &Arc<MjModel>, opts: &VerifyOptions, shard: Shard) -> Result<ShardReport> {
    let registry = check_inputs(opts)?;
    let mine = shard.seeds(&opts.seeds);
    anyhow::ensure!(
        !mine.is_empty(),
        "shard {}/{} has no seeds: {} seeds cannot fill {} shards",
        shard.index,
        shard.count,
        opts.seeds.len(),
        shard.count
    );
    let staged =
        StagedDir::owning(&opts.out, "shard folder", |d| d.join("shard.json").is_file(), report_entry)?;
    let started = Instant::now();
    let (per_seed, _, _) = measure(model, opts, &registry, &mine, staged.path())?;
    let mut seconds = BTreeMap::new();
    seconds.insert("wall".to_string(), started.elapsed().as_secs_f64());
    let report = ShardReport {
        chapter: registry.chapter.clone(),
        registry_sha256: registry_sha256(&opts.registry)?,
        seeds: opts.seeds.clone(),
        shard,
        tier: opts.tier.clone(),
        config: opts.base.clone(),
        per_seed,
        seconds,
        jobs: opts.jobs,
        source_sha256: crate::source::sha256(),
    };
    write_json(&staged.path().join("shard.json"), &report)?;
    staged.commit()?;
    Ok(report)
}

/// A check and a shard write to the same default folder: the one's output is not the other's
/// to replace, and "not a course-check folder" would be wrong about it. `shard`: whether the
/// output about to be written is a shard. The CLI asks before its header; the staged folder
/// refuses either way, in words less exact.
pub fn refuse_the_other_output(out: &Path, shard: bool) -> Result<()> {
    let (file, what) = if shard {
        ("report.json", "a whole check's report")
    } else {
        ("shard.json", "a shard of `check --shard`")
    };
    if out.join(file).is_file() {
        bail!(
            "{} holds {what} ({file}); give this check another --out, or move that folder away",
            out.display()
        );
    }
    Ok(())
}

/// A merged report's one timing: its slowest shard's wall seconds (in place of `wall`).
const SLOWEST_SHARD: &str = "slowest_shard";

/// What a check writes in its folder (see [`crate::pipeline::run_entry`]): its report or
/// shard, and run folders `seed-N[-run]/` holding what runs write.
fn report_entry(rel: &str) -> bool {
    match rel.split_once('/') {
        None => matches!(rel, "report.json" | "shard.json"),
        Some((top, rest)) => {
            top.starts_with("seed-") && (rest.is_empty() || crate::pipeline::run_entry(rest))
        }
    }
}

/// The chapter a shard folder was checked for and the tier it was measured on (its
/// shard.json's `chapter` and `tier`).
pub fn shard_origin(dir: &Path) -> Result<(String, String)> {
    let path = dir.join("shard.json");
    let text = crate::files::read_text(&path).with_context(|| {
        format!(
            "cannot read {} (run `course-check check <chapter> --shard I/N --out DIR` first)",
            path.display()
        )
    })?;
    let shard: ShardReport =
        serde_json::from_str(&text).with_context(|| format!("{} is not a shard report", path.display()))?;
    Ok((shard.chapter, shard.tier))
}

fn registry_sha256(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(crate::files::sha256_hex(&bytes))
}

/// Joins shard folders into one report folder at `out`: the same verdicts a single machine
/// would reach, judged here from every seed's figures.
/// `seeds` are the check's (the chapter's, or the `--seeds` each shard was given): shards of
/// a check over fewer seeds are refused, not merged into a report over those alone.
pub fn merge(
    shard_dirs: &[PathBuf],
    registry_path: &Path,
    base: &RunConfig,
    seeds: &[u64],
    out: &Path,
) -> Result<Report> {
    anyhow::ensure!(!shard_dirs.is_empty(), "merge needs at least one shard folder");
    let registry = Registry::load_over(registry_path, base)?;
    let sha = registry_sha256(registry_path)?;
    let mut shards = Vec::new();
    for dir in shard_dirs {
        let path = dir.join("shard.json");
        let text = crate::files::read_text(&path).with_context(|| {
            format!(
                "cannot read {} (run `course-check check {} --shard I/N --out DIR` first)",
                path.display(),
                registry.chapter
            )
        })?;
        let shard: ShardReport = serde_json::from_str(&text)
            .with_context(|| format!("{} is not a shard report", path.display()))?;
        shards.push((dir, shard));
    }
    refuse_out_among_shards(out, shard_dirs)?;
    let (_, first) = &shards[0];
    let source = crate::source::sha256();
    for (dir, s) in &shards {
        let name = dir.display();
        anyhow::ensure!(
            s.source_sha256 == source,
            "{name} was measured by a course-check built from other sources than this one; run every \
             shard and the merge with one build of one commit"
        );
        anyhow::ensure!(
            s.registry_sha256 == sha,
            "{name} was checked against another claims registry than {}",
            registry_path.display()
        );
        anyhow::ensure!(
            s.seeds == seeds,
            "{name} belongs to a check over seeds {:?}, not {seeds:?} (give merge the --seeds the shards were given)",
            s.seeds
        );
        let differ = crate::config::differences(&s.config, base);
        anyhow::ensure!(
            differ.is_empty(),
            "{name} was run with other settings than this merge takes ({}'s own, with any settings flags \
             given to merge): {}",
            registry.chapter,
            differ.join(", ")
        );
        anyhow::ensure!(
            s.tier == first.tier,
            "{name} was measured on tier '{}', not '{}'",
            s.tier,
            first.tier
        );
        anyhow::ensure!(
            s.shard.count == first.shard.count && (1..=s.shard.count).contains(&s.shard.index),
            "{name} is shard {}/{}, not one of {} shards",
            s.shard.index,
            s.shard.count,
            first.shard.count
        );
        let measured: Vec<u64> = s.per_seed.iter().map(|f| f.seed).collect();
        anyhow::ensure!(
            measured == s.shard.seeds(&s.seeds),
            "{name}/shard.json lists seeds {measured:?}, but shard {}/{} measures {:?}",
            s.shard.index,
            s.shard.count,
            s.shard.seeds(&s.seeds)
        );
    }
    let staged = StagedDir::owning(out, "report folder", |d| d.join("report.json").is_file(), report_entry)?;
    let mut per_seed = BTreeMap::new();
    let mut natives = None;
    for (dir, s) in &shards {
        for fig in &s.per_seed {
            anyhow::ensure!(
                !per_seed.contains_key(&fig.seed),
                "seed {} was measured by more than one shard",
                fig.seed
            );
            let recomputed = figures_on_disk(dir, fig.seed, first.seeds[0], base, &registry, &mut natives)?;
            if let Some(file) = changed_file(&fig.files, &recomputed.files) {
                bail!(
                    "{}/{file} is not the file the shard's check wrote; was the shard edited after its check? \
                     Run it again",
                    dir.display()
                );
            }
            anyhow::ensure!(
                serde_json::to_value(&recomputed)? == serde_json::to_value(fig)?,
                "{}/shard.json's figures for seed {} are not what its run folders hold; was the shard \
                 edited after its check? Run it again",
                dir.display(),
                fig.seed
            );
            for task in tasks_of(&registry, fig.seed, first.seeds[0]) {
                crate::files::copy_dir(&task.dir(dir), &task.dir(staged.path()))?;
            }
            per_seed.insert(fig.seed, recomputed);
        }
    }
    let mut ordered = Vec::new();
    for seed in &first.seeds {
        match per_seed.remove(seed) {
            Some(f) => ordered.push(f),
            None => bail!(
                "no shard measured seed {seed}; merge every shard of the check (1 to {})",
                first.shard.count
            ),
        }
    }
    let mut seconds = BTreeMap::new();
    let wall = shards.iter().filter_map(|(_, s)| s.seconds.get("wall")).fold(0.0f64, |a, b| a.max(*b));
    seconds.insert(SLOWEST_SHARD.to_string(), wall);
    let jobs = shards.iter().map(|(_, s)| s.jobs).sum();
    let report = assemble(&registry, &first.seeds, &first.tier, base, ordered, seconds, jobs)?;
    // The shards' runs share one (`same_natives`).
    let menagerie_ref = natives.map(|(_, v)| v.menagerie_ref).unwrap_or_default();
    let report = Report { menagerie_ref, ..report };
    write_json(&staged.path().join("report.json"), &report)?;
    staged.commit()?;
    Ok(report)
}

/// Every run a seed has in a check whose first seed is `first`: its clean run, then its named
/// runs.
fn tasks_of(registry: &Registry, seed: u64, first: u64) -> Vec<Task> {
    let mut tasks = vec![Task::clean(seed)];
    tasks.extend(named_runs(registry, seed, first).into_iter().map(|(t, _)| t));
    tasks
}

/// Every run of a report's check, each seed's clean run and then its named runs, as their
/// metrics.json under `out` hold them.
pub fn runs_of(report: &Report, out: &Path) -> Result<Vec<Metrics>> {
    let tasks = report.per_seed.iter().flat_map(|s| {
        let named = s.runs.keys().map(|name| Task { seed: s.seed, run: Some(name.clone()) });
        std::iter::once(Task::clean(s.seed)).chain(named)
    });
    tasks.map(|t| read_metrics(&t.dir(out).join("metrics.json"))).collect()
}

/// A seed's figures recomputed from a shard's run folders (of a check whose first seed is
/// `first`), each run's metrics.json checked to be that run's (its seed and settings), so a
/// folder swapped or copied in is named.
fn figures_on_disk(
    dir: &Path,
    seed: u64,
    first: u64,
    base: &RunConfig,
    registry: &Registry,
    natives: &mut Option<(PathBuf, crate::report::Versions)>,
) -> Result<SeedFigures> {
    let mut metrics = BTreeMap::new();
    for task in tasks_of(registry, seed, first) {
        let path = task.dir(dir).join("metrics.json");
        let m = read_metrics(&path).context("a shard's folder must hold every run of its seeds")?;
        same_natives(natives, &path, &m.versions)?;
        let want = task.config(base, registry)?;
        let differ = crate::config::differences(&m.config, &want);
        anyhow::ensure!(
            differ.is_empty(),
            "{} is not the metrics of {}: {}",
            path.display(),
            task.label(),
            differ.join(", ")
        );
        m.rates.check(m.eval_episodes).with_context(|| path.display().to_string())?;
        rates_follow_distances(&m).with_context(|| path.display().to_string())?;
        anyhow::ensure!(
            m.final_loss.is_nan() || crate::report::loss_bits(m.final_loss) == m.final_loss_bits,
            "{}: final_train_loss_bits {} are not the bits of final_train_loss {:e}",
            path.display(),
            m.final_loss_bits,
            m.final_loss
        );
        metrics.insert(task, m);
    }
    // Two runs never take the very same seconds at every stage: such a named run is the
    // clean run's folder copied in, and would "reproduce" the clean run by construction.
    let clean = &metrics[&Task::clean(seed)];
    for (task, m) in metrics.iter().filter(|(t, _)| t.run.is_some()) {
        anyhow::ensure!(
            m.seconds != clean.seconds,
            "{} holds {}'s very timings: a copy of that run's folder, not a run of its own",
            task.dir(dir).display(),
            Task::clean(seed).dir(dir).display()
        );
    }
    seed_figures(seed, &metrics, dir)
}

/// One check's runs are measured by one build on one set of native libraries: shards merged
/// from machines with another MuJoCo or libtorch (whose float bits differ) are not one check.
/// `seen` holds the first run's versions and where they were read.
fn same_natives(
    seen: &mut Option<(PathBuf, crate::report::Versions)>,
    path: &Path,
    v: &crate::report::Versions,
) -> Result<()> {
    match seen {
        None => *seen = Some((path.to_path_buf(), v.clone())),
        Some((first, w)) if w != v => bail!(
            "{} was measured with course-check {}, MuJoCo {}, libtorch {} and menagerie ref {}, but {} with {}, {}, {} and {}: one check's runs share one build and its libraries",
            path.display(),
            v.course_check,
            v.mujoco,
            v.libtorch,
            v.menagerie_ref,
            first.display(),
            w.course_check,
            w.mujoco,
            w.libtorch,
            w.menagerie_ref
        ),
        Some(_) => {}
    }
    Ok(())
}

/// Each rate of a run's metrics.json is the share of its final distances under the success
/// tolerance, as the run counted it: a rate edited by hand no longer matches them.
fn rates_follow_distances(m: &Metrics) -> Result<()> {
    for (key, rate) in [
        ("clone", m.rates.clone),
        ("noop", m.rates.noop),
        ("random", m.rates.random),
        ("expert", m.rates.expert),
        ("obs_swap_clone", m.rates.obs_swap_clone),
    ] {
        let d = m.final_distances.get(key).map(Vec::as_slice).unwrap_or_default();
        let hits = d.iter().filter(|x| **x < m.success_tol).count();
        anyhow::ensure!(
            d.len() == m.eval_episodes && hits == crate::interval::successes(rate, m.eval_episodes),
            "{key}_success_rate {rate} is not what final_distances.{key} says ({hits} of {} under {})",
            d.len(),
            m.success_tol
        );
    }
    Ok(())
}

/// Whether `report` (read from `dir/report.json`) is what its own run folders and the
/// registry at `registry_path` give: every seed's figures read again from the run folders,
/// every claim judged again, the pooled rates and the verdict. A report edited after its
/// check (a figure, a verdict, a threshold, a statement) or judged by another registry than
/// the chapter's is named, so it is never rendered as the chapter's check.
/// `registry_name` names the registry in messages.
pub fn recheck(report: &Report, dir: &Path, registry_path: &Path, registry_name: &str) -> Result<()> {
    let registry = Registry::load_over(registry_path, &report.config)?;
    let reg = registry_name;
    anyhow::ensure!(
        registry.chapter == report.chapter,
        "it is chapter {}'s, but {reg} holds chapter {}'s claims",
        report.chapter,
        registry.chapter
    );
    let first = *report.seeds.first().context("it lists no seeds")?;
    let listed: Vec<u64> = report.per_seed.iter().map(|f| f.seed).collect();
    anyhow::ensure!(
        listed == report.seeds,
        "its per_seed lists seeds {listed:?}, not its seeds {:?}",
        report.seeds
    );
    let mut per_seed = Vec::new();
    let mut natives = None;
    for fig in &report.per_seed {
        let disk = figures_on_disk(dir, fig.seed, first, &report.config, &registry, &mut natives)?;
        if let Some(file) = changed_file(&fig.files, &disk.files) {
            bail!("its {file} is not the file its check wrote (edited after its check?)");
        }
        anyhow::ensure!(
            serde_json::to_value(&disk)? == serde_json::to_value(fig)?,
            "its figures for seed {} are not what its run folders hold (edited after its check?)",
            fig.seed
        );
        per_seed.push(disk);
    }
    if let Some((path, v)) = &natives
        && v.menagerie_ref != report.menagerie_ref
    {
        bail!(
            "it says menagerie ref {:?}, but {} was measured at {:?} (edited after its check?)",
            report.menagerie_ref,
            path.display(),
            v.menagerie_ref
        );
    }
    let again = assemble(
        &registry,
        &report.seeds,
        &report.tier,
        &report.config,
        per_seed,
        report.seconds.clone(),
        report.jobs,
    )?;
    let ids = |r: &Report| r.claims.iter().map(|c| c.id.clone()).collect::<Vec<_>>();
    anyhow::ensure!(
        ids(&again) == ids(report),
        "it has the claims {:?}, but {reg} has {:?}",
        ids(report),
        ids(&again)
    );
    for (want, got) in again.claims.iter().zip(&report.claims) {
        let verdict = |c: &ClaimResult| match c.verdict {
            Verdict::Held => "held",
            Verdict::Failed => "failed",
            Verdict::NotReproduced => "not reproduced",
        };
        let (w, g) = (serde_json::to_value(want)?, serde_json::to_value(got)?);
        // A changed statement or gate reads the same in the verdicts and thresholds: name
        // the fields.
        let differ: std::collections::BTreeSet<&str> = match (w.as_object(), g.as_object()) {
            (Some(w), Some(g)) => {
                w.keys().chain(g.keys()).filter(|k| w.get(*k) != g.get(*k)).map(String::as_str).collect()
            }
            _ => Default::default(),
        };
        anyhow::ensure!(
            w == g,
            "its claim '{}' ({}; threshold: {}) is not what {reg} decides from its figures ({}; threshold: \
             {}): edited after its check, or judged by another registry (they differ in: {})",
            got.id,
            verdict(got),
            got.threshold,
            verdict(want),
            want.threshold,
            differ.into_iter().collect::<Vec<_>>().join(", ")
        );
    }
    anyhow::ensure!(
        serde_json::to_value(&again.pooled)? == serde_json::to_value(&report.pooled)?,
        "its pooled rates are not its seeds' figures pooled"
    );
    anyhow::ensure!(
        again.passed == report.passed,
        "it says passed: {} while its claims say otherwise",
        report.passed
    );
    Ok(())
}

/// An `out` inside a shard folder, or holding one, would copy the merge into itself or
/// replace its own inputs.
fn refuse_out_among_shards(out: &Path, shard_dirs: &[PathBuf]) -> Result<()> {
    let real = crate::files::resolved;
    let o = real(out);
    for dir in shard_dirs {
        let d = real(dir);
        anyhow::ensure!(
            !o.starts_with(&d) && !d.starts_with(&o),
            "--out {} would {} the shard folder {}; choose a folder outside the shards",
            out.display(),
            if o.starts_with(&d) && o != d { "sit inside" } else { "replace" },
            dir.display()
        );
    }
    Ok(())
}

fn assemble(
    registry: &Registry,
    seeds: &[u64],
    tier: &str,
    config: &RunConfig,
    per_seed: Vec<SeedFigures>,
    seconds: BTreeMap<String, f64>,
    jobs: usize,
) -> Result<Report> {
    let settings = |c: &crate::claims::ClaimSpec| {
        c.against.as_ref().and_then(|n| registry.runs.get(n)).map(|r| &r.settings)
    };
    let claims =
        registry.claims.iter().map(|c| judge(c, &per_seed, settings(c))).collect::<Result<Vec<_>>>()?;
    let passed = crate::claims::gates_held(&claims);
    Ok(Report {
        chapter: registry.chapter.clone(),
        title: registry.title.clone(),
        seeds: seeds.to_vec(),
        tier: tier.to_string(),
        passed,
        config: config.clone(),
        pooled: pooled(&per_seed),
        per_seed,
        claims,
        seconds,
        jobs,
        source_sha256: crate::source::sha256(),
        menagerie_ref: String::new(),
        shared: None,
    })
}

/// The runs `seeds` need under `out`: each seed's clean run, trained once and deployed as
/// every policy, and the registry's named runs (`first_seed` ones only when the check's first
/// seed is among `seeds`). The `timed_alone` run goes last, alone when asked. Returns the
/// figures per seed, that run's total seconds if the registry has such a run, and what the
/// runs shared.
fn measure(
    model: &Arc<MjModel>,
    opts: &VerifyOptions,
    registry: &Registry,
    seeds: &[u64],
    out: &Path,
) -> Result<(Vec<SeedFigures>, Option<f64>, Shared)> {
    let first = opts.seeds[0];
    let named = |seed: u64, alone: bool| -> Vec<Task> {
        named_runs(registry, seed, first).into_iter().filter(|(_, a)| *a == alone).map(|(t, _)| t).collect()
    };
    // Named runs first: a full extra run is the longest task, so it starts while the clean
    // runs fill the other cores.
    let mut tasks: Vec<Task> = seeds.iter().flat_map(|s| named(*s, false)).collect();
    tasks.extend(seeds.iter().map(|s| Task::clean(*s)));
    let last: Vec<Task> = seeds.iter().flat_map(|s| named(*s, true)).collect();
    let board = Board::new(tasks.iter().chain(&last), opts.progress);
    let mut results = BTreeMap::new();
    let memo = Memo::default();
    let recordings = Memo::default();
    let shared = (&memo, &recordings);
    if opts.time_one_run_alone {
        results.extend(run_pool(model, opts, registry, out, &tasks, &board, shared)?);
        results.extend(run_pool(model, opts, registry, out, &last, &board, shared)?);
    } else {
        tasks.extend(last.iter().cloned());
        results.extend(run_pool(model, opts, registry, out, &tasks, &board, shared)?);
    }
    board.finish();

    let metrics: BTreeMap<Task, Metrics> =
        results.iter().map(|(t, r)| (t.clone(), r.metrics.clone())).collect();
    let per_seed = seeds.iter().map(|&seed| seed_figures(seed, &metrics, out)).collect::<Result<Vec<_>>>()?;
    let one_run =
        last.first().and_then(|t| results.get(t)).and_then(|r| r.metrics.seconds.get("total").copied());
    let (mut taken_physics_steps, mut taken_held_steps) = (0, 0);
    for r in results.values() {
        let c = &r.metrics.config;
        let evaluation = crate::eval::physics_steps(c);
        let recording = if r.recording_taken { crate::record::physics_steps(c) } else { 0 };
        taken_physics_steps += r.taken.iter().filter(|t| **t).count() * evaluation + recording;
        taken_held_steps += if r.taken[crate::eval::NOOP] { evaluation } else { 0 };
    }
    let (made, taken) = memo.counts();
    let (recordings_made, recordings_taken) = recordings.counts();
    Ok((
        per_seed,
        one_run,
        Shared { made, taken, recordings_made, recordings_taken, taken_physics_steps, taken_held_steps },
    ))
}

/// The registry's named runs on `seed` (of a check whose first seed is `first`), each with
/// whether it is timed alone.
fn named_runs(registry: &Registry, seed: u64, first: u64) -> Vec<(Task, bool)> {
    registry
        .runs
        .iter()
        .filter(|(_, r)| r.on == OnSeeds::EverySeed || seed == first)
        .map(|(name, r)| (Task { seed, run: Some(name.clone()) }, r.timed_alone))
        .collect()
}

/// A seed's figures from its runs' metrics: the clean run's rates, and each of the seed's
/// named runs compared with it (their folders under `out`).
fn seed_figures(seed: u64, metrics: &BTreeMap<Task, Metrics>, out: &Path) -> Result<SeedFigures> {
    let clean_task = Task::clean(seed);
    let clean = &metrics[&clean_task];
    let mut fig = figures_of(seed, clean);
    for task in metrics.keys().filter(|t| t.seed == seed) {
        fig.files.extend(drawn_files(task, out)?);
    }
    for (task, run) in metrics.iter().filter(|(t, _)| t.seed == seed && t.run.is_some()) {
        let name = task.run.clone().unwrap_or_default();
        let cmp = compare_runs(clean, run, &clean_task.dir(out), &task.dir(out))?;
        fig.runs.insert(
            name,
            RunFigures {
                clone: run.rates.clone,
                final_loss: run.final_loss,
                final_loss_bits: run.final_loss_bits.clone(),
                ..cmp
            },
        );
    }
    Ok(fig)
}

/// Files of a run's folder under `out` that the page draws from, each by its path in the
/// report folder with its sha256. Every run writes both: a shard missing one, with its entry
/// taken out of shard.json, merged into a report without it.
fn drawn_files(task: &Task, out: &Path) -> Result<BTreeMap<String, String>> {
    let dir = task.dir(out);
    let folder = dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let mut files = BTreeMap::new();
    for name in ["metrics.json", "rollouts.json"] {
        let path = dir.join(name);
        let bytes = std::fs::read(&path)
            .with_context(|| format!("cannot read {}, which every run writes", path.display()))?;
        files.insert(format!("{folder}/{name}"), crate::files::sha256_hex(&bytes));
    }
    Ok(files)
}

/// The first file whose digest differs between what a check recorded and what is on disk
/// now (or that is only on one side).
fn changed_file<'a>(
    recorded: &'a BTreeMap<String, String>,
    disk: &'a BTreeMap<String, String>,
) -> Option<&'a str> {
    let names = recorded.keys().chain(disk.keys());
    names.map(String::as_str).find(|n| recorded.get(*n) != disk.get(*n))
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
        evaluation_keys: m.evaluation_keys.clone(),
        seconds: m.seconds.clone(),
        ..Default::default()
    }
}

fn run_pool(
    model: &Arc<MjModel>,
    opts: &VerifyOptions,
    registry: &Registry,
    out: &Path,
    tasks: &[Task],
    board: &Board,
    (memo, recordings): (&Memo<Evaluation>, &Memo<Recording>),
) -> Result<BTreeMap<Task, RunOutput>> {
    let queue = Mutex::new(tasks.iter().cloned().collect::<VecDeque<_>>());
    let done: Mutex<BTreeMap<Task, RunOutput>> = Mutex::new(BTreeMap::new());
    let failed: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let workers = opts.jobs.max(1).min(tasks.len());
    // The jobs share the machine's cores; one that runs out of tasks leaves its cores to the
    // ones still running.
    let pool = crate::budget::Pool::new(workers);
    // One job: takes tasks until none is left or one has failed.
    let job = || {
        loop {
            if failed.lock().unwrap().is_some() {
                return;
            }
            let Some(task) = queue.lock().unwrap().pop_front() else { return };
            let cfg = match task.config(&opts.base, registry) {
                Ok(c) => c,
                Err(e) => {
                    *failed.lock().unwrap() = Some(e.context(task.label()));
                    return;
                }
            };
            let mut progress = |e: Event| {
                if let Event::Stage(stage) = e {
                    board.set(&task, stage)
                }
            };
            let extras = pipeline::Extras {
                evaluations: (!task.makes_everything(registry)).then_some(memo),
                recordings: (!task.records_itself(registry)).then_some(recordings),
                ..Default::default()
            };
            match pipeline::run_sharing(
                &cfg,
                model,
                &opts.menagerie_ref,
                &task.dir(out),
                extras,
                &mut progress,
            ) {
                Ok(out) => {
                    done.lock().unwrap().insert(task, out);
                }
                Err(e) => {
                    *failed.lock().unwrap() = Some(e.context(task.label()));
                    return;
                }
            }
        }
    };
    std::thread::scope(|scope| {
        for _ in 0..workers {
            scope.spawn(|| pool.work(job));
        }
    });
    if let Some(e) = failed.into_inner().unwrap() {
        return Err(e);
    }
    Ok(done.into_inner().unwrap())
}

/// Two runs of one seed: metrics without timings, and every byte of every dataset file (its
/// metadata too: the claim says "dataset files", and data/ alone was compared before).
fn compare_runs(a: &Metrics, b: &Metrics, dir_a: &Path, dir_b: &Path) -> Result<RunFigures> {
    let metrics_identical = a.without_timings() == b.without_timings();
    let (fa, fb) = (dataset_files(&dir_a.join("dataset"))?, dataset_files(&dir_b.join("dataset"))?);
    let data_files_identical = !fa.is_empty() && fa == fb;
    let difference = if !metrics_identical {
        Some(format!(
            "metrics differ (clone {} vs {}, loss 0x{} vs 0x{})",
            a.rates.clone, b.rates.clone, a.final_loss_bits, b.final_loss_bits
        ))
    } else if !data_files_identical {
        Some(format!("the dataset's files differ ({})", first_difference(&fa, &fb)))
    } else {
        None
    };
    Ok(RunFigures { metrics_identical, data_files_identical, difference, ..Default::default() })
}

/// The first file by path that one list lacks or holds other bytes of.
fn first_difference(a: &[(PathBuf, Vec<u8>)], b: &[(PathBuf, Vec<u8>)]) -> String {
    let (ma, mb): (BTreeMap<_, _>, BTreeMap<_, _>) =
        (a.iter().map(|(p, v)| (p, v)).collect(), b.iter().map(|(p, v)| (p, v)).collect());
    let paths: std::collections::BTreeSet<&PathBuf> = ma.keys().chain(mb.keys()).copied().collect();
    let show = |p: &Path| p.to_string_lossy().replace('\\', "/");
    for p in paths {
        match (ma.get(p), mb.get(p)) {
            (Some(x), Some(y)) if x == y => {}
            (Some(_), Some(_)) => return show(p),
            (Some(_), None) | (None, Some(_)) => return format!("{} is in one run only", show(p)),
            (None, None) => {}
        }
    }
    "no dataset files".to_string()
}

/// Every file of the dataset folder, with its bytes, sorted by path.
pub fn dataset_files(dataset: &Path) -> Result<Vec<(PathBuf, Vec<u8>)>> {
    let mut files = Vec::new();
    let mut stack = vec![dataset.to_path_buf()];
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
    fn new<'a>(tasks: impl Iterator<Item = &'a Task>, enabled: bool) -> Board {
        let rows: Vec<(Task, Option<Stage>)> = tasks.map(|t| (t.clone(), None)).collect();
        let live = enabled && std::io::stderr().is_terminal();
        Board { rows: Mutex::new(rows), live, drawn: Mutex::new(0) }
    }

    fn set(&self, task: &Task, stage: Stage) {
        if let Some(row) = self.rows.lock().unwrap().iter_mut().find(|(t, _)| t == task) {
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

#[cfg(test)]
mod tests {
    use super::*;

    /// The `deterministic` claim says "dataset files": a difference in the metadata alone
    /// (data/ equal) is a difference, named by its file. Before, only data/ was compared.
    #[test]
    fn runs_differing_only_in_dataset_metadata_are_not_identical() {
        let m: Metrics = serde_json::from_str(include_str!("../tests/fixtures/metrics-clean.json")).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (dir.path().join("a"), dir.path().join("b"));
        for d in [&a, &b] {
            std::fs::create_dir_all(d.join("dataset/data/chunk-000")).unwrap();
            std::fs::create_dir_all(d.join("dataset/meta")).unwrap();
            std::fs::write(d.join("dataset/data/chunk-000/file-000.parquet"), b"rows").unwrap();
            std::fs::write(d.join("dataset/meta/info.json"), b"{}").unwrap();
        }
        let same = compare_runs(&m, &m, &a, &b).unwrap();
        assert!(same.metrics_identical && same.data_files_identical && same.difference.is_none());
        std::fs::write(b.join("dataset/meta/info.json"), b"{ }").unwrap();
        let r = compare_runs(&m, &m, &a, &b).unwrap();
        assert!(!r.data_files_identical);
        assert_eq!(r.difference.as_deref(), Some("the dataset's files differ (meta/info.json)"));
        std::fs::write(b.join("dataset/meta/stats.json"), b"{}").unwrap();
        std::fs::write(b.join("dataset/meta/info.json"), b"{}").unwrap();
        let r = compare_runs(&m, &m, &a, &b).unwrap();
        assert_eq!(
            r.difference.as_deref(),
            Some("the dataset's files differ (meta/stats.json is in one run only)")
        );
    }
}
