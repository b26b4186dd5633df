//! `dataset check DIR`: validates a dataset against the v3.0 format (§2-§6), one finding a line.
//!
//! It goes further than [`read_dataset`] (which stops at the first rule the loader relies on):
//! meta files present, features well formed, frame indices and timestamps consistent, the
//! per-episode and global stats present and equal to a recomputation from the rows, and the
//! components that never vary noted. Severity says what breaks:
//! * error: lerobot's loader or a training run on the dataset goes wrong;
//! * warning: lerobot copes but a tool or a reader may not (e.g. stale bookkeeping stats,
//!   which `lerobot-edit-dataset` itself leaves after renumbering episodes);
//! * note: worth knowing, not wrong (a constant state component, an unused task).

use std::collections::HashMap;
use std::fmt;
use std::path::Path;

use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef};
use arrow_schema::DataType;

use super::read::{open, parquet_files, read_columns};
use super::stats::{self, DatasetStats, STAT_KEYS};
use super::{ACTION_KEY, DATA_PATH_TEMPLATE, DEFAULT_FEATURES, Info, LoadedDataset, STATE_KEY};

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Severity {
    Error,
    Warning,
    Note,
}

impl fmt::Display for Severity {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(match self {
            Severity::Error => "error",
            Severity::Warning => "warning",
            Severity::Note => "note",
        })
    }
}

/// One thing found: the file (relative to the dataset root), the rule, what is wrong.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    pub severity: Severity,
    pub file: String,
    /// Short rule id, e.g. `stats-episode`, `features`, `constant`.
    pub rule: &'static str,
    pub message: String,
}

/// `error: meta/info.json: [features] feature 'action' ...`
impl fmt::Display for Finding {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "{}: {}: [{}] {}", self.severity, self.file, self.rule, self.message)
    }
}

/// Whether any finding is an error (what `dataset check` exits 1 on).
pub fn has_errors(findings: &[Finding]) -> bool {
    findings.iter().any(|f| f.severity == Severity::Error)
}

/// Relative tolerance of stats comparisons (ours reproduce lerobot bit for bit; aggregation
/// order alone moves the last bits), plus an absolute floor for values near zero.
const REL_TOL: f64 = 1e-5;
const ABS_TOL: f64 = 1e-7;
/// lerobot's default `tolerance_s` for timestamps.
const TIMESTAMP_TOL_S: f64 = 1e-4;

struct Out<'a> {
    root: &'a Path,
    findings: Vec<Finding>,
}

impl Out<'_> {
    fn push(&mut self, severity: Severity, file: &str, rule: &'static str, message: impl Into<String>) {
        // Reader messages carry absolute paths; the finding's file already says where.
        let prefix = format!("{}/", self.root.display());
        let message = message.into().replace(&prefix, "");
        let message = super::read::one_line(message);
        // The finding names its file already.
        let message = message.strip_prefix(&format!("{file}: ")).map(str::to_string).unwrap_or(message);
        self.findings.push(Finding { severity, file: file.to_string(), rule, message });
    }
}

/// Checks the dataset at `root`; findings sorted by severity (errors first), then file.
pub fn check(root: &Path) -> Vec<Finding> {
    let mut out = Out { root, findings: Vec::new() };
    check_into(root, &mut out);
    out.findings.sort_by(|a, b| (a.severity, &a.file).cmp(&(b.severity, &b.file)));
    out.findings
}

