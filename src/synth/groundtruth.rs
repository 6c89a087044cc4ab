//! Ground truth of synthetic recordings: files under `<recording>/groundtruth/`, their
//! writers and readers.
//!
//! Layout (also written as `groundtruth/README.md` by [`write_readme`]):
//!
//! - `meta.json` — [`GroundTruthMeta`]: generator, seed, motion, shape, sensor, camera,
//!   camera placement, room, mesh sizes, bone names, and one entry per frame.
//! - `rest_mesh.bin.gz` — the shaped body in its rest pose (template frame), whose vertex
//!   and triangle indices are the ground-truth index space. gzip of, little-endian:
//!   `b"DSGTMSH1"`, `V: u32`, `T: u32`, `V × [f32; 3]` vertices, `T × [u32; 3]` triangles.
//! - `frames/NNNNNN.bin.gz` — one file per frame (six-digit frame index). gzip of,
//!   little-endian, in this order:
//!
//!   | field | type | meaning |
//!   |---|---|---|
//!   | magic | `[u8; 8]` | `b"DSGTFRM1"` |
//!   | index | `u32` | frame index |
//!   | timestamp | `f64` | seconds, as in `depth.txt` |
//!   | world_to_camera | `[f32; 12]` | row-major 3×4 `[R \| t]`, `p_cam = R·p_world + t` (RDF camera) |
//!   | root_translation | `[f32; 3]` | pose root translation, metres |
//!   | B | `u32` | bone count |
//!   | rotations | `B × [f32; 4]` | local bone rotations, quaternions `(x, y, z, w)`, bone order of `meta.json` |
//!   | flags | `u32` | bit 0: vertices present, bit 1: pixel correspondence present |
//!   | V | `u32` | vertex count (0 when absent) |
//!   | vertices | `V × [f32; 3]` | posed full-mesh vertices, world frame |
//!   | width, height | `u32, u32` | image size (0, 0 when absent) |
//!   | P | `u32` | number of listed pixels |
//!   | pixel | `P × u32` | pixel index `v·width + u`, delta-coded: the first value is the first index, each further value the step from the previous index (≥ 1) |
//!   | triangle | `P × u32` | full-mesh triangle the pixel shows |
//!   | b1 | `P × u16` | barycentric weight of the triangle's 2nd vertex, ×65535 |
//!   | b2 | `P × u16` | weight of its 3rd vertex, ×65535 (`b0 = 1 − b1 − b2`) |
//!
//!   Listed pixels are exactly the valid depth pixels (non-zero) that show the body; every
//!   other pixel is background, floor, wall or invalid (`u32::MAX` in
//!   [`PixelCorrespondence::dense`]). The arrays are stored column by column, and the
//!   pixel indices as steps (mostly 1), because that compresses several times better than
//!   interleaved absolute records.

use super::binio::{bary_from_u16, bary_to_u16, gunzip, gzip, Reader, Writer};
use super::kinect::PixelCorrespondence;
use crate::camera::CameraConfig;
use crate::geom::TriMesh;
use glam::{Affine3A, Mat3, Quat, Vec3};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Magic bytes of a per-frame ground-truth file.
pub const FRAME_MAGIC: &[u8; 8] = b"DSGTFRM1";
/// Magic bytes of the rest-mesh file.
pub const MESH_MAGIC: &[u8; 8] = b"DSGTMSH1";
/// Version written to `meta.json`.
pub const FORMAT_VERSION: u32 = 1;

const FLAG_VERTICES: u32 = 1;
const FLAG_PIXELS: u32 = 2;

/// Errors reading or writing ground truth; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum GtError {
    /// The file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file's content is not what the layout says.
    #[error("{path}: {message}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What was expected.
        message: String,
    },
    /// `meta.json` is not valid.
    #[error("{path}: invalid ground-truth metadata: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The JSON error.
        source: serde_json::Error,
    },
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> GtError + '_ {
    move |source| GtError::Io {
        path: path.to_path_buf(),
        source,
    }
}

