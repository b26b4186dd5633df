//! `wallclock.csv`: seconds for one default run, per hardware tier, as the page's table. One
//! parser for the checker that records a row and the page that shows them.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, anyhow, bail};

use crate::chapter::Chapter;
use crate::verify::Report;

pub const HEADER: &str = "tier,wall_seconds,date,commit,cpu,cores";
const COLUMNS: [&str; 6] = ["tier", "wall_seconds", "date", "commit", "cpu", "cores"];

#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub tier: String,
    pub wall_seconds: f64,
    pub date: String,
    pub commit: String,
    pub cpu: String,
    pub cores: usize,
}

/// A field as CSV writes it: quoted when it holds a comma, a quote or outer spaces.
fn field(s: &str) -> String {
    if s.contains([',', '"']) || s.trim() != s {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

impl Row {
    fn to_line(&self) -> String {
        format!(
            "{},{:.2},{},{},{},{}",
            field(&self.tier),
            self.wall_seconds,
            field(&self.date),
            field(&self.commit),
            field(&self.cpu),
            self.cores
        )
    }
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
            (false, '"') if cur.trim().is_empty() => {
                cur.clear();
                quoted = true;
            }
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

/// A plausible wall-clock time for one run, in seconds: more than nothing, under a day.
pub const MAX_SECONDS: f64 = 86_400.0;

fn seconds_ok(s: f64) -> bool {
    s.is_finite() && s > 0.0 && s < MAX_SECONDS
}

/// `YYYY-MM-DD` of a real day, the form [`today`] writes.
pub fn is_iso_date(s: &str) -> bool {
    let b = s.as_bytes();
    if b.len() != 10 || b[4] != b'-' || b[7] != b'-' {
        return false;
    }
    let num = |r: std::ops::Range<usize>| -> Option<u32> {
        b[r.clone()].iter().all(u8::is_ascii_digit).then(|| s[r].parse().ok()).flatten()
    };
    let (Some(y), Some(m), Some(d)) = (num(0..4), num(5..7), num(8..10)) else {
        return false;
    };
    let leap = (y % 4 == 0 && y % 100 != 0) || y % 400 == 0;
    let days = match m {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return false,
    };
    (1..=days).contains(&d)
}

/// What is wrong with a row beyond its fields' syntax: a tier the chapter does not list or a
/// second row of a tier (`seen`: tier, where its first row is), seconds no run takes, a date
/// not written as [`today`] writes it.
fn row_problem(r: &Row, tiers: &[&str], seen: &BTreeMap<String, String>) -> Option<String> {
    if !tiers.contains(&r.tier.as_str()) {
        return Some(format!("tier '{}' is not one of the chapter's tiers ({})", r.tier, tiers.join(", ")));
    }
    if let Some(first) = seen.get(&r.tier) {
        return Some(format!("tier '{}' already has a row ({first}); keep one row per tier", r.tier));
    }
    if !seconds_ok(r.wall_seconds) {
        return Some(format!("wall_seconds '{}' {SECONDS_RULE}", r.wall_seconds));
    }
    if !is_iso_date(&r.date) {
        return Some(format!("date '{}' is not a date like 2026-12-13 (YYYY-MM-DD)", r.date));
    }
    None
}

const SECONDS_RULE: &str = "is not a number of seconds one run takes (more than 0, under 86400: one day)";

/// The rows of a wallclock.csv, in file order, each of one of the chapter's `tiers` and each
/// tier once. The header names the columns (any order); blank lines are skipped. Every error
/// is one line: `ORIGIN:LINE: what is wrong`.
pub fn parse(text: &str, origin: &str, tiers: &[&str]) -> Result<Vec<Row>> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty());
    let Some((hn, header)) = lines.next() else {
        bail!("{origin}: empty; expected the header {HEADER}");
    };
    let header = csv_fields(header).map_err(|e| anyhow!("{origin}:{}: {e}", hn + 1))?;
    let mut index = [0usize; 6];
    for (slot, col) in index.iter_mut().zip(COLUMNS) {
        *slot = header
            .iter()
            .position(|h| h == col)
            .ok_or_else(|| anyhow!("{origin}:{}: no '{col}' column (expected {HEADER})", hn + 1))?;
    }
    if let Some(extra) = header.iter().find(|h| !COLUMNS.contains(&h.as_str())) {
        bail!("{origin}:{}: unknown column '{extra}' (expected {HEADER})", hn + 1);
    }
    let mut rows = Vec::new();
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for (i, line) in lines {
        let n = i + 1;
        let f = csv_fields(line).map_err(|e| anyhow!("{origin}:{n}: {e}"))?;
        if f.len() != header.len() {
            bail!("{origin}:{n}: expected {} fields like the header, found {}", header.len(), f.len());
        }
        let get = |col: usize| f[index[col]].clone();
        let tier = get(0);
        if tier.is_empty() {
            bail!("{origin}:{n}: empty tier");
        }
        // As written, so `1e308` is not shown as 309 digits.
        let wall_seconds: f64 = get(1)
            .parse()
            .ok()
            .filter(|s| seconds_ok(*s))
            .ok_or_else(|| anyhow!("{origin}:{n}: wall_seconds '{}' {SECONDS_RULE}", get(1)))?;
        let cores: usize = get(5)
            .parse()
            .ok()
            .filter(|c| *c > 0)
            .ok_or_else(|| anyhow!("{origin}:{n}: cores '{}' is not a whole number of cores", get(5)))?;
        let row = Row { tier, wall_seconds, date: get(2), commit: get(3), cpu: get(4), cores };
        if let Some(e) = row_problem(&row, tiers, &seen) {
            bail!("{origin}:{n}: {e}");
        }
        seen.insert(row.tier.clone(), format!("line {n}"));
        rows.push(row);
    }
    Ok(rows)
}

/// [`parse`]'s rules over rows already in hand (the page's input): `origin` names the file
/// they stand for, and a row is named by its place.
pub fn check_rows(rows: &[Row], tiers: &[&str], origin: &str) -> Result<()> {
    let mut seen: BTreeMap<String, String> = BTreeMap::new();
    for (i, r) in rows.iter().enumerate() {
        if let Some(e) = row_problem(r, tiers, &seen) {
            bail!("{origin}: row {}: {e}", i + 1);
        }
        seen.insert(r.tier.clone(), format!("row {}", i + 1));
    }
    Ok(())
}

/// Writes or replaces the row of `row.tier`, keeping the others, in `tiers` order (the
/// chapter's tiers; the file holds no others). The file is replaced whole or not at all, and
/// only with rows [`parse`] reads back.
pub fn record(path: &Path, row: Row, tiers: &[&str]) -> Result<()> {
    let shown = path.display().to_string();
    let mut rows = read(path, &shown, tiers)?;
    rows.retain(|r| r.tier != row.tier);
    rows.push(row);
    rows.sort_by_key(|r| tiers.iter().position(|t| *t == r.tier));
    check_rows(&rows, tiers, &shown).map_err(|e| anyhow!("{e}; nothing recorded"))?;
    let mut text = String::from(HEADER);
    text.push('\n');
    for r in &rows {
        text.push_str(&r.to_line());
        text.push('\n');
    }
    crate::files::write_atomic(path, text.as_bytes())
}

/// [`parse`] of the file at `path` (named `origin` in errors); no rows when there is no file yet.
pub fn read(path: &Path, origin: &str, tiers: &[&str]) -> Result<Vec<Row>> {
    match std::fs::read_to_string(path) {
        Ok(text) => parse(&text, origin, tiers),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(e).with_context(|| format!("cannot read {origin}")),
    }
}

/// What `--record-wallclock` asks of a check, before it runs: the chapter's own (its seeds,
/// its Menagerie ref, its registry, its settings), a registry with a run timed alone, and a
/// wallclock.csv [`record`] can rewrite. Otherwise the whole check ran, wrote report.json,
/// and only then said nothing could be recorded, or recorded a check that was not the
/// chapter's.
pub struct Recording<'a> {
    pub tier: &'a str,
    pub base: &'a crate::config::RunConfig,
    pub seeds: &'a [u64],
    pub menagerie_ref: &'a str,
    pub registry: &'a crate::claims::Registry,
    pub registry_path: &'a Path,
}

