//! Dense correspondence (docs/design.md §6) and correspondence colours.

use crate::body::Template;
use crate::geom::closest_point_on_triangle_f32 as closest_point_on_triangle;
use glam::Vec3;
use serde::Serialize;

/// Where a scan point lands on the deformed template.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SurfaceHit {
    /// Template triangle holding the nearest surface point.
    pub triangle: u32,
    /// Barycentric coordinates of that point in the triangle.
    pub bary: [f32; 3],
    /// The nearest template vertex (the search started from it).
    pub vertex: u32,
    /// Distance from the scan point to the surface point, metres.
    pub distance: f32,
}

/// Vertex → incident triangles, CSR.
#[derive(Clone, Debug, Default)]
pub struct VertexTriangles {
    offsets: Vec<u32>,
    triangles: Vec<u32>,
}

impl VertexTriangles {
    /// Builds the adjacency of `n` vertices.
    pub fn new(n: usize, triangles: &[[u32; 3]]) -> Self {
        let mut counts = vec![0u32; n + 1];
        for t in triangles {
            for &i in t {
                counts[i as usize + 1] += 1;
            }
        }
        for i in 0..n {
            counts[i + 1] += counts[i];
        }
        let mut next = counts.clone();
        let mut tris = vec![0u32; counts[n] as usize];
        for (ti, t) in triangles.iter().enumerate() {
            for &i in t {
                tris[next[i as usize] as usize] = ti as u32;
                next[i as usize] += 1;
            }
        }
        Self {
            offsets: counts,
            triangles: tris,
        }
    }

    /// Triangles around vertex `v`.
    pub fn of(&self, v: u32) -> &[u32] {
        let v = v as usize;
        match (self.offsets.get(v), self.offsets.get(v + 1)) {
            (Some(&a), Some(&b)) => &self.triangles[a as usize..b as usize],
            _ => &[],
        }
    }
}

/// The nearest point on the triangles around `vertex` (the nearest vertex of `p`).
pub fn refine_hit(
    p: Vec3,
    vertex: u32,
    vertices: &[Vec3],
    triangles: &[[u32; 3]],
    adjacency: &VertexTriangles,
) -> SurfaceHit {
    let mut best = SurfaceHit {
        triangle: u32::MAX,
        bary: [1.0, 0.0, 0.0],
        vertex,
        distance: p.distance(vertices[vertex as usize]),
    };
    let mut best_d2 = f32::INFINITY;
    for &t in adjacency.of(vertex) {
        let [a, b, c] = triangles[t as usize];
        let (bary, d2) = closest_point_on_triangle(
            p,
            vertices[a as usize],
            vertices[b as usize],
            vertices[c as usize],
        );
        if d2 < best_d2 {
            best_d2 = d2;
            best.triangle = t;
            best.bary = bary;
        }
    }
    if best_d2.is_finite() {
        best.distance = best_d2.sqrt();
    }
    best
}

/// Correspondence colour of every template vertex: its rest position normalised to the
/// template's bounding box, xyz → RGB (a fixed function of the rest position, so the same
/// body point has the same colour in every frame and every recording).
pub fn correspondence_colors(template: &Template) -> Vec<[u8; 3]> {
    rest_colors(&template.mesh.vertices)
}

/// [`correspondence_colors`] of plain rest positions.
pub fn rest_colors(rest: &[Vec3]) -> Vec<[u8; 3]> {
    let Some(first) = rest.first() else {
        return Vec::new();
    };
    let (lo, hi) = rest
        .iter()
        .fold((*first, *first), |(lo, hi), &p| (lo.min(p), hi.max(p)));
    let ext = (hi - lo).max(Vec3::splat(1e-6));
    rest.iter()
        .map(|&p| {
            let c = ((p - lo) / ext).clamp(Vec3::ZERO, Vec3::ONE);
            // Keep away from black so the darkest corner still shows on a dark background.
            let c = Vec3::splat(0.15) + c * 0.85;
            [
                (c.x * 255.0) as u8,
                (c.y * 255.0) as u8,
                (c.z * 255.0) as u8,
            ]
        })
        .collect()
}

/// Colour of each scan point from its surface hit (barycentric blend of the vertex colours);
/// hits without a triangle take their vertex's colour.
pub fn scan_colors(
    hits: &[SurfaceHit],
    triangles: &[[u32; 3]],
    vertex_colors: &[[u8; 3]],
    out: &mut Vec<[u8; 3]>,
) {
    out.clear();
    out.extend(hits.iter().map(|h| {
        match triangles.get(h.triangle as usize) {
            Some(t) => {
                let mut c = [0.0f32; 3];
                for (k, &vi) in t.iter().enumerate() {
                    let vc = vertex_colors[vi as usize];
                    for a in 0..3 {
                        c[a] += vc[a] as f32 * h.bary[k];
                    }
                }
                c.map(|v| v.round().clamp(0.0, 255.0) as u8)
            }
            None => vertex_colors
                .get(h.vertex as usize)
                .copied()
                .unwrap_or([128, 128, 128]),
        }
    }));
}

/// Position of a hit on a vertex array with the template's indexing (rest, or deformed).
pub fn hit_position(hit: &SurfaceHit, triangles: &[[u32; 3]], vertices: &[Vec3]) -> Vec3 {
    match triangles.get(hit.triangle as usize) {
        Some(t) => t
            .iter()
            .zip(hit.bary)
            .map(|(&i, b)| vertices[i as usize] * b)
            .sum(),
        None => vertices[hit.vertex as usize],
    }
}
