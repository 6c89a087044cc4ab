//! Z-buffer rasterisation of triangle meshes and infinite planes into a pinhole view.
//!
//! Triangles are scan-converted with bounding box + edge functions in 24.8 fixed point, so
//! the edge functions are exact integers: a pixel centre on an edge shared by two triangles
//! is drawn by exactly one of them (a direction rule breaks ties), and a closed mesh leaves
//! no cracks. Pixel (u, v) is sampled at its centre, which is the point (u, v) of the
//! pinhole model (`u = fx·x/z + cx`), so back-projecting (u, v, depth) gives the surface point
//! the pixel shows. Depth and barycentric weights are interpolated perspective-correctly
//! (linearly in 1/z).

use crate::camera::Intrinsics;
use glam::Vec3;

/// Surface id of a pixel that shows nothing.
pub const NO_SURFACE: u32 = u32::MAX;
/// Surface id of the floor plane (see [`Rasteriser::draw_plane`]).
pub const FLOOR_SURFACE: u32 = u32::MAX - 1;
/// Surface id of the back-wall plane.
pub const WALL_SURFACE: u32 = u32::MAX - 2;
/// Surface ids at or above this value are planes or nothing, never a mesh triangle.
pub const FIRST_RESERVED_SURFACE: u32 = u32::MAX - 15;

/// Vertices closer than this to the camera plane make their triangle be skipped: the body
/// never comes this close to a virtual Kinect (its valid range starts at 0.4 m), and skipping
/// avoids near-plane clipping.
pub const NEAR_M: f32 = 0.05;

/// Sub-pixel bits of the fixed-point screen coordinates.
const SUB_BITS: u32 = 8;
const SUB: i64 = 1 << SUB_BITS;
/// Triangles reaching farther than this outside the image (pixels) are skipped, which keeps
/// the fixed-point products far inside i64.
const GUARD_PX: f32 = 16384.0;

/// One view's depth buffer: per pixel the nearest surface's depth, id and barycentrics.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ZBuffer {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Camera-frame z (metres) of the visible surface, `f32::INFINITY` where none.
    pub depth: Vec<f32>,
    /// Triangle index of the visible surface, or one of the reserved ids
    /// ([`NO_SURFACE`], [`FLOOR_SURFACE`], [`WALL_SURFACE`]).
    pub surface: Vec<u32>,
    /// Perspective-correct barycentric weights `(b1, b2)` of the triangle's second and third
    /// vertex (the first has `1 − b1 − b2`); meaningful only where `surface` is a triangle.
    pub bary: Vec<[f32; 2]>,
}

impl ZBuffer {
    /// An empty buffer of the given size.
    pub fn new(width: u32, height: u32) -> Self {
        let mut z = Self::default();
        z.reset(width, height);
        z
    }

    /// Resizes (reusing the allocations) and clears to "nothing visible".
    pub fn reset(&mut self, width: u32, height: u32) {
        let n = width as usize * height as usize;
        self.width = width;
        self.height = height;
        self.depth.clear();
        self.depth.resize(n, f32::INFINITY);
        self.surface.clear();
        self.surface.resize(n, NO_SURFACE);
        self.bary.clear();
        self.bary.resize(n, [0.0; 2]);
    }

    /// Number of pixels.
    pub fn len(&self) -> usize {
        self.depth.len()
    }

    /// True for a zero-sized buffer.
    pub fn is_empty(&self) -> bool {
        self.depth.is_empty()
    }
}

/// Whether triangles facing away from the camera are drawn.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Culling {
    /// Skip triangles whose outward (counter-clockwise) normal points away from the camera.
    /// Correct and about twice as fast for closed meshes.
    BackFaces,
    /// Draw both sides (open or inconsistently wound meshes).
    None,
}

/// A triangle that cannot be drawn because it names a vertex that does not exist.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("triangle {triangle} names vertex {vertex}, but the mesh has {vertex_count} vertices")]
pub struct BadTriangle {
    /// Index of the offending triangle.
    pub triangle: usize,
    /// The out-of-range vertex index.
    pub vertex: u32,
    /// Number of vertices supplied.
    pub vertex_count: usize,
}

/// Projected vertex: fixed-point screen position and 1/z (0 marks "not drawable").
#[derive(Clone, Copy, Debug, Default)]
struct ScreenVertex {
    x: i32,
    y: i32,
    inv_z: f32,
}

/// Rounds to the nearest integer (half away from zero) without the libm call `f32::round`
/// compiles to on baseline x86-64. `v` is inside the guard band, far from i32's limits.
#[inline]
fn round_i32(v: f32) -> i32 {
    if v >= 0.0 {
        (v + 0.5) as i32
    } else {
        -((0.5 - v) as i32)
    }
}

