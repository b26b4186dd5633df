//! Named code regions in the course's Rust sources, and the lock that pins their bytes.
//!
//! A region is marked mdBook-style by two comment lines, `ANCHOR: name` and `ANCHOR_END: name`
//! (each after `//`, alone on its line, indentation allowed). Its bytes are the lines strictly
//! between the markers, newlines included, less the marker lines of regions nested inside it
//! (as mdBook strips them), so anchoring code for another chapter never changes this one's
//! bytes. Its fingerprint is the sha256 of those bytes. A chapter page shows regions, never
//! pasted code, and the chapter's `regions.lock` records the fingerprints of exactly the
//! regions that page shows, so a changed region without a re-rendered page is caught by
//! [`check_page`], and a region only another chapter shows never fails this one.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// One named region, as found in the sources.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Region {
    pub name: String,
    /// Relative to the project root, so locks and pages do not depend on the checkout's path.
    pub file: PathBuf,
    /// 1-based, inclusive: the first and last content line (the markers are excluded).
    pub start_line: usize,
    pub end_line: usize,
    pub text: String,
    /// Lowercase hex sha256 of `text`.
    pub sha256: String,
}

impl Region {
    /// `src/train.rs:40-72`, the form every message and the lock use.
    pub fn location(&self) -> String {
        location(&self.file, self.start_line, self.end_line)
    }
}

fn location(file: &Path, start: usize, end: usize) -> String {
    format!("{}:{start}-{end}", file.display())
}

/// Lowercase hex sha256, the fingerprint of a region's bytes.
pub fn fingerprint(bytes: &str) -> String {
    crate::files::sha256_hex(bytes.as_bytes())
}

/// Region names are used as HTML ids and lock keys, hence the small alphabet.
pub fn valid_name(name: &str) -> bool {
    !name.is_empty()
        && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'_' || b == b'-')
}

enum Marker<'a> {
    Start(&'a str),
    End(&'a str),
    /// Starts like a marker but is not one (`// ANCHOR fetch`): a typo that would otherwise
    /// silently drop a region.
    Malformed,
}

fn marker(line: &str) -> Option<Marker<'_>> {
    let rest = line.trim().strip_prefix("//")?;
    // Doc comments (`///`, `//!`) are prose about markers, not markers.
    if rest.starts_with('/') || rest.starts_with('!') {
        return None;
    }
    let rest = rest.trim_start();
    if let Some(name) = rest.strip_prefix("ANCHOR_END:") {
        return Some(Marker::End(name.trim()));
    }
    if let Some(name) = rest.strip_prefix("ANCHOR:") {
        return Some(Marker::Start(name.trim()));
    }
    let after = rest.strip_prefix("ANCHOR_END").or_else(|| rest.strip_prefix("ANCHOR"))?;
    match after.chars().next() {
        None => Some(Marker::Malformed),
        Some(c) if c.is_whitespace() => Some(Marker::Malformed),
        _ => None,
    }
}

/// Whether `line` opens or closes a region: such lines are never part of a region's bytes.
pub fn is_marker(line: &str) -> bool {
    matches!(marker(line), Some(Marker::Start(_) | Marker::End(_)))
}

/// Regions of one source text; `file` is only used for locations and messages.
/// Errors come back one line each, `file:line: what`.
pub fn scan_source(file: &Path, text: &str) -> Result<Vec<Region>, Vec<String>> {
    let (mut regions, mut errors) = scan_one(file, text);
    duplicates(&regions, &mut errors);
    if errors.is_empty() {
        regions.sort_by_key(|r| r.start_line);
        Ok(regions)
    } else {
        Err(errors)
    }
}

