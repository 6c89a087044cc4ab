//! The optimisers inside a frame: an evaluation of the energy, the pose step, damped
//! Gauss-Newton and Adam on z, and the δU polish (docs/design.md §5).

use super::{Buffers, Registrar, Solution};
use crate::camera::Intrinsics;
use crate::deform::Basis;
use crate::geom::{cholesky_factor, cholesky_solve, cholesky_substitute};
use crate::preprocess::Scan;
use crate::register::config::{RegisterConfig, Solver};
use crate::register::geometry::RigidPose;
use crate::register::latent::LatentPrior;
use crate::register::objective::{EnergyTerms, FrameData};
use glam::Vec3;
use rayon::prelude::*;

/// The solver's view of one frame: the prior, basis and configuration, the frame's scan and
/// camera, and the registrar's buffers.
pub(super) struct FrameSolver<'a> {
    pub(super) prior: &'a mut dyn LatentPrior,
    pub(super) basis: &'a Basis,
    pub(super) smooth: &'a [f32],
    pub(super) tris: &'a [[u32; 3]],
    pub(super) cfg: &'a RegisterConfig,
    pub(super) frame: FrameData<'a>,
    pub(super) buffers: &'a mut Buffers,
    /// `register.subject_height_m` over the template's height (none: unset).
    pub(super) rest_scale: Option<f32>,
}

impl<'a> FrameSolver<'a> {
    pub(super) fn new(r: &'a mut Registrar, scan: &'a Scan, camera: &'a Intrinsics) -> Self {
        let Registrar {
            prior,
            basis,
            triangles,
            cfg,
            buffers,
            scan_tree,
            solve_points,
            smooth,
            rest_scale,
            ..
        } = r;
        FrameSolver {
            prior: prior.as_mut(),
            basis,
            smooth,
            tris: triangles,
            cfg,
            frame: FrameData {
                points: solve_points,
                all_points: &scan.points,
                tree: scan_tree,
                camera,
                occluders: &scan.occluders,
            },
            buffers,
            rest_scale: *rest_scale,
        }
    }

    /// Evaluates (pose, z, δU) into the trial buffers.
    pub(super) fn eval_trial(&mut self, pose: &RigidPose, z: &[f32], du: &[Vec3]) -> EnergyTerms {
        let k = self.basis.n_nodes();
        let buf = &mut *self.buffers;
        buf.t_u_dec.resize(k, Vec3::ZERO);
        self.prior.decode(z, &mut buf.t_u_dec);
        buf.t_u.clear();
        buf.t_u
            .extend(buf.t_u_dec.iter().zip(du).map(|(a, b)| *a + *b));
        buf.trial
            .verts_c
            .resize(self.basis.n_vertices(), Vec3::ZERO);
        self.basis
            .deform_into(&buf.t_u, &mut buf.trial.verts_c)
            .expect("sizes checked at construction");
        let reuse = buf
            .fixed_visibility
            .then_some((&buf.cur.visible_idx[..], &buf.cur.visible_all[..]));
        let every = self.cfg.correspondence_every.max(1);
        let reuse_pairs = (reuse.is_some() && buf.stale_evals + 1 < every)
            .then_some((&buf.cur.s2m[..], &buf.cur.m2s[..]));
        buf.stale_evals = if reuse_pairs.is_some() {
            buf.stale_evals + 1
        } else {
            0
        };
        buf.trial
            .evaluate(&self.frame, pose, self.tris, self.cfg, reuse, reuse_pairs);
        buf.reg_scratch.clear();
        buf.reg_scratch.resize(k, Vec3::ZERO);
        let reg = self
            .basis
            .regularisers_accumulate_about(
                &buf.t_u,
                0.0,
                0.0,
                &mut buf.reg_scratch,
                self.rest_scale,
            )
            .unwrap_or_default();
        let kf = k.max(1) as f32;
        EnergyTerms {
            scan_to_model: buf.trial.energy.0,
            model_to_scan: buf.trial.energy.1,
            arap: self.cfg.w_arap * reg.arap / kf,
            volume: self.cfg.w_volume * reg.volume / kf,
            delta_u: self.cfg.delta_u.weight * du.iter().map(|d| d.length_squared()).sum::<f32>()
                / kf,
        }
    }

