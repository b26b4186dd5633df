// Which files under src/ are the sources: shared word for word by build.rs (`include!`) and
// src/source.rs, so the build's fingerprint and a checkout's are taken by one rule.

/// Whether a file or folder name is an editor's (a swap file, a backup, `.#lock`): never a
/// source, so neither fingerprinted nor scanned for regions.
pub fn is_editors_file(name: &str) -> bool {
    name.starts_with('.') || name.ends_with('~')
}

/// Every file under `dir`, recursively, as (path with '/' separators, absolute or as given)
/// sorted by the former, leaving out editors' files ([`is_editors_file`]).
fn source_files(dir: &std::path::Path) -> std::io::Result<Vec<(String, std::path::PathBuf)>> {
    fn walk(dir: &std::path::Path, out: &mut Vec<(String, std::path::PathBuf)>) -> std::io::Result<()> {
        for entry in std::fs::read_dir(dir)? {
            let entry = entry?;
            let name = entry.file_name().to_string_lossy().into_owned();
            if is_editors_file(&name) {
                continue;
            }
            let path = entry.path();
            if path.is_dir() {
                walk(&path, out)?;
            } else {
                out.push((path.to_string_lossy().replace('\\', "/"), path));
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    walk(dir, &mut out)?;
    out.sort();
    Ok(out)
}
