//! The streaming pipeline (docs/design.md §1): each stage on its own thread, joined by bounded
//! crossbeam channels. Replay is lossless (back-pressure); per-stage timings travel with each
//! frame; a frame that fails to decode or preprocess is a counted, logged skip (fatal with
//! `strict`); a stop flag (Ctrl-C) ends the source and lets the stages drain, so sinks flush.
//!
//! ```text
//! source ──▶ decode ──▶ preprocess ──▶ register ──▶ sink (calling thread)
//! ```
//!
//! The register stage runs when [`PipelineOptions::register`] is set (or a registrar is
//! handed to [`run_with_registrar`]); it reuses its buffers from frame to frame and puts a
//! [`RegistrationResult`] into every [`FrameOutput`].
//!
//! Paced (`realtime`) and live input must keep up with the sensor, so there the register
//! stage never lets a frame wait behind a slow one: when it is free it takes the newest frame
//! and passes over the older ones (counted), and a cold start runs on a second registrar in
//! the background while the frames after it go out unregistered
//! ([`TrackState::Searching`]); the track warm-starts from the cold start's result as soon
//! as it is done. Re-detections run there too, while the warm track goes on.

pub mod channel;
pub mod stats;

use crate::camera::Intrinsics;
use crate::frame::Frame;
use crate::people::{IdentityEvent, PeopleConfig, PeopleTracker};
use crate::preprocess::{PreprocessConfig, Preprocessor, Scan};
use crate::register::{RegisterConfig, Registrar, RegistrationResult, TrackSnapshot, TrackState};
use crate::source::{self, FrameRef, Recording};
use crossbeam_channel::{bounded, Receiver, Sender};
use serde::Serialize;
use stats::{LatencyRecorder, LatencySummary};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// How a replay runs.
#[derive(Clone, Debug)]
pub struct PipelineOptions {
    /// First frame of the recording to use.
    pub start: usize,
    /// Stop after this many frames in total (over all loops); `None` = whole recording.
    pub max_frames: Option<usize>,
    /// Start again at `start` after the last frame.
    pub looping: bool,
    /// Pace frames by their timestamps instead of as fast as possible.
    pub realtime: bool,
    /// A bad frame stops the run with an error instead of being skipped.
    pub strict: bool,
    /// Capacity of each inter-stage channel (frames).
    pub channel_capacity: usize,
    /// Preprocessing parameters.
    pub preprocess: PreprocessConfig,
    /// Registration parameters; `None` runs without the register stage. [`run`] builds the
    /// registrar on the shipped template and default model.
    pub register: Option<RegisterConfig>,
    /// Several people: every person in view gets a track of their own
    /// ([`crate::people`]); `None` tracks one person. Needs the register stage.
    pub people: Option<PeopleConfig>,
}

impl Default for PipelineOptions {
    fn default() -> Self {
        Self {
            start: 0,
            max_frames: None,
            looping: false,
            realtime: false,
            strict: false,
            channel_capacity: 4,
            preprocess: PreprocessConfig::default(),
            register: None,
            people: None,
        }
    }
}

/// Milliseconds spent on one frame, per stage.
#[derive(Clone, Copy, Debug, Default, Serialize)]
pub struct StageTimings {
    /// Reading + decoding the files.
    pub decode_ms: f64,
    /// Back-projection, floor removal, segmentation, downsampling, normals.
    pub preprocess_ms: f64,
    /// Registration and dense correspondence (0 without the register stage).
    pub register_ms: f64,
    /// From leaving the source to reaching the sink (includes queueing).
    pub end_to_end_ms: f64,
}

impl StageTimings {
    fn ms_since(t: Instant) -> f64 {
        t.elapsed().as_secs_f64() * 1e3
    }
}

/// Everything the pipeline produced for one frame.
pub struct FrameOutput {
    /// Output sequence number (keeps increasing over loops): the `frame` timeline.
    pub seq: u64,
    /// Sensor time in seconds (shifted by whole recording lengths when looping).
    pub sensor_time: f64,
    /// The decoded frame.
    pub frame: Frame,
    /// The segmented, downsampled scan.
    pub scan: Scan,
    /// The registration of this frame (`None` without the register stage).
    pub registration: Option<RegistrationResult>,
    /// Per-stage timings.
    pub timings: StageTimings,
    /// When the frame arrived: the source released it into the pipeline (replay) or its last
    /// byte was read (live input).
    pub released: Instant,
    /// Frames the register stage passed over right before this one, to take this newer one
    /// (paced and live input only; always 0 in a lossless replay).
    pub passed_over: u64,
    /// A cold start made in the background on an earlier frame finished just before this
    /// frame, whose registration warm-started from it: how long it took, milliseconds.
    pub background_cold_ms: Option<f64>,
    /// With several people tracked ([`PipelineOptions::people`]): each tracked person's
    /// scan and registration, by id (`scan` then holds only the frame's figures and
    /// `registration` is `None`). Empty when one person is tracked.
    pub people: Vec<PersonOutput>,
    /// New, re-identified and forgotten tracks of this frame (several people only).
    pub identity_events: Vec<IdentityEvent>,
}

/// One tracked person of a frame (several people).
#[derive(Clone, Debug)]
pub struct PersonOutput {
    /// The track's id, unique over the run.
    pub id: u32,
    /// The person's scan.
    pub scan: Scan,
    /// Its registration.
    pub registration: RegistrationResult,
}

/// A frame that was not processed, and why.
#[derive(Clone, Debug, Serialize)]
pub struct SkippedFrame {
    /// Index in the recording.
    pub index: usize,
    /// The file.
    pub name: String,
    /// The error message.
    pub reason: String,
}