pub fn can_record(chapter: &Chapter, r: &Recording) -> Result<()> {
    let Recording { tier, base, seeds, menagerie_ref, registry, registry_path } = *r;
    // A row stands for the chapter's own check; one over other seeds printed "not ch5.8's
    // own check" and then recorded its time anyway.
    if seeds != chapter.seeds {
        bail!(
            "--record-wallclock records the chapter's own check, over its seeds {:?}; drop --seeds {}",
            chapter.seeds,
            seeds.iter().map(u64::to_string).collect::<Vec<_>>().join(",")
        );
    }
    // A row at another ref or under other claims was printed "not ch5.8's own check" and then
    // recorded over the measured row.
    if menagerie_ref != chapter.model.menagerie_ref {
        bail!(
            "--record-wallclock records the chapter's own check, at its menagerie ref {}; drop --menagerie-ref {menagerie_ref}",
            chapter.model.menagerie_ref
        );
    }
    if !chapter.is_own_registry(registry_path) {
        bail!(
            "--record-wallclock records the chapter's own check, with the claims of {}; drop --registry {}",
            chapter.show(&chapter.registry_path()),
            registry_path.display()
        );
    }
    let device = chapter.tier_device(tier);
    if base.device != device {
        bail!(
            "--record-wallclock: tier '{tier}' records time trained on {}, and this check would train on {}; drop --device (a check trains on its tier's device)",
            device.name(),
            base.device.name()
        );
    }
    if *base != chapter.check_settings(tier) {
        bail!("{RECORDS_DEFAULTS}");
    }
    if !registry.runs.values().any(|r| r.timed_alone) {
        bail!(
            "--record-wallclock records the run the registry times alone, and {} has none: add a run with \"timed_alone\": true and no settings (a repeat of the first seed); nothing run",
            chapter.show(registry_path)
        );
    }
    let path = chapter.wallclock_path();
    read(&path, &chapter.show(&path), &chapter.tier_ids()).map(drop).map_err(|e| anyhow!("{e}; nothing run"))
}

