//! `deformstream bench`: replay a recording through the whole pipeline as fast as possible,
//! without a viewer, and report throughput, latency per stage and memory (docs/design.md §9).

use anyhow::Context;
use deformstream::pipeline::stats::{LatencyRecorder, LatencySummary};
use deformstream::pipeline::{self, FrameOutput, FrameSink, LiveStats, PipelineOptions};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

/// Arguments of `deformstream bench`.
#[derive(clap::Args, Debug)]
#[command(
    after_help = "Replays lossless and unpaced (back-pressure only) with registration and \
correspondence on and no viewer, then prints frames per second over the whole replay, \
p50/p95/p99 latency end to end and per stage, iterations per frame and peak resident memory. \
Unpaced, frames queue in front of the slowest stage, so end-to-end latency includes that \
queueing; --realtime paces frames like the sensor and measures latency from each frame's \
release: the register stage then keeps up like a live node (it takes the newest frame and \
counts the ones it passes over; a cold start runs in the background while frames go out \
searching). The load average before and after is printed too: numbers taken on a busy machine are not comparable.\n\nEXAMPLES:\n  \
    deformstream bench                                   # recordings/arms, 3 passes\n  \
    deformstream bench recordings/step-turn --repeat 5 --json bench.json"
)]
pub struct BenchArgs {
    /// Recording to replay. Default: the shipped recording `recordings/arms`.
    pub recording: Option<PathBuf>,
    /// Replay the recording this many times back to back (a sustained figure; the track
    /// carries over between passes like a looping replay).
    #[arg(long, default_value_t = 3, value_name = "N")]
    pub repeat: usize,
    /// Process at most N frames in total (overrides --repeat).
    #[arg(long, value_name = "N")]
    pub frames: Option<usize>,
    /// Configuration file (TOML, see config/default.toml; presets: config/guided.toml,
    /// config/accurate.toml).
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub subject: super::SubjectArgs,
    /// Camera preset or file (overrides the recording's camera.toml).
    #[arg(long, value_name = "NAME|FILE")]
    pub camera: Option<String>,
    #[command(flatten)]
    pub topics: super::BagTopicArgs,
    /// Pace frames like the sensor instead of as fast as possible: end-to-end latency without
    /// the queueing an unpaced replay builds up in front of the slowest stage, and the
    /// register stage keeps up like a live node (newest frame first, cold starts in the
    /// background).
    #[arg(long)]
    pub realtime: bool,
    /// Write the figures as JSON to FILE (`-` = stdout).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Track up to N people at once, each with a registration and an identity of their own
    /// (kept through occlusions and crossings, for 3 s unseen). 1 tracks the one person in
    /// view, as before. With --realtime or live input a new person's cold start runs in the
    /// background (they show up about a second later, one person at a time).
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub people: usize,
}

/// Everything `bench` measured.
#[derive(Clone, Debug, Serialize)]
pub struct BenchReport {
    /// The recording.
    pub recording: String,
    /// Frames processed.
    pub frames: u64,
    /// Frames skipped (bad files).
    pub skipped: u64,
    /// Wall-clock seconds.
    pub wall_s: f64,
    /// Frames per second over the whole replay.
    pub fps: f64,
    /// Whether frames were paced like the sensor (`--realtime`).
    pub realtime: bool,
    /// Latency per stage and end to end, in pipeline order.
    pub latency: Vec<(String, LatencySummary)>,
    /// Registration iterations per frame (absent when the pipeline does not register).
    pub iterations: Option<IterationStats>,
    /// Frames per tracking state.
    pub states: Vec<(String, u64)>,
    /// How well the registered frames fit their scans (absent without registration).
    pub fit: Option<FitStats>,
    /// Frames that lost the track.
    pub lost_frames: u64,
    /// Cold starts.
    pub cold_starts: u64,
    /// Warm frames whose re-detection replaced the warm fit.
    pub redetections: u64,
    /// Frames the register stage passed over to keep up (`--realtime` only).
    pub passed_over: u64,
    /// Frames that went out unregistered while a cold start ran in the background
    /// (`--realtime` only).
    pub searching: u64,
    /// Mean scan points per frame.
    pub mean_scan_points: f64,
    /// Peak resident memory, MiB.
    pub peak_rss_mib: f64,
    /// Resident memory after the first 100 frames, MiB (0 in a shorter run).
    pub rss_settled_mib: f64,
    /// Resident memory at the end, MiB.
    pub rss_end_mib: f64,
    /// CPUs available to this process.
    pub cpus: usize,
    /// Several people (`--people N`): the identities of the run. The states, fit and
    /// iterations then count person-frames, the fps frames.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub people: Option<deformstream::pipeline::stats::PeopleSummary>,
    /// 1-minute load average before and after the run.
    pub load_before: f64,
    /// After.
    pub load_after: f64,
}

