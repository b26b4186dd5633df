//! What a run leaves behind for people and for the page: metrics.json and rollouts.json.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use serde::{Deserialize, Serialize};

use crate::config::RunConfig;
use crate::eval::{EpisodeOutcome, Evaluation};
use crate::fetch::write_atomic;

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Rates {
    pub clone: f64,
    pub noop: f64,
    pub random: f64,
    pub expert: f64,
    /// The same weights deployed with box_x and box_y swapped in their input.
    pub obs_swap_clone: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Versions {
    pub course_check: String,
    pub mujoco: String,
    pub libtorch: String,
    pub menagerie_ref: String,
}

// ANCHOR: report
/// Everything one run measured. `rates.clone` is the clone as deployed in this run, so with
/// `--break obs_swap` it is the broken clone; `obs_swap_clone` is always the broken one.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Metrics {
    pub config: RunConfig,
    pub rates: Rates,
    pub final_distances: BTreeMap<String, Vec<f64>>,
    pub final_loss: f64,
    /// The loss's exact bits, so "identical to the bit" can be checked from the file.
    pub final_loss_bits: String,
    pub frames: usize,
    pub seconds: BTreeMap<String, f64>,
    pub versions: Versions,
}
// ANCHOR_END: report

impl Metrics {
    /// The same metrics with the timings removed: what must be identical between two runs.
    pub fn without_timings(&self) -> Metrics {
        Metrics { seconds: BTreeMap::new(), ..self.clone() }
    }
}

pub fn loss_bits(loss: f64) -> String {
    format!("{:016x}", loss.to_bits())
}

#[derive(Serialize)]
pub struct PathRecord<'a> {
    pub tip: &'a [[f64; 3]],
    pub distance: &'a [f64],
    pub final_distance: f64,
    pub success: bool,
}

impl<'a> From<&'a EpisodeOutcome> for PathRecord<'a> {
    fn from(e: &'a EpisodeOutcome) -> Self {
        PathRecord {
            tip: &e.tip,
            distance: &e.distance,
            final_distance: e.final_distance,
            success: e.success,
        }
    }
}

/// Held-out episode 0 for the clone and the obs_swap clone: same box, same weights.
pub fn write_rollouts(path: &Path, tol: f64, clone: &Evaluation, swapped: &Evaluation) -> Result<()> {
    let (c, s) = (&clone.episodes[0], &swapped.episodes[0]);
    let json = serde_json::json!({
        "episode": 0,
        "env_seed": c.env_seed,
        "success_tol": tol,
        "box": c.box_pos,
        "clone": PathRecord::from(c),
        "obs_swap": PathRecord::from(s),
    });
    write_json(path, &json)
}

pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}
