//! The one home for shared file plumbing: sha256, files and folders that appear whole or not
//! at all, JSON outputs.
//!
//! A process can be killed at any instruction. Everything a later run or a reader trusts is
//! therefore built under a hidden sibling name and moved into place with one `rename` (files)
//! or one `renameat2(RENAME_EXCHANGE)` (folders), so the visible name always holds either the
//! previous complete output or the new complete one.

use std::fmt::Write as _;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::{Context, Result, bail};
use serde::Serialize;
use sha2::{Digest, Sha256};

/// The sha256 of `files` under `root`: one line `path sha256` per file (paths relative to
/// `root`, '/'-separated, sorted), hashed. Any byte or name of them, or a file added to or
/// removed from the list, changes it. Each file is hashed as a stream, so a large one costs no
/// memory.
pub fn files_sha256(root: &Path, files: &[PathBuf]) -> Result<String> {
    let mut lines = Vec::new();
    for path in files {
        let mut file = fs::File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut hasher = Sha256::new();
        std::io::copy(&mut file, &mut hasher).with_context(|| format!("cannot read {}", path.display()))?;
        let rel = path.strip_prefix(root).unwrap_or(path).to_string_lossy().replace('\\', "/");
        lines.push(format!("{rel} {}\n", hex(&hasher.finalize())));
    }
    lines.sort();
    Ok(sha256_hex(lines.concat().as_bytes()))
}

/// A text input read whole, as `fs::read_to_string` does, but only from a regular file: a FIFO
/// in a report's place blocked for good, and a link to /dev/zero read until memory ran out.
pub fn read_text(path: &Path) -> std::io::Result<String> {
    String::from_utf8(read_bytes(path)?).map_err(|_| {
        std::io::Error::new(std::io::ErrorKind::InvalidData, "stream did not contain valid UTF-8")
    })
}

/// A file's bytes, as `fs::read` gives them, from a regular file only (see [`read_text`]).
pub fn read_bytes(path: &Path) -> std::io::Result<Vec<u8>> {
    if !fs::metadata(path)?.is_file() {
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, "not a regular file"));
    }
    fs::read(path)
}

/// What is wrong with `path` as a file to read, when it is there but not one: a folder, a
/// FIFO or a device, or a link to nothing. None for a regular file or for nothing there.
pub fn not_a_file(path: &Path) -> Option<String> {
    if path.exists() && !path.is_file() {
        return Some("not a regular file".to_string());
    }
    if !path.exists() && path.symlink_metadata().is_ok() {
        let target = fs::read_link(path).map(|t| t.display().to_string()).unwrap_or_else(|_| "?".into());
        return Some(format!("a link to nothing (its target {target} is missing)"));
    }
    None
}

/// Whether `p` is `dir` or lies inside it, both resolved as [`resolved`] does.
pub fn lies_within(p: &Path, dir: &Path) -> bool {
    resolved(p).starts_with(resolved(dir))
}

/// Whether two paths name one existing file, however they are spelt.
pub fn same_file(a: &Path, b: &Path) -> bool {
    // The inode, not the resolved path: a hard link is the same file under another name.
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        matches!((fs::metadata(a), fs::metadata(b)), (Ok(a), Ok(b)) if (a.dev(), a.ino()) == (b.dev(), b.ino()))
    }
    #[cfg(not(unix))]
    {
        matches!((a.canonicalize(), b.canonicalize()), (Ok(a), Ok(b)) if a == b)
    }
}

/// Copies the folder `from` to `to`, which must not exist yet, file by file.
pub fn copy_dir(from: &Path, to: &Path) -> Result<()> {
    fs::create_dir(to).with_context(|| format!("cannot create {}", to.display()))?;
    for entry in fs::read_dir(from)? {
        let entry = entry?;
        let target = to.join(entry.file_name());
        if entry.file_type()?.is_dir() {
            copy_dir(&entry.path(), &target)?;
        } else {
            fs::copy(entry.path(), &target)
                .with_context(|| format!("cannot copy to {}", target.display()))?;
        }
    }
    Ok(())
}

