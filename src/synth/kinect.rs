//! The virtual Kinect: renders a posed mesh (plus an optional floor and back wall) into a
//! noisy 16-bit depth image, a shaded RGB image and per-pixel ground truth.
//!
//! Per frame: rasterise the clean scene ([`raster`](super::raster)), shade it (flat Lambert
//! shading per triangle under a light beside the camera; θ below is the angle between the
//! face normal and the viewing ray), then apply the sensor model ([`SensorModel`]) with one
//! seeded RNG stream:
//! 1. lateral noise σL(θ) (docs/design.md §2): pixels at a depth discontinuity take the sample of a
//!    pixel displaced by N(0, σL²) — away from edges a sub-pixel shift changes nothing a
//!    16-bit depth image can show;
//! 2. dropouts: out of range, projector shadow (structured light), grazing angles (random
//!    from `grazing_start_rad`, always past `grazing_max_rad`), depth edges
//!    (probability `edge_dropout`), random hole blobs;
//! 3. axial noise σz(z, θ) (docs/design.md §2) — spatially correlated over
//!    `noise_correlation_px` for structured light, see [`SensorModel`] — then disparity
//!    steps (structured light), then quantisation to
//!    [`DEPTH_SCALE_PER_METRE`](super::sensor::DEPTH_SCALE_PER_METRE) units.
//!
//! The ground truth of a valid pixel is the mesh triangle and barycentric point of the sample
//! it finally shows (after lateral noise), so back-projecting its depth lands within the axial
//! noise of that surface point.
//!
//! Speed (one 640×480 frame with floor and wall ≤ 10 ms on one core, `benches/synth.rs`):
//! the room seen by a static camera is cached with its noise terms (the "backdrop"), the
//! per-frame passes only revisit the body's screen rectangle, the hot loops avoid `libm`
//! calls (`acos`, `round`) through tables, and the noise uses 16-bit quantile samples
//! ([`gaussian`](super::gaussian)).

use super::gaussian::{CorrelatedField, QuantileNormal};
use super::raster::{
    Culling, Rasteriser, ZBuffer, FIRST_RESERVED_SURFACE, FLOOR_SURFACE, NO_SURFACE, WALL_SURFACE,
};
use super::sensor::{DepthPrinciple, SensorModel, SensorPreset};
use super::SynthError;
use crate::camera::Intrinsics;
use crate::frame::{DepthImage, RgbImage};
use glam::{Affine3A, Vec3};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Poisson, StandardNormal};
use std::f32::consts::FRAC_PI_2;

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
///
/// The room (floor, wall) seen by a static camera is the same in every frame, so its clean
/// render, shading, edges, shadows and per-pixel noise parameters are cached (the
/// "backdrop") and each frame only rasterises the body over a copy and redoes the passes
/// inside the body's screen rectangle.
#[derive(Debug)]
pub struct VirtualKinect {
    preset: SensorPreset,
    /// Floor and back wall.
    pub room: Room,
    /// Colour of the floor's two checker tiles.
    pub floor_colors: [[u8; 3]; 2],
    /// Wall colour.
    pub wall_color: [u8; 3],
    raster: Rasteriser,
    zbuf: ZBuffer,
    cam_vertices: Vec<Vec3>,
    faces: Vec<FaceShade>,
    stamp: u64,
    cos_theta: Vec<f32>,
    edge: Vec<u8>,
    shadow: Vec<u8>,
    /// Pixels for the full sensor model: index and, for correlated noise, its field value.
    deferred: Vec<(u32, f32)>,
    /// Body pixels `(x, y)` of the current frame (filled by `shade`).
    mesh_pixels: Vec<(u32, u32)>,
    row_values: Vec<f32>,
    shadow_min: Vec<f32>,
    noise: CorrelatedField,
    rays: RayTable,
    backdrop: Backdrop,
}

/// What the backdrop depends on.
#[derive(Clone, Debug, PartialEq)]
struct BackdropKey {
    world_to_camera: [f32; 12],
    room: Room,
    intrinsics: Intrinsics,
    model: SensorModel,
    colours: [[u8; 3]; 3],
}

/// The cached clean render of the room alone, with its sensor terms.
#[derive(Debug, Default)]
struct Backdrop {
    key: Option<BackdropKey>,
    depth: Vec<f32>,
    surface: Vec<u32>,
    cos_theta: Vec<f32>,
    rgb: Vec<u8>,
    edge: Vec<u8>,
    shadow: Vec<u8>,
    /// Per pixel, the noisy room sample is `noise_a + noise_b·g`, g ~ N(0, 1), in the
    /// quantiser's linear domain ([`Quantiser::linearise`]). Separate arrays (not records)
    /// so the per-frame loop over them vectorises.
    noise_a: Vec<f32>,
    /// See `noise_a`.
    noise_b: Vec<f32>,
    /// Probability the pixel drops out (grazing angle); 1 or more when it never is valid
    /// (nothing there, or out of range).
    drop: Vec<f32>,
    /// `f·b/z` of structured light (the pixel's disparity), for the shadow scan.
    disparity: Vec<f32>,
    /// The shadow scan's running minimum projector column at each pixel.
    shadow_min: Vec<f32>,
}

