//! Tests against lerobot-written fixtures and our own output.

use std::collections::{BTreeSet, HashMap};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use arrow_array::builder::{Float32Builder, ListBuilder};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float64Type, Int64Type};
use arrow_array::{Array, ArrayRef, FixedSizeListArray, Float32Array, Int64Array, RecordBatch};
use arrow_schema::{DataType, Field, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::basic::Compression;
use parquet::file::reader::{FileReader, SerializedFileReader};

use crate::dataset::read::pyarrow_visible_metadata;
use crate::dataset::stats::{self, DatasetStats, FeatureStats, QUANTILE_KEYS, STAT_KEYS, StatDtype};
use crate::dataset::write::write_dataset_with_hook;
use crate::dataset::*;

pub(super) const REACH_TASK: &str = "Reach the box with the SO-101 gripper.";
pub(super) const PUSH_TASK: &str = "Push the box.";

/// Fixtures live in `shared/` next to the crate in the project; the scratch crate falls
/// back to the absolute location.
pub(super) fn fixtures_root() -> PathBuf {
    let local = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/fixtures/lerobot_v3");
    if local.is_dir() { local } else { PathBuf::from("/work/shared/fixtures/lerobot_v3") }
}

pub(super) fn so101_meta() -> DatasetMeta {
    let joints = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"];
    let mut state: Vec<String> = joints.iter().map(|s| s.to_string()).collect();
    state.extend(["box_x", "box_y", "box_z"].map(String::from));
    DatasetMeta::new(
        "zero2robot/so101_reach",
        "so101_follower",
        10,
        state,
        joints.iter().map(|s| s.to_string()).collect(),
    )
}

/// Deterministic pseudo-random numbers (xorshift64*), so tests need no rand crate.
struct Rng(u64);
impl Rng {
    fn next_f32(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let x = self.0.wrapping_mul(0x2545_f491_4f6c_dd1d);
        ((x >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }
}

/// Smooth-ish trajectories with per-component scales, like joint angles in radians.
pub(super) fn synth_episodes(
    meta: &DatasetMeta,
    lengths: &[usize],
    tasks: &[&str],
    seed: u64,
) -> Vec<Episode> {
    let mut rng = Rng(seed | 1);
    lengths
        .iter()
        .enumerate()
        .map(|(e, &n)| {
            let mut state = Vec::with_capacity(n * meta.state_dim());
            let mut action = Vec::with_capacity(n * meta.action_dim());
            for i in 0..n {
                for j in 0..meta.state_dim() {
                    let scale = 0.1 + j as f32 * 0.3;
                    state.push(scale * ((i as f32 * 0.1 + j as f32).sin() + 0.2 * rng.next_f32()));
                }
                for j in 0..meta.action_dim() {
                    action.push(0.5 * rng.next_f32() + j as f32 * 0.01);
                }
            }
            Episode { task: tasks[e % tasks.len()].to_string(), state, action }
        })
        .collect()
}

pub(super) fn parquet_in(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    if let Ok(rd) = fs::read_dir(dir) {
        for sub in rd.flatten() {
            if let Ok(files) = fs::read_dir(sub.path()) {
                for f in files.flatten() {
                    out.push(f.path());
                }
            }
        }
    }
    out.sort();
    out
}

fn arrow_schema_of(path: &Path) -> SchemaRef {
    let b = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
    b.schema().clone()
}

/// Field names and types, with list child names dropped: pyarrow names the parquet child
/// `element` (and arrow-rs reports that), while both writers' Arrow schemas say `item`.
fn shape_of(schema: &Schema) -> Vec<(String, String)> {
    fn norm(dt: &DataType) -> String {
        match dt {
            DataType::List(f) => format!("List<{}>", norm(f.data_type())),
            DataType::LargeList(f) => format!("LargeList<{}>", norm(f.data_type())),
            DataType::FixedSizeList(f, n) => format!("FixedSizeList<{}>[{n}]", norm(f.data_type())),
            other => format!("{other:?}"),
        }
    }
    schema.fields().iter().map(|f| (f.name().clone(), norm(f.data_type()))).collect()
}

fn kv_keys(path: &Path) -> BTreeSet<String> {
    let r = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
    r.metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| kv.iter().map(|k| k.key.clone()).collect())
        .unwrap_or_default()
}

fn visible_keys(path: &Path) -> BTreeSet<String> {
    let b = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
    pyarrow_visible_metadata(&b).into_keys().collect()
}

fn kv_value(path: &Path, key: &str) -> Option<String> {
    let r = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
    r.metadata().file_metadata().key_value_metadata()?.iter().find(|k| k.key == key)?.value.clone()
}

fn row_groups(path: &Path) -> Vec<i64> {
    let r = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
    (0..r.metadata().num_row_groups()).map(|i| r.metadata().row_group(i).num_rows()).collect()
}

pub(super) fn read_all(path: &Path) -> Vec<RecordBatch> {
    let b = ParquetRecordBatchReaderBuilder::try_new(File::open(path).unwrap()).unwrap();
    b.build().unwrap().map(|b| b.unwrap()).collect()
}

/// Rewrites a parquet file through `f` (for breaking one rule at a time).
pub(super) fn rewrite(path: &Path, f: impl Fn(RecordBatch) -> RecordBatch) {
    let batches: Vec<RecordBatch> = read_all(path).into_iter().map(f).collect();
    let schema = batches[0].schema();
    let mut w = ArrowWriter::try_new(File::create(path).unwrap(), schema, None).unwrap();
    for b in &batches {
        w.write(b).unwrap();
    }
    w.close().unwrap();
}

pub(super) fn replace_column(b: RecordBatch, name: &str, col: Option<(Field, ArrayRef)>) -> RecordBatch {
    let mut fields = Vec::new();
    let mut cols = Vec::new();
    for (f, c) in b.schema().fields().iter().zip(b.columns()) {
        if f.name() == name {
            if let Some((nf, nc)) = &col {
                fields.push(nf.clone());
                cols.push(nc.clone());
            }
        } else {
            fields.push(f.as_ref().clone());
            cols.push(c.clone());
        }
    }
    RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
}

pub(super) fn err_of<T: std::fmt::Debug>(r: Result<T>) -> String {
    format!("{:#}", r.expect_err("expected an error"))
}

pub(super) fn write_sample(
    dir: &Path,
    lengths: &[usize],
    tasks: &[&str],
) -> (PathBuf, DatasetMeta, Vec<Episode>) {
    let meta = so101_meta();
    let eps = synth_episodes(&meta, lengths, tasks, 42);
    let root = dir.join("ds");
    write_dataset(&root, &meta, &eps).unwrap();
    (root, meta, eps)
}

// ------------------------------------------------------------------ reading lerobot's output

#[test]
fn reads_so101_fixture() {
    let ds = read_dataset(&fixtures_root().join("so101_reach")).unwrap();
    assert_eq!(ds.info.codebase_version, "v3.0");
    assert_eq!(ds.info.fps, 10);
    assert_eq!(ds.info.robot_type.as_deref(), Some("so101_follower"));
    assert_eq!((ds.info.total_episodes, ds.info.total_frames), (3, 180));
    assert_eq!((ds.state_dim, ds.action_dim), (9, 6));
    assert_eq!(ds.len(), 180);
    assert_eq!(ds.state.len(), 180 * 9);
    assert_eq!(ds.action.len(), 180 * 6);
    assert_eq!(ds.tasks, vec![REACH_TASK]);
    assert_eq!(ds.task_of(179), REACH_TASK);
    assert_eq!(ds.episodes.len(), 3);
    for (e, ep) in ds.episodes.iter().enumerate() {
        let e = e as i64;
        assert_eq!((ep.dataset_from_index, ep.dataset_to_index, ep.length), (e * 60, e * 60 + 60, 60));
        assert_eq!(ep.tasks, vec![REACH_TASK]);
        assert_eq!((ep.data_chunk_index, ep.data_file_index), (0, 0));
    }
    for i in 0..180 {
        assert_eq!(ds.index[i], i as i64);
        assert_eq!(ds.episode_index[i], i as i64 / 60);
        assert_eq!(ds.frame_index[i], i as i64 % 60);
        assert_eq!(ds.timestamp[i], ((i % 60) as f64 / 10.0) as f32);
    }
    assert_eq!(ds.episode_rows(2), Some(120..180));
    assert!(ds.stats.is_some());
}

/// Every parquet file under `root` written again with `codec`, its schema and rows as they were.
fn recompress(root: &Path, codec: Compression) {
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "parquet") {
                let reader = ParquetRecordBatchReaderBuilder::try_new(File::open(&path).unwrap()).unwrap();
                let schema = reader.schema().clone();
                let batches: Vec<RecordBatch> = reader.build().unwrap().map(|b| b.unwrap()).collect();
                let props =
                    parquet::file::properties::WriterProperties::builder().set_compression(codec).build();
                let mut w = ArrowWriter::try_new(File::create(&path).unwrap(), schema, Some(props)).unwrap();
                for b in &batches {
                    w.write(b).unwrap();
                }
                w.close().unwrap();
            }
        }
    }
}