/// Lowercase hex sha256.
pub fn sha256_hex(bytes: &[u8]) -> String {
    hex(&Sha256::digest(bytes))
}

fn hex(digest: &[u8]) -> String {
    let mut out = String::with_capacity(64);
    for b in digest {
        let _ = write!(out, "{b:02x}");
    }
    out
}

/// `.<name>.<tag>-<pid>-<n>`: hidden, unique per process and call, and parseable by
/// [`sweep_stale`] so a killed process's leftovers can be told from a live one's.
fn sibling(dest: &Path, tag: &str) -> Result<PathBuf> {
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let dir = parent_of(dest);
    let name = dest.file_name().with_context(|| {
        format!(
            "{} ends in no name to write under; give the path by its name (e.g. ../run, not . or ..)",
            dest.display()
        )
    })?;
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    Ok(dir.join(format!(".{}.{tag}-{}-{n}", name.to_string_lossy(), std::process::id())))
}

fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Temp file in the same folder, fsync, then rename: a killed process never leaves a file at
/// `dest` that a later run would trust.
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> Result<()> {
    let dir = parent_of(dest);
    fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    sweep_stale(dest);
    let tmp = sibling(dest, "part")?;
    let result = (|| -> std::io::Result<()> {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        fs::rename(&tmp, dest)
    })();
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(e).with_context(|| format!("cannot write {}", dest.display()));
    }
    Ok(())
}

/// For writers that insist on a path of their own (libtorch's safetensors, Rerun's file
/// sink): `write` fills a temp path beside `dest`, which is then synced and renamed over
/// `dest`. On any error the temp file is removed and `dest` is untouched.
pub fn write_with(dest: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let dir = parent_of(dest);
    fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
    // A write killed midway (a `--rerun` recording outside any run folder) left its temp file.
    sweep_stale(dest);
    let tmp = sibling(dest, "part")?;
    let result = write(&tmp).and_then(|()| {
        fs::File::open(&tmp)?.sync_all()?;
        fs::rename(&tmp, dest)?;
        Ok(())
    });
    if let Err(e) = result {
        let _ = fs::remove_file(&tmp);
        return Err(e.context(format!("cannot write {}", dest.display())));
    }
    Ok(())
}

/// Pretty JSON with a final newline, written atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}

/// A folder being written: everything goes into a hidden sibling, and [`StagedDir::commit`]
/// swaps it with `dest` in one step. Dropped without a commit, the sibling is removed and
/// `dest` is untouched.
pub struct StagedDir {
    tmp: PathBuf,
    dest: PathBuf,
    committed: bool,
}

/// Whether the file at `path` begins with `magic` (an unreadable one does not).
pub fn starts_with(path: &Path, magic: &[u8]) -> bool {
    use std::io::Read;
    let mut head = vec![0u8; magic.len()];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut head)).is_ok() && head == magic
}

/// Whether the first `max` bytes of the file at `path` hold `needle` (an unreadable file's
/// do not): how an output recognises a file it wrote by a marker near its start.
pub fn head_holds(path: &Path, max: u64, needle: &[u8]) -> bool {
    use std::io::Read;
    let mut head = Vec::new();
    let read = fs::File::open(path).and_then(|f| f.take(max).read_to_end(&mut head));
    read.is_ok() && head.windows(needle.len()).any(|w| w == needle)
}

/// `p` made absolute with its symlinks resolved, as far as it exists: a path not made yet is its
/// nearest existing folder's real path with the rest appended (for comparing outputs with inputs).
pub fn resolved(p: &Path) -> PathBuf {
    let mut rest = Vec::new();
    let mut at = p.to_path_buf();
    loop {
        if let Ok(real) = at.canonicalize() {
            return rest.iter().rev().fold(real, |acc: PathBuf, name| acc.join(name));
        }
        match (at.parent(), at.file_name()) {
            (Some(parent), Some(name)) => {
                rest.push(name.to_os_string());
                at = if parent.as_os_str().is_empty() { PathBuf::from(".") } else { parent.to_path_buf() };
            }
            _ => return p.to_path_buf(),
        }
    }
}

