//! ex1 and ex2: predict, then run. The question is shown until the learner commits to a
//! letter; then the loop runs (or a cached run of the same config is reused), and the reveal
//! decides from the measured numbers which option they support before comparing it with the
//! prediction. A broken loop therefore gets an honest reveal, not the chapter's letter.

use std::io::Write;

use anyhow::{Result, bail};

use super::runs::{CachedRun, cached_or_run};
use super::spec::{self, Catalog, Exercise};
use super::state::{self, Prediction, State};
use super::{Context, LazyModel, ModelSpec, Outcome, header, wrapped};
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

pub struct PredictRequest {
    /// The learner's letter as typed, if any.
    pub prediction: Option<String>,
    /// Show the hint with the question.
    pub hint: bool,
    pub config: RunConfig,
    pub model: ModelSpec,
}

/// A, B or C (any case); anything else is a usage error.
pub fn parse_letter(text: &str) -> Result<char> {
    match text.trim().to_ascii_uppercase().as_str() {
        "A" => Ok('A'),
        "B" => Ok('B'),
        "C" => Ok('C'),
        _ => bail!("--predict takes A, B or C, got {text:?}"),
    }
}

/// Which option the measurements support, and why, in words.
#[derive(Clone, Debug, PartialEq)]
pub struct Supported {
    pub letter: Option<char>,
    pub reason: String,
}

/// ex1: how do clone, no-op and random order?
pub fn ex1_supported(r: &Rates) -> Supported {
    let best_baseline = r.noop.max(r.random);
    let spread = r.clone.max(best_baseline) - r.clone.min(r.noop).min(r.random);
    let margin = r.clone - best_baseline;
    if margin >= FAR_ABOVE {
        Supported {
            letter: Some('B'),
            reason: format!(
                "the clone beats the better baseline by {margin:.3} (far above means by at least {FAR_ABOVE})"
            ),
        }
    } else if spread <= ABOUT_EQUAL {
        Supported {
            letter: Some('A'),
            reason: format!(
                "the three rates lie within {spread:.3} of each other (about equal: within {ABOUT_EQUAL})"
            ),
        }
    } else if r.noop - r.clone > ABOUT_EQUAL {
        Supported {
            letter: Some('C'),
            reason: format!(
                "the no-op beats the clone by {:.3} (above means by more than {ABOUT_EQUAL})",
                r.noop - r.clone
            ),
        }
    } else {
        Supported {
            letter: None,
            reason: format!(
                "the rates spread over {spread:.3}, more than about equal (within {ABOUT_EQUAL}), yet the clone beats the better baseline by only {margin:.3} (far above needs {FAR_ABOVE}) and the no-op is not above it by more than {ABOUT_EQUAL}"
            ),
        }
    }
}

/// What ex2 compares: the clean run against the run with `--break obs_swap` from the start.
#[derive(Clone, Debug, PartialEq)]
pub struct Ex2Evidence {
    pub clean_rate: f64,
    pub broken_rate: f64,
    pub clean_loss: f64,
    pub broken_loss: f64,
    pub clean_bits: String,
    pub broken_bits: String,
}

/// ex2: what happens to the clone's success and to the final training loss?
pub fn ex2_supported(e: &Ex2Evidence) -> Supported {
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
    let letter = match (collapses, success_same, loss_same) {
        (true, _, false) => Some('A'),
        (_, true, true) => Some('B'),
        (true, _, true) => Some('C'),
        _ => None,
    };
    Supported { letter, reason: format!("{success}, and {loss}") }
}

pub fn ex1(ctx: &Context, req: &PredictRequest, out: &mut dyn Write) -> Result<Outcome> {
    run_exercise(ctx, "ex1", req, out)
}

pub fn ex2(ctx: &Context, req: &PredictRequest, out: &mut dyn Write) -> Result<Outcome> {
    if req.config.break_.is_some() {
        bail!("ex2 runs the clean loop and the --break obs_swap loop itself; drop --break");
    }
    run_exercise(ctx, "ex2", req, out)
}

