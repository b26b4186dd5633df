//! `course-check bench`: measured seconds per stage next to their floors (what the hardware
//! could do at best), so a slow stage says whether it is compute or overhead. Each timed run
//! is set against floors probed just before and just after it, and the Python loop runs in
//! the same rounds, so no ratio compares two minutes of a host whose speed swings.

mod floors;
mod python;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use anyhow::{Context, Result};
use mujoco_rs::prelude::*;

use floors::{Figures, Floors, Gemm, Kernel, Probe, cpu_ticks, steal_share};
pub use floors::{Machine, Peaks};

use crate::config::RunConfig;
use crate::pipeline;
use crate::report::Metrics;

/// FLOPs one training does, counting what the chapter's MLP needs: per sample, the forward
/// GEMMs, the weight gradients of all layers and the input gradients of all but the first.
pub fn training_flops(cfg: &RunConfig, frames: usize) -> f64 {
    let h = cfg.hidden_dim as f64;
    let (obs, act) = (crate::sim::OBS_DIM as f64, crate::sim::ACT_DIM as f64);
    let layers = 2.0 * (obs * h + h * h + h * act);
    let input_grads = 2.0 * (h * h + h * act);
    (2.0 * layers + input_grads) * frames as f64 * cfg.epochs as f64
}

/// Physics steps one run does: (recording, the five evaluations: clone, obs_swap, no-op,
/// random, expert).
pub fn physics_steps(cfg: &RunConfig) -> (usize, usize) {
    (crate::record::physics_steps(cfg), crate::eval::EVALUATIONS * crate::eval::physics_steps(cfg))
}

/// The CPU's family and model numbers and its widest vector unit, from /proc/cpuinfo: its
/// model name alone ("AMD EPYC") does not tell one generation from another, and the GEMM
/// floor depends on which it is.
fn cpu_kind() -> String {
    use crate::wallclock::cpuinfo;
    let flags = cpuinfo("flags").unwrap_or_default();
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let vector = if has("avx512f") {
        "AVX-512"
    } else if has("avx2") {
        "AVX2"
    } else {
        "no AVX2"
    };
    match (cpuinfo("cpu family"), cpuinfo("model")) {
        (Some(f), Some(m)) => format!("family {f}, model {m}, {vector}"),
        _ => std::env::consts::ARCH.to_string(),
    }
}

/// The one-minute load average, so a reader can tell a quiet machine's figures from a busy one's.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "unknown".into())
}

/// The median and the smallest of some timings (at least one).
fn median_and_best(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0])
}

/// The physics steps of a run's evaluations that hold a pose: the no-op's, one evaluation.
pub fn held_steps(cfg: &RunConfig) -> usize {
    crate::eval::physics_steps(cfg)
}

/// The work of some runs, from what each recorded: physics steps (recording and the five
/// evaluations), the no-op's held-pose steps among them, and training FLOPs.
pub fn work_of(runs: &[crate::report::Metrics]) -> (usize, usize, f64) {
    runs.iter().fold((0, 0, 0.0), |(steps, held, flops), m| {
        let (rec, eval) = physics_steps(&m.config);
        (steps + rec + eval, held + held_steps(&m.config), flops + training_flops(&m.config, m.frames))
    })
}

/// Wall seconds of a whole `course-check run` process.
fn whole_run(mut cmd: std::process::Command) -> Result<f64> {
    let started = Instant::now();
    let out = cmd.output().context("cannot start course-check run")?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        anyhow::bail!("course-check run failed: {}", err.lines().last().unwrap_or("no output"));
    }
    Ok(started.elapsed().as_secs_f64())
}

/// One timed round: a whole `course-check run` process between two probes of the floors, and
/// the Python loop beside it when there is one.
struct Round {
    before: Probe,
    after: Probe,
    metrics: Metrics,
    wall: f64,
    /// Steal's share of the cores' time while the run ran, where /proc/stat tells.
    steal: Option<f64>,
    python: Option<Result<python::Loop, String>>,
}

/// The stages a run times, and the last row of the table: their sum.
const STAGES: [&str; 4] = ["record", "train", "eval", "total"];

impl Round {
    /// The machine in this round, from the probes on either side of the run.
    fn probe(&self) -> Probe {
        self.before.around(self.after)
    }

