//! Whole-recording evaluation (what `deformstream eval` runs): decode and preprocess the
//! frames once, then replay them through the registration in several modes side by side
//! (warm vs cold start, Gauss-Newton vs Adam, with and without the δU polish), scoring every
//! frame against the ground truth when the recording has one and reporting residuals,
//! iterations, tracking state and speed either way.
//!
//! A mode is a `+`-joined list of switches applied to the base [`RegisterConfig`]:
//! `warm`, `cold`, `cv` (start), `gn`, `adam` (solver), `delta-u`, `no-delta-u` (polish),
//! `paper` (the paper's refinement: cold start, Adam, lr 1e-3, 300 steps), `gt-init` (the track
//! starts from the first frame's ground truth instead of a cold start) and `oracle` (no
//! registration: the ground-truth posed template, the floor of what the measure can reach).

use super::geodesic::Geodesics;
pub use super::hands::{hand_centroids, hand_vertices, scan_hands, scan_hands_check, HandsFrame};
use super::metrics::{error_stats, residual_stats, score_frame, ErrorStats, ResidualStats};
use super::surface::{SurfaceLocator, SurfacePoint};
use super::truth::{EvalError, FrameTruth, RecordingTruth, TruthPolicy, TruthSource};
use crate::body::Template;
use crate::camera::Intrinsics;
use crate::pipeline::stats::{LatencyRecorder, LatencySummary};
use crate::preprocess::{PreprocessConfig, Preprocessor, Scan};
use crate::register::{
    RegisterConfig, RegisterError, Registrar, RegistrationResult, Solver, StartMode, SubjectHeight,
    SurfaceHit, TrackState, VertexTriangles,
};
use crate::source::{self, Recording};
use glam::Vec3;
use serde::Serialize;
use std::time::Instant;

/// One decoded and preprocessed frame.
#[derive(Clone, Debug)]
pub struct LoadedFrame {
    /// Index in the recording.
    pub index: usize,
    /// Its file.
    pub name: String,
    /// The segmented scan.
    pub scan: Scan,
    /// The camera's intrinsics.
    pub intrinsics: Intrinsics,
    /// Decode time, ms.
    pub decode_ms: f64,
    /// Preprocess time, ms.
    pub preprocess_ms: f64,
}

/// Decodes and preprocesses frames `start..start+max` of `rec`; `tick` is called after each.
pub fn load_frames(
    rec: &Recording,
    pre: &PreprocessConfig,
    start: usize,
    max: Option<usize>,
    tick: &mut dyn FnMut(),
) -> Result<Vec<LoadedFrame>, EvalError> {
    let mut p = Preprocessor::new(pre.clone());
    let end = max.map_or(rec.frames.len(), |m| (start + m).min(rec.frames.len()));
    let mut out = Vec::new();
    for fr in rec.frames.get(start..end).unwrap_or(&[]) {
        let name = fr.path.display().to_string();
        let err = |message: String| EvalError::Frame {
            index: fr.index,
            name: name.clone(),
            message,
        };
        let t = Instant::now();
        let frame = source::decode(fr, rec).map_err(|e| err(e.to_string()))?;
        let decode_ms = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        let scan = p.process(&frame).map_err(|e| err(e.to_string()))?;
        let preprocess_ms = t.elapsed().as_secs_f64() * 1e3;
        out.push(LoadedFrame {
            index: fr.index,
            name,
            scan,
            intrinsics: frame.camera.intrinsics,
            decode_ms,
            preprocess_ms,
        });
        tick();
    }
    Ok(out)
}

/// A registration mode.
#[derive(Clone, Debug)]
pub struct Mode {
    /// Its name as given (`warm`, `cold+adam`, …).
    pub name: String,
    /// The registration configuration.
    pub config: RegisterConfig,
    /// No registration: score the ground-truth posed template.
    pub oracle: bool,
    /// Start the track from the ground truth of the first frame (fitted to the ground-truth
    /// posed template) instead of a cold start.
    pub gt_init: bool,
}

/// The mode names `eval` knows (joined with `+`).
pub const MODE_SWITCHES: &[&str] = &[
    "warm",
    "cold",
    "cv",
    "gn",
    "adam",
    "delta-u",
    "no-delta-u",
    "paper[:N]",
    "gt-init",
    "oracle",
];