fn fmt_err(path: &Path, message: impl Into<String>) -> GtError {
    GtError::Format {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Where the camera is and what it looks at (world frame).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraPlacement {
    /// Camera centre, world frame, metres.
    pub eye: [f32; 3],
    /// The point on the optical axis it looks at.
    pub target: [f32; 3],
    /// World→camera transform, row-major 3×4 `[R | t]` (RDF camera frame).
    pub world_to_camera: [f32; 12],
}

/// One frame's entry in `meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FrameEntry {
    /// Frame index.
    pub index: u32,
    /// Timestamp, seconds (the name of its `rgb/` and `depth/` PNGs).
    pub timestamp: f64,
    /// Ground-truth file, relative to `groundtruth/`.
    pub file: String,
    /// Whether the file holds the posed vertices.
    pub vertices: bool,
    /// Whether the file holds the per-pixel correspondence.
    pub pixels: bool,
    /// Number of valid depth pixels that show the body.
    pub body_pixels: u32,
}

/// The contents of `groundtruth/meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthMeta {
    /// Always `"deformstream-synth-groundtruth"`.
    pub format: String,
    /// [`FORMAT_VERSION`].
    pub version: u32,
    /// Program and version that wrote it.
    pub generator: String,
    /// RNG seed of the sensor noise.
    pub seed: u64,
    /// Motion name or BVH file.
    pub motion: String,
    /// Shape parameters as given (`preset` or `key=value,…`).
    pub shape: String,
    /// Frames per second.
    pub fps: f32,
    /// Sensor preset name.
    pub sensor: String,
    /// Intrinsics and depth units (same as `camera.toml`).
    pub camera: CameraConfig,
    /// Camera placement of frame 0 (a camera that follows the subject moves from there; each
    /// frame's file holds its own `world_to_camera`).
    pub placement: CameraPlacement,
    /// Floor drawn at world y = 0.
    pub floor: bool,
    /// World z of the back wall, when drawn.
    pub back_wall_z: Option<f32>,
    /// Vertices of the full mesh (the ground-truth index space).
    pub vertex_count: u32,
    /// Triangles of the full mesh.
    pub triangle_count: u32,
    /// Bone names, in the order of the per-frame rotations.
    pub bones: Vec<String>,
    /// Posed vertices and pixel correspondence are stored every this many frames
    /// (pose and camera on every frame).
    pub dense_every: u32,
    /// One entry per frame, in order.
    pub frames: Vec<FrameEntry>,
    /// Several people rendered together ([`super::crowd`]): each one's part of the full
    /// mesh, motion and shape. Empty for one person. The pose parameters of the frames are
    /// the first person's.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub people: Vec<PersonMeta>,
}

/// One person of a several-people recording.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PersonMeta {
    /// First vertex of the person in the full mesh.
    pub vertex_start: u32,
    /// Vertices of the person (one body).
    pub vertex_count: u32,
    /// Motion name or BVH file.
    pub motion: String,
    /// Shape as given.
    pub shape: String,
}

impl GroundTruthMeta {
    /// The person vertex `v` of the full mesh belongs to, with its index in that person's
    /// body; `(0, v)` for a one-person recording.
    pub fn person_of(&self, v: u32) -> Option<(usize, u32)> {
        if self.people.is_empty() {
            return (v < self.vertex_count).then_some((0, v));
        }
        self.people.iter().enumerate().find_map(|(k, p)| {
            (v >= p.vertex_start && v < p.vertex_start + p.vertex_count)
                .then(|| (k, v - p.vertex_start))
        })
    }
}

/// The ground truth of one frame.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameGroundTruth {
    /// Frame index.
    pub index: u32,
    /// Timestamp, seconds.
    pub timestamp: f64,
    /// World→camera transform (RDF camera frame).
    pub world_to_camera: Affine3A,
    /// Pose root translation, metres.
    pub root_translation: Vec3,
    /// Local bone rotations, in the bone order of [`GroundTruthMeta::bones`].
    pub rotations: Vec<Quat>,
    /// Posed full-mesh vertices, world frame (absent on frames between `dense_every`).
    pub vertices: Option<Vec<Vec3>>,
    /// Which triangle and barycentric point each valid body pixel shows.
    pub correspondence: Option<PixelCorrespondence>,
}

