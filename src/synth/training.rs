//! Training set of posed bodies for the latent prior (docs/design.md §4): full surfaces and
//! single-view partial scans from the virtual Kinect, with correspondences.
//!
//! Layout of a training-set folder (also written as its `README.md`):
//!
//! - `meta.json` — [`TrainingMeta`]: generator, seed, sensor, counts, and one entry per sample.
//! - `samples/NNNNNN.bin.gz` — one [`TrainingSample`] per file; gzip of, little-endian:
//!
//!   | field | type | meaning |
//!   |---|---|---|
//!   | magic | `[u8; 8]` | `b"DSTRAIN1"` |
//!   | index | `u32` | sample index |
//!   | shape | `u32` length + UTF-8 | shape settings, `key=value,…` |
//!   | source | `u32` length + UTF-8 | pose source, `motion#frame` or `file.bvh#frame` |
//!   | yaw | `f32` | rotation of the posed body about world +Y, radians |
//!   | world_to_camera | `[f32; 12]` | camera of the partial scan, row-major 3×4 `[R \| t]` |
//!   | full | point set | samples of the whole posed surface |
//!   | partial | point set | back-projected virtual-Kinect depth pixels of the body |
//!   | M | `u32` | template vertex count |
//!   | template_vertices | `M × [f32; 3]` | posed positions of the template's vertices |
//!
//!   A point set is `N: u32`, then `N × [f32; 3]` points (world frame: Y up, body posed and
//!   rotated by `yaw`), `N × u32` full-mesh triangles, `N × u16` b1 and `N × u16` b2
//!   (barycentric weights of the triangle's 2nd and 3rd vertex ×65535), `N × u32` template
//!   vertices (the template vertex the triangle's dominant vertex maps to), `N × u32` pixel
//!   indices (`v·width + u` of the scan; `u32::MAX` for full-surface samples).
//!
//! Full-surface points lie exactly on the posed mesh; partial-scan points carry the sensor's
//! noise, their triangle/barycentrics name the surface point the pixel shows.

use super::binio::{bary_from_u16, bary_to_u16, gzip, Reader, Writer};
use super::groundtruth::{affine_from_rows, affine_to_rows, read_gz, GtError};
use crate::camera::CameraConfig;
use crate::geom::TriMesh;
use glam::{Affine3A, Vec3};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Magic bytes of a training sample file.
pub const SAMPLE_MAGIC: &[u8; 8] = b"DSTRAIN1";
/// Version written to `meta.json`.
pub const TRAINING_FORMAT_VERSION: u32 = 1;

/// Points with their correspondence to the full mesh and the template.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointSet {
    /// Positions, world frame.
    pub points: Vec<Vec3>,
    /// Full-mesh triangle of each point.
    pub triangles: Vec<u32>,
    /// Barycentric weights `(b1, b2)` in that triangle (`b0 = 1 − b1 − b2`).
    pub bary: Vec<[f32; 2]>,
    /// Corresponding template vertex.
    pub template_vertex: Vec<u32>,
    /// Source pixel (`v·width + u`) for scan points, `u32::MAX` for surface samples.
    pub pixels: Vec<u32>,
}

impl PointSet {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    fn push(&mut self, p: Vec3, tri: u32, bary: [f32; 2], template_vertex: u32, pixel: u32) {
        self.points.push(p);
        self.triangles.push(tri);
        self.bary.push(bary);
        self.template_vertex.push(template_vertex);
        self.pixels.push(pixel);
    }
}

/// One training shape.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainingSample {
    /// Sample index.
    pub index: u32,
    /// Shape settings (`key=value,…`).
    pub shape: String,
    /// Pose source (`motion#frame`).
    pub source: String,
    /// Rotation of the posed body about world +Y, radians.
    pub yaw: f32,
    /// Camera of the partial scan (RDF).
    pub world_to_camera: Affine3A,
    /// Samples of the whole surface.
    pub full: PointSet,
    /// Back-projected depth pixels of one view.
    pub partial: PointSet,
    /// Posed positions of the template's vertices, world frame.
    pub template_vertices: Vec<Vec3>,
}

/// One sample's entry in `meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SampleEntry {
    /// Sample index.
    pub index: u32,
    /// File, relative to the training-set folder.
    pub file: String,
    /// Shape settings.
    pub shape: String,
    /// Pose source.
    pub source: String,
    /// Full-surface points.
    pub full_points: u32,
    /// Partial-scan points.
    pub partial_points: u32,
}

