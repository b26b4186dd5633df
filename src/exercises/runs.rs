//! Runs of the loop that a predict-then-run exercise reveals (and `run --break` compares
//! with), cached under `out/exercises/runs/<key>/`. The key covers the whole RunConfig, the
//! Menagerie ref, the versions of course-check, MuJoCo and libtorch, and the sources the binary
//! was built from (a rebuilt loop never reuses the old loop's runs); a cached run is reused only
//! when its metrics.json parses and says it came from exactly that config and those versions.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context as _, Result};

use super::LazyModel;
use crate::config::{Break, RunConfig};
use crate::files::sha256_hex;
use crate::pipeline;
use crate::report::{Metrics, Versions};

/// The cache folder of a course root, shared by every chapter: a run is keyed by its
/// settings, not by the exercise that asked for it.
#[derive(Clone, Debug)]
pub struct RunCache {
    root: PathBuf,
    pub dir: PathBuf,
    /// Evaluations and recordings this process's runs share: a `--break obs_swap` run after
    /// its clean run records and evaluates nothing again (`crate::memo`).
    evaluations: std::sync::Arc<crate::memo::Memo<crate::eval::Evaluation>>,
    recordings: std::sync::Arc<crate::memo::Memo<pipeline::Recording>>,
}

impl RunCache {
    pub fn new(root: &Path) -> RunCache {
        RunCache {
            root: root.to_path_buf(),
            dir: root.join("out").join("exercises").join("runs"),
            evaluations: Default::default(),
            recordings: Default::default(),
        }
    }

    /// A path relative to the course root when inside it.
    pub fn show(&self, path: &Path) -> String {
        crate::root::show(&self.root, path)
    }
}

pub struct CachedRun {
    /// The run's output folder (dataset, policy, metrics.json, rollouts.json).
    pub dir: PathBuf,
    pub metrics: Metrics,
    /// True when an earlier run was reused.
    pub reused: bool,
}

impl CachedRun {
    pub fn metrics_file(&self) -> PathBuf {
        self.dir.join("metrics.json")
    }
}

/// 16 hex digits of sha256 over the config, the versions and this build's sources, as JSON.
pub fn run_key(cfg: &RunConfig, versions: &Versions) -> String {
    let material =
        serde_json::json!({ "config": cfg, "versions": versions, "source": crate::source::sha256() });
    sha256_hex(material.to_string().as_bytes())[..16].to_string()
}

/// The metrics of the run in `dir` if, and only if, it is a finished run of `cfg` at `versions`.
pub fn finished_run(dir: &Path, cfg: &RunConfig, versions: &Versions) -> Option<Metrics> {
    let text = std::fs::read_to_string(dir.join("metrics.json")).ok()?;
    let metrics: Metrics = serde_json::from_str(&text).ok()?;
    (metrics.config == *cfg && metrics.versions == *versions).then_some(metrics)
}

/// "seed 0: 64 demos, 300 epochs, 30 held-out placements"
pub fn describe(cfg: &RunConfig) -> String {
    let broken = match cfg.break_ {
        Some(Break::ObsSwap) => ", --break obs_swap",
        None => "",
    };
    format!(
        "seed {}: {} demos, {} epochs, {} held-out placements{broken}",
        cfg.seed, cfg.demos, cfg.epochs, cfg.eval_episodes
    )
}