/// Flat shading of one triangle in the current frame, computed the first time a pixel shows
/// it (`stamp` says in which frame).
#[derive(Clone, Copy, Debug, Default)]
struct FaceShade {
    stamp: u64,
    /// Unit face normal, camera frame.
    normal: Vec3,
    /// Lambert-shaded colour.
    colour: [u8; 3],
}

/// An inclusive pixel rectangle `[x0, y0, x1, y1]`.
type Region = [usize; 4];

/// Directional light in the camera frame (towards the light: above and right of the
/// camera), and the ambient share, for the Lambert shading of the RGB image.
const LIGHT_CAM: Vec3 = Vec3::new(0.35, -0.55, -0.76);
const AMBIENT: f32 = 0.35;
/// Checker tile size of the floor, metres.
const FLOOR_TILE_M: f32 = 0.5;
/// Colour of pixels that show nothing.
const BACKGROUND_RGB: [u8; 3] = [20, 20, 24];
/// How far around the body's rectangle the per-frame passes reach (edges of neighbours).
const REGION_MARGIN_PX: usize = 2;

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
            faces: Vec::new(),
            stamp: 0,
            cos_theta: Vec::new(),
            edge: Vec::new(),
            shadow: Vec::new(),
            deferred: Vec::new(),
            mesh_pixels: Vec::new(),
            row_values: Vec::new(),
            shadow_min: Vec::new(),
            noise: CorrelatedField::new(),
            rays: RayTable::default(),
            backdrop: Backdrop::default(),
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
        let (w, h) = (intr.width as usize, intr.height as usize);
        let n = w * h;
        self.rays.update(&intr);
        self.update_backdrop(world_to_camera);

        // The body over a copy of the room (the z-test keeps whichever is nearer).
        self.zbuf.width = intr.width;
        self.zbuf.height = intr.height;
        self.zbuf.depth.clear();
        self.zbuf.depth.extend_from_slice(&self.backdrop.depth);
        self.zbuf.surface.clear();
        self.zbuf.surface.extend_from_slice(&self.backdrop.surface);
        self.zbuf.bary.resize(n, [0.0; 2]);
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
        let region = self.raster.last_bounds().map(|[x0, y0, x1, y1]| {
            [
                (x0 as usize).saturating_sub(REGION_MARGIN_PX),
                (y0 as usize).saturating_sub(REGION_MARGIN_PX),
                (x1 as usize + REGION_MARGIN_PX).min(w - 1),
                (y1 as usize + REGION_MARGIN_PX).min(h - 1),
            ]
        });

        // cos θ is only written for body pixels; room pixels read the backdrop's.
        self.cos_theta.resize(n, 0.0);
        out.rgb.width = intr.width;
        out.rgb.height = intr.height;
        out.rgb.data.clear();
        out.rgb.data.extend_from_slice(&self.backdrop.rgb);
        self.edge.clear();
        self.edge.extend_from_slice(&self.backdrop.edge);
        self.shadow.clear();
        self.shadow.extend_from_slice(&self.backdrop.shadow);
        if let Some(r) = region {
            let planes = self.room_planes(world_to_camera);
            self.shade(mesh, world_to_camera, &planes, r, true, &mut out.rgb.data);
            self.find_edges(r, true);
            self.find_projector_shadow(r);
        }
        let mut rng = StdRng::seed_from_u64(seed);
        self.apply_sensor(&mut rng, out);
        self.punch_holes(&mut rng, out);
        Ok(())
    }

    /// Rebuilds the cached room render when the camera, room, sensor or colours changed.
    fn update_backdrop(&mut self, world_to_camera: &Affine3A) {
        let intr = self.preset.camera.intrinsics;
        let key = BackdropKey {
            world_to_camera: super::groundtruth::affine_to_rows(world_to_camera),
            room: self.room.clone(),
            intrinsics: intr,
            model: self.preset.model.clone(),
            colours: [self.floor_colors[0], self.floor_colors[1], self.wall_color],
        };
        if self.backdrop.key.as_ref() == Some(&key) {
            return;
        }
        let (w, h) = (intr.width as usize, intr.height as usize);
        let n = w * h;
        self.backdrop.disparity.clear();
        self.backdrop.shadow_min.clear();
        self.zbuf.reset(intr.width, intr.height);
        let planes = self.room_planes(world_to_camera);
        for &(normal, offset, id) in planes.iter().flatten() {
            self.raster
                .draw_plane(&intr, normal, offset, id, &mut self.zbuf);
        }
        let no_mesh = SceneMesh {
            vertices: &[],
            triangles: &[],
            albedo: Albedo::Uniform([0; 3]),
        };
        self.cos_theta.clear();
        self.cos_theta.resize(n, 0.0);
        self.edge.clear();
        self.edge.resize(n, 0);
        self.shadow.clear();
        self.shadow.resize(n, 0);
        let mut rgb = vec![0u8; 3 * n];
        if n > 0 {
            let all = [0, 0, w - 1, h - 1];
            self.shade(&no_mesh, world_to_camera, &planes, all, false, &mut rgb);
            self.find_edges(all, false);
            self.find_projector_shadow(all);
        }
        let angles = AngleTable::new(&self.preset.model);
        let depths = DepthTable::new(&self.preset.model);
        let quantiser = Quantiser::new(&self.preset.model, &self.preset.camera);
        let (mut noise_a, mut noise_b, mut drop) = (vec![0.0; n], vec![0.0; n], vec![2.0; n]);
        for i in 0..n {
            let z = self.zbuf.depth[i];
            if let Some((base, per_angle)) = depths.at(z) {
                let a = angles.at(self.cos_theta[i]);
                let sigma =
                    self.preset.model.axial_noise_scale * (base + per_angle * a.axial_angle_term);
                (noise_a[i], noise_b[i]) = quantiser.linearise(z, sigma);
                drop[i] = a.drop_probability;
            }
        }
        let fb = self.projector_fb();
        let disparity = self.zbuf.depth.iter().map(|&z| fb / z).collect();
        self.backdrop = Backdrop {
            key: Some(key),
            depth: self.zbuf.depth.clone(),
            surface: self.zbuf.surface.clone(),
            cos_theta: self.cos_theta.clone(),
            rgb,
            edge: self.edge.clone(),
            shadow: self.shadow.clone(),
            noise_a,
            noise_b,
            drop,
            disparity,
            shadow_min: std::mem::take(&mut self.shadow_min),
        };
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

    /// Per-pixel cos θ (for the noise) and Lambert-shaded RGB inside `region`.
    fn shade(
        &mut self,
        mesh: &SceneMesh<'_>,
        world_to_camera: &Affine3A,
        planes: &[Option<(Vec3, f32, u32)>; 2],
        region: Region,
        mesh_only: bool,
        rgb: &mut [u8],
    ) {
        let w = self.zbuf.width as usize;
        let light = LIGHT_CAM.normalize();
        let camera_to_world = world_to_camera.inverse();
        let lambert = |normal: Vec3, ray: Vec3| {
            // Normals face the camera for visible front faces; the sign flip covers the rest.
            let facing = if normal.dot(ray) > 0.0 {
                -normal
            } else {
                normal
            };
            AMBIENT + (1.0 - AMBIENT) * facing.dot(light).max(0.0)
        };
        let shaded = |albedo: [u8; 3], l: f32| albedo.map(|a| round_to_u8(a as f32 * l));
        // A plane under a directional light has one shade; only cos θ varies over it.
        let mut floor = (Vec3::NEG_Z, [[0u8; 3]; 2]);
        let mut wall = (Vec3::NEG_Z, [0u8; 3]);
        for &(normal, offset, id) in planes.iter().flatten() {
            // The camera (the origin) sees the side of `normal·p = offset` that −offset·normal
            // points to.
            let l = lambert(normal, normal * offset);
            if id == FLOOR_SURFACE {
                floor = (normal, self.floor_colors.map(|c| shaded(c, l)));
            } else if id == WALL_SURFACE {
                wall = (normal, shaded(self.wall_color, l));
            }
        }
        let tile_scale = 1.0 / FLOOR_TILE_M;
        self.stamp += 1;
        let stamp = self.stamp;
        if self.faces.len() != mesh.triangles.len() {
            self.faces.clear();
            self.faces
                .resize(mesh.triangles.len(), FaceShade::default());
        }
        let rays = &self.rays;
        let [x0, y0, x1, y1] = region;
        self.mesh_pixels.clear();
        for v in y0..=y1 {
            let ry = rays.ry[v];
            for u in x0..=x1 {
                let i = v * w + u;
                let s = self.zbuf.surface[i];
                if mesh_only && s >= FIRST_RESERVED_SURFACE {
                    // The room's shading and cos θ are already there (backdrop copy).
                    continue;
                }
                if s < FIRST_RESERVED_SURFACE {
                    self.mesh_pixels.push((u as u32, v as u32));
                }
                let ray_z1 = Vec3::new(rays.rx[u], ry, 1.0);
                let inv_len = rays.inv_len[i];
                let (cos_t, colour) = if s == NO_SURFACE {
                    (0.0, BACKGROUND_RGB)
                } else if s == WALL_SURFACE {
                    (wall.0.dot(ray_z1).abs() * inv_len, wall.1)
                } else if s == FLOOR_SURFACE {
                    let pw = camera_to_world.transform_point3(ray_z1 * self.zbuf.depth[i]);
                    let tile = fast_floor(pw.x * tile_scale) + fast_floor(pw.z * tile_scale);
                    (
                        floor.0.dot(ray_z1).abs() * inv_len,
                        floor.1[(tile & 1) as usize],
                    )
                } else if s < FIRST_RESERVED_SURFACE {
                    let face = &mut self.faces[s as usize];
                    if face.stamp != stamp {
                        let t = mesh.triangles[s as usize];
                        let [a, b, c] = t.map(|k| self.cam_vertices[k as usize]);
                        let nn = (b - a).cross(c - a).normalize_or_zero();
                        let albedo = match mesh.albedo {
                            Albedo::Uniform(c) => c,
                            Albedo::PerTriangle(c) => c[s as usize],
                        };
                        *face = FaceShade {
                            stamp,
                            normal: nn,
                            colour: shaded(albedo, lambert(nn, a)),
                        };
                    }
                    (face.normal.dot(ray_z1).abs() * inv_len, face.colour)
                } else {
                    (0.0, BACKGROUND_RGB)
                };
                self.cos_theta[i] = cos_t;
                rgb[3 * i..3 * i + 3].copy_from_slice(&colour);
            }
        }
    }

    /// Marks the pixels that sit next to a depth discontinuity (or next to an empty pixel):
    /// every pixel of `region`, or with `mesh_only` just the pairs that involve a mesh pixel
    /// (listed by the last [`Self::shade`]) — every other pair is as in the backdrop, whose
    /// flags `edge` already holds — and flags the mesh pixels themselves with bit 1.
    fn find_edges(&mut self, region: Region, mesh_only: bool) {
        let (w, h) = (self.zbuf.width as usize, self.zbuf.height as usize);
        let rel = self.preset.model.edge_jump_rel;
        // Finite vs infinite is a jump; two empty pixels are not (∞ − ∞ is NaN: false).
        let jump = |a: f32, b: f32| {
            let (fa, fb) = (a.is_finite(), b.is_finite());
            (fa != fb) | ((a - b).abs() > rel * a.min(b))
        };
        let d = &self.zbuf.depth[..w * h];
        let edge = &mut self.edge[..w * h];
        if mesh_only {
            // A mesh pixel's own flag: its pairs (bit 0) and "body" (bit 1); a neighbour
            // across a jump gains bit 0 and keeps its other pairs' flags.
            for &(x, y) in &self.mesh_pixels {
                let (x, y) = (x as usize, y as usize);
                let i = y * w + x;
                let z = d[i];
                let mut own = 2u8;
                for (ok, j) in [
                    (x > 0, i.wrapping_sub(1)),
                    (x + 1 < w, i + 1),
                    (y > 0, i.wrapping_sub(w)),
                    (y + 1 < h, i + w),
                ] {
                    if ok && jump(z, d[j]) {
                        own |= 1;
                        edge[j] |= 1;
                    }
                }
                edge[i] = own;
            }
        } else {
            let [x0, y0, x1, y1] = region;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let i = y * w + x;
                    let z = d[i];
                    let e = (x > 0 && jump(z, d[i - 1]))
                        | (x + 1 < w && jump(z, d[i + 1]))
                        | (y > 0 && jump(z, d[i - w]))
                        | (y + 1 < h && jump(z, d[i + w]));
                    edge[i] = e as u8;
                }
            }
        }
    }

    /// `f·b` of a structured-light sensor (disparity = f·b/z), 0 for time of flight.
    fn projector_fb(&self) -> f32 {
        match self.preset.model.principle {
            DepthPrinciple::StructuredLight { baseline_m, .. } => {
                self.preset.camera.intrinsics.fx * baseline_m
            }
            DepthPrinciple::TimeOfFlight => 0.0,
        }
    }

    /// Structured light: marks the pixels the projector (at +baseline along x) cannot see,
    /// in the rows of `region`. A point at column u and depth z hits projector column
    /// u − f·b/z; scanning a row from right to left, a pixel whose projector column is not
    /// left of every column seen so far lies behind a nearer surface from the projector's
    /// point of view.
    ///
    /// With a backdrop built, the scan of a row starts at the region's right edge (from the
    /// backdrop's running minimum there) and stops left of the region as soon as its running
    /// minimum is the backdrop's again: from there on the row is the backdrop's.
    fn find_projector_shadow(&mut self, region: Region) {
        let w = self.zbuf.width as usize;
        let fb = self.projector_fb();
        if fb <= 0.0 {
            return;
        }
        let cached = self.backdrop.disparity.len() == self.zbuf.depth.len();
        let [x0, y0, x1, y1] = region;
        let record = !cached;
        if record {
            self.shadow_min.clear();
            self.shadow_min.resize(self.zbuf.depth.len(), f32::INFINITY);
        }
        for y in y0..=y1 {
            let row = y * w..(y + 1) * w;
            let depth = &self.zbuf.depth[row.clone()];
            let surface = &self.zbuf.surface[row.clone()];
            let shadow = &mut self.shadow[row.clone()];
            let (disparity, bd_min) = if cached {
                (
                    &self.backdrop.disparity[row.clone()],
                    &self.backdrop.shadow_min[row.clone()],
                )
            } else {
                (&[][..], &[][..])
            };
            let mut min_col = if cached && x1 + 1 < w {
                bd_min[x1 + 1]
            } else {
                f32::INFINITY
            };
            for x in (0..=x1).rev() {
                let z = depth[x];
                shadow[x] = 0;
                if z.is_finite() {
                    let d = if cached && surface[x] >= FIRST_RESERVED_SURFACE {
                        disparity[x]
                    } else {
                        fb / z
                    };
                    let col = x as f32 - d;
                    if col > min_col {
                        shadow[x] = 1;
                    } else {
                        min_col = col;
                    }
                }
                if record {
                    self.shadow_min[y * w + x] = min_col;
                } else if x < x0 && min_col == bd_min[x] {
                    break;
                }
            }
        }
    }

    /// Lateral noise, dropouts, axial noise and quantisation, pixel by pixel; lists the
    /// valid body pixels' ground truth in `out.correspondence`.
    ///
    /// Two passes in a fixed order (so the RNG stream, and the output, are reproducible):
    /// first the room pixels away from depth edges, with their cached noise terms, then, in
    /// raster order, the body and edge pixels, which need the full model.
    fn apply_sensor(&mut self, rng: &mut StdRng, out: &mut SynthFrame) {
        let intr = self.preset.camera.intrinsics;
        let (w, h) = (intr.width as usize, intr.height as usize);
        let n = w * h;
        let m = &self.preset.model;
        let quantiser = Quantiser::new(m, &self.preset.camera);
        let mut normal = QuantileNormal::new();
        // Correlated sensors get one noise image per frame; otherwise samples are drawn per
        // pixel as they are needed.
        let correlated = m.noise_correlation_px > 1;
        if correlated {
            self.noise
                .generate(w, h, m.noise_correlation_px as usize, rng, &mut normal);
        }
        out.depth.width = intr.width;
        out.depth.height = intr.height;
        out.depth.data.clear();
        out.depth.data.resize(n, 0);
        self.deferred.clear();

        // Pass 1. Equal-length slices let the compiler drop the bounds checks.
        // `edge` is non-zero on edge pixels (bit 0) and body pixels (bit 1).
        let lin = quantiser.linear();
        self.row_values.resize(w, 0.0);
        for y in 0..h {
            let row = y * w..(y + 1) * w;
            // The noisy room samples of the row, in the quantiser's linear domain.
            let values = &mut self.row_values[..w];
            let (a, b) = (
                &self.backdrop.noise_a[row.clone()],
                &self.backdrop.noise_b[row.clone()],
            );
            if correlated {
                let (w0, na, w1, nb) = self.noise.row(y);
                for ((((v, &a), &b), &p), &q) in values.iter_mut().zip(a).zip(b).zip(na).zip(nb) {
                    *v = a + b * (w0 * p + w1 * q);
                }
            } else {
                for ((v, &a), &b) in values.iter_mut().zip(a).zip(b) {
                    *v = a + b * normal.sample(rng);
                }
            }
            let rows = RoomRow {
                edge: &self.edge[row.clone()],
                shadow: &self.shadow[row.clone()],
                drop: &self.backdrop.drop[row.clone()],
                values,
                field: correlated.then(|| self.noise.row(y)),
                first: (y * w) as u32,
            };
            let out_row = &mut out.depth.data[row];
            let deferred = &mut self.deferred;
            match lin {
                LinearQuantiser::Levels(table) => room_row(
                    &rows,
                    move |v| {
                        let k = (v + 0.5) as i32;
                        if k > 0 {
                            table.get(k as usize).copied().unwrap_or(0)
                        } else {
                            0
                        }
                    },
                    out_row,
                    rng,
                    deferred,
                ),
                LinearQuantiser::Raw { lo, hi } => room_row(
                    &rows,
                    move |v| {
                        if v >= lo && v <= hi {
                            (v + 0.5) as u16
                        } else {
                            0
                        }
                    },
                    out_row,
                    rng,
                    deferred,
                ),
            }
        }

        // Pass 2: body and edge pixels.
        let depth = &self.zbuf.depth[..n];
        let edge = &self.edge[..n];
        let surface = &self.zbuf.surface[..n];
        let shadow = &self.shadow[..n];
        let raw_out = &mut out.depth.data[..n];
        let angles = AngleTable::new(m);
        let depths = DepthTable::new(m);
        let lateral = m.lateral_noise_scale > 0.0;
        let (cos_body, cos_room) = (&self.cos_theta[..n], &self.backdrop.cos_theta[..n]);
        let cos_at = |j: usize| {
            if surface[j] < FIRST_RESERVED_SURFACE {
                cos_body[j]
            } else {
                cos_room[j]
            }
        };
        let c = &mut out.correspondence;
        c.width = intr.width;
        c.height = intr.height;
        c.pixels.clear();
        c.triangles.clear();
        c.bary.clear();
        c.pixels.reserve(self.deferred.len());
        c.triangles.reserve(self.deferred.len());
        c.bary.reserve(self.deferred.len());
        for &(i, g_field) in &self.deferred {
            let i = i as usize;
            let is_edge = edge[i] & 1 != 0;
            let mut src = i;
            if is_edge && lateral {
                let sigma = angles.at(cos_at(i)).sigma_lateral_px;
                let du: f32 = rng.sample(StandardNormal);
                let dv: f32 = rng.sample(StandardNormal);
                let (x, y) = ((i % w) as i64, (i / w) as i64);
                let sx = (x + round_to_i64(du * sigma)).clamp(0, w as i64 - 1);
                let sy = (y + round_to_i64(dv * sigma)).clamp(0, h as i64 - 1);
                src = sy as usize * w + sx as usize;
            }
            let z = depth[src];
            let Some((base, per_angle)) = depths.at(z) else {
                continue;
            };
            if shadow[src] != 0 {
                continue;
            }
            if is_edge && m.edge_dropout > 0.0 && rng.random::<f32>() < m.edge_dropout {
                continue;
            }
            let a = angles.at(cos_at(src));
            if a.drop_probability > 0.0
                && (a.drop_probability >= 1.0 || rng.random::<f32>() < a.drop_probability)
            {
                continue;
            }
            // σz(z, θ) of docs/design.md §2: depth terms from the depth table, angle term from the
            // angle table.
            let sigma = m.axial_noise_scale * (base + per_angle * a.axial_angle_term);
            let g = if correlated {
                g_field
            } else {
                normal.sample(rng)
            };
            let raw = quantiser.raw(z + sigma * g);
            if raw != 0 {
                raw_out[i] = raw;
                let s = surface[src];
                if s < FIRST_RESERVED_SURFACE {
                    c.pixels.push(i as u32);
                    c.triangles.push(s);
                    c.bary.push(self.zbuf.bary[src]);
                }
            }
        }
    }

    /// Random hole blobs (Poisson count, uniform position, radius up to
    /// `hole_max_radius_px`); drops the ground truth of the pixels they cover.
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
                        out.depth.data[(y * w + x) as usize] = 0;
                    }
                }
            }
        }
        let c = &mut out.correspondence;
        let depth = &out.depth.data;
        let mut k = 0;
        for j in 0..c.pixels.len() {
            if depth[c.pixels[j] as usize] != 0 {
                c.pixels[k] = c.pixels[j];
                c.triangles[k] = c.triangles[j];
                c.bary[k] = c.bary[j];
                k += 1;
            }
        }
        c.pixels.truncate(k);
        c.triangles.truncate(k);
        c.bary.truncate(k);
    }
}