impl StagedDir {
    /// Starts a new output for `dest`. `dest` may be absent, an empty folder, or a folder
    /// `is_ours` recognises as an earlier output of the same kind; anything else is refused
    /// (naming it), so a typo in `--out` never replaces someone's folder. `kind` names the
    /// output in that message ("run folder", "report folder").
    pub fn new(dest: &Path, kind: &str, is_ours: impl Fn(&Path) -> bool) -> Result<StagedDir> {
        StagedDir::owning(dest, kind, is_ours, |_| true)
    }

    /// [`StagedDir::new`] for an output whose entries are its own by their path in it
    /// (`owns`, given `seed-0/metrics.json`, folders with a final `/`): an earlier output
    /// holding anything else (a note, a run someone put there, a file in one of its run
    /// folders) is refused, naming the entry, rather than deleted with the old output.
    pub fn owning(
        dest: &Path,
        kind: &str,
        is_ours: impl Fn(&Path) -> bool,
        owns: impl Fn(&str) -> bool,
    ) -> Result<StagedDir> {
        let parent = parent_of(dest);
        fs::create_dir_all(&parent).with_context(|| format!("cannot create {}", parent.display()))?;
        sweep_stale(dest);
        match fs::symlink_metadata(dest) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => bail!("cannot inspect {}: {e}", dest.display()),
            Ok(md) if md.file_type().is_symlink() => {
                bail!("{} is a symlink; refusing to replace it (give the real folder)", dest.display())
            }
            Ok(md) if !md.is_dir() => {
                bail!("{} exists and is not a folder; refusing to replace it", dest.display())
            }
            Ok(_) => {
                let names = entries(dest)?;
                if !names.is_empty() && !is_ours(dest) {
                    bail!(
                        "{} exists and is not a course-check {kind}; refusing to replace it (choose another --out)",
                        dest.display()
                    );
                }
                if let Some(foreign) = foreign_entry(dest, "", &owns)? {
                    bail!(
                        "{} holds {foreign}, which a course-check {kind} never writes; refusing to replace it \
                         (move {foreign} out, or choose another --out)",
                        dest.display()
                    );
                }
            }
        }
        let tmp = sibling(dest, "tmp")?;
        fs::create_dir(&tmp).with_context(|| format!("cannot create {}", tmp.display()))?;
        Ok(StagedDir { tmp, dest: dest.to_path_buf(), committed: false })
    }

    /// Where to write.
    pub fn path(&self) -> &Path {
        &self.tmp
    }

    /// Moves the finished folder into place and removes the previous one.
    pub fn commit(mut self) -> Result<()> {
        let moved = if self.dest.exists() {
            exchange(&self.tmp, &self.dest).or_else(|_| self.two_renames())
        } else {
            fs::rename(&self.tmp, &self.dest)
        };
        moved.with_context(|| format!("cannot move the new output into {}", self.dest.display()))?;
        self.committed = true;
        // After an exchange `tmp` holds the previous output; it is only clutter now.
        let _ = fs::remove_dir_all(&self.tmp);
        Ok(())
    }

    /// Where an atomic exchange is not supported: old aside, new in, old removed. A kill
    /// between the two renames leaves the old output under `.old-`, which the next
    /// [`sweep_stale`] puts back.
    fn two_renames(&self) -> std::io::Result<()> {
        let old = sibling(&self.dest, "old").map_err(std::io::Error::other)?;
        fs::rename(&self.dest, &old)?;
        if let Err(e) = fs::rename(&self.tmp, &self.dest) {
            let _ = fs::rename(&old, &self.dest);
            return Err(e);
        }
        fs::rename(&old, &self.tmp)
    }
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.tmp);
        }
    }
}

