//! `--watch`: check the learner's file, then again on every save, until it passes (as
//! `rustlings watch` does). The folder holding the file is watched rather than the file,
//! because editors often save by writing a new file and renaming it over the old one, which a
//! watch on the old file would lose. Saves come as bursts of events (truncate, write, close,
//! rename), so a check starts only once the folder has been quiet for [`QUIET`]. A file that
//! does not compile, or a check that fails with an error, never ends the watch.

use std::io::Write;
use std::path::Path;
use std::sync::mpsc::{Receiver, RecvTimeoutError, channel};
use std::time::Duration;

use anyhow::{Context as _, Result, bail};
use notify::event::{AccessKind, AccessMode, EventKind};
use notify::{Event, RecursiveMode, Watcher};

use super::Outcome;

/// How long the folder must be quiet after a save before the file is checked again.
pub const QUIET: Duration = Duration::from_millis(300);

/// Runs `check` now and after every save of `file` until it passes; `show` names the file.
pub fn watch(
    file: &Path,
    show: &str,
    out: &mut dyn Write,
    check: &mut dyn FnMut(&mut dyn Write) -> Result<Outcome>,
) -> Result<Outcome> {
    let dir = file.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let dir = dir.canonicalize().with_context(|| format!("cannot watch {}", dir.display()))?;
    let Some(name) = file.file_name().map(|n| n.to_os_string()) else {
        bail!("cannot watch {show}: not a file");
    };
    let (tx, events) = channel();
    // Set up before the first check, so a save during it is not missed.
    let mut watcher = notify::recommended_watcher(tx).context("cannot start watching files")?;
    watcher
        .watch(&dir, RecursiveMode::NonRecursive)
        .with_context(|| format!("cannot watch {}", dir.display()))?;
    let is_save =
        |e: &Event| saves(&e.kind) && e.paths.iter().any(|p| p.file_name() == Some(name.as_os_str()));
    loop {
        match check(out) {
            // A save during the check: what passed is not what the file holds now.
            Ok(Outcome::Pass) if saved_meanwhile(&events, &is_save) && settle(&events, file)? => {
                writeln!(out)?;
                writeln!(out, "--- {show} changed during that check; checking it again ---")?;
                continue;
            }
            Ok(Outcome::Pass) => {
                writeln!(out)?;
                writeln!(out, "It passes; the watch ends.")?;
                return Ok(Outcome::Pass);
            }
            Ok(Outcome::NotYet) => {}
            Err(e) => writeln!(out, "\nerror: {e:#}")?,
        }
        writeln!(out)?;
        writeln!(out, "Watching {show}: save it to check again (Ctrl-C to stop).")?;
        out.flush()?;
        wait_for_save(&events, &is_save, file)?;
        writeln!(out)?;
        writeln!(out, "--- {show} changed; checking it again ---")?;
    }
}

/// Whether a save of the file came in since the last wait (during a check), taking it.
fn saved_meanwhile(events: &Receiver<notify::Result<Event>>, is_save: &dyn Fn(&Event) -> bool) -> bool {
    let mut saved = false;
    while let Ok(e) = events.try_recv() {
        saved |= matches!(&e, Ok(e) if is_save(e));
    }
    saved
}

/// Waits until the folder is quiet; whether the file is there to check.
fn settle(events: &Receiver<notify::Result<Event>>, file: &Path) -> Result<bool> {
    loop {
        match events.recv_timeout(QUIET) {
            Ok(_) => continue,
            Err(RecvTimeoutError::Timeout) => return Ok(file.is_file()),
            Err(RecvTimeoutError::Disconnected) => bail!("the file watcher stopped"),
        }
    }
}

/// Whether an event of this kind can change the file's bytes.
fn saves(kind: &EventKind) -> bool {
    match kind {
        EventKind::Access(AccessKind::Close(AccessMode::Write)) => true,
        EventKind::Access(_) | EventKind::Remove(_) => false,
        _ => true,
    }
}

