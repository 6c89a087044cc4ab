//! Where a frame's refinement starts: the cold start (heading search, coarse to fine), the
//! guided start of a fast-motion frame, the encoder's estimate and the re-detection
//! candidate (docs/design.md §5).

use super::solve::FrameSolver;
use super::{median_distance, Registrar, Solution};
use crate::camera::Intrinsics;
use crate::model::data::CanonicalFrame;
use crate::preprocess::{Plane, Scan};
use crate::register::config::Solver;
use crate::register::geometry::RigidPose;
use crate::register::objective::EnergyTerms;
use glam::{Mat3, Quat, Vec3};

impl Registrar {
    /// A cold start's whole solve: the heading search and its refinement run coarse (a wider
    /// robust scale and gate and a larger Adam step pull limbs that start far from their scan
    /// points: [`RegisterConfig::coarse`](crate::register::RegisterConfig::coarse)), then `cold.fine_steps` at the configured settings,
    /// Adam throughout after the heading search.
    /// Returns the solution, its heading, the evaluations and the energy after the heading
    /// search.
    pub(super) fn cold_solve(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
    ) -> (Solution, f32, usize, f32) {
        let fine = self.cfg.clone();
        self.cfg = fine.coarse();
        self.buffers.fixed_visibility = false;
        let (mut sol, heading, mut evals) = self.cold_start(scan, camera);
        let initial = sol.e.total();
        {
            let mut ctx = FrameSolver::new(self, scan, camera);
            evals += ctx.adam(&mut sol, fine.cold.coarse_steps, fine.cold.visibility_every);
        }
        let fine_steps = fine.cold.fine_steps;
        self.cfg = fine;
        if fine_steps > 0 {
            let mut ctx = FrameSolver::new(self, scan, camera);
            evals += ctx.refine_from(Solver::Adam, &mut sol, fine_steps);
        }
        (sol, heading, evals, initial)
    }