#[cfg(target_os = "linux")]
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt;
    let ca = std::ffi::CString::new(a.as_os_str().as_bytes())?;
    let cb = std::ffi::CString::new(b.as_os_str().as_bytes())?;
    // SAFETY: two valid NUL-terminated paths; renameat2 only reads them.
    let rc = unsafe {
        libc::renameat2(libc::AT_FDCWD, ca.as_ptr(), libc::AT_FDCWD, cb.as_ptr(), libc::RENAME_EXCHANGE)
    };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}

#[cfg(not(target_os = "linux"))]
fn exchange(_: &Path, _: &Path) -> std::io::Result<()> {
    Err(std::io::Error::from(std::io::ErrorKind::Unsupported))
}

/// Removes what killed processes left beside `dest` (`.name.tmp-PID-N`, `.name.part-PID-N`),
/// and puts back an `.old-` folder if `dest` itself went missing between two renames. Entries
/// of a process that is still running are left alone.
pub fn sweep_stale(dest: &Path) {
    let (Some(name), Ok(entries)) = (dest.file_name(), fs::read_dir(parent_of(dest))) else {
        return;
    };
    let prefix = format!(".{}.", name.to_string_lossy());
    for entry in entries.flatten() {
        let file = entry.file_name().to_string_lossy().into_owned();
        let Some(rest) = file.strip_prefix(&prefix) else { continue };
        let Some((tag, ids)) = rest.split_once('-') else { continue };
        let Some(pid) = ids.split('-').next().and_then(|p| p.parse::<u32>().ok()) else { continue };
        if !matches!(tag, "tmp" | "part" | "old") || alive(pid) {
            continue;
        }
        let path = entry.path();
        if tag == "old" && !dest.exists() && fs::rename(&path, dest).is_ok() {
            continue;
        }
        let _ = if path.is_dir() { fs::remove_dir_all(&path) } else { fs::remove_file(&path) };
    }
}

