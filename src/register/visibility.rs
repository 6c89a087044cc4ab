//! Which deformed template vertices the camera sees (docs/design.md §5): inside the image, facing the
//! camera, and not occluded in a small z-buffer of the deformed template rasterised with the
//! camera intrinsics at `1/downscale` resolution.

use crate::camera::Intrinsics;
use glam::Vec3;

/// A reusable low-resolution z-buffer.
#[derive(Clone, Debug, Default)]
pub struct ZBuffer {
    width: usize,
    height: usize,
    depth: Vec<f32>,
    /// The second half's depth buffer while the two halves of the triangles rasterise in
    /// parallel.
    depth_half: Vec<f32>,
    /// Projected (x, y) per vertex at buffer resolution, and its depth; `x = NaN` when behind
    /// the camera.
    proj: Vec<[f32; 3]>,
}

impl ZBuffer {
    /// Marks in `visible` (resized to the vertex count) the vertices that are inside the
    /// image, front-facing (`normal · v < 0`) and within `tolerance` of the nearest surface at
    /// their pixel: the template's own triangles, and `occluders`, points of other people in
    /// front (each covers its buffer pixel). Returns the number of visible vertices.
    pub fn visible_vertices(
        &mut self,
        (vertices, normals, triangles): (&[Vec3], &[Vec3], &[[u32; 3]]),
        occluders: &[Vec3],
        camera: &Intrinsics,
        downscale: u32,
        tolerance: f32,
        visible: &mut Vec<bool>,
    ) -> usize {
        let ds = downscale.max(1) as f32;
        let w = (camera.width as f32 / ds).ceil().max(1.0) as usize;
        let h = (camera.height as f32 / ds).ceil().max(1.0) as usize;
        self.width = w;
        self.height = h;
        self.depth.clear();
        self.depth.resize(w * h, f32::INFINITY);
        let (fx, fy, cx, cy) = (
            camera.fx / ds,
            camera.fy / ds,
            camera.cx / ds,
            camera.cy / ds,
        );
        // Pixel centres of the full image map to (u + 0.5)/ds − 0.5 in the small one; the
        // half-pixel shift does not matter at this resolution.
        self.proj.clear();
        self.proj.extend(vertices.iter().map(|v| {
            if v.z > 1e-3 {
                [fx * v.x / v.z + cx, fy * v.y / v.z + cy, v.z]
            } else {
                [f32::NAN, f32::NAN, v.z]
            }
        }));
        // Two halves of the triangles into two buffers at once, then the nearer of each
        // pixel: the buffer keeps the minimum depth, which does not depend on the order.
        self.depth_half.clear();
        self.depth_half.resize(w * h, f32::INFINITY);
        let (first, second) = triangles.split_at(triangles.len() / 2);
        let proj = &self.proj;
        let (depth, half) = (&mut self.depth, &mut self.depth_half);
        rayon::join(
            || raster_all(depth, w, h, proj, first),
            || raster_all(half, w, h, proj, second),
        );
        for (d, &o) in self.depth.iter_mut().zip(&self.depth_half) {
            if o < *d {
                *d = o;
            }
        }
        for p in occluders {
            if p.z <= 1e-3 {
                continue;
            }
            let (x, y) = ((fx * p.x / p.z + cx).round(), (fy * p.y / p.z + cy).round());
            if x >= 0.0 && y >= 0.0 && x < w as f32 && y < h as f32 {
                let d = &mut self.depth[y as usize * w + x as usize];
                *d = d.min(p.z);
            }
        }
        visible.clear();
        visible.resize(vertices.len(), false);
        let mut count = 0;
        for (i, (p, (v, n))) in self
            .proj
            .iter()
            .zip(vertices.iter().zip(normals))
            .enumerate()
        {
            if p[0].is_nan() || n.dot(*v) >= 0.0 {
                continue;
            }
            let (x, y) = (p[0].round(), p[1].round());
            if x < 0.0 || y < 0.0 || x >= w as f32 || y >= h as f32 {
                continue;
            }
            let zmin = self.depth[y as usize * w + x as usize];
            if p[2] <= zmin + tolerance {
                visible[i] = true;
                count += 1;
            }
        }
        count
    }
}

/// Rasterises `triangles` of the projected vertices `proj` into `depth` (triangles with a
/// vertex behind the camera are left out).
fn raster_all(depth: &mut [f32], w: usize, h: usize, proj: &[[f32; 3]], triangles: &[[u32; 3]]) {
    for t in triangles {
        let [a, b, c] = t.map(|i| proj[i as usize]);
        if a[0].is_nan() || b[0].is_nan() || c[0].is_nan() {
            continue;
        }
        raster_triangle(depth, w, h, a, b, c);
    }
}

