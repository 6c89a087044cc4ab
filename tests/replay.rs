//! End-to-end replays of the `deformstream` binary: a TUM-layout recording assembled from the
//! real Kinect frames in `../shared/data/kinect/skeltrack` goes through the whole pipeline into
//! an `.rrd` file, which the real rerun client reads back and the real viewer renders
//! (scripts/check_rrd.py; needs `scripts/setup-viewer-check.sh`, which `.ci/run` runs).
//! Bad recordings give their error or a counted skip, never a crash.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect/skeltrack");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!(
            "skipping: {} is absent (a fresh clone has no shared/)",
            p.display()
        );
        None
    }
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_deformstream"))
}

fn run(args: &[&str]) -> Output {
    let out = bin().args(args).output().expect("running deformstream");
    eprintln!(
        "deformstream {}\n--- stderr ---\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Writes a depth-only TUM recording of the skeltrack frames (millimetres, so a camera.toml
/// says 1000 per metre), 30 Hz timestamps.
fn skeltrack_as_tum(dir: &Path, skeltrack: &Path) -> usize {
    let mut frames: Vec<PathBuf> = std::fs::read_dir(skeltrack)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "png"))
        .collect();
    frames.sort();
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut list = String::from("# depth maps\n# file: skeltrack frames\n# timestamp filename\n");
    for (i, f) in frames.iter().enumerate() {
        let name = format!("depth/{:04}.png", i);
        std::fs::copy(f, dir.join(&name)).unwrap();
        list.push_str(&format!("{:.6} {}\n", 1000.0 + i as f64 / 30.0, name));
    }
    std::fs::write(dir.join("depth.txt"), list).unwrap();
    std::fs::write(
        dir.join("camera.toml"),
        "name = \"skeltrack (kinect-v1 defaults, assumed)\"\nwidth = 640\nheight = 480\n\
         fx = 525.0\nfy = 525.0\ncx = 319.5\ncy = 239.5\ndepth_scale_per_metre = 1000.0\n",
    )
    .unwrap();
    frames.len()
}

#[test]
fn replay_into_rrd_read_back_and_rendered_by_the_real_viewer() {
    let Some(skel) = shared() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("skeltrack-tum");
    let n = skeltrack_as_tum(&rec, &skel);
    let rrd = tmp.path().join("replay.rrd");
    let json = tmp.path().join("summary.json");
    let out = run(&[
        "run",
        rec.to_str().unwrap(),
        "--viewer",
        "save",
        rrd.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success(), "replay failed");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(summary["frames_processed"], n as u64);
    assert_eq!(summary["frames_skipped"], 0);
    assert_eq!(
        summary["empty_scans"], 0,
        "every skeltrack frame shows a person"
    );
    assert!(summary["mean_scan_points"].as_f64().unwrap() > 500.0);
    let size = std::fs::metadata(&rrd).unwrap().len();
    assert!(
        size > 100_000,
        "an .rrd with {n} depth images is larger than {size} bytes"
    );

    let Some(python) = common::project_python() else {
        return;
    };
    let shot = tmp.path().join("shot.png");
    let check = Command::new(&python)
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/check_rrd.py"))
        .arg(&rrd)
        .args(["--frames", &n.to_string(), "--screenshot"])
        .arg(&shot)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&check.stdout);
    eprintln!("{report}{}", String::from_utf8_lossy(&check.stderr));
    assert!(check.status.success(), "real-client check failed: {report}");
    assert!(
        report.contains("layout ok")
            && report.contains("eye ok")
            && report.contains("screenshot ok")
    );
    if let Some(dir) = std::env::var_os("DEFORMSTREAM_KEEP_SCREENSHOT") {
        let _ = std::fs::copy(&shot, Path::new(&dir).join("replay-screenshot.png"));
    }
}

