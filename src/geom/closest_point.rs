//! Closest point on a triangle, as barycentric coordinates.

use glam::{DVec3, Vec3};

/// Barycentric coordinates `(u, v, w)` of the point of triangle `abc` nearest to `p`, and the
/// squared distance. Works by Voronoi regions of the vertices, edges and face, so degenerate
/// triangles still give a point on one of their edges.
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> ([f64; 3], f64) {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    let at = |bary: [f64; 3]| {
        let q = a * bary[0] + b * bary[1] + c * bary[2];
        (bary, q.distance_squared(p))
    };
    if d1 <= 0.0 && d2 <= 0.0 {
        return at([1.0, 0.0, 0.0]);
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return at([0.0, 1.0, 0.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let t = d1 / (d1 - d3);
        return at([1.0 - t, t, 0.0]);
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return at([0.0, 0.0, 1.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let t = d2 / (d2 - d6);
        return at([1.0 - t, 0.0, t]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let t = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return at([0.0, 1.0 - t, t]);
    }
    let denom = va + vb + vc;
    if denom.abs() < f64::MIN_POSITIVE {
        return at([1.0, 0.0, 0.0]);
    }
    let v = vb / denom;
    let w = vc / denom;
    at([1.0 - v - w, v, w])
}

/// [`closest_point_on_triangle`] in f32 (computed in f64).
pub fn closest_point_on_triangle_f32(p: Vec3, a: Vec3, b: Vec3, c: Vec3) -> ([f32; 3], f32) {
    let (bary, d2) =
        closest_point_on_triangle(p.as_dvec3(), a.as_dvec3(), b.as_dvec3(), c.as_dvec3());
    (bary.map(|x| x as f32), d2 as f32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_of_a_right_triangle() {
        let (a, b, c) = (DVec3::ZERO, DVec3::X, DVec3::Y);
        let (bary, d2) = closest_point_on_triangle(DVec3::new(0.25, 0.25, 1.0), a, b, c);
        assert!((bary[1] - 0.25).abs() < 1e-12 && (bary[2] - 0.25).abs() < 1e-12);
        assert!((d2 - 1.0).abs() < 1e-12);
        let (bary, _) = closest_point_on_triangle(DVec3::new(-1.0, -1.0, 0.0), a, b, c);
        assert_eq!(bary, [1.0, 0.0, 0.0]);
        let (bary, d2) = closest_point_on_triangle(DVec3::new(0.5, -2.0, 0.0), a, b, c);
        assert!((bary[0] - 0.5).abs() < 1e-12 && (bary[1] - 0.5).abs() < 1e-12);
        assert!((d2 - 4.0).abs() < 1e-12);
        let (bary, _) = closest_point_on_triangle(DVec3::new(1.0, 1.0, 0.0), a, b, c);
        assert!((bary[1] - 0.5).abs() < 1e-12 && (bary[2] - 0.5).abs() < 1e-12);
    }
}