/// Parses a mode (`warm`, `cold+adam`, `paper`, …) on top of `base`.
pub fn parse_mode(spec: &str, base: &RegisterConfig) -> Result<Mode, String> {
    let mut cfg = base.clone();
    let mut oracle = false;
    let mut gt_init = false;
    let spec = spec.trim();
    if spec.is_empty() {
        return Err("empty mode".into());
    }
    for sw in spec.split('+').map(str::trim) {
        match sw {
            "warm" => cfg.start = StartMode::Warm,
            "cold" => cfg.start = StartMode::Cold,
            "cv" => cfg.start = StartMode::ConstantVelocity,
            "gn" => cfg.solver = Solver::GaussNewton,
            "adam" => cfg.solver = Solver::Adam,
            "delta-u" => cfg.delta_u.enabled = true,
            "no-delta-u" => cfg.delta_u.enabled = false,
            paper if paper == "paper" || paper.starts_with("paper:") => {
                let steps = match paper.strip_prefix("paper:") {
                    None => 300,
                    Some(n) => n.parse().ok().filter(|&n: &usize| n > 0).ok_or_else(|| {
                        format!("'{paper}': the paper's refinement takes paper:N, N ≥ 1 Adam steps")
                    })?,
                };
                cfg.start = StartMode::Cold;
                cfg.solver = Solver::Adam;
                cfg.adam_lr = 1e-3;
                cfg.cold.coarse_steps = steps;
                // One phase at the paper's settings: no coarse-to-fine schedule.
                cfg.cold.adam_lr = 1e-3;
                cfg.cold.sigma_m = cfg.robust_sigma_m;
                cfg.cold.gate_m = cfg.gate_m;
                cfg.cold.fine_steps = 0;
            }
            "oracle" => oracle = true,
            "gt-init" => gt_init = true,
            other => {
                return Err(format!(
                    "unknown mode switch '{other}' in '{spec}' (known: {})",
                    MODE_SWITCHES.join(", ")
                ))
            }
        }
    }
    Ok(Mode {
        name: spec.to_string(),
        config: cfg,
        oracle,
        gt_init,
    })
}

/// Evaluation settings.
#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Which ground truth scores a frame.
    pub truth: TruthPolicy,
    /// Geodesic errors on at most this many points per frame (0: none).
    pub geodesic_samples: usize,
    /// Hands check: a hand counts as matched within this distance, metres.
    pub hand_tolerance_m: f32,
    /// A frame of a recording with ground truth shows a person when at least this many of
    /// its valid depth pixels show the body (the ground truth counts them); frames under it
    /// are registered but not scored. Without ground truth a frame shows a person when its
    /// segmented scan has any point.
    pub min_body_pixels: u32,
}

/// [`EvalOptions::min_body_pixels`] by default: about a tenth of a whole body at 3 m with a
/// Kinect v1 (a body seen whole there covers some 10,000 pixels).
pub const MIN_BODY_PIXELS: u32 = 1000;

impl Default for EvalOptions {
    fn default() -> Self {
        Self {
            truth: TruthPolicy::Auto,
            geodesic_samples: 200,
            hand_tolerance_m: 0.10,
            min_body_pixels: MIN_BODY_PIXELS,
        }
    }
}

/// What one mode did on one frame.
#[derive(Clone, Debug, Serialize)]
pub struct FrameRecord {
    /// Index in the recording.
    pub index: usize,
    /// The frame shows a person ([`EvalOptions::min_body_pixels`]); frames without one are
    /// registered but not scored.
    pub person: bool,
    /// Tracking state (`Tracking`, `Cold`, `Lost`, `Empty`; `Oracle` for the oracle).
    pub state: String,
    /// Solver iterations.
    pub iterations: usize,
    /// Final energy.
    pub energy: f32,
    /// Energy at the start (warm frames: the previous solution on this scan).
    pub initial_energy: f32,
    /// Scan points.
    pub scan_points: usize,
    /// Scan→model residual, mm (mean / median / p95), point to surface.
    pub residual_mean_mm: f64,
    /// Median residual, mm.
    pub residual_median_mm: f64,
    /// 95th percentile residual, mm.
    pub residual_p95_mm: f64,
    /// Fraction of scan points within the inlier distance.
    pub inlier_ratio: f32,
    /// Registration wall time, ms.
    pub register_ms: f64,
    /// Points scored against the truth.
    pub scored_points: usize,
    /// Which truth scored most points (`dense`, `pose`, or `none`).
    pub truth: &'static str,
    /// Mean Euclidean correspondence error, cm.
    pub error_mean_cm: Option<f64>,
    /// Median Euclidean correspondence error, cm.
    pub error_median_cm: Option<f64>,
    /// Mean geodesic correspondence error, cm (subsample).
    pub geodesic_mean_cm: Option<f64>,
    /// Hands check.
    pub hands: Option<HandsFrame>,
    /// The warm fit was replaced by a re-detection.
    pub redetected: bool,
    /// The refinement began at a guided start (fast motion).
    pub guided: bool,
    /// The subject's height this frame registered with (given or the estimate so far),
    /// metres; none: the template's.
    pub subject_height_m: Option<f32>,
}

