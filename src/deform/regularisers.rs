//! First-order regularisers at the nodes (paper eq. 8–9, docs/design.md §3) with closed-form
//! gradients with respect to the nodal parameters U.
//!
//! - ARAP: Σ_i ‖J_iᵀ J_i − I‖²_F. We use the **squared** Frobenius norm, as the paper writes
//!   it (the reference code uses the unsquared norm); it is smooth at J = R, so Gauss-Newton
//!   and the analytic gradient behave everywhere. ∂/∂J ‖JᵀJ − I‖² = 4 J (JᵀJ − I).
//! - Volume: Σ_i (det J_i − 1)². ∂/∂J (det J − 1)² = 2 (det J − 1) cof(J).
//!
//! With J_i = I + Σ_j u_j g_ijᵀ (g_ij = ∇Φ_j(q_i)), ∂E/∂u_j = Σ_i G_i g_ij where
//! G_i = ∂E_i/∂J_i; one pass over the rows of `grad_phi_nodes` gathers J_i and scatters
//! G_i g_ij, so nothing is allocated.

use super::basis::Basis;
use super::error::DeformError;
use super::kernels::node_pass;
use super::scratch::with_widened;
use glam::{Mat3, Mat3A, Vec3};

/// ARAP energy of one Jacobian and its derivative ∂E/∂J.
#[inline]
pub fn arap_term(j: Mat3) -> (f32, Mat3) {
    let (e, g) = arap_term_a(Mat3A::from(j));
    (e, Mat3::from(g))
}

/// [`arap_term`] on SIMD matrices (the hot path).
#[inline(always)]
fn arap_term_a(j: Mat3A) -> (f32, Mat3A) {
    let c = j.transpose() * j - Mat3A::IDENTITY;
    let e = c.x_axis.length_squared() + c.y_axis.length_squared() + c.z_axis.length_squared();
    (e, j * c * 4.0)
}

/// Cofactor matrix of J, ∂ det J / ∂J (columns c1×c2, c2×c0, c0×c1).
#[inline]
pub fn cofactor(j: Mat3) -> Mat3 {
    Mat3::from(cofactor_a(Mat3A::from(j)))
}

#[inline(always)]
fn cofactor_a(j: Mat3A) -> Mat3A {
    Mat3A::from_cols(
        j.y_axis.cross(j.z_axis),
        j.z_axis.cross(j.x_axis),
        j.x_axis.cross(j.y_axis),
    )
}

/// Volume energy of one Jacobian and its derivative ∂E/∂J.
#[inline]
pub fn volume_term(j: Mat3) -> (f32, Mat3) {
    let (e, g) = volume_term_a(Mat3A::from(j));
    (e, Mat3::from(g))
}

#[inline(always)]
fn volume_term_a(j: Mat3A) -> (f32, Mat3A) {
    let cof = cofactor_a(j);
    let det = j.x_axis.dot(cof.x_axis);
    let d = det - 1.0;
    (d * d, cof * (2.0 * d))
}

/// Unweighted regulariser energies.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RegulariserEnergy {
    /// Σ_i ‖J_iᵀ J_i − I‖²_F.
    pub arap: f32,
    /// Σ_i (det J_i − 1)².
    pub volume: f32,
}

impl Basis {
    /// Gathers J_i for every node, evaluates `term` and scatters `G_i g_ij` into `grad`
    /// (added); returns Σ_i E_i (unweighted).
    #[inline]
    fn accumulate_node_term(
        &self,
        u: &[Vec3],
        grad: &mut [Vec3],
        mut term: impl FnMut(Mat3A) -> (f32, Mat3A),
    ) -> f32 {
        with_widened(u, u.len(), |u4, g4| {
            let energy = node_pass(&self.grad_phi_nodes, u4, g4, &mut term);
            for (o, g) in grad.iter_mut().zip(g4.iter()) {
                *o += Vec3::from(*g);
            }
            energy as f32
        })
    }

