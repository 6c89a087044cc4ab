//! `run ros2://`: live ROS 2 topics on rmw_zenoh's wire, checked against an independent
//! implementation on loopback (`scripts/ros2_live_peer.py`: Eclipse's Python zenoh for the
//! session, the liveliness graph and the attachment, rosbags for the raw CDR of a bag, the
//! RIHS01 type hashes that name the topics, and the decoding of the results).

mod common;

use common::{read_json, test_bag};
use std::net::TcpListener;
use std::process::{Command, Stdio};

/// A loopback port free a moment ago.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn a_ros2_peer_gets_the_results_of_its_depth_topic_as_a_replay_of_the_bag_would() {
    let tmp = tempfile::tempdir().unwrap();
    let frames = 6;
    let Some(bag) = test_bag(&tmp.path().join("bag"), frames, &[]) else {
        return;
    };
    let python = common::project_python().expect("test_bag needed it");
    // The reference: the same bag replayed, its results recorded.
    let replay = tmp.path().join("replay.mcap");
    common::succeed(&[
        "run",
        bag.to_str().unwrap(),
        "--viewer",
        "none",
        "--record",
        replay.to_str().unwrap(),
    ]);

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let result = tmp.path().join("peer.json");
    let summary = tmp.path().join("node.json");
    let peer = spawn_peer(
        &python,
        &bag,
        &endpoint,
        &result,
        &["--compare", replay.to_str().unwrap(), "--bad"],
    );
    // The node connects to the peer as it would to rmw_zenohd, and runs until Ctrl-C. Its
    // background cold start is the whole one, as the replay's: a live node's default quick
    // one (`cold.quick_coarse_steps`) settles another track, and the results would differ.
    let whole = tmp.path().join("whole-cold-start.toml");
    std::fs::write(&whole, "[register.cold]\nquick_coarse_steps = \"never\"\n").unwrap();
    let node = spawn_node(&endpoint, &summary, &["--config", whole.to_str().unwrap()]);
    let peer = peer.wait_with_output().unwrap();
    interrupt(&node);
    let node = node.wait_with_output().unwrap();
    let node_err = String::from_utf8_lossy(&node.stderr);
    let peer_out = format!(
        "{}{}",
        String::from_utf8_lossy(&peer.stdout),
        String::from_utf8_lossy(&peer.stderr)
    );
    assert!(peer.status.success(), "peer: {peer_out}\nnode: {node_err}");
    assert!(node.status.success(), "node: {node_err}\npeer: {peer_out}");

    let r = read_json(&result);
    let n = frames as u64;
    // Frame 0 went out unregistered while its cold start ran in the background; every later
    // frame was registered (after resends while the search ran) on every result topic.
    for topic in ["/deformstream/scan", "/deformstream/template", "/tf"] {
        assert_eq!(r["topics"][topic], n - 1, "{topic}: {r}");
    }
    // Registered as the replay registered them, bit for bit.
    assert_eq!(r["compared"], n - 1, "{r}");
    assert_eq!(
        r["identical"],
        n - 1,
        "live and replayed templates differ: {r}"
    );
    let diagnostics = r["topics"]["/deformstream/diagnostics"].as_u64().unwrap();
    assert_eq!(diagnostics, n + r["resent"].as_u64().unwrap(), "{r}");
    let names: Vec<&str> = r["diagnostic_frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(names[0], "/camera/depth/image_raw #0", "{r}");
    assert_eq!(r["tf_frames"][0], "camera");
    assert_eq!(r["tf_frames"][1], "deformstream/template");
    let fields: Vec<&str> = r["scan_fields"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(fields, ["x", "y", "z", "rgb", "vertex", "distance"]);
    let median = r["scan_median_distance_mm_last"].as_f64().unwrap();
    assert!(median > 0.0 && median < 15.0, "median residual {median} mm");

    // The node's own account: every message it answered, the three bad ones refused and
    // named (not CDR, a colour encoding on the depth topic, a stamp older than the last).
    let s = read_json(&summary);
    assert_eq!(s["frames_processed"], diagnostics, "{s}");
    assert_eq!(r["bad_sent"], 3, "{r}");
    assert_eq!(s["live_senders_rejected"], 3, "{s}");
    assert!(
        node_err.contains("/camera/depth/image_raw: not a sensor_msgs/Image")
            && node_err.contains("encoding rgb8")
            && node_err.contains("out of order"),
        "{node_err}"
    );
    let sent = diagnostics + 3 * (n - 1);
    assert!(
        node_err.contains(&format!(
            "published {sent} ROS 2 messages ({} registered frames)",
            n - 1
        )),
        "{node_err}"
    );
}

/// `scripts/ros2_live_peer.py BAG --listen ENDPOINT --out OUT EXTRA…`.
fn spawn_peer(
    python: &std::path::Path,
    bag: &std::path::Path,
    endpoint: &str,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Child {
    let script = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/ros2_live_peer.py");
    Command::new(python)
        .arg(script)
        .args([bag.to_str().unwrap(), "--listen", endpoint, "--out"])
        .arg(out)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// `deformstream run ros2://ENDPOINT EXTRA…` until Ctrl-C, its summary into `summary`.
fn spawn_node(endpoint: &str, summary: &std::path::Path, extra: &[&str]) -> std::process::Child {
    Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args([
            "run",
            &format!("ros2://{endpoint}"),
            "--viewer",
            "none",
            "--json",
            summary.to_str().unwrap(),
        ])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Ctrl-C, as a user would stop the node.
fn interrupt(child: &std::process::Child) {
    // SAFETY: a signal to a child process this test started and has not waited for yet.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
}

#[test]
fn a_node_without_a_router_says_so_and_stops_cleanly() {
    let tmp = tempfile::tempdir().unwrap();
    // Nothing listens on this port.
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let summary = tmp.path().join("node.json");
    let child = spawn_node(&endpoint, &summary, &[]);
    std::thread::sleep(std::time::Duration::from_secs(4));
    interrupt(&child);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    assert!(
        stderr.contains("no zenoh router or peer reached") && stderr.contains(&endpoint),
        "{stderr}"
    );
    assert_eq!(read_json(&summary)["frames_processed"], 0);
}

#[test]
fn a_bad_endpoint_is_refused_with_the_expected_form() {
    let out = common::deformstream(&["run", "ros2://localhost", "--viewer", "none"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        stderr.contains("'localhost' is not a zenoh endpoint") && stderr.contains("tcp/"),
        "{stderr}"
    );
}

#[test]
fn info_lists_the_live_graphs_camera_topics_and_what_run_takes() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(bag) = test_bag(&tmp.path().join("bag"), 1, &[]) else {
        return;
    };
    let python = common::project_python().expect("test_bag needed it");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    // A camera driver's publishers in the graph, announced by an independent zenoh.
    let unused = tmp.path().join("unused.json");
    let peer = spawn_peer(
        &python,
        &bag,
        &endpoint,
        &unused,
        &["--announce-only", "10"],
    );
    std::thread::sleep(std::time::Duration::from_secs(3));
    let out = common::deformstream(&["info", &format!("ros2://{endpoint}"), "--json"]);
    let peer = peer.wait_with_output().unwrap();
    assert!(
        peer.status.success(),
        "{}",
        String::from_utf8_lossy(&peer.stderr)
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let entries = v["entries"].as_array().unwrap();
    let find = |topic: &str| {
        entries
            .iter()
            .find(|e| e["topic"] == topic && e["kind"] == "publisher")
            .unwrap_or_else(|| panic!("{topic} not in {v}"))
    };
    let depth = find("/camera/depth/image_raw");
    assert_eq!(depth["type"], "sensor_msgs/msg/Image");
    assert_eq!(depth["node"], "/camera");
    assert_eq!(depth["role"], "depth");
    let info = find("/camera/depth/camera_info");
    assert_eq!(info["type"], "sensor_msgs/msg/CameraInfo");
    assert_eq!(info["role"], "intrinsics");
    // Those two and nothing else: the query's own session is left out.
    assert_eq!(entries.len(), 2, "{v}");
}

#[test]
fn a_replay_publishes_its_results_live_as_it_records_them() {
    // `run BAG --publish ros2://…`: a ROS 2 subscriber gets, live, what --record writes.
    let tmp = tempfile::tempdir().unwrap();
    let frames = 4;
    let Some(bag) = test_bag(&tmp.path().join("bag"), frames, &[]) else {
        return;
    };
    let (r, node_err) = publish_while_recording(tmp.path(), &bag, frames, &[]);
    let n = frames as u64;
    assert_results_on_every_topic(&r, n);
    assert!(
        node_err.contains(&format!("published {} ROS 2 messages", 4 * n)),
        "{node_err}"
    );
}

/// `run REC RUN_ARGS… --record R --publish ros2://…` while a peer listens for `frames`
/// frames' results and compares them with the recording R: the peer's report and the node's
/// stderr.
fn publish_while_recording(
    tmp: &std::path::Path,
    rec: &std::path::Path,
    frames: usize,
    run_args: &[&str],
) -> (serde_json::Value, String) {
    let python = common::project_python().expect("the recording's test needed it");
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let result = tmp.join("peer.json");
    let recorded = tmp.join("recorded.mcap");
    let n = frames.to_string();
    let peer = spawn_peer(
        &python,
        rec,
        &endpoint,
        &result,
        &["--listen-only", &n, "--compare", recorded.to_str().unwrap()],
    );
    std::thread::sleep(std::time::Duration::from_secs(2));
    let mut args = vec!["run", rec.to_str().unwrap()];
    args.extend(run_args);
    let publish = format!("ros2://{endpoint}");
    args.extend([
        "--viewer",
        "none",
        "--record",
        recorded.to_str().unwrap(),
        "--publish",
        &publish,
    ]);
    let node = common::succeed(&args);
    let node_err = String::from_utf8_lossy(&node.stderr).to_string();
    let peer = peer.wait_with_output().unwrap();
    assert!(
        peer.status.success(),
        "peer: {}\nnode: {node_err}",
        String::from_utf8_lossy(&peer.stderr)
    );
    (read_json(&result), node_err)
}

/// A peer's report of `n` frames: every result topic once a frame, and the published
/// templates bit for bit the recorded ones.
fn assert_results_on_every_topic(r: &serde_json::Value, n: u64) {
    for topic in [
        "/deformstream/scan",
        "/deformstream/template",
        "/tf",
        "/deformstream/diagnostics",
    ] {
        assert_eq!(r["topics"][topic], n, "{topic}: {r}");
    }
    assert_eq!(r["compared"], n, "{r}");
    assert_eq!(
        r["identical"], n,
        "published and recorded templates differ: {r}"
    );
}

#[test]
fn publish_wants_a_ros2_url_and_not_twice() {
    let out = common::deformstream(&["run", "--publish", "tcp://x:1", "--viewer", "none"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("expected ros2://"),
        "{stderr}"
    );
    let out = common::deformstream(&["run", "ros2://", "--publish", "ros2://", "--viewer", "none"]);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("publishes its results already"),
        "{stderr}"
    );
}

#[test]
fn several_people_are_published_live_as_they_are_recorded() {
    // `run REC --people 4 --publish ros2://…`: each person on the result topics, with a
    // `person` field in the clouds and a /tf frame each, live as --record writes them.
    if common::project_python().is_none() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let rec = tmp.path().join("two");
    let frames = 8;
    common::synth_people(
        &rec,
        &["arms:default:-0.5:0:0", "twist:tall:0.5:0:0"],
        &["--frames", &frames.to_string()],
    );
    let (r, _) = publish_while_recording(tmp.path(), &rec, frames, &["--people", "4"]);
    assert_results_on_every_topic(&r, frames as u64);
    assert!(
        r["scan_fields"]
            .as_array()
            .is_some_and(|f| f.iter().any(|n| n == "person")),
        "{r}"
    );
    assert_eq!(
        r["tf_children_last"],
        serde_json::json!(["deformstream/template/1", "deformstream/template/2"]),
        "{r}"
    );
}
