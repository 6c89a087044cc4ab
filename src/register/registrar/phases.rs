//! The phases of one frame's registration that [`Registrar::register_into`] runs in order
//! (docs/design.md §5): the warm start and its refinement, the δU polish, the re-detection a
//! weak fit or fast motion calls for, the nodal residual for what the latent space cannot
//! explain, and the update of the track's state.

use super::solve::FrameSolver;
use super::{
    canonical_frame, median_distance, ms, Registrar, RegistrationResult, Solution, Track,
    TrackState,
};
use crate::camera::Intrinsics;
use crate::preprocess::Scan;
use crate::register::config::{fast_motion, Solver, StartMode};
use crate::register::RegisterTimings;
use glam::Vec3;
use std::time::Instant;

/// What the phases of one frame add up.
#[derive(Default)]
pub(super) struct Tally {
    /// Energy evaluations.
    pub evals: usize,
    /// Time per phase.
    pub timings: RegisterTimings,
    /// A cold start's heading.
    pub heading: Option<f32>,
    /// The refinement began at a guided start (fast motion).
    pub guided: bool,
    /// The frame started from a state offered by another registrar.
    pub offered_start: bool,
}

impl Registrar {
    /// The scan's k-d tree and its subsample for the scan→model term; fresh visibility.
    pub(super) fn prepare(&mut self, scan: &Scan) {
        self.scan_tree.rebuild(&scan.points);
        let stride = scan.len().div_ceil(self.cfg.solve_points.max(1)).max(1);
        self.solve_points.clear();
        self.solve_points
            .extend(scan.points.iter().step_by(stride).copied());
        self.buffers.fixed_visibility = false;
        self.buffers.stale_evals = 0;
    }

    /// The warm start from the track (extrapolated with `start = "cv"`, δU decayed), or an
    /// offered state where it fits this scan better, or a guided start on fast motion; then
    /// `max_iterations` of the warm solver. Returns
    /// the solution and the start's energy.
    pub(super) fn warm_solve(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        last_energy: Option<f32>,
        f: &mut Tally,
    ) -> (Solution, f32) {
        let k = self.basis.n_nodes();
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
        // The track's vertices unchanged (no extrapolation) and the same camera: the last
        // frame's final visibility test is this start's.
        let same_start =
            self.cfg.start == StartMode::Warm && self.buffers.track_visibility == Some(*camera);
        if same_start {
            self.buffers.cur.take_visibility();
            self.buffers.fixed_visibility = true;
            // The last frame's pairs are due for renewal: new pairs for the new scan.
            self.buffers.stale_evals = self.cfg.correspondence_every;
        }
        let solver = self.cfg.solver;
        let mut ctx = FrameSolver::new(self, scan, camera);
        let mut e = ctx.eval_trial(&st.pose, &st.z, &st.delta_u);
        ctx.accept();
        // The warm start's visibility holds for the whole frame.
        ctx.buffers.fixed_visibility = true;
        f.evals += 1;
        let mut sol = Solution {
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
            let mut ctx = FrameSolver::new(self, scan, camera);
            let fixed = std::mem::replace(&mut ctx.buffers.fixed_visibility, false);
            let e_alt = ctx.eval_trial(&alt.pose, &alt.z, &alt.delta_u);
            f.evals += 1;
            if e_alt.total() < sol.e.total() {
                ctx.accept();
                sol = Solution {
                    pose: alt.pose,
                    z: alt.z,
                    du: alt.delta_u,
                    e: e_alt,
                };
                e = e_alt;
                f.offered_start = true;
            }
            ctx.buffers.fixed_visibility = fixed;
            // The trial buffer holds the offer's evaluation; the current one is the start.
            ctx.buffers.stale_evals = ctx.cfg.correspondence_every;
        }
        if self.cfg.guide.starts > 0
            && fast_motion(self.cfg.guide.motion_ratio, e.total(), last_energy)
        {
            let (n, moved) = self.guide_start(scan, camera, &mut sol);
            f.evals += n;
            f.guided = moved;
        }
        let steps = self.cfg.max_iterations;
        let mut ctx = FrameSolver::new(self, scan, camera);
        f.evals += match solver {
            Solver::GaussNewton => ctx.gauss_newton(&mut sol, steps),
            Solver::Adam => ctx.adam(&mut sol, steps, 1) + ctx.polish(&mut sol),
        };
        (sol, e.total())
    }

    /// The δU polish of every frame (`delta_u = true`).
    pub(super) fn polish(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        sol: &mut Solution,
        f: &mut Tally,
    ) {
        let iterations = self.cfg.delta_u.iterations;
        if self.cfg.delta_u.enabled && iterations > 0 {
            let td = Instant::now();
            let mut ctx = FrameSolver::new(self, scan, camera);
            f.evals += ctx.delta_u_polish(sol, iterations);
            f.timings.delta_u_ms = ms(td);
        }
    }

