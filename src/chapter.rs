//! Chapter 5.8's files and the glue the CLI needs: where things live, the claims table, the
//! region check and the page render.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use crate::claims::Verdict;
use crate::config::RunConfig;
use crate::regions;
use crate::verify::Report;
use crate::wallclock;

pub fn chapter_dir(root: &Path) -> PathBuf {
    root.join("chapters/ch5.8_real_loop")
}

pub fn registry_path(root: &Path) -> PathBuf {
    root.join("checks/ch5.8.json")
}

pub fn wallclock_path(root: &Path) -> PathBuf {
    chapter_dir(root).join("wallclock.csv")
}

/// The claims table printed after a check: claim, per-seed figures, verdict.
pub fn table(report: &Report) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "\n{:<26} {:<15} figures", "claim", "verdict");
    for c in &report.claims {
        let verdict = match c.verdict {
            Verdict::Held => "held",
            Verdict::Failed => "FAILED",
            Verdict::NotReproduced => "not reproduced",
        };
        let mut first = true;
        for f in &c.figures {
            let (id, v) = if first { (c.id.as_str(), verdict) } else { ("", "") };
            let _ = writeln!(out, "{id:<26} {v:<15} seed {}: {}", f.seed, f.text);
            first = false;
        }
        if c.figures.is_empty() {
            let _ = writeln!(out, "{:<26} {verdict:<15} (not measured)", c.id);
        }
        if let Some(p) = &c.pooled {
            let _ = writeln!(out, "{:<26} {:<15} {}", "", "", p.text);
        }
    }
    let _ = writeln!(
        out,
        "\n{} in {:.1} s with {} jobs",
        if report.passed { "all gating claims held" } else { "CHECK FAILED" },
        report.seconds.get("wall").copied().unwrap_or(0.0),
        report.jobs
    );
    out
}

/// One line per failed gating claim, naming claim, seed, figure and threshold.
pub fn failures(report: &Report) -> Vec<String> {
    report
        .claims
        .iter()
        .filter(|c| c.gate && c.verdict != Verdict::Held)
        .map(|c| format!("error: claim '{}' failed: {} (threshold: {})", c.id, c.detail, c.threshold))
        .collect()
}

/// The wall-clock row: one default run's seconds, timed alone after the parallel part.
pub fn wallclock_row(root: &Path, report: &Report) -> Result<wallclock::Row> {
    if report.config != RunConfig::default() {
        bail!("--record-wallclock records the chapter's default settings only; drop the config flags");
    }
    let wall_seconds =
        report.seconds.get("one_run_alone").copied().context("the report has no run timed alone")?;
    Ok(wallclock::Row {
        tier: report.tier.clone(),
        wall_seconds,
        date: wallclock::today(),
        commit: wallclock::commit(root),
        cpu: wallclock::cpu_model(),
        cores: wallclock::cores(),
    })
}

pub struct RegionOutcome {
    pub ok: bool,
    pub lines: Vec<String>,
    pub problems: Vec<String>,
}

/// `course-check regions [--write]`.
pub fn check_regions(root: &Path, write: bool) -> Result<RegionOutcome> {
    let found = regions::scan(&root.join("src"), root)?;
    let chapter_md = root.join(regions::CHAPTER_PATH);
    let md = std::fs::read_to_string(&chapter_md)
        .with_context(|| format!("cannot read {}", chapter_md.display()))?;
    let refs = regions::page_refs(&md);
    let lock_path = root.join(regions::LOCK_PATH);
    if write {
        // Writing a lock cannot fix a page that includes a region no source defines.
        let missing: Vec<String> = refs
            .iter()
            .filter(|r| !found.iter().any(|f| &f.name == *r))
            .map(|r| {
                format!(
                    "region '{r}' is referenced by {} but no source file defines it",
                    regions::CHAPTER_PATH
                )
            })
            .collect();
        if !missing.is_empty() {
            return Ok(RegionOutcome { ok: false, lines: Vec::new(), problems: missing });
        }
        regions::write_lock(&lock_path, &found)?;
        return Ok(RegionOutcome {
            ok: true,
            lines: vec![format!("wrote {} ({} regions)", regions::LOCK_PATH, found.len())],
            problems: Vec::new(),
        });
    }
    let lock = regions::read_lock(&lock_path)?;
    match regions::check(&found, &lock, &refs) {
        Ok(()) => Ok(RegionOutcome {
            ok: true,
            lines: vec![format!("{} regions match {}", found.len(), regions::LOCK_PATH)],
            problems: Vec::new(),
        }),
        Err(problems) => Ok(RegionOutcome {
            ok: false,
            lines: Vec::new(),
            problems: problems.iter().map(|p| p.to_string()).collect(),
        }),
    }
}

/// The first seed's clean run and its `--break obs_swap` run (absent in a report made by
/// hand), from their metrics.json in the report folder.
fn first_seed_runs(report_dir: &Path, seed: u64, hint: &str) -> Result<crate::figures::Runs> {
    let load = |dir: &str| -> Result<Option<crate::figures::RunFigures>> {
        let path = report_dir.join(dir).join("metrics.json");
        if !path.is_file() {
            return Ok(None);
        }
        let text =
            std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
        crate::figures::RunFigures::parse(&v, &path.display().to_string()).map(Some)
    };
    let clean = load(&format!("seed-{seed}"))?
        .with_context(|| format!("{} has no seed-{seed}/metrics.json{hint}", report_dir.display()))?;
    Ok(crate::figures::Runs { seed: seed as i64, clean, broken: load(&format!("seed-{seed}-obs_swap"))? })
}

/// `course-check page ch5.8`: the page from the chapter source, the sources' regions, the
/// latest report and wallclock.csv.
pub fn render_page(root: &Path, name: &str, out: &Path, report_dir: &Path) -> Result<PathBuf> {
    if name != "ch5.8" {
        bail!("unknown chapter '{name}'; the only chapter is ch5.8");
    }
    let read = |p: &Path, hint: &str| -> Result<String> {
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}{hint}", p.display()))
    };
    let run_first = "; run `course-check ch5.8` first";
    let report_text = read(&report_dir.join("report.json"), run_first)?;
    let report: serde_json::Value = serde_json::from_str(&report_text)
        .with_context(|| format!("{} is not JSON", report_dir.join("report.json").display()))?;
    let first = report["seeds"][0].as_u64().context("report.json has no seeds")?;
    let rollouts_path = report_dir.join(format!("seed-{first}/rollouts.json"));
    let rollouts: serde_json::Value = serde_json::from_str(&read(&rollouts_path, run_first)?)
        .with_context(|| format!("{} is not JSON", rollouts_path.display()))?;
    let wallclock_csv =
        std::fs::read_to_string(wallclock_path(root)).unwrap_or_else(|_| format!("{}\n", wallclock::HEADER));
    let chapter_md = read(&root.join(regions::CHAPTER_PATH), "")?;
    let found = regions::scan(&root.join("src"), root)?;
    let runs = first_seed_runs(report_dir, first, run_first)?;
    let html = crate::page::render(&crate::page::PageInput {
        chapter_md: &chapter_md,
        chapter_path: regions::CHAPTER_PATH,
        regions: &found,
        report: &report,
        rollouts: &rollouts,
        wallclock_csv: &wallclock_csv,
        runs: Some(&runs),
    })?;
    let path = out.join("ch5.8.html");
    crate::files::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}
