//! Deploying a controller on the held-out placements and measuring how often it reaches.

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

#[derive(Clone, Debug, Serialize)]
pub struct Evaluation {
    pub rate: f64,
    pub episodes: Vec<EpisodeOutcome>,
}

// ANCHOR: deploy
/// Runs all held-out episodes side by side (one env each) so the clone answers one batch
/// per step. Success: final tip-to-box distance under `tol`.
pub fn evaluate(
    model: &Arc<MjModel>,
    controller: &Controller,
    episodes: usize,
    steps: usize,
    tol: f64,
) -> Result<Evaluation> {
    let mut envs = (0..episodes).map(|_| ReachEnv::new(model.clone())).collect::<Result<Vec<_>>>()?;
    let seeds: Vec<u64> = (0..episodes as u64).map(|e| EVAL_SEED_BASE + e).collect();
    let mut obs: Vec<Obs> = envs.iter_mut().zip(&seeds).map(|(env, s)| env.reset(*s)).collect();
    let boxes: Vec<[f64; 3]> = envs.iter().map(|e| e.box_pos()).collect();
    let mut rngs: Vec<Rng> = match controller {
        Controller::Random { seed } => (0..episodes as u64).map(|e| Rng::new(seed * 1000 + e)).collect(),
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
            Controller::NoOp => vec![HOME; episodes],
            Controller::Random { .. } => envs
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
            Controller::Expert => targets.clone(),
        };
        for (i, env) in envs.iter_mut().enumerate() {
            obs[i] = env.step(&actions[i]);
            tips[i].push(env.tip());
            dists[i].push(env.distance());
        }
    }
    let outcomes: Vec<EpisodeOutcome> = envs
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
        .collect();
    let rate = outcomes.iter().filter(|o| o.success).count() as f64 / episodes.max(1) as f64;
    Ok(Evaluation { rate, episodes: outcomes })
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

/// The clone (clean and swapped) next to no-op, random and the expert, each once: the same
/// evaluations `pipeline::run` makes, for any policy.
pub fn evaluate_all(model: &Arc<MjModel>, policy: &dyn BatchPolicy, cfg: &RunConfig) -> Result<Evaluations> {
    let (n, steps, tol) = (cfg.eval_episodes, cfg.steps, cfg.success_tol);
    let clone_with = |obs_swap| evaluate(model, &Controller::Clone { policy, obs_swap }, n, steps, tol);
    let clean = clone_with(false)?;
    let obs_swap = clone_with(true)?;
    let clone = if cfg.break_ == Some(Break::ObsSwap) { obs_swap.clone() } else { clean.clone() };
    Ok(Evaluations {
        clone,
        clean,
        obs_swap,
        noop: evaluate(model, &Controller::NoOp, n, steps, tol)?,
        random: evaluate(model, &Controller::Random { seed: cfg.seed }, n, steps, tol)?,
        expert: evaluate(model, &Controller::Expert, n, steps, tol)?,
    })
}