/// Rolling numbers a sink may show while the run goes on.
#[derive(Clone, Copy, Debug, Default)]
pub struct LiveStats {
    /// Frames per second over the last second of output.
    pub fps: f64,
    /// Frames skipped so far.
    pub skipped: u64,
    /// Frames whose scan held no person so far.
    pub empty_scans: u64,
    /// Frames the register stage passed over so far to keep up (paced and live input).
    pub passed_over: u64,
}

/// Receives the pipeline's output on the calling thread.
pub trait FrameSink {
    /// Called once per processed frame, in order.
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats);
    /// Called once per skipped frame.
    fn skipped(&mut self, _skip: &SkippedFrame) {}
}

/// Two sinks fed the same frames, the first before the second (the viewer and an export).
pub struct Tee<A, B>(pub A, pub B);

impl<A: FrameSink, B: FrameSink> FrameSink for Tee<A, B> {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        self.0.frame(out, live);
        self.1.frame(out, live);
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        self.0.skipped(skip);
        self.1.skipped(skip);
    }
}

/// A sink that may be absent.
impl<S: FrameSink> FrameSink for Option<S> {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        if let Some(s) = self {
            s.frame(out, live);
        }
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        if let Some(s) = self {
            s.skipped(skip);
        }
    }
}

/// A borrowed sink (to use it again after the run).
impl<S: FrameSink + ?Sized> FrameSink for &mut S {
    fn frame(&mut self, out: &FrameOutput, live: &LiveStats) {
        (**self).frame(out, live);
    }

    fn skipped(&mut self, skip: &SkippedFrame) {
        (**self).skipped(skip);
    }
}

/// A sink that ignores everything (benchmarks, `--viewer none`).
pub struct NullSink;

impl FrameSink for NullSink {
    fn frame(&mut self, _out: &FrameOutput, _live: &LiveStats) {}
}

/// Frames after which a run's memory counts as settled (buffers grown, caches filled): the
/// reference of [`RunSummary::rss_end_mib`].
pub const RSS_SETTLED_AFTER: u64 = 100;

/// What a run did, for the closing summary and `--json`.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RunSummary {
    /// Frames handed to the decoder.
    pub frames_read: u64,
    /// Frames that reached the sink.
    pub frames_processed: u64,
    /// Frames skipped because of errors.
    pub frames_skipped: u64,
    /// Live frames dropped because the pipeline was behind (drop-oldest).
    pub frames_dropped: u64,
    /// Frames the register stage passed over to take a newer one (paced and live input: a
    /// frame never waits behind a slow one). They do not reach the sink.
    pub frames_passed_over: u64,
    /// Frames that went out unregistered while a cold start ran in the background.
    pub searching_frames: u64,
    /// Live input refused: TCP senders dropped for breaking the protocol or stalling
    /// mid-frame; ROS 2 messages that did not decode into a frame (each logged).
    pub live_senders_rejected: u64,
    /// Processed frames with no person in the scan.
    pub empty_scans: u64,
    /// The first skipped frames (at most 50) with reasons.
    pub skips: Vec<SkippedFrame>,
    /// Whether the run was stopped early (Ctrl-C).
    pub interrupted: bool,
    /// Wall-clock duration, seconds.
    pub wall_s: f64,
    /// Processed frames per wall-clock second.
    pub fps: f64,
    /// Decode latency.
    pub decode: LatencySummary,
    /// Preprocess latency.
    pub preprocess: LatencySummary,
    /// Register latency (zeros without the register stage; frames that went out searching
    /// are not in it).
    pub register: LatencySummary,
    /// Cold starts, whole (each frame's or, with paced and live input, the background's).
    pub cold_start: LatencySummary,
    /// Registration iterations (energy evaluations) per frame.
    pub register_iterations: LatencySummary,
    /// Frames whose registration lost the track.
    pub lost_frames: u64,
    /// Frames registered from a cold start.
    pub cold_starts: u64,
    /// Warm frames whose re-detection replaced the warm fit.
    pub redetections: u64,
    /// Source-to-sink latency.
    pub end_to_end: LatencySummary,
    /// Live input whose frames carry wall-clock stamps (Unix seconds, as a camera driver or
    /// `send --stamp-now` stamps them): from the stamp to the frame's output, milliseconds.
    /// It holds what the sensor and the link add before the frame arrives; empty otherwise.
    pub end_to_end_from_stamp: LatencySummary,
    /// Mean number of scan points per processed frame.
    pub mean_scan_points: f64,
    /// Peak resident memory of the process, MiB (Linux; 0 elsewhere).
    pub peak_rss_mib: f64,
    /// Resident memory once the run has settled (after its first [`RSS_SETTLED_AFTER`]
    /// frames; 0 in a shorter run), MiB.
    pub rss_settled_mib: f64,
    /// Resident memory at the end of the run, MiB: against `rss_settled_mib`, what a long
    /// run grew by.
    pub rss_end_mib: f64,
    /// The subject's height the last registered frame measured against (given, or the
    /// estimate: `register.subject_height_m`), metres; none: the template's.
    pub subject_height_m: Option<f32>,
    /// With several people tracked: every identity of the run and the identity changes.
    /// (`mean_scan_points` then counts every person's points.)
    #[serde(skip_serializing_if = "Option::is_none")]
    pub people: Option<stats::PeopleSummary>,
}

