//! Writing a complete dataset (§1–§7).

use std::collections::HashMap;
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Result, anyhow, bail, ensure};
use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{ArrayRef, FixedSizeListArray, Float32Array, Int64Array, LargeStringArray, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde::Serializer;

use crate::dataset::stats::{self, DatasetStats, STAT_KEYS, StatDtype, to_json_4};
use crate::dataset::{
    ACTION_KEY, CODEBASE_VERSION, DATA_PATH_TEMPLATE, DEFAULT_FEATURES, DEFAULT_VIDEO_FILES_SIZE_IN_MB,
    DatasetMeta, Episode, FeatureSpec, Features, Info, STATE_KEY, WriteSummary, data_file_path,
    episodes_file_path,
};

const MIB: f64 = 1024.0 * 1024.0;
/// lerobot flushes episodes metadata every 10 episodes (one row group per flush).
const EPISODES_PER_ROW_GROUP: usize = 10;

/// Writes a complete LeRobotDataset v3.0 at `root`.
///
/// Everything is written into a hidden sibling folder first ([`crate::files::StagedDir`]);
/// only when it is complete is it swapped with `root`. So a failure never leaves a half
/// dataset at `root` and never loses the previous one.
/// Refuses (naming the path) to replace anything that is not a directory that is empty or
/// contains `meta/info.json`, so an unrelated directory is never deleted.
pub fn write_dataset(root: &Path, meta: &DatasetMeta, episodes: &[Episode]) -> Result<WriteSummary> {
    write_dataset_with_hook(root, meta, episodes, &mut |_| Ok(()))
}

/// [`write_dataset`] with a hook run on the finished temporary directory just before the
/// swap; tests use it to inject a late failure.
pub(crate) fn write_dataset_with_hook(
    root: &Path,
    meta: &DatasetMeta,
    episodes: &[Episode],
    before_swap: &mut dyn FnMut(&Path) -> Result<()>,
) -> Result<WriteSummary> {
    let plan = Plan::new(meta, episodes)?;
    // A folder that is neither empty nor a dataset is refused, so a typo never deletes one.
    let staged = crate::files::StagedDir::new(root, "dataset (no meta/info.json)", |d| {
        d.join("meta").join("info.json").is_file()
    })?;
    let rel_files = write_tree(staged.path(), meta, episodes, &plan)?;
    before_swap(staged.path())?;
    staged.commit()?;
    Ok(WriteSummary {
        episodes: episodes.len(),
        frames: plan.total_frames,
        data_files: rel_files.into_iter().map(|p| root.join(p)).collect(),
    })
}

/// Validated input: frame counts, task indices, global offsets.
struct Plan {
    frames: Vec<usize>,
    starts: Vec<usize>,
    task_index: Vec<usize>,
    tasks: Vec<String>,
    total_frames: usize,
}

impl Plan {
    fn new(meta: &DatasetMeta, episodes: &[Episode]) -> Result<Plan> {
        let (sd, ad) = (meta.state_dim(), meta.action_dim());
        ensure!(sd > 0, "dataset meta: state_names is empty");
        ensure!(ad > 0, "dataset meta: action_names is empty");
        ensure!(meta.fps > 0, "dataset meta: fps must be > 0");
        ensure!(meta.chunks_size > 0, "dataset meta: chunks_size must be > 0");
        ensure!(
            meta.data_files_size_in_mb.is_finite() && meta.data_files_size_in_mb > 0.0,
            "dataset meta: data_files_size_in_mb must be a positive number"
        );
        ensure!(!episodes.is_empty(), "no episodes to write");
        let mut plan = Plan {
            frames: Vec::with_capacity(episodes.len()),
            starts: Vec::with_capacity(episodes.len()),
            task_index: Vec::with_capacity(episodes.len()),
            tasks: Vec::new(),
            total_frames: 0,
        };
        let mut task_ids: HashMap<&str, usize> = HashMap::new();
        for (e, ep) in episodes.iter().enumerate() {
            ensure!(!ep.task.is_empty(), "episode {e}: task string is empty");
            ensure!(
                ep.state.len() % sd == 0 && !ep.state.is_empty(),
                "episode {e}: state has {} values, not a positive multiple of state_dim {sd}",
                ep.state.len()
            );
            let n = ep.state.len() / sd;
            ensure!(
                ep.action.len() == n * ad,
                "episode {e}: action has {} values, expected {n} frames x {ad}",
                ep.action.len()
            );
            if let Some(i) = ep.state.iter().position(|x| !x.is_finite()) {
                bail!("episode {e}: state value {i} is not finite ({})", ep.state[i]);
            }
            if let Some(i) = ep.action.iter().position(|x| !x.is_finite()) {
                bail!("episode {e}: action value {i} is not finite ({})", ep.action[i]);
            }
            // Task indices in order of first appearance, like lerobot's save_episode_tasks.
            let next = task_ids.len();
            let t = *task_ids.entry(ep.task.as_str()).or_insert(next);
            if t == next {
                plan.tasks.push(ep.task.clone());
            }
            plan.starts.push(plan.total_frames);
            plan.frames.push(n);
            plan.task_index.push(t);
            plan.total_frames += n;
        }
        Ok(plan)
    }
}

/// lerobot's `update_chunk_file_indices` (§7).
fn advance(chunk: usize, file: usize, chunks_size: usize) -> (usize, usize) {
    if file + 1 >= chunks_size { (chunk + 1, 0) } else { (chunk, file + 1) }
}

/// Writes all files into `dir`; returns the data files (relative paths).
fn write_tree(dir: &Path, meta: &DatasetMeta, episodes: &[Episode], plan: &Plan) -> Result<Vec<PathBuf>> {
    let (sd, ad) = (meta.state_dim(), meta.action_dim());

    // Per-episode stats, computed from the values exactly as lerobot's buffer holds them.
    let mut ep_stats = Vec::with_capacity(episodes.len());
    for (e, ep) in episodes.iter().enumerate() {
        let s = stats::episode_stats(
            &ep.state,
            sd,
            &ep.action,
            ad,
            meta.fps,
            e as i64,
            plan.starts[e] as i64,
            &vec![plan.task_index[e] as i64; plan.frames[e]],
        )
        .map_err(|err| anyhow!("episode {e}: {err:#}"))?;
        ep_stats.push(s);
    }

    // ---- data files, rotated by the size estimate of §7
    let mut data_files = Vec::new();
    let mut locations = Vec::with_capacity(episodes.len());
    let (mut chunk, mut file) = (0usize, 0usize);
    // (writer, path, its schema, frames written to it)
    let mut open: Option<(ArrowWriter<File>, PathBuf, SchemaRef, usize)> = None;
    for (e, ep) in episodes.iter().enumerate() {
        let n = plan.frames[e];
        if let Some((w, _, _, frames_in_file)) = &open {
            let size_mb = w.bytes_written() as f64 / MIB;
            let per_frame = if *frames_in_file > 0 { size_mb / *frames_in_file as f64 } else { 0.0 };
            if size_mb + per_frame * n as f64 >= meta.data_files_size_in_mb {
                if let Some((w, path, _, _)) = open.take() {
                    w.close().map_err(|err| anyhow!("{}: {err}", path.display()))?;
                }
                (chunk, file) = advance(chunk, file, meta.chunks_size);
            }
        }
        if open.is_none() {
            let rel = data_file_path(chunk, file);
            let path = dir.join(&rel);
            let schema = Arc::new(data_schema_with_fingerprint(meta, ep, chunk, file));
            let w = new_writer(&path, schema.clone(), &["huggingface"])?;
            data_files.push(rel);
            open = Some((w, path, schema, 0));
        }
        let Some((w, path, schema, frames_in_file)) = open.as_mut() else {
            bail!("internal: no open data file");
        };
        let batch = data_batch(schema, ep, sd, ad, meta.fps, e, plan.starts[e], plan.task_index[e])?;
        w.write(&batch).map_err(|err| anyhow!("{}: {err}", path.display()))?;
        // One row group per episode, like lerobot's one write_table per save_episode.
        w.flush().map_err(|err| anyhow!("{}: {err}", path.display()))?;
        *frames_in_file += n;
        locations.push((chunk, file));
    }
    if let Some((w, path, _, _)) = open.take() {
        w.close().map_err(|err| anyhow!("{}: {err}", path.display()))?;
    }

    // ---- meta/episodes
    write_episodes_meta(dir, meta, episodes, plan, &ep_stats, &locations)?;

    // ---- meta/tasks.parquet
    write_tasks(&dir.join("meta").join("tasks.parquet"), &plan.tasks)?;

    // ---- meta/stats.json (one-pass aggregation, §6.2)
    let agg = stats::aggregate_dataset(&ep_stats)?;
    write_text(&dir.join("meta").join("stats.json"), &agg.to_json_pretty()?)?;

    // ---- meta/info.json
    let info = make_info(meta, episodes.len(), plan.total_frames, plan.tasks.len());
    write_text(&dir.join("meta").join("info.json"), &to_json_4(&info)?)?;
    Ok(data_files)
}

fn write_text(path: &Path, text: &str) -> Result<()> {
    if let Some(p) = path.parent() {
        fs::create_dir_all(p).map_err(|e| anyhow!("{}: {e}", p.display()))?;
    }
    fs::write(path, text).map_err(|e| anyhow!("{}: cannot write: {e}", path.display()))
}

/// info.json as lerobot writes it for our features.
pub(crate) fn make_info(meta: &DatasetMeta, episodes: usize, frames: usize, tasks: usize) -> Info {
    Info {
        codebase_version: CODEBASE_VERSION.to_string(),
        robot_type: Some(meta.robot_type.clone()),
        total_episodes: episodes,
        total_frames: frames,
        total_tasks: Some(tasks),
        chunks_size: Some(meta.chunks_size),
        data_files_size_in_mb: Some(meta.data_files_size_in_mb),
        video_files_size_in_mb: Some(DEFAULT_VIDEO_FILES_SIZE_IN_MB),
        fps: meta.fps,
        splits: Some([("train".to_string(), format!("0:{episodes}"))].into()),
        data_path: Some(DATA_PATH_TEMPLATE.to_string()),
        video_path: None,
        features: features_of(meta),
    }
}

/// User features then the 5 defaults (§2.1).
pub(crate) fn features_of(meta: &DatasetMeta) -> Features {
    let mut f = vec![
        (
            STATE_KEY.to_string(),
            FeatureSpec {
                dtype: "float32".into(),
                shape: vec![meta.state_dim()],
                names: Some(meta.state_names.clone()),
            },
        ),
        (
            ACTION_KEY.to_string(),
            FeatureSpec {
                dtype: "float32".into(),
                shape: vec![meta.action_dim()],
                names: Some(meta.action_names.clone()),
            },
        ),
    ];
    for (k, dtype) in DEFAULT_FEATURES {
        f.push((k.to_string(), FeatureSpec { dtype: dtype.into(), shape: vec![1], names: None }));
    }
    Features(f)
}

/// lerobot writes the size thresholds as ints when they are whole (`100`, not `100.0`).
pub(crate) fn serialize_mb<S: Serializer>(v: &Option<f64>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        None => s.serialize_none(),
        Some(x) if x.fract() == 0.0 && x.abs() < 9.0e15 => s.serialize_i64(*x as i64),
        Some(x) => s.serialize_f64(*x),
    }
}

