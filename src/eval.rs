//! Deploying a controller on the held-out placements and measuring how often it reaches.

use std::ops::Range;
use std::sync::Arc;

use anyhow::Result;
use mujoco_rs::prelude::MjModel;
use serde::Serialize;

use crate::config::{Break, EVAL_SEED_BASE, RunConfig};
use crate::expert;
use crate::policy::Policy;
use crate::rng::Rng;
use crate::sim::{ACT_DIM, Action, HOME, Obs, ReachEnv};

/// What deploy runs: raw observations in, raw joint targets out, one batch per step. The tch
/// policy is one, and so is an ONNX file run by tract (`crate::onnx`).
pub trait BatchPolicy {
    fn act_batch(&self, obs: &[Obs]) -> Result<Vec<Action>>;
}

impl BatchPolicy for Policy {
    fn act_batch(&self, obs: &[Obs]) -> Result<Vec<Action>> {
        Ok(Policy::act_batch(self, obs))
    }
}

/// Who drives the arm during evaluation.
pub enum Controller<'a> {
    /// The trained clone; `obs_swap` feeds it box_x and box_y in swapped order.
    Clone { policy: &'a dyn BatchPolicy, obs_swap: bool },
    /// A baseline or the expert: needs no policy, so any thread can run it.
    Scripted(Scripted),
}

#[derive(Clone, Copy, Debug)]
pub enum Scripted {
    /// Hold HOME: what "doing nothing" scores.
    NoOp,
    /// A fresh uniform target inside ctrlrange every step, RNG seeded by seed * 1000 + e.
    Random { seed: u64 },
    /// The scripted expert itself, as an upper reference.
    Expert,
}

#[derive(Clone, Debug, Serialize)]
pub struct EpisodeOutcome {
    pub env_seed: u64,
    /// Where reset put the box.
    pub box_pos: [f64; 3],
    /// Tip position at reset and after each step (steps + 1 entries).
    pub tip: Vec<[f64; 3]>,
    pub distance: Vec<f64>,
    pub final_distance: f64,
    pub success: bool,
}

#[derive(Clone, Debug)]
pub struct Evaluation {
    pub rate: f64,
    pub episodes: Vec<EpisodeOutcome>,
}

impl Evaluation {
    fn of(episodes: Vec<EpisodeOutcome>) -> Evaluation {
        let rate = episodes.iter().filter(|o| o.success).count() as f64 / episodes.len().max(1) as f64;
        Evaluation { rate, episodes }
    }
}

/// Held-out episodes 0..episodes. Success: final tip-to-box distance under `tol`.
pub fn evaluate(
    model: &Arc<MjModel>,
    controller: &Controller,
    episodes: usize,
    steps: usize,
    tol: f64,
) -> Result<Evaluation> {
    Ok(Evaluation::of(run_episodes(model, controller, 0..episodes, steps, tol)?))
}

// ANCHOR: deploy
/// Runs held-out episodes side by side (one env each) so the clone answers one batch per
/// step. Episode e's placement comes from environment seed EVAL_SEED_BASE + e alone, so a
/// range of episodes gives the same outcomes as the same episodes inside a longer run.
pub fn run_episodes(
    model: &Arc<MjModel>,
    controller: &Controller,
    episodes: Range<usize>,
    steps: usize,
    tol: f64,
) -> Result<Vec<EpisodeOutcome>> {
    let seeds: Vec<u64> = episodes.clone().map(|e| EVAL_SEED_BASE + e as u64).collect();
    let mut envs = seeds.iter().map(|_| ReachEnv::new(model.clone())).collect::<Result<Vec<_>>>()?;
    let mut obs: Vec<Obs> = envs.iter_mut().zip(&seeds).map(|(env, s)| env.reset(*s)).collect();
    let boxes: Vec<[f64; 3]> = envs.iter().map(|e| e.box_pos()).collect();
    let mut rngs: Vec<Rng> = match controller {
        Controller::Scripted(Scripted::Random { seed }) => {
            episodes.clone().map(|e| Rng::new(seed * 1000 + e as u64)).collect()
        }
        _ => Vec::new(),
    };
    let targets: Vec<Action> = obs.iter().map(|o| expert::target(o[6] as f64, o[7] as f64)).collect();
    let mut tips: Vec<Vec<[f64; 3]>> = envs.iter().map(|e| vec![e.tip()]).collect();
    let mut dists: Vec<Vec<f64>> = envs.iter().map(|e| vec![e.distance()]).collect();
    for _ in 0..steps {
        let actions: Vec<Action> = match controller {
            Controller::Clone { policy, obs_swap } => {
                let seen: Vec<Obs> = obs
                    .iter()
                    .map(|o| {
                        let mut o = *o;
                        if *obs_swap {
                            o.swap(6, 7);
                        }
                        o
                    })
                    .collect();
                policy.act_batch(&seen)?
            }
            Controller::Scripted(Scripted::NoOp) => vec![HOME; envs.len()],
            Controller::Scripted(Scripted::Random { .. }) => envs
                .iter()
                .zip(rngs.iter_mut())
                .map(|(env, rng)| {
                    let range = env.ctrlrange();
                    let mut a = [0.0; ACT_DIM];
                    for j in 0..ACT_DIM {
                        a[j] = rng.uniform(range[j][0], range[j][1]);
                    }
                    a
                })
                .collect(),
            Controller::Scripted(Scripted::Expert) => targets.clone(),
        };
        for (i, env) in envs.iter_mut().enumerate() {
            obs[i] = env.step(&actions[i]);
            tips[i].push(env.tip());
            dists[i].push(env.distance());
        }
    }
    Ok(envs
        .iter()
        .enumerate()
        .map(|(i, env)| {
            let final_distance = env.distance();
            EpisodeOutcome {
                env_seed: seeds[i],
                box_pos: boxes[i],
                tip: std::mem::take(&mut tips[i]),
                distance: std::mem::take(&mut dists[i]),
                final_distance,
                success: final_distance < tol,
            }
        })
        .collect())
}
// ANCHOR_END: deploy

