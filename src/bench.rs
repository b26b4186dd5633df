//! `course-check bench`: measured seconds per stage next to their floors (what the hardware
//! could do at best), so a slow stage says whether it is compute or overhead.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use mujoco_rs::prelude::*;

use crate::config::EVAL_SEED_BASE;
use crate::config::RunConfig;
use crate::expert;
use crate::pipeline;
use crate::sim::{PHYSICS_STEPS_PER_ACTION, ReachEnv};

/// Seconds per `mj_step` on the box scene while the expert reaches, one thread, over
/// `episodes` episodes of `steps` actions: what recording steps through, and most of
/// evaluation. (A held pose steps about twice as fast, so it would set a floor too low.) Each
/// episode's time is its best of three passes, as for the GEMMs: on a shared host a
/// neighbour's burst moved a single pass's figure between 12.5 and 24 us.
pub fn seconds_per_mj_step(model: &Arc<MjModel>, episodes: usize, steps: usize) -> Result<f64> {
    let mut env = ReachEnv::new(model.clone())?;
    let mut best = vec![f64::INFINITY; episodes];
    for _ in 0..3 {
        for (e, best) in best.iter_mut().enumerate() {
            let obs = env.reset(EVAL_SEED_BASE + e as u64);
            let target = expert::target(obs[6] as f64, obs[7] as f64);
            let t = Instant::now();
            for _ in 0..steps {
                env.step(&target);
            }
            *best = best.min(t.elapsed().as_secs_f64());
        }
    }
    Ok(best.iter().sum::<f64>() / (episodes * steps * PHYSICS_STEPS_PER_ACTION) as f64)
}

/// The GEMM kernels libtorch offers on a CPU: its matmul (MKL's sgemm where libtorch has
/// MKL), and oneDNN's inner product (`mkldnn_linear`), which is not tied to a CPU vendor. The
/// floor takes the faster: it must be the hardware's, and MKL may take a slow path off Intel.
#[derive(Clone, Copy)]
pub enum Gemm {
    Matmul,
    OneDnn,
}

/// f32 GEMM throughput here, in FLOP/s: [m, k] x [k, n] with `threads` threads, best of a few
/// timed batches so a neighbour's burst does not set the figure.
pub fn gemm_flops(kernel: Gemm, threads: usize, (m, k, n): (i64, i64, i64), reps: usize) -> f64 {
    tch::set_num_threads(threads as i32);
    let f32 = (tch::Kind::Float, tch::Device::Cpu);
    let a = tch::Tensor::rand([m, k], f32);
    let run: Box<dyn Fn()> = match kernel {
        Gemm::Matmul => {
            let (b, out) = (tch::Tensor::rand([k, n], f32), tch::Tensor::zeros([m, n], f32));
            Box::new(move || {
                let _ = a.mm_out(&out, &b);
            })
        }
        Gemm::OneDnn => {
            // Both operands in oneDNN's own layout, as a training written for it would keep them.
            let (a, w) = (a.to_mkldnn(), tch::Tensor::rand([n, k], f32).to_mkldnn());
            Box::new(move || {
                let _ = a.mkldnn_linear(&w, None::<tch::Tensor>);
            })
        }
    };
    run(); // warm up
    let best = least_seconds(5, || (0..reps).for_each(|_| run())) / reps as f64;
    (2 * m * k * n) as f64 / best
}