/// One image row of the room pass (see [`VirtualKinect::apply_sensor`]).
struct RoomRow<'a> {
    edge: &'a [u8],
    shadow: &'a [u8],
    drop: &'a [f32],
    /// Noisy samples in the quantiser's linear domain.
    values: &'a [f32],
    /// The correlated noise field's row (`w0·a[x] + w1·b[x]`), when the sensor has one.
    field: Option<(f32, &'a [f32], f32, &'a [f32])>,
    /// Pixel index of the row's first pixel.
    first: u32,
}

/// The room pixels of one row away from edges: dropouts, then quantisation of the noisy
/// sample. Its own function (not inlined into the big `render`) so its few live values stay
/// in registers; `quantise` is specialised per sensor principle.
#[inline(never)]
fn room_row(
    row: &RoomRow<'_>,
    quantise: impl Fn(f32) -> u16,
    raw_out: &mut [u16],
    rng: &mut StdRng,
    deferred: &mut Vec<(u32, f32)>,
) {
    let n = raw_out.len();
    let (edge, shadow, drop, values) = (
        &row.edge[..n],
        &row.shadow[..n],
        &row.drop[..n],
        &row.values[..n],
    );
    for x in 0..n {
        if edge[x] != 0 {
            let g = match row.field {
                Some((w0, a, w1, b)) => w0 * a[x] + w1 * b[x],
                None => f32::NAN,
            };
            deferred.push((row.first + x as u32, g));
            continue;
        }
        let p = drop[x];
        if shadow[x] != 0 || (p > 0.0 && (p >= 1.0 || rng.random::<f32>() < p)) {
            continue;
        }
        raw_out[x] = quantise(values[x]);
    }
}

