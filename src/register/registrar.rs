//! The per-track registration state machine and its solvers (DESIGN §5).

use super::config::{fast_motion, RegisterConfig, Solver, StartMode};
use super::correspond::{refine_hit, SurfaceHit, VertexTriangles};
use super::geometry::{
    cholesky_factor, cholesky_solve, cholesky_substitute, vertex_normals_into, RigidPose,
};
use super::latent::LatentPrior;
use super::objective::{DataTerm, EnergyTerms, FrameData, PointTree};
use crate::camera::Intrinsics;
use crate::deform::Basis;
use crate::preprocess::{Plane, Scan};
use glam::{Mat3, Quat, Vec3};
use rayon::prelude::*;
use serde::Serialize;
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
            spare: RegistrationResult::default(),
            scan_tree: PointTree::default(),
            solve_points: Vec::new(),
            w: Work::default(),
        })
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
            let (solver, steps) = (self.cfg.solver, self.cfg.max_iterations);
            let relin_every = self.cfg.relinearise_every.max(1);
            let mut ctx = Ctx::new(self, &scan.points, camera);
            let e = ctx.eval_trial(&st.pose, &st.z, &st.delta_u);
            ctx.accept();
            ctx.w.fixed_visibility = !ctx.cfg.visibility_every_iteration;
            evals += 1;
            let mut sol = Sol {
                pose: st.pose,
                z: st.z,
                du: st.delta_u,
                e,
            };
            if self.cfg.guide_starts > 0
                && fast_motion(self.cfg.guide_motion_ratio, e.total(), last_energy)
            {
                let (n, moved) = self.guide_start(scan, camera, &mut sol);
                evals += n;
                guided = moved;
            }
            let mut ctx = Ctx::new(self, &scan.points, camera);
            // A guided start has left the frame's linearisation point.
            let relin = guided || ctx.w.jac_age + 1 >= relin_every;
            ctx.w.jac_age = ctx.w.jac_age.saturating_add(1);
            evals += match solver {
                Solver::GaussNewton => ctx.gauss_newton(&mut sol, steps, relin),
                Solver::Adam => ctx.adam(&mut sol, steps, 1),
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
        out.redetected = false;
        out.redetect_tried = false;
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
        if !cold && !collapsed && (weak || motion) {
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

    /// A cold start's whole solve: the heading search and its refinement run coarse (a wider
    /// robust scale and gate and a larger Adam step pull limbs that start far from their scan
    /// points: [`RegisterConfig::coarse`]), then `cold_fine_steps` at the configured settings.
    /// Returns the solution, its heading, the evaluations and the energy after the heading
    /// search.
    fn cold_solve(&mut self, scan: &Scan, camera: &Intrinsics) -> (Sol, f32, usize, f32) {
        let fine = self.cfg.clone();
        self.cfg = fine.coarse();
        self.w.fixed_visibility = false;
        let (mut sol, heading, mut evals) = self.cold_start(scan, camera);
        let initial = sol.e.total();
        let solver = fine.cold_solver.unwrap_or(fine.solver);
        {
            let mut ctx = Ctx::new(self, &scan.points, camera);
            evals += match solver {
                Solver::GaussNewton => ctx.gauss_newton(&mut sol, fine.cold_iterations, true),
                Solver::Adam => ctx.adam(&mut sol, fine.adam_steps, fine.cold_visibility_every),
            };
        }
        let fine_steps = fine.cold_fine_steps;
        self.cfg = fine;
        if fine_steps > 0 {
            let mut ctx = Ctx::new(self, &scan.points, camera);
            evals += ctx.refine_from(solver, &mut sol, fine_steps);
        }
        (sol, heading, evals, initial)
    }

    /// Cold start: canonicalise (floor up axis, centroid on the floor), encode at each
    /// heading, keep the heading with the lowest data term. Returns the solution (evaluated
    /// into the current data term), its heading and the evaluations used.
    fn cold_start(&mut self, scan: &Scan, camera: &Intrinsics) -> (Sol, f32, usize) {
        let (up, origin) = canonical_frame(&scan.points, scan.floor.as_ref());
        let k = self.basis.n_nodes();
        let headings = self.cfg.headings.max(1);
        let zero = vec![Vec3::ZERO; k];
        let mut candidates: Vec<(Sol, f32)> = Vec::with_capacity(headings);
        for h in 0..headings {
            let theta = std::f32::consts::TAU * h as f32 / headings as f32;
            let pose = RigidPose {
                rotation: heading_rotation(up, theta),
                translation: origin,
                scale: 1.0,
            };
            let z = self.encode_at(&scan.points, &pose);
            let mut ctx = Ctx::new(self, &scan.points, camera);
            let e = ctx.eval_trial(&pose, &z, &zero);
            tracing::debug!(
                "cold start heading {:.0}°: data term {:.3e}",
                theta.to_degrees(),
                e.data()
            );
            candidates.push((
                Sol {
                    pose,
                    z,
                    du: zero.clone(),
                    e,
                },
                theta,
            ));
        }
        let mut evals = headings;
        candidates.sort_by(|a, b| a.0.e.data().total_cmp(&b.0.e.data()));
        // Refine the most promising headings a little before choosing: front and back views of
        // a body have similar data terms before the latent code has adapted.
        let n_refine = self.cfg.cold_candidates.clamp(1, candidates.len());
        let iters = self.cfg.cold_candidate_iterations;
        let mut best: Option<(Sol, f32)> = None;
        let mut best_is_cur = false;
        for (mut sol, theta) in candidates.into_iter().take(n_refine) {
            let mut ctx = Ctx::new(self, &scan.points, camera);
            if n_refine > 1 && iters > 0 {
                sol.e = ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
                ctx.accept();
                evals += 1 + ctx.gauss_newton(&mut sol, iters, true);
            }
            tracing::debug!(
                "cold start heading {:.0}° refined: energy {:.3e}",
                theta.to_degrees(),
                sol.e.total()
            );
            if best
                .as_ref()
                .is_none_or(|(b, _)| sol.e.total() < b.e.total())
            {
                best = Some((sol, theta));
                best_is_cur = n_refine > 1 && iters > 0;
            } else {
                best_is_cur = false;
            }
        }
        let (mut sol, theta) = best.expect("at least one heading");
        if !best_is_cur {
            let mut ctx = Ctx::new(self, &scan.points, camera);
            sol.e = ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
            ctx.accept();
            evals += 1;
        }
        (sol, theta, evals)
    }

    /// The guided start of a fast-motion frame: `guide_starts` starts evenly spaced from the
    /// warm start `sol` (its evaluation current) up to `guide_reach` of the way toward the
    /// encoder's estimate for the scan, pose and code together (the code at the track's
    /// rotation, the origin as in a cold start), each scored with new pairs and the warm
    /// start's visibility. `sol` becomes the lowest-energy one among the warm start and the
    /// starts whose median vertex stays within `redetect_max_shift_m` of the warm start's
    /// (limbs move, the body stays). Returns the evaluations used and whether `sol` moved.
    fn guide_start(&mut self, scan: &Scan, camera: &Intrinsics, sol: &mut Sol) -> (usize, bool) {
        let (target, z_enc) = self.encoder_estimate(scan, &sol.pose);
        let (n, reach) = (self.cfg.guide_starts, self.cfg.guide_reach);
        let mut ctx = Ctx::new(self, &scan.points, camera);
        // The encoder's point buffer is free again: it holds the warm start's vertices.
        let mut start_verts = std::mem::take(&mut ctx.w.canon);
        start_verts.clone_from(&ctx.w.cur.verts);
        let (pose0, z0) = (sol.pose, sol.z.clone());
        let mut moved = false;
        for j in 1..=n {
            let t = reach * j as f32 / n as f32;
            let pose = pose0.interpolate(&target, t);
            let z: Vec<f32> = z0
                .iter()
                .zip(&z_enc)
                .map(|(a, b)| a + t * (b - a))
                .collect();
            // New pairs for every start: reused ones would score it on the warm start's.
            ctx.w.stale_evals = ctx.cfg.correspondence_every;
            let e = ctx.eval_trial(&pose, &z, &sol.du);
            let w = &mut *ctx.w;
            let shift = median_distance(&w.trial.verts, &start_verts, &mut w.dists);
            if e.total() < sol.e.total() && shift <= ctx.cfg.redetect_max_shift_m {
                ctx.accept();
                *sol = Sol {
                    pose,
                    z,
                    du: std::mem::take(&mut sol.du),
                    e,
                };
                moved = true;
            }
        }
        ctx.w.canon = start_verts;
        tracing::trace!(
            "guided start: {} (energy {:.3e})",
            if moved {
                "moved"
            } else {
                "kept the warm start"
            },
            sol.e.total()
        );
        (n, moved)
    }

    /// The encoder's estimate for `scan` seen from a track at `pose`: the pose with `pose`'s
    /// rotation and the scan's canonical origin (as a cold start places it), and the
    /// encoder's code for the scan in that frame.
    fn encoder_estimate(&mut self, scan: &Scan, pose: &RigidPose) -> (RigidPose, Vec<f32>) {
        let (_, origin) = canonical_frame(&scan.points, scan.floor.as_ref());
        let target = RigidPose {
            translation: origin,
            ..*pose
        };
        let z = self.encode_at(&scan.points, &target);
        (target, z)
    }

    /// The encoder's code for `points` mapped into the canonical frame of `pose` (its
    /// rotation and translation; the encoder sees unscaled metres).
    fn encode_at(&mut self, points: &[Vec3], pose: &RigidPose) -> Vec<f32> {
        let inv = pose.rotation.inverse();
        self.w.canon.clear();
        self.w
            .canon
            .extend(points.iter().map(|&p| inv * (p - pose.translation)));
        self.prior.encode(&self.w.canon)
    }

    /// Re-detection on a warm frame. Normally the encoder's code for the scan canonicalised
    /// at the warm solution's rotation (origin as in a cold start), refined with the warm
    /// solver for `redetect_iterations` coarse steps (see [`RegisterConfig::coarse`]), then
    /// `max_iterations` fine ones. When the warm fit is `poor` (below
    /// `cold_accept_inlier_ratio`) the track may be wrong altogether: a whole cold start
    /// (heading search included) instead. Returns the candidate when its energy under the
    /// fine settings is lower (the current data term then holds it; else it holds `warm`
    /// again) and the evaluations used.
    fn redetect(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        warm: &Sol,
        poor: bool,
    ) -> (Option<Sol>, usize) {
        let fine = self.cfg.clone();
        let (mut cand, mut evals) = if poor {
            let (sol, _, n, _) = self.cold_solve(scan, camera);
            (sol, n)
        } else {
            let (pose, z) = self.encoder_estimate(scan, &warm.pose);
            let mut cand = Sol {
                pose,
                z,
                du: vec![Vec3::ZERO; self.basis.n_nodes()],
                e: EnergyTerms::default(),
            };
            self.cfg = fine.coarse();
            let mut ctx = Ctx::new(self, &scan.points, camera);
            ctx.w.fixed_visibility = false;
            let mut evals = ctx.refine_from(fine.solver, &mut cand, fine.redetect_iterations);
            self.cfg = fine.clone();
            let mut ctx = Ctx::new(self, &scan.points, camera);
            evals += ctx.refine_from(fine.solver, &mut cand, fine.max_iterations);
            (cand, evals)
        };
        // Both scored afresh (visibility and pairs of their own) under the fine settings.
        let mut ctx = Ctx::new(self, &scan.points, camera);
        ctx.w.fixed_visibility = false;
        let e_warm = ctx.eval_trial(&warm.pose, &warm.z, &warm.du);
        ctx.accept();
        let e_cand = ctx.eval_trial(&cand.pose, &cand.z, &cand.du);
        evals += 2;
        tracing::trace!(
            "re-detection: warm energy {:.3e}, candidate {:.3e}",
            e_warm.total(),
            e_cand.total()
        );
        // Gauss-Newton candidates left their own linearisation behind.
        ctx.w.jac_valid = false;
        if e_cand.total() < e_warm.total() {
            ctx.accept();
            cand.e = e_cand;
            return (Some(cand), evals);
        }
        (None, evals)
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

/// Up axis and canonical origin of a scan: the floor normal (else −Y of the camera) and the
/// centroid projected onto the floor (else onto the plane through the lowest point).
pub fn canonical_frame(points: &[Vec3], floor: Option<&Plane>) -> (Vec3, Vec3) {
    let n = points.len().max(1) as f32;
    let c = points.iter().copied().sum::<Vec3>() / n;
    match floor {
        Some(f) if f.normal.is_finite() && f.normal.length_squared() > 0.5 => {
            let up = f.normal.normalize();
            (up, c - up * f.signed_distance(c))
        }
        _ => {
            // No floor in view: up is the camera's −Y. A cloud as tall as a person stands on
            // its lowest point; a shorter one is taken as cut off below (an upper body close
            // to the camera, as in Skeltrack's frames) and hangs from its top, a template
            // height above the floor.
            let up = Vec3::NEG_Y;
            let (low, high) = points
                .iter()
                .map(|p| p.dot(up))
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), h| {
                    (lo.min(h), hi.max(h))
                });
            let floor = if high - low < CUT_OFF_FRACTION * TEMPLATE_HEIGHT_M {
                high - TEMPLATE_HEIGHT_M
            } else {
                low
            };
            (up, c - up * (c.dot(up) - floor))
        }
    }
}

/// The cut-off rule is the prior's: training places its cropped inputs the same way.
pub use crate::model::data::{CUT_OFF_FRACTION, TEMPLATE_HEIGHT_M};

/// Rotation [x, up, f] (canonical → camera) whose forward axis f is the direction toward
/// the camera (−Z projected on the floor plane) turned by `theta` about `up`.
pub fn heading_rotation(up: Vec3, theta: f32) -> Quat {
    let toward = Vec3::NEG_Z - up * Vec3::NEG_Z.dot(up);
    let f0 = if toward.length_squared() > 1e-6 {
        toward.normalize()
    } else {
        (Vec3::X - up * up.x).normalize()
    };
    let f = Quat::from_axis_angle(up, theta) * f0;
    let x = up.cross(f).normalize();
    let f = x.cross(up).normalize();
    Quat::from_mat3(&Mat3::from_cols(x, up, f)).normalize()
}

/// The solver's view of a frame.
struct Ctx<'a> {
    prior: &'a mut dyn LatentPrior,
    basis: &'a Basis,
    smooth: &'a [f32],
    tris: &'a [[u32; 3]],
    cfg: &'a RegisterConfig,
    frame: FrameData<'a>,
    w: &'a mut Work,
}

