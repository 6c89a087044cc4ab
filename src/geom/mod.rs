//! Small geometry shared by every stage: the triangle mesh and its vertex normals, the closest
//! point on a triangle, and a dense Cholesky solve. Each helper has this one home.

pub mod cholesky;
pub mod closest_point;
pub mod mesh;

pub use cholesky::{cholesky_factor, cholesky_solve, cholesky_substitute};
pub use closest_point::{closest_point_on_triangle, closest_point_on_triangle_f32};
pub use mesh::{vertex_normals_into, TriMesh};
