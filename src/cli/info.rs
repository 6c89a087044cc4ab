//! `deformstream info`: what a recording is, before running anything on it.

use anyhow::Context;
use deformstream::frame::FrameData;
use deformstream::source::depth_stats::{DepthStats, DepthStatsAccumulator};
use deformstream::source::{self, CameraSource, RecordingFormat};
use std::path::PathBuf;

/// Arguments of `deformstream info`.
#[derive(clap::Args, Debug)]
pub struct InfoArgs {
    /// Recording: a TUM RGB-D folder (depth.txt, rgb.txt), a Redwood folder (depth/ +
    /// color/), a folder of .ply or .pcd clouds, of 16-bit depth .png images or of raw u16
    /// depth dumps, a ROS 2 bag, or a single .png/.ply/.pcd file; or `ros2://[ENDPOINT]`
    /// for the topics of the live ROS 2 graph (rmw_zenoh) and which ones `run ros2://` takes.
    pub recording: PathBuf,
    /// Camera that overrides the recording's own camera.toml and the layout default: a
    /// preset name (kinect-v1, tum, kinect-v2, …) or a file (camera TOML, or Open3D
    /// intrinsics .json).
    #[arg(long, value_name = "PRESET|FILE")]
    pub camera: Option<String>,
    #[command(flatten)]
    pub topics: super::BagTopicArgs,
    #[command(flatten)]
    pub ros2: super::run::Ros2Args,
    /// Number of frames (evenly spread) to decode for depth statistics; 0 skips decoding.
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub sample: usize,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(serde::Serialize)]
struct Report {
    recording: String,
    /// A bag's topics: name, type, count and what the node reads from it.
    #[serde(skip_serializing_if = "Option::is_none")]
    topics: Option<Vec<deformstream::source::mcap_bag::TopicInfo>>,
    format: RecordingFormat,
    format_description: &'static str,
    frames: usize,
    frames_with_colour: usize,
    width: u32,
    height: u32,
    organised_cloud: Option<(u32, u32)>,
    /// For cloud recordings: whether the sampled clouds carry colour.
    cloud_colours: Option<bool>,
    duration_s: f64,
    mean_fps: Option<f64>,
    camera_name: String,
    camera_source: CameraSource,
    intrinsics_assumed: bool,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    depth_scale_per_metre: f32,
    sampled_frames: usize,
    depth: Option<DepthStats>,
    non_finite_points: usize,
    failed_frames: Vec<String>,
    warnings: Vec<String>,
}

