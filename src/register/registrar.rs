//! The per-track registration state machine (docs/design.md §5): the result types, the
//! track's state and [`Registrar::register_into`], one frame's flow. Its phases (warm solve,
//! polish, re-detection, the nodal residual, the state update) are in `phases`; where a
//! frame's refinement starts (cold start, guided start, re-detection candidate) is in
//! `starts`; the optimisers (energy evaluation, Gauss-Newton, Adam, δU) are in `solve`.

mod phases;
mod solve;
mod starts;

pub use starts::{canonical_frame, heading_rotation};

use super::config::{fast_motion, RegisterConfig, StartMode, SubjectHeight};
use super::correspond::{refine_hit, SurfaceHit, VertexTriangles};
use super::geometry::RigidPose;
use super::height::HeightEstimate;
use super::latent::LatentPrior;
use super::objective::{DataTerm, EnergyTerms, PointTree};
use crate::camera::Intrinsics;
use crate::deform::Basis;
use crate::geom::{cholesky_solve, vertex_normals_into};
use crate::preprocess::{Plane, Scan};
use glam::{Quat, Vec3};
use phases::Tally;
use rayon::prelude::*;
use serde::Serialize;
use solve::smoothness_matrix;
use std::sync::Arc;
use std::time::Instant;

/// The state carried from frame to frame: pose, latent code and nodal residual.
#[derive(Clone, Debug, PartialEq)]
pub struct Track {
    /// Canonical → camera.
    pub pose: RigidPose,
    /// Latent code z (D).
    pub z: Vec<f32>,
    /// Nodal residual δU (K; zeros when the polish is off): U = Dec(z) + δU.
    pub delta_u: Vec<Vec3>,
}

/// A registrar's tracking state between frames ([`Registrar::snapshot`]).
#[derive(Clone, Debug)]
pub struct TrackSnapshot {
    track: Option<Track>,
    prev_track: Option<Track>,
    last: Option<Arc<RegistrationResult>>,
    bad_streak: usize,
    cold_next: bool,
    redetect_wait: usize,
    trunk_track: Vec<(Quat, Vec3)>,
}

/// What happened to the track on a frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum TrackState {
    /// Warm-started from the previous frame.
    Tracking,
    /// Registered from a cold start (first frame, after a loss, or `start = cold`).
    Cold,
    /// This frame completed a run of bad frames: the track is lost and the next frame
    /// cold-starts. The result is the (bad) warm registration of this frame.
    Lost,
    /// Too few scan points (the person left the view): the previous state is kept and
    /// reported unchanged.
    Empty,
    /// Not registered: a cold start for an earlier frame is still running in the background
    /// (realtime and live input, where a cold start must not hold back the frames after it).
    /// The result holds no template.
    Searching,
}

impl TrackState {
    /// The result holds a template fitted to this frame's scan (tracking, cold start or the
    /// frame that lost the track), not a kept or missing one.
    pub fn fitted_this_frame(self) -> bool {
        matches!(self, Self::Tracking | Self::Cold | Self::Lost)
    }
}

/// Per-frame registration quality (scan→model, point-to-surface distances).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Quality {
    /// Fraction of scan points within `inlier_m` of the deformed template.
    pub inlier_ratio: f32,
    /// Mean scan→model distance, millimetres.
    pub mean_mm: f32,
    /// Median scan→model distance, millimetres.
    pub median_mm: f32,
    /// 95th percentile scan→model distance, millimetres.
    pub p95_mm: f32,
    /// Visible template vertices.
    pub visible_vertices: usize,
    /// Whether the frame counts as bad for loss detection.
    pub bad: bool,
}

/// Wall-clock times of one `register` call, milliseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RegisterTimings {
    /// A cold start's whole solve: heading search, coarse and fine phases (0 on warm frames).
    pub cold_ms: f32,
    /// The latent (and pose) solve of a warm frame, and any re-detection.
    pub solve_ms: f32,
    /// The δU polish.
    pub delta_u_ms: f32,
    /// Dense correspondence and quality.
    pub correspond_ms: f32,
    /// The subject-height estimate (`subject_height_m = "estimate"`, its first full-body
    /// frames only).
    pub height_ms: f32,
    /// The whole call.
    pub total_ms: f32,
}

