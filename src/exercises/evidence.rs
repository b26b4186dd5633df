//! The evidence kinds a predict-then-run exercise can name: which runs of the loop each needs,
//! what it prints, and which [`Finding`] the measured numbers show. Which letter a finding
//! supports is the exercise's data, not this module's.

use std::io::Write;

use anyhow::{Result, bail};
use serde_json::{Map, Value};

use super::runs::{CachedRun, cached_or_run};
use super::spec::{Evidence, Finding};
use super::{Context, LazyModel};
use crate::config::{Break, RunConfig};
use crate::interval::successes;
use crate::report::Rates;

/// "Far above": the clone beats the better baseline by at least this (the chapter's
/// `direction` claim, `margin_min`).
pub const FAR_ABOVE: f64 = 0.5;
/// "About equal": all three rates within this of each other; "above" means by more than it.
pub const ABOUT_EQUAL: f64 = 0.2;
/// "Collapses": success drops by at least this (the `obs-swap-collapses` claim, `min_drop`).
pub const COLLAPSE: f64 = 0.4;
/// "Does not change": success moves by at most this.
pub const UNCHANGED: f64 = 0.1;

/// What the measurements show, and why, in words; `None` when no finding fits.
#[derive(Clone, Debug, PartialEq)]
pub struct Judged {
    pub finding: Option<Finding>,
    pub reason: String,
}

/// `rates`: how do clone, no-op and random order?
pub fn judge_rates(r: &Rates) -> Judged {
    let best_baseline = r.noop.max(r.random);
    let spread = r.clone.max(best_baseline) - r.clone.min(r.noop).min(r.random);
    let margin = r.clone - best_baseline;
    let (finding, reason) = if margin >= FAR_ABOVE {
        (
            Some(Finding::CloneFarAbove),
            format!(
                "the clone beats the better baseline by {margin:.3} (far above means by at least {FAR_ABOVE})"
            ),
        )
    } else if spread <= ABOUT_EQUAL {
        (
            Some(Finding::AllAboutEqual),
            format!(
                "the three rates lie within {spread:.3} of each other (about equal: within {ABOUT_EQUAL})"
            ),
        )
    } else if r.noop - r.clone > ABOUT_EQUAL {
        (
            Some(Finding::NoopAboveClone),
            format!(
                "the no-op beats the clone by {:.3} (above means by more than {ABOUT_EQUAL})",
                r.noop - r.clone
            ),
        )
    } else {
        (
            None,
            format!(
                "the rates spread over {spread:.3}, more than about equal (within {ABOUT_EQUAL}), yet the clone beats the better baseline by only {margin:.3} (far above needs {FAR_ABOVE}) and the no-op is not above it by more than {ABOUT_EQUAL}"
            ),
        )
    };
    Judged { finding, reason }
}

/// What `break` compares: the clean run against the run with the overrides from the start.
#[derive(Clone, Debug, PartialEq)]
pub struct BreakNumbers {
    pub clean_rate: f64,
    pub broken_rate: f64,
    pub clean_loss: f64,
    pub broken_loss: f64,
    pub clean_bits: String,
    pub broken_bits: String,
}

/// `break`: what happens to the clone's success and to the final training loss?
pub fn judge_break(e: &BreakNumbers) -> Judged {
    let drop = e.clean_rate - e.broken_rate;
    let collapses = drop >= COLLAPSE;
    let success_same = drop.abs() <= UNCHANGED;
    let loss_same = e.clean_bits == e.broken_bits;
    let success = if collapses {
        format!("the clone's success fell by {drop:.3} (a collapse is a drop of at least {COLLAPSE})")
    } else if success_same {
        format!("the clone's success moved by {:.3} (unchanged: by at most {UNCHANGED})", drop.abs())
    } else {
        format!(
            "the clone's success changed by {:.3}: neither unchanged (at most {UNCHANGED}) nor a collapse (a drop of at least {COLLAPSE})",
            -drop
        )
    };
    let loss = if loss_same {
        "the final training loss is identical to the bit".to_string()
    } else {
        format!(
            "the final training loss changed ({:.6e} -> {:.6e}, bits {} -> {})",
            e.clean_loss, e.broken_loss, e.clean_bits, e.broken_bits
        )
    };
    let finding = match (collapses, success_same, loss_same) {
        (true, _, false) => Some(Finding::SuccessCollapsesLossChanges),
        (true, _, true) => Some(Finding::SuccessCollapsesLossSame),
        (_, true, true) => Some(Finding::SuccessUnchangedLossSame),
        (_, true, false) => Some(Finding::SuccessUnchangedLossChanges),
        _ => None,
    };
    Judged { finding, reason: format!("{success}, and {loss}") }
}

