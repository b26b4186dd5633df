//! course-check: proves a robotics course chapter is true. See ARCHITECTURE.md for the map.
//!
//! Data flows one way: fetch -> sim (env) -> record -> dataset on disk -> train -> eval
//! (deploy) -> report, with `pipeline` running that loop once.

pub mod bench;
pub mod chapter;
pub mod claims;
pub mod config;
pub mod dataset;
pub mod eval;
pub mod exercises;
pub mod expert;
pub mod fetch;
pub mod page;
pub mod pipeline;
pub mod policy;
pub mod record;
pub mod regions;
pub mod report;
pub mod rerun_log;
pub mod rng;
pub mod sim;
pub mod train;
pub mod verify;
pub mod wallclock;

use std::path::PathBuf;

/// The project checkout: where `chapters/`, `checks/` and the default cache live.
/// `COURSE_CHECK_ROOT` overrides the folder the binary was built from.
pub fn project_root() -> PathBuf {
    std::env::var_os("COURSE_CHECK_ROOT")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")))
}