/// The quantiser's linear domain, unpacked for the room pass.
#[derive(Clone, Copy)]
enum LinearQuantiser<'a> {
    /// Structured light: raw depth per disparity level.
    Levels(&'a [u16]),
    /// Time of flight: raw units, valid in `[lo, hi]`.
    Raw {
        /// Smallest valid raw value.
        lo: f32,
        /// Largest valid raw value.
        hi: f32,
    },
}

/// `x` rounded to the nearest integer, clamped to a byte. `f32::round` is a libm call on
/// baseline x86-64; this is one conversion instruction.
#[inline]
fn round_to_u8(x: f32) -> u8 {
    (x + 0.5).clamp(0.0, 255.0) as u8
}

/// `x` rounded half away from zero (for small pixel offsets).
#[inline]
fn round_to_i64(x: f32) -> i64 {
    if x >= 0.0 {
        (x + 0.5) as i64
    } else {
        -((-x + 0.5) as i64)
    }
}

/// ⌊x⌋ for |x| < 2³¹ without the libm call.
#[inline]
fn fast_floor(x: f32) -> i64 {
    let t = x as i64;
    t - ((x < t as f32) as i64)
}

/// Viewing rays of the pixel centres: `(rx[u], ry[v], 1)` and the inverse length of each,
/// cached for the current intrinsics.
#[derive(Debug, Default)]
struct RayTable {
    intrinsics: Option<Intrinsics>,
    rx: Vec<f32>,
    ry: Vec<f32>,
    inv_len: Vec<f32>,
}