/// Errors that end a run.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// `strict` was set and a frame failed.
    #[error("frame {index} ({name}): {reason} (strict mode: stopping)")]
    Strict {
        /// Index in the recording.
        index: usize,
        /// The file.
        name: String,
        /// The error message.
        reason: String,
    },
    /// The options select no frames.
    #[error("{0}")]
    NoFrames(String),
    /// The live source failed (e.g. the port is taken).
    #[error("live source: {0}")]
    Live(String),
    /// The register stage could not be set up (model or basis).
    #[error("register stage: {0}")]
    Register(String),
    /// A stage thread panicked (a bug, reported rather than propagated).
    #[error("the {0} stage stopped unexpectedly")]
    StagePanicked(&'static str),
}

struct Job {
    seq: u64,
    sensor_time: f64,
    frame: FrameRef,
    sent: Instant,
}

struct Decoded {
    job: Job,
    frame: Frame,
    decode_ms: f64,
}

impl Decoded {
    /// The frame's output with its `scan`, before registration.
    fn into_output(self, scan: Scan, preprocess_ms: f64) -> FrameOutput {
        FrameOutput {
            seq: self.job.seq,
            sensor_time: self.job.sensor_time,
            timings: StageTimings {
                decode_ms: self.decode_ms,
                preprocess_ms,
                register_ms: 0.0,
                end_to_end_ms: 0.0,
            },
            registration: None,
            released: self.job.sent,
            passed_over: 0,
            background_cold_ms: None,
            frame: self.frame,
            scan,
            people: Vec::new(),
            identity_events: Vec::new(),
        }
    }

    /// The frame skipped because preprocessing failed with `e`.
    fn skipped(&self, e: &crate::preprocess::PreprocessError) -> SkippedFrame {
        SkippedFrame {
            index: self.frame.index,
            name: self.frame.name.clone(),
            reason: e.to_string(),
        }
    }
}

enum Msg<T> {
    Item(T),
    Skipped(SkippedFrame),
}

/// What feeds the pipeline.
pub enum Input<'a> {
    /// Replay of a recording: lossless, back-pressure.
    Recording(&'a Recording),
    /// Live frames: the newest `queue` frames are kept, older ones dropped and counted.
    Live {
        /// Where they come from.
        source: LiveSource<'a>,
        /// Frames the drop-oldest queue keeps.
        queue: usize,
    },
}

/// Where live frames come from.
pub enum LiveSource<'a> {
    /// The project's TCP protocol ([`crate::live::protocol`]).
    Tcp {
        /// Address to listen on, e.g. `0.0.0.0:7000`.
        addr: String,
        /// Called with the bound address once listening (useful with port 0).
        on_bound: Box<dyn FnOnce(std::net::SocketAddr) + Send + 'a>,
    },
    /// ROS 2 topics (rmw_zenoh); bad messages count as rejected.
    Ros2 {
        /// The node, which the results may also be published on.
        node: &'a crate::ros2::live::Ros2Node,
        /// The topics it listens to.
        topics: crate::ros2::live::LiveTopics,
        /// Intrinsics that override the `CameraInfo` topic.
        camera: Option<crate::camera::CameraConfig>,
    },
}