/// Everything registration produced for one frame.
#[derive(Clone, Debug, Default, Serialize)]
pub struct RegistrationResult {
    /// What happened to the track (`None` only in a default-constructed result).
    pub state: Option<TrackState>,
    /// Canonical → camera pose.
    pub pose: RigidPose,
    /// Latent code z.
    pub z: Vec<f32>,
    /// Nodal parameters U = Dec(z) + δU (canonical frame, K).
    pub u: Vec<Vec3>,
    /// RMS of the nodal residual δU, metres (0 when the polish is off).
    pub delta_u_rms: f32,
    /// Deformed template vertices, camera frame (template vertex order).
    pub vertices: Vec<Vec3>,
    /// Deformed node positions D(q_i), camera frame.
    pub nodes: Vec<Vec3>,
    /// Energy evaluations (each with new correspondences) this frame took, all solvers.
    pub iterations: usize,
    /// Energy at the start of the solve (after the heading search on cold starts).
    pub initial_energy: f32,
    /// Final energy terms.
    pub energy: EnergyTerms,
    /// Quality.
    pub quality: Quality,
    /// For every scan point: its nearest point on the deformed template.
    #[serde(skip)]
    pub scan_to_template: Vec<SurfaceHit>,
    /// For every template vertex: the nearest scan point if the vertex is visible and has one
    /// within the gate, else `None`.
    #[serde(skip)]
    pub template_to_scan: Vec<Option<u32>>,
    /// Heading of the cold start (radians about the up axis, 0 = facing the camera).
    pub cold_heading: Option<f32>,
    /// Bad frames in a row, this one included.
    pub bad_streak: usize,
    /// A warm frame whose re-detection (the encoder's code for this scan) fitted better than
    /// the warm solution and replaced it.
    pub redetected: bool,
    /// A re-detection candidate was tried on this warm frame (whether or not it won).
    pub redetect_tried: bool,
    /// This warm frame began its refinement at a guided start (fast motion: see
    /// [`GuideConfig::starts`](crate::register::GuideConfig::starts)) instead of the last frame's state.
    pub guided: bool,
    /// The subject's height the regularisers measured against, metres (given, or the
    /// estimate so far; `None`: the template's).
    pub subject_height_m: Option<f32>,
    /// That height is given, or an estimate that has settled.
    pub subject_height_settled: bool,
    /// Timings.
    pub timings: RegisterTimings,
}

/// Errors building a registrar.
#[derive(Debug, thiserror::Error)]
pub enum RegisterError {
    /// The prior and the basis disagree.
    #[error("prior has {prior} nodes but the basis {basis}")]
    NodeCount {
        /// Nodes of the prior.
        prior: usize,
        /// Nodes of the basis.
        basis: usize,
    },
    /// The triangles do not index the basis vertices.
    #[error("template triangles reference vertex {0}, the basis has {1}")]
    Triangles(u32, usize),
    /// Anything else (model loading, basis).
    #[error("{0}")]
    Setup(String),
}

/// Buffers reused across iterations and frames.
#[derive(Default)]
struct Buffers {
    /// Evaluations reuse the visible vertices of the current data term.
    fixed_visibility: bool,
    /// Evaluations since the last one with new nearest neighbours.
    stale_evals: usize,
    /// A refinement's abandonment test (a re-detection candidate's fine phase): after this
    /// many steps, a lowest energy above this one stops it (`None`: off).
    give_up: Option<(usize, f32)>,
    /// The last refinement stopped at `give_up`.
    gave_up: bool,
    cur: DataTerm,
    trial: DataTerm,
    u_dec: Vec<Vec3>,
    u: Vec<Vec3>,
    t_u_dec: Vec<Vec3>,
    t_u: Vec<Vec3>,
    grad_vc: Vec<Vec3>,
    grad_u: Vec<Vec3>,
    reg_scratch: Vec<Vec3>,
    grad_z: Vec<f32>,
    jac: Vec<f32>,
    hz: Vec<f64>,
    a: Vec<f64>,
    rhs: Vec<f64>,
    m: Vec<f32>,
    mj: Vec<f32>,
    canon: Vec<Vec3>,
    dists: Vec<f32>,
    /// `cur.visible` is the visibility of the track's vertices as seen by this camera (the
    /// last frame's final test): a warm start from the unchanged track reuses it.
    track_visibility: Option<Intrinsics>,
}