impl RayTable {
    fn update(&mut self, intr: &Intrinsics) {
        if self.intrinsics.as_ref() == Some(intr) {
            return;
        }
        self.rx = (0..intr.width)
            .map(|u| (u as f32 - intr.cx) / intr.fx)
            .collect();
        self.ry = (0..intr.height)
            .map(|v| (v as f32 - intr.cy) / intr.fy)
            .collect();
        self.inv_len = self
            .ry
            .iter()
            .flat_map(|&y| {
                self.rx
                    .iter()
                    .map(move |&x| 1.0 / (x * x + y * y + 1.0).sqrt())
            })
            .collect();
        self.intrinsics = Some(*intr);
    }
}

/// Depth terms of σz, tabulated per millimetre over the valid range:
/// `0.0012 + 0.0019·(z − 0.4)²` and `0.0001/√z` (docs/design.md §2).
struct DepthTable {
    min_m: f32,
    max_m: f32,
    entries: Vec<(f32, f32)>,
}

impl DepthTable {
    fn new(m: &SensorModel) -> Self {
        let steps = ((m.max_depth_m - m.min_depth_m).max(0.0) * 1000.0).ceil() as usize + 1;
        let entries = (0..=steps)
            .map(|k| {
                let z = (m.min_depth_m + k as f32 * 0.001).max(1e-3);
                let dz = z - 0.4;
                (0.0012 + 0.0019 * dz * dz, 0.0001 / z.sqrt())
            })
            .collect();
        Self {
            min_m: m.min_depth_m,
            max_m: m.max_depth_m,
            entries,
        }
    }

