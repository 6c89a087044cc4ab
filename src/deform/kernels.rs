//! The sparse kernels of the hot paths, on `Vec3A` operands: the row product behind Φ·U and
//! Φᵀ·g (`out[i] = base[i] + Σ_j m_ij u_j`) and the gather/scatter pass of the regularisers
//! over ∇Φ at the nodes.
//!
//! Baseline x86-64 has only SSE2, where each sparse entry costs a scalar load, a broadcast
//! shuffle, a multiply and an add. On CPUs with AVX2 + FMA (checked at run time) a second
//! version handles two entries per 256-bit fused multiply-add, which halves the instruction
//! count of the product that registration runs every iteration. Both give the same result up
//! to float rounding; a test compares them.

use super::csr::Csr;
use glam::{Mat3A, Vec3, Vec3A};

/// `Σ_j m_ij u_j` for one row, four independent accumulators (a row has ~25 entries; one
/// accumulator chain would be latency-bound).
#[inline(always)]
fn row_dot_portable(cols: &[u32], vals: &[f32], u: &[Vec3A]) -> Vec3A {
    let (mut a0, mut a1, mut a2, mut a3) = (Vec3A::ZERO, Vec3A::ZERO, Vec3A::ZERO, Vec3A::ZERO);
    let mut c4 = cols.chunks_exact(4);
    let mut v4 = vals.chunks_exact(4);
    for (c, v) in (&mut c4).zip(&mut v4) {
        a0 += u[c[0] as usize] * v[0];
        a1 += u[c[1] as usize] * v[1];
        a2 += u[c[2] as usize] * v[2];
        a3 += u[c[3] as usize] * v[3];
    }
    for (&c, &v) in c4.remainder().iter().zip(v4.remainder()) {
        a0 += u[c as usize] * v;
    }
    (a0 + a1) + (a2 + a3)
}

/// Rows `first..first + out.len()` of `m` applied to `u` (portable version).
pub(crate) fn apply_rows_portable(
    m: &Csr<f32>,
    base: Option<&[Vec3]>,
    u: &[Vec3A],
    first: usize,
    out: &mut [Vec3],
) {
    for (k, o) in out.iter_mut().enumerate() {
        let i = first + k;
        let (cols, vals) = m.row(i);
        let acc = Vec3::from(row_dot_portable(cols, vals, u));
        *o = acc + base.map_or(Vec3::ZERO, |b| b[i]);
    }
}

/// The regulariser pass over the nodes: for every row i of ∇Φ at the nodes, gathers
/// J_i = I + Σ_j u_j g_ijᵀ, evaluates `term(J_i) = (E_i, G_i = ∂E_i/∂J_i)` and scatters
/// `grad[j] += G_i g_ij`; returns Σ_i E_i (portable version).
pub(crate) fn node_pass_portable(
    rows: &Csr<Vec3>,
    u: &[Vec3A],
    grad: &mut [Vec3A],
    term: &mut dyn FnMut(Mat3A) -> (f32, Mat3A),
) -> f64 {
    let mut energy = 0.0f64;
    for i in 0..rows.n_rows {
        let (cols, grads) = rows.row(i);
        let (mut c0, mut c1, mut c2) = (Vec3A::X, Vec3A::Y, Vec3A::Z);
        for (&j, g) in cols.iter().zip(grads) {
            let uj = u[j as usize];
            c0 += uj * g.x;
            c1 += uj * g.y;
            c2 += uj * g.z;
        }
        let (e, gm) = term(Mat3A::from_cols(c0, c1, c2));
        energy += e as f64;
        for (&j, g) in cols.iter().zip(grads) {
            grad[j as usize] += gm.x_axis * g.x + gm.y_axis * g.y + gm.z_axis * g.z;
        }
    }
    energy
}