    fn check_reg(&self, u: &[Vec3], grad: &[Vec3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("gradient", self.n_nodes(), grad.len())
    }

    /// ARAP energy Σ_i ‖J_iᵀ J_i − I‖²_F; `grad` (one per node) is overwritten with ∂E/∂U.
    pub fn arap_into(&self, u: &[Vec3], grad: &mut [Vec3]) -> Result<f32, DeformError> {
        self.check_reg(u, grad)?;
        grad.fill(Vec3::ZERO);
        Ok(self.accumulate_node_term(u, grad, arap_term_a))
    }

    /// ARAP energy and its gradient (allocating form of [`Basis::arap_into`]).
    pub fn arap(&self, u: &[Vec3]) -> Result<(f32, Vec<Vec3>), DeformError> {
        let mut g = vec![Vec3::ZERO; self.n_nodes()];
        let e = self.arap_into(u, &mut g)?;
        Ok((e, g))
    }

    /// Volume energy Σ_i (det J_i − 1)²; `grad` is overwritten with ∂E/∂U.
    pub fn volume_into(&self, u: &[Vec3], grad: &mut [Vec3]) -> Result<f32, DeformError> {
        self.check_reg(u, grad)?;
        grad.fill(Vec3::ZERO);
        Ok(self.accumulate_node_term(u, grad, volume_term_a))
    }

    /// Volume energy and its gradient (allocating form of [`Basis::volume_into`]).
    pub fn volume(&self, u: &[Vec3]) -> Result<(f32, Vec<Vec3>), DeformError> {
        let mut g = vec![Vec3::ZERO; self.n_nodes()];
        let e = self.volume_into(u, &mut g)?;
        Ok((e, g))
    }

    /// Both regularisers in one pass over the nodes: **adds**
    /// `w_arap·∂ARAP/∂U + w_volume·∂vol/∂U` to `grad` (so a caller can sum it onto Φᵀ∂E/∂V)
    /// and returns the unweighted energies.
    pub fn regularisers_accumulate(
        &self,
        u: &[Vec3],
        w_arap: f32,
        w_volume: f32,
        grad: &mut [Vec3],
    ) -> Result<RegulariserEnergy, DeformError> {
        self.regularisers_accumulate_about(u, w_arap, w_volume, grad, None)
    }

    /// [`Basis::regularisers_accumulate`] about a body `rest_scale` times the template's size:
    /// with `Some(s)`, each node's terms measure `J_i·S⁻¹` with `S = s·I` (the deformation from
    /// the scaled template, so the scale itself costs nothing) instead of `J_i`; with `None`,
    /// `J_i`. `s` must be positive and finite.
    pub fn regularisers_accumulate_about(
        &self,
        u: &[Vec3],
        w_arap: f32,
        w_volume: f32,
        grad: &mut [Vec3],
        rest_scale: Option<f32>,
    ) -> Result<RegulariserEnergy, DeformError> {
        self.check_reg(u, grad)?;
        let mut vol = 0.0f64;
        let arap = match rest_scale {
            None => self.accumulate_node_term(u, grad, |j| {
                let (ea, ga) = arap_term_a(j);
                let (ev, gv) = volume_term_a(j);
                vol += ev as f64;
                (ea, ga * w_arap + gv * w_volume)
            }),
            Some(scale) => {
                if !(scale.is_finite() && scale > 0.0) {
                    return Err(DeformError::Config(format!(
                        "rest scale {scale}: expected a positive number"
                    )));
                }
                // S⁻¹ as a matrix (symmetric, so ∂f(J·S⁻¹)/∂J = f′(J·S⁻¹)·S⁻¹).
                let m = Mat3A::from(Mat3::from_diagonal(Vec3::splat(scale)).inverse());
                self.accumulate_node_term(u, grad, |j| {
                    let jp = j * m;
                    let (ea, ga) = arap_term_a(jp);
                    let (ev, gv) = volume_term_a(jp);
                    vol += ev as f64;
                    (ea, (ga * w_arap + gv * w_volume) * m)
                })
            }
        };
        Ok(RegulariserEnergy {
            arap,
            volume: vol as f32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mat(a: [f32; 9]) -> Mat3 {
        Mat3::from_cols_array(&a)
    }

    #[test]
    fn term_gradients_match_finite_differences() {
        let j = mat([1.1, 0.2, -0.1, 0.05, 0.9, 0.3, -0.2, 0.1, 1.2]);
        for term in [arap_term as fn(Mat3) -> (f32, Mat3), volume_term] {
            let (_, g) = term(j);
            let h = 1e-3f32;
            for k in 0..9 {
                let mut a = j.to_cols_array();
                a[k] += h;
                let ep = term(mat(a)).0 as f64;
                a[k] -= 2.0 * h;
                let em = term(mat(a)).0 as f64;
                let fd = (ep - em) / (2.0 * h as f64);
                let an = g.to_cols_array()[k] as f64;
                assert!(
                    (fd - an).abs() < 2e-3 * (1.0 + an.abs()),
                    "entry {k}: {fd} vs {an}"
                );
            }
        }
    }

    #[test]
    fn rotations_have_zero_terms() {
        let r = Mat3::from_axis_angle(Vec3::new(1.0, 2.0, -0.5).normalize(), 0.8);
        assert!(arap_term(r).0 < 1e-10);
        assert!(volume_term(r).0 < 1e-10);
        let s = Mat3::from_diagonal(Vec3::splat(1.1));
        assert!((volume_term(s).0 - (1.331f32 - 1.0).powi(2)).abs() < 1e-5);
        assert!((arap_term(s).0 - 3.0 * (1.21f32 - 1.0).powi(2)).abs() < 1e-5);
    }
}
