//! Whether a dataset from elsewhere fits the reach environment (`course-check run --dataset`).
//!
//! Training only sees numbers, so a dataset whose columns mean something else (another robot,
//! a state without the box, joints in another order) would train and deploy silently wrong.
//! The check is on info.json's frame rate, robot, declared widths and component names.

use anyhow::{Result, bail};

use super::{ACTION_KEY, LoadedDataset, STATE_KEY};
use crate::config::{FPS, ROBOT_TYPE};
use crate::sim::{JOINTS, OBS_NAMES};

/// `observation.state` is 9 wide and `action` 6, with names in the env's order
/// ([`OBS_NAMES`], [`JOINTS`]). lerobot-record names motor readings `<joint>.pos`; that
/// suffix is accepted. Fails with one line naming the mismatch.
pub fn fits_env(ds: &LoadedDataset) -> Result<()> {
    let root = ds.data_files.first().and_then(|f| f.ancestors().nth(3));
    let under =
        |rel: &str| root.map(|r| r.join(rel).display().to_string()).unwrap_or_else(|| rel.to_string());
    let info = under("meta/info.json");
    same_rate_and_robot(ds, &info)?;
    // Valid v3.0, but training on it ended in "training diverged ... lower --lr".
    if ds.state.is_empty() {
        bail!("{}: holds no frames, so there is nothing to train on", under("data"));
    }
    fits(ds, STATE_KEY, ds.state_dim, &OBS_NAMES, &info)?;
    fits(ds, ACTION_KEY, ds.action_dim, &JOINTS, &info)?;
    let data = under("data");
    in_radians(&ds.state, ds.state_dim, STATE_KEY, &data)?;
    in_radians(&ds.action, ds.action_dim, ACTION_KEY, &data)?;
    in_metres(&ds.state, ds.state_dim, &data)
}

/// The arm reaches about 0.4 m from its base, where the box starts (x 0.26 to 0.31 m, y within
/// ±0.14 m): a box position past 20 m is not metres (in centimetres or millimetres it is 26 or
/// 260). Loose on purpose, as for the joints: lerobot's noise-filled test recording reaches
/// 7.5. A recording in millimetres trained without a word and its clone reached half as often.
const BOX_REACH_M: f32 = 20.0;

fn in_metres(state: &[f32], dim: usize, data: &str) -> Result<()> {
    let first = JOINTS.len();
    let worst = state
        .chunks_exact(dim)
        .flat_map(|row| row[first..].iter().enumerate())
        .filter(|(_, v)| v.abs() > BOX_REACH_M)
        .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()));
    if let Some((i, v)) = worst {
        bail!(
            "{data}: {STATE_KEY}[{}] '{}' reaches {v}, past {BOX_REACH_M} m from the arm's base: the environment's box position is in metres; \
             was this recorded in millimetres? Convert it to metres first",
            first + i,
            OBS_NAMES[first + i]
        );
    }
    Ok(())
}

/// The clone is deployed at the env's rate, one action a frame: demonstrations at 30 fps would
/// be replayed three times slower than they were shown. And another arm's recording (an SO-100,
/// a Koch) can carry the same joint names on a body of other lengths. lerobot leaves
/// `robot_type` out for some datasets, so only a declared other robot is refused.
fn same_rate_and_robot(ds: &LoadedDataset, info: &str) -> Result<()> {
    if ds.info.fps != FPS {
        bail!(
            "{info}: fps is {} but the environment runs its policy at {FPS} frames per second; \
             resample the recording to {FPS} fps first",
            ds.info.fps
        );
    }
    // An empty robot_type says no more than a missing one.
    if let Some(robot) = ds.info.robot_type.as_deref().filter(|r| !r.is_empty()) {
        let bare: String = robot.to_ascii_lowercase().chars().filter(|c| c.is_ascii_alphanumeric()).collect();
        if !bare.starts_with("so101") {
            bail!(
                "{info}: robot_type is '{robot}' but the environment is the SO-101 arm ({ROBOT_TYPE}); \
                 a recording of another robot does not fit its body"
            );
        }
    }
    Ok(())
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
