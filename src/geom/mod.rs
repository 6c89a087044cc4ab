//! Small geometry types shared by every stage.

pub mod mesh;

pub use mesh::TriMesh;
