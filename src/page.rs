//! The chapter page: one self-contained HTML file rendered from the chapter's markdown, the
//! code regions it includes, and the measured run (`report.json`, `rollouts.json`,
//! `wallclock.csv`).
//!
//! The markdown never holds code or measured numbers. It holds directives, each alone in its
//! own paragraph, which this module expands:
//!
//! - `{{#region NAME}}`: a code panel with the region's exact bytes, file:lines, fingerprint;
//! - `{{#claim ID}}`: a claim from the report with its statement, figures and verdict;
//! - `{{#figure replay}}`, `{{#figure rates}}`, `{{#figure loop}}`;
//! - `{{#wallclock}}` and `{{#colophon}}`.
//!
//! Everything is inline (CSS, JS, SVG): the page works from a file:// URL with no network,
//! and reads fully with JavaScript off (a static poster stands in for the interactive replay).

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use anyhow::{Result, anyhow, bail};
use pulldown_cmark::{CowStr, Event, HeadingLevel, Options, Parser, Tag, TagEnd};
use serde_json::Value;

use crate::regions::{Region, fingerprint, valid_name};

/// Everything the page is rendered from; the caller reads the files.
pub struct PageInput<'a> {
    pub chapter_md: &'a str,
    /// Only for error messages (`chapters/ch5.8_real_loop/chapter.md:12: ...`).
    pub chapter_path: &'a str,
    pub regions: &'a [Region],
    pub report: &'a Value,
    /// The rollouts of held-out episode 0 of seed 0: the clone and the obs_swap clone.
    pub rollouts: &'a Value,
    pub wallclock_csv: &'a str,
    /// The first seed's clean and `--break obs_swap` runs, for the loss and distance figures.
    pub runs: Option<&'a crate::figures::Runs>,
}

/// Hardware tiers the wall-clock table always lists, in order, with their display names.
pub const TIERS: [(&str, &str); 4] = [
    ("cpu-laptop", "CPU laptop"),
    ("mps", "Apple silicon (MPS)"),
    ("t4", "NVIDIA T4"),
    ("4090", "NVIDIA RTX 4090"),
];

/// Control rate of the environment; turns a frame index into seconds for the readout.
const CONTROL_HZ: f64 = 10.0;
/// Half the box's footprint side (the box is 0.04 m x 0.04 m seen from above).
const BOX_HALF: f64 = 0.02;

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
    fn key(&self) -> String {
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

fn options() -> Options {
    Options::ENABLE_TABLES | Options::ENABLE_STRIKETHROUGH
}

fn line_of(md: &str, byte: usize) -> usize {
    md[..byte].bytes().filter(|b| *b == b'\n').count() + 1
}

#[derive(Default)]
struct Scan {
    /// Directive paragraphs, keyed by the byte where their paragraph starts.
    found: Vec<(usize, Located)>,
    errors: Vec<(usize, String)>,
}

/// Finds directives with the markdown parser itself, so a `{{#` inside a code block or code
/// span is text, and a directive glued to prose (same paragraph) is an error, not a silent miss.
fn scan(md: &str) -> Scan {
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
/// reported by [`render`].
pub fn directives(chapter_md: &str) -> Vec<Located> {
    scan(chapter_md).found.into_iter().map(|(_, l)| l).collect()
}

// ---------------------------------------------------------------------------------------------
// Inputs: typed views of report.json, rollouts.json and wallclock.csv, with errors that name
// the file and the JSON path of what is missing.

struct Node<'a> {
    v: &'a Value,
    file: &'static str,
    path: String,
}

fn describe(v: &Value) -> String {
    match v {
        Value::Null => "null".into(),
        Value::Bool(b) => format!("{b}"),
        Value::Number(n) => format!("the number {n}"),
        Value::String(s) => format!("the string {s:?}"),
        Value::Array(a) => format!("an array of {}", a.len()),
        Value::Object(_) => "an object".into(),
    }
}

impl<'a> Node<'a> {
    fn root(v: &'a Value, file: &'static str) -> Self {
        Node { v, file, path: String::new() }
    }

    fn err(&self, what: &str) -> anyhow::Error {
        let at = if self.path.is_empty() { "(top level)" } else { &self.path };
        anyhow!("{}: {at}: {what}", self.file)
    }

    fn child_path(&self, key: &str) -> String {
        if self.path.is_empty() { key.to_string() } else { format!("{}.{key}", self.path) }
    }

    /// A required key; null counts as missing.
    fn key(&self, key: &str) -> Result<Node<'a>> {
        let Value::Object(map) = self.v else {
            return Err(self.err(&format!("expected an object, found {}", describe(self.v))));
        };
        let path = self.child_path(key);
        match map.get(key) {
            Some(v) if !v.is_null() => Ok(Node { v, file: self.file, path }),
            _ => Err(anyhow!("{}: {path}: missing", self.file)),
        }
    }

    fn opt(&self, key: &str) -> Option<Node<'a>> {
        match self.v.get(key) {
            Some(v) if !v.is_null() => Some(Node { v, file: self.file, path: self.child_path(key) }),
            _ => None,
        }
    }

    fn items(&self) -> Result<Vec<Node<'a>>> {
        let Value::Array(a) = self.v else {
            return Err(self.err(&format!("expected an array, found {}", describe(self.v))));
        };
        Ok(a.iter()
            .enumerate()
            .map(|(i, v)| Node { v, file: self.file, path: format!("{}[{i}]", self.path) })
            .collect())
    }

    fn f64(&self) -> Result<f64> {
        self.v.as_f64().ok_or_else(|| self.err(&format!("expected a number, found {}", describe(self.v))))
    }

    fn rate(&self) -> Result<f64> {
        let r = self.f64()?;
        if (0.0..=1.0).contains(&r) {
            Ok(r)
        } else {
            Err(self.err(&format!("expected a success rate in [0, 1], found {r}")))
        }
    }

    fn i64(&self) -> Result<i64> {
        self.v.as_i64().ok_or_else(|| self.err(&format!("expected an integer, found {}", describe(self.v))))
    }

    fn str(&self) -> Result<&'a str> {
        self.v.as_str().ok_or_else(|| self.err(&format!("expected a string, found {}", describe(self.v))))
    }

    fn bool(&self) -> Result<bool> {
        self.v
            .as_bool()
            .ok_or_else(|| self.err(&format!("expected true or false, found {}", describe(self.v))))
    }

    fn opt_f64(&self, key: &str) -> Result<Option<f64>> {
        self.opt(key).map(|n| n.f64()).transpose()
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Verdict {
    Held,
    Failed,
    NotReproduced,
}

impl Verdict {
    fn slug(self) -> &'static str {
        match self {
            Verdict::Held => "held",
            Verdict::Failed => "failed",
            Verdict::NotReproduced => "not-reproduced",
        }
    }

    fn badge(self) -> &'static str {
        match self {
            Verdict::Held => "Held",
            Verdict::Failed => "Failed",
            Verdict::NotReproduced => "Not reproduced",
        }
    }

    /// What the verdict means for a reader. Only `Held` may read as a confirmation.
    fn meaning(self) -> &'static str {
        match self {
            Verdict::Held => "The checker measured this on the run the page was rendered from, and it held.",
            Verdict::Failed => {
                "The checker measured this and it did not hold on this run. Treat the statement as untrue here until the loop is fixed."
            }
            Verdict::NotReproduced => {
                "The measurement did not show what this statement predicts. Read it as an argument this run does not support; the measured figures are below."
            }
        }
    }
}

struct ClaimFigure {
    seed: Option<i64>,
    text: String,
}

struct Claim {
    id: String,
    statement: String,
    threshold: Option<String>,
    verdict: Verdict,
    figures: Vec<ClaimFigure>,
    detail: Option<String>,
    /// The seeds pooled, with intervals (the direction claim).
    pooled: Option<String>,
}

struct SeedRow {
    seed: i64,
    clone: f64,
    noop: f64,
    random: f64,
    expert: Option<f64>,
    obs_swap: Option<f64>,
    final_loss: Option<f64>,
    seconds: Vec<(String, f64)>,
}

struct Report {
    chapter: Option<String>,
    tier: String,
    passed: bool,
    seeds: Vec<i64>,
    per_seed: Vec<SeedRow>,
    claims: Vec<Claim>,
    /// Absent in reports from before intervals.
    pooled: Option<PooledIntervals>,
}

/// Held-out episodes over all seeds and each rate's 95% interval over them, keyed like
/// report.json's `pooled` (`clone_success_ci95`...).
type PooledIntervals = (i64, Vec<(String, [f64; 2])>);

