//! Bakes the run-time search paths of the two native libraries into every binary we link
//! (the CLI, tests, benches), so `target/release/course-check` runs with no environment set.
use std::env;
use std::path::PathBuf;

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
    // torch-sys (a direct dependency so that this variable reaches us) reports where it linked.
    if let Ok(dir) = env::var("DEP_TCH_LIBTORCH_LIB") {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{dir}");
    }
}
