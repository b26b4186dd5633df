//! LeRobotDataset v3.0 (state-only: no images, no videos) writer and reader.
//!
//! The on-disk format is the one verified against lerobot 0.4.4 in
//! `shared/docs/lerobot-v3-format.md`; section numbers (§) below refer to that document.
//!
//! ```text
//! <root>/data/chunk-CCC/file-FFF.parquet           frames, one row group per episode (§3)
//! <root>/meta/info.json                            dataset description (§2)
//! <root>/meta/stats.json                           dataset statistics (§6)
//! <root>/meta/tasks.parquet                        task strings as the pandas index (§4)
//! <root>/meta/episodes/chunk-CCC/file-FFF.parquet  one row per episode + per-episode stats (§5)
//! ```
//!
//! * [`write_dataset`] writes a complete dataset from in-memory [`Episode`]s into a sibling
//!   temporary directory and only then swaps it into place, so `root` is never half-written.
//! * [`read_dataset`] loads a dataset (ours or lerobot's) and checks the rules the real loader
//!   depends on (row order, counts, task indices, vector lengths), failing with a one-line error
//!   that names the offending file.
//! * [`stats`] reproduces lerobot's `compute_episode_stats` / `aggregate_stats` bit for bit
//!   (checked against both lerobot-written fixtures and against lerobot itself).
//!
//! A crash (not an error) between creating and swapping the temporary directory can leave a
//! hidden `.<name>.tmp-*` or `.<name>.old-*` sibling behind; `root` itself is never partial.
//!
//! Format traps this module handles (each one silently breaks the real loader):
//! * the `pandas` metadata of `tasks.parquet` must be on the Arrow schema (pyarrow reads the
//!   embedded `ARROW:schema`, not the other parquet key-values), else tasks load as integers;
//! * `len(ds)` is `info.json`'s `total_frames`, and rows are addressed by position, so
//!   `index` must equal the row position across the files in sorted path order;
//! * episodes metadata rows must be ordered by `episode_index` (used for `*_is_pad`).

use std::fmt;
use std::ops::Range;
use std::path::PathBuf;

use serde::de::{MapAccess, Visitor};
use serde::ser::SerializeMap;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

pub mod check;
mod fit;
mod read;
pub mod stats;
mod write;

#[cfg(test)]
mod tests;
#[cfg(test)]
mod tests_check;

pub use fit::fits_env;
pub use read::{files_read, read_dataset, read_info, sha256};
pub use write::write_dataset;

/// Why `dir` cannot be a dataset's root, said for a command line (`dataset check`, `run
/// --dataset`): not there, a file, or a run's folder (whose dataset is inside it).
pub fn not_a_root(dir: &std::path::Path) -> Option<String> {
    const ROOT: &str = "give the dataset's root (the folder holding meta/ and data/)";
    if !dir.exists() {
        return Some(format!("no such folder; {ROOT}"));
    }
    if !dir.is_dir() {
        return Some(format!("a file, not a folder; {ROOT}"));
    }
    if !dir.join("meta").exists() && dir.join("dataset/meta/info.json").is_file() {
        return Some(format!(
            "a run's folder, not a dataset; its dataset is {}",
            dir.join("dataset").display()
        ));
    }
    None
}

/// The version this writer declares; the reader accepts any major version 3.
pub const CODEBASE_VERSION: &str = "v3.0";
/// Feature key of the robot/environment observation vector.
pub const STATE_KEY: &str = "observation.state";
/// Feature key of the commanded action vector.
pub const ACTION_KEY: &str = "action";
/// The five features lerobot appends after the user features, with their dtypes (§2.1).
pub const DEFAULT_FEATURES: [(&str, &str); 5] = [
    ("timestamp", "float32"),
    ("frame_index", "int64"),
    ("episode_index", "int64"),
    ("index", "int64"),
    ("task_index", "int64"),
];
/// lerobot's default number of files per chunk directory.
pub const DEFAULT_CHUNKS_SIZE: usize = 1000;
/// lerobot's default data-file rotation threshold, in MiB.
pub const DEFAULT_DATA_FILES_SIZE_IN_MB: f64 = 100.0;
/// lerobot's default video-file threshold (declared in info.json, unused without videos).
pub const DEFAULT_VIDEO_FILES_SIZE_IN_MB: f64 = 200.0;
/// Path template of data files (also written to info.json).
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";

