//! Registration's geometry: the rigid (similarity) pose and weighted Procrustes (Horn's
//! quaternion method, Umeyama's scale). The helpers every stage shares (Cholesky, closest
//! point on a triangle, vertex normals) live in [`crate::geom`].

use glam::{DMat3, DQuat, DVec3, Mat3, Quat, Vec3};
use serde::Serialize;

/// Template/canonical → camera: `p_cam = scale·R·x + t`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct RigidPose {
    /// Rotation R (columns: the canonical x, up and forward axes in the camera frame).
    pub rotation: Quat,
    /// Translation t (the canonical origin in the camera frame), metres.
    pub translation: Vec3,
    /// Scale s (1 unless `scale` is on).
    pub scale: f32,
}

impl Default for RigidPose {
    fn default() -> Self {
        Self {
            rotation: Quat::IDENTITY,
            translation: Vec3::ZERO,
            scale: 1.0,
        }
    }
}

impl RigidPose {
    /// Canonical → camera.
    #[inline]
    pub fn apply(&self, x: Vec3) -> Vec3 {
        self.rotation * (x * self.scale) + self.translation
    }

    /// Camera → canonical.
    #[inline]
    pub fn inverse_apply(&self, p: Vec3) -> Vec3 {
        (self.rotation.inverse() * (p - self.translation)) / self.scale
    }

    /// Rotation as a matrix.
    pub fn matrix(&self) -> Mat3 {
        Mat3::from_quat(self.rotation)
    }

    /// The pose a fraction `t` of the way from `self` to `other` (slerp, lerp).
    pub fn interpolate(&self, other: &RigidPose, t: f32) -> RigidPose {
        if t >= 1.0 {
            return *other;
        }
        RigidPose {
            rotation: self.rotation.slerp(other.rotation, t).normalize(),
            translation: self.translation.lerp(other.translation, t),
            scale: self.scale + (other.scale - self.scale) * t,
        }
    }

    /// `self` moved on by the step from `prev` to `self` (constant velocity).
    pub fn extrapolate(&self, prev: &RigidPose) -> RigidPose {
        let dr = (self.rotation * prev.rotation.inverse()).normalize();
        RigidPose {
            rotation: (dr * self.rotation).normalize(),
            translation: self.translation + (self.translation - prev.translation),
            scale: self.scale,
        }
    }
}

/// Accumulates weighted pairs (canonical source `x`, camera target `y`) for Procrustes.
#[derive(Clone, Debug)]
pub struct ProcrustesAcc {
    w: f64,
    sx: DVec3,
    sy: DVec3,
    sxy: DMat3,
    sxx: f64,
}

impl Default for ProcrustesAcc {
    fn default() -> Self {
        // Not derived: glam's matrices default to the identity.
        Self {
            w: 0.0,
            sx: DVec3::ZERO,
            sy: DVec3::ZERO,
            sxy: DMat3::ZERO,
            sxx: 0.0,
        }
    }
}

impl ProcrustesAcc {
    /// Adds one pair with weight `w`.
    #[inline]
    pub fn add(&mut self, x: Vec3, y: Vec3, w: f32) {
        let (x, y, w) = (x.as_dvec3(), y.as_dvec3(), w as f64);
        self.w += w;
        self.sx += x * w;
        self.sy += y * w;
        // sxy[col a][row b] = Σ w x_a y_b: store as columns of x components.
        self.sxy += DMat3::from_cols(y * (w * x.x), y * (w * x.y), y * (w * x.z));
        self.sxx += w * x.length_squared();
    }

    /// Merges another accumulator.
    pub fn merge(&mut self, o: &ProcrustesAcc) {
        self.w += o.w;
        self.sx += o.sx;
        self.sy += o.sy;
        self.sxy += o.sxy;
        self.sxx += o.sxx;
    }

    /// Total weight.
    pub fn weight(&self) -> f64 {
        self.w
    }

