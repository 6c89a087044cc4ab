//! Nearest points on a triangle mesh: a k-d tree over the vertices, the triangles around the
//! nearest few vertices, and the exact closest point on each of those triangles.
//!
//! On a mesh of roughly uniform triangles the closest point of the surface lies on a triangle
//! incident to one of the few nearest vertices; [`SurfaceLocator::CANDIDATE_VERTICES`] of them
//! are examined, which is exact for the body meshes here (edge lengths 1–3 cm) at the
//! distances that matter (a scan point within a few centimetres of the surface).

use crate::geom::TriMesh;
use glam::Vec3;
use kiddo::{ImmutableKdTree, SquaredEuclidean};
use std::num::NonZeroUsize;

/// A point on a mesh: triangle and barycentric weights of its three corners.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// Triangle index.
    pub triangle: u32,
    /// Barycentric weights of the triangle's corners (sum 1).
    pub bary: [f32; 3],
}

impl SurfacePoint {
    /// Position of the point on `vertices` with the triangles of `mesh`; `None` out of range.
    pub fn position(&self, triangles: &[[u32; 3]], vertices: &[Vec3]) -> Option<Vec3> {
        let t = triangles.get(self.triangle as usize)?;
        let mut acc = Vec3::ZERO;
        for (k, &i) in t.iter().enumerate() {
            acc += *vertices.get(i as usize)? * self.bary[k];
        }
        Some(acc)
    }

    /// The corner with the largest weight.
    pub fn dominant_corner(&self, triangles: &[[u32; 3]]) -> Option<u32> {
        let t = triangles.get(self.triangle as usize)?;
        let k = (0..3)
            .max_by(|&a, &b| self.bary[a].total_cmp(&self.bary[b]))
            .unwrap_or(0);
        Some(t[k])
    }
}

/// Closest-point queries on one mesh (its vertex positions fixed at construction).
pub struct SurfaceLocator {
    vertices: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    /// Triangles around each vertex, CSR.
    vt_offsets: Vec<u32>,
    vt_list: Vec<u32>,
    tree: ImmutableKdTree<f32, 3>,
}

/// Why a locator could not be built.
#[derive(Debug, thiserror::Error)]
pub enum LocatorError {
    /// The mesh has no vertices or no triangles.
    #[error("empty mesh ({vertices} vertices, {triangles} triangles)")]
    Empty {
        /// Vertex count.
        vertices: usize,
        /// Triangle count.
        triangles: usize,
    },
    /// A triangle names a vertex that does not exist.
    #[error("triangle {triangle} names vertex {vertex} of {count}")]
    BadIndex {
        /// The triangle.
        triangle: usize,
        /// The index.
        vertex: u32,
        /// Vertex count.
        count: usize,
    },
    /// The k-d tree refused the points (non-finite coordinates).
    #[error("k-d tree: {0}")]
    Tree(String),
}

impl SurfaceLocator {
    /// Nearest vertices whose incident triangles are examined per query.
    pub const CANDIDATE_VERTICES: usize = 8;

    /// Builds the locator for `mesh` (positions copied).
    pub fn new(mesh: &TriMesh) -> Result<Self, LocatorError> {
        Self::with_vertices(&mesh.triangles, &mesh.vertices)
    }

