//! Procedural test meshes with known geometry (sphere, box, rectangle), all closed or
//! single-sided with counter-clockwise outward triangles, for checking the renderer against
//! analytic depth.

use crate::geom::TriMesh;
use glam::Vec3;

/// A UV sphere of `radius` around `centre` with `rings` latitude bands and `segments`
/// longitude slices (at least 2 and 3).
pub fn uv_sphere(centre: Vec3, radius: f32, rings: u32, segments: u32) -> TriMesh {
    let rings = rings.max(2);
    let segments = segments.max(3);
    let mut vertices = vec![centre + Vec3::Y * radius];
    for r in 1..rings {
        let phi = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..segments {
            let theta = std::f32::consts::TAU * s as f32 / segments as f32;
            let d = Vec3::new(phi.sin() * theta.cos(), phi.cos(), phi.sin() * theta.sin());
            vertices.push(centre + d * radius);
        }
    }
    vertices.push(centre - Vec3::Y * radius);
    let bottom = vertices.len() as u32 - 1;
    let ring = |r: u32, s: u32| 1 + (r - 1) * segments + s % segments;
    let mut triangles = Vec::new();
    for s in 0..segments {
        triangles.push([0, ring(1, s + 1), ring(1, s)]);
        triangles.push([bottom, ring(rings - 1, s), ring(rings - 1, s + 1)]);
    }
    for r in 1..rings - 1 {
        for s in 0..segments {
            let (a, b, c, d) = (
                ring(r, s),
                ring(r, s + 1),
                ring(r + 1, s),
                ring(r + 1, s + 1),
            );
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    TriMesh {
        vertices,
        triangles,
    }
}

/// An axis-aligned box between `min` and `max`, 12 triangles.
pub fn axis_box(min: Vec3, max: Vec3) -> TriMesh {
    let v = |x: bool, y: bool, z: bool| {
        Vec3::new(
            if x { max.x } else { min.x },
            if y { max.y } else { min.y },
            if z { max.z } else { min.z },
        )
    };
    let vertices: Vec<Vec3> = (0..8)
        .map(|i| v(i & 1 != 0, i & 2 != 0, i & 4 != 0))
        .collect();
    // Faces as quads (CCW seen from outside), split into two triangles each.
    let quads: [[u32; 4]; 6] = [
        [0, 4, 6, 2], // −x
        [1, 3, 7, 5], // +x
        [0, 1, 5, 4], // −y
        [2, 6, 7, 3], // +y
        [0, 2, 3, 1], // −z
        [4, 5, 7, 6], // +z
    ];
    let triangles = quads
        .iter()
        .flat_map(|&[a, b, c, d]| [[a, b, c], [a, c, d]])
        .collect();
    TriMesh {
        vertices,
        triangles,
    }
}

/// A rectangle in the plane through `centre` spanned by unit vectors `u` and `v`, of size
/// `width × height`, subdivided `n × n`, with its front (CCW) side facing `u × v`.
pub fn rectangle(centre: Vec3, u: Vec3, v: Vec3, width: f32, height: f32, n: u32) -> TriMesh {
    let n = n.max(1);
    let mut vertices = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            let a = (i as f32 / n as f32 - 0.5) * width;
            let b = (j as f32 / n as f32 - 0.5) * height;
            vertices.push(centre + u * a + v * b);
        }
    }
    let idx = |i: u32, j: u32| j * (n + 1) + i;
    let mut triangles = Vec::new();
    for j in 0..n {
        for i in 0..n {
            triangles.push([idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)]);
            triangles.push([idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]);
        }
    }
    TriMesh {
        vertices,
        triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed volume by the divergence theorem: positive iff triangles wind outward.
    fn volume(m: &TriMesh) -> f32 {
        m.triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| m.vertices[i as usize]);
                a.dot(b.cross(c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn primitives_wind_outward_and_have_their_volume() {
        let s = uv_sphere(Vec3::ZERO, 1.0, 48, 96);
        let v = volume(&s);
        assert!(v > 4.0 && v < 4.19, "{v}");
        let b = axis_box(Vec3::new(-1.0, -0.5, 2.0), Vec3::new(1.0, 0.5, 3.0));
        assert!((volume(&b) - 2.0).abs() < 1e-4);
        let r = rectangle(Vec3::ZERO, Vec3::X, Vec3::Y, 2.0, 1.0, 4);
        for n in r.vertex_normals() {
            assert!((n - Vec3::Z).length() < 1e-5);
        }
    }
}
