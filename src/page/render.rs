//! Markdown to HTML, and the page's own blocks: code panels, claim cards, the status strip,
//! the wall-clock table, the colophon, and the document shell from the theme files.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use pulldown_cmark::{CowStr, Event, HeadingLevel, Parser, Tag, TagEnd};

use super::directives::options;
use super::highlight::highlight;
use super::html::{capitalised, duration, esc, mean, seed_list};
use crate::chapter::Tier;
use crate::claims::{ClaimResult, Verdict};
use crate::regions::Region;
use crate::verify::Report;
use crate::wallclock::Row;

use super::{Directive, PageInput};
use crate::regions::fingerprint;

/// Keeps ids unique: headings get slugs, and may not take the ids the figures rely on.
pub(super) struct Ids {
    pub used: BTreeSet<String>,
}

impl Ids {
    pub fn slug(&mut self, text: &str) -> String {
        let mut s = String::new();
        for c in text.chars().flat_map(char::to_lowercase) {
            if c.is_ascii_alphanumeric() {
                s.push(c);
            } else if (c.is_whitespace() || c == '-' || c == '_') && !s.ends_with('-') {
                s.push('-');
            }
        }
        let base = s.trim_matches('-').to_string();
        let base = if base.is_empty() { "section".to_string() } else { base };
        let mut id = base.clone();
        let mut k = 2;
        while self.used.contains(&id) {
            id = format!("{base}-{k}");
            k += 1;
        }
        self.used.insert(id.clone());
        id
    }
}

/// A region's exact bytes, highlighted, with file:lines and fingerprint. The panel is as wide
/// as its longest line (CSS `fit-content`), up to the column the layout gives it.
pub(super) fn code_panel(r: &Region) -> String {
    let loc = r.location();
    format!(
        "<figure class=\"code-panel\" id=\"region-{name}\" data-region=\"{name}\" data-lines=\"{loc}\" data-sha256=\"{sha}\">\n\
<figcaption class=\"code-head\"><span class=\"code-name\">{name}</span><span class=\"code-loc\">{loc}</span>\
<span class=\"code-sha\" title=\"sha256 of the region's bytes: {sha}\">sha256 {short}&hellip;</span></figcaption>\n\
<pre class=\"code\"><code class=\"language-rust\">{body}</code></pre>\n</figure>\n",
        name = esc(&r.name),
        loc = esc(&loc),
        sha = esc(&r.sha256),
        short = esc(&r.sha256[..r.sha256.len().min(12)]),
        body = highlight(&r.text, r.start_line),
    )
}

// ---------------------------------------------------------------------------------------------
// Claims.

fn slug(v: Verdict) -> &'static str {
    match v {
        Verdict::Held => "held",
        Verdict::Failed => "failed",
        Verdict::NotReproduced => "not-reproduced",
    }
}

fn badge(v: Verdict) -> &'static str {
    match v {
        Verdict::Held => "Held",
        Verdict::Failed => "Failed",
        Verdict::NotReproduced => "Not reproduced",
    }
}

/// What the verdict means for a reader. Only `Held` may read as a confirmation.
fn meaning(v: Verdict) -> &'static str {
    match v {
        Verdict::Held => "The checker measured this on the run the page was rendered from, and it held.",
        Verdict::Failed => {
            "The checker measured this and it did not hold on this run. Treat the statement as untrue here until the loop is fixed."
        }
        Verdict::NotReproduced => {
            "The measurement did not show what this statement predicts. Read it as an argument this run does not support; the measured figures are below."
        }
    }
}

pub(super) fn claim_card(c: &ClaimResult) -> String {
    let v = c.verdict;
    let mut h = format!(
        "<aside class=\"claim verdict-{slug}\" id=\"claim-{id}\" data-claim=\"{id}\" data-verdict=\"{slug}\" aria-label=\"Checked claim {id}: {badge}\">\n\
<div class=\"claim-head\"><span class=\"badge badge-{slug}\">{badge}</span> <span class=\"claim-id\">claim <code>{id}</code></span></div>\n\
<p class=\"claim-statement\"><span class=\"claim-lead\">Under test:</span> {statement}</p>\n\
<p class=\"claim-meaning\">{meaning}</p>\n",
        slug = slug(v),
        id = esc(&c.id),
        badge = badge(v),
        statement = esc(&c.statement),
        meaning = meaning(v),
    );
    if !c.threshold.is_empty() {
        let _ = writeln!(h, "<p class=\"claim-check\">Checked as <code>{}</code></p>", esc(&c.threshold));
    }
    if c.figures.is_empty() {
        h.push_str("<p class=\"claim-figures-none\">No measured figures were recorded for this claim.</p>\n");
    } else {
        h.push_str("<ul class=\"claim-figures\" aria-label=\"Measured figures\">\n");
        for f in &c.figures {
            let _ = writeln!(h, "<li><span class=\"seed\">seed {}</span> {}</li>", f.seed, esc(&f.text));
        }
        h.push_str("</ul>\n");
    }
    if let Some(p) = &c.pooled {
        let _ = writeln!(h, "<p class=\"claim-pooled\">{}</p>", esc(&capitalised(&p.text)));
    }
    if !c.detail.is_empty() {
        let _ = writeln!(h, "<p class=\"claim-detail\">{}</p>", esc(&c.detail));
    }
    h.push_str("</aside>\n");
    h
}