fn run_exercise(ctx: &Context, id: &str, req: &PredictRequest, out: &mut dyn Write) -> Result<Outcome> {
    // Usage errors first, before a single line is printed.
    let letter = req.prediction.as_deref().map(parse_letter).transpose()?;
    req.config.validate()?;
    let catalog = Catalog::load(&ctx.exercises)?;
    let ex = catalog.get(id)?;
    header(out, ex)?;
    ask(out, ex)?;
    let earlier = State::load(&ctx.state_file()).exercises.get(id).map(|s| s.predictions.clone());
    let earlier = earlier.unwrap_or_default();

    let Some(letter) = letter else {
        if req.hint {
            writeln!(out, "Hint:")?;
            wrapped(out, "  ", &ex.hint)?;
            writeln!(out)?;
        }
        if let Some(first) = earlier.first() {
            writeln!(out, "You committed to {} earlier. To see the evidence again:", first.letter)?;
            writeln!(out, "  course-check {id} --predict {}", first.letter)?;
        } else {
            writeln!(out, "Nothing is revealed until you commit to a prediction. Pick one and run:")?;
            writeln!(out, "  course-check {id} --predict <A|B|C>")?;
            if !req.hint {
                writeln!(out, "Stuck? course-check {id} --hint")?;
            }
        }
        return Ok(if req.hint { Outcome::Pass } else { Outcome::NotYet });
    };

    let answer = spec::load_answer(&ctx.solutions, id)?;
    state::update(&ctx.state_file(), id, |s| {
        s.predictions.push(Prediction { letter, at: super::unix_time() });
    })?;
    writeln!(
        out,
        "Your prediction: {letter}) {} (recorded in {})",
        ex.option_text(letter),
        ctx.show(&ctx.state_file())
    )?;
    if let Some(first) = earlier.first()
        && first.letter != letter
    {
        writeln!(out, "(your first prediction was {}; the state file keeps both)", first.letter)?;
    }
    writeln!(out)?;

    let mut model = LazyModel::new(&req.model);
    let supported = match id {
        "ex1" => {
            let run = cached_or_run(ctx, &req.config, &mut model, out, "ex1 step 1/2")?;
            writeln!(out, "ex1 step 2/2: reading the evidence... ok")?;
            writeln!(out)?;
            print_ex1_evidence(ctx, &run, out)?;
            ex1_supported(&run.metrics.rates)
        }
        "ex2" => {
            let clean_cfg = RunConfig { break_: None, ..req.config.clone() };
            let broken_cfg = RunConfig { break_: Some(Break::ObsSwap), ..req.config.clone() };
            let clean = cached_or_run(ctx, &clean_cfg, &mut model, out, "ex2 step 1/3 (clean)")?;
            let broken = cached_or_run(ctx, &broken_cfg, &mut model, out, "ex2 step 2/3 (obs_swap)")?;
            writeln!(out, "ex2 step 3/3: reading the evidence... ok")?;
            writeln!(out)?;
            let e = print_ex2_evidence(ctx, &clean, &broken, out)?;
            ex2_supported(&e)
        }
        _ => bail!("{id} is not a predict-then-run exercise"),
    };
    writeln!(out)?;
    let outcome = reveal(out, ex, &answer, letter, &supported)?;
    let result = match (supported.letter, outcome) {
        (None, _) => "unclear",
        (_, Outcome::Pass) => "right",
        (_, Outcome::NotYet) => "wrong",
    };
    state::update(&ctx.state_file(), id, |s| {
        s.attempts += 1;
        s.last_result = Some(result.to_string());
        s.passed |= outcome == Outcome::Pass;
    })?;
    Ok(outcome)
}

fn ask(out: &mut dyn Write, ex: &Exercise) -> Result<()> {
    writeln!(out, "Question:")?;
    wrapped(out, "  ", ex.question.as_deref().unwrap_or_default())?;
    for c in &ex.options {
        writeln!(out, "    {}) {}", c.letter, c.text)?;
    }
    writeln!(out)?;
    Ok(())
}