#[test]
fn reads_every_codec_pyarrow_writes() {
    use parquet::basic::{BrotliLevel, GzipLevel, ZstdLevel};
    let fixture = fixtures_root().join("so101_reach");
    let want = read_dataset(&fixture).unwrap();
    for codec in [
        Compression::ZSTD(ZstdLevel::default()),
        Compression::GZIP(GzipLevel::default()),
        Compression::BROTLI(BrotliLevel::default()),
        Compression::LZ4_RAW,
        Compression::UNCOMPRESSED,
    ] {
        let tmp = tempfile::tempdir().unwrap();
        let root = tmp.path().join("ds");
        crate::files::copy_dir(&fixture, &root).unwrap();
        recompress(&root, codec);
        let got = read_dataset(&root).unwrap_or_else(|e| panic!("{codec:?}: {e:#}"));
        assert_eq!(
            (got.state, got.action, got.tasks),
            (want.state.clone(), want.action.clone(), want.tasks.clone())
        );
    }
}

#[test]
fn reads_chunked_fixture_in_order() {
    let root = fixtures_root().join("chunked_two_tasks");
    let ds = read_dataset(&root).unwrap();
    assert_eq!((ds.info.total_episodes, ds.info.total_frames, ds.len()), (5, 100, 100));
    assert_eq!(ds.info.chunks_size, Some(2));
    assert_eq!(ds.tasks.len(), 2);
    assert!(ds.tasks.contains(&REACH_TASK.to_string()) && ds.tasks.contains(&PUSH_TASK.to_string()));
    let rel: Vec<String> =
        ds.data_files.iter().map(|p| p.strip_prefix(&root).unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        rel,
        [
            "data/chunk-000/file-000.parquet",
            "data/chunk-000/file-001.parquet",
            "data/chunk-001/file-000.parquet",
            "data/chunk-001/file-001.parquet",
            "data/chunk-002/file-000.parquet",
        ]
    );
    let coords: Vec<(i64, i64)> =
        ds.episodes.iter().map(|e| (e.data_chunk_index, e.data_file_index)).collect();
    assert_eq!(coords, [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]);
    assert!(ds.index.iter().enumerate().all(|(i, &v)| v == i as i64));
    let mut seen = BTreeSet::new();
    for (e, ep) in ds.episodes.iter().enumerate() {
        assert_eq!(ep.episode_index, e as i64);
        assert_eq!(ep.length, 20);
        for row in ds.episode_rows(e).unwrap() {
            assert_eq!(ds.episode_index[row], e as i64);
            // The per-row task (via task_index) is among the episode's tasks in meta/episodes.
            assert!(ep.tasks.iter().any(|t| t == ds.task_of(row)));
            seen.insert(ds.task_of(row).to_string());
        }
        // This fixture switches task halfway through every episode: `tasks` is the set.
        let rows = ds.episode_rows(e).unwrap();
        let in_rows: BTreeSet<&str> = rows.map(|r| ds.task_of(r)).collect();
        assert_eq!(in_rows, ep.tasks.iter().map(|s| s.as_str()).collect());
    }
    assert_eq!(seen.len(), 2, "both tasks occur");
}

// ------------------------------------------------------------------ writing