fn scan_one(file: &Path, text: &str) -> (Vec<Region>, Vec<String>) {
    let f = file.display();
    let mut regions = Vec::new();
    let mut errors = Vec::new();
    // name -> (marker line number, byte offset where the content starts)
    let mut open: BTreeMap<String, (usize, usize)> = BTreeMap::new();
    let mut offset = 0;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let n = i + 1;
        let line_start = offset;
        offset += line.len();
        match marker(line) {
            None => {}
            Some(Marker::Malformed) => errors.push(format!(
                "{f}:{n}: malformed region marker; write `// ANCHOR: name` or `// ANCHOR_END: name`"
            )),
            Some(Marker::Start(name)) => {
                if !valid_name(name) {
                    errors.push(format!("{f}:{n}: invalid region name '{name}' (use a-z, 0-9, '_' and '-')"));
                } else if let Some((first, _)) = open.get(name) {
                    errors.push(format!(
                        "{f}:{n}: region '{name}' is opened again inside itself (first opened at {f}:{first})"
                    ));
                } else {
                    open.insert(name.to_string(), (n, offset));
                }
            }
            Some(Marker::End(name)) => {
                if !valid_name(name) {
                    errors.push(format!("{f}:{n}: invalid region name '{name}' (use a-z, 0-9, '_' and '-')"));
                } else if let Some((opened, content_start)) = open.remove(name) {
                    if opened + 1 == n {
                        errors.push(format!(
                            "{f}:{n}: region '{name}' is empty (nothing between {f}:{opened} and here)"
                        ));
                        continue;
                    }
                    let body: String = text[content_start..line_start]
                        .split_inclusive('\n')
                        .filter(|l| !is_marker(l))
                        .collect();
                    regions.push(Region {
                        name: name.to_string(),
                        file: file.to_path_buf(),
                        start_line: opened + 1,
                        end_line: n - 1,
                        sha256: fingerprint(&body),
                        text: body,
                    });
                } else {
                    errors
                        .push(format!("{f}:{n}: ANCHOR_END: {name} has no matching ANCHOR: {name} above it"));
                }
            }
        }
    }
    for (name, (opened, _)) in open {
        errors.push(format!(
            "{f}:{opened}: region '{name}' is never closed (no ANCHOR_END: {name} after this line)"
        ));
    }
    (regions, errors)
}

/// A name defined twice is ambiguous for the page: report both places.
fn duplicates(regions: &[Region], errors: &mut Vec<String>) {
    let mut first: BTreeMap<&str, &Region> = BTreeMap::new();
    for r in regions {
        if let Some(prev) = first.get(r.name.as_str()) {
            errors.push(format!(
                "{}:{}: region '{}' is defined twice: here and at {}:{}",
                r.file.display(),
                r.start_line - 1,
                r.name,
                prev.file.display(),
                prev.start_line - 1
            ));
        } else {
            first.insert(&r.name, r);
        }
    }
}

/// Every region in the `*.rs` files under `src_root`, files visited in sorted path order so the
/// result (and any error list) is the same on every machine. `file` is made relative to
/// `project_root`. All marker errors of all files are reported together, one line each.
pub fn scan(src_root: &Path, project_root: &Path) -> Result<Vec<Region>> {
    let mut files = Vec::new();
    rust_files(src_root, &mut files)?;
    files.sort();
    let mut regions = Vec::new();
    let mut errors = Vec::new();
    for path in files {
        let rel = relative(&path, project_root)?;
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        let (found, errs) = scan_one(&rel, &text);
        regions.extend(found);
        errors.extend(errs);
    }
    duplicates(&regions, &mut errors);
    if !errors.is_empty() {
        bail!("{}", errors.join("\n"));
    }
    Ok(regions)
}

/// Two entries of a chapter's `regions.sources` that would scan the same files twice (so
/// every region in them would read as "defined twice" at one and the same place).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Overlap {
    /// Which entry (0-based) is the later of the two, where the overlap shows.
    pub entry: usize,
    pub folder: PathBuf,
    /// The earlier entry it is, lies inside, or holds.
    pub covered_by: PathBuf,
}