/// How well the registered frames fit their scans (no ground truth needed): what keeping up
/// costs in fit, paced against lossless.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct FitStats {
    /// Registered frames (searching ones have no fit).
    pub frames: usize,
    /// Mean share of scan points within the inlier distance.
    pub inlier_ratio_mean: f64,
    /// Median over the frames of each frame's median scan→model residual, mm.
    pub median_residual_mm_p50: f64,
    /// 95th percentile of the same, mm.
    pub median_residual_mm_p95: f64,
    /// Frames whose fit was poor (`quality.bad`).
    pub poor_frames: usize,
}

impl FitStats {
    fn of(fits: &[(f64, f64, bool)]) -> Option<Self> {
        if fits.is_empty() {
            return None;
        }
        let mut med: LatencyRecorder = LatencyRecorder::default();
        fits.iter().for_each(|f| med.push(f.1));
        let m = med.summary();
        Some(Self {
            frames: fits.len(),
            inlier_ratio_mean: fits.iter().map(|f| f.0).sum::<f64>() / fits.len() as f64,
            median_residual_mm_p50: m.p50_ms,
            median_residual_mm_p95: m.p95_ms,
            poor_frames: fits.iter().filter(|f| f.2).count(),
        })
    }
}

/// Iterations per frame.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct IterationStats {
    /// Mean.
    pub mean: f64,
    /// Median.
    pub p50: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Maximum.
    pub max: f64,
}

/// Counts frames per tracking state and times the parts of the register stage.
#[derive(Default)]
struct Collector {
    states: std::collections::BTreeMap<String, u64>,
    solve: LatencyRecorder,
    delta_u: LatencyRecorder,
    correspond: LatencyRecorder,
    /// Per registered frame: inlier ratio, median residual (mm), and whether it was poor.
    fits: Vec<(f64, f64, bool)>,
}

/// The collector behind a borrow, so the progress bar can wrap it and it survives the run.
struct Collect<'a>(&'a mut Collector);

impl FrameSink for Collect<'_> {
    fn frame(&mut self, out: &FrameOutput, _live: &LiveStats) {
        let people = out.people.iter().map(|p| &p.registration);
        for r in out.registration.iter().chain(people) {
            let st = r.state.map_or("None".to_string(), |s| format!("{s:?}"));
            *self.0.states.entry(st).or_default() += 1;
            if r.state == Some(deformstream::register::TrackState::Searching) {
                continue;
            }
            let q = &r.quality;
            self.0
                .fits
                .push((q.inlier_ratio as f64, q.median_mm as f64, q.bad));
            let t = &r.timings;
            self.0.solve.push(t.solve_ms as f64);
            self.0.delta_u.push(t.delta_u_ms as f64);
            self.0.correspond.push(t.correspond_ms as f64);
        }
    }
}

fn load_average() -> f64 {
    std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or(0.0)
}

/// Runs `deformstream bench`.
pub fn run(args: BenchArgs) -> anyhow::Result<()> {
    let path = args
        .recording
        .clone()
        .unwrap_or_else(super::run::default_recording);
    let mut cfg = super::eval::base_config(args.config.as_deref())?;
    args.subject.apply(&mut cfg)?;
    if let Some(c) = &args.camera {
        cfg.camera = Some(c.clone());
    }
    let camera = cfg.camera.as_deref().map(super::camera_arg).transpose()?;
    let recording = super::run::open_recording(&path, camera.as_ref(), &args.topics)?;
    let total = args
        .frames
        .unwrap_or(recording.frames.len() * args.repeat.max(1));
    let opts = PipelineOptions {
        start: 0,
        max_frames: Some(total),
        looping: true,
        realtime: args.realtime,
        strict: false,
        channel_capacity: cfg.pipeline.channel_capacity,
        preprocess: cfg.preprocess.clone(),
        register: Some(cfg.register.clone()),
        people: super::people_option(args.people)?,
    };
    let load_before = load_average();
    let mut c = Collector::default();
    let mut sink = super::progress::Progress::new(Collect(&mut c), total as u64);
    let summary = pipeline::run_recording(
        &recording,
        &opts,
        &mut sink,
        Arc::new(AtomicBool::new(false)),
    )
    .with_context(|| format!("replaying {}", path.display()))?;
    sink.finish();
    drop(sink);
    let load_after = load_average();
    let mut latency = vec![
        ("decode".to_string(), summary.decode),
        ("preprocess".to_string(), summary.preprocess),
    ];
    if summary.register.count > 0 {
        latency.push(("register".to_string(), summary.register));
        // Its parts: the latent and pose solve of warm frames (re-detections included), the
        // δU polish, dense correspondence and quality; then whole cold starts (in the
        // background with --realtime, so not part of a frame's register time there).
        for (name, l) in [
            ("register.solve", c.solve.summary()),
            ("register.delta_u", c.delta_u.summary()),
            ("register.correspond", c.correspond.summary()),
            ("register.cold_start", summary.cold_start),
        ] {
            if l.count > 0 {
                latency.push((name.to_string(), l));
            }
        }
    }
    latency.push(("end_to_end".to_string(), summary.end_to_end));
    let it = summary.register_iterations;
    let iterations = (it.count > 0).then_some(IterationStats {
        mean: it.mean_ms,
        p50: it.p50_ms,
        p95: it.p95_ms,
        max: it.max_ms,
    });
    let report = BenchReport {
        recording: path.display().to_string(),
        frames: summary.frames_processed,
        skipped: summary.frames_skipped,
        wall_s: summary.wall_s,
        fps: summary.fps,
        realtime: args.realtime,
        latency,
        iterations,
        states: std::mem::take(&mut c.states).into_iter().collect(),
        fit: FitStats::of(&c.fits),
        lost_frames: summary.lost_frames,
        cold_starts: summary.cold_starts,
        redetections: summary.redetections,
        passed_over: summary.frames_passed_over,
        searching: summary.searching_frames,
        mean_scan_points: summary.mean_scan_points,
        peak_rss_mib: summary.peak_rss_mib,
        rss_settled_mib: summary.rss_settled_mib,
        rss_end_mib: summary.rss_end_mib,
        cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
        people: summary.people.clone(),
        load_before,
        load_after,
    };
    let json_stdout = args.json.as_deref().is_some_and(|p| p.as_os_str() == "-");
    let text = format_report(&report);
    if json_stdout {
        eprint!("{text}");
    } else {
        out!("{text}");
    }
    if let Some(p) = &args.json {
        let j = serde_json::to_string_pretty(&report)?;
        if json_stdout {
            outln!("{j}");
        } else {
            std::fs::write(p, j).with_context(|| format!("writing {}", p.display()))?;
            eprintln!("wrote {}", p.display());
        }
    }
    Ok(())
}

