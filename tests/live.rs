//! The live path end to end: `deformstream run tcp://…` listens, `deformstream send` streams a
//! recording of real skeltrack frames to it over loopback. Paced sending loses nothing;
//! flooding a slow viewer-less node drops the oldest frames (and the register stage passes
//! over the ones it cannot keep up with) and counts every drop.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn skeltrack() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/kinect/skeltrack");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipping: {} is absent", p.display());
        None
    }
}

/// A Redwood-style depth folder is the smallest layout to build: `depth/NNNNN.png`.
fn recording(dir: &Path, skel: &Path) -> usize {
    std::fs::create_dir_all(dir.join("depth")).unwrap();
    let mut n = 0;
    let mut files: Vec<_> = std::fs::read_dir(skel)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    for f in files {
        std::fs::copy(&f, dir.join(format!("depth/{n:05}.png"))).unwrap();
        n += 1;
    }
    n
}

/// Starts a listening node on an ephemeral port; returns the child and the bound address.
fn listen(extra: &[&str], json: &Path) -> (std::process::Child, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args(["run", "tcp://127.0.0.1:0", "--viewer", "none", "--json"])
        .arg(json)
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let stderr = child.stderr.take().unwrap();
    let mut lines = BufReader::new(stderr).lines();
    let addr = loop {
        let line = lines.next().expect("node exited before listening").unwrap();
        eprintln!("node: {line}");
        if let Some(rest) = line.strip_prefix("listening for live frames on ") {
            break rest.split_whitespace().next().unwrap().to_string();
        }
    };
    // Keep draining the node's stderr so it never blocks on a full pipe.
    std::thread::spawn(move || lines.for_each(|l| eprintln!("node: {}", l.unwrap_or_default())));
    (child, addr)
}