/// What one frame's registration (or the oracle) gives the scoring.
struct Solved {
    state: String,
    iterations: usize,
    energy: f32,
    initial_energy: f32,
    inlier_ratio: f32,
    redetected: bool,
    guided: bool,
    subject_height_m: Option<f32>,
    /// Per scan point: where on the template the registration put it.
    predicted: Vec<Option<SurfacePoint>>,
    /// The deformed template (camera frame).
    deformed: Vec<Vec3>,
    /// Per scan point: its distance to the deformed template, metres.
    residuals: Vec<f32>,
}

/// One mode over the whole recording.
#[derive(Clone, Debug, Serialize)]
pub struct ModeSummary {
    /// Mode name.
    pub mode: String,
    /// The subject's height the mode registered with at its last frame (given, or the
    /// estimate), metres; none: the template's.
    pub subject_height_m: Option<f32>,
    /// Where that height came from: `template`, `given` or `estimate`
    /// (`register.subject_height_m`).
    pub subject_height: String,
    /// Frames registered.
    pub frames: usize,
    /// Euclidean correspondence error over all scored points (ground truth only).
    pub euclidean: Option<ErrorStats>,
    /// Geodesic correspondence error over the geodesic subsample (ground truth only).
    pub geodesic: Option<ErrorStats>,
    /// Scan→model residual over all scan points of all frames (mm).
    pub residual: ResidualStats,
    /// Mean iterations per frame.
    pub iterations_mean: f64,
    /// 95th percentile of iterations per frame.
    pub iterations_p95: f64,
    /// Most iterations on one frame.
    pub iterations_max: usize,
    /// Iterations per frame over the frames after the first (the warm frames of a warm run).
    pub iterations_mean_after_first: f64,
    /// Frames reported `Lost`.
    pub lost: usize,
    /// Cold starts.
    pub cold_starts: usize,
    /// Warm frames whose re-detection replaced the warm fit.
    pub redetections: usize,
    /// Frames reported `Empty`.
    pub empty: usize,
    /// Registration latency per frame.
    pub register_ms: LatencySummary,
    /// Frames per second of the registration alone (frames / Σ registration time).
    pub register_fps: f64,
    /// Frames per second of decode + preprocess + registration run back to back on one thread.
    pub serial_fps: f64,
    /// Hands check: frames counted as arms-raised, and of those the frames with both hands
    /// within the tolerance.
    pub hands_raised_frames: usize,
    /// Raised-arm frames with both hands matched.
    pub hands_matched_frames: usize,
    /// Worst hand distance over the raised-arm frames, metres.
    pub hands_worst_m: Option<f32>,
    /// Per frame.
    pub per_frame: Vec<FrameRecord>,
    /// Every scored Euclidean error, metres (for plots).
    #[serde(skip)]
    pub euclidean_errors: Vec<f32>,
    /// Every geodesic error, metres (for plots).
    #[serde(skip)]
    pub geodesic_errors: Vec<f32>,
}

