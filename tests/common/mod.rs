//! Fixtures shared by the test files that use them (`mod common;`): the binary, the shipped
//! recordings, the CMU clips of `../shared/data/mocap`, and a directory copy.
// Each test crate compiles this module and uses some of it.
#![allow(dead_code)]

pub mod registration;

use std::path::{Path, PathBuf};
use std::process::Output;

/// Runs the `deformstream` binary built for the tests.
pub fn deformstream(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the binary and asserts that it succeeded (the message carries both streams); its
/// output.
pub fn succeed(args: &[&str]) -> Output {
    let out = deformstream(args);
    assert!(
        out.status.success(),
        "deformstream {args:?} failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Renders `people` (`synth --person` specs) into `out` as `scripts/people-suite` frames
/// them (3.3 m away, the camera 1.2 m up looking at 1.0 m, a wall 1.8 m behind, JPEG colour),
/// with the `extra` synth arguments (frames, duration, dense truth).
pub fn synth_people(out: &Path, people: &[&str], extra: &[&str]) {
    let mut args = vec!["synth"];
    for p in people {
        args.extend(["--person", p]);
    }
    args.extend([
        "--distance",
        "3.3",
        "--height",
        "1.2",
        "--look-at-height",
        "1.0",
        "--wall",
        "1.8",
        "--rgb-format",
        "jpg",
        "-q",
        "--out",
        out.to_str().unwrap(),
    ]);
    args.extend(extra);
    succeed(&args);
}

/// A JSON file, parsed.
pub fn read_json(path: &Path) -> serde_json::Value {
    let text =
        std::fs::read_to_string(path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// A CMU clip of `../shared/data/mocap`, or `None` (with a message) when it is absent.
pub fn mocap_clip(name: &str) -> Option<PathBuf> {
    shared_data(&format!("mocap/{name}"))
}

/// `../shared/data/REL` (a file or folder), or `None` (with a message) when it is absent, as
/// in a fresh clone.
pub fn shared_data(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../shared/data")
        .join(rel);
    if p.exists() {
        Some(p)
    } else {
        println!("skipping: {} is absent", p.display());
        None
    }
}

/// A shipped recording under `recordings/`.
pub fn recording(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("recordings")
        .join(name)
}

/// Copies the directory `from` to `to`, recursively.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// A copy of the shipped `arms` recording in `dir` whose second depth image is corrupt (a
/// skip, not a loss), and that file's name.
pub fn arms_with_a_corrupt_frame(dir: &Path) -> (PathBuf, String) {
    let rec = dir.join("arms");
    copy_dir(&recording("arms"), &rec);
    let mut depth: Vec<_> = std::fs::read_dir(rec.join("depth"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    depth.sort();
    std::fs::write(&depth[1], b"not a png").unwrap();
    let bad = depth[1].file_name().unwrap().to_string_lossy().into_owned();
    (rec, bad)
}

/// The project's Python (`scripts/setup-viewer-check.sh` installs the independent clients
/// into it), or `None` with a message where it is absent and the check is not required.
pub fn project_python() -> Option<PathBuf> {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python");
    if python.is_file() {
        return Some(python);
    }
    assert!(
        std::env::var_os("DEFORMSTREAM_REQUIRE_VIEWER_CHECK").is_none(),
        "DEFORMSTREAM_REQUIRE_VIEWER_CHECK is set but {} is missing: run scripts/setup-viewer-check.sh",
        python.display()
    );
    eprintln!("skipping the Python client check: run scripts/setup-viewer-check.sh to enable it");
    None
}

/// Runs `scripts/NAME` with the project's Python; whether it succeeded, and its output.
pub fn run_check(python: &Path, name: &str, args: &[&str]) -> (bool, String) {
    let out = std::process::Command::new(python)
        .arg(
            Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("scripts")
                .join(name),
        )
        .args(args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// A bag of the first `frames` frames of `arms`, written by an independent writer
/// (`scripts/make_test_bag.py`: rosbags, or Foxglove's mcap-ros2-support); `None` without the
/// project's Python.
pub fn test_bag(
    out: &std::path::Path,
    frames: usize,
    extra: &[&str],
) -> Option<std::path::PathBuf> {
    let python = project_python()?;
    let arms = recording("arms");
    let n = frames.to_string();
    let mut args = vec![
        arms.to_str().unwrap(),
        out.to_str().unwrap(),
        "--frames",
        n.as_str(),
    ];
    args.extend_from_slice(extra);
    let (ok, report) = run_check(&python, "make_test_bag.py", &args);
    assert!(ok, "{report}");
    Some(out.to_path_buf())
}