/// The names in `dir`, but for what a file browser leaves there.
fn entries(dir: &Path) -> Result<Vec<String>> {
    Ok(fs::read_dir(dir)
        .with_context(|| format!("cannot list {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.file_name().to_string_lossy().into_owned()))
        .filter(|n| !is_browser_litter(n))
        .collect())
}

/// The first entry under `root/rel` that `owns` does not claim, by its path from `root`;
/// folders it claims are looked into (before, only the top level was, and a note in a run
/// folder went with the old output).
fn foreign_entry(root: &Path, rel: &str, owns: &impl Fn(&str) -> bool) -> Result<Option<String>> {
    for name in entries(&root.join(rel))? {
        if is_staging(&name) {
            continue;
        }
        let path = format!("{rel}{name}");
        let is_dir = fs::symlink_metadata(root.join(&path)).is_ok_and(|m| m.is_dir());
        let shown = if is_dir { format!("{path}/") } else { path };
        if !owns(&shown) {
            return Ok(Some(shown.trim_end_matches('/').to_string()));
        }
        if is_dir && let Some(f) = foreign_entry(root, &shown, owns)? {
            return Ok(Some(f));
        }
    }
    Ok(None)
}

/// Whether `name` is a hidden sibling this module makes (`.<name>.<tmp|part|old>-PID-N`): a
/// leftover of a nested output, never a user's file. Any other name, hidden or not, is someone's.
fn is_staging(name: &str) -> bool {
    let Some(rest) = name.strip_prefix('.') else { return false };
    let Some((_, tagged)) = rest.rsplit_once('.') else { return false };
    let Some((tag, ids)) = tagged.split_once('-') else { return false };
    let mut ids = ids.split('-');
    matches!(tag, "tmp" | "part" | "old")
        && ids.next().is_some_and(|p| p.parse::<u32>().is_ok())
        && ids.next().is_some_and(|n| n.parse::<u64>().is_ok())
        && ids.next().is_none()
}

/// What a file browser leaves in every folder it shows (Finder's `.DS_Store`, Explorer's
/// `Thumbs.db` and `desktop.ini`): nobody's work, and on a Mac opening a run folder in Finder
/// would otherwise stop the next run from replacing it.
fn is_browser_litter(name: &str) -> bool {
    matches!(name, ".DS_Store" | "Thumbs.db" | "desktop.ini")
}

/// Whether process `pid` runs. Asked of the kernel (signal 0), not of /proc, which a Mac
/// lacks: there every live process's staging folder was swept as a dead one's.
fn alive(pid: u32) -> bool {
    if pid == std::process::id() {
        return true;
    }
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else { return false };
        // SAFETY: kill with signal 0 sends nothing; it only asks whether the process exists.
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
    #[cfg(not(unix))]
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ours(p: &Path) -> bool {
        p.join("done.txt").is_file()
    }

    #[test]
    fn a_staged_folder_replaces_ours_whole_and_refuses_anything_else() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out");
        let s = StagedDir::new(&dest, "run folder", ours).unwrap();
        fs::write(s.path().join("done.txt"), "1").unwrap();
        assert!(!dest.exists(), "nothing is visible before the commit");
        s.commit().unwrap();
        assert_eq!(fs::read_to_string(dest.join("done.txt")).unwrap(), "1");

        let s = StagedDir::new(&dest, "run folder", ours).unwrap();
        fs::write(s.path().join("done.txt"), "2").unwrap();
        assert_eq!(fs::read_to_string(dest.join("done.txt")).unwrap(), "1");
        s.commit().unwrap();
        assert_eq!(fs::read_to_string(dest.join("done.txt")).unwrap(), "2");
        let left: Vec<_> = fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(left.len(), 1, "no sibling is left behind");

        // Dropped without a commit: the old output stays, the sibling goes.
        let s = StagedDir::new(&dest, "run folder", ours).unwrap();
        fs::write(s.path().join("done.txt"), "3").unwrap();
        drop(s);
        assert_eq!(fs::read_to_string(dest.join("done.txt")).unwrap(), "2");
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);

        let foreign = dir.path().join("photos");
        fs::create_dir(&foreign).unwrap();
        fs::write(foreign.join("cat.jpg"), "meow").unwrap();
        let err = StagedDir::new(&foreign, "run folder", ours).err().unwrap().to_string();
        assert!(err.contains("photos exists and is not a course-check run folder"), "{err}");
        assert_eq!(fs::read_to_string(foreign.join("cat.jpg")).unwrap(), "meow");

        // Ours, but holding an entry the output never writes: refused, naming it.
        fs::write(dest.join("NOTES.txt"), "mine").unwrap();
        let owns = |n: &str| n == "done.txt";
        // (only files here: a folder would be claimed as "name/")
        let err = StagedDir::owning(&dest, "run folder", ours, owns).err().unwrap().to_string();
        assert!(err.contains("holds NOTES.txt, which a course-check run folder never writes"), "{err}");
        assert_eq!(fs::read_to_string(dest.join("NOTES.txt")).unwrap(), "mine");
        fs::remove_file(dest.join("NOTES.txt")).unwrap();
        StagedDir::owning(&dest, "run folder", ours, owns).unwrap();

        // Inside a folder the output owns, too (before, only the top level was looked at).
        fs::create_dir_all(dest.join("run/dataset")).unwrap();
        fs::write(dest.join("run/dataset/notes.txt"), "mine").unwrap();
        let nested = |n: &str| matches!(n, "done.txt" | "run/" | "run/dataset/");
        let err = StagedDir::owning(&dest, "run folder", ours, nested).err().unwrap().to_string();
        assert!(
            err.contains("holds run/dataset/notes.txt, which a course-check run folder never writes"),
            "{err}"
        );
        fs::remove_file(dest.join("run/dataset/notes.txt")).unwrap();
        StagedDir::owning(&dest, "run folder", ours, nested).unwrap();
        fs::remove_dir_all(dest.join("run")).unwrap();

        // A hidden note (or a `.git`) is someone's too; before, it went with the old output.
        // Only this module's own staging leftovers are passed over.
        fs::write(dest.join(".notes.md"), "mine").unwrap();
        let err = StagedDir::owning(&dest, "run folder", ours, owns).err().unwrap().to_string();
        assert!(err.contains("holds .notes.md, which a course-check run folder never writes"), "{err}");
        assert_eq!(fs::read_to_string(dest.join(".notes.md")).unwrap(), "mine");
        fs::remove_file(dest.join(".notes.md")).unwrap();
        fs::create_dir(dest.join(".seed-0.tmp-4194304-7")).unwrap();
        StagedDir::owning(&dest, "run folder", ours, owns).unwrap();
        // What Finder or Explorer leaves in a folder it showed goes with the old output.
        for litter in [".DS_Store", "Thumbs.db", "desktop.ini"] {
            fs::write(dest.join(litter), "").unwrap();
        }
        let s = StagedDir::owning(&dest, "run folder", ours, owns).unwrap();
        fs::write(s.path().join("done.txt"), "4").unwrap();
        s.commit().unwrap();
        assert!(!dest.join(".DS_Store").exists() && dest.join("done.txt").is_file());
        // A folder holding nothing but what Finder left is an empty folder, not someone's.
        let shown = dir.path().join("shown");
        fs::create_dir(&shown).unwrap();
        fs::write(shown.join(".DS_Store"), "").unwrap();
        StagedDir::owning(&shown, "run folder", ours, owns).unwrap();
    }

    #[test]
    fn leftovers_of_dead_processes_are_swept_and_a_lost_output_is_put_back() {
        let dir = tempfile::tempdir().unwrap();
        let dest = dir.path().join("out");
        // pid 4194304 is above Linux's pid_max: no process can have it.
        let dead_tmp = dir.path().join(".out.tmp-4194304-0");
        let dead_old = dir.path().join(".out.old-4194304-1");
        let live_tmp = dir.path().join(format!(".out.tmp-{}-9", std::process::id()));
        for d in [&dead_tmp, &dead_old, &live_tmp] {
            fs::create_dir(d).unwrap();
        }
        fs::write(dead_old.join("done.txt"), "old").unwrap();
        sweep_stale(&dest);
        assert_eq!(fs::read_to_string(dest.join("done.txt")).unwrap(), "old", "the old output is back");
        assert!(!dead_tmp.exists());
        assert!(live_tmp.exists(), "a running process's folder is left alone");
    }

    #[test]
    fn write_atomic_replaces_whole_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a/b.json");
        write_json(&path, &serde_json::json!({"x": 1})).unwrap();
        write_json(&path, &serde_json::json!({"x": 2})).unwrap();
        assert_eq!(fs::read_to_string(&path).unwrap(), "{\n  \"x\": 2\n}\n");
        assert_eq!(fs::read_dir(dir.path().join("a")).unwrap().count(), 1);
        // What a killed writer left beside the file goes with the next write (before, it stayed
        // for good beside a `--rerun` recording).
        let dead = dir.path().join("a/.b.json.part-4194304-0");
        fs::write(&dead, "half").unwrap();
        write_json(&path, &serde_json::json!({"x": 3})).unwrap();
        assert!(!dead.exists());
        fs::write(&dead, "half").unwrap();
        write_with(&path, |tmp| Ok(fs::write(tmp, "{}")?)).unwrap();
        assert!(!dead.exists());
        assert_eq!(fs::read_dir(dir.path().join("a")).unwrap().count(), 1);
        assert_eq!(sha256_hex(b"abc"), "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad");
    }
}
