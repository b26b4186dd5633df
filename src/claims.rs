//! A chapter's claims registry (`checks/<chapter>.json`) and the verdicts over measurements.
//!
//! Each claim has an id, a one-line statement, the experiment that tests it, a `test` (one of
//! the measurement kinds this checker knows, [`Test`]) and the threshold that decides it. The
//! extra runs a claim compares against (`--break obs_swap`, `--loss raw`, a repeat) are named
//! in the registry's `runs` as overrides of the chapter's settings: nothing here is keyed by a
//! claim's id. Verdicts are computed from measured figures only.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::interval::successes;
use crate::report::{Episodes, Intervals, Rates};

/// One claim as the registry states it.
#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ClaimSpec {
    pub id: String,
    pub statement: String,
    pub experiment: String,
    /// Which measurement decides the claim.
    pub test: Test,
    /// The registry run the test compares the clean run with (tests that compare two runs).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub against: Option<String>,
    pub threshold: serde_json::Value,
    /// A gating claim fails the check when it does not hold; a non-gating one is a
    /// measurement reported as "not-reproduced" when it does not hold.
    pub gate: bool,
    #[serde(default)]
    pub note: Option<String>,
}

/// The measurements a claim can be decided by. Each reads the clean run of every seed, and
/// those comparing two runs also read the registry run named by `against`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Test {
    /// `clone_min`, `margin_min`: the clone's rate, and its margin over the better baseline.
    BeatsBaselines,
    /// `rate`, `min`: one rate at least this high.
    MinRate,
    /// `from`, `to`, `min_drop`: one rate at least this far below another.
    RateDrop,
    /// The final training loss identical to the bit in both runs.
    SameLossBits,
    /// Metrics (without timings) and every dataset file identical in both runs.
    IdenticalRuns,
    /// `min_advantage`: the clean clone's rate minus the other run's clone rate.
    CloneAdvantage,
}

impl Test {
    fn compares_runs(self) -> bool {
        matches!(self, Test::SameLossBits | Test::IdenticalRuns | Test::CloneAdvantage)
    }

    /// Tests whose other run is about a change of settings (identical_runs is about none).
    fn needs_other_settings(self) -> bool {
        matches!(self, Test::SameLossBits | Test::CloneAdvantage)
    }
}

/// Which seeds a registry run is made on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum OnSeeds {
    FirstSeed,
    EverySeed,
}

/// An extra run a claim needs: the chapter's settings with `settings` replaced.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RunSpec {
    pub on: OnSeeds,
    /// Settings by name, as `course-check run` flags spell them in metrics.json's config
    /// (`{"break": "obs_swap"}`, `{"loss": "raw"}`); empty for a repeat.
    #[serde(default)]
    pub settings: serde_json::Map<String, serde_json::Value>,
    /// Run after every other run, alone on the machine: its seconds are one run's wall time
    /// (what `--record-wallclock` records). At most one run may ask for it.
    #[serde(default)]
    pub timed_alone: bool,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Registry {
    pub chapter: String,
    pub title: String,
    #[serde(default)]
    pub runs: BTreeMap<String, RunSpec>,
    pub claims: Vec<ClaimSpec>,
}

/// The rates a threshold may name.
pub const RATES: [&str; 5] = ["clone", "noop", "random", "expert", "obs_swap_clone"];

impl Registry {
    /// [`Registry::load`], then its runs read over `base`, the settings of the check it
    /// judges ([`Registry::refuse_unchanged_runs`]).
    pub fn load_over(path: &Path, base: &crate::config::RunConfig) -> Result<Registry> {
        let reg = Registry::load(path)?;
        reg.refuse_unchanged_runs(base, &path.display().to_string())?;
        Ok(reg)
    }

    pub fn load(path: &Path) -> Result<Registry> {
        let text =
            crate::files::read_text(path).with_context(|| format!("cannot read {}", path.display()))?;
        let reg = Registry::parse(&text, &path.display().to_string())?;
        // checks/<id>.json is chapter <id>'s: a registry copied for a new chapter that still
        // names the old one would write the old chapter's report from the new one's runs.
        let in_checks = path.parent().and_then(Path::file_name).is_some_and(|n| n == "checks");
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        if in_checks && stem != reg.chapter {
            bail!(
                "{}: \"chapter\": \"{}\" is not the chapter this file is for ('{stem}'); write \"chapter\": \"{stem}\"",
                path.display(),
                reg.chapter
            );
        }
        Ok(reg)
    }

