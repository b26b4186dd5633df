//! The chapter page: one self-contained HTML file rendered from the chapter's markdown, the
//! code regions it includes, and the measured run (`report.json`, `rollouts.json`,
//! `wallclock.csv`).
//!
//! The markdown never holds code or measured numbers. It holds directives, each alone in its
//! own paragraph ([`directives`]), which the page expands:
//!
//! - `{{#region NAME}}`: a code panel with the region's exact bytes, file:lines, fingerprint;
//! - `{{#claim ID}}`: a claim from the report with its statement, figures and verdict;
//! - `{{#figure replay|rates|loop|losses|distances}}`;
//! - `{{#wallclock}}` and `{{#colophon}}`.
//!
//! Everything is inline (CSS, JS, SVG, from the files in `theme/`): the page works from a
//! file:// URL with no network, and reads fully with JavaScript off (a static poster stands
//! in for the interactive replay). Nothing here knows a chapter by name: ids, stages, tiers
//! and the frame rate come from its `chapter.toml`.

mod directives;
mod figures;
mod highlight;
mod html;
pub mod inputs;
pub mod lessons;
mod render;

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

pub use directives::{Directive, FigureKind, Located, directives, region_refs};
pub use html::esc;

use crate::chapter::Chapter;
use crate::regions::Region;
use crate::report::Rollouts;
use crate::verify::Report;
use crate::wallclock;
use directives::scan;
use lessons::{RunFigures, Runs};

/// Everything the page is rendered from, already read and parsed ([`build`] does that).
pub struct PageInput<'a> {
    /// Id, title, loop stages, tiers, frame rate; and where chapter.md is, for messages.
    pub chapter: &'a Chapter,
    pub chapter_md: &'a str,
    pub regions: &'a [Region],
    pub report: &'a Report,
    /// Held-out episode 0 of the report's first seed: the clone and the obs_swap clone.
    pub rollouts: &'a Rollouts,
    pub wallclock: &'a [wallclock::Row],
    /// The first seed's clean and `--break obs_swap` runs, for the loss and distance figures.
    pub runs: Option<&'a Runs>,
}