/// `<recording>/groundtruth`.
pub fn groundtruth_dir(recording: &Path) -> PathBuf {
    recording.join("groundtruth")
}

/// File name of frame `index` relative to `groundtruth/`.
pub fn frame_file_name(index: u32) -> String {
    format!("frames/{index:06}.bin.gz")
}

/// Row-major 3×4 `[R | t]` of an affine transform.
pub fn affine_to_rows(a: &Affine3A) -> [f32; 12] {
    let m = Mat3::from(a.matrix3);
    let t = a.translation;
    let r = |i: usize| m.row(i);
    let (r0, r1, r2) = (r(0), r(1), r(2));
    [
        r0.x, r0.y, r0.z, t.x, r1.x, r1.y, r1.z, t.y, r2.x, r2.y, r2.z, t.z,
    ]
}

/// Inverse of [`affine_to_rows`].
pub fn affine_from_rows(m: &[f32; 12]) -> Affine3A {
    let rot = Mat3::from_cols_array(&[m[0], m[4], m[8], m[1], m[5], m[9], m[2], m[6], m[10]]);
    Affine3A::from_mat3_translation(rot, Vec3::new(m[3], m[7], m[11]))
}

/// Serialises a frame's ground truth (uncompressed; see the module docs for the layout).
pub fn encode_frame_gt(gt: &FrameGroundTruth) -> Vec<u8> {
    let mut w = Writer::default();
    w.bytes(FRAME_MAGIC);
    w.u32(gt.index);
    w.f64(gt.timestamp);
    for v in affine_to_rows(&gt.world_to_camera) {
        w.f32(v);
    }
    w.vec3(gt.root_translation);
    w.u32(gt.rotations.len() as u32);
    for &q in &gt.rotations {
        w.quat(q);
    }
    let flags = if gt.vertices.is_some() {
        FLAG_VERTICES
    } else {
        0
    } | if gt.correspondence.is_some() {
        FLAG_PIXELS
    } else {
        0
    };
    w.u32(flags);
    let verts = gt.vertices.as_deref().unwrap_or(&[]);
    w.u32(verts.len() as u32);
    for &v in verts {
        w.vec3(v);
    }
    match &gt.correspondence {
        Some(c) => {
            w.u32(c.width);
            w.u32(c.height);
            w.u32(c.pixels.len() as u32);
            let mut prev = 0;
            for &p in &c.pixels {
                w.u32(p.wrapping_sub(prev));
                prev = p;
            }
            c.triangles.iter().for_each(|&t| w.u32(t));
            c.bary.iter().for_each(|b| w.u16(bary_to_u16(b[0])));
            c.bary.iter().for_each(|b| w.u16(bary_to_u16(b[1])));
        }
        None => {
            w.u32(0);
            w.u32(0);
            w.u32(0);
        }
    }
    w.buf
}

/// Parses a frame's ground truth; `path` only names the source in errors.
pub fn decode_frame_gt(data: &[u8], path: &Path) -> Result<FrameGroundTruth, GtError> {
    decode_frame(data).map_err(|m| fmt_err(path, m))
}

