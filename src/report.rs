//! What a run leaves behind for people and for the page: metrics.json and rollouts.json.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};

use crate::config::{Break, RunConfig};
use crate::eval::{EpisodeOutcome, Evaluation};
pub use crate::files::write_json;
use crate::interval::{successes, wilson95};
use crate::mlp::LaneSeconds;

/// Success rates, under the key names the chapter's exercises quote (`clone_success_rate`...).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Rates {
    #[serde(rename = "clone_success_rate")]
    pub clone: f64,
    #[serde(rename = "noop_success_rate")]
    pub noop: f64,
    #[serde(rename = "random_success_rate")]
    pub random: f64,
    #[serde(rename = "expert_success_rate")]
    pub expert: f64,
    /// The same weights deployed with box_x and box_y swapped in their input.
    #[serde(rename = "obs_swap_clone_success_rate")]
    pub obs_swap_clone: f64,
}

impl Rates {
    /// Each rate a success count over `episodes`, in [0, 1]: what a run can have measured.
    pub fn check(&self, episodes: usize) -> anyhow::Result<()> {
        anyhow::ensure!(episodes > 0, "eval_episodes is 0: no rate was measured");
        for (key, r) in [
            ("clone", self.clone),
            ("noop", self.noop),
            ("random", self.random),
            ("expert", self.expert),
            ("obs_swap_clone", self.obs_swap_clone),
        ] {
            let k = r * episodes as f64;
            anyhow::ensure!(
                (0.0..=1.0).contains(&r) && (k - k.round()).abs() < 1e-6,
                "{key}_success_rate {r} is not a count of successes over {episodes} episodes"
            );
        }
        Ok(())
    }
}

/// Held-out episodes behind each pooled rate.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Episodes {
    pub clone_episodes: usize,
    pub noop_episodes: usize,
    pub random_episodes: usize,
    pub expert_episodes: usize,
    pub obs_swap_clone_episodes: usize,
}

/// The 95% Wilson score interval of each rate in [`Rates`], over the run's held-out episodes.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Intervals {
    pub clone_success_ci95: [f64; 2],
    pub noop_success_ci95: [f64; 2],
    pub random_success_ci95: [f64; 2],
    pub expert_success_ci95: [f64; 2],
    pub obs_swap_clone_success_ci95: [f64; 2],
}

impl Intervals {
    pub fn of(rates: &Rates, episodes: usize) -> Intervals {
        let all = Episodes {
            clone_episodes: episodes,
            noop_episodes: episodes,
            random_episodes: episodes,
            expert_episodes: episodes,
            obs_swap_clone_episodes: episodes,
        };
        Intervals::of_each(rates, &all)
    }