/// Usage errors of this evidence at these settings, before anything runs.
pub fn refuse(evidence: &Evidence, name: &str, cfg: &RunConfig) -> Result<()> {
    if let Evidence::Break { run } = evidence
        && cfg.break_.is_some()
    {
        bail!("{name} runs the clean loop and the {} loop itself; drop --break", flags(run));
    }
    Ok(())
}

/// Overrides as the flags that set them: `{"break": "obs_swap"}` -> `--break obs_swap`.
pub fn flags(run: &Map<String, Value>) -> String {
    let one = |(k, v): (&String, &Value)| {
        let v = match v {
            Value::String(s) => s.clone(),
            other => other.to_string(),
        };
        format!("--{} {v}", k.replace('_', "-"))
    };
    run.iter().map(one).collect::<Vec<_>>().join(" ")
}

/// The runs an evidence kind read, made or reused, not yet shown. One lives at a time, so
/// the variants' sizes do not matter.
#[allow(clippy::large_enum_variant)]
pub enum Gathered {
    Rates(CachedRun),
    Break { label: String, clean: CachedRun, broken: CachedRun },
}

/// Runs (or reuses) what `evidence` needs at `cfg`, saying only how far it is: the numbers
/// are [`show`]n once the reveal is counted.
pub fn gather(
    ctx: &Context,
    name: &str,
    evidence: &Evidence,
    cfg: &RunConfig,
    model: &mut LazyModel,
    out: &mut dyn Write,
) -> Result<Gathered> {
    Ok(match evidence {
        Evidence::Rates => {
            Gathered::Rates(cached_or_run(&ctx.runs, cfg, model, out, &format!("{name} step 1/2"))?)
        }
        Evidence::Break { run } => {
            let label = flags(run);
            let broken_cfg = cfg.with_overrides(run)?;
            let clean = cached_or_run(&ctx.runs, cfg, model, out, &format!("{name} step 1/3 (clean)"))?;
            let broken =
                cached_or_run(&ctx.runs, &broken_cfg, model, out, &format!("{name} step 2/3 ({label})"))?;
            Gathered::Break { label, clean, broken }
        }
    })
}

/// Prints what [`gather`] ran, and judges it.
pub fn show(ctx: &Context, name: &str, gathered: &Gathered, out: &mut dyn Write) -> Result<Judged> {
    match gathered {
        Gathered::Rates(run) => {
            writeln!(out, "{name} step 2/2: reading the evidence... ok")?;
            writeln!(out)?;
            print_rates(ctx, run, out)?;
            Ok(judge_rates(&run.metrics.rates))
        }
        Gathered::Break { label, clean, broken } => {
            writeln!(out, "{name} step 3/3: reading the evidence... ok")?;
            writeln!(out)?;
            let numbers = print_break(ctx, label, clean, broken, out)?;
            Ok(judge_break(&numbers))
        }
    }
}

fn print_rates(ctx: &Context, run: &CachedRun, out: &mut dyn Write) -> Result<()> {
    let m = &run.metrics;
    let n = m.eval_episodes;
    writeln!(out, "Evidence, from {}:", ctx.show(&run.metrics_file()))?;
    for (key, rate, ci) in [
        ("clone_success_rate", m.rates.clone, m.ci95.clone_success_ci95),
        ("noop_success_rate", m.rates.noop, m.ci95.noop_success_ci95),
        ("random_success_rate", m.rates.random, m.ci95.random_success_ci95),
    ] {
        writeln!(
            out,
            "  {key:<20} {rate:.3}  ({} of {n} held-out placements reached; 95% interval {:.2} to {:.2})",
            successes(rate, n),
            ci[0],
            ci[1]
        )?;
    }
    Ok(())
}