/// The registration stage: one track, its state and all buffers.
///
/// See the module documentation of [`crate::register`] for the method.
pub struct Registrar {
    prior: Box<dyn LatentPrior>,
    basis: Arc<Basis>,
    triangles: Vec<[u32; 3]>,
    adjacency: VertexTriangles,
    /// L = Σ_i G_iᵀ G_i over the nodes (G_i: the ∇Φ_j(q_i)), K×K: the curvature proxy of
    /// the regularisers, ARAP + volume ≲ c·Σ_i ‖∇δu(q_i)‖² near a rigid state.
    smooth: Vec<f32>,
    cfg: RegisterConfig,
    track: Option<Track>,
    prev_track: Option<Track>,
    /// The last frame's result, shared: a [`TrackSnapshot`] (taken before every paced frame)
    /// copies no result.
    last: Option<Arc<RegistrationResult>>,
    bad_streak: usize,
    cold_next: bool,
    /// Warm frames left before re-detection may be tried again.
    redetect_wait: usize,
    /// Re-detections are not run here: [`Registrar::search_wanted`] asks the caller to run
    /// them elsewhere (the pipeline's background thread) and to offer the result back.
    defer_searches: bool,
    /// The last frame asked for such a search.
    search_wanted: bool,
    /// A state offered for the next frame to start from where it fits better
    /// ([`Registrar::offer`]).
    offered: Option<Track>,
    /// A second result for scoring a re-detection candidate.
    spare: RegistrationResult,
    scan_tree: PointTree,
    solve_points: Vec<Vec3>,
    buffers: Buffers,
    /// The trunk's rigid pose ([`crate::model::data::trunk_pose`]) in the last (up to) two
    /// consecutive good fits, oldest first: what a body-frame prior's starts carry on
    /// ([`Registrar::carried_trunk`]).
    trunk_track: Vec<(Quat, Vec3)>,
    /// The rest template's trunk vertices ([`crate::model::data::trunk_vertices`]) and their
    /// centroid.
    trunk: (Vec<u32>, Vec3),
    /// The size the regularisers measure the deformation from, relative to the template's
    /// (`register.subject_height_m` over [`template_height`]; none: the template's own).
    rest_scale: Option<f32>,
    /// The subject's height as this track estimates it (`subject_height_m = "estimate"`;
    /// none otherwise, and in search twins: they use the rest scale they were made with).
    height: Option<HeightEstimate>,
}

/// The current solution inside a frame.
#[derive(Clone)]
struct Solution {
    pose: RigidPose,
    z: Vec<f32>,
    du: Vec<Vec3>,
    e: EnergyTerms,
}

impl Registrar {
    /// A registrar for the template `triangles` over `basis` with the latent `prior`.
    pub fn new(
        prior: Box<dyn LatentPrior>,
        basis: Arc<Basis>,
        triangles: Vec<[u32; 3]>,
        cfg: RegisterConfig,
    ) -> Result<Self, RegisterError> {
        if prior.n_nodes() != basis.n_nodes() {
            return Err(RegisterError::NodeCount {
                prior: prior.n_nodes(),
                basis: basis.n_nodes(),
            });
        }
        let n = basis.n_vertices();
        if let Some(&bad) = triangles.iter().flatten().find(|&&i| i as usize >= n) {
            return Err(RegisterError::Triangles(bad, n));
        }
        let adjacency = VertexTriangles::new(n, &triangles);
        let smooth = smoothness_matrix(&basis);
        Ok(Self::untracked(
            prior, basis, triangles, adjacency, smooth, cfg,
        ))
    }

    /// A second registrar on the same prior, basis, template, configuration and rest scale,
    /// with no track and buffers of its own: the several-people tracker gives each person
    /// one. Estimating heights, it starts an estimate of its own (a new person).
    pub fn twin(&self) -> Registrar {
        let mut twin = Self::untracked(
            self.prior.boxed_clone(),
            self.basis.clone(),
            self.triangles.clone(),
            self.adjacency.clone(),
            self.smooth.clone(),
            self.cfg.clone(),
        );
        twin.rest_scale = self.rest_scale;
        twin
    }

    /// A [`Registrar::twin`] for cold-start searches run elsewhere (the pipeline's and the
    /// several-people tracker's background threads): it measures against this registrar's
    /// rest scale and does not estimate the subject's height (its fits are offered back).
    pub fn search_twin(&self) -> Registrar {
        let mut twin = self.twin();
        twin.height = None;
        twin
    }

    /// A registrar on these parts with no track yet (the first frame cold-starts) and empty
    /// buffers.
    fn untracked(
        prior: Box<dyn LatentPrior>,
        basis: Arc<Basis>,
        triangles: Vec<[u32; 3]>,
        adjacency: VertexTriangles,
        smooth: Vec<f32>,
        cfg: RegisterConfig,
    ) -> Self {
        let trunk = crate::model::data::trunk_vertices(&basis.rest);
        let trunk_centre =
            trunk.iter().map(|&i| basis.rest[i as usize]).sum::<Vec3>() / trunk.len().max(1) as f32;
        let rest_scale = subject_scale(&basis, &cfg);
        let height =
            (cfg.subject_height_m == SubjectHeight::Estimate).then(HeightEstimate::default);
        Self {
            prior,
            basis,
            triangles,
            adjacency,
            smooth,
            cfg,
            track: None,
            prev_track: None,
            last: None,
            bad_streak: 0,
            cold_next: true,
            redetect_wait: 0,
            defer_searches: false,
            search_wanted: false,
            offered: None,
            spare: RegistrationResult::default(),
            scan_tree: PointTree::default(),
            solve_points: Vec::new(),
            buffers: Buffers::default(),
            trunk_track: Vec::new(),
            trunk: (trunk, trunk_centre),
            rest_scale,
            height,
        }
    }