    /// Each stage's floor on `at` (this round's best or its pace): physics steps over every
    /// core, training's FLOPs at the peak of the cores its lanes run on.
    fn floors(
        &self,
        cfg: &RunConfig,
        at: Figures,
        cores: usize,
        lanes: usize,
    ) -> BTreeMap<&'static str, f64> {
        let machine = at.machine(cores);
        let (rec, eval) = physics_steps(cfg);
        let peak = if lanes > 1 { machine.gemm_all_cores } else { at.one };
        let mut f = BTreeMap::from([
            ("record", machine.floor(rec, 0, 0.0)),
            ("train", training_flops(cfg, self.metrics.frames) / peak),
            ("eval", machine.floor(eval - held_steps(cfg), held_steps(cfg), 0.0)),
        ]);
        f.insert("total", f.values().sum());
        f
    }

    fn seconds(&self, stage: &str) -> f64 {
        self.metrics.seconds.get(stage).copied().unwrap_or(f64::NAN)
    }
}

/// `root` is the course (for the interop venv and the Python script); `model_dir` the fetched
/// `robotstudio_so101` folder, which the Python loop loads too; `run(out)` a whole
/// `course-check run` process writing to `out`. Returns the text and the peak kernels, for
/// [`bench_check`] to probe again.
pub fn bench(
    root: &Path,
    model: &Arc<MjModel>,
    model_dir: &Path,
    run: &dyn Fn(&Path) -> std::process::Command,
    out: &Path,
    runs: usize,
) -> Result<(String, Peaks)> {
    let cfg = RunConfig::default();
    let load = load_average();
    let floors = Floors::measure(model, &cfg)?;
    let (peaks, at_start) = floors.peaks();
    // The Python loop gets what the run gets: every core, for torch (its default).
    let cores = crate::budget::cores();
    let py = python::ready(root, model_dir);
    let mut rounds = Vec::new();
    for i in 0..runs.max(1) {
        // Python runs after the run in odd rounds and before it in even ones, so a host that
        // speeds up or slows down through the bench favours neither side.
        let py_first = i % 2 == 1;
        let loop_once = || py.as_ref().ok().map(|p| python::run_loop(root, p, model_dir, cores));
        let mut python = if py_first { loop_once() } else { None };
        let before = peaks.probe(model, cfg.steps)?;
        let ticks = cpu_ticks();
        let wall = whole_run(run(out))?;
        let steal = steal_share(ticks, cpu_ticks());
        let after = peaks.probe(model, cfg.steps)?;
        if !py_first {
            python = loop_once();
        }
        let metrics = crate::report::read_metrics(&out.join("metrics.json"))?;
        rounds.push(Round { before, after, metrics, wall, steal, python });
    }
    let mut o = String::new();
    machine_table(&mut o, &floors, &at_start, &load);
    let lanes = pipeline::train_config(&cfg).lanes_now();
    run_rounds(&mut o, &cfg, &rounds, &peaks, cores, lanes);
    // The probes left libtorch at their own thread count; training takes the run's.
    tch::set_num_threads(cfg.torch_threads as i32);
    engines_side_by_side(&mut o, &cfg, &out.join("dataset"))?;
    match &py {
        Ok(_) => python_rounds(&mut o, &rounds),
        Err(why) => {
            let _ = writeln!(o, "python loop side by side: skipped ({why})");
        }
    }
    Ok((o, peaks))
}