fn decode_frame(data: &[u8]) -> Result<FrameGroundTruth, String> {
    let mut r = Reader::new(data);
    if r.take(8, "magic")? != FRAME_MAGIC {
        return Err("not a deformstream ground-truth frame (expected magic DSGTFRM1)".into());
    }
    let index = r.u32("frame index")?;
    let timestamp = r.f64("timestamp")?;
    let mut rows = [0f32; 12];
    for v in &mut rows {
        *v = r.f32("world_to_camera")?;
    }
    let root_translation = r.vec3("root translation")?;
    let bones = r.u32("bone count")? as usize;
    r.check_count(bones, 16, "rotations")?;
    let rotations = (0..bones)
        .map(|_| r.quat("rotation"))
        .collect::<Result<Vec<_>, _>>()?;
    let flags = r.u32("flags")?;
    let nv = r.u32("vertex count")? as usize;
    r.check_count(nv, 12, "vertices")?;
    let verts = (0..nv)
        .map(|_| r.vec3("vertex"))
        .collect::<Result<Vec<_>, _>>()?;
    let width = r.u32("width")?;
    let height = r.u32("height")?;
    let np = r.u32("pixel count")? as usize;
    r.check_count(np, 12, "pixel correspondence")?;
    let mut c = PixelCorrespondence {
        width,
        height,
        ..Default::default()
    };
    let mut prev: Option<u32> = None;
    c.pixels = Vec::with_capacity(np);
    for _ in 0..np {
        let step = r.u32("pixel")?;
        let p = match prev {
            None => step,
            Some(q) if step >= 1 => q
                .checked_add(step)
                .ok_or_else(|| "pixel index overflows u32".to_string())?,
            Some(_) => return Err("pixel indices are not strictly ascending".into()),
        };
        c.pixels.push(p);
        prev = Some(p);
    }
    c.triangles = (0..np)
        .map(|_| r.u32("triangle"))
        .collect::<Result<_, _>>()?;
    let b1: Vec<u16> = (0..np).map(|_| r.u16("b1")).collect::<Result<_, _>>()?;
    let b2: Vec<u16> = (0..np).map(|_| r.u16("b2")).collect::<Result<_, _>>()?;
    c.bary = b1
        .iter()
        .zip(&b2)
        .map(|(&a, &b)| [bary_from_u16(a), bary_from_u16(b)])
        .collect();
    // Non-finite numbers or barycentrics outside the triangle would score silently wrong.
    if !timestamp.is_finite() || rows.iter().any(|v| !v.is_finite()) {
        return Err("non-finite timestamp or world_to_camera".into());
    }
    if !root_translation.is_finite() || rotations.iter().any(|q| !q.is_finite()) {
        return Err("non-finite root translation or bone rotation".into());
    }
    if let Some(i) = verts.iter().position(|v| !v.is_finite()) {
        return Err(format!("vertex {i} is not finite"));
    }
    // b0 = 1 − b1 − b2 ≥ 0, up to the 16-bit quantisation of b1 and b2.
    if let Some(i) = c
        .bary
        .iter()
        .position(|b| b[0] + b[1] > 1.0 + 2.0 / 65535.0)
    {
        return Err(format!(
            "pixel correspondence {i}: barycentric weights b1 {} + b2 {} exceed 1",
            c.bary[i][0], c.bary[i][1]
        ));
    }
    let n_px = width as u64 * height as u64;
    if let Some(&bad) = c.pixels.iter().find(|&&p| p as u64 >= n_px) {
        return Err(format!(
            "pixel index {bad} outside the {width}×{height} image"
        ));
    }
    if !r.finished() {
        return Err("trailing bytes after the pixel correspondence".into());
    }
    Ok(FrameGroundTruth {
        index,
        timestamp,
        world_to_camera: affine_from_rows(&rows),
        root_translation,
        rotations,
        vertices: (flags & FLAG_VERTICES != 0).then_some(verts),
        correspondence: (flags & FLAG_PIXELS != 0).then_some(c),
    })
}

/// Writes `groundtruth/frames/NNNNNN.bin.gz` for `gt` under `recording`.
pub fn write_frame_gt(recording: &Path, gt: &FrameGroundTruth) -> Result<(), GtError> {
    let path = groundtruth_dir(recording).join(frame_file_name(gt.index));
    write_gz(&path, &encode_frame_gt(gt))
}

/// Reads the ground truth of frame `index` of the recording at `recording` (the folder
/// that holds `groundtruth/`).
pub fn read_frame_gt(recording: &Path, index: u32) -> Result<FrameGroundTruth, GtError> {
    let path = groundtruth_dir(recording).join(frame_file_name(index));
    let gt = decode_frame_gt(&read_gz(&path)?, &path)?;
    if gt.index != index {
        return Err(fmt_err(
            &path,
            format!("holds frame {}, expected {index}", gt.index),
        ));
    }
    Ok(gt)
}