fn check_into(root: &Path, out: &mut Out) {
    if !root.is_dir() {
        out.push(Severity::Error, ".", "meta-files", format!("{}: not a directory", root.display()));
        return;
    }
    for (rel, what) in
        [("meta/info.json", "the dataset description"), ("meta/tasks.parquet", "the task strings")]
    {
        if let Some(wrong) = crate::files::not_a_file(&root.join(rel)) {
            out.push(Severity::Error, rel, "meta-files", format!("{wrong} ({what})"));
        } else if !root.join(rel).is_file() {
            out.push(Severity::Error, rel, "meta-files", format!("missing ({what})"));
        }
    }
    // lerobot loads a dataset without it (meta.stats is None) and course-check trains from the
    // data's own range, so only lerobot's own policies miss it.
    if let Some(wrong) = crate::files::not_a_file(&root.join("meta/stats.json")) {
        out.push(Severity::Error, "meta/stats.json", "meta-files", wrong);
    } else if !root.join("meta/stats.json").is_file() {
        out.push(
            Severity::Warning,
            "meta/stats.json",
            "meta-files",
            "missing: lerobot loads the dataset without it, but its policies' normalisers read it",
        );
    }
    for (rel, what) in [("meta/episodes", "episodes metadata"), ("data", "data")] {
        match parquet_files(&root.join(rel)) {
            Ok(f) if f.is_empty() => out.push(
                Severity::Error,
                rel,
                "meta-files",
                format!("no {what} files ({rel}/chunk-*/file-*.parquet)"),
            ),
            Ok(_) => {}
            Err(e) => out.push(Severity::Error, rel, "meta-files", format!("{e:#}")),
        }
    }
    let info = match super::read_info(&root.join("meta/info.json")) {
        Ok(i) => i,
        Err(e) => {
            if root.join("meta/info.json").is_file() {
                out.push(Severity::Error, "meta/info.json", "info", format!("{e:#}"));
            }
            return;
        }
    };
    check_info(&info, out);
    check_videos(root, &info, out);
    let ds = match super::read_dataset(root) {
        Ok(ds) => ds,
        Err(e) => {
            let msg = format!("{e:#}");
            let file = file_of(&msg, root);
            // A missing file is already one error above.
            if !out.findings.iter().any(|f| f.severity == Severity::Error && f.file == file) {
                out.push(Severity::Error, &file, "read", msg);
            }
            return;
        }
    };
    check_rows(&ds, out);
    check_constant(&ds, out);
    check_stats(root, &ds, out);
}

/// A video feature's frames are not read here, but lerobot's loader needs where they are: a
/// `video_path` in info.json and each episode's `videos/<key>/...` columns in meta/episodes
/// (without them it stops with a KeyError). Before, such a dataset was "0 errors".
fn check_videos(root: &Path, info: &Info, out: &mut Out) {
    let videos: Vec<&str> =
        info.features.iter().filter(|(_, f)| f.dtype == "video").map(|(k, _)| k).collect();
    if videos.is_empty() {
        return;
    }
    if info.video_path.is_none() {
        for key in &videos {
            out.push(
                Severity::Error,
                "meta/info.json",
                "features",
                format!("feature '{key}' is video but video_path is null: lerobot cannot find its files"),
            );
        }
    }
    let Ok(files) = parquet_files(&root.join("meta/episodes")) else { return };
    for file in files {
        let Ok(reader) = open(&file) else { continue };
        let schema = reader.schema().clone();
        let rel = file.strip_prefix(root).unwrap_or(&file).display().to_string();
        for key in &videos {
            let missing: Vec<String> = ["chunk_index", "file_index", "from_timestamp", "to_timestamp"]
                .iter()
                .map(|c| format!("videos/{key}/{c}"))
                .filter(|c| schema.field_with_name(c).is_err())
                .collect();
            if !missing.is_empty() {
                out.push(
                    Severity::Error,
                    &rel,
                    "features",
                    format!(
                        "video feature '{key}' has no {} column{}: lerobot's loader cannot find its frames",
                        missing.join(", "),
                        if missing.len() > 1 { "s" } else { "" }
                    ),
                );
            }
        }
    }
}

/// The root-relative file a reader message starts with (`<root>/meta/x: ...`).
fn file_of(msg: &str, root: &Path) -> String {
    let prefix = format!("{}/", root.display());
    msg.strip_prefix(&prefix).and_then(|rest| rest.split(": ").next()).unwrap_or("").to_string()
}