/// Runs `deformstream info`.
pub fn run(args: InfoArgs) -> anyhow::Result<()> {
    if let Some(endpoints) = args
        .recording
        .to_str()
        .and_then(|s| s.strip_prefix("ros2://"))
    {
        return ros2_graph(&args, endpoints);
    }
    let camera = args.camera.as_deref().map(super::camera_arg).transpose()?;
    let rec = source::open_with(&args.recording, camera.as_ref(), &args.topics.topics())
        .with_context(|| format!("opening recording {}", args.recording.display()))?;

    let n = rec.frames.len();
    let picks: Vec<usize> = match args.sample.min(n) {
        0 => Vec::new(),
        1 => vec![0],
        k => (0..k).map(|i| i * (n - 1) / (k - 1)).collect(),
    };
    let bar = indicatif::ProgressBar::new(picks.len() as u64).with_style(
        indicatif::ProgressStyle::with_template("sampling {bar:30} {pos}/{len} frames")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    if args.json || picks.len() < 4 {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut acc = DepthStatsAccumulator::new();
    let (mut failed, mut non_finite, mut organised, mut cloud_colours) =
        (Vec::new(), 0, None, None);
    for &i in &picks {
        match source::decode_with_report(&rec.frames[i], &rec) {
            Ok((frame, report)) => {
                if let FrameData::Cloud(c) = &frame.data {
                    organised = organised.or(c.organised);
                    cloud_colours = Some(cloud_colours.unwrap_or(true) && c.colors.is_some());
                }
                non_finite += report.map_or(0, |r| r.non_finite);
                acc.add(&frame, report.map(|r| r.declared_points));
            }
            Err(e) => failed.push(e.to_string()),
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let duration = rec.duration();
    let i = rec.camera.intrinsics;
    let report = Report {
        recording: rec.root.display().to_string(),
        format: rec.format,
        format_description: rec.format.describe(),
        frames: n,
        frames_with_colour: rec.frames.iter().filter(|f| rec.has_colour(f)).count(),
        topics: rec.bag.as_ref().map(|b| b.topics.clone()),
        width: i.width,
        height: i.height,
        organised_cloud: organised,
        cloud_colours,
        duration_s: duration,
        mean_fps: (duration > 0.0).then(|| (n - 1) as f64 / duration),
        camera_name: rec.camera.name.clone(),
        intrinsics_assumed: rec.camera_source.is_assumed(),
        camera_source: rec.camera_source.clone(),
        fx: i.fx,
        fy: i.fy,
        cx: i.cx,
        cy: i.cy,
        depth_scale_per_metre: rec.camera.depth_scale_per_metre,
        sampled_frames: picks.len(),
        depth: acc.finish(),
        non_finite_points: non_finite,
        failed_frames: failed,
        warnings: rec.warnings.clone(),
    };
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_text(&report);
    }
    Ok(())
}

/// `info ros2://[ENDPOINT]`: the topics of the live ROS 2 graph, and which ones `run ros2://`
/// would take.
fn ros2_graph(args: &InfoArgs, endpoints: &str) -> anyhow::Result<()> {
    let opts = args.ros2.options(endpoints)?;
    let (node, unreached) = args.ros2.open(endpoints, 3)?;
    if let Some(why) = unreached {
        anyhow::bail!(why);
    }
    // Give the router time to pass on the graph it knows.
    std::thread::sleep(std::time::Duration::from_millis(500));
    // Everything but this query's own session (a running `run ros2://` shows up).
    let entries: Vec<_> = node
        .graph(std::time::Duration::from_secs(2))?
        .into_iter()
        .filter(|e| e.zid != node.zid())
        .collect();
    let live = super::run::live_topics(&args.topics);
    let role = |topic: &str| {
        if topic == live.depth {
            Some("depth")
        } else if topic == live.camera_info {
            Some("intrinsics")
        } else if live.color.as_deref() == Some(topic) {
            Some("colour")
        } else {
            None
        }
    };
    if args.json {
        let rows: Vec<_> = entries
            .iter()
            .map(|e| {
                serde_json::json!({
                    "topic": e.topic, "type": e.msg_type, "kind": e.kind, "node": e.node,
                    "role": role(&e.topic),
                })
            })
            .collect();
        outln!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({
                "domain_id": opts.domain_id,
                "connect": opts.connect,
                "entries": rows,
            }))?
        );
        return Ok(());
    }
    outln!(
        "ROS 2 graph of domain {} through {}: {} publishers and subscriptions",
        opts.domain_id,
        opts.connect.join(", "),
        entries.len()
    );
    for e in &entries {
        outln!(
            "  {:<13} {:<40} {:<36} {}{}",
            e.kind,
            e.topic,
            e.msg_type,
            e.node,
            role(&e.topic)
                .filter(|_| e.kind == "publisher")
                .map(|r| format!("  ← {r} for run ros2://"))
                .unwrap_or_default()
        );
    }
    let published = |t: &str| {
        entries
            .iter()
            .any(|e| e.kind == "publisher" && e.topic == t)
    };
    if !published(&live.depth) {
        outln!(
            "no publisher of {} (the depth topic run ros2:// takes; --depth-topic chooses another)",
            live.depth
        );
    }
    Ok(())
}

fn print_text(r: &Report) {
    outln!("recording   {}", r.recording);
    outln!("format      {}", r.format_description);
    for t in r.topics.iter().flatten() {
        let role = t.role.map(|r| format!("  ← {r}")).unwrap_or_default();
        outln!(
            "topic       {} ({}, {} messages){role}",
            t.name,
            t.msg_type,
            t.count
        );
    }
    match r.cloud_colours {
        Some(true) => outln!("frames      {} (coloured clouds)", r.frames),
        Some(false) => outln!("frames      {} (clouds without colour)", r.frames),
        None => outln!(
            "frames      {} ({} with colour)",
            r.frames,
            r.frames_with_colour
        ),
    }
    match r.organised_cloud {
        Some((w, h)) => outln!(
            "resolution  {}×{} (camera); clouds organised {w}×{h}",
            r.width,
            r.height
        ),
        None => outln!("resolution  {}×{}", r.width, r.height),
    }
    match r.mean_fps {
        Some(fps) => outln!("duration    {:.3} s ({fps:.2} frames/s)", r.duration_s),
        None => outln!("duration    {:.3} s", r.duration_s),
    }
    let from = match &r.camera_source {
        CameraSource::Override => "from --camera".to_string(),
        CameraSource::RecordingFile(p) => format!("from {}", p.display()),
        CameraSource::LayoutDefault => {
            "ASSUMED: layout default; no camera.toml in the recording, no --camera".to_string()
        }
        CameraSource::Topic(t) => format!("from the CameraInfo on {t}"),
    };
    outln!("camera      {} ({from})", r.camera_name);
    outln!(
        "intrinsics  fx {} fy {} cx {} cy {}",
        r.fx,
        r.fy,
        r.cx,
        r.cy
    );
    outln!("depth scale {} units per metre", r.depth_scale_per_metre);
    match &r.depth {
        Some(d) => outln!(
            "depth       {:.1} % valid; min {:.3} m, median {:.3} m, max {:.3} m (over {} sampled frames)",
            d.valid_fraction * 100.0,
            d.min_m,
            d.median_m,
            d.max_m,
            d.frames
        ),
        None if r.sampled_frames == 0 => outln!("depth       not sampled (--sample 0)"),
        None => outln!("depth       no valid depth in {} sampled frames", r.sampled_frames),
    }
    if r.non_finite_points > 0 {
        outln!(
            "NaN/Inf     {} points in the sampled frames",
            r.non_finite_points
        );
    }
    for f in &r.failed_frames {
        outln!("bad frame   {f}");
    }
    const SHOWN: usize = 10;
    for w in r.warnings.iter().take(SHOWN) {
        outln!("warning     {w}");
    }
    if r.warnings.len() > SHOWN {
        outln!("warning     … and {} more", r.warnings.len() - SHOWN);
    }
}