#[test]
fn write_then_read_is_exact() {
    let tmp = tempfile::tempdir().unwrap();
    // Includes a 1-frame episode (lerobot's n == 1 stats path) and two tasks.
    let lengths = [60, 1, 37, 60];
    let (root, meta, eps) = write_sample(tmp.path(), &lengths, &[REACH_TASK, PUSH_TASK]);
    let ds = read_dataset(&root).unwrap();

    // info.json
    let i = &ds.info;
    assert_eq!(i.codebase_version, "v3.0");
    assert_eq!(i.robot_type.as_deref(), Some("so101_follower"));
    assert_eq!(i.fps, 10);
    assert_eq!((i.total_episodes, i.total_frames, i.total_tasks), (4, 158, Some(2)));
    assert_eq!(i.chunks_size, Some(1000));
    assert_eq!(i.data_files_size_in_mb, Some(100.0));
    assert_eq!(i.video_files_size_in_mb, Some(200.0));
    assert_eq!(i.splits.as_ref().unwrap()["train"], "0:4");
    assert_eq!(i.data_path.as_deref(), Some(DATA_PATH_TEMPLATE));
    assert_eq!(i.video_path, None);
    let keys: Vec<&str> = i.features.iter().map(|(k, _)| k).collect();
    assert_eq!(
        keys,
        [STATE_KEY, ACTION_KEY, "timestamp", "frame_index", "episode_index", "index", "task_index"]
    );
    assert_eq!(i.features.get(STATE_KEY).unwrap().names.as_ref().unwrap(), &meta.state_names);
    assert_eq!(i.features.get(ACTION_KEY).unwrap().shape, vec![6]);
    assert_eq!(i.features.get("index").unwrap().names, None);

    // values bit-identical, rows in order
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let all_state: Vec<f32> = eps.iter().flat_map(|e| e.state.clone()).collect();
    let all_action: Vec<f32> = eps.iter().flat_map(|e| e.action.clone()).collect();
    assert_eq!(bits(&ds.state), bits(&all_state));
    assert_eq!(bits(&ds.action), bits(&all_action));
    assert_eq!(ds.tasks, vec![REACH_TASK, PUSH_TASK]);

    // §3.3 row rules
    let mut start = 0;
    for (e, &n) in lengths.iter().enumerate() {
        let ep = &ds.episodes[e];
        assert_eq!(
            (ep.dataset_from_index, ep.dataset_to_index, ep.length),
            (start as i64, (start + n) as i64, n as i64)
        );
        assert_eq!(ep.tasks, vec![eps[e].task.clone()]);
        for f in 0..n {
            let r = start + f;
            assert_eq!(ds.frame_index[r], f as i64);
            assert_eq!(ds.timestamp[r].to_bits(), ((f as f64 / 10.0) as f32).to_bits());
            assert_eq!(ds.episode_index[r], e as i64);
            assert_eq!(ds.index[r], r as i64);
            assert_eq!(ds.task_of(r), eps[e].task);
        }
        start += n;
    }

    // rule 1: column set == features; rule 4 + one row group per episode
    let files = parquet_in(&root.join("data"));
    assert_eq!(files, vec![root.join("data/chunk-000/file-000.parquet")]);
    let cols: Vec<String> = arrow_schema_of(&files[0]).fields().iter().map(|f| f.name().clone()).collect();
    assert_eq!(cols, keys);
    assert_eq!(row_groups(&files[0]), lengths.map(|n| n as i64));
    let ep_files = parquet_in(&root.join("meta/episodes"));
    assert_eq!(ep_files, vec![root.join("meta/episodes/chunk-000/file-000.parquet")]);
    assert_eq!(row_groups(&ep_files[0]), vec![4]);

    // stats.json present, finite, count = total frames
    let stats = ds.stats.as_ref().unwrap();
    assert_eq!(stats["index"]["count"][0], 158);
    assert_eq!(stats["index"]["max"][0], 157);
    assert!(!fs::read_to_string(root.join("meta/stats.json")).unwrap().contains("null"));
}

#[test]
fn episodes_metadata_has_a_row_group_per_ten_episodes() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[3; 23], &[REACH_TASK]);
    let f = root.join("meta/episodes/chunk-000/file-000.parquet");
    assert_eq!(row_groups(&f), vec![10, 10, 3]);
    assert_eq!(read_dataset(&root).unwrap().episodes.len(), 23);
}

#[test]
fn matches_lerobot_structure() {
    let fx = fixtures_root().join("so101_reach");
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[60, 60, 60], &[REACH_TASK]);
    for rel in
        ["data/chunk-000/file-000.parquet", "meta/episodes/chunk-000/file-000.parquet", "meta/tasks.parquet"]
    {
        let (ours, theirs) = (root.join(rel), fx.join(rel));
        assert_eq!(shape_of(&arrow_schema_of(&ours)), shape_of(&arrow_schema_of(&theirs)), "{rel}");
        assert_eq!(kv_keys(&ours), kv_keys(&theirs), "{rel}: key-value metadata keys");
        assert_eq!(visible_keys(&ours), visible_keys(&theirs), "{rel}: keys pyarrow sees");
        let r = SerializedFileReader::new(File::open(&ours).unwrap()).unwrap();
        for rg in r.metadata().row_groups() {
            assert!(rg.columns().iter().all(|c| c.compression() == Compression::SNAPPY), "{rel}");
        }
    }
    // Our data fixed-size lists name their child "item" in the Arrow schema.
    let s = arrow_schema_of(&root.join("data/chunk-000/file-000.parquet"));
    match s.field(0).data_type() {
        DataType::FixedSizeList(f, 9) => assert_eq!(f.name(), "item"),
        dt => panic!("unexpected {dt:?}"),
    }
    // The huggingface features JSON is lerobot's, up to the random fingerprint.
    let strip = |s: String| s[..s.find("\"fingerprint\"").unwrap()].to_string();
    let rel = "data/chunk-000/file-000.parquet";
    assert_eq!(
        strip(kv_value(&root.join(rel), "huggingface").unwrap()),
        strip(kv_value(&fx.join(rel), "huggingface").unwrap())
    );
    // info.json is identical as JSON for the same recording shape.
    let json =
        |p: PathBuf| -> serde_json::Value { serde_json::from_str(&fs::read_to_string(p).unwrap()).unwrap() };
    assert_eq!(json(root.join("meta/info.json")), json(fx.join("meta/info.json")));
    // stats.json: same features, same stat keys in the same order, same lengths.
    let ours: serde_json::Value = json(root.join("meta/stats.json"));
    let theirs: serde_json::Value = json(fx.join("meta/stats.json"));
    let feats = |v: &serde_json::Value| v.as_object().unwrap().keys().cloned().collect::<BTreeSet<_>>();
    assert_eq!(feats(&ours), feats(&theirs));
    for f in feats(&theirs) {
        for k in STAT_KEYS {
            assert_eq!(
                ours[&f][k].as_array().unwrap().len(),
                theirs[&f][k].as_array().unwrap().len(),
                "{f}/{k}"
            );
        }
    }
    // Key order within a feature follows lerobot (serde_json's Map would sort it).
    let text = fs::read_to_string(root.join("meta/stats.json")).unwrap();
    let block = &text[text.find("\"index\"").unwrap()..];
    let pos: Vec<usize> = STAT_KEYS.iter().map(|k| block.find(&format!("\"{k}\"")).unwrap()).collect();
    assert!(pos.windows(2).all(|w| w[0] < w[1]), "stat key order {pos:?}");
    assert!(text.starts_with("{\n    \""), "4-space indent");
}