fn vec_field(dim: usize) -> DataType {
    // Child named "item" (what pyarrow embeds in ARROW:schema for fixed_size_list).
    DataType::FixedSizeList(Arc::new(Field::new("item", DataType::Float32, true)), dim as i32)
}

/// Arrow schema of data files (§3.1), optionally carrying the `huggingface` metadata.
pub(crate) fn data_schema(meta: &DatasetMeta, huggingface: Option<String>) -> Schema {
    let s = Schema::new(vec![
        Field::new(STATE_KEY, vec_field(meta.state_dim()), true),
        Field::new(ACTION_KEY, vec_field(meta.action_dim()), true),
        Field::new("timestamp", DataType::Float32, true),
        Field::new("frame_index", DataType::Int64, true),
        Field::new("episode_index", DataType::Int64, true),
        Field::new("index", DataType::Int64, true),
        Field::new("task_index", DataType::Int64, true),
    ]);
    match huggingface {
        Some(h) => s.with_metadata(HashMap::from([("huggingface".to_string(), h)])),
        None => s,
    }
}

/// The `datasets` features JSON lerobot's files carry (§3.2), in Python's `json.dumps` style.
pub(crate) fn huggingface_json(meta: &DatasetMeta, fingerprint: &str) -> String {
    let list = |n: usize| {
        format!(r#"{{"feature": {{"dtype": "float32", "_type": "Value"}}, "length": {n}, "_type": "List"}}"#)
    };
    let mut parts = vec![
        format!("{}: {}", json_str(STATE_KEY), list(meta.state_dim())),
        format!("{}: {}", json_str(ACTION_KEY), list(meta.action_dim())),
    ];
    for (k, dtype) in DEFAULT_FEATURES {
        parts.push(format!(r#""{k}": {{"dtype": "{dtype}", "_type": "Value"}}"#));
    }
    format!(r#"{{"info": {{"features": {{{}}}}}, "fingerprint": "{fingerprint}"}}"#, parts.join(", "))
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

/// Deterministic stand-in for `datasets`' random fingerprint: FNV-1a over the file's
/// coordinates and first episode, so identical input gives identical bytes.
fn data_schema_with_fingerprint(meta: &DatasetMeta, first: &Episode, chunk: usize, file: usize) -> Schema {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |bytes: &[u8]| {
        for b in bytes {
            h ^= *b as u64;
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    eat(&(chunk as u64).to_le_bytes());
    eat(&(file as u64).to_le_bytes());
    eat(first.task.as_bytes());
    for x in first.state.iter().chain(&first.action) {
        eat(&x.to_bits().to_le_bytes());
    }
    data_schema(meta, Some(huggingface_json(meta, &format!("{h:016x}"))))
}

/// Snappy parquet writer; copies the named schema-metadata keys into the parquet key-value
/// metadata too (pyarrow reads them from `ARROW:schema`, other readers from the footer).
fn new_writer(path: &Path, schema: SchemaRef, kv_keys: &[&str]) -> Result<ArrowWriter<File>> {
    if let Some(p) = path.parent() {
        fs::create_dir_all(p).map_err(|e| anyhow!("{}: {e}", p.display()))?;
    }
    let kv: Vec<KeyValue> = kv_keys
        .iter()
        .filter_map(|k| schema.metadata().get(k).map(|v| KeyValue::new(k.to_string(), v.clone())))
        .collect();
    let props = WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        // Row groups are exactly what we flush: one per episode (data) / per 10 episodes (meta).
        .set_max_row_group_row_count(None)
        .set_max_row_group_bytes(None)
        .set_key_value_metadata(if kv.is_empty() { None } else { Some(kv) })
        .build();
    let f = File::create(path).map_err(|e| anyhow!("{}: cannot create: {e}", path.display()))?;
    ArrowWriter::try_new(f, schema, Some(props)).map_err(|e| anyhow!("{}: {e}", path.display()))
}

#[allow(clippy::too_many_arguments)] // one value per data column, mirroring lerobot's buffer
fn data_batch(
    schema: &SchemaRef,
    ep: &Episode,
    sd: usize,
    ad: usize,
    fps: u32,
    episode_index: usize,
    start: usize,
    task_index: usize,
) -> Result<RecordBatch> {
    let n = ep.state.len() / sd;
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let state = FixedSizeListArray::try_new(
        item.clone(),
        sd as i32,
        Arc::new(Float32Array::from(ep.state.clone())),
        None,
    )?;
    let action =
        FixedSizeListArray::try_new(item, ad as i32, Arc::new(Float32Array::from(ep.action.clone())), None)?;
    // lerobot: timestamp = frame_index / fps in float64, stored as float32.
    let ts: Float32Array = (0..n).map(|i| (i as f64 / fps as f64) as f32).collect::<Vec<_>>().into();
    let cols: Vec<ArrayRef> = vec![
        Arc::new(state),
        Arc::new(action),
        Arc::new(ts),
        Arc::new(Int64Array::from_iter_values(0..n as i64)),
        Arc::new(Int64Array::from(vec![episode_index as i64; n])),
        Arc::new(Int64Array::from_iter_values((start as i64)..(start + n) as i64)),
        Arc::new(Int64Array::from(vec![task_index as i64; n])),
    ];
    Ok(RecordBatch::try_new(schema.clone(), cols)?)
}

fn list_of(dt: DataType) -> DataType {
    DataType::List(Arc::new(Field::new("item", dt, true)))
}

/// Arrow type of `stats/<feature>/<stat>` (§5): `count` and int min/max are int64 lists.
fn stat_type(dtype: StatDtype, stat: &str) -> DataType {
    let int = stat == "count" || (dtype.int_min_max() && (stat == "min" || stat == "max"));
    list_of(if int { DataType::Int64 } else { DataType::Float64 })
}

/// Arrow schema of the episodes metadata files (§5), for features in info.json order.
pub(crate) fn episodes_schema(features: &[(String, StatDtype)]) -> Schema {
    let mut fields = vec![
        Field::new("episode_index", DataType::Int64, true),
        Field::new("tasks", list_of(DataType::Utf8), true),
        Field::new("length", DataType::Int64, true),
        Field::new("data/chunk_index", DataType::Int64, true),
        Field::new("data/file_index", DataType::Int64, true),
        Field::new("dataset_from_index", DataType::Int64, true),
        Field::new("dataset_to_index", DataType::Int64, true),
    ];
    for (key, dtype) in features {
        for stat in STAT_KEYS {
            fields.push(Field::new(format!("stats/{key}/{stat}"), stat_type(*dtype, stat), true));
        }
    }
    fields.push(Field::new("meta/episodes/chunk_index", DataType::Int64, true));
    fields.push(Field::new("meta/episodes/file_index", DataType::Int64, true));
    Schema::new(fields)
}

struct EpisodeRow<'a> {
    index: usize,
    task: &'a str,
    length: usize,
    data: (usize, usize),
    from: usize,
    stats: &'a DatasetStats,
    meta: (usize, usize),
}

fn episodes_batch(schema: &SchemaRef, rows: &[EpisodeRow]) -> Result<RecordBatch> {
    let ints = |f: &dyn Fn(&EpisodeRow) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(rows.iter().map(|r| f(r) as i64)))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for r in rows {
        tasks.values().append_value(r.task);
        tasks.append(true);
    }
    let mut cols: Vec<ArrayRef> = vec![
        ints(&|r| r.index),
        Arc::new(tasks.finish()),
        ints(&|r| r.length),
        ints(&|r| r.data.0),
        ints(&|r| r.data.1),
        ints(&|r| r.from),
        ints(&|r| r.from + r.length),
    ];
    let Some(first) = rows.first() else {
        bail!("internal: empty episodes batch");
    };
    for (key, fs0) in &first.stats.0 {
        for stat in STAT_KEYS {
            let int = matches!(stat_type(fs0.dtype, stat), DataType::List(ref f) if f.data_type() == &DataType::Int64);
            let mut per_row = Vec::with_capacity(rows.len());
            for r in rows {
                let fs = r
                    .stats
                    .get(key)
                    .ok_or_else(|| anyhow!("internal: episode {} lacks stats for {key}", r.index))?;
                per_row.push(fs.get(stat).ok_or_else(|| anyhow!("internal: unknown stat {stat}"))?);
            }
            if int {
                let mut b = ListBuilder::new(Int64Builder::new());
                for v in per_row {
                    b.values().append_slice(&v.iter().map(|x| *x as i64).collect::<Vec<_>>());
                    b.append(true);
                }
                cols.push(Arc::new(b.finish()));
            } else {
                let mut b = ListBuilder::new(Float64Builder::new());
                for v in per_row {
                    b.values().append_slice(&v);
                    b.append(true);
                }
                cols.push(Arc::new(b.finish()));
            }
        }
    }
    cols.push(ints(&|r| r.meta.0));
    cols.push(ints(&|r| r.meta.1));
    Ok(RecordBatch::try_new(schema.clone(), cols)?)
}

/// meta/episodes, with lerobot's buffering (a row group per 10 episodes) and its rotation
/// rule: the size check only runs once the current file has been written to (§7).
fn write_episodes_meta(
    dir: &Path,
    meta: &DatasetMeta,
    episodes: &[Episode],
    plan: &Plan,
    ep_stats: &[DatasetStats],
    locations: &[(usize, usize)],
) -> Result<()> {
    let Some(first) = ep_stats.first() else {
        bail!("internal: no episode stats");
    };
    let feats: Vec<(String, StatDtype)> = first.0.iter().map(|(k, s)| (k.clone(), s.dtype)).collect();
    let schema = Arc::new(episodes_schema(&feats));
    let (mut chunk, mut file) = (0usize, 0usize);
    let mut writer: Option<(ArrowWriter<File>, PathBuf)> = None;
    let mut buffer: Vec<EpisodeRow> = Vec::new();

    let flush =
        |writer: &mut Option<(ArrowWriter<File>, PathBuf)>, buffer: &mut Vec<EpisodeRow>| -> Result<()> {
            let Some(first) = buffer.first() else {
                return Ok(());
            };
            if writer.is_none() {
                let path = dir.join(episodes_file_path(first.meta.0, first.meta.1));
                *writer = Some((new_writer(&path, schema.clone(), &[])?, path));
            }
            let Some((w, path)) = writer.as_mut() else {
                bail!("internal: no episodes writer");
            };
            let batch = episodes_batch(&schema, buffer)?;
            w.write(&batch).map_err(|e| anyhow!("{}: {e}", path.display()))?;
            w.flush().map_err(|e| anyhow!("{}: {e}", path.display()))?;
            buffer.clear();
            Ok(())
        };

    for (e, ep) in episodes.iter().enumerate() {
        let n = plan.frames[e];
        if e > 0
            && let Some((w, _)) = &writer
        {
            let size_mb = w.bytes_written() as f64 / MIB;
            // lerobot divides by the latest episode_index (it calls it a frame count).
            let latest = (e - 1) as f64;
            let per = if latest > 0.0 { size_mb / latest } else { 0.0 };
            if size_mb + per * n as f64 >= meta.data_files_size_in_mb {
                flush(&mut writer, &mut buffer)?;
                if let Some((w, path)) = writer.take() {
                    w.close().map_err(|err| anyhow!("{}: {err}", path.display()))?;
                }
                (chunk, file) = advance(chunk, file, meta.chunks_size);
            }
        }
        buffer.push(EpisodeRow {
            index: e,
            task: &ep.task,
            length: n,
            data: locations[e],
            from: plan.starts[e],
            stats: &ep_stats[e],
            meta: (chunk, file),
        });
        if buffer.len() >= EPISODES_PER_ROW_GROUP {
            flush(&mut writer, &mut buffer)?;
        }
    }
    flush(&mut writer, &mut buffer)?;
    if let Some((w, path)) = writer.take() {
        w.close().map_err(|err| anyhow!("{}: {err}", path.display()))?;
    }
    Ok(())
}

/// The `pandas` metadata that makes the task string the DataFrame index (§4), pandas-2
/// style (which pandas 3 reads too).
pub(crate) fn pandas_json() -> String {
    format!(
        concat!(
            r#"{{"index_columns": ["__index_level_0__"], "column_indexes": [{{"name": null, "field_name": null, "#,
            r#""pandas_type": "unicode", "numpy_type": "object", "metadata": {{"encoding": "UTF-8"}}}}], "#,
            r#""columns": [{{"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "#,
            r#""numpy_type": "int64", "metadata": null}}, {{"name": null, "field_name": "__index_level_0__", "#,
            r#""pandas_type": "unicode", "numpy_type": "object", "metadata": null}}], "attributes": {{}}, "#,
            r#""creator": {{"library": "course-check", "version": "{}"}}, "pandas_version": "2.2.3"}}"#
        ),
        env!("CARGO_PKG_VERSION")
    )
}

pub(crate) fn tasks_schema() -> Schema {
    Schema::new(vec![
        Field::new("task_index", DataType::Int64, true),
        // pandas 3 writes large_string, as in lerobot's own files.
        Field::new("__index_level_0__", DataType::LargeUtf8, true),
    ])
    // On the Arrow schema, not only the footer: pyarrow reads it from ARROW:schema.
    .with_metadata(HashMap::from([("pandas".to_string(), pandas_json())]))
}

fn write_tasks(path: &Path, tasks: &[String]) -> Result<()> {
    let schema = Arc::new(tasks_schema());
    let batch = RecordBatch::try_new(
        schema.clone(),
        vec![
            Arc::new(Int64Array::from_iter_values(0..tasks.len() as i64)),
            Arc::new(LargeStringArray::from_iter_values(tasks.iter())),
        ],
    )?;
    let mut w = new_writer(path, schema, &["pandas"])?;
    w.write(&batch).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    w.close().map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(())
}