fn check_info(info: &Info, out: &mut Out) {
    const F: &str = "meta/info.json";
    for (key, spec) in info.features.iter() {
        let dtype = spec.dtype.as_str();
        if matches!(dtype, "image" | "video") {
            out.push(
                Severity::Note,
                F,
                "features",
                format!("feature '{key}' is {dtype}: not checked (course-check reads state-only datasets)"),
            );
            continue;
        }
        // lerobot takes any numpy dtype; only a name numpy lacks is wrong.
        const NUMPY: [&str; 14] = [
            "float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32",
            "uint64", "bool", "string", "str",
        ];
        if !NUMPY.contains(&dtype) {
            out.push(Severity::Error, F, "features", format!("feature '{key}' has unknown dtype {dtype:?}"));
        }
        if spec.shape.is_empty() || spec.shape.contains(&0) {
            out.push(Severity::Error, F, "features", format!("feature '{key}' has shape {:?}", spec.shape));
        }
        if let (Some(names), [n]) = (&spec.names, spec.shape.as_slice()) {
            if names.len() != *n {
                out.push(
                    Severity::Error,
                    F,
                    "features",
                    format!("feature '{key}' has shape [{n}] but {} names", names.len()),
                );
            }
            let mut seen = std::collections::HashSet::new();
            for name in names {
                if !seen.insert(name) {
                    out.push(
                        Severity::Warning,
                        F,
                        "features",
                        format!("feature '{key}' names '{name}' twice"),
                    );
                }
            }
        }
    }
    for key in [STATE_KEY, ACTION_KEY] {
        match info.features.get(key) {
            None => {
                out.push(Severity::Error, F, "features", format!("no '{key}' feature (training needs it)"))
            }
            Some(s) if s.names.is_none() => out.push(
                Severity::Warning,
                F,
                "features",
                format!("feature '{key}' has no component names (nothing to match an environment against)"),
            ),
            Some(_) => {}
        }
    }
    for (key, dtype) in DEFAULT_FEATURES {
        match info.features.get(key) {
            None => out.push(Severity::Error, F, "features", format!("lacks the default feature '{key}'")),
            Some(s) if s.dtype != dtype => out.push(
                Severity::Error,
                F,
                "features",
                format!("feature '{key}' has dtype {:?}, lerobot writes {dtype:?}", s.dtype),
            ),
            Some(_) => {}
        }
    }
    let want = format!("0:{}", info.total_episodes);
    match info.splits.as_ref().and_then(|s| s.get("train")) {
        Some(t) if *t == want => {}
        Some(t) => out.push(
            Severity::Warning,
            F,
            "info",
            format!("splits.train is {t:?} but the dataset has {} episodes ({want:?})", info.total_episodes),
        ),
        None => out.push(Severity::Warning, F, "info", "no splits.train (lerobot writes \"0:N\")"),
    }
    match info.data_path.as_deref() {
        Some(DATA_PATH_TEMPLATE) => {}
        Some(p) => out.push(
            Severity::Warning,
            F,
            "info",
            format!("data_path is {p:?}; the loader globs data/*/*.parquet regardless, lerobot's tools use the template {DATA_PATH_TEMPLATE:?}"),
        ),
        None => out.push(Severity::Warning, F, "info", "no data_path (lerobot's tools need it)"),
    }
    if info.total_tasks.is_none() {
        out.push(Severity::Warning, F, "info", "no total_tasks");
    }
}

/// frame_index counts 0.. within each episode; timestamps follow frame_index / fps.
fn check_rows(ds: &LoadedDataset, out: &mut Out) {
    let fps = ds.info.fps as f64;
    let mut bad_ts = None;
    for (e, ep) in ds.episodes.iter().enumerate() {
        let Some(rows) = ds.episode_rows(e) else { continue };
        for (k, i) in rows.clone().enumerate() {
            if ds.frame_index[i] != k as i64 {
                let file = data_file_of(ds, i);
                out.push(
                    Severity::Error,
                    &file,
                    "frame-index",
                    format!(
                        "global row {i} (frame {k} of episode {}) has frame_index {}; frames count 0.. within an episode",
                        ep.episode_index, ds.frame_index[i]
                    ),
                );
                return;
            }
            let expect = k as f64 / fps;
            if bad_ts.is_none() && (ds.timestamp[i] as f64 - expect).abs() > TIMESTAMP_TOL_S {
                bad_ts = Some((i, k, ds.timestamp[i], expect));
            }
        }
    }
    if let Some((i, k, t, expect)) = bad_ts {
        let file = data_file_of(ds, i);
        out.push(
            Severity::Warning,
            &file,
            "timestamp",
            format!(
                "global row {i} (frame {k}) has timestamp {t} but frame_index / fps = {expect} (tolerance {TIMESTAMP_TOL_S} s); video decoding and lerobot's tolerance checks rely on it"
            ),
        );
    }
    let mut used = vec![false; ds.tasks.len()];
    for &t in &ds.task_index {
        used[t as usize] = true;
    }
    for (t, u) in used.iter().enumerate() {
        if !u {
            out.push(
                Severity::Note,
                "meta/tasks.parquet",
                "tasks",
                format!("task {t} {:?} is used by no frame", ds.tasks[t]),
            );
        }
    }
}

