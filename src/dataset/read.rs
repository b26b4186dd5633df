//! Reading a dataset back (§8, §11), with the checks lerobot's loader silently depends on.

use std::collections::HashMap;
use std::fs::{self, File};
use std::ops::Range;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow, bail, ensure};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use arrow_schema::DataType;
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::arrow::parquet_to_arrow_schema;

use crate::dataset::{ACTION_KEY, DEFAULT_FEATURES, EpisodeMeta, Info, LoadedDataset, STATE_KEY};

/// Reads a dataset at `root` (ours or lerobot's), all rows in global index order.
///
/// Fails with a one-line error naming the file when something the real loader relies on is
/// wrong: missing info.json, codebase_version major < 3, a missing or undeclared column, a
/// vector of the wrong length, rows out of index order, counts that disagree with info.json,
/// task indices out of range, episode ranges that do not match the rows, no data files, a
/// non-finite (NaN/inf) state, action or timestamp value, a file that is not parquet.
/// Counts in info.json are never trusted for allocation: a corrupt file gives an error,
/// not a huge allocation or an overflow.
pub fn read_dataset(root: &Path) -> Result<LoadedDataset> {
    let info_path = root.join("meta").join("info.json");
    let info = read_info(&info_path)?;
    let state_dim = vector_dim(&info, STATE_KEY, &info_path)?;
    let action_dim = vector_dim(&info, ACTION_KEY, &info_path)?;
    for (key, _) in DEFAULT_FEATURES {
        let spec = info
            .features
            .get(key)
            .ok_or_else(|| anyhow!("{}: features lacks the default feature '{key}'", info_path.display()))?;
        ensure!(
            spec.shape == [1],
            "{}: feature '{key}' has shape {:?}, expected [1]",
            info_path.display(),
            spec.shape
        );
    }

    let tasks_path = root.join("meta").join("tasks.parquet");
    let tasks = read_tasks(&tasks_path)?;
    if let Some(t) = info.total_tasks {
        ensure!(
            t == tasks.len(),
            "{}: total_tasks is {t} but {} has {} tasks",
            info_path.display(),
            tasks_path.display(),
            tasks.len()
        );
    }
    let (episodes, episode_files) = read_episodes(root)?;
    let data = read_data(root, &info, state_dim, action_dim)?;

    let mut ds = LoadedDataset {
        info,
        tasks,
        state_dim,
        action_dim,
        state: data.state,
        action: data.action,
        timestamp: data.timestamp,
        frame_index: data.frame_index,
        episode_index: data.episode_index,
        index: data.index,
        task_index: data.task_index,
        episodes,
        stats: None,
        data_files: data.files.iter().map(|f| f.path.clone()).collect(),
    };
    validate(&ds, &info_path, &tasks_path, &data.files, &episode_files)?;

    let stats_path = root.join("meta").join("stats.json");
    if stats_path.is_file() {
        let text = fs::read_to_string(&stats_path)
            .map_err(|e| anyhow!("{}: cannot read: {e}", stats_path.display()))?;
        ds.stats = Some(serde_json::from_str(&text).map_err(|e| {
            // Python's json writes a NaN stat as a bare NaN, which is not JSON.
            let nan =
                [" NaN", "[NaN", " Infinity", "[Infinity", "-Infinity"].iter().any(|t| text.contains(t));
            let why = if nan {
                ": a bare NaN or Infinity, as Python's json writes a stat that is not a number"
            } else {
                ""
            };
            anyhow!("{}: invalid JSON: {e}{why}", stats_path.display())
        })?);
    }
    Ok(ds)
}

/// The files [`read_dataset`] reads under `root`, so a run's record of its dataset covers
/// exactly them (not videos it never opens, nor a FIFO or a link to /dev/zero beside them
/// under another name; one named as a data file is refused by [`read_dataset`] first).
pub fn files_read(root: &Path) -> Result<Vec<PathBuf>> {
    let meta = root.join("meta");
    let mut files = vec![meta.join("info.json"), meta.join("tasks.parquet")];
    if meta.join("stats.json").is_file() {
        files.push(meta.join("stats.json"));
    }
    files.extend(parquet_files(&meta.join("episodes"))?);
    files.extend(parquet_files(&root.join("data"))?);
    Ok(files)
}