/// Everything a run measures about one deployed policy on the held-out placements.
#[derive(Clone, Debug)]
pub struct Evaluations {
    /// The clone as deployed: swapped inputs when the run is `--break obs_swap`.
    pub clone: Evaluation,
    /// The clone fed the right inputs (what rollouts.json draws as "clone").
    pub clean: Evaluation,
    /// The clone fed box_x and box_y swapped.
    pub obs_swap: Evaluation,
    pub noop: Evaluation,
    pub random: Evaluation,
    pub expert: Evaluation,
}

/// Episodes per piece of a baseline's evaluation that a worker thread takes at a time.
const EPISODES_PER_PIECE: usize = 5;

/// The clone (clean and swapped) next to no-op, random and the expert, each once: the
/// evaluations every run makes, for any policy. The policy's two run on the calling thread
/// (a tch policy is not `Sync`); the three scripted ones are cut into pieces of episodes that
/// `threads - 1` workers, then the caller, take in turn. The outcomes do not depend on
/// `threads`: each episode is a function of its index alone. `on_done(done, 5)` is told as
/// each evaluation completes.
pub fn evaluate_all(
    model: &Arc<MjModel>,
    policy: &dyn BatchPolicy,
    cfg: &RunConfig,
    threads: usize,
    on_done: &mut dyn FnMut(usize, usize),
) -> Result<Evaluations> {
    let (n, steps, tol) = (cfg.eval_episodes, cfg.steps, cfg.success_tol);
    let scripted = [Scripted::NoOp, Scripted::Random { seed: cfg.seed }, Scripted::Expert];
    let total = 2 + scripted.len();
    let pieces: Vec<(usize, Range<usize>)> = (0..scripted.len())
        .flat_map(|k| {
            (0..n).step_by(EPISODES_PER_PIECE).map(move |e| (k, e..(e + EPISODES_PER_PIECE).min(n)))
        })
        .collect();
    let (clones, finished) = crate::budget::share_out(
        &pieces,
        threads,
        || -> Result<_> {
            let clean = evaluate(model, &Controller::Clone { policy, obs_swap: false }, n, steps, tol)?;
            on_done(1, total);
            let obs_swap = evaluate(model, &Controller::Clone { policy, obs_swap: true }, n, steps, tol)?;
            on_done(2, total);
            Ok((clean, obs_swap))
        },
        |(k, range)| run_episodes(model, &Controller::Scripted(scripted[*k]), range.clone(), steps, tol),
    );
    let (clean, obs_swap) = clones?;
    let mut outcomes: [Vec<EpisodeOutcome>; 3] = Default::default();
    for ((k, _), part) in pieces.iter().zip(finished) {
        outcomes[*k].extend(part?);
    }
    let [noop, random, expert] = outcomes.map(Evaluation::of);
    on_done(total, total);
    let clone = if cfg.break_ == Some(Break::ObsSwap) { obs_swap.clone() } else { clean.clone() };
    Ok(Evaluations { clone, clean, obs_swap, noop, random, expert })
}