    /// Parses registry JSON text; `origin` (a path) only names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Registry> {
        let reg: Registry =
            serde_json::from_str(text).with_context(|| format!("{origin} is not a claims registry"))?;
        for (name, run) in &reg.runs {
            if !crate::regions::valid_name(name) {
                bail!("{origin}: run name '{name}' must use a-z, 0-9, '_' and '-' (it names a folder)");
            }
            crate::config::RunConfig::DEFAULT
                .with_overrides(&run.settings)
                .with_context(|| format!("{origin}: run '{name}'"))?;
        }
        if reg.runs.values().filter(|r| r.timed_alone).count() > 1 {
            bail!("{origin}: only one run may be timed_alone");
        }
        // Its seconds go into wallclock.csv as one run of the chapter's settings: a run with
        // settings of its own, or one per seed (run side by side), would put another time there.
        for (name, run) in reg.runs.iter().filter(|(_, r)| r.timed_alone) {
            if !run.settings.is_empty() || run.on != OnSeeds::FirstSeed {
                bail!(
                    "{origin}: run '{name}' is timed_alone, so it must be one run of the chapter's own settings: \"on\": \"first_seed\" and no \"settings\""
                );
            }
        }
        let mut seen = std::collections::BTreeSet::new();
        for c in &reg.claims {
            if !seen.insert(c.id.as_str()) {
                bail!("{origin}: claim '{}' is listed twice", c.id);
            }
            match (&c.against, c.test.compares_runs()) {
                (None, true) => bail!(
                    "{origin}: claim '{}' ({}) needs \"against\": the name of a run in \"runs\"",
                    c.id,
                    test_name(c.test)
                ),
                (Some(run), true) if !reg.runs.contains_key(run) => bail!(
                    "{origin}: claim '{}' is against run '{run}', which \"runs\" does not define (runs: {})",
                    c.id,
                    if reg.runs.is_empty() {
                        "none".to_string()
                    } else {
                        reg.runs.keys().cloned().collect::<Vec<_>>().join(", ")
                    }
                ),
                // The loss of the clean run's settings is the clean run's own: compared with
                // itself, the claim held with nothing broken (a card said the break left
                // training untouched over a run that never broke anything).
                (Some(run), true) if c.test.needs_other_settings() && reg.runs[run].settings.is_empty() => {
                    bail!(
                        "{origin}: claim '{}' ({}) compares the clean run with run '{run}', which has no \"settings\": it would compare a run with itself; give '{run}' the settings the claim is about",
                        c.id,
                        test_name(c.test)
                    )
                }
                (Some(_), false) => {
                    bail!(
                        "{origin}: claim '{}' ({}) reads the clean runs only; drop \"against\"",
                        c.id,
                        test_name(c.test)
                    )
                }
                _ => {}
            }
            // Reading every threshold now turns a typo into an error before minutes of work.
            threshold_of(c).with_context(|| format!("{origin}: claim '{}'", c.id))?;
        }
        // A check passes when every gating claim holds: with none, it passed having tested
        // nothing, and the page said "Checks passed".
        if !reg.claims.iter().any(|c| c.gate) {
            bail!(
                "{origin}: no claim has \"gate\": true, so a check would pass without testing anything; gate at least one"
            );
        }
        Ok(reg)
    }
}

impl Registry {
    /// Refuses a run a claim compares for a change of settings whose settings, over `base` (the
    /// chapter's, which may already say what the run sets), change nothing.
    pub fn refuse_unchanged_runs(&self, base: &crate::config::RunConfig, origin: &str) -> Result<()> {
        for c in self.claims.iter().filter(|c| c.test.needs_other_settings()) {
            let Some(name) = &c.against else { continue };
            let run = base.with_overrides(&self.runs[name].settings)?;
            if run == *base {
                bail!(
                    "{origin}: claim '{}' ({}) compares the clean run with run '{name}', whose settings are the clean run's here (the chapter's, with any settings flags given): it would compare a run with itself",
                    c.id,
                    test_name(c.test)
                );
            }
        }
        Ok(())
    }
}

fn test_name(t: Test) -> String {
    serde_json::to_value(t).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default()
}

/// The figures measured for one seed (what report.json's `per_seed` holds).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SeedFigures {
    pub seed: u64,
    pub clean: CleanRates,
    pub obs_swap: SwapRates,
    pub final_loss: f64,
    pub final_loss_bits: String,
    /// The registry's extra runs made on this seed, by name, each compared with the clean run.
    #[serde(default)]
    pub runs: BTreeMap<String, RunFigures>,
    /// Held-out episodes each rate was measured on, and the rates' 95% intervals.
    pub episodes: usize,
    pub ci95: Intervals,
    /// Each rate's evaluation by the sha256 of its inputs (metrics.json's
    /// `evaluation_inputs_sha256`), so that pooling counts one computation once.
    #[serde(default)]
    pub evaluation_keys: BTreeMap<String, String>,
    pub seconds: std::collections::BTreeMap<String, f64>,
    /// The sha256 of each file of the seed's run folders that the page draws from
    /// (`seed-N[-run]/metrics.json` and `rollouts.json`), by its path in the report folder, as
    /// the check wrote them: loss curves and replays are not among the figures above, so an
    /// edit to them would otherwise reach the page unseen.
    #[serde(default)]
    pub files: BTreeMap<String, String>,
}

/// The rates of all seeds pooled: successes and episodes summed, one interval over them all.
/// An evaluation that several seeds made on the same inputs counts once: the no-op and the
/// expert do the same thing on the same placements whatever the seed, so five seeds of them
/// are 30 episodes, not 150 that would narrow their intervals as if they were independent.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Pooled {
    #[serde(flatten)]
    pub episodes: Episodes,
    #[serde(flatten)]
    pub rates: Rates,
    #[serde(flatten)]
    pub ci95: Intervals,
}