/// Replays `recording` through decode and preprocess into `sink`. `stop` ends it early
/// (set it from a Ctrl-C handler); the frames already in flight still reach the sink.
pub fn run_recording(
    recording: &Recording,
    opts: &PipelineOptions,
    sink: &mut dyn FrameSink,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, PipelineError> {
    run(Input::Recording(recording), opts, sink, stop)
}

/// Runs the pipeline from any input into `sink` until the input ends or `stop` is set.
pub fn run(
    input: Input<'_>,
    opts: &PipelineOptions,
    sink: &mut dyn FrameSink,
    stop: Arc<AtomicBool>,
) -> Result<RunSummary, PipelineError> {
    let registrar = match &opts.register {
        Some(cfg) => Some(
            Registrar::with_configured_model(cfg.clone())
                .map_err(|e| PipelineError::Register(e.to_string()))?,
        ),
        None => None,
    };
    run_with_registrar(input, opts, sink, stop, registrar)
}

/// [`run`] with a registrar built by the caller (another model or basis); `None` runs without
/// the register stage whatever `opts.register` says.
pub fn run_with_registrar(
    input: Input<'_>,
    opts: &PipelineOptions,
    sink: &mut dyn FrameSink,
    stop: Arc<AtomicBool>,
    registrar: Option<Registrar>,
) -> Result<RunSummary, PipelineError> {
    if let Input::Recording(recording) = &input {
        if recording
            .frames
            .get(opts.start..)
            .is_none_or(|f| f.is_empty())
        {
            return Err(PipelineError::NoFrames(format!(
                "{}: --start {} leaves no frames (the recording has {})",
                recording.root.display(),
                opts.start,
                recording.frames.len()
            )));
        }
    }
    let cap = opts.channel_capacity.max(1);
    let (dec_tx, dec_rx) = bounded::<Msg<Decoded>>(cap);
    let (out_tx, out_rx) = bounded::<Msg<FrameOutput>>(cap);
    let started = Instant::now();
    let dropped = Arc::new(std::sync::atomic::AtomicU64::new(0));
    let rejected = std::sync::atomic::AtomicU64::new(0);
    // Paced and live input keep up with the sensor: the register stage takes the newest frame.
    let live_input = matches!(input, Input::Live { .. });
    let keep_up = opts.realtime || live_input;

    std::thread::scope(|s| {
        let mut handles = Vec::new();
        let spawn_err = |_| PipelineError::StagePanicked("spawn");
        let read_count: Box<dyn FnOnce() -> Result<u64, PipelineError> + '_> = match input {
            Input::Recording(recording) => {
                let frames = &recording.frames[opts.start..];
                let (job_tx, job_rx) = bounded::<Job>(cap);
                let stop = &stop;
                let source = std::thread::Builder::new()
                    .name("source".into())
                    .spawn_scoped(s, move || feed(frames, opts, job_tx, stop, started))
                    .map_err(spawn_err)?;
                handles.push((
                    "decode",
                    std::thread::Builder::new()
                        .name("decode".into())
                        .spawn_scoped(s, move || decode_stage(recording, job_rx, dec_tx))
                        .map_err(spawn_err)?,
                ));
                Box::new(move || {
                    source
                        .join()
                        .map_err(|_| PipelineError::StagePanicked("source"))
                })
            }
            Input::Live { source, queue } => {
                let (q_tx, q_rx) = bounded::<(Frame, Instant)>(queue.max(1));
                let q_tx = channel::DropOldestSender::new(q_tx, q_rx.clone());
                let counter = q_tx.drop_counter();
                let stop = &stop;
                let rejected = &rejected;
                let max = opts.max_frames;
                let net = std::thread::Builder::new()
                    .name("live".into())
                    .spawn_scoped(s, move || match source {
                        LiveSource::Tcp { addr, on_bound } => {
                            crate::live::serve(&addr, q_tx, stop, max, rejected, on_bound)
                                .map_err(|e| e.to_string())
                        }
                        LiveSource::Ros2 {
                            node,
                            topics,
                            camera,
                        } => node
                            .listen(&topics, camera.as_ref(), q_tx, stop, max, rejected)
                            .map_err(|e| e.to_string()),
                    })
                    .map_err(spawn_err)?;
                handles.push((
                    "live",
                    std::thread::Builder::new()
                        .name("live-queue".into())
                        .spawn_scoped(s, move || {
                            for (seq, (frame, arrived)) in (0u64..).zip(q_rx) {
                                let job = Job {
                                    seq,
                                    sensor_time: frame.timestamp,
                                    frame: FrameRef {
                                        index: frame.index,
                                        timestamp: frame.timestamp,
                                        path: frame.name.clone().into(),
                                        rgb_path: None,
                                    },
                                    sent: arrived,
                                };
                                let d = Decoded {
                                    job,
                                    frame,
                                    decode_ms: 0.0,
                                };
                                if dec_tx.send(Msg::Item(d)).is_err() {
                                    break;
                                }
                            }
                        })
                        .map_err(spawn_err)?,
                ));
                let dropped = dropped.clone();
                Box::new(move || {
                    let r = net
                        .join()
                        .map_err(|_| PipelineError::StagePanicked("live"))?;
                    dropped.store(counter.load(Ordering::Relaxed), Ordering::Relaxed);
                    r.map_err(PipelineError::Live)
                })
            }
        };
        match (registrar, &opts.people) {
            (Some(registrar), Some(people)) => {
                let tracker = PeopleTracker::new(people.clone(), registrar)
                    .map_err(PipelineError::Register)?;
                let max = people.max_people;
                handles.push((
                    "people",
                    std::thread::Builder::new()
                        .name("people".into())
                        .spawn_scoped(s, move || {
                            people_stage(&opts.preprocess, tracker, (max, keep_up), dec_rx, out_tx)
                        })
                        .map_err(spawn_err)?,
                ));
            }
            (Some(registrar), None) => {
                let (pre_tx, pre_rx) = bounded::<Msg<FrameOutput>>(cap);
                handles.push((
                    "preprocess",
                    std::thread::Builder::new()
                        .name("preprocess".into())
                        .spawn_scoped(s, || preprocess_stage(&opts.preprocess, dec_rx, pre_tx))
                        .map_err(spawn_err)?,
                ));
                handles.push((
                    "register",
                    std::thread::Builder::new()
                        .name("register".into())
                        .spawn_scoped(s, move || {
                            if keep_up {
                                register_stage_keeping_up(registrar, pre_rx, out_tx)
                            } else {
                                register_stage(registrar, pre_rx, out_tx)
                            }
                        })
                        .map_err(spawn_err)?,
                ));
            }
            (None, _) => handles.push((
                "preprocess",
                std::thread::Builder::new()
                    .name("preprocess".into())
                    .spawn_scoped(s, || preprocess_stage(&opts.preprocess, dec_rx, out_tx))
                    .map_err(spawn_err)?,
            )),
        }
        let summary = drain(out_rx, opts, sink, &stop, started, live_input);
        let read = read_count();
        for (name, h) in handles {
            h.join().map_err(|_| PipelineError::StagePanicked(name))?;
        }
        let read = read?;
        summary.map(|mut s| {
            s.frames_read = read;
            s.frames_dropped = dropped.load(Ordering::Relaxed);
            s.live_senders_rejected = rejected.load(Ordering::Relaxed);
            s
        })
    })
}

/// The longest wait between two frames of a paced (`--realtime`) replay, seconds.
pub const MAX_PACED_GAP_S: f64 = 2.0;

