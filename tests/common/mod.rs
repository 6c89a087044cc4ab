//! Fixtures shared by the test files that use them (`mod common;`): the binary and the CMU
//! clips of `../shared/data/mocap`.
// Each test crate compiles this module and uses some of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Output;

/// Runs the `deformstream` binary built for the tests.
pub fn deformstream(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args(args)
        .output()
        .unwrap()
}

/// A CMU clip of `../shared/data/mocap`, or `None` (with a message) when it is absent.
pub fn mocap_clip(name: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data/mocap")
        .join(name);
    if p.is_file() {
        Some(p)
    } else {
        println!("skipping: {} is absent", p.display());
        None
    }
}