    /// The terms at clean depth `z`, `None` outside the valid range (or not finite).
    #[inline]
    fn at(&self, z: f32) -> Option<(f32, f32)> {
        if !(z >= self.min_m && z <= self.max_m) {
            return None;
        }
        self.entries
            .get(((z - self.min_m) * 1000.0 + 0.5) as i32 as usize)
            .copied()
    }
}

/// Angle-dependent terms of the sensor model, tabulated over cos θ (θ between the surface
/// normal and the viewing ray) so the per-pixel loop needs no `acos`.
struct AngleTable {
    entries: Vec<AngleTerms>,
}

#[derive(Clone, Copy)]
struct AngleTerms {
    /// θ²/(π/2 − θ)² of σz (docs/design.md §2).
    axial_angle_term: f32,
    /// σL(θ) in pixels, θ capped at the grazing limit (the published fit ends near 80°).
    sigma_lateral_px: f32,
    /// Probability that the pixel drops out: 0 below `grazing_start_rad`, rising linearly
    /// to 1 at `grazing_max_rad`.
    drop_probability: f32,
}

/// Table resolution: 4,096 steps of cos θ (under 0.1° near grazing angles).
const ANGLE_STEPS: usize = 4096;

impl AngleTable {
    fn new(m: &SensorModel) -> Self {
        let span = (m.grazing_max_rad - m.grazing_start_rad).max(1e-6);
        let entries = (0..=ANGLE_STEPS)
            .map(|k| {
                let theta = (k as f32 / ANGLE_STEPS as f32).acos();
                let tc = theta.min(FRAC_PI_2 - 1e-3);
                let g = tc / (FRAC_PI_2 - tc);
                let drop_probability = if theta >= m.grazing_max_rad {
                    1.0
                } else if theta > m.grazing_start_rad {
                    (theta - m.grazing_start_rad) / span
                } else {
                    0.0
                };
                AngleTerms {
                    axial_angle_term: g * g,
                    sigma_lateral_px: m.sigma_lateral_px(theta.min(m.grazing_max_rad)),
                    drop_probability,
                }
            })
            .collect();
        Self { entries }
    }

