//! `deformstream run`: replay a recording through the pipeline into the rerun viewer.

use anyhow::{bail, Context};
use deformstream::export::ExportSink;
use deformstream::pipeline::{self, PipelineOptions, RunSummary, Tee};
use deformstream::ros2::McapSink;
use deformstream::viz::registration::TemplateViz;
use deformstream::viz::rerun_sink::{display_available, find_viewer_binary};
use deformstream::viz::{RerunSink, ViewerTarget, VizOptions};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Arguments of `deformstream run`.
#[derive(clap::Args, Debug)]
#[command(after_help = "VIEWER MODES:\n  \
    spawn              start a local viewer (`rerun` on PATH or in .venv) [default when found and a display is set]\n  \
    connect [URL]      stream to a running viewer (default rerun+http://127.0.0.1:9876/proxy)\n  \
    serve              host the web viewer on --web-port (open the printed URL in a browser)\n  \
    save [FILE.rrd]    write a recording file; open it later with `rerun FILE.rrd` [default otherwise]\n  \
    none               no viewer (print the summary only)\n\n\
EXAMPLES:\n  \
    deformstream run                                  # the shipped default recording\n  \
    deformstream run recordings/step-turn --realtime --loop\n  \
    deformstream run ~/tum/rgbd_dataset_freiburg1_xyz --viewer save out.rrd --frames 100\n  \
    deformstream run ros2:// --depth-topic /camera/aligned_depth_to_color/image_raw --viewer none")]
pub struct RunArgs {
    /// Recording directory (TUM, Redwood, raw depth dumps, PLY/PCD frames, ROS 2 bags), a
    /// single frame file, `tcp://HOST:PORT` to listen for live frames (see `deformstream
    /// send`), or `ros2://[ENDPOINT,…]` to subscribe to live ROS 2 topics through rmw_zenoh
    /// and publish the results on /deformstream/* (default endpoint: the rmw_zenohd router,
    /// tcp/localhost:7447; README "ROS 2"). Default: the shipped recording `recordings/arms`.
    pub recording: Option<PathBuf>,
    /// Where the rerun stream goes: spawn | connect [URL] | serve | save [FILE.rrd] | none.
    #[arg(long, num_args = 1..=2, value_names = ["MODE", "ARG"])]
    pub viewer: Vec<String>,
    /// Pace frames by their timestamps (like a live sensor) instead of as fast as possible.
    /// The register stage then keeps up as with live input: when it falls behind it takes the
    /// newest frame (the others are counted as passed over), and a cold start runs in the
    /// background while the frames after it go out unregistered ("searching").
    #[arg(long)]
    pub realtime: bool,
    /// Start over at the end (stop with Ctrl-C or --frames).
    #[arg(long = "loop")]
    pub looping: bool,
    /// Process at most N frames (over all loops).
    #[arg(long, value_name = "N")]
    pub frames: Option<usize>,
    /// Skip the first N frames of the recording.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub start: usize,
    /// Pipeline configuration file (TOML; see config/default.toml). Flags override it.
    /// Presets: config/guided.toml (a tenth of the paper's iterations, ≈ 17–22 fps),
    /// config/accurate.toml (below the paper's error, ≈ 10–13 fps), README "Presets".
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub subject: super::SubjectArgs,
    /// Camera: a preset (kinect-v1, tum, kinect-v2, azure-nfov-unbinned, azure-nfov-binned) or a
    /// camera TOML file. Overrides the recording's own camera.toml.
    #[arg(long, value_name = "NAME|FILE")]
    pub camera: Option<String>,
    #[command(flatten)]
    pub topics: super::BagTopicArgs,
    #[command(flatten)]
    pub ros2: Ros2Args,
    /// Stop at the first bad frame instead of skipping it.
    #[arg(long)]
    pub strict: bool,
    /// Port of the web viewer (with --viewer serve).
    #[arg(long, default_value_t = 9090)]
    pub web_port: u16,
    /// Port of the gRPC server (with --viewer serve).
    #[arg(long, default_value_t = 9876)]
    pub grpc_port: u16,
    /// Write the run summary as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Also write every frame's registration as files into DIR (created; refused if it holds
    /// an earlier export): frame_N.ply (the deformed template in correspondence colours),
    /// frame_N.npy (the scan→template map: xyz, vertex, triangle, bary, distance_m) and
    /// frames.jsonl (pose, latent code, fit quality, timings; one line per frame). README
    /// "Export".
    #[arg(long, value_name = "DIR")]
    pub export: Option<PathBuf>,
    /// Also record the results as ROS 2 messages into an MCAP file (replaced if it exists):
    /// the scan with its correspondence and the deformed template (PointCloud2), the pose
    /// (/tf) and the tracking state (DiagnosticArray). Foxglove, rerun and rosbags read it.
    /// README "ROS 2".
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// With --record: the frames as they came in too (depth Image + CameraInfo, colour, or
    /// PointCloud2), so the recording replays through the node like any bag (a live session
    /// kept for later).
    #[arg(long, requires = "record")]
    pub record_inputs: bool,
    /// With --record: the deformed template also as a mesh (visualization_msgs/Marker
    /// TRIANGLE_LIST in correspondence colours; about 1.4 MB a frame before compression).
    #[arg(long, requires = "record")]
    pub record_mesh: bool,
    /// Also publish the results live on ROS 2 (rmw_zenoh; the topics of --record) while a
    /// recording or bag replays: `ros2://` for the rmw_zenohd router, `ros2://ENDPOINT,…`
    /// for others (`ros2://` input publishes them anyway). README "ROS 2".
    #[arg(long, value_name = "ros2://[ENDPOINT]")]
    pub publish: Option<String>,
    /// Do not log depth and colour images (smaller .rrd files).
    #[arg(long)]
    pub no_images: bool,
    /// Track up to N people at once, each with a registration and an identity of their own
    /// (kept through occlusions and crossings, for 3 s unseen). 1 tracks the one person in
    /// view, as before. With --realtime or live input a new person's cold start runs in the
    /// background (they show up about a second later, one person at a time).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub people: usize,
    /// Live input: frames the drop-oldest queue keeps before dropping the oldest.
    #[arg(long, default_value_t = 2, value_name = "N")]
    pub live_queue: usize,
}

/// Live ROS 2 (`ros2://`): how the node meets the graph.
#[derive(clap::Args, Debug)]
pub struct Ros2Args {
    /// ros2://: the ROS domain (default: $ROS_DOMAIN_ID, else 0).
    #[arg(long, value_name = "N")]
    pub ros_domain_id: Option<u32>,
    /// ros2://: also listen on this zenoh endpoint for peers that connect to the node
    /// (e.g. tcp/0.0.0.0:7448); repeatable.
    #[arg(long, value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// ros2://: a zenoh session configuration (JSON5) instead of rmw_zenoh's defaults
    /// (default: $ZENOH_SESSION_CONFIG_URI, as rmw_zenoh reads it).
    #[arg(long, value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl Ros2Args {
    /// Opens the node for `ros2://ENDPOINTS` and waits up to `wait_s` for a router or peer;
    /// with none by then, also what to tell the user.
    pub fn open(
        &self,
        endpoints: &str,
        wait_s: u64,
    ) -> anyhow::Result<(deformstream::ros2::live::Ros2Node, Option<String>)> {
        let opts = self.options(endpoints)?;
        let node = deformstream::ros2::live::Ros2Node::open(&opts)?;
        let unreached = (!node.wait_connected(std::time::Duration::from_secs(wait_s))).then(|| {
            format!(
                "ROS 2: no zenoh router or peer reached at {} (start one with `ros2 run rmw_zenoh_cpp rmw_zenohd`)",
                opts.connect.join(", ")
            )
        });
        Ok((node, unreached))
    }

    /// The node's options for the endpoints of a `ros2://` argument.
    pub fn options(
        &self,
        endpoints: &str,
    ) -> anyhow::Result<deformstream::ros2::live::Ros2Options> {
        use deformstream::ros2::live::{Ros2Options, DEFAULT_ROUTER};
        let domain_id = match (self.ros_domain_id, std::env::var("ROS_DOMAIN_ID")) {
            (Some(d), _) => d,
            (None, Ok(v)) if !v.trim().is_empty() => v
                .trim()
                .parse()
                .with_context(|| format!("ROS_DOMAIN_ID={v}: expected a domain number (0–232)"))?,
            _ => 0,
        };
        let connect: Vec<String> = endpoints
            .split(',')
            .map(str::trim)
            .filter(|e| !e.is_empty())
            .map(str::to_string)
            .collect();
        for e in &connect {
            if !e.contains('/') {
                bail!("ros2://{endpoints}: '{e}' is not a zenoh endpoint (expected e.g. tcp/localhost:7447)");
            }
        }
        let config_file = self.zenoh_config.clone().or_else(|| {
            std::env::var_os("ZENOH_SESSION_CONFIG_URI")
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        });
        Ok(Ros2Options {
            connect: if connect.is_empty() {
                vec![DEFAULT_ROUTER.to_string()]
            } else {
                connect
            },
            listen: self.zenoh_listen.clone(),
            domain_id,
            config_file,
            ..Ros2Options::default()
        })
    }
}

/// The live topics of `run ros2://`: the bag topic flags where given, else the defaults
/// (those `--record-inputs` writes).
pub(crate) fn live_topics(args: &super::BagTopicArgs) -> deformstream::ros2::live::LiveTopics {
    let d = deformstream::ros2::live::LiveTopics::default();
    deformstream::ros2::live::LiveTopics {
        depth: args.depth_topic.clone().unwrap_or(d.depth),
        camera_info: args.camera_info_topic.clone().unwrap_or(d.camera_info),
        color: match args.color_topic.as_deref() {
            Some("none") => None,
            Some(t) => Some(t.to_string()),
            None => d.color,
        },
    }
}

/// The shipped default recording: next to the sources (works from a clone and from `cargo run`).
pub fn default_recording() -> PathBuf {
    let local = PathBuf::from("recordings/arms");
    if local.is_dir() {
        return local;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("recordings/arms")
}

/// Parses `--viewer MODE [ARG]`; `None` means no viewer.
fn viewer_target(
    args: &RunArgs,
    recording: &std::path::Path,
) -> anyhow::Result<Option<ViewerTarget>> {
    let default_rrd = || {
        let stem = recording
            .file_name()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "recording".into());
        PathBuf::from(format!("{stem}.rrd"))
    };
    let mode = args.viewer.first().map(String::as_str);
    let arg = args.viewer.get(1).cloned();
    Ok(Some(match mode {
        None => {
            let found = find_viewer_binary().is_some();
            if found && display_available() {
                ViewerTarget::Spawn
            } else {
                let path = default_rrd();
                let why = if found {
                    "no display for the viewer (DISPLAY and WAYLAND_DISPLAY are unset)"
                } else {
                    "no `rerun` viewer found (install: pip install rerun-sdk==0.36.3)"
                };
                eprintln!(
                    "{why}; saving {} — open it with `rerun {}`",
                    path.display(),
                    path.display()
                );
                ViewerTarget::Save(path)
            }
        }
        Some("spawn") => ViewerTarget::Spawn,
        Some("connect") => ViewerTarget::Connect(
            arg.unwrap_or_else(|| "rerun+http://127.0.0.1:9876/proxy".into()),
        ),
        Some("serve") => ViewerTarget::Serve {
            web_port: args.web_port,
            grpc_port: args.grpc_port,
        },
        Some("save") => ViewerTarget::Save(arg.map(PathBuf::from).unwrap_or_else(default_rrd)),
        Some("none") => return Ok(None),
        Some(other) => bail!(
            "--viewer: unknown mode '{other}' (expected spawn, connect [URL], serve, save [FILE.rrd] or none)"
        ),
    }))
}

/// Runs `deformstream run`.
pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let recording_path = args.recording.clone().unwrap_or_else(default_recording);
    let mut cfg = super::eval::base_config(args.config.as_deref())?;
    args.subject.apply(&mut cfg)?;
    if let Some(c) = &args.camera {
        cfg.camera = Some(c.clone());
    }
    let camera = cfg.camera.as_deref().map(super::camera_arg).transpose()?;
    let live_addr = recording_path
        .to_str()
        .and_then(|s| s.strip_prefix("tcp://"))
        .map(str::to_string);
    let ros2_endpoints = recording_path
        .to_str()
        .and_then(|s| s.strip_prefix("ros2://").or((s == "ros2:").then_some("")))
        .map(str::to_string);
    let publish_endpoints = match (&ros2_endpoints, &args.publish) {
        (Some(_), Some(_)) => {
            bail!("--publish: ros2:// input publishes its results already")
        }
        (None, Some(p)) => Some(
            p.strip_prefix("ros2://")
                .with_context(|| format!("--publish {p}: expected ros2://[ENDPOINT,…]"))?
                .to_string(),
        ),
        _ => None,
    };
    let ros2_node = match ros2_endpoints.as_ref().or(publish_endpoints.as_ref()) {
        Some(endpoints) => {
            let (node, unreached) = args.ros2.open(endpoints, 2)?;
            if let Some(why) = unreached {
                tracing::warn!("{why}; still trying");
            }
            Some(Arc::new(node))
        }
        None => None,
    };
    let recording = match (&live_addr, &ros2_endpoints) {
        (Some(_), _) | (_, Some(_)) => None,
        (None, None) => Some(open_recording(
            &recording_path,
            camera.as_ref(),
            &args.topics,
        )?),
    };
    let opts = PipelineOptions {
        start: args.start,
        max_frames: args.frames,
        looping: args.looping,
        realtime: args.realtime || cfg.pipeline.realtime,
        strict: args.strict || cfg.pipeline.strict,
        channel_capacity: cfg.pipeline.channel_capacity,
        preprocess: cfg.preprocess.clone(),
        register: Some(cfg.register.clone()),
        people: super::people_option(args.people)?,
    };
    // Several people change the layout of the files and topics (module docs of `export`
    // and `ros2::record`).
    let several = opts.people.is_some();
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::Relaxed) {
                eprintln!("second Ctrl-C: exiting now");
                std::process::exit(130);
            }
            eprintln!(
                "stopping: finishing the frames in flight and flushing (Ctrl-C again to quit now)"
            );
        });
    }
    let total = match (&recording, args.frames, args.looping) {
        (_, Some(n), _) => n as u64,
        (None, None, _) | (_, None, true) => 0,
        (Some(r), None, false) => r.frames.len().saturating_sub(args.start) as u64,
    };
    let name = recording_path.display().to_string();
    let viz = VizOptions {
        depth_image: cfg.viewer.depth_image && !args.no_images,
        rgb_image: cfg.viewer.rgb_image && !args.no_images,
        point_radius_m: cfg.viewer.point_radius_m,
        correspondence_colors: cfg.viewer.correspondence_colors,
        correspondence_lines: cfg.viewer.correspondence_lines,
    };
    let target = viewer_target(&args, &recording_path)?;
    let template = || {
        TemplateViz::shipped().context("--export/--record: the shipped body template does not load")
    };
    let topics = live_topics(&args.topics);
    let input = || match (&recording, &ros2_node) {
        (Some(r), _) => pipeline::Input::Recording(r),
        (None, Some(node)) => pipeline::Input::Live {
            source: pipeline::LiveSource::Ros2 {
                node,
                topics: topics.clone(),
                camera: camera.clone(),
            },
            queue: args.live_queue,
        },
        (None, None) => pipeline::Input::Live {
            source: pipeline::LiveSource::Tcp {
                addr: live_addr.clone().unwrap_or_default(),
                on_bound: Box::new(|a| {
                    eprintln!("listening for live frames on {a} (send with `deformstream send RECORDING --to {a}`)")
                }),
            },
            queue: args.live_queue,
        },
    };
    // Live ROS 2 input (or --publish): the results go out on the graph.
    let mut published = match &ros2_node {
        Some(node) => {
            let outlet = deformstream::ros2::live::LiveOutlet::new(node.clone());
            let outputs = deformstream::ros2::Topics {
                people: several,
                ..Default::default()
            };
            let sink = deformstream::ros2::live::Ros2Sink::new(outlet, template()?, outputs)
                .map_err(|e| anyhow::anyhow!("ROS 2 publishers: {e}"))?;
            let out =
                "/deformstream/scan, /deformstream/template, /deformstream/diagnostics and /tf";
            if recording.is_some() {
                eprintln!(
                    "ROS 2 node /deformstream: publishing {out} while {} replays",
                    recording_path.display()
                );
            } else {
                eprintln!(
                    "ROS 2 node /deformstream: listening to {} (intrinsics {}{}), publishing {out}",
                    topics.depth,
                    if camera.is_some() {
                        "from --camera".to_string()
                    } else {
                        topics.camera_info.clone()
                    },
                    topics
                        .color
                        .as_ref()
                        .map(|c| format!(", colour {c}"))
                        .unwrap_or_default()
                );
            }
            Some(sink)
        }
        None => None,
    };
    let mut export = match &args.export {
        Some(dir) => Some(ExportSink::create(dir, template()?, several)?),
        None => None,
    };
    // Recording over the bag being replayed would truncate a file that is read in place.
    if let (Some(out), Some(bag)) = (
        &args.record,
        recording.as_ref().and_then(|r| r.bag.as_ref()),
    ) {
        if bag.reads(out) {
            bail!(
                "--record {}: that is the bag being replayed; record into another file",
                out.display()
            );
        }
    }
    let mut record = match &args.record {
        Some(path) => Some(McapSink::create(
            path,
            template()?,
            deformstream::ros2::Topics {
                inputs: args.record_inputs,
                mesh: args.record_mesh,
                people: several,
            },
        )?),
        None => None,
    };
    let summary = match &target {
        Some(t) => {
            let viewer = RerunSink::open(t, &name, viz)?;
            let files = Tee(Tee(export.as_mut(), record.as_mut()), published.as_mut());
            let mut sink = super::progress::Progress::new(Tee(viewer, files), total);
            let s = pipeline::run(input(), &opts, &mut sink, stop)?;
            sink.finish();
            s
        }
        None => {
            let files = Tee(Tee(export.as_mut(), record.as_mut()), published.as_mut());
            let mut sink = super::progress::Progress::new(files, total);
            let s = pipeline::run(input(), &opts, &mut sink, stop)?;
            sink.finish();
            s
        }
    };
    print_summary(&summary);
    if let Some(sink) = &published {
        let failed = sink.outlet().failures();
        eprintln!(
            "published {} ROS 2 messages ({} registered frames){}",
            deformstream::ros2::Outlet::sent(sink.outlet()),
            sink.registered(),
            if failed > 0 {
                format!("; {failed} could not be sent")
            } else {
                String::new()
            }
        );
    }
    if let (Some(sink), Some(path)) = (record, &args.record) {
        let r = sink.finish()?;
        eprintln!(
            "recorded {} ROS 2 messages ({} registered frames) to {}",
            r.messages,
            r.registered,
            path.display()
        );
    }
    if let (Some(sink), Some(dir)) = (export, &args.export) {
        let r = sink.finish()?;
        let files = if several {
            "frames.jsonl, frame_N_person_ID.ply, frame_N_person_ID.npy"
        } else {
            "frames.jsonl, frame_N.ply, frame_N.npy"
        };
        eprintln!(
            "exported {} frames ({} registered) to {} ({files})",
            r.lines,
            r.registered,
            dir.display()
        );
    }
    if let Some(ViewerTarget::Save(p)) = &target {
        eprintln!(
            "saved {} — open it with `rerun {}`",
            p.display(),
            p.display()
        );
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("writing {}", p.display()))?;
    }
    // Nothing could be read at all: a failed run, not an empty success.
    if summary.frames_processed == 0 && summary.frames_skipped > 0 {
        let first = summary
            .skips
            .first()
            .map(|k| format!(" (first: frame {} {}: {})", k.index, k.name, k.reason))
            .unwrap_or_default();
        bail!(
            "no frame could be processed: all {} were skipped{first}",
            summary.frames_skipped
        );
    }
    Ok(())
}