/// [`node_pass_portable`] with the fastest kernel this CPU supports.
pub(crate) fn node_pass(
    rows: &Csr<Vec3>,
    u: &[Vec3A],
    grad: &mut [Vec3A],
    term: &mut dyn FnMut(Mat3A) -> (f32, Mat3A),
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), which is all the
            // target-feature function requires; its memory accesses are bounds-checked.
            return unsafe { avx2::node_pass(rows, u, grad, term) };
        }
    }
    node_pass_portable(rows, u, grad, term)
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Csr;
    use glam::{Mat3A, Vec3, Vec3A};
    use std::arch::x86_64::*;

    /// [`super::node_pass_portable`] with fused multiply-adds and broadcasts from memory.
    #[target_feature(enable = "avx2,fma")]
    pub(super) fn node_pass(
        rows: &Csr<Vec3>,
        u: &[Vec3A],
        grad: &mut [Vec3A],
        term: &mut dyn FnMut(Mat3A) -> (f32, Mat3A),
    ) -> f64 {
        let mut energy = 0.0f64;
        for i in 0..rows.n_rows {
            let (cols, grads) = rows.row(i);
            let mut c0: __m128 = Vec3A::X.into();
            let mut c1: __m128 = Vec3A::Y.into();
            let mut c2: __m128 = Vec3A::Z.into();
            for (&j, g) in cols.iter().zip(grads) {
                let uj: __m128 = u[j as usize].into();
                c0 = _mm_fmadd_ps(uj, _mm_set1_ps(g.x), c0);
                c1 = _mm_fmadd_ps(uj, _mm_set1_ps(g.y), c1);
                c2 = _mm_fmadd_ps(uj, _mm_set1_ps(g.z), c2);
            }
            let (e, gm) = term(Mat3A::from_cols(c0.into(), c1.into(), c2.into()));
            energy += e as f64;
            let (g0, g1, g2): (__m128, __m128, __m128) =
                (gm.x_axis.into(), gm.y_axis.into(), gm.z_axis.into());
            for (&j, g) in cols.iter().zip(grads) {
                let slot = &mut grad[j as usize];
                let mut acc: __m128 = (*slot).into();
                acc = _mm_fmadd_ps(g0, _mm_set1_ps(g.x), acc);
                acc = _mm_fmadd_ps(g1, _mm_set1_ps(g.y), acc);
                acc = _mm_fmadd_ps(g2, _mm_set1_ps(g.z), acc);
                *slot = acc.into();
            }
        }
        energy
    }

    /// Two entries per step: [u_a | u_b] · [v_a v_a v_a v_a | v_b v_b v_b v_b] in one FMA.
    #[target_feature(enable = "avx2,fma")]
    fn row_dot(cols: &[u32], vals: &[f32], u: &[Vec3A]) -> Vec3A {
        let mut acc0 = _mm256_setzero_ps();
        let mut acc1 = _mm256_setzero_ps();
        let mut c4 = cols.chunks_exact(4);
        let mut v4 = vals.chunks_exact(4);
        for (c, v) in (&mut c4).zip(&mut v4) {
            let u01 = _mm256_set_m128(u[c[1] as usize].into(), u[c[0] as usize].into());
            let u23 = _mm256_set_m128(u[c[3] as usize].into(), u[c[2] as usize].into());
            // One 16-byte load of the four weights, spread to [v0 ×4 | v1 ×4] and
            // [v2 ×4 | v3 ×4] by two lane permutes.
            let v4 = _mm256_castps128_ps256(_mm_set_ps(v[3], v[2], v[1], v[0]));
            let v01 = _mm256_permutevar8x32_ps(v4, _mm256_setr_epi32(0, 0, 0, 0, 1, 1, 1, 1));
            let v23 = _mm256_permutevar8x32_ps(v4, _mm256_setr_epi32(2, 2, 2, 2, 3, 3, 3, 3));
            acc0 = _mm256_fmadd_ps(u01, v01, acc0);
            acc1 = _mm256_fmadd_ps(u23, v23, acc1);
        }
        let acc = _mm256_add_ps(acc0, acc1);
        let mut s = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps::<1>(acc));
        for (&c, &v) in c4.remainder().iter().zip(v4.remainder()) {
            s = _mm_fmadd_ps(u[c as usize].into(), _mm_set1_ps(v), s);
        }
        Vec3A::from(s)
    }

    #[target_feature(enable = "avx2,fma")]
    pub(super) fn apply_rows(
        m: &Csr<f32>,
        base: Option<&[Vec3]>,
        u: &[Vec3A],
        first: usize,
        out: &mut [Vec3],
    ) {
        for (k, o) in out.iter_mut().enumerate() {
            let i = first + k;
            let (cols, vals) = m.row(i);
            let acc = Vec3::from(row_dot(cols, vals, u));
            *o = acc + base.map_or(Vec3::ZERO, |b| b[i]);
        }
    }
}