/// A screen vertex widened for the exact i64 edge arithmetic.
#[derive(Clone, Copy, Debug)]
struct Fixed {
    x: i64,
    y: i64,
    inv_z: f32,
}

/// Scan converter with reusable scratch space (one per thread).
#[derive(Debug, Default)]
pub struct Rasteriser {
    screen: Vec<ScreenVertex>,
    /// Pixel rectangle covered by the triangles of the last `draw_mesh` call.
    bounds: Option<[u32; 4]>,
}

impl Rasteriser {
    /// A rasteriser with empty scratch buffers.
    pub fn new() -> Self {
        Self::default()
    }

    /// The pixel rectangle `[min_x, min_y, max_x, max_y]` (inclusive) that the last
    /// [`Self::draw_mesh`] call could have written to; `None` when it drew nothing.
    pub fn last_bounds(&self) -> Option<[u32; 4]> {
        self.bounds
    }

    /// Draws `triangles` over camera-frame `vertices` into `zbuf` (nearest surface wins;
    /// on an exact depth tie the earlier drawing stays). Triangle `t` is written as surface
    /// id `t`; meshes must have fewer than [`FIRST_RESERVED_SURFACE`] triangles.
    /// Returns the number of triangles that were scan-converted.
    pub fn draw_mesh(
        &mut self,
        intr: &Intrinsics,
        vertices: &[Vec3],
        triangles: &[[u32; 3]],
        culling: Culling,
        zbuf: &mut ZBuffer,
    ) -> Result<usize, BadTriangle> {
        let n = vertices.len();
        for (t, tri) in triangles.iter().enumerate() {
            if let Some(&v) = tri.iter().find(|&&v| v as usize >= n) {
                return Err(BadTriangle {
                    triangle: t,
                    vertex: v,
                    vertex_count: n,
                });
            }
        }
        let limit = (triangles.len()).min(FIRST_RESERVED_SURFACE as usize);
        self.bounds = None;
        self.screen.clear();
        self.screen.extend(vertices.iter().map(|p| {
            if !p.is_finite() || p.z < NEAR_M {
                return ScreenVertex::default();
            }
            let x = intr.fx * p.x / p.z + intr.cx;
            let y = intr.fy * p.y / p.z + intr.cy;
            let w = intr.width as f32;
            let h = intr.height as f32;
            if x < -GUARD_PX || x > w + GUARD_PX || y < -GUARD_PX || y > h + GUARD_PX {
                return ScreenVertex::default();
            }
            ScreenVertex {
                x: round_i32(x * SUB as f32),
                y: round_i32(y * SUB as f32),
                inv_z: 1.0 / p.z,
            }
        }));
        let mut drawn = 0;
        let cull = culling == Culling::BackFaces;
        for (t, tri) in triangles[..limit].iter().enumerate() {
            let [ia, ib, ic] = tri.map(|i| i as usize);
            if self.draw_triangle(intr, t as u32, [ia, ib, ic], cull, zbuf) {
                drawn += 1;
            }
        }
        Ok(drawn)
    }