/// The machine measured in full before the runs: the CPU, `mj_step`, every GEMM kernel and
/// shape a floor may come from, the peaks, and the FMA units' own rate beside them.
fn machine_table(o: &mut String, f: &Floors, at_start: &Figures, load: &str) {
    let _ = writeln!(
        o,
        "measured on {} ({}; {} cores), load average {load} at the start",
        crate::wallclock::cpu_model(),
        cpu_kind(),
        crate::wallclock::cores()
    );
    let _ = writeln!(
        o,
        "  mj_step: {:.2} us (one thread, the expert reaching), {:.2} us with the servos holding a pose (the no-op's), before the runs",
        f.mj * 1e6,
        f.mj_held * 1e6
    );
    let _ = writeln!(
        o,
        "  f32 GEMM, libtorch {} matmul ({}), one thread, GFLOP/s:",
        env!("COURSE_CHECK_LIBTORCH_VERSION"),
        floors::gemm_library()
    );
    let _ = writeln!(o, "    MKL: {}", crate::mkl::dispatch());
    let _ = writeln!(
        o,
        "    {:>5.0}  1024 x 1024 x 1024 ({:.0} on all cores)",
        f.peak_one / 1e9,
        f.peak_all / 1e9
    );
    for ((name, (m, k, n)), rate) in f.shapes.iter().zip(&f.shape_flops) {
        let _ = writeln!(o, "    {:>5.0}  [{m} x {k}] x [{k} x {n}], {name}", rate / 1e9);
    }
    let (b, h, _) = f.half();
    if let Some([one, all, half]) = f.onednn {
        let _ = writeln!(o, "  f32 GEMM, oneDNN inner product (libtorch's mkldnn_linear), GFLOP/s:");
        let _ = writeln!(o, "    {:>5.0}  1024 x 1024 x 1024 ({:.0} on all cores)", one / 1e9, all / 1e9);
        let _ =
            writeln!(o, "    {:>5.0}  [{b} x {h}] x [{h} x {h}], hidden x hidden, half the rows", half / 1e9);
    }
    let _ = writeln!(
        o,
        "  one single-threaded matmul per core at once, [{b} x {h}] x [{h} x {h}]: {:.0} GFLOP/s all told",
        f.lanes_at_once / 1e9,
    );
    let _ = writeln!(
        o,
        "    peak: {:.0} GFLOP/s on one core (the best above), {:.0} on all cores",
        at_start.one / 1e9,
        at_start.all.max(at_start.one) / 1e9
    );
    let _ = writeln!(
        o,
        "    the FMA units at best ({}, twelve independent chains, one thread): {:.0} GFLOP/s; that peak is {:.0}% of it",
        f.fma.1,
        f.fma.0 / 1e9,
        100.0 * at_start.one / f.fma.0
    );
}

/// A share as a percentage, or "?" where /proc/stat did not tell.
fn percent(share: Option<f64>) -> String {
    share.map_or("?".into(), |s| format!("{:.1}%", 100.0 * s))
}

/// A kernel as the round table names it.
fn kernel_name(k: Kernel) -> String {
    let lib = |g: Gemm| match g {
        Gemm::Matmul => "matmul",
        Gemm::OneDnn => "oneDNN",
    };
    match k {
        Kernel::One(g, (m, k, n)) => format!("{} [{m} x {k}] x [{k} x {n}] on one thread", lib(g)),
        Kernel::All(g, (m, k, n)) => format!("{} [{m} x {k}] x [{k} x {n}] on every core", lib(g)),
        Kernel::Lanes((m, k, n)) => format!("a matmul [{m} x {k}] x [{k} x {n}] per core at once"),
    }
}

