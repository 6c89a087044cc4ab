//! The virtual Kinect: renders a posed mesh (plus an optional floor and back wall) into a
//! noisy 16-bit depth image, a shaded RGB image and per-pixel ground truth.
//!
//! Per frame: rasterise the clean scene ([`raster`](super::raster)), shade it, then apply
//! the sensor model ([`SensorModel`]) in raster order with one seeded RNG stream:
//! 1. lateral noise σL(θ) (DESIGN §2): pixels at a depth discontinuity take the sample of a
//!    pixel displaced by N(0, σL²) — away from edges a sub-pixel shift changes nothing a
//!    16-bit depth image can show;
//! 2. dropouts: out of range, projector shadow (structured light), grazing angles (random
//!    from `grazing_start_rad`, always past `grazing_max_rad`), depth edges
//!    (probability `edge_dropout`), random hole blobs;
//! 3. axial noise σz(z, θ) (DESIGN §2), then disparity steps (structured light), then
//!    quantisation to [`DEPTH_SCALE_PER_METRE`](super::sensor::DEPTH_SCALE_PER_METRE) units.
//!
//! The ground truth of a valid pixel is the mesh triangle and barycentric point of the sample
//! it finally shows (after lateral noise), so back-projecting its depth lands within the axial
//! noise of that surface point.

use super::raster::{
    Culling, Rasteriser, ZBuffer, FIRST_RESERVED_SURFACE, FLOOR_SURFACE, NO_SURFACE, WALL_SURFACE,
};
use super::sensor::{DepthPrinciple, SensorPreset};
use super::SynthError;
use crate::frame::{DepthImage, RgbImage};
use glam::{Affine3A, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};

/// The static scene around the body, in the world (template) frame: Y up, the body facing +Z.
#[derive(Clone, Debug, PartialEq)]
pub struct Room {
    /// Draw the floor, the plane y = 0.
    pub floor: bool,
    /// World z of a back wall (the plane z = value, facing +Z), typically behind the body.
    pub back_wall_z: Option<f32>,
}

impl Default for Room {
    /// Floor on, back wall 1.5 m behind the body.
    fn default() -> Self {
        Self {
            floor: true,
            back_wall_z: Some(-1.5),
        }
    }
}

/// Surface colour of a mesh.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Albedo<'a> {
    /// One colour for every triangle.
    Uniform([u8; 3]),
    /// One colour per triangle (same length as the triangle list).
    PerTriangle(&'a [[u8; 3]]),
}

/// A mesh to render, in the world frame.
#[derive(Clone, Copy, Debug)]
pub struct SceneMesh<'a> {
    /// Vertex positions, world frame, metres.
    pub vertices: &'a [Vec3],
    /// Counter-clockwise (outward) triangles; their indices are the ground-truth ids.
    pub triangles: &'a [[u32; 3]],
    /// Colours for the RGB image.
    pub albedo: Albedo<'a>,
}

/// Per-pixel ground truth of one frame: for every valid depth pixel that shows the mesh,
/// the triangle and barycentric point it shows. Pixels not listed are invalid (depth 0) or
/// show the floor, the wall or nothing (`u32::MAX` in the dense form, see [`Self::dense`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PixelCorrespondence {
    /// Image width.
    pub width: u32,
    /// Image height.
    pub height: u32,
    /// Pixel index `v·width + u`, ascending.
    pub pixels: Vec<u32>,
    /// Triangle of the full mesh shown by each listed pixel.
    pub triangles: Vec<u32>,
    /// Barycentric weights `(b1, b2)` of the triangle's second and third vertex
    /// (`b0 = 1 − b1 − b2`).
    pub bary: Vec<[f32; 2]>,
}

impl PixelCorrespondence {
    /// Number of listed pixels.
    pub fn len(&self) -> usize {
        self.pixels.len()
    }

    /// True when no pixel shows the mesh.
    pub fn is_empty(&self) -> bool {
        self.pixels.is_empty()
    }

    /// Dense per-pixel triangle image: the triangle each pixel shows, `u32::MAX` for
    /// background, floor, wall and invalid pixels.
    pub fn dense(&self) -> Vec<u32> {
        let mut d = vec![u32::MAX; self.width as usize * self.height as usize];
        for (&p, &t) in self.pixels.iter().zip(&self.triangles) {
            if let Some(slot) = d.get_mut(p as usize) {
                *slot = t;
            }
        }
        d
    }