    /// The similarity (rotation, translation and, with `with_scale`, scale) minimising
    /// Σ w ‖s·R·x + t − y‖²; `None` without enough weight or a degenerate configuration.
    pub fn solve(&self, with_scale: bool, fixed_scale: f32) -> Option<RigidPose> {
        if self.w <= 1e-12 {
            return None;
        }
        let mx = self.sx / self.w;
        let my = self.sy / self.w;
        // Centred cross-covariance S_ab = Σ w (x_a − mx_a)(y_b − my_b).
        let c = self.sxy
            - DMat3::from_cols(
                my * (self.w * mx.x),
                my * (self.w * mx.y),
                my * (self.w * mx.z),
            );
        // c.col(a)[b] = S_ab. Horn's quaternion method: the best rotation is the eigenvector of
        // the largest eigenvalue of N (always a proper rotation, even for degenerate pairs).
        let s = |a: usize, b: usize| c.col(a)[b];
        let (sxx, syy, szz) = (s(0, 0), s(1, 1), s(2, 2));
        let (sxy, sxz, syx, syz, szx, szy) = (s(0, 1), s(0, 2), s(1, 0), s(1, 2), s(2, 0), s(2, 1));
        let n = [
            [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
            [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
            [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
            [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
        ];
        let q = largest_eigenvector4(n)?;
        let rot = DQuat::from_xyzw(q[1], q[2], q[3], q[0]).normalize();
        if !rot.is_finite() {
            return None;
        }
        let var_x = self.sxx / self.w - mx.length_squared();
        let scale = if with_scale && var_x > 1e-12 {
            // Umeyama: s = Σ w (y − my)·R(x − mx) / Σ w ‖x − mx‖².
            let rm = DMat3::from_quat(rot);
            let tr = (0..3)
                .map(|a| (0..3).map(|b| rm.col(a)[b] * s(a, b)).sum::<f64>())
                .sum::<f64>();
            (tr / (var_x * self.w)).clamp(0.5, 2.0)
        } else {
            fixed_scale as f64
        };
        let t = my - rot * (mx * scale);
        Some(RigidPose {
            rotation: rot.as_quat().normalize(),
            translation: t.as_vec3(),
            scale: scale as f32,
        })
    }
}

/// Eigenvector of the largest eigenvalue of a symmetric 4×4 matrix (cyclic Jacobi).
#[allow(clippy::needless_range_loop)]
fn largest_eigenvector4(mut a: [[f64; 4]; 4]) -> Option<[f64; 4]> {
    let mut v = [[0.0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..30 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-24 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let apk = a[p][k];
                    let aqk = a[q][k];
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let vkp = row[p];
                    let vkq = row[q];
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    let best = (0..4).max_by(|&i, &j| a[i][i].total_cmp(&a[j][j]))?;
    let e = [v[0][best], v[1][best], v[2][best], v[3][best]];
    e.iter().all(|x| x.is_finite()).then_some(e)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn procrustes_recovers_a_similarity() {
        let truth = RigidPose {
            rotation: Quat::from_axis_angle(Vec3::new(0.3, 1.0, -0.2).normalize(), 1.1),
            translation: Vec3::new(0.2, -0.5, 2.0),
            scale: 1.2,
        };
        let mut acc = ProcrustesAcc::default();
        for i in 0..50 {
            let x = Vec3::new(
                (i as f32 * 0.37).sin(),
                (i as f32 * 0.71).cos(),
                i as f32 * 0.02,
            );
            acc.add(x, truth.apply(x), 1.0 + (i % 3) as f32);
        }
        let p = acc.solve(true, 1.0).unwrap();
        assert!(p.rotation.angle_between(truth.rotation) < 1e-4, "{p:?}");
        assert!((p.translation - truth.translation).length() < 1e-4);
        assert!((p.scale - 1.2).abs() < 1e-4);
        let p = acc.solve(false, 1.0).unwrap();
        assert_eq!(p.scale, 1.0);
        assert!(p.rotation.angle_between(truth.rotation) < 1e-3);
    }
}
#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod eig_tests {
    use super::*;
    #[test]
    fn jacobi_finds_the_largest_eigenvector() {
        for seed in 0..20u32 {
            let f = |i: u32| ((seed * 31 + i * 17) as f64 * 0.618).sin();
            let mut a = [[0.0; 4]; 4];
            for i in 0..4 {
                for j in i..4 {
                    a[i][j] = f((i * 4 + j) as u32);
                    a[j][i] = a[i][j];
                }
            }
            let v = largest_eigenvector4(a).unwrap();
            let av: Vec<f64> = (0..4)
                .map(|i| (0..4).map(|j| a[i][j] * v[j]).sum())
                .collect();
            let lam: f64 = (0..4).map(|i| av[i] * v[i]).sum();
            for i in 0..4 {
                assert!(
                    (av[i] - lam * v[i]).abs() < 1e-8,
                    "seed {seed}: not an eigenvector"
                );
            }
            // Largest: Rayleigh quotient of any unit vector is ≤ λ.
            for k in 0..4 {
                assert!(
                    a[k][k] <= lam + 1e-9,
                    "seed {seed}: λ {lam} < a[{k}][{k}] {}",
                    a[k][k]
                );
            }
        }
    }
}