/// The rounds one by one (probes, total against its floor, wall), then each stage's median
/// and best time and the median and best of its per-round ratios.
fn run_rounds(o: &mut String, cfg: &RunConfig, rounds: &[Round], peaks: &Peaks, cores: usize, lanes: usize) {
    let _ = writeln!(
        o,
        "run --seed 0, {} round{} (default settings, a whole `course-check run` process each; {cores} cores: episodes split over them, training on {lanes} lane{}, libtorch threads {} per lane)",
        rounds.len(),
        if rounds.len() == 1 { "" } else { "s" },
        if lanes == 1 { "" } else { "s" },
        cfg.torch_threads
    );
    let _ = writeln!(
        o,
        "  floors probed just before and just after each run (mj_step; {}; {}): at best, the faster figure of the two probes' best batches; at pace, the mean of their median batches (what the host gave in those minutes)",
        kernel_name(peaks.one),
        kernel_name(peaks.all)
    );
    let _ = writeln!(o, "  {:>5} {:>8} {:>8} {:>6} | {:<36} | at pace", "", "", "", "", "at best");
    let cols = format!("{:>9} {:>7} {:>7} {:>7}", "mj_step", "GFLOP/s", "floor", "ratio");
    let _ = writeln!(o, "  {:>5} {:>8} {:>8} {:>6} | {cols} | {cols}", "round", "total", "wall", "steal");
    let best: Vec<_> = rounds.iter().map(|r| r.floors(cfg, r.probe().best, cores, lanes)).collect();
    let pace: Vec<_> = rounds.iter().map(|r| r.floors(cfg, r.probe().pace, cores, lanes)).collect();
    for (i, r) in rounds.iter().enumerate() {
        let total = r.seconds("total");
        let at = |fig: Figures, floor: f64| {
            format!(
                "{:>6.2} us {:>7.0} {floor:>7.2} {:>6.2}x",
                fig.mj_step * 1e6,
                fig.machine(cores).gemm_all_cores / 1e9,
                total / floor
            )
        };
        let _ = writeln!(
            o,
            "  {:>5} {total:>8.2} {:>8.2} {:>6} | {} | {}",
            i + 1,
            r.wall,
            percent(r.steal),
            at(r.probe().best, best[i]["total"]),
            at(r.probe().pace, pace[i]["total"])
        );
    }
    let _ = writeln!(
        o,
        "  {:<8} {:>8} {:>8} {:>8} {:>7} {:>7} {:>8} {:>7}  floor is (the median round's, at best)",
        "stage", "median", "best", "floor", "ratio", "best", "at pace", "ratio"
    );
    let (rec, eval) = physics_steps(cfg);
    let median = |v: Vec<f64>| median_and_best(v).0;
    for stage in STAGES {
        let (time, least) = median_and_best(rounds.iter().map(|r| r.seconds(stage)).collect());
        let floor = median(best.iter().map(|f| f[stage]).collect());
        let ratios = |floors: &[BTreeMap<&str, f64>]| {
            median_and_best(rounds.iter().zip(floors).map(|(r, f)| r.seconds(stage) / f[stage]).collect())
        };
        let ((ratio, best_ratio), (pace_ratio, _)) = (ratios(&best), ratios(&pace));
        let pace_floor = median(pace.iter().map(|f| f[stage]).collect());
        let steps = |n: usize| {
            format!("{n} physics steps x {:.2} us / {cores} cores", floor * cores as f64 / n as f64 * 1e6)
        };
        let why = match stage {
            "record" => steps(rec),
            "eval" => format!(
                "{eval} physics steps, {} of them the no-op's held pose, / {cores} cores",
                held_steps(cfg)
            ),
            "train" => {
                let flops = training_flops(cfg, rounds[0].metrics.frames);
                let on = if lanes > 1 { "all cores" } else { "one core" };
                format!("{flops:.2e} FLOPs / {:.0} GFLOP/s, {on}", flops / floor / 1e9)
            }
            _ => format!("({} physics steps in all)", rec + eval),
        };
        let _ = writeln!(
            o,
            "  {stage:<8} {time:>8.2} {least:>8.2} {floor:>8.2} {ratio:>6.2}x {best_ratio:>6.2}x {pace_floor:>8.2} {pace_ratio:>6.2}x  {why}"
        );
        if stage == "eval" {
            let r = median(rounds.iter().map(|r| r.seconds("report")).collect());
            let _ = writeln!(o, "  {:<8} {r:>8.2}", "report");
        }
    }
    let _ = writeln!(
        o,
        "  (ratio: the median of the rounds' ratios, best: the least; at pace: the same against the floor at the host's pace)"
    );
    lanes_of_training(o, cfg, rounds, cores, lanes);
    let first = &rounds[0].metrics;
    if rounds.len() > 1 {
        let same = rounds.iter().all(|r| r.metrics.without_timings() == first.without_timings());
        let _ = writeln!(
            o,
            "  the {} runs' metrics apart from timings: {}",
            rounds.len(),
            if same { "identical" } else { "DIFFER (a run is not a pure function of its flags)" }
        );
    }
    let _ = writeln!(
        o,
        "  rates: clone {:.3}, obs_swap clone {:.3}, no-op {:.3}, random {:.3}, expert {:.3}; final loss {:.3e}",
        first.rates.clone,
        first.rates.obs_swap_clone,
        first.rates.noop,
        first.rates.random,
        first.rates.expert,
        first.final_loss
    );
}

