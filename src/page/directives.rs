//! The chapter's directives: `{{#...}}` paragraphs found with the markdown parser itself, so
//! a `{{#` inside code is text and a directive glued to prose is an error, not a silent miss.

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
    /// Directive paragraphs, keyed by the byte where their paragraph starts.
    pub found: Vec<(usize, Located)>,
    pub errors: Vec<(usize, String)>,
}

/// Finds directives with the markdown parser itself, so a `{{#` inside a code block or code
/// span is text, and a directive glued to prose (same paragraph) is an error, not a silent miss.
pub(super) fn scan(md: &str) -> Scan {
    let mut out = Scan::default();
    let mut in_code = false;
    let mut in_directive = false;
    for (ev, range) in Parser::new_ext(md, options()).into_offset_iter() {
        match &ev {
            Event::Start(Tag::CodeBlock(_)) => in_code = true,
            Event::End(TagEnd::CodeBlock) => in_code = false,
            Event::Start(Tag::Paragraph) => {
                let src = md[range.clone()].trim();
                if src.starts_with("{{#") && !src.contains('\n') {
                    in_directive = true;
                    let line = line_of(md, range.start);
                    match parse_directive(src) {
                        Ok(directive) => out.found.push((range.start, Located { line, directive })),
                        Err(e) => out.errors.push((line, e)),
                    }
                }
            }
            Event::End(TagEnd::Paragraph) => in_directive = false,
            Event::Text(t) if !in_code && !in_directive && t.contains("{{#") => {
                out.errors.push((
                    line_of(md, range.start),
                    "a directive must stand alone in its own paragraph (blank line before and after)".into(),
                ));
            }
            _ => {}
        }
    }
    out
}

/// The well-formed directives of a chapter, in order. Malformed ones are skipped here and
/// reported by [`super::render`].
pub fn directives(chapter_md: &str) -> Vec<Located> {
    scan(chapter_md).found.into_iter().map(|(_, l)| l).collect()
}

/// The region names a chapter includes with `{{#region NAME}}`, in order of first use. The
/// region lock check reads them through the renderer's own scanner, so the two cannot
/// disagree; malformed directives are left for [`super::render`] to report.
pub fn region_refs(chapter_md: &str) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for d in directives(chapter_md) {
        if let Directive::Region(name) = d.directive
            && !names.contains(&name)
        {
            names.push(name);
        }
    }
    names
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
    fn region_refs_lists_each_region_once_in_order_of_first_use() {
        let md =
            "{{#region env}}\n\n{{#region fetch}}\n\n{{#region env}}\n\n{{#region Bad}}\n\n{{#claim c}}\n";
        assert_eq!(region_refs(md), ["env", "fetch"]);
        assert!(region_refs("no directives").is_empty());
    }
}