/// The evaluation of one recording.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    /// The recording.
    pub recording: String,
    /// Frames evaluated.
    pub frames: usize,
    /// Whether it had ground truth.
    pub ground_truth: bool,
    /// Truth policy used.
    pub truth_policy: TruthPolicy,
    /// Frames scored with dense per-pixel truth.
    pub dense_truth_frames: usize,
    /// Frames without a person (not scored, see [`EvalOptions::min_body_pixels`]).
    pub no_person_frames: usize,
    /// The body-pixel minimum that counted them.
    pub min_body_pixels: u32,
    /// Mean scan points per frame.
    pub mean_scan_points: f64,
    /// Decode latency.
    pub decode: LatencySummary,
    /// Preprocess latency.
    pub preprocess: LatencySummary,
    /// Per mode.
    pub modes: Vec<ModeSummary>,
}

pub(crate) fn hit_point(
    h: &SurfaceHit,
    adj: &VertexTriangles,
    tris: &[[u32; 3]],
) -> Option<SurfacePoint> {
    if (h.triangle as usize) < tris.len() {
        return Some(SurfacePoint {
            triangle: h.triangle,
            bary: h.bary,
        });
    }
    let t = *adj.of(h.vertex).first()?;
    let k = tris[t as usize].iter().position(|&v| v == h.vertex)?;
    let mut bary = [0.0; 3];
    bary[k] = 1.0;
    Some(SurfacePoint { triangle: t, bary })
}

/// What is evaluated: the recording's name, its loaded frames, its ground truth (if any) and
/// the registration template.
#[derive(Clone, Copy)]
pub struct EvalSubject<'a> {
    /// Name of the recording (for the report).
    pub recording: &'a str,
    /// Its decoded and preprocessed frames.
    pub frames: &'a [LoadedFrame],
    /// Its ground truth.
    pub truth: Option<&'a RecordingTruth>,
    /// The registration template.
    pub template: &'a Template,
}