    /// The trunk pose that the last two good fits extrapolate to: their last turn of the
    /// trunk's up axis repeated (constant angular velocity) and the trunk's centre moved on
    /// in a straight line (its origin, on the floor between the rest body's feet, swings with
    /// every turn). Fitted to the fits' vertices, so it is free of the pose's gauge (the
    /// rotation the pose and the latent code share). Returns the carried up axis and the
    /// trunk's origin; none without two consecutive good fits.
    pub(crate) fn carried_trunk(&self) -> Option<(Vec3, Vec3)> {
        let [(r1, t1), (r2, t2)] = &self.trunk_track[..] else {
            return None;
        };
        let (a1, a2) = (*r1 * Vec3::Y, *r2 * Vec3::Y);
        let turn = Quat::from_rotation_arc(a1, a2);
        let axis = (turn * a2).normalize();
        let rotation = turn * *r2;
        let m_rest = self.trunk.1;
        let (m1, m2) = (*r1 * m_rest + *t1, *r2 * m_rest + *t2);
        let origin = m2 + (m2 - m1) - rotation * m_rest;
        Some((axis, origin))
    }

    /// Records the trunk of this frame's fit for [`Registrar::carried_trunk`] (a bad fit ends
    /// the run of good ones). Only a body-frame prior's starts read it: a floor-frame one
    /// skips the fit.
    fn record_trunk(&mut self, out: &RegistrationResult) {
        if self.prior.frame() != crate::model::data::CanonicalFrame::Body {
            return;
        }
        if out.quality.bad || out.vertices.len() != self.basis.n_vertices() {
            self.trunk_track.clear();
            return;
        }
        let pose = crate::model::data::trunk_pose(&self.basis.rest, &self.trunk.0, &out.vertices);
        self.trunk_track.push(pose);
        if self.trunk_track.len() > 2 {
            self.trunk_track.remove(0);
        }
    }

    /// Whether the next frame with enough points starts cold because the track is missing or
    /// was lost (not because the configuration asks for a cold start on every frame).
    pub fn needs_cold_start(&self) -> bool {
        self.track.is_none() || self.cold_next
    }

    /// With `on`, a warm frame whose fit calls for a re-detection (a weak fit or fast
    /// motion; below `cold.accept_inlier_ratio` that is a whole cold start) does not run it:
    /// the frame keeps its warm fit and [`Registrar::search_wanted`] says one is due. The
    /// caller runs the frame again on a [`Registrar::twin`] resumed from the
    /// [`Registrar::snapshot`] taken before it, and hands the result to [`Registrar::offer`].
    pub fn defer_searches(&mut self, on: bool) {
        self.defer_searches = on;
    }

    /// The last frame's re-detection was deferred (see [`Registrar::defer_searches`]).
    pub fn search_wanted(&self) -> bool {
        self.search_wanted
    }

    /// The state the next frame starts from (track, the last result, loss and re-detection
    /// counters): with [`Registrar::resume`], a twin registers that frame as this registrar
    /// would.
    pub fn snapshot(&self) -> TrackSnapshot {
        TrackSnapshot {
            track: self.track.clone(),
            prev_track: self.prev_track.clone(),
            last: self.last.clone(),
            bad_streak: self.bad_streak,
            cold_next: self.cold_next,
            redetect_wait: self.redetect_wait,
            trunk_track: self.trunk_track.clone(),
        }
    }

    /// Takes over the state of a [`Registrar::snapshot`] (of this registrar or another on the
    /// same prior and basis).
    pub fn resume(&mut self, state: TrackSnapshot) {
        self.track = state.track;
        self.prev_track = state.prev_track;
        self.last = state.last;
        self.bad_streak = state.bad_streak;
        self.cold_next = state.cold_next;
        self.redetect_wait = state.redetect_wait;
        self.trunk_track = state.trunk_track;
        self.offered = None;
        // The visibility in the work buffers is not this state's.
        self.buffers.track_visibility = None;
    }