impl<'a> Ctx<'a> {
    fn new(r: &'a mut Registrar, all_points: &'a [Vec3], camera: &'a Intrinsics) -> Self {
        let Registrar {
            prior,
            basis,
            triangles,
            cfg,
            w,
            scan_tree,
            solve_points,
            smooth,
            ..
        } = r;
        Ctx {
            prior: prior.as_mut(),
            basis,
            smooth,
            tris: triangles,
            cfg,
            frame: FrameData {
                points: solve_points,
                all_points,
                tree: scan_tree,
                camera,
            },
            w,
        }
    }

    /// Evaluates (pose, z, δU) into the trial buffers.
    fn eval_trial(&mut self, pose: &RigidPose, z: &[f32], du: &[Vec3]) -> EnergyTerms {
        let k = self.basis.n_nodes();
        let w = &mut *self.w;
        w.t_u_dec.resize(k, Vec3::ZERO);
        self.prior.decode(z, &mut w.t_u_dec);
        w.t_u.clear();
        w.t_u.extend(w.t_u_dec.iter().zip(du).map(|(a, b)| *a + *b));
        w.trial.verts_c.resize(self.basis.n_vertices(), Vec3::ZERO);
        self.basis
            .deform_into(&w.t_u, &mut w.trial.verts_c)
            .expect("sizes checked at construction");
        let reuse = w
            .fixed_visibility
            .then_some((&w.cur.visible_idx[..], &w.cur.visible_all[..]));
        let every = self.cfg.correspondence_every.max(1);
        let reuse_pairs = (reuse.is_some() && w.stale_evals + 1 < every)
            .then_some((&w.cur.s2m[..], &w.cur.m2s[..]));
        w.stale_evals = if reuse_pairs.is_some() {
            w.stale_evals + 1
        } else {
            0
        };
        w.trial
            .evaluate(&self.frame, pose, self.tris, self.cfg, reuse, reuse_pairs);
        w.reg_scratch.clear();
        w.reg_scratch.resize(k, Vec3::ZERO);
        let reg = self
            .basis
            .regularisers_accumulate(&w.t_u, 0.0, 0.0, &mut w.reg_scratch)
            .unwrap_or_default();
        let kf = k.max(1) as f32;
        EnergyTerms {
            scan_to_model: w.trial.energy.0,
            model_to_scan: w.trial.energy.1,
            arap: self.cfg.w_arap * reg.arap / kf,
            volume: self.cfg.w_volume * reg.volume / kf,
            delta_u: self.cfg.w_delta_u * du.iter().map(|d| d.length_squared()).sum::<f32>() / kf,
        }
    }

