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
    let root = ds.data_files.first().and_then(|f| f.ancestors().nth(3));
    let under =
        |rel: &str| root.map(|r| r.join(rel).display().to_string()).unwrap_or_else(|| rel.to_string());
    let info = under("meta/info.json");
    fits(ds, STATE_KEY, ds.state_dim, &OBS_NAMES, &info)?;
    fits(ds, ACTION_KEY, ds.action_dim, &JOINTS, &info)?;
    let data = under("data");
    in_radians(&ds.state, ds.state_dim, STATE_KEY, &data)?;
    in_radians(&ds.action, ds.action_dim, ACTION_KEY, &data)
}

/// No joint of the arm turns even once (its ranges are about ±2.8 rad), so a value past two
/// full turns is not radians. Loose on purpose: noise-filled test recordings reach about 8.
const TWO_TURNS: f32 = 2.0 * std::f32::consts::TAU;

/// The env's joint positions and targets are radians, within about ±2.8. lerobot's SO-101
/// follower records degrees (`use_degrees`, its default) or -100..100 and a 0..100 gripper:
/// names that fit, numbers that do not, and a clone that learns them and never reaches. A
/// joint value past two full turns is refused, naming the column and the value.
fn in_radians(values: &[f32], dim: usize, key: &str, data: &str) -> Result<()> {
    let joints = JOINTS.len().min(dim);
    let worst = values
        .chunks_exact(dim)
        .flat_map(|row| row[..joints].iter().enumerate())
        .filter(|(_, v)| v.abs() > TWO_TURNS)
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
    if let Some((j, v)) = worst {
        bail!(
            "{data}: {key}[{j}] '{}' reaches {v}, past two full turns (4π): the environment's joints are in radians; \
             was this recorded in degrees or lerobot's -100..100 range? Convert it to radians first",
            JOINTS[j]
        );
    }
    Ok(())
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
