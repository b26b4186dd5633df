//! The learner's working copies. The chapter's `exercises/<file>` is the one stub; the learner
//! edits a copy of it in the git-ignored `out/exercises/<chapter id>/<file>`, made the first
//! time the exercise runs, so a checkout's files never change under a learner's hands and a
//! `git pull` never meets their work. `--reset` writes the stub over a copy after keeping it
//! in `backup/`.

use std::io::Write;
use std::path::Path;

use anyhow::{Context as _, Result, bail};

use super::{Context, Outcome};
use crate::files::write_atomic;

fn stub_text(ctx: &Context, stub: &Path) -> Result<String> {
    std::fs::read_to_string(stub)
        .with_context(|| format!("cannot read the exercise's stub {}", ctx.show(stub)))
}

/// Makes the learner's copy from the stub if there is none yet, and says so.
pub fn ensure(ctx: &Context, stub: &Path, learner: &Path, out: &mut dyn Write) -> Result<()> {
    if learner.exists() {
        return Ok(());
    }
    let text = stub_text(ctx, stub)?;
    write_atomic(learner, text.as_bytes())?;
    writeln!(
        out,
        "Created your copy of the exercise at {} (from {}); edit that file.",
        ctx.show(learner),
        ctx.show(stub)
    )?;
    writeln!(out)?;
    Ok(())
}

/// Whether `--reset --file` may write the stub over `file`: only over an existing Rust file in
/// the learner's workspace, never over a toolkit source or a path that was mistyped.
pub fn resettable(ctx: &Context, stub: &Path, file: &Path) -> Result<()> {
    if !file.is_file() {
        bail!("--file {}: no such file", file.display());
    }
    let inside = match (file.canonicalize(), ctx.workspace.canonicalize()) {
        (Ok(f), Ok(w)) => f.starts_with(w),
        _ => false,
    };
    if !inside || file.extension().is_none_or(|e| e != "rs") {
        bail!(
            "--reset --file {}: --reset only writes the stub over a .rs file of yours in {}/; to start another file from the stub, copy {} yourself",
            file.display(),
            ctx.show(&ctx.workspace),
            ctx.show(stub)
        );
    }
    Ok(())
}

/// Keeps a backup of `file` (unless it is the untouched stub), then writes the stub there.
pub fn reset(ctx: &Context, stub: &Path, file: &Path, command: &str, out: &mut dyn Write) -> Result<Outcome> {
    let text = stub_text(ctx, stub)?;
    // Regular files only: reading a FIFO in the learner's place hung the reset for good.
    match crate::files::read_bytes(file) {
        Ok(current) if current == text.as_bytes() => {
            writeln!(
                out,
                "{} is already the untouched stub; nothing to back up or restore.",
                ctx.show(file)
            )?;
            return Ok(Outcome::Pass);
        }
        Ok(_) => {
            let backup_dir = ctx.workspace.join("backup");
            std::fs::create_dir_all(&backup_dir)
                .with_context(|| format!("cannot create {}", ctx.show(&backup_dir)))?;
            let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let stamp = super::unix_time();
            let mut backup = backup_dir.join(format!("{name}.{stamp}"));
            let mut k = 1;
            while backup.exists() {
                backup = backup_dir.join(format!("{name}.{stamp}-{k}"));
                k += 1;
            }
            std::fs::copy(file, &backup).with_context(|| format!("cannot back up {}", ctx.show(file)))?;
            writeln!(out, "Kept your file as {}", ctx.show(&backup))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", ctx.show(file))),
    }
    write_atomic(file, text.as_bytes())?;
    writeln!(
        out,
        "Restored the stub ({}) at {}. Run `{command}` when you have filled it in.",
        ctx.show(stub),
        ctx.show(file)
    )?;
    Ok(Outcome::Pass)
}