/// Blocks until a save of the file, then until the folder is quiet, with the file there.
fn wait_for_save(
    events: &Receiver<notify::Result<Event>>,
    is_save: &dyn Fn(&Event) -> bool,
    file: &Path,
) -> Result<()> {
    loop {
        let event = events.recv();
        // The folder itself removed (its workspace deleted): no save can come any more, and
        // a watch that waited on would sit silent for good.
        if let Some(dir) = file.parent().filter(|d| !d.as_os_str().is_empty())
            && !dir.is_dir()
        {
            bail!("{} was removed, so no save of the file can come; the watch ends", dir.display());
        }
        match event {
            Ok(Ok(e)) if is_save(&e) => {}
            Ok(_) => continue,
            Err(_) => bail!("the file watcher stopped"),
        }
        loop {
            match events.recv_timeout(QUIET) {
                Ok(_) => continue,
                Err(RecvTimeoutError::Timeout) => break,
                Err(RecvTimeoutError::Disconnected) => bail!("the file watcher stopped"),
            }
        }
        // An editor that deletes before it writes: wait for the new file.
        if file.is_file() {
            return Ok(());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use notify::event::{CreateKind, DataChange, ModifyKind, RemoveKind};

    /// A save during a check that passed ended the watch with "It passes" over a file
    /// that no check had seen.
    #[test]
    fn a_save_during_a_passing_check_is_checked_before_the_watch_ends() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("mine.rs");
        std::fs::write(&file, "one").unwrap();
        let mut calls = 0;
        let mut out = Vec::new();
        let outcome = watch(&file, "mine.rs", &mut out, &mut |_| {
            calls += 1;
            if calls == 1 {
                std::fs::write(&file, "two").unwrap();
                std::thread::sleep(Duration::from_millis(200));
            }
            Ok(Outcome::Pass)
        })
        .unwrap();
        let text = String::from_utf8(out).unwrap();
        assert_eq!((outcome, calls), (Outcome::Pass, 2), "{text}");
        assert!(text.contains("--- mine.rs changed during that check; checking it again ---"), "{text}");
        assert_eq!(text.matches("It passes; the watch ends.").count(), 1, "{text}");
    }

    /// The watched folder removed (the learner's workspace deleted) once left the watch
    /// waiting in silence for good.
    #[test]
    fn a_removed_folder_ends_the_watch_with_one_line() {
        let dir = tempfile::tempdir().unwrap();
        let sub = dir.path().join("ws");
        std::fs::create_dir(&sub).unwrap();
        let file = sub.join("mine.rs");
        std::fs::write(&file, "one").unwrap();
        let (done_tx, done) = channel();
        let watched = file.clone();
        std::thread::spawn(move || {
            let mut out = Vec::new();
            let got = watch(&watched, "mine.rs", &mut out, &mut |_| Ok(Outcome::NotYet));
            let _ = done_tx.send(got.map_err(|e| format!("{e:#}")));
        });
        std::thread::sleep(Duration::from_millis(300));
        std::fs::remove_dir_all(&sub).unwrap();
        let got = done.recv_timeout(Duration::from_secs(10)).expect("the watch still waits");
        let err = got.unwrap_err();
        assert!(err.contains("was removed, so no save of the file can come; the watch ends"), "{err}");
    }

    #[test]
    fn only_events_that_can_change_the_bytes_count_as_saves() {
        assert!(saves(&EventKind::Modify(ModifyKind::Data(DataChange::Content))));
        assert!(saves(&EventKind::Create(CreateKind::File)));
        assert!(saves(&EventKind::Access(AccessKind::Close(AccessMode::Write))));
        // The check itself reads the file (rustc opens it): that must not start another check.
        assert!(!saves(&EventKind::Access(AccessKind::Open(AccessMode::Any))));
        assert!(!saves(&EventKind::Access(AccessKind::Close(AccessMode::Read))));
        assert!(!saves(&EventKind::Remove(RemoveKind::File)));
    }
}
