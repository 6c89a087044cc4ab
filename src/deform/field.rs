//! Applying the basis: the deformation map D(x) = x + Φ(x)·U at the template vertices and
//! nodes (paper eq. 5), the Jacobians J = I + Σ_i u_i ∇Φ_iᵀ (paper eq. 4–5), and the adjoint
//! product Φᵀ·g that carries ∂E/∂V back to ∂E/∂U (docs/design.md §5).

use super::basis::Basis;
use super::csr::Csr;
use super::error::DeformError;
use super::kernels::apply_rows;
use super::scratch::with_widened;
use glam::{Mat3, Mat3A, Vec3, Vec3A};
use rayon::prelude::*;

/// Rows per rayon task: large enough that scheduling costs little next to the ~30 products a
/// row, small enough to balance two to sixteen cores on a 6k-vertex template.
const ROWS_PER_TASK: usize = 512;

/// `out[i] = base[i] + Σ_j m_ij u_j` over the rows of `m`, in parallel.
#[inline]
fn sparse_apply(
    m: &Csr<f32>,
    base: Option<&[Vec3]>,
    u: &[Vec3A],
    out: &mut [Vec3],
    rows_per_task: usize,
) {
    out.par_chunks_mut(rows_per_task)
        .enumerate()
        .for_each(|(c, chunk)| apply_rows(m, base, u, c * rows_per_task, chunk));
}

/// `J = I + Σ_j u_j ∇Φ_jᵀ` for one row of a ∇Φ matrix (column b of J is e_b + Σ_j u_j ∂_bΦ_j).
#[inline(always)]
pub(crate) fn jacobian_of_row(cols: &[u32], grads: &[Vec3], u: &[Vec3A]) -> Mat3A {
    let (mut c0, mut c1, mut c2) = (Vec3A::X, Vec3A::Y, Vec3A::Z);
    for (&j, g) in cols.iter().zip(grads) {
        let uj = u[j as usize];
        c0 += uj * g.x;
        c1 += uj * g.y;
        c2 += uj * g.z;
    }
    Mat3A::from_cols(c0, c1, c2)
}

impl Basis {
    /// Deformed template vertices `out = rest + Φ·U` (paper eq. 5). `u` has one entry per
    /// node, `out` one per vertex. Parallel, allocation-free.
    pub fn deform_into(&self, u: &[Vec3], out: &mut [Vec3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("deformed vertices", self.n_vertices(), out.len())?;
        with_widened(u, 0, |u4, _| {
            sparse_apply(&self.phi, Some(&self.rest), u4, out, ROWS_PER_TASK)
        });
        Ok(())
    }

    /// Deformed template vertices (allocating form of [`Basis::deform_into`]).
    pub fn deform(&self, u: &[Vec3]) -> Result<Vec<Vec3>, DeformError> {
        let mut out = vec![Vec3::ZERO; self.n_vertices()];
        self.deform_into(u, &mut out)?;
        Ok(out)
    }

    /// The displacement field u(x) = Φ(x)·U at the vertices (no rest position added).
    pub fn displacement_into(&self, u: &[Vec3], out: &mut [Vec3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("displacements", self.n_vertices(), out.len())?;
        with_widened(u, 0, |u4, _| {
            sparse_apply(&self.phi, None, u4, out, ROWS_PER_TASK)
        });
        Ok(())
    }

    /// Deformed node positions D(q_i) = q_i + Σ_j Φ_j(q_i) u_j (note D(q_i) ≠ q_i + u_i:
    /// the fit approximates, it does not interpolate).
    pub fn deform_nodes_into(&self, u: &[Vec3], out: &mut [Vec3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("deformed nodes", self.n_nodes(), out.len())?;
        with_widened(u, 0, |u4, _| {
            sparse_apply(&self.phi_nodes, Some(&self.nodes), u4, out, ROWS_PER_TASK)
        });
        Ok(())
    }

    /// Jacobians J_i = I + Σ_j u_j ∇Φ_j(q_i)ᵀ of the deformation map at every node.
    pub fn node_jacobians_into(&self, u: &[Vec3], out: &mut [Mat3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("node Jacobians", self.n_nodes(), out.len())?;
        with_widened(u, 0, |u4, _| {
            for (i, o) in out.iter_mut().enumerate() {
                let (cols, grads) = self.grad_phi_nodes.row(i);
                *o = Mat3::from(jacobian_of_row(cols, grads, u4));
            }
        });
        Ok(())
    }

    /// Jacobians at every node (allocating form of [`Basis::node_jacobians_into`]).
    pub fn node_jacobians(&self, u: &[Vec3]) -> Result<Vec<Mat3>, DeformError> {
        let mut out = vec![Mat3::IDENTITY; self.n_nodes()];
        self.node_jacobians_into(u, &mut out)?;
        Ok(out)
    }

    /// Jacobians of the deformation map at every template vertex (parallel).
    pub fn vertex_jacobians_into(&self, u: &[Vec3], out: &mut [Mat3]) -> Result<(), DeformError> {
        DeformError::check_len("nodal parameters U", self.n_nodes(), u.len())?;
        DeformError::check_len("vertex Jacobians", self.n_vertices(), out.len())?;
        with_widened(u, 0, |u4, _| {
            out.par_chunks_mut(ROWS_PER_TASK)
                .enumerate()
                .for_each(|(c, chunk)| {
                    for (k, o) in chunk.iter_mut().enumerate() {
                        let (cols, grads) = self.grad_phi_vertices.row(c * ROWS_PER_TASK + k);
                        *o = Mat3::from(jacobian_of_row(cols, grads, u4));
                    }
                });
        });
        Ok(())
    }

    /// ∂E/∂U = Φᵀ·∂E/∂V: back-propagates per-vertex gradients to the nodes (docs/design.md §5).
    /// `grad_vertices` has one entry per vertex, `out` one per node; overwritten.
    pub fn phi_transpose_mul_into(
        &self,
        grad_vertices: &[Vec3],
        out: &mut [Vec3],
    ) -> Result<(), DeformError> {
        DeformError::check_len(
            "per-vertex gradient",
            self.n_vertices(),
            grad_vertices.len(),
        )?;
        DeformError::check_len("per-node gradient", self.n_nodes(), out.len())?;
        // Rows of Φᵀ are nodes: a parallel gather over the transpose needs no atomics.
        with_widened(grad_vertices, 0, |g4, _| {
            // Rows of Φᵀ are long (~N·25/K entries), so few rows make a task.
            sparse_apply(&self.phi_transpose, None, g4, out, 16);
        });
        Ok(())
    }

    /// Allocating form of [`Basis::phi_transpose_mul_into`].
    pub fn phi_transpose_mul(&self, grad_vertices: &[Vec3]) -> Result<Vec<Vec3>, DeformError> {
        let mut out = vec![Vec3::ZERO; self.n_nodes()];
        self.phi_transpose_mul_into(grad_vertices, &mut out)?;
        Ok(out)
    }
}