/// Rows `first..first + out.len()` of `m` applied to `u`, with the fastest kernel this CPU
/// supports.
#[inline]
pub(crate) fn apply_rows(
    m: &Csr<f32>,
    base: Option<&[Vec3]>,
    u: &[Vec3A],
    first: usize,
    out: &mut [Vec3],
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA (checked just above), which is all the
            // target-feature function requires; its memory accesses are bounds-checked.
            unsafe { avx2::apply_rows(m, base, u, first, out) };
            return;
        }
    }
    apply_rows_portable(m, base, u, first, out);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_pass_kernels_agree() {
        let k = 23;
        let mut m: Csr<Vec3> = Csr::with_capacity(k, k, 0);
        for i in 0..k as u32 {
            let cols: Vec<u32> = (0..k as u32).filter(|c| (c + 2 * i) % 3 != 1).collect();
            let g: Vec<Vec3> = cols
                .iter()
                .map(|&c| Vec3::new((c as f32).sin(), (i as f32).cos(), 0.1 * c as f32))
                .collect();
            m.push_row(&cols, &g);
        }
        let u: Vec<Vec3A> = (0..k)
            .map(|j| Vec3A::new(0.01 * j as f32, -0.02, (j as f32).sin() * 0.03))
            .collect();
        let term = |j: Mat3A| {
            let c = j.transpose() * j - Mat3A::IDENTITY;
            (c.x_axis.length_squared(), j * c)
        };
        let (mut ga, mut gb) = (vec![Vec3A::ZERO; k], vec![Vec3A::ZERO; k]);
        let ea = node_pass_portable(&m, &u, &mut ga, &mut { term });
        let eb = node_pass(&m, &u, &mut gb, &mut { term });
        assert!((ea - eb).abs() < 1e-5 * ea.abs().max(1e-6));
        for (a, b) in ga.iter().zip(&gb) {
            assert!((*a - *b).length() < 1e-4 * (1.0 + a.length()));
        }
    }

    #[test]
    fn kernels_agree() {
        let n_cols = 37;
        let mut m = Csr::with_capacity(n_cols, 50, 0);
        for i in 0..50u32 {
            let cols: Vec<u32> = (0..n_cols as u32)
                .filter(|c| (c * 7 + i) % 3 != 0)
                .take((i % 29) as usize)
                .collect();
            let vals: Vec<f32> = cols
                .iter()
                .map(|&c| ((c + i) as f32 * 0.37).sin())
                .collect();
            m.push_row(&cols, &vals);
        }
        let u: Vec<Vec3A> = (0..n_cols)
            .map(|j| Vec3A::new(j as f32, (j as f32).cos(), -0.5 * j as f32))
            .collect();
        let base: Vec<Vec3> = (0..50).map(|i| Vec3::splat(i as f32)).collect();
        let mut a = vec![Vec3::ZERO; 50];
        let mut b = vec![Vec3::ZERO; 50];
        apply_rows_portable(&m, Some(&base), &u, 0, &mut a);
        apply_rows(&m, Some(&base), &u, 0, &mut b);
        for i in 0..50 {
            let (cols, vals) = m.row(i);
            let want: Vec3 = base[i]
                + cols
                    .iter()
                    .zip(vals)
                    .map(|(&c, &v)| Vec3::from(u[c as usize]) * v)
                    .sum::<Vec3>();
            assert!((a[i] - want).length() < 1e-4 * (1.0 + want.length()));
            assert!((b[i] - want).length() < 1e-4 * (1.0 + want.length()));
        }
    }
}