#[test]
fn same_input_gives_identical_bytes() {
    let meta = so101_meta();
    let eps = synth_episodes(&meta, &[60, 45, 60], &[REACH_TASK, PUSH_TASK], 7);
    let tmp = tempfile::tempdir().unwrap();
    let (a, b) = (tmp.path().join("a"), tmp.path().join("b"));
    write_dataset(&a, &meta, &eps).unwrap();
    write_dataset(&b, &meta, &eps).unwrap();
    let mut files = parquet_in(&a.join("data"));
    files.extend(parquet_in(&a.join("meta/episodes")));
    for f in ["meta/info.json", "meta/stats.json", "meta/tasks.parquet"] {
        files.push(a.join(f));
    }
    for fa in files {
        let fb = b.join(fa.strip_prefix(&a).unwrap());
        assert_eq!(fs::read(&fa).unwrap(), fs::read(&fb).unwrap(), "{}", fa.display());
    }
}

#[test]
fn rotates_files_like_lerobot() {
    let mut meta = so101_meta();
    meta.chunks_size = 2;
    meta.data_files_size_in_mb = 0.001;
    let eps = synth_episodes(&meta, &[20; 5], &[REACH_TASK, PUSH_TASK], 3);
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    let summary = write_dataset(&root, &meta, &eps).unwrap();
    assert_eq!((summary.episodes, summary.frames), (5, 100));
    // Same layout as lerobot's chunked_two_tasks fixture (same settings).
    let fx = fixtures_root().join("chunked_two_tasks");
    let rel = |files: Vec<PathBuf>, base: &Path| -> Vec<PathBuf> {
        files.into_iter().map(|p| p.strip_prefix(base).unwrap().to_path_buf()).collect()
    };
    assert_eq!(rel(parquet_in(&root.join("data")), &root), rel(parquet_in(&fx.join("data")), &fx));
    assert_eq!(
        rel(parquet_in(&root.join("meta/episodes")), &root),
        rel(parquet_in(&fx.join("meta/episodes")), &fx)
    );
    assert_eq!(summary.data_files, parquet_in(&root.join("data")));
    let ds = read_dataset(&root).unwrap();
    let coords: Vec<(i64, i64)> =
        ds.episodes.iter().map(|e| (e.data_chunk_index, e.data_file_index)).collect();
    assert_eq!(coords, [(0, 0), (0, 1), (1, 0), (1, 1), (2, 0)]);
    assert_eq!(ds.info.data_files_size_in_mb, Some(0.001));
}

#[test]
fn rotates_episodes_metadata_like_lerobot() {
    // lerobot only checks the episodes file size once a 10-episode buffer has been flushed.
    let mut meta = so101_meta();
    meta.chunks_size = 2;
    meta.data_files_size_in_mb = 0.001;
    let eps = synth_episodes(&meta, &[1; 23], &[REACH_TASK], 5);
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("ds");
    write_dataset(&root, &meta, &eps).unwrap();
    let files = parquet_in(&root.join("meta/episodes"));
    let rel: Vec<String> =
        files.iter().map(|p| p.strip_prefix(&root).unwrap().to_string_lossy().into_owned()).collect();
    assert_eq!(
        rel,
        [
            "meta/episodes/chunk-000/file-000.parquet",
            "meta/episodes/chunk-000/file-001.parquet",
            "meta/episodes/chunk-001/file-000.parquet",
        ]
    );
    let mut coords = Vec::new();
    for f in &files {
        for b in read_all(f) {
            let c = b.column_by_name("meta/episodes/chunk_index").unwrap().as_primitive::<Int64Type>();
            let i = b.column_by_name("meta/episodes/file_index").unwrap().as_primitive::<Int64Type>();
            coords.extend(c.values().iter().zip(i.values().iter()).map(|(c, i)| (*c, *i)));
        }
    }
    let expect: Vec<(i64, i64)> = (0..23)
        .map(|e| match e {
            0..10 => (0, 0),
            10..20 => (0, 1),
            _ => (1, 0),
        })
        .collect();
    assert_eq!(coords, expect);
    // Data files rotate by the size estimate too (tiny episodes: a few per file).
    assert!(parquet_in(&root.join("data")).len() > 1);
    let ds = read_dataset(&root).unwrap();
    assert_eq!((ds.len(), ds.episodes.len()), (23, 23));
}