    /// Weight of the regulariser curvature proxy: near J = I, ARAP ≈ ‖dJ + dJᵀ‖² ≤ 4‖dJ‖²
    /// and volume ≈ (tr dJ)² ≤ 3‖dJ‖², so their Hessian in each axis of U is at most
    /// (8 Λ₂ + 6 Λ₃)/K · L, scaled by `reg_curvature`.
    fn reg_curvature(&self) -> f32 {
        let k = self.basis.n_nodes().max(1) as f32;
        self.cfg.reg_curvature * (8.0 * self.cfg.w_arap + 6.0 * self.cfg.w_volume) / k
    }

    /// Makes the trial evaluation the current one.
    fn accept(&mut self) {
        let w = &mut *self.w;
        std::mem::swap(&mut w.cur, &mut w.trial);
        std::mem::swap(&mut w.u_dec, &mut w.t_u_dec);
        std::mem::swap(&mut w.u, &mut w.t_u);
    }

    /// The pose step (weighted Procrustes on the current correspondences, a fraction `alpha`
    /// of the way from the current pose) and ∂E/∂U at the current U for that pose (data +
    /// regularisers; δU prior not included).
    fn pose_and_gradient(&mut self, sol: &Sol, alpha: f32) -> RigidPose {
        let w = &mut *self.w;
        let target = w
            .cur
            .procrustes()
            .solve(self.cfg.scale, sol.pose.scale)
            .filter(|p| p.translation.is_finite() && p.rotation.is_finite())
            .unwrap_or(sol.pose);
        let pose = sol.pose.interpolate(&target, alpha);
        w.cur.canonical_gradient(&pose, &mut w.grad_vc);
        let k = self.basis.n_nodes();
        w.grad_u.resize(k, Vec3::ZERO);
        self.basis
            .phi_transpose_mul_into(&w.grad_vc, &mut w.grad_u)
            .expect("sizes");
        let kf = k.max(1) as f32;
        let _ = self.basis.regularisers_accumulate(
            &w.u,
            self.cfg.w_arap / kf,
            self.cfg.w_volume / kf,
            &mut w.grad_u,
        );
        pose
    }

