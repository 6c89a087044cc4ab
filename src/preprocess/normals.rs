//! Per-point normals, oriented toward the camera (the origin of the camera frame).
//!
//! Organised input: the normal at a grid cell is the area-weighted sum of the cross
//! products of consecutive neighbours on a ring of radius r cells (8 neighbours at offsets
//! of r), skipping neighbours that are inactive or across a depth discontinuity. A ring 2 px
//! wide rather than adjacent pixels averages out Kinect's depth quantisation.
//!
//! Unorganised input: the smallest principal axis of the k nearest neighbours (kiddo k-d
//! tree), i.e. the normal of their least-squares plane.

use super::eigen::{smallest_eigenvector, Moments};
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;
use std::num::NonZeroUsize;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Ring offsets (du, dv) in angular order.
const RING: [(i32, i32); 8] = [
    (1, 0),
    (1, 1),
    (0, 1),
    (-1, 1),
    (-1, 0),
    (-1, -1),
    (0, -1),
    (1, -1),
];

/// The processing grid the normals are read from (see
/// [`fill_grid`](super::backproject::fill_grid)): per-cell points, inactive cells at z = 0.
pub struct GridView<'a> {
    /// Per-cell points, row-major.
    pub points: &'a [Vec3],
    /// Grid columns.
    pub cols: usize,
    /// Grid rows.
    pub rows: usize,
    /// Depth discontinuity per cell of offset: `jump_m + jump_per_m2·z²` (as in clustering).
    pub jump_m: f32,
    /// See `jump_m`.
    pub jump_per_m2: f32,
}

impl GridView<'_> {
    /// Normal at grid cell `cell` from the ring of radius `radius` cells (falling back to
    /// radius 1 when that ring is too broken); `None` when no two consecutive neighbours
    /// are usable.
    pub fn normal_at(&self, cell: usize, radius: u32) -> Option<Vec3> {
        let n = self.ring_normal(cell, radius.max(1) as i32);
        match n {
            None if radius > 1 => self.ring_normal(cell, 1),
            n => n,
        }
    }

    fn ring_normal(&self, cell: usize, r: i32) -> Option<Vec3> {
        let c = *self.points.get(cell)?;
        if c.z <= 0.0 || self.cols == 0 {
            return None;
        }
        let (u, v) = ((cell % self.cols) as i32, (cell / self.cols) as i32);
        let thr = (self.jump_m + self.jump_per_m2 * c.z * c.z) * r as f32;
        let mut ring = [None; 8];
        for (slot, (du, dv)) in ring.iter_mut().zip(RING) {
            let (x, y) = (u + du * r, v + dv * r);
            if x < 0 || y < 0 || x >= self.cols as i32 || y >= self.rows as i32 {
                continue;
            }
            let p = self.points[y as usize * self.cols + x as usize];
            if p.z > 0.0 && (p.z - c.z).abs() < thr {
                *slot = Some(p - c);
            }
        }
        let mut sum = Vec3::ZERO;
        let mut pairs = 0;
        for k in 0..8 {
            if let (Some(a), Some(b)) = (ring[k], ring[(k + 1) % 8]) {
                sum += a.cross(b);
                pairs += 1;
            }
        }
        if pairs == 0 {
            return None;
        }
        let n = sum.normalize_or_zero();
        (n != Vec3::ZERO).then(|| toward_camera(n, c))
    }
}

/// Flips `n` if needed so that it faces the camera at the origin from point `p`.
#[inline]
pub fn toward_camera(n: Vec3, p: Vec3) -> Vec3 {
    if n.dot(p) > 0.0 {
        -n
    } else {
        n
    }
}

/// Fallback normal for a point without a usable neighbourhood: straight at the camera.
#[inline]
pub fn facing_camera(p: Vec3) -> Vec3 {
    (-p).normalize_or(Vec3::NEG_Z)
}

/// Reusable state for k-nearest-neighbour normals.
#[derive(Default)]
pub struct KnnNormals {
    coords: Vec<[f32; 3]>,
}