    /// The surface point (in the frame of `vertices`) of listed pixel `k`; `None` if the
    /// triangle or a vertex is out of range.
    pub fn surface_point(
        &self,
        k: usize,
        vertices: &[Vec3],
        triangles: &[[u32; 3]],
    ) -> Option<Vec3> {
        let t = triangles.get(*self.triangles.get(k)? as usize)?;
        let [b1, b2] = *self.bary.get(k)?;
        let [a, b, c] = [
            *vertices.get(t[0] as usize)?,
            *vertices.get(t[1] as usize)?,
            *vertices.get(t[2] as usize)?,
        ];
        Some(a * (1.0 - b1 - b2) + b * b1 + c * b2)
    }
}

/// Everything one rendered frame produces.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthFrame {
    /// Noisy depth in the preset's units (0 = invalid).
    pub depth: DepthImage,
    /// Lambert-shaded colour image, registered to the depth image.
    pub rgb: RgbImage,
    /// Which mesh point each valid depth pixel shows.
    pub correspondence: PixelCorrespondence,
}

impl SynthFrame {
    /// An empty frame of the given size (buffers are resized by [`VirtualKinect::render`]).
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            depth: DepthImage {
                width,
                height,
                data: Vec::new(),
            },
            rgb: RgbImage {
                width,
                height,
                data: Vec::new(),
            },
            correspondence: PixelCorrespondence {
                width,
                height,
                ..Default::default()
            },
        }
    }
}

/// Look-at camera pose: the world→camera transform (RDF camera frame) of a camera at `eye`
/// looking at `target`, with world +Y as "up". `None` when the view direction is (nearly)
/// vertical or `eye == target`.
pub fn look_at(eye: Vec3, target: Vec3) -> Option<Affine3A> {
    let forward = (target - eye).try_normalize()?;
    let right = forward.cross(Vec3::Y).try_normalize()?;
    // RDF is right-handed: right × down = forward.
    let down = forward.cross(right);
    let rot = glam::Mat3::from_cols(right, down, forward).transpose();
    Some(Affine3A::from_mat3_translation(rot, -(rot * eye)))
}

/// The virtual depth camera with its reusable buffers (one per thread).
#[derive(Debug)]
pub struct VirtualKinect {
    preset: SensorPreset,
    /// Floor and back wall.
    pub room: Room,
    /// Colour of the floor's two checker tiles and of the wall.
    pub floor_colors: [[u8; 3]; 2],
    /// Wall colour.
    pub wall_color: [u8; 3],
    raster: Rasteriser,
    zbuf: ZBuffer,
    cam_vertices: Vec<Vec3>,
    normals: Vec<Vec3>,
    cos_theta: Vec<f32>,
    edge: Vec<u8>,
    shadow: Vec<u8>,
    source: Vec<u32>,
}

/// Directional light in the camera frame (towards the light: above and right of the
/// camera), and the ambient share, for the Lambert shading of the RGB image.
const LIGHT_CAM: Vec3 = Vec3::new(0.35, -0.55, -0.76);
const AMBIENT: f32 = 0.35;
/// Checker tile size of the floor, metres.
const FLOOR_TILE_M: f32 = 0.5;
/// Colour of pixels that show nothing.
const BACKGROUND_RGB: [u8; 3] = [20, 20, 24];

impl VirtualKinect {
    /// A virtual sensor for `preset` in the default [`Room`].
    pub fn new(preset: SensorPreset) -> Self {
        Self {
            preset,
            room: Room::default(),
            floor_colors: [[150, 145, 135], [120, 115, 108]],
            wall_color: [190, 185, 175],
            raster: Rasteriser::new(),
            zbuf: ZBuffer::default(),
            cam_vertices: Vec::new(),
            normals: Vec::new(),
            cos_theta: Vec::new(),
            edge: Vec::new(),
            shadow: Vec::new(),
            source: Vec::new(),
        }
    }

    /// The sensor preset (intrinsics, depth units, noise model).
    pub fn preset(&self) -> &SensorPreset {
        &self.preset
    }

    /// Mutable access to the preset, e.g. to scale the noise.
    pub fn preset_mut(&mut self) -> &mut SensorPreset {
        &mut self.preset
    }

    /// The clean z-buffer of the last [`Self::render`] (before any sensor effect).
    pub fn zbuffer(&self) -> &ZBuffer {
        &self.zbuf
    }