fn print_break(
    ctx: &Context,
    label: &str,
    clean: &CachedRun,
    broken: &CachedRun,
    out: &mut dyn Write,
) -> Result<BreakNumbers> {
    let (c, b) = (&clean.metrics, &broken.metrics);
    let n = c.eval_episodes;
    let e = BreakNumbers {
        clean_rate: c.rates.clone,
        broken_rate: b.rates.clone,
        clean_loss: c.final_loss,
        broken_loss: b.final_loss,
        clean_bits: c.final_loss_bits.clone(),
        broken_bits: b.final_loss_bits.clone(),
    };
    let w = label.len().max(9);
    writeln!(out, "Evidence, from two full runs (record, train, deploy, evaluate):")?;
    writeln!(out, "  {:<w$}  {}", "clean run:", ctx.show(&clean.metrics_file()))?;
    writeln!(out, "  {:<w$}  {}", format!("{label}:"), ctx.show(&broken.metrics_file()))?;
    writeln!(out, "  metrics.json key       clean                  {label}")?;
    let rate = |r: f64| format!("{r:.3} ({} of {n})", successes(r, n));
    writeln!(out, "  clone_success_rate     {:<22} {}", rate(e.clean_rate), rate(e.broken_rate))?;
    writeln!(out, "  final_train_loss       {:<22} {:.6e}", format!("{:.6e}", e.clean_loss), e.broken_loss)?;
    let same = if e.clean_bits == e.broken_bits { "  (identical to the bit)" } else { "  (different bits)" };
    writeln!(out, "  final_train_loss_bits  {:<22} {}{same}", e.clean_bits, e.broken_bits)?;
    // Every clean run also deploys its own weights with the obs swap: the same number as the
    // broken run's exactly when the break left training alone.
    if b.config.break_ == Some(Break::ObsSwap) {
        if (c.rates.obs_swap_clone - e.broken_rate).abs() < 1e-12 {
            writeln!(
                out,
                "  (the clean run also deployed its own weights with the swap: {:.3}, the same, because the weights are the same)",
                c.rates.obs_swap_clone
            )?;
        } else {
            writeln!(
                out,
                "  (the clean run deployed its own weights with the swap: {:.3}, which differs: the two runs did not train the same weights)",
                c.rates.obs_swap_clone
            )?;
        }
    }
    Ok(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rates(clone: f64, noop: f64, random: f64) -> Rates {
        Rates { clone, noop, random, expert: 1.0, obs_swap_clone: 0.0 }
    }

    #[test]
    fn rates_are_judged_by_how_they_order() {
        assert_eq!(judge_rates(&rates(1.0, 0.033, 0.0)).finding, Some(Finding::CloneFarAbove));
        // A broken loop: the clone learned nothing.
        assert_eq!(judge_rates(&rates(0.0, 0.033, 0.0)).finding, Some(Finding::AllAboutEqual));
        assert_eq!(judge_rates(&rates(0.1, 0.5, 0.0)).finding, Some(Finding::NoopAboveClone));
        // In between: neither about equal nor far above.
        let s = judge_rates(&rates(0.6, 0.3, 0.0));
        assert_eq!(s.finding, None);
        assert!(s.reason.contains("only 0.300"), "{}", s.reason);
    }

    fn numbers(clean: f64, broken: f64, same_bits: bool) -> BreakNumbers {
        BreakNumbers {
            clean_rate: clean,
            broken_rate: broken,
            clean_loss: 2.83e-6,
            broken_loss: if same_bits { 2.83e-6 } else { 3.1e-6 },
            clean_bits: crate::report::loss_bits(2.83e-6),
            broken_bits: crate::report::loss_bits(if same_bits { 2.83e-6 } else { 3.1e-6 }),
        }
    }

    #[test]
    fn a_break_is_judged_by_the_success_drop_and_the_loss_bits() {
        let f = |c, b, same| judge_break(&numbers(c, b, same)).finding;
        assert_eq!(f(1.0, 0.33, true), Some(Finding::SuccessCollapsesLossSame));
        assert_eq!(f(1.0, 0.33, false), Some(Finding::SuccessCollapsesLossChanges));
        assert_eq!(f(1.0, 1.0, true), Some(Finding::SuccessUnchangedLossSame));
        assert_eq!(f(1.0, 0.97, false), Some(Finding::SuccessUnchangedLossChanges));
        // A half drop is neither unchanged nor a collapse.
        assert_eq!(f(1.0, 0.75, true), None);
        assert!(judge_break(&numbers(1.0, 0.33, true)).reason.contains("identical to the bit"));
    }

    #[test]
    fn overrides_read_as_the_flags_that_set_them() {
        let run = serde_json::json!({"break": "obs_swap", "eval_episodes": 5});
        assert_eq!(flags(run.as_object().unwrap()), "--break obs_swap --eval-episodes 5");
        let ev = Evidence::Break { run: run.as_object().unwrap().clone() };
        let broken = RunConfig { break_: Some(Break::ObsSwap), ..RunConfig::DEFAULT };
        assert!(refuse(&ev, "q", &broken).unwrap_err().to_string().contains("drop --break"));
        assert!(refuse(&ev, "q", &RunConfig::DEFAULT).is_ok());
        assert!(refuse(&Evidence::Rates, "q", &broken).is_ok());
    }

    /// The thresholds are the chapter's claims registry's, so a reveal and the check agree.
    #[test]
    fn thresholds_match_the_claims_registry() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("checks/ch5.8.json");
        let claims: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        let threshold = |id: &str, key: &str| {
            claims["claims"].as_array().unwrap().iter().find(|c| c["id"] == id).unwrap()["threshold"][key]
                .as_f64()
                .unwrap()
        };
        assert_eq!(threshold("direction", "margin_min"), FAR_ABOVE);
        assert_eq!(threshold("obs-swap-collapses", "min_drop"), COLLAPSE);
    }
}