impl Overlap {
    pub fn message(&self) -> String {
        let (a, b) = (self.folder.display(), self.covered_by.display());
        if normal(&self.folder) == normal(&self.covered_by) {
            format!("'{a}' is listed twice (also as '{b}'); list each folder once")
        } else if normal(&self.folder).starts_with(normal(&self.covered_by)) {
            format!("'{a}' is inside '{b}', which already scans it; drop '{a}'")
        } else {
            format!("'{a}' holds '{b}', listed before it, so its files would be scanned twice; drop '{b}'")
        }
    }
}

/// A folder as its components say it: `./src/` and `src` are one folder.
fn normal(p: &Path) -> PathBuf {
    p.components().filter(|c| !matches!(c, std::path::Component::CurDir)).collect()
}

/// The first entry of `sources` that is, is inside, or holds an entry listed before it.
pub fn overlapping_sources(sources: &[PathBuf]) -> Option<Overlap> {
    for (j, b) in sources.iter().enumerate() {
        for a in &sources[..j] {
            let (na, nb) = (normal(a), normal(b));
            if nb.starts_with(&na) || na.starts_with(&nb) {
                return Some(Overlap { entry: j, folder: b.clone(), covered_by: a.clone() });
            }
        }
    }
    None
}

/// [`scan`] over several source folders (a chapter's `regions.sources`, relative to `root`);
/// a name defined in two of them is an error like a name defined twice in one. Folders that
/// overlap are refused, not scanned twice.
pub fn scan_many(root: &Path, sources: &[PathBuf]) -> Result<Vec<Region>> {
    if let Some(overlap) = overlapping_sources(sources) {
        bail!("regions.sources: {}", overlap.message());
    }
    let mut regions = Vec::new();
    for src in sources {
        regions.extend(scan(&root.join(src), root)?);
    }
    let mut errors = Vec::new();
    duplicates(&regions, &mut errors);
    if !errors.is_empty() {
        bail!("{}", errors.join("\n"));
    }
    Ok(regions)
}

fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let entries = std::fs::read_dir(dir).with_context(|| format!("listing sources in {}", dir.display()))?;
    for entry in entries {
        let entry = entry.with_context(|| format!("listing sources in {}", dir.display()))?;
        // The build leaves editors' files out, so a region in `.shadow.rs` never ran: a page
        // showed one as the chapter's code.
        if crate::source::is_editors_file(&entry.file_name().to_string_lossy()) {
            continue;
        }
        let path = entry.path();
        // file_type() does not follow symlinks, so a link loop cannot trap the walk.
        let kind = entry.file_type()?;
        if kind.is_dir() {
            rust_files(&path, out)?;
        } else if kind.is_file() && path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
    Ok(())
}

fn relative(path: &Path, root: &Path) -> Result<PathBuf> {
    if let Ok(rel) = path.strip_prefix(root) {
        return Ok(rel.to_path_buf());
    }
    // One side may be relative or go through a symlink; compare the resolved forms.
    let (p, r) = (path.canonicalize()?, root.canonicalize()?);
    match p.strip_prefix(&r) {
        Ok(rel) => Ok(rel.to_path_buf()),
        Err(_) => bail!("{} is not inside the project root {}", path.display(), root.display()),
    }
}

/// One line of the lock.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LockEntry {
    pub name: String,
    pub sha256: String,
    pub file: PathBuf,
    pub start_line: usize,
    pub end_line: usize,
}

impl LockEntry {
    pub fn location(&self) -> String {
        location(&self.file, self.start_line, self.end_line)
    }
}

/// The fingerprints a page was rendered from, sorted by region name.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Lock {
    pub entries: Vec<LockEntry>,
}

/// The lock's first lines; `{id}` is the chapter.
fn lock_header(chapter: &str) -> String {
    format!(
        "# Fingerprints of the code regions chapter {chapter}'s page shows: name, sha256 of the region's\n\
# bytes, and where it was (file:first-last line). Do not edit by hand; regenerate with:\n\
#   course-check regions {chapter} --write\n"
    )
}

