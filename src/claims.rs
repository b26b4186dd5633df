//! The chapter's claims registry (`checks/<chapter>.json`) and the verdicts over measurements.
//!
//! Each claim has an id, a one-line statement, the experiment that tests it and the
//! threshold that decides it. Verdicts are computed here from measured figures only.

use std::path::Path;

use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};

use crate::interval::successes;
use crate::report::{Intervals, Rates};

/// One claim as the registry states it.
#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct ClaimSpec {
    pub id: String,
    pub statement: String,
    pub experiment: String,
    pub threshold: serde_json::Value,
    /// A gating claim fails the check when it does not hold; a non-gating one is a
    /// measurement reported as "not-reproduced" when it does not hold.
    pub gate: bool,
    #[serde(default)]
    pub note: Option<String>,
}

#[derive(Clone, Debug, Deserialize, Serialize)]
pub struct Registry {
    pub chapter: String,
    pub title: String,
    pub claims: Vec<ClaimSpec>,
}

/// The claim ids this checker knows how to test.
pub const KNOWN: [&str; 6] = [
    "direction",
    "obs-swap-loss-unchanged",
    "obs-swap-collapses",
    "expert-reaches",
    "deterministic",
    "normalised-loss-matters",
];

impl Registry {
    pub fn load(path: &Path) -> Result<Registry> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        Registry::parse(&text, &path.display().to_string())
    }

    /// Parses registry JSON text; `origin` (a path) only names the source in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Registry> {
        let reg: Registry =
            serde_json::from_str(text).with_context(|| format!("{origin} is not a claims registry"))?;
        for c in &reg.claims {
            if !KNOWN.contains(&c.id.as_str()) {
                bail!(
                    "{origin}: claim '{}' has no experiment in this checker (known: {})",
                    c.id,
                    KNOWN.join(", ")
                );
            }
            // Reading every threshold now turns a typo into an error before minutes of work.
            threshold_of(c).with_context(|| format!("{origin}: claim '{}'", c.id))?;
        }
        Ok(reg)
    }
}

/// The figures measured for one seed (what report.json's `per_seed` holds).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct SeedFigures {
    pub seed: u64,
    pub clean: CleanRates,
    pub obs_swap: SwapRates,
    pub final_loss: f64,
    pub final_loss_bits: String,
    /// From the second full run with --break obs_swap (first seed only).
    pub final_loss_obs_swap: Option<f64>,
    pub final_loss_obs_swap_bits: Option<String>,
    /// From the --loss raw run (first seed only).
    pub raw_loss: Option<RawLoss>,
    /// From the repeated clean run (first seed only).
    pub repeat: Option<Repeat>,
    /// Held-out episodes each rate was measured on, and the rates' 95% intervals.
    pub episodes: usize,
    pub ci95: Intervals,
    pub seconds: std::collections::BTreeMap<String, f64>,
}

/// The rates of all seeds pooled: successes and episodes summed, one interval over them all.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Pooled {
    pub episodes: usize,
    #[serde(flatten)]
    pub rates: Rates,
    #[serde(flatten)]
    pub ci95: Intervals,
}

pub fn pooled(seeds: &[SeedFigures]) -> Pooled {
    let episodes: usize = seeds.iter().map(|s| s.episodes).sum();
    let pool = |rate: fn(&SeedFigures) -> f64| -> f64 {
        let hits: usize = seeds.iter().map(|s| successes(rate(s), s.episodes)).sum();
        if episodes == 0 { 0.0 } else { hits as f64 / episodes as f64 }
    };
    let rates = Rates {
        clone: pool(|s| s.clean.clone),
        noop: pool(|s| s.clean.noop),
        random: pool(|s| s.clean.random),
        expert: pool(|s| s.clean.expert),
        obs_swap_clone: pool(|s| s.obs_swap.clone),
    };
    Pooled { episodes, ci95: Intervals::of(&rates, episodes), rates }
}

