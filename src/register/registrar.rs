//! The per-track registration state machine (docs/design.md §5): one frame's flow (start, solve,
//! re-detection, quality, loss), the result types and the track's state. Where a frame's
//! refinement starts (cold start, guided start, re-detection candidate) is in `starts`; the
//! optimisers (energy evaluation, Gauss-Newton, Adam, δU) are in `solve`.

mod solve;
mod starts;

pub use starts::{canonical_frame, heading_rotation};

use super::config::{fast_motion, quiet_frame, RegisterConfig, Solver, StartMode};
use super::correspond::{refine_hit, SurfaceHit, VertexTriangles};
use super::geometry::RigidPose;
use super::latent::LatentPrior;
use super::objective::{DataTerm, EnergyTerms, PointTree};
use crate::camera::Intrinsics;
use crate::deform::Basis;
use crate::geom::{cholesky_solve, vertex_normals_into};
use crate::preprocess::{Plane, Scan};
use glam::Vec3;
use rayon::prelude::*;
use serde::Serialize;
use solve::{smoothness_matrix, Ctx};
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
    last: Option<RegistrationResult>,
    bad_streak: usize,
    cold_next: bool,
    redetect_wait: usize,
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
    /// [`RegisterConfig::guide_starts`]) instead of the last frame's state.
    pub guided: bool,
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
struct Work {
    /// `jac` holds a valid Jacobian.
    jac_valid: bool,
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
    /// Frames since `jac` was computed (`usize::MAX`: invalid).
    jac_age: usize,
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
    last: Option<RegistrationResult>,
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
    w: Work,
}