/// Rasterises one projected triangle into the depth buffer (edge functions over its bounding
/// box, depth interpolated linearly in the image, nearest kept).
#[inline]
fn raster_triangle(depth: &mut [f32], w: usize, h: usize, a: [f32; 3], b: [f32; 3], c: [f32; 3]) {
    let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
    let (lo_x, hi_x) = (a[0].min(b[0]).min(c[0]), a[0].max(b[0]).max(c[0]));
    let (lo_y, hi_y) = (a[1].min(b[1]).min(c[1]), a[1].max(b[1]).max(c[1]));
    let x0 = floor(lo_x).max(0.0);
    let y0 = floor(lo_y).max(0.0);
    let x1 = ceil(hi_x).min(w as f32 - 1.0);
    let y1 = ceil(hi_y).min(h as f32 - 1.0);
    if x0 > x1 || y0 > y1 {
        return;
    }
    if area.abs() < 1e-9 {
        // Degenerate (edge-on): splat the vertices so thin slivers still occlude.
        splat(depth, w, h, [a, b, c]);
        return;
    }
    // Only pixel centres the coverage test below can accept: with every barycentric ≥ −δ a
    // covered point lies at most 3δ·(extent) outside the triangle's range in each axis (δ =
    // 1e-3; 0.01 px more for rounding). Sub-pixel triangles, the common case at this
    // resolution, then test one pixel or none instead of the four of their floor/ceil box.
    let mx = 3e-3 * (hi_x - lo_x) + 0.01;
    let my = 3e-3 * (hi_y - lo_y) + 0.01;
    let x0 = x0.max(ceil(lo_x - mx));
    let y0 = y0.max(ceil(lo_y - my));
    let x1 = x1.min(floor(hi_x + mx));
    let y1 = y1.min(floor(hi_y + my));
    if x0 > x1 || y0 > y1 {
        return;
    }
    let inv = 1.0 / area;
    for y in y0 as usize..=y1 as usize {
        for x in x0 as usize..=x1 as usize {
            cover(depth, w, [a, b, c], inv, x, y);
        }
    }
}

/// Splats the vertices of a degenerate triangle into their pixels.
#[inline]
fn splat(depth: &mut [f32], w: usize, h: usize, tri: [[f32; 3]; 3]) {
    for p in tri {
        let (x, y) = (p[0].round(), p[1].round());
        if x >= 0.0 && y >= 0.0 && x < w as f32 && y < h as f32 {
            let d = &mut depth[y as usize * w + x as usize];
            *d = d.min(p[2]);
        }
    }
}

/// Depth-tests pixel centre (x, y) against triangle `[a, b, c]` (`inv` = 1 / its signed
/// doubled area): inside, the interpolated depth is kept if nearer.
#[inline]
fn cover(depth: &mut [f32], w: usize, [a, b, c]: [[f32; 3]; 3], inv: f32, x: usize, y: usize) {
    let (px, py) = (x as f32, y as f32);
    let w0 = ((b[0] - px) * (c[1] - py) - (b[1] - py) * (c[0] - px)) * inv;
    let w1 = ((c[0] - px) * (a[1] - py) - (c[1] - py) * (a[0] - px)) * inv;
    let w2 = 1.0 - w0 - w1;
    // Slightly conservative coverage so neighbouring triangles leave no cracks.
    if w0 < -1e-3 || w1 < -1e-3 || w2 < -1e-3 {
        return;
    }
    let z = w0 * a[2] + w1 * b[2] + w2 * c[2];
    let d = &mut depth[y * w + x];
    if z < *d {
        *d = z;
    }
}

/// `x.floor()` without the libm call the baseline x86-64 target makes of it (exact for the
/// |x| < 2³¹ of projected coordinates; the rasteriser calls them eight times a triangle).
#[inline]
fn floor(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t > x {
        t - 1.0
    } else {
        t
    }
}