    /// Gauss-Newton / Levenberg-Marquardt in z with the decoder linearised once per frame.
    /// Returns the energy evaluations used.
    fn gauss_newton(&mut self, sol: &mut Sol, max_evals: usize, relinearise: bool) -> usize {
        let d = self.prior.latent_dim();
        let k = self.basis.n_nodes();
        let w = &mut *self.w;
        if relinearise || !w.jac_valid || w.jac.len() != 3 * k * d {
            w.jac.resize(3 * k * d, 0.0);
            w.t_u_dec.resize(k, Vec3::ZERO);
            self.prior.decode(&sol.z, &mut w.t_u_dec);
            self.prior.jacobian(&mut w.jac);
            w.jac_valid = true;
            w.jac_age = 0;
        }
        let mut mu = self.cfg.lm_damping as f64;
        // Fraction of the Procrustes pose step taken: shrinks with rejected steps like the
        // latent step does (a joint Levenberg-Marquardt), grows back on accepted ones.
        let mut alpha = 1.0f32;
        let mut evals = 0;
        let mut e = sol.e.total();
        let mut have_h = false;
        let mut mean_curvature = 1.0;
        while evals < max_evals {
            // The last decode must be at sol.z for backward.
            self.w.t_u_dec.resize(k, Vec3::ZERO);
            self.prior.decode(&sol.z, &mut self.w.t_u_dec);
            let pose = self.pose_and_gradient(sol, alpha);
            // The decoder keeps the latent step smooth; the curvature proxy only stiffens it
            // (measured: worse correspondence), so the latent Hessian is the data term's.
            let reg_c = 0.0;
            let w = &mut *self.w;
            w.grad_z.resize(d, 0.0);
            self.prior.backward(&w.grad_u, &mut w.grad_z);
            if !have_h || self.cfg.refresh_hessian {
                let s2 = pose.scale * pose.scale;
                w.cur.normal_matrix(self.basis, 2.0 * s2, &mut w.m);
                add_scaled(&mut w.m, self.smooth, reg_c);
                latent_hessian(&w.m, &w.jac, k, d, &mut w.mj, &mut w.hz);
                let h_tr = (0..d).map(|i| w.hz[i * d + i]).sum::<f64>();
                mean_curvature = (h_tr / d as f64).max(1e-12);
                have_h = true;
            }
            // Levenberg damping, μ·(mean curvature)·I: a trust region of one radius in every
            // latent direction. Damping by the decoder's JᵀJ instead (Marquardt) lets z step
            // far along directions the linearised decoder barely moves U in, where the real
            // decoder moves it a lot: measured, most such steps were rejected and the track
            // lagged (arms-close 2.07 against 1.05 cm geodesic with this damping).
            w.a.clear();
            w.a.extend_from_slice(&w.hz);
            for i in 0..d {
                w.a[i * d + i] += mu * mean_curvature;
            }
            w.rhs.clear();
            w.rhs.extend(w.grad_z.iter().map(|g| -(*g as f64)));
            if !cholesky_solve(&mut w.a, d, &mut w.rhs) {
                mu *= 10.0;
                if mu > 1e8 {
                    break;
                }
                continue;
            }
            let zt: Vec<f32> = sol
                .z
                .iter()
                .zip(&w.rhs)
                .map(|(z, s)| z + *s as f32)
                .collect();
            let et = self.eval_trial(&pose, &zt, &sol.du);
            evals += 1;
            tracing::trace!(
                "GN: energy {e:.4e} → trial {:.4e}, μ {mu:.2e}, pose step {alpha:.3}",
                et.total()
            );
            if et.total() < e {
                self.accept();
                let rel = (e - et.total()) / e.max(1e-20);
                e = et.total();
                sol.z = zt;
                sol.pose = pose;
                sol.e = et;
                mu = (mu / 3.0).max(self.cfg.lm_damping_min as f64);
                alpha = 1.0;
                if rel < self.cfg.rel_tol {
                    break;
                }
            } else {
                mu *= 4.0;
                alpha *= 0.25;
                if mu > 1e8 {
                    break;
                }
            }
        }
        evals
    }