/// The current solution inside a frame.
#[derive(Clone)]
struct Sol {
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
        Ok(Self {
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
            w: Work::default(),
        })
    }

    /// A second registrar on the same prior, basis, template and configuration, with no track
    /// and buffers of its own: the pipeline runs cold starts on one in the background.
    pub fn twin(&self) -> Registrar {
        Self {
            prior: self.prior.boxed_clone(),
            basis: self.basis.clone(),
            triangles: self.triangles.clone(),
            adjacency: self.adjacency.clone(),
            smooth: self.smooth.clone(),
            cfg: self.cfg.clone(),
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
            w: Work::default(),
        }
    }

    /// Whether the next frame with enough points starts cold because the track is missing or
    /// was lost (not because the configuration asks for a cold start on every frame).
    pub fn needs_cold_start(&self) -> bool {
        self.track.is_none() || self.cold_next
    }

    /// With `on`, a warm frame whose fit calls for a re-detection (a weak fit or fast
    /// motion; below `cold_accept_inlier_ratio` that is a whole cold start) does not run it:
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
        self.offered = None;
        // The visibility in the work buffers is not this state's.
        self.w.track_visibility = None;
    }

    /// Offers the `track` and `result` of a cold start or re-detection another registrar (a
    /// [`Registrar::twin`]) made on an earlier frame. Refused when it did not converge. With no
    /// track (or a lost one) it becomes the track: the next frame warm-starts from it, and its
    /// result is the last frame's (the reference of the next frame's motion triggers).
    /// Otherwise it is a second start for the next frame, which takes it only if it fits that
    /// frame's scan better than the warm start does (and counts that as its re-detection):
    /// the offer belongs to an older frame, the track has moved on since. Returns whether it
    /// was taken either way.
    pub fn offer(&mut self, track: Track, result: &RegistrationResult) -> bool {
        if result.quality.bad {
            return false;
        }
        if self.needs_cold_start() {
            self.set_track(track);
            self.last = Some(result.clone());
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
        self.cfg = cfg;
        self.w.track_visibility = None;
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
        self.w.track_visibility = None;
        self.cold_next = false;
        self.bad_streak = 0;
        self.redetect_wait = 0;
    }

    /// Forgets the track: the next frame cold-starts.
    pub fn reset(&mut self) {
        self.offered = None;
        self.track = None;
        self.prev_track = None;
        self.last = None;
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

    /// Registers one scan into `out` (its buffers are reused).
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
        self.scan_tree.rebuild(&scan.points);
        let stride = scan.len().div_ceil(self.cfg.solve_points.max(1)).max(1);
        self.solve_points.clear();
        self.solve_points
            .extend(scan.points.iter().step_by(stride).copied());
        self.w.fixed_visibility = false;
        self.w.stale_evals = 0;
        let k = self.basis.n_nodes();
        let mut timings = RegisterTimings::default();
        let mut evals = 0;
        let mut heading = None;
        let mut guided = false;
        // The frame started from an offered state.
        let mut offered_start = false;
        // The last frame's final energy, against which a start energy marks fast motion.
        let last_energy = self.last.as_ref().map(|l| l.energy.total());
        let tc = Instant::now();
        let (mut sol, initial_energy) = if cold {
            let (sol, h, n, e0) = self.cold_solve(scan, camera);
            evals += n;
            heading = Some(h);
            timings.cold_ms = ms(tc);
            (sol, e0)
        } else {
            let tr = self.track.as_ref().expect("warm start has a track");
            let mut st = tr.clone();
            if self.cfg.start == StartMode::ConstantVelocity {
                if let Some(prev) = &self.prev_track {
                    st.pose = tr.pose.extrapolate(&prev.pose);
                    for (z, (a, b)) in st.z.iter_mut().zip(tr.z.iter().zip(&prev.z)) {
                        *z = a + (a - b);
                    }
                }
            }
            if st.delta_u.len() != k {
                st.delta_u = vec![Vec3::ZERO; k];
            }
            let decay = self.cfg.delta_u_decay.clamp(0.0, 1.0);
            // The track's vertices unchanged (no extrapolation, no δU decay) and the same
            // camera: the last frame's final visibility test is this start's.
            let same_start = self.cfg.start == StartMode::Warm
                && (decay == 1.0 || st.delta_u.iter().all(|d| *d == Vec3::ZERO))
                && self.w.track_visibility == Some(*camera);
            st.delta_u.iter_mut().for_each(|d| *d *= decay);
            if same_start {
                self.w.cur.take_visibility(self.cfg.max_visible);
                self.w.fixed_visibility = true;
                // The last frame's pairs are due for renewal: new pairs for the new scan.
                self.w.stale_evals = self.cfg.correspondence_every;
            }
            let solver = self.cfg.solver;
            let relin_every = self.cfg.relinearise_every.max(1);
            let mut ctx = Ctx::new(self, &scan.points, camera);
            let mut e = ctx.eval_trial(&st.pose, &st.z, &st.delta_u);
            ctx.accept();
            ctx.w.fixed_visibility = !ctx.cfg.visibility_every_iteration;
            evals += 1;
            let mut sol = Sol {
                pose: st.pose,
                z: st.z,
                du: st.delta_u,
                e,
            };
            // A state another registrar found for an earlier frame ([`Registrar::offer`]):
            // the start where it fits this scan better.
            if let Some(mut alt) = self.offered.take() {
                if alt.delta_u.len() != k {
                    alt.delta_u = vec![Vec3::ZERO; k];
                }
                let mut ctx = Ctx::new(self, &scan.points, camera);
                let fixed = std::mem::replace(&mut ctx.w.fixed_visibility, false);
                let e_alt = ctx.eval_trial(&alt.pose, &alt.z, &alt.delta_u);
                evals += 1;
                if e_alt.total() < sol.e.total() {
                    ctx.accept();
                    sol = Sol {
                        pose: alt.pose,
                        z: alt.z,
                        du: alt.delta_u,
                        e: e_alt,
                    };
                    e = e_alt;
                    offered_start = true;
                }
                ctx.w.fixed_visibility = fixed;
                // The trial buffer holds the offer's evaluation; the current one is the start.
                ctx.w.stale_evals = ctx.cfg.correspondence_every;
            }
            if self.cfg.guide_starts > 0
                && fast_motion(self.cfg.guide_motion_ratio, e.total(), last_energy)
            {
                let (n, moved) = self.guide_start(scan, camera, &mut sol);
                evals += n;
                guided = moved;
            }
            // A still subject: its warm start is already close.
            let quiet = self.cfg.quiet_iterations > 0
                && !guided
                && quiet_frame(self.cfg.quiet_motion_ratio, sol.e.total(), last_energy);
            let steps = if quiet {
                self.cfg.quiet_iterations
            } else {
                self.cfg.max_iterations
            };
            let mut ctx = Ctx::new(self, &scan.points, camera);
            // A guided or offered start has left the frame's linearisation point.
            let relin = guided || offered_start || ctx.w.jac_age + 1 >= relin_every;
            ctx.w.jac_age = ctx.w.jac_age.saturating_add(1);
            evals += match solver {
                Solver::GaussNewton => ctx.gauss_newton(&mut sol, steps, relin),
                Solver::Adam => ctx.adam(&mut sol, steps, 1) + ctx.polish(&mut sol),
            };
            (sol, e.total())
        };
        if !cold {
            timings.solve_ms = ms(tc);
        }
        {
            let cfg = self.cfg.clone();
            let mut ctx = Ctx::new(self, &scan.points, camera);
            if cfg.delta_u && cfg.delta_u_iterations > 0 {
                let td = Instant::now();
                evals += ctx.delta_u_polish(&mut sol, cfg.delta_u_iterations);
                timings.delta_u_ms = ms(td);
            }
        }
        let tcor = Instant::now();
        self.finish(scan, camera, &sol, out);
        timings.correspond_ms = ms(tcor);
        // A start offered by a background re-detection counts as this frame's re-detection.
        out.redetected = offered_start;
        out.redetect_tried = offered_start;
        out.guided = guided;
        let below = self.cfg.redetect_below_inlier;
        // A fit poorer than an accepted cold start tries on every frame; a better one that
        // still falls below `redetect_below_inlier` waits out the backoff after a failed try.
        let poor = out.quality.inlier_ratio < self.cfg.cold_accept_inlier_ratio;
        let due = cold || poor || self.redetect_wait == 0;
        self.redetect_wait = if cold {
            0
        } else {
            self.redetect_wait.saturating_sub(1)
        };
        // A collapsed fit (the subject jumped) is a loss, not a re-detection: the next frame
        // cold-starts with the full heading search.
        let collapsed = out.quality.inlier_ratio < self.cfg.lost_inlier_ratio;
        // Fast motion: the previous solution fits this scan much worse than it fitted its own.
        let motion = fast_motion(self.cfg.redetect_motion_ratio, initial_energy, last_energy);
        let weak = due && below > 0.0 && out.quality.inlier_ratio < below;
        // Elsewhere, when deferred (a poor fit's re-detection is a whole cold start).
        self.search_wanted = self.defer_searches && !cold && !collapsed && (weak || motion);
        if !cold && !collapsed && (weak || motion) && !self.search_wanted {
            let tr = Instant::now();
            let before = out.quality.inlier_ratio;
            let (better, n) = self.redetect(scan, camera, &sol, poor);
            evals += n;
            let mut kept = false;
            if let Some(c) = better {
                // Lower energy alone is not enough: a body seen side-on fits about as well
                // mirrored. A re-detection may re-pose limbs, not re-identify the body: most
                // of the template (the median vertex) must stay where the warm fit put it,
                // unless that fit is poorer than an accepted cold start.
                let mut alt = std::mem::take(&mut self.spare);
                self.finish(scan, camera, &c, &mut alt);
                let shift = median_distance(&alt.vertices, &out.vertices, &mut self.w.dists);
                tracing::trace!(
                    "re-detection candidate: inlier ratio {:.2} (warm {before:.2}), median vertex shift {:.1} cm",
                    alt.quality.inlier_ratio,
                    shift * 100.0
                );
                if shift <= self.cfg.redetect_max_shift_m || poor {
                    std::mem::swap(out, &mut alt);
                    sol = c;
                    kept = true;
                } else {
                    let mut ctx = Ctx::new(self, &scan.points, camera);
                    ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
                    ctx.accept();
                    evals += 1;
                }
                self.spare = alt;
            }
            if kept {
                out.redetected = true;
                tracing::debug!(
                    "registration: re-detection replaced the warm fit (inlier ratio {:.2} → {:.2})",
                    before,
                    out.quality.inlier_ratio
                );
            } else {
                self.redetect_wait = self.cfg.redetect_backoff;
            }
            timings.solve_ms += ms(tr);
            // Set last: a kept candidate swapped its own result into `out`.
            out.redetect_tried = true;
        }
        // A fit the latent space cannot explain gets the nodal residual after all.
        let limit = self.cfg.delta_u_above_median_mm;
        if !self.cfg.delta_u
            && limit > 0.0
            && self.cfg.delta_u_iterations > 0
            && out.quality.median_mm > limit
        {
            let td = Instant::now();
            let iterations = self.cfg.delta_u_iterations;
            let mut ctx = Ctx::new(self, &scan.points, camera);
            evals += ctx.delta_u_polish(&mut sol, iterations);
            timings.delta_u_ms = ms(td);
            let tcor = Instant::now();
            self.finish(scan, camera, &sol, out);
            timings.correspond_ms += ms(tcor);
        }
        // Tracking quality and loss.
        // A cold start must fit better than a tracked frame to be kept.
        if cold && out.quality.inlier_ratio < self.cfg.cold_accept_inlier_ratio {
            out.quality.bad = true;
        }
        let bad = out.quality.bad;
        self.bad_streak = if bad { self.bad_streak + 1 } else { 0 };
        let catastrophic = out.quality.inlier_ratio < self.cfg.lost_inlier_ratio;
        let state = if cold {
            TrackState::Cold
        } else if self.bad_streak >= self.cfg.lost_after.max(1) || catastrophic {
            TrackState::Lost
        } else {
            TrackState::Tracking
        };
        let was_cold_next = self.cold_next;
        self.cold_next = state == TrackState::Lost || (cold && bad);
        match state {
            TrackState::Lost => tracing::warn!(
                "registration: track lost after {} bad frames (inlier ratio {:.2}, median {:.1} mm); next frame cold-starts",
                self.bad_streak,
                out.quality.inlier_ratio,
                out.quality.median_mm
            ),
            TrackState::Cold if !bad => tracing::info!(
                "registration: cold start {} (heading {:.0}°, inlier ratio {:.2}, median {:.1} mm)",
                if was_cold_next && self.track.is_some() { "recovered the track" } else { "acquired the subject" },
                heading.unwrap_or(0.0).to_degrees(),
                out.quality.inlier_ratio,
                out.quality.median_mm
            ),
            TrackState::Cold => tracing::warn!(
                "registration: cold start did not converge (inlier ratio {:.2}, median {:.1} mm); retrying next frame",
                out.quality.inlier_ratio,
                out.quality.median_mm
            ),
            _ => {}
        }
        out.state = Some(state);
        out.iterations = evals;
        out.initial_energy = initial_energy;
        out.cold_heading = heading;
        out.bad_streak = self.bad_streak;
        self.prev_track = if cold { None } else { self.track.take() };
        self.track = Some(Track {
            pose: sol.pose,
            z: sol.z,
            delta_u: sol.du,
        });
        if tracing::enabled!(tracing::Level::DEBUG) {
            // The pose and z share a gauge (the decoder can tilt and shift the body too); the
            // model answers for upright frames at the floor under the scan's centroid.
            let (up, origin) = canonical_frame(&scan.points, scan.floor.as_ref());
            let track = self.track.as_ref().expect("just set");
            let tilt = (track.pose.rotation * Vec3::Y)
                .dot(up)
                .clamp(-1.0, 1.0)
                .acos();
            let z_norm = track.z.iter().map(|v| v * v).sum::<f32>().sqrt();
            tracing::debug!(
                "registration gauge: tilt {:.2}° from the up axis, translation {:.1} cm from the canonical origin, |z| {z_norm:.2}",
                tilt.to_degrees(),
                (track.pose.translation - origin).length() * 100.0
            );
        }
        // Every path above ends with the current data term at the final solution and its
        // visibility fresh (the last `finish`, or a fresh evaluation of the same vertices).
        self.w.track_visibility = Some(*camera);
        timings.total_ms = ms(t0);
        out.timings = timings;
        self.last = Some(out.clone());
    }

    /// An empty or tiny scan: keep everything, report the previous frame's result.
    fn report_empty(&mut self, scan: &Scan, out: &mut RegistrationResult) {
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
        sol: &Sol,
        out: &mut RegistrationResult,
    ) {
        let w = &mut self.w;
        let cur = &mut w.cur;
        let tris = &self.triangles;
        let adj = &self.adjacency;
        // Full visibility of the final pose (the solve may have reused or subsampled it), and
        // a tree over the final vertices (the last evaluation may have reused its pairs).
        if !cur.tree_fresh {
            cur.template_tree.rebuild(&cur.verts);
            cur.tree_fresh = true;
        }
        vertex_normals_into(&cur.verts, tris, &mut cur.normals);
        let visible_count = cur.zbuffer.visible_vertices(
            &cur.verts,
            &cur.normals,
            tris,
            camera,
            self.cfg.zbuffer_downscale,
            self.cfg.zbuffer_tolerance_m,
            &mut cur.visible,
        );
        let cur = &w.cur;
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
        w.dists.clear();
        w.dists
            .extend(out.scan_to_template.iter().map(|h| h.distance));
        let n = w.dists.len().max(1);
        let inliers = w.dists.iter().filter(|&&d| d < self.cfg.inlier_m).count();
        let mean = w.dists.iter().map(|&d| d as f64).sum::<f64>() / n as f64;
        w.dists.sort_unstable_by(f32::total_cmp);
        let pct = |q: f32| {
            w.dists
                .get(((w.dists.len() as f32 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0.0)
        };
        let inlier_ratio = inliers as f32 / n as f32;
        let median = pct(0.5);
        out.quality = Quality {
            inlier_ratio,
            mean_mm: mean as f32 * 1e3,
            median_mm: median * 1e3,
            p95_mm: pct(0.95) * 1e3,
            visible_vertices: visible_count,
            bad: inlier_ratio < self.cfg.bad_inlier_ratio || median > self.cfg.bad_median_m,
        };
        out.pose = sol.pose;
        out.z.clone_from(&sol.z);
        out.u.clone_from(&w.u);
        let k = sol.du.len().max(1);
        out.delta_u_rms =
            (sol.du.iter().map(|d| d.length_squared()).sum::<f32>() / k as f32).sqrt();
        out.vertices.clone_from(verts);
        out.nodes.clear();
        out.nodes.resize(self.basis.n_nodes(), Vec3::ZERO);
        if self.basis.deform_nodes_into(&w.u, &mut out.nodes).is_ok() {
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