#[test]
fn without_a_display_the_default_run_saves_an_rrd_instead_of_spawning_a_viewer() {
    // `cargo run --release` on a headless machine, where scripts/test has installed the
    // viewer into .venv: a spawned viewer would exit at start-up and the stream block.
    let tmp = tempfile::tempdir().unwrap();
    let headless = |extra: &[&str]| {
        bin()
            .args(["run", "--frames", "2"])
            .args(extra)
            .current_dir(tmp.path())
            .env_remove("DISPLAY")
            .env_remove("WAYLAND_DISPLAY")
            .env_remove("WAYLAND_SOCKET")
            .output()
            .expect("running deformstream")
    };
    let out = headless(&[]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stderr}");
    assert!(out.status.success(), "the default run failed");
    assert!(stderr.contains("saving arms.rrd"), "says where it saves");
    let size = std::fs::metadata(tmp.path().join("arms.rrd"))
        .unwrap()
        .len();
    assert!(size > 10_000, "arms.rrd holds two frames ({size} bytes)");

    let spawn = headless(&["--viewer", "spawn"]);
    if cfg!(any(target_os = "macos", target_os = "windows")) {
        return;
    }
    assert!(
        !spawn.status.success(),
        "an explicit spawn without a display is an error"
    );
    assert!(String::from_utf8_lossy(&spawn.stderr).contains("no display"));
}

#[test]
fn a_corrupt_frame_is_a_counted_skip_and_fatal_with_strict() {
    let Some(skel) = shared() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let n = skeltrack_as_tum(&rec, &skel);
    // Truncate frame 2 to half its bytes: a corrupt PNG inside a good recording.
    let bad = rec.join("depth/0002.png");
    let bytes = std::fs::read(&bad).unwrap();
    std::fs::write(&bad, &bytes[..bytes.len() / 2]).unwrap();
    let json = tmp.path().join("s.json");
    let out = run(&[
        "run",
        rec.to_str().unwrap(),
        "--viewer",
        "none",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("0002.png"), "the skip names the file");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["frames_skipped"], 1);
    assert_eq!(s["frames_processed"], n as u64 - 1);
    assert_eq!(s["skips"][0]["index"], 2);

    let out = run(&["run", rec.to_str().unwrap(), "--viewer", "none", "--strict"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("0002.png") && stderr.contains("strict"),
        "{stderr}"
    );
}

#[test]
fn missing_recording_and_bad_flags_are_clear_errors() {
    let out = run(&["run", "/nonexistent/recording", "--viewer", "none"]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("/nonexistent/recording"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    // A recording none of whose frames can be read is a failed run, not an empty success.
    let tmp0 = tempfile::tempdir().unwrap();
    let empty = tmp0.path().join("empty.ply");
    std::fs::write(&empty, b"").unwrap();
    let out = run(&["run", empty.to_str().unwrap(), "--viewer", "none"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && stderr.contains("no frame could be processed")
            && stderr.contains("empty.ply"),
        "{stderr}"
    );

    let Some(skel) = shared() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    skeltrack_as_tum(&rec, &skel);
    let out = run(&["run", rec.to_str().unwrap(), "--viewer", "warp"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown mode 'warp'"));
    let out = run(&[
        "run",
        rec.to_str().unwrap(),
        "--viewer",
        "none",
        "--start",
        "99",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--start 99"));
    let out = run(&[
        "run",
        rec.to_str().unwrap(),
        "--viewer",
        "none",
        "--camera",
        "nope",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown camera 'nope'"));
}

#[test]
fn frames_and_loop_limit_the_replay() {
    let Some(skel) = shared() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("rec");
    let n = skeltrack_as_tum(&rec, &skel);
    let json = tmp.path().join("s.json");
    let total = 2 * n + 3;
    let out = run(&[
        "run",
        rec.to_str().unwrap(),
        "--viewer",
        "none",
        "--loop",
        "--frames",
        &total.to_string(),
        "--start",
        "1",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(out.status.success());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["frames_processed"], total as u64);
}

/// The README's main command on a fresh clone: no argument replays the shipped recording.
/// Needs nothing from ../shared.
#[test]
fn the_default_run_replays_the_shipped_recording_and_finds_the_person() {
    let tmp = tempfile::tempdir().unwrap();
    let json = tmp.path().join("s.json");
    let out = bin()
        .current_dir(tmp.path())
        .args(["run", "--viewer", "none", "--frames", "30", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(s["frames_processed"], 30);
    assert_eq!(s["frames_skipped"], 0);
    assert_eq!(s["empty_scans"], 0, "the body is in every frame");
    for rec in [
        "recordings/arms",
        "recordings/step-turn",
        "recordings/arms-close",
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(rec);
        let out = run(&["info", path.to_str().unwrap()]);
        assert!(out.status.success(), "{rec}");
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(text.contains("TUM") && text.contains("640×480"), "{text}");
    }
}