fn print_ex1_evidence(ctx: &Context, run: &CachedRun, out: &mut dyn Write) -> Result<()> {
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

fn print_ex2_evidence(
    ctx: &Context,
    clean: &CachedRun,
    broken: &CachedRun,
    out: &mut dyn Write,
) -> Result<Ex2Evidence> {
    let (c, b) = (&clean.metrics, &broken.metrics);
    let n = c.eval_episodes;
    let e = Ex2Evidence {
        clean_rate: c.rates.clone,
        broken_rate: b.rates.clone,
        clean_loss: c.final_loss,
        broken_loss: b.final_loss,
        clean_bits: c.final_loss_bits.clone(),
        broken_bits: b.final_loss_bits.clone(),
    };
    writeln!(out, "Evidence, from two full runs (record, train, deploy, evaluate):")?;
    writeln!(out, "  clean run:        {}", ctx.show(&clean.metrics_file()))?;
    writeln!(out, "  --break obs_swap: {}", ctx.show(&broken.metrics_file()))?;
    writeln!(out, "  metrics.json key       clean                  --break obs_swap")?;
    let rate = |r: f64| format!("{r:.3} ({} of {n})", successes(r, n));
    writeln!(out, "  clone_success_rate     {:<22} {}", rate(e.clean_rate), rate(e.broken_rate))?;
    writeln!(out, "  final_train_loss       {:<22} {:.6e}", format!("{:.6e}", e.clean_loss), e.broken_loss)?;
    let same = if e.clean_bits == e.broken_bits { "  (identical to the bit)" } else { "  (different bits)" };
    writeln!(out, "  final_train_loss_bits  {:<22} {}{same}", e.clean_bits, e.broken_bits)?;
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
    Ok(e)
}

fn reveal(
    out: &mut dyn Write,
    ex: &Exercise,
    answer: &spec::Answer,
    letter: char,
    supported: &Supported,
) -> Result<Outcome> {
    let outcome = match supported.letter {
        Some(s) => {
            writeln!(out, "The measurements support {s}) {}:", ex.option_text(s))?;
            wrapped(out, "  ", &format!("{}.", supported.reason))?;
            writeln!(out)?;
            if s == letter {
                writeln!(out, "Right: you predicted {letter}, and the run shows {s}.")?;
                Outcome::Pass
            } else {
                writeln!(out, "Not this time: you predicted {letter}, the run shows {s}.")?;
                Outcome::NotYet
            }
        }
        None => {
            writeln!(out, "The measurements support none of A, B, C cleanly:")?;
            wrapped(out, "  ", &format!("{}.", supported.reason))?;
            writeln!(out)?;
            writeln!(out, "Your prediction {letter} cannot be confirmed by this run.")?;
            Outcome::NotYet
        }
    };
    if supported.letter == Some(answer.answer) {
        writeln!(out, "Why:")?;
        wrapped(out, "  ", &answer.why)?;
        if letter != answer.answer
            && let Some(missed) = answer.wrong.get(&letter)
        {
            writeln!(out, "What {letter} missed:")?;
            wrapped(out, "  ", missed)?;
        }
    } else {
        wrapped(
            out,
            "",
            &format!(
                "Be careful with this result: the chapter's answer is {}) {}, and this run does not show it. \
                 A loop that measures like this is broken somewhere, or its settings are too small to train a \
                 clone (for instance far too few epochs). Run `course-check run` with the same flags and look \
                 at each stage.",
                answer.answer,
                ex.option_text(answer.answer)
            ),
        )?;
    }
    Ok(outcome)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rates(clone: f64, noop: f64, random: f64) -> Rates {
        Rates { clone, noop, random, expert: 1.0, obs_swap_clone: 0.0 }
    }

    #[test]
    fn letters_parse_in_any_case_and_nothing_else_does() {
        assert_eq!(parse_letter("b").unwrap(), 'B');
        assert_eq!(parse_letter(" C ").unwrap(), 'C');
        for bad in ["D", "", "AB", "1"] {
            let e = parse_letter(bad).unwrap_err().to_string();
            assert!(e.contains("A, B or C") && !e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn ex1_decides_from_the_rates() {
        assert_eq!(ex1_supported(&rates(1.0, 0.033, 0.0)).letter, Some('B'));
        // A broken loop: the clone learned nothing.
        assert_eq!(ex1_supported(&rates(0.0, 0.033, 0.0)).letter, Some('A'));
        assert_eq!(ex1_supported(&rates(0.1, 0.5, 0.0)).letter, Some('C'));
        // In between: neither about equal nor far above.
        let s = ex1_supported(&rates(0.6, 0.3, 0.0));
        assert_eq!(s.letter, None);
        assert!(s.reason.contains("only 0.300"), "{}", s.reason);
    }

    fn ex2(clean: f64, broken: f64, same_bits: bool) -> Ex2Evidence {
        Ex2Evidence {
            clean_rate: clean,
            broken_rate: broken,
            clean_loss: 2.83e-6,
            broken_loss: if same_bits { 2.83e-6 } else { 3.1e-6 },
            clean_bits: crate::report::loss_bits(2.83e-6),
            broken_bits: crate::report::loss_bits(if same_bits { 2.83e-6 } else { 3.1e-6 }),
        }
    }

    #[test]
    fn ex2_decides_from_the_two_runs() {
        assert_eq!(ex2_supported(&ex2(1.0, 0.33, true)).letter, Some('C'));
        assert_eq!(ex2_supported(&ex2(1.0, 0.33, false)).letter, Some('A'));
        assert_eq!(ex2_supported(&ex2(1.0, 1.0, true)).letter, Some('B'));
        // A loss that moved while success held, or a half drop: no option fits.
        assert_eq!(ex2_supported(&ex2(1.0, 0.97, false)).letter, None);
        assert_eq!(ex2_supported(&ex2(1.0, 0.75, true)).letter, None);
        assert!(ex2_supported(&ex2(1.0, 0.33, true)).reason.contains("identical to the bit"));
    }

    /// The thresholds are the chapter's claims registry's, so a reveal and `ch5.8` agree.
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