/// The sha256 of the files [`read_dataset`] reads ([`files_read`]), by their paths in the
/// dataset: what a run trained on says which data it was.
pub fn sha256(root: &Path) -> Result<String> {
    crate::files::files_sha256(root, &files_read(root)?)
}

/// Parses and version-checks `meta/info.json`.
pub fn read_info(info_path: &Path) -> Result<Info> {
    if let Some(what) = crate::files::not_a_file(info_path) {
        bail!("{}: {what}", info_path.display());
    }
    if !info_path.is_file() {
        bail!("{}: missing (not a LeRobotDataset v3 root?)", info_path.display());
    }
    let text =
        fs::read_to_string(info_path).map_err(|e| anyhow!("{}: cannot read: {e}", info_path.display()))?;
    let info: Info = serde_json::from_str(&text)
        .map_err(|e| anyhow!("{}: invalid info.json: {e}", info_path.display()))?;
    let v = info.codebase_version.as_str();
    let major: u64 = v
        .trim_start_matches(['v', 'V'])
        .split('.')
        .next()
        .and_then(|m| m.parse().ok())
        .ok_or_else(|| anyhow!("{}: codebase_version {v:?} is not a version", info_path.display()))?;
    ensure!(
        major >= 3,
        "{}: codebase_version {v:?} is older than v3.0 (lerobot 0.4 refuses it)",
        info_path.display()
    );
    ensure!(info.fps > 0, "{}: fps must be > 0", info_path.display());
    Ok(info)
}

fn vector_dim(info: &Info, key: &str, info_path: &Path) -> Result<usize> {
    let spec =
        info.features.get(key).ok_or_else(|| anyhow!("{}: features lacks '{key}'", info_path.display()))?;
    ensure!(
        spec.dtype == "float32",
        "{}: feature '{key}' has dtype {:?}: valid v3.0, but course-check reads float32 states and actions only",
        info_path.display(),
        spec.dtype
    );
    match spec.shape.as_slice() {
        [n] if *n > 0 => Ok(*n),
        s => bail!("{}: feature '{key}' has shape {s:?}, expected a 1-D vector", info_path.display()),
    }
}

