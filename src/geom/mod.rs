//! Small geometry shared by every stage: the triangle mesh and its vertex normals, the closest
//! point on a triangle, a dense Cholesky solve, a quantile by selection and a cloud's extent
//! along an axis. Each helper has this one home.

pub mod cholesky;
pub mod closest_point;
pub mod mesh;

pub use cholesky::{cholesky_factor, cholesky_solve, cholesky_substitute};
pub use closest_point::{closest_point_on_triangle, closest_point_on_triangle_f32};
pub use mesh::{vertex_normals_into, TriMesh};

/// Value at quantile `q` of `xs` (reordered, by selection rather than a sort); 0 when empty.
pub fn quantile(xs: &mut [f32], q: f32) -> f32 {
    if xs.is_empty() {
        return 0.0;
    }
    let k = ((xs.len() - 1) as f32 * q).round() as usize;
    *xs.select_nth_unstable_by(k, f32::total_cmp).1
}

/// The lowest and highest of `points` along `axis` (`(∞, −∞)` when empty).
pub fn extent_along(points: &[glam::Vec3], axis: glam::Vec3) -> (f32, f32) {
    points
        .iter()
        .map(|p| p.dot(axis))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), h| {
            (lo.min(h), hi.max(h))
        })
}
