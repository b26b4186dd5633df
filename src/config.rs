//! Every number of the chapter, as one run configuration with the brief's defaults.

use serde::{Deserialize, Serialize};

/// How the loop is broken on purpose (`--break`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Break {
    /// The deployed clone sees box_x and box_y in swapped order. Training is untouched.
    ObsSwap,
}

/// In which space the behaviour-cloning MSE is computed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LossSpace {
    Normalised,
    Raw,
}

/// Where training runs (`--device`). Recording and deploying stay on the CPU: MuJoCo steps
/// there, and a 30-row batch through this MLP costs less on a core than one kernel launch.
/// On the CPU training takes the fused path (`mlp`); elsewhere it is libtorch's own autograd
/// and Adam on that device (`train`), as the chapter's PyTorch runs there.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Device {
    #[default]
    Cpu,
    Cuda,
    Mps,
}

impl Device {
    pub fn name(self) -> &'static str {
        match self {
            Device::Cpu => "cpu",
            Device::Cuda => "cuda",
            Device::Mps => "mps",
        }
    }

    pub fn tch(self) -> tch::Device {
        match self {
            Device::Cpu => tch::Device::Cpu,
            Device::Cuda => tch::Device::Cuda(0),
            Device::Mps => tch::Device::Mps,
        }
    }

    /// Whether libtorch can run on it here.
    pub fn available(self) -> bool {
        match self {
            Device::Cpu => true,
            Device::Cuda => tch::Cuda::is_available(),
            Device::Mps => tch::utils::has_mps(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunConfig {
    pub seed: u64,
    pub demos: usize,
    pub steps: usize,
    pub epochs: usize,
    pub batch_size: usize,
    pub lr: f64,
    pub hidden_dim: usize,
    pub eval_episodes: usize,
    pub success_tol: f64,
    pub loss: LossSpace,
    #[serde(rename = "break")]
    pub break_: Option<Break>,
    /// libtorch intra-op threads. Training's float sums depend on the count, so it is part of
    /// the config; 1 by default, because OpenMP's spinning threads crawl on a busy machine.
    pub torch_threads: usize,
    /// Where training runs. Bits differ between devices, so it is part of the config; a
    /// metrics.json written before it existed trained on the CPU.
    #[serde(default)]
    pub device: Device,
}

/// Held-out placements use env seeds from here on; demos use seed + i, far below.
pub const EVAL_SEED_BASE: u64 = 10_000;
pub const TASK: &str = "Reach the box with the SO-101 gripper.";
pub const REPO_ID: &str = "zero2robot/so101_reach";
pub const ROBOT_TYPE: &str = "so101_follower";
pub const FPS: u32 = 10;

impl RunConfig {
    /// The brief's numbers; also the CLI's flag defaults.
    pub const DEFAULT: RunConfig = RunConfig {
        seed: 0,
        demos: 64,
        steps: 60,
        epochs: 300,
        batch_size: 256,
        lr: 1e-3,
        hidden_dim: 256,
        eval_episodes: 30,
        success_tol: 0.08,
        loss: LossSpace::Normalised,
        break_: None,
        torch_threads: 1,
        device: Device::Cpu,
    };
}

impl Default for RunConfig {
    fn default() -> Self {
        RunConfig::DEFAULT
    }
}

impl RunConfig {
    /// Bad numbers are the user's mistake: say which flag, before any work starts.
    pub fn validate(&self) -> anyhow::Result<()> {
        /// Frames a recording may hold (demos x steps): a few hundred MB in memory.
        const MAX_FRAMES: usize = 5_000_000;
        let positive = [
            ("--demos", self.demos),
            ("--steps", self.steps),
            ("--epochs", self.epochs),
            ("--batch-size", self.batch_size),
            ("--hidden-dim", self.hidden_dim),
            ("--eval-episodes", self.eval_episodes),
            ("--torch-threads", self.torch_threads),
        ];
        for (flag, v) in positive {
            if v == 0 {
                anyhow::bail!("{flag} must be at least 1");
            }
        }
        // Sizes far past any lesson's would abort on an allocation or wake the OOM killer
        // halfway (a billion held-out episodes, a hundred-million-wide layer): refused here.
        let at_most = [
            ("--steps", self.steps, 10_000),
            ("--epochs", self.epochs, 100_000),
            ("--hidden-dim", self.hidden_dim, 8192),
            ("--eval-episodes", self.eval_episodes, 100_000),
            ("--torch-threads", self.torch_threads, 256),
            // Past every frame a recording may hold it is one batch anyway; far past it, the
            // cast to libtorch's i64 went negative and training panicked.
            ("--batch-size", self.batch_size, MAX_FRAMES),
        ];
        for (flag, v, max) in at_most {
            if v > max {
                anyhow::bail!("{flag} {v} is more than this checker runs (at most {max})");
            }
        }
        // The recording is held in memory, and each held-out episode keeps its tip's path,
        // for each of five policies.
        for (flag, n, what) in [
            ("--demos", self.demos, "to record"),
            ("--eval-episodes", self.eval_episodes, "to evaluate per policy"),
        ] {
            let frames = n.saturating_mul(self.steps);
            if frames > MAX_FRAMES {
                anyhow::bail!(
                    "{flag} {n} x --steps {} is {frames} frames {what}, more than this checker holds (at most {MAX_FRAMES})",
                    self.steps
                );
            }
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            anyhow::bail!("--lr must be a positive number, got {}", self.lr);
        }
        if !(self.success_tol.is_finite() && self.success_tol > 0.0) {
            anyhow::bail!("--success-tol must be a positive distance in metres, got {}", self.success_tol);
        }
        if self.seed >= EVAL_SEED_BASE || self.seed + self.demos as u64 > EVAL_SEED_BASE {
            anyhow::bail!(
                "--seed {} with --demos {} would reuse held-out env seeds (from {EVAL_SEED_BASE}); seed + demos may be {EVAL_SEED_BASE} at most",
                self.seed,
                self.demos
            );
        }
        Ok(())
    }
}

impl RunConfig {
    /// Whether this machine can train where the config says, before a run starts (not in
    /// `validate`: a merge or a page reads GPU runs on any machine).
    pub fn check_device(&self) -> anyhow::Result<()> {
        if !self.device.available() {
            anyhow::bail!(
                "--device {0}: libtorch finds no {0} device on this machine; train on the CPU (--device cpu)",
                self.device.name()
            );
        }
        Ok(())
    }

    /// This config with some settings replaced by name, as chapter.toml's `[run]` and the
    /// registry's named runs write them (`{"break": "obs_swap"}`, `{"epochs": 40}`). Unknown
    /// names and ill-typed values are errors that name the setting; the result is validated.
    pub fn with_overrides(
        &self,
        overrides: &serde_json::Map<String, serde_json::Value>,
    ) -> anyhow::Result<RunConfig> {
        let serde_json::Value::Object(base) = serde_json::to_value(self)? else {
            unreachable!("a RunConfig serializes to an object")
        };
        let mut cfg = self.clone();
        for (key, value) in overrides {
            if key == "seed" {
                anyhow::bail!("'seed' cannot be set here: the check chooses the seeds");
            }
            if !base.contains_key(key) {
                let known: Vec<&str> = base.keys().map(String::as_str).filter(|k| *k != "seed").collect();
                anyhow::bail!("unknown setting '{key}' (known: {})", known.join(", "));
            }
            // One setting at a time, so a value that does not deserialize is named.
            let mut merged = serde_json::to_value(&cfg)?;
            merged[key.as_str()] = value.clone();
            cfg = serde_json::from_value(merged)
                .map_err(|e| anyhow::anyhow!("setting '{key}' = {value} is not valid ({e})"))?;
        }
        cfg.validate()?;
        Ok(cfg)
    }
}

/// The settings in which `got` differs from `want`, as "key got, not want", in field order.
pub fn differences(got: &RunConfig, want: &RunConfig) -> Vec<String> {
    let (Ok(serde_json::Value::Object(g)), Ok(serde_json::Value::Object(w))) =
        (serde_json::to_value(got), serde_json::to_value(want))
    else {
        return vec!["the settings cannot be compared".to_string()];
    };
    let show = |v: Option<&serde_json::Value>| v.map_or("unset".to_string(), |v| v.to_string());
    let mut keys: Vec<&String> = w.keys().collect();
    keys.extend(g.keys().filter(|k| !w.contains_key(*k)));
    keys.into_iter()
        .filter(|k| g.get(*k) != w.get(*k))
        .map(|k| format!("{k} {}, not {}", show(g.get(k)), show(w.get(k))))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(v: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
        v.as_object().unwrap().clone()
    }

    #[test]
    fn overrides_replace_named_settings_and_refuse_the_rest() {
        let d = RunConfig::DEFAULT;
        let c = d.with_overrides(&map(serde_json::json!({"break": "obs_swap", "loss": "raw"}))).unwrap();
        assert_eq!((c.break_, c.loss, c.epochs), (Some(Break::ObsSwap), LossSpace::Raw, d.epochs));
        assert_eq!(d.with_overrides(&serde_json::Map::new()).unwrap(), d);
        let err = |v| d.with_overrides(&map(v)).unwrap_err().to_string();
        let unknown = err(serde_json::json!({"epocs": 3}));
        assert!(
            unknown.starts_with("unknown setting 'epocs' (known: ") && unknown.contains(" epochs,"),
            "{unknown}"
        );
        assert!(
            err(serde_json::json!({"break": "wires"}))
                .starts_with("setting 'break' = \"wires\" is not valid")
        );
        assert!(err(serde_json::json!({"seed": 3})).contains("the check chooses the seeds"));
        assert_eq!(err(serde_json::json!({"lr": -1.0})), "--lr must be a positive number, got -1");
    }
}