/// Opens a recording and logs what it is.
pub fn open_recording(
    path: &std::path::Path,
    camera: Option<&deformstream::CameraConfig>,
    topics: &super::BagTopicArgs,
) -> anyhow::Result<deformstream::source::Recording> {
    let recording = deformstream::source::open_with(path, camera, &topics.topics())
        .with_context(|| format!("opening recording {}", path.display()))?;
    for w in &recording.warnings {
        tracing::warn!("{w}");
    }
    tracing::info!(
        "{}: {:?}, {} frames, {:.1} s, camera {}",
        recording.root.display(),
        recording.format,
        recording.frames.len(),
        recording.duration(),
        recording.camera.name
    );
    Ok(recording)
}

fn print_summary(s: &RunSummary) {
    eprintln!(
        "{} frames in {:.2} s ({:.1} fps){}; {} skipped, {} dropped (live), {} without a person; mean {:.0} scan points",
        s.frames_processed,
        s.wall_s,
        s.fps,
        if s.interrupted { ", interrupted" } else { "" },
        s.frames_skipped,
        s.frames_dropped,
        s.empty_scans,
        s.mean_scan_points
    );
    if s.live_senders_rejected > 0 {
        eprintln!(
            "{} live input(s) refused: TCP senders that broke the protocol or stalled, ROS 2 messages that did not decode (see the warnings above)",
            s.live_senders_rejected
        );
    }
    for (name, l) in [
        ("decode", &s.decode),
        ("preprocess", &s.preprocess),
        ("register", &s.register),
        ("end-to-end", &s.end_to_end),
        ("from stamp", &s.end_to_end_from_stamp),
    ] {
        if l.count == 0 {
            continue;
        }
        eprintln!(
            "  {name:<11} p50 {:7.2} ms  p95 {:7.2} ms  p99 {:7.2} ms",
            l.p50_ms, l.p95_ms, l.p99_ms
        );
    }
    if s.register.count > 0 {
        eprintln!(
            "  registration: {:.1} iterations per frame (p50), {} cold starts, {} re-detections, {} frames lost the track",
            s.register_iterations.p50_ms, s.cold_starts, s.redetections, s.lost_frames
        );
    }
    if let Some(h) = s.subject_height_m {
        eprintln!("  subject height {h:.3} m (the regularisers' reference)");
    }
    if s.frames_passed_over + s.searching_frames > 0 {
        eprintln!(
            "  keeping up: {} frames passed over for a newer one, {} went out unregistered while a cold start ran in the background",
            s.frames_passed_over, s.searching_frames
        );
    }
    if let Some(p) = &s.people {
        eprintln!("  people: {}", people_line(p));
    }
    eprintln!("  peak memory {:.0} MiB", s.peak_rss_mib);
}

/// One line on the identities of a several-people run.
pub fn people_line(p: &deformstream::pipeline::stats::PeopleSummary) -> String {
    let tracks: Vec<String> = p
        .tracks
        .iter()
        .map(|t| {
            format!(
                "#{} {} frames ({}–{}, median residual {:.1} mm)",
                t.id, t.frames, t.first_seq, t.last_seq, t.median_residual_mm
            )
        })
        .collect();
    format!(
        "{} identities, at most {} at once; {} re-identified, {} forgotten: {}",
        p.tracks.len(),
        p.most_at_once,
        p.reidentified,
        p.forgotten,
        if tracks.is_empty() {
            "none".to_string()
        } else {
            tracks.join(", ")
        }
    )
}