    /// Weight of the regulariser curvature proxy: near J = I, ARAP ≈ ‖dJ + dJᵀ‖² ≤ 4‖dJ‖²
    /// and volume ≈ (tr dJ)² ≤ 3‖dJ‖², so their Hessian in each axis of U is at most
    /// (8 Λ₂ + 6 Λ₃)/K · L, scaled by `gauss_newton.reg_curvature`.
    pub(super) fn reg_curvature(&self) -> f32 {
        let k = self.basis.n_nodes().max(1) as f32;
        self.cfg.gauss_newton.reg_curvature * (8.0 * self.cfg.w_arap + 6.0 * self.cfg.w_volume) / k
    }

    /// Makes the trial evaluation the current one.
    pub(super) fn accept(&mut self) {
        let buf = &mut *self.buffers;
        std::mem::swap(&mut buf.cur, &mut buf.trial);
        std::mem::swap(&mut buf.u_dec, &mut buf.t_u_dec);
        std::mem::swap(&mut buf.u, &mut buf.t_u);
    }

    /// The pose step (weighted Procrustes on the current correspondences, a fraction `alpha`
    /// of the way from the current pose) and ∂E/∂U at the current U for that pose (data +
    /// regularisers; δU prior not included).
    pub(super) fn pose_and_gradient(&mut self, sol: &Solution, alpha: f32) -> RigidPose {
        let buf = &mut *self.buffers;
        let target = buf
            .cur
            .procrustes()
            .solve(false, sol.pose.scale)
            .filter(|p| p.translation.is_finite() && p.rotation.is_finite())
            .unwrap_or(sol.pose);
        let pose = sol.pose.interpolate(&target, alpha);
        buf.cur.canonical_gradient(&pose, &mut buf.grad_vc);
        let k = self.basis.n_nodes();
        buf.grad_u.resize(k, Vec3::ZERO);
        self.basis
            .phi_transpose_mul_into(&buf.grad_vc, &mut buf.grad_u)
            .expect("sizes");
        let kf = k.max(1) as f32;
        let _ = self.basis.regularisers_accumulate_about(
            &buf.u,
            self.cfg.w_arap / kf,
            self.cfg.w_volume / kf,
            &mut buf.grad_u,
            self.rest_scale,
        );
        pose
    }

