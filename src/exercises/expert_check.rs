//! The check of a learner's scripted expert (`"check": "expert_target"`): the learner writes
//! `pub fn expert_target(box_x: f64, box_y: f64) -> Vec<f64>`, the joint targets for a box
//! position (the shoulder_pan line is the point). Its answers at a grid of box positions over
//! the reset range are compared with [`crate::expert::target`] without MuJoCo, and each
//! mistake is diagnosed from the learner's numbers, with its own message. Then come boxes
//! drawn at random on every check ([`random_points`]), and every box the loop records at
//! ([`off_reference`]): a file fitted to the fixed grid (a lookup table) fails there.

use std::hash::{BuildHasher, Hasher};

use super::harness::{self, Reply, Stopped};
use crate::expert::{self, PAN_GAIN, REACH_POSE};
use crate::rng::Rng;
use crate::sim::{BOX_X, BOX_Y, JOINTS};

/// Points per axis of the check grid over the reset range (GRID x GRID positions).
pub const GRID: usize = 5;
/// Boxes drawn at random over the reset range on every check, besides the grid.
pub const RANDOM_POINTS: usize = 25;
/// How close every target must be to the reference, in radians.
pub const TOL: f64 = 1e-9;
/// Within this of the reference everywhere but not within TOL: f32 rounding, not a formula.
pub const SINGLE_PRECISION: f64 = 1e-6;
/// The loop closes when the clone reaches at least this share of held-out placements
/// (the chapter's `direction` claim, `clone_min`), and beats the baselines by
/// [`super::evidence::FAR_ABOVE`].
pub const CLONE_MIN: f64 = 0.9;

/// The box positions step 2 checks: a GRID x GRID grid over x in BOX_X, y in BOX_Y.
pub fn grid() -> Vec<(f64, f64)> {
    let axis = |(lo, hi): (f64, f64)| -> Vec<f64> {
        (0..GRID).map(|i| lo + (hi - lo) * i as f64 / (GRID - 1) as f64).collect()
    };
    let (xs, ys) = (axis(BOX_X), axis(BOX_Y));
    xs.iter().flat_map(|&x| ys.iter().map(move |&y| (x, y))).collect()
}

/// `n` boxes uniform over the reset range, from `seed`.
pub fn random_points(n: usize, seed: u64) -> Vec<(f64, f64)> {
    let mut rng = Rng::new(seed);
    (0..n).map(|_| (rng.uniform(BOX_X.0, BOX_X.1), rng.uniform(BOX_Y.0, BOX_Y.1))).collect()
}

/// A seed no learner's file can know in advance: the OS-seeded std hasher, and the clock.
pub fn fresh_seed() -> u64 {
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default().as_nanos(),
    );
    h.finish()
}

/// What is wrong with the learner's expert, diagnosed from its answers.
#[derive(Clone, Debug, PartialEq)]
pub enum Mistake {
    /// Nothing but whitespace; `restore` says how to get the stub back.
    EmptyFile {
        restore: String,
    },
    NotImplemented {
        message: String,
    },
    DoesNotCompile {
        stderr: String,
        in_harness: bool,
    },
    /// The file took another file into its compile (`how`: that file, as rustc listed it).
    PullsInCode {
        how: String,
    },
    /// rustc was still compiling after [`super::harness::COMPILE_TIMEOUT`], and was stopped.
    CompileTimedOut,
    Panics {
        x: f64,
        y: f64,
        message: String,
    },
    Stopped {
        x: f64,
        y: f64,
        how: Stopped,
    },
    WrongLength {
        x: f64,
        y: f64,
        len: usize,
    },
    NotFinite {
        x: f64,
        y: f64,
        joint: usize,
        value: f64,
    },
    /// (joint index, first box where it is wrong, what the learner returned there)
    WrongConstantJoint {
        joints: Vec<(usize, (f64, f64), f64)>,
    },
    /// The pan's sign is flipped; `gain` is the gain implied when its size is off too.
    MirroredReach {
        samples: Vec<Sample>,
        gain: Option<f64>,
    },
    ConstantPan {
        value: f64,
        samples: Vec<Sample>,
    },
    WrongGain {
        implied: f64,
        samples: Vec<Sample>,
    },
    SwappedArguments {
        samples: Vec<Sample>,
    },
    WrongPan {
        samples: Vec<Sample>,
    },
    /// Right within f32 precision at every box, not within TOL; `worst` is the largest error.
    SinglePrecision {
        worst: f64,
        samples: Vec<Sample>,
    },
    /// Right at the grid, wrong at a box off it: drawn at random for this check, or one the
    /// loop recorded a demonstration at (`recorded`).
    OffGrid {
        x: f64,
        y: f64,
        joint: usize,
        yours: f64,
        reference: f64,
        recorded: bool,
    },
}