    /// Terms at `cos_theta` (clamped to [0, 1], rounded to the nearest step).
    #[inline]
    fn at(&self, cos_theta: f32) -> AngleTerms {
        // Through i32: one conversion instruction, where f32 → usize takes a dozen.
        let k = (cos_theta.clamp(0.0, 1.0) * ANGLE_STEPS as f32 + 0.5) as i32 as usize;
        self.entries[k.min(ANGLE_STEPS)]
    }
}

/// Noisy depth → raw 16-bit sample: disparity steps for structured light (tabulated per
/// disparity level), then the recording's depth units; 0 outside the valid range.
struct Quantiser {
    min_m: f32,
    max_m: f32,
    scale: f32,
    /// Structured light: 8·f·b-style constant `f·b/step` (depth = it / level) and the raw
    /// depth of each level.
    levels: Option<(f32, Vec<u16>)>,
}

impl Quantiser {
    fn new(m: &SensorModel, camera: &crate::camera::CameraConfig) -> Self {
        let scale = camera.depth_scale_per_metre;
        let to_raw = |z: f32| {
            if z >= m.min_depth_m && z <= m.max_depth_m {
                let r = z * scale + 0.5;
                if (1.0..=u16::MAX as f32).contains(&r) {
                    return r as u16;
                }
            }
            0
        };
        let levels = match m.principle {
            DepthPrinciple::StructuredLight {
                baseline_m,
                disparity_step_px,
            } if baseline_m > 0.0 && disparity_step_px > 0.0 => {
                // z = f·b/disparity and disparity = level·step, so z = (f·b/step)/level.
                let k = camera.intrinsics.fx * baseline_m / disparity_step_px;
                let max_level = (k / m.min_depth_m.max(0.05)).ceil() as usize + 1;
                let table = (0..=max_level)
                    .map(|l| if l == 0 { 0 } else { to_raw(k / l as f32) })
                    .collect();
                Some((k, table))
            }
            _ => None,
        };
        Self {
            min_m: m.min_depth_m,
            max_m: m.max_depth_m,
            scale,
            levels,
        }
    }