/// The source stage: hands out frame references in order, paced or as fast as possible.
fn feed(
    frames: &[FrameRef],
    opts: &PipelineOptions,
    tx: Sender<Job>,
    stop: &AtomicBool,
    started: Instant,
) -> u64 {
    // Each frame's time from the first, with every gap capped at MAX_PACED_GAP_S: a wrong
    // timestamp (or a pause in the recording) must not stall a paced replay for hours.
    let mut sched = Vec::with_capacity(frames.len());
    let mut t = 0.0f64;
    for (i, fr) in frames.iter().enumerate() {
        if i > 0 {
            let gap = fr.timestamp - frames[i - 1].timestamp;
            if opts.realtime && gap > MAX_PACED_GAP_S {
                tracing::warn!(
                    "frame {} ({}): {gap:.1} s after the previous frame; paced replay waits {MAX_PACED_GAP_S} s",
                    fr.index,
                    fr.path.display()
                );
            }
            t += gap.clamp(0.0, MAX_PACED_GAP_S);
        }
        sched.push(t);
    }
    // One loop lasts the recording's span plus one mean frame period.
    let period = if frames.len() > 1 {
        t / (frames.len() - 1) as f64
    } else {
        1.0 / 30.0
    };
    let loop_len = t + period;
    let mut seq = 0u64;
    let mut lap = 0u64;
    'outer: loop {
        for (fr, &at) in frames.iter().zip(&sched) {
            if stop.load(Ordering::Relaxed) || opts.max_frames.is_some_and(|m| seq >= m as u64) {
                break 'outer;
            }
            let rel = at + lap as f64 * loop_len;
            if opts.realtime {
                let due = started + Duration::from_secs_f64(rel.max(0.0));
                // Sleep in short slices so Ctrl-C stays responsive on long gaps.
                while let Some(wait) = due.checked_duration_since(Instant::now()) {
                    if stop.load(Ordering::Relaxed) {
                        break 'outer;
                    }
                    std::thread::sleep(wait.min(Duration::from_millis(50)));
                }
            }
            let job = Job {
                seq,
                sensor_time: fr.timestamp + lap as f64 * loop_len,
                frame: fr.clone(),
                sent: Instant::now(),
            };
            if tx.send(job).is_err() {
                break 'outer;
            }
            seq += 1;
        }
        if !opts.looping {
            break;
        }
        lap += 1;
    }
    seq
}

fn decode_stage(recording: &Recording, rx: Receiver<Job>, tx: Sender<Msg<Decoded>>) {
    for job in rx {
        let t = Instant::now();
        let msg = match source::decode(&job.frame, recording) {
            Ok(mut frame) => {
                frame.index = job.frame.index;
                Msg::Item(Decoded {
                    decode_ms: StageTimings::ms_since(t),
                    job,
                    frame,
                })
            }
            Err(e) => Msg::Skipped(SkippedFrame {
                index: job.frame.index,
                name: job.frame.path.display().to_string(),
                reason: e.to_string(),
            }),
        };
        if tx.send(msg).is_err() {
            break;
        }
    }
}

fn preprocess_stage(
    cfg: &PreprocessConfig,
    rx: Receiver<Msg<Decoded>>,
    tx: Sender<Msg<FrameOutput>>,
) {
    let mut pre = Preprocessor::new(cfg.clone());
    for msg in rx {
        let out = match msg {
            Msg::Skipped(s) => Msg::Skipped(s),
            Msg::Item(d) => {
                let t = Instant::now();
                match pre.process(&d.frame) {
                    Ok(scan) => {
                        let preprocess_ms = StageTimings::ms_since(t);
                        Msg::Item(d.into_output(scan, preprocess_ms))
                    }
                    Err(e) => Msg::Skipped(d.skipped(&e)),
                }
            }
        };
        if tx.send(out).is_err() {
            break;
        }
    }
}

/// Preprocess and register in one stage when several people are tracked: the tracks'
/// predictions seed the next frame's segmentation, so the two steps take turns.
///
/// With paced and live input (`keep_up`) a frame never waits behind a slow one: the stage
/// takes the newest frame that has arrived (the older ones are passed over and counted), and
/// a new person's cold start runs in the background ([`PeopleTracker::set_background`]).
fn people_stage(
    pre_cfg: &PreprocessConfig,
    mut tracker: PeopleTracker,
    (max_people, keep_up): (usize, bool),
    rx: Receiver<Msg<Decoded>>,
    tx: Sender<Msg<FrameOutput>>,
) {
    let mut pre = Preprocessor::new(pre_cfg.clone());
    let mut scans = Vec::new();
    tracker.set_background(keep_up);
    let mut passed_over = 0u64;
    while let Ok(first) = rx.recv() {
        let Ok(newest) = newest_of(first, &rx, keep_up, &tx, &mut passed_over) else {
            return;
        };
        let Some(d) = newest else { continue };
        let out = {
            let t = Instant::now();
            let seeds = tracker.seeds(d.job.sensor_time);
            match pre.process_people_into(&d.frame, max_people, &seeds, &mut scans) {
                Ok(view) => {
                    let preprocess_ms = StageTimings::ms_since(t);
                    let t = Instant::now();
                    let camera = d.frame.camera.intrinsics;
                    let tracked = tracker.update(d.job.sensor_time, &mut scans, &camera);
                    let people = tracked
                        .people
                        .into_iter()
                        .map(|p| PersonOutput {
                            id: p.id,
                            scan: std::mem::take(&mut scans[p.scan]),
                            registration: p.registration,
                        })
                        .collect();
                    let register_ms = StageTimings::ms_since(t);
                    let background_cold_ms = tracked.background_cold_ms;
                    let scan = Scan {
                        stats: view.stats,
                        floor: view.floor,
                        ..Scan::default()
                    };
                    let mut out = d.into_output(scan, preprocess_ms);
                    out.timings.register_ms = register_ms;
                    out.passed_over = std::mem::take(&mut passed_over);
                    out.background_cold_ms = background_cold_ms;
                    out.people = people;
                    out.identity_events = tracked.events;
                    Msg::Item(out)
                }
                Err(e) => Msg::Skipped(d.skipped(&e)),
            }
        };
        if tx.send(out).is_err() {
            break;
        }
    }
}