    /// Offers the `track` and `result` of a cold start or re-detection another registrar (a
    /// [`Registrar::twin`]) made on an earlier frame. Refused when it did not converge, or when
    /// it is a warm frame whose re-detection kept the warm fit (nothing new to offer). With no
    /// track (or a lost one) it becomes the track: the next frame warm-starts from it, and its
    /// result is the last frame's (the reference of the next frame's motion triggers).
    /// Otherwise it is a second start for the next frame, which takes it only if it fits that
    /// frame's scan better than the warm start does (and counts that as its re-detection):
    /// the offer belongs to an older frame, the track has moved on since. Returns whether it
    /// was taken either way.
    pub fn offer(&mut self, track: Track, result: &RegistrationResult) -> bool {
        let searched = result.state == Some(TrackState::Cold) || result.redetected;
        if result.quality.bad || !searched {
            return false;
        }
        if self.needs_cold_start() {
            self.set_track(track);
            self.last = Some(Arc::new(result.clone()));
        } else {
            self.offered = Some(track);
        }
        true
    }

    /// The configuration.
    pub fn config(&self) -> &RegisterConfig {
        &self.cfg
    }

    /// Replaces the configuration (takes effect on the next frame).
    pub fn set_config(&mut self, cfg: RegisterConfig) {
        if cfg.subject_height_m != self.cfg.subject_height_m {
            self.rest_scale = subject_scale(&self.basis, &cfg);
            self.height =
                (cfg.subject_height_m == SubjectHeight::Estimate).then(HeightEstimate::default);
        }
        self.cfg = cfg;
        self.buffers.track_visibility = None;
    }

    /// The basis.
    pub fn basis(&self) -> &Basis {
        &self.basis
    }

    /// The template triangles.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The current track state (`None` before the first frame or after `reset`).
    pub fn track(&self) -> Option<&Track> {
        self.track.as_ref()
    }

    /// Sets the track state (e.g. a ground-truth state); the next frame warm-starts from it.
    /// The last frame's result is forgotten: it belongs to the old state (an empty scan now
    /// reports this one, and the motion triggers have no last energy to compare with).
    pub fn set_track(&mut self, track: Track) {
        self.offered = None;
        self.prev_track = None;
        self.last = None;
        self.track = Some(track);
        self.trunk_track.clear();
        self.buffers.track_visibility = None;
        self.cold_next = false;
        self.bad_streak = 0;
        self.redetect_wait = 0;
    }

    /// The template vertices of the last frame's fit (camera frame), when it was good.
    pub fn last_good_vertices(&self) -> Option<&[Vec3]> {
        self.last
            .as_ref()
            .filter(|l| !l.quality.bad && !l.vertices.is_empty())
            .map(|l| &l.vertices[..])
    }

    /// The subject's height the regularisers measure against (metres) and whether it is
    /// settled: a given height is; an estimate is once [`super::height::HEIGHT_FRAMES`] full-body
    /// frames were seen. `None`: the template's.
    pub fn subject_height(&self) -> Option<(f32, bool)> {
        match (&self.height, self.cfg.subject_height_m) {
            (_, SubjectHeight::Known(h)) => Some((h, true)),
            (Some(est), _) => est.current().map(|h| (h, est.settled().is_some())),
            _ => None,
        }
    }

    /// Forgets the track: the next frame cold-starts.
    pub fn reset(&mut self) {
        self.restart_height();
        self.offered = None;
        self.track = None;
        self.prev_track = None;
        self.last = None;
        self.trunk_track.clear();
        self.bad_streak = 0;
        self.cold_next = true;
        self.redetect_wait = 0;
    }

    /// Latent size D.
    pub fn latent_dim(&self) -> usize {
        self.prior.latent_dim()
    }

    /// Registers one scan (allocating form of [`Registrar::register_into`]).
    pub fn register(&mut self, scan: &Scan, camera: &Intrinsics) -> RegistrationResult {
        let mut out = RegistrationResult::default();
        self.register_into(scan, camera, &mut out);
        out
    }