    /// Scan-converts one triangle; false when it was skipped (near plane, guard band,
    /// degenerate, or off screen).
    fn draw_triangle(
        &mut self,
        intr: &Intrinsics,
        id: u32,
        idx: [usize; 3],
        cull: bool,
        zbuf: &mut ZBuffer,
    ) -> bool {
        let sv = idx.map(|i| self.screen[i]);
        if sv.iter().any(|s| s.inv_z == 0.0) {
            return false;
        }
        let [a, mut b, mut c] = sv.map(|s| Fixed {
            x: s.x as i64,
            y: s.y as i64,
            inv_z: s.inv_z,
        });
        let mut area2 = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        // For vertices in front of the camera the projected area is proportional to
        // det[a, b, c] = n·a (n the CCW normal), with the same sign in this y-down image:
        // a front face (n·a < 0) has negative area.
        if area2 == 0 || (cull && area2 > 0) {
            return false;
        }
        // Normalise to positive orientation so shared edges are walked in opposite
        // directions by their two triangles (the tie rule relies on it).
        let swapped = area2 < 0;
        if swapped {
            std::mem::swap(&mut b, &mut c);
            area2 = -area2;
        }
        let w = intr.width as i64;
        let h = intr.height as i64;
        // Pixel-centre bounding box, clamped to the image.
        let min_x = (a.x.min(b.x).min(c.x) + SUB - 1).div_euclid(SUB).max(0);
        let max_x = a.x.max(b.x).max(c.x).div_euclid(SUB).min(w - 1);
        let min_y = (a.y.min(b.y).min(c.y) + SUB - 1).div_euclid(SUB).max(0);
        let max_y = a.y.max(b.y).max(c.y).div_euclid(SUB).min(h - 1);
        if min_x > max_x || min_y > max_y {
            return false;
        }
        let r = [min_x as u32, min_y as u32, max_x as u32, max_y as u32];
        self.bounds = Some(match self.bounds {
            None => r,
            Some(b) => [
                b[0].min(r[0]),
                b[1].min(r[1]),
                b[2].max(r[2]),
                b[3].max(r[3]),
            ],
        });
        // Edge e_i is opposite vertex i: e0 = (b→c), e1 = (c→a), e2 = (a→b).
        // E(p) = (q−p0) × (p−p0) along the edge; positive inside for a positive triangle.
        let edge = |p0: Fixed, p1: Fixed| {
            let dx = p1.x - p0.x;
            let dy = p1.y - p0.y;
            // Tie rule: a centre exactly on the edge belongs to the triangle that walks it
            // with dy > 0, or dy == 0 and dx > 0 — antisymmetric under reversal, so exactly
            // one of two neighbours takes it.
            let bias = if dy > 0 || (dy == 0 && dx > 0) { 0 } else { -1 };
            (p0, dx, dy, bias)
        };
        let edges = [edge(b, c), edge(c, a), edge(a, b)];
        let px0 = min_x * SUB;
        let py0 = min_y * SUB;
        let mut row_e = [0i64; 3];
        let mut step_x = [0i64; 3];
        let mut step_y = [0i64; 3];
        for k in 0..3 {
            let (p0, dx, dy, bias) = edges[k];
            row_e[k] = dx * (py0 - p0.y) - dy * (px0 - p0.x) + bias;
            step_x[k] = -dy * SUB;
            step_y[k] = dx * SUB;
        }
        let inv_area = 1.0 / area2 as f32;
        let (iza, izb, izc) = (a.inv_z, b.inv_z, c.inv_z);
        let width = intr.width as usize;
        for y in min_y..=max_y {
            let mut e = row_e;
            let row = y as usize * width;
            for x in min_x..=max_x {
                if (e[0] | e[1] | e[2]) >= 0 {
                    // Undo the tie bias before interpolating (it is at most 1/area2).
                    let l0 = (e[0] - edges[0].3) as f32 * inv_area;
                    let l1 = (e[1] - edges[1].3) as f32 * inv_area;
                    let l2 = (e[2] - edges[2].3) as f32 * inv_area;
                    let wa = l0 * iza;
                    let wb = l1 * izb;
                    let wc = l2 * izc;
                    let inv_z = wa + wb + wc;
                    let z = 1.0 / inv_z;
                    let i = row + x as usize;
                    if z < zbuf.depth[i] {
                        zbuf.depth[i] = z;
                        zbuf.surface[i] = id;
                        let (bb, bc) = (wb * z, wc * z);
                        zbuf.bary[i] = if swapped { [bc, bb] } else { [bb, bc] };
                    }
                }
                e[0] += step_x[0];
                e[1] += step_x[1];
                e[2] += step_x[2];
            }
            row_e[0] += step_y[0];
            row_e[1] += step_y[1];
            row_e[2] += step_y[2];
        }
        true
    }