/// `x.ceil()`, as [`floor`].
#[inline]
fn ceil(x: f32) -> f32 {
    let t = x as i32 as f32;
    if t < x {
        t + 1.0
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The rasteriser before the tight pixel range: every pixel of the floor/ceil box tested.
    fn raster_reference(
        depth: &mut [f32],
        w: usize,
        h: usize,
        a: [f32; 3],
        b: [f32; 3],
        c: [f32; 3],
    ) {
        let area = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        let x0 = a[0].min(b[0]).min(c[0]).floor().max(0.0);
        let y0 = a[1].min(b[1]).min(c[1]).floor().max(0.0);
        let x1 = a[0].max(b[0]).max(c[0]).ceil().min(w as f32 - 1.0);
        let y1 = a[1].max(b[1]).max(c[1]).ceil().min(h as f32 - 1.0);
        if x0 > x1 || y0 > y1 {
            return;
        }
        if area.abs() < 1e-9 {
            splat(depth, w, h, [a, b, c]);
            return;
        }
        for y in y0 as usize..=y1 as usize {
            for x in x0 as usize..=x1 as usize {
                cover(depth, w, [a, b, c], 1.0 / area, x, y);
            }
        }
    }

    #[test]
    fn the_tight_pixel_range_rasterises_exactly_what_the_full_box_does() {
        // Triangles from sub-pixel to 40 px, anywhere on and off a 160×120 buffer, with
        // vertices on pixel centres, half-way between them and at random offsets.
        let (w, h) = (160, 120);
        let mut seed = 0x9e37_79b9_u32;
        let mut rnd = || {
            seed ^= seed << 13;
            seed ^= seed >> 17;
            seed ^= seed << 5;
            seed as f32 / u32::MAX as f32
        };
        let mut fast = vec![f32::INFINITY; w * h];
        let mut slow = fast.clone();
        for i in 0..20_000 {
            let size = [0.3, 1.0, 2.5, 8.0, 40.0][i % 5];
            let snap = |v: f32| match i % 3 {
                0 => v.round(),
                1 => v.round() + 0.5,
                _ => v,
            };
            let (cx, cy) = (rnd() * 180.0 - 10.0, rnd() * 140.0 - 10.0);
            let mut p = || {
                [
                    snap(cx + size * rnd()),
                    snap(cy + size * rnd()),
                    1.0 + rnd(),
                ]
            };
            let (a, b, c) = (p(), p(), p());
            raster_triangle(&mut fast, w, h, a, b, c);
            raster_reference(&mut slow, w, h, a, b, c);
        }
        let covered = slow.iter().filter(|d| d.is_finite()).count();
        assert!(
            covered > 10_000,
            "the test should cover most of the buffer ({covered})"
        );
        let differ: Vec<usize> = (0..w * h).filter(|&i| fast[i] != slow[i]).collect();
        assert!(
            differ.is_empty(),
            "{} pixels differ, first at {:?}",
            differ.len(),
            differ.first().map(|&i| (i % w, i / w, fast[i], slow[i]))
        );
    }

    #[test]
    fn points_of_someone_in_front_hide_the_vertices_behind_them() {
        // A quad facing the camera 2 m away, and a point 0.5 m in front of one corner.
        let verts = [
            Vec3::new(-0.3, -0.3, 2.0),
            Vec3::new(0.3, -0.3, 2.0),
            Vec3::new(0.3, 0.3, 2.0),
            Vec3::new(-0.3, 0.3, 2.0),
        ];
        let normals = [Vec3::NEG_Z; 4];
        let tris = [[0, 1, 2], [0, 2, 3]];
        let cam = Intrinsics::KINECT_V1;
        let mut zb = ZBuffer::default();
        let mut visible = Vec::new();
        let n = zb.visible_vertices((&verts, &normals, &tris), &[], &cam, 4, 0.03, &mut visible);
        assert_eq!(n, 4);
        let in_front = [verts[0] * 0.75];
        let n = zb.visible_vertices(
            (&verts, &normals, &tris),
            &in_front,
            &cam,
            4,
            0.03,
            &mut visible,
        );
        assert_eq!((n, visible.clone()), (3, vec![false, true, true, true]));
        // A point behind the quad hides nothing.
        let behind = [verts[0] * 1.25];
        let n = zb.visible_vertices(
            (&verts, &normals, &tris),
            &behind,
            &cam,
            4,
            0.03,
            &mut visible,
        );
        assert_eq!(n, 4);
    }

    #[test]
    fn floor_and_ceil_agree_with_the_standard_library() {
        for i in -4000..4000 {
            for x in [i as f32 * 0.37, i as f32, i as f32 + 0.5, i as f32 - 1e-4] {
                assert_eq!(floor(x), x.floor(), "floor({x})");
                assert_eq!(ceil(x), x.ceil(), "ceil({x})");
            }
        }
    }
}