/// Where the median round's training spent its time: each lane's seconds running the
/// steps' parts and the rate they ran at, against one core's share of the probes' peak (at
/// best and at pace), the first lane's waits for the second, and the rest of the stage. So a
/// train stage above its floor says whether the kernels, the lanes or the host kept it there.
fn lanes_of_training(o: &mut String, cfg: &RunConfig, rounds: &[Round], cores: usize, lanes: usize) {
    let mut by_train: Vec<&Round> = rounds.iter().collect();
    by_train.sort_by(|a, b| a.seconds("train").total_cmp(&b.seconds("train")));
    let r = by_train[by_train.len() / 2];
    let Some(l) = crate::report::lane_seconds(&r.metrics) else {
        return;
    };
    let rate = training_flops(cfg, r.metrics.frames) / (l.busy[0] + l.busy[1]);
    let share =
        |fig: Figures| if lanes > 1 { fig.machine(cores).gemm_all_cores / cores as f64 } else { fig.one };
    let (best, pace) = (share(r.probe().best), share(r.probe().pace));
    let train = r.seconds("train");
    let (ran, waited) = if lanes > 1 {
        (
            format!("{:.2} s on the first lane and {:.2} s on the second", l.busy[0], l.busy[1]),
            format!(
                "; the first lane waited {:.2} s for the second ({:.0}% of the stage)",
                l.waiting,
                100.0 * l.waiting / train
            ),
        )
    } else {
        (format!("{:.2} s on one lane", l.busy[0]), String::new())
    };
    let _ = writeln!(
        o,
        "  train, the median round's: the steps' parts ran {ran}, at {:.0} GFLOP/s a lane: {:.2}x their time at the probes' best ({:.0} a core), {:.2}x at their pace ({:.0}){waited}; {:.2} s went outside the steps (minibatches, the steps' bookkeeping, the final loss, the policy saved and exported)",
        rate / 1e9,
        best / rate,
        best / 1e9,
        pace / rate,
        pace / 1e9,
        train - l.busy[0] - l.waiting
    );
}

/// Where the check's trainings spent their time, summed over its runs: the lanes' seconds
/// running the steps' parts and their rate next to the probes' one-thread kernel (a job's
/// lane has a core, or less), the first lanes' waits, and the rest of the train stages
/// (`train`, their seconds summed).
fn lanes_of_check(o: &mut String, runs: &[Metrics], train: f64, flops: f64, probe: Probe) {
    let Some(lanes) = runs.iter().map(crate::report::lane_seconds).collect::<Option<Vec<_>>>() else {
        return;
    };
    let sum = |f: fn(&crate::mlp::LaneSeconds) -> f64| lanes.iter().map(f).sum::<f64>();
    let (first, second, waited) = (sum(|l| l.busy[0]), sum(|l| l.busy[1]), sum(|l| l.waiting));
    let _ = writeln!(
        o,
        "  their trainings: the steps' parts ran {first:.1} s on first lanes and {second:.1} s on second ones, at {:.0} GFLOP/s a lane (the probes' one-thread kernel: {:.0} at best, {:.0} at pace); the first lanes waited {waited:.1} s; {:.1} s of the train stages went outside the steps",
        flops / (first + second) / 1e9,
        probe.best.one / 1e9,
        probe.pace.one / 1e9,
        train - first - waited
    );
}

