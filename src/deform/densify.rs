//! Sparse to dense (paper §4.3, eq. 12): from a few keypoint correspondences, solve for the
//! nodal parameters U
//!
//! U = argmin λ₁ Σ_l ‖D(x_l) − y_l‖² + λ₂ Σ_i ‖J_iᵀJ_i − I‖²_F + λ₃ Σ_i (det J_i − 1)²
//!
//! by Levenberg–Marquardt on the stacked residuals, then evaluate the dense map D at every
//! template vertex. Every residual's Jacobian is closed-form (the data term is linear in U,
//! J_i is linear in U), so each iteration assembles the 3K×3K Gauss-Newton matrix exactly
//! and solves it with a dense Cholesky factorisation (K = 300: a 900×900 system).

use super::basis::Basis;
use super::error::DeformError;
use crate::geom::{cholesky_factor, cholesky_substitute};
use glam::{DMat3, DVec3, Vec3};
use rayon::prelude::*;

/// Most nodes the dense solve accepts (its 3K×3K system then takes 2 × 290 MB).
const MAX_NODES: usize = 2000;

/// One correspondence: a point on the rest template and where it must go.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Keypoint {
    /// Point on (or near) the rest template, template frame.
    pub template: Vec3,
    /// Target position.
    pub target: Vec3,
}

/// Weights and stopping rule of the sparse-to-dense solve.
#[derive(Clone, Debug, PartialEq)]
pub struct DensifyConfig {
    /// λ₁, weight of the keypoint term (per m²).
    pub w_data: f64,
    /// λ₂, weight of ARAP (dimensionless, summed over nodes).
    pub w_arap: f64,
    /// λ₃, weight of the volume term.
    pub w_volume: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the energy by less than this fraction.
    pub rel_tolerance: f64,
}

impl Default for DensifyConfig {
    /// λ₂ = λ₃ = 10⁻⁴ (keypoints in metres): on the body with 30 keypoints this gave the
    /// lowest dense error of 10⁻⁵…10⁻¹ (5.5 mm mean for a 5 cm smooth deformation); larger
    /// weights pull the field towards rigid and miss the stretch the keypoints ask for.
    fn default() -> Self {
        Self {
            w_data: 1.0,
            w_arap: 1e-4,
            w_volume: 1e-4,
            max_iterations: 50,
            rel_tolerance: 1e-7,
        }
    }
}

/// Energies of a solution (weighted, as minimised).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DensifyEnergy {
    /// λ₁ Σ ‖D(x_l) − y_l‖².
    pub data: f64,
    /// λ₂ ARAP.
    pub arap: f64,
    /// λ₃ volume.
    pub volume: f64,
}

impl DensifyEnergy {
    /// The objective of eq. 12.
    pub fn total(&self) -> f64 {
        self.data + self.arap + self.volume
    }
}

/// The solution of eq. 12 and the dense map it gives.
#[derive(Clone, Debug)]
pub struct DensifyResult {
    /// Nodal parameters U, one per node.
    pub u: Vec<Vec3>,
    /// Deformed template vertices D(v) = v + Φ(v)·U.
    pub deformed: Vec<Vec3>,
    /// Levenberg–Marquardt iterations taken.
    pub iterations: usize,
    /// Final energies.
    pub energy: DensifyEnergy,
    /// Root-mean-square keypoint residual ‖D(x_l) − y_l‖ (metres).
    pub keypoint_rms: f64,
}

/// A keypoint's shape-function row, in f64.
struct KeyRow {
    cols: Vec<u32>,
    phi: Vec<f64>,
    x: DVec3,
    y: DVec3,
}

/// Node rows of ∇Φ in f64.
struct NodeRow {
    cols: Vec<u32>,
    grads: Vec<DVec3>,
}

struct Problem<'a> {
    keys: Vec<KeyRow>,
    rows: Vec<NodeRow>,
    cfg: &'a DensifyConfig,
    k: usize,
}

fn jacobian(row: &NodeRow, u: &[DVec3]) -> DMat3 {
    let (mut c0, mut c1, mut c2) = (DVec3::X, DVec3::Y, DVec3::Z);
    for (&j, g) in row.cols.iter().zip(&row.grads) {
        let uj = u[j as usize];
        c0 += uj * g.x;
        c1 += uj * g.y;
        c2 += uj * g.z;
    }
    DMat3::from_cols(c0, c1, c2)
}

fn cofactor(j: &DMat3) -> DMat3 {
    DMat3::from_cols(
        j.y_axis.cross(j.z_axis),
        j.z_axis.cross(j.x_axis),
        j.x_axis.cross(j.y_axis),
    )
}