fn data_file_of(ds: &LoadedDataset, row: usize) -> String {
    let Some(e) = ds.episode_index.get(row).and_then(|&e| ds.episodes.get(e as usize)) else {
        return "data".into();
    };
    super::data_file_path(e.data_chunk_index as usize, e.data_file_index as usize).display().to_string()
}

fn names_of(ds: &LoadedDataset, key: &str) -> Option<Vec<String>> {
    ds.info.features.get(key).and_then(|f| f.names.clone())
}

/// Components that never change over the whole dataset: min-max normalisation has nothing to
/// scale there (lerobot adds an epsilon), and a policy cannot learn anything from them.
fn check_constant(ds: &LoadedDataset, out: &mut Out) {
    for (key, values, dim) in [(STATE_KEY, &ds.state, ds.state_dim), (ACTION_KEY, &ds.action, ds.action_dim)]
    {
        let names = names_of(ds, key);
        for j in 0..dim {
            let mut col = values.iter().skip(j).step_by(dim);
            let Some(&first) = col.next() else { continue };
            if col.all(|&x| x == first) {
                let name =
                    names.as_ref().and_then(|n| n.get(j)).map(|n| format!(" '{n}'")).unwrap_or_default();
                out.push(
                    Severity::Note,
                    "meta/stats.json",
                    "constant",
                    format!(
                        "{key}[{j}]{name} is constant ({first}) over all {} frames: zero variance, nothing to learn or normalise there",
                        ds.len()
                    ),
                );
            }
        }
    }
}

/// Features whose stats are bookkeeping (never normalised); lerobot-edit-dataset copies them
/// unchanged when it renumbers episodes, so a mismatch there is only a warning.
fn is_bookkeeping(feature: &str) -> bool {
    DEFAULT_FEATURES.iter().any(|(k, _)| *k == feature)
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= REL_TOL * a.abs().max(b.abs()) + ABS_TOL
}

/// Component index [`Diff`] uses for "the lengths differ".
const LENGTH: usize = usize::MAX;

/// First mismatch between ours and theirs, as (component, ours, theirs); different lengths
/// come back as ([`LENGTH`], our length, their length).
fn first_mismatch(ours: &[f64], theirs: &[f64]) -> Option<(usize, f64, f64)> {
    if ours.len() != theirs.len() {
        return Some((LENGTH, ours.len() as f64, theirs.len() as f64));
    }
    ours.iter().zip(theirs).enumerate().find(|(_, (a, b))| !close(**a, **b)).map(|(j, (a, b))| (j, *a, *b))
}