/// Writes `groundtruth/meta.json`.
pub fn write_meta(recording: &Path, meta: &GroundTruthMeta) -> Result<(), GtError> {
    let path = groundtruth_dir(recording).join("meta.json");
    let json = serde_json::to_string_pretty(meta).map_err(|source| GtError::Json {
        path: path.clone(),
        source,
    })?;
    write_file(&path, json.as_bytes())
}

/// Reads `groundtruth/meta.json`.
pub fn read_meta(recording: &Path) -> Result<GroundTruthMeta, GtError> {
    let path = groundtruth_dir(recording).join("meta.json");
    let text = std::fs::read(&path).map_err(io_err(&path))?;
    let meta: GroundTruthMeta = serde_json::from_slice(&text).map_err(|source| GtError::Json {
        path: path.clone(),
        source,
    })?;
    if meta.format != "deformstream-synth-groundtruth" || meta.version != FORMAT_VERSION {
        return Err(fmt_err(
            &path,
            format!(
                "expected format deformstream-synth-groundtruth version {FORMAT_VERSION}, got {} version {}",
                meta.format, meta.version
            ),
        ));
    }
    Ok(meta)
}

/// Serialises a mesh in the rest-mesh layout (uncompressed).
pub fn encode_mesh(mesh: &TriMesh) -> Vec<u8> {
    let mut w = Writer::default();
    w.bytes(MESH_MAGIC);
    w.u32(mesh.vertices.len() as u32);
    w.u32(mesh.triangles.len() as u32);
    mesh.vertices.iter().for_each(|&v| w.vec3(v));
    for t in &mesh.triangles {
        t.iter().for_each(|&i| w.u32(i));
    }
    w.buf
}

/// Parses the rest-mesh layout, checking every triangle index.
pub fn decode_mesh(data: &[u8], path: &Path) -> Result<TriMesh, GtError> {
    let parse = || -> Result<TriMesh, String> {
        let mut r = Reader::new(data);
        if r.take(8, "magic")? != MESH_MAGIC {
            return Err("not a deformstream mesh (expected magic DSGTMSH1)".into());
        }
        let nv = r.u32("vertex count")? as usize;
        let nt = r.u32("triangle count")? as usize;
        r.check_count(nv, 12, "vertices")?;
        let vertices = (0..nv)
            .map(|_| r.vec3("vertex"))
            .collect::<Result<Vec<_>, _>>()?;
        r.check_count(nt, 12, "triangles")?;
        let mut triangles = Vec::with_capacity(nt);
        for t in 0..nt {
            let tri = [r.u32("triangle")?, r.u32("triangle")?, r.u32("triangle")?];
            if let Some(&v) = tri.iter().find(|&&v| v as usize >= nv) {
                return Err(format!("triangle {t} names vertex {v} of {nv}"));
            }
            triangles.push(tri);
        }
        Ok(TriMesh {
            vertices,
            triangles,
        })
    };
    parse().map_err(|m| fmt_err(path, m))
}

/// Writes `groundtruth/rest_mesh.bin.gz`.
pub fn write_rest_mesh(recording: &Path, mesh: &TriMesh) -> Result<(), GtError> {
    write_gz(
        &groundtruth_dir(recording).join("rest_mesh.bin.gz"),
        &encode_mesh(mesh),
    )
}

/// Reads `groundtruth/rest_mesh.bin.gz`: the body whose indices the ground truth uses.
pub fn read_rest_mesh(recording: &Path) -> Result<TriMesh, GtError> {
    let path = groundtruth_dir(recording).join("rest_mesh.bin.gz");
    decode_mesh(&read_gz(&path)?, &path)
}

/// Writes `groundtruth/README.md`, the human-readable description of this layout.
pub fn write_readme(recording: &Path) -> Result<(), GtError> {
    write_file(
        &groundtruth_dir(recording).join("README.md"),
        README.as_bytes(),
    )
}