    /// Gauss-Newton / Levenberg-Marquardt in z with the decoder linearised once per frame.
    /// Returns the energy evaluations used.
    pub(super) fn gauss_newton(&mut self, sol: &mut Solution, max_evals: usize) -> usize {
        let d = self.prior.latent_dim();
        let k = self.basis.n_nodes();
        let buf = &mut *self.buffers;
        buf.jac.resize(3 * k * d, 0.0);
        buf.t_u_dec.resize(k, Vec3::ZERO);
        self.prior.decode(&sol.z, &mut buf.t_u_dec);
        self.prior.jacobian(&mut buf.jac);
        let mut mu = self.cfg.gauss_newton.damping as f64;
        // Fraction of the Procrustes pose step taken: shrinks with rejected steps like the
        // latent step does (a joint Levenberg-Marquardt), grows back on accepted ones.
        let mut alpha = 1.0f32;
        let mut evals = 0;
        let mut e = sol.e.total();
        let mut have_h = false;
        let mut mean_curvature = 1.0;
        while evals < max_evals {
            // The last decode must be at sol.z for backward.
            self.buffers.t_u_dec.resize(k, Vec3::ZERO);
            self.prior.decode(&sol.z, &mut self.buffers.t_u_dec);
            let pose = self.pose_and_gradient(sol, alpha);
            // The decoder keeps the latent step smooth; the curvature proxy only stiffens it
            // (measured: worse correspondence), so the latent Hessian is the data term's.
            let reg_c = 0.0;
            let buf = &mut *self.buffers;
            buf.grad_z.resize(d, 0.0);
            self.prior.backward(&buf.grad_u, &mut buf.grad_z);
            if !have_h {
                let s2 = pose.scale * pose.scale;
                buf.cur.normal_matrix(self.basis, 2.0 * s2, &mut buf.m);
                add_scaled(&mut buf.m, self.smooth, reg_c);
                latent_hessian(&buf.m, &buf.jac, k, d, &mut buf.mj, &mut buf.hz);
                let h_tr = (0..d).map(|i| buf.hz[i * d + i]).sum::<f64>();
                mean_curvature = (h_tr / d as f64).max(1e-12);
                have_h = true;
            }
            // Levenberg damping, μ·(mean curvature)·I: a trust region of one radius in every
            // latent direction. Damping by the decoder's JᵀJ instead (Marquardt) lets z step
            // far along directions the linearised decoder barely moves U in, where the real
            // decoder moves it a lot: measured, most such steps were rejected and the track
            // lagged (arms-close 2.07 against 1.05 cm geodesic with this damping).
            buf.a.clear();
            buf.a.extend_from_slice(&buf.hz);
            for i in 0..d {
                buf.a[i * d + i] += mu * mean_curvature;
            }
            buf.rhs.clear();
            buf.rhs.extend(buf.grad_z.iter().map(|g| -(*g as f64)));
            if !cholesky_solve(&mut buf.a, d, &mut buf.rhs) {
                // A zero (or non-finite) damping cannot grow by multiplying: restart it small.
                mu = (mu * 10.0).max(1e-6);
                if mu > 1e8 {
                    break;
                }
                continue;
            }
            let zt: Vec<f32> = sol
                .z
                .iter()
                .zip(&buf.rhs)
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
                mu = (mu / 3.0).max(self.cfg.gauss_newton.damping_min as f64);
                alpha = 1.0;
                if rel < self.cfg.rel_tol {
                    break;
                }
            } else {
                mu = (mu * 4.0).max(1e-6);
                alpha *= 0.25;
                if mu > 1e8 {
                    break;
                }
            }
            if self.gives_up(evals, e) {
                break;
            }
        }
        evals
    }

    /// Whether a refinement `step`s in, at lowest energy `best`, stops at the abandonment
    /// test (`Buffers::give_up`); records it in `Buffers::gave_up`.
    fn gives_up(&mut self, step: usize, best: f32) -> bool {
        let stop = self
            .buffers
            .give_up
            .is_some_and(|(after, above)| step == after && best > above);
        self.buffers.gave_up |= stop;
        stop
    }

    /// Evaluates `sol` afresh under this context's settings (energies of another phase are
    /// not comparable) and refines it for `steps` as a cold start does: Adam refreshing the
    /// visibility every `cold.visibility_every`-th step, or Gauss-Newton relinearised.
    /// Returns the evaluations used.
    pub(super) fn refine_from(
        &mut self,
        solver: Solver,
        sol: &mut Solution,
        steps: usize,
    ) -> usize {
        sol.e = self.eval_trial(&sol.pose, &sol.z, &sol.du);
        self.accept();
        1 + match solver {
            Solver::Adam => self.adam(sol, steps, self.cfg.cold.visibility_every),
            Solver::GaussNewton => self.gauss_newton(sol, steps),
        }
    }

    /// `gauss_newton_polish` Gauss-Newton evaluations from where an Adam refinement ended, the
    /// decoder linearised there (a warm frame's, a re-detection candidate's fine phase; none
    /// when unset). Returns the evaluations used.
    pub(super) fn polish(&mut self, sol: &mut Solution) -> usize {
        match self.cfg.gauss_newton_polish {
            None | Some(0) => 0,
            Some(n) => self.gauss_newton(sol, n),
        }
    }

    /// Adam on z (paper §4.3 refinement) with a Procrustes pose step each iteration; keeps the
    /// best iterate. Returns the energy evaluations used.
    ///
    /// With `refresh_every` > 1 (cold starts), the visibility test runs on every
    /// `refresh_every`-th step only and the steps in between keep it (and, per
    /// `correspondence_every`, their pairs); 1 leaves the frame's setting alone.
    pub(super) fn adam(&mut self, sol: &mut Solution, steps: usize, refresh_every: usize) -> usize {
        let fixed_before = self.buffers.fixed_visibility;
        let d = self.prior.latent_dim();
        let (b1, b2, eps) = (0.9f32, 0.999f32, 1e-8f32);
        let lr = self.cfg.adam_lr;
        let mut m = vec![0.0f32; d];
        let mut v = vec![0.0f32; d];
        let mut best = sol.clone();
        let mut cur = sol.clone();
        let mut best_is_cur = true;
        let k = self.basis.n_nodes();
        let mut done = 0;
        for t in 1..=steps {
            if refresh_every > 1 {
                self.buffers.fixed_visibility = (t - 1) % refresh_every != 0;
            }
            self.buffers.t_u_dec.resize(k, Vec3::ZERO);
            self.prior.decode(&cur.z, &mut self.buffers.t_u_dec);
            let pose = self.pose_and_gradient(&cur, 1.0);
            let buf = &mut *self.buffers;
            buf.grad_z.resize(d, 0.0);
            self.prior.backward(&buf.grad_u, &mut buf.grad_z);
            let (c1, c2) = (1.0 - b1.powi(t as i32), 1.0 - b2.powi(t as i32));
            for i in 0..d {
                let g = buf.grad_z[i];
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
            done = t;
            if self.gives_up(t, best.e.total()) {
                break;
            }
        }
        self.buffers.fixed_visibility = fixed_before;
        let mut evals = done;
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
    pub(super) fn delta_u_polish(&mut self, sol: &mut Solution, iterations: usize) -> usize {
        let k = self.basis.n_nodes();
        if sol.du.len() != k {
            sol.du = vec![Vec3::ZERO; k];
        }
        let kf = k as f64;
        let prior_w = 2.0 * self.cfg.delta_u.weight as f64 / kf;
        let mut evals = 0;
        let mut e = sol.e.total();
        for it in 0..iterations {
            let pose = self.pose_and_gradient(sol, 1.0);
            let reg_c = self.reg_curvature();
            let buf = &mut *self.buffers;
            for (g, du) in buf.grad_u.iter_mut().zip(&sol.du) {
                *g += *du * prior_w as f32;
            }
            if it == 0 {
                let s2 = pose.scale * pose.scale;
                buf.cur.normal_matrix(self.basis, 2.0 * s2, &mut buf.m);
                add_scaled(&mut buf.m, self.smooth, reg_c);
                let diag_mean = (0..k).map(|i| buf.m[i * k + i] as f64).sum::<f64>() / kf;
                buf.a.clear();
                buf.a.extend(buf.m.iter().map(|&v| v as f64));
                for i in 0..k {
                    // Damping: a fraction of the mean data curvature, so nodes without data
                    // stay put.
                    buf.a[i * k + i] += prior_w + 0.05 * diag_mean.max(1e-12);
                }
                if !cholesky_factor(&mut buf.a, k) {
                    return evals;
                }
            }
            buf.rhs.clear();
            buf.rhs.resize(3 * k, 0.0);
            for (i, g) in buf.grad_u.iter().enumerate() {
                buf.rhs[i] = -g.x as f64;
                buf.rhs[k + i] = -g.y as f64;
                buf.rhs[2 * k + i] = -g.z as f64;
            }
            cholesky_substitute(&buf.a, k, &mut buf.rhs);
            let step: Vec<Vec3> = (0..k)
                .map(|i| {
                    Vec3::new(
                        buf.rhs[i] as f32,
                        buf.rhs[k + i] as f32,
                        buf.rhs[2 * k + i] as f32,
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
pub(super) fn smoothness_matrix(basis: &Basis) -> Vec<f32> {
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