fn check_stats(root: &Path, ds: &LoadedDataset, out: &mut Out) {
    let recomputed: Vec<DatasetStats> = match ds.recompute_episode_stats() {
        Ok(s) => s,
        Err(e) => {
            out.push(Severity::Error, "data", "stats", format!("cannot compute stats from the rows: {e:#}"));
            return;
        }
    };
    if recomputed.is_empty() {
        out.push(Severity::Error, "meta/episodes", "stats", "no episodes: nothing to train on");
        return;
    }
    check_episode_stats(root, ds, &recomputed, out);
    let Some(json) = &ds.stats else { return };
    let Ok(agg) = stats::aggregate_dataset(&recomputed) else { return };
    const F: &str = "meta/stats.json";
    for (feat, ours) in &agg.0 {
        let severity = if is_bookkeeping(feat) { Severity::Warning } else { Severity::Error };
        let Some(theirs) = json.get(feat) else {
            out.push(severity, F, "stats-global", format!("no stats for feature '{feat}'"));
            continue;
        };
        let mut diff = Diff::default();
        for key in STAT_KEYS {
            let ours = ours.get(key).unwrap_or_default();
            match theirs.get(key).map(|v| (v, json_numbers(v))) {
                None | Some((_, None)) => {
                    let sev = if key.starts_with('q') { Severity::Warning } else { severity };
                    out.push(sev, F, "stats-global", format!("'{feat}' has no numeric '{key}'"));
                }
                // The features read here are vectors: nested lists or a bare number are not
                // what lerobot writes for them, and its normalisers would broadcast them wrong.
                Some((v, Some(_))) if !is_flat_list(v) => out.push(
                    if key.starts_with('q') { Severity::Warning } else { severity },
                    F,
                    "stats-global",
                    format!(
                        "'{feat}' '{key}' is {}, not a flat list of numbers (one per component, as lerobot writes a vector feature's stats)",
                        if v.is_array() { "a nested list" } else { "a bare number" }
                    ),
                ),
                Some((_, Some(t))) => diff.compare(key, &ours, &t),
            }
        }
        if let Some(text) = diff.describe(feat, feat, "the episodes aggregate to") {
            out.push(severity, F, "stats-global", text);
        }
    }
}

/// Which stats of one feature differ, and the first difference as an example.
#[derive(Default)]
struct Diff {
    keys: Vec<&'static str>,
    /// (key, component, ours, theirs) of the first difference.
    first: Option<(&'static str, usize, f64, f64)>,
}

impl Diff {
    fn compare(&mut self, key: &'static str, ours: &[f64], theirs: &[f64]) {
        if let Some((j, a, b)) = first_mismatch(ours, theirs) {
            if !self.keys.contains(&key) {
                self.keys.push(key);
            }
            self.first.get_or_insert((key, j, a, b));
        }
    }

    /// `{label}: min, max, mean differ (first: min[0] is 60, {source} 0)`; None when all agree.
    fn describe(&self, label: &str, feat: &str, source: &str) -> Option<String> {
        let (key, j, a, b) = self.first?;
        let first = if j == LENGTH {
            format!("{key} has {b} values, {source} {a}")
        } else {
            format!("{key}[{j}] is {b:?}, {source} {a:?}")
        };
        Some(format!("{label}: {} differ{} (first: {first})", self.keys.join(", "), stale_hint(feat)))
    }
}

fn stale_hint(feat: &str) -> &'static str {
    if is_bookkeeping(feat) {
        " (bookkeeping stats, never normalised; lerobot-edit-dataset leaves them stale when it renumbers)"
    } else {
        ""
    }
}

fn is_flat_list(v: &serde_json::Value) -> bool {
    v.as_array().is_some_and(|items| items.iter().all(serde_json::Value::is_number))
}

/// A JSON array of numbers (nested arrays flattened), or None.
fn json_numbers(v: &serde_json::Value) -> Option<Vec<f64>> {
    let mut out = Vec::new();
    fn walk(v: &serde_json::Value, out: &mut Vec<f64>) -> bool {
        match v {
            serde_json::Value::Number(n) => n.as_f64().map(|x| out.push(x)).is_some(),
            serde_json::Value::Array(items) => items.iter().all(|x| walk(x, out)),
            _ => false,
        }
    }
    walk(v, &mut out).then_some(out)
}