    /// Draws the plane `{p : normal·p = offset}` (camera frame) as surface `id` wherever it
    /// lies in front of the camera and nearer than what is already in `zbuf`.
    pub fn draw_plane(
        &self,
        intr: &Intrinsics,
        normal: Vec3,
        offset: f32,
        id: u32,
        zbuf: &mut ZBuffer,
    ) {
        let width = intr.width as usize;
        if width == 0 {
            return;
        }
        let inv_fx = 1.0 / intr.fx;
        let rows = zbuf
            .depth
            .chunks_exact_mut(width)
            .zip(zbuf.surface.chunks_exact_mut(width))
            .zip(zbuf.bary.chunks_exact_mut(width));
        for (v, ((depth, surface), bary)) in rows.enumerate() {
            let ry = (v as f32 - intr.cy) / intr.fy;
            // Ray through the pixel centre with z = 1: depth along it is offset / (n·ray).
            let base = normal.y * ry + normal.z;
            for (u, ((d, s), b)) in depth.iter_mut().zip(surface).zip(bary).enumerate() {
                let denom = normal.x * ((u as f32 - intr.cx) * inv_fx) + base;
                let z = offset / denom;
                if z > NEAR_M && z < *d {
                    *d = z;
                    *s = id;
                    *b = [0.0; 2];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quad(z: f32, half: f32) -> (Vec<Vec3>, Vec<[u32; 3]>) {
        // A square facing the camera (normal −z), CCW seen from the camera side.
        let v = vec![
            Vec3::new(-half, -half, z),
            Vec3::new(-half, half, z),
            Vec3::new(half, half, z),
            Vec3::new(half, -half, z),
        ];
        (v, vec![[0, 1, 2], [0, 2, 3]])
    }

    #[test]
    fn a_fronto_parallel_square_has_its_depth_and_no_cracks() {
        let intr = Intrinsics::KINECT_V1;
        let (v, t) = quad(2.0, 0.5);
        let mut z = ZBuffer::new(intr.width, intr.height);
        let mut r = Rasteriser::new();
        assert_eq!(
            r.draw_mesh(&intr, &v, &t, Culling::BackFaces, &mut z),
            Ok(2)
        );
        // The square spans ±0.5·525/2 = ±131.25 px around the principal point.
        let mut covered = 0;
        for vv in 0..intr.height {
            for u in 0..intr.width {
                let i = (vv * intr.width + u) as usize;
                let inside =
                    (u as f32 - intr.cx).abs() < 131.0 && (vv as f32 - intr.cy).abs() < 131.0;
                if inside {
                    assert!((z.depth[i] - 2.0).abs() < 1e-5, "pixel {u},{vv}");
                    assert!(z.surface[i] < 2);
                    covered += 1;
                }
            }
        }
        assert!(covered > 260 * 260);
        // The diagonal is shared: no pixel there fell through.
        // Its edges (±131.25 px) miss every pixel centre: exactly 262 × 262 pixels.
        let outside = z.surface.iter().filter(|&&s| s == NO_SURFACE).count();
        assert_eq!(z.len() - outside, 262 * 262);
        assert_eq!(r.last_bounds(), Some([189, 109, 450, 370]));
    }

    #[test]
    fn back_faces_are_culled_and_bad_indices_rejected() {
        let intr = Intrinsics::KINECT_V1;
        let (v, t) = quad(2.0, 0.5);
        let flipped: Vec<[u32; 3]> = t.iter().map(|&[a, b, c]| [a, c, b]).collect();
        let mut z = ZBuffer::new(intr.width, intr.height);
        let mut r = Rasteriser::new();
        assert_eq!(
            r.draw_mesh(&intr, &v, &flipped, Culling::BackFaces, &mut z),
            Ok(0)
        );
        assert!(z.surface.iter().all(|&s| s == NO_SURFACE));
        assert_eq!(
            r.draw_mesh(&intr, &v, &flipped, Culling::None, &mut z),
            Ok(2)
        );
        let err = r
            .draw_mesh(&intr, &v, &[[0, 1, 9]], Culling::None, &mut z)
            .unwrap_err();
        assert_eq!(err.vertex, 9);
    }

    #[test]
    fn perspective_correct_barycentrics_reproduce_the_surface_point() {
        let intr = Intrinsics::KINECT_V1;
        // A strongly slanted triangle: depth 1 m on the left, 3 m on the right.
        let v = vec![
            Vec3::new(-0.4, -0.4, 1.0),
            Vec3::new(1.2, 0.0, 3.0),
            Vec3::new(-0.4, 0.6, 1.0),
        ];
        let t = vec![[0u32, 1, 2]];
        let mut z = ZBuffer::new(intr.width, intr.height);
        Rasteriser::new()
            .draw_mesh(&intr, &v, &t, Culling::None, &mut z)
            .unwrap();
        let mut checked = 0;
        for (i, &s) in z.surface.iter().enumerate() {
            if s != 0 {
                continue;
            }
            let [b1, b2] = z.bary[i];
            let p = v[0] * (1.0 - b1 - b2) + v[1] * b1 + v[2] * b2;
            let (u, vv) = ((i % 640) as f32, (i / 640) as f32);
            let q = intr.backproject(u, vv, z.depth[i]);
            assert!((p - q).length() < 1e-4, "{p} vs {q}");
            checked += 1;
        }
        assert!(checked > 1000);
    }

    #[test]
    fn a_plane_has_the_analytic_depth() {
        let intr = Intrinsics::KINECT_V1;
        let mut z = ZBuffer::new(intr.width, intr.height);
        // Floor 1 m below the camera (y is down): {p : p.y = 1}.
        Rasteriser::new().draw_plane(&intr, Vec3::Y, 1.0, FLOOR_SURFACE, &mut z);
        for v in 0..intr.height {
            for u in (0..intr.width).step_by(37) {
                let i = (v * intr.width + u) as usize;
                let dy = (v as f32 - intr.cy) / intr.fy;
                if dy > 1.0 / 1000.0 {
                    assert_eq!(z.surface[i], FLOOR_SURFACE);
                    assert!((z.depth[i] - 1.0 / dy).abs() < 1e-3 * z.depth[i]);
                } else if dy < 0.0 {
                    assert_eq!(z.surface[i], NO_SURFACE);
                }
            }
        }
    }
}
