//! An oriented plane `normal·p + d = 0`.

use super::eigen::{smallest_eigenvector, Moments};
use glam::Vec3;

/// A plane `normal·p + d = 0` with a unit `normal`. The floor plane of a [`Scan`](super::Scan)
/// is oriented so that its normal points up, away from the floor toward the camera's side:
/// points above the floor (and the camera at the origin) have positive
/// [`signed_distance`](Plane::signed_distance), so `d` is the camera's height above it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// Unit normal, camera frame.
    pub normal: Vec3,
    /// Offset, metres: the signed distance of the camera origin.
    pub d: f32,
}

impl Plane {
    /// The plane through three points, `None` if they are (nearly) collinear.
    pub fn through(a: Vec3, b: Vec3, c: Vec3) -> Option<Plane> {
        let n = (b - a).cross(c - a);
        let len = n.length();
        // Also rejects NaN input.
        if len.is_nan() || len <= 1e-9 {
            return None;
        }
        let normal = n / len;
        Some(Plane {
            normal,
            d: -normal.dot(a),
        })
    }

    /// Least-squares plane (smallest principal axis of the scatter) of accumulated points;
    /// `None` with fewer than 3 points or when they are collinear.
    pub fn fit(moments: &Moments) -> Option<Plane> {
        if moments.count() < 3 {
            return None;
        }
        let (mean, cov) = moments.mean_cov()?;
        let (n, _) = smallest_eigenvector(cov)?;
        let normal = n.as_vec3();
        Some(Plane {
            normal,
            d: -(n.dot(mean)) as f32,
        })
    }

    /// Signed distance of `p`, metres (positive on the side the normal points to).
    #[inline]
    pub fn signed_distance(&self, p: Vec3) -> f32 {
        self.normal.dot(p) + self.d
    }

    /// The same plane with its normal flipped, if needed, so that `p` lies on the positive side.
    pub fn facing(self, p: Vec3) -> Plane {
        if self.signed_distance(p) < 0.0 {
            Plane {
                normal: -self.normal,
                d: -self.d,
            }
        } else {
            self
        }
    }

    /// Orthogonal projection of `p` onto the plane.
    pub fn project(&self, p: Vec3) -> Vec3 {
        p - self.normal * self.signed_distance(p)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fit_recovers_tilted_plane() {
        let truth = Plane {
            normal: Vec3::new(0.1, -0.9, -0.4).normalize(),
            d: 1.3,
        };
        let (t1, t2) = truth.normal.any_orthonormal_pair();
        let mut m = Moments::default();
        for i in 0..50 {
            for j in 0..50 {
                let p = truth.project(Vec3::new(0.0, 0.0, 2.0))
                    + t1 * (i as f32 * 0.02)
                    + t2 * (j as f32 * 0.03);
                m.add(p);
            }
        }
        let fit = Plane::fit(&m).unwrap().facing(Vec3::ZERO);
        assert!(fit.normal.dot(truth.normal) > 0.99999, "{fit:?}");
        assert!((fit.d - truth.d).abs() < 1e-4, "{fit:?}");
    }

    #[test]
    fn facing_puts_camera_on_positive_side() {
        let p = Plane::through(
            Vec3::new(0.0, 1.0, 1.0),
            Vec3::new(1.0, 1.0, 1.0),
            Vec3::new(0.0, 1.0, 2.0),
        )
        .unwrap()
        .facing(Vec3::ZERO);
        assert!(p.d > 0.0);
        assert!((p.normal - Vec3::NEG_Y).length() < 1e-6, "{p:?}");
        assert!(Plane::through(Vec3::ZERO, Vec3::X, Vec3::X * 2.0).is_none());
    }
}