impl Report {
    fn parse(v: &Value) -> Result<Report> {
        let root = Node::root(v, "report.json");
        let mut per_seed = Vec::new();
        let rows = root.key("per_seed")?;
        for row in rows.items()? {
            let clean = row.key("clean")?;
            let mut seconds = Vec::new();
            if let Some(s) = row.opt("seconds") {
                let Value::Object(map) = s.v else {
                    return Err(s.err("expected an object of stage -> seconds"));
                };
                for key in map.keys() {
                    if let Some(n) = s.opt(key) {
                        seconds.push((key.clone(), n.f64()?));
                    }
                }
            }
            per_seed.push(SeedRow {
                seed: row.key("seed")?.i64()?,
                clone: clean.key("clone")?.rate()?,
                noop: clean.key("noop")?.rate()?,
                random: clean.key("random")?.rate()?,
                expert: clean.opt("expert").map(|n| n.rate()).transpose()?,
                obs_swap: row.opt("obs_swap").and_then(|o| o.opt("clone")).map(|n| n.rate()).transpose()?,
                final_loss: row.opt_f64("final_loss")?,
                seconds,
            });
        }
        if per_seed.is_empty() {
            return Err(rows.err("has no seeds"));
        }
        let seeds = match root.opt("seeds") {
            Some(s) => s.items()?.iter().map(Node::i64).collect::<Result<_>>()?,
            None => per_seed.iter().map(|r| r.seed).collect(),
        };
        let mut claims = Vec::new();
        for c in root.key("claims")?.items()? {
            let verdict_node = c.key("verdict")?;
            let verdict = match verdict_node.str()? {
                "held" => Verdict::Held,
                "failed" => Verdict::Failed,
                "not-reproduced" => Verdict::NotReproduced,
                other => {
                    return Err(verdict_node.err(&format!(
                        "unknown verdict '{other}' (expected held, failed or not-reproduced)"
                    )));
                }
            };
            let mut figures = Vec::new();
            if let Some(fs) = c.opt("figures") {
                for f in fs.items()? {
                    figures.push(ClaimFigure {
                        seed: f.opt("seed").map(|s| s.i64()).transpose()?,
                        text: f.key("text")?.str()?.to_string(),
                    });
                }
            }
            let opt_str = |k: &str| -> Result<Option<String>> {
                c.opt(k).map(|n| n.str().map(str::to_string)).transpose()
            };
            claims.push(Claim {
                id: c.key("id")?.str()?.to_string(),
                statement: c.key("statement")?.str()?.to_string(),
                threshold: opt_str("threshold")?,
                verdict,
                figures,
                detail: opt_str("detail")?,
                pooled: c.opt("pooled").map(|p| p.key("text")?.str().map(str::to_string)).transpose()?,
            });
        }
        let pooled = match root.opt("pooled") {
            None => None,
            Some(p) => {
                let mut cis = Vec::new();
                for key in ["clone", "noop", "random", "obs_swap_clone", "expert"]
                    .map(|k| format!("{k}_success_ci95"))
                {
                    if let Some(ci) = p.opt(&key) {
                        let items = ci.items()?;
                        if items.len() != 2 {
                            return Err(ci.err("expected [lo, hi]"));
                        }
                        cis.push((key, [items[0].rate()?, items[1].rate()?]));
                    }
                }
                Some((p.key("episodes")?.i64()?, cis))
            }
        };
        Ok(Report {
            pooled,
            chapter: root.opt("chapter").map(|n| n.str().map(str::to_string)).transpose()?,
            tier: root.key("tier")?.str()?.to_string(),
            passed: root.key("passed")?.bool()?,
            seeds,
            per_seed,
            claims,
        })
    }

    fn claim(&self, id: &str) -> Option<&Claim> {
        self.claims.iter().find(|c| c.id == id)
    }
}

struct Rollout {
    tip: Vec<[f64; 3]>,
    distance: Vec<f64>,
    final_distance: f64,
    success: bool,
}

struct Rollouts {
    seed: i64,
    episode: i64,
    env_seed: i64,
    tol: f64,
    box_pos: [f64; 3],
    clone: Rollout,
    swap: Rollout,
}

fn xyz(n: &Node) -> Result<[f64; 3]> {
    let items = n.items()?;
    if items.len() != 3 {
        return Err(n.err(&format!("expected [x, y, z], found {} numbers", items.len())));
    }
    Ok([items[0].f64()?, items[1].f64()?, items[2].f64()?])
}

impl Rollouts {
    fn parse(v: &Value) -> Result<Rollouts> {
        let root = Node::root(v, "rollouts.json");
        let one = |key: &str| -> Result<Rollout> {
            let r = root.key(key)?;
            let tip_node = r.key("tip")?;
            let tip = tip_node.items()?.iter().map(xyz).collect::<Result<Vec<_>>>()?;
            let dist_node = r.key("distance")?;
            let distance = dist_node.items()?.iter().map(Node::f64).collect::<Result<Vec<_>>>()?;
            if tip.len() < 2 {
                return Err(tip_node.err("needs at least two frames"));
            }
            if distance.len() != tip.len() {
                return Err(dist_node.err(&format!(
                    "has {} entries but tip has {}",
                    distance.len(),
                    tip.len()
                )));
            }
            Ok(Rollout {
                tip,
                distance,
                final_distance: r.key("final_distance")?.f64()?,
                success: r.key("success")?.bool()?,
            })
        };
        let clone = one("clone")?;
        let swap = one("obs_swap")?;
        if clone.tip.len() != swap.tip.len() {
            return Err(root.key("obs_swap")?.key("tip")?.err(&format!(
                "has {} frames but clone.tip has {}",
                swap.tip.len(),
                clone.tip.len()
            )));
        }
        let tol_node = root.key("success_tol")?;
        let tol = tol_node.f64()?;
        if tol <= 0.0 {
            return Err(tol_node.err("must be positive"));
        }
        Ok(Rollouts {
            seed: root.opt("seed").map(|n| n.i64()).transpose()?.unwrap_or(0),
            episode: root.key("episode")?.i64()?,
            env_seed: root.key("env_seed")?.i64()?,
            tol,
            box_pos: xyz(&root.key("box")?)?,
            clone,
            swap,
        })
    }
}

struct WallRow {
    tier: String,
    seconds: f64,
    date: String,
    commit: String,
    cpu: String,
    cores: String,
}

/// Splits one CSV line; double quotes may wrap a field holding commas ("" is a quote).
fn csv_fields(line: &str) -> Result<Vec<String>, String> {
    let mut fields = Vec::new();
    let mut cur = String::new();
    let mut chars = line.chars().peekable();
    let mut quoted = false;
    while let Some(c) = chars.next() {
        match (quoted, c) {
            (true, '"') if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            (true, '"') => quoted = false,
            (false, '"') if cur.is_empty() => quoted = true,
            (false, ',') => fields.push(std::mem::take(&mut cur)),
            (_, c) => cur.push(c),
        }
    }
    if quoted {
        return Err("unterminated quoted field".into());
    }
    fields.push(cur);
    Ok(fields.into_iter().map(|f| f.trim().to_string()).collect())
}

fn parse_wallclock(csv: &str) -> Result<Vec<WallRow>> {
    const COLUMNS: [&str; 6] = ["tier", "wall_seconds", "date", "commit", "cpu", "cores"];
    let mut lines = csv.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((hn, header)) = lines.next() else {
        bail!("wallclock.csv: empty; expected the header {}", COLUMNS.join(","));
    };
    let header = csv_fields(header).map_err(|e| anyhow!("wallclock.csv:{}: {e}", hn + 1))?;
    let mut index = [0usize; 6];
    for (slot, col) in index.iter_mut().zip(COLUMNS) {
        *slot = header.iter().position(|h| h == col).ok_or_else(|| {
            anyhow!("wallclock.csv:{}: no '{col}' column (expected {})", hn + 1, COLUMNS.join(","))
        })?;
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        let n = i + 1;
        let f = csv_fields(line).map_err(|e| anyhow!("wallclock.csv:{n}: {e}"))?;
        if f.len() != header.len() {
            bail!("wallclock.csv:{n}: expected {} fields like the header, found {}", header.len(), f.len());
        }
        let seconds: f64 =
            f[index[1]].parse().ok().filter(|s: &f64| s.is_finite() && *s >= 0.0).ok_or_else(|| {
                anyhow!("wallclock.csv:{n}: wall_seconds '{}' is not a number of seconds", f[index[1]])
            })?;
        if f[index[0]].is_empty() {
            bail!("wallclock.csv:{n}: empty tier");
        }
        rows.push(WallRow {
            tier: f[index[0]].clone(),
            seconds,
            date: f[index[2]].clone(),
            commit: f[index[3]].clone(),
            cpu: f[index[4]].clone(),
            cores: f[index[5]].clone(),
        });
    }
    Ok(rows)
}

// ---------------------------------------------------------------------------------------------
// Small HTML helpers.

/// Escapes text for element content and attribute values alike.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

fn rate(r: f64) -> String {
    format!("{r:.2}")
}

/// Metres with a real minus sign, for axis labels and prose.
fn metres(v: f64, digits: usize) -> String {
    let s = format!("{:.*}", digits, v.abs());
    let zero = s.bytes().all(|b| b == b'0' || b == b'.');
    if v < 0.0 && !zero { format!("\u{2212}{s}") } else { s }
}

fn mean(xs: &[f64]) -> f64 {
    xs.iter().sum::<f64>() / xs.len() as f64
}

fn seed_list(seeds: &[i64]) -> String {
    seeds.iter().map(i64::to_string).collect::<Vec<_>>().join(", ")
}

fn duration(s: f64) -> String {
    if s < 60.0 {
        format!("{s:.1} s")
    } else {
        let total = s.round() as u64;
        format!("{} min {:02} s", total / 60, total % 60)
    }
}

/// Keeps ids unique: headings get slugs, and may not take the ids the figures rely on.
struct Ids {
    used: BTreeSet<String>,
}