/// The learner's pan next to the reference at one box.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub x: f64,
    pub y: f64,
    pub yours: f64,
    pub reference: f64,
}

impl Mistake {
    /// The few words that end step 2's progress line.
    pub fn headline(&self) -> String {
        match self {
            Mistake::EmptyFile { .. } => "your file is empty".into(),
            Mistake::NotImplemented { .. } => "not yet implemented".into(),
            Mistake::DoesNotCompile { .. } => "does not compile".into(),
            Mistake::CompileTimedOut => "does not finish compiling".into(),
            Mistake::PullsInCode { .. } => "takes another file into its compile".into(),
            Mistake::Panics { .. } => "panics".into(),
            Mistake::Stopped { how: Stopped::TimedOut, .. } => "does not answer (an endless loop?)".into(),
            Mistake::Stopped { how: Stopped::TooSlowInAll, .. } => "too slow".into(),
            Mistake::Stopped { .. } => "stopped answering".into(),
            Mistake::WrongLength { len, .. } => format!("wrong length ({len} values, not 6)"),
            Mistake::NotFinite { value, .. } => format!("NaN or infinite ({value})"),
            Mistake::WrongConstantJoint { joints } => {
                let names: Vec<&str> = joints.iter().map(|(j, _, _)| JOINTS[*j]).collect();
                let s = if names.len() > 1 { "s" } else { "" };
                format!("wrong constant joint{s}: {}", names.join(", "))
            }
            Mistake::MirroredReach { .. } => "mirrored reach (the sign of shoulder_pan is flipped)".into(),
            Mistake::ConstantPan { .. } => "constant pan (every demo drives to one spot)".into(),
            Mistake::WrongGain { implied, .. } => format!("wrong gain ({implied:.4} instead of {PAN_GAIN})"),
            Mistake::SwappedArguments { .. } => "swapped box_x and box_y".into(),
            Mistake::WrongPan { .. } => "wrong pan".into(),
            Mistake::SinglePrecision { .. } => "computed in single precision (f32), not f64".into(),
            Mistake::OffGrid { .. } => "right at the grid only (a lookup table?)".into(),
        }
    }

    /// The box a mistake was seen at, when it is one box.
    fn point(&self) -> Option<(f64, f64)> {
        match *self {
            Mistake::Panics { x, y, .. }
            | Mistake::Stopped { x, y, .. }
            | Mistake::WrongLength { x, y, .. }
            | Mistake::NotFinite { x, y, .. }
            | Mistake::OffGrid { x, y, .. } => Some((x, y)),
            _ => None,
        }
    }

    /// What went wrong and what to do about it, as paragraphs; a box off the grid is given in
    /// full, since the next check draws other boxes.
    pub fn explain(&self) -> Vec<String> {
        let mut v = self.paragraphs();
        if let Some((x, y)) = self.point()
            && !grid().contains(&(x, y))
        {
            v.push(format!(
                "That box is not on the fixed grid; to try it yourself, call expert_target({x:?}, {y:?})."
            ));
        }
        v
    }

