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
