//! The scripted expert: the stand-in for a human teleoperator.

// ANCHOR: expert
/// The fixed "lower to the table" pose for shoulder_lift, elbow_flex, wrist_flex,
/// wrist_roll and gripper. Only shoulder_pan depends on where the box is.
pub const REACH_POSE: [f64; 5] = [0.2, 0.3, 0.7, 0.0, 0.3];

/// One-number fit of shoulder_pan angle to the azimuth of the gripper tip.
pub const PAN_GAIN: f64 = 0.87;

/// The joint targets the expert commands for a whole episode, given the box's (x, y) at reset.
/// It is a feedback goal that the position servos pull toward, not a trajectory, which is
/// why a clone that drifts in time still converges.
pub fn target(box_x: f64, box_y: f64) -> [f64; 6] {
    let pan = -box_y.atan2(box_x) / PAN_GAIN;
    let [lift, elbow, wrist_flex, wrist_roll, gripper] = REACH_POSE;
    [pan, lift, elbow, wrist_flex, wrist_roll, gripper]
}
// ANCHOR_END: expert

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn straight_ahead_means_no_pan() {
        assert_eq!(target(0.3, 0.0), [0.0, 0.2, 0.3, 0.7, 0.0, 0.3]);
    }

    #[test]
    fn pan_turns_away_from_positive_y_with_the_fitted_gain() {
        let t = target(0.28, 0.1);
        let expected = -(0.1f64).atan2(0.28) / 0.87;
        assert!((t[0] - expected).abs() < 1e-15);
        assert!(t[0] < 0.0);
        assert!(target(0.28, -0.1)[0] > 0.0);
    }
}
