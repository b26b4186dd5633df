//! `wallclock.csv`: seconds for one default run, per hardware tier, as the page's table.

use std::path::Path;

use anyhow::{Context, Result, bail};

pub const HEADER: &str = "tier,wall_seconds,date,commit,cpu,cores";
/// The tiers the chapter page lists, in its order.
pub const TIERS: [&str; 4] = ["cpu-laptop", "mps", "t4", "4090"];

#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    pub tier: String,
    pub wall_seconds: f64,
    pub date: String,
    pub commit: String,
    pub cpu: String,
    pub cores: usize,
}

impl Row {
    fn to_line(&self) -> String {
        // Commas inside a CPU name would break the columns.
        let cpu = self.cpu.replace(',', " ");
        format!("{},{:.2},{},{},{},{}", self.tier, self.wall_seconds, self.date, self.commit, cpu, self.cores)
    }
}

pub fn parse(text: &str, origin: &str) -> Result<Vec<Row>> {
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h.trim() == HEADER => {}
        _ => bail!("{origin}:1: expected the header '{HEADER}'"),
    }
    let mut rows = Vec::new();
    for (i, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 6 {
            bail!("{origin}:{}: expected 6 columns, found {}", i + 2, f.len());
        }
        let wall_seconds = f[1]
            .parse()
            .with_context(|| format!("{origin}:{}: wall_seconds '{}' is not a number", i + 2, f[1]))?;
        let cores =
            f[5].parse().with_context(|| format!("{origin}:{}: cores '{}' is not a number", i + 2, f[5]))?;
        rows.push(Row {
            tier: f[0].to_string(),
            wall_seconds,
            date: f[2].to_string(),
            commit: f[3].to_string(),
            cpu: f[4].to_string(),
            cores,
        });
    }
    Ok(rows)
}

/// Writes or replaces the row of `row.tier`, keeping the others, in the page's tier order.
pub fn record(path: &Path, row: Row) -> Result<()> {
    let mut rows = match std::fs::read_to_string(path) {
        Ok(text) => parse(&text, &path.display().to_string())?,
        Err(_) => Vec::new(),
    };
    rows.retain(|r| r.tier != row.tier);
    rows.push(row);
    rows.sort_by_key(|r| TIERS.iter().position(|t| *t == r.tier).unwrap_or(TIERS.len()));
    let mut text = String::from(HEADER);
    text.push('\n');
    for r in &rows {
        text.push_str(&r.to_line());
        text.push('\n');
    }
    crate::fetch::write_atomic(path, text.as_bytes())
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

    fn row(tier: &str, s: f64) -> Row {
        Row {
            tier: tier.into(),
            wall_seconds: s,
            date: "2026-12-13".into(),
            commit: "abc".into(),
            cpu: "X, Y".into(),
            cores: 2,
        }
    }

    #[test]
    fn record_replaces_its_tier_and_keeps_the_others_in_page_order() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("wallclock.csv");
        record(&p, row("t4", 3.0)).unwrap();
        record(&p, row("cpu-laptop", 9.0)).unwrap();
        record(&p, row("cpu-laptop", 7.5)).unwrap();
        let rows = parse(&std::fs::read_to_string(&p).unwrap(), "w").unwrap();
        assert_eq!(
            rows.iter().map(|r| (r.tier.as_str(), r.wall_seconds)).collect::<Vec<_>>(),
            [("cpu-laptop", 7.5), ("t4", 3.0)]
        );
        assert_eq!(rows[0].cpu, "X  Y");
    }

    #[test]
    fn a_bad_row_names_file_and_line() {
        let err = parse("tier,wall_seconds,date,commit,cpu,cores\ncpu-laptop,fast,d,c,cpu,2\n", "w.csv")
            .unwrap_err();
        assert!(err.to_string().starts_with("w.csv:2: wall_seconds 'fast'"), "{err}");
    }

    #[test]
    fn today_is_a_plausible_date() {
        let d = today();
        assert_eq!(d.len(), 10);
        assert!(d.as_str() >= "2026-01-01", "{d}");
    }
}