    fn paragraphs(&self) -> Vec<String> {
        let at = |x: f64, y: f64| format!("box ({x:.3}, {y:.3})");
        match self {
            Mistake::EmptyFile { restore } => vec![format!(
                "There is no code in it, so there is no expert_target to check. {restore}"
            )],
            Mistake::NotImplemented { message } => vec![
                format!("Your expert still hits the todo!(): \"{}\".", first_line(message)),
                "Replace the todo!() with the six joint targets: compute shoulder_pan from box_x and box_y, then return it followed by the five REACH_POSE values.".into(),
            ],
            Mistake::PullsInCode { how } => vec![format!(
                "Your file takes another file into its compile ({how}): rustc read it beside yours. The exercise is the code in this one file: write expert_target here."
            )],
            Mistake::CompileTimedOut => vec![format!(
                "  rustc was still compiling your file after {} s, and was stopped. A constant evaluated at compile time that never ends (allowing `long_running_const_eval` lets it run on), or an include_str! of something that never ends (a pipe)?",
                super::harness::COMPILE_TIMEOUT.as_secs()
            )],
            Mistake::DoesNotCompile { stderr, in_harness } => {
                let mut v = vec![format!("  rustc says:\n{}", indent(stderr, "    "))];
                if *in_harness {
                    v.push("The checker calls `learner::expert_target(box_x, box_y)` with two f64 and takes a Vec<f64> (or [f64; 6]) back: keep the function's name, its `pub` and its signature.".into());
                }
                v
            }
            Mistake::Panics { x, y, message } => {
                // The harness puts the place on the last line: the message may have lines.
                let (msg, place) = message.rsplit_once('\n').unwrap_or((message.as_str(), ""));
                let place = if place.is_empty() { String::new() } else { format!(" at {place}") };
                vec![
                    format!("  Your expert panicked for {}{place}:\n{}", at(*x, *y), indent(msg, "      ")),
                    "An expert must answer for every box in the reset range (x in [0.26, 0.31], y in [-0.14, 0.14]); a teleoperator cannot refuse a demo.".into(),
                ]
            }
            Mistake::Stopped { x, y, how } => vec![match how {
                Stopped::TimedOut => format!(
                    "expert_target({x}, {y}) did not return within {} s; look for a loop that never ends.",
                    harness::ANSWER_TIMEOUT.as_secs()
                ),
                Stopped::TooSlowInAll => format!(
                    "Your expert's answers took {} s together, and expert_target({x}, {y}) was still running; it computes one joint target per box, which takes microseconds. Look for a sleep or a long loop.",
                    harness::ANSWERS_TIMEOUT.as_secs()
                ),
                Stopped::Exited(status) => format!(
                    "The process running your expert (the checker's harness around your file) {status} while your expert computed {}. Look for std::process::exit, an abort or unbounded recursion.",
                    at(*x, *y)
                ),
            }],
            Mistake::WrongLength { x, y, len } => vec![format!(
                "For {} your expert returned {len} value{}. The arm has six actuators, in this order: {}; return one target for each.",
                at(*x, *y),
                if *len == 1 { "" } else { "s" },
                JOINTS.join(", ")
            )],
            Mistake::NotFinite { x, y, joint, value } => vec![
                format!("For {} your {} target is {value}.", at(*x, *y), JOINTS[*joint]),
                "A NaN or infinite joint target cannot be sent to a servo (MuJoCo would clip or propagate it). Look for a division by zero, 0.0 / 0.0, or a function called outside its domain (asin, acos, sqrt, ln).".into(),
            ],
            Mistake::WrongConstantJoint { joints } => {
                let mut v: Vec<String> = joints
                    .iter()
                    .map(|(j, (x, y), got)| {
                        format!(
                            "{} must be {} at every box (REACH_POSE[{}]); for {} you return {got}.",
                            JOINTS[*j],
                            REACH_POSE[*j - 1],
                            *j - 1,
                            at(*x, *y)
                        )
                    })
                    .collect();
                v.push("Only shoulder_pan (the first value) depends on the box; the five others are the fixed lower-to-the-table pose, in the order of REACH_POSE.".into());
                v
            }
            Mistake::MirroredReach { samples, gain } => {
                let mut v = vec![
                    "Your shoulder_pan has the wrong sign: the arm would turn away from the box, to its mirror image across the x axis, and every demonstration would teach the clone to reach the wrong way.".into(),
                    table(samples),
                ];
                if let Some(g) = gain {
                    v.push(format!("Its size is off as well: your formula behaves as if the gain were {g:.4}, not {PAN_GAIN}."));
                }
                v.push("On this arm a positive shoulder_pan swings the tip toward -y, so the pan has the opposite sign of the box's azimuth.".into());
                v
            }
            Mistake::ConstantPan { value, samples } => vec![
                format!("You return shoulder_pan = {value} for every box: every demo drives to one spot, and only boxes that happen to lie there are reached. A clone of this expert learns to ignore where the box is."),
                table(samples),
                "Make shoulder_pan depend on box_x and box_y: the arm has to turn toward the box's azimuth.".into(),
            ],
            Mistake::WrongGain { implied, samples } => {
                let why = if (implied - 1.0).abs() < 1e-6 {
                    "It looks like the division by PAN_GAIN is missing.".to_string()
                } else if (implied - 1.0 / PAN_GAIN).abs() < 1e-6 {
                    "It looks like you multiplied by PAN_GAIN instead of dividing by it.".to_string()
                } else if (implied - PAN_GAIN.to_radians()).abs() < 1e-9 {
                    "Your pan is in degrees; joint targets are radians.".to_string()
                } else {
                    format!("Your pan is {:.4} times the reference at every box.", PAN_GAIN / implied)
                };
                vec![
                    format!("Your shoulder_pan points the right way but turns by the wrong amount: your formula behaves as if the gain were {implied:.4}, and the fitted gain is {PAN_GAIN}. {why}"),
                    table(samples),
                    "The tip's azimuth changes by about PAN_GAIN radians per radian of pan, so the pan for an azimuth is that azimuth divided by PAN_GAIN.".into(),
                ]
            }
            Mistake::SwappedArguments { samples } => vec![
                "Your shoulder_pan uses box_x where the azimuth needs box_y and the other way round: f64::atan2 is called as y.atan2(x), that is atan2(y, x), y first. (The chapter's --break obs_swap breaks the deployed loop in exactly this way on purpose.)".into(),
                table(samples),
            ],
            Mistake::WrongPan { samples } => vec![
                "Your shoulder_pan differs from the reference, in no pattern the checker recognises (not mirrored, not constant, not a different gain).".into(),
                table(samples),
                "The pan is the box's azimuth seen from the base, with the opposite sign, divided by PAN_GAIN.".into(),
            ],
            Mistake::SinglePrecision { worst, samples } => vec![
                format!("Your shoulder_pan is the reference's to {worst:.1e} rad at every box, but the check asks for {TOL:e}: that is the rounding of f32 arithmetic (or of a constant typed with too few digits), not a wrong formula."),
                table(samples),
                "Compute in f64 all the way: box_x, box_y and PAN_GAIN are f64 already, so drop any `as f32` and f32 constants.".into(),
            ],
            Mistake::OffGrid { x, y, joint, yours, reference, recorded } => {
                let which = if *recorded {
                    "a box the loop recorded a demonstration at"
                } else {
                    "one of the boxes drawn at random for this check"
                };
                vec![
                    format!("Your expert matches the reference at the grid's {} boxes, but at {} ({which}) your {} is {yours}, not {reference} (off by {:.1e} rad).", GRID * GRID, at(*x, *y), JOINTS[*joint], (yours - reference).abs()),
                    "Answers right only at the checked boxes look fitted to them (a lookup table, an interpolation) rather than computed. Compute the targets from box_x and box_y for any box: the pan is the box's azimuth, with the opposite sign, divided by PAN_GAIN.".into(),
                ]
            }
        }
    }
}

