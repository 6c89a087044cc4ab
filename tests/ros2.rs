//! `run --record OUT.mcap`: ROS 2 messages that independent decoders read
//! (`scripts/check_mcap.py`: Foxglove's `mcap-ros2-support`, `rosbags` and the rerun
//! viewer's MCAP loader), and bad output paths and damaged files that are errors, not
//! crashes.

mod common;

use common::{arms_with_a_corrupt_frame, deformstream, project_python, run_check, succeed};

#[test]
fn a_recording_decodes_with_two_independent_ros2_readers() {
    let tmp = tempfile::tempdir().unwrap();
    let (rec, bad) = arms_with_a_corrupt_frame(tmp.path());
    let mcap = tmp.path().join("arms.mcap");
    let mcap_s = mcap.to_str().unwrap();
    let out = succeed(&[
        "run",
        rec.to_str().unwrap(),
        "--frames",
        "5",
        "--viewer",
        "none",
        "--record",
        mcap_s,
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Five frames read, one of them skipped: four registered, 3 messages each plus the
    // diagnostics of every frame (the skipped one's names the file).
    assert!(
        stderr.contains("recorded 17 ROS 2 messages (4 registered frames)"),
        "{stderr}"
    );
    let bytes = std::fs::read(&mcap).unwrap();
    assert!(bytes.starts_with(b"\x89MCAP0\r\n") && bytes.ends_with(b"\x89MCAP0\r\n"));

    let Some(python) = project_python() else {
        return;
    };
    let rerun = python.with_file_name("rerun");
    let rerun_s = rerun.to_str().unwrap();
    let args = [
        mcap_s,
        "--frames",
        "4",
        "--registered",
        "4",
        "--skipped",
        "1",
        "--rerun",
        rerun_s,
    ];
    let (ok, report) = run_check(&python, "check_mcap.py", &args);
    eprintln!("{report}");
    assert!(
        ok && report.contains("mcap ok: 4 registered frames"),
        "{report}"
    );
    assert!(
        report.contains("rerun: the clouds load as Points3D"),
        "{report}"
    );
    let skip_line = report.lines().find(|l| l.starts_with("skipped: "));
    assert!(
        skip_line.is_some_and(|l| l.contains(&bad)),
        "the skipped frame is named: {report}"
    );

    // The check can fail: a recording cut off in the middle is not read as a whole one.
    std::fs::write(&mcap, &bytes[..bytes.len() / 2]).unwrap();
    let (ok, report) = run_check(&python, "check_mcap.py", &args);
    assert!(!ok, "a truncated recording passed the check: {report}");
}

#[test]
fn a_recording_that_cannot_be_created_is_an_error_naming_the_path() {
    let tmp = tempfile::tempdir().unwrap();
    // A directory where the file should go.
    let target = tmp.path().join("taken.mcap");
    std::fs::create_dir(&target).unwrap();
    let out = deformstream(&[
        "run",
        "--frames",
        "1",
        "--viewer",
        "none",
        "--record",
        target.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("MCAP recording") && stderr.contains("taken.mcap"),
        "{stderr}"
    );
    assert!(!stderr.contains("panicked"), "{stderr}");
}