    /// Each rate's interval over its own count of episodes.
    pub fn of_each(rates: &Rates, e: &Episodes) -> Intervals {
        let ci = |r: f64, n: usize| wilson95(successes(r, n), n);
        Intervals {
            clone_success_ci95: ci(rates.clone, e.clone_episodes),
            noop_success_ci95: ci(rates.noop, e.noop_episodes),
            random_success_ci95: ci(rates.random, e.random_episodes),
            expert_success_ci95: ci(rates.expert, e.expert_episodes),
            obs_swap_clone_success_ci95: ci(rates.obs_swap_clone, e.obs_swap_clone_episodes),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Versions {
    pub course_check: String,
    pub mujoco: String,
    pub libtorch: String,
    pub menagerie_ref: String,
}

// ANCHOR: report
/// Everything one run measured, as `metrics.json`. The chapter's keys sit at the top level
/// (`clone_success_rate`, `noop_success_rate`, `random_success_rate`, `final_train_loss`,
/// `break`, ...). `clone_success_rate` is the clone as deployed in this run, so with
/// `--break obs_swap` it is the broken clone; `obs_swap_clone_success_rate` always is.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Metrics {
    #[serde(flatten)]
    pub rates: Rates,
    /// NaN (`null` in the file) for a run that deployed a policy file and trained nothing.
    #[serde(rename = "final_train_loss", deserialize_with = "null_as_nan")]
    pub final_loss: f64,
    /// The loss's exact bits, so "identical to the bit" can be checked from the file.
    #[serde(rename = "final_train_loss_bits")]
    pub final_loss_bits: String,
    #[serde(rename = "break")]
    pub break_: Option<Break>,
    pub seed: u64,
    pub eval_episodes: usize,
    pub success_tol: f64,
    #[serde(flatten)]
    pub ci95: Intervals,
    pub frames: usize,
    pub config: RunConfig,
    pub final_distances: BTreeMap<String, Vec<f64>>,
    /// Each rate's evaluation named by the sha256 of its inputs (`eval::key`): equal keys are
    /// one computation, which pooling over seeds counts once.
    #[serde(default, rename = "evaluation_inputs_sha256")]
    pub evaluation_keys: BTreeMap<String, String>,
    /// Mean minibatch loss of every epoch, in the loss's own space (the page's loss curves).
    pub epoch_loss: Vec<f64>,
    /// The dataset trained on, when it was not recorded by this run (`--dataset DIR`), and
    /// the sha256 of the files it read (`dataset::sha256`): a path alone proves nothing.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_on: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trained_on_sha256: Option<String>,
    /// The policy file deployed, when this run trained nothing (`--policy FILE.onnx`), and
    /// the sha256 of its bytes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_file: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_sha256: Option<String>,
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

/// The keys of `seconds` under which a run keeps its training's lane timings
/// ([`LaneSeconds`]): each lane's time running the steps' parts, and the first lane's time
/// waiting for the second.
const LANE_KEYS: [&str; 3] = ["train_lane1_busy", "train_lane2_busy", "train_lane1_waiting"];

/// Whether a `seconds` key is one of a run's stages (record, train, eval, report, total),
/// not a finer timing inside one.
pub fn is_stage(key: &str) -> bool {
    !LANE_KEYS.contains(&key)
}

/// A training's lane timings into a run's `seconds`.
pub fn insert_lane_seconds(seconds: &mut BTreeMap<String, f64>, lanes: &LaneSeconds) {
    let values = [lanes.busy[0], lanes.busy[1], lanes.waiting];
    for (k, v) in LANE_KEYS.iter().zip(values) {
        seconds.insert(k.to_string(), v);
    }
}

/// A run's lane timings, when its training kept them (the fused engine does).
pub fn lane_seconds(m: &Metrics) -> Option<LaneSeconds> {
    let [a, b, w] = LANE_KEYS.map(|k| m.seconds.get(k).copied());
    Some(LaneSeconds { busy: [a?, b?], waiting: w? })
}

/// What `--break` changed and what it did not, next to a clean run of the same settings:
/// the chapter's keys side by side.
pub fn break_comparison(clean: &Metrics, broken: &Metrics) -> String {
    let n = broken.eval_episodes;
    let rate = |r: f64| format!("{r:.3} ({} of {n})", successes(r, n));
    let success =
        if (clean.rates.clone - broken.rates.clone).abs() < 1e-12 { "unchanged" } else { "changed" };
    let bits = if clean.final_loss_bits == broken.final_loss_bits {
        "identical to the bit: training never saw the break"
    } else {
        "DIFFERENT: the two runs did not train the same weights"
    };
    let mut out = format!("  {:<24} {:<20} --break obs_swap\n", "metrics.json key", "clean");
    out += &format!(
        "  {:<24} {:<20} {:<20} {success}\n",
        "clone_success_rate",
        rate(clean.rates.clone),
        rate(broken.rates.clone)
    );
    out += &format!(
        "  {:<24} {:<20} {:<20} {}\n",
        "final_train_loss",
        format!("{:.6e}", clean.final_loss),
        format!("{:.6e}", broken.final_loss),
        if clean.final_loss == broken.final_loss { "unchanged" } else { "changed" }
    );
    out += &format!(
        "  {:<24} {:<20} {:<20} {bits}\n",
        "final_train_loss_bits", clean.final_loss_bits, broken.final_loss_bits
    );
    out
}

fn null_as_nan<'de, D: serde::Deserializer<'de>>(d: D) -> std::result::Result<f64, D::Error> {
    Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
}

pub fn loss_bits(loss: f64) -> String {
    format!("{:016x}", loss.to_bits())
}

/// One rollout of `rollouts.json`: the tip's path and its distance to the box per frame.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Rollout {
    pub tip: Vec<[f64; 3]>,
    pub distance: Vec<f64>,
    pub final_distance: f64,
    pub success: bool,
}

impl From<&EpisodeOutcome> for Rollout {
    fn from(e: &EpisodeOutcome) -> Self {
        Rollout {
            tip: e.tip.clone(),
            distance: e.distance.clone(),
            final_distance: e.final_distance,
            success: e.success,
        }
    }
}

/// `rollouts.json`, written by every run and read by the page: held-out episode 0 for the
/// clone and the obs_swap clone (same box, same weights).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Rollouts {
    pub episode: usize,
    pub env_seed: u64,
    pub success_tol: f64,
    #[serde(rename = "box")]
    pub box_pos: [f64; 3],
    pub clone: Rollout,
    pub obs_swap: Rollout,
}

/// Held-out episode 0 for the clone and the obs_swap clone: same box, same weights.
pub fn write_rollouts(path: &Path, tol: f64, clone: &Evaluation, swapped: &Evaluation) -> Result<()> {
    let (c, s) = (&clone.episodes[0], &swapped.episodes[0]);
    let rollouts = Rollouts {
        episode: 0,
        env_seed: c.env_seed,
        success_tol: tol,
        box_pos: c.box_pos,
        clone: Rollout::from(c),
        obs_swap: Rollout::from(s),
    };
    write_json(path, &rollouts)
}

/// A run's metrics.json.
pub fn read_metrics(path: &Path) -> Result<Metrics> {
    let text = crate::files::read_text(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not a run's metrics", path.display()))
}