/// The run of `cfg`, reused from the cache or made now; prints one progress line.
pub fn cached_or_run(
    cache: &RunCache,
    cfg: &RunConfig,
    model: &mut LazyModel,
    out: &mut dyn Write,
    step: &str,
) -> Result<CachedRun> {
    cfg.validate()?;
    cfg.check_device()?;
    let versions = pipeline::versions(model.menagerie_ref());
    let dir = cache.dir.join(run_key(cfg, &versions));
    if let Some(metrics) = finished_run(&dir, cfg, &versions) {
        writeln!(
            out,
            "{step}: reusing the run in {} ({}; same model ref and versions)... ok",
            cache.show(&dir),
            describe(cfg)
        )?;
        return Ok(CachedRun { dir, metrics, reused: true });
    }
    write!(out, "{step}: running the loop ({})...", describe(cfg))?;
    out.flush()?;
    let model = model.get()?;
    if dir.exists() {
        // An unfinished or foreign run under this key: never trust any of it.
        std::fs::remove_dir_all(&dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    let t = Instant::now();
    let mut stage_err = Ok(());
    let shared = pipeline::Extras {
        evaluations: Some(&cache.evaluations),
        recordings: Some(&cache.recordings),
        ..Default::default()
    };
    let output = pipeline::run_sharing(cfg, &model, &versions.menagerie_ref, &dir, shared, &mut |e| {
        let pipeline::Event::Stage(stage) = e else { return };
        let name = stage.verb();
        if !name.is_empty() && stage_err.is_ok() {
            stage_err = write!(out, " {name}").and_then(|_| out.flush());
        }
    });
    stage_err?;
    let output = output?;
    writeln!(out, "... ok ({:.1} s)", t.elapsed().as_secs_f64())?;
    Ok(CachedRun { dir, metrics: output.metrics, reused: false })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn versions() -> Versions {
        Versions {
            course_check: "0.1.0".into(),
            mujoco: "3.17.0".into(),
            libtorch: "2.13.0".into(),
            menagerie_ref: "abc".into(),
        }
    }

    #[test]
    fn the_key_changes_with_every_config_field_and_version() {
        let base = RunConfig::default();
        let k = run_key(&base, &versions());
        assert_eq!(k.len(), 16);
        assert_eq!(k, run_key(&base.clone(), &versions()));
        let other_seed = RunConfig { seed: 1, ..base.clone() };
        let broken = RunConfig { break_: Some(Break::ObsSwap), ..base.clone() };
        let fewer_epochs = RunConfig { epochs: 10, ..base.clone() };
        for cfg in [other_seed, broken, fewer_epochs] {
            assert_ne!(run_key(&cfg, &versions()), k);
        }
        let newer = Versions { course_check: "0.2.0".into(), ..versions() };
        let other_ref = Versions { menagerie_ref: "def".into(), ..versions() };
        assert_ne!(run_key(&base, &newer), k);
        assert_ne!(run_key(&base, &other_ref), k);
    }

    #[test]
    fn a_run_is_reused_only_when_its_metrics_parse_and_match() {
        let dir = tempfile::tempdir().unwrap();
        let cfg = RunConfig::default();
        assert!(finished_run(dir.path(), &cfg, &versions()).is_none(), "no metrics.json");
        std::fs::write(dir.path().join("metrics.json"), "{\"config\": 1").unwrap();
        assert!(finished_run(dir.path(), &cfg, &versions()).is_none(), "unparsable");
        let rates =
            crate::report::Rates { clone: 1.0, noop: 0.0, random: 0.0, expert: 1.0, obs_swap_clone: 0.2 };
        let metrics = Metrics {
            ci95: crate::report::Intervals::of(&rates, cfg.eval_episodes),
            rates,
            final_loss: 1e-5,
            final_loss_bits: crate::report::loss_bits(1e-5),
            break_: None,
            seed: cfg.seed,
            eval_episodes: cfg.eval_episodes,
            success_tol: cfg.success_tol,
            frames: 10,
            config: cfg.clone(),
            final_distances: Default::default(),
            evaluation_keys: Default::default(),
            epoch_loss: vec![1e-3, 1e-5],
            trained_on: None,
            policy_file: None,
            trained_on_sha256: None,
            policy_sha256: None,
            seconds: Default::default(),
            versions: versions(),
        };
        crate::report::write_json(&dir.path().join("metrics.json"), &metrics).unwrap();
        assert_eq!(finished_run(dir.path(), &cfg, &versions()), Some(metrics));
        let other = RunConfig { seed: 3, ..cfg.clone() };
        assert!(finished_run(dir.path(), &other, &versions()).is_none(), "another config");
        let newer = Versions { course_check: "9.9.9".into(), ..versions() };
        assert!(finished_run(dir.path(), &cfg, &newer).is_none(), "another version");
    }
}
