//! The sources this binary was built from: build.rs hashes every file under src/. A check, a
//! merge or a page judges the checkout it runs in (the page shows that checkout's code), so
//! each refuses a checkout whose src/ is not the code that actually runs.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::LazyLock;

use anyhow::{Context, Result, bail};

include!(concat!(env!("OUT_DIR"), "/source_files.rs"));

/// One fingerprint for the whole of src/: what shard.json and report.json record.
pub fn sha256() -> String {
    static WHOLE: LazyLock<String> = LazyLock::new(|| {
        let listing: String = FILES.iter().map(|(path, sha)| format!("{path} {sha}\n")).collect();
        crate::files::sha256_hex(listing.as_bytes())
    });
    WHOLE.clone()
}

/// Fails, naming the first file that differs, unless `root/src` holds exactly the files this
/// binary was built from.
pub fn check_checkout(root: &Path) -> Result<()> {
    let src = root.join("src");
    if !src.is_dir() {
        bail!("{} has no src/ folder: the code its chapters show is not here", root.display());
    }
    let listed = source_files(&src).with_context(|| format!("cannot list {}", src.display()))?;
    let mut theirs = BTreeMap::new();
    for (_, path) in listed {
        let bytes = std::fs::read(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let rel = path.strip_prefix(root).unwrap_or(&path).to_string_lossy().replace('\\', "/");
        theirs.insert(rel, crate::files::sha256_hex(&bytes));
    }
    let ours: BTreeMap<&str, &str> = FILES.iter().copied().collect();
    let paths: BTreeSet<&str> = ours.keys().copied().chain(theirs.keys().map(String::as_str)).collect();
    let what = paths.into_iter().find_map(|p| match (ours.get(p), theirs.get(p)) {
        (Some(_), None) => Some(format!("{p} is missing here")),
        (None, Some(_)) => Some(format!("{p} is new here")),
        (Some(a), Some(b)) if a != b => Some(format!("{p} differs")),
        _ => None,
    });
    match what {
        None => Ok(()),
        Some(what) => bail!(
            "this course-check was built from other sources than {}: {what}; rebuild it in this \
             checkout (`make build`) so the code the page shows is the code that runs",
            src.display()
        ),
    }
}

include!("source_walk.rs");

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crate_matches_itself_and_an_edit_is_named() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        check_checkout(root).unwrap();
        assert_eq!(sha256().len(), 64);
        let dir = tempfile::tempdir().unwrap();
        let copy = dir.path();
        for (path, _) in FILES {
            let to = copy.join(path);
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(root.join(path), &to).unwrap();
        }
        std::fs::write(copy.join("src/.expert.rs.swp"), "an editor's file").unwrap();
        check_checkout(copy).unwrap();
        let expert = copy.join("src/expert.rs");
        let text = std::fs::read_to_string(&expert).unwrap();
        std::fs::write(&expert, text.replacen("PAN_GAIN", "PAN_GAIN ", 1)).unwrap();
        let err = check_checkout(copy).unwrap_err().to_string();
        assert!(err.contains("src/expert.rs differs") && err.contains("make build"), "{err}");
        std::fs::write(&expert, text).unwrap();
        std::fs::write(copy.join("src/extra.rs"), "").unwrap();
        let err = check_checkout(copy).unwrap_err().to_string();
        assert!(err.contains("src/extra.rs is new here"), "{err}");
        std::fs::remove_file(copy.join("src/extra.rs")).unwrap();
        std::fs::remove_file(copy.join("src/rng.rs")).unwrap();
        let err = check_checkout(copy).unwrap_err().to_string();
        assert!(err.contains("src/rng.rs is missing here"), "{err}");
    }
}
