//! The one integration-test binary (as ripgrep has): every suite links libtorch and MuJoCo
//! once, instead of once per file. Each module is one area; `common` is what they share.

mod common;
mod pagekit;

mod browser;
mod ch58;
mod chapters;
mod cli;
mod dataset_cli;
mod exercises;
mod fetch;
mod interop;
mod onnx;
mod page;
mod regions;
#[cfg(feature = "rerun")]
mod rerun;
mod run_loop;
mod train;
mod trust;
