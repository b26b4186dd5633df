//! The chapter's directives: `{{#...}}` paragraphs found with the markdown parser itself, so
//! a `{{#` inside code is text and a directive glued to prose or inside raw HTML is an error,
//! not a silent miss.

use std::collections::BTreeMap;

use anyhow::{Result, bail};
use pulldown_cmark::{Event, Options, Parser, Tag, TagEnd};

use crate::regions::valid_name;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FigureKind {
    Replay,
    Rates,
    Loop,
    Losses,
    Distances,
}

impl FigureKind {
    fn name(self) -> &'static str {
        match self {
            FigureKind::Replay => "replay",
            FigureKind::Rates => "rates",
            FigureKind::Loop => "loop",
            FigureKind::Losses => "losses",
            FigureKind::Distances => "distances",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Directive {
    Region(String),
    Claim(String),
    Figure(FigureKind),
    Wallclock,
    Colophon,
}

impl Directive {
    /// Each directive may appear once: its HTML carries fixed ids.
    pub(super) fn key(&self) -> String {
        match self {
            Directive::Region(n) => format!("{{{{#region {n}}}}}"),
            Directive::Claim(n) => format!("{{{{#claim {n}}}}}"),
            Directive::Figure(k) => format!("{{{{#figure {}}}}}", k.name()),
            Directive::Wallclock => "{{#wallclock}}".into(),
            Directive::Colophon => "{{#colophon}}".into(),
        }
    }
}

/// A directive and the 1-based chapter line it is on.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Located {
    pub line: usize,
    pub directive: Directive,
}

const KNOWN: &str = "{{#region NAME}}, {{#claim ID}}, {{#figure replay|rates|loop|losses|distances}}, {{#wallclock}}, {{#colophon}}";

fn parse_directive(src: &str) -> Result<Directive, String> {
    let inner = src
        .strip_prefix("{{#")
        .and_then(|r| r.strip_suffix("}}"))
        .ok_or_else(|| format!("malformed directive '{src}' (known: {KNOWN})"))?;
    let parts: Vec<&str> = inner.split_whitespace().collect();
    match parts.as_slice() {
        ["region", name] if valid_name(name) => Ok(Directive::Region(name.to_string())),
        ["region", name] => {
            Err(format!("invalid region name '{name}' in '{src}' (use a-z, 0-9, '_' and '-')"))
        }
        ["region", ..] => Err(format!("'{src}': write {{{{#region NAME}}}} with one name")),
        ["claim", id] => Ok(Directive::Claim(id.to_string())),
        ["claim", ..] => Err(format!("'{src}': write {{{{#claim ID}}}} with one id")),
        ["figure", "replay"] => Ok(Directive::Figure(FigureKind::Replay)),
        ["figure", "rates"] => Ok(Directive::Figure(FigureKind::Rates)),
        ["figure", "loop"] => Ok(Directive::Figure(FigureKind::Loop)),
        ["figure", "losses"] => Ok(Directive::Figure(FigureKind::Losses)),
        ["figure", "distances"] => Ok(Directive::Figure(FigureKind::Distances)),
        ["figure", ..] => {
            Err(format!("unknown figure in '{src}' (known: replay, rates, loop, losses, distances)"))
        }
        ["wallclock"] => Ok(Directive::Wallclock),
        ["colophon"] => Ok(Directive::Colophon),
        _ => Err(format!("unknown directive '{src}' (known: {KNOWN})")),
    }
}

pub(super) fn options() -> Options {
    Options::ENABLE_TABLES | Options::ENABLE_STRIKETHROUGH
}

fn line_of(md: &str, byte: usize) -> usize {
    md[..byte].bytes().filter(|b| *b == b'\n').count() + 1
}

/// What [`scan`] found: directive paragraphs and the problems, each with its chapter line.
#[derive(Default)]
pub(super) struct Scan {
    /// Directive paragraphs, keyed by the byte where their paragraph starts; each directive
    /// once (a repeat is an error, not found again).
    pub found: Vec<(usize, Located)>,
    pub errors: Vec<(usize, String)>,
}

/// Problems as the page reports them: one line each, `ORIGIN:LINE: what`, in line order.
pub(super) fn error_lines(errors: &[(usize, String)], origin: &str) -> Vec<String> {
    let mut errors = errors.to_vec();
    errors.sort();
    errors.iter().map(|(n, e)| format!("{origin}:{n}: {e}")).collect()
}

/// Finds directives with the markdown parser itself, so a `{{#` inside a code block or code
/// span is text, and a directive glued to prose (same paragraph), inside an HTML block or
/// tag, or used a second time is an error, not a silent miss.
pub(super) fn scan(md: &str) -> Scan {
    let mut out = Scan::default();
    let mut in_code = false;
    let mut in_directive = false;
    // The line an HTML block opens on, while inside one.
    let mut html_block: Option<usize> = None;
    let mut first_use: BTreeMap<String, usize> = BTreeMap::new();
    for (ev, range) in Parser::new_ext(md, options()).into_offset_iter() {
        match &ev {
            Event::Start(Tag::CodeBlock(_)) => in_code = true,
            Event::End(TagEnd::CodeBlock) => in_code = false,
            Event::Start(Tag::HtmlBlock) => html_block = Some(line_of(md, range.start)),
            Event::End(TagEnd::HtmlBlock) => html_block = None,
            Event::Start(Tag::Paragraph) => {
                let src = md[range.clone()].trim();
                if src.starts_with("{{#") && !src.contains('\n') {
                    in_directive = true;
                    let line = line_of(md, range.start);
                    match parse_directive(src) {
                        Ok(directive) => match first_use.get(&directive.key()) {
                            Some(prev) => out.errors.push((
                                line,
                                format!(
                                    "{} is already used at line {prev}; each directive may appear once",
                                    directive.key()
                                ),
                            )),
                            None => {
                                first_use.insert(directive.key(), line);
                                out.found.push((range.start, Located { line, directive }));
                            }
                        },
                        Err(e) => out.errors.push((line, e)),
                    }
                }
            }
            Event::End(TagEnd::Paragraph) => in_directive = false,
            // The page shows the chapter's raw HTML as text, so a directive in it would be
            // printed, not expanded.
            Event::Html(t) if t.contains("{{#") => {
                let line = line_of(md, range.start);
                let opened = html_block.unwrap_or(line);
                out.errors.push((
                    line,
                    format!(
                        "a directive cannot sit inside an HTML block (opened at line {opened}); close the block \
first: end it (a blank line ends a <div> block) and give the directive its own paragraph"
                    ),
                ));
            }
            Event::InlineHtml(t) if t.contains("{{#") => {
                out.errors.push((
                    line_of(md, range.start),
                    "a directive cannot sit inside an HTML tag; give it its own paragraph (blank line before and after)"
                        .into(),
                ));
            }
            Event::Text(t) if !in_code && !in_directive && t.contains("{{#") => {
                out.errors.push((
                    line_of(md, range.start),
                    "a directive must stand alone in its own paragraph (blank line before and after)".into(),
                ));
            }
            // `{{ #claim x }}` was printed as text and its card silently left out.
            Event::Text(t) if !in_code && !in_directive && spaced_directive(t) => {
                out.errors.push((
                    line_of(md, range.start),
                    "'{{ #' is not a directive: write {{#name ...}} with no space after '{{'".into(),
                ));
            }
            _ => {}
        }
    }
    out
}

/// `{{`, whitespace, then `#`: a directive typed with a space after its braces.
fn spaced_directive(t: &str) -> bool {
    t.match_indices("{{").any(|(i, _)| {
        let rest = &t[i + 2..];
        rest.starts_with(char::is_whitespace) && rest.trim_start().starts_with('#')
    })
}

/// The well-formed directives of a chapter, in order, each once. Malformed, misplaced and
/// repeated ones are skipped here and reported by [`super::render`] and [`region_refs`].
pub fn directives(chapter_md: &str) -> Vec<Located> {
    scan(chapter_md).found.into_iter().map(|(_, l)| l).collect()
}

/// The region names a chapter includes with `{{#region NAME}}`, in order. The region lock
/// check reads them through the renderer's own scanner, and refuses a chapter.md the page
/// would refuse for its directives (`origin` names it), so the regions it locks are the ones
/// the page shows: a directive the page cannot place (in an HTML block, glued to prose,
/// malformed, repeated) is an error in both, never a region one shows and the other skips.
pub fn region_refs(chapter_md: &str, origin: &str) -> Result<Vec<String>> {
    let scanned = scan(chapter_md);
    if !scanned.errors.is_empty() {
        bail!("{}", error_lines(&scanned.errors, origin).join("\n"));
    }
    Ok(scanned
        .found
        .into_iter()
        .filter_map(|(_, l)| match l.directive {
            Directive::Region(name) => Some(name),
            _ => None,
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_directive_parses_and_names_what_it_knows_when_it_does_not() {
        assert_eq!(parse_directive("{{#region train}}"), Ok(Directive::Region("train".into())));
        assert_eq!(
            parse_directive("{{#picture x}}"),
            Err("unknown directive '{{#picture x}}' (known: {{#region NAME}}, {{#claim ID}}, \
{{#figure replay|rates|loop|losses|distances}}, {{#wallclock}}, {{#colophon}})"
                .into())
        );
        assert_eq!(parse_directive("{{#claim  direction }}"), Ok(Directive::Claim("direction".into())));
        assert_eq!(parse_directive("{{#figure loop}}"), Ok(Directive::Figure(FigureKind::Loop)));
        assert_eq!(parse_directive("{{#wallclock}}"), Ok(Directive::Wallclock));
        assert!(parse_directive("{{#region Train}}").unwrap_err().contains("invalid region name 'Train'"));
        assert!(parse_directive("{{#region a b}}").unwrap_err().contains("with one name"));
        assert!(parse_directive("{{#figure pie}}").unwrap_err().starts_with("unknown figure"));
        assert!(parse_directive("{{#colophon").unwrap_err().starts_with("malformed directive"));
    }

    #[test]
    fn the_scanner_reads_lines_and_skips_code() {
        let md = "# T\n\n{{#region fetch}}\n\n```text\n{{#region nope}}\n```\n\nSee `{{#claim x}}`.\n\n{{#figure rates}}\n";
        let found = directives(md);
        assert_eq!(
            found,
            [
                Located { line: 3, directive: Directive::Region("fetch".into()) },
                Located { line: 11, directive: Directive::Figure(FigureKind::Rates) },
            ]
        );
        let glued = scan("Prose right here\n{{#region fetch}}\n");
        assert!(glued.found.is_empty());
        assert_eq!(glued.errors.len(), 1);
        assert_eq!(glued.errors[0].0, 2);
    }

    #[test]
    fn region_refs_lists_the_regions_in_order_and_refuses_what_the_page_refuses() {
        let md = "{{#region env}}\n\n{{#claim c}}\n\n{{#region fetch}}\n";
        assert_eq!(region_refs(md, "ch.md").unwrap(), ["env", "fetch"]);
        assert!(region_refs("no directives", "ch.md").unwrap().is_empty());
        let e = region_refs("{{#region env}}\n\n{{#region env}}\n\n{{#region Bad}}\n", "ch.md").unwrap_err();
        assert_eq!(
            e.to_string(),
            "ch.md:3: {{#region env}} is already used at line 1; each directive may appear once\n\
ch.md:5: invalid region name 'Bad' in '{{#region Bad}}' (use a-z, 0-9, '_' and '-')"
        );
    }

    #[test]
    fn a_directive_inside_raw_html_is_an_error_not_text() {
        let html_block = "# T\n\n<div class=\"note\">\n{{#region train}}\n</div>\n";
        let s = scan(html_block);
        assert!(s.found.is_empty());
        assert_eq!(
            error_lines(&s.errors, "ch.md"),
            [
                "ch.md:4: a directive cannot sit inside an HTML block (opened at line 3); close the block first: \
end it (a blank line ends a <div> block) and give the directive its own paragraph"
            ]
        );
        assert!(region_refs(html_block, "ch.md").unwrap_err().to_string().starts_with("ch.md:4: "));
        // On the block's first line, in a comment, in a <pre> block: the same error.
        for md in [
            "<div>{{#region train}}</div>\n",
            "<!--\n{{#claim c}}\n-->\n",
            "<pre>\n\n{{#colophon}}\n</pre>\n",
        ] {
            let s = scan(md);
            assert!(s.found.is_empty() && s.errors.len() == 1, "{md:?}");
            assert!(s.errors[0].1.contains("inside an HTML block"), "{md:?}: {:?}", s.errors);
        }
        // Inline HTML around a directive.
        let s = scan("Look <span title=\"{{#region train}}\">here</span>.\n");
        assert_eq!(s.errors.len(), 1, "{:?}", s.errors);
        assert!(s.errors[0].1.contains("inside an HTML tag"));
        // Closed with a blank line, the block is text and the directive is a directive.
        let ok = scan("<div class=\"note\">\n\n{{#region train}}\n\n</div>\n");
        assert!(ok.errors.is_empty(), "{:?}", ok.errors);
        assert_eq!(ok.found[0].1, Located { line: 3, directive: Directive::Region("train".into()) });
    }
}
