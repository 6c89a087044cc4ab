//! `run --record OUT.mcap`: ROS 2 messages that independent decoders read
//! (`scripts/check_mcap.py`: Foxglove's `mcap-ros2-support`, `rosbags` and the rerun
//! viewer's MCAP loader), and bad output paths and damaged files that are errors, not
//! crashes.

mod common;

use common::{
    arms_with_a_corrupt_frame, deformstream, project_python, run_check, succeed, test_bag,
};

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
        "--record-mesh",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    // Five frames read, one of them skipped: four registered, 4 messages each (scan,
    // template, mesh, tf) plus the diagnostics of every frame (the skipped one's names it).
    assert!(
        stderr.contains("recorded 21 ROS 2 messages (4 registered frames)"),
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
    let shot = tmp.path().join("mcap.png");
    let with_shot = [&args[..], &["--screenshot", shot.to_str().unwrap()]].concat();
    let (ok, report) = run_check(&python, "check_mcap.py", &with_shot);
    eprintln!("{report}");
    assert!(
        ok && report.contains("mcap ok: 4 registered frames"),
        "{report}"
    );
    assert!(
        report.contains("screenshot ok"),
        "the viewer shows the clouds: {report}"
    );
    assert!(report.contains("mesh: 4 TRIANGLE_LIST markers"), "{report}");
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

/// `frames.jsonl` of an export, parsed.
fn export_lines(dir: &std::path::Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("frames.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

/// `deformstream info PATH --json`, parsed.
fn info_json(path: &std::path::Path) -> serde_json::Value {
    let out = succeed(&["info", path.to_str().unwrap(), "--json"]);
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The first `frames` frames of `bag` and of the shipped `arms` recording, each registered
/// into an export under `tmp`: their `frames.jsonl` lines side by side (the bag must give
/// every frame).
/// Asserts that every bag frame of `pairs` (from [`beside_arms`]) registered as the
/// recording's frame did, field by field for `keys`.
fn assert_frames_agree(pairs: &[(serde_json::Value, serde_json::Value)], keys: &[&str]) {
    for (b, f) in pairs {
        for k in keys {
            assert_eq!(b[*k], f[*k], "frame {}: {k}", b["seq"]);
        }
    }
}

fn beside_arms(
    bag: &std::path::Path,
    frames: usize,
    tmp: &std::path::Path,
) -> Vec<(serde_json::Value, serde_json::Value)> {
    let from_bag = registered(bag, frames, &tmp.join("from-bag"));
    let from_folder = registered(&common::recording("arms"), frames, &tmp.join("from-folder"));
    assert_eq!(from_bag.len(), frames, "frames registered from the bag");
    from_bag.into_iter().zip(from_folder).collect()
}

/// Registers `recording` (at most `frames`) into an export and returns its lines.
fn registered(
    recording: &std::path::Path,
    frames: usize,
    dir: &std::path::Path,
) -> Vec<serde_json::Value> {
    succeed(&[
        "run",
        recording.to_str().unwrap(),
        "--frames",
        &frames.to_string(),
        "--viewer",
        "none",
        "--export",
        dir.to_str().unwrap(),
    ]);
    export_lines(dir)
}

#[test]
fn a_bag_replays_exactly_like_the_recording_it_was_written_from() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(bag) = test_bag(&tmp.path().join("bag"), 6, &[]) else {
        return;
    };
    // `info` finds the topics and takes the intrinsics from CameraInfo.
    let info = info_json(&bag);
    assert_eq!(info["format"], "Mcap");
    assert_eq!(info["frames"], 6);
    assert_eq!(info["frames_with_colour"], 6);
    assert_eq!(info["intrinsics_assumed"], false);
    assert_eq!(info["fx"], 525.0);
    let roles: Vec<_> = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| {
            (
                t["name"].as_str().unwrap(),
                t["role"].as_str(),
                t["count"].as_u64(),
            )
        })
        .collect();
    assert!(
        roles.contains(&("/camera/depth/image_raw", Some("depth"), Some(6))),
        "{roles:?}"
    );
    assert!(
        roles.contains(&("/camera/depth/camera_info", Some("intrinsics"), Some(6))),
        "{roles:?}"
    );
    assert!(
        roles.contains(&("/camera/color/image_raw", Some("colour"), Some(6))),
        "{roles:?}"
    );

    // The same frames, the same registration, bit for bit.
    let pairs = beside_arms(&bag, 6, tmp.path());
    assert_frames_agree(&pairs, &["scan_points", "latent", "energy"]);
    assert_eq!(pairs[2].0["name"], "/camera/depth/image_raw #2");
}

#[test]
fn messages_written_out_of_order_replay_in_time_order() {
    // A bag whose frames were written shuffled (each with its own log time and stamps), as a
    // recorder with several writer threads may leave them: replayed in time order, frame by
    // frame the same as the recording.
    let tmp = tempfile::tempdir().unwrap();
    let extra = ["--writer", "mcap", "--shuffle", "7"];
    let Some(bag) = test_bag(&tmp.path().join("shuffled.mcap"), 6, &extra) else {
        return;
    };
    let pairs = beside_arms(&bag, 6, tmp.path());
    assert_frames_agree(&pairs, &["latent", "energy"]);
}

#[test]
fn float_depth_in_a_zstd_bag_from_another_writer_replays_too() {
    let tmp = tempfile::tempdir().unwrap();
    let extra = [
        "--writer",
        "mcap",
        "--compression",
        "zstd",
        "--encoding",
        "32FC1",
    ];
    let Some(bag) = test_bag(&tmp.path().join("float.mcap"), 4, &extra) else {
        return;
    };
    let pairs = beside_arms(&bag, 4, tmp.path());
    // Metres in float32 round back to the same millimetres.
    assert_frames_agree(&pairs, &["scan_points", "energy"]);
}

#[test]
fn damaged_bags_are_errors_or_counted_skips_naming_the_topic() {
    let tmp = tempfile::tempdir().unwrap();
    let extra = ["--writer", "mcap", "--compression", "none"];
    let Some(bag) = test_bag(&tmp.path().join("crc.mcap"), 4, &extra) else {
        return;
    };
    let bytes = std::fs::read(&bag).unwrap();

    // Cut off: an error before any frame, naming the file.
    let cut = tmp.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let out = deformstream(&["info", cut.to_str().unwrap()]);
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(msg.contains("cut.mcap") && msg.contains("cut off"), "{msg}");
    assert!(!msg.contains("panicked"), "{msg}");

    // A damaged chunk (its CRC no longer matches): that frame is a counted skip naming the
    // topic and message; the others register.
    // Walk the records (opcode, u64 length, body) to the third chunk (opcode 0x06); this
    // writer puts one frame's depth, CameraInfo and colour in each.
    let mut at = 8;
    let mut chunks = Vec::new();
    while at + 9 <= bytes.len() {
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if bytes[at] == 0x06 {
            chunks.push((at, len));
        }
        at += 9 + len;
    }
    assert!(chunks.len() >= 3, "chunks {chunks:?}");
    let (start, len) = chunks[2];
    let mut damaged = bytes.clone();
    let mid = start + len / 2;
    damaged[mid..mid + 16].iter_mut().for_each(|b| *b = !*b);
    let bad = tmp.path().join("bad.mcap");
    std::fs::write(&bad, &damaged).unwrap();
    let json = tmp.path().join("summary.json");
    succeed(&[
        "run",
        bad.to_str().unwrap(),
        "--viewer",
        "none",
        "--json",
        json.to_str().unwrap(),
    ]);
    let summary = common::read_json(&json);
    assert_eq!(summary["frames_skipped"], 1, "{summary}");
    assert_eq!(summary["frames_processed"], 3, "{summary}");
    let reason = summary["skips"][0]["reason"].as_str().unwrap();
    assert!(
        reason.contains("/camera/depth/image_raw message") && reason.contains("CRC"),
        "{reason}"
    );

    // No CameraInfo: the intrinsics are assumed, and said so.
    let Some(bag) = test_bag(&tmp.path().join("noinfo"), 2, &["--no-camera-info"]) else {
        return;
    };
    let info = info_json(&bag);
    assert_eq!(info["intrinsics_assumed"], true);
    assert!(info["warnings"]
        .to_string()
        .contains("no sensor_msgs/msg/CameraInfo"));
}

#[test]
fn a_bag_with_two_depth_streams_asks_which_and_takes_the_named_one() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(bag) = test_bag(&tmp.path().join("two"), 2, &["--second-depth"]) else {
        return;
    };
    let bag_s = bag.to_str().unwrap();
    let out = deformstream(&["info", bag_s]);
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains("--depth-topic")
            && msg.contains("/camera/depth/image_raw")
            && msg.contains("/camera/aligned_depth_to_color/image_raw"),
        "{msg}"
    );
    let aligned = "/camera/aligned_depth_to_color/image_raw";
    let out = succeed(&[
        "info",
        bag_s,
        "--json",
        "--depth-topic",
        aligned,
        "--color-topic",
        "none",
    ]);
    let info: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(info["frames"], 2);
    assert_eq!(info["frames_with_colour"], 0);
    let depth: Vec<_> = info["topics"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|t| t["role"] == "depth")
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    assert_eq!(depth, [aligned]);
    let out = deformstream(&["info", bag_s, "--depth-topic", "/nope"]);
    assert!(!out.status.success());
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains("--depth-topic /nope") && msg.contains(aligned),
        "{msg}"
    );
}