impl KnnNormals {
    /// Normals of `queries` from the `k` nearest of `cloud`, into `out` (cleared first).
    /// Returns how many fell back to [`facing_camera`] (degenerate neighbourhoods).
    pub fn compute(
        &mut self,
        cloud: &[Vec3],
        queries: &[Vec3],
        k: usize,
        out: &mut Vec<Vec3>,
    ) -> usize {
        out.clear();
        self.coords.clear();
        self.coords.extend(cloud.iter().map(|p| p.to_array()));
        let Some(k) = NonZeroUsize::new(k.min(cloud.len())) else {
            out.extend(queries.iter().map(|&p| facing_camera(p)));
            return queries.len();
        };
        let Ok(tree) = ImmutableKdTree::<f32, 3>::new_from_slice(&self.coords) else {
            out.extend(queries.iter().map(|&p| facing_camera(p)));
            return queries.len();
        };
        let fallback = AtomicUsize::new(0);
        queries
            .par_iter()
            .map(|q| {
                let mut m = Moments::default();
                let qa = q.to_array();
                let query = tree.query(&qa);
                for nb in query.nearest_n::<SquaredEuclidean<f32>>(k).execute() {
                    m.add(cloud[nb.item as usize]);
                }
                m.mean_cov()
                    .and_then(|(_, cov)| smallest_eigenvector(cov))
                    .map(|(n, _)| toward_camera(n.as_vec3(), *q))
                    .unwrap_or_else(|| {
                        fallback.fetch_add(1, Ordering::Relaxed);
                        facing_camera(*q)
                    })
            })
            .collect_into_vec(out);
        fallback.into_inner()
    }
}

#[cfg(test)]
mod tests {
    use super::super::backproject::{fill_grid, ray_tables, DepthSource, GridSpec, PixelSource};
    use super::*;
    use crate::camera::Intrinsics;

    /// Depth image (mm) of the plane n·p + d = 0 seen by a Kinect v1.
    fn plane_depth(n: Vec3, d: f32) -> Vec<u16> {
        let intr = Intrinsics::KINECT_V1;
        let mut depth = vec![0u16; intr.pixel_count()];
        for v in 0..intr.height {
            for u in 0..intr.width {
                let ray = intr.backproject(u as f32, v as f32, 1.0);
                let z = -d / n.dot(ray);
                if z > 0.0 && z < 10.0 {
                    depth[(v * intr.width + u) as usize] = (z * 1000.0).round() as u16;
                }
            }
        }
        depth
    }

    #[test]
    fn plane_depth_image_normals_are_correct_and_face_camera() {
        let intr = Intrinsics::KINECT_V1;
        let (mut rx, mut ry) = (Vec::new(), Vec::new());
        ray_tables(&intr, &mut rx, &mut ry);
        // A plane 2 m ahead, turned 30° about y and 15° about x; normal toward the camera.
        let n =
            (glam::Quat::from_rotation_y(0.52) * glam::Quat::from_rotation_x(0.26)) * Vec3::NEG_Z;
        let d = -n.dot(Vec3::new(0.0, 0.0, 2.0));
        assert!(d > 0.0);
        let depth = plane_depth(n, d);
        let src = DepthSource {
            depth: &depth,
            metres_per_unit: 1e-3,
            ray_x: &rx,
            ray_y: &ry,
        };
        let grid = GridSpec {
            width: 640,
            height: 480,
            stride: 1,
        };
        let (mut pts, mut z) = (Vec::new(), Vec::new());
        fill_grid(
            &src,
            &grid,
            (0.4, 4.5),
            None,
            None,
            &mut pts,
            &mut z,
            &mut Vec::new(),
        );
        let view = GridView {
            points: &pts,
            cols: 640,
            rows: 480,
            jump_m: 0.02,
            jump_per_m2: 0.015,
        };
        let mut worst = 0f32;
        for v in (5..475).step_by(37) {
            for u in (5..635).step_by(41) {
                let i = v * 640 + u;
                let got = view.normal_at(i, 2).expect("normal");
                let p = src.point(i, u, v).unwrap();
                assert!(got.dot(p) < 0.0, "faces away from the camera at ({u},{v})");
                worst = worst.max(got.dot(n).clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
        // 1 mm quantisation over a 2-pixel (≈ 8 mm) baseline at 2 m.
        assert!(worst < 8.0, "worst normal error {worst}°");
        // Image corner: half the ring is outside the image, the rest still gives a normal.
        assert!(view.normal_at(0, 2).is_some());
    }

    #[test]
    fn knn_normals_of_noisy_plane() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::SmallRng::seed_from_u64(5);
        let n = Vec3::new(0.2, -0.3, -1.0).normalize();
        let (t1, t2) = n.any_orthonormal_pair();
        let centre = Vec3::new(0.1, 0.2, 2.0);
        let cloud: Vec<Vec3> = (0..5000)
            .map(|_| {
                centre
                    + t1 * rng.random_range(-0.5..0.5)
                    + t2 * rng.random_range(-0.5..0.5)
                    + n * rng.random_range(-0.002..0.002)
            })
            .collect();
        let queries: Vec<Vec3> = cloud.iter().step_by(50).copied().collect();
        let mut out = Vec::new();
        let fallback = KnnNormals::default().compute(&cloud, &queries, 16, &mut out);
        assert_eq!(fallback, 0);
        assert_eq!(out.len(), queries.len());
        for (m, q) in out.iter().zip(&queries) {
            assert!(m.dot(*q) < 0.0);
            assert!(m.dot(n) > 0.98, "normal {m} vs {n}");
        }
    }
}
