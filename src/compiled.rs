//! The compiled scene kept beside the model files as MuJoCo's binary MJB, so a process loads
//! it in milliseconds instead of compiling the XML and its meshes again (about 0.4 s of a
//! fresh process on these machines, most of it building the meshes' bounding-volume trees).
//! The file is named for what it was compiled from, MuJoCo's version and the pinned sha256 of
//! every model file, so a change to either compiles afresh; and it carries the sha256 of its
//! own bytes, so a damaged file is compiled again and replaced, never trusted.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::Result;
use mujoco_rs::prelude::MjModel;

use crate::files::{sha256_hex, write_atomic};

/// The MJB for `scene` compiled from sources described by `sources` (their pinned hashes).
pub fn path(dir: &Path, scene: &Path, sources: &str) -> PathBuf {
    let stem = scene.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let key = sha256_hex(format!("mujoco {}\n{stem}\n{sources}", crate::sim::mujoco_version()).as_bytes());
    dir.join(format!("{stem}-{}.mjb", &key[..16]))
}

/// The scene from its MJB in `dir` when that is whole and matches, else compiled from the XML
/// (and its MJB written for the next process; a folder that cannot be written only costs the
/// next process the compile).
pub fn load(dir: &Path, scene: &Path, sources: &str) -> Result<Arc<MjModel>> {
    let mjb = path(dir, scene, sources);
    if let Some(model) = read(&mjb).and_then(|file| MjModel::from_buffer(&file[HEADER..]).ok())
        && crate::sim::check_scene(&model, scene).is_ok()
    {
        return Ok(Arc::new(model));
    }
    compile_to(&mjb, scene)
}

/// The scene compiled from its XML, always, and its MJB in `dir` replaced (`course-check
/// fetch`, whose job is to prove the files compile).
pub fn compile(dir: &Path, scene: &Path, sources: &str) -> Result<Arc<MjModel>> {
    compile_to(&path(dir, scene, sources), scene)
}

fn compile_to(mjb: &Path, scene: &Path) -> Result<Arc<MjModel>> {
    // A process killed while writing the MJB left a hidden part file of tens of MB.
    crate::files::sweep_stale(mjb);
    let model = crate::sim::load_scene(scene)?;
    let mut bytes = vec![0u8; model.size()];
    if model.save_to_buffer(&mut bytes).is_ok() {
        let mut file = sha256_hex(&bytes).into_bytes();
        file.extend_from_slice(&bytes);
        let _ = write_atomic(mjb, &file);
    }
    Ok(model)
}

/// The file's first bytes: the sha256 of the rest, in hex.
const HEADER: usize = 64;

/// The MJB file (header and model) if it is there and its header matches the rest.
fn read(mjb: &Path) -> Option<Vec<u8>> {
    let file = std::fs::read(mjb).ok()?;
    if file.len() < HEADER {
        return None;
    }
    let (digest, bytes) = file.split_at(HEADER);
    (digest == sha256_hex(bytes).as_bytes()).then_some(file)
}