/// The text of `groundtruth/README.md`.
pub const README: &str = "# Ground truth of a deformstream synthetic recording

Written by `deformstream synth`; read with `deformstream::synth::groundtruth::{read_meta,
read_frame_gt, read_rest_mesh}`. All binary files are gzip-compressed, little-endian.
World frame = template frame: metres, Y up, the body facing +Z, its left on +X, feet on y = 0.
Camera frame: RDF (x right, y down, z forward), pinhole of `camera.toml`.

## meta.json
Generator, seed, motion, shape, sensor preset, camera intrinsics, camera placement (eye,
target, world_to_camera as row-major 3x4 [R|t] with p_cam = R p_world + t), room (floor at
y = 0, optional back wall z), full-mesh vertex/triangle counts, bone names (order of the
per-frame rotations), `dense_every`, and per frame: index, timestamp, file, whether posed
vertices / pixel correspondence are present, and the number of valid body pixels.

## rest_mesh.bin.gz
The shaped body in its rest pose; its vertex and triangle indices are the ground-truth index
space. `b\"DSGTMSH1\"`, V: u32, T: u32, V x [f32;3] vertices, T x [u32;3] triangles (CCW).

## frames/NNNNNN.bin.gz (one per frame, six-digit index)
| field | type | meaning |
|---|---|---|
| magic | [u8;8] | `DSGTFRM1` |
| index | u32 | frame index |
| timestamp | f64 | seconds, as in depth.txt |
| world_to_camera | [f32;12] | row-major 3x4 [R|t] |
| root_translation | [f32;3] | pose root translation (m) |
| B | u32 | bone count |
| rotations | B x [f32;4] | local bone rotations, quaternion (x,y,z,w) |
| flags | u32 | bit 0: vertices present, bit 1: pixel correspondence present |
| V | u32 | vertex count (0 if absent) |
| vertices | V x [f32;3] | posed full-mesh vertices, world frame |
| width, height | u32, u32 | image size (0,0 if absent) |
| P | u32 | listed pixels |
| pixel | P x u32 | pixel index v*width+u, delta-coded: first index, then steps (>= 1) |
| triangle | P x u32 | full-mesh triangle shown |
| b1 | P x u16 | barycentric weight of the triangle's 2nd vertex x 65535 |
| b2 | P x u16 | weight of its 3rd vertex x 65535; b0 = 1 - b1 - b2 |

Listed pixels are exactly the valid (non-zero) depth pixels that show the body. All other
pixels show background, floor or wall, or are invalid: triangle u32::MAX (4294967295) in the
dense form. The surface point a pixel shows is b0 A + b1 B + b2 C of its triangle's posed
vertices; the same weights on `rest_mesh` give its rest-pose (template) position.
";

fn write_file(path: &Path, data: &[u8]) -> Result<(), GtError> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    }
    std::fs::write(path, data).map_err(io_err(path))
}

pub(crate) fn write_gz(path: &Path, data: &[u8]) -> Result<(), GtError> {
    let gz = gzip(data).map_err(io_err(path))?;
    write_file(path, &gz)
}