    /// Registers one scan into `out` (its buffers are reused). The phases, in order: the
    /// start (a cold start, or the warm start and its refinement), the δU polish, dense
    /// correspondence, a re-detection when the fit calls for one, the nodal residual for a
    /// fit the latent space cannot explain, and the track's new state.
    pub fn register_into(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        out: &mut RegistrationResult,
    ) {
        let t0 = Instant::now();
        self.search_wanted = false;
        if scan.len() < self.cfg.min_points.max(1) {
            self.report_empty(scan, out);
            out.timings = RegisterTimings {
                total_ms: ms(t0),
                ..Default::default()
            };
            return;
        }
        let cold = self.track.is_none() || self.cold_next || self.cfg.start == StartMode::Cold;
        self.prepare(scan);
        let mut f = Tally::default();
        // The last frame's final energy, against which a start energy marks fast motion.
        let last_energy = self.last.as_ref().map(|l| l.energy.total());
        let tc = Instant::now();
        let (mut sol, initial_energy) = if cold {
            let (sol, h, n, e0) = self.cold_solve(scan, camera);
            f.evals += n;
            f.heading = Some(h);
            f.timings.cold_ms = ms(tc);
            (sol, e0)
        } else {
            let started = self.warm_solve(scan, camera, last_energy, &mut f);
            f.timings.solve_ms = ms(tc);
            started
        };
        self.polish(scan, camera, &mut sol, &mut f);
        let tcor = Instant::now();
        self.finish(scan, camera, &sol, out);
        f.timings.correspond_ms = ms(tcor);
        // A start offered by a background re-detection counts as this frame's re-detection.
        out.redetected = f.offered_start;
        out.redetect_tried = f.offered_start;
        out.guided = f.guided;
        let motion = fast_motion(self.cfg.redetect.motion_ratio, initial_energy, last_energy);
        self.redetect_if_called_for(scan, camera, cold, motion, &mut sol, out, &mut f);
        self.explain_the_rest(scan, camera, &mut sol, out, &mut f);
        self.update_state(scan, camera, cold, sol, initial_energy, out, &mut f);
        f.timings.total_ms = ms(t0);
        out.timings = f.timings;
        self.record_trunk(out);
        self.estimate_height(scan, out);
        self.last = Some(Arc::new(out.clone()));
    }

    /// `subject_height_m = "estimate"`: a good frame's fit adds to the height estimate and
    /// the regularisers' rest scale follows it until it settles.
    fn estimate_height(&mut self, scan: &Scan, out: &mut RegistrationResult) {
        if out.state == Some(TrackState::Lost) {
            self.restart_height();
        }
        let Some(est) = &mut self.height else {
            self.report_height(out);
            return;
        };
        if out.quality.bad {
            self.report_height(out);
            return;
        }
        let t = Instant::now();
        if let Some(held) = est.settled() {
            if let Some(now) = est.check(&self.triangles, &scan.points, &out.scan_to_template) {
                tracing::info!(
                    "subject height: the body measures {now:.3} m, not the {held:.3} m it settled at, three checks in a row: another subject? estimating afresh"
                );
                est.restart();
                self.rest_scale = None;
            }
            out.timings.height_ms = ms(t);
            out.timings.total_ms += out.timings.height_ms;
            self.report_height(out);
            return;
        }
        if let Some(h) = est.observe(&self.triangles, &scan.points, &out.scan_to_template) {
            let template = template_height(&self.basis);
            if template > 0.0 {
                self.rest_scale = Some(h / template);
            }
            if let (Some(held), Some(fit)) = (est.settled(), est.last_fit()) {
                let p = &fit.params;
                tracing::info!(
                    "subject height settled at {held:.3} m over {} full-body frames (last frame's body: gender {:.2}, age {:.2}, weight {:.2}, height {:.2})",
                    est.frames(),
                    p.gender,
                    p.age,
                    p.weight,
                    p.height
                );
            }
        }
        out.timings.height_ms = ms(t);
        out.timings.total_ms += out.timings.height_ms;
        self.report_height(out);
    }

    fn report_height(&self, out: &mut RegistrationResult) {
        let h = self.subject_height();
        out.subject_height_m = h.map(|h| h.0);
        out.subject_height_settled = h.is_some_and(|h| h.1);
    }

    /// A new track may be a new subject: its height is estimated afresh.
    fn restart_height(&mut self) {
        if let Some(est) = &mut self.height {
            if est.frames() > 0 {
                tracing::info!("subject height: the track was lost; estimating it afresh");
            }
            est.restart();
            self.rest_scale = None;
        }
    }

    /// An empty or tiny scan: keep everything, report the previous frame's result.
    fn report_empty(&mut self, scan: &Scan, out: &mut RegistrationResult) {
        self.trunk_track.clear();
        match &self.last {
            Some(last) => {
                out.clone_from(last);
                out.scan_to_template.clear();
                out.iterations = 0;
            }
            None => {
                *out = RegistrationResult::default();
                if let Some(t) = &self.track {
                    out.pose = t.pose;
                    out.z = t.z.clone();
                }
            }
        }
        out.quality.inlier_ratio = 0.0;
        out.template_to_scan.clear();
        out.template_to_scan.resize(self.basis.n_vertices(), None);
        out.state = Some(TrackState::Empty);
        out.cold_heading = None;
        // Nothing was solved on this frame (the summary counts re-detections per frame).
        out.redetected = false;
        out.redetect_tried = false;
        out.guided = false;
        tracing::debug!(
            "registration: scan has {} points (< {}), keeping the previous state",
            scan.len(),
            self.cfg.min_points
        );
    }