/// `<dir>/*/*.parquet`, sorted like Python's `sorted(Path.glob(...))` (by path components),
/// which is the order lerobot concatenates them in.
pub(crate) fn parquet_files(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let entries = match fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(out),
        Err(e) => bail!("{}: cannot list: {e}", dir.display()),
    };
    for sub in entries {
        let sub = sub.map_err(|e| anyhow!("{}: cannot list: {e}", dir.display()))?;
        if !sub.path().is_dir() {
            continue;
        }
        let files =
            fs::read_dir(sub.path()).map_err(|e| anyhow!("{}: cannot list: {e}", sub.path().display()))?;
        for f in files {
            let f = f.map_err(|e| anyhow!("{}: cannot list: {e}", sub.path().display()))?;
            let p = f.path();
            // Whatever its kind: a dangling link (a Hugging Face snapshot missing its blob),
            // a folder or a FIFO by that name was skipped, and the dataset read as shorter or
            // whole; [`open`] names what it is.
            if p.extension().is_some_and(|x| x == "parquet") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

pub(crate) fn open(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    // A FIFO would block the open for good, and a device has no end.
    if let Some(what) = crate::files::not_a_file(path) {
        bail!("{}: {what}", path.display());
    }
    let f = File::open(path).map_err(|e| anyhow!("{}: cannot open: {e}", path.display()))?;
    ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| {
        anyhow!("{}: not a readable parquet file (truncated or corrupt?): {}", path.display(), one_line(e))
    })
}

/// The schema metadata pyarrow (hence pandas) sees: that of the embedded `ARROW:schema`
/// when there is one, otherwise the parquet key-value metadata.
pub(crate) fn pyarrow_visible_metadata(
    builder: &ParquetRecordBatchReaderBuilder<File>,
) -> HashMap<String, String> {
    let Some(kv) = builder.metadata().file_metadata().key_value_metadata() else {
        return HashMap::new();
    };
    if let Some(arrow) = kv.iter().find(|k| k.key == "ARROW:schema") {
        let only = vec![arrow.clone()];
        if let Ok(s) = parquet_to_arrow_schema(builder.parquet_schema(), Some(&only)) {
            return s.metadata().iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        }
    }
    kv.iter()
        .filter(|k| k.key != "ARROW:schema")
        .filter_map(|k| k.value.clone().map(|v| (k.key.clone(), v)))
        .collect()
}

/// Reads the named top-level columns (each must exist).
pub(crate) fn read_columns(
    path: &Path,
    builder: ParquetRecordBatchReaderBuilder<File>,
    names: &[&str],
) -> Result<Vec<RecordBatch>> {
    let schema = builder.schema().clone();
    // Arrow finds the first of two columns of one name; pandas and lerobot refuse the file.
    for (i, f) in schema.fields().iter().enumerate() {
        if schema.fields()[..i].iter().any(|g| g.name() == f.name()) {
            bail!("{}: column '{}' appears twice", path.display(), f.name());
        }
    }
    let mut roots = Vec::with_capacity(names.len());
    for n in names {
        roots.push(schema.index_of(n).map_err(|_| anyhow!("{}: missing column '{n}'", path.display()))?);
    }
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    let reader =
        builder.with_projection(mask).build().map_err(|e| anyhow!("{}: {}", path.display(), one_line(e)))?;
    reader
        .map(|b| b.map_err(|e| anyhow!("{}: cannot decode (corrupt data?): {}", path.display(), one_line(e))))
        .collect()
}

fn column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a ArrayRef> {
    batch.column_by_name(name).ok_or_else(|| anyhow!("{}: missing column '{name}'", path.display()))
}

fn no_nulls(a: &dyn Array, name: &str, path: &Path) -> Result<()> {
    ensure!(a.null_count() == 0, "{}: column '{name}' has {} null values", path.display(), a.null_count());
    Ok(())
}

fn push_i64(a: &ArrayRef, name: &str, path: &Path, out: &mut Vec<i64>) -> Result<()> {
    no_nulls(a.as_ref(), name, path)?;
    match a.data_type() {
        DataType::Int64 => out.extend_from_slice(a.as_primitive::<Int64Type>().values()),
        DataType::Int32 => out.extend(a.as_primitive::<Int32Type>().values().iter().map(|&x| x as i64)),
        dt => bail!("{}: column '{name}' has type {dt}, expected int64", path.display()),
    }
    Ok(())
}

fn push_f32(a: &ArrayRef, name: &str, path: &Path, out: &mut Vec<f32>) -> Result<()> {
    no_nulls(a.as_ref(), name, path)?;
    match a.data_type() {
        DataType::Float32 => out.extend_from_slice(a.as_primitive::<Float32Type>().values()),
        // Tolerated on disk (the loader casts to the declared float32).
        DataType::Float64 => out.extend(a.as_primitive::<Float64Type>().values().iter().map(|&x| x as f32)),
        dt => bail!("{}: column '{name}' has type {dt}, expected float32", path.display()),
    }
    Ok(())
}

/// A vector column: `fixed_size_list<float>[dim]` (lerobot) or `list<float>` of length `dim`.
fn push_vectors(
    a: &ArrayRef,
    name: &str,
    dim: usize,
    path: &Path,
    first_row: usize,
    out: &mut Vec<f32>,
) -> Result<()> {
    no_nulls(a.as_ref(), name, path)?;
    let n = a.len();
    let (child, start) = match a.data_type() {
        DataType::FixedSizeList(_, size) => {
            ensure!(
                *size as usize == dim,
                "{}: column '{name}' holds vectors of length {size}, meta/info.json declares shape [{dim}]",
                path.display()
            );
            // arrow-rs slices the child along with the list, so it starts at 0.
            (a.as_fixed_size_list().values().clone(), 0)
        }
        DataType::List(_) => {
            let l = a.as_list::<i32>();
            let offs = l.value_offsets();
            check_lengths(offs.windows(2).map(|w| (w[1] - w[0]) as usize), name, dim, path, first_row)?;
            (l.values().clone(), offs.first().copied().unwrap_or(0) as usize)
        }
        DataType::LargeList(_) => {
            let l = a.as_list::<i64>();
            let offs = l.value_offsets();
            check_lengths(offs.windows(2).map(|w| (w[1] - w[0]) as usize), name, dim, path, first_row)?;
            (l.values().clone(), offs.first().copied().unwrap_or(0) as usize)
        }
        dt => bail!("{}: column '{name}' has type {dt}, expected a list of float32", path.display()),
    };
    let end = n.checked_mul(dim).and_then(|v| v.checked_add(start));
    ensure!(
        end.is_some_and(|end| child.len() >= end),
        "{}: column '{name}' has too few values for {n} rows of {dim}",
        path.display()
    );
    let child = child.slice(start, n * dim);
    push_f32(&child, name, path, out)
}

fn check_lengths(
    lens: impl Iterator<Item = usize>,
    name: &str,
    dim: usize,
    path: &Path,
    first_row: usize,
) -> Result<()> {
    for (i, l) in lens.enumerate() {
        ensure!(
            l == dim,
            "{}: row {} of column '{name}' has {l} values, meta/info.json declares shape [{dim}]",
            path.display(),
            first_row + i
        );
    }
    Ok(())
}

fn push_strings(a: &ArrayRef, name: &str, path: &Path, out: &mut Vec<String>) -> Result<()> {
    no_nulls(a.as_ref(), name, path)?;
    match a.data_type() {
        DataType::Utf8 => out.extend(a.as_string::<i32>().iter().flatten().map(str::to_string)),
        DataType::LargeUtf8 => out.extend(a.as_string::<i64>().iter().flatten().map(str::to_string)),
        dt => bail!("{}: column '{name}' has type {dt}, expected strings", path.display()),
    }
    Ok(())
}

/// Task strings by task_index (§4): the pandas index column, rows ordered by task_index.
fn read_tasks(path: &Path) -> Result<Vec<String>> {
    if !path.is_file() {
        bail!("{}: missing (lerobot would fall back to the Hub)", path.display());
    }
    let builder = open(path)?;
    let meta = pyarrow_visible_metadata(&builder);
    let pandas = meta.get("pandas").ok_or_else(|| {
        anyhow!(
            "{}: no 'pandas' metadata on the Arrow schema, so pandas would not restore the task strings (lerobot would return integer tasks)",
            path.display()
        )
    })?;
    let pandas: serde_json::Value = serde_json::from_str(pandas)
        .map_err(|e| anyhow!("{}: invalid 'pandas' metadata: {e}", path.display()))?;
    let index_col = pandas
        .get("index_columns")
        .and_then(|v| v.get(0))
        .and_then(|v| v.as_str())
        .ok_or_else(|| {
            anyhow!(
                "{}: pandas metadata has no index column, so the task strings are not the index",
                path.display()
            )
        })?
        .to_string();
    let batches = read_columns(path, builder, &["task_index", &index_col])?;
    let mut idx = Vec::new();
    let mut tasks = Vec::new();
    for b in &batches {
        push_i64(column(b, "task_index", path)?, "task_index", path, &mut idx)?;
        push_strings(column(b, &index_col, path)?, &index_col, path, &mut tasks)?;
    }
    for (row, &t) in idx.iter().enumerate() {
        ensure!(
            t == row as i64,
            "{}: row {row} has task_index {t}; rows must be ordered by task_index 0..n-1",
            path.display()
        );
    }
    ensure!(!tasks.is_empty(), "{}: no tasks", path.display());
    Ok(tasks)
}

const EPISODE_COLUMNS: [&str; 7] = [
    "episode_index",
    "tasks",
    "length",
    "data/chunk_index",
    "data/file_index",
    "dataset_from_index",
    "dataset_to_index",
];

/// meta/episodes rows (ordered by episode_index) and the file each row came from.
fn read_episodes(root: &Path) -> Result<(Vec<EpisodeMeta>, Vec<PathBuf>)> {
    let dir = root.join("meta").join("episodes");
    let files = parquet_files(&dir)?;
    ensure!(
        !files.is_empty(),
        "{}: no episodes metadata files (meta/episodes/chunk-*/file-*.parquet)",
        dir.display()
    );
    let mut eps = Vec::new();
    let mut from_file = Vec::new();
    for path in &files {
        let batches = read_columns(path, open(path)?, &EPISODE_COLUMNS)?;
        for b in &batches {
            let mut cols: Vec<Vec<i64>> = Vec::new();
            for name in EPISODE_COLUMNS.iter().filter(|n| **n != "tasks") {
                let mut v = Vec::new();
                push_i64(column(b, name, path)?, name, path, &mut v)?;
                cols.push(v);
            }
            let tasks = episode_tasks(column(b, "tasks", path)?, path)?;
            for (i, t) in tasks.into_iter().enumerate() {
                let row = EpisodeMeta {
                    episode_index: cols[0][i],
                    length: cols[1][i],
                    tasks: t,
                    data_chunk_index: cols[2][i],
                    data_file_index: cols[3][i],
                    dataset_from_index: cols[4][i],
                    dataset_to_index: cols[5][i],
                };
                ensure!(
                    row.episode_index == eps.len() as i64,
                    "{}: episode row {} has episode_index {}; rows must be ordered by episode_index 0..n-1",
                    path.display(),
                    eps.len(),
                    row.episode_index
                );
                eps.push(row);
                from_file.push(path.clone());
            }
        }
    }
    Ok((eps, from_file))
}

/// The `tasks` column: list<string> (Utf8 or LargeUtf8 items).
fn episode_tasks(a: &ArrayRef, path: &Path) -> Result<Vec<Vec<String>>> {
    no_nulls(a.as_ref(), "tasks", path)?;
    let mut out = Vec::with_capacity(a.len());
    let mut each = |v: ArrayRef| -> Result<()> {
        let mut t = Vec::new();
        push_strings(&v, "tasks", path, &mut t)?;
        out.push(t);
        Ok(())
    };
    match a.data_type() {
        DataType::List(_) => a.as_list::<i32>().iter().flatten().try_for_each(&mut each)?,
        DataType::LargeList(_) => a.as_list::<i64>().iter().flatten().try_for_each(&mut each)?,
        dt => bail!("{}: column 'tasks' has type {dt}, expected list<string>", path.display()),
    }
    Ok(out)
}

struct DataFile {
    path: PathBuf,
    rows: Range<usize>,
    /// (chunk, file) parsed from `chunk-CCC/file-FFF.parquet`, if named that way.
    coords: Option<(i64, i64)>,
}

struct Data {
    state: Vec<f32>,
    action: Vec<f32>,
    timestamp: Vec<f32>,
    frame_index: Vec<i64>,
    episode_index: Vec<i64>,
    index: Vec<i64>,
    task_index: Vec<i64>,
    files: Vec<DataFile>,
}

fn coords_of(path: &Path) -> Option<(i64, i64)> {
    let file = path.file_stem()?.to_str()?.strip_prefix("file-")?.parse().ok()?;
    let chunk = path.parent()?.file_name()?.to_str()?.strip_prefix("chunk-")?.parse().ok()?;
    Some((chunk, file))
}

fn read_data(root: &Path, info: &Info, state_dim: usize, action_dim: usize) -> Result<Data> {
    let dir = root.join("data");
    let files = parquet_files(&dir)?;
    ensure!(!files.is_empty(), "{}: no data files (data/chunk-*/file-*.parquet)", dir.display());
    // Columns the loader casts the files to: every non-video feature.
    let declared: Vec<&str> =
        info.features.iter().filter(|(_, f)| f.dtype != "video").map(|(k, _)| k).collect();
    let mut d = Data {
        // No capacity from total_frames or shapes: they are checked against the rows later,
        // and a corrupt count must give that error, not a huge allocation.
        state: Vec::new(),
        action: Vec::new(),
        timestamp: Vec::new(),
        frame_index: Vec::new(),
        episode_index: Vec::new(),
        index: Vec::new(),
        task_index: Vec::new(),
        files: Vec::new(),
    };
    let wanted = [STATE_KEY, ACTION_KEY, "timestamp", "frame_index", "episode_index", "index", "task_index"];
    for path in files {
        let builder = open(&path)?;
        for f in builder.schema().fields() {
            ensure!(
                declared.contains(&f.name().as_str()),
                "{}: column '{}' is not declared in meta/info.json features",
                path.display(),
                f.name()
            );
        }
        for k in &declared {
            ensure!(
                builder.schema().index_of(k).is_ok(),
                "{}: missing column '{k}' declared in meta/info.json",
                path.display()
            );
        }
        let start = d.index.len();
        for b in read_columns(&path, builder, &wanted)? {
            let row0 = d.index.len() - start;
            let (s0, a0, t0) = (d.state.len(), d.action.len(), d.timestamp.len());
            push_vectors(column(&b, STATE_KEY, &path)?, STATE_KEY, state_dim, &path, row0, &mut d.state)?;
            push_vectors(column(&b, ACTION_KEY, &path)?, ACTION_KEY, action_dim, &path, row0, &mut d.action)?;
            push_f32(column(&b, "timestamp", &path)?, "timestamp", &path, &mut d.timestamp)?;
            // NaN/inf would poison the normalisation stats and every loss after them.
            all_finite(&d.state[s0..], state_dim, STATE_KEY, &path, row0)?;
            all_finite(&d.action[a0..], action_dim, ACTION_KEY, &path, row0)?;
            all_finite(&d.timestamp[t0..], 1, "timestamp", &path, row0)?;
            push_i64(column(&b, "frame_index", &path)?, "frame_index", &path, &mut d.frame_index)?;
            push_i64(column(&b, "episode_index", &path)?, "episode_index", &path, &mut d.episode_index)?;
            push_i64(column(&b, "task_index", &path)?, "task_index", &path, &mut d.task_index)?;
            push_i64(column(&b, "index", &path)?, "index", &path, &mut d.index)?;
        }
        let coords = coords_of(&path);
        d.files.push(DataFile { rows: start..d.index.len(), coords, path });
    }
    Ok(d)
}

/// Fails on the first non-finite value of row-major `dim`-wide rows (first row `first_row`).
fn all_finite(values: &[f32], dim: usize, name: &str, path: &Path, first_row: usize) -> Result<()> {
    if let Some(k) = values.iter().position(|x| !x.is_finite()) {
        bail!(
            "{}: row {} of column '{name}' holds {} at position {}; values must be finite",
            path.display(),
            first_row + k / dim,
            values[k],
            k % dim
        );
    }
    Ok(())
}

/// Third-party error text on one line (our messages are one line each).
pub(crate) fn one_line(e: impl std::fmt::Display) -> String {
    e.to_string().split_whitespace().collect::<Vec<_>>().join(" ")
}

/// Locates a global row: (file, row within the file).
fn locate(files: &[DataFile], row: usize) -> (&Path, usize) {
    files
        .iter()
        .find(|f| f.rows.contains(&row))
        .map(|f| (f.path.as_path(), row - f.rows.start))
        .unwrap_or((Path::new("data"), row))
}

fn validate(
    ds: &LoadedDataset,
    info_path: &Path,
    tasks_path: &Path,
    files: &[DataFile],
    episode_files: &[PathBuf],
) -> Result<()> {
    let rows = ds.index.len();
    ensure!(
        rows == ds.info.total_frames,
        "{}: total_frames is {} but the data files hold {rows} rows",
        info_path.display(),
        ds.info.total_frames
    );
    ensure!(
        ds.episodes.len() == ds.info.total_episodes,
        "{}: total_episodes is {} but meta/episodes has {} rows",
        info_path.display(),
        ds.info.total_episodes,
        ds.episodes.len()
    );
    // ds[i] reads row i and delta_timestamps look rows up by `index`: they must agree.
    for (i, &v) in ds.index.iter().enumerate() {
        if v != i as i64 {
            let (p, r) = locate(files, i);
            bail!(
                "{}: row {r} has index {v} but is global row {i}; index must equal the row position (files are read in sorted path order)",
                p.display()
            );
        }
    }
    let n_tasks = ds.tasks.len() as i64;
    for (i, &t) in ds.task_index.iter().enumerate() {
        if !(0..n_tasks).contains(&t) {
            let (p, r) = locate(files, i);
            bail!(
                "{}: row {r} has task_index {t} but {} has {n_tasks} tasks",
                p.display(),
                tasks_path.display()
            );
        }
    }
    let mut expected_from = 0i64;
    for (e, ep) in ds.episodes.iter().enumerate() {
        let src = episode_files.get(e).map(|p| p.as_path()).unwrap_or(info_path);
        // lerobot refuses such an episode (its loader found no rows and went to the Hub).
        ensure!(
            ep.length > 0,
            "{}: episode {e} has length {}: an episode holds at least one frame",
            src.display(),
            ep.length
        );
        ensure!(
            ep.dataset_from_index == expected_from
                && ep.dataset_to_index >= ep.dataset_from_index
                && ep.length == ep.dataset_to_index - ep.dataset_from_index,
            "{}: episode {e} has dataset_from_index {}, dataset_to_index {}, length {} (expected a contiguous range starting at {expected_from})",
            src.display(),
            ep.dataset_from_index,
            ep.dataset_to_index,
            ep.length
        );
        expected_from = ep.dataset_to_index;
        ensure!(
            ep.dataset_to_index as usize <= rows,
            "{}: episode {e} ends at row {} but there are only {rows} rows",
            src.display(),
            ep.dataset_to_index
        );
        let range = ep.dataset_from_index as usize..ep.dataset_to_index as usize;
        for i in range.clone() {
            if ds.episode_index[i] != e as i64 {
                let (p, r) = locate(files, i);
                bail!(
                    "{}: row {r} has episode_index {} but meta/episodes puts it in episode {e}",
                    p.display(),
                    ds.episode_index[i]
                );
            }
            let task = ds.task_of(i);
            if !ep.tasks.iter().any(|t| t == task) {
                let (p, r) = locate(files, i);
                bail!(
                    "{}: row {r} has task {task:?}, which is not among episode {e}'s tasks {:?}",
                    p.display(),
                    ep.tasks
                );
            }
        }
        // An episode lives in exactly one data file, the one meta/episodes names (§3.3 rule 4).
        if let Some(f) = files.iter().find(|f| f.rows.contains(&range.start)) {
            ensure!(f.rows.end >= range.end, "{}: episode {e} is split across data files", f.path.display());
            if let Some((c, fi)) = f.coords {
                ensure!(
                    (c, fi) == (ep.data_chunk_index, ep.data_file_index),
                    "{}: episode {e} says data/chunk_index {}, data/file_index {} but its rows are in {}",
                    src.display(),
                    ep.data_chunk_index,
                    ep.data_file_index,
                    f.path.display()
                );
            }
        }
    }
    ensure!(
        expected_from as usize == rows,
        "{}: episodes cover {expected_from} rows but the data files hold {rows}",
        episode_files.last().map(|p| p.as_path()).unwrap_or(info_path).display()
    );
    Ok(())
}