pub fn pooled(seeds: &[SeedFigures]) -> Pooled {
    // One rate's (rate, episodes) over the seeds, each evaluation key once; a seed without a
    // key for it counts as an evaluation of its own.
    let pool = |name: &str, rate: fn(&SeedFigures) -> f64| -> (f64, usize) {
        let mut seen = std::collections::BTreeSet::new();
        let (mut hits, mut episodes) = (0, 0);
        for s in seeds {
            if let Some(key) = s.evaluation_keys.get(name)
                && !seen.insert(key)
            {
                continue;
            }
            hits += successes(rate(s), s.episodes);
            episodes += s.episodes;
        }
        (if episodes == 0 { 0.0 } else { hits as f64 / episodes as f64 }, episodes)
    };
    let (clone, clone_episodes) = pool("clone", |s| s.clean.clone);
    let (noop, noop_episodes) = pool("noop", |s| s.clean.noop);
    let (random, random_episodes) = pool("random", |s| s.clean.random);
    let (expert, expert_episodes) = pool("expert", |s| s.clean.expert);
    let (obs_swap_clone, obs_swap_clone_episodes) = pool("obs_swap_clone", |s| s.obs_swap.clone);
    let rates = Rates { clone, noop, random, expert, obs_swap_clone };
    let episodes =
        Episodes { clone_episodes, noop_episodes, random_episodes, expert_episodes, obs_swap_clone_episodes };
    Pooled { ci95: Intervals::of_each(&rates, &episodes), episodes, rates }
}

/// Whether, pooled over seeds, the clone's interval lies wholly above both baselines'.
/// Reported next to the direction claim; the gate stays the chapter's threshold.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Separation {
    pub clone_episodes: usize,
    pub noop_episodes: usize,
    pub random_episodes: usize,
    pub clone_ci95: [f64; 2],
    pub noop_ci95: [f64; 2],
    pub random_ci95: [f64; 2],
    /// clone's lower bound > no-op's upper bound and > random's upper bound.
    pub separated: bool,
    pub text: String,
}

