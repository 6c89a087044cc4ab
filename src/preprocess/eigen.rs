//! Smallest eigenvector of a symmetric 3×3 matrix, for plane fits and PCA normals.
//!
//! Eigenvalues come from the closed form of the characteristic cubic (trigonometric
//! solution for three real roots); the eigenvector of the smallest one is the largest cross
//! product of two rows of `A − λI`, which spans its null space.

use glam::{DMat3, DVec3};

/// Unit eigenvector of the symmetric matrix `a` for its smallest eigenvalue, with that
/// eigenvalue. `None` when `a` is not finite or the direction is undetermined (all
/// eigenvalues equal, e.g. the zero matrix).
pub fn smallest_eigenvector(a: DMat3) -> Option<(DVec3, f64)> {
    let c = a.to_cols_array();
    if !c.iter().all(|x| x.is_finite()) {
        return None;
    }
    let (a00, a01, a02) = (a.x_axis.x, a.y_axis.x, a.z_axis.x);
    let (a11, a12, a22) = (a.y_axis.y, a.z_axis.y, a.z_axis.z);
    let off = a01 * a01 + a02 * a02 + a12 * a12;
    let q = (a00 + a11 + a22) / 3.0;
    let p2 = (a00 - q).powi(2) + (a11 - q).powi(2) + (a22 - q).powi(2) + 2.0 * off;
    let p = (p2 / 6.0).sqrt();
    let scale = a00.abs().max(a11.abs()).max(a22.abs()).max(off.sqrt());
    if p <= 1e-12 * scale.max(1e-300) {
        return None;
    }
    // B = (A − qI)/p has eigenvalues 2cos(φ + 2πk/3) with cos 3φ = det(B)/2.
    let b = (a - DMat3::from_diagonal(DVec3::splat(q))) * (1.0 / p);
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let lambda_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::PI / 3.0).cos();
    let m = a - DMat3::from_diagonal(DVec3::splat(lambda_min));
    // Rows of a symmetric matrix are its columns.
    let (r0, r1, r2) = (m.x_axis, m.y_axis, m.z_axis);
    let candidates = [r0.cross(r1), r0.cross(r2), r1.cross(r2)];
    let best = candidates
        .into_iter()
        .max_by(|x, y| x.length_squared().total_cmp(&y.length_squared()))?;
    let len = best.length();
    if len <= 1e-12 * scale * scale || !len.is_finite() {
        return None;
    }
    Some((best / len, lambda_min))
}

/// Accumulates the mean and scatter of points, in f64 so a few hundred thousand points at
/// metres from the origin keep millimetre precision.
#[derive(Clone, Copy, Debug, Default)]
pub struct Moments {
    n: f64,
    sum: DVec3,
    // Upper triangle of Σ p pᵀ: xx, xy, xz, yy, yz, zz.
    outer: [f64; 6],
}

impl Moments {
    /// Adds one point.
    #[inline]
    pub fn add(&mut self, p: glam::Vec3) {
        let p = p.as_dvec3();
        self.n += 1.0;
        self.sum += p;
        self.outer[0] += p.x * p.x;
        self.outer[1] += p.x * p.y;
        self.outer[2] += p.x * p.z;
        self.outer[3] += p.y * p.y;
        self.outer[4] += p.y * p.z;
        self.outer[5] += p.z * p.z;
    }

    /// Number of points added.
    pub fn count(&self) -> usize {
        self.n as usize
    }

    /// Mean and covariance (divided by n); `None` when empty.
    pub fn mean_cov(&self) -> Option<(DVec3, DMat3)> {
        if self.n < 1.0 {
            return None;
        }
        let m = self.sum / self.n;
        let o = self.outer.map(|x| x / self.n);
        let xx = o[0] - m.x * m.x;
        let xy = o[1] - m.x * m.y;
        let xz = o[2] - m.x * m.z;
        let yy = o[3] - m.y * m.y;
        let yz = o[4] - m.y * m.z;
        let zz = o[5] - m.z * m.z;
        let cov = DMat3::from_cols(
            DVec3::new(xx, xy, xz),
            DVec3::new(xy, yy, yz),
            DVec3::new(xz, yz, zz),
        );
        Some((m, cov))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_known_eigenvector() {
        // A = R diag(5, 2, 0.1) Rᵀ with a rotation about a skew axis.
        let rot = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, -0.5).normalize(), 0.7);
        let a = rot * DMat3::from_diagonal(DVec3::new(5.0, 2.0, 0.1)) * rot.transpose();
        let (v, l) = smallest_eigenvector(a).unwrap();
        let expected = rot * DVec3::Z;
        assert!((l - 0.1).abs() < 1e-9, "lambda {l}");
        assert!(v.dot(expected).abs() > 1.0 - 1e-9, "{v} vs {expected}");
    }

    #[test]
    fn isotropic_matrix_has_no_direction() {
        assert!(smallest_eigenvector(DMat3::IDENTITY).is_none());
        assert!(smallest_eigenvector(DMat3::ZERO).is_none());
    }
}