fn send(rec: &Path, addr: &str, extra: &[&str]) {
    let out = Command::new(env!("CARGO_BIN_EXE_deformstream"))
        .args(["send"])
        .arg(rec)
        .args(["--to", addr])
        .args(extra)
        .output()
        .unwrap();
    eprintln!("send: {}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success());
}

fn summary(json: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap()
}

#[test]
fn paced_live_frames_all_arrive() {
    let Some(skel) = skeltrack() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let n = recording(&tmp.path().join("rec"), &skel);
    let json = tmp.path().join("s.json");
    let total = 2 * n;
    let (mut node, addr) = listen(&["--frames", &total.to_string()], &json);
    send(
        &tmp.path().join("rec"),
        &addr,
        &["--fps", "10", "--loop", "--frames", &total.to_string()],
    );
    assert!(node.wait().unwrap().success());
    let s = summary(&json);
    // A slow frame (a re-detection) may make the register stage pass over the next one to
    // keep up; the live queue itself drops nothing at this rate.
    let processed = s["frames_processed"].as_u64().unwrap();
    let passed_over = s["frames_passed_over"].as_u64().unwrap();
    assert_eq!(processed + passed_over, total as u64, "{s}");
    assert!(passed_over * 10 <= total as u64, "{s}");
    assert_eq!(s["frames_dropped"], 0);
    assert_eq!(s["empty_scans"], 0, "every frame shows the person");
    // The recording's own clock starts at zero: no latency from the stamp.
    assert_eq!(s["end_to_end_from_stamp"]["count"], 0, "{s}");
}

#[test]
fn frames_stamped_by_the_wall_clock_report_latency_from_the_stamp() {
    let Some(skel) = skeltrack() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let n = recording(&tmp.path().join("rec"), &skel);
    let json = tmp.path().join("s.json");
    let (mut node, addr) = listen(&["--frames", &n.to_string()], &json);
    send(
        &tmp.path().join("rec"),
        &addr,
        &["--fps", "10", "--frames", &n.to_string(), "--stamp-now"],
    );
    assert!(node.wait().unwrap().success());
    let s = summary(&json);
    let (stamp, arrival) = (&s["end_to_end_from_stamp"], &s["end_to_end"]);
    assert_eq!(stamp["count"], s["frames_processed"], "{s}");
    let (p50_stamp, p50_arrival) = (
        stamp["p50_ms"].as_f64().unwrap(),
        arrival["p50_ms"].as_f64().unwrap(),
    );
    // A frame is stamped before it is sent and arrives after: the stamp is the earlier start.
    assert!(
        p50_stamp + 1.0 >= p50_arrival,
        "from the stamp {p50_stamp} ms, from arrival {p50_arrival} ms"
    );
    assert!(p50_stamp < 5_000.0, "from the stamp {p50_stamp} ms");
}

#[test]
fn a_flood_drops_the_oldest_and_counts_every_drop() {
    let Some(skel) = skeltrack() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let n = recording(&tmp.path().join("rec"), &skel);
    let json = tmp.path().join("s.json");
    let total = 60 * n;
    let (mut node, addr) = listen(
        &["--frames", &total.to_string(), "--live-queue", "1"],
        &json,
    );
    send(
        &tmp.path().join("rec"),
        &addr,
        &["--flood", "--loop", "--frames", &total.to_string()],
    );
    assert!(node.wait().unwrap().success());
    let s = summary(&json);
    let processed = s["frames_processed"].as_u64().unwrap();
    let dropped = s["frames_dropped"].as_u64().unwrap();
    let passed_over = s["frames_passed_over"].as_u64().unwrap();
    // Every received frame is processed, dropped from the live queue or passed over by the
    // register stage, and counted: nothing vanishes.
    assert_eq!(processed + dropped + passed_over, total as u64, "{s}");
    assert!(processed > 0, "{s}");
}

#[test]
fn a_sender_speaking_garbage_is_dropped_and_the_node_survives() {
    let Some(skel) = skeltrack() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let n = recording(&tmp.path().join("rec"), &skel);
    let json = tmp.path().join("s.json");
    let (mut node, addr) = listen(&["--frames", &n.to_string()], &json);
    {
        use std::io::Write;
        let mut s = std::net::TcpStream::connect(&addr).unwrap();
        s.write_all(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").unwrap();
        let mut huge = Vec::from(*b"DSF1");
        huge.extend_from_slice(&[0xff; 40]);
        let _ = s.write_all(&huge);
    }
    send(&tmp.path().join("rec"), &addr, &["--fps", "30"]);
    assert!(node.wait().unwrap().success());
    let s = summary(&json);
    assert_eq!(s["frames_processed"], n as u64);
    assert_eq!(
        s["live_senders_rejected"], 1,
        "the garbage sender is counted: {s}"
    );
}

/// Connects `blocker` (a sender that misbehaves or goes quiet) to a listening node, then
/// streams the skeltrack recording after it, and returns the node's summary. The recording's frames wait in the socket while the blocker holds the node and
/// may then arrive at once: the live queue keeps the newest and counts the rest, so every
/// frame is processed or counted as dropped or passed over, and some are processed.
fn serve_after(blocker: impl FnOnce(&str) -> std::net::TcpStream) -> Option<serde_json::Value> {
    let skel = skeltrack()?;
    let tmp = tempfile::tempdir().unwrap();
    let n = recording(&tmp.path().join("rec"), &skel);
    let json = tmp.path().join("s.json");
    let (mut node, addr) = listen(&["--frames", &n.to_string()], &json);
    let held = blocker(&addr);
    send(&tmp.path().join("rec"), &addr, &["--fps", "30"]);
    assert!(node.wait().unwrap().success());
    drop(held);
    let s = summary(&json);
    let processed = s["frames_processed"].as_u64().unwrap();
    assert_eq!(
        processed
            + s["frames_dropped"].as_u64().unwrap()
            + s["frames_passed_over"].as_u64().unwrap(),
        n as u64,
        "{s}"
    );
    assert!(processed > 0, "{s}");
    Some(s)
}

/// A sender that stops mid-frame (half a header, then silence) is dropped after the stall
/// limit instead of holding the node, which serves one sender at a time, forever.
#[test]
fn a_sender_stalling_mid_frame_is_dropped_and_the_next_one_served() {
    let t0 = std::time::Instant::now();
    let Some(s) = serve_after(|addr| {
        use std::io::Write;
        let mut s = std::net::TcpStream::connect(addr).unwrap();
        s.write_all(b"DSF1\x80\x02").unwrap();
        s
    }) else {
        return;
    };
    assert_eq!(s["live_senders_rejected"], 1, "{s}");
    assert!(t0.elapsed() < std::time::Duration::from_secs(60));
}

/// A sender that connected and then went quiet (no bytes at all) gives way to the next
/// sender after the idle limit instead of holding the node.
#[test]
fn an_idle_sender_gives_way_to_a_waiting_one() {
    let Some(s) = serve_after(|addr| std::net::TcpStream::connect(addr).unwrap()) else {
        return;
    };
    assert_eq!(
        s["live_senders_rejected"], 0,
        "an idle sender broke no rule: {s}"
    );
}
