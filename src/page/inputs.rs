//! The page's inputs read with the writers' own serde types (`verify::Report`,
//! `report::Rollouts`), then checked for what the figures rely on. Every error is one line
//! naming the file: serde's line and column for a malformed file, the JSON path otherwise.

use anyhow::{Result, anyhow};
use serde::de::DeserializeOwned;

use crate::report::Rollouts;
use crate::verify::Report;

/// `text` as a `T`; `origin` names the file in the error (`out/<id>/report.json:12:7: ...`).
pub fn parse_json<T: DeserializeOwned>(text: &str, origin: &str) -> Result<T> {
    serde_json::from_str(text).map_err(|e| {
        // serde_json's Display ends with " at line L column C"; say it the compiler's way.
        let msg = e.to_string();
        let suffix = format!(" at line {} column {}", e.line(), e.column());
        let msg = msg.strip_suffix(&suffix).unwrap_or(&msg);
        anyhow!("{origin}:{}:{}: {msg}", e.line(), e.column())
    })
}

fn rate_ok(r: f64) -> bool {
    (0.0..=1.0).contains(&r)
}

/// What the page needs beyond the report's shape: seeds to show and rates that are rates.
pub fn check_report(rep: &Report, origin: &str) -> Result<()> {
    if rep.per_seed.is_empty() {
        return Err(anyhow!("{origin}: per_seed: has no seeds"));
    }
    if rep.seeds.is_empty() {
        return Err(anyhow!("{origin}: seeds: is empty"));
    }
    for (i, s) in rep.per_seed.iter().enumerate() {
        let c = &s.clean;
        for (key, r) in [
            ("clean.clone", c.clone),
            ("clean.noop", c.noop),
            ("clean.random", c.random),
            ("clean.expert", c.expert),
            ("obs_swap.clone", s.obs_swap.clone),
        ] {
            if !rate_ok(r) {
                return Err(anyhow!(
                    "{origin}: per_seed[{i}].{key}: expected a success rate in [0, 1], found {r}"
                ));
            }
        }
    }
    Ok(())
}

/// Paths the replay can draw: at least two frames, a distance per frame, the two rollouts
/// the same length, a positive tolerance.
pub fn check_rollouts(ro: &Rollouts, origin: &str) -> Result<()> {
    for (key, r) in [("clone", &ro.clone), ("obs_swap", &ro.obs_swap)] {
        if r.tip.len() < 2 {
            return Err(anyhow!("{origin}: {key}.tip: needs at least two frames"));
        }
        if r.distance.len() != r.tip.len() {
            return Err(anyhow!(
                "{origin}: {key}.distance: has {} entries but tip has {}",
                r.distance.len(),
                r.tip.len()
            ));
        }
    }
    if ro.obs_swap.tip.len() != ro.clone.tip.len() {
        return Err(anyhow!(
            "{origin}: obs_swap.tip: has {} frames but clone.tip has {}",
            ro.obs_swap.tip.len(),
            ro.clone.tip.len()
        ));
    }
    if ro.success_tol <= 0.0 {
        return Err(anyhow!("{origin}: success_tol: must be positive"));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(serde::Deserialize, Debug)]
    #[allow(dead_code)]
    struct T {
        a: u32,
        b: Vec<f64>,
    }

    #[test]
    fn serde_errors_are_one_line_with_file_line_and_column() {
        let e = parse_json::<T>("{\n  \"a\": 1\n}", "x/report.json").unwrap_err().to_string();
        assert_eq!(e, "x/report.json:3:1: missing field `b`");
        let e = parse_json::<T>("{\n  \"a\": \"one\",\n  \"b\": []\n}", "r.json").unwrap_err().to_string();
        assert!(e.starts_with("r.json:2:12: invalid type: string \"one\", expected u32"), "{e}");
        let e = parse_json::<T>("{\"a\": 1, \"b\": [1,", "r.json").unwrap_err().to_string();
        assert!(e.starts_with("r.json:1:") && !e.contains('\n') && !e.contains(" at line "), "{e}");
    }
}
