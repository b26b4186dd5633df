//! TEMPORARY stand-in until the real LeRobot v3 writer lands (same API).
use std::path::{Path, PathBuf};
pub struct DatasetMeta {
    pub repo_id: String,
    pub robot_type: String,
    pub fps: u32,
    pub state_names: Vec<String>,
    pub action_names: Vec<String>,
    pub chunks_size: usize,
    pub data_files_size_in_mb: f64,
}
pub struct Episode {
    pub task: String,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
}
pub struct WriteSummary {
    pub episodes: usize,
    pub frames: usize,
    pub data_files: Vec<PathBuf>,
}
pub struct LoadedDataset {
    pub state_dim: usize,
    pub action_dim: usize,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
}
impl LoadedDataset {
    pub fn len(&self) -> usize {
        self.state.len() / self.state_dim
    }
    pub fn is_empty(&self) -> bool {
        self.state.is_empty()
    }
}
pub fn write_dataset(root: &Path, meta: &DatasetMeta, episodes: &[Episode]) -> anyhow::Result<WriteSummary> {
    std::fs::create_dir_all(root)?;
    let s: Vec<f32> = episodes.iter().flat_map(|e| e.state.clone()).collect();
    let a: Vec<f32> = episodes.iter().flat_map(|e| e.action.clone()).collect();
    std::fs::write(
        root.join("tmp.json"),
        serde_json::to_string(&(meta.state_names.len(), meta.action_names.len(), s, a))?,
    )?;
    Ok(WriteSummary { episodes: episodes.len(), frames: 0, data_files: vec![] })
}
pub fn read_dataset(root: &Path) -> anyhow::Result<LoadedDataset> {
    let (sd, ad, state, action): (usize, usize, Vec<f32>, Vec<f32>) =
        serde_json::from_str(&std::fs::read_to_string(root.join("tmp.json"))?)?;
    Ok(LoadedDataset { state_dim: sd, action_dim: ad, state, action })
}