/// The chapter's tiers in its order, each with its row (the rows are checked to be of those
/// tiers, one each); and where the seconds of the run behind this page went.
pub(super) fn wallclock_table(rows: &[Row], tiers: &[Tier], rep: &Report) -> String {
    let mut s = String::from(
        "<figure class=\"figure wallclock\" id=\"wallclock\">\n<table class=\"wallclock-table\" id=\"wallclock-table\">\n\
<caption>Wall-clock time of one default run of the loop (<code>course-check run</code>), per hardware tier</caption>\n\
<thead><tr><th scope=\"col\">Tier</th><th scope=\"col\">Wall-clock</th><th scope=\"col\">Date</th><th scope=\"col\">Commit</th><th scope=\"col\">CPU</th><th scope=\"col\">Cores</th></tr></thead>\n<tbody>\n",
    );
    for Tier { id: tier, label, .. } in tiers {
        match rows.iter().find(|r| r.tier == *tier) {
            Some(r) => {
                let _ = writeln!(
                    s,
                    "<tr data-tier=\"{t}\" data-measured=\"true\"><th scope=\"row\">{l} <span class=\"tier-id\">{t}</span></th>\
<td title=\"{sec} s\">{dur}</td><td>{date}</td><td><code>{commit}</code></td><td>{cpu}</td><td>{cores}</td></tr>",
                    t = esc(tier),
                    l = esc(label),
                    sec = r.wall_seconds,
                    dur = duration(r.wall_seconds),
                    date = esc(&r.date),
                    commit = esc(&r.commit),
                    cpu = esc(&r.cpu),
                    cores = r.cores,
                );
            }
            None => {
                let _ = writeln!(
                    s,
                    "<tr data-tier=\"{t}\" data-measured=\"false\"><th scope=\"row\">{l} <span class=\"tier-id\">{t}</span></th>\
<td colspan=\"5\" class=\"unmeasured\">not yet measured</td></tr>",
                    t = esc(tier),
                    l = esc(label),
                );
            }
        }
    }
    s.push_str("</tbody>\n</table>\n");
    // Per-stage time of the run behind this page, so a reader sees where the seconds go.
    let order = |k: &str| match k {
        "record" => 0,
        "train" => 1,
        "eval" => 2,
        _ => 3,
    };
    let mut stages: BTreeMap<(i32, String), Vec<f64>> = BTreeMap::new();
    for r in &rep.per_seed {
        for (k, v) in r.seconds.iter().filter(|(k, _)| crate::report::is_stage(k)) {
            stages.entry((order(k), k.clone())).or_default().push(*v);
        }
    }
    if !stages.is_empty() {
        let parts: Vec<String> =
            stages.iter().map(|((_, k), v)| format!("{} {}", esc(k), duration(mean(v)))).collect();
        let _ = writeln!(
            s,
            "<p class=\"stage-times\">In the run this page was rendered from (tier <code>{}</code>), one seed took on average: {}.</p>",
            esc(&rep.tier),
            parts.join(", ")
        );
    }
    s.push_str("</figure>\n");
    s
}