    /// Cold start: canonicalise (floor up axis, centroid on the floor; for a body-frame prior
    /// the trunk's axis, [`Registrar::trunk_hint`], when there is one), encode at each
    /// heading about that axis, keep the heading with the lowest data term. Returns the
    /// solution (evaluated into the current data term), its heading and the evaluations used.
    pub(super) fn cold_start(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
    ) -> (Solution, f32, usize) {
        let (mut up, mut origin) = canonical_frame(&scan.points, scan.floor.as_ref());
        if self.prior.frame() == CanonicalFrame::Body {
            if let Some((a, h)) = self.trunk_hint(scan) {
                up = a;
                origin = body_origin(scan, a, h);
            }
        }
        let k = self.basis.n_nodes();
        let headings = self.cfg.cold.headings.max(1);
        let zero = vec![Vec3::ZERO; k];
        let mut candidates: Vec<(Solution, f32)> = Vec::with_capacity(headings);
        for h in 0..headings {
            let theta = std::f32::consts::TAU * h as f32 / headings as f32;
            let pose = RigidPose {
                rotation: heading_rotation(up, theta),
                translation: origin,
                scale: 1.0,
            };
            let z = self.encode_at(&scan.points, &pose);
            let mut ctx = FrameSolver::new(self, scan, camera);
            let e = ctx.eval_trial(&pose, &z, &zero);
            tracing::debug!(
                "cold start heading {:.0}°: data term {:.3e}",
                theta.to_degrees(),
                e.data()
            );
            candidates.push((
                Solution {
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
        let n_refine = self.cfg.cold.candidates.clamp(1, candidates.len());
        let iters = self.cfg.cold.candidate_iterations;
        let mut best: Option<(Solution, f32)> = None;
        let mut best_is_cur = false;
        for (mut sol, theta) in candidates.into_iter().take(n_refine) {
            let mut ctx = FrameSolver::new(self, scan, camera);
            if n_refine > 1 && iters > 0 {
                sol.e = ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
                ctx.accept();
                evals += 1 + ctx.gauss_newton(&mut sol, iters);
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
            let mut ctx = FrameSolver::new(self, scan, camera);
            sol.e = ctx.eval_trial(&sol.pose, &sol.z, &sol.du);
            ctx.accept();
            evals += 1;
        }
        (sol, theta, evals)
    }

    /// The guided start of a fast-motion frame: `guide.starts` starts evenly spaced from the
    /// warm start `sol` (its evaluation current) up to `guide.reach` of the way toward the
    /// encoder's estimate for the scan, pose and code together (the code at the track's
    /// rotation, the origin as in a cold start), each scored with new pairs and the warm
    /// start's visibility. `sol` becomes the lowest-energy one among the warm start and the
    /// starts whose median vertex stays within `redetect.max_shift_m` of the warm start's
    /// (limbs move, the body stays). Returns the evaluations used and whether `sol` moved.
    pub(super) fn guide_start(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        sol: &mut Solution,
    ) -> (usize, bool) {
        let (target, z_enc) = self.encoder_estimate(scan, &sol.pose);
        let (n, reach) = (self.cfg.guide.starts, self.cfg.guide.reach);
        let mut ctx = FrameSolver::new(self, scan, camera);
        // The encoder's point buffer is free again: it holds the warm start's vertices.
        let mut start_verts = std::mem::take(&mut ctx.buffers.canon);
        start_verts.clone_from(&ctx.buffers.cur.verts);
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
            ctx.buffers.stale_evals = ctx.cfg.correspondence_every;
            let e = ctx.eval_trial(&pose, &z, &sol.du);
            let buf = &mut *ctx.buffers;
            let shift = median_distance(&buf.trial.verts, &start_verts, &mut buf.dists);
            if e.total() < sol.e.total() && shift <= ctx.cfg.redetect.max_shift_m {
                ctx.accept();
                *sol = Solution {
                    pose,
                    z,
                    du: std::mem::take(&mut sol.du),
                    e,
                };
                moved = true;
            }
        }
        ctx.buffers.canon = start_verts;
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
    /// rotation and the scan's canonical origin, and the encoder's code for the scan in that
    /// frame. The origin is where the prior was trained to see it: for a floor-frame prior on
    /// the floor under the scan's centroid (as a cold start places it). A body-frame prior
    /// turns the track's up axis onto the trunk's ([`Registrar::trunk_hint`]), keeping its
    /// heading about it, the origin under the centroid along that axis (the floor says nothing
    /// about a leaning or inverted body).
    pub(super) fn encoder_estimate(
        &mut self,
        scan: &Scan,
        pose: &RigidPose,
    ) -> (RigidPose, Vec<f32>) {
        let mut pose = *pose;
        let origin = match self.prior.frame() {
            CanonicalFrame::Floor => canonical_frame(&scan.points, scan.floor.as_ref()).1,
            CanonicalFrame::Body => match self.trunk_hint(scan) {
                Some((a, h)) => {
                    let up = pose.rotation * Vec3::Y;
                    pose.rotation = (Quat::from_rotation_arc(up, a) * pose.rotation).normalize();
                    body_origin(scan, a, h)
                }
                None => {
                    let up = pose.rotation * Vec3::Y;
                    body_origin(scan, up, up.dot(mean(&scan.points) - pose.translation))
                }
            },
        };
        let target = RigidPose {
            translation: origin,
            ..pose
        };
        let z = self.encode_at(&scan.points, &target);
        (target, z)
    }

    /// A body-frame prior's trunk axis for `scan` and the scan centroid's height along it in
    /// the body's frame. From the track when it has two good fits in a row (the trunk fitted
    /// to both, its last turn repeated and its centre moved on in a straight line:
    /// [`Registrar::carried_trunk`]; an upside-down body is no harder to carry than an upright
    /// one), else from the model's trunk-axis network, else none (the floor's axis).
    fn trunk_hint(&self, scan: &Scan) -> Option<(Vec3, f32)> {
        if let Some((a, origin)) = self.carried_trunk() {
            return Some((a, a.dot(mean(&scan.points) - origin)));
        }
        let (up, _) = canonical_frame(&scan.points, scan.floor.as_ref());
        let c = mean(&scan.points);
        // The network's input frame: the floor's up as +Y, the centroid at the origin.
        let q = heading_rotation(up, 0.0);
        let qi = q.inverse();
        let pts: Vec<Vec3> = scan.points.iter().map(|&p| qi * (p - c)).collect();
        let (a, d) = self.prior.trunk_axis(&pts)?;
        let a = (q * a).normalize();
        let h = -a.dot(q * d);
        tracing::debug!(
            "axis network: trunk {:.0}° from the floor's up, centroid {:.2} m up the trunk",
            a.dot(up).clamp(-1.0, 1.0).acos().to_degrees(),
            h
        );
        Some((a, h))
    }

    /// The encoder's code for `points` mapped into the canonical frame of `pose` (its
    /// rotation and translation; the encoder sees unscaled metres).
    pub(super) fn encode_at(&mut self, points: &[Vec3], pose: &RigidPose) -> Vec<f32> {
        let inv = pose.rotation.inverse();
        self.buffers.canon.clear();
        self.buffers
            .canon
            .extend(points.iter().map(|&p| inv * (p - pose.translation)));
        self.prior.encode(&self.buffers.canon)
    }

    /// Re-detection on a warm frame. Normally the encoder's code for the scan canonicalised
    /// at the warm solution's rotation (origin as in a cold start), refined with the warm
    /// solver for `redetect.iterations` coarse steps (see [`RegisterConfig::coarse`](crate::register::RegisterConfig::coarse)), then
    /// `max_iterations` fine ones. When the warm fit is `poor` (below
    /// `cold.accept_inlier_ratio`) the track may be wrong altogether: a whole cold start
    /// (heading search included) instead. A candidate whose fine phase is still above
    /// `redetect.abandon_ratio` times the warm fit's energy after `redetect.abandon_after`
    /// steps is dropped there (none is returned). Returns the candidate when its energy under the
    /// fine settings is lower (the current data term then holds it; else it holds `warm`
    /// again) and the evaluations used.
    pub(super) fn redetect(
        &mut self,
        scan: &Scan,
        camera: &Intrinsics,
        warm: &Solution,
        poor: bool,
    ) -> (Option<Solution>, usize) {
        let fine = self.cfg.clone();
        let (mut cand, mut evals) = if poor {
            let (sol, _, n, _) = self.cold_solve(scan, camera);
            (sol, n)
        } else {
            let (pose, z) = self.encoder_estimate(scan, &warm.pose);
            let mut cand = Solution {
                pose,
                z,
                du: vec![Vec3::ZERO; self.basis.n_nodes()],
                e: EnergyTerms::default(),
            };
            self.cfg = fine.coarse();
            let mut ctx = FrameSolver::new(self, scan, camera);
            ctx.buffers.fixed_visibility = false;
            let mut evals = ctx.refine_from(fine.solver, &mut cand, fine.redetect.iterations);
            self.cfg = fine.clone();
            let mut ctx = FrameSolver::new(self, scan, camera);
            ctx.buffers.give_up = fine
                .redetect
                .abandon_after
                .filter(|&n| n > 0)
                .map(|n| (n, fine.redetect.abandon_ratio * warm.e.total()));
            ctx.buffers.gave_up = false;
            evals += ctx.refine_from(fine.solver, &mut cand, fine.max_iterations);
            ctx.buffers.give_up = None;
            if std::mem::take(&mut ctx.buffers.gave_up) {
                tracing::trace!(
                    "re-detection: candidate dropped after {} fine steps (energy {:.3e}, warm {:.3e})",
                    fine.redetect.abandon_after.unwrap_or(0),
                    cand.e.total(),
                    warm.e.total()
                );
                // The warm fit's data term back in place of the candidate's.
                ctx.buffers.fixed_visibility = false;
                ctx.eval_trial(&warm.pose, &warm.z, &warm.du);
                ctx.accept();
                return (None, evals + 1);
            }
            if fine.solver == Solver::Adam {
                evals += ctx.polish(&mut cand);
            }
            (cand, evals)
        };
        // Both scored afresh (visibility and pairs of their own) under the fine settings.
        let mut ctx = FrameSolver::new(self, scan, camera);
        ctx.buffers.fixed_visibility = false;
        let e_warm = ctx.eval_trial(&warm.pose, &warm.z, &warm.du);
        ctx.accept();
        let e_cand = ctx.eval_trial(&cand.pose, &cand.z, &cand.du);
        evals += 2;
        tracing::trace!(
            "re-detection: warm energy {:.3e}, candidate {:.3e}",
            e_warm.total(),
            e_cand.total()
        );
        if e_cand.total() < e_warm.total() {
            ctx.accept();
            cand.e = e_cand;
            return (Some(cand), evals);
        }
        (None, evals)
    }
}

/// Up axis and canonical origin of a scan: the floor normal (else −Y of the camera) and the
/// centroid projected onto the floor (else onto the plane through the lowest point).
pub fn canonical_frame(points: &[Vec3], floor: Option<&Plane>) -> (Vec3, Vec3) {
    let c = mean(points);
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
            let (low, high) = crate::geom::extent_along(points, up);
            let floor = if high - low < CUT_OFF_FRACTION * TEMPLATE_HEIGHT_M {
                high - TEMPLATE_HEIGHT_M
            } else {
                low
            };
            (up, c - up * (c.dot(up) - floor))
        }
    }
}

/// The mean of `points` (summed in f32: the tracks were measured so, and they are sensitive
/// to the last bit).
fn mean(points: &[Vec3]) -> Vec3 {
    points.iter().copied().sum::<Vec3>() / points.len().max(1) as f32
}

/// The canonical origin of a body-frame prior for `scan` whose body has up axis `up` and the
/// centroid at height `h` along it: under the centroid by `h`; a floorless cloud cut off
/// below hangs from its top, as the prior was trained to see it.
fn body_origin(scan: &Scan, up: Vec3, h: f32) -> Vec3 {
    let c = mean(&scan.points);
    let (low, high) = crate::geom::extent_along(&scan.points, up);
    let h = if scan.floor.is_none() && high - low < CUT_OFF_FRACTION * TEMPLATE_HEIGHT_M {
        c.dot(up) - (high - TEMPLATE_HEIGHT_M)
    } else {
        h
    };
    c - up * h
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