/// Replays the subject's frames through each mode. `make` builds a registrar for a
/// configuration; `tick(mode, frame)` reports progress.
pub fn evaluate(
    subject: EvalSubject<'_>,
    modes: &[Mode],
    opts: &EvalOptions,
    make: &mut dyn FnMut(&RegisterConfig) -> Result<Registrar, RegisterError>,
    tick: &mut dyn FnMut(&str, usize),
) -> Result<EvalReport, EvalError> {
    let EvalSubject {
        recording,
        frames,
        truth,
        template,
    } = subject;
    let tris = &template.mesh.triangles;
    let adj = VertexTriangles::new(template.len(), tris);
    let geo = Geodesics::new(&template.mesh);
    let hands_idx = hand_vertices(template);
    // Truth per frame, computed once for all modes.
    let mut truths: Vec<Option<(FrameTruth, Vec<Vec3>)>> = Vec::with_capacity(frames.len());
    for f in frames {
        truths.push(match truth {
            Some(t) => {
                let gt = t.frame(f.index as u32)?;
                let ft = t.truth_from(&gt, &f.scan, opts.truth)?;
                Some((ft, t.template_in_camera(&gt)))
            }
            None => None,
        });
    }
    let dense_truth_frames = truths
        .iter()
        .flatten()
        .filter(|(ft, _)| ft.count(TruthSource::Dense) > 0)
        .count();
    let person: Vec<bool> = frames
        .iter()
        .map(|f| match truth {
            Some(t) => t
                .meta
                .frames
                .get(f.index)
                .is_none_or(|e| e.body_pixels >= opts.min_body_pixels),
            None => !f.scan.is_empty(),
        })
        .collect();
    let no_person_frames = person.iter().filter(|&&p| !p).count();
    if 2 * no_person_frames > frames.len() {
        let first: Vec<String> = frames
            .iter()
            .zip(&person)
            .filter(|(_, &p)| !p)
            .take(5)
            .map(|(f, _)| f.index.to_string())
            .collect();
        return Err(EvalError::NoPerson {
            recording: recording.to_string(),
            empty: no_person_frames,
            frames: frames.len(),
            first: first.join(", "),
            criterion: if truth.is_some() {
                format!(
                    "fewer than {} body pixels in the ground truth",
                    opts.min_body_pixels
                )
            } else {
                "no segmented person".to_string()
            },
        });
    }
    if no_person_frames > 0 {
        tracing::warn!(
            "{recording}: {no_person_frames} of {} frames show no person; they are registered but not scored",
            frames.len()
        );
    }
    let mut dec = LatencyRecorder::default();
    let mut pre = LatencyRecorder::default();
    for f in frames {
        dec.push(f.decode_ms);
        pre.push(f.preprocess_ms);
    }
    let load_ms: f64 = frames.iter().map(|f| f.decode_ms + f.preprocess_ms).sum();
    let mut summaries = Vec::new();
    for mode in modes {
        if (mode.oracle || mode.gt_init) && truth.is_none() {
            return Err(EvalError::Register(format!(
                "mode '{}' needs ground truth, which {recording} does not have",
                mode.name
            )));
        }
        let mut reg = if mode.oracle {
            None
        } else {
            Some(make(&mode.config).map_err(|e| EvalError::Register(e.to_string()))?)
        };
        if let (true, Some(r), Some(Some((_, gt_template)))) =
            (mode.gt_init, reg.as_mut(), truths.first())
        {
            let floor = frames.first().and_then(|f| f.scan.floor);
            let (track, rms) = r.fit_track(gt_template, floor.as_ref());
            tracing::info!(
                "mode {}: track initialised from the ground truth of the first frame (fit rms {:.1} mm)",
                mode.name,
                rms * 1e3
            );
            r.set_track(track);
        }
        let mut res = RegistrationResult::default();
        let mut records = Vec::new();
        let (mut all_e, mut all_g, mut all_res) = (Vec::new(), Vec::new(), Vec::new());
        let mut reg_lat = LatencyRecorder::default();
        let (mut lost, mut cold, mut empty, mut redetections) = (0, 0, 0, 0);
        let mut hands_worst: Option<f32> = None;
        let (mut raised_frames, mut matched_frames) = (0, 0);
        for (fi, f) in frames.iter().enumerate() {
            let t = Instant::now();
            let solved = match (&mut reg, &truths[fi]) {
                (Some(r), _) => {
                    r.register_into(&f.scan, &f.intrinsics, &mut res);
                    redetections += usize::from(res.redetected);
                    let st = res.state.map_or("None".to_string(), |s| format!("{s:?}"));
                    match res.state {
                        Some(TrackState::Lost) => lost += 1,
                        Some(TrackState::Cold) => cold += 1,
                        Some(TrackState::Empty) => empty += 1,
                        _ => {}
                    }
                    let pred = if res.scan_to_template.len() == f.scan.len() {
                        res.scan_to_template
                            .iter()
                            .map(|h| hit_point(h, &adj, tris))
                            .collect()
                    } else {
                        vec![None; f.scan.len()]
                    };
                    Solved {
                        state: st,
                        iterations: res.iterations,
                        energy: res.energy.total(),
                        initial_energy: res.initial_energy,
                        inlier_ratio: res.quality.inlier_ratio,
                        redetected: res.redetected,
                        guided: res.guided,
                        subject_height_m: res.subject_height_m,
                        predicted: pred,
                        deformed: res.vertices.clone(),
                        residuals: res.scan_to_template.iter().map(|h| h.distance).collect(),
                    }
                }
                (None, Some((_, gt_template))) => {
                    let loc =
                        SurfaceLocator::with_vertices(tris, gt_template).map_err(|source| {
                            EvalError::Locator {
                                what: format!("ground-truth template of frame {}", f.index),
                                source,
                            }
                        })?;
                    let near: Vec<Option<(SurfacePoint, f32)>> =
                        f.scan.points.iter().map(|&p| loc.nearest(p)).collect();
                    let inl = near.iter().flatten().filter(|x| x.1 < 0.03).count() as f32
                        / f.scan.len().max(1) as f32;
                    Solved {
                        state: "Oracle".into(),
                        iterations: 0,
                        energy: 0.0,
                        initial_energy: 0.0,
                        inlier_ratio: inl,
                        redetected: false,
                        guided: false,
                        subject_height_m: None,
                        predicted: near.iter().map(|x| x.map(|y| y.0)).collect(),
                        deformed: gt_template.clone(),
                        residuals: near.iter().flatten().map(|x| x.1).collect(),
                    }
                }
                (None, None) => unreachable!("oracle without truth is refused above"),
            };
            let ms = t.elapsed().as_secs_f64() * 1e3;
            reg_lat.push(ms);
            let rs = residual_stats(&solved.residuals);
            all_res.extend_from_slice(&solved.residuals);
            let mut rec = FrameRecord {
                index: f.index,
                person: person[fi],
                state: solved.state,
                iterations: solved.iterations,
                energy: solved.energy,
                initial_energy: solved.initial_energy,
                scan_points: f.scan.len(),
                residual_mean_mm: rs.mean_mm,
                residual_median_mm: rs.median_mm,
                residual_p95_mm: rs.p95_mm,
                inlier_ratio: solved.inlier_ratio,
                register_ms: ms,
                scored_points: 0,
                truth: "none",
                error_mean_cm: None,
                error_median_cm: None,
                geodesic_mean_cm: None,
                hands: None,
                redetected: solved.redetected,
                guided: solved.guided,
                subject_height_m: solved.subject_height_m,
            };
            // Hands: the reference is the truth when there is one, else the scan.
            let pred_hands = hand_centroids(&solved.deformed, &hands_idx);
            if !person[fi] {
                // Nothing to score: no correspondence, no hands.
            } else if let Some((ft, gt_template)) = &truths[fi] {
                let fe = score_frame(
                    &solved.predicted,
                    ft,
                    &template.mesh,
                    &geo,
                    opts.geodesic_samples,
                );
                let (se, sg) = (error_stats(&fe.euclidean), error_stats(&fe.geodesic));
                rec.scored_points = se.count;
                rec.truth = if ft.count(TruthSource::Dense) > ft.count(TruthSource::Pose) {
                    "dense"
                } else {
                    "pose"
                };
                if se.count > 0 {
                    rec.error_mean_cm = Some(se.mean_cm);
                    rec.error_median_cm = Some(se.median_cm);
                }
                if sg.count > 0 {
                    rec.geodesic_mean_cm = Some(sg.mean_cm);
                }
                all_e.extend(fe.euclidean);
                all_g.extend(fe.geodesic);
                let true_hands = hand_centroids(gt_template, &hands_idx);
                let up = f.scan.floor.map_or(-Vec3::Y, |p| p.normal);
                // Raised: a true hand above the shoulders (25 cm below the top of the head).
                let top = gt_template
                    .iter()
                    .map(|v| v.dot(up))
                    .fold(f32::MIN, f32::max);
                let raised = true_hands.iter().flatten().any(|h| h.dot(up) > top - 0.25);
                let d = |k: usize| match (pred_hands[k], true_hands[k]) {
                    (Some(a), Some(b)) => Some((a - b).length()),
                    _ => None,
                };
                rec.hands = Some(HandsFrame {
                    raised,
                    left_m: d(0),
                    right_m: d(1),
                    reference: "truth",
                });
            } else {
                rec.hands = Some(scan_hands_check(&f.scan, &pred_hands));
            }
            if let Some(h) = rec.hands.filter(|h| h.raised) {
                raised_frames += 1;
                let worst = [h.left_m, h.right_m]
                    .iter()
                    .flatten()
                    .copied()
                    .reduce(f32::max);
                if let Some(w) = worst {
                    hands_worst = Some(hands_worst.map_or(w, |x: f32| x.max(w)));
                    matched_frames += usize::from(h.matched(opts.hand_tolerance_m));
                }
            }
            records.push(rec);
            tick(&mode.name, fi);
        }
        let mut its: Vec<f64> = records.iter().map(|r| r.iterations as f64).collect();
        let after_first = if its.len() > 1 {
            its[1..].iter().sum::<f64>() / (its.len() - 1) as f64
        } else {
            0.0
        };
        its.sort_by(f64::total_cmp);
        let reg_sum: f64 = records.iter().map(|r| r.register_ms).sum();
        let n = records.len().max(1) as f64;
        summaries.push(ModeSummary {
            mode: mode.name.clone(),
            subject_height_m: records.iter().rev().find_map(|r| r.subject_height_m),
            subject_height: match mode.config.subject_height_m {
                SubjectHeight::Template => "template",
                SubjectHeight::Known(_) => "given",
                SubjectHeight::Estimate => "estimate",
            }
            .to_string(),
            frames: records.len(),
            euclidean: truth.map(|_| error_stats(&all_e)),
            geodesic: truth.map(|_| error_stats(&all_g)),
            residual: residual_stats(&all_res),
            iterations_mean: its.iter().sum::<f64>() / n,
            iterations_p95: crate::pipeline::stats::percentile_sorted(&its, 0.95),
            iterations_max: its.last().copied().unwrap_or(0.0) as usize,
            iterations_mean_after_first: after_first,
            lost,
            cold_starts: cold,
            redetections,
            empty,
            register_ms: reg_lat.summary(),
            register_fps: records.len() as f64 / (reg_sum / 1e3).max(1e-9),
            serial_fps: records.len() as f64 / ((reg_sum + load_ms) / 1e3).max(1e-9),
            hands_raised_frames: raised_frames,
            hands_matched_frames: matched_frames,
            hands_worst_m: hands_worst,
            per_frame: records,
            euclidean_errors: all_e,
            geodesic_errors: all_g,
        });
    }
    Ok(EvalReport {
        recording: recording.to_string(),
        frames: frames.len(),
        ground_truth: truth.is_some(),
        truth_policy: opts.truth,
        dense_truth_frames,
        no_person_frames,
        min_body_pixels: opts.min_body_pixels,
        mean_scan_points: frames.iter().map(|f| f.scan.len() as f64).sum::<f64>()
            / frames.len().max(1) as f64,
        decode: dec.summary(),
        preprocess: pre.summary(),
        modes: summaries,
    })
}