#[test]
fn info_names_are_read_leniently() {
    let text = r#"{"dtype": "float32", "shape": [2], "names": {"motors": ["a", "b"]}}"#;
    let f: FeatureSpec = serde_json::from_str(text).unwrap();
    assert_eq!(f.names, None);
    let f: FeatureSpec = serde_json::from_str(r#"{"dtype": "int64", "shape": [1]}"#).unwrap();
    assert_eq!(f.names, None);
}

// ------------------------------------------------------------------ stats vs lerobot

/// The `stats/<feature>/<stat>` columns of an episodes file, as f64 rows.
fn stat_column(batches: &[RecordBatch], name: &str) -> Vec<Vec<f64>> {
    let mut out = Vec::new();
    for b in batches {
        let col = b.column_by_name(name).unwrap_or_else(|| panic!("no column {name}"));
        for v in col.as_list::<i32>().iter() {
            let v = v.unwrap();
            out.push(match v.data_type() {
                DataType::Float64 => v.as_primitive::<Float64Type>().values().to_vec(),
                DataType::Int64 => v.as_primitive::<Int64Type>().values().iter().map(|&x| x as f64).collect(),
                dt => panic!("{name}: {dt:?}"),
            });
        }
    }
    out
}

/// `stats.json` numbers by (feature, stat), parsed with std's correctly rounded parser:
/// serde_json without its `float_roundtrip` feature may parse a float 1 ulp off.
fn exact_json_stats(path: &Path) -> HashMap<(String, String), Vec<f64>> {
    let text = fs::read_to_string(path).unwrap();
    let b = text.as_bytes();
    let mut out: HashMap<(String, String), Vec<f64>> = HashMap::new();
    let (mut i, mut depth) = (0usize, 0usize);
    let mut keys = vec![String::new(); 4];
    let mut last = String::new();
    while i < b.len() {
        match b[i] {
            b'"' => {
                let start = i + 1;
                i += 1;
                while b[i] != b'"' {
                    i += if b[i] == b'\\' { 2 } else { 1 };
                }
                last = text[start..i].to_string();
            }
            b':' => keys[depth.min(3)] = std::mem::take(&mut last),
            b'{' => depth += 1,
            b'}' => depth -= 1,
            c if c == b'-' || c.is_ascii_digit() => {
                let start = i;
                while i + 1 < b.len() && matches!(b[i + 1], b'0'..=b'9' | b'.' | b'e' | b'E' | b'+' | b'-') {
                    i += 1;
                }
                let v: f64 = text[start..=i].parse().unwrap();
                out.entry((keys[1].clone(), keys[2].clone())).or_default().push(v);
            }
            _ => {}
        }
        i += 1;
    }
    out
}

fn json_stat(v: &HashMap<(String, String), Vec<f64>>, feat: &str, key: &str) -> Vec<f64> {
    v[&(feat.to_string(), key.to_string())].clone()
}

/// Max relative difference (absolute near zero) and the number of bit-exact values.
fn compare(ours: &[f64], theirs: &[f64], what: &str, tol: f64) -> (f64, usize) {
    assert_eq!(ours.len(), theirs.len(), "{what}");
    let mut worst: f64 = 0.0;
    let mut exact = 0;
    for (a, b) in ours.iter().zip(theirs) {
        if a.to_bits() == b.to_bits() {
            exact += 1;
        }
        let d = (a - b).abs() / b.abs().max(1e-6);
        worst = worst.max(d);
        assert!(d <= tol, "{what}: ours {a} vs lerobot {b} (rel {d:e})");
    }
    (worst, exact)
}

fn check_stats_against_fixture(name: &str) -> (usize, usize) {
    let root = fixtures_root().join(name);
    let ds = read_dataset(&root).unwrap();
    let per_ep = ds.recompute_episode_stats().unwrap();
    let batches: Vec<RecordBatch> =
        parquet_in(&root.join("meta/episodes")).iter().flat_map(|p| read_all(p)).collect();
    let (mut exact, mut total) = (0, 0);
    for (feat, _) in &per_ep[0].0 {
        for key in STAT_KEYS {
            let col = stat_column(&batches, &format!("stats/{feat}/{key}"));
            for (e, theirs) in col.iter().enumerate() {
                let ours = per_ep[e].get(feat).unwrap().get(key).unwrap();
                let (_, x) = compare(&ours, theirs, &format!("{name} ep {e} {feat}/{key}"), 1e-6);
                exact += x;
                total += theirs.len();
            }
        }
    }
    // stats.json: lerobot folds episode by episode; replay that fold (and check the
    // one-pass aggregate we write is as close).
    let mut fold: DatasetStats = per_ep[0].clone();
    for ep in &per_ep[1..] {
        let mut next = Vec::new();
        for (k, acc) in &fold.0 {
            next.push((k.clone(), stats::aggregate(&[acc, ep.get(k).unwrap()]).unwrap()));
        }
        fold = DatasetStats(next);
    }
    let one_pass = stats::aggregate_dataset(&per_ep).unwrap();
    assert!(ds.stats.is_some());
    let theirs = &exact_json_stats(&root.join("meta/stats.json"));
    for (feat, fs) in &fold.0 {
        for key in STAT_KEYS {
            let t = json_stat(theirs, feat, key);
            let (_, x) =
                compare(&fs.get(key).unwrap(), &t, &format!("{name} stats.json fold {feat}/{key}"), 1e-9);
            exact += x;
            total += t.len();
            let one = one_pass.get(feat).unwrap().get(key).unwrap();
            compare(&one, &t, &format!("{name} stats.json one-pass {feat}/{key}"), 1e-9);
        }
    }
    (exact, total)
}

#[test]
fn episode_stats_reproduce_lerobot_so101() {
    let (exact, total) = check_stats_against_fixture("so101_reach");
    // Within 1e-6 is required; bit-exact is what numpy-faithful arithmetic buys.
    assert_eq!(exact, total, "{exact}/{total} stats values bit-exact");
}

#[test]
fn episode_stats_reproduce_lerobot_chunked() {
    let (exact, total) = check_stats_against_fixture("chunked_two_tasks");
    assert_eq!(exact, total, "{exact}/{total} stats values bit-exact");
}

#[test]
fn written_stats_columns_match_recomputation() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[60, 1, 25], &[REACH_TASK, PUSH_TASK]);
    let ds = read_dataset(&root).unwrap();
    let per_ep = ds.recompute_episode_stats().unwrap();
    let batches = read_all(&root.join("meta/episodes/chunk-000/file-000.parquet"));
    for (feat, _) in &per_ep[0].0 {
        for key in STAT_KEYS {
            for (e, theirs) in stat_column(&batches, &format!("stats/{feat}/{key}")).iter().enumerate() {
                assert_eq!(&per_ep[e].get(feat).unwrap().get(key).unwrap(), theirs, "{feat}/{key}");
            }
        }
    }
    let agg = stats::aggregate_dataset(&per_ep).unwrap();
    let json = exact_json_stats(&root.join("meta/stats.json"));
    for (feat, fs) in &agg.0 {
        for key in STAT_KEYS {
            assert_eq!(fs.get(key).unwrap(), json_stat(&json, feat, key), "{feat}/{key}");
        }
    }
}