/// The newest item among `first` and, with `more`, all that already waits in `rx`: what a
/// stage that keeps up works on. Skipped frames go on to `tx` at once; the items passed over
/// are counted into `passed_over`. `Err` when the sink has gone.
fn newest_of<T>(
    first: Msg<T>,
    rx: &Receiver<Msg<T>>,
    more: bool,
    tx: &Sender<Msg<FrameOutput>>,
    passed_over: &mut u64,
) -> Result<Option<T>, ()> {
    let mut newest = None;
    let waiting = more.then(|| rx.try_iter()).into_iter().flatten();
    for msg in std::iter::once(first).chain(waiting) {
        match msg {
            Msg::Skipped(skip) => tx.send(Msg::Skipped(skip)).map_err(|_| ())?,
            Msg::Item(item) => {
                if newest.replace(item).is_some() {
                    *passed_over += 1;
                }
            }
        }
    }
    Ok(newest)
}

/// The register stage: one registrar for the whole run (its track state and work buffers
/// carry over from frame to frame; each frame's result is a new value the sink receives).
fn register_stage(
    mut registrar: Registrar,
    rx: Receiver<Msg<FrameOutput>>,
    tx: Sender<Msg<FrameOutput>>,
) {
    for msg in rx {
        let out = match msg {
            Msg::Skipped(s) => Msg::Skipped(s),
            Msg::Item(mut out) => {
                let t = Instant::now();
                let mut res = RegistrationResult::default();
                let camera = out.frame.camera.intrinsics;
                registrar.register_into(&out.scan, &camera, &mut res);
                out.timings.register_ms = StageTimings::ms_since(t);
                out.registration = Some(res);
                Msg::Item(out)
            }
        };
        if tx.send(out).is_err() {
            break;
        }
    }
}

/// A search for the background worker: a scan, its camera, and the state to start from
/// (`None`: a cold start).
type Search = (Scan, Intrinsics, Option<TrackSnapshot>);

/// A search's outcome from the background worker: the track (when it produced one) and the
/// result.
type ColdDone = (Option<crate::register::Track>, RegistrationResult);

/// The register stage of paced and live input: a frame never waits behind a slow one.
///
/// Whenever the stage is free it takes the newest frame that has arrived and passes over the
/// older ones (counted in the next output's `passed_over`; skipped frames are still
/// forwarded). A cold start (first frame, lost track) runs on a twin registrar on a thread
/// of its own; until it is done, frames go out at once with a [`TrackState::Searching`]
/// result, and the first frame after it warm-starts from its track. A warm frame that calls
/// for a re-detection goes out with its warm fit, and the twin registers it again from the
/// same state, searching, while the track goes on; its result replaces the track only if it
/// fits better. One search runs at a time; a cold start that did not converge is not taken,
/// and the next frame that needs one starts another.
fn register_stage_keeping_up(
    mut registrar: Registrar,
    rx: Receiver<Msg<FrameOutput>>,
    tx: Sender<Msg<FrameOutput>>,
) {
    let twin = registrar.search_twin();
    registrar.defer_searches(true);
    let (job_tx, job_rx) = bounded::<Search>(1);
    let (done_tx, done_rx) = bounded::<ColdDone>(1);
    std::thread::scope(|s| {
        let worker = std::thread::Builder::new()
            .name("cold-start".into())
            .spawn_scoped(s, move || {
                let mut searcher = BackgroundSearcher::new(twin, "cold-start-work");
                for (scan, camera, start) in job_rx {
                    let (track, res) = searcher.search(&scan, &camera, start);
                    if done_tx.send((track, res)).is_err() {
                        break;
                    }
                }
            });
        if let Err(e) = worker {
            tracing::warn!("no background cold-start thread ({e}): cold starts hold the stream");
            return register_stage(registrar, rx, tx);
        }
        let min_points = registrar.config().min_points.max(1);
        // A cold start is running in the background.
        let mut in_flight = false;
        // A background cold start that finished since the last frame went out: its time.
        let mut cold_ms = None;
        let mut passed_over = 0u64;
        loop {
            let first = crossbeam_channel::select! {
                recv(done_rx) -> done => {
                    if let Ok(done) = done {
                        in_flight = false;
                        cold_ms = adopt_search(&mut registrar, done).or(cold_ms);
                    }
                    continue;
                }
                recv(rx) -> msg => match msg {
                    Ok(msg) => msg,
                    Err(_) => break,
                },
            };
            let Ok(newest) = newest_of(first, &rx, true, &tx, &mut passed_over) else {
                return;
            };
            let Some(mut out) = newest else { continue };
            if let Ok(done) = done_rx.try_recv() {
                in_flight = false;
                cold_ms = adopt_search(&mut registrar, done).or(cold_ms);
            }
            let t = Instant::now();
            let camera = out.frame.camera.intrinsics;
            let mut res = RegistrationResult::default();
            let cold = registrar.needs_cold_start() && out.scan.len() >= min_points;
            if cold {
                res.state = Some(TrackState::Searching);
                if !in_flight {
                    in_flight = job_tx.send((out.scan.clone(), camera, None)).is_ok();
                }
            } else {
                // The state this frame starts from, for a re-detection the twin may redo.
                let start = (!in_flight).then(|| registrar.snapshot());
                registrar.register_into(&out.scan, &camera, &mut res);
                // A re-detection (one at a time): the twin registers this frame again from the
                // same state, searching; the warm track goes on meanwhile.
                if let Some(start) = start.filter(|_| registrar.search_wanted()) {
                    in_flight = job_tx.send((out.scan.clone(), camera, Some(start))).is_ok();
                }
            }
            out.background_cold_ms = cold_ms.take();
            out.timings.register_ms = StageTimings::ms_since(t);
            out.registration = Some(res);
            out.passed_over = std::mem::take(&mut passed_over);
            if tx.send(Msg::Item(out)).is_err() {
                break;
            }
        }
        // The worker finishes the cold start in hand (if any) and stops.
        drop(job_tx);
    })
}

