//! `wallclock.csv`: seconds for one default run, per hardware tier, as the page's table. One
//! parser for the checker that records a row and the page that shows them.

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

/// The rows of a wallclock.csv, in file order. The header names the columns (any order);
/// blank lines are skipped. Every error is one line: `ORIGIN:LINE: what is wrong`.
pub fn parse(text: &str, origin: &str) -> Result<Vec<Row>> {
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
        let wall_seconds: f64 =
            get(1).parse().ok().filter(|s: &f64| s.is_finite() && *s >= 0.0).ok_or_else(|| {
                anyhow!("{origin}:{n}: wall_seconds '{}' is not a number of seconds", get(1))
            })?;
        let cores: usize = get(5)
            .parse()
            .ok()
            .filter(|c| *c > 0)
            .ok_or_else(|| anyhow!("{origin}:{n}: cores '{}' is not a whole number of cores", get(5)))?;
        rows.push(Row { tier, wall_seconds, date: get(2), commit: get(3), cpu: get(4), cores });
    }
    Ok(rows)
}

/// Writes or replaces the row of `row.tier`, keeping the others, in `tiers` order (tiers not
/// listed go last, in file order). The file is replaced whole or not at all.
pub fn record(path: &Path, row: Row, tiers: &[&str]) -> Result<()> {
    let mut rows = match std::fs::read_to_string(path) {
        Ok(text) => parse(&text, &path.display().to_string())?,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    rows.retain(|r| r.tier != row.tier);
    rows.push(row);
    rows.sort_by_key(|r| tiers.iter().position(|t| *t == r.tier).unwrap_or(tiers.len()));
    let mut text = String::from(HEADER);
    text.push('\n');
    for r in &rows {
        text.push_str(&r.to_line());
        text.push('\n');
    }
    crate::files::write_atomic(path, text.as_bytes())
}

/// The wall-clock row of a check: one run of the chapter's own settings, timed alone after
/// the parallel part (`--record-wallclock`).
pub fn row_from_report(chapter: &Chapter, report: &Report) -> Result<Row> {
    if report.config != chapter.run {
        bail!("--record-wallclock records the chapter's default settings only; drop the config flags");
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
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines().find_map(|l| {
                l.strip_prefix("model name").map(|v| v.trim_start_matches([' ', '\t', ':']).to_string())
            })
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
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
        record(&p, row("rpi5", 30.0), &TIERS).unwrap();
        record(&p, row("t4", 3.0), &TIERS).unwrap();
        record(&p, row("cpu-laptop", 9.0), &TIERS).unwrap();
        record(&p, row("cpu-laptop", 7.5), &TIERS).unwrap();
        let rows = parse(&std::fs::read_to_string(&p).unwrap(), "w").unwrap();
        assert_eq!(
            rows.iter().map(|r| (r.tier.as_str(), r.wall_seconds)).collect::<Vec<_>>(),
            [("cpu-laptop", 7.5), ("t4", 3.0), ("rpi5", 30.0)]
        );
        // A CPU name with a comma and quotes survives the round trip.
        assert_eq!(rows[0].cpu, "X, \"Y\"");
        // Another order is the caller's to give.
        record(&p, row("t4", 3.0), &["t4"]).unwrap();
        let rows = parse(&std::fs::read_to_string(&p).unwrap(), "w").unwrap();
        assert_eq!(rows[0].tier, "t4");
    }

    fn err(text: &str) -> String {
        let e = parse(text, "wallclock.csv").unwrap_err().to_string();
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
        assert_eq!(
            err(&format!("{h}cpu-laptop,fast,d,c,cpu,2\n")),
            "wallclock.csv:2: wall_seconds 'fast' is not a number of seconds"
        );
        assert_eq!(
            err(&format!("{h}\nt4,-1,d,c,cpu,2\n")),
            "wallclock.csv:3: wall_seconds '-1' is not a number of seconds"
        );
        assert_eq!(
            err(&format!("{h}t4,1,d,c,cpu,two\n")),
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
    fn columns_in_any_order_quotes_and_blank_lines() {
        let rows =
            parse("cores,tier,wall_seconds,date,commit,cpu\n\n8, t4 ,12.5,2026-01-02,abc,\"A, B\"\n", "w")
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