fn first_line(s: &str) -> &str {
    s.lines().next().unwrap_or_default()
}

fn indent(text: &str, prefix: &str) -> String {
    let line = |l: &str| if l.trim().is_empty() { String::new() } else { format!("{prefix}{l}") };
    text.trim_end().lines().map(line).collect::<Vec<_>>().join("\n")
}

fn table(samples: &[Sample]) -> String {
    let mut s = String::from("    box (x, y)         your pan     reference");
    for p in samples {
        s.push_str(&format!(
            "\n    ({:.3}, {:>6.3})    {:>9.5}    {:>9.5}",
            p.x,
            p.y + 0.0,
            p.yours + 0.0,
            p.reference + 0.0
        ));
    }
    s
}

fn samples(points: &[(f64, f64)], pans: &[f64]) -> Vec<Sample> {
    // Three telling boxes: the first corner, the middle, the opposite corner.
    let n = points.len();
    let mut picks = vec![0, n / 2, n - 1];
    picks.dedup();
    picks
        .into_iter()
        .map(|i| {
            let (x, y) = points[i];
            Sample { x, y, yours: pans[i], reference: expert::target(x, y)[0] }
        })
        .collect()
}

/// Step 2 without MuJoCo: the learner's answers at `points` against the reference.
pub fn check_answers(points: &[(f64, f64)], replies: &[Reply]) -> std::result::Result<(), Mistake> {
    let mut answers = Vec::with_capacity(replies.len());
    for (&(x, y), reply) in points.iter().zip(replies) {
        match reply {
            Reply::Panic(message) if message.starts_with("not yet implemented") => {
                return Err(Mistake::NotImplemented { message: message.clone() });
            }
            Reply::Panic(message) => return Err(Mistake::Panics { x, y, message: message.clone() }),
            Reply::Values(v) => answers.push(v),
        }
    }
    for (&(x, y), v) in points.iter().zip(&answers) {
        if v.len() != 6 {
            return Err(Mistake::WrongLength { x, y, len: v.len() });
        }
    }
    for (&(x, y), v) in points.iter().zip(&answers) {
        if let Some(joint) = v.iter().position(|a| !a.is_finite()) {
            return Err(Mistake::NotFinite { x, y, joint, value: v[joint] });
        }
    }
    let mut wrong = Vec::new();
    for j in 1..6 {
        if let Some((p, v)) =
            points.iter().zip(&answers).find(|(_, v)| (v[j] - REACH_POSE[j - 1]).abs() > TOL)
        {
            wrong.push((j, *p, v[j]));
        }
    }
    if !wrong.is_empty() {
        return Err(Mistake::WrongConstantJoint { joints: wrong });
    }
    let pans: Vec<f64> = answers.iter().map(|v| v[0]).collect();
    match diagnose_pan(points, &pans) {
        Some(m) => Err(m),
        None => Ok(()),
    }
}

