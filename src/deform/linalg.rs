//! Small dense linear algebra in f64: the 4×4 moment matrix (inverse, condition number) and a
//! dense Cholesky solve for the Gauss-Newton steps of sparse-to-dense.

// Index loops below mirror the matrix formulas entry by entry.
#![allow(clippy::needless_range_loop)]

/// A symmetric 4×4 matrix, row-major.
pub(crate) type Mat4d = [[f64; 4]; 4];

/// Eigenvalues of a symmetric 4×4 matrix by cyclic Jacobi rotations (exact to rounding for
/// such a small matrix, a few sweeps), ascending.
pub(crate) fn sym_eigenvalues4(m: &Mat4d) -> [f64; 4] {
    let mut a = *m;
    for _sweep in 0..50 {
        let mut off = 0.0;
        for (p, row) in a.iter().enumerate() {
            for v in &row[p + 1..] {
                off += v * v;
            }
        }
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale || off == 0.0 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                let apq = a[p][q];
                if apq == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * apq);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A ← Jᵀ A J with the rotation in the (p, q) plane.
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
            }
        }
    }
    let mut ev = [a[0][0], a[1][1], a[2][2], a[3][3]];
    ev.sort_by(f64::total_cmp);
    ev
}

/// Spectral condition number λmax/λmin of a symmetric positive semi-definite 4×4 matrix;
/// `f64::INFINITY` when it is singular (λmin ≤ 0 to rounding).
pub(crate) fn sym_condition4(m: &Mat4d) -> f64 {
    let ev = sym_eigenvalues4(m);
    let (lo, hi) = (ev[0], ev[3]);
    if hi <= 0.0 || lo <= hi * 1e-15 {
        f64::INFINITY
    } else {
        hi / lo
    }
}

/// Solves `m x = b` for a symmetric positive definite 4×4 `m` by Cholesky; `None` when `m` is
/// not positive definite.
pub(crate) fn sym_solve4(m: &Mat4d, b: [f64; 4]) -> Option<[f64; 4]> {
    let mut l = [[0.0f64; 4]; 4];
    for i in 0..4 {
        for j in 0..=i {
            let mut s = m[i][j];
            for k in 0..j {
                s -= l[i][k] * l[j][k];
            }
            if i == j {
                if s <= 0.0 {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    let mut y = [0.0; 4];
    for i in 0..4 {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i][k] * y[k];
        }
        y[i] = s / l[i][i];
    }
    let mut x = [0.0; 4];
    for i in (0..4).rev() {
        let mut s = y[i];
        for k in i + 1..4 {
            s -= l[k][i] * x[k];
        }
        x[i] = s / l[i][i];
    }
    Some(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eigenvalues_of_a_rotated_diagonal() {
        // Q diag(1,2,3,10) Qᵀ with Q a Householder reflection.
        let v = [0.5f64, -0.5, 0.5, 0.5];
        let d = [1.0, 2.0, 3.0, 10.0];
        let mut m = [[0.0; 4]; 4];
        let q = |i: usize, j: usize| if i == j { 1.0 } else { 0.0 } - 2.0 * v[i] * v[j];
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] = (0..4).map(|k| q(i, k) * d[k] * q(j, k)).sum();
            }
        }
        let ev = sym_eigenvalues4(&m);
        for (a, b) in ev.iter().zip(d) {
            assert!((a - b).abs() < 1e-12, "{ev:?}");
        }
        assert!((sym_condition4(&m) - 10.0).abs() < 1e-10);
        let x = sym_solve4(&m, [1.0, 2.0, 3.0, 4.0]).unwrap();
        for i in 0..4 {
            let r: f64 = (0..4).map(|k| m[i][k] * x[k]).sum();
            assert!((r - (i as f64 + 1.0)).abs() < 1e-12);
        }
    }

    #[test]
    fn singular_moment_matrix_has_infinite_condition() {
        let mut m = [[0.0; 4]; 4];
        m[0][0] = 1.0;
        m[1][1] = 1.0;
        assert!(sym_condition4(&m).is_infinite());
        assert!(sym_solve4(&m, [1.0; 4]).is_none());
    }
}