#[test]
fn stats_edge_cases() {
    // One frame: std 0, quantiles = mean (lerobot's _compute_basic_stats).
    let s = stats::f32_stats(&[1.5, -2.0], 2).unwrap();
    assert_eq!(
        (s.min.clone(), s.max.clone(), s.std.clone(), s.count),
        (vec![1.5, -2.0], vec![1.5, -2.0], vec![0.0, 0.0], 1)
    );
    assert!(s.quantiles.iter().all(|q| q == &vec![1.5, -2.0]));
    // Constant column: zero std, no NaN, quantiles at the value.
    let c = stats::f32_stats(&[0.25; 10], 1).unwrap();
    assert_eq!(c.std, vec![0.0]);
    assert!(c.is_finite());
    assert!(c.quantiles.iter().all(|q| (q[0] - 0.25).abs() < 1e-6));
    // Constant ints (episode_index): the 1e-10 padding survives in float64.
    let i = stats::i64_stats(&[0; 60], 1).unwrap();
    assert_eq!((i.dtype, i.min.clone(), i.mean.clone()), (StatDtype::Int64, vec![0.0], vec![0.0]));
    assert!(i.quantiles[0][0].abs() < 1e-12);
    // Bad shapes are errors, not panics.
    assert!(stats::f32_stats(&[1.0, 2.0, 3.0], 2).is_err());
    assert!(stats::f32_stats(&[], 2).is_err());
    assert!(stats::f32_stats(&[f32::NAN, 1.0], 1).is_err());
    assert!(stats::aggregate(&[]).is_err());
    // Aggregating one episode keeps its numbers.
    let one = stats::aggregate(&[&s]).unwrap();
    assert_eq!((one.mean.clone(), one.count), (s.mean.clone(), 1));
    let _: &FeatureStats = &one;
    assert_eq!(QUANTILE_KEYS.len(), 5);
}

// ------------------------------------------------------------------ read errors

/// Writes a fresh sample, breaks it with `f`, returns the read error text.
fn broken(f: impl Fn(&Path)) -> (String, PathBuf, tempfile::TempDir) {
    let tmp = tempfile::tempdir().unwrap();
    let (root, _, _) = write_sample(tmp.path(), &[10, 10], &[REACH_TASK]);
    f(&root);
    (err_of(read_dataset(&root)), root, tmp)
}