pub(crate) fn read_gz(path: &Path) -> Result<Vec<u8>, GtError> {
    let raw = std::fs::read(path).map_err(io_err(path))?;
    gunzip(&raw).map_err(|e| fmt_err(path, format!("not valid gzip data: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> FrameGroundTruth {
        FrameGroundTruth {
            index: 7,
            timestamp: 0.233333,
            world_to_camera: super::super::look_at(Vec3::new(0.1, 1.2, 2.0), Vec3::Y).unwrap(),
            root_translation: Vec3::new(0.0, 0.9, 0.1),
            rotations: vec![Quat::IDENTITY, Quat::from_rotation_y(0.3)],
            vertices: Some(vec![Vec3::X, Vec3::Y]),
            correspondence: Some(PixelCorrespondence {
                width: 4,
                height: 3,
                pixels: vec![1, 5, 11],
                triangles: vec![0, 3, 2],
                bary: vec![[0.25, 0.5], [0.0, 1.0], [0.1, 0.2]],
            }),
        }
    }

    fn gt_with_pixels(pixels: Vec<u32>) -> FrameGroundTruth {
        let n = pixels.len();
        let mut gt = sample();
        gt.correspondence = Some(PixelCorrespondence {
            width: 4,
            height: 3,
            pixels,
            triangles: vec![0; n],
            bary: vec![[0.0; 2]; n],
        });
        gt
    }

    #[test]
    fn frame_round_trips_and_truncation_is_reported() {
        let gt = sample();
        let bytes = encode_frame_gt(&gt);
        let back = decode_frame_gt(&bytes, Path::new("x")).unwrap();
        assert_eq!(back.index, gt.index);
        assert_eq!(back.rotations, gt.rotations);
        assert_eq!(back.vertices, gt.vertices);
        let (c0, c1) = (gt.correspondence.unwrap(), back.correspondence.unwrap());
        assert_eq!(c1.pixels, c0.pixels);
        assert_eq!(c1.triangles, c0.triangles);
        for (a, b) in c0.bary.iter().zip(&c1.bary) {
            assert!((a[0] - b[0]).abs() < 1e-4 && (a[1] - b[1]).abs() < 1e-4);
        }
        let p = Vec3::new(0.3, 1.1, -0.2);
        let d = gt.world_to_camera.transform_point3(p) - back.world_to_camera.transform_point3(p);
        assert!(d.length() < 1e-6);
        for cut in [0, 5, 30, bytes.len() - 1] {
            let e = decode_frame_gt(&bytes[..cut], Path::new("f.bin")).unwrap_err();
            assert!(e.to_string().starts_with("f.bin: "), "{e}");
        }
        let mut bad = bytes.clone();
        bad[0] = b'X';
        assert!(decode_frame_gt(&bad, Path::new("f")).is_err());
        // Pixel steps of 0 would list a pixel twice: rejected.
        let mut twice = gt_with_pixels(vec![3, 3]);
        let e = decode_frame_gt(&encode_frame_gt(&twice), Path::new("f")).unwrap_err();
        assert!(e.to_string().contains("ascending"), "{e}");
        twice.correspondence = None;
        assert!(decode_frame_gt(&encode_frame_gt(&twice), Path::new("f")).is_ok());
    }

    #[test]
    fn non_finite_poses_and_barycentrics_outside_the_triangle_are_rejected() {
        let decode = |gt: &FrameGroundTruth| {
            decode_frame_gt(&encode_frame_gt(gt), Path::new("f.bin"))
                .map(|_| ())
                .map_err(|e| e.to_string())
        };
        assert_eq!(decode(&sample()), Ok(()));
        let mut gt = sample();
        gt.root_translation.y = f32::NAN;
        assert!(decode(&gt).unwrap_err().contains("root translation"));
        let mut gt = sample();
        gt.rotations[1] = Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0);
        assert!(decode(&gt).unwrap_err().contains("bone rotation"));
        let mut gt = sample();
        gt.vertices.as_mut().unwrap()[1].x = f32::INFINITY;
        assert!(decode(&gt).unwrap_err().contains("vertex 1"));
        let mut gt = sample();
        gt.correspondence.as_mut().unwrap().bary[2] = [0.8, 0.7];
        let e = decode(&gt).unwrap_err();
        assert!(
            e.starts_with("f.bin: ") && e.contains("correspondence 2"),
            "{e}"
        );
    }

    #[test]
    fn mesh_round_trips_and_bad_indices_are_rejected() {
        let m = TriMesh {
            vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            triangles: vec![[0, 1, 2]],
        };
        let bytes = encode_mesh(&m);
        assert_eq!(decode_mesh(&bytes, Path::new("m")).unwrap(), m);
        let bad = TriMesh {
            triangles: vec![[0, 1, 3]],
            ..m
        };
        let e = decode_mesh(&encode_mesh(&bad), Path::new("m")).unwrap_err();
        assert!(e.to_string().contains("vertex 3"), "{e}");
    }
}
