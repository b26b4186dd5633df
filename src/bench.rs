//! `course-check bench`: measured seconds per stage next to their floors (what the hardware
//! could do at best), so a slow stage says whether it is compute or overhead.

use std::fmt::Write as _;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Result;
use mujoco_rs::prelude::*;

use crate::config::RunConfig;
use crate::pipeline;
use crate::sim::{HOME, PHYSICS_STEPS_PER_ACTION, ReachEnv};

/// Seconds per `mj_step` on the box scene, measured over `steps` steps of a held pose.
pub fn seconds_per_mj_step(model: &Arc<MjModel>, steps: usize) -> Result<f64> {
    let mut env = ReachEnv::new(model.clone())?;
    env.reset(0);
    let per_call = steps / PHYSICS_STEPS_PER_ACTION;
    let t = Instant::now();
    for _ in 0..per_call {
        env.step(&HOME);
    }
    Ok(t.elapsed().as_secs_f64() / (per_call * PHYSICS_STEPS_PER_ACTION) as f64)
}

/// f32 GEMM throughput of libtorch here, in FLOP/s, with `threads` threads.
pub fn gemm_flops(threads: usize, n: i64, reps: usize) -> f64 {
    tch::set_num_threads(threads as i32);
    let a = tch::Tensor::ones([n, n], (tch::Kind::Float, tch::Device::Cpu));
    let b = tch::Tensor::ones([n, n], (tch::Kind::Float, tch::Device::Cpu));
    let _ = a.matmul(&b); // warm up
    let t = Instant::now();
    for _ in 0..reps {
        let _ = a.matmul(&b);
    }
    (2 * n * n * n) as f64 * reps as f64 / t.elapsed().as_secs_f64()
}

/// FLOPs of training: forward + backward (about twice the forward) per sample and epoch.
pub fn training_flops(cfg: &RunConfig, frames: usize) -> f64 {
    let h = cfg.hidden_dim as f64;
    let forward = 2.0 * (9.0 * h + h * h + h * 6.0);
    3.0 * forward * frames as f64 * cfg.epochs as f64
}

/// Physics steps one run does: recording, plus five evaluations (clone, obs_swap, no-op,
/// random, expert).
pub fn physics_steps(cfg: &RunConfig) -> usize {
    (cfg.demos + 5 * cfg.eval_episodes) * cfg.steps * PHYSICS_STEPS_PER_ACTION
}