    /// A re-detection when a warm fit is weak (`redetect.below_inlier`, with a backoff after
    /// a try that did not help) or the frame moved fast (`motion`): run here, or deferred
    /// to the caller (`defer_searches`). A candidate replaces the warm fit when it has lower
    /// energy and keeps the body where the warm fit put it.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn redetect_if_called_for(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        cold: bool,
        motion: bool,
        sol: &mut Solution,
        out: &mut RegistrationResult,
        f: &mut Tally,
    ) {
        let below = self.cfg.redetect.below_inlier;
        // A fit poorer than an accepted cold start tries on every frame; a better one that
        // still falls below `redetect.below_inlier` waits out the backoff after a failed try.
        let poor = out.quality.inlier_ratio < self.cfg.cold.accept_inlier_ratio;
        let due = cold || poor || self.redetect_wait == 0;
        self.redetect_wait = if cold {
            0
        } else {
            self.redetect_wait.saturating_sub(1)
        };
        // A collapsed fit (the subject jumped) is a loss, not a re-detection: the next frame
        // cold-starts with the full heading search.
        let collapsed = out.quality.inlier_ratio < self.cfg.track.lost_inlier_ratio;
        let weak = due && below.is_some_and(|b| out.quality.inlier_ratio < b);
        // Elsewhere, when deferred (a poor fit's re-detection is a whole cold start).
        self.search_wanted = self.defer_searches && !cold && !collapsed && (weak || motion);
        if !cold && !collapsed && (weak || motion) && !self.search_wanted {
            let tr = Instant::now();
            let before = out.quality.inlier_ratio;
            let (better, n) = self.redetect(scan, camera, sol, poor);
            f.evals += n;
            let mut kept = false;
            if let Some(c) = better {
                // Lower energy alone is not enough: a body seen side-on fits about as well
                // mirrored. A re-detection may re-pose limbs, not re-identify the body: most
                // of the template (the median vertex) must stay where the warm fit put it,
                // unless that fit is poorer than an accepted cold start.
                let mut alt = std::mem::take(&mut self.spare);
                self.finish(scan, camera, &c, &mut alt);
                let shift = median_distance(&alt.vertices, &out.vertices, &mut self.buffers.dists);
                tracing::trace!(
                    "re-detection candidate: inlier ratio {:.2} (warm {before:.2}), median vertex shift {:.1} cm",
                    alt.quality.inlier_ratio,
                    shift * 100.0
                );
                if shift <= self.cfg.redetect.max_shift_m || poor {
                    std::mem::swap(out, &mut alt);
                    *sol = c;
                    kept = true;
                } else {
                    let mut ctx = FrameSolver::new(self, scan, camera);
                    ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
                    ctx.accept();
                    f.evals += 1;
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
                self.redetect_wait = self.cfg.redetect.backoff;
            }
            f.timings.solve_ms += ms(tr);
            // Set last: a kept candidate swapped its own result into `out`.
            out.redetect_tried = true;
        }
    }

    /// A fit the latent space cannot explain (median residual above
    /// `delta_u.above_median_mm`) gets the nodal residual δU after all.
    pub(super) fn explain_the_rest(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        sol: &mut Solution,
        out: &mut RegistrationResult,
        f: &mut Tally,
    ) {
        // A fit the latent space cannot explain gets the nodal residual after all.
        let limit = self.cfg.delta_u.above_median_mm;
        if !self.cfg.delta_u.enabled
            && self.cfg.delta_u.iterations > 0
            && limit.is_some_and(|l| out.quality.median_mm > l)
        {
            let td = Instant::now();
            let iterations = self.cfg.delta_u.iterations;
            let mut ctx = FrameSolver::new(self, scan, camera);
            f.evals += ctx.delta_u_polish(sol, iterations);
            f.timings.delta_u_ms = ms(td);
            let tcor = Instant::now();
            self.finish(scan, camera, sol, out);
            f.timings.correspond_ms += ms(tcor);
        }
    }

    /// Tracking quality, loss and the new track: the frame's state, its report, the track and
    /// the previous one (for a constant-velocity start).
    #[allow(clippy::too_many_arguments)]
    pub(super) fn update_state(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        cold: bool,
        sol: Solution,
        initial_energy: f32,
        out: &mut RegistrationResult,
        f: &mut Tally,
    ) {
        // Tracking quality and loss.
        // A cold start must fit better than a tracked frame to be kept.
        if cold && out.quality.inlier_ratio < self.cfg.cold.accept_inlier_ratio {
            out.quality.bad = true;
        }
        let bad = out.quality.bad;
        self.bad_streak = if bad { self.bad_streak + 1 } else { 0 };
        let catastrophic = out.quality.inlier_ratio < self.cfg.track.lost_inlier_ratio;
        let state = if cold {
            TrackState::Cold
        } else if self.bad_streak >= self.cfg.track.lost_after.max(1) || catastrophic {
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
                f.heading.unwrap_or(0.0).to_degrees(),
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
        out.iterations = f.evals;
        out.initial_energy = initial_energy;
        out.cold_heading = f.heading;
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
        self.buffers.track_visibility = Some(*camera);
    }
}