/// Writes `error_cdf.png` (geodesic and Euclidean error CDF per mode) and `per_frame.png`
/// (mean error, iterations and median residual per frame per mode) into `dir`.
pub fn write_plots(
    report: &EvalReport,
    dir: &std::path::Path,
) -> Result<Vec<std::path::PathBuf>, EvalError> {
    use super::plots::{line_charts_png, Series};
    let mut written = Vec::new();
    if report.ground_truth {
        let cdf_geo: Vec<Vec<(f64, f64)>> = report
            .modes
            .iter()
            .map(|m| super::metrics::cdf(&m.geodesic_errors, 30.0, 120))
            .collect();
        let cdf_euc: Vec<Vec<(f64, f64)>> = report
            .modes
            .iter()
            .map(|m| super::metrics::cdf(&m.euclidean_errors, 30.0, 120))
            .collect();
        let p = dir.join("error_cdf.png");
        line_charts_png(
            &p,
            &[
                (
                    "geodesic correspondence error (CDF)",
                    "error on the rest template (cm)",
                    "fraction of points",
                    report
                        .modes
                        .iter()
                        .zip(&cdf_geo)
                        .map(|(m, c)| Series {
                            label: &m.mode,
                            points: c,
                        })
                        .collect(),
                    Some((0.0, 1.0)),
                ),
                (
                    "Euclidean correspondence error (CDF)",
                    "error on the rest template (cm)",
                    "fraction of points",
                    report
                        .modes
                        .iter()
                        .zip(&cdf_euc)
                        .map(|(m, c)| Series {
                            label: &m.mode,
                            points: c,
                        })
                        .collect(),
                    Some((0.0, 1.0)),
                ),
            ],
            900,
            420,
        )?;
        written.push(p);
    }
    let per = |f: &dyn Fn(&FrameRecord) -> Option<f64>| -> Vec<Vec<(f64, f64)>> {
        report
            .modes
            .iter()
            .map(|m| {
                m.per_frame
                    .iter()
                    .filter_map(|r| Some((r.index as f64, f(r)?)))
                    .collect()
            })
            .collect()
    };
    let err = per(&|r| r.error_mean_cm);
    let its = per(&|r| Some(r.iterations as f64));
    let resid = per(&|r| Some(r.residual_median_mm));
    fn series<'a>(modes: &'a [ModeSummary], data: &'a [Vec<(f64, f64)>]) -> Vec<Series<'a>> {
        modes
            .iter()
            .zip(data)
            .map(|(m, d)| Series {
                label: &m.mode,
                points: d,
            })
            .collect()
    }
    let series = |data| series(&report.modes, data);
    let mut panels = Vec::new();
    if report.ground_truth {
        panels.push((
            "mean correspondence error per frame",
            "frame",
            "error (cm)",
            series(&err),
            None,
        ));
    }
    panels.push((
        "iterations per frame",
        "frame",
        "iterations",
        series(&its),
        None,
    ));
    panels.push((
        "median scan→model residual per frame",
        "frame",
        "residual (mm)",
        series(&resid),
        None,
    ));
    let p = dir.join("per_frame.png");
    line_charts_png(&p, &panels, 900, 340)?;
    written.push(p);
    Ok(written)
}