pub fn bench(model: &Arc<MjModel>, menagerie_ref: &str, out: &std::path::Path) -> Result<String> {
    let cfg = RunConfig::default();
    let mj = seconds_per_mj_step(model, 20_000)?;
    let peak_all = gemm_flops(crate::wallclock::cores(), 1024, 20);
    let peak_one = gemm_flops(1, 1024, 10);
    let t = Instant::now();
    let run = pipeline::run(&cfg, model, menagerie_ref, out, &mut |_| {})?;
    let wall = t.elapsed().as_secs_f64();
    let s = &run.metrics.seconds;
    let steps = physics_steps(&cfg);
    let flops = training_flops(&cfg, run.metrics.frames);
    let mut o = String::new();
    let _ =
        writeln!(o, "measured on {} ({} cores)", crate::wallclock::cpu_model(), crate::wallclock::cores());
    let _ = writeln!(
        o,
        "  mj_step: {:.2} us; f32 GEMM peak: {:.0} GFLOP/s on all cores, {:.0} on one",
        mj * 1e6,
        peak_all / 1e9,
        peak_one / 1e9
    );
    let _ = writeln!(o, "run --seed 0 (default settings, torch threads {}):", cfg.torch_threads);
    let _ = writeln!(o, "  {:<8} {:>8} {:>10}  floor", "stage", "seconds", "floor");
    let rec_floor = (cfg.demos * cfg.steps * PHYSICS_STEPS_PER_ACTION) as f64 * mj;
    let eval_floor = (5 * cfg.eval_episodes * cfg.steps * PHYSICS_STEPS_PER_ACTION) as f64 * mj;
    let train_floor = flops / peak_one;
    let _ = writeln!(
        o,
        "  {:<8} {:>8.2} {:>10.2}  {} physics steps x {:.2} us",
        "record",
        s["record"],
        rec_floor,
        cfg.demos * cfg.steps * PHYSICS_STEPS_PER_ACTION,
        mj * 1e6
    );
    let _ = writeln!(
        o,
        "  {:<8} {:>8.2} {:>10.2}  {:.2e} FLOPs / one-core GEMM peak ({:.2} s on all cores)",
        "train",
        s["train"],
        train_floor,
        flops,
        flops / peak_all
    );
    let _ = writeln!(
        o,
        "  {:<8} {:>8.2} {:>10.2}  {} physics steps x {:.2} us",
        "eval",
        s["eval"],
        eval_floor,
        5 * cfg.eval_episodes * cfg.steps * PHYSICS_STEPS_PER_ACTION,
        mj * 1e6
    );
    let _ = writeln!(o, "  {:<8} {:>8.2}", "report", s["report"]);
    let _ = writeln!(
        o,
        "  {:<8} {:>8.2} {:>10.2}  (wall {wall:.2} s; {steps} physics steps in all)",
        "total",
        s["total"],
        rec_floor + train_floor + eval_floor
    );
    let _ = writeln!(
        o,
        "  rates: clone {:.3}, no-op {:.3}, random {:.3}; final loss {:.3e}",
        run.metrics.rates.clone, run.metrics.rates.noop, run.metrics.rates.random, run.metrics.final_loss
    );
    Ok(o)
}

/// The chapter check over `seeds`, timed, next to the naive way a reader would do it: two
/// full runs per seed (clean, then `--break obs_swap`), one after the other, estimated from
/// the measured time of one default run.
pub fn bench_check(
    model: &Arc<MjModel>,
    menagerie_ref: &str,
    out: &std::path::Path,
    registry: &std::path::Path,
    seeds: &[u64],
) -> Result<String> {
    let opts = crate::verify::VerifyOptions {
        seeds: seeds.to_vec(),
        jobs: crate::wallclock::cores(),
        base: RunConfig::default(),
        out: out.join("ch5.8"),
        registry: registry.to_path_buf(),
        tier: crate::wallclock::detect_tier(),
        menagerie_ref: menagerie_ref.to_string(),
        progress: false,
        time_one_run_alone: true,
    };
    let report = crate::verify::verify(model, &opts)?;
    let wall = report.seconds["wall"];
    let one = report.seconds["one_run_alone"];
    let runs = seeds.len() + 3;
    let mut stage: std::collections::BTreeMap<&str, f64> = Default::default();
    for s in &report.per_seed {
        for k in ["record", "train", "eval", "report"] {
            *stage.entry(k).or_default() += s.seconds.get(k).copied().unwrap_or(0.0);
        }
    }
    let mut o = String::new();
    let _ = writeln!(
        o,
        "ch5.8 over {} seeds ({} runs: one per seed + repeat, obs_swap run and raw-loss run on the first) with {} jobs:",
        seeds.len(),
        runs,
        opts.jobs
    );
    let _ = writeln!(
        o,
        "  wall {wall:.1} s; {}",
        if report.passed { "all gating claims held" } else { "CHECK FAILED" }
    );
    let _ = writeln!(
        o,
        "  summed over the per-seed runs: record {:.1} s, train {:.1} s, eval {:.1} s, report {:.2} s",
        stage["record"], stage["train"], stage["eval"], stage["report"]
    );
    let _ = writeln!(o, "  one default run alone (the repeat, timed after the pool): {one:.1} s");
    let _ = writeln!(
        o,
        "  naive (2 full runs per seed, serial): about {:.1} s = 2 x {} x {one:.1} s, and it still would not test determinism or the raw loss",
        2.0 * seeds.len() as f64 * one,
        seeds.len()
    );
    Ok(o)
}