/// The `stats/<feature>/<stat>` columns of meta/episodes against the recomputation.
fn check_episode_stats(root: &Path, ds: &LoadedDataset, recomputed: &[DatasetStats], out: &mut Out) {
    let files = match parquet_files(&root.join("meta/episodes")) {
        Ok(f) => f,
        Err(_) => return, // reported by read_dataset already
    };
    // (feature, stat) -> one value vector per episode, in episode order.
    let mut cols: HashMap<(String, String), Vec<Vec<f64>>> = HashMap::new();
    let mut wanted: Vec<(String, String)> = Vec::new();
    for (feat, _) in &recomputed[0].0 {
        for key in STAT_KEYS {
            wanted.push((feat.clone(), key.to_string()));
        }
    }
    let rel = |p: &Path| p.strip_prefix(root).unwrap_or(p).display().to_string();
    let mut missing_reported = std::collections::HashSet::new();
    // The episodes file of each episode row, in episode order.
    let mut row_file: Vec<String> = Vec::new();
    for path in &files {
        let Ok(builder) = open(path) else { return };
        let present: Vec<String> = builder.schema().fields().iter().map(|f| f.name().clone()).collect();
        let names: Vec<String> =
            wanted.iter().map(|(f, k)| format!("stats/{f}/{k}")).filter(|n| present.contains(n)).collect();
        for (f, k) in &wanted {
            let n = format!("stats/{f}/{k}");
            if !present.contains(&n) && missing_reported.insert(n.clone()) {
                let sev =
                    if is_bookkeeping(f) || k.starts_with('q') { Severity::Warning } else { Severity::Error };
                out.push(sev, &rel(path), "stats-episode", format!("no column '{n}'"));
            }
        }
        let refs: Vec<&str> = names.iter().map(String::as_str).collect();
        let Ok(batches) = read_columns(path, builder, &refs) else { return };
        for b in &batches {
            row_file.extend(std::iter::repeat_n(rel(path), b.num_rows()));
            for n in &names {
                let Some(a) = b.column_by_name(n) else { continue };
                let Some(rows) = list_rows(a) else {
                    out.push(
                        Severity::Error,
                        &rel(path),
                        "stats-episode",
                        format!("column '{n}' is not a list of numbers"),
                    );
                    continue;
                };
                let (f, k) = n["stats/".len()..].split_once('/').expect("built above");
                cols.entry((f.to_string(), k.to_string())).or_default().extend(rows);
            }
        }
    }
    // One line per feature: which stats differ, and the first episode where one does.
    let mut by_feature: Vec<(String, Diff, usize)> = Vec::new();
    for (feat, _) in &recomputed[0].0 {
        let mut diff = Diff::default();
        let mut first_ep = usize::MAX;
        for key in STAT_KEYS {
            let Some(rows) = cols.get(&(feat.clone(), key.to_string())) else { continue };
            for (e, theirs) in rows.iter().enumerate().take(ds.episodes.len()) {
                let Some(ours) = recomputed[e].get(feat).and_then(|s| s.get(key)) else { continue };
                let (had_first, before) = (diff.first.is_some(), diff.keys.len());
                diff.compare(key, &ours, theirs);
                if !had_first && diff.first.is_some() {
                    first_ep = e;
                }
                if diff.keys.len() > before {
                    break; // this stat differs; on to the next
                }
            }
        }
        by_feature.push((feat.clone(), diff, first_ep));
    }
    for (feat, diff, e) in by_feature {
        let severity = if is_bookkeeping(&feat) { Severity::Warning } else { Severity::Error };
        if let Some(text) = diff.describe(&format!("episode {e} stats/{feat}"), &feat, "its rows give") {
            let file = row_file.get(e).map_or("meta/episodes", String::as_str);
            out.push(severity, file, "stats-episode", text);
        }
    }
}

/// Each row of a list column of numbers, as f64.
fn list_rows(a: &ArrayRef) -> Option<Vec<Vec<f64>>> {
    let values = |v: ArrayRef| -> Option<Vec<f64>> {
        Some(match v.data_type() {
            DataType::Float64 => v.as_primitive::<Float64Type>().values().to_vec(),
            DataType::Float32 => v.as_primitive::<Float32Type>().values().iter().map(|&x| x as f64).collect(),
            DataType::Int64 => v.as_primitive::<Int64Type>().values().iter().map(|&x| x as f64).collect(),
            DataType::Int32 => v.as_primitive::<Int32Type>().values().iter().map(|&x| x as f64).collect(),
            _ => return None,
        })
    };
    let mut out = Vec::with_capacity(a.len());
    match a.data_type() {
        DataType::List(_) => {
            for v in a.as_list::<i32>().iter() {
                out.push(values(v?)?);
            }
        }
        DataType::LargeList(_) => {
            for v in a.as_list::<i64>().iter() {
                out.push(values(v?)?);
            }
        }
        DataType::FixedSizeList(_, _) => {
            for v in a.as_fixed_size_list().iter() {
                out.push(values(v?)?);
            }
        }
        _ => return None,
    }
    Some(out)
}