/// The shortest of `batches` timed calls of `batch`: on a shared host a neighbour's burst
/// lands on some batches, and the least is the machine's own figure.
fn least_seconds(batches: usize, mut batch: impl FnMut()) -> f64 {
    (0..batches)
        .map(|_| {
            let t = Instant::now();
            batch();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// f32 GEMM throughput of `copies` threads at once, each running libtorch's matmul on its own
/// [m, k] x [k, n] with one intra-op thread (as training's lanes do), in FLOP/s all told.
pub fn concurrent_gemm_flops(copies: usize, shape: (i64, i64, i64), reps: usize) -> f64 {
    let threads = tch::get_num_threads();
    let rates: Vec<f64> = std::thread::scope(|scope| {
        let lanes: Vec<_> = (0..copies.max(1))
            .map(|_| scope.spawn(move || gemm_flops(Gemm::Matmul, 1, shape, reps)))
            .collect();
        lanes.into_iter().map(|l| l.join().unwrap_or(0.0)).collect()
    });
    tch::set_num_threads(threads);
    // Each copy's best batch overlapped the others' (5 batches each, started together), so
    // the sum is what the cores did side by side.
    rates.iter().sum()
}

/// The CPU's f32 fused multiply-add rate on one thread at best, in FLOP/s, and the vector
/// width that reached it: twelve independent chains of FMAs, no memory traffic, best of ten
/// batches, in each width the CPU has (AVX-512 is no faster than AVX2 where it runs on 256-bit
/// units). No GEMM reaches it; it shows how close the fastest one comes, so a floor set by a
/// library's GEMM can be told from the silicon's.
pub fn fma_peak() -> (f64, &'static str) {
    let mut widths: Vec<(f64, &'static str)> = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        const BATCH: usize = 4_000_000;
        let rate = |chains: fn(usize) -> f64, lanes: usize| {
            // The count passes through black_box after the clock is read, so the pure loop
            // cannot be moved ahead of it.
            let least = least_seconds(10, || {
                std::hint::black_box(chains(std::hint::black_box(BATCH)));
            });
            (12 * BATCH * lanes * 2) as f64 / least
        };
        use std::arch::is_x86_feature_detected as has;
        if has!("avx2") && has!("fma") {
            // SAFETY: the CPU has AVX2 and FMA (checked above).
            widths.push((rate(|n| unsafe { fma_chains_avx2(n) }, 8), "AVX2"));
        }
        if has!("avx512f") {
            // SAFETY: the CPU has AVX-512F (checked above).
            widths.push((rate(|n| unsafe { fma_chains_avx512(n) }, 16), "AVX-512"));
        }
    }
    widths.into_iter().max_by(|a, b| a.0.total_cmp(&b.0)).unwrap_or((f64::NAN, "no FMA unit measured"))
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_chains_avx512(n: usize) -> f64 {
    use std::arch::x86_64::*;
    let (b, c) = (_mm512_set1_ps(1.000_000_1), _mm512_set1_ps(1e-7));
    let mut acc = [_mm512_set1_ps(1.0); 12];
    for _ in 0..n {
        for a in &mut acc {
            *a = _mm512_fmadd_ps(*a, b, c);
        }
    }
    acc.iter().map(|a| _mm512_reduce_add_ps(*a) as f64).sum()
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_chains_avx2(n: usize) -> f64 {
    use std::arch::x86_64::*;
    let (b, c) = (_mm256_set1_ps(1.000_000_1), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..n {
        for a in &mut acc {
            *a = _mm256_fmadd_ps(*a, b, c);
        }
    }
    let mut lanes = [0f32; 8];
    let mut sum = 0.0;
    for a in &acc {
        // SAFETY: eight f32 lanes into an eight-float array.
        unsafe { _mm256_storeu_ps(lanes.as_mut_ptr(), *a) };
        sum += lanes.iter().map(|&x| x as f64).sum::<f64>();
    }
    sum
}

/// Which GEMM library libtorch was built with (its CPU matmul goes to MKL when present).
pub fn gemm_library() -> &'static str {
    if tch::utils::has_mkl() { "MKL sgemm" } else { "libtorch's BLAS" }
}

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

/// The lerobot venv's python (`COURSE_CHECK_LEROBOT_PYTHON`, else the Makefile's place).
fn interop_python(root: &std::path::Path) -> Option<std::path::PathBuf> {
    let p = std::env::var_os("COURSE_CHECK_LEROBOT_PYTHON")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| root.join(".native/lerobot-venv/bin/python"));
    p.is_file().then_some(p)
}

/// Runs a bench script of tests/ with the interop venv's python: its last stdout line as
/// JSON, or why it could not run.
fn python_json(
    root: &std::path::Path,
    script: &str,
    args: &[&std::ffi::OsStr],
) -> Result<serde_json::Value, String> {
    let py = interop_python(root).ok_or("no interop venv (make lerobot)")?;
    let out = std::process::Command::new(&py)
        .arg(root.join("tests").join(script))
        .args(args)
        .output()
        .map_err(|e| format!("cannot start {}: {e}", py.display()))?;
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last().unwrap_or("")).map_err(|_| {
        let err = String::from_utf8_lossy(&out.stderr);
        format!("{script} failed: {}", err.lines().last().unwrap_or("no output"))
    })
}

/// The whole loop in Python (tests/bench_loop.py: mujoco + lerobot + eager torch) on the model
/// folder, with the process's wall time from outside, or why it could not run (no venv, or a
/// venv without mujoco: `make lerobot`).
fn python_loop(
    root: &std::path::Path,
    model_dir: &std::path::Path,
    threads: usize,
) -> Result<(serde_json::Value, f64), String> {
    let py = interop_python(root).ok_or("no interop venv (make lerobot)")?;
    let has_mujoco = std::process::Command::new(&py)
        .args(["-c", "import mujoco"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_mujoco {
        return Err(format!("{} has no mujoco (make lerobot installs it)", py.display()));
    }
    if !model_dir.join(crate::fetch::SCENE).is_file() {
        return Err(format!("no {} in {}", crate::fetch::SCENE, model_dir.display()));
    }
    let t = threads.to_string();
    let started = Instant::now();
    let out = python_json(root, "bench_loop.py", &[model_dir.as_os_str(), "--threads".as_ref(), t.as_ref()])?;
    Ok((out, started.elapsed().as_secs_f64()))
}

/// Wall seconds of a whole `course-check run` process, or why it failed.
fn whole_run(mut cmd: std::process::Command) -> Result<f64, String> {
    let started = Instant::now();
    let out = cmd.output().map_err(|e| format!("cannot start course-check run: {e}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(format!("course-check run failed: {}", err.lines().last().unwrap_or("no output")));
    }
    Ok(started.elapsed().as_secs_f64())
}

/// The Python loop's stages next to the run's, and the ratios the issue asks about: stage
/// time against stage time, and whole process against whole process.
fn side_by_side(
    o: &mut String,
    (py, py_wall): (&serde_json::Value, f64),
    seconds: &std::collections::BTreeMap<&str, (f64, f64)>,
    run_wall: Result<f64, String>,
    load: &str,
) {
    // course-check's side: each stage's median over the timed runs.
    let (p, s) = (&py["seconds"], |k: &str| seconds[k].0);
    let _ = writeln!(
        o,
        "python side by side (tests/bench_loop.py: mujoco {} + lerobot {} + torch {} eager, torch threads {}; record includes the dataset write), load average {load} at its start:",
        py["mujoco"].as_str().unwrap_or("?"),
        py["lerobot"].as_str().unwrap_or("?"),
        py["torch"].as_str().unwrap_or("?"),
        py["threads"]
    );
    let _ = writeln!(o, "  {:<8} {:>8} {:>13} {:>7}", "stage", "python", "course-check", "ratio");
    for k in ["record", "train", "eval", "total"] {
        let (a, b) = (p[k].as_f64().unwrap_or(f64::NAN), s(k));
        let _ = writeln!(o, "  {k:<8} {a:>8.2} {b:>13.2} {:>7.2}", b / a);
    }
    let startup = p["startup"].as_f64().unwrap_or(f64::NAN);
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
    let total = p["total"].as_f64().unwrap_or(f64::NAN);
    let _ = writeln!(
        o,
        "  stages: course-check run = {:.2} of python's loop (python's {startup:.1} s of interpreter start and imports not counted)",
        s("total") / total,
    );
    match run_wall {
        Ok(w) => {
            let _ = writeln!(
                o,
                "  whole processes, start to exit (fetch check and model compile, or interpreter and imports, included): course-check run {w:.2} s, python {py_wall:.2} s = {:.2}",
                w / py_wall
            );
        }
        Err(why) => {
            let _ = writeln!(o, "  whole processes: not timed ({why})");
        }
    }
}

/// The median and the smallest of some timings (at least one).
fn median_and_best(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 2], v[0])
}

/// The two figures a stage's floor is made of, as `bench` measured them: seconds per physics
/// step on one thread, and the fastest f32 GEMM rate on all cores together.
#[derive(Clone, Copy, Debug)]
pub struct Machine {
    pub mj_step: f64,
    pub gemm_all_cores: f64,
    pub cores: usize,
}

impl Machine {
    /// The least time `steps` physics steps and `flops` of training can take here, each
    /// spread over every core.
    pub fn floor(&self, steps: usize, flops: f64) -> f64 {
        steps as f64 * self.mj_step / self.cores as f64 + flops / self.gemm_all_cores
    }
}

/// The work of some runs, from what each recorded: physics steps (recording and the five
/// evaluations) and training FLOPs.
pub fn work_of(runs: &[crate::report::Metrics]) -> (usize, f64) {
    runs.iter().fold((0, 0.0), |(steps, flops), m| {
        let (rec, eval) = physics_steps(&m.config);
        (steps + rec + eval, flops + training_flops(&m.config, m.frames))
    })
}

/// What the machine can do at best: seconds per physics step, and GEMM rates in FLOP/s.
struct Floors {
    mj: f64,
    peak_one: f64,
    peak_all: f64,
    /// The shapes one training step multiplies (rows = batch size), at one thread: whole,
    /// and in the halves each of the step's two parts multiplies (`crate::mlp`).
    shapes: [(&'static str, (i64, i64, i64)); 6],
    shape_flops: Vec<f64>,
    /// oneDNN's inner product where libtorch has it: 1024^3 on one core and on all, and
    /// the hidden layer's shape with half the rows on one.
    onednn: Option<[f64; 3]>,
    /// One single-threaded matmul per core at once, on the hidden layer's shape with half the
    /// rows: what training's lanes multiply side by side.
    lanes_at_once: f64,
    /// [`fma_peak`]: the silicon's rate on one core, for comparison.
    fma: (f64, &'static str),
}

impl Floors {
    fn measure(model: &Arc<MjModel>, cfg: &RunConfig) -> Result<Floors> {
        let mj = seconds_per_mj_step(model, 20, cfg.steps)?;
        let big = (1024, 1024, 1024);
        let peak_one = gemm_flops(Gemm::Matmul, 1, big, 10);
        let peak_all = gemm_flops(Gemm::Matmul, crate::wallclock::cores(), big, 20);
        let (b, h) = (cfg.batch_size as i64, cfg.hidden_dim as i64);
        let (obs, act) = (crate::sim::OBS_DIM as i64, crate::sim::ACT_DIM as i64);
        let shapes = [
            ("hidden x hidden (forward, input grad)", (b, h, h)),
            ("the same, half the rows", (b / 2, h, h)),
            ("weight grad, hidden x hidden", (h, b, h)),
            ("the same, half the units", (h / 2, b, h)),
            ("first layer forward", (b, obs, h)),
            ("output layer forward", (b, h, act)),
        ];
        let shape_flops = shapes.iter().map(|(_, s)| gemm_flops(Gemm::Matmul, 1, *s, 200)).collect();
        let onednn = tch::utils::has_mkldnn().then(|| {
            [
                gemm_flops(Gemm::OneDnn, 1, big, 10),
                gemm_flops(Gemm::OneDnn, crate::wallclock::cores(), big, 20),
                gemm_flops(Gemm::OneDnn, 1, (b / 2, h, h), 200),
            ]
        });
        let lanes_at_once = concurrent_gemm_flops(crate::wallclock::cores(), (b / 2, h, h), 200);
        let fma = fma_peak();
        Ok(Floors { mj, peak_one, peak_all, shapes, shape_flops, onednn, lanes_at_once, fma })
    }

    fn best(self, other: Floors) -> Floors {
        Floors {
            mj: self.mj.min(other.mj),
            peak_one: self.peak_one.max(other.peak_one),
            peak_all: self.peak_all.max(other.peak_all),
            shapes: self.shapes,
            shape_flops: self.shape_flops.iter().zip(&other.shape_flops).map(|(a, b)| a.max(*b)).collect(),
            onednn: match (self.onednn, other.onednn) {
                (Some(a), Some(b)) => Some([0, 1, 2].map(|i| a[i].max(b[i]))),
                (a, b) => a.or(b),
            },
            lanes_at_once: self.lanes_at_once.max(other.lanes_at_once),
            fma: if other.fma.0 > self.fma.0 { other.fma } else { self.fma },
        }
    }
}

/// `root` is the course (for the interop venv and the Python script).
/// `model_dir` is the fetched `robotstudio_so101` folder, which the Python loop loads too.
pub fn bench(
    root: &std::path::Path,
    model: &Arc<MjModel>,
    model_dir: &std::path::Path,
    menagerie_ref: &str,
    out: &std::path::Path,
    whole: std::process::Command,
    runs: usize,
) -> Result<(String, Machine)> {
    let cfg = RunConfig::default();
    let load = load_average();
    // Measured before the runs and again after them, keeping the best of each figure, so a
    // busy minute on one side does not lift a floor.
    let before = Floors::measure(model, &cfg)?;
    let mut timed = Vec::new();
    let mut walls = Vec::new();
    for _ in 0..runs.max(1) {
        let t = Instant::now();
        timed.push(pipeline::run(&cfg, model, menagerie_ref, out, &mut |_| {})?);
        walls.push(t.elapsed().as_secs_f64());
    }
    let Floors { mj, peak_one, peak_all: mkl_all, shapes, shape_flops, onednn, lanes_at_once, fma } =
        before.best(Floors::measure(model, &cfg)?);
    // The fastest kernel on this CPU sets the floors, whichever library it is in.
    let [dnn_one, dnn_all, dnn_half] = onednn.unwrap_or([0.0; 3]);
    let peak = shape_flops.iter().copied().chain([dnn_one, dnn_half]).fold(peak_one, f64::max);
    let peak_all = mkl_all.max(dnn_all).max(lanes_at_once);
    tch::set_num_threads(cfg.torch_threads as i32);
    let run = &timed[0];
    let same = timed.iter().all(|r| r.metrics.without_timings() == run.metrics.without_timings());
    // Each stage's median over the runs, and its best: the host is shared, and one run's
    // figure can land on a neighbour's burst.
    let stat = |k: &str| median_and_best(timed.iter().map(|r| r.metrics.seconds[k]).collect());
    let s: std::collections::BTreeMap<&str, (f64, f64)> =
        ["record", "train", "eval", "report", "total"].into_iter().map(|k| (k, stat(k))).collect();
    let (wall, _) = median_and_best(walls);
    let (rec_steps, eval_steps) = physics_steps(&cfg);
    let flops = training_flops(&cfg, run.metrics.frames);
    let mut o = String::new();
    let _ = writeln!(
        o,
        "measured on {} ({}; {} cores), load average {load} at the start",
        crate::wallclock::cpu_model(),
        cpu_kind(),
        crate::wallclock::cores()
    );
    let _ = writeln!(
        o,
        "  mj_step: {:.2} us (one thread, the expert reaching); floors are the best of before and after the run",
        mj * 1e6
    );
    let _ = writeln!(
        o,
        "  f32 GEMM, libtorch {} matmul ({}), one thread, GFLOP/s:",
        env!("COURSE_CHECK_LIBTORCH_VERSION"),
        gemm_library()
    );
    let _ = writeln!(o, "    MKL: {}", crate::mkl::dispatch());
    let _ =
        writeln!(o, "    {:>5.0}  1024 x 1024 x 1024 ({:.0} on all cores)", peak_one / 1e9, mkl_all / 1e9);
    for ((name, (m, k, n)), f) in shapes.iter().zip(&shape_flops) {
        let _ = writeln!(o, "    {:>5.0}  [{m} x {k}] x [{k} x {n}], {name}", f / 1e9);
    }
    if let Some([one, all, half]) = onednn {
        let _ = writeln!(o, "  f32 GEMM, oneDNN inner product (libtorch's mkldnn_linear), GFLOP/s:");
        let (b, h) = (cfg.batch_size / 2, cfg.hidden_dim);
        let _ = writeln!(o, "    {:>5.0}  1024 x 1024 x 1024 ({:.0} on all cores)", one / 1e9, all / 1e9);
        let _ =
            writeln!(o, "    {:>5.0}  [{b} x {h}] x [{h} x {h}], hidden x hidden, half the rows", half / 1e9);
    }
    let _ = writeln!(
        o,
        "  one single-threaded matmul per core at once, [{} x {h}] x [{h} x {h}]: {:.0} GFLOP/s all told",
        cfg.batch_size / 2,
        lanes_at_once / 1e9,
        h = cfg.hidden_dim
    );
    let _ = writeln!(
        o,
        "    peak: {:.0} GFLOP/s on one core (the best above), {:.0} on all cores",
        peak / 1e9,
        peak_all.max(peak) / 1e9
    );
    let _ = writeln!(
        o,
        "    the FMA units at best ({}, twelve independent chains, one thread): {:.0} GFLOP/s; that peak is {:.0}% of it",
        fma.1,
        fma.0 / 1e9,
        100.0 * peak / fma.0
    );
    // Each stage's floor is the machine's: its work spread over every core the run has.
    // Recording and evaluation split their episodes over the cores; training runs on
    // `lanes` threads, so its floor takes the GEMM rate of that many cores.
    let cores = crate::budget::cores();
    let lanes = pipeline::train_config(&cfg).lanes_now();
    let _ = writeln!(
        o,
        "run --seed 0, {} time{} (default settings; {cores} cores: episodes split over them, training on {lanes} lane{}, libtorch threads {} per lane):",
        timed.len(),
        if timed.len() == 1 { "" } else { "s" },
        if lanes == 1 { "" } else { "s" },
        cfg.torch_threads
    );
    let _ = writeln!(
        o,
        "  {:<8} {:>8} {:>8} {:>8} {:>7} {:>7}  floor is",
        "stage", "median", "best", "floor", "ratio", "best"
    );
    // A process held to one core (COURSE_CHECK_CORES) has one core's GEMM rate.
    let gemm_all_cores = if cores > 1 { peak_all.max(peak) } else { peak };
    let machine = Machine { mj_step: mj, gemm_all_cores, cores };
    let rec_floor = machine.floor(rec_steps, 0.0);
    let eval_floor = machine.floor(eval_steps, 0.0);
    let train_peak = if lanes > 1 { machine.gemm_all_cores } else { peak };
    let train_floor = flops / train_peak;
    let row = |o: &mut String, name: &str, floor: f64, why: String| {
        let (median, best) = s[name];
        let _ = writeln!(
            o,
            "  {name:<8} {median:>8.2} {best:>8.2} {floor:>8.2} {:>6.2}x {:>6.2}x  {why}",
            median / floor,
            best / floor
        );
    };
    row(
        &mut o,
        "record",
        rec_floor,
        format!("{rec_steps} physics steps x {:.2} us / {cores} cores", mj * 1e6),
    );
    row(
        &mut o,
        "train",
        train_floor,
        if lanes > 1 {
            format!(
                "{flops:.2e} FLOPs / {:.0} GFLOP/s, all cores ({:.2} s at one core's {:.0})",
                train_peak / 1e9,
                flops / peak,
                peak / 1e9
            )
        } else {
            format!(
                "{flops:.2e} FLOPs / {:.0} GFLOP/s, one core ({:.2} s on all cores)",
                peak / 1e9,
                flops / peak_all
            )
        },
    );
    row(
        &mut o,
        "eval",
        eval_floor,
        format!("{eval_steps} physics steps x {:.2} us / {cores} cores", mj * 1e6),
    );
    let _ = writeln!(o, "  {:<8} {:>8.2} {:>8.2}", "report", s["report"].0, s["report"].1);
    row(
        &mut o,
        "total",
        rec_floor + train_floor + eval_floor,
        format!("(median wall {wall:.2} s; {} physics steps in all)", rec_steps + eval_steps),
    );
    if timed.len() > 1 {
        let _ = writeln!(
            o,
            "  the {} runs' metrics apart from timings: {}",
            timed.len(),
            if same { "identical" } else { "DIFFER (a run is not a pure function of its flags)" }
        );
    }
    let _ = writeln!(
        o,
        "  rates: clone {:.3}, obs_swap clone {:.3}, no-op {:.3}, random {:.3}, expert {:.3}; final loss {:.3e}",
        run.metrics.rates.clone,
        run.metrics.rates.obs_swap_clone,
        run.metrics.rates.noop,
        run.metrics.rates.random,
        run.metrics.rates.expert,
        run.metrics.final_loss
    );
    engines_side_by_side(&mut o, &cfg, &out.join("dataset"))?;
    // The Python loop gets what the run gets: every core, for torch (its default).
    let threads = cores;
    let run_wall = whole_run(whole);
    let py_load = load_average();
    match python_loop(root, model_dir, threads) {
        Ok((py, wall)) => side_by_side(&mut o, (&py, wall), &s, run_wall, &py_load),
        Err(why) => {
            let _ = writeln!(o, "python loop side by side: skipped ({why})");
        }
    }
    Ok((o, machine))
}

/// Training alone on the run's dataset, one thread each: the fused path the CPU runs, and
/// libtorch's autograd and Adam, the engine a GPU tier trains with (`--device`), here on the
/// CPU: what the fused path buys, and that both reach the same loss.
fn engines_side_by_side(o: &mut String, cfg: &RunConfig, dataset: &std::path::Path) -> Result<()> {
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

/// The chapter check over `seeds`, timed, next to its floor on `machine` (every run's physics
/// steps and training FLOPs spread over every core) and to the naive way a reader would do
/// it: two full runs per seed (clean, then `--break obs_swap`), one after the other, estimated
/// from the measured time of one default run.
pub fn bench_check(
    machine: &Machine,
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &std::path::Path,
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
    let report = crate::verify::verify(model, &opts)?;
    let wall = report.seconds["wall"];
    let (steps, flops) = work_of(&crate::verify::runs_of(&report, &opts.out)?);
    // The floor is the work the check did: not the evaluations and recordings its runs took
    // from another.
    let steps = steps - report.shared.as_ref().map_or(0, |s| s.taken_physics_steps);
    let floor = machine.floor(steps, flops);
    let extra: usize = report.per_seed.iter().map(|s| s.runs.len()).sum();
    let names: std::collections::BTreeSet<&String> =
        report.per_seed.iter().flat_map(|s| s.runs.keys()).collect();
    let mut stage: std::collections::BTreeMap<&str, f64> = Default::default();
    for s in &report.per_seed {
        for k in ["record", "train", "eval", "report"] {
            *stage.entry(k).or_default() += s.seconds.get(k).copied().unwrap_or(0.0);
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
        "  wall {wall:.1} s; {}",
        if report.passed { "all gating claims held" } else { "CHECK FAILED" }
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
        "  summed over the per-seed runs: record {:.1} s, train {:.1} s, eval {:.1} s, report {:.2} s",
        stage["record"], stage["train"], stage["eval"], stage["report"]
    );
    let _ = writeln!(
        o,
        "  floor {floor:.2} s = {steps} physics steps x {:.2} us / {} cores + {flops:.2e} FLOPs / {:.0} GFLOP/s: wall is {:.2}x it",
        machine.mj_step * 1e6,
        machine.cores,
        machine.gemm_all_cores / 1e9,
        wall / floor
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
