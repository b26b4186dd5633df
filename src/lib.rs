//! course-check: proves a robotics course chapter is true. See ARCHITECTURE.md for the map.
//!
//! Data flows one way: fetch -> sim (env) -> record -> dataset on disk -> train -> eval
//! (deploy) -> report, with `pipeline` running that loop once.

pub mod bench;
pub mod budget;
pub mod chapter;
pub mod claims;
pub mod compiled;
pub mod config;
pub mod dataset;
pub mod drift;
pub mod eval;
pub mod exercises;
pub mod expert;
pub mod fetch;
pub mod files;
pub mod interval;
pub mod memo;
pub mod mkl;
pub mod mlp;
#[cfg(feature = "onnx")]
pub mod onnx;
pub mod page;
pub mod pipeline;
pub mod policy;
pub mod progress;
pub mod record;
pub mod regions;
pub mod report;
#[cfg(feature = "rerun")]
pub mod rerun_log;
pub mod rng;
pub mod root;
pub mod sim;
pub mod source;
pub mod train;
pub mod verify;
pub mod wallclock;
