//! An indexed triangle mesh.

use glam::Vec3;

/// An indexed triangle mesh (metres).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions.
    pub vertices: Vec<Vec3>,
    /// Counter-clockwise triangles (outward normals), indices into `vertices`.
    pub triangles: Vec<[u32; 3]>,
}

/// Area-weighted unit vertex normals of `vertices` into `out` (resized; zero for isolated
/// vertices).
pub fn vertex_normals_into(vertices: &[Vec3], triangles: &[[u32; 3]], out: &mut Vec<Vec3>) {
    out.clear();
    out.resize(vertices.len(), Vec3::ZERO);
    for t in triangles {
        let [a, b, c] = t.map(|i| vertices[i as usize]);
        let f = (b - a).cross(c - a);
        for &i in t {
            out[i as usize] += f;
        }
    }
    for n in out.iter_mut() {
        *n = n.normalize_or_zero();
    }
}

impl TriMesh {
    /// Area-weighted vertex normals (unit length; zero for isolated vertices).
    pub fn vertex_normals(&self) -> Vec<Vec3> {
        let mut n = Vec::new();
        vertex_normals_into(&self.vertices, &self.triangles, &mut n);
        n
    }

    /// Axis-aligned bounding box `(min, max)`; `None` for an empty mesh.
    pub fn bbox(&self) -> Option<(Vec3, Vec3)> {
        let first = *self.vertices.first()?;
        Some(
            self.vertices
                .iter()
                .fold((first, first), |(lo, hi), &p| (lo.min(p), hi.max(p))),
        )
    }

    /// Length of the bounding-box diagonal, 0 for an empty mesh.
    pub fn diameter(&self) -> f32 {
        self.bbox().map_or(0.0, |(lo, hi)| (hi - lo).length())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normals_of_a_ccw_triangle_point_up() {
        let m = TriMesh {
            vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            triangles: vec![[0, 1, 2]],
        };
        for n in m.vertex_normals() {
            assert!((n - Vec3::Z).length() < 1e-6);
        }
        assert!((m.diameter() - 2f32.sqrt()).abs() < 1e-6);
    }
}
