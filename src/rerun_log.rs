//! A run as a Rerun recording (`.rrd`): the training loss per step and every evaluated
//! rollout of the clone and the obs_swap clone, to scrub through in the Rerun viewer.
//!
//! Entities (what `rerun rrd print` lists):
//! - `policy/loss/train`: one scalar per training step on the `step` timeline (the chapter's
//!   own script logs this same path, so both recordings plot alike);
//! - `eval/{clone,obs_swap}/episode_{e}/tip`: the tip path as one line strip, `.../box`: the
//!   box as a point, `.../outcome`: success and final distance as text (all static);
//! - `eval/{clone,obs_swap}/episode_{e}/tip_now`: the tip on the `frame` timeline (0..=steps);
//! - `eval/{clone,obs_swap}/success` and `.../final_distance`: one scalar per episode on the
//!   `episode` timeline, to plot the whole evaluation at a glance.

use std::fs;
use std::path::Path;

use anyhow::{Result, anyhow, bail};
use rerun::components::TextLogLevel;
use rerun::{LineStrips3D, Points3D, RecordingStream, RecordingStreamBuilder, Scalars, TextLog};

use crate::eval::Evaluation;

/// The application id the viewer groups recordings by.
pub const APP_ID: &str = "course_check_run";

const GREEN: u32 = 0x2ca02cff;
const RED: u32 = 0xd62728ff;
const BOX: u32 = 0xff7f0eff;

/// Whether the file at `path` is a recording course-check wrote (its application id is in the
/// store info at the file's start, uncompressed), so `--rerun` may replace it; a recording of
/// someone else's application is theirs.
pub fn is_ours(path: &Path) -> bool {
    crate::files::starts_with(path, b"RRF2") && crate::files::head_holds(path, 64 * 1024, APP_ID.as_bytes())
}

/// Writes `path` whole or not at all: Rerun's file sink streams into a temp file in the same
/// folder, which is renamed over `path` only once the recording is flushed and closed.
pub fn write_run(
    path: &Path,
    step_loss: &[f64],
    clone: &Evaluation,
    obs_swap: &Evaluation,
    tol: f64,
) -> Result<()> {
    crate::files::write_with(path, |tmp| {
        // Enabled explicitly: a `RERUN=off` in the environment must not turn an asked-for file
        // into a silently empty one.
        let rec = RecordingStreamBuilder::new(APP_ID).enabled(true).save(tmp)?;
        log_loss(&rec, step_loss)?;
        log_eval(&rec, "clone", clone, tol)?;
        log_eval(&rec, "obs_swap", obs_swap, tol)?;
        // The flush reports a failed write; dropping the stream joins the writer thread,
        // which appends the footer and closes the file.
        rec.flush_blocking().map_err(|e| anyhow!("{e}"))?;
        drop(rec);
        if fs::metadata(tmp).map(|m| m.len()).unwrap_or(0) == 0 {
            bail!("the recording came out empty");
        }
        Ok(())
    })
    .map_err(|e| anyhow!("cannot write the Rerun recording {}: {:#}", path.display(), e.root_cause()))
}

/// One scalar per optimiser step, at `step` = its index.
fn log_loss(rec: &RecordingStream, step_loss: &[f64]) -> Result<()> {
    rec.reset_time();
    for (step, loss) in step_loss.iter().enumerate() {
        rec.set_time_sequence("step", step as i64);
        rec.log("policy/loss/train", &Scalars::single(*loss))?;
    }
    Ok(())
}

fn log_eval(rec: &RecordingStream, name: &str, eval: &Evaluation, tol: f64) -> Result<()> {
    for (e, ep) in eval.episodes.iter().enumerate() {
        let base = format!("eval/{name}/episode_{e}");
        let tip: Vec<[f32; 3]> = ep.tip.iter().map(|p| p.map(|x| x as f32)).collect();
        let verdict = if ep.success { "success" } else { "failure" };
        let colour = if ep.success { GREEN } else { RED };
        rec.reset_time();
        rec.log_static(
            format!("{base}/tip"),
            &LineStrips3D::new([tip.clone()])
                .with_colors([colour])
                .with_labels([format!("{name} {e}: {verdict}")]),
        )?;
        rec.log_static(
            format!("{base}/box"),
            &Points3D::new([ep.box_pos.map(|x| x as f32)]).with_colors([BOX]).with_radii([0.01]),
        )?;
        rec.log_static(
            format!("{base}/outcome"),
            &TextLog::new(format!(
                "{verdict}: final distance {:.4} m (tol {tol} m), env seed {}",
                ep.final_distance, ep.env_seed
            ))
            .with_level(if ep.success { TextLogLevel::INFO } else { TextLogLevel::WARN }),
        )?;
        // The tip moving along its path, one point per env step.
        for (frame, p) in tip.iter().enumerate() {
            rec.set_time_sequence("frame", frame as i64);
            rec.log(
                format!("{base}/tip_now"),
                &Points3D::new([*p]).with_colors([colour]).with_radii([0.008]),
            )?;
        }
        rec.reset_time();
        rec.set_time_sequence("episode", e as i64);
        rec.log(format!("eval/{name}/success"), &Scalars::single(if ep.success { 1.0 } else { 0.0 }))?;
        rec.log(format!("eval/{name}/final_distance"), &Scalars::single(ep.final_distance))?;
    }
    rec.reset_time();
    Ok(())
}