impl Ids {
    fn slug(&mut self, text: &str) -> String {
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

// ---------------------------------------------------------------------------------------------
// Code panels with a small Rust highlighter (colour only: the text stays byte-exact).

const KEYWORDS: &[&str] = &[
    "as", "async", "await", "break", "const", "continue", "crate", "dyn", "else", "enum", "extern", "false",
    "fn", "for", "if", "impl", "in", "let", "loop", "match", "mod", "move", "mut", "pub", "ref", "return",
    "self", "Self", "static", "struct", "super", "trait", "true", "type", "unsafe", "use", "where", "while",
];

fn tokens(code: &str) -> Vec<(Option<&'static str>, &str)> {
    let b = code.as_bytes();
    let n = b.len();
    let mut out: Vec<(Option<&'static str>, &str)> = Vec::new();
    let mut i = 0;
    let mut plain_start = 0;
    let is_ident = |c: u8| c.is_ascii_alphanumeric() || c == b'_' || c >= 0x80;
    // Finds the end of a quoted string starting at the opening quote `q`.
    let quoted_end = |start: usize| -> usize {
        let mut j = start + 1;
        while j < n {
            match b[j] {
                b'\\' => j += 2,
                b'"' => return j + 1,
                _ => j += 1,
            }
        }
        n
    };
    while i < n {
        let c = b[i];
        let next = |k: usize| b.get(i + k).copied().unwrap_or(0);
        let (class, end): (&'static str, usize) = if c == b'/' && next(1) == b'/' {
            ("com", code[i..].find('\n').map_or(n, |k| i + k))
        } else if c == b'/' && next(1) == b'*' {
            let mut depth = 0;
            let mut j = i;
            while j < n {
                if b[j] == b'/' && b.get(j + 1) == Some(&b'*') {
                    depth += 1;
                    j += 2;
                } else if b[j] == b'*' && b.get(j + 1) == Some(&b'/') {
                    depth -= 1;
                    j += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    j += 1;
                }
            }
            ("com", j.min(n))
        } else if (c == b'r' || (c == b'b' && next(1) == b'r')) && (i == 0 || !is_ident(b[i - 1])) && {
            let k = if c == b'b' { i + 2 } else { i + 1 };
            let hashes = b[k..].iter().take_while(|&&h| h == b'#').count();
            b.get(k + hashes) == Some(&b'"')
        } {
            let k = if c == b'b' { i + 2 } else { i + 1 };
            let hashes = b[k..].iter().take_while(|&&h| h == b'#').count();
            let close = format!("\"{}", "#".repeat(hashes));
            let body = k + hashes + 1;
            ("str", code[body..].find(&close).map_or(n, |e| body + e + close.len()))
        } else if c == b'"' || (c == b'b' && next(1) == b'"' && (i == 0 || !is_ident(b[i - 1]))) {
            let q = if c == b'b' { i + 1 } else { i };
            ("str", quoted_end(q))
        } else if c == b'\'' {
            if next(1) == b'\\' {
                let e = code[i + 2..].find('\'').map_or(n, |k| i + 2 + k + 1);
                ("str", e)
            } else if let Some(ch) = code[i + 1..].chars().next()
                && code[i + 1 + ch.len_utf8()..].starts_with('\'')
            {
                ("str", i + 1 + ch.len_utf8() + 1)
            } else {
                let mut j = i + 1;
                while j < n && is_ident(b[j]) {
                    j += 1;
                }
                ("lt", j)
            }
        } else if c.is_ascii_digit() && (i == 0 || !is_ident(b[i - 1])) {
            let mut j = i;
            while j < n && (is_ident(b[j]) || (b[j] == b'.' && b.get(j + 1).is_some_and(u8::is_ascii_digit)))
            {
                j += 1;
            }
            ("num", j)
        } else if (c.is_ascii_alphabetic() || c == b'_') && (i == 0 || !is_ident(b[i - 1])) {
            let mut j = i;
            while j < n && is_ident(b[j]) {
                j += 1;
            }
            let word = &code[i..j];
            if b.get(j) == Some(&b'!') && b.get(j + 1) != Some(&b'=') {
                ("mac", j + 1)
            } else if KEYWORDS.contains(&word) {
                ("kw", j)
            } else if word.as_bytes()[0].is_ascii_uppercase() {
                ("ty", j)
            } else {
                i = j;
                continue;
            }
        } else if c == b'#' && (next(1) == b'[' || (next(1) == b'!' && next(2) == b'[')) {
            let mut depth = 0;
            let mut j = i;
            while j < n {
                match b[j] {
                    b'[' => depth += 1,
                    b']' => {
                        depth -= 1;
                        if depth == 0 {
                            j += 1;
                            break;
                        }
                    }
                    b'\n' => break,
                    _ => {}
                }
                j += 1;
            }
            ("attr", j)
        } else {
            i += 1;
            continue;
        };
        // Never split a UTF-8 character, whatever the scanners above did.
        let mut end = end.clamp(i + 1, n);
        while !code.is_char_boundary(end) {
            end += 1;
        }
        if plain_start < i {
            out.push((None, &code[plain_start..i]));
        }
        out.push((Some(class), &code[i..end]));
        i = end;
        plain_start = end;
    }
    if plain_start < n {
        out.push((None, &code[plain_start..]));
    }
    out
}

/// One `<span class="ln" data-n=..>` per source line; the number is drawn by CSS from the
/// attribute, so selecting and copying the code copies only the code.
fn highlight(code: &str, first_line: usize) -> String {
    let mut out = String::new();
    let mut line = first_line;
    let mut open = false;
    for (class, text) in tokens(code) {
        for (k, piece) in text.split('\n').enumerate() {
            if k > 0 {
                if !open {
                    let _ = write!(out, "<span class=\"ln\" data-n=\"{line}\">");
                }
                out.push_str("</span>\n");
                open = false;
                line += 1;
            }
            if piece.is_empty() {
                continue;
            }
            if !open {
                let _ = write!(out, "<span class=\"ln\" data-n=\"{line}\">");
                open = true;
            }
            match class {
                Some(c) => {
                    let _ = write!(out, "<span class=\"tok-{c}\">{}</span>", esc(piece));
                }
                None => out.push_str(&esc(piece)),
            }
        }
    }
    if open {
        out.push_str("</span>");
    }
    out
}

fn code_panel(r: &Region) -> String {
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

fn capitalised(text: &str) -> String {
    let mut chars = text.chars();
    chars.next().map(|c| c.to_uppercase().chain(chars).collect()).unwrap_or_default()
}

fn claim_card(c: &Claim) -> String {
    let v = c.verdict;
    let mut h = format!(
        "<aside class=\"claim verdict-{slug}\" id=\"claim-{id}\" data-claim=\"{id}\" data-verdict=\"{slug}\" aria-label=\"Checked claim {id}: {badge}\">\n\
<div class=\"claim-head\"><span class=\"badge badge-{slug}\">{badge}</span> <span class=\"claim-id\">claim <code>{id}</code></span></div>\n\
<p class=\"claim-statement\"><span class=\"claim-lead\">Under test:</span> {statement}</p>\n\
<p class=\"claim-meaning\">{meaning}</p>\n",
        slug = v.slug(),
        id = esc(&c.id),
        badge = v.badge(),
        statement = esc(&c.statement),
        meaning = v.meaning(),
    );
    if let Some(t) = &c.threshold {
        let _ = writeln!(h, "<p class=\"claim-check\">Checked as <code>{}</code></p>", esc(t));
    }
    if c.figures.is_empty() {
        h.push_str("<p class=\"claim-figures-none\">No measured figures were recorded for this claim.</p>\n");
    } else {
        h.push_str("<ul class=\"claim-figures\" aria-label=\"Measured figures\">\n");
        for f in &c.figures {
            match f.seed {
                Some(s) => {
                    let _ = writeln!(h, "<li><span class=\"seed\">seed {s}</span> {}</li>", esc(&f.text));
                }
                None => {
                    let _ = writeln!(h, "<li>{}</li>", esc(&f.text));
                }
            }
        }
        h.push_str("</ul>\n");
    }
    if let Some(p) = &c.pooled {
        let _ = writeln!(h, "<p class=\"claim-pooled\">{}</p>", esc(&capitalised(p)));
    }
    if let Some(d) = &c.detail {
        let _ = writeln!(h, "<p class=\"claim-detail\">{}</p>", esc(d));
    }
    h.push_str("</aside>\n");
    h
}

// ---------------------------------------------------------------------------------------------
// The replay figure: a top-down view of the tip path, robot base at the origin.

struct View {
    x0: f64,
    x1: f64,
    y0: f64,
    y1: f64,
    scale: f64,
    left: f64,
    top: f64,
    step: f64,
}

impl View {
    fn fit(r: &Rollouts) -> View {
        let mut xs = vec![0.0, r.box_pos[0] - r.tol, r.box_pos[0] + r.tol];
        let mut ys = vec![0.0, r.box_pos[1] - r.tol, r.box_pos[1] + r.tol];
        for t in r.clone.tip.iter().chain(&r.swap.tip) {
            xs.push(t[0]);
            ys.push(t[1]);
        }
        let lo = |v: &[f64]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = |v: &[f64]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let span = (hi(&xs) - lo(&xs)).max(hi(&ys) - lo(&ys));
        let step = if span <= 0.6 {
            0.05
        } else if span <= 1.2 {
            0.1
        } else {
            0.25
        };
        // Pad a little, then snap outwards to whole ticks so the frame ends on a label.
        let snap_lo = |v: f64| ((v - 0.015) / step).floor() * step;
        let snap_hi = |v: f64| ((v + 0.015) / step).ceil() * step;
        let (x0, x1) = (snap_lo(lo(&xs)), snap_hi(hi(&xs)));
        let (y0, y1) = (snap_lo(lo(&ys)), snap_hi(hi(&ys)));
        // One scale for both axes: the tolerance circle must look like a circle.
        let scale = (520.0 / (x1 - x0)).min(420.0 / (y1 - y0));
        View { x0, x1, y0, y1, scale, left: 64.0, top: 16.0, step }
    }

    fn width(&self) -> f64 {
        self.left + (self.x1 - self.x0) * self.scale + 24.0
    }

    fn height(&self) -> f64 {
        self.top + (self.y1 - self.y0) * self.scale + 48.0
    }

    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        (self.left + (x - self.x0) * self.scale, self.top + (self.y1 - y) * self.scale)
    }

    fn path(&self, tip: &[[f64; 3]]) -> String {
        let mut d = String::new();
        for (i, t) in tip.iter().enumerate() {
            let (x, y) = self.px(t[0], t[1]);
            let _ = write!(d, "{}{x:.1} {y:.1}", if i == 0 { "M" } else { " L" });
        }
        d
    }

    fn ticks(&self, from: f64, to: f64) -> Vec<f64> {
        let n = ((to - from) / self.step).round() as i64;
        (0..=n).map(|k| from + k as f64 * self.step).collect()
    }

    /// Grid, axes with tick labels in metres, robot base, box and tolerance circle.
    fn scene(&self, r: &Rollouts) -> String {
        let mut s = String::new();
        let (l, t) = (self.left, self.top);
        let (rgt, bot) = self.px(self.x1, self.y0);
        s.push_str("<g class=\"grid\">");
        for x in self.ticks(self.x0, self.x1) {
            let (px, _) = self.px(x, 0.0);
            let _ = write!(s, "<line x1=\"{px:.1}\" y1=\"{t:.1}\" x2=\"{px:.1}\" y2=\"{bot:.1}\"/>");
        }
        for y in self.ticks(self.y0, self.y1) {
            let (_, py) = self.px(0.0, y);
            let _ = write!(s, "<line x1=\"{l:.1}\" y1=\"{py:.1}\" x2=\"{rgt:.1}\" y2=\"{py:.1}\"/>");
        }
        s.push_str("</g>\n<g class=\"axis\">");
        let _ = write!(
            s,
            "<rect class=\"frame\" x=\"{l:.1}\" y=\"{t:.1}\" width=\"{:.1}\" height=\"{:.1}\"/>",
            rgt - l,
            bot - t
        );
        // Axes through the base, so the origin reads as "the robot stands here".
        let (ox, oy) = self.px(0.0, 0.0);
        let _ = write!(
            s,
            "<line class=\"zero\" x1=\"{ox:.1}\" y1=\"{t:.1}\" x2=\"{ox:.1}\" y2=\"{bot:.1}\"/>\
<line class=\"zero\" x1=\"{l:.1}\" y1=\"{oy:.1}\" x2=\"{rgt:.1}\" y2=\"{oy:.1}\"/>"
        );
        for x in self.ticks(self.x0, self.x1) {
            let (px, _) = self.px(x, 0.0);
            let _ = write!(
                s,
                "<text class=\"tick\" x=\"{px:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{}</text>",
                bot + 16.0,
                metres(x, 2)
            );
        }
        for y in self.ticks(self.y0, self.y1) {
            let (_, py) = self.px(0.0, y);
            let _ = write!(
                s,
                "<text class=\"tick\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{}</text>",
                l - 6.0,
                py + 4.0,
                metres(y, 2)
            );
        }
        let _ = write!(
            s,
            "<text class=\"axis-title\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">x (m), away from the base</text>\
<text class=\"axis-title\" transform=\"translate({:.1} {:.1}) rotate(-90)\" text-anchor=\"middle\">y (m)</text>",
            (l + rgt) / 2.0,
            bot + 36.0,
            l - 46.0,
            (t + bot) / 2.0
        );
        s.push_str("</g>\n");
        let _ = writeln!(
            s,
            "<g class=\"base\"><circle cx=\"{ox:.1}\" cy=\"{oy:.1}\" r=\"9\"/><text x=\"{:.1}\" y=\"{:.1}\">base</text></g>",
            ox + 12.0,
            oy - 10.0
        );
        let (bx, by) = (r.box_pos[0], r.box_pos[1]);
        let (cx, cy) = self.px(bx, by);
        let (rx, ry) = self.px(bx - BOX_HALF, by + BOX_HALF);
        let side = 2.0 * BOX_HALF * self.scale;
        let _ = writeln!(
            s,
            "<circle class=\"tolerance\" cx=\"{cx:.1}\" cy=\"{cy:.1}\" r=\"{:.1}\"/>\
<rect class=\"box\" x=\"{rx:.1}\" y=\"{ry:.1}\" width=\"{side:.1}\" height=\"{side:.1}\"/>\
<text class=\"box-label\" x=\"{cx:.1}\" y=\"{:.1}\" text-anchor=\"middle\">box</text>\
<text class=\"tol-label\" x=\"{cx:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{} m</text>",
            r.tol * self.scale,
            cy + side / 2.0 + 14.0,
            cy - r.tol * self.scale - 5.0,
            metres(r.tol, 2)
        );
        s
    }
}

fn outcome(r: &Rollout, tol: f64) -> String {
    format!(
        "{} m from the box, {} the {} m tolerance: {}",
        metres(r.final_distance, 3),
        if r.final_distance < tol { "inside" } else { "outside" },
        metres(tol, 2),
        if r.success { "a success" } else { "a miss" }
    )
}

fn replay_summary(r: &Rollouts, rep: &Report) -> String {
    let mut s = format!(
        "Held-out episode {} (env seed {}), box at x = {} m, y = {} m. \
The clone's tip ends {}. With <code>--break obs_swap</code> (same box, same weights) it ends {}.",
        r.episode,
        r.env_seed,
        metres(r.box_pos[0], 3),
        metres(r.box_pos[1], 3),
        outcome(&r.clone, r.tol),
        outcome(&r.swap, r.tol),
    );
    let row = rep.per_seed.iter().find(|p| p.seed == r.seed).unwrap_or(&rep.per_seed[0]);
    let _ = write!(s, " Success rates over seed {}'s held-out episodes: clone {}", row.seed, rate(row.clone));
    if let Some(o) = row.obs_swap {
        let _ = write!(s, ", clone with obs_swap {}", rate(o));
    }
    let _ = write!(s, ", no-op {}, random {}.", rate(row.noop), rate(row.random));
    s
}

/// JSON for the script, made safe to sit inside `<script>`: no `<` can close the element.
fn script_json(v: &Value) -> String {
    v.to_string().replace('<', "\\u003c")
}

fn replay_figure(r: &Rollouts, rep: &Report) -> String {
    let view = View::fit(r);
    let (w, h) = (view.width(), view.height());
    let scene = view.scene(r);
    let clone_d = view.path(&r.clone.tip);
    let swap_d = view.path(&r.swap.tip);
    let (sx, sy) = view.px(r.clone.tip[0][0], r.clone.tip[0][1]);
    let last = r.clone.tip.len() - 1;
    let summary = replay_summary(r, rep);
    let desc = format!(
        "Top-down view with the robot base at the origin, x pointing away from the base. \
Both tip paths start at the rest pose. The clone's path ends {}; the obs_swap path ends {}. \
Distance is measured in 3-D, so the circle is the tolerance's footprint at the box.",
        outcome(&r.clone, r.tol),
        outcome(&r.swap, r.tol)
    );
    let end_marker = |ro: &Rollout, class: &str, label: &str| -> String {
        let t = ro.tip[last];
        let (x, y) = view.px(t[0], t[1]);
        format!(
            "<g class=\"end {class}\"><circle cx=\"{x:.1}\" cy=\"{y:.1}\" r=\"6\"/>\
<text x=\"{:.1}\" y=\"{:.1}\">{label} end, {} m</text></g>",
            x + 10.0,
            y + 4.0,
            metres(ro.final_distance, 3)
        )
    };
    let start = format!(
        "<g class=\"start\"><rect x=\"{:.1}\" y=\"{:.1}\" width=\"9\" height=\"9\"/>\
<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">start</text></g>",
        sx - 4.5,
        sy - 4.5,
        sx - 8.0,
        sy - 8.0
    );

    let mut out = String::from("<figure class=\"figure replay\" id=\"replay\">\n");
    // The poster: both paths and both endings, readable without JavaScript.
    let _ = write!(
        out,
        "<div id=\"poster\" class=\"poster\">\n\
<svg class=\"replay-svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"poster-title poster-desc\">\
<title id=\"poster-title\">Tip paths of the clone and of the obs_swap clone, seen from above</title>\
<desc id=\"poster-desc\">{desc}</desc>\n{scene}\
<path class=\"replay-path broken\" d=\"{swap_d}\"/><path class=\"replay-path clone\" d=\"{clone_d}\"/>\n\
{start}{}{}\n</svg>\n\
<p class=\"legend\"><span class=\"key clone\"></span>clone <span class=\"key broken\"></span>clone with obs_swap \
<span class=\"key box\"></span>box <span class=\"key tolerance\"></span>tolerance</p>\n\
<p class=\"figure-text\">{summary}</p>\n</div>\n",
        end_marker(&r.clone, "clone", "clone"),
        end_marker(&r.swap, "broken", "obs_swap"),
        desc = esc(&desc),
    );

    // The interactive replay, shown only once the script has run.
    let pts = |ro: &Rollout| -> Value {
        Value::Array(
            ro.tip
                .iter()
                .map(|t| {
                    let (x, y) = view.px(t[0], t[1]);
                    serde_json::json!([(x * 10.0).round() / 10.0, (y * 10.0).round() / 10.0])
                })
                .collect(),
        )
    };
    let data = serde_json::json!({
        "frames": r.clone.tip.len(),
        "hz": CONTROL_HZ,
        "tol": r.tol,
        "rollouts": {
            "clone": {"label": "Clone", "d": clone_d, "pts": pts(&r.clone), "dist": r.clone.distance},
            "broken": {"label": "Clone with obs_swap", "d": swap_d, "pts": pts(&r.swap), "dist": r.swap.distance},
        }
    });
    let (tx, ty) = view.px(r.clone.tip[last][0], r.clone.tip[last][1]);
    let _ = write!(
        out,
        "<div id=\"replay-interactive\" class=\"js-only replay-interactive\">\n\
<div class=\"replay-controls\" role=\"group\" aria-label=\"Which rollout to show\">\
<button type=\"button\" id=\"replay-toggle-clone\" class=\"toggle clone\" aria-pressed=\"true\">Clone</button>\
<button type=\"button\" id=\"replay-toggle-broken\" class=\"toggle broken\" aria-pressed=\"false\">Broken: obs_swap</button></div>\n\
<svg class=\"replay-svg\" viewBox=\"0 0 {w:.0} {h:.0}\" width=\"{w:.0}\" height=\"{h:.0}\" role=\"img\" aria-labelledby=\"replay-title replay-desc\">\
<title id=\"replay-title\">Replay of the gripper tip, seen from above</title>\
<desc id=\"replay-desc\">{desc}</desc>\n{scene}\
<path id=\"replay-ghost\" class=\"replay-ghost\" d=\"{swap_d}\"/>\
<path id=\"replay-path\" class=\"replay-path clone\" d=\"{clone_d}\"/>\n{start}\
<circle id=\"replay-tip\" class=\"replay-tip clone\" cx=\"{tx:.1}\" cy=\"{ty:.1}\" r=\"7\"/>\n</svg>\n\
<p class=\"legend\"><span class=\"key shown\"></span>rollout shown <span class=\"key ghost\"></span>the other rollout \
<span class=\"key box\"></span>box <span class=\"key tolerance\"></span>tolerance</p>\n\
<div class=\"scrub\"><button type=\"button\" id=\"replay-play\" class=\"play\">Play</button>\
<label for=\"replay-scrubber\">Frame</label>\
<input type=\"range\" id=\"replay-scrubber\" min=\"0\" max=\"{last}\" step=\"1\" value=\"{last}\"></div>\n\
<p id=\"replay-readout\" class=\"readout\" aria-live=\"polite\">Clone, frame {last} of {last}: tip {} m from the box</p>\n\
<p class=\"figure-text\">{summary}</p>\n\
<script type=\"application/json\" id=\"replay-data\">{}</script>\n</div>\n",
        metres(r.clone.distance[last], 3),
        script_json(&data),
        desc = esc(&desc),
    );
    let _ = write!(
        out,
        "<figcaption>The gripper tip over the {} frames (the start and {} control steps) of held-out episode {}, \
seen from above, robot base at the origin. Without JavaScript a still picture with both paths \
in full takes the place of the controls.</figcaption>\n</figure>\n",
        r.clone.tip.len(),
        last,
        r.episode
    );
    out
}

// ---------------------------------------------------------------------------------------------
// Success-rate bars.

struct Bar {
    label: &'static str,
    class: &'static str,
    values: Vec<(i64, f64)>,
    /// The rate's key stem in report.json (`clone` for `clone_success_ci95`).
    key: &'static str,
}

fn bars(rep: &Report) -> Vec<Bar> {
    let pick = |f: &dyn Fn(&SeedRow) -> Option<f64>| -> Vec<(i64, f64)> {
        rep.per_seed.iter().filter_map(|r| f(r).map(|v| (r.seed, v))).collect()
    };
    let all = [
        Bar { label: "clone", class: "clone", values: pick(&|r| Some(r.clone)), key: "clone" },
        Bar { label: "no-op", class: "noop", values: pick(&|r| Some(r.noop)), key: "noop" },
        Bar { label: "random", class: "random", values: pick(&|r| Some(r.random)), key: "random" },
        Bar {
            label: "clone, obs_swap",
            class: "broken",
            values: pick(&|r| r.obs_swap),
            key: "obs_swap_clone",
        },
        Bar { label: "scripted expert", class: "expert", values: pick(&|r| r.expert), key: "expert" },
    ];
    all.into_iter().filter(|b| !b.values.is_empty()).collect()
}

impl Report {
    /// The pooled 95% interval of a rate, if the report has intervals.
    fn ci(&self, key: &str) -> Option<[f64; 2]> {
        let (_, cis) = self.pooled.as_ref()?;
        let want = format!("{key}_success_ci95");
        cis.iter().find(|(k, _)| *k == want).map(|(_, ci)| *ci)
    }
}

fn rates_figure(rep: &Report) -> String {
    let bars = bars(rep);
    let (label_w, track_w, row_h, top) = (130.0, 360.0, 36.0, 26.0);
    let width = label_w + track_w + 300.0;
    let height = top + row_h * bars.len() as f64 + 10.0;
    let summary: Vec<String> = bars
        .iter()
        .map(|b| {
            let v: Vec<f64> = b.values.iter().map(|x| x.1).collect();
            format!("{} {}", b.label, rate(mean(&v)))
        })
        .collect();
    let aria = format!("Success rates, mean over the seeds measured: {}.", summary.join(", "));
    let mut s = format!(
        "<figure class=\"figure rates\" id=\"rates\">\n\
<svg class=\"rates-svg\" viewBox=\"0 0 {width:.0} {height:.0}\" width=\"{width:.0}\" height=\"{height:.0}\" role=\"img\" aria-labelledby=\"rates-title rates-desc\">\
<title id=\"rates-title\">Success rate per policy</title><desc id=\"rates-desc\">{}</desc>\n",
        esc(&aria)
    );
    for k in 0..=4 {
        let v = k as f64 / 4.0;
        let x = label_w + v * track_w;
        let _ = write!(
            s,
            "<line class=\"rate-grid\" x1=\"{x:.1}\" y1=\"{:.1}\" x2=\"{x:.1}\" y2=\"{:.1}\"/>\
<text class=\"tick\" x=\"{x:.1}\" y=\"14\" text-anchor=\"middle\">{v:.2}</text>",
            top - 6.0,
            height - 6.0
        );
    }
    for (i, b) in bars.iter().enumerate() {
        let y = top + i as f64 * row_h;
        let v: Vec<f64> = b.values.iter().map(|x| x.1).collect();
        let (m, lo, hi) =
            (mean(&v), v.iter().copied().fold(1.0, f64::min), v.iter().copied().fold(0.0, f64::max));
        let spread = if v.len() > 1 && hi > lo {
            format!(" ({}\u{2013}{})", rate(lo), rate(hi))
        } else {
            String::new()
        };
        let seeds =
            if v.len() == 1 { format!("seed {}", b.values[0].0) } else { format!("{} seeds", v.len()) };
        let _ = write!(
            s,
            "<g class=\"rate-row {class}\" data-policy=\"{label}\">\
<text class=\"rate-label\" x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"end\">{label}</text>\
<rect class=\"rate-track\" x=\"{label_w:.1}\" y=\"{:.1}\" width=\"{track_w:.1}\" height=\"16\"/>\
<rect class=\"rate-bar\" x=\"{label_w:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"16\"/>",
            label_w - 10.0,
            y + 13.0,
            y + 1.0,
            y + 1.0,
            (m * track_w).max(1.5),
            class = b.class,
            label = b.label,
        );
        let mut ci_text = String::new();
        if let Some([lo, hi]) = rep.ci(b.key) {
            // The interval as a whisker across the bar, drawn before the seed dots.
            let (x0, x1, yc) = (label_w + lo * track_w, label_w + hi * track_w, y + 9.0);
            let episodes = rep.pooled.as_ref().map(|p| p.0).unwrap_or(0);
            let _ = write!(
                s,
                "<g class=\"rate-ci\"><title>95% interval over {episodes} episodes: {} to {}</title>\
<line x1=\"{x0:.1}\" y1=\"{yc:.1}\" x2=\"{x1:.1}\" y2=\"{yc:.1}\"/>\
<line x1=\"{x0:.1}\" y1=\"{:.1}\" x2=\"{x0:.1}\" y2=\"{:.1}\"/>\
<line x1=\"{x1:.1}\" y1=\"{:.1}\" x2=\"{x1:.1}\" y2=\"{:.1}\"/></g>",
                rate(lo),
                rate(hi),
                yc - 6.0,
                yc + 6.0,
                yc - 6.0,
                yc + 6.0
            );
            ci_text = format!(" [{}, {}]", rate(lo), rate(hi));
        }
        for (seed, val) in &b.values {
            let _ = write!(
                s,
                "<circle class=\"rate-seed\" cx=\"{:.1}\" cy=\"{:.1}\" r=\"3.5\"><title>seed {seed}: {}</title></circle>",
                label_w + val * track_w,
                y + 9.0,
                rate(*val)
            );
        }
        let _ = writeln!(
            s,
            "<text class=\"rate-value\" x=\"{:.1}\" y=\"{:.1}\">{}{ci_text}{spread} \u{b7} {seeds}</text></g>",
            label_w + track_w + 10.0,
            y + 13.0,
            rate(m)
        );
    }
    s.push_str("</svg>\n");

    // The same numbers as a table: the figure's text alternative, and what survives printing.
    let has = |f: &dyn Fn(&SeedRow) -> bool| rep.per_seed.iter().any(f);
    let (has_swap, has_expert, has_loss) =
        (has(&|r| r.obs_swap.is_some()), has(&|r| r.expert.is_some()), has(&|r| r.final_loss.is_some()));
    s.push_str("<table class=\"rates-table\">\n<caption>Success rate per seed (fraction of held-out episodes that ended within the tolerance)</caption>\n<thead><tr><th scope=\"col\">Seed</th><th scope=\"col\">Clone</th><th scope=\"col\">No-op</th><th scope=\"col\">Random</th>");
    if has_swap {
        s.push_str("<th scope=\"col\">Clone, obs_swap</th>");
    }
    if has_expert {
        s.push_str("<th scope=\"col\">Expert</th>");
    }
    if has_loss {
        s.push_str("<th scope=\"col\">Final training loss</th>");
    }
    s.push_str("</tr></thead>\n<tbody>\n");
    let dash = "<td class=\"na\" title=\"not measured on this seed\">\u{2014}</td>";
    for r in &rep.per_seed {
        let _ = write!(
            s,
            "<tr><th scope=\"row\">{}</th><td>{}</td><td>{}</td><td>{}</td>",
            r.seed,
            rate(r.clone),
            rate(r.noop),
            rate(r.random)
        );
        for (show, v) in [(has_swap, r.obs_swap), (has_expert, r.expert)] {
            if show {
                match v {
                    Some(v) => {
                        let _ = write!(s, "<td>{}</td>", rate(v));
                    }
                    None => s.push_str(dash),
                }
            }
        }
        if has_loss {
            match r.final_loss {
                Some(l) => {
                    let _ = write!(s, "<td>{l:.2e}</td>");
                }
                None => s.push_str(dash),
            }
        }
        s.push_str("</tr>\n");
    }
    s.push_str("</tbody>\n");
    let interval_note = match &rep.pooled {
        Some((episodes, _)) => {
            // The pooled interval per column, as the table's last row.
            let cell = |key: &str| match rep.ci(key) {
                Some([lo, hi]) => format!("<td>{} to {}</td>", rate(lo), rate(hi)),
                None => dash.to_string(),
            };
            let _ = write!(
                s,
                "<tfoot><tr><th scope=\"row\">95% interval, all {episodes} episodes</th>{}{}{}",
                cell("clone"),
                cell("noop"),
                cell("random")
            );
            if has_swap {
                s.push_str(&cell("obs_swap_clone"));
            }
            if has_expert {
                s.push_str(&cell("expert"));
            }
            if has_loss {
                s.push_str("<td></td>");
            }
            s.push_str("</tr></tfoot>\n");
            format!(
                " The whiskers are 95% Wilson score intervals over all {episodes} held-out episodes of the seeds, pooled."
            )
        }
        None => String::new(),
    };
    s.push_str("</table>\n");
    let _ = writeln!(
        s,
        "<figcaption>Bars are the mean over seeds {}; each dot is one seed.{} {}</figcaption>\n</figure>",
        seed_list(&rep.per_seed.iter().map(|r| r.seed).collect::<Vec<_>>()),
        esc(&interval_note),
        esc(&aria)
    );
    s
}

// ---------------------------------------------------------------------------------------------
// The loop diagram, the wall-clock table and the colophon.

fn loop_figure(shown: &BTreeSet<String>) -> String {
    let stages = [
        ("Drive", "a scripted expert stands in for teleoperation", "expert"),
        ("Record", "a LeRobotDataset v3.0 on disk", "record"),
        ("Train", "a behaviour-cloning MLP, from the dataset alone", "train"),
        ("Deploy", "the clone turns observations into servo targets", "deploy"),
        ("Eval", "success rate against no-op and random", "report"),
    ];
    let mut s = String::from(
        "<figure class=\"figure loop\" id=\"loop\">\n<ol class=\"loop-stages\" aria-label=\"The loop in five stages\">\n",
    );
    for (i, (name, what, region)) in stages.iter().enumerate() {
        let title = if shown.contains(*region) {
            format!("<a href=\"#region-{region}\">{name}</a>")
        } else {
            (*name).to_string()
        };
        let _ = writeln!(
            s,
            "<li><span class=\"stage-n\">{}</span><span class=\"stage-name\">{title}</span><span class=\"stage-what\">{what}</span></li>",
            i + 1
        );
    }
    s.push_str("</ol>\n<figcaption>The loop this chapter runs, one stage feeding the next. Each stage links to its code.</figcaption>\n</figure>\n");
    s
}

fn wallclock_table(rows: &[WallRow], rep: &Report) -> String {
    let mut s = String::from(
        "<figure class=\"figure wallclock\" id=\"wallclock\">\n<table class=\"wallclock-table\" id=\"wallclock-table\">\n\
<caption>Wall-clock time of one default run of the loop (<code>course-check run</code>), per hardware tier</caption>\n\
<thead><tr><th scope=\"col\">Tier</th><th scope=\"col\">Wall-clock</th><th scope=\"col\">Date</th><th scope=\"col\">Commit</th><th scope=\"col\">CPU</th><th scope=\"col\">Cores</th></tr></thead>\n<tbody>\n",
    );
    let latest = |tier: &str| rows.iter().rev().find(|r| r.tier == tier);
    let mut tiers: Vec<(String, String)> =
        TIERS.iter().map(|(t, l)| (t.to_string(), l.to_string())).collect();
    for r in rows {
        if !tiers.iter().any(|(t, _)| *t == r.tier) {
            tiers.push((r.tier.clone(), r.tier.clone()));
        }
    }
    for (tier, label) in &tiers {
        match latest(tier) {
            Some(r) => {
                let _ = writeln!(
                    s,
                    "<tr data-tier=\"{t}\" data-measured=\"true\"><th scope=\"row\">{l} <span class=\"tier-id\">{t}</span></th>\
<td title=\"{sec} s\">{dur}</td><td>{date}</td><td><code>{commit}</code></td><td>{cpu}</td><td>{cores}</td></tr>",
                    t = esc(tier),
                    l = esc(label),
                    sec = r.seconds,
                    dur = duration(r.seconds),
                    date = esc(&r.date),
                    commit = esc(&r.commit),
                    cpu = esc(&r.cpu),
                    cores = esc(&r.cores),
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
        for (k, v) in &r.seconds {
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

fn colophon(input: &PageInput, shown: &[&Region], rep: &Report, ro: &Rollouts, wall_rows: usize) -> String {
    let mut s = String::from("<div class=\"colophon\" id=\"colophon-body\">\n");
    let _ = writeln!(
        s,
        "<p>Rendered by <code>course-check page ch5.8</code> from <code>{}</code> (sha256 <code class=\"sha\">{}</code>), \
<code>report.json</code> (chapter {}, tier <code>{}</code>, seeds {}, {}), <code>rollouts.json</code> \
(seed {}, episode {}, env seed {}) and <code>wallclock.csv</code> ({} measured row{}).</p>",
        esc(input.chapter_path),
        fingerprint(input.chapter_md),
        esc(rep.chapter.as_deref().unwrap_or("unnamed")),
        esc(&rep.tier),
        seed_list(&rep.seeds),
        if rep.passed { "checks passed" } else { "checks did not pass" },
        ro.seed,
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
    let on_page: BTreeSet<String> = directives(input.chapter_md)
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
            slug = c.verdict.slug(),
            badge = c.verdict.badge(),
        );
    }
    s.push_str("</tbody>\n</table>\n</div>\n");
    s
}

fn status_strip(rep: &Report) -> String {
    let count = |v: Verdict| rep.claims.iter().filter(|c| c.verdict == v).count();
    let mut parts = vec![format!("{} held", count(Verdict::Held))];
    for v in [Verdict::NotReproduced, Verdict::Failed] {
        let n = count(v);
        if n > 0 {
            parts.push(format!("{n} {}", v.badge().to_lowercase()));
        }
    }
    format!(
        "<p class=\"status {cls}\" id=\"run-status\"><span class=\"status-flag\">{flag}</span> \
Rendered from a measured run: tier <code>{tier}</code>, seeds {seeds}. Claims checked: {claims}. \
Exact rates can shift between machines; the direction is what the checks hold to.</p>\n",
        cls = if rep.passed { "passed" } else { "failed" },
        flag = if rep.passed { "Checks passed" } else { "Checks did not pass" },
        tier = esc(&rep.tier),
        seeds = seed_list(&rep.seeds),
        claims = parts.join(", "),
    )
}

// ---------------------------------------------------------------------------------------------
// The page.

/// Renders the chapter to one self-contained HTML document. Fails, naming the chapter line or
/// the JSON path, on any directive it cannot honour or any input field it needs and lacks.
pub fn render(input: &PageInput) -> Result<String> {
    let report = Report::parse(input.report)?;
    let rollouts = Rollouts::parse(input.rollouts)?;
    let wall = parse_wallclock(input.wallclock_csv)?;
    let md = input.chapter_md;
    let path = input.chapter_path;

    let scanned = scan(md);
    let mut errors: Vec<(usize, String)> = scanned.errors;
    let by_name: BTreeMap<&str, &Region> = input.regions.iter().map(|r| (r.name.as_str(), r)).collect();
    let mut first_use: BTreeMap<String, usize> = BTreeMap::new();
    let mut shown: Vec<&Region> = Vec::new();
    for (_, loc) in &scanned.found {
        if let Some(prev) = first_use.insert(loc.directive.key(), loc.line) {
            errors.push((
                loc.line,
                format!(
                    "{} is already used at line {prev}; each directive may appear once",
                    loc.directive.key()
                ),
            ));
            continue;
        }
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
            Directive::Figure(FigureKind::Losses | FigureKind::Distances) if input.runs.is_none() => errors.push((
                loc.line,
                format!(
                    "{} needs the first seed's metrics.json (seed-N/ in the report folder); run `course-check ch5.8` first",
                    loc.directive.key()
                ),
            )),
            Directive::Claim(id) if report.claim(id).is_none() => errors.push((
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
        errors.sort();
        let lines: Vec<String> = errors.iter().map(|(n, e)| format!("{path}:{n}: {e}")).collect();
        bail!("{}", lines.join("\n"));
    }

    let shown_names: BTreeSet<String> = shown.iter().map(|r| r.name.clone()).collect();
    let mut expansions: BTreeMap<usize, String> = BTreeMap::new();
    for (start, loc) in &scanned.found {
        let html = match &loc.directive {
            Directive::Region(name) => code_panel(by_name[name.as_str()]),
            Directive::Claim(id) => claim_card(report.claim(id).expect("checked above")),
            Directive::Figure(FigureKind::Replay) => replay_figure(&rollouts, &report),
            Directive::Figure(FigureKind::Rates) => rates_figure(&report),
            Directive::Figure(FigureKind::Loop) => loop_figure(&shown_names),
            Directive::Figure(FigureKind::Losses) => {
                crate::figures::losses_figure(input.runs.expect("checked above"))
            }
            Directive::Figure(FigureKind::Distances) => {
                crate::figures::distances_figure(input.runs.expect("checked above"))
            }
            Directive::Wallclock => wallclock_table(&wall, &report),
            Directive::Colophon => colophon(input, &shown, &report, &rollouts, wall.len()),
        };
        expansions.insert(*start, html);
    }

    let mut ids = Ids {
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
    let (body, toc, title) = markdown(md, &expansions, &status_strip(&report), &mut ids);
    Ok(document(&title.unwrap_or_else(|| path.to_string()), &toc, &body))
}

type Toc = Vec<(String, String)>;

/// Markdown to HTML with directive paragraphs replaced by their expansions, heading ids
/// added, and raw HTML in the chapter shown as text (the page's markup is ours alone).
fn markdown(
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

fn document(title: &str, toc: &[(String, String)], body: &str) -> String {
    let mut nav = String::from(
        "<nav class=\"toc\" id=\"toc\" aria-label=\"Sections of this chapter\">\n<p class=\"toc-title\">On this page</p>\n<ol>\n",
    );
    for (id, text) in toc {
        let _ = writeln!(nav, "<li><a href=\"#{}\">{}</a></li>", esc(id), esc(text));
    }
    nav.push_str("</ol>\n</nav>\n");
    format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\n\
<meta name=\"generator\" content=\"course-check page\">\n<title>{title}</title>\n\
<script>document.documentElement.classList.add('js');</script>\n<style>{CSS}</style>\n</head>\n<body>\n\
<div class=\"layout\">\n{nav}<main id=\"main\">\n<article class=\"chapter\">\n{body}</article>\n</main>\n</div>\n\
<script>{JS}</script>\n</body>\n</html>\n",
        title = esc(title),
    )
}

/// Progressive enhancement only: the document is complete without it.
const JS: &str = r#"
(function () {
  "use strict";
  var dataEl = document.getElementById("replay-data");
  if (!dataEl) return;
  var data = JSON.parse(dataEl.textContent);
  function $(id) { return document.getElementById(id); }
  var path = $("replay-path"), ghost = $("replay-ghost"), tip = $("replay-tip"),
      scrub = $("replay-scrubber"), readout = $("replay-readout"),
      bClone = $("replay-toggle-clone"), bBroken = $("replay-toggle-broken"), play = $("replay-play");
  var which = "clone", timer = null, last = data.frames - 1;
  function frame() {
    var f = parseInt(scrub.value, 10);
    return isNaN(f) ? last : Math.max(0, Math.min(last, f));
  }
  function draw() {
    var r = data.rollouts[which], other = data.rollouts[which === "clone" ? "broken" : "clone"];
    path.setAttribute("d", r.d);
    ghost.setAttribute("d", other.d);
    path.setAttribute("class", "replay-path " + which);
    tip.setAttribute("class", "replay-tip " + which);
    var f = frame(), p = r.pts[f], d = r.dist[f];
    tip.setAttribute("cx", p[0]);
    tip.setAttribute("cy", p[1]);
    var text = r.label + ", frame " + f + " of " + last + " (t = " + (f / data.hz).toFixed(1) +
      " s): tip " + d.toFixed(3) + " m from the box, " + (d < data.tol ? "inside" : "outside") +
      " the " + data.tol.toFixed(2) + " m tolerance";
    readout.textContent = text;
    scrub.setAttribute("aria-valuetext", text);
    bClone.setAttribute("aria-pressed", String(which === "clone"));
    bBroken.setAttribute("aria-pressed", String(which === "broken"));
  }
  function stop() {
    if (timer !== null) { clearInterval(timer); timer = null; play.textContent = "Play"; }
  }
  bClone.addEventListener("click", function () { which = "clone"; draw(); });
  bBroken.addEventListener("click", function () { which = "broken"; draw(); });
  scrub.addEventListener("input", function () { stop(); draw(); });
  play.addEventListener("click", function () {
    if (timer !== null) { stop(); return; }
    if (frame() >= last) scrub.value = 0;
    play.textContent = "Pause";
    draw();
    // Real time: one frame per control step.
    timer = setInterval(function () {
      if (frame() >= last) { stop(); return; }
      scrub.value = frame() + 1;
      draw();
    }, 1000 / data.hz);
  });
  draw();
})();
"#;

const CSS: &str = r#"
:root {
  --fg: #1f2328; --muted: #59636e; --bg: #ffffff; --panel: #f6f8fa; --border: #d1d9e0;
  --accent: #0a5bd3; --clone: #1f6feb; --broken: #d9480f; --box: #2f9e44; --noop: #8c959f;
  --random: #a371f7; --expert: #1a7f37; --held: #1a7f37; --failed: #cf222e; --nr: #9a6700;
  --code-bg: #f6f8fa; --kw: #cf222e; --str: #0a3069; --com: #6e7781; --num: #0550ae;
  --ty: #953800; --mac: #8250df; --attr: #116329;
}
@media (prefers-color-scheme: dark) {
  :root {
    --fg: #e6edf3; --muted: #9198a1; --bg: #0d1117; --panel: #161b22; --border: #30363d;
    --accent: #4493f8; --clone: #4493f8; --broken: #f0883e; --box: #3fb950; --noop: #8b949e;
    --random: #bc8cff; --expert: #3fb950; --held: #3fb950; --failed: #f85149; --nr: #d29922;
    --code-bg: #161b22; --kw: #ff7b72; --str: #a5d6ff; --com: #8b949e; --num: #79c0ff;
    --ty: #ffa657; --mac: #d2a8ff; --attr: #7ee787;
  }
}
* { box-sizing: border-box; }
html { -webkit-text-size-adjust: 100%; }
body {
  margin: 0; color: var(--fg); background: var(--bg);
  font: 17px/1.65 system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", "DejaVu Sans", sans-serif;
}
code, pre, .sha, .tier-id { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, "DejaVu Sans Mono", monospace; }
.layout { display: grid; grid-template-columns: minmax(0, 1fr); max-width: 76rem; margin: 0 auto; padding: 0 1.25rem; }
@media (min-width: 72rem) {
  .layout { grid-template-columns: 14rem minmax(0, 1fr); gap: 2.5rem; }
  .toc { position: sticky; top: 1rem; align-self: start; max-height: calc(100vh - 2rem); overflow: auto; }
}
.toc { font-size: 0.9rem; padding: 1.5rem 0 0; }
.toc-title { margin: 0 0 0.4rem; font-weight: 600; color: var(--muted); text-transform: uppercase; letter-spacing: 0.06em; font-size: 0.75rem; }
.toc ol { margin: 0; padding-left: 1.9rem; }
.toc li { margin: 0.15rem 0; }
.toc a { color: var(--fg); text-decoration: none; }
.toc a:hover { color: var(--accent); text-decoration: underline; }
main { min-width: 0; }
.chapter { max-width: 46rem; padding: 1rem 0 4rem; }
h1 { font-size: 2.1rem; line-height: 1.2; margin: 1.2rem 0 0.6rem; }
h2 { font-size: 1.45rem; line-height: 1.3; margin: 2.6rem 0 0.6rem; padding-top: 0.6rem; border-top: 1px solid var(--border); }
h3 { font-size: 1.15rem; margin: 1.8rem 0 0.4rem; }
a { color: var(--accent); }
p, li { max-width: 42rem; }
:not(pre) > code { font-size: 0.86em; background: var(--panel); border: 1px solid var(--border); border-radius: 4px; padding: 0.05em 0.3em; }
pre { background: var(--code-bg); border: 1px solid var(--border); border-radius: 8px; padding: 0.6rem 0.9rem; overflow-x: auto; font-size: 0.85rem; }
blockquote { margin: 1rem 0; padding: 0.2rem 1rem; border-left: 4px solid var(--border); color: var(--muted); }
table { border-collapse: collapse; margin: 1rem 0; font-size: 0.92rem; }
th, td { border-bottom: 1px solid var(--border); padding: 0.35rem 0.7rem; text-align: left; vertical-align: top; }
thead th { border-bottom: 2px solid var(--border); }
caption { caption-side: top; text-align: left; color: var(--muted); font-size: 0.88rem; padding-bottom: 0.3rem; }
.status { font-size: 0.92rem; padding: 0.6rem 0.9rem; border-radius: 8px; border: 1px solid var(--border); background: var(--panel); }
.status-flag { font-weight: 700; }
.status.passed .status-flag { color: var(--held); }
.status.failed { border-color: var(--failed); }
.status.failed .status-flag { color: var(--failed); }
.figure { margin: 1.5rem 0; }
figcaption { color: var(--muted); font-size: 0.88rem; margin-top: 0.4rem; }
.code-panel { margin: 1.4rem 0; border: 1px solid var(--border); border-radius: 8px; overflow: hidden; background: var(--code-bg); }
.code-head { display: flex; flex-wrap: wrap; gap: 0.3rem 1rem; align-items: baseline; margin: 0; padding: 0.45rem 0.9rem;
  border-bottom: 1px solid var(--border); background: var(--panel); font-size: 0.82rem; color: var(--muted); }
.code-name { font-weight: 700; color: var(--fg); font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, "DejaVu Sans Mono", monospace; }
.code-loc { font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, "DejaVu Sans Mono", monospace; }
.code-sha { margin-left: auto; font-family: ui-monospace, SFMono-Regular, Menlo, Consolas, "DejaVu Sans Mono", monospace; }
pre.code { margin: 0; padding: 0.7rem 0; border: 0; border-radius: 0; overflow-x: auto; font-size: 0.8rem; line-height: 1.55; tab-size: 4; }
pre.code .ln { display: inline-block; min-width: 100%; padding-right: 1rem; }
pre.code .ln::before { content: attr(data-n); display: inline-block; width: 3.2em; padding-right: 1em; margin-right: 0.4em;
  text-align: right; color: var(--com); opacity: 0.7; user-select: none; -webkit-user-select: none; }
.tok-kw { color: var(--kw); } .tok-str { color: var(--str); } .tok-com { color: var(--com); font-style: italic; }
.tok-num { color: var(--num); } .tok-ty { color: var(--ty); } .tok-mac { color: var(--mac); } .tok-attr { color: var(--attr); }
.tok-lt { color: var(--kw); }
.claim { margin: 1.4rem 0; padding: 0.8rem 1rem; border: 1px solid var(--border); border-left-width: 5px; border-radius: 8px; background: var(--panel); }
.claim p, .claim ul { margin: 0.35rem 0; font-size: 0.95rem; }
.claim.verdict-held { border-left-color: var(--held); }
.claim.verdict-failed { border-left-color: var(--failed); }
.claim.verdict-not-reproduced { border-left-color: var(--nr); }
.claim-head { display: flex; gap: 0.8rem; align-items: center; font-size: 0.85rem; color: var(--muted); }
.claim-lead { font-weight: 600; }
.claim-meaning { color: var(--muted); }
.claim-figures { padding-left: 1.2rem; }
.seed { display: inline-block; min-width: 4.2em; color: var(--muted); font-size: 0.85em; }
.badge { display: inline-block; padding: 0.05rem 0.55rem; border-radius: 999px; font-size: 0.78rem; font-weight: 700; color: #fff; }
.badge-held { background: var(--held); } .badge-failed { background: var(--failed); } .badge-not-reproduced { background: var(--nr); }
.loop-stages { list-style: none; display: grid; grid-template-columns: repeat(5, minmax(0, 1fr)); gap: 0.9rem; padding: 0; margin: 0; }
.loop-stages li { position: relative; padding: 0.6rem 0.7rem; border: 1px solid var(--border); border-radius: 8px; background: var(--panel); font-size: 0.85rem; line-height: 1.35; }
.loop-stages li:not(:last-child)::after { content: "\2192"; position: absolute; right: -0.85rem; top: 1.1rem; color: var(--muted); font-size: 0.9rem; }
.stage-n { display: block; color: var(--muted); font-size: 0.75rem; }
.stage-name { display: block; font-weight: 700; font-size: 1rem; margin-bottom: 0.2rem; }
.stage-what { color: var(--muted); }
@media (max-width: 40rem) { .loop-stages { grid-template-columns: 1fr; } .loop-stages li::after { display: none; } }
.replay-svg, .rates-svg { display: block; max-width: 100%; height: auto; }
.replay-svg .grid line { stroke: var(--border); stroke-width: 1; }
.replay-svg .frame { fill: none; stroke: var(--border); }
.replay-svg .zero { stroke: var(--muted); stroke-width: 1; stroke-dasharray: 2 3; }
.tick { fill: var(--muted); font-size: 11px; }
.axis-title { fill: var(--muted); font-size: 12px; }
.base circle { fill: var(--muted); }
.base text, .start text, .end text { fill: var(--fg); font-size: 12px; }
.start rect { fill: var(--bg); stroke: var(--fg); stroke-width: 1.5; }
.box { fill: var(--box); fill-opacity: 0.85; }
.box-label, .tol-label { fill: var(--box); font-size: 11px; font-weight: 600; }
.tolerance { fill: var(--box); fill-opacity: 0.07; stroke: var(--box); stroke-width: 1.5; stroke-dasharray: 5 4; }
.replay-path { fill: none; stroke-width: 2.5; stroke-linejoin: round; stroke-linecap: round; }
.replay-path.clone { stroke: var(--clone); }
.replay-path.broken { stroke: var(--broken); stroke-dasharray: 7 4; }
.replay-ghost { fill: none; stroke: var(--muted); stroke-width: 1.5; stroke-opacity: 0.45; stroke-dasharray: 3 4; }
.end.clone circle, .replay-tip.clone { fill: var(--clone); }
.end.broken circle, .replay-tip.broken { fill: var(--broken); }
.replay-tip { stroke: var(--bg); stroke-width: 2.5; }
.legend { font-size: 0.85rem; color: var(--muted); display: flex; flex-wrap: wrap; gap: 0.3rem 0.9rem; align-items: center; margin: 0.3rem 0; }
.key { display: inline-block; width: 1.4rem; height: 0; border-top: 3px solid; vertical-align: middle; margin-right: 0.3rem; }
.key.clone { border-color: var(--clone); } .key.broken { border-color: var(--broken); border-top-style: dashed; }
.key.box { width: 0.8rem; height: 0.8rem; border: 0; background: var(--box); }
.key.tolerance { width: 0.9rem; height: 0.9rem; border: 1.5px dashed var(--box); border-radius: 50%; }
.figure-text { font-size: 0.93rem; }
.js-only { display: none; }
html.js .js-only { display: block; }
html.js #poster { display: none; }
.replay-controls { display: flex; gap: 0.5rem; margin-bottom: 0.5rem; }
.replay-controls button { font: inherit; font-size: 0.9rem; padding: 0.3rem 0.9rem; border-radius: 6px; border: 1px solid var(--border);
  background: var(--panel); color: var(--fg); cursor: pointer; }
.replay-controls button[aria-pressed="true"].clone { background: var(--clone); border-color: var(--clone); color: #fff; }
.replay-controls button[aria-pressed="true"].broken { background: var(--broken); border-color: var(--broken); color: #fff; }
.scrub { display: flex; align-items: center; gap: 0.7rem; font-size: 0.9rem; color: var(--muted); max-width: 40rem; }
.scrub input { flex: 1; accent-color: var(--accent); }
.scrub .play { font: inherit; font-size: 0.85rem; min-width: 4.5rem; padding: 0.2rem 0.7rem; border-radius: 6px;
  border: 1px solid var(--border); background: var(--panel); color: var(--fg); cursor: pointer; }
.key.shown { border-color: var(--fg); } .key.ghost { border-top: 2px dashed var(--muted); opacity: 0.6; }
.readout { font-variant-numeric: tabular-nums; font-size: 0.93rem; margin: 0.3rem 0; padding: 0.35rem 0.7rem; border-radius: 6px; background: var(--panel); border: 1px solid var(--border); }
.rate-grid { stroke: var(--border); }
.rate-track { fill: var(--panel); stroke: var(--border); }
.rate-label { fill: var(--fg); font-size: 13px; }
.rate-value { fill: var(--fg); font-size: 12px; font-variant-numeric: tabular-nums; }
.rate-seed { fill: var(--bg); stroke: var(--fg); stroke-width: 1.2; }
.rate-ci line { stroke: var(--fg); stroke-width: 1.6; }
.losses-svg .grid { stroke: var(--border); }
.loss-line { fill: none; stroke-width: 2.2; }
.loss-line.clean { stroke: var(--clone); }
.loss-line.broken { stroke: var(--broken); stroke-dasharray: 6 5; }
.losses-legend, .dist-summary { list-style: none; padding: 0; margin: 0.4rem 0; font-size: 0.9rem; }
.losses-legend .key { display: inline-block; width: 1.6rem; height: 0; border-top: 3px solid var(--clone); vertical-align: middle; }
.losses-legend .key.broken { border-top: 3px dashed var(--broken); }
.axis-label { fill: var(--muted); font-size: 12px; }
.dist-track { stroke: var(--border); }
.tol-line { stroke: var(--fg); stroke-width: 1.5; stroke-dasharray: 4 3; }
.dist-dot { fill-opacity: 0.75; stroke: var(--bg); stroke-width: 0.6; }
.dist-row.clone .dist-dot { fill: var(--clone); } .dist-row.noop .dist-dot { fill: var(--noop); }
.dist-row.random .dist-dot { fill: var(--random); } .dist-row.broken .dist-dot { fill: var(--broken); }
.dist-row.expert .dist-dot { fill: var(--expert); }
.rate-row.clone .rate-bar { fill: var(--clone); } .rate-row.noop .rate-bar { fill: var(--noop); }
.rate-row.random .rate-bar { fill: var(--random); } .rate-row.broken .rate-bar { fill: var(--broken); }
.rate-row.expert .rate-bar { fill: var(--expert); }
.rates-table td { font-variant-numeric: tabular-nums; }
.na { color: var(--muted); }
.unmeasured { color: var(--muted); font-style: italic; }
.tier-id { color: var(--muted); font-size: 0.8em; font-weight: 400; }
.stage-times { font-size: 0.9rem; color: var(--muted); }
.colophon { font-size: 0.9rem; }
.colophon code.sha { word-break: break-all; font-size: 0.72rem; background: none; border: 0; padding: 0; }
.colophon td:nth-child(2) code { white-space: nowrap; }
"#;
