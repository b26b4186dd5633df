//! `course-check regions <chapter> [--write]`: the regions a chapter's page shows, against the
//! chapter's own lock. Joins the region scanner with the page's directive parser, so neither
//! of those two imports the other.

use anyhow::{Context, Result};

use crate::chapter::Chapter;
use crate::regions;

pub struct Outcome {
    pub ok: bool,
    /// What was checked or written, for stdout.
    pub lines: Vec<String>,
    /// One line each, for stderr.
    pub problems: Vec<String>,
}

/// The command that brings a chapter's lock and page back in line with its sources.
pub fn fix_command(chapter: &Chapter) -> String {
    format!("course-check regions {id} --write && course-check page {id}", id = chapter.id)
}

/// Checks, or with `write` rewrites, the chapter's regions.lock.
pub fn check(chapter: &Chapter, write: bool) -> Result<Outcome> {
    let found = regions::scan_many(&chapter.root, &chapter.sources)?;
    let md_path = chapter.md_path();
    let md = std::fs::read_to_string(&md_path)
        .with_context(|| format!("cannot read {}", chapter.show(&md_path)))?;
    let page = chapter.show(&md_path);
    // A chapter.md the page refuses for its directives shows no regions to lock.
    let refs = crate::page::region_refs(&md, &page)?;
    let lock_path = chapter.lock_path();
    let lock_shown = chapter.show(&lock_path);
    let fix = fix_command(chapter);
    if write {
        // Writing a lock cannot fix a page that includes a region no source defines.
        let missing: Vec<String> = refs
            .iter()
            .filter(|r| !found.iter().any(|f| &f.name == *r))
            .map(|r| regions::Problem::UnknownReference { name: r.clone(), page: page.clone() }.to_string())
            .collect();
        if !missing.is_empty() {
            return Ok(Outcome { ok: false, lines: Vec::new(), problems: missing });
        }
        let shown = regions::shown(&found, &refs);
        regions::write_lock(&lock_path, &chapter.id, &shown)?;
        return Ok(Outcome {
            ok: true,
            lines: vec![format!("wrote {lock_shown} ({} regions {page} shows)", shown.len())],
            problems: Vec::new(),
        });
    }
    let lock = regions::read_lock_shown(
        &lock_path,
        &lock_shown,
        &format!("course-check regions {} --write", chapter.id),
    )?;
    match regions::check_page(&found, &lock, &refs, &page, &fix) {
        Ok(()) => Ok(Outcome {
            ok: true,
            lines: vec![format!("{}: {} regions {page} shows match {lock_shown}", chapter.id, refs.len())],
            problems: Vec::new(),
        }),
        Err(problems) => Ok(Outcome {
            ok: false,
            lines: Vec::new(),
            problems: problems.iter().map(|p| p.to_string()).collect(),
        }),
    }
}