    /// Adam on z (paper §4.3 refinement) with a Procrustes pose step each iteration; keeps the
    /// best iterate. Returns the energy evaluations used.
    /// Evaluates `sol` afresh under this context's settings (energies of another phase are
    /// not comparable) and refines it for `steps` as a cold start does: Adam refreshing the
    /// visibility every `cold_visibility_every`-th step, or Gauss-Newton relinearised.
    /// Returns the evaluations used.
    fn refine_from(&mut self, solver: Solver, sol: &mut Sol, steps: usize) -> usize {
        sol.e = self.eval_trial(&sol.pose, &sol.z, &sol.du);
        self.accept();
        1 + match solver {
            Solver::Adam => self.adam(sol, steps, self.cfg.cold_visibility_every),
            Solver::GaussNewton => self.gauss_newton(sol, steps, true),
        }
    }

    /// With `refresh_every` > 1 (cold starts), the visibility test runs on every
    /// `refresh_every`-th step only and the steps in between keep it (and, per
    /// `correspondence_every`, their pairs); 1 leaves the frame's setting alone.
    fn adam(&mut self, sol: &mut Sol, steps: usize, refresh_every: usize) -> usize {
        let fixed_before = self.w.fixed_visibility;
        let d = self.prior.latent_dim();
        let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
        let lr = self.cfg.adam_lr;
        let mut m = vec![0.0f32; d];
        let mut v = vec![0.0f32; d];
        let mut best = sol.clone();
        let mut cur = sol.clone();
        let mut best_is_cur = true;
        let k = self.basis.n_nodes();
        for t in 1..=steps {
            if refresh_every > 1 {
                self.w.fixed_visibility = (t - 1) % refresh_every != 0;
            }
            self.w.t_u_dec.resize(k, Vec3::ZERO);
            self.prior.decode(&cur.z, &mut self.w.t_u_dec);
            let pose = self.pose_and_gradient(&cur, 1.0);
            let w = &mut *self.w;
            w.grad_z.resize(d, 0.0);
            self.prior.backward(&w.grad_u, &mut w.grad_z);
            let (c1, c2) = (1.0 - b1.powi(t as i32), 1.0 - b2.powi(t as i32));
            for i in 0..d {
                let g = w.grad_z[i];
                m[i] = b1 * m[i] + (1.0 - b1) * g;
                v[i] = b2 * v[i] + (1.0 - b2) * g * g;
                cur.z[i] -= lr * (m[i] / c1) / ((v[i] / c2).sqrt() + eps);
            }
            cur.pose = pose;
            let z = cur.z.clone();
            cur.e = self.eval_trial(&pose, &z, &cur.du);
            self.accept();
            if cur.e.total() < best.e.total() {
                best = cur.clone();
                best_is_cur = true;
            } else {
                best_is_cur = false;
            }
        }
        self.w.fixed_visibility = fixed_before;
        let mut evals = steps;
        if !best_is_cur {
            let e = self.eval_trial(&best.pose, &best.z, &best.du);
            self.accept();
            best.e = e;
            evals += 1;
        }
        *sol = best;
        evals
    }