pub(super) fn edit_info(root: &Path, f: impl Fn(&mut serde_json::Value)) {
    let p = root.join("meta/info.json");
    let mut v: serde_json::Value = serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
    f(&mut v);
    fs::write(&p, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

pub(super) const DATA0: &str = "data/chunk-000/file-000.parquet";

fn assert_names(err: &str, file: &str, what: &str) {
    assert!(err.contains(file), "error should name {file}: {err}");
    assert!(err.contains(what), "error should say {what:?}: {err}");
    assert!(!err.contains('\n'), "one line: {err}");
}

#[test]
fn error_bare_nan_in_stats_says_so() {
    // What Python's json.dump writes for a NaN stat: not JSON, and the parser's own message
    // ("expected value at line 3") does not say why.
    let (err, _, _tmp) = broken(|r| {
        let p = r.join("meta/stats.json");
        let text = fs::read_to_string(&p).unwrap().replacen('[', "[NaN, ", 1);
        fs::write(&p, text).unwrap();
    });
    assert_names(&err, "meta/stats.json", "invalid JSON");
    assert!(err.contains("a bare NaN or Infinity, as Python's json writes"), "{err}");
}

#[test]
fn error_missing_info() {
    let tmp = tempfile::tempdir().unwrap();
    let e = err_of(read_dataset(tmp.path()));
    assert_names(&e, "meta/info.json", "missing");
}

#[test]
fn error_old_version() {
    let (e, _, _t) = broken(|r| edit_info(r, |v| v["codebase_version"] = "v2.1".into()));
    assert_names(&e, "meta/info.json", "codebase_version \"v2.1\"");
}

#[test]
fn error_total_frames_mismatch() {
    let (e, _, _t) = broken(|r| edit_info(r, |v| v["total_frames"] = 25.into()));
    assert_names(&e, "meta/info.json", "total_frames is 25 but the data files hold 20 rows");
}

#[test]
fn error_index_not_row_position() {
    let (e, _, _t) = broken(|r| {
        rewrite(&r.join(DATA0), |b| {
            let idx = b.column_by_name("index").unwrap().as_primitive::<Int64Type>();
            let shifted: Int64Array = idx.values().iter().map(|x| x + 1).collect::<Vec<_>>().into();
            replace_column(b, "index", Some((Field::new("index", DataType::Int64, true), Arc::new(shifted))))
        })
    });
    assert_names(&e, DATA0, "has index 1 but is global row 0");
}

#[test]
fn error_column_missing() {
    let (e, _, _t) = broken(|r| rewrite(&r.join(DATA0), |b| replace_column(b, "task_index", None)));
    assert_names(&e, DATA0, "missing column 'task_index'");
}

#[test]
fn error_undeclared_column() {
    let (e, _, _t) = broken(|r| {
        rewrite(&r.join(DATA0), |b| {
            let n = b.num_rows();
            let mut fields: Vec<Field> = b.schema().fields().iter().map(|f| f.as_ref().clone()).collect();
            let mut cols = b.columns().to_vec();
            fields.push(Field::new("extra", DataType::Int64, true));
            cols.push(Arc::new(Int64Array::from(vec![0; n])));
            RecordBatch::try_new(Arc::new(Schema::new(fields)), cols).unwrap()
        })
    });
    assert_names(&e, DATA0, "column 'extra' is not declared");
}

#[test]
fn error_vector_wrong_length() {
    // fixed_size_list of 8 where info.json declares 9
    let (e, _, _t) = broken(|r| {
        rewrite(&r.join(DATA0), |b| {
            let n = b.num_rows();
            let vals = Float32Array::from(vec![0.5f32; n * 8]);
            let item = Arc::new(Field::new("item", DataType::Float32, true));
            let arr = FixedSizeListArray::try_new(item, 8, Arc::new(vals), None).unwrap();
            let f = Field::new(STATE_KEY, arr.data_type().clone(), true);
            replace_column(b, STATE_KEY, Some((f, Arc::new(arr))))
        })
    });
    assert_names(&e, DATA0, "vectors of length 8, meta/info.json declares shape [9]");
    // list<float> with one short row
    let (e, _, _t) = broken(|r| {
        rewrite(&r.join(DATA0), |b| {
            let mut lb = ListBuilder::new(Float32Builder::new());
            for i in 0..b.num_rows() {
                lb.values().append_slice(&vec![0.25f32; if i == 3 { 5 } else { 6 }]);
                lb.append(true);
            }
            let arr = lb.finish();
            let f = Field::new(ACTION_KEY, arr.data_type().clone(), true);
            replace_column(b, ACTION_KEY, Some((f, Arc::new(arr))))
        })
    });
    assert_names(&e, DATA0, "row 3 of column 'action' has 5 values");
}

#[test]
fn error_task_index_out_of_range() {
    let (e, _, _t) = broken(|r| {
        rewrite(&r.join(DATA0), |b| {
            let n = b.num_rows();
            let f = Field::new("task_index", DataType::Int64, true);
            replace_column(b, "task_index", Some((f, Arc::new(Int64Array::from(vec![5; n])))))
        })
    });
    assert_names(&e, DATA0, "task_index 5 but");
}

#[test]
fn error_no_data_files() {
    let (e, _, _t) = broken(|r| fs::remove_dir_all(r.join("data")).unwrap());
    assert_names(&e, "data", "no data files");
}

/// A data or episodes file by its name that is not a file was skipped: a dangling link (a
/// Hugging Face snapshot missing its blob) read as a shorter dataset ("total_frames is 100
/// but the data files hold 80 rows"), or as a whole one when it came second.
#[cfg(unix)]
#[test]
fn error_a_parquet_name_that_is_not_a_file_is_named() {
    let (e, _, _t) = broken(|r| {
        std::os::unix::fs::symlink("../../blobs/abc123", r.join("data/chunk-000/file-001.parquet")).unwrap()
    });
    assert_names(
        &e,
        "data/chunk-000/file-001.parquet",
        "a link to nothing (its target ../../blobs/abc123 is missing)",
    );
    let (e, _, _t) = broken(|r| fs::create_dir(r.join("meta/episodes/chunk-000/file-001.parquet")).unwrap());
    assert_names(&e, "meta/episodes/chunk-000/file-001.parquet", "not a regular file");
    let (e, _, _t) = broken(|r| {
        fs::remove_file(r.join("meta/info.json")).unwrap();
        fs::create_dir(r.join("meta/info.json")).unwrap();
    });
    assert_names(&e, "meta/info.json", "not a regular file");
}

#[test]
fn error_tasks_without_pandas_metadata() {
    // What a naive writer produces: parquet key-value only, not on the Arrow schema.
    let (e, _, _t) = broken(|r| {
        let p = r.join("meta/tasks.parquet");
        let b = read_all(&p).remove(0);
        let plain =
            RecordBatch::try_new(Arc::new(Schema::new(b.schema().fields().clone())), b.columns().to_vec())
                .unwrap();
        let props = parquet::file::properties::WriterProperties::builder()
            .set_key_value_metadata(Some(vec![parquet::file::metadata::KeyValue::new(
                "pandas".into(),
                crate::dataset::write::pandas_json(),
            )]))
            .build();
        let mut w = ArrowWriter::try_new(File::create(&p).unwrap(), plain.schema(), Some(props)).unwrap();
        w.write(&plain).unwrap();
        w.close().unwrap();
    });
    assert_names(&e, "meta/tasks.parquet", "no 'pandas' metadata on the Arrow schema");
}

#[test]
fn error_episode_range_mismatch() {
    let (e, _, _t) = broken(|r| {
        let p = r.join("meta/episodes/chunk-000/file-000.parquet");
        rewrite(&p, |b| {
            let f = Field::new("dataset_to_index", DataType::Int64, true);
            replace_column(b, "dataset_to_index", Some((f, Arc::new(Int64Array::from(vec![9, 20])))))
        })
    });
    assert_names(
        &e,
        "meta/episodes/chunk-000/file-000.parquet",
        "episode 0 has dataset_from_index 0, dataset_to_index 9",
    );
}

#[test]
fn error_truncated_parquet() {
    for rel in [DATA0, "meta/tasks.parquet", "meta/episodes/chunk-000/file-000.parquet"] {
        for keep in [0.5, 0.99] {
            let (e, _, _t) = broken(|r| {
                let p = r.join(rel);
                let bytes = fs::read(&p).unwrap();
                fs::write(&p, &bytes[..(bytes.len() as f64 * keep) as usize]).unwrap();
            });
            assert_names(&e, rel, "not a readable parquet file (truncated or corrupt?)");
        }
    }
}

#[test]
fn error_missing_tasks_file() {
    let (e, _, _t) = broken(|r| fs::remove_file(r.join("meta/tasks.parquet")).unwrap());
    assert_names(&e, "meta/tasks.parquet", "missing");
}

/// `observation.state` with one value replaced, in the fixed_size_list<float>[9] lerobot writes.
pub(super) fn with_state_value(b: RecordBatch, row: usize, j: usize, v: f32) -> RecordBatch {
    let col = b.column_by_name(STATE_KEY).unwrap().as_fixed_size_list();
    let mut vals: Vec<f32> = col.values().as_primitive::<arrow_array::types::Float32Type>().values().to_vec();
    vals[row * 9 + j] = v;
    let item = Arc::new(Field::new("item", DataType::Float32, true));
    let arr = FixedSizeListArray::try_new(item, 9, Arc::new(Float32Array::from(vals)), None).unwrap();
    let f = Field::new(STATE_KEY, arr.data_type().clone(), true);
    replace_column(b, STATE_KEY, Some((f, Arc::new(arr))))
}

#[test]
fn error_non_finite_state() {
    for (v, shown) in [(f32::NAN, "NaN"), (f32::INFINITY, "inf")] {
        let (e, _, _t) = broken(|r| rewrite(&r.join(DATA0), |b| with_state_value(b, 3, 2, v)));
        assert_names(
            &e,
            DATA0,
            &format!(
                "row 3 of column 'observation.state' holds {shown} at position 2; values must be finite"
            ),
        );
    }
}

#[test]
fn corrupt_counts_are_errors_not_allocations() {
    // A count or a shape near usize::MAX must not be trusted before the rows are read.
    let (e, _, _t) = broken(|r| edit_info(r, |v| v["total_frames"] = (1u64 << 62).into()));
    assert_names(&e, "meta/info.json", "total_frames is 4611686018427387904 but the data files hold 20 rows");
    let (e, _, _t) =
        broken(|r| edit_info(r, |v| v["features"][STATE_KEY]["shape"] = vec![1u64 << 62].into()));
    assert_names(&e, DATA0, "vectors of length 9, meta/info.json declares shape [4611686018427387904]");
}

#[test]
fn error_not_json_info() {
    let (e, _, _t) =
        broken(|r| fs::write(r.join("meta/info.json"), b"{\"codebase_version\": \"v3.0\",").unwrap());
    assert_names(&e, "meta/info.json", "invalid info.json");
    let (e, _, _t) = broken(|r| fs::write(r.join("meta/info.json"), [0xff, 0xfe, 0x00]).unwrap());
    assert_names(&e, "meta/info.json", "cannot read");
}

// ------------------------------------------------------------------ write safety

fn leftovers(parent: &Path) -> Vec<String> {
    fs::read_dir(parent)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with('.'))
        .collect()
}

#[test]
fn refuses_to_replace_a_non_dataset_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path().join("precious");
    fs::create_dir(&root).unwrap();
    fs::write(root.join("thesis.txt"), "do not delete").unwrap();
    let meta = so101_meta();
    let eps = synth_episodes(&meta, &[5], &[REACH_TASK], 1);
    let e = err_of(write_dataset(&root, &meta, &eps));
    assert!(e.contains("precious") && e.contains("refusing"), "{e}");
    assert_eq!(fs::read_to_string(root.join("thesis.txt")).unwrap(), "do not delete");
    assert!(leftovers(tmp.path()).is_empty());

    let file_root = tmp.path().join("a_file");
    fs::write(&file_root, "x").unwrap();
    let e = err_of(write_dataset(&file_root, &meta, &eps));
    assert!(e.contains("a_file") && e.contains("is not a folder"), "{e}");
    assert_eq!(fs::read_to_string(&file_root).unwrap(), "x");
}

