//! Driving the arm with an expert and keeping what it did: (observation, action) per frame.

use std::sync::Arc;

use anyhow::Result;
use mujoco_rs::prelude::MjModel;

use crate::config::TASK;
use crate::dataset::Episode;
use crate::sim::{ACT_DIM, Action, ReachEnv};

/// An expert maps the box's (x, y) at reset to the joint targets held for the episode.
/// Fallible, because a learner's expert (ex3) runs in another process.
pub type Expert<'a> = dyn FnMut(f64, f64) -> Result<Action> + 'a;

/// The physics steps of one recording at `cfg`: every demo, every control step.
pub fn physics_steps(cfg: &crate::config::RunConfig) -> usize {
    cfg.demos * cfg.steps * crate::sim::PHYSICS_STEPS_PER_ACTION
}

/// Where each demo's box starts: the expert is asked once per demo, before any physics.
pub fn demo_boxes(model: &Arc<MjModel>, seed: u64, demos: usize) -> Result<Vec<(f64, f64)>> {
    let mut env = ReachEnv::new(model.clone())?;
    Ok((0..demos as u64)
        .map(|i| {
            let obs = env.reset(seed + i);
            (obs[6] as f64, obs[7] as f64)
        })
        .collect())
}

/// Demos a recording thread takes at a time: small pieces, so a core slowed by a neighbour
/// takes fewer of them instead of holding up the stage with half of the demos.
const DEMOS_PER_PIECE: usize = 4;

/// [`record`] with the demos shared out over `threads` threads, a piece at a time. Each demo
/// is its own env reset from its own seed, so the episodes (and so the dataset bytes) do not
/// depend on the thread count or on which thread took which piece.
pub fn record_parallel(
    model: &Arc<MjModel>,
    seed: u64,
    demos: usize,
    steps: usize,
    expert: &mut Expert,
    threads: usize,
) -> Result<Vec<Episode>> {
    let targets = demo_boxes(model, seed, demos)?
        .into_iter()
        .map(|(x, y)| expert(x, y))
        .collect::<Result<Vec<Action>>>()?;
    let pieces: Vec<(usize, &[Action])> =
        targets.chunks(DEMOS_PER_PIECE).enumerate().map(|(k, t)| (k * DEMOS_PER_PIECE, t)).collect();
    let ((), finished) = crate::budget::share_out(
        &pieces,
        threads,
        || (),
        |&(first, part)| {
            let mut it = part.iter();
            record(model, seed + first as u64, part.len(), steps, &mut |_, _| {
                it.next().copied().ok_or_else(|| anyhow::anyhow!("more demos than targets"))
            })
        },
    );
    let mut episodes = Vec::with_capacity(demos);
    for part in finished {
        episodes.extend(part?);
    }
    Ok(episodes)
}

// ANCHOR: record
/// Demo i resets with env seed `seed + i` and runs `steps` control steps. Each frame stores
/// the observation the action was chosen from (before the step), then the action.
pub fn record(
    model: &Arc<MjModel>,
    seed: u64,
    demos: usize,
    steps: usize,
    expert: &mut Expert,
) -> Result<Vec<Episode>> {
    let mut env = ReachEnv::new(model.clone())?;
    let mut episodes = Vec::with_capacity(demos);
    for i in 0..demos {
        let mut obs = env.reset(seed + i as u64);
        let target = expert(obs[6] as f64, obs[7] as f64)?;
        let mut state = Vec::with_capacity(steps * obs.len());
        let mut action = Vec::with_capacity(steps * ACT_DIM);
        for _ in 0..steps {
            state.extend_from_slice(&obs);
            action.extend(target.iter().map(|a| *a as f32));
            obs = env.step(&target);
        }
        episodes.push(Episode { task: TASK.to_string(), state, action });
    }
    Ok(episodes)
}
// ANCHOR_END: record