/// The contents of a training set's `meta.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingMeta {
    /// Always `"deformstream-synth-training"`.
    pub format: String,
    /// [`TRAINING_FORMAT_VERSION`].
    pub version: u32,
    /// Program and version that wrote it.
    pub generator: String,
    /// Seed of the whole set.
    pub seed: u64,
    /// Sensor preset of the partial scans.
    pub sensor: String,
    /// Its intrinsics.
    pub camera: CameraConfig,
    /// Full-mesh vertex count.
    pub vertex_count: u32,
    /// Full-mesh triangle count.
    pub triangle_count: u32,
    /// Template vertex count.
    pub template_vertex_count: u32,
    /// Full-surface points per sample.
    pub full_points: u32,
    /// Largest partial-scan point count per sample.
    pub partial_points: u32,
    /// Pose sources used (motion names and BVH files).
    pub pose_sources: Vec<String>,
    /// One entry per sample.
    pub samples: Vec<SampleEntry>,
}

/// File name of sample `index`, relative to the training-set folder.
pub fn sample_file_name(index: u32) -> String {
    format!("samples/{index:06}.bin.gz")
}

fn write_points(w: &mut Writer, s: &PointSet) {
    w.u32(s.len() as u32);
    s.points.iter().for_each(|&p| w.vec3(p));
    s.triangles.iter().for_each(|&t| w.u32(t));
    s.bary.iter().for_each(|b| w.u16(bary_to_u16(b[0])));
    s.bary.iter().for_each(|b| w.u16(bary_to_u16(b[1])));
    s.template_vertex.iter().for_each(|&t| w.u32(t));
    s.pixels.iter().for_each(|&p| w.u32(p));
}

fn read_points(r: &mut Reader<'_>, what: &str) -> Result<PointSet, String> {
    let n = r.u32(what)? as usize;
    r.check_count(n, 28, what)?;
    let points = (0..n)
        .map(|_| r.vec3(what))
        .collect::<Result<Vec<_>, _>>()?;
    let triangles = (0..n).map(|_| r.u32(what)).collect::<Result<Vec<_>, _>>()?;
    let b1 = (0..n).map(|_| r.u16(what)).collect::<Result<Vec<_>, _>>()?;
    let b2 = (0..n).map(|_| r.u16(what)).collect::<Result<Vec<_>, _>>()?;
    let template_vertex = (0..n).map(|_| r.u32(what)).collect::<Result<Vec<_>, _>>()?;
    let pixels = (0..n).map(|_| r.u32(what)).collect::<Result<Vec<_>, _>>()?;
    Ok(PointSet {
        points,
        triangles,
        bary: b1
            .iter()
            .zip(&b2)
            .map(|(&a, &b)| [bary_from_u16(a), bary_from_u16(b)])
            .collect(),
        template_vertex,
        pixels,
    })
}

/// Serialises a sample (uncompressed; layout in the module docs).
pub fn encode_sample(s: &TrainingSample) -> Vec<u8> {
    let mut w = Writer::default();
    w.bytes(SAMPLE_MAGIC);
    w.u32(s.index);
    w.string(&s.shape);
    w.string(&s.source);
    w.f32(s.yaw);
    for v in affine_to_rows(&s.world_to_camera) {
        w.f32(v);
    }
    write_points(&mut w, &s.full);
    write_points(&mut w, &s.partial);
    w.u32(s.template_vertices.len() as u32);
    s.template_vertices.iter().for_each(|&v| w.vec3(v));
    w.buf
}

/// Parses a sample; `path` only names the source in errors.
pub fn decode_sample(data: &[u8], path: &Path) -> Result<TrainingSample, GtError> {
    let parse = || -> Result<TrainingSample, String> {
        let mut r = Reader::new(data);
        if r.take(8, "magic")? != SAMPLE_MAGIC {
            return Err("not a deformstream training sample (expected magic DSTRAIN1)".into());
        }
        let index = r.u32("index")?;
        let shape = r.string("shape")?;
        let source = r.string("source")?;
        let yaw = r.f32("yaw")?;
        let mut rows = [0f32; 12];
        for v in &mut rows {
            *v = r.f32("world_to_camera")?;
        }
        let full = read_points(&mut r, "full-surface points")?;
        let partial = read_points(&mut r, "partial-scan points")?;
        let m = r.u32("template vertex count")? as usize;
        r.check_count(m, 12, "template vertices")?;
        let template_vertices = (0..m)
            .map(|_| r.vec3("template vertex"))
            .collect::<Result<Vec<_>, _>>()?;
        if !r.finished() {
            return Err("trailing bytes after the template vertices".into());
        }
        Ok(TrainingSample {
            index,
            shape,
            source,
            yaw,
            world_to_camera: affine_from_rows(&rows),
            full,
            partial,
            template_vertices,
        })
    };
    parse().map_err(|message| GtError::Format {
        path: path.to_path_buf(),
        message,
    })
}

