//! Chapter 5.8 "The Real Loop", exercise 3: write the scripted expert. REFERENCE SOLUTION.
//!
//! `course-check ex3 --solution` runs every check of the exercise on this file.
//!
//! Every demonstration the loop records comes from this function: it stands in for the human
//! at the teleoperation controls. At reset the box lands on the table in front of the SO-101,
//! at x in [0.26, 0.31] m and y in [-0.14, 0.14] m from the arm's base. The expert answers
//! with six joint targets and holds them for the whole episode; the position servos pull the
//! arm there. It is a feedback goal, not a trajectory.
//!
//! Five of the six targets never change: they are the fixed "lower to the table" pose in
//! `REACH_POSE` below. Only `shoulder_pan` depends on where the box is, and that line is
//! yours to write:
//!
//! - the arm must turn toward the box's azimuth: the angle of the box seen from the base,
//!   measured from the +x axis toward +y, in radians;
//! - on this arm a positive `shoulder_pan` swings the gripper tip toward -y;
//! - the tip's azimuth changes by about `PAN_GAIN` radians per radian of pan (a one-number
//!   fit), so divide by it to get the pan for the azimuth you want.
//!
//! Return `[shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]`, in
//! radians, in that order. Keep the name and the signature of `expert_target`.
//!
//! Check your answer with `course-check ex3`: it compiles this file on its own (it is not part
//! of the toolkit), compares your targets with the reference at 25 grid boxes and 25 drawn at
//! random on every check, then records demonstrations with your expert (each recorded box checked
//! against the reference too), trains a clone on them and deploys it.
//! `course-check ex3 --watch` checks it again every time you save it, until it passes.
//! Stuck: `course-check ex3 --hint`. Start over: `course-check ex3 --reset` (your current file
//! is backed up first, then the chapter's stub is written over it).

/// shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper: the same for every box.
pub const REACH_POSE: [f64; 5] = [0.2, 0.3, 0.7, 0.0, 0.3];

/// Radians of tip azimuth per radian of shoulder_pan.
pub const PAN_GAIN: f64 = 0.87;

/// The six joint targets the expert holds for a whole episode, given the box's (x, y) at reset.
pub fn expert_target(box_x: f64, box_y: f64) -> Vec<f64> {
    // The box's azimuth, turned the other way (positive pan swings the tip toward -y),
    // scaled by the fitted gain.
    let pan = -box_y.atan2(box_x) / PAN_GAIN;
    let mut target = vec![pan];
    target.extend_from_slice(&REACH_POSE);
    target
}