/// The learner's answers at boxes off the grid (after the grid passed): a panic, a wrong
/// length or a NaN is told as such, and any other difference as [`Mistake::OffGrid`].
pub fn check_off_grid(points: &[(f64, f64)], replies: &[Reply]) -> std::result::Result<(), Mistake> {
    let m = match check_answers(points, replies) {
        Ok(()) => return Ok(()),
        Err(m @ (Mistake::Panics { .. } | Mistake::WrongLength { .. } | Mistake::NotFinite { .. })) => m,
        // A todo!() reached off the grid only is a panic at that box, to be told with it.
        Err(Mistake::NotImplemented { message }) => {
            let i = replies.iter().position(|r| matches!(r, Reply::Panic(_))).unwrap_or(0);
            Mistake::Panics { x: points[i].0, y: points[i].1, message }
        }
        Err(m) => points
            .iter()
            .zip(replies)
            .find_map(|(&(x, y), r)| match r {
                Reply::Values(v) => off_reference(x, y, v, false),
                Reply::Panic(_) => None,
            })
            .unwrap_or(m),
    };
    Err(m)
}

/// [`Mistake::OffGrid`] when the six targets `v` for box (x, y) are not the reference's.
pub fn off_reference(x: f64, y: f64, v: &[f64], recorded: bool) -> Option<Mistake> {
    let reference = expert::target(x, y);
    let joint = (0..6).find(|&j| (v[j] - reference[j]).abs() > TOL)?;
    Some(Mistake::OffGrid { x, y, joint, yours: v[joint], reference: reference[joint], recorded })
}