/// The Python loop's stages next to the run's, and the ratios the issue asks about, round by
/// round: stage time against stage time, and whole process against whole process.
fn python_rounds(o: &mut String, rounds: &[Round]) {
    let loops: Vec<(&Round, &python::Loop)> = match rounds
        .iter()
        .map(|r| match &r.python {
            Some(Ok(l)) => Ok((r, l)),
            Some(Err(why)) => Err(why.clone()),
            None => Err("not run".into()),
        })
        .collect::<Result<Vec<_>, String>>()
    {
        Ok(l) => l,
        Err(why) => {
            let _ = writeln!(o, "python loop side by side: failed ({why})");
            return;
        }
    };
    let py = &loops[0].1.json;
    let _ = writeln!(
        o,
        "python side by side, in the same {} round{} (tests/bench_loop.py: mujoco {} + lerobot {} + torch {} eager, torch threads {}; record includes the dataset write; after the run in odd rounds, before it in even ones):",
        loops.len(),
        if loops.len() == 1 { "" } else { "s" },
        py["mujoco"].as_str().unwrap_or("?"),
        py["lerobot"].as_str().unwrap_or("?"),
        py["torch"].as_str().unwrap_or("?"),
        py["threads"]
    );
    let _ = writeln!(
        o,
        "  {:<8} {:>8} {:>13} {:>7}  (medians; ratio: the median round's)",
        "stage", "python", "course-check", "ratio"
    );
    let median = |v: Vec<f64>| median_and_best(v).0;
    for k in STAGES {
        let a = median(loops.iter().map(|(_, l)| l.seconds(k)).collect());
        let b = median(loops.iter().map(|(r, _)| r.seconds(k)).collect());
        let ratio = median(loops.iter().map(|(r, l)| r.seconds(k) / l.seconds(k)).collect());
        let _ = writeln!(o, "  {k:<8} {a:>8.2} {b:>13.2} {ratio:>7.2}");
    }
    let r = &py["rates"];
    let rate = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    let _ = writeln!(
        o,
        "  python rates: clone {:.3}, obs_swap clone {:.3}, no-op {:.3}, random {:.3}, expert {:.3}; final loss {:.3e}",
        rate("clone"),
        rate("obs_swap"),
        rate("noop"),
        rate("random"),
        rate("expert"),
        py["final_loss"].as_f64().unwrap_or(f64::NAN)
    );
    let list = |v: &[f64]| v.iter().map(|x| format!("{x:.2}")).collect::<Vec<_>>().join(", ");
    let stages: Vec<f64> = loops.iter().map(|(r, l)| r.seconds("total") / l.seconds("total")).collect();
    let startup = median(loops.iter().map(|(_, l)| l.seconds("startup")).collect());
    let _ = writeln!(
        o,
        "  stages: course-check run = {:.2} of python's loop (rounds: {}; python's {startup:.1} s of interpreter start and imports not counted)",
        median(stages.clone()),
        list(&stages)
    );
    let whole: Vec<f64> = loops.iter().map(|(r, l)| r.wall / l.wall).collect();
    let _ = writeln!(
        o,
        "  whole processes, start to exit (fetch check and model compile, or interpreter and imports, included): course-check run {:.2} s, python {:.2} s = {:.2} (rounds: {})",
        median(loops.iter().map(|(r, _)| r.wall).collect()),
        median(loops.iter().map(|(_, l)| l.wall).collect()),
        median(whole.clone()),
        list(&whole)
    );
}

/// Training alone on the run's dataset, one thread each: the fused path the CPU runs, and
/// libtorch's autograd and Adam, the engine a GPU tier trains with (`--device`), here on the
/// CPU: what the fused path buys, and that both reach the same loss.
fn engines_side_by_side(o: &mut String, cfg: &RunConfig, dataset: &Path) -> Result<()> {
    use crate::train::{Engine, TrainConfig, train};
    let ds = crate::dataset::read_dataset(dataset)?;
    let one_lane = TrainConfig { lanes: Some(1), ..pipeline::train_config(cfg) };
    let timed = |engine: Engine| -> Result<(f64, f64)> {
        let t = Instant::now();
        let trained = train(&ds, &TrainConfig { engine, ..one_lane.clone() })?;
        Ok((t.elapsed().as_secs_f64(), trained.final_loss))
    };
    let (fused, fused_loss) = timed(Engine::Fused)?;
    let (autograd, autograd_loss) = timed(Engine::Autograd(tch::Device::Cpu))?;
    let _ = writeln!(
        o,
        "  training alone, one thread: fused {fused:.2} s, libtorch autograd + Adam (a GPU tier's engine) {autograd:.2} s = {:.2}x; final loss {fused_loss:.3e} and {autograd_loss:.3e}",
        autograd / fused
    );
    Ok(())
}