    /// The quantiser's linear domain around clean depth `z` with axial σ `sigma`: the noisy
    /// sample is `a + b·g`, g ~ N(0, 1). Time of flight: raw units, exact. Structured light:
    /// disparity levels `k/z`, linearised to first order in σ/z — the second-order term,
    /// `k·σ²/z³·g²`, is at most about 0.005·g² level over the valid range (a 3σ sample is
    /// off by under a twentieth of a disparity step).
    fn linearise(&self, z: f32, sigma: f32) -> (f32, f32) {
        match &self.levels {
            Some((k, _)) => (k / z, -k * sigma / (z * z)),
            None => (z * self.scale, sigma * self.scale),
        }
    }

    /// The linear domain's quantisation, for the specialised room pass.
    fn linear(&self) -> LinearQuantiser<'_> {
        match &self.levels {
            Some((_, table)) => LinearQuantiser::Levels(table),
            None => LinearQuantiser::Raw {
                lo: (self.min_m * self.scale).max(0.5),
                hi: (self.max_m * self.scale).min(u16::MAX as f32 - 0.5),
            },
        }
    }

    #[inline]
    fn raw(&self, z: f32) -> u16 {
        if z.is_nan() || z <= 0.0 || z.is_infinite() {
            return 0;
        }
        match &self.levels {
            Some((k, table)) => {
                // z > 0, so the level is non-negative; huge ones saturate and miss the table.
                let level = (k / z + 0.5) as i32 as usize;
                table.get(level).copied().unwrap_or(0)
            }
            None => {
                if z < self.min_m || z > self.max_m {
                    return 0;
                }
                let r = z * self.scale + 0.5;
                if (1.0..=u16::MAX as f32).contains(&r) {
                    r as u16
                } else {
                    0
                }
            }
        }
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