const RECORDS_DEFAULTS: &str =
    "--record-wallclock records the chapter's default settings only; drop the config flags";

/// The wall-clock row of a check: one run of the chapter's own settings, timed alone after
/// the parallel part (`--record-wallclock`).
pub fn row_from_report(chapter: &Chapter, report: &Report) -> Result<Row> {
    if report.config != chapter.check_settings(&report.tier) {
        bail!("{RECORDS_DEFAULTS}");
    }
    let wall_seconds =
        report.seconds.get("one_run_alone").copied().context("the report has no run timed alone")?;
    Ok(Row {
        tier: report.tier.clone(),
        wall_seconds,
        date: today(),
        commit: commit(&chapter.root),
        cpu: cpu_model(),
        cores: cores(),
    })
}

/// The tier this machine looks like: an NVIDIA card by name, Apple silicon, or a CPU.
pub fn detect_tier() -> String {
    if let Ok(out) = std::process::Command::new("nvidia-smi").arg("-L").output() {
        let names = String::from_utf8_lossy(&out.stdout).to_lowercase();
        if names.contains("4090") {
            return "4090".to_string();
        }
        if names.contains("t4") {
            return "t4".to_string();
        }
    }
    if cfg!(all(target_os = "macos", target_arch = "aarch64")) {
        return "mps".to_string();
    }
    "cpu-laptop".to_string()
}

pub fn cpu_model() -> String {
    cpuinfo("model name").unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// The first CPU's value of a /proc/cpuinfo field ("model name", "cpu family", "flags"...).
pub fn cpuinfo(field: &str) -> Option<String> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    info.lines()
        .filter_map(|l| l.split_once(':'))
        .find(|(key, _)| key.trim() == field)
        .map(|(_, value)| value.trim().to_string())
}

pub fn cores() -> usize {
    std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1)
}

pub fn commit(root: &Path) -> String {
    std::process::Command::new("git")
        .args(["rev-parse", "--short", "HEAD"])
        .current_dir(root)
        .output()
        .ok()
        .filter(|o| o.status.success())
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|| "unknown".to_string())
}

/// Today's date (UTC) as YYYY-MM-DD, from the days since 1970 (Howard Hinnant's algorithm).
pub fn today() -> String {
    let secs =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let z = (secs / 86_400) as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}-{m:02}-{d:02}")
}

#[cfg(test)]
mod tests {
    use super::*;

    const TIERS: [&str; 4] = ["cpu-laptop", "mps", "t4", "4090"];

