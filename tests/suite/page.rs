//! The rendered page: structure (snapshot), errors, honesty of verdicts, self-containment.

use crate::pagekit;

use std::collections::BTreeSet;

use pagekit::*;
use serde_json::{Value, json};

/// Digits out, so the snapshot holds structure, not run-dependent numbers.
fn redact_numbers(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_digit() { '#' } else { c }).collect()
}

/// The text of each th/td of a table row.
fn cells(html: &str, row: &El) -> Vec<String> {
    let inner = inner_html(html, row);
    elements(inner)
        .iter()
        .filter(|e| e.name == "th" || e.name == "td")
        .map(|e| squash(&text_of(inner_html(inner, e))))
        .collect()
}

/// What a learner would see as the page's skeleton, read back from the HTML.
fn structure(html: &str) -> Value {
    let els = elements(html);
    let title = els.iter().find(|e| e.name == "title").map(|e| text_of(inner_html(html, e)));
    let headings: Vec<String> = els
        .iter()
        .filter(|e| matches!(e.name.as_str(), "h1" | "h2" | "h3"))
        .map(|e| {
            format!("{} #{} {}", e.name, e.attr("id").unwrap_or(""), squash(&text_of(inner_html(html, e))))
        })
        .collect();
    let toc: Vec<String> = by_id(&els, "toc")
        .map(|nav| {
            elements(inner_html(html, nav))
                .iter()
                .filter_map(|e| e.attr("href").map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    let code_panels: Vec<Value> = els
        .iter()
        .filter(|e| e.has_class("code-panel"))
        .map(|e| json!({"region": e.attr("data-region"), "lines": e.attr("data-lines"), "sha256": e.attr("data-sha256")}))
        .collect();
    let claims: Vec<Value> = els
        .iter()
        .filter(|e| e.has_class("claim"))
        .map(|e| {
            let inner = inner_html(html, e);
            let badge = elements(inner)
                .into_iter()
                .find(|b| b.has_class("badge"))
                .map(|b| text_of(inner_html(inner, &b)));
            json!({"id": e.attr("data-claim"), "verdict": e.attr("data-verdict"), "badge": badge})
        })
        .collect();
    let figures: Vec<&str> = els
        .iter()
        .filter(|e| e.name == "figure" && e.has_class("figure"))
        .filter_map(|e| e.attr("id"))
        .collect();
    let wallclock: Vec<Value> = els
        .iter()
        .filter(|e| e.name == "tr" && e.attr("data-tier").is_some())
        .map(|e| {
            json!({"tier": e.attr("data-tier"), "measured": e.attr("data-measured"),
                   // The tier's name stays; the measurement is run-dependent.
                   "cells": cells(html, e).iter().enumerate()
                       .map(|(i, c)| if i == 0 { c.clone() } else { redact_numbers(c) })
                       .collect::<Vec<_>>()})
        })
        .collect();
    let colophon_regions: Vec<Value> = els
        .iter()
        .filter(|e| e.attr("data-colophon-region").is_some())
        .map(|e| json!({"region": e.attr("data-colophon-region"), "cells": cells(html, e)}))
        .collect();
    let colophon_claims: Vec<Value> = els
        .iter()
        .filter(|e| e.attr("data-colophon-claim").is_some())
        .map(|e| {
            json!({"id": e.attr("data-colophon-claim"), "verdict": e.attr("data-verdict"),
                        "cells": cells(html, e)})
        })
        .collect();
    let ids: Vec<&str> = [
        "poster",
        "rates",
        "replay",
        "replay-interactive",
        "replay-toggle-clone",
        "replay-toggle-broken",
        "replay-scrubber",
        "replay-readout",
        "replay-tip",
        "replay-path",
        "replay-data",
        "run-status",
    ]
    .into_iter()
    .filter(|id| by_id(&els, id).is_some())
    .collect();
    json!({
        "title": title,
        "headings": headings,
        "toc": toc,
        "code_panels": code_panels,
        "claims": claims,
        "figures": figures,
        "wallclock": wallclock,
        "colophon_regions": colophon_regions,
        "colophon_claims": colophon_claims,
        "ids_present": ids,
    })
}

#[test]
fn page_structure() {
    let html = render_fixture();
    // Kept for eyeballing: target/tmp/page/ch5.8.html.
    let out = write_page(&std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("page"), &html);
    println!("rendered page: {}", out.display());
    insta::with_settings!({ snapshot_path => "../../golden", prepend_module_to_snapshot => false }, {
        insta::assert_json_snapshot!("page__page_structure", structure(&html));
    });
}

#[test]
fn rendering_is_deterministic() {
    assert_eq!(render_fixture(), render_fixture());
}

#[test]
fn code_panels_hold_the_exact_region_bytes() {
    let html = render_fixture();
    let els = elements(&html);
    let regions = fixture_regions();
    let mut shown = 0;
    for panel in els.iter().filter(|e| e.has_class("code-panel")) {
        let name = panel.attr("data-region").unwrap();
        let region = regions.iter().find(|r| r.name == name).unwrap();
        let inner = inner_html(&html, panel);
        let code = elements(inner).into_iter().find(|e| e.name == "code").unwrap();
        assert_eq!(text_of(inner_html(inner, &code)), region.text, "panel {name}");
        assert_eq!(panel.attr("data-sha256"), Some(region.sha256.as_str()));
        assert_eq!(panel.attr("data-lines"), Some(region.location().as_str()));
        shown += 1;
    }
    assert_eq!(shown, 8);
    // The unused fixture region is in the sources but not on the page.
    assert!(!html.contains("data-region=\"unused\""));
}

#[test]
fn ids_are_unique_and_the_page_is_self_contained() {
    let html = render_fixture();
    let els = elements(&html);
    let mut seen = BTreeSet::new();
    for id in els.iter().filter_map(|e| e.attr("id")) {
        assert!(seen.insert(id.to_string()), "duplicate id {id}");
    }
    for e in &els {
        assert_ne!(e.name, "link", "no external stylesheets");
        assert!(e.attr("src").is_none(), "no external resources: <{} src=..>", e.name);
        if let Some(href) = e.attr("href") {
            assert!(href.starts_with('#'), "only in-page links: {href}");
        }
    }
    assert!(!html.contains("http://") && !html.contains("https://"), "no network references");
    assert!(!html.contains("@import") && !html.contains("url("), "no fetched CSS");
}

#[test]
fn interactive_controls_are_hidden_until_script_runs() {
    let html = render_fixture();
    let els = elements(&html);
    let interactive = by_id(&els, "replay-interactive").unwrap();
    assert!(interactive.has_class("js-only"));
    for id in [
        "replay-toggle-clone",
        "replay-toggle-broken",
        "replay-scrubber",
        "replay-readout",
        "replay-tip",
        "replay-path",
    ] {
        assert!(
            inner_html(&html, interactive).contains(&format!("id=\"{id}\"")),
            "{id} sits inside the js-only block"
        );
    }
    let scrub = by_id(&els, "replay-scrubber").unwrap();
    assert_eq!(
        (scrub.attr("type"), scrub.attr("min"), scrub.attr("max")),
        (Some("range"), Some("0"), Some("60"))
    );
    assert!(html.contains(".js-only { display: none; }"));
    assert!(html.contains("html.js .js-only { display: block; }"));
    assert!(html.contains("document.documentElement.classList.add('js')"));
    // The poster is plain markup: both paths, both endings, distances and rates in text.
    let poster = inner_html(&html, by_id(&els, "poster").unwrap());
    assert_eq!(poster.matches("class=\"replay-path").count(), 2);
    assert_eq!(poster.matches("<g class=\"end ").count(), 2);
    let text = squash(&text_of(poster));
    assert!(text.contains("ends 0.025 m from the box, inside the 0.08 m tolerance: a success"), "{text}");
    assert!(text.contains("it ends 0.191 m from the box, outside the 0.08 m tolerance: a miss"), "{text}");
    assert!(text.contains("clone 1.00, clone with obs_swap 0.33, no-op 0.03, random 0.00"), "{text}");
    // Figures carry text alternatives.
    assert!(poster.contains("role=\"img\"") && poster.contains("<title") && poster.contains("<desc"));
    let rates = inner_html(&html, by_id(&els, "rates").unwrap());
    assert!(rates.contains("role=\"img\"") && rates.contains("<table"));
}

#[test]
fn rate_bars_carry_the_pooled_intervals_and_the_direction_card_says_if_they_separate() {
    let html = render_fixture();
    let els = elements(&html);
    let rates = inner_html(&html, by_id(&els, "rates").unwrap());
    // One whisker per bar: every rate has its pooled interval.
    assert_eq!(rates.matches("<g class=\"rate-ci\">").count(), 5, "{rates}");
    assert!(rates.contains("95% interval over 150 episodes: 0.94 to 0.99"), "{rates}");
    assert!(
        rates.contains(
            "95% interval, pooled</th><td>0.94 to 0.99 over 150</td><td>0.01 to 0.08 over 150</td><td>0.00 to 0.04 over 150</td>"
        ),
        "{rates}"
    );
    let card = squash(&text_of(inner_html(&html, by_id(&els, "claim-direction").unwrap())));
    assert!(
        card.contains(
            "Pooled over the seeds, each distinct evaluation once: clone [0.943, 0.993] over 150 episodes"
        ),
        "{card}"
    );
    assert!(card.contains("lower bound is above both baselines"), "{card}");

    // Each bar says how many distinct episodes its interval stands on: a no-op made the same
    // on every seed is pooled over one seed's episodes.
    let mut keyed = report();
    keyed["pooled"]["noop_episodes"] = json!(30);
    keyed["pooled"]["noop_success_ci95"] = json!([0.0, 0.1135]);
    let html = render_with(&chapter(), &fixture_regions(), &keyed, &rollouts(), &wallclock()).unwrap();
    let rates = inner_html(&html, by_id(&elements(&html), "rates").unwrap());
    assert!(rates.contains("95% interval over 30 episodes: 0.00 to 0.11"), "{rates}");
    assert!(rates.contains("<td>0.00 to 0.11 over 30</td>"), "{rates}");
    assert!(
        rates.contains(
            "(episodes clone: 150; no-op: 30; random: 150; clone, obs_swap: 150; scripted expert: 150)"
        ),
        "{rates}"
    );

    // The intervals are part of the report's type: a report without them is refused by name.
    let mut old = report();
    old.as_object_mut().unwrap().remove("pooled");
    let e = json_err(old, rollouts());
    assert!(e.starts_with("report.json:") && e.ends_with(": missing field `pooled`"), "{e}");
}

#[test]
fn wallclock_lists_every_tier_and_marks_unmeasured_ones() {
    let html = render_fixture();
    let els = elements(&html);
    let rows: Vec<(String, String)> = els
        .iter()
        .filter(|e| e.name == "tr" && e.attr("data-tier").is_some())
        .map(|e| (e.attr("data-tier").unwrap().to_string(), squash(&text_of(inner_html(&html, e)))))
        .collect();
    let tiers: Vec<&str> = rows.iter().map(|(t, _)| t.as_str()).collect();
    assert_eq!(tiers, ["cpu-laptop", "mps", "t4", "4090"]);
    assert!(rows[0].1.contains("6.8 s") && rows[0].1.contains("AMD EPYC 7B13"), "{:?}", rows[0]);
    for (tier, text) in &rows[1..] {
        assert!(text.ends_with("not yet measured"), "{tier}: {text}");
    }
    let h = "tier,wall_seconds,date,commit,cpu,cores\n";
    let csv =
        format!("{h}t4,125.4,2026-02-01,new,\"CPU, with comma\",8\ncpu-laptop,9.0,2026-01-01,old,X,2\n");
    let html = render_with(&chapter(), &fixture_regions(), &report(), &rollouts(), &csv).unwrap();
    assert!(html.contains("2 min 05 s") && html.contains("9.0 s") && html.contains("CPU, with comma"));
    let els = elements(&html);
    let tiers: Vec<&str> =
        els.iter().filter(|e| e.name == "tr").filter_map(|e| e.attr("data-tier")).collect();
    assert_eq!(tiers, ["cpu-laptop", "mps", "t4", "4090"], "the chapter's order, not the file's");
}

/// What the tester fed wallclock.csv: each is refused, one line naming the file, the line
/// and the value, instead of a row that silently wins, a tier the chapter does not have, or a
/// time of "307445734561825860 min 15 s".
#[test]
fn a_wallclock_row_the_page_cannot_honestly_show_is_an_error() {
    let h = "tier,wall_seconds,date,commit,cpu,cores\n";
    let ok = "cpu-laptop,6.8,2026-12-13,abc1234,AMD EPYC 7B13,2\n";
    let secs = "is not a number of seconds one run takes (more than 0, under 86400: one day)";
    for (csv, want) in [
        (
            format!("{h}{ok}cpu-laptop,1.0,2026-12-14,def,X,2\n"),
            "wallclock.csv:3: tier 'cpu-laptop' already has a row (line 2); keep one row per tier"
                .to_string(),
        ),
        (
            format!("{h}{ok}tpu,1.0,2026-12-14,def,X,2\n"),
            "wallclock.csv:3: tier 'tpu' is not one of the chapter's tiers (cpu-laptop, mps, t4, 4090)"
                .into(),
        ),
        (
            format!("{h}cpu-laptop,6.8,yesterday,abc,X,2\n"),
            "wallclock.csv:2: date 'yesterday' is not a date like 2026-12-13 (YYYY-MM-DD)".into(),
        ),
        (
            format!("{h}cpu-laptop,1e308,2026-12-13,abc,X,2\n"),
            format!("wallclock.csv:2: wall_seconds '1e308' {secs}"),
        ),
        (
            format!("{h}cpu-laptop,NaN,2026-12-13,abc,X,2\n"),
            format!("wallclock.csv:2: wall_seconds 'NaN' {secs}"),
        ),
        (
            format!("{h}cpu-laptop,inf,2026-12-13,abc,X,2\n"),
            format!("wallclock.csv:2: wall_seconds 'inf' {secs}"),
        ),
        (
            format!("{h}cpu-laptop,-3,2026-12-13,abc,X,2\n"),
            format!("wallclock.csv:2: wall_seconds '-3' {secs}"),
        ),
    ] {
        let e = render_with(&chapter(), &fixture_regions(), &report(), &rollouts(), &csv)
            .unwrap_err()
            .to_string();
        assert_eq!(e, want);
    }
    // The renderer holds rows handed to it in code to the same rules.
    let rep: course_check::verify::Report = serde_json::from_value(report()).unwrap();
    let ro: course_check::report::Rollouts = serde_json::from_value(rollouts()).unwrap();
    let row = course_check::wallclock::Row {
        tier: "tpu".into(),
        wall_seconds: 1.0,
        date: "2026-12-13".into(),
        commit: "c".into(),
        cpu: "x".into(),
        cores: 1,
    };
    let ch = the_chapter();
    let runs = runs();
    let e = course_check::page::render(&course_check::page::PageInput {
        chapter: &ch,
        chapter_md: "# T\n\n{{#wallclock}}\n",
        regions: &fixture_regions(),
        report: &rep,
        rollouts: &ro,
        wallclock: std::slice::from_ref(&row),
        runs: Some(&runs),
    })
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "chapters/ch5.8_real_loop/wallclock.csv: row 1: tier 'tpu' is not one of the chapter's tiers (cpu-laptop, mps, t4, 4090)"
    );
}

fn verdict_set(report: &mut Value, id: &str, verdict: &str) {
    let claims = report["claims"].as_array_mut().unwrap();
    let c = claims.iter_mut().find(|c| c["id"] == id).unwrap();
    c["verdict"] = json!(verdict);
}

fn claim_html(html: &str, id: &str) -> String {
    let els = elements(html);
    let el = by_id(&els, &format!("claim-{id}")).unwrap_or_else(|| panic!("claim {id} rendered"));
    format!("{}|{}", el.attr("class").unwrap(), inner_html(html, el))
}

fn claim_text(html: &str, id: &str) -> String {
    let card = claim_html(html, id);
    squash(&text_of(card.split_once('|').unwrap().1))
}

#[test]
fn a_claim_that_did_not_hold_is_never_shown_as_held() {
    for verdict in ["failed", "not-reproduced"] {
        let mut rep = report();
        for c in rep["claims"].clone().as_array().unwrap() {
            verdict_set(&mut rep, c["id"].as_str().unwrap(), verdict);
        }
        let html = render_with(&chapter(), &fixture_regions(), &rep, &rollouts(), &wallclock()).unwrap();
        for c in rep["claims"].as_array().unwrap() {
            let id = c["id"].as_str().unwrap();
            let card = claim_html(&html, id);
            assert!(!card.contains("verdict-held"), "{id} as {verdict}: {card}");
            assert!(!card.contains("badge-held"), "{id} as {verdict}");
            // "held-out episodes" is about data, not a verdict.
            let text = claim_text(&html, id).to_lowercase().replace("held-out", "");
            assert!(!text.contains("held"), "{id} as {verdict} reads as held: {text}");
            assert!(card.starts_with(&format!("claim verdict-{verdict}|")), "{card}");
        }
        let els = elements(&html);
        for row in els.iter().filter(|e| e.attr("data-colophon-claim").is_some()) {
            assert_eq!(row.attr("data-verdict"), Some(verdict));
        }
        let status = text_of(inner_html(&html, by_id(&els, "run-status").unwrap()));
        assert!(status.contains("0 held"), "{status}");
    }
}

#[test]
fn the_normalised_loss_claim_reports_what_was_measured() {
    let html = render_fixture();
    let card = claim_html(&html, "normalised-loss-matters");
    let text = claim_text(&html, "normalised-loss-matters");
    assert!(card.starts_with("claim verdict-not-reproduced"));
    assert!(text.contains("Not reproduced"));
    assert!(text.contains("The measurement did not show what this statement predicts"), "{text}");
    assert!(text.contains("raw-space loss: clone 1.00 (300 epochs)"), "figures are shown: {text}");
    // The chapter itself never asserts the old conclusion.
    let md = chapter().to_lowercase();
    for phrase in [
        "normalised loss is needed",
        "normalized loss is needed",
        "you need the normalised",
        "must normalise the loss",
    ] {
        assert!(!md.contains(phrase), "chapter asserts '{phrase}'");
    }
}

#[test]
fn a_held_claim_shows_its_statement_figures_and_check() {
    let text = claim_text(&render_fixture(), "direction");
    assert!(text.starts_with("Held claim direction Under test: On every seed"), "{text}");
    assert!(text.contains("Checked as clone >= 0.9 and clone - max(noop, random) >= 0.5"));
    assert!(text.contains("seed 4 clone 0.93, no-op 0.03, random 0.00"));
}

fn render_err(md: &str) -> String {
    render_with(md, &fixture_regions(), &report(), &rollouts(), &wallclock()).unwrap_err().to_string()
}

#[test]
fn unknown_directive_is_an_error_naming_file_and_line() {
    assert_eq!(
        render_err("# T\n\nIntro.\n\n{{#picture replay}}\n"),
        "chapters/ch5.8_real_loop/chapter.md:5: unknown directive '{{#picture replay}}' (known: {{#region NAME}}, \
{{#claim ID}}, {{#figure replay|rates|loop|losses|distances}}, {{#wallclock}}, {{#colophon}})"
    );
    assert_eq!(
        render_err("{{#figure bars}}\n"),
        "chapters/ch5.8_real_loop/chapter.md:1: unknown figure in '{{#figure bars}}' (known: replay, rates, loop, losses, distances)"
    );
}

#[test]
fn unknown_region_is_an_error() {
    let e = render_err("# T\n\n{{#region nope}}\n");
    assert!(e.starts_with("chapters/ch5.8_real_loop/chapter.md:3: unknown region 'nope': no source file defines it (regions found: deploy, env,"), "{e}");
}

#[test]
fn unknown_claim_is_an_error() {
    assert_eq!(
        render_err("# T\n\n\n{{#claim sky-is-green}}\n"),
        "chapters/ch5.8_real_loop/chapter.md:4: unknown claim 'sky-is-green': report.json has no such claim \
(claims: direction, obs-swap-loss-unchanged, obs-swap-collapses, expert-reaches, deterministic, normalised-loss-matters)"
    );
}

#[test]
fn misplaced_and_repeated_directives_are_errors() {
    assert_eq!(
        render_err("Some prose\n{{#region fetch}}\n"),
        "chapters/ch5.8_real_loop/chapter.md:2: a directive must stand alone in its own paragraph (blank line before and after)"
    );
    assert_eq!(
        render_err("{{#figure rates}}\n\ntext\n\n{{#figure rates}}\n"),
        "chapters/ch5.8_real_loop/chapter.md:5: {{#figure rates}} is already used at line 1; each directive may appear once"
    );
    // Before, a space after the braces printed the directive as text and left its card out.
    assert_eq!(
        render_err("# T\n\n{{ #claim direction }}\n"),
        "chapters/ch5.8_real_loop/chapter.md:3: '{{ #' is not a directive: write {{#name ...}} with no space after '{{'"
    );
    // All problems at once, in line order.
    let e = render_err("{{#region a b}}\n\n{{#claim nope}}\n\n{{#region Bad}}\n");
    assert_eq!(e.lines().count(), 3, "{e}");
    // Directives inside code are text, not directives.
    render_with(
        "```text\n{{#region nope}}\n```\n\nUse `{{#claim nope}}`.\n",
        &fixture_regions(),
        &report(),
        &rollouts(),
        &wallclock(),
    )
    .unwrap();
}

/// The tester's case: a directive inside an HTML block was printed as escaped text, with no
/// code panel and no error. Now the page refuses it, naming the line, and so does the region
/// lock's reader, so neither shows or locks a region the other skips.
#[test]
fn a_directive_inside_an_html_block_is_an_error_naming_the_line() {
    let md = "# T\n\nIntro.\n\n<div class=\"note\">\n{{#region train}}\n</div>\n";
    let want = "chapters/ch5.8_real_loop/chapter.md:6: a directive cannot sit inside an HTML block (opened at line 5); \
close the block first: end it (a blank line ends a <div> block) and give the directive its own paragraph";
    assert_eq!(render_err(md), want);
    assert_eq!(
        course_check::page::region_refs(md, "chapters/ch5.8_real_loop/chapter.md").unwrap_err().to_string(),
        want
    );
    // With the block closed, the region is a code panel and the region lock check sees it.
    let closed = "# T\n\n<div class=\"note\">\n\n{{#region train}}\n\n</div>\n";
    let html = render_with(closed, &fixture_regions(), &report(), &rollouts(), &wallclock()).unwrap();
    assert!(html.contains("data-region=\"train\"") && !html.contains("{{#region"));
    assert_eq!(course_check::page::region_refs(closed, "c.md").unwrap(), ["train"]);
}

/// The headline comes from the claims: a report whose `passed` says true while a gating claim
/// failed, or one that says false, never reads "Checks passed" anywhere on the page.
#[test]
fn the_page_says_checks_passed_only_when_every_gating_claim_held() {
    let md = "# T\n\n{{#colophon}}\n";
    let headline = |rep: &Value| {
        let html = render_with(md, &fixture_regions(), rep, &rollouts(), &wallclock()).unwrap();
        let els = elements(&html);
        let status = by_id(&els, "run-status").unwrap();
        let colophon = squash(&text_of(inner_html(&html, by_id(&els, "colophon-body").unwrap())));
        (status.attr("class").unwrap().to_string(), squash(&text_of(inner_html(&html, status))), colophon)
    };
    let rep = report();
    assert_eq!(rep["passed"], json!(true));
    let (class, status, colophon) = headline(&rep);
    assert_eq!(class, "status passed");
    assert!(status.starts_with("Checks passed") && colophon.contains("checks passed"), "{status}");

    // A gating claim did not hold, whatever `passed` says.
    let gating: Vec<String> = rep["claims"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["gate"] == json!(true))
        .map(|c| c["id"].as_str().unwrap().to_string())
        .collect();
    assert!(!gating.is_empty());
    for verdict in ["failed", "not-reproduced"] {
        let mut bad = report();
        verdict_set(&mut bad, &gating[0], verdict);
        let (class, status, colophon) = headline(&bad);
        assert_eq!(class, "status failed", "{verdict}");
        assert!(status.starts_with("Checks did not pass"), "{verdict}: {status}");
        assert!(
            colophon.contains("checks did not pass") && !colophon.contains("checks passed"),
            "{colophon}"
        );
    }
    // A non-gating claim that did not hold leaves the verdict alone.
    let mut soft = report();
    let soft_id =
        soft["claims"].as_array().unwrap().iter().find(|c| c["gate"] == json!(false)).unwrap()["id"]
            .as_str()
            .unwrap()
            .to_string();
    verdict_set(&mut soft, &soft_id, "failed");
    assert_eq!(headline(&soft).0, "status passed");
    // The report says false: never "passed", even with every claim held.
    let mut no = report();
    no["passed"] = json!(false);
    for c in no["claims"].clone().as_array().unwrap() {
        verdict_set(&mut no, c["id"].as_str().unwrap(), "held");
    }
    let (class, status, colophon) = headline(&no);
    assert_eq!(class, "status failed");
    assert!(status.starts_with("Checks did not pass") && colophon.contains("checks did not pass"));
}

fn json_err(report: Value, rollouts: Value) -> String {
    render_with("# T\n", &fixture_regions(), &report, &rollouts, &wallclock()).unwrap_err().to_string()
}

/// `FILE:LINE:COL: message`, one line; returns (line, message) after checking the form.
fn serde_err(e: &str, file: &str) -> (usize, String) {
    assert!(!e.contains('\n'), "one line: {e}");
    let rest = e.strip_prefix(&format!("{file}:")).unwrap_or_else(|| panic!("names {file}: {e}"));
    let mut parts = rest.splitn(3, ':');
    let line: usize = parts.next().unwrap().parse().unwrap_or_else(|_| panic!("line number: {e}"));
    let _col: usize = parts.next().unwrap().parse().unwrap_or_else(|_| panic!("column: {e}"));
    (line, parts.next().unwrap().trim().to_string())
}

/// The line of `v` pretty-printed (as the readers see it) that holds `needle`, 1-based.
fn line_of(v: &Value, needle: &str, nth: usize) -> usize {
    let text = serde_json::to_string_pretty(v).unwrap();
    text.lines().enumerate().filter(|(_, l)| l.contains(needle)).nth(nth).unwrap().0 + 1
}

#[test]
fn malformed_inputs_name_file_line_and_column() {
    let mut rep = report();
    rep["per_seed"][2]["clean"].as_object_mut().unwrap().remove("noop");
    rep["per_seed"][2]["clean"]["marker"] = json!("here"); // unknown keys are ignored
    let (line, msg) = serde_err(&json_err(rep.clone(), rollouts()), "report.json");
    assert_eq!(msg, "missing field `noop`");
    // serde stops at the end of the object that lacks the field: seed 2's `clean`.
    let here = line_of(&rep, "\"here\"", 0);
    assert!((here..here + 4).contains(&line), "line {line}, marker on {here}");

    let mut rep = report();
    rep["claims"][1]["verdict"] = json!("probably");
    let (line, msg) = serde_err(&json_err(rep.clone(), rollouts()), "report.json");
    assert_eq!(msg, "unknown variant `probably`, expected one of `held`, `failed`, `not-reproduced`");
    assert_eq!(line, line_of(&rep, "\"probably\"", 0));

    let mut rep = report();
    rep["per_seed"][0]["clean"]["clone"] = json!("1.0");
    let (line, msg) = serde_err(&json_err(rep.clone(), rollouts()), "report.json");
    assert_eq!(msg, "invalid type: string \"1.0\", expected f64");
    assert_eq!(line, line_of(&rep, "\"1.0\"", 0));

    // Well-formed, but not a rate: named by its JSON path.
    let mut rep = report();
    rep["per_seed"][3]["obs_swap"]["clone"] = json!(1.5);
    assert_eq!(
        json_err(rep, rollouts()),
        "report.json: per_seed[3].obs_swap.clone: expected a success rate in [0, 1], found 1.5"
    );

    let mut ro = rollouts();
    ro["obs_swap"].as_object_mut().unwrap().remove("tip");
    assert_eq!(serde_err(&json_err(report(), ro), "rollouts.json").1, "missing field `tip`");

    let mut ro = rollouts();
    ro["clone"]["distance"].as_array_mut().unwrap().pop();
    assert_eq!(json_err(report(), ro), "rollouts.json: clone.distance: has 60 entries but tip has 61");

    let mut ro = rollouts();
    ro["clone"]["tip"][5] = json!([0.1, 0.2]);
    assert_eq!(
        serde_err(&json_err(report(), ro), "rollouts.json").1,
        "invalid length 2, expected an array of length 3"
    );

    let e =
        render_with("# T\n", &fixture_regions(), &report(), &rollouts(), "tier,wall_seconds\n").unwrap_err();
    assert_eq!(
        e.to_string(),
        "wallclock.csv:1: no 'date' column (expected tier,wall_seconds,date,commit,cpu,cores)"
    );
    let e = render_with(
        "# T\n",
        &fixture_regions(),
        &report(),
        &rollouts(),
        "tier,wall_seconds,date,commit,cpu,cores\nt4,fast,d,c,x,1\n",
    )
    .unwrap_err();
    assert_eq!(
        e.to_string(),
        "wallclock.csv:2: wall_seconds 'fast' is not a number of seconds one run takes (more than 0, under 86400: one day)"
    );
}

#[test]
fn the_page_reads_report_json_with_the_writers_type() {
    // What verify writes (its Report, serialized) renders exactly as the file does.
    let typed: course_check::verify::Report = serde_json::from_value(report()).unwrap();
    let written = serde_json::to_value(&typed).unwrap();
    let from_file = render_fixture();
    let from_writer =
        render_with(&chapter(), &fixture_regions(), &written, &rollouts(), &wallclock()).unwrap();
    assert_eq!(from_file, from_writer);
    // Fields the page does not read may come and go.
    let mut rep = report();
    rep["per_seed"][0]["measured_later"] = json!({"final_loss": 1.0});
    rep["extra"] = json!({"ignored": true});
    assert_eq!(
        render_with(&chapter(), &fixture_regions(), &rep, &rollouts(), &wallclock()).unwrap(),
        from_file
    );
    // A claim with nothing measured says so, and an empty threshold or detail is not shown.
    let mut rep = report();
    for c in rep["claims"].as_array_mut().unwrap() {
        c["figures"] = json!([]);
        c["threshold"] = json!("");
        c["detail"] = json!("");
    }
    let html = render_with(&chapter(), &fixture_regions(), &rep, &rollouts(), &wallclock()).unwrap();
    assert_eq!(html.matches("No measured figures were recorded for this claim.").count(), 6);
    assert!(!html.contains("claim-check") && !html.contains("claim-detail"));
}

#[test]
fn text_from_inputs_and_raw_html_in_the_chapter_are_escaped() {
    let mut rep = report();
    rep["claims"][0]["statement"] = json!("<script>alert(1)</script> & \"quoted\"");
    let md = "# T <b>bold</b>\n\n<div onclick=\"x()\">raw</div>\n\n{{#claim direction}}\n";
    let html = render_with(md, &fixture_regions(), &rep, &rollouts(), &wallclock()).unwrap();
    assert!(html.contains("&lt;script&gt;alert(1)&lt;/script&gt; &amp; &quot;quoted&quot;"));
    assert!(!html.contains("<script>alert(1)"));
    assert!(html.contains(r#"&lt;div onclick="x()"&gt;raw&lt;/div&gt;"#), "raw HTML shown as text");
    assert!(html.contains("<title>T &lt;b&gt;bold&lt;/b&gt;</title>"));
    // The embedded replay data cannot close its <script> element early.
    let mut ro = rollouts();
    ro["clone"]["tip"][3] = json!([0.1, 0.0, 0.0]);
    let html = render_with("{{#figure replay}}\n", &fixture_regions(), &rep, &ro, &wallclock()).unwrap();
    let start = html.find("id=\"replay-data\">").unwrap() + "id=\"replay-data\">".len();
    let data = &html[start..start + html[start..].find("</script>").unwrap()];
    assert!(!data.contains('<') && data.starts_with('{') && data.ends_with('}'), "{data}");
}

#[test]
fn the_chapter_pastes_no_code_and_prints_no_exercise_answers() {
    let md = chapter();
    let mut in_fence = false;
    for (n, line) in md.lines().enumerate() {
        let t = line.trim_start();
        if t.starts_with("```") {
            if !in_fence {
                assert!(
                    t == "```sh" || t == "```console",
                    "line {}: only shell commands may be fenced: {t}",
                    n + 1
                );
            }
            in_fence = !in_fence;
            continue;
        }
        if in_fence {
            assert!(t.starts_with("course-check "), "line {}: fenced lines are commands: {t}", n + 1);
        }
        assert!(
            !line.starts_with("    ")
                || line.trim().is_empty()
                || !md.lines().nth(n.wrapping_sub(1)).unwrap_or("x").trim().is_empty(),
            "line {}: indented code block",
            n + 1
        );
    }
    let lower = md.to_lowercase();
    for leak in ["answer: b", "answer: c", "answer is b", "answer is c", "correct answer"] {
        assert!(!lower.contains(leak), "the page gives away an answer: {leak}");
    }
    for cmd in [
        "course-check ex1",
        "course-check ex1 --predict",
        "course-check ex2",
        "course-check ex3",
        "course-check ex3 --hint",
        "--break obs_swap",
        "course-check ch5.8",
    ] {
        assert!(md.contains(cmd), "chapter mentions {cmd}");
    }
    for gap in [
        "backlash",
        "friction",
        "latency",
        "calibration drift",
        "camera noise",
        "servo gains are an approximation",
    ] {
        assert!(lower.contains(gap), "reality-gap section names {gap}");
    }
}

#[test]
fn the_loss_curves_coincide_and_the_distances_show_how_far_inside_or_outside() {
    let html = render_fixture();
    let els = elements(&html);
    let losses = inner_html(&html, by_id(&els, "losses").unwrap());
    // Two paths with the same points: the broken run's loss lies exactly on the clean one.
    let paths: Vec<&str> = losses
        .split("<path class=\"loss-line")
        .skip(1)
        .map(|p| p.split("\"><title").next().unwrap())
        .collect();
    assert_eq!(paths.len(), 2, "{losses}");
    let d = |p: &str| p.split(" d=\"").nth(1).unwrap().to_string();
    assert_eq!(d(paths[0]), d(paths[1]));
    assert_eq!(d(paths[0]).matches(" L").count(), 39, "one point per epoch of the 40-epoch fixture");
    let text = squash(&text_of(losses));
    assert!(text.contains("same training loss at every one of the 40 epochs, to the bit"), "{text}");
    assert!(
        text.contains("clean run: clone success 1.00") && text.contains("run: clone success 0.23"),
        "{text}"
    );

    // A break that did reach training is not drawn as one line.
    let mut runs = runs();
    runs.broken.as_mut().unwrap().epoch_loss[3] *= 1.5;
    let fig = course_check::page::lessons::losses_figure(&runs);
    assert!(fig.contains("trained DIFFERENT losses"), "{fig}");

    let dist = inner_html(&html, by_id(&els, "distances").unwrap());
    for policy in ["clone", "obs_swap_clone", "noop", "random", "expert"] {
        assert!(dist.contains(&format!("data-policy=\"{policy}\"")), "{policy}");
    }
    assert_eq!(dist.matches("class=\"dist-dot\"").count(), 5 * 30, "30 held-out episodes per policy");
    assert!(dist.contains("class=\"tol-line\"") && dist.contains("tolerance 0.08 m"));
    let text = squash(&text_of(dist));
    assert!(text.contains("clone: 30 of 30 inside"), "{text}");
    assert!(text.contains("no-op: 0 of 30 inside"), "{text}");
}

#[test]
fn the_lesson_figures_need_the_runs_and_say_so() {
    let report = serde_json::from_value(report()).unwrap();
    let rollouts = serde_json::from_value(rollouts()).unwrap();
    let e = course_check::page::render(&course_check::page::PageInput {
        chapter: &the_chapter(),
        chapter_md: "# T\n\n{{#figure losses}}\n",
        regions: &fixture_regions(),
        report: &report,
        rollouts: &rollouts,
        wallclock: &[],
        runs: None,
    })
    .unwrap_err()
    .to_string();
    assert!(e.contains("chapter.md:3: {{#figure losses}} needs the first seed's metrics.json"), "{e}");
    assert!(e.ends_with("run `course-check check ch5.8` first"), "{e}");
}

/// Another chapter, as data: its own id, title, stages, tiers. Nothing in the page knows it.
fn other_chapter(stages: usize) -> course_check::chapter::Chapter {
    let mut ch = the_chapter();
    ch.id = "ch0.1".into();
    ch.title = "Mini".into();
    ch.stages = (0..stages)
        .map(|i| course_check::chapter::LoopStage {
            name: format!("Stage{i}"),
            what: format!("does <{i}>"),
            region: "train".into(),
        })
        .collect();
    ch.tiers = vec![course_check::chapter::Tier {
        id: "pi".into(),
        label: "Raspberry Pi 5".into(),
        device: Default::default(),
    }];
    ch
}

#[test]
fn the_loop_tiers_and_colophon_come_from_the_chapter() {
    let md = "# Mini\n\n{{#region train}}\n\n{{#figure loop}}\n\n{{#figure replay}}\n\n{{#wallclock}}\n\n{{#colophon}}\n";
    let mut rep = report();
    rep["chapter"] = json!("ch0.1");
    for n in [1, 3, 7] {
        let ch = other_chapter(n);
        let csv = "tier,wall_seconds,date,commit,cpu,cores\npi,61,2026-03-01,c0ffee,Cortex-A76,4\n";
        let html = render_in(&ch, md, &fixture_regions(), &rep, &rollouts(), csv).unwrap();
        let els = elements(&html);
        let lp = inner_html(&html, by_id(&els, "loop").unwrap());
        assert_eq!(lp.matches("<li>").count(), n, "{lp}");
        assert!(lp.contains(&format!("aria-label=\"The loop in {n} stage")), "{lp}");
        // Each stage links to its region; text from chapter.toml is escaped.
        assert_eq!(lp.matches("<a href=\"#region-train\">").count(), n, "{lp}");
        assert!(lp.contains("<a href=\"#region-train\">Stage0</a>") && lp.contains("does &lt;0&gt;"));
        // The chapter's tiers, and only them: another chapter's tier is an error, not a row.
        let tiers: Vec<&str> =
            els.iter().filter(|e| e.name == "tr").filter_map(|e| e.attr("data-tier")).collect();
        assert_eq!(tiers, ["pi"]);
        assert!(html.contains("Raspberry Pi 5") && html.contains("1 min 01 s"));
        let e = render_in(&ch, md, &fixture_regions(), &rep, &rollouts(), &wallclock()).unwrap_err();
        assert_eq!(
            e.to_string(),
            "wallclock.csv:2: tier 'cpu-laptop' is not one of the chapter's tiers (pi)"
        );
        let colophon = squash(&text_of(inner_html(&html, by_id(&els, "colophon-body").unwrap())));
        assert!(
            colophon
                .starts_with("Rendered by course-check page ch0.1 from chapters/ch5.8_real_loop/chapter.md"),
            "{colophon}"
        );
        assert!(!html.replace("chapters/ch5.8_real_loop", "").contains("ch5.8"), "no other chapter's id");
    }
    // A stage naming a region no source defines, or one the page does not show, is refused:
    // the figure would lose that stage's link and still say each stage links to its code.
    let csv = "tier,wall_seconds,date,commit,cpu,cores\n";
    let mut ch = other_chapter(2);
    ch.stages[1].region = "trian".into();
    let e = render_in(&ch, md, &fixture_regions(), &rep, &rollouts(), csv).unwrap_err().to_string();
    assert!(
        e.ends_with(
            "chapter.toml: loop stage 'Stage1' links to region 'trian', which no source file defines"
        ),
        "{e}"
    );
    let shown_elsewhere = fixture_regions().iter().map(|r| r.name.clone()).find(|n| n != "train").unwrap();
    ch.stages[1].region = shown_elsewhere.clone();
    let e = render_in(&ch, md, &fixture_regions(), &rep, &rollouts(), csv).unwrap_err().to_string();
    assert!(e.contains(&format!("links to region '{shown_elsewhere}', which ")), "{e}");
    assert!(e.ends_with(&format!("does not show; add {{{{#region {shown_elsewhere}}}}} there")), "{e}");
    // The replay's clock is the chapter's frame rate.
    let mut ch = other_chapter(1);
    ch.fps = 25;
    let html = render_in(
        &ch,
        md,
        &fixture_regions(),
        &rep,
        &rollouts(),
        "tier,wall_seconds,date,commit,cpu,cores\n",
    )
    .unwrap();
    assert!(html.contains("\"hz\":25"), "frame rate from chapter.toml");
}

#[test]
fn nothing_under_src_page_names_a_chapter() {
    fn walk(dir: &std::path::Path, out: &mut Vec<std::path::PathBuf>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() { walk(&p, out) } else { out.push(p) }
        }
    }
    let mut files = Vec::new();
    walk(&manifest_dir().join("src/page"), &mut files);
    assert!(files.len() >= 8, "{files:?}");
    for f in files {
        let text = std::fs::read_to_string(&f).unwrap();
        assert!(!text.contains("ch5.8"), "{} names chapter ch5.8", f.display());
    }
}

/// A course root with one chapter (ch0.1) whose sources are the fixtures', and a report
/// folder as `check` leaves it.
fn course_with_report() -> (tempfile::TempDir, course_check::chapter::Chapter) {
    let root = tempfile::tempdir().unwrap();
    let r = root.path();
    let dir = r.join("chapters/ch0.1_mini");
    std::fs::create_dir_all(&dir).unwrap();
    let toml = std::fs::read_to_string(manifest_dir().join("chapters/ch5.8_real_loop/chapter.toml"))
        .unwrap()
        .replace("id = \"ch5.8\"", "id = \"ch0.1\"")
        .replace("title = \"The Real Loop\"", "title = \"Mini\"");
    std::fs::write(dir.join("chapter.toml"), toml).unwrap();
    std::fs::write(
        dir.join("chapter.md"),
        "# Mini\n\n{{#region train}}\n\n{{#figure replay}}\n\n{{#figure losses}}\n\n{{#wallclock}}\n",
    )
    .unwrap();
    std::fs::write(dir.join("wallclock.csv"), wallclock()).unwrap();
    std::fs::create_dir_all(r.join("src")).unwrap();
    for e in std::fs::read_dir(fixtures().join("src")).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(&p, r.join("src").join(p.file_name().unwrap())).unwrap();
    }
    let out = r.join("out/ch0.1");
    for (dir, file, from) in [
        ("", "report.json", "report.json"),
        ("seed-0", "rollouts.json", "rollouts.json"),
        ("seed-0", "metrics.json", "metrics-clean.json"),
        ("seed-0-obs_swap", "metrics.json", "metrics-obs_swap.json"),
    ] {
        std::fs::create_dir_all(out.join(dir)).unwrap();
        std::fs::copy(fixtures().join(from), out.join(dir).join(file)).unwrap();
    }
    let ch = course_check::chapter::find(r, "ch0.1").unwrap();
    (root, ch)
}

#[test]
fn build_reads_the_report_folder_and_writes_the_page_whole() {
    let (root, ch) = course_with_report();
    let (site, report_dir) = (root.path().join("site"), ch.report_dir());
    let path = course_check::page::build(&ch, &site, &report_dir).unwrap();
    assert_eq!(path, site.join("ch0.1.html"));
    let html = std::fs::read_to_string(&path).unwrap();
    assert!(html.contains("data-region=\"train\"") && html.contains("id=\"losses\""));
    assert!(html.contains("<title>Mini</title>"));
    // Written again over its own page; never over somebody's file of that name (before:
    // `page --out ~/Documents` replaced any ch0.1.html there).
    assert_eq!(course_check::page::build(&ch, &site, &report_dir).unwrap(), path);
    let theirs = root.path().join("theirs");
    std::fs::create_dir_all(&theirs).unwrap();
    std::fs::write(theirs.join("ch0.1.html"), "<html>my notes</html>").unwrap();
    let e = course_check::page::build(&ch, &theirs, &report_dir).unwrap_err().to_string();
    assert!(e.ends_with("ch0.1.html exists and is not a page course-check wrote; refusing to overwrite it (give another --out)"), "{e}");
    assert_eq!(std::fs::read_to_string(theirs.join("ch0.1.html")).unwrap(), "<html>my notes</html>");

    // A broken report: one line naming the file (from the course root), line and column;
    // the page already there is kept.
    let report = report_dir.join("report.json");
    let text = std::fs::read_to_string(&report).unwrap().replacen("\"tier\"", "\"teir\"", 1);
    std::fs::write(&report, text).unwrap();
    let e = course_check::page::build(&ch, &site, &report_dir).unwrap_err().to_string();
    let (_, msg) = serde_err(&e, "out/ch0.1/report.json");
    assert_eq!(msg, "missing field `tier`");
    assert_eq!(std::fs::read_to_string(&path).unwrap(), html, "the previous page is intact");

    // No report at all: what to run.
    std::fs::remove_file(&report).unwrap();
    let e = format!("{:#}", course_check::page::build(&ch, &site, &report_dir).unwrap_err());
    assert!(e.starts_with("cannot read out/ch0.1/report.json; run `course-check check ch0.1` first"), "{e}");

    // metrics.json is read with the writer's type too.
    let (root, ch) = course_with_report();
    let metrics = ch.report_dir().join("seed-0-obs_swap/metrics.json");
    let mut m: Value = serde_json::from_str(&std::fs::read_to_string(&metrics).unwrap()).unwrap();
    m.as_object_mut().unwrap().remove("epoch_loss");
    std::fs::write(&metrics, serde_json::to_string_pretty(&m).unwrap()).unwrap();
    let e = course_check::page::build(&ch, &root.path().join("site"), &ch.report_dir()).unwrap_err();
    assert_eq!(
        serde_err(&e.to_string(), "out/ch0.1/seed-0-obs_swap/metrics.json").1,
        "missing field `epoch_loss`"
    );

    // A bad wallclock.csv names itself and its line.
    let (root, ch) = course_with_report();
    std::fs::write(ch.wallclock_path(), "tier,wall_seconds,date,commit,cpu,cores\nt4,1,d,c,x,many\n")
        .unwrap();
    let e = course_check::page::build(&ch, &root.path().join("site"), &ch.report_dir()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "chapters/ch0.1_mini/wallclock.csv:2: cores 'many' is not a whole number of cores"
    );
}