/// A registrar for searches in the background: a twin, and the one-thread pool its parallel
/// loops run on, below the stream's priority, so a search takes only the CPU the stream leaves.
pub(crate) struct BackgroundSearcher {
    twin: Registrar,
    pool: Option<rayon::ThreadPool>,
}

impl BackgroundSearcher {
    /// Searches on `twin`; the pool's thread is called `name`.
    pub(crate) fn new(twin: Registrar, name: &'static str) -> Self {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .thread_name(move |_| name.into())
            .start_handler(|_| yield_to_the_stream())
            .build();
        let pool = match pool {
            Ok(pool) => Some(pool),
            Err(e) => {
                tracing::warn!("background searches share the stream's threads: {e}");
                None
            }
        };
        Self { twin, pool }
    }

    /// Registers `scan` from `start` (`None`: a cold start, else a re-detection of that
    /// frame): the track the twin ends on, and the result. A cold start is a quick one first
    /// where configured (`cold.quick_coarse_steps`): the frames meanwhile wait for a track,
    /// and the whole one runs only when the quick one did not converge.
    pub(crate) fn search(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        start: Option<TrackSnapshot>,
    ) -> (Option<crate::register::Track>, RegistrationResult) {
        let quick = self.twin.config().cold.quick().filter(|_| start.is_none());
        if let Some(quick) = quick {
            let own = self.twin.config().clone();
            let mut cfg = own.clone();
            cfg.cold = quick;
            self.twin.set_config(cfg);
            let done = self.run(scan, camera, None);
            self.twin.set_config(own);
            if done.1.state == Some(TrackState::Cold) && !done.1.quality.bad {
                return done;
            }
            tracing::debug!(
                "registration: quick cold start did not converge (inlier ratio {:.2}); the whole one runs",
                done.1.quality.inlier_ratio
            );
        }
        self.run(scan, camera, start)
    }

    fn run(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        start: Option<TrackSnapshot>,
    ) -> (Option<crate::register::Track>, RegistrationResult) {
        let twin = &mut self.twin;
        match start {
            Some(state) => twin.resume(state),
            None => twin.reset(),
        }
        let mut res = RegistrationResult::default();
        let mut search = || twin.register_into(scan, camera, &mut res);
        match &self.pool {
            Some(pool) => pool.install(search),
            None => search(),
        }
        (twin.track().cloned(), res)
    }
}

/// Lowers the calling thread's scheduling priority (nice 10): a background search takes the
/// CPU the stream's stages leave, so it never slows the frames it must not hold back.
#[cfg(target_os = "linux")]
fn yield_to_the_stream() {
    // SAFETY: neither call takes a pointer; on Linux the nice value is per thread, and
    // PRIO_PROCESS with a thread id sets that thread's. A failure leaves it as it was.
    let done = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, 10) == 0
    };
    if !done {
        tracing::debug!(
            "background search: priority unchanged ({})",
            std::io::Error::last_os_error()
        );
    }
}

#[cfg(not(target_os = "linux"))]
fn yield_to_the_stream() {}

/// Offers a background search's outcome to `registrar` (see [`Registrar::offer`]): a cold
/// start, or a re-detection when the twin's search replaced its warm fit. Returns how long a
/// cold start took (taken or not), milliseconds; `None` for a re-detection.
fn adopt_search(registrar: &mut Registrar, (track, res): ColdDone) -> Option<f64> {
    let cold = res.state == Some(TrackState::Cold);
    let searching = registrar.needs_cold_start();
    let taken = track.is_some_and(|track| registrar.offer(track, &res));
    let what = if cold { "cold start" } else { "re-detection" };
    if taken {
        tracing::debug!(
            "registration: background {what} {} in {:.0} ms (inlier ratio {:.2}, median {:.1} mm)",
            if searching {
                "acquired the subject"
            } else {
                "offered as the next frame's second start"
            },
            res.timings.total_ms,
            res.quality.inlier_ratio,
            res.quality.median_mm
        );
    } else if cold && searching {
        tracing::warn!(
            "registration: background cold start did not converge (inlier ratio {:.2}); the next frame starts another",
            res.quality.inlier_ratio
        );
    } else {
        tracing::debug!(
            "registration: background {what} not taken: {} (inlier ratio {:.2})",
            if res.quality.bad {
                "it did not converge"
            } else {
                "it kept the warm fit"
            },
            res.quality.inlier_ratio
        );
    }
    cold.then_some(res.timings.total_ms as f64)
}

/// Milliseconds from a sensor stamp to now, when the stamp is wall-clock time (Unix seconds
/// within a day of now; recordings' own clocks, which start near zero, are not).
fn since_sensor_stamp_ms(stamp_s: f64) -> Option<f64> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .ok()?
        .as_secs_f64();
    let age = now - stamp_s;
    (stamp_s.is_finite() && age.abs() < 86_400.0).then_some(age * 1e3)
}