fn separation(seeds: &[SeedFigures]) -> Separation {
    let p = pooled(seeds);
    let (c, n, r) = (p.ci95.clone_success_ci95, p.ci95.noop_success_ci95, p.ci95.random_success_ci95);
    let separated = c[0] > n[1] && c[0] > r[1];
    let e = &p.episodes;
    let text = format!(
        "pooled over the seeds, each distinct evaluation once: clone [{:.3}, {:.3}] over {} episodes, no-op [{:.3}, {:.3}] over {}, random [{:.3}, {:.3}] over {} (95% Wilson); \
         the clone's lower bound is {} both baselines' upper bounds",
        c[0],
        c[1],
        e.clone_episodes,
        n[0],
        n[1],
        e.noop_episodes,
        r[0],
        r[1],
        e.random_episodes,
        if separated { "above" } else { "NOT above" }
    );
    Separation {
        clone_episodes: e.clone_episodes,
        noop_episodes: e.noop_episodes,
        random_episodes: e.random_episodes,
        clone_ci95: c,
        noop_ci95: n,
        random_ci95: r,
        separated,
        text,
    }
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct CleanRates {
    pub clone: f64,
    pub noop: f64,
    pub random: f64,
    pub expert: f64,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SwapRates {
    pub clone: f64,
}

/// One registry run of a seed, next to that seed's clean run.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunFigures {
    /// The run's clone success rate.
    pub clone: f64,
    pub final_loss: f64,
    pub final_loss_bits: String,
    /// Its metrics.json equal to the clean run's, timings aside.
    pub metrics_identical: bool,
    /// Its dataset's files (data and metadata) equal to the clean run's, byte for byte.
    pub data_files_identical: bool,
    /// The first difference found, if any.
    pub difference: Option<String>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Verdict {
    Held,
    Failed,
    NotReproduced,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Figure {
    pub seed: u64,
    pub text: String,
    pub ok: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ClaimResult {
    pub id: String,
    pub statement: String,
    pub experiment: String,
    pub threshold: String,
    pub gate: bool,
    pub verdict: Verdict,
    pub figures: Vec<Figure>,
    /// For a claim that did not hold: which seed, which figure, against what.
    pub detail: String,
    /// A `beats_baselines` claim only: the seeds pooled, with intervals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pooled: Option<Separation>,
}

enum Threshold {
    BeatsBaselines { clone_min: f64, margin_min: f64 },
    MinRate { rate: &'static str, min: f64 },
    RateDrop { from: &'static str, to: &'static str, min_drop: f64 },
    SameLossBits,
    IdenticalRuns,
    CloneAdvantage { min_advantage: f64 },
}

fn num(t: &serde_json::Value, key: &str) -> Result<f64> {
    t.get(key).and_then(|v| v.as_f64()).with_context(|| format!("threshold needs a number '{key}'"))
}

/// A lower bound on a quantity in `low..1` (`what` names it), which must be able to fail and
/// to hold: `clone_min: -1` held whatever was measured, and a check of such claims was green
/// without testing anything.
fn bound(t: &serde_json::Value, key: &str, low: f64, what: &str) -> Result<f64> {
    let v = num(t, key)?;
    if !(v > low && v <= 1.0) {
        bail!(
            "threshold '{key}' = {v} is a lower bound on {what} ({low} to 1) that {}; give one above {low} and at most 1",
            if v > 1.0 { "nothing can meet" } else { "anything meets" }
        );
    }
    Ok(v)
}

fn rate_bound(t: &serde_json::Value, key: &str) -> Result<f64> {
    bound(t, key, 0.0, "a rate")
}

fn difference_bound(t: &serde_json::Value, key: &str) -> Result<f64> {
    bound(t, key, -1.0, "a difference of rates")
}

fn rate_name(t: &serde_json::Value, key: &str) -> Result<&'static str> {
    let name = t
        .get(key)
        .and_then(|v| v.as_str())
        .with_context(|| format!("threshold needs '{key}': the name of a rate ({})", RATES.join(", ")))?;
    RATES
        .iter()
        .copied()
        .find(|r| *r == name)
        .with_context(|| format!("threshold '{key}' = '{name}' is not a rate (rates: {})", RATES.join(", ")))
}

fn threshold_of(c: &ClaimSpec) -> Result<Threshold> {
    let t = &c.threshold;
    let Some(keys) = t.as_object() else {
        bail!("threshold must be an object");
    };
    // A key the test does not read would be a condition the registry states and nothing checks.
    let reads: &[&str] = match c.test {
        Test::BeatsBaselines => &["clone_min", "margin_min"],
        Test::MinRate => &["rate", "min"],
        Test::RateDrop => &["from", "to", "min_drop"],
        Test::SameLossBits | Test::IdenticalRuns => &[],
        Test::CloneAdvantage => &["min_advantage"],
    };
    if let Some(k) = keys.keys().find(|k| !reads.contains(&k.as_str())) {
        bail!(
            "threshold '{k}' is not read by {} (it reads: {})",
            test_name(c.test),
            if reads.is_empty() { "nothing; write {}".to_string() } else { reads.join(", ") }
        );
    }
    Ok(match c.test {
        Test::BeatsBaselines => Threshold::BeatsBaselines {
            clone_min: rate_bound(t, "clone_min")?,
            margin_min: difference_bound(t, "margin_min")?,
        },
        Test::MinRate => Threshold::MinRate { rate: rate_name(t, "rate")?, min: rate_bound(t, "min")? },
        Test::RateDrop => {
            let (from, to) = (rate_name(t, "from")?, rate_name(t, "to")?);
            // A rate's drop from itself is 0: held or failed whatever was measured.
            if from == to {
                bail!("\"from\" and \"to\" are both '{from}': a rate's drop from itself is always 0");
            }
            Threshold::RateDrop { from, to, min_drop: difference_bound(t, "min_drop")? }
        }
        Test::SameLossBits => Threshold::SameLossBits,
        Test::IdenticalRuns => Threshold::IdenticalRuns,
        Test::CloneAdvantage => {
            Threshold::CloneAdvantage { min_advantage: difference_bound(t, "min_advantage")? }
        }
    })
}

/// A rate of one seed's clean run (and its deployments), by the name thresholds use.
pub fn rate_of(s: &SeedFigures, name: &str) -> f64 {
    match name {
        "clone" => s.clean.clone,
        "noop" => s.clean.noop,
        "random" => s.clean.random,
        "expert" => s.clean.expert,
        "obs_swap_clone" => s.obs_swap.clone,
        _ => f64::NAN,
    }
}

/// `against`: the other run's name; `sets`: what it sets, as [`settings_text`] says it.
fn describe(t: &Threshold, against: &str, sets: Option<&str>) -> String {
    let run = match sets {
        Some(sets) => format!("'{against}' run, {sets}"),
        None => format!("'{against}' run"),
    };
    match t {
        Threshold::BeatsBaselines { clone_min, margin_min } => {
            format!("clone >= {clone_min} and clone - max(no-op, random) >= {margin_min}, on every seed")
        }
        Threshold::SameLossBits => format!("final training loss bits equal (clean run vs {run})"),
        Threshold::RateDrop { from, to, min_drop } => format!("{from} - {to} >= {min_drop}, on every seed"),
        Threshold::MinRate { rate, min } => format!("{rate} >= {min}, on every seed"),
        Threshold::IdenticalRuns => {
            format!("metrics (without timings) and dataset files identical (clean run vs {run})")
        }
        // The settings after the inequality, so they never read as its left side.
        Threshold::CloneAdvantage { min_advantage } => match sets {
            Some(sets) => format!(
                "clean clone - '{against}' run's clone >= {min_advantage} (that run {})",
                sets.trim_start_matches("which ")
            ),
            None => format!("clean clone - '{against}' run's clone >= {min_advantage}"),
        },
    }
}

/// Whether every gating claim held: a check's verdict.
pub fn gates_held(claims: &[ClaimResult]) -> bool {
    claims.iter().all(|c| !c.gate || c.verdict == Verdict::Held)
}

/// A run's settings as its threshold states them: `break obs_swap, loss raw`.
fn settings_text(settings: &serde_json::Map<String, serde_json::Value>) -> String {
    if settings.is_empty() {
        return "which sets nothing of its own".to_string();
    }
    let each = settings.iter().map(|(k, v)| match v {
        serde_json::Value::String(s) => format!("{k} {s}"),
        v => format!("{k} {v}"),
    });
    format!("which sets {}", each.collect::<Vec<_>>().join(", "))
}

/// Judges one claim against the figures of every seed; `settings` are those of the run it
/// compares with, stated in its threshold: a registry whose "obs_swap" run set only a
/// tolerance held "breaking leaves training untouched", and its card said nothing of it.
pub fn judge(
    spec: &ClaimSpec,
    seeds: &[SeedFigures],
    settings: Option<&serde_json::Map<String, serde_json::Value>>,
) -> Result<ClaimResult> {
    let t = threshold_of(spec)?;
    let against = spec.against.as_deref().unwrap_or("");
    let sets = settings.map(settings_text);
    let mut figures = Vec::new();
    let mut failures = Vec::new();
    for s in seeds {
        let other = s.runs.get(against);
        let (text, ok, why) = match &t {
            Threshold::BeatsBaselines { clone_min, margin_min } => {
                let c = &s.clean;
                let margin = c.clone - c.noop.max(c.random);
                let ok = c.clone >= *clone_min && margin >= *margin_min;
                let why = if c.clone < *clone_min {
                    format!("clone {:.3} < {clone_min}", c.clone)
                } else {
                    format!("clone - max(no-op, random) = {margin:.3} < {margin_min}")
                };
                (format!("clone {:.2}, no-op {:.2}, random {:.2}", c.clone, c.noop, c.random), ok, why)
            }
            Threshold::RateDrop { from, to, min_drop } => {
                let (a, b) = (rate_of(s, from), rate_of(s, to));
                let drop = a - b;
                let text = format!("{from} {a:.2} -> {to} {b:.2} (drop {drop:.2})");
                (text, drop >= *min_drop, format!("drop {drop:.3} < {min_drop}"))
            }
            Threshold::MinRate { rate, min } => {
                let v = rate_of(s, rate);
                (format!("{rate} {v:.2}"), v >= *min, format!("{rate} {v:.3} < {min}"))
            }
            Threshold::SameLossBits => {
                let Some(o) = other else { continue };
                let ok = o.final_loss_bits == s.final_loss_bits;
                let text = format!(
                    "clean {:.6e} (0x{}), {against} run {:.6e} (0x{})",
                    s.final_loss, s.final_loss_bits, o.final_loss, o.final_loss_bits
                );
                (text, ok, format!("loss bits 0x{} != 0x{}", s.final_loss_bits, o.final_loss_bits))
            }
            Threshold::IdenticalRuns => {
                let Some(o) = other else { continue };
                let ok = o.metrics_identical && o.data_files_identical;
                let text = format!(
                    "metrics {}, dataset files {}",
                    if o.metrics_identical { "identical" } else { "differ" },
                    if o.data_files_identical { "identical" } else { "differ" }
                );
                (text, ok, o.difference.clone().unwrap_or_else(|| "runs differ".to_string()))
            }
            Threshold::CloneAdvantage { min_advantage } => {
                let Some(o) = other else { continue };
                let adv = s.clean.clone - o.clone;
                let text = format!(
                    "clean: clone {:.2} (final loss {:.2e}); {against} run: clone {:.2} (final loss {:.2e})",
                    s.clean.clone, s.final_loss, o.clone, o.final_loss
                );
                (text, adv >= *min_advantage, format!("advantage {adv:.3} < {min_advantage}"))
            }
        };
        if !ok {
            failures.push(format!("seed {}: {why}", s.seed));
        }
        figures.push(Figure { seed: s.seed, text, ok });
    }
    let missing = figures.is_empty();
    let held = !missing && failures.is_empty();
    let verdict = match (held, spec.gate) {
        (true, _) => Verdict::Held,
        (false, true) => Verdict::Failed,
        (false, false) => Verdict::NotReproduced,
    };
    let detail = if missing { "no seed measured this claim".to_string() } else { failures.join("; ") };
    let pooled = match t {
        Threshold::BeatsBaselines { .. } if !seeds.is_empty() => Some(separation(seeds)),
        _ => None,
    };
    Ok(ClaimResult {
        id: spec.id.clone(),
        statement: spec.statement.clone(),
        experiment: spec.experiment.clone(),
        threshold: describe(&t, against, sets.as_deref()),
        gate: spec.gate,
        verdict,
        figures,
        detail,
        pooled,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn seed(clone: f64, noop: f64, random: f64, swap: f64) -> SeedFigures {
        SeedFigures {
            clean: CleanRates { clone, noop, random, expert: 1.0 },
            obs_swap: SwapRates { clone: swap },
            ..Default::default()
        }
    }

    fn spec(test: Test, against: Option<&str>, threshold: serde_json::Value, gate: bool) -> ClaimSpec {
        ClaimSpec {
            id: "c".into(),
            statement: "s".into(),
            experiment: "e".into(),
            test,
            against: against.map(str::to_string),
            threshold,
            gate,
            note: None,
        }
    }

    fn with_run(mut f: SeedFigures, name: &str, run: RunFigures) -> SeedFigures {
        f.runs.insert(name.to_string(), run);
        f
    }

    #[test]
    fn beats_baselines_fails_on_the_seed_that_misses_and_says_why() {
        let s =
            spec(Test::BeatsBaselines, None, serde_json::json!({"clone_min": 0.9, "margin_min": 0.5}), true);
        let mut bad = seed(0.5, 0.0, 0.1, 0.1);
        bad.seed = 3;
        let r = judge(&s, &[seed(1.0, 0.03, 0.0, 0.3), bad], None).unwrap();
        assert_eq!(r.verdict, Verdict::Failed);
        assert_eq!(r.detail, "seed 3: clone 0.500 < 0.9");
        let r = judge(&s, &[seed(1.0, 0.03, 0.0, 0.3)], None).unwrap();
        assert_eq!(r.verdict, Verdict::Held);
        // A clone that is good but not far enough above a lucky baseline also fails.
        let r = judge(&s, &[seed(0.95, 0.5, 0.0, 0.3)], None).unwrap();
        assert!(r.detail.contains("max(no-op, random) = 0.450 < 0.5"), "{}", r.detail);
    }

    #[test]
    fn beats_baselines_reports_whether_the_pooled_intervals_separate() {
        let s =
            spec(Test::BeatsBaselines, None, serde_json::json!({"clone_min": 0.9, "margin_min": 0.5}), true);
        let with_n = |mut f: SeedFigures, n| {
            f.episodes = n;
            f
        };
        // 5 seeds x 30 episodes: 150 clone successes against 1 no-op success.
        let mut seeds: Vec<_> = (0..5).map(|_| with_n(seed(1.0, 0.0, 0.0, 0.3), 30)).collect();
        seeds[0].clean.noop = 1.0 / 30.0;
        let p = judge(&s, &seeds, None).unwrap().pooled.unwrap();
        // Seeds without evaluation keys: each seed's evaluations count as their own.
        assert_eq!((p.clone_episodes, p.noop_episodes, p.random_episodes), (150, 150, 150));
        assert!(p.separated, "{}", p.text);
        assert!(p.noop_ci95[1] > 0.0 && p.clone_ci95[0] > 0.97, "{:?} {:?}", p.noop_ci95, p.clone_ci95);
        // Two episodes a seed cannot separate anything, though the gate passes.
        let few: Vec<_> = (0..2).map(|_| with_n(seed(1.0, 0.0, 0.5, 0.3), 2)).collect();
        let r = judge(&s, &few, None).unwrap();
        assert_eq!(r.verdict, Verdict::Held);
        let p = r.pooled.unwrap();
        assert!(!p.separated && p.text.contains("NOT above"), "{}", p.text);
    }

    /// The same evaluation on several seeds (one key) is one sample, not one per seed: five
    /// seeds of a no-op that does the same on the same 30 placements are 30 episodes.
    #[test]
    fn pooling_counts_an_evaluation_made_on_several_seeds_once() {
        let keyed = |s: u64| {
            let mut f = seed(1.0, 0.0, 0.0, 0.3);
            f.seed = s;
            f.episodes = 30;
            for (name, key) in [
                ("clone", format!("clone of seed {s}")),
                ("noop", "no-op".to_string()),
                ("random", format!("random {s}")),
                ("expert", "expert".to_string()),
                ("obs_swap_clone", format!("swapped clone of seed {s}")),
            ] {
                f.evaluation_keys.insert(name.to_string(), key);
            }
            f
        };
        let seeds: Vec<_> = (0..5).map(keyed).collect();
        let p = pooled(&seeds);
        let e = &p.episodes;
        assert_eq!(
            (
                e.clone_episodes,
                e.noop_episodes,
                e.random_episodes,
                e.expert_episodes,
                e.obs_swap_clone_episodes
            ),
            (150, 30, 150, 30, 150)
        );
        assert_eq!(p.ci95.noop_success_ci95, crate::interval::wilson95(0, 30));
        assert_eq!(p.ci95.clone_success_ci95, crate::interval::wilson95(150, 150));
        // A seed whose no-op was another computation (another key) adds its episodes.
        let mut other = seeds.clone();
        other[4].evaluation_keys.insert("noop".to_string(), "another no-op".to_string());
        other[4].clean.noop = 1.0;
        let p = pooled(&other);
        assert_eq!((p.episodes.noop_episodes, p.rates.noop), (60, 0.5));
        let sep = separation(&seeds);
        assert!(sep.text.contains("no-op [0.000, 0.114] over 30"), "{}", sep.text);
    }

    #[test]
    fn rate_tests_read_the_rates_the_threshold_names() {
        let drop = spec(
            Test::RateDrop,
            None,
            serde_json::json!({"from": "clone", "to": "obs_swap_clone", "min_drop": 0.4}),
            true,
        );
        assert_eq!(judge(&drop, &[seed(1.0, 0.0, 0.0, 0.3)], None).unwrap().verdict, Verdict::Held);
        let r = judge(&drop, &[seed(1.0, 0.0, 0.0, 0.7)], None).unwrap();
        assert_eq!((r.verdict, r.detail.as_str()), (Verdict::Failed, "seed 0: drop 0.300 < 0.4"));
        let min = spec(Test::MinRate, None, serde_json::json!({"rate": "random", "min": 0.2}), true);
        assert_eq!(
            judge(&min, &[seed(1.0, 0.0, 0.1, 0.3)], None).unwrap().detail,
            "seed 0: random 0.100 < 0.2"
        );
    }

    #[test]
    fn a_non_gating_claim_that_does_not_hold_is_not_reproduced_never_held() {
        let s = spec(Test::CloneAdvantage, Some("raw"), serde_json::json!({"min_advantage": 0.1}), false);
        let f = seed(1.0, 0.0, 0.0, 0.3);
        let same = with_run(f.clone(), "raw", RunFigures { clone: 1.0, ..Default::default() });
        assert_eq!(judge(&s, &[same], None).unwrap().verdict, Verdict::NotReproduced);
        let worse = with_run(f, "raw", RunFigures { clone: 0.5, ..Default::default() });
        assert_eq!(judge(&s, &[worse], None).unwrap().verdict, Verdict::Held);
    }

    #[test]
    fn loss_bits_must_match_exactly_and_only_the_named_run_counts() {
        let s = spec(Test::SameLossBits, Some("obs_swap"), serde_json::json!({}), true);
        let mut f = seed(1.0, 0.0, 0.0, 0.3);
        f.final_loss_bits = "3ed0000000000000".into();
        let run = |bits: &str| RunFigures { final_loss_bits: bits.into(), ..Default::default() };
        assert_eq!(
            judge(&s, &[with_run(f.clone(), "obs_swap", run("3ed0000000000001"))], None).unwrap().verdict,
            Verdict::Failed
        );
        assert_eq!(
            judge(&s, &[with_run(f.clone(), "obs_swap", run("3ed0000000000000"))], None).unwrap().verdict,
            Verdict::Held
        );
        // Equal bits in another run prove nothing about this one.
        assert_eq!(
            judge(&s, &[with_run(f.clone(), "repeat", run("3ed0000000000000"))], None).unwrap().verdict,
            Verdict::Failed
        );
        // No seed measured it: that is a failure, not a pass.
        assert_eq!(judge(&s, &[f.clone()], None).unwrap().verdict, Verdict::Failed);
        // The threshold states what the other run changed: a run named "obs_swap" that
        // breaks nothing reads as such on the card.
        let said = |settings: serde_json::Value| {
            let seeds = [with_run(f.clone(), "obs_swap", run("3ed0000000000000"))];
            judge(&s, &seeds, Some(settings.as_object().unwrap())).unwrap().threshold
        };
        assert_eq!(
            said(serde_json::json!({"success_tol": 0.09})),
            "final training loss bits equal (clean run vs 'obs_swap' run, which sets success_tol 0.09)"
        );
        assert!(
            said(serde_json::json!({"break": "obs_swap", "loss": "raw"}))
                .ends_with("which sets break obs_swap, loss raw)")
        );
        assert!(said(serde_json::json!({})).ends_with("'obs_swap' run, which sets nothing of its own)"));
        // An advantage's settings come after its inequality: "... - 'raw' run's clone, which
        // sets loss raw >= 0.05" read as a bound on the setting.
        let adv = spec(Test::CloneAdvantage, Some("raw"), serde_json::json!({"min_advantage": 0.05}), true);
        let raw = serde_json::json!({"loss": "raw"});
        assert_eq!(
            judge(&adv, &[], Some(raw.as_object().unwrap())).unwrap().threshold,
            "clean clone - 'raw' run's clone >= 0.05 (that run sets loss raw)"
        );
    }

    fn registry(claims: &str, runs: &str) -> Result<Registry> {
        let text = format!(r#"{{"chapter": "x", "title": "t", "runs": {{{runs}}}, "claims": [{claims}]}}"#);
        Registry::parse(&text, "checks/x.json")
    }

    #[test]
    fn registry_mistakes_are_one_line_errors_naming_the_claim() {
        let claim = |test: &str, extra: &str| {
            format!(
                r#"{{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "{test}", "threshold": {{}}{extra}}}"#
            )
        };
        let err = |c: &str, r: &str| format!("{:#}", registry(c, r).unwrap_err());
        let runs = r#""swap": {"on": "first_seed", "settings": {"break": "obs_swap"}}"#;
        assert!(registry(&claim("same_loss_bits", r#", "against": "swap""#), runs).is_ok());
        assert!(
            err(&claim("same_loss_bits", ""), runs).contains("claim 'k' (same_loss_bits) needs \"against\"")
        );
        assert!(
            err(&claim("same_loss_bits", r#", "against": "swop""#), runs)
                .contains("which \"runs\" does not define (runs: swap)")
        );
        assert!(err(&claim("min_rate", r#", "against": "swap""#), runs).contains("drop \"against\""));
        assert!(err(&claim("min_rate", ""), runs).contains("claim 'k': threshold needs 'rate'"));
        // Before, a key no test reads was accepted, as if it were checked.
        let extra = claim("same_loss_bits", r#", "against": "swap""#).replace("{}", r#"{"max_loss": 1e-5}"#);
        assert!(
            err(&extra, runs).ends_with(
                "claim 'k': threshold 'max_loss' is not read by same_loss_bits (it reads: nothing; write {})"
            ),
            "{}",
            err(&extra, runs)
        );
        let extra = claim("min_rate", "").replace("{}", r#"{"rate": "clone", "min": 0.9, "max": 1.0}"#);
        assert!(err(&extra, runs).contains("threshold 'max' is not read by min_rate (it reads: rate, min)"));
        assert!(err(&claim("guess", ""), runs).contains("is not a claims registry"));
        let bad_run = r#""swap": {"on": "first_seed", "settings": {"brake": "obs_swap"}}"#;
        assert!(err(&claim("min_rate", ""), bad_run).contains("run 'swap': unknown setting 'brake'"));
        // wallclock.csv records the timed run as one run of the chapter's own settings.
        let min = claim("min_rate", "").replace("{}", r#"{"rate": "clone", "min": 0.9}"#);
        let timed = |on: &str, settings: &str| {
            format!(r#""again": {{"on": "{on}", "settings": {{{settings}}}, "timed_alone": true}}"#)
        };
        assert!(registry(&min, &timed("first_seed", "")).is_ok());
        for runs in [timed("first_seed", r#""epochs": 40"#), timed("every_seed", "")] {
            assert!(
                err(&min, &runs).ends_with(
                    "run 'again' is timed_alone, so it must be one run of the chapter's own settings: \"on\": \"first_seed\" and no \"settings\""
                ),
                "{}",
                err(&min, &runs)
            );
        }
    }

    /// A check is green when its gating claims hold: none, or thresholds anything meets,
    /// made it green without testing anything.
    #[test]
    fn a_registry_that_cannot_fail_is_refused() {
        let err = |c: &str| format!("{:#}", registry(c, "").unwrap_err());
        let min = |gate: bool, v: &str| {
            format!(
                r#"{{"id": "k", "statement": "s", "experiment": "e", "gate": {gate}, "test": "min_rate", "threshold": {{"rate": "clone", "min": {v}}}}}"#
            )
        };
        let none =
            "no claim has \"gate\": true, so a check would pass without testing anything; gate at least one";
        assert!(err("").ends_with(none), "{}", err(""));
        assert!(err(&min(false, "0.9")).ends_with(none));
        assert!(registry(&min(true, "0.9"), "").is_ok() && registry(&min(true, "1"), "").is_ok());
        for (v, says) in [("0", "anything meets"), ("-1", "anything meets"), ("1.5", "nothing can meet")] {
            assert!(
                err(&min(true, v)).ends_with(&format!(
                    "claim 'k': threshold 'min' = {v} is a lower bound on a rate (0 to 1) that {says}; give one above 0 and at most 1"
                )),
                "{}",
                err(&min(true, v))
            );
        }
        let beats = |margin: &str| {
            format!(
                r#"{{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "beats_baselines", "threshold": {{"clone_min": 0.9, "margin_min": {margin}}}}}"#
            )
        };
        assert!(registry(&beats("-0.5"), "").is_ok() && registry(&beats("0"), "").is_ok());
        assert!(err(&beats("-5")).contains("threshold 'margin_min' = -5 is a lower bound on a difference of rates (-1 to 1) that anything meets"));
    }

    /// A claim about a change compared with a run that changes nothing held over a break
    /// that never ran ("the break leaves training untouched" with `"settings": {}`).
    #[test]
    fn a_claim_about_a_change_needs_a_run_that_changes_something() {
        let err = |c: &str, r: &str| format!("{:#}", registry(c, r).unwrap_err());
        let bits = r#"{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "same_loss_bits", "against": "b", "threshold": {}}"#;
        let e = err(bits, r#""b": {"on": "first_seed", "settings": {}}"#);
        assert!(
            e.contains(
                "claim 'k' (same_loss_bits) compares the clean run with run 'b', which has no \"settings\""
            ),
            "{e}"
        );
        // Settings that are the chapter's own change nothing either, read over the chapter's.
        let reg = registry(bits, r#""b": {"on": "first_seed", "settings": {"break": null, "epochs": 300}}"#)
            .unwrap();
        let base = crate::config::RunConfig::DEFAULT;
        let e = format!("{:#}", reg.refuse_unchanged_runs(&base, "checks/x.json").unwrap_err());
        assert!(e.ends_with("compares the clean run with run 'b', whose settings are the clean run's here (the chapter's, with any settings flags given): it would compare a run with itself"), "{e}");
        let forty = base.with_overrides(&serde_json::from_str(r#"{"epochs": 40}"#).unwrap()).unwrap();
        assert!(reg.refuse_unchanged_runs(&forty, "checks/x.json").is_ok());
        let broken =
            registry(bits, r#""b": {"on": "first_seed", "settings": {"break": "obs_swap"}}"#).unwrap();
        assert!(broken.refuse_unchanged_runs(&base, "checks/x.json").is_ok());
        // A repeat is about no change: identical_runs takes a run without settings.
        let same = r#"{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "identical_runs", "against": "b", "threshold": {}}"#;
        assert!(registry(same, r#""b": {"on": "first_seed", "settings": {}}"#).is_ok());
        // A rate's drop from itself is 0 whatever was measured.
        let drop = r#"{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "rate_drop", "threshold": {"from": "clone", "to": "clone", "min_drop": -0.5}}"#;
        assert!(
            err(drop, "")
                .ends_with("\"from\" and \"to\" are both 'clone': a rate's drop from itself is always 0"),
            "{}",
            err(drop, "")
        );
    }

    #[test]
    fn a_registry_in_checks_is_the_chapter_its_file_names() {
        let dir = tempfile::tempdir().unwrap();
        let checks = dir.path().join("checks");
        std::fs::create_dir(&checks).unwrap();
        let text = r#"{"chapter": "ch5.8", "title": "t", "claims": [{"id": "k", "statement": "s", "experiment": "e", "gate": true, "test": "min_rate", "threshold": {"rate": "expert", "min": 0.9}}]}"#;
        std::fs::write(checks.join("ch5.9.json"), text).unwrap();
        let e = format!("{:#}", Registry::load(&checks.join("ch5.9.json")).unwrap_err());
        assert!(
            e.ends_with("ch5.9.json: \"chapter\": \"ch5.8\" is not the chapter this file is for ('ch5.9'); write \"chapter\": \"ch5.9\""),
            "{e}"
        );
        std::fs::write(checks.join("ch5.8.json"), text).unwrap();
        assert!(Registry::load(&checks.join("ch5.8.json")).is_ok());
        // A registry outside checks/ (`--registry FILE`) is named by its contents alone.
        std::fs::write(dir.path().join("mine.json"), text).unwrap();
        assert!(Registry::load(&dir.path().join("mine.json")).is_ok());
    }

    #[test]
    fn the_shipped_registry_loads_with_its_runs() {
        let reg = Registry::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("checks/ch5.8.json"))
            .unwrap();
        let ids: Vec<&str> = reg.claims.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(
            ids,
            [
                "direction",
                "obs-swap-loss-unchanged",
                "obs-swap-collapses",
                "expert-reaches",
                "deterministic",
                "normalised-loss-matters"
            ]
        );
        assert_eq!(reg.runs.keys().collect::<Vec<_>>(), ["obs_swap", "raw", "repeat"]);
        assert!(reg.runs["repeat"].timed_alone && reg.runs["repeat"].settings.is_empty());
        assert!(!reg.claims.iter().find(|c| c.id == "normalised-loss-matters").unwrap().gate);
    }
}
