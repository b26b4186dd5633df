//! Fixtures and a tiny HTML reader shared by the page and browser tests.
#![allow(dead_code)] // each test binary uses a different part of this module

use std::path::{Path, PathBuf};

use course_check::chapter::Chapter;
use course_check::page::lessons::{RunFigures, Runs};
use course_check::page::{PageInput, inputs, render};
use course_check::regions::{Region, scan};
use course_check::report::Rollouts;
use course_check::verify::Report;
use serde_json::Value;

pub const CHAPTER_PATH: &str = "chapters/ch5.8_real_loop/chapter.md";

pub fn manifest_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn fixtures() -> PathBuf {
    manifest_dir().join("tests/fixtures")
}

/// Regions of the fixture sources, with paths like `src/train.rs` (relative to fixtures/).
pub fn fixture_regions() -> Vec<Region> {
    scan(&fixtures().join("src"), &fixtures()).expect("fixture sources scan cleanly")
}

pub fn read_json(name: &str) -> Value {
    let text = std::fs::read_to_string(fixtures().join(name)).unwrap();
    serde_json::from_str(&text).unwrap()
}

pub fn report() -> Value {
    read_json("report.json")
}

pub fn rollouts() -> Value {
    read_json("rollouts.json")
}

pub fn wallclock() -> String {
    std::fs::read_to_string(fixtures().join("wallclock.csv")).unwrap()
}

/// The real chapter source of this crate.
pub fn chapter() -> String {
    std::fs::read_to_string(manifest_dir().join(CHAPTER_PATH)).unwrap()
}

/// The real chapter's chapter.toml: id, stages, tiers, frame rate.
pub fn the_chapter() -> Chapter {
    course_check::chapter::find(&manifest_dir(), "ch5.8").expect("chapter ch5.8 loads")
}

/// Seed 0's clean and `--break obs_swap` runs, as metrics.json files of real (small) runs.
pub fn runs() -> Runs {
    let parse = |name: &str| {
        RunFigures::read(&std::fs::read_to_string(fixtures().join(name)).unwrap(), name).unwrap()
    };
    Runs { seed: 0, clean: parse("metrics-clean.json"), broken: Some(parse("metrics-obs_swap.json")) }
}

/// report.json, rollouts.json and wallclock.csv through the page's own readers (as files
/// would be: pretty JSON, so serde's line numbers mean something), then rendered.
pub fn render_in(
    ch: &Chapter,
    md: &str,
    regions: &[Region],
    report: &Value,
    rollouts: &Value,
    csv: &str,
) -> anyhow::Result<String> {
    let report: Report = inputs::parse_json(&serde_json::to_string_pretty(report)?, "report.json")?;
    inputs::check_report(&report, "report.json")?;
    let rollouts: Rollouts = inputs::parse_json(&serde_json::to_string_pretty(rollouts)?, "rollouts.json")?;
    inputs::check_rollouts(&rollouts, "rollouts.json")?;
    let wall = course_check::wallclock::parse(csv, "wallclock.csv", &ch.tier_ids())?;
    let runs = runs();
    render(&PageInput {
        chapter: ch,
        chapter_md: md,
        regions,
        report: &report,
        rollouts: &rollouts,
        wallclock: &wall,
        runs: Some(&runs),
    })
}

pub fn render_with(
    md: &str,
    regions: &[Region],
    report: &Value,
    rollouts: &Value,
    csv: &str,
) -> anyhow::Result<String> {
    render_in(&the_chapter(), md, regions, report, rollouts, csv)
}

/// The real chapter rendered from the fixtures.
pub fn render_fixture() -> String {
    render_with(&chapter(), &fixture_regions(), &report(), &rollouts(), &wallclock())
        .expect("chapter renders")
}

pub fn write_page(dir: &Path, html: &str) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let path = dir.join("ch5.8.html");
    std::fs::write(&path, html).unwrap();
    path
}

// --- A reader for the renderer's own output (well-formed, quoted attributes). ---

#[derive(Debug, Clone)]
pub struct El {
    pub name: String,
    pub attrs: Vec<(String, String)>,
    /// Byte offset just after the start tag's `>`.
    pub inner_start: usize,
}

impl El {
    pub fn attr(&self, name: &str) -> Option<&str> {
        self.attrs.iter().find(|(k, _)| k == name).map(|(_, v)| v.as_str())
    }

    pub fn has_class(&self, class: &str) -> bool {
        self.attr("class").is_some_and(|c| c.split_whitespace().any(|x| x == class))
    }
}

pub fn unescape(s: &str) -> String {
    s.replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&quot;", "\"")
        .replace("&#39;", "'")
        .replace("&hellip;", "\u{2026}")
        .replace("&amp;", "&")
}

/// Every start tag, in document order; the bodies of script and style are skipped.
pub fn elements(html: &str) -> Vec<El> {
    let mut out = Vec::new();
    let mut i = 0;
    while let Some(k) = html[i..].find('<') {
        let at = i + k;
        let rest = &html[at + 1..];
        if rest.starts_with('/') || rest.starts_with('!') {
            i = at + 1;
            continue;
        }
        let end = at + html[at..].find('>').expect("tag closes");
        let tag = &html[at + 1..end];
        let name_end = tag.find(|c: char| c.is_whitespace() || c == '/').unwrap_or(tag.len());
        let name = tag[..name_end].to_ascii_lowercase();
        let mut attrs = Vec::new();
        let mut a = &tag[name_end..];
        loop {
            a = a.trim_start_matches(|c: char| c.is_whitespace() || c == '/');
            if a.is_empty() {
                break;
            }
            let key_end = a.find(|c: char| c == '=' || c.is_whitespace()).unwrap_or(a.len());
            let key = a[..key_end].to_string();
            a = &a[key_end..];
            if let Some(v) = a.strip_prefix("=\"") {
                let close = v.find('"').expect("attribute closes");
                attrs.push((key, unescape(&v[..close])));
                a = &v[close + 1..];
            } else {
                attrs.push((key, String::new()));
            }
        }
        out.push(El { name: name.clone(), attrs, inner_start: end + 1 });
        i = end + 1;
        if name == "script" || name == "style" {
            i += html[i..].find(&format!("</{name}>")).expect("raw text element closes");
        }
    }
    out
}

/// The raw HTML inside an element, up to its matching end tag.
pub fn inner_html<'a>(html: &'a str, el: &El) -> &'a str {
    let (open, close) = (format!("<{}", el.name), format!("</{}>", el.name));
    let mut depth = 1;
    let mut i = el.inner_start;
    loop {
        let next_close = html[i..].find(&close).map(|k| i + k).expect("element closes");
        let next_open = html[i..].find(&open).map(|k| i + k).filter(|&k| {
            let c = html[k + open.len()..].chars().next().unwrap_or(' ');
            (c.is_whitespace() || c == '>') && k < next_close
        });
        match next_open {
            Some(k) => {
                depth += 1;
                i = k + open.len();
            }
            None => {
                depth -= 1;
                if depth == 0 {
                    return &html[el.inner_start..next_close];
                }
                i = next_close + close.len();
            }
        }
    }
}

/// Text content: tags removed, entities decoded.
pub fn text_of(fragment: &str) -> String {
    let mut out = String::new();
    let mut in_tag = false;
    for c in fragment.chars() {
        match c {
            '<' => in_tag = true,
            '>' => in_tag = false,
            c if !in_tag => out.push(c),
            _ => {}
        }
    }
    unescape(&out)
}

pub fn squash(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

pub fn by_id<'a>(els: &'a [El], id: &str) -> Option<&'a El> {
    els.iter().find(|e| e.attr("id") == Some(id))
}