impl Problem<'_> {
    fn energy(&self, u: &[DVec3]) -> DensifyEnergy {
        let data: f64 = self
            .keys
            .iter()
            .map(|kr| {
                let d: DVec3 = kr.x
                    + kr.cols
                        .iter()
                        .zip(&kr.phi)
                        .map(|(&j, &p)| u[j as usize] * p)
                        .sum::<DVec3>();
                (d - kr.y).length_squared()
            })
            .sum();
        let (mut arap, mut vol) = (0.0, 0.0);
        for row in &self.rows {
            let j = jacobian(row, u);
            let c = j.transpose() * j - DMat3::IDENTITY;
            arap +=
                c.x_axis.length_squared() + c.y_axis.length_squared() + c.z_axis.length_squared();
            vol += (j.determinant() - 1.0).powi(2);
        }
        DensifyEnergy {
            data: self.cfg.w_data * data,
            arap: self.cfg.w_arap * arap,
            volume: self.cfg.w_volume * vol,
        }
    }

    /// Gauss-Newton matrix JᵀJ (dense, row-major, n = 3K, variable (j, a) at 3j + a) and
    /// gradient Jᵀρ of the stacked residuals ρ (E = Σ ρ²).
    fn normal_equations(&self, u: &[DVec3], h: &mut [f64], g: &mut [f64]) {
        let n = 3 * self.k;
        h.fill(0.0);
        g.fill(0.0);
        let (wd, wa, wv) = (self.cfg.w_data, self.cfg.w_arap, self.cfg.w_volume);
        // Data: ρ = √λ₁ (x + Σ φ_j u_j − y); ∂ρ_a/∂u_{j,a} = √λ₁ φ_j.
        for kr in &self.keys {
            let d: DVec3 = kr.x
                + kr.cols
                    .iter()
                    .zip(&kr.phi)
                    .map(|(&j, &p)| u[j as usize] * p)
                    .sum::<DVec3>()
                - kr.y;
            for (&j, &pj) in kr.cols.iter().zip(&kr.phi) {
                let j = j as usize;
                for a in 0..3 {
                    g[3 * j + a] += wd * pj * d[a];
                }
                for (&k, &pk) in kr.cols.iter().zip(&kr.phi) {
                    let k = k as usize;
                    for a in 0..3 {
                        h[(3 * j + a) * n + 3 * k + a] += wd * pj * pk;
                    }
                }
            }
        }
        // Regularisers per node. With ρ_a the rows of J and g_j = ∇Φ_j(q_i):
        //  ARAP  ∂C/∂u_{j,a} = g_j ρ_aᵀ + ρ_a g_jᵀ, so
        //        ⟨∂C/∂u_{j,a}, ∂C/∂u_{k,b}⟩ = 2 (g_j·g_k)(ρ_a·ρ_b) + 2 (g_j·ρ_b)(g_k·ρ_a),
        //        ⟨∂C/∂u_{j,a}, C⟩ = 2 g_jᵀ C ρ_a;
        //  vol   ∂det/∂u_{j,a} = cof(J)_a · g_j (row a of the cofactor matrix).
        let mut blocks: Vec<(Vec<u32>, Vec<f64>, Vec<f64>)> = self
            .rows
            .par_iter()
            .map(|row| {
                let m = row.cols.len();
                let jm = jacobian(row, u);
                let jt = jm.transpose();
                let rows = [jt.x_axis, jt.y_axis, jt.z_axis]; // rows of J
                let c = jt * jm - DMat3::IDENTITY;
                let cof_t = cofactor(&jm).transpose();
                let cof_rows = [cof_t.x_axis, cof_t.y_axis, cof_t.z_axis];
                let det = jm.determinant();
                let mut p = [[0.0f64; 3]; 3];
                for a in 0..3 {
                    for b in 0..3 {
                        p[a][b] = rows[a].dot(rows[b]);
                    }
                }
                let bjb: Vec<[f64; 3]> = row
                    .grads
                    .iter()
                    .map(|gj| [gj.dot(rows[0]), gj.dot(rows[1]), gj.dot(rows[2])])
                    .collect();
                let cj: Vec<[f64; 3]> = row
                    .grads
                    .iter()
                    .map(|gj| {
                        [
                            cof_rows[0].dot(*gj),
                            cof_rows[1].dot(*gj),
                            cof_rows[2].dot(*gj),
                        ]
                    })
                    .collect();
                let mut hb = vec![0.0f64; 9 * m * m];
                let mut gb = vec![0.0f64; 3 * m];
                for (x, gj) in row.grads.iter().enumerate() {
                    let cgj = c * *gj;
                    for a in 0..3 {
                        gb[3 * x + a] += wa * 2.0 * cgj.dot(rows[a]) + wv * cj[x][a] * (det - 1.0);
                    }
                    for (y, gk) in row.grads.iter().enumerate() {
                        let ajk = gj.dot(*gk);
                        for a in 0..3 {
                            for b in 0..3 {
                                let v = wa * 2.0 * (ajk * p[a][b] + bjb[x][b] * bjb[y][a])
                                    + wv * cj[x][a] * cj[y][b];
                                hb[(3 * x + a) * 3 * m + 3 * y + b] = v;
                            }
                        }
                    }
                }
                (row.cols.clone(), hb, gb)
            })
            .collect();
        for (cols, hb, gb) in blocks.drain(..) {
            let m = cols.len();
            for (x, &j) in cols.iter().enumerate() {
                let j = j as usize;
                for a in 0..3 {
                    g[3 * j + a] += gb[3 * x + a];
                    let hrow = &mut h[(3 * j + a) * n..(3 * j + a + 1) * n];
                    let brow = &hb[(3 * x + a) * 3 * m..(3 * x + a + 1) * 3 * m];
                    for (y, &k) in cols.iter().enumerate() {
                        let k = k as usize;
                        for b in 0..3 {
                            hrow[3 * k + b] += brow[3 * y + b];
                        }
                    }
                }
            }
        }
    }
}

