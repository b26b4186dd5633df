//! Whether a dataset from elsewhere fits the reach environment (`course-check run --dataset`).
//!
//! Training only sees numbers, so a dataset whose columns mean something else (another robot,
//! a state without the box, joints in another order) would train and deploy silently wrong.
//! The check is on info.json's declared widths and component names.

use anyhow::{Result, bail};

use super::{ACTION_KEY, LoadedDataset, STATE_KEY};
use crate::sim::{JOINTS, OBS_NAMES};

/// `observation.state` is 9 wide and `action` 6, with names in the env's order
/// ([`OBS_NAMES`], [`JOINTS`]). lerobot-record names motor readings `<joint>.pos`; that
/// suffix is accepted. Fails with one line naming the mismatch.
pub fn fits_env(ds: &LoadedDataset) -> Result<()> {
    let info = ds
        .data_files
        .first()
        .and_then(|f| f.ancestors().nth(3))
        .map(|root| root.join("meta/info.json").display().to_string())
        .unwrap_or_else(|| "meta/info.json".to_string());
    fits(ds, STATE_KEY, ds.state_dim, &OBS_NAMES, &info)?;
    fits(ds, ACTION_KEY, ds.action_dim, &JOINTS, &info)
}

fn fits(ds: &LoadedDataset, key: &str, dim: usize, env: &[&str], info: &str) -> Result<()> {
    if dim != env.len() {
        bail!("{info}: {key} is {dim} wide but the environment's is {} wide ({})", env.len(), env.join(", "));
    }
    let Some(names) = ds.info.features.get(key).and_then(|f| f.names.as_ref()) else {
        bail!(
            "{info}: {key} declares no component names, so nothing says they are the environment's [{}]",
            env.join(", ")
        );
    };
    let bare = |n: &str| n.strip_suffix(".pos").unwrap_or(n).to_string();
    if let Some(j) = (0..env.len()).find(|&j| names.get(j).map(|n| bare(n)) != Some(env[j].to_string())) {
        bail!(
            "{info}: {key} names [{}] differ from the environment's [{}] at position {j}: '{}' vs '{}'",
            names.join(", "),
            env.join(", "),
            names.get(j).map_or("", String::as_str),
            env[j]
        );
    }
    Ok(())
}