/// Where the page came from: every input file with its fingerprint or identity, every region
/// shown and every claim the report holds (on the page or not).
pub(super) fn colophon(input: &PageInput, shown: &[&Region], wall_rows: usize) -> String {
    let (rep, ro, ch) = (input.report, input.rollouts, input.chapter);
    let mut s = String::from("<div class=\"colophon\" id=\"colophon-body\">\n");
    let _ = writeln!(
        s,
        "<p>Rendered by <code>course-check page {}</code> from <code>{}</code> (sha256 <code class=\"sha\">{}</code>), \
<code>report.json</code> (chapter {}, tier <code>{}</code>, seeds {}, {}), <code>rollouts.json</code> \
(seed {}, episode {}, env seed {}) and <code>wallclock.csv</code> ({} measured row{}).</p>",
        esc(&ch.id),
        esc(&ch.show(&ch.md_path())),
        fingerprint(input.chapter_md),
        esc(&rep.chapter),
        esc(&rep.tier),
        seed_list(&rep.seeds),
        if passed(rep) { "checks passed" } else { "checks did not pass" },
        rep.seeds[0],
        ro.episode,
        ro.env_seed,
        wall_rows,
        if wall_rows == 1 { "" } else { "s" },
    );
    s.push_str(
        "<table class=\"colophon-regions\" id=\"colophon-regions\">\n<caption>Code regions shown on this page</caption>\n\
<thead><tr><th scope=\"col\">Region</th><th scope=\"col\">Source</th><th scope=\"col\">sha256</th></tr></thead>\n<tbody>\n",
    );
    for r in shown {
        let _ = writeln!(
            s,
            "<tr data-colophon-region=\"{n}\"><th scope=\"row\"><a href=\"#region-{n}\">{n}</a></th><td><code>{loc}</code></td><td><code class=\"sha\">{sha}</code></td></tr>",
            n = esc(&r.name),
            loc = esc(&r.location()),
            sha = esc(&r.sha256)
        );
    }
    s.push_str("</tbody>\n</table>\n");
    s.push_str(
        "<table class=\"colophon-claims\" id=\"colophon-claims\">\n<caption>Every claim the checker verified for this page</caption>\n\
<thead><tr><th scope=\"col\">Claim</th><th scope=\"col\">Verdict</th><th scope=\"col\">Where</th></tr></thead>\n<tbody>\n",
    );
    let on_page: BTreeSet<String> = super::directives(input.chapter_md)
        .into_iter()
        .filter_map(|d| match d.directive {
            Directive::Claim(id) => Some(id),
            _ => None,
        })
        .collect();
    for c in &rep.claims {
        let where_ = if on_page.contains(&c.id) {
            format!("<a href=\"#claim-{}\">on this page</a>", esc(&c.id))
        } else {
            "not shown in the text".to_string()
        };
        let _ = writeln!(
            s,
            "<tr data-colophon-claim=\"{id}\" data-verdict=\"{slug}\"><th scope=\"row\"><code>{id}</code></th>\
<td><span class=\"badge badge-{slug}\">{badge}</span></td><td>{where_}</td></tr>",
            id = esc(&c.id),
            slug = slug(c.verdict),
            badge = badge(c.verdict),
        );
    }
    s.push_str("</tbody>\n</table>\n</div>\n");
    s
}

/// Whether the page may say the checks passed: the report says so *and* every gating claim
/// it holds held. The verdict follows from the claims; a `passed` that contradicts them (a
/// hand-edited or stale report) never turns a failed gate into "Checks passed".
pub(super) fn passed(rep: &Report) -> bool {
    rep.passed && crate::claims::gates_held(&rep.claims)
}

/// Under the title: whether the checks passed and how many claims held.
pub(super) fn status_strip(rep: &Report) -> String {
    let count = |v: Verdict| rep.claims.iter().filter(|c| c.verdict == v).count();
    let mut parts = vec![format!("{} held", count(Verdict::Held))];
    for v in [Verdict::NotReproduced, Verdict::Failed] {
        let n = count(v);
        if n > 0 {
            parts.push(format!("{n} {}", badge(v).to_lowercase()));
        }
    }
    format!(
        "<p class=\"status {cls}\" id=\"run-status\"><span class=\"status-flag\">{flag}</span> \
Rendered from a measured run: tier <code>{tier}</code>, seeds {seeds}. Claims checked: {claims}. \
Exact rates can shift between machines; the direction is what the checks hold to.</p>\n",
        cls = if passed(rep) { "passed" } else { "failed" },
        flag = if passed(rep) { "Checks passed" } else { "Checks did not pass" },
        tier = esc(&rep.tier),
        seeds = seed_list(&rep.seeds),
        claims = parts.join(", "),
    )
}

type Toc = Vec<(String, String)>;

