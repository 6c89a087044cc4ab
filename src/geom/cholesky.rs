//! Dense Cholesky factorisation and solve for symmetric positive definite systems: the D×D
//! and K×K normal equations of registration, the sparse-to-dense step and the training
//! targets' least squares.

/// Cholesky factorisation in place of a symmetric positive definite n×n row-major matrix:
/// the lower triangle becomes L (A = L·Lᵀ). Returns false if A is not positive definite.
pub fn cholesky_factor(a: &mut [f64], n: usize) -> bool {
    debug_assert_eq!(a.len(), n * n);
    for j in 0..n {
        let (above, rest) = a.split_at_mut(j * n);
        let _ = above;
        let (row_j, below) = rest.split_at_mut(n);
        let d = row_j[j] - dot(&row_j[..j], &row_j[..j]);
        if !(d > 0.0 && d.is_finite()) {
            return false;
        }
        let d = d.sqrt();
        row_j[j] = d;
        let lj = &row_j[..j];
        for row_i in below.chunks_exact_mut(n) {
            let s = row_i[j] - dot(&row_i[..j], lj);
            row_i[j] = s / d;
        }
    }
    true
}

/// Solves L·Lᵀ x = b in place with the factor of [`cholesky_factor`], for each n-long
/// right-hand side stored one after the other in `b`.
pub fn cholesky_substitute(l: &[f64], n: usize, b: &mut [f64]) {
    for rhs in b.chunks_exact_mut(n) {
        for i in 0..n {
            let s = dot(&l[i * n..i * n + i], &rhs[..i]);
            rhs[i] = (rhs[i] - s) / l[i * n + i];
        }
        for i in (0..n).rev() {
            let xi = rhs[i] / l[i * n + i];
            rhs[i] = xi;
            // Subtract column i of Lᵀ (row i of L) from the entries above.
            let row = &l[i * n..i * n + i];
            for (r, &lv) in rhs[..i].iter_mut().zip(row) {
                *r -= lv * xi;
            }
        }
    }
}

/// Solves `A x = b` in place for symmetric positive definite `A` (its lower triangle is
/// overwritten by the factor), several right-hand sides one after the other in `b`. Returns
/// false if A is not positive definite.
pub fn cholesky_solve(a: &mut [f64], n: usize, b: &mut [f64]) -> bool {
    if !cholesky_factor(a, n) {
        return false;
    }
    cholesky_substitute(a, n, b);
    true
}

/// Dot product with four independent accumulators (vectorises).
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let ca = a.chunks_exact(4);
    let cb = b.chunks_exact(4);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let mut s = (acc[0] + acc[1]) + (acc[2] + acc[3]);
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_spd_systems() {
        let n = 5;
        let mut a = vec![0.0; n * n];
        for i in 0..n {
            for j in 0..n {
                a[i * n + j] =
                    1.0 / (1.0 + (i as f64 - j as f64).abs()) + if i == j { 2.0 } else { 0.0 };
            }
        }
        let x: Vec<f64> = (0..n).map(|i| i as f64 - 1.5).collect();
        let mut b: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| a[i * n + j] * x[j]).sum())
            .collect();
        let mut f = a.clone();
        assert!(cholesky_solve(&mut f, n, &mut b));
        for i in 0..n {
            assert!((b[i] - x[i]).abs() < 1e-10);
        }
    }
}