impl Lock {
    pub fn from_regions(regions: &[Region]) -> Lock {
        let mut entries: Vec<LockEntry> = regions
            .iter()
            .map(|r| LockEntry {
                name: r.name.clone(),
                sha256: r.sha256.clone(),
                file: r.file.clone(),
                start_line: r.start_line,
                end_line: r.end_line,
            })
            .collect();
        entries.sort_by(|a, b| a.name.cmp(&b.name));
        Lock { entries }
    }

    pub fn get(&self, name: &str) -> Option<&LockEntry> {
        self.entries.iter().find(|e| e.name == name)
    }

    /// One line per region, `name sha256 file:start-end`, sorted by name: a region's change
    /// is a one-line diff.
    pub fn render(&self, chapter: &str) -> String {
        let mut out = lock_header(chapter);
        let mut sorted: Vec<&LockEntry> = self.entries.iter().collect();
        sorted.sort_by(|a, b| a.name.cmp(&b.name));
        for e in sorted {
            out.push_str(&format!("{} {} {}\n", e.name, e.sha256, e.location()));
        }
        out
    }

    /// Parses a lock; `origin` names it in errors (`regions.lock:3: ...`).
    pub fn parse(text: &str, origin: &str) -> Result<Lock> {
        let mut entries = Vec::new();
        let mut seen: BTreeMap<String, usize> = BTreeMap::new();
        for (i, raw) in text.lines().enumerate() {
            let n = i + 1;
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            let [name, sha, loc] = fields[..] else {
                bail!(
                    "{origin}:{n}: expected `name sha256 file:start-end`, found {} field(s): {line}",
                    fields.len()
                );
            };
            if !valid_name(name) {
                bail!("{origin}:{n}: invalid region name '{name}' (use a-z, 0-9, '_' and '-')");
            }
            if sha.len() != 64 || !sha.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
                bail!("{origin}:{n}: '{sha}' is not a lowercase hex sha256 (64 characters)");
            }
            let bad_loc = || format!("{origin}:{n}: '{loc}' is not a location like src/x.rs:10-20");
            let (file, lines) = loc.rsplit_once(':').with_context(bad_loc)?;
            let (start, end) = lines.split_once('-').with_context(bad_loc)?;
            let start: usize = start.parse().ok().with_context(bad_loc)?;
            let end: usize = end.parse().ok().with_context(bad_loc)?;
            if file.is_empty() || start == 0 || end < start {
                bail!(bad_loc());
            }
            if let Some(prev) = seen.insert(name.to_string(), n) {
                bail!("{origin}:{n}: region '{name}' is listed twice (also at line {prev})");
            }
            entries.push(LockEntry {
                name: name.to_string(),
                sha256: sha.to_string(),
                file: PathBuf::from(file),
                start_line: start,
                end_line: end,
            });
        }
        entries.sort_by(|a, b| a.name.cmp(&b.name));
        Ok(Lock { entries })
    }
}

/// Writes the lock of chapter `chapter` for `regions` to `path`, whole or not at all.
pub fn write_lock(path: &Path, chapter: &str, regions: &[Region]) -> Result<()> {
    crate::files::write_atomic(path, Lock::from_regions(regions).render(chapter).as_bytes())
}

/// `fix` is the command that creates the lock, for the error when it is missing.
pub fn read_lock(path: &Path, fix: &str) -> Result<Lock> {
    read_lock_shown(path, &path.display().to_string(), fix)
}

/// [`read_lock`], with `shown` naming the file in messages (as the course shows paths). Only
/// a missing lock is told to be created: an unreadable one was told so too, though it is there.
pub fn read_lock_shown(path: &Path, shown: &str, fix: &str) -> Result<Lock> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            bail!("{shown} is missing (create it with: {fix})")
        }
        Err(e) => return Err(e).with_context(|| format!("cannot read {shown} (regenerate it with: {fix})")),
    };
    Lock::parse(&text, shown)
}

/// The regions a page shows, in the order of `refs`; names no source defines are skipped
/// (the check reports them).
pub fn shown(regions: &[Region], refs: &[String]) -> Vec<Region> {
    refs.iter().filter_map(|name| regions.iter().find(|r| &r.name == name).cloned()).collect()
}

