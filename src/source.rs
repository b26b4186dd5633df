//! The sources this binary was built from: build.rs hashes every file under src/. A check, a
//! merge or a page judges the checkout it runs in (the page shows that checkout's code), so
//! each refuses a checkout whose src/ is not the code that actually runs.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};

include!(concat!(env!("OUT_DIR"), "/source_files.rs"));

/// One fingerprint for the whole of src/: what shard.json and report.json record.
pub fn sha256() -> String {
    let mut listing = String::new();
    for (path, sha) in FILES {
        listing.push_str(&format!("{path} {sha}\n"));
    }
    crate::files::sha256_hex(listing.as_bytes())
}

/// Fails, naming the first file that differs, unless `root/src` holds exactly the files this
/// binary was built from.
pub fn check_checkout(root: &Path) -> Result<()> {
    let theirs = checkout_files(root)?;
    let ours: Vec<(String, String)> = FILES.iter().map(|(p, s)| (p.to_string(), s.to_string())).collect();
    let mismatch = |what: String| -> Result<()> {
        bail!(
            "this course-check was built from other sources than {}: {what}; rebuild it in this \
             checkout (`make build`) so the code the page shows is the code that runs",
            root.join("src").display()
        )
    };
    let (mut a, mut b) = (ours.iter().peekable(), theirs.iter().peekable());
    loop {
        match (a.peek(), b.peek()) {
            (None, None) => return Ok(()),
            (Some((p, _)), None) => return mismatch(format!("{p} is missing here")),
            (None, Some((p, _))) => return mismatch(format!("{p} is new here")),
            (Some((p, s)), Some((q, t))) => {
                if p < q {
                    return mismatch(format!("{p} is missing here"));
                } else if q < p {
                    return mismatch(format!("{q} is new here"));
                } else if s != t {
                    return mismatch(format!("{p} differs"));
                }
                a.next();
                b.next();
            }
        }
    }
}

/// (path, sha256) of the files under `root/src`, sorted, by build.rs's rule.
fn checkout_files(root: &Path) -> Result<Vec<(String, String)>> {
    fn walk(root: &Path, dir: &Path, out: &mut Vec<(String, String)>) -> Result<()> {
        let entries =
            std::fs::read_dir(dir).map_err(|e| anyhow::anyhow!("cannot list {}: {e}", dir.display()))?;
        for entry in entries {
            let entry = entry?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') || name.ends_with('~') {
                continue;
            }
            let path = entry.path();
            if path.is_dir() {
                walk(root, &path, out)?;
            } else {
                let bytes = std::fs::read(&path)
                    .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
                let rel: PathBuf = path.strip_prefix(root).unwrap_or(&path).to_path_buf();
                out.push((rel.to_string_lossy().replace('\\', "/"), crate::files::sha256_hex(&bytes)));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    let src = root.join("src");
    if !src.is_dir() {
        bail!("{} has no src/ folder: the code its chapters show is not here", root.display());
    }
    walk(root, &src, &mut out)?;
    out.sort();
    Ok(out)
}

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