    /// Renders `mesh` seen from `world_to_camera` into `out`, with the sensor's noise drawn
    /// from a `StdRng` seeded with `seed` (same inputs and seed ⇒ identical output).
    pub fn render(
        &mut self,
        mesh: &SceneMesh<'_>,
        world_to_camera: &Affine3A,
        seed: u64,
        out: &mut SynthFrame,
    ) -> Result<(), SynthError> {
        if let Albedo::PerTriangle(c) = mesh.albedo {
            if c.len() != mesh.triangles.len() {
                return Err(SynthError::AlbedoLength {
                    colors: c.len(),
                    triangles: mesh.triangles.len(),
                });
            }
        }
        let intr = self.preset.camera.intrinsics;
        let (w, h) = (intr.width, intr.height);
        let n = intr.pixel_count();
        self.zbuf.reset(w, h);

        // Clean scene: body first (it is what matters on ties), then the room.
        self.cam_vertices.clear();
        self.cam_vertices.extend(
            mesh.vertices
                .iter()
                .map(|&p| world_to_camera.transform_point3(p)),
        );
        self.raster.draw_mesh(
            &intr,
            &self.cam_vertices,
            mesh.triangles,
            Culling::BackFaces,
            &mut self.zbuf,
        )?;
        let planes = self.room_planes(world_to_camera);
        for &(normal, offset, id) in planes.iter().flatten() {
            self.raster
                .draw_plane(&intr, normal, offset, id, &mut self.zbuf);
        }
        vertex_normals_into(&self.cam_vertices, mesh.triangles, &mut self.normals);

        self.shade(mesh, world_to_camera, &planes, out);
        let mut rng = StdRng::seed_from_u64(seed);
        self.find_edges();
        self.find_projector_shadow();
        self.apply_sensor(&mut rng, out);
        self.punch_holes(&mut rng, out);
        self.collect_correspondence(out);
        debug_assert_eq!(out.depth.data.len(), n);
        Ok(())
    }

    /// Floor and wall planes in the camera frame as (normal, offset, id): `normal·p = offset`.
    fn room_planes(&self, world_to_camera: &Affine3A) -> [Option<(Vec3, f32, u32)>; 2] {
        let plane = |n_world: Vec3, point_world: Vec3, id| {
            let n = world_to_camera.transform_vector3(n_world).normalize();
            let p = world_to_camera.transform_point3(point_world);
            (n, n.dot(p), id)
        };
        [
            self.room
                .floor
                .then(|| plane(Vec3::Y, Vec3::ZERO, FLOOR_SURFACE)),
            self.room
                .back_wall_z
                .map(|z| plane(Vec3::Z, Vec3::new(0.0, 0.0, z), WALL_SURFACE)),
        ]
    }