/// Relative path of a data file.
pub fn data_file_path(chunk: usize, file: usize) -> PathBuf {
    PathBuf::from(format!("data/chunk-{chunk:03}/file-{file:03}.parquet"))
}

/// Relative path of an episodes-metadata file.
pub fn episodes_file_path(chunk: usize, file: usize) -> PathBuf {
    PathBuf::from(format!("meta/episodes/chunk-{chunk:03}/file-{file:03}.parquet"))
}

/// Static description of a dataset (what info.json declares).
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetMeta {
    /// Label only (e.g. "zero2robot/so101_reach"); lerobot ignores it when `root` is given.
    pub repo_id: String,
    /// e.g. "so101_follower".
    pub robot_type: String,
    /// Frames per second; `timestamp = frame_index / fps`.
    pub fps: u32,
    /// Names of the `observation.state` components (its length is the state dimension).
    pub state_names: Vec<String>,
    /// Names of the `action` components (its length is the action dimension).
    pub action_names: Vec<String>,
    /// Max files per chunk directory (lerobot default 1000).
    pub chunks_size: usize,
    /// Data/episodes file rotation threshold in MiB (lerobot default 100).
    pub data_files_size_in_mb: f64,
}

impl DatasetMeta {
    /// A description with lerobot's default chunking (1000 files per chunk, 100 MiB files).
    pub fn new(
        repo_id: impl Into<String>,
        robot_type: impl Into<String>,
        fps: u32,
        state_names: Vec<String>,
        action_names: Vec<String>,
    ) -> Self {
        DatasetMeta {
            repo_id: repo_id.into(),
            robot_type: robot_type.into(),
            fps,
            state_names,
            action_names,
            chunks_size: DEFAULT_CHUNKS_SIZE,
            data_files_size_in_mb: DEFAULT_DATA_FILES_SIZE_IN_MB,
        }
    }

    pub fn state_dim(&self) -> usize {
        self.state_names.len()
    }

    pub fn action_dim(&self) -> usize {
        self.action_names.len()
    }
}

/// One recorded episode, in memory. Row-major: `state.len() == n * state_dim`,
/// `action.len() == n * action_dim`, where `n` is the number of frames.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub task: String,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
}

/// What [`write_dataset`] produced.
#[derive(Debug, Clone, PartialEq)]
pub struct WriteSummary {
    pub episodes: usize,
    pub frames: usize,
    /// Final paths (under `root`) of the data parquet files, in (chunk, file) order.
    pub data_files: Vec<PathBuf>,
}

/// One entry of info.json `features` (§2.1).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureSpec {
    pub dtype: String,
    pub shape: Vec<usize>,
    /// Component names for vectors; `null` for the default scalar features. Read leniently:
    /// anything but a list of strings (some converted datasets use an object) becomes `None`.
    #[serde(default, deserialize_with = "lenient_names")]
    pub names: Option<Vec<String>>,
}

fn lenient_names<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vec<String>>, D::Error> {
    Ok(match serde_json::Value::deserialize(d)? {
        serde_json::Value::Array(items) => {
            items.into_iter().map(|x| x.as_str().map(str::to_string)).collect()
        }
        _ => None,
    })
}

/// info.json `features`, keeping the file's order: it is the data column order and the
/// order of the `stats/*` columns.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Features(pub Vec<(String, FeatureSpec)>);