/// The chapter check over `seeds`, timed, next to its floor (every run's physics steps and
/// training FLOPs spread over every core, at the `peaks` probed around it) and to the naive way a reader would do
/// it: two full runs per seed (clean, then `--break obs_swap`), one after the other, estimated
/// from the measured time of one default run.
pub fn bench_check(
    peaks: &Peaks,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &Path,
    chapter: &crate::chapter::Chapter,
    seeds: &[u64],
) -> Result<String> {
    let opts = crate::verify::VerifyOptions {
        seeds: seeds.to_vec(),
        jobs: crate::wallclock::cores(),
        base: chapter.run.clone(),
        out: out.join(&chapter.id),
        registry: chapter.registry_path(),
        tier: crate::wallclock::detect_tier(),
        menagerie_ref: menagerie_ref.to_string(),
        progress: false,
        time_one_run_alone: true,
    };
    // The floor is the machine of the check's own minutes: probed just before and just after.
    let before = peaks.probe(model, opts.base.steps)?;
    let ticks = cpu_ticks();
    let report = crate::verify::verify(model, &opts)?;
    let steal = steal_share(ticks, cpu_ticks());
    let after = peaks.probe(model, opts.base.steps)?;
    let probe = before.around(after);
    let machine = probe.best.machine(crate::budget::cores());
    let pace = probe.pace.machine(machine.cores);
    let wall = report.seconds["wall"];
    let runs = crate::verify::runs_of(&report, &opts.out)?;
    let (steps, held, flops) = work_of(&runs);
    // The floor is the work the check did: not the evaluations and recordings its runs took
    // from another.
    let taken = report.shared.as_ref().map_or((0, 0), |s| (s.taken_physics_steps, s.taken_held_steps));
    let (steps, held) = (steps - taken.0, held - taken.1);
    let floor = machine.floor(steps - held, held, flops);
    let extra: usize = report.per_seed.iter().map(|s| s.runs.len()).sum();
    let names: std::collections::BTreeSet<&String> =
        report.per_seed.iter().flat_map(|s| s.runs.keys()).collect();
    let mut stage: BTreeMap<&str, f64> = Default::default();
    for m in &runs {
        for k in ["record", "train", "eval", "report"] {
            *stage.entry(k).or_default() += m.seconds.get(k).copied().unwrap_or(0.0);
        }
    }
    let mut o = String::new();
    let _ = writeln!(
        o,
        "{} over {} seed{} ({} runs: one per seed + {extra} of the registry's runs {names:?}) with {} jobs:",
        chapter.id,
        seeds.len(),
        if seeds.len() == 1 { "" } else { "s" },
        seeds.len() + extra,
        opts.jobs
    );
    let _ = writeln!(
        o,
        "  wall {wall:.1} s; {}; steal {} of the cores' time meanwhile (/proc/stat)",
        if report.passed { "all gating claims held" } else { "CHECK FAILED" },
        percent(steal)
    );
    if let Some(s) = &report.shared {
        let _ = writeln!(
            o,
            "  evaluations: {} made, {} taken from a run that had made the same one; recordings: {} made, {} taken likewise ({} physics steps not stepped again)",
            s.made, s.taken, s.recordings_made, s.recordings_taken, s.taken_physics_steps
        );
    }
    let _ = writeln!(
        o,
        "  summed over the {} runs (seconds each run took, {} at a time): record {:.1} s, train {:.1} s, eval {:.1} s, report {:.2} s",
        runs.len(),
        opts.jobs,
        stage["record"],
        stage["train"],
        stage["eval"],
        stage["report"]
    );
    lanes_of_check(&mut o, &runs, stage["train"], flops, probe);
    let _ = writeln!(
        o,
        "  floor {floor:.2} s = {} physics steps x {:.2} us and {held} of a held pose x {:.2} us, over {} cores, + {flops:.2e} FLOPs / {:.0} GFLOP/s: wall is {:.2}x it",
        steps - held,
        machine.mj_step * 1e6,
        machine.mj_held * 1e6,
        machine.cores,
        machine.gemm_all_cores / 1e9,
        wall / floor
    );
    let _ = writeln!(
        o,
        "  probed just before and just after the check: mj_step {:.2} and {:.2} us, GEMM on all cores {:.0} and {:.0} GFLOP/s; the floor takes the faster of each",
        before.best.mj_step * 1e6,
        after.best.mj_step * 1e6,
        before.best.machine(machine.cores).gemm_all_cores / 1e9,
        after.best.machine(machine.cores).gemm_all_cores / 1e9
    );
    let at_pace = pace.floor(steps - held, held, flops);
    let _ = writeln!(
        o,
        "  at the host's pace around it: mj_step {:.2} us, GEMM {:.0} GFLOP/s (the probes' median batches): floor {at_pace:.2} s, wall is {:.2}x it",
        pace.mj_step * 1e6,
        pace.gemm_all_cores / 1e9,
        wall / at_pace
    );
    match report.seconds.get("one_run_alone") {
        Some(&one) => {
            let _ = writeln!(o, "  one default run alone (the timed_alone run, after the pool): {one:.1} s");
            let _ = writeln!(
                o,
                "  naive (2 full runs per seed, serial): about {:.1} s = 2 x {} x {one:.1} s, and it still would not test determinism or the raw loss",
                2.0 * seeds.len() as f64 * one,
                seeds.len()
            );
        }
        None => {
            let _ = writeln!(o, "  one run alone: not timed (the registry has no timed_alone run)");
        }
    }
    Ok(o)
}
