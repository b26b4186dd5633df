//! The chapter's loop in Python (tests/bench_loop.py: mujoco + lerobot + eager torch), which
//! `bench` times beside course-check's run, round by round.

use std::path::{Path, PathBuf};
use std::time::Instant;

/// The loop's script, from the course root.
const SCRIPT: &str = "tests/bench_loop.py";

/// The lerobot venv's python (`COURSE_CHECK_LEROBOT_PYTHON`, else the Makefile's place).
fn interop_python(root: &Path) -> Option<PathBuf> {
    let p = std::env::var_os("COURSE_CHECK_LEROBOT_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".native/lerobot-venv/bin/python"));
    p.is_file().then_some(p)
}

/// The python that can run the loop on `model_dir`, or why none can (no venv, or a venv
/// without mujoco: `make lerobot`).
pub fn ready(root: &Path, model_dir: &Path) -> Result<PathBuf, String> {
    let py = interop_python(root).ok_or("no interop venv (make lerobot)")?;
    let script = root.join(SCRIPT);
    if !script.is_file() {
        return Err(format!("no {} in this course (it comes with course-check's repository)", SCRIPT));
    }
    let has_mujoco = std::process::Command::new(&py)
        .args(["-c", "import mujoco"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_mujoco {
        return Err(format!("{} has no mujoco (make lerobot installs it)", py.display()));
    }
    if !model_dir.join(crate::fetch::SCENE).is_file() {
        return Err(format!("no {} in {}", crate::fetch::SCENE, model_dir.display()));
    }
    Ok(py)
}

/// One Python loop, timed: the JSON line it prints (seconds per stage, rates, versions) and
/// the process's wall time from outside.
pub struct Loop {
    pub json: serde_json::Value,
    pub wall: f64,
}

impl Loop {
    /// A stage's seconds as the script timed them (NaN if it did not say).
    pub fn seconds(&self, stage: &str) -> f64 {
        self.json["seconds"][stage].as_f64().unwrap_or(f64::NAN)
    }
}

/// Runs the loop once with `threads` torch threads, or says why it failed.
pub fn run_loop(root: &Path, py: &Path, model_dir: &Path, threads: usize) -> Result<Loop, String> {
    let started = Instant::now();
    let out = std::process::Command::new(py)
        .arg(root.join(SCRIPT))
        .arg(model_dir)
        .args(["--threads", &threads.to_string()])
        .output()
        .map_err(|e| format!("cannot start {}: {e}", py.display()))?;
    let wall = started.elapsed().as_secs_f64();
    let text = String::from_utf8_lossy(&out.stdout);
    let json = serde_json::from_str(text.lines().last().unwrap_or("")).map_err(|_| {
        let err = String::from_utf8_lossy(&out.stderr);
        format!("bench_loop.py failed: {}", err.lines().last().unwrap_or("no output"))
    })?;
    Ok(Loop { json, wall })
}