    /// Gauss-Newton on the nodal residual δU (ARAP + volume keep it smooth, λ_δ‖δU‖² keeps it
    /// small): one damped K×K matrix from the first correspondences, factored once and shared
    /// by the three axes; a step that does not lower the energy is halved once, then the
    /// polish stops. Returns the evaluations used.
    fn delta_u_polish(&mut self, sol: &mut Sol, iterations: usize) -> usize {
        let k = self.basis.n_nodes();
        if sol.du.len() != k {
            sol.du = vec![Vec3::ZERO; k];
        }
        let kf = k as f64;
        let prior_w = 2.0 * self.cfg.w_delta_u as f64 / kf;
        let mut evals = 0;
        let mut e = sol.e.total();
        for it in 0..iterations {
            let pose = self.pose_and_gradient(sol, 1.0);
            let reg_c = self.reg_curvature();
            let w = &mut *self.w;
            for (g, du) in w.grad_u.iter_mut().zip(&sol.du) {
                *g += *du * prior_w as f32;
            }
            if it == 0 {
                let s2 = pose.scale * pose.scale;
                w.cur.normal_matrix(self.basis, 2.0 * s2, &mut w.m);
                add_scaled(&mut w.m, self.smooth, reg_c);
                let diag_mean = (0..k).map(|i| w.m[i * k + i] as f64).sum::<f64>() / kf;
                w.a.clear();
                w.a.extend(w.m.iter().map(|&v| v as f64));
                for i in 0..k {
                    // Damping: a fraction of the mean data curvature, so nodes without data
                    // stay put.
                    w.a[i * k + i] += prior_w + 0.05 * diag_mean.max(1e-12);
                }
                if !cholesky_factor(&mut w.a, k) {
                    return evals;
                }
            }
            w.rhs.clear();
            w.rhs.resize(3 * k, 0.0);
            for (i, g) in w.grad_u.iter().enumerate() {
                w.rhs[i] = -g.x as f64;
                w.rhs[k + i] = -g.y as f64;
                w.rhs[2 * k + i] = -g.z as f64;
            }
            cholesky_substitute(&w.a, k, &mut w.rhs);
            let step: Vec<Vec3> = (0..k)
                .map(|i| {
                    Vec3::new(
                        w.rhs[i] as f32,
                        w.rhs[k + i] as f32,
                        w.rhs[2 * k + i] as f32,
                    )
                })
                .collect();
            let mut improved = false;
            for frac in [1.0f32, 0.5] {
                let dut: Vec<Vec3> = sol
                    .du
                    .iter()
                    .zip(&step)
                    .map(|(a, s)| *a + *s * frac)
                    .collect();
                let z = sol.z.clone();
                let et = self.eval_trial(&pose, &z, &dut);
                evals += 1;
                tracing::trace!(
                    "δU: energy {e:.4e} → trial {:.4e} (step ×{frac})",
                    et.total()
                );
                if et.total() < e {
                    self.accept();
                    e = et.total();
                    sol.du = dut;
                    sol.pose = pose;
                    sol.e = et;
                    improved = true;
                    break;
                }
            }
            if !improved {
                break;
            }
        }
        evals
    }
}