    fn row(tier: &str, s: f64) -> Row {
        Row {
            tier: tier.into(),
            wall_seconds: s,
            date: "2026-12-13".into(),
            commit: "abc".into(),
            cpu: "X, \"Y\"".into(),
            cores: 2,
        }
    }

    #[test]
    fn record_replaces_its_tier_and_keeps_the_others_in_the_given_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("wallclock.csv");
        record(&p, row("4090", 30.0), &TIERS).unwrap();
        record(&p, row("t4", 3.0), &TIERS).unwrap();
        record(&p, row("cpu-laptop", 9.0), &TIERS).unwrap();
        record(&p, row("cpu-laptop", 7.5), &TIERS).unwrap();
        let rows = parse(&std::fs::read_to_string(&p).unwrap(), "w", &TIERS).unwrap();
        assert_eq!(
            rows.iter().map(|r| (r.tier.as_str(), r.wall_seconds)).collect::<Vec<_>>(),
            [("cpu-laptop", 7.5), ("t4", 3.0), ("4090", 30.0)]
        );
        // A CPU name with a comma and quotes survives the round trip.
        assert_eq!(rows[0].cpu, "X, \"Y\"");
        // Another order is the caller's to give.
        let other = ["t4", "4090", "cpu-laptop"];
        record(&p, row("t4", 3.0), &other).unwrap();
        let rows = parse(&std::fs::read_to_string(&p).unwrap(), "w", &other).unwrap();
        assert_eq!(rows[0].tier, "t4");
    }

    #[test]
    fn record_writes_only_what_parse_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("wallclock.csv");
        let e = record(&p, row("rpi5", 30.0), &TIERS).unwrap_err().to_string();
        assert!(
            e.contains("tier 'rpi5' is not one of the chapter's tiers") && e.ends_with("nothing recorded"),
            "{e}"
        );
        let e = record(&p, row("t4", f64::INFINITY), &TIERS).unwrap_err().to_string();
        assert!(e.contains("wall_seconds 'inf' is not a number of seconds one run takes"), "{e}");
        assert!(!p.exists(), "nothing written");
        // The date the writer writes is the date the reader wants.
        record(&p, Row { date: today(), ..row("t4", 3.0) }, &TIERS).unwrap();
        assert_eq!(parse(&std::fs::read_to_string(&p).unwrap(), "w", &TIERS).unwrap()[0].date, today());
        // A file the reader refuses is not rewritten over.
        std::fs::write(&p, "tier,wall_seconds,date,commit,cpu,cores\ntpu,1,2026-01-01,c,x,2\n").unwrap();
        let e = record(&p, row("t4", 3.0), &TIERS).unwrap_err().to_string();
        assert!(
            e.ends_with(":2: tier 'tpu' is not one of the chapter's tiers (cpu-laptop, mps, t4, 4090)"),
            "{e}"
        );
    }

    fn err(text: &str) -> String {
        let e = parse(text, "wallclock.csv", &TIERS).unwrap_err().to_string();
        assert!(!e.contains('\n'), "one line: {e}");
        e
    }

    #[test]
    fn every_bad_input_names_the_line() {
        let h = "tier,wall_seconds,date,commit,cpu,cores\n";
        assert_eq!(
            err(""),
            "wallclock.csv: empty; expected the header tier,wall_seconds,date,commit,cpu,cores"
        );
        assert_eq!(
            err("tier,wall_seconds\n"),
            "wallclock.csv:1: no 'date' column (expected tier,wall_seconds,date,commit,cpu,cores)"
        );
        assert_eq!(
            err("tier,wall_seconds,date,commit,cpu,cores,gpu\n"),
            "wallclock.csv:1: unknown column 'gpu' (expected tier,wall_seconds,date,commit,cpu,cores)"
        );
        let secs = "is not a number of seconds one run takes (more than 0, under 86400: one day)";
        for (bad, line) in
            [("fast", 2), ("-1", 2), ("0", 2), ("-0", 2), ("NaN", 2), ("inf", 2), ("-inf", 2), ("1e308", 2)]
        {
            assert_eq!(
                err(&format!("{h}cpu-laptop,{bad},2026-01-01,c,cpu,2\n")),
                format!("wallclock.csv:{line}: wall_seconds '{bad}' {secs}")
            );
        }
        assert_eq!(
            err(&format!("{h}\nt4,86400,2026-01-01,c,cpu,2\n")),
            format!("wallclock.csv:3: wall_seconds '86400' {secs}")
        );
        assert_eq!(
            err(&format!("{h}t4,1,2026-01-01,c,cpu,two\n")),
            "wallclock.csv:2: cores 'two' is not a whole number of cores"
        );
        assert_eq!(
            err(&format!("{h}t4,1,d,c,cpu\n")),
            "wallclock.csv:2: expected 6 fields like the header, found 5"
        );
        assert_eq!(err(&format!("{h},1,d,c,cpu,2\n")), "wallclock.csv:2: empty tier");
        assert_eq!(err(&format!("{h}t4,1,d,c,\"cpu,2\n")), "wallclock.csv:2: unterminated quoted field");
    }

    #[test]
    fn tiers_come_from_the_chapter_once_each_and_dates_are_iso_days() {
        let h = "tier,wall_seconds,date,commit,cpu,cores\n";
        assert_eq!(
            err(&format!("{h}t4,1,2026-01-01,c,cpu,2\ntpu,1,2026-01-01,c,cpu,2\n")),
            "wallclock.csv:3: tier 'tpu' is not one of the chapter's tiers (cpu-laptop, mps, t4, 4090)"
        );
        // A tier is one row: no "last one wins".
        assert_eq!(
            err(&format!(
                "{h}t4,1,2026-01-01,c,cpu,2\n\nmps,2,2026-01-01,c,cpu,2\nt4,9,2026-02-01,c,cpu,2\n"
            )),
            "wallclock.csv:5: tier 't4' already has a row (line 2); keep one row per tier"
        );
        for bad in [
            "yesterday",
            "",
            "2026-1-01",
            "2026/01/01",
            "2026-13-01",
            "2026-02-30",
            "2025-02-29",
            "2026-01-01T00:00",
            "+026-01-01",
        ] {
            assert_eq!(
                err(&format!("{h}t4,1,{bad},c,cpu,2\n")),
                format!("wallclock.csv:2: date '{bad}' is not a date like 2026-12-13 (YYYY-MM-DD)")
            );
        }
        for good in ["2024-02-29", "2026-12-31", "2000-02-29", "2026-01-01"] {
            assert!(is_iso_date(good), "{good}");
        }
        assert!(!is_iso_date("1900-02-29"));
        // The rows the page is given, checked by the same rules.
        let rows = [row("t4", 1.0), row("t4", 2.0)];
        assert_eq!(
            check_rows(&rows, &TIERS, "w.csv").unwrap_err().to_string(),
            "w.csv: row 2: tier 't4' already has a row (row 1); keep one row per tier"
        );
        assert!(check_rows(&rows[..1], &TIERS, "w.csv").is_ok());
    }

    #[test]
    fn columns_in_any_order_quotes_and_blank_lines() {
        let rows = parse(
            "cores,tier,wall_seconds,date,commit,cpu\n\n8, t4 ,12.5,2026-01-02,abc,\"A, B\"\n",
            "w",
            &TIERS,
        )
        .unwrap();
        assert_eq!(
            rows,
            [Row {
                tier: "t4".into(),
                wall_seconds: 12.5,
                date: "2026-01-02".into(),
                commit: "abc".into(),
                cpu: "A, B".into(),
                cores: 8
            }]
        );
    }

    #[test]
    fn a_row_comes_only_from_a_run_of_the_chapters_settings_timed_alone() {
        let ch = crate::chapter::find(Path::new(env!("CARGO_MANIFEST_DIR")), "ch5.8").unwrap();
        let mut rep: Report = serde_json::from_str(include_str!("../tests/fixtures/report.json")).unwrap();
        assert_eq!(row_from_report(&ch, &rep).unwrap_err().to_string(), "the report has no run timed alone");
        rep.seconds.insert("one_run_alone".into(), 24.5);
        let row = row_from_report(&ch, &rep).unwrap();
        assert_eq!((row.tier.as_str(), row.wall_seconds, row.cores > 0), ("cpu-laptop", 24.5, true));
        rep.config.epochs += 1;
        assert!(row_from_report(&ch, &rep).unwrap_err().to_string().contains("default settings only"));
    }

    #[test]
    fn today_is_a_plausible_date() {
        let d = today();
        assert_eq!(d.len(), 10);
        assert!(d.as_str() >= "2026-01-01", "{d}");
    }
}