    /// Dense correspondence, quality and the outputs of the final solution (the current data
    /// term holds its evaluation).
    fn finish(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        sol: &Solution,
        out: &mut RegistrationResult,
    ) {
        let buf = &mut self.buffers;
        let cur = &mut buf.cur;
        let tris = &self.triangles;
        let adj = &self.adjacency;
        // Full visibility of the final pose (the solve may have reused or subsampled it), and
        // a tree over the final vertices (the last evaluation may have reused its pairs).
        // The tree's build is sequential: the visibility test runs beside it.
        let DataTerm {
            verts,
            normals,
            visible,
            zbuffer,
            template_tree,
            tree_fresh,
            ..
        } = cur;
        let (downscale, tolerance) = (self.cfg.zbuffer_downscale, self.cfg.zbuffer_tolerance_m);
        let ((), visible_count) = rayon::join(
            || {
                if !*tree_fresh {
                    template_tree.rebuild(verts);
                }
            },
            || {
                vertex_normals_into(verts, tris, normals);
                zbuffer.visible_vertices(
                    (verts, normals, tris),
                    &scan.occluders,
                    camera,
                    downscale,
                    tolerance,
                    visible,
                )
            },
        );
        *tree_fresh = true;
        let cur = &buf.cur;
        let verts = &cur.verts;
        let tt = &cur.template_tree;
        scan.points
            .par_iter()
            .map(|&p| refine_hit(p, tt.nearest(p).0, verts, tris, adj))
            .collect_into_vec(&mut out.scan_to_template);
        let gate2 = self.cfg.gate_m * self.cfg.gate_m;
        let st = &self.scan_tree;
        verts
            .par_iter()
            .zip(&cur.visible)
            .map(|(&v, &vis)| {
                if !vis {
                    return None;
                }
                let (si, d2) = st.nearest(v);
                (si != u32::MAX && d2 <= gate2).then_some(si)
            })
            .collect_into_vec(&mut out.template_to_scan);
        buf.dists.clear();
        buf.dists
            .extend(out.scan_to_template.iter().map(|h| h.distance));
        let n = buf.dists.len().max(1);
        let inliers = buf
            .dists
            .iter()
            .filter(|&&d| d < self.cfg.track.inlier_m)
            .count();
        let mean = buf.dists.iter().map(|&d| d as f64).sum::<f64>() / n as f64;
        // The order statistics without a full sort: the 95th percentile's element, then the
        // median's among those below it (the values a sorted array holds there).
        let at = |q: f32| ((buf.dists.len() as f32 - 1.0) * q).round() as usize;
        let (i50, i95) = (at(0.5), at(0.95));
        let mut p95 = 0.0;
        let mut median = 0.0;
        if !buf.dists.is_empty() {
            let (below, &mut v95, _) = buf.dists.select_nth_unstable_by(i95, f32::total_cmp);
            p95 = v95;
            median = if i50 < i95 {
                *below.select_nth_unstable_by(i50, f32::total_cmp).1
            } else {
                v95
            };
        }
        let inlier_ratio = inliers as f32 / n as f32;
        out.quality = Quality {
            inlier_ratio,
            mean_mm: mean as f32 * 1e3,
            median_mm: median * 1e3,
            p95_mm: p95 * 1e3,
            visible_vertices: visible_count,
            bad: inlier_ratio < self.cfg.track.bad_inlier_ratio
                || median > self.cfg.track.bad_median_m,
        };
        out.pose = sol.pose;
        out.z.clone_from(&sol.z);
        out.u.clone_from(&buf.u);
        let k = sol.du.len().max(1);
        out.delta_u_rms =
            (sol.du.iter().map(|d| d.length_squared()).sum::<f32>() / k as f32).sqrt();
        out.vertices.clone_from(verts);
        out.nodes.clear();
        out.nodes.resize(self.basis.n_nodes(), Vec3::ZERO);
        if self.basis.deform_nodes_into(&buf.u, &mut out.nodes).is_ok() {
            for p in out.nodes.iter_mut() {
                *p = sol.pose.apply(*p);
            }
        }
        out.energy = sol.e;
    }