    /// Per-pixel normal → cos θ (for the noise) and Lambert-shaded RGB.
    fn shade(
        &mut self,
        mesh: &SceneMesh<'_>,
        world_to_camera: &Affine3A,
        planes: &[Option<(Vec3, f32, u32)>; 2],
        out: &mut SynthFrame,
    ) {
        let intr = self.preset.camera.intrinsics;
        let n = intr.pixel_count();
        let width = intr.width as usize;
        let light = LIGHT_CAM.normalize();
        let camera_to_world = world_to_camera.inverse();
        let plane_normal = |id| {
            planes
                .iter()
                .flatten()
                .find(|p| p.2 == id)
                .map_or(Vec3::NEG_Z, |p| p.0)
        };
        let floor_n = plane_normal(FLOOR_SURFACE);
        let wall_n = plane_normal(WALL_SURFACE);
        self.cos_theta.clear();
        self.cos_theta.resize(n, 0.0);
        out.rgb.width = intr.width;
        out.rgb.height = intr.height;
        out.rgb.data.clear();
        out.rgb.data.resize(n * 3, 0);
        for i in 0..n {
            let s = self.zbuf.surface[i];
            if s == NO_SURFACE {
                out.rgb.data[3 * i..3 * i + 3].copy_from_slice(&BACKGROUND_RGB);
                continue;
            }
            let (u, v) = ((i % width) as f32, (i / width) as f32);
            let ray = Vec3::new((u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, 1.0).normalize();
            let (normal, albedo) = if s < FIRST_RESERVED_SURFACE {
                let t = mesh.triangles[s as usize];
                let [b1, b2] = self.zbuf.bary[i];
                let nn = self.normals[t[0] as usize] * (1.0 - b1 - b2)
                    + self.normals[t[1] as usize] * b1
                    + self.normals[t[2] as usize] * b2;
                let albedo = match mesh.albedo {
                    Albedo::Uniform(c) => c,
                    Albedo::PerTriangle(c) => c[s as usize],
                };
                (nn.normalize_or_zero(), albedo)
            } else if s == FLOOR_SURFACE {
                let pw = camera_to_world.transform_point3(ray * (self.zbuf.depth[i] / ray.z));
                let tile =
                    (pw.x / FLOOR_TILE_M).floor() as i64 + (pw.z / FLOOR_TILE_M).floor() as i64;
                (floor_n, self.floor_colors[tile.rem_euclid(2) as usize])
            } else {
                (wall_n, self.wall_color)
            };
            // Normals face the camera for visible front faces; abs() covers the rest.
            let cos_t = normal.dot(ray).abs();
            self.cos_theta[i] = cos_t;
            let facing = if normal.dot(ray) > 0.0 {
                -normal
            } else {
                normal
            };
            let lambert = AMBIENT + (1.0 - AMBIENT) * facing.dot(light).max(0.0);
            for (o, &a) in out.rgb.data[3 * i..3 * i + 3].iter_mut().zip(&albedo) {
                *o = (a as f32 * lambert).round().min(255.0) as u8;
            }
        }
    }

    /// Marks pixels next to a depth discontinuity (or next to an empty pixel).
    fn find_edges(&mut self) {
        let (w, h) = (self.zbuf.width as usize, self.zbuf.height as usize);
        let rel = self.preset.model.edge_jump_rel;
        self.edge.clear();
        self.edge.resize(w * h, 0);
        let jump = |a: f32, b: f32| {
            // Finite vs infinite counts as a jump; two empty pixels do not.
            if a.is_finite() != b.is_finite() {
                return true;
            }
            a.is_finite() && (a - b).abs() > rel * a.min(b)
        };
        let d = &self.zbuf.depth;
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                if x + 1 < w && jump(d[i], d[i + 1]) {
                    self.edge[i] = 1;
                    self.edge[i + 1] = 1;
                }
                if y + 1 < h && jump(d[i], d[i + w]) {
                    self.edge[i] = 1;
                    self.edge[i + w] = 1;
                }
            }
        }
    }

    /// Structured light: marks pixels the projector (at +baseline along x) cannot see.
    /// A point at column u and depth z hits projector column u − f·b/z; scanning a row from
    /// right to left, a pixel whose projector column is not left of every column seen so far
    /// lies behind a nearer surface from the projector's point of view.
    fn find_projector_shadow(&mut self) {
        let (w, h) = (self.zbuf.width as usize, self.zbuf.height as usize);
        self.shadow.clear();
        self.shadow.resize(w * h, 0);
        let DepthPrinciple::StructuredLight { baseline_m, .. } = self.preset.model.principle else {
            return;
        };
        let fb = self.preset.camera.intrinsics.fx * baseline_m;
        for y in 0..h {
            let mut min_col = f32::INFINITY;
            for x in (0..w).rev() {
                let i = y * w + x;
                let z = self.zbuf.depth[i];
                if !z.is_finite() {
                    continue;
                }
                let col = x as f32 - fb / z;
                if col > min_col {
                    self.shadow[i] = 1;
                } else {
                    min_col = col;
                }
            }
        }
    }

    /// Lateral noise, dropouts, axial noise and quantisation, pixel by pixel.
    fn apply_sensor(&mut self, rng: &mut StdRng, out: &mut SynthFrame) {
        let intr = self.preset.camera.intrinsics;
        let (w, h) = (intr.width as i64, intr.height as i64);
        let n = intr.pixel_count();
        let m = &self.preset.model;
        let scale = self.preset.camera.depth_scale_per_metre;
        let cos_max = m.grazing_max_rad.cos();
        let cos_start = m.grazing_start_rad.cos();
        let grazing_span = (m.grazing_max_rad - m.grazing_start_rad).max(1e-6);
        out.depth.width = intr.width;
        out.depth.height = intr.height;
        out.depth.data.clear();
        out.depth.data.resize(n, 0);
        self.source.clear();
        self.source.resize(n, u32::MAX);
        for i in 0..n {
            let mut src = i;
            if self.edge[i] != 0 && m.lateral_noise_scale > 0.0 {
                // The published fit covers θ up to about 80°; beyond it σL would blow up
                // (it diverges at 90°), so θ is capped at the sensor's grazing limit.
                let theta = self.cos_theta[i]
                    .clamp(0.0, 1.0)
                    .acos()
                    .min(m.grazing_max_rad);
                let sigma = m.sigma_lateral_px(theta);
                let du: f32 = rng.sample(StandardNormal);
                let dv: f32 = rng.sample(StandardNormal);
                let x = (i as i64 % w + (du * sigma).round() as i64).clamp(0, w - 1);
                let y = (i as i64 / w + (dv * sigma).round() as i64).clamp(0, h - 1);
                src = (y * w + x) as usize;
            }
            let z = self.zbuf.depth[src];
            if !(z >= m.min_depth_m && z <= m.max_depth_m) || self.shadow[src] != 0 {
                continue;
            }
            if self.edge[i] != 0 && m.edge_dropout > 0.0 && rng.random::<f32>() < m.edge_dropout {
                continue;
            }
            let cos_t = self.cos_theta[src];
            if cos_t < cos_max {
                continue;
            }
            let theta = cos_t.clamp(0.0, 1.0).acos();
            if cos_t < cos_start {
                let p = (theta - m.grazing_start_rad) / grazing_span;
                if rng.random::<f32>() < p {
                    continue;
                }
            }
            let mut zn = z;
            if m.axial_noise_scale > 0.0 {
                let g: f32 = rng.sample(StandardNormal);
                zn += m.sigma_z(z, theta) * g;
            }
            if let DepthPrinciple::StructuredLight {
                baseline_m,
                disparity_step_px,
            } = m.principle
            {
                let fb = intr.fx * baseline_m;
                let disparity = fb / zn;
                let q = (disparity / disparity_step_px).round() * disparity_step_px;
                zn = if q > 0.0 { fb / q } else { f32::INFINITY };
            }
            if !(zn >= m.min_depth_m && zn <= m.max_depth_m) {
                continue;
            }
            let raw = (zn * scale).round();
            if raw >= 1.0 && raw <= u16::MAX as f32 {
                out.depth.data[i] = raw as u16;
                self.source[i] = src as u32;
            }
        }
    }

    /// Random hole blobs (Poisson count, uniform position, radius up to `hole_max_radius_px`).
    fn punch_holes(&mut self, rng: &mut StdRng, out: &mut SynthFrame) {
        let m = &self.preset.model;
        let (w, h) = (out.depth.width as i64, out.depth.height as i64);
        let lambda = m.holes_per_100k_px as f64 * (w * h) as f64 / 1e5;
        if lambda <= 0.0 || m.hole_max_radius_px <= 0.0 {
            return;
        }
        let count = Poisson::new(lambda).map_or(0.0, |p| p.sample(rng)) as usize;
        for _ in 0..count {
            let cx = rng.random_range(0..w);
            let cy = rng.random_range(0..h);
            let r = rng.random_range(0.5..=m.hole_max_radius_px.max(0.5));
            let ri = r.ceil() as i64;
            for y in (cy - ri).max(0)..=(cy + ri).min(h - 1) {
                for x in (cx - ri).max(0)..=(cx + ri).min(w - 1) {
                    let (dx, dy) = ((x - cx) as f32, (y - cy) as f32);
                    if dx * dx + dy * dy <= r * r {
                        let i = (y * w + x) as usize;
                        out.depth.data[i] = 0;
                        self.source[i] = u32::MAX;
                    }
                }
            }
        }
    }

    /// Lists the valid pixels that show the mesh, with the triangle and barycentrics of the
    /// sample they show.
    fn collect_correspondence(&self, out: &mut SynthFrame) {
        let c = &mut out.correspondence;
        c.width = out.depth.width;
        c.height = out.depth.height;
        c.pixels.clear();
        c.triangles.clear();
        c.bary.clear();
        for (i, &src) in self.source.iter().enumerate() {
            if src == u32::MAX {
                continue;
            }
            let s = self.zbuf.surface[src as usize];
            if s < FIRST_RESERVED_SURFACE {
                c.pixels.push(i as u32);
                c.triangles.push(s);
                c.bary.push(self.zbuf.bary[src as usize]);
            }
        }
    }
}

/// Area-weighted vertex normals into a reused buffer (indices already validated).
fn vertex_normals_into(vertices: &[Vec3], triangles: &[[u32; 3]], out: &mut Vec<Vec3>) {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_maps_the_eye_to_the_origin_and_the_target_onto_the_optical_axis() {
        let eye = Vec3::new(0.0, 1.2, 2.0);
        let target = Vec3::new(0.0, 1.0, 0.0);
        let xf = look_at(eye, target).unwrap();
        assert!(xf.transform_point3(eye).length() < 1e-6);
        let t = xf.transform_point3(target);
        assert!(t.x.abs() < 1e-6 && t.y.abs() < 1e-6 && t.z > 0.0);
        // World up is image up (−y); the body's left (+X, camera facing −Z) is image right.
        assert!(xf.transform_vector3(Vec3::Y).y < 0.0);
        assert!(xf.transform_vector3(Vec3::X).x > 0.99);
        assert!(look_at(eye, eye).is_none());
        assert!(look_at(Vec3::ZERO, Vec3::Y).is_none());
    }
}