    /// Builds the locator for `triangles` over `vertices`.
    pub fn with_vertices(triangles: &[[u32; 3]], vertices: &[Vec3]) -> Result<Self, LocatorError> {
        let n = vertices.len();
        if n == 0 || triangles.is_empty() {
            return Err(LocatorError::Empty {
                vertices: n,
                triangles: triangles.len(),
            });
        }
        let mut counts = vec![0u32; n + 1];
        for (ti, t) in triangles.iter().enumerate() {
            for &v in t {
                if v as usize >= n {
                    return Err(LocatorError::BadIndex {
                        triangle: ti,
                        vertex: v,
                        count: n,
                    });
                }
                counts[v as usize + 1] += 1;
            }
        }
        for i in 0..n {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut vt_list = vec![0u32; triangles.len() * 3];
        for (ti, t) in triangles.iter().enumerate() {
            for &v in t {
                vt_list[fill[v as usize] as usize] = ti as u32;
                fill[v as usize] += 1;
            }
        }
        let pts: Vec<[f32; 3]> = vertices.iter().map(|v| v.to_array()).collect();
        let tree = ImmutableKdTree::<f32, 3>::new_from_slice(&pts)
            .map_err(|e| LocatorError::Tree(e.to_string()))?;
        Ok(Self {
            vertices: vertices.to_vec(),
            triangles: triangles.to_vec(),
            vt_offsets: counts,
            vt_list,
            tree,
        })
    }

    /// The mesh's vertex positions.
    pub fn vertices(&self) -> &[Vec3] {
        &self.vertices
    }

    /// The mesh's triangles.
    pub fn triangles(&self) -> &[[u32; 3]] {
        &self.triangles
    }

    /// The nearest surface point to `p` and its distance (metres); `None` for a non-finite `p`.
    pub fn nearest(&self, p: Vec3) -> Option<(SurfacePoint, f32)> {
        if !p.is_finite() {
            return None;
        }
        let k = NonZeroUsize::new(Self::CANDIDATE_VERTICES.min(self.vertices.len()))?;
        let near = self
            .tree
            .query(&p.to_array())
            .nearest_n::<SquaredEuclidean<f32>>(k)
            .execute();
        let pd = p.as_dvec3();
        let mut best: Option<(SurfacePoint, f64)> = None;
        let mut seen: [u32; 64] = [u32::MAX; 64];
        let mut n_seen = 0usize;
        for nb in near {
            let v = nb.item as usize;
            let (a, b) = (self.vt_offsets[v] as usize, self.vt_offsets[v + 1] as usize);
            for &ti in &self.vt_list[a..b] {
                if seen[..n_seen].contains(&ti) {
                    continue;
                }
                if n_seen < seen.len() {
                    seen[n_seen] = ti;
                    n_seen += 1;
                }
                let t = self.triangles[ti as usize];
                let [ta, tb, tc] = t.map(|i| self.vertices[i as usize].as_dvec3());
                let (bary, d2) = closest_point_on_triangle(pd, ta, tb, tc);
                if best.is_none_or(|(_, bd)| d2 < bd) {
                    best = Some((
                        SurfacePoint {
                            triangle: ti,
                            bary: bary.map(|x| x as f32),
                        },
                        d2,
                    ));
                }
            }
        }
        best.map(|(s, d2)| (s, d2.sqrt() as f32))
    }
}

/// Closest point on a triangle (barycentric coordinates and squared distance): the body
/// module's, shared.
pub use crate::geom::closest_point_on_triangle;

#[cfg(test)]
mod tests {
    use super::*;

    fn square() -> TriMesh {
        TriMesh {
            vertices: vec![Vec3::ZERO, Vec3::X, Vec3::new(1.0, 1.0, 0.0), Vec3::Y],
            triangles: vec![[0, 1, 2], [0, 2, 3]],
        }
    }

    #[test]
    fn nearest_point_on_a_square() {
        let loc = SurfaceLocator::new(&square()).unwrap();
        let (s, d) = loc.nearest(Vec3::new(0.25, 0.75, 0.5)).unwrap();
        assert!((d - 0.5).abs() < 1e-6);
        assert_eq!(s.triangle, 1);
        let p = s.position(loc.triangles(), loc.vertices()).unwrap();
        assert!((p - Vec3::new(0.25, 0.75, 0.0)).length() < 1e-6);
        let (_, d) = loc.nearest(Vec3::new(2.0, 0.5, 0.0)).unwrap();
        assert!((d - 1.0).abs() < 1e-6);
        assert!(loc.nearest(Vec3::NAN).is_none());
        let bad = TriMesh {
            triangles: vec![[0, 1, 9]],
            ..square()
        };
        assert!(SurfaceLocator::new(&bad).is_err());
    }
}