/// Whether, pooled over seeds, the clone's interval lies wholly above both baselines'.
/// Reported next to the direction claim; the gate stays the chapter's threshold.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Separation {
    pub episodes: usize,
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
    let text = format!(
        "pooled over {} episodes: clone [{:.3}, {:.3}], no-op [{:.3}, {:.3}], random [{:.3}, {:.3}] (95% Wilson); \
         the clone's lower bound is {} both baselines' upper bounds",
        p.episodes,
        c[0],
        c[1],
        n[0],
        n[1],
        r[0],
        r[1],
        if separated { "above" } else { "NOT above" }
    );
    Separation { episodes: p.episodes, clone_ci95: c, noop_ci95: n, random_ci95: r, separated, text }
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

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct RawLoss {
    pub clone: f64,
    pub final_loss: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Repeat {
    pub metrics_identical: bool,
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
    /// The direction claim only: the seeds pooled, with intervals.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pooled: Option<Separation>,
}

enum Threshold {
    Direction { clone_min: f64, margin_min: f64 },
    BitsEqual,
    MinDrop(f64),
    MinRate(f64),
    Identical,
    MinAdvantage(f64),
}

fn num(t: &serde_json::Value, key: &str) -> Result<f64> {
    t.get(key).and_then(|v| v.as_f64()).with_context(|| format!("threshold needs a number '{key}'"))
}

fn threshold_of(c: &ClaimSpec) -> Result<Threshold> {
    let t = &c.threshold;
    Ok(match c.id.as_str() {
        "direction" => {
            Threshold::Direction { clone_min: num(t, "clone_min")?, margin_min: num(t, "margin_min")? }
        }
        "obs-swap-loss-unchanged" => Threshold::BitsEqual,
        "obs-swap-collapses" => Threshold::MinDrop(num(t, "min_drop")?),
        "expert-reaches" => Threshold::MinRate(num(t, "min_rate")?),
        "deterministic" => Threshold::Identical,
        "normalised-loss-matters" => Threshold::MinAdvantage(num(t, "min_advantage")?),
        other => bail!("unknown claim '{other}'"),
    })
}

fn describe(t: &Threshold) -> String {
    match t {
        Threshold::Direction { clone_min, margin_min } => {
            format!("clone >= {clone_min} and clone - max(no-op, random) >= {margin_min}, on every seed")
        }
        Threshold::BitsEqual => "final training loss bits equal (clean vs --break obs_swap run)".to_string(),
        Threshold::MinDrop(d) => format!("clean clone - obs_swap clone >= {d}, on every seed"),
        Threshold::MinRate(r) => format!("expert >= {r}, on every seed"),
        Threshold::Identical => "metrics (without timings) and dataset data files identical".to_string(),
        Threshold::MinAdvantage(a) => format!("normalised-loss clone - raw-loss clone >= {a}"),
    }
}

/// Judges one claim against the figures of every seed.
pub fn judge(spec: &ClaimSpec, seeds: &[SeedFigures]) -> Result<ClaimResult> {
    let t = threshold_of(spec)?;
    let mut figures = Vec::new();
    let mut failures = Vec::new();
    let mut missing = false;
    for s in seeds {
        let (text, ok, why) = match &t {
            Threshold::Direction { clone_min, margin_min } => {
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
            Threshold::MinDrop(d) => {
                let drop = s.clean.clone - s.obs_swap.clone;
                let text = format!(
                    "clone {:.2} -> obs_swap {:.2} (drop {:.2})",
                    s.clean.clone, s.obs_swap.clone, drop
                );
                (text, drop >= *d, format!("drop {drop:.3} < {d}"))
            }
            Threshold::MinRate(r) => {
                let e = s.clean.expert;
                (format!("expert {e:.2}"), e >= *r, format!("expert {e:.3} < {r}"))
            }
            Threshold::BitsEqual => match &s.final_loss_obs_swap_bits {
                None => continue,
                Some(bits) => {
                    let ok = *bits == s.final_loss_bits;
                    let text = format!(
                        "clean {:.6e} (0x{}), obs_swap run {:.6e} (0x{bits})",
                        s.final_loss,
                        s.final_loss_bits,
                        s.final_loss_obs_swap.unwrap_or(f64::NAN)
                    );
                    (text, ok, format!("loss bits 0x{} != 0x{bits}", s.final_loss_bits))
                }
            },
            Threshold::Identical => match &s.repeat {
                None => continue,
                Some(r) => {
                    let ok = r.metrics_identical && r.data_files_identical;
                    let text = format!(
                        "metrics {}, data files {}",
                        if r.metrics_identical { "identical" } else { "differ" },
                        if r.data_files_identical { "identical" } else { "differ" }
                    );
                    (text, ok, r.difference.clone().unwrap_or_else(|| "runs differ".to_string()))
                }
            },
            Threshold::MinAdvantage(a) => match &s.raw_loss {
                None => continue,
                Some(raw) => {
                    let adv = s.clean.clone - raw.clone;
                    let text = format!(
                        "normalised loss: clone {:.2} (final loss {:.2e}); raw loss: clone {:.2} (final loss {:.2e})",
                        s.clean.clone, s.final_loss, raw.clone, raw.final_loss
                    );
                    (text, adv >= *a, format!("advantage {adv:.3} < {a}"))
                }
            },
        };
        if !ok {
            failures.push(format!("seed {}: {why}", s.seed));
        }
        figures.push(Figure { seed: s.seed, text, ok });
    }
    if figures.is_empty() {
        missing = true;
    }
    let held = !missing && failures.is_empty();
    let verdict = match (held, spec.gate) {
        (true, _) => Verdict::Held,
        (false, true) => Verdict::Failed,
        (false, false) => Verdict::NotReproduced,
    };
    let detail = if missing { "no seed measured this claim".to_string() } else { failures.join("; ") };
    let pooled = match t {
        Threshold::Direction { .. } if !seeds.is_empty() => Some(separation(seeds)),
        _ => None,
    };
    Ok(ClaimResult {
        id: spec.id.clone(),
        statement: spec.statement.clone(),
        experiment: spec.experiment.clone(),
        threshold: describe(&t),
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

    fn spec(id: &str, threshold: serde_json::Value, gate: bool) -> ClaimSpec {
        ClaimSpec {
            id: id.into(),
            statement: "s".into(),
            experiment: "e".into(),
            threshold,
            gate,
            note: None,
        }
    }

    #[test]
    fn direction_fails_on_the_seed_that_misses_and_says_why() {
        let s = spec("direction", serde_json::json!({"clone_min": 0.9, "margin_min": 0.5}), true);
        let mut bad = seed(0.5, 0.0, 0.1, 0.1);
        bad.seed = 3;
        let r = judge(&s, &[seed(1.0, 0.03, 0.0, 0.3), bad]).unwrap();
        assert_eq!(r.verdict, Verdict::Failed);
        assert_eq!(r.detail, "seed 3: clone 0.500 < 0.9");
        let r = judge(&s, &[seed(1.0, 0.03, 0.0, 0.3)]).unwrap();
        assert_eq!(r.verdict, Verdict::Held);
        // A clone that is good but not far enough above a lucky baseline also fails.
        let r = judge(&s, &[seed(0.95, 0.5, 0.0, 0.3)]).unwrap();
        assert!(r.detail.contains("max(no-op, random) = 0.450 < 0.5"), "{}", r.detail);
    }

    #[test]
    fn direction_reports_whether_the_pooled_intervals_separate() {
        let s = spec("direction", serde_json::json!({"clone_min": 0.9, "margin_min": 0.5}), true);
        let with_n = |mut f: SeedFigures, n| {
            f.episodes = n;
            f
        };
        // 5 seeds x 30 episodes: 150 clone successes against 1 no-op success.
        let seeds: Vec<_> = (0..5).map(|_| with_n(seed(1.0, 0.0, 0.0, 0.3), 30)).collect();
        let mut seeds = seeds;
        seeds[0].clean.noop = 1.0 / 30.0;
        let p = judge(&s, &seeds).unwrap().pooled.unwrap();
        assert_eq!(p.episodes, 150);
        assert!(p.separated, "{}", p.text);
        assert!(p.noop_ci95[1] > 0.0 && p.clone_ci95[0] > 0.97, "{:?} {:?}", p.noop_ci95, p.clone_ci95);
        // Two episodes a seed cannot separate anything, though the gate passes.
        let few: Vec<_> = (0..2).map(|_| with_n(seed(1.0, 0.0, 0.5, 0.3), 2)).collect();
        let r = judge(&s, &few).unwrap();
        assert_eq!(r.verdict, Verdict::Held);
        let p = r.pooled.unwrap();
        assert!(!p.separated && p.text.contains("NOT above"), "{}", p.text);
    }

    #[test]
    fn a_non_gating_claim_that_does_not_hold_is_not_reproduced_never_held() {
        let s = spec("normalised-loss-matters", serde_json::json!({"min_advantage": 0.1}), false);
        let mut f = seed(1.0, 0.0, 0.0, 0.3);
        f.raw_loss = Some(RawLoss { clone: 1.0, final_loss: 1e-5 });
        assert_eq!(judge(&s, &[f.clone()]).unwrap().verdict, Verdict::NotReproduced);
        f.raw_loss = Some(RawLoss { clone: 0.5, final_loss: 1e-2 });
        assert_eq!(judge(&s, &[f]).unwrap().verdict, Verdict::Held);
    }

    #[test]
    fn loss_bits_must_match_exactly() {
        let s = spec("obs-swap-loss-unchanged", serde_json::json!({"bits_equal": true}), true);
        let mut f = seed(1.0, 0.0, 0.0, 0.3);
        f.final_loss_bits = "3ed0000000000000".into();
        f.final_loss_obs_swap_bits = Some("3ed0000000000001".into());
        assert_eq!(judge(&s, &[f.clone()]).unwrap().verdict, Verdict::Failed);
        f.final_loss_obs_swap_bits = Some("3ed0000000000000".into());
        assert_eq!(judge(&s, &[f]).unwrap().verdict, Verdict::Held);
        // No seed measured it: that is a failure, not a pass.
        assert_eq!(judge(&s, &[seed(1.0, 0.0, 0.0, 0.3)]).unwrap().verdict, Verdict::Failed);
    }

    #[test]
    fn the_shipped_registry_loads_and_names_every_known_claim() {
        let reg = Registry::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("checks/ch5.8.json"))
            .unwrap();
        let ids: Vec<&str> = reg.claims.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids, KNOWN);
        assert!(!reg.claims.iter().find(|c| c.id == "normalised-loss-matters").unwrap().gate);
    }
}