/// Renders the chapter to one self-contained HTML document. Fails, naming the chapter line,
/// on any directive it cannot honour (all such problems at once, in line order), and on
/// wall-clock rows `wallclock::parse` would refuse (a tier not the chapter's, a tier twice).
pub fn render(input: &PageInput) -> Result<String> {
    let (report, md, ch) = (input.report, input.chapter_md, input.chapter);
    let path = ch.show(&ch.md_path());
    let claim = |id: &str| report.claims.iter().find(|c| c.id == id);

    let scanned = scan(md);
    // Repeats, misplaced and malformed directives: the scanner's own list, shared with
    // `region_refs` so the region lock check refuses the same chapter.md.
    let mut errors: Vec<(usize, String)> = scanned.errors;
    let by_name: BTreeMap<&str, &Region> = input.regions.iter().map(|r| (r.name.as_str(), r)).collect();
    let mut shown: Vec<&Region> = Vec::new();
    for (_, loc) in &scanned.found {
        match &loc.directive {
            Directive::Region(name) => match by_name.get(name.as_str()) {
                Some(r) => shown.push(r),
                None => errors.push((
                    loc.line,
                    format!(
                        "unknown region '{name}': no source file defines it (regions found: {})",
                        if by_name.is_empty() {
                            "none".to_string()
                        } else {
                            by_name.keys().copied().collect::<Vec<_>>().join(", ")
                        }
                    ),
                )),
            },
            Directive::Figure(FigureKind::Losses | FigureKind::Distances) if input.runs.is_none() => {
                errors.push((
                    loc.line,
                    format!(
                        "{} needs the first seed's metrics.json (seed-N/ in the report folder); run `course-check check {}` first",
                        loc.directive.key(),
                        ch.id
                    ),
                ))
            }
            Directive::Claim(id) if claim(id).is_none() => errors.push((
                loc.line,
                format!(
                    "unknown claim '{id}': report.json has no such claim (claims: {})",
                    report.claims.iter().map(|c| c.id.as_str()).collect::<Vec<_>>().join(", ")
                ),
            )),
            _ => {}
        }
    }
    if !errors.is_empty() {
        let lines = directives::error_lines(&errors, &path);
        bail!("{}", lines.join("\n"));
    }
    // The loop figure says each stage links to its code: a stage naming a region the page
    // does not show (a typo in chapter.toml) lost its link silently.
    let has_loop = scanned.found.iter().any(|(_, l)| l.directive == Directive::Figure(FigureKind::Loop));
    if let Some(st) = ch.stages.iter().find(|s| has_loop && !shown.iter().any(|r| r.name == s.region)) {
        let why = if by_name.contains_key(st.region.as_str()) {
            format!("which {path} does not show; add {{{{#region {}}}}} there", st.region)
        } else {
            "which no source file defines".to_string()
        };
        bail!(
            "{}: loop stage '{}' links to region '{}', {why}",
            ch.show(&ch.dir.join(crate::chapter::FILE)),
            st.name,
            st.region
        );
    }
    wallclock::check_rows(input.wallclock, &ch.tier_ids(), &ch.show(&ch.wallclock_path()))?;

    let shown_names: BTreeSet<String> = shown.iter().map(|r| r.name.clone()).collect();
    let mut expansions: BTreeMap<usize, String> = BTreeMap::new();
    for (start, loc) in &scanned.found {
        let runs = || input.runs.expect("checked above");
        let html = match &loc.directive {
            Directive::Region(name) => render::code_panel(by_name[name.as_str()]),
            Directive::Claim(id) => render::claim_card(claim(id).expect("checked above")),
            Directive::Figure(FigureKind::Replay) => figures::replay_figure(input.rollouts, report, ch.fps),
            Directive::Figure(FigureKind::Rates) => figures::rates_figure(report),
            Directive::Figure(FigureKind::Loop) => figures::loop_figure(&ch.stages, &shown_names),
            Directive::Figure(FigureKind::Losses) => lessons::losses_figure(runs()),
            Directive::Figure(FigureKind::Distances) => lessons::distances_figure(runs()),
            Directive::Wallclock => render::wallclock_table(input.wallclock, &ch.tiers, report),
            Directive::Colophon => render::colophon(input, &shown, input.wallclock.len()),
        };
        expansions.insert(*start, html);
    }

    let mut ids = render::Ids {
        used: [
            "main",
            "toc",
            "poster",
            "rates",
            "replay",
            "loop",
            "losses",
            "distances",
            "wallclock",
            "run-status",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain(input.regions.iter().map(|r| format!("region-{}", r.name)))
        .chain(report.claims.iter().map(|c| format!("claim-{}", c.id)))
        .collect(),
    };
    let (body, toc, title) = render::markdown(md, &expansions, &render::status_strip(report), &mut ids);
    Ok(render::document(&title.unwrap_or_else(|| ch.title.clone()), &toc, &body))
}

/// [`build`], once the report is shown to be the chapter's own check, made by this build: the
/// page states the chapter's claims over its seeds at its settings, so a report of any other
/// experiment, or of other code, is refused rather than rendered as "Checks passed".
pub fn build_checked(chapter: &Chapter, out_dir: &Path, report_dir: &Path) -> Result<PathBuf> {
    let report = read_report(chapter, report_dir)?;
    let not_it = || format!("{} cannot be the page's report", chapter.show(&report_dir.join("report.json")));
    is_the_chapters_check(chapter, &report).with_context(not_it)?;
    // Its figures and verdicts are the ones its run folders and the chapter's registry give.
    let registry = chapter.registry_path();
    crate::verify::recheck(&report, report_dir, &registry, &chapter.show(&registry)).with_context(not_it)?;
    // And the replay is its first seed's run.
    let seed_dir = report_dir.join(format!("seed-{}", report.seeds[0]));
    let (ro_path, m_path) = (seed_dir.join("rollouts.json"), seed_dir.join("metrics.json"));
    let read =
        |p: &Path| crate::files::read_text(p).with_context(|| format!("cannot read {}", chapter.show(p)));
    let rollouts: Rollouts = inputs::parse_json(&read(&ro_path)?, &chapter.show(&ro_path))?;
    let metrics: crate::report::Metrics = inputs::parse_json(&read(&m_path)?, &chapter.show(&m_path))?;
    rollouts_follow_metrics(&rollouts, &metrics, &chapter.show(&ro_path), &chapter.show(&m_path))?;
    build_from(chapter, out_dir, report_dir, report)
}

/// report.json, read with the writer's type (its ranges are checked by [`build_from`]).
fn read_report(chapter: &Chapter, report_dir: &Path) -> Result<Report> {
    if report_dir.is_file() {
        bail!(
            "{} is a file, not a report folder; give the folder that holds report.json",
            chapter.show(report_dir)
        );
    }
    if !report_dir.join("report.json").exists() && report_dir.join("shard.json").is_file() {
        bail!(
            "{} is a shard's folder (shard.json): join every shard with `course-check merge DIR...`, then render the merged report",
            chapter.show(report_dir)
        );
    }
    let path = report_dir.join("report.json");
    let shown = chapter.show(&path);
    let text = crate::files::read_text(&path)
        .with_context(|| format!("cannot read {shown}; run `course-check check {}` first", chapter.id))?;
    inputs::parse_json(&text, &shown)
}

/// The report is of this chapter's check: its seeds, its settings, this build's sources, and
/// a verdict that follows from its claims.
pub fn is_the_chapters_check(chapter: &Chapter, report: &Report) -> Result<()> {
    let again = format!("run `course-check check {}` (no flags) and render again", chapter.id);
    if report.chapter != chapter.id {
        bail!("it is chapter {}'s, not {}'s", report.chapter, chapter.id);
    }
    if report.source_sha256 != crate::source::sha256() {
        bail!("it was measured by a course-check built from other sources than this one; {again}");
    }
    if report.seeds != chapter.seeds {
        bail!("it covers seeds {:?}, not the chapter's {:?}; {again}", report.seeds, chapter.seeds);
    }
    if report.menagerie_ref != chapter.model.menagerie_ref {
        bail!(
            "it fetched the model at menagerie ref {:?}, not the chapter's {:?}; {again}",
            report.menagerie_ref,
            chapter.model.menagerie_ref
        );
    }
    if !chapter.tier_ids().contains(&report.tier.as_str()) {
        bail!(
            "it was measured on tier '{}', which is not one of the chapter's ({})",
            report.tier,
            chapter.tier_ids().join(", ")
        );
    }
    let differ = crate::config::differences(&report.config, &chapter.check_settings(&report.tier));
    if !differ.is_empty() {
        bail!("it was checked with settings other than the chapter's ({}); {again}", differ.join(", "));
    }
    let held = crate::claims::gates_held(&report.claims);
    if report.passed != held {
        bail!(
            "it says passed: {} while its gating claims say {}",
            report.passed,
            if held { "held" } else { "failed" }
        );
    }
    Ok(())
}

/// `course-check page <id>`: reads the report folder with the writers' serde types
/// (report.json, the first seed's
/// `seed-N/rollouts.json` and `metrics.json`, and a broken named run's metrics.json when there),
/// the chapter's wallclock.csv and chapter.md and the regions of its sources; writes
/// `<out_dir>/<id>.html` whole or not at all, and returns its path.
pub fn build(chapter: &Chapter, out_dir: &Path, report_dir: &Path) -> Result<PathBuf> {
    build_from(chapter, out_dir, report_dir, read_report(chapter, report_dir)?)
}

/// [`build`] from a report already read.
fn build_from(chapter: &Chapter, out_dir: &Path, report_dir: &Path, report: Report) -> Result<PathBuf> {
    let show = |p: &Path| chapter.show(p);
    let run_first = format!("; run `course-check check {}` first", chapter.id);
    let read = |p: &Path, hint: &str| -> Result<String> {
        crate::files::read_text(p).with_context(|| format!("cannot read {}{hint}", show(p)))
    };
    inputs::check_report(&report, &show(&report_dir.join("report.json")))?;
    let first = report.seeds[0];
    let rollouts_path = report_dir.join(format!("seed-{first}")).join("rollouts.json");
    let rollouts: Rollouts = inputs::parse_json(&read(&rollouts_path, &run_first)?, &show(&rollouts_path))?;
    inputs::check_rollouts(&rollouts, &show(&rollouts_path))?;
    let run_names: Vec<String> = report
        .per_seed
        .iter()
        .find(|s| s.seed == first)
        .map(|s| s.runs.keys().cloned().collect())
        .unwrap_or_default();
    let runs = first_seed_runs(chapter, report_dir, first, &run_names, &run_first)?;
    // No wallclock.csv yet: every tier reads "not yet measured".
    let wall_path = chapter.wallclock_path();
    let wall = wallclock::read(&wall_path, &show(&wall_path), &chapter.tier_ids())?;
    let chapter_md = read(&chapter.md_path(), "")?;
    let regions = crate::regions::scan_many(&chapter.root, &chapter.sources)?;
    let html = render(&PageInput {
        chapter,
        chapter_md: &chapter_md,
        regions: &regions,
        report: &report,
        rollouts: &rollouts,
        wallclock: &wall,
        runs: Some(&runs),
    })?;
    let path = out_dir.join(chapter.page_file());
    // `page --out ~/Documents` would replace anyone's page of that name: only one of ours is.
    if path.exists() && !is_our_page(&path) {
        bail!(
            "{} exists and is not a page course-check wrote; refusing to overwrite it (give another --out)",
            path.display()
        );
    }
    crate::files::write_atomic(&path, html.as_bytes())?;
    Ok(path)
}

/// Whether `path` is a page `page` wrote: its head names course-check as its generator.
fn is_our_page(path: &Path) -> bool {
    crate::files::head_holds(path, 4096, b"<meta name=\"generator\" content=\"course-check page\">")
}

/// How far from the arm's base a replay's points may be: the SO-101 reaches about 0.4 m.
const SCENE_METRES: f64 = 2.0;

/// The replay's rollouts are the run's own: held-out episode 0 of the clean clone and the
/// obs_swap clone, ending at the final distances its metrics.json counted, judged by its
/// tolerance. A rollouts.json edited (or copied from another run) would replay something the
/// run never did.
fn rollouts_follow_metrics(
    ro: &Rollouts,
    m: &crate::report::Metrics,
    origin: &str,
    metrics_origin: &str,
) -> Result<()> {
    let not = |what: String| anyhow::anyhow!("{origin}: {what}, not what {metrics_origin} measured");
    if ro.episode != 0 || ro.env_seed != crate::config::EVAL_SEED_BASE || ro.success_tol != m.success_tol {
        return Err(not(format!(
            "episode {} (env seed {}, tolerance {})",
            ro.episode, ro.env_seed, ro.success_tol
        )));
    }
    // The replay is drawn to scale: a point metres away (or not a number) would make a grid
    // of billions of lines.
    let points = std::iter::once(&ro.box_pos).chain(&ro.clone.tip).chain(&ro.obs_swap.tip);
    if let Some(p) = points.into_iter().find(|p| !p.iter().all(|v| v.abs() <= SCENE_METRES)) {
        bail!(
            "{origin}: a point at {p:?} lies beyond the scene's {SCENE_METRES} m (edited after its check?)"
        );
    }
    for (key, rate) in [("clone", "clone"), ("obs_swap", "obs_swap_clone")] {
        let r = if key == "clone" { &ro.clone } else { &ro.obs_swap };
        let want = m.final_distances.get(rate).and_then(|d| d.first()).copied();
        // With the loop broken from the start, metrics.json's clone is the broken one.
        let counted = key == "obs_swap" || m.break_.is_none();
        let consistent = (!counted || want == Some(r.final_distance))
            && r.distance.last() == Some(&r.final_distance)
            && r.success == (r.final_distance < m.success_tol)
            && r.tip.len() == m.config.steps + 1;
        if !consistent {
            return Err(not(format!(
                "{key}: final distance {} (success {}, {} frames)",
                r.final_distance,
                r.success,
                r.tip.len()
            )));
        }
    }
    Ok(())
}

/// The first seed's clean run and, when the registry has one, its first named run made with
/// the loop broken (`"break"` set), from their metrics.json in the report folder.
fn first_seed_runs(
    chapter: &Chapter,
    report_dir: &Path,
    seed: u64,
    runs: &[String],
    hint: &str,
) -> Result<Runs> {
    let load = |dir: String| -> Result<Option<(RunFigures, bool)>> {
        let path = report_dir.join(dir).join("metrics.json");
        if !path.is_file() {
            return Ok(None);
        }
        let origin = chapter.show(&path);
        let text = crate::files::read_text(&path).with_context(|| format!("cannot read {origin}"))?;
        let metrics = inputs::parse_json::<crate::report::Metrics>(&text, &origin)?;
        Ok(Some((RunFigures::from_metrics(&metrics, &origin)?, metrics.config.break_.is_some())))
    };
    let (clean, _) = load(format!("seed-{seed}"))?
        .with_context(|| format!("{} has no seed-{seed}/metrics.json{hint}", chapter.show(report_dir)))?;
    let mut broken = None;
    for name in runs {
        if let Some((figures, true)) = load(format!("seed-{seed}-{name}"))? {
            broken = Some(figures);
            break;
        }
    }
    Ok(Runs { seed, clean, broken })
}
