//! Small geometry shared by every stage: the triangle mesh and its vertex normals, the closest
//! point on a triangle, a dense Cholesky solve and a quantile by selection. Each helper has
//! this one home.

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