/// Writes `samples/NNNNNN.bin.gz` under the training-set folder `dir`.
pub fn write_sample(dir: &Path, s: &TrainingSample) -> Result<(), GtError> {
    let path = dir.join(sample_file_name(s.index));
    let io = |source| GtError::Io {
        path: path.clone(),
        source,
    };
    let gz = gzip(&encode_sample(s)).map_err(io)?;
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    std::fs::write(&path, gz).map_err(io)
}

/// Reads sample `index` of the training set in `dir`.
pub fn read_sample(dir: &Path, index: u32) -> Result<TrainingSample, GtError> {
    let path = dir.join(sample_file_name(index));
    let s = decode_sample(&read_gz(&path)?, &path)?;
    if s.index != index {
        return Err(GtError::Format {
            path,
            message: format!("holds sample {}, expected {index}", s.index),
        });
    }
    Ok(s)
}

/// Writes the training set's `meta.json` and `README.md`.
pub fn write_training_meta(dir: &Path, meta: &TrainingMeta) -> Result<(), GtError> {
    let path = dir.join("meta.json");
    let json = serde_json::to_string_pretty(meta).map_err(|source| GtError::Json {
        path: path.clone(),
        source,
    })?;
    std::fs::write(&path, json).map_err(|source| GtError::Io {
        path: path.clone(),
        source,
    })?;
    let readme = dir.join("README.md");
    std::fs::write(&readme, TRAINING_README).map_err(|source| GtError::Io {
        path: readme,
        source,
    })
}

/// Reads a training set's `meta.json`.
pub fn read_training_meta(dir: &Path) -> Result<TrainingMeta, GtError> {
    let path = dir.join("meta.json");
    let text = std::fs::read(&path).map_err(|source| GtError::Io {
        path: path.clone(),
        source,
    })?;
    let meta: TrainingMeta = serde_json::from_slice(&text).map_err(|source| GtError::Json {
        path: path.clone(),
        source,
    })?;
    if meta.format != "deformstream-synth-training" || meta.version != TRAINING_FORMAT_VERSION {
        return Err(GtError::Format {
            path,
            message: format!(
                "expected format deformstream-synth-training version {TRAINING_FORMAT_VERSION}, got {} version {}",
                meta.format, meta.version
            ),
        });
    }
    Ok(meta)
}

/// Reads a whole training set: its metadata and every sample, in index order.
pub fn read_training_set(dir: &Path) -> Result<(TrainingMeta, Vec<TrainingSample>), GtError> {
    let meta = read_training_meta(dir)?;
    let samples = meta
        .samples
        .iter()
        .map(|e| read_sample(dir, e.index))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((meta, samples))
}

/// Area-weighted uniform samples of a mesh's surface (`count` points): each with its triangle
/// and barycentrics. `template_of` maps a full-mesh vertex to its template vertex.
/// Fails (returns `None`) for a mesh without area.
pub fn sample_surface<R: Rng>(
    mesh: &TriMesh,
    count: usize,
    template_of: &dyn Fn(u32) -> u32,
    rng: &mut R,
) -> Option<PointSet> {
    let mut cdf = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|i| mesh.vertices.get(i as usize).copied().unwrap_or(Vec3::ZERO));
        total += 0.5 * (b - a).cross(c - a).length() as f64;
        cdf.push(total);
    }
    if total <= 0.0 || total.is_nan() {
        return None;
    }
    let mut out = PointSet::default();
    for _ in 0..count {
        let r = rng.random::<f64>() * total;
        let k = cdf.partition_point(|&c| c <= r).min(cdf.len() - 1);
        let t = mesh.triangles[k];
        // Uniform point in a triangle: b = (1 − √s)·A + √s(1 − r)·B + √s·r·C.
        let (s, q): (f32, f32) = (rng.random(), rng.random());
        let sq = s.sqrt();
        let (b1, b2) = (sq * (1.0 - q), sq * q);
        let [a, b, c] = t.map(|i| mesh.vertices.get(i as usize).copied().unwrap_or(Vec3::ZERO));
        let p = a * (1.0 - b1 - b2) + b * b1 + c * b2;
        let dominant = dominant_vertex(t, [b1, b2]);
        out.push(p, k as u32, [b1, b2], template_of(dominant), u32::MAX);
    }
    Some(out)
}

