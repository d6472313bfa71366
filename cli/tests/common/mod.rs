//! Helpers of the binary's end-to-end tests.
#![allow(clippy::expect_used, clippy::unwrap_used, dead_code)]

use std::path::Path;
use std::process::{Command, Output};

/// Runs the binary with arguments.
pub fn heapscan(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_heapscan")).args(args).output().expect("run heapscan")
}

/// One 160x120 rgbd fixture scene with four items in `dir`.
pub fn small_rgbd(dir: &Path) {
    let out = dir.to_str().expect("utf-8");
    let args = [
        "fixtures",
        "rgbd",
        "--out",
        out,
        "--width",
        "160",
        "--height",
        "120",
        "--items-min",
        "4",
        "--items-max",
        "4",
    ];
    assert!(heapscan(&args).status.success());
}