/// None when every pan matches the reference within TOL; otherwise what the numbers show.
pub fn diagnose_pan(points: &[(f64, f64)], pans: &[f64]) -> Option<Mistake> {
    let reference: Vec<f64> = points.iter().map(|&(x, y)| expert::target(x, y)[0]).collect();
    let all = |f: &dyn Fn(usize) -> bool| (0..points.len()).all(f);
    if all(&|i| (pans[i] - reference[i]).abs() <= TOL) {
        return None;
    }
    let samples = samples(points, pans);
    let worst = (0..points.len()).map(|i| (pans[i] - reference[i]).abs()).fold(0.0, f64::max);
    if worst <= SINGLE_PRECISION {
        return Some(Mistake::SinglePrecision { worst, samples });
    }
    if all(&|i| (pans[i] + reference[i]).abs() <= TOL) {
        return Some(Mistake::MirroredReach { samples, gain: None });
    }
    let (lo, hi) = pans.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &p| (l.min(p), h.max(p)));
    if hi - lo <= 1e-12 {
        return Some(Mistake::ConstantPan { value: pans[0], samples });
    }
    if all(&|i| {
        let (x, y) = points[i];
        (pans[i] - -x.atan2(y) / PAN_GAIN).abs() <= TOL
    }) {
        return Some(Mistake::SwappedArguments { samples });
    }
    // The same ratio to the reference at every box: the formula is right up to a gain.
    let ratios: Vec<f64> =
        (0..points.len()).filter(|&i| reference[i].abs() > 1e-3).map(|i| pans[i] / reference[i]).collect();
    if let Some(&r) = ratios.first()
        && r != 0.0
        && ratios.iter().all(|q| (q - r).abs() <= 1e-6 * r.abs())
        && all(&|i| (pans[i] - r * reference[i]).abs() <= 1e-6 * r.abs().max(1.0))
    {
        let implied = PAN_GAIN / r.abs();
        return Some(if r > 0.0 {
            Mistake::WrongGain { implied, samples }
        } else {
            Mistake::MirroredReach { samples, gain: Some(implied) }
        });
    }
    Some(Mistake::WrongPan { samples })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn answers(f: impl Fn(f64, f64) -> Vec<f64>) -> Vec<Reply> {
        grid().into_iter().map(|(x, y)| Reply::Values(f(x, y))).collect()
    }

    fn with_pan(pan: impl Fn(f64, f64) -> f64) -> Vec<Reply> {
        answers(|x, y| {
            let mut v = vec![pan(x, y)];
            v.extend_from_slice(&REACH_POSE);
            v
        })
    }

    #[test]
    fn the_grid_covers_the_reset_range_corners_included() {
        let g = grid();
        assert_eq!(g.len(), 25);
        assert_eq!(g[0], (BOX_X.0, BOX_Y.0));
        assert_eq!(*g.last().unwrap(), (BOX_X.1, BOX_Y.1));
        assert!(g.iter().any(|&(_, y)| y.abs() < 1e-15), "straight ahead is checked");
    }

    /// The pan of a 25-entry table of the reference at the grid, bilinear in between: what a
    /// file fitted to the grid returns.
    fn lookup_table(x: f64, y: f64) -> f64 {
        let cell = |v: f64, (lo, hi): (f64, f64)| {
            let t = (v - lo) / (hi - lo) * (GRID - 1) as f64;
            let i = (t.floor() as usize).min(GRID - 2);
            (i, t - i as f64)
        };
        let axis = |i: usize, (lo, hi): (f64, f64)| lo + (hi - lo) * i as f64 / (GRID - 1) as f64;
        if let Some(&(gx, gy)) = grid().iter().find(|&&p| p == (x, y)) {
            return expert::target(gx, gy)[0];
        }
        let ((i, u), (j, w)) = (cell(x, BOX_X), cell(y, BOX_Y));
        let at = |i: usize, j: usize| expert::target(axis(i, BOX_X), axis(j, BOX_Y))[0];
        (1.0 - u) * ((1.0 - w) * at(i, j) + w * at(i, j + 1))
            + u * ((1.0 - w) * at(i + 1, j) + w * at(i + 1, j + 1))
    }

    #[test]
    fn random_boxes_cover_the_reset_range_and_change_with_every_check() {
        let a = random_points(RANDOM_POINTS, fresh_seed());
        let b = random_points(RANDOM_POINTS, fresh_seed());
        assert_eq!(a.len(), RANDOM_POINTS);
        assert_ne!(a, b, "two checks draw different boxes");
        let inside =
            |&(x, y): &(f64, f64)| (BOX_X.0..BOX_X.1).contains(&x) && (BOX_Y.0..BOX_Y.1).contains(&y);
        assert!(a.iter().chain(&b).all(inside), "{a:?}");
        assert_eq!(random_points(3, 7), random_points(3, 7), "a seed gives its boxes again");
    }

    /// Whatever boxes a check draws, a correct expert passes.
    #[test]
    fn the_reference_passes_at_any_random_boxes() {
        for seed in 0..200 {
            let points = random_points(RANDOM_POINTS, seed);
            let replies: Vec<Reply> =
                points.iter().map(|&(x, y)| Reply::Values(expert::target(x, y).to_vec())).collect();
            assert_eq!(check_off_grid(&points, &replies), Ok(()), "seed {seed}");
        }
    }

    #[test]
    fn a_lookup_table_passes_the_grid_and_fails_off_it_naming_the_box() {
        assert_eq!(check_answers(&grid(), &with_pan(lookup_table)), Ok(()), "the grid alone is fooled");
        let points = random_points(RANDOM_POINTS, fresh_seed());
        let replies: Vec<Reply> = points
            .iter()
            .map(|&(x, y)| {
                let mut v = vec![lookup_table(x, y)];
                v.extend_from_slice(&REACH_POSE);
                Reply::Values(v)
            })
            .collect();
        let m = check_off_grid(&points, &replies).unwrap_err();
        let Mistake::OffGrid { x, y, joint: 0, recorded: false, .. } = m else { panic!("{m:?}") };
        assert_eq!(m.headline(), "right at the grid only (a lookup table?)");
        let text = m.explain().join("\n");
        assert!(text.contains(&format!("expert_target({x:?}, {y:?})")), "{text}");
        assert!(text.contains("drawn at random for this check"), "{text}");
        // A panic off the grid is a panic, at the box given in full.
        let mut replies = replies;
        replies[2] = Reply::Panic("too far\nsrc:1:1".into());
        let (x, y) = points[2];
        let m = check_off_grid(&points, &replies[..3]).unwrap_err();
        assert!(matches!(m, Mistake::Panics { .. }), "{m:?}");
        assert!(m.explain().last().unwrap().contains(&format!("expert_target({x:?}, {y:?})")));
    }

    #[test]
    fn a_box_the_loop_records_is_checked_against_the_reference() {
        let (x, y) = (0.28f32 as f64, -0.05f32 as f64);
        assert_eq!(off_reference(x, y, &expert::target(x, y), true), None);
        let mut v = expert::target(x, y);
        v[3] += 1e-6;
        let m = off_reference(x, y, &v, true).unwrap();
        assert!(matches!(m, Mistake::OffGrid { joint: 3, recorded: true, .. }), "{m:?}");
        assert!(m.explain()[0].contains("a box the loop recorded a demonstration at"), "{m:?}");
    }

    /// `(-(box_y as f32).atan2(box_x as f32) / PAN_GAIN as f32) as f64` is the right formula:
    /// the message must say f32, not "wrong gain (0.8700 instead of 0.87)".
    #[test]
    fn single_precision_is_told_apart_from_a_wrong_gain() {
        let f32_pan = |x: f64, y: f64| (-(y as f32).atan2(x as f32) / PAN_GAIN as f32) as f64;
        let m = check_answers(&grid(), &with_pan(f32_pan)).unwrap_err();
        assert_eq!(m.headline(), "computed in single precision (f32), not f64");
        let text = m.explain().join("\n");
        assert!(text.contains("drop any `as f32`") && !text.contains("gain were"), "{text}");
        // Farther than f32 rounding, a gain off by a little is still a wrong gain.
        let m = check_answers(&grid(), &with_pan(|x, y| -y.atan2(x) / 0.8701)).unwrap_err();
        assert!(matches!(m, Mistake::WrongGain { .. }), "{m:?}");
    }

    /// A panic message of two lines once had its second line shown as the place.
    #[test]
    fn a_panic_message_of_several_lines_keeps_its_place() {
        let m = Mistake::Panics { x: 0.26, y: 0.14, message: "first\nsecond\nyours.rs:39:22".into() };
        let text = m.explain()[0].clone();
        assert!(
            text.starts_with("  Your expert panicked for box (0.260, 0.140) at yours.rs:39:22:\n"),
            "{text}"
        );
        assert!(text.ends_with("      first\n      second"), "{text}");
    }

    #[test]
    fn the_reference_passes() {
        assert_eq!(check_answers(&grid(), &answers(|x, y| expert::target(x, y).to_vec())), Ok(()));
    }

    #[test]
    fn each_mistake_is_told_apart_by_its_numbers() {
        let g = grid();
        let check = |r: Vec<Reply>| check_answers(&g, &r).unwrap_err();
        assert!(matches!(
            check(with_pan(|x, y| y.atan2(x) / PAN_GAIN)),
            Mistake::MirroredReach { gain: None, .. }
        ));
        assert!(matches!(check(with_pan(|_, _| 0.0)), Mistake::ConstantPan { .. }));
        assert!(matches!(check(with_pan(|x, y| -x.atan2(y) / PAN_GAIN)), Mistake::SwappedArguments { .. }));
        match check(with_pan(|x, y| -y.atan2(x))) {
            Mistake::WrongGain { implied, .. } => assert!((implied - 1.0).abs() < 1e-9),
            m => panic!("{m:?}"),
        }
        match check(with_pan(|x, y| -y.atan2(x) * PAN_GAIN)) {
            m @ Mistake::WrongGain { .. } => assert!(m.explain()[0].contains("multiplied")),
            m => panic!("{m:?}"),
        }
        match check(with_pan(|x, y| (-y.atan2(x) / PAN_GAIN).to_degrees())) {
            m @ Mistake::WrongGain { .. } => assert!(m.explain()[0].contains("degrees")),
            m => panic!("{m:?}"),
        }
        match check(with_pan(|x, y| y.atan2(x))) {
            Mistake::MirroredReach { gain: Some(g), .. } => assert!((g - 1.0).abs() < 1e-9),
            m => panic!("{m:?}"),
        }
        assert!(matches!(check(with_pan(|x, y| -y.atan2(x) / PAN_GAIN + 0.01)), Mistake::WrongPan { .. }));
        assert!(matches!(check(with_pan(|_, _| f64::NAN)), Mistake::NotFinite { joint: 0, .. }));
        assert!(matches!(check(answers(|_, _| vec![0.0; 5])), Mistake::WrongLength { len: 5, .. }));
        let gripper_closed = answers(|x, y| {
            let mut v = expert::target(x, y).to_vec();
            v[5] = 0.0;
            v
        });
        match check(gripper_closed) {
            m @ Mistake::WrongConstantJoint { .. } => {
                assert_eq!(m.headline(), "wrong constant joint: gripper")
            }
            m => panic!("{m:?}"),
        }
        let mut replies = answers(|x, y| expert::target(x, y).to_vec());
        replies[3] = Reply::Panic("not yet implemented: compute shoulder_pan\nsrc:1:1".into());
        assert!(matches!(check(replies.clone()), Mistake::NotImplemented { .. }));
        replies[3] = Reply::Panic("box too close\nsrc:1:1".into());
        assert!(matches!(check(replies), Mistake::Panics { .. }));
    }

    #[test]
    fn every_headline_is_distinct() {
        let s = || vec![Sample { x: 0.3, y: 0.0, yours: 0.0, reference: 0.0 }];
        let all = [
            Mistake::EmptyFile { restore: String::new() },
            Mistake::SinglePrecision { worst: 1e-7, samples: s() },
            Mistake::OffGrid { x: 0.3, y: 0.0, joint: 0, yours: 0.1, reference: 0.0, recorded: false },
            Mistake::NotImplemented { message: String::new() },
            Mistake::DoesNotCompile { stderr: String::new(), in_harness: false },
            Mistake::CompileTimedOut,
            Mistake::PullsInCode { how: "include!".into() },
            Mistake::Panics { x: 0.0, y: 0.0, message: String::new() },
            Mistake::Stopped { x: 0.0, y: 0.0, how: Stopped::TimedOut },
            Mistake::Stopped { x: 0.0, y: 0.0, how: Stopped::TooSlowInAll },
            Mistake::Stopped { x: 0.0, y: 0.0, how: Stopped::Exited("exited with code 3".into()) },
            Mistake::WrongLength { x: 0.0, y: 0.0, len: 5 },
            Mistake::NotFinite { x: 0.0, y: 0.0, joint: 0, value: f64::NAN },
            Mistake::WrongConstantJoint { joints: vec![(2, (0.3, 0.0), 0.0)] },
            Mistake::MirroredReach { samples: s(), gain: None },
            Mistake::ConstantPan { value: 0.0, samples: s() },
            Mistake::WrongGain { implied: 1.0, samples: s() },
            Mistake::SwappedArguments { samples: s() },
            Mistake::WrongPan { samples: s() },
        ];
        let heads: std::collections::BTreeSet<String> = all.iter().map(|m| m.headline()).collect();
        assert_eq!(heads.len(), all.len());
        assert!(all.iter().all(|m| !m.explain().is_empty()));
    }
}