/// `m += c·l` (same-size row-major matrices).
fn add_scaled(m: &mut [f32], l: &[f32], c: f32) {
    if c != 0.0 {
        for (a, b) in m.iter_mut().zip(l) {
            *a += c * b;
        }
    }
}

/// L = Σ_i G_iᵀ G_i (K×K) with G_i the row of ∇Φ_j(q_i) of node i: Σ_i ‖∇u(q_i)‖²_F for each
/// axis of U is uᵀ L u.
fn smoothness_matrix(basis: &Basis) -> Vec<f32> {
    let k = basis.n_nodes();
    let mut l = vec![0.0f64; k * k];
    for i in 0..basis.grad_phi_nodes.n_rows {
        let (cols, grads) = basis.grad_phi_nodes.row(i);
        for (&a, ga) in cols.iter().zip(grads) {
            for (&b, gb) in cols.iter().zip(grads) {
                l[a as usize * k + b as usize] += ga.dot(*gb) as f64;
            }
        }
    }
    l.into_iter().map(|v| v as f32).collect()
}

/// H_z = Σ_axis J_aᵀ M J_a with M (K×K) acting on each axis: T = M·J (J rows of a node are
/// contiguous, so M multiplies 3D-wide blocks), then H = Jᵀ T.
fn latent_hessian(m: &[f32], jac: &[f32], k: usize, d: usize, mj: &mut Vec<f32>, h: &mut Vec<f64>) {
    let bw = 3 * d;
    mj.clear();
    mj.resize(k * bw, 0.0);
    mj.par_chunks_mut(bw).enumerate().for_each(|(r, out)| {
        let mrow = &m[r * k..(r + 1) * k];
        for (l, &v) in mrow.iter().enumerate() {
            if v == 0.0 {
                continue;
            }
            let src = &jac[l * bw..(l + 1) * bw];
            for (o, &s) in out.iter_mut().zip(src) {
                *o += v * s;
            }
        }
    });
    // H = Jᵀ T over the 3K rows, split in two halves for two threads.
    let rows = 3 * k;
    let half = rows / 2;
    let part = |lo: usize, hi: usize| {
        let mut acc = vec![0.0f32; d * d];
        for r in lo..hi {
            let jr = &jac[r * d..(r + 1) * d];
            let tr = &mj[r * d..(r + 1) * d];
            for (i, &ji) in jr.iter().enumerate() {
                if ji == 0.0 {
                    continue;
                }
                let a = &mut acc[i * d..(i + 1) * d];
                for (o, &t) in a.iter_mut().zip(tr) {
                    *o += ji * t;
                }
            }
        }
        acc
    };
    let (a, b) = rayon::join(|| part(0, half), || part(half, rows));
    h.clear();
    h.extend(a.iter().zip(&b).map(|(x, y)| (*x + *y) as f64));
    // Symmetrise (rounding).
    for i in 0..d {
        for j in 0..i {
            let s = 0.5 * (h[i * d + j] + h[j * d + i]);
            h[i * d + j] = s;
            h[j * d + i] = s;
        }
    }
}