impl Features {
    pub fn get(&self, key: &str) -> Option<&FeatureSpec> {
        self.0.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    pub fn iter(&self) -> impl Iterator<Item = (&str, &FeatureSpec)> {
        self.0.iter().map(|(k, v)| (k.as_str(), v))
    }

    pub fn len(&self) -> usize {
        self.0.len()
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

impl Serialize for Features {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (k, v) in &self.0 {
            map.serialize_entry(k, v)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for Features {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct OrderedVisitor;
        impl<'de> Visitor<'de> for OrderedVisitor {
            type Value = Features;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an object mapping feature names to {dtype, shape, names}")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut access: A) -> Result<Features, A::Error> {
                let mut out = Vec::new();
                while let Some((k, v)) = access.next_entry::<String, FeatureSpec>()? {
                    // Python's json keeps the last of two, this list the first: lerobot and
                    // course-check would read different names for one feature.
                    if out.iter().any(|(seen, _): &(String, FeatureSpec)| *seen == k) {
                        return Err(serde::de::Error::custom(format!("feature '{k}' is declared twice")));
                    }
                    out.push((k, v));
                }
                Ok(Features(out))
            }
        }
        d.deserialize_map(OrderedVisitor)
    }
}

/// Parsed `meta/info.json` (§2). Field order is lerobot's, so a written file looks like
/// lerobot's. Keys the loader does not need are optional when reading.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Info {
    pub codebase_version: String,
    #[serde(default)]
    pub robot_type: Option<String>,
    pub total_episodes: usize,
    pub total_frames: usize,
    #[serde(default)]
    pub total_tasks: Option<usize>,
    #[serde(default)]
    pub chunks_size: Option<usize>,
    #[serde(default, serialize_with = "write::serialize_mb")]
    pub data_files_size_in_mb: Option<f64>,
    #[serde(default, serialize_with = "write::serialize_mb")]
    pub video_files_size_in_mb: Option<f64>,
    pub fps: u32,
    #[serde(default)]
    pub splits: Option<std::collections::BTreeMap<String, String>>,
    #[serde(default)]
    pub data_path: Option<String>,
    #[serde(default)]
    pub video_path: Option<String>,
    pub features: Features,
}

/// One row of `meta/episodes/*/*.parquet` (the non-stats columns).
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeMeta {
    pub episode_index: i64,
    pub length: i64,
    pub tasks: Vec<String>,
    pub data_chunk_index: i64,
    pub data_file_index: i64,
    pub dataset_from_index: i64,
    pub dataset_to_index: i64,
}

/// A dataset read back from disk (ours or lerobot's), all rows in global index order.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedDataset {
    pub info: Info,
    /// Task strings by `task_index`.
    pub tasks: Vec<String>,
    pub state_dim: usize,
    pub action_dim: usize,
    /// Row-major, `total_frames` rows of `state_dim`.
    pub state: Vec<f32>,
    /// Row-major, `total_frames` rows of `action_dim`.
    pub action: Vec<f32>,
    pub timestamp: Vec<f32>,
    pub frame_index: Vec<i64>,
    pub episode_index: Vec<i64>,
    pub index: Vec<i64>,
    pub task_index: Vec<i64>,
    /// Rows of meta/episodes, by episode_index.
    pub episodes: Vec<EpisodeMeta>,
    /// meta/stats.json if present.
    pub stats: Option<serde_json::Value>,
    /// Data files in the order they were concatenated (sorted path order).
    pub data_files: Vec<PathBuf>,
}

impl LoadedDataset {
    /// Number of frames (rows).
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Task string of a row (task indices are validated on load).
    ///
    /// Panics if `row >= self.len()`, like slice indexing.
    pub fn task_of(&self, row: usize) -> &str {
        // read_dataset guarantees 0 <= task_index < tasks.len() for every row.
        &self.tasks[self.task_index[row] as usize]
    }

    /// State vector of a row. Panics if `row >= self.len()`.
    pub fn state_row(&self, row: usize) -> &[f32] {
        &self.state[row * self.state_dim..(row + 1) * self.state_dim]
    }

    /// Action vector of a row. Panics if `row >= self.len()`.
    pub fn action_row(&self, row: usize) -> &[f32] {
        &self.action[row * self.action_dim..(row + 1) * self.action_dim]
    }

    /// Row range of an episode (`dataset_from_index..dataset_to_index`, validated on load).
    pub fn episode_rows(&self, episode: usize) -> Option<Range<usize>> {
        let e = self.episodes.get(episode)?;
        Some(e.dataset_from_index as usize..e.dataset_to_index as usize)
    }

    /// Frame count per episode.
    pub fn episode_lengths(&self) -> Vec<usize> {
        self.episodes.iter().map(|e| e.length as usize).collect()
    }

    /// Each episode's stats computed afresh from its rows (what `meta/episodes` should hold).
    pub fn recompute_episode_stats(&self) -> anyhow::Result<Vec<stats::DatasetStats>> {
        let (s, a) = (self.state_dim, self.action_dim);
        (0..self.episodes.len())
            .map(|e| {
                let r = self.episode_rows(e).expect("episode index in range");
                stats::episode_stats(
                    &self.state[r.start * s..r.end * s],
                    s,
                    &self.action[r.start * a..r.end * a],
                    a,
                    self.info.fps,
                    e as i64,
                    self.episodes[e].dataset_from_index,
                    &self.task_index[r],
                )
            })
            .collect()
    }
}