/// Solves eq. 12 for U from `keypoints` and evaluates the dense map (paper §4.3).
pub fn densify(
    basis: &Basis,
    keypoints: &[Keypoint],
    cfg: &DensifyConfig,
) -> Result<DensifyResult, DeformError> {
    if keypoints.is_empty() {
        return Err(DeformError::Densify("no keypoints".into()));
    }
    if ![cfg.w_data, cfg.w_arap, cfg.w_volume]
        .iter()
        .all(|w| w.is_finite() && *w >= 0.0)
        || cfg.w_data <= 0.0
    {
        return Err(DeformError::Config(format!(
            "densify weights must be finite and non-negative (data > 0), got {} {} {}",
            cfg.w_data, cfg.w_arap, cfg.w_volume
        )));
    }
    if basis.n_nodes() > MAX_NODES {
        return Err(DeformError::Densify(format!(
            "the dense Gauss-Newton solve supports up to {MAX_NODES} nodes, the basis has {}",
            basis.n_nodes()
        )));
    }
    let mut keys = Vec::with_capacity(keypoints.len());
    for (l, kp) in keypoints.iter().enumerate() {
        if !kp.template.is_finite() || !kp.target.is_finite() {
            return Err(DeformError::Densify(format!("keypoint {l} is not finite")));
        }
        let s = basis.shape_at(kp.template).map_err(|e| {
            DeformError::Densify(format!("keypoint {l} lies outside the basis' support: {e}"))
        })?;
        keys.push(KeyRow {
            cols: s.nodes,
            phi: s.phi,
            x: kp.template.as_dvec3(),
            y: kp.target.as_dvec3(),
        });
    }
    let k = basis.n_nodes();
    let rows: Vec<NodeRow> = (0..k)
        .map(|i| {
            let (cols, grads) = basis.grad_phi_nodes.row(i);
            NodeRow {
                cols: cols.to_vec(),
                grads: grads.iter().map(|g| g.as_dvec3()).collect(),
            }
        })
        .collect();
    let prob = Problem { keys, rows, cfg, k };

    let n = 3 * k;
    let mut u = vec![DVec3::ZERO; k];
    let mut trial = u.clone();
    let mut h = vec![0.0f64; n * n];
    let mut a = vec![0.0f64; n * n];
    let mut g = vec![0.0f64; n];
    let mut step = vec![0.0f64; n];
    let mut energy = prob.energy(&u);
    let mut mu = 1e-4;
    let mut iterations = 0;
    let mut converged = false;
    while iterations < cfg.max_iterations && !converged {
        iterations += 1;
        prob.normal_equations(&u, &mut h, &mut g);
        let max_diag = (0..n)
            .map(|i| h[i * n + i])
            .fold(0.0f64, f64::max)
            .max(1e-300);
        let mut accepted = false;
        for _attempt in 0..12 {
            a.copy_from_slice(&h);
            // Marquardt damping on the diagonal, floored so unconstrained variables stay
            // solvable.
            for i in 0..n {
                let d = a[i * n + i];
                a[i * n + i] = d + mu * (d + 1e-6 * max_diag);
            }
            if !cholesky_factor(&mut a, n) {
                mu *= 10.0;
                continue;
            }
            step.iter_mut().zip(&g).for_each(|(s, gi)| *s = -gi);
            cholesky_substitute(&a, n, &mut step);
            for (j, t) in trial.iter_mut().enumerate() {
                *t = u[j] + DVec3::new(step[3 * j], step[3 * j + 1], step[3 * j + 2]);
            }
            let e = prob.energy(&trial);
            if e.total().is_finite() && e.total() <= energy.total() {
                let decrease = (energy.total() - e.total()) / energy.total().max(1e-300);
                std::mem::swap(&mut u, &mut trial);
                energy = e;
                mu = (mu / 3.0).max(1e-12);
                accepted = true;
                converged = decrease < cfg.rel_tolerance;
                break;
            }
            mu *= 4.0;
        }
        if !accepted {
            break;
        }
    }
    let u32s: Vec<Vec3> = u.iter().map(|v| v.as_vec3()).collect();
    let deformed = basis.deform(&u32s)?;
    let keypoint_rms = (energy.data / cfg.w_data / prob.keys.len() as f64).sqrt();
    Ok(DensifyResult {
        u: u32s,
        deformed,
        iterations,
        energy,
        keypoint_rms,
    })
}