/// The sink side, on the calling thread: hands frames to the sink, keeps the books.
fn drain(
    rx: Receiver<Msg<FrameOutput>>,
    opts: &PipelineOptions,
    sink: &mut dyn FrameSink,
    stop: &AtomicBool,
    started: Instant,
    live_input: bool,
) -> Result<RunSummary, PipelineError> {
    let mut summary = RunSummary::default();
    let mut from_stamp = LatencyRecorder::default();
    let (mut dec, mut pre, mut e2e) = (
        LatencyRecorder::default(),
        LatencyRecorder::default(),
        LatencyRecorder::default(),
    );
    let (mut reg, mut reg_it) = (LatencyRecorder::default(), LatencyRecorder::default());
    let mut cold = LatencyRecorder::default();
    let mut live = LiveStats::default();
    let mut recent: std::collections::VecDeque<Instant> = Default::default();
    let mut points_total = 0u64;
    let mut people = stats::PeopleRecorder::default();
    let mut strict_error = None;
    for msg in rx {
        match msg {
            Msg::Skipped(skip) => {
                summary.frames_skipped += 1;
                live.skipped += 1;
                tracing::warn!(
                    "skipped frame {} ({}): {}",
                    skip.index,
                    skip.name,
                    skip.reason
                );
                sink.skipped(&skip);
                if opts.strict && strict_error.is_none() {
                    stop.store(true, Ordering::Relaxed);
                    strict_error = Some(PipelineError::Strict {
                        index: skip.index,
                        name: skip.name.clone(),
                        reason: skip.reason.clone(),
                    });
                }
                if summary.skips.len() < 50 {
                    summary.skips.push(skip);
                }
            }
            Msg::Item(mut out) => {
                let now = Instant::now();
                out.timings.end_to_end_ms = StageTimings::ms_since(out.released);
                recent.push_back(now);
                while recent
                    .front()
                    .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(1))
                {
                    recent.pop_front();
                }
                live.fps = recent.len() as f64;
                if out.scan.points.is_empty() && out.people.is_empty() {
                    summary.empty_scans += 1;
                    live.empty_scans += 1;
                }
                summary.frames_processed += 1;
                if summary.frames_processed == RSS_SETTLED_AFTER {
                    summary.rss_settled_mib = stats::rss_mib();
                }
                points_total += out.scan.points.len() as u64;
                points_total += out.people.iter().map(|p| p.scan.len() as u64).sum::<u64>();
                if opts.people.is_some() {
                    people.record(&out);
                }
                dec.push(out.timings.decode_ms);
                pre.push(out.timings.preprocess_ms);
                e2e.push(out.timings.end_to_end_ms);
                if live_input {
                    if let Some(ms) = since_sensor_stamp_ms(out.frame.timestamp) {
                        from_stamp.push(ms);
                    }
                }
                summary.frames_passed_over += out.passed_over;
                live.passed_over += out.passed_over;
                if let Some(ms) = out.background_cold_ms {
                    summary.cold_starts += 1;
                    cold.push(ms);
                }
                // One person's registration, or every person's.
                let registrations = || {
                    out.registration
                        .iter()
                        .chain(out.people.iter().map(|p| &p.registration))
                };
                let searching = |r: &RegistrationResult| r.state == Some(TrackState::Searching);
                // Register latency: frames that registered someone (with several people, every
                // frame that had people).
                let timed = match opts.people {
                    Some(_) => !out.people.is_empty(),
                    None => registrations().any(|r| !searching(r)),
                };
                if timed {
                    reg.push(out.timings.register_ms);
                }
                for r in registrations() {
                    if searching(r) {
                        summary.searching_frames += 1;
                        continue;
                    }
                    reg_it.push(r.iterations as f64);
                    summary.redetections += u64::from(r.redetected);
                    if r.subject_height_m.is_some() {
                        summary.subject_height_m = r.subject_height_m;
                    }
                    match r.state {
                        Some(TrackState::Lost) => summary.lost_frames += 1,
                        Some(TrackState::Cold) => {
                            summary.cold_starts += 1;
                            cold.push(r.timings.total_ms as f64);
                        }
                        _ => {}
                    }
                }
                sink.frame(&out, &live);
            }
        }
    }
    summary.interrupted = stop.load(Ordering::Relaxed) && strict_error.is_none();
    summary.wall_s = started.elapsed().as_secs_f64();
    summary.fps = summary.frames_processed as f64 / summary.wall_s.max(1e-9);
    summary.decode = dec.summary();
    summary.preprocess = pre.summary();
    summary.end_to_end = e2e.summary();
    summary.end_to_end_from_stamp = from_stamp.summary();
    summary.register = reg.summary();
    summary.register_iterations = reg_it.summary();
    summary.cold_start = cold.summary();
    summary.mean_scan_points = points_total as f64 / summary.frames_processed.max(1) as f64;
    if opts.people.is_some() {
        summary.people = Some(people.summary());
    }
    summary.peak_rss_mib = stats::peak_rss_mib();
    summary.rss_end_mib = stats::rss_mib();
    match strict_error {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A timestamp a day ahead (a wrong line, or a pause) costs a paced replay at most
    /// MAX_PACED_GAP_S, not a day; every frame is still handed out, in order.
    #[test]
    fn paced_replay_caps_long_gaps() {
        let frames: Vec<FrameRef> = [0.0, 0.05, 86_400.0, 86_400.05]
            .iter()
            .enumerate()
            .map(|(index, &timestamp)| FrameRef {
                index,
                timestamp,
                path: format!("{index}.png").into(),
                rgb_path: None,
            })
            .collect();
        let opts = PipelineOptions {
            realtime: true,
            ..Default::default()
        };
        let (tx, rx) = bounded(8);
        let stop = AtomicBool::new(false);
        let t0 = Instant::now();
        assert_eq!(feed(&frames, &opts, tx, &stop, t0), 4);
        let took = t0.elapsed().as_secs_f64();
        assert!(
            (MAX_PACED_GAP_S..MAX_PACED_GAP_S + 2.0).contains(&took),
            "{took} s"
        );
        let order: Vec<usize> = rx.iter().map(|j: Job| j.frame.index).collect();
        assert_eq!(order, [0, 1, 2, 3]);
    }
}