    /// Fits a track state to template vertices given in the camera frame (e.g. ground truth):
    /// a canonical pose (up from `floor` or −Y, heading from a rigid fit, origin on the floor
    /// under the vertices' centroid), U by least squares (Φ·U ≈ pose⁻¹(V) − rest), z by
    /// Gauss-Newton on ‖Dec(z) − U‖² from Enc, and δU = U − Dec(z). Returns the track and the
    /// RMS of Φ·U against the vertices (metres).
    pub fn fit_track(&mut self, vertices: &[Vec3], floor: Option<&Plane>) -> (Track, f32) {
        let basis = self.basis.clone();
        let (pose, u, rms) = super::fit::fit_vertices(&basis, vertices, floor);
        let canon: Vec<Vec3> = vertices.iter().map(|&p| pose.inverse_apply(p)).collect();
        let z0 = self.prior.encode(&canon);
        let (z, du) = self.fit_latent(&u, z0, 15);
        (
            Track {
                pose,
                z,
                delta_u: du,
            },
            rms,
        )
    }

    /// Fits z to nodal parameters: Gauss-Newton on ‖Dec(z) − U‖² from `z0`; returns z and the
    /// residual δU = U − Dec(z).
    pub fn fit_latent(
        &mut self,
        u: &[Vec3],
        z0: Vec<f32>,
        iterations: usize,
    ) -> (Vec<f32>, Vec<Vec3>) {
        let d = self.prior.latent_dim();
        let k = self.basis.n_nodes();
        let mut z = z0;
        let mut dec = vec![Vec3::ZERO; k];
        let mut jac = vec![0.0f32; 3 * k * d];
        let mut mu = 1e-3f64;
        let cost = |dec: &[Vec3]| {
            dec.iter()
                .zip(u)
                .map(|(a, b)| (*a - *b).length_squared() as f64)
                .sum::<f64>()
        };
        self.prior.decode(&z, &mut dec);
        let mut e = cost(&dec);
        for _ in 0..iterations {
            self.prior.jacobian(&mut jac);
            let r: Vec<f64> = dec
                .iter()
                .zip(u)
                .flat_map(|(a, b)| (*a - *b).to_array())
                .map(|v| v as f64)
                .collect();
            let mut h = vec![0.0f64; d * d];
            let mut g = vec![0.0f64; d];
            for (row, &rv) in jac.chunks_exact(d).zip(&r) {
                for i in 0..d {
                    let ji = row[i] as f64;
                    g[i] += ji * rv;
                    for j in 0..d {
                        h[i * d + j] += ji * row[j] as f64;
                    }
                }
            }
            let tr = (0..d).map(|i| h[i * d + i]).sum::<f64>() / d as f64;
            let mut improved = false;
            for _ in 0..6 {
                let mut a = h.clone();
                for i in 0..d {
                    a[i * d + i] += mu * tr + 1e-12;
                }
                let mut step: Vec<f64> = g.iter().map(|v| -v).collect();
                if !cholesky_solve(&mut a, d, &mut step) {
                    mu *= 10.0;
                    continue;
                }
                let zt: Vec<f32> = z.iter().zip(&step).map(|(a, s)| a + *s as f32).collect();
                self.prior.decode(&zt, &mut dec);
                let et = cost(&dec);
                if et < e {
                    z = zt;
                    e = et;
                    mu = (mu / 3.0).max(1e-9);
                    improved = true;
                    break;
                }
                mu *= 4.0;
            }
            self.prior.decode(&z, &mut dec);
            if !improved {
                break;
            }
        }
        let du = u.iter().zip(&dec).map(|(a, b)| *a - *b).collect();
        (z, du)
    }
}

/// Median of ‖a_i − b_i‖ (`scratch` is reused).
/// Standing height of the template's rest shape: its vertical extent, metres.
pub fn template_height(basis: &Basis) -> f32 {
    let (lo, hi) = basis
        .rest
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v.y), hi.max(v.y))
        });
    if hi > lo {
        hi - lo
    } else {
        0.0
    }
}

/// The regularisers' rest scale for `register.subject_height_m`: the subject's height over the
/// template's, the same at every node (docs/experiments/body-shape.md: a reference in the
/// subject's whole shape, node by node, measured worse).
fn subject_scale(basis: &Basis, cfg: &RegisterConfig) -> Option<f32> {
    let SubjectHeight::Known(height) = cfg.subject_height_m else {
        return None;
    };
    let template = template_height(basis);
    (template > 0.0).then(|| height / template)
}

fn median_distance(a: &[Vec3], b: &[Vec3], scratch: &mut Vec<f32>) -> f32 {
    scratch.clear();
    scratch.extend(a.iter().zip(b).map(|(p, q)| p.distance(*q)));
    if scratch.is_empty() {
        return f32::INFINITY;
    }
    let mid = scratch.len() / 2;
    *scratch.select_nth_unstable_by(mid, f32::total_cmp).1
}

fn ms(t: Instant) -> f32 {
    t.elapsed().as_secs_f32() * 1e3
}
