//! Bakes the run-time search paths of the two native libraries into every binary we link
//! (the CLI, tests, benches), so `target/release/course-check` runs with no environment set.
use std::env;
use std::path::{Path, PathBuf};

use sha2::{Digest, Sha256};

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_DYNAMIC_LINK_DIR");
    println!("cargo:rerun-if-env-changed=DEP_TCH_LIBTORCH_LIB");
    println!("cargo:rerun-if-changed=build.rs");

    match env::var("MUJOCO_DYNAMIC_LINK_DIR") {
        Ok(dir) => {
            let dir = PathBuf::from(dir);
            if !dir.join("libmujoco.so").exists() {
                println!(
                    "cargo:warning=MUJOCO_DYNAMIC_LINK_DIR={} has no libmujoco.so; run `make native` first",
                    dir.display()
                );
            }
            println!("cargo:rustc-link-arg=-Wl,-rpath,{}", dir.display());
        }
        Err(_) => println!("cargo:warning=MUJOCO_DYNAMIC_LINK_DIR is not set; run `make native`"),
    }
    // The libtorch version goes into metrics.json; torch-sys does not expose it.
    let version = env::var("LIBTORCH")
        .ok()
        .and_then(|dir| std::fs::read_to_string(PathBuf::from(dir).join("version.py")).ok())
        .and_then(|text| {
            text.lines().find_map(|l| {
                l.strip_prefix("__version__ = ").map(|v| v.trim_matches(['\'', '"']).to_string())
            })
        })
        .unwrap_or_else(|| "unknown".to_string());
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rustc-env=COURSE_CHECK_LIBTORCH_VERSION={version}");
    // MKL's vendor check answered by src/mkl.rs: its definition must be in the executable's
    // dynamic symbol table to come before libtorch_cpu.so's own. GNU ld puts it there anyway,
    // as libtorch_cpu.so defines the name too; the flag does not leave that to the linker.
    println!("cargo:rustc-link-arg=-Wl,--export-dynamic-symbol=mkl_serv_intel_cpu_true");
    fingerprint_sources();
    // torch-sys (a direct dependency so that this variable reaches us) reports where it linked.
    if let Ok(dir) = env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}

/// Every file under src/ with its sha256, into `$OUT_DIR/source_files.rs` for `src/source.rs`:
/// a check compares them with the checkout it runs in, whose code the page shows.
fn fingerprint_sources() {
    println!("cargo:rerun-if-changed=src");
    let files = source_files(Path::new("src")).unwrap_or_else(|e| panic!("cannot list src/: {e}"));
    let mut out =
        String::from("/// (path under the crate root, sha256) of every source file, sorted by path.\n");
    out.push_str("pub const FILES: &[(&str, &str)] = &[\n");
    for (name, path) in &files {
        let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
        let hex: String = Sha256::digest(&bytes).iter().map(|b| format!("{b:02x}")).collect();
        out.push_str(&format!("    ({name:?}, {hex:?}),\n"));
    }
    out.push_str("];\n");
    let dest = PathBuf::from(env::var("OUT_DIR").expect("cargo sets OUT_DIR")).join("source_files.rs");
    std::fs::write(&dest, out).unwrap_or_else(|e| panic!("cannot write {}: {e}", dest.display()));
}

include!("src/source_walk.rs");