#[test]
fn a_bag_of_point_clouds_registers_like_the_depth_it_was_made_from() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(bag) = test_bag(&tmp.path().join("points"), 4, &["--points"]) else {
        return;
    };
    let info = info_json(&bag);
    assert_eq!(info["cloud_colours"], true);
    assert_eq!(info["organised_cloud"], serde_json::json!([640, 480]));
    let pairs = beside_arms(&bag, 4, tmp.path());
    for (b, f) in &pairs {
        // The same pixels, back-projected by another implementation (float32 rounding apart).
        assert_eq!(b["scan_points"], f["scan_points"], "frame {}", b["seq"]);
        let (mb, mf) = (
            b["quality"]["median_mm"].as_f64().unwrap(),
            f["quality"]["median_mm"].as_f64().unwrap(),
        );
        assert!(
            (mb - mf).abs() < 0.3,
            "median residual {mb} against {mf} mm"
        );
        assert!(b["quality"]["inlier_ratio"].as_f64().unwrap() > 0.99);
    }
    // Recorded with its inputs, a cloud bag keeps its grid and replays the same.
    let mcap = tmp.path().join("points.mcap");
    succeed(&[
        "run",
        bag.to_str().unwrap(),
        "--viewer",
        "none",
        "--record",
        mcap.to_str().unwrap(),
        "--record-inputs",
    ]);
    let again = registered(&mcap, 4, &tmp.path().join("again"));
    for (a, (b, _)) in again.iter().zip(&pairs) {
        assert_eq!(a["energy"], b["energy"], "frame {}", a["seq"]);
    }
}