/// Markdown to HTML with directive paragraphs replaced by their expansions, heading ids
/// added, and raw HTML in the chapter shown as text (the page's markup is ours alone).
pub(super) fn markdown(
    md: &str,
    expansions: &BTreeMap<usize, String>,
    strip: &str,
    ids: &mut Ids,
) -> (String, Toc, Option<String>) {
    let mut out: Vec<Event> = Vec::new();
    let mut toc = Vec::new();
    let mut title = None;
    let mut heading: Option<(HeadingLevel, Vec<Event>, String)> = None;
    let mut skipping = false;
    for (ev, range) in Parser::new_ext(md, options()).into_offset_iter() {
        if skipping {
            if matches!(ev, Event::End(TagEnd::Paragraph)) {
                skipping = false;
            }
            continue;
        }
        let ev = match ev {
            Event::Start(Tag::Paragraph) => {
                if let Some(html) = expansions.get(&range.start) {
                    out.push(Event::Html(CowStr::from(html.clone())));
                    skipping = true;
                    continue;
                }
                Event::Start(Tag::Paragraph)
            }
            Event::Start(Tag::Heading { level, .. }) => {
                heading = Some((level, Vec::new(), String::new()));
                continue;
            }
            Event::End(TagEnd::Heading(_)) => {
                let (level, inner, text) = heading.take().expect("heading was opened");
                let id = ids.slug(&text);
                if level == HeadingLevel::H2 {
                    toc.push((id.clone(), text.clone()));
                }
                out.push(Event::Start(Tag::Heading {
                    level,
                    id: Some(CowStr::from(id)),
                    classes: vec![],
                    attrs: vec![],
                }));
                out.extend(inner);
                out.push(Event::End(TagEnd::Heading(level)));
                if level == HeadingLevel::H1 && title.is_none() {
                    title = Some(text);
                    out.push(Event::Html(CowStr::from(strip.to_string())));
                }
                continue;
            }
            Event::Html(t) | Event::InlineHtml(t) => Event::Text(t),
            Event::Start(Tag::HtmlBlock) => Event::Start(Tag::Paragraph),
            Event::End(TagEnd::HtmlBlock) => Event::End(TagEnd::Paragraph),
            other => other,
        };
        if let Some((_, inner, text)) = heading.as_mut() {
            if let Event::Text(t) | Event::Code(t) = &ev {
                text.push_str(t);
            }
            inner.push(ev);
        } else {
            out.push(ev);
        }
    }
    let mut html = String::new();
    pulldown_cmark::html::push_html(&mut html, out.into_iter());
    (html, toc, title)
}

/// The theme: the HTML shell, the stylesheet and the script are files, as mdBook keeps its
/// front-end; the build includes them, so the page still needs nothing at run time.
const SHELL: &str = include_str!("theme/page.html");
const CSS: &str = include_str!("theme/page.css");
const JS: &str = include_str!("theme/page.js");

/// `template` with each `{{name}}` replaced by its value, in one pass: text that comes in
/// through a value is never scanned for placeholders. Unknown names are left as they are.
fn fill(template: &str, values: &[(&str, &str)]) -> String {
    let mut out = String::with_capacity(template.len() + values.iter().map(|(_, v)| v.len()).sum::<usize>());
    let mut rest = template;
    while let Some(at) = rest.find("{{") {
        out.push_str(&rest[..at]);
        let tail = &rest[at + 2..];
        let hit = tail.find("}}").and_then(|end| {
            let name = &tail[..end];
            values.iter().find(|(k, _)| *k == name).map(|(_, v)| (*v, end))
        });
        match hit {
            Some((v, end)) => {
                out.push_str(v);
                rest = &tail[end + 2..];
            }
            None => {
                out.push_str("{{");
                rest = tail;
            }
        }
    }
    out.push_str(rest);
    out
}

/// The whole document: the theme's shell around the table of contents and the body.
pub(super) fn document(title: &str, toc: &[(String, String)], body: &str) -> String {
    let mut nav = String::from(
        "<nav class=\"toc\" id=\"toc\" aria-label=\"Sections of this chapter\">\n<p class=\"toc-title\">On this page</p>\n<ol>\n",
    );
    for (id, text) in toc {
        let _ = writeln!(nav, "<li><a href=\"#{}\">{}</a></li>", esc(id), esc(text));
    }
    nav.push_str("</ol>\n</nav>\n");
    let title = esc(title);
    fill(SHELL, &[("title", &title), ("css", CSS), ("js", JS), ("toc", &nav), ("body", body)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shell_has_exactly_the_placeholders_document_fills() {
        let mut names = Vec::new();
        let mut rest = SHELL;
        while let Some(at) = rest.find("{{") {
            let end = rest[at..].find("}}").expect("placeholder closes") + at;
            names.push(&rest[at + 2..end]);
            rest = &rest[end + 2..];
        }
        names.sort_unstable();
        assert_eq!(names, ["body", "css", "js", "title", "toc"]);
        assert!(!CSS.contains("</style") && !JS.contains("</script"));
    }

    #[test]
    fn fill_is_one_pass() {
        assert_eq!(fill("<{{a}}|{{b}}|{{c}}>", &[("a", "{{b}}"), ("b", "x")]), "<{{b}}|x|{{c}}>");
        assert_eq!(fill("{{a", &[("a", "x")]), "{{a");
    }

    #[test]
    fn a_document_carries_title_toc_and_body_once() {
        let html = document("T <1>", &[("intro".into(), "Intro".into())], "<p>BODY</p>\n");
        assert!(html.starts_with("<!DOCTYPE html>"));
        assert!(html.contains("<title>T &lt;1&gt;</title>"));
        assert_eq!(html.matches("<p>BODY</p>").count(), 1);
        assert!(html.contains("<li><a href=\"#intro\">Intro</a></li>"));
        assert!(html.contains(".js-only { display: none; }") && html.contains("replay-data"));
        assert!(!html.contains("{{"), "every placeholder filled");
    }
}