fn format_report(r: &BenchReport) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{}: {} frames in {:.2} s = {:.1} fps{} ({} skipped), {:.0} scan points per frame",
        r.recording,
        r.frames,
        r.wall_s,
        r.fps,
        if r.realtime {
            ", paced like the sensor"
        } else {
            ""
        },
        r.skipped,
        r.mean_scan_points
    );
    let _ = writeln!(
        s,
        "  {:<13} {:>9} {:>9} {:>9} {:>9}",
        "stage", "p50 ms", "p95 ms", "p99 ms", "max ms"
    );
    for (name, l) in &r.latency {
        // Parts of a stage (`register.solve`) are indented under it.
        let name = match name.split_once('.') {
            Some((_, part)) => format!("  {part}"),
            None => name.clone(),
        };
        let _ = writeln!(
            s,
            "  {name:<13} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
            l.p50_ms, l.p95_ms, l.p99_ms, l.max_ms
        );
    }
    match &r.iterations {
        Some(i) => {
            let _ = writeln!(
                s,
                "  iterations per frame: mean {:.1}, p50 {:.0}, p95 {:.0}, max {:.0}",
                i.mean, i.p50, i.p95, i.max
            );
        }
        None => {
            let _ = writeln!(s, "  no registration in this pipeline");
        }
    }
    if !r.states.is_empty() {
        let st: Vec<String> = r.states.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let _ = writeln!(
            s,
            "  tracking states: {} ({} lost, {} cold starts, {} re-detections)",
            st.join(", "),
            r.lost_frames,
            r.cold_starts,
            r.redetections
        );
    }
    if let Some(f) = &r.fit {
        let _ = writeln!(
            s,
            "  fit: inlier ratio {:.3} (mean), median residual {:.1} mm (p50 over frames, p95 {:.1}), {} poor frames of {}",
            f.inlier_ratio_mean, f.median_residual_mm_p50, f.median_residual_mm_p95, f.poor_frames, f.frames
        );
    }
    if let Some(p) = &r.people {
        let _ = writeln!(s, "  people: {}", super::run::people_line(p));
    }
    if r.realtime {
        let _ = writeln!(
            s,
            "  keeping up: {} frames passed over for a newer one, {} went out searching (cold start in the background)",
            r.passed_over, r.searching
        );
    }
    let growth = if r.rss_settled_mib > 0.0 {
        format!(
            " (resident {:.0} MiB after 100 frames, {:.0} MiB at the end: {:+.1} %)",
            r.rss_settled_mib,
            r.rss_end_mib,
            100.0 * (r.rss_end_mib / r.rss_settled_mib - 1.0)
        )
    } else {
        String::new()
    };
    let _ = writeln!(
        s,
        "  peak memory {:.0} MiB{growth}; {} CPUs, load average {:.2} before, {:.2} after",
        r.peak_rss_mib, r.cpus, r.load_before, r.load_after
    );
    s
}
