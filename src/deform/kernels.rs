//! The sparse row kernel behind Φ·U and Φᵀ·g: `out[i] = base[i] + Σ_j m_ij u_j` over a block
//! of CSR rows, on `Vec3A` operands.
//!
//! Baseline x86-64 has only SSE2, where each sparse entry costs a scalar load, a broadcast
//! shuffle, a multiply and an add. On CPUs with AVX2 + FMA (checked at run time) a second
//! version handles two entries per 256-bit fused multiply-add, which halves the instruction
//! count of the product that registration runs every iteration. Both give the same result up
//! to float rounding; a test compares them.

use super::csr::Csr;
use glam::{Vec3, Vec3A};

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

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use super::Csr;
    use glam::{Vec3, Vec3A};
    use std::arch::x86_64::*;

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
            let v01 = _mm256_set_m128(_mm_set1_ps(v[1]), _mm_set1_ps(v[0]));
            let v23 = _mm256_set_m128(_mm_set1_ps(v[3]), _mm_set1_ps(v[2]));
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