/// The vertex of `t` with the largest barycentric weight.
pub fn dominant_vertex(t: [u32; 3], [b1, b2]: [f32; 2]) -> u32 {
    let b0 = 1.0 - b1 - b2;
    if b0 >= b1 && b0 >= b2 {
        t[0]
    } else if b1 >= b2 {
        t[1]
    } else {
        t[2]
    }
}

/// The text of a training set's `README.md`.
pub const TRAINING_README: &str = "# deformstream synthetic training set

Written by `deformstream synth shapes`; read with
`deformstream::synth::training::{read_training_meta, read_sample, read_training_set}`.
Binary files are gzip-compressed, little-endian. World frame: metres, Y up (the template
frame, with the posed body rotated by `yaw` about +Y). Camera frame: RDF.

## meta.json
Generator, seed, sensor and intrinsics of the partial scans, full-mesh and template sizes,
points per sample, pose sources, and per sample: index, file, shape, pose source, counts.

## samples/NNNNNN.bin.gz
| field | type | meaning |
|---|---|---|
| magic | [u8;8] | `DSTRAIN1` |
| index | u32 | sample index |
| shape | u32 len + UTF-8 | shape settings key=value,... |
| source | u32 len + UTF-8 | pose source motion#frame |
| yaw | f32 | rotation about +Y (rad) |
| world_to_camera | [f32;12] | row-major 3x4 [R|t] of the partial scan's camera |
| full | point set | surface samples of the whole posed body |
| partial | point set | back-projected virtual-Kinect pixels of the body (noisy) |
| M | u32 | template vertex count |
| template_vertices | M x [f32;3] | posed template vertex positions (world frame) |

A point set: N: u32; N x [f32;3] points; N x u32 full-mesh triangles; N x u16 b1; N x u16
b2 (barycentric weights of the triangle's 2nd/3rd vertex x 65535, b0 = 1 - b1 - b2); N x u32
template vertex; N x u32 pixel index v*width+u (u32::MAX for surface samples).
";

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn surface_samples_lie_on_the_mesh_and_cover_it_by_area() {
        // Two triangles of area 0.5 and 1.0 in the z = 0 plane.
        let mesh = TriMesh {
            vertices: vec![
                Vec3::ZERO,
                Vec3::X,
                Vec3::Y,
                Vec3::new(3.0, 0.0, 0.0),
                Vec3::new(3.0, 1.0, 0.0),
            ],
            triangles: vec![[0, 1, 2], [1, 3, 4]],
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let s = sample_surface(&mesh, 4000, &|v| v * 10, &mut rng).unwrap();
        assert_eq!(s.len(), 4000);
        let second = s.triangles.iter().filter(|&&t| t == 1).count() as f32 / 4000.0;
        assert!((second - 2.0 / 3.0).abs() < 0.03, "{second}");
        for k in 0..s.len() {
            let t = mesh.triangles[s.triangles[k] as usize];
            let [b1, b2] = s.bary[k];
            let p = mesh.vertices[t[0] as usize] * (1.0 - b1 - b2)
                + mesh.vertices[t[1] as usize] * b1
                + mesh.vertices[t[2] as usize] * b2;
            assert!((p - s.points[k]).length() < 1e-5);
            assert!(b1 >= 0.0 && b2 >= 0.0 && b1 + b2 <= 1.0 + 1e-6);
            assert_eq!(s.template_vertex[k] % 10, 0);
        }
        let empty = TriMesh::default();
        assert!(sample_surface(&empty, 10, &|v| v, &mut rng).is_none());
    }

    #[test]
    fn sample_round_trips() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let mesh = TriMesh {
            vertices: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
            triangles: vec![[0, 1, 2]],
        };
        let full = sample_surface(&mesh, 50, &|v| v, &mut rng).unwrap();
        let s = TrainingSample {
            index: 3,
            shape: "gender=0.2".into(),
            source: "arms#4".into(),
            yaw: 0.5,
            world_to_camera: Affine3A::from_translation(Vec3::new(0.0, -1.0, 2.0)),
            partial: PointSet {
                pixels: vec![7; 50],
                ..full.clone()
            },
            full,
            template_vertices: vec![Vec3::ONE; 4],
        };
        let bytes = encode_sample(&s);
        let back = decode_sample(&bytes, Path::new("s")).unwrap();
        assert_eq!(back.shape, s.shape);
        assert_eq!(back.full.points, s.full.points);
        assert_eq!(back.partial.pixels, s.partial.pixels);
        assert_eq!(back.template_vertices, s.template_vertices);
        assert!(decode_sample(&bytes[..bytes.len() - 3], Path::new("s")).is_err());
    }
}
