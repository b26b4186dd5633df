//! The SO-101 reach environment: Menagerie's real arm and a free box, stepped by MuJoCo.

use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use mujoco_rs::prelude::*;

use crate::rng::Rng;

/// Actuators and their joints, in the model's order.
pub const JOINTS: [&str; 6] =
    ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"];
/// Names of the 9 observation entries (what the dataset's `observation.state` declares).
pub const OBS_NAMES: [&str; 9] = [
    "shoulder_pan",
    "shoulder_lift",
    "elbow_flex",
    "wrist_flex",
    "wrist_roll",
    "gripper",
    "box_x",
    "box_y",
    "box_z",
];
pub const OBS_DIM: usize = 9;
pub const ACT_DIM: usize = 6;

/// Rest pose: arm folded up, gripper closed.
pub const HOME: [f64; 6] = [0.0, -1.57, 1.57, 1.0, 0.0, 0.0];
/// Physics steps per policy step (one dataset frame).
pub const PHYSICS_STEPS_PER_ACTION: usize = 10;
/// Where reset places the box (metres, world frame, robot base at the origin).
pub const BOX_X: (f64, f64) = (0.26, 0.31);
pub const BOX_Y: (f64, f64) = (-0.14, 0.14);
pub const BOX_Z: f64 = 0.03;

pub type Obs = [f32; OBS_DIM];
pub type Action = [f64; ACT_DIM];

/// The linked MuJoCo's version string.
pub fn mujoco_version() -> String {
    // SAFETY: mj_versionString returns a pointer to a static NUL-terminated string.
    unsafe { std::ffi::CStr::from_ptr(mujoco_rs::mujoco_c::mj_versionString()) }
        .to_string_lossy()
        .into_owned()
}

/// Compiles the scene and checks it is the body the chapter is about: 6 actuators and
/// 13 position coordinates (6 arm joints + the box's 7-number free joint).
pub fn load_scene(scene_xml: &Path) -> Result<Arc<MjModel>> {
    let model = MjModel::from_xml(scene_xml)
        .map_err(|e| anyhow::anyhow!("MuJoCo could not compile {}: {e:?}", scene_xml.display()))?;
    check_scene(&model, scene_xml)?;
    Ok(Arc::new(model))
}

/// The SO-101 box scene's shape: 6 actuators, 13 position coordinates (arm + free box).
pub fn check_scene(model: &MjModel, scene_xml: &Path) -> Result<()> {
    let (nu, nq) = (model.ffi().nu, model.ffi().nq);
    if nu != 6 || nq != 13 {
        bail!(
            "{} compiled, but has nu = {nu} and nq = {nq}; the SO-101 box scene has nu = 6 and nq = 13",
            scene_xml.display()
        );
    }
    Ok(())
}

// ANCHOR: env
/// One SO-101 reach episode at a time. Observation: 6 arm joint positions, then the box's
/// world position. Action: 6 joint targets for the position servos.
pub struct ReachEnv {
    data: MjData<Arc<MjModel>>,
    arm_qpos: [usize; ACT_DIM],
    box_qpos: usize,
    box_body: usize,
    tip_site: usize,
    ctrlrange: [[f64; 2]; ACT_DIM],
}

impl ReachEnv {
    pub fn new(model: Arc<MjModel>) -> Result<Self> {
        let joint = |name: &str| -> Result<usize> {
            let id = model
                .name_to_id(MjtObjBase::mjOBJ_JOINT, name)
                .with_context(|| format!("the scene has no joint '{name}'"))?;
            Ok(model.jnt_qposadr()[id] as usize)
        };
        let mut arm_qpos = [0; ACT_DIM];
        for (slot, name) in arm_qpos.iter_mut().zip(JOINTS) {
            *slot = joint(name)?;
        }
        let box_body =
            model.name_to_id(MjtObjBase::mjOBJ_BODY, "box").context("the scene has no body 'box'")?;
        let box_joint = model.body_jntadr()[box_body];
        if box_joint < 0 {
            bail!("the scene's body 'box' has no free joint");
        }
        let box_qpos = model.jnt_qposadr()[box_joint as usize] as usize;
        let tip_site = model
            .name_to_id(MjtObjBase::mjOBJ_SITE, "gripperframe")
            .context("the scene has no site 'gripperframe'")?;
        let mut ctrlrange = [[0.0; 2]; ACT_DIM];
        ctrlrange.copy_from_slice(&model.actuator_ctrlrange()[..ACT_DIM]);
        Ok(ReachEnv { data: MjData::new(model), arm_qpos, box_qpos, box_body, tip_site, ctrlrange })
    }

    /// Arm at HOME, servos holding HOME, box placed from an RNG seeded by `seed` alone.
    pub fn reset(&mut self, seed: u64) -> Obs {
        let mut rng = Rng::new(seed);
        let x = rng.uniform(BOX_X.0, BOX_X.1);
        let y = rng.uniform(BOX_Y.0, BOX_Y.1);
        self.data.reset();
        let qpos = self.data.qpos_mut();
        for (adr, home) in self.arm_qpos.iter().zip(HOME) {
            qpos[*adr] = home;
        }
        qpos[self.box_qpos..self.box_qpos + 7].copy_from_slice(&[x, y, BOX_Z, 1.0, 0.0, 0.0, 0.0]);
        self.data.ctrl_mut()[..ACT_DIM].copy_from_slice(&HOME);
        self.data.forward();
        self.observation()
    }

    /// Writes the targets (clipped to the servos' range) and advances 10 physics steps.
    pub fn step(&mut self, action: &Action) -> Obs {
        let ctrl = self.data.ctrl_mut();
        for (i, a) in action.iter().enumerate() {
            ctrl[i] = a.clamp(self.ctrlrange[i][0], self.ctrlrange[i][1]);
        }
        for _ in 0..PHYSICS_STEPS_PER_ACTION {
            self.data.step();
        }
        self.observation()
    }

    pub fn observation(&self) -> Obs {
        let qpos = self.data.qpos();
        let b = self.box_pos();
        let mut obs = [0f32; OBS_DIM];
        for (o, adr) in obs.iter_mut().zip(self.arm_qpos) {
            *o = qpos[adr] as f32;
        }
        obs[6] = b[0] as f32;
        obs[7] = b[1] as f32;
        obs[8] = b[2] as f32;
        obs
    }

    /// Gripper tip (site `gripperframe`) in world coordinates.
    pub fn tip(&self) -> [f64; 3] {
        self.data.site_xpos()[self.tip_site]
    }

    pub fn box_pos(&self) -> [f64; 3] {
        self.data.xpos()[self.box_body]
    }

    /// Tip-to-box distance in metres: the success measure.
    pub fn distance(&self) -> f64 {
        let (t, b) = (self.tip(), self.box_pos());
        ((t[0] - b[0]).powi(2) + (t[1] - b[1]).powi(2) + (t[2] - b[2]).powi(2)).sqrt()
    }

    pub fn ctrlrange(&self) -> [[f64; 2]; ACT_DIM] {
        self.ctrlrange
    }
}
// ANCHOR_END: env
