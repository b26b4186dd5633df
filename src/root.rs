//! Finding the course a command works on, the way cargo finds `Cargo.toml`: from the working
//! directory upwards, never from where the binary was built (a binary built in one checkout
//! and run in another must check the other).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

/// The file a course has at its root.
pub const MARKER: &str = "course.toml";

/// The course root: `explicit` (`--root` / `COURSE_CHECK_ROOT`) if given, which must hold
/// [`MARKER`]; otherwise the nearest folder at or above the working directory that holds it.
pub fn find(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(dir) = explicit {
        if !dir.is_dir() {
            let what = if dir.exists() { "not a folder" } else { "no such folder" };
            bail!("{}: {what} (from --root or COURSE_CHECK_ROOT)", dir.display());
        }
        if dir.join(MARKER).is_file() {
            return std::path::absolute(dir).with_context(|| format!("cannot resolve {}", dir.display()));
        }
        bail!(
            "{} has no {MARKER}, so it is not a course root (from --root or COURSE_CHECK_ROOT)",
            dir.display()
        );
    }
    let cwd = std::env::current_dir().context("cannot read the working directory")?;
    find_from(&cwd)
}

/// The nearest folder at or above `start` that holds [`MARKER`].
pub fn find_from(start: &Path) -> Result<PathBuf> {
    match start.ancestors().find(|d| d.join(MARKER).is_file()) {
        Some(dir) => Ok(dir.to_path_buf()),
        None => bail!(
            "no {MARKER} in {} or any folder above it: run course-check inside a course checkout, or pass --root DIR",
            start.display()
        ),
    }
}

/// The folders a course keeps under version control: an output there would be mixed into its
/// sources (and `regions` scans some of them).
pub const SOURCE_FOLDERS: [&str; 5] = ["src", "chapters", "checks", "golden", "tests"];

/// Refuses an output folder inside one of the [`SOURCE_FOLDERS`] of the course worked on
/// (`root`, if any) or of the course that holds the folder itself: run from outside, an
/// `--out` into another checkout's `src/` would make that checkout refuse its own check.
pub fn refuse_output_in_sources(root: Option<&Path>, out: &Path, flag: &str) -> Result<()> {
    let out = crate::files::resolved(out);
    let holder = find_from(&out).ok();
    for root in root.map(crate::files::resolved).into_iter().chain(holder) {
        for folder in SOURCE_FOLDERS {
            if out.starts_with(root.join(folder)) {
                anyhow::bail!(
                    "{flag} {} is inside the {folder}/ folder of the course at {}, which holds its sources; \
                     drop {flag} (its default is the course's own place for it) or point it outside the course",
                    out.display(),
                    root.display()
                );
            }
        }
    }
    Ok(())
}

/// A path as messages show it: relative to the course root when inside it.
pub fn show(root: &Path, path: &Path) -> String {
    path.strip_prefix(root).unwrap_or(path).display().to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_nearest_marker_above_wins_and_its_absence_is_one_clear_line() {
        let dir = tempfile::tempdir().unwrap();
        let course = dir.path().join("course");
        let deep = course.join("chapters/a/b");
        std::fs::create_dir_all(&deep).unwrap();
        std::fs::write(course.join(MARKER), "").unwrap();
        assert_eq!(find_from(&deep).unwrap(), course);
        assert_eq!(find(Some(&course)).unwrap(), course);

        let outside = dir.path().join("elsewhere");
        std::fs::create_dir(&outside).unwrap();
        let err = find_from(&outside).unwrap_err().to_string();
        assert!(err.starts_with("no course.toml in ") && err.contains("--root DIR"), "{err}");
        assert!(!err.contains('\n'));
        let err = find(Some(&outside)).unwrap_err().to_string();
        assert!(err.contains("elsewhere has no course.toml"), "{err}");
    }

    #[test]
    fn this_repository_is_a_course() {
        assert!(Path::new(env!("CARGO_MANIFEST_DIR")).join(MARKER).is_file());
    }
}