#[test]
fn compressed_colour_in_a_bag_reaches_the_viewer() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(bag) = test_bag(&tmp.path().join("jpeg"), 3, &["--compressed-color"]) else {
        return;
    };
    let info = info_json(&bag);
    assert_eq!(info["frames_with_colour"], 3, "{info}");
    let rrd = tmp.path().join("jpeg.rrd");
    succeed(&[
        "run",
        bag.to_str().unwrap(),
        "--viewer",
        "save",
        rrd.to_str().unwrap(),
    ]);
    let python = project_python().expect("test_bag needed it");
    let rrd_s = rrd.to_str().unwrap();
    let args = [
        rrd_s,
        "--frames",
        "3",
        "--require",
        "/world/camera/rgb",
        "/world/scan",
    ];
    let (ok, report) = run_check(&python, "check_rrd.py", &args);
    assert!(ok && report.contains("layout ok"), "{report}");
}

#[test]
fn a_recording_with_its_inputs_replays_to_the_same_results() {
    let tmp = tempfile::tempdir().unwrap();
    let mcap = tmp.path().join("session.mcap");
    let arms = common::recording("arms");
    let first = tmp.path().join("first");
    succeed(&[
        "run",
        arms.to_str().unwrap(),
        "--frames",
        "4",
        "--viewer",
        "none",
        "--record",
        mcap.to_str().unwrap(),
        "--record-inputs",
        "--export",
        first.to_str().unwrap(),
    ]);
    // The recording is a bag: its inputs are found among its results.
    let info = info_json(&mcap);
    assert_eq!(info["frames"], 4);
    assert_eq!(info["frames_with_colour"], 4);
    assert_eq!(info["intrinsics_assumed"], false);
    let again = registered(&mcap, 4, &tmp.path().join("again"));
    for (a, f) in again.iter().zip(&export_lines(&first)) {
        assert_eq!(a["scan_points"], f["scan_points"]);
        assert_eq!(a["energy"], f["energy"], "frame {}", a["seq"]);
    }
    // Recording over the bag being replayed is refused, and the bag is left as it was.
    let before = std::fs::read(&mcap).unwrap();
    let m = mcap.to_str().unwrap();
    let out = deformstream(&["run", m, "--viewer", "none", "--record", m]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("the bag being replayed"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(std::fs::read(&mcap).unwrap(), before);
    // --record-inputs means nothing without --record.
    let out = deformstream(&[
        "run",
        "--frames",
        "1",
        "--viewer",
        "none",
        "--record-inputs",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--record"));
}

#[test]
fn a_split_bag_replays_across_its_parts_like_one_file() {
    let tmp = tempfile::tempdir().unwrap();
    let extra = ["--writer", "mcap", "--split", "3"];
    let Some(bag) = test_bag(&tmp.path().join("split"), 6, &extra) else {
        return;
    };
    let parts = std::fs::read_dir(&bag)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "mcap")
        })
        .count();
    assert_eq!(parts, 3);
    let pairs = beside_arms(&bag, 6, tmp.path());
    assert_frames_agree(&pairs, &["energy"]);
    // Recording into one of its parts is refused like recording into a one-file bag.
    let part = bag.join("split_1.mcap");
    let out = deformstream(&[
        "run",
        bag.to_str().unwrap(),
        "--viewer",
        "none",
        "--record",
        part.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("the bag being replayed"));
}
