//! Geodesic distance between two points on the rest template (docs/design.md §9's headline error):
//! Dijkstra on the template's edge graph, started from the three corners of the first point's
//! triangle (each at its straight distance from the point) and stopped as soon as no shorter
//! path to the second point's triangle can still appear (early exit).
//!
//! Accuracy: edge-graph paths overestimate true surface geodesics by a few per cent on a
//! regular triangulation (zig-zag along edges). Points whose triangles share a vertex are
//! measured straight (Euclidean), which on a 1–3 cm triangulation is the surface distance to
//! well under a millimetre; the result is never below the Euclidean distance.

use super::surface::SurfacePoint;
use crate::deform::geodesic::{EdgeGraph, Entry};
use crate::geom::TriMesh;
use glam::Vec3;
use std::collections::BinaryHeap;

/// The template's edge graph (CSR) for geodesic queries.
#[derive(Clone, Debug)]
pub struct Geodesics {
    vertices: Vec<Vec3>,
    triangles: Vec<[u32; 3]>,
    graph: EdgeGraph,
}

/// Reusable buffers of one Dijkstra run (one per thread).
#[derive(Clone, Debug, Default)]
pub struct DijkstraScratch {
    dist: Vec<f32>,
    touched: Vec<u32>,
    heap: BinaryHeap<Entry>,
}

impl Geodesics {
    /// Builds the edge graph of `mesh` (triangle indices must be valid).
    pub fn new(mesh: &TriMesh) -> Self {
        Self {
            vertices: mesh.vertices.clone(),
            triangles: mesh.triangles.clone(),
            graph: EdgeGraph::new(mesh),
        }
    }

    fn corners(&self, p: &SurfacePoint) -> Option<([u32; 3], Vec3)> {
        let t = *self.triangles.get(p.triangle as usize)?;
        let pos = p.position(&self.triangles, &self.vertices)?;
        Some((t, pos))
    }

    /// Geodesic distance (metres) between two surface points; `None` if a triangle index is out
    /// of range or the points lie on disconnected pieces of the mesh.
    pub fn distance(
        &self,
        a: &SurfacePoint,
        b: &SurfacePoint,
        scratch: &mut DijkstraScratch,
    ) -> Option<f32> {
        let (ta, pa) = self.corners(a)?;
        let (tb, pb) = self.corners(b)?;
        let straight = (pa - pb).length();
        if ta.iter().any(|v| tb.contains(v)) {
            return Some(straight);
        }
        let n = self.vertices.len();
        let s = scratch;
        if s.dist.len() != n {
            s.dist = vec![f32::INFINITY; n];
            s.touched.clear();
        }
        for &v in &s.touched {
            s.dist[v as usize] = f32::INFINITY;
        }
        s.touched.clear();
        s.heap.clear();
        for &v in &ta {
            let d = (self.vertices[v as usize] - pa).length();
            if d < s.dist[v as usize] {
                if s.dist[v as usize].is_infinite() {
                    s.touched.push(v);
                }
                s.dist[v as usize] = d;
                s.heap.push(Entry(d, v));
            }
        }
        let extra = tb.map(|v| (self.vertices[v as usize] - pb).length());
        let mut best = f32::INFINITY;
        while let Some(Entry(d, v)) = s.heap.pop() {
            if d >= best {
                break;
            }
            if d > s.dist[v as usize] {
                continue;
            }
            if let Some(k) = tb.iter().position(|&c| c == v) {
                best = best.min(d + extra[k]);
            }
            for &(w, len) in self.graph.neighbours_of(v) {
                let nd = d + len;
                if nd < s.dist[w as usize] && nd < best {
                    if s.dist[w as usize].is_infinite() {
                        s.touched.push(w);
                    }
                    s.dist[w as usize] = nd;
                    s.heap.push(Entry(nd, w));
                }
            }
        }
        best.is_finite().then(|| best.max(straight))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A flat strip of unit squares along x, two triangles each.
    fn strip(n: u32) -> TriMesh {
        let mut vertices = Vec::new();
        for i in 0..=n {
            vertices.push(Vec3::new(i as f32, 0.0, 0.0));
            vertices.push(Vec3::new(i as f32, 1.0, 0.0));
        }
        let mut triangles = Vec::new();
        for i in 0..n {
            let (a, b, c, d) = (2 * i, 2 * i + 2, 2 * i + 3, 2 * i + 1);
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
        }
        TriMesh {
            vertices,
            triangles,
        }
    }

    #[test]
    fn distances_along_a_strip() {
        let m = strip(10);
        let g = Geodesics::new(&m);
        let mut s = DijkstraScratch::default();
        let at_vertex = |t: u32, k: usize| {
            let mut bary = [0.0; 3];
            bary[k] = 1.0;
            SurfacePoint { triangle: t, bary }
        };
        // Vertex 0 (x=0,y=0) to vertex 20 (x=10,y=0): along the bottom edge.
        let d = g
            .distance(&at_vertex(0, 0), &at_vertex(18, 1), &mut s)
            .unwrap();
        assert!((d - 10.0).abs() < 1e-5, "{d}");
        // Same triangle / neighbouring triangles: straight.
        let c = SurfacePoint {
            triangle: 0,
            bary: [1.0 / 3.0; 3],
        };
        let d = g.distance(&c, &c, &mut s).unwrap();
        assert!(d.abs() < 1e-6);
        // Reusing the scratch gives the same answer, and never below Euclidean.
        let far = SurfacePoint {
            triangle: 19,
            bary: [1.0 / 3.0; 3],
        };
        let d1 = g.distance(&c, &far, &mut s).unwrap();
        let d2 = g.distance(&c, &far, &mut s).unwrap();
        assert_eq!(d1, d2);
        let e = (c.position(&m.triangles, &m.vertices).unwrap()
            - far.position(&m.triangles, &m.vertices).unwrap())
        .length();
        assert!(d1 >= e && d1 < e * 1.1, "{d1} vs {e}");
    }
}