#[test]
fn replaces_old_dataset_and_empty_dir() {
    let tmp = tempfile::tempdir().unwrap();
    let meta = so101_meta();
    let root = tmp.path().join("ds");
    fs::create_dir(&root).unwrap(); // empty directory is fine
    write_dataset(&root, &meta, &synth_episodes(&meta, &[30, 30, 30], &[REACH_TASK], 1)).unwrap();
    // A stale file from an older recording must not survive the new one.
    fs::write(root.join("data/chunk-000/file-009.parquet"), "stale").unwrap();
    let eps = synth_episodes(&meta, &[12], &[PUSH_TASK], 2);
    write_dataset(&root, &meta, &eps).unwrap();
    let ds = read_dataset(&root).unwrap();
    assert_eq!((ds.len(), ds.tasks.clone()), (12, vec![PUSH_TASK.to_string()]));
    assert!(!root.join("data/chunk-000/file-009.parquet").exists());
    assert!(leftovers(tmp.path()).is_empty(), "{:?}", leftovers(tmp.path()));
}

#[test]
fn failed_write_keeps_old_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let (root, meta, _) = write_sample(tmp.path(), &[10, 10], &[REACH_TASK]);
    let before = read_dataset(&root).unwrap();
    let new_eps = synth_episodes(&meta, &[7], &[PUSH_TASK], 9);

    // Late failure: everything written, then the hook fails before the swap.
    let e = err_of(write_dataset_with_hook(&root, &meta, &new_eps, &mut |tmpdir| {
        assert!(tmpdir.join("meta/info.json").is_file(), "temp dataset is complete");
        anyhow::bail!("injected failure")
    }));
    assert!(e.contains("injected failure"));
    let mut after = read_dataset(&root).unwrap();
    after.data_files = before.data_files.clone();
    assert_eq!(after, before);
    assert!(leftovers(tmp.path()).is_empty(), "{:?}", leftovers(tmp.path()));

    // Bad input: rejected before anything is touched.
    let mut bad = new_eps.clone();
    bad[0].state[3] = f32::NAN;
    let e = err_of(write_dataset(&root, &meta, &bad));
    assert!(e.contains("episode 0: state value 3 is not finite"), "{e}");
    let mut short = new_eps.clone();
    short[0].action.pop();
    assert!(err_of(write_dataset(&root, &meta, &short)).contains("action has"));
    assert!(err_of(write_dataset(&root, &meta, &[])).contains("no episodes"));
    assert_eq!(read_dataset(&root).unwrap().len(), 20);
}

#[cfg(unix)]
#[test]
fn read_only_parent_fails_cleanly() {
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().unwrap();
    let parent = tmp.path().join("ro");
    fs::create_dir(&parent).unwrap();
    let meta = so101_meta();
    let root = parent.join("ds");
    write_dataset(&root, &meta, &synth_episodes(&meta, &[10], &[REACH_TASK], 1)).unwrap();
    fs::set_permissions(&parent, fs::Permissions::from_mode(0o555)).unwrap();
    // root (e.g. CI in a container) ignores permissions: then there is nothing to test.
    let probe = parent.join(".probe");
    let writable = fs::create_dir(&probe).is_ok();
    let _ = fs::remove_dir(&probe);
    if !writable {
        let e = err_of(write_dataset(&root, &meta, &synth_episodes(&meta, &[4], &[PUSH_TASK], 2)));
        assert!(e.contains("ro"), "{e}");
        assert_eq!(read_dataset(&root).unwrap().len(), 10);
    }
    fs::set_permissions(&parent, fs::Permissions::from_mode(0o755)).unwrap();
}

// ------------------------------------------------------------------ interop with real lerobot