/// Why the sources, the lock and the page disagree. `fix` is the command that brings the
/// lock and the page back in line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Problem {
    /// Same name, different bytes: the page shows code that no longer exists.
    /// `crlf`: its lines now end in CRLF (a checkout that converts line endings drifts every
    /// region, and the fingerprints alone do not say why).
    Drifted { name: String, location: String, was: String, now: String, fix: String, crlf: bool },
    /// The page asks for a region that no source defines.
    UnknownReference { name: String, page: String },
    /// The lock pins a region the page no longer shows, or the sources no longer have.
    Removed { name: String, location: String, fix: String },
    /// The page shows a region the lock has never seen.
    New { name: String, location: String, fix: String },
}

impl Problem {
    pub fn name(&self) -> &str {
        match self {
            Problem::Drifted { name, .. }
            | Problem::UnknownReference { name, .. }
            | Problem::Removed { name, .. }
            | Problem::New { name, .. } => name,
        }
    }
}

fn short(sha: &str) -> &str {
    &sha[..sha.len().min(12)]
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Drifted { name, location, was, now, fix, crlf } => write!(
                f,
                "region '{name}' drifted: {location} fingerprint was {}..., now {}...{}; re-render with: {fix}",
                short(was),
                short(now),
                if *crlf {
                    " (its lines end in CRLF: a checkout that converts line endings, git's core.autocrlf?)"
                } else {
                    ""
                }
            ),
            Problem::UnknownReference { name, page } => {
                write!(f, "region '{name}' is referenced by {page} but no source file defines it")
            }
            Problem::Removed { name, location, fix } => write!(
                f,
                "region '{name}' is in the lock but the page no longer shows it or the sources no longer have it (it was at {location}); re-render with: {fix}"
            ),
            Problem::New { name, location, fix } => write!(
                f,
                "region '{name}' ({location}) is shown by the page but not in the lock; re-render with: {fix}"
            ),
        }
    }
}

/// Compares the regions a page shows (`page_refs`) with the lock, by fingerprint only: a
/// region that moved (other line numbers, same bytes) is fine, code outside regions is not
/// looked at, and regions the page does not show (another chapter's) are none of its
/// business. `page` names the chapter source in messages, `fix` the command that repairs the
/// lock. Problems come sorted by region name.
pub fn check_page(
    regions: &[Region],
    lock: &Lock,
    page_refs: &[String],
    page: &str,
    fix: &str,
) -> Result<(), Vec<Problem>> {
    let mut problems = Vec::new();
    let in_sources: BTreeMap<&str, &Region> = regions.iter().map(|r| (r.name.as_str(), r)).collect();
    let refs: BTreeSet<&str> = page_refs.iter().map(String::as_str).collect();
    for name in &refs {
        let Some(r) = in_sources.get(name) else {
            problems.push(Problem::UnknownReference { name: name.to_string(), page: page.to_string() });
            continue;
        };
        match lock.get(name) {
            Some(e) if e.sha256 != r.sha256 => problems.push(Problem::Drifted {
                name: r.name.clone(),
                location: r.location(),
                was: e.sha256.clone(),
                now: r.sha256.clone(),
                fix: fix.to_string(),
                crlf: r.text.contains("\r\n"),
            }),
            Some(_) => {}
            None => problems.push(Problem::New {
                name: r.name.clone(),
                location: r.location(),
                fix: fix.to_string(),
            }),
        }
    }
    for e in &lock.entries {
        if !refs.contains(e.name.as_str()) || !in_sources.contains_key(e.name.as_str()) {
            problems.push(Problem::Removed {
                name: e.name.clone(),
                location: e.location(),
                fix: fix.to_string(),
            });
        }
    }
    problems.sort_by(|a, b| a.name().cmp(b.name()));
    if problems.is_empty() { Ok(()) } else { Err(problems) }
}
