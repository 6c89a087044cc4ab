//! PLY meshes and point clouds (ascii and binary, with or without per-vertex colour),
//! through `ply-rs-bw`.
//!
//! Reading accepts any scalar type for `x y z`, colours as `red green blue` (or
//! `r g b` / `diffuse_*`; integer 0–255 or float 0–1) and faces as `vertex_indices` or
//! `vertex_index` lists (polygons are fan-triangulated). Other elements and properties are
//! skipped. Writing produces `float x y z`, `uchar red green blue` and
//! `list uchar int vertex_indices`, binary little-endian unless asked for ascii.

use crate::frame::PointCloud;
use crate::geom::TriMesh;
use crate::io::{CloudReport, FileError};
use glam::Vec3;
use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{
    Addable, ElementDef, Encoding, Header, Ply, Property, PropertyAccess, PropertyAccessResult,
    PropertyDef, PropertyType, ScalarType,
};
use std::path::Path;

/// Payload encoding for the writers.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PlyFormat {
    /// Human-readable text.
    Ascii,
    /// `binary_little_endian` (compact, fast; the default).
    #[default]
    Binary,
}

/// Per-vertex RGB colours, one per vertex.
pub type VertexColors = Vec<[u8; 3]>;

/// Header comment that records an organised cloud's grid, so it survives a round trip.
const ORGANISED_TAG: &str = "deformstream organised";

#[derive(Default)]
struct VertexIn {
    p: [f32; 3],
    c: [u8; 3],
}

impl PropertyAccess for VertexIn {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let slot = match name {
            "x" => Slot::P(0),
            "y" => Slot::P(1),
            "z" => Slot::P(2),
            "red" | "r" | "diffuse_red" => Slot::C(0),
            "green" | "g" | "diffuse_green" => Slot::C(1),
            "blue" | "b" | "diffuse_blue" => Slot::C(2),
            _ => return PropertyAccessResult::Ignored,
        };
        match slot {
            Slot::P(i) => match property.to_f32_lossy() {
                Some(v) => self.p[i] = v,
                None => return PropertyAccessResult::UnsupportedType,
            },
            Slot::C(i) => match color_component(&property) {
                Some(v) => self.c[i] = v,
                None => return PropertyAccessResult::UnsupportedType,
            },
        }
        PropertyAccessResult::Set
    }
}

enum Slot {
    P(usize),
    C(usize),
}

/// Integer colours are 0–255; float colours 0–1 (clamped, rounded).
fn color_component(p: &Property) -> Option<u8> {
    match p {
        Property::Float(v) => Some((v.clamp(0.0, 1.0) * 255.0).round() as u8),
        Property::Double(v) => Some((v.clamp(0.0, 1.0) * 255.0).round() as u8),
        Property::UShort(v) => Some((*v).min(255) as u8),
        Property::Int(v) => Some((*v).clamp(0, 255) as u8),
        Property::UInt(v) => Some((*v).min(255) as u8),
        other => other.to_u8_color_lossy(),
    }
}

#[derive(Default)]
struct FaceIn {
    indices: Vec<u32>,
}

impl PropertyAccess for FaceIn {
    fn new() -> Self {
        Self::default()
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        match property.to_u32_list() {
            Some(v) => {
                self.indices = v;
                PropertyAccessResult::Set
            }
            None => PropertyAccessResult::UnsupportedType,
        }
    }
}

/// Reads nothing: lets the parser step over elements we do not use.
struct Skip;

impl PropertyAccess for Skip {
    fn new() -> Self {
        Skip
    }
}

/// Everything read from one PLY file.
struct PlyContent {
    points: Vec<Vec3>,
    colors: Option<Vec<[u8; 3]>>,
    faces: Vec<Vec<u32>>,
    organised: Option<(u32, u32)>,
}

fn read_ply_content(path: &Path, want_faces: bool) -> Result<PlyContent, FileError> {
    let file = std::fs::File::open(path).map_err(|e| FileError::io(path, e))?;
    let mut reader = Reader::new(std::io::BufReader::with_capacity(1 << 16, file));
    let bad = |what: &str, e: ply_rs_bw::parser::ParseError| {
        FileError::parse(path, e.line().unwrap_or(0), format!("{what}: {e}"))
    };
    let header: Header = Parser::<Skip>::new()
        .read_header(&mut reader)
        .map_err(|e| bad("invalid PLY header", e))?;
    let vertex_def = header
        .elements
        .get("vertex")
        .ok_or_else(|| FileError::format(path, "a PLY with a `vertex` element", "none"))?;
    for axis in ["x", "y", "z"] {
        if !vertex_def.properties.contains_key(axis) {
            return Err(FileError::format(
                path,
                "vertex properties x, y and z",
                format!("no `{axis}`"),
            ));
        }
    }
    let has = |names: &[&str]| names.iter().any(|n| vertex_def.properties.contains_key(*n));
    let has_color = has(&["red", "r", "diffuse_red"])
        && has(&["green", "g", "diffuse_green"])
        && has(&["blue", "b", "diffuse_blue"]);

    let mut vertices = Vec::new();
    let mut faces = Vec::new();
    let mut read_all = true;
    for (name, def) in &header.elements {
        match name.as_str() {
            "vertex" => {
                vertices = Parser::<VertexIn>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| bad("vertex data", e))?;
            }
            "face" if want_faces => {
                faces = Parser::<FaceIn>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| bad("face data", e))?;
            }
            // Nothing we need comes after the vertices unless faces are wanted.
            _ if !want_faces && !vertices.is_empty() => {
                read_all = false;
                break;
            }
            _ => {
                Parser::<Skip>::new()
                    .read_payload_for_element(&mut reader, def, &header)
                    .map_err(|e| bad(&format!("`{name}` data"), e))?;
            }
        }
    }
    // Data after the last declared element: the header's counts are wrong and points would
    // be lost without a word (trailing whitespace is tolerated).
    if read_all {
        use std::io::BufRead;
        let rest = reader
            .get_mut()
            .fill_buf()
            .map_err(|e| FileError::io(path, e))?;
        if rest.iter().any(|b| !b.is_ascii_whitespace()) {
            return Err(FileError::format(
                path,
                format!(
                    "the data of the header's elements only ({})",
                    header
                        .elements
                        .iter()
                        .map(|(n, d)| format!("{} {n}", d.count))
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
                "more data after them: the header's counts are wrong",
            ));
        }
    }
    let organised = header.comments.iter().find_map(|c| {
        let rest = c.trim().strip_prefix(ORGANISED_TAG)?;
        let (w, h) = rest.trim().split_once('x')?;
        let (w, h) = (w.trim().parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?);
        (w as usize * h as usize == vertices.len()).then_some((w, h))
    });
    let points = vertices.iter().map(|v| Vec3::from(v.p)).collect();
    let colors = has_color.then(|| vertices.iter().map(|v| v.c).collect());
    Ok(PlyContent {
        points,
        colors,
        faces: faces.into_iter().map(|f| f.indices).collect(),
        organised,
    })
}

/// Reads a PLY point cloud (faces, if any, are ignored). Points with NaN/Inf coordinates
/// are dropped unless the file records an organised grid; see [`read_cloud_report`].
pub fn read_cloud(path: &Path) -> Result<PointCloud, FileError> {
    read_cloud_report(path).map(|(cloud, _)| cloud)
}

/// Reads a PLY point cloud and reports how many points were non-finite or dropped.
/// A file with no vertices is [`FileError::Empty`].
pub fn read_cloud_report(path: &Path) -> Result<(PointCloud, CloudReport), FileError> {
    let content = read_ply_content(path, false)?;
    let declared = content.points.len();
    if declared == 0 {
        return Err(FileError::empty(path, "a PLY cloud with no vertices"));
    }
    let cloud = PointCloud {
        points: content.points,
        colors: content.colors,
        organised: content.organised,
    };
    let (cloud, report) = sanitise_cloud(cloud);
    if cloud.points.is_empty() {
        return Err(FileError::empty(
            path,
            format!("all {declared} vertices have NaN/Inf coordinates"),
        ));
    }
    Ok((cloud, report))
}

/// Reads a PLY point cloud keeping every vertex at its index in the file (non-finite ones as
/// NaN), for callers that address points by index (`densify` pairs); see
/// [`read_cloud_report`] for the count.
pub fn read_cloud_indexed(path: &Path) -> Result<(PointCloud, CloudReport), FileError> {
    let content = read_ply_content(path, false)?;
    if content.points.is_empty() {
        return Err(FileError::empty(path, "a PLY cloud with no vertices"));
    }
    let cloud = PointCloud {
        points: content.points,
        colors: content.colors,
        organised: content.organised,
    };
    Ok(sanitise(cloud, true))
}

/// Counts non-finite points; drops them from unorganised clouds and turns them into NaN in
/// organised ones (so indices stay pixel indices and "invalid" has one spelling).
pub fn sanitise_cloud(cloud: PointCloud) -> (PointCloud, CloudReport) {
    let keep_indices = cloud.organised.is_some();
    sanitise(cloud, keep_indices)
}

/// Counts non-finite points and drops them, or with `keep_indices` makes them NaN in place.
fn sanitise(mut cloud: PointCloud, keep_indices: bool) -> (PointCloud, CloudReport) {
    let declared = cloud.points.len();
    let non_finite = cloud.points.iter().filter(|p| !p.is_finite()).count();
    let mut report = CloudReport {
        declared_points: declared,
        non_finite,
        dropped: 0,
    };
    if non_finite == 0 {
        return (cloud, report);
    }
    if keep_indices {
        for p in &mut cloud.points {
            if !p.is_finite() {
                *p = Vec3::NAN;
            }
        }
    } else {
        let keep: Vec<bool> = cloud.points.iter().map(|p| p.is_finite()).collect();
        let mut k = keep.iter();
        cloud.points.retain(|_| *k.next().unwrap_or(&false));
        if let Some(colors) = &mut cloud.colors {
            let mut k = keep.iter();
            colors.retain(|_| *k.next().unwrap_or(&false));
        }
        report.dropped = non_finite;
    }
    (cloud, report)
}

/// Reads a PLY triangle mesh (polygons are fan-triangulated).
pub fn read_mesh(path: &Path) -> Result<TriMesh, FileError> {
    read_mesh_with_colors(path).map(|(mesh, _)| mesh)
}

/// Reads a PLY triangle mesh and its per-vertex colours, if it has any. Meshes cannot
/// drop vertices without renumbering faces, so a non-finite vertex is an error here.
pub fn read_mesh_with_colors(path: &Path) -> Result<(TriMesh, Option<VertexColors>), FileError> {
    let content = read_ply_content(path, true)?;
    if content.points.is_empty() {
        return Err(FileError::empty(path, "a PLY mesh with no vertices"));
    }
    let non_finite = content.points.iter().filter(|p| !p.is_finite()).count();
    if non_finite > 0 {
        return Err(FileError::format(
            path,
            "finite vertex coordinates",
            format!("{non_finite} vertices with NaN/Inf"),
        ));
    }
    let n = content.points.len();
    let mut triangles = Vec::with_capacity(content.faces.len());
    for (fi, face) in content.faces.iter().enumerate() {
        if face.len() < 3 {
            return Err(FileError::format(
                path,
                format!("face {fi} with at least 3 vertices"),
                format!("{}", face.len()),
            ));
        }
        if let Some(&bad) = face.iter().find(|&&i| i as usize >= n) {
            return Err(FileError::format(
                path,
                format!("face {fi} indices below the vertex count {n}"),
                format!("index {bad}"),
            ));
        }
        for k in 1..face.len() - 1 {
            triangles.push([face[0], face[k], face[k + 1]]);
        }
    }
    Ok((
        TriMesh {
            vertices: content.points,
            triangles,
        },
        content.colors,
    ))
}

/// One element for the writer: ply-rs-bw wants a single element type for all elements.
enum ElemOut {
    Vertex { p: [f32; 3], c: [u8; 3] },
    Face([i32; 3]),
}

impl PropertyAccess for ElemOut {
    fn new() -> Self {
        ElemOut::Vertex {
            p: [0.0; 3],
            c: [0; 3],
        }
    }

    fn get_float(&self, name: &str) -> Option<f32> {
        match (self, name) {
            (ElemOut::Vertex { p, .. }, "x") => Some(p[0]),
            (ElemOut::Vertex { p, .. }, "y") => Some(p[1]),
            (ElemOut::Vertex { p, .. }, "z") => Some(p[2]),
            _ => None,
        }
    }

    fn get_uchar(&self, name: &str) -> Option<u8> {
        match (self, name) {
            (ElemOut::Vertex { c, .. }, "red") => Some(c[0]),
            (ElemOut::Vertex { c, .. }, "green") => Some(c[1]),
            (ElemOut::Vertex { c, .. }, "blue") => Some(c[2]),
            _ => None,
        }
    }

    fn get_list_int(&self, name: &str) -> Option<&[i32]> {
        match (self, name) {
            (ElemOut::Face(idx), "vertex_indices") => Some(&idx[..]),
            _ => None,
        }
    }
}

fn write_ply(
    path: &Path,
    points: &[Vec3],
    colors: Option<&[[u8; 3]]>,
    triangles: &[[u32; 3]],
    organised: Option<(u32, u32)>,
    format: PlyFormat,
) -> Result<(), FileError> {
    if let Some(c) = colors {
        if c.len() != points.len() {
            return Err(FileError::format(
                path,
                format!("{} vertex colours (one per vertex)", points.len()),
                format!("{}", c.len()),
            ));
        }
    }
    // ply-rs-bw's ascii grammar has no spelling for NaN/Inf, so such a file could not be
    // read back: refuse it here rather than write something unreadable.
    if format == PlyFormat::Ascii {
        if let Some(i) = points.iter().position(|p| !p.is_finite()) {
            return Err(FileError::format(
                path,
                "finite coordinates for an ascii PLY (write binary to keep NaN points)",
                format!("point {i} = {}", points[i]),
            ));
        }
    }
    let mut ply = Ply::<ElemOut>::new();
    ply.header.encoding = match format {
        PlyFormat::Ascii => Encoding::Ascii,
        PlyFormat::Binary => Encoding::BinaryLittleEndian,
    };
    ply.header.comments.push("written by deformstream".into());
    if let Some((w, h)) = organised {
        ply.header.comments.push(format!("{ORGANISED_TAG} {w}x{h}"));
    }
    let mut vertex = ElementDef::new("vertex".into());
    for axis in ["x", "y", "z"] {
        vertex.properties.add(PropertyDef::new(
            axis.into(),
            PropertyType::Scalar(ScalarType::Float),
        ));
    }
    if colors.is_some() {
        for ch in ["red", "green", "blue"] {
            vertex.properties.add(PropertyDef::new(
                ch.into(),
                PropertyType::Scalar(ScalarType::UChar),
            ));
        }
    }
    ply.header.elements.add(vertex);
    let verts: Vec<ElemOut> = points
        .iter()
        .enumerate()
        .map(|(i, p)| ElemOut::Vertex {
            p: p.to_array(),
            c: colors.and_then(|c| c.get(i)).copied().unwrap_or([0; 3]),
        })
        .collect();
    ply.payload.insert("vertex".into(), verts);
    if !triangles.is_empty() {
        let n = points.len();
        if let Some(t) = triangles
            .iter()
            .find(|t| t.iter().any(|&i| i as usize >= n))
        {
            return Err(FileError::format(
                path,
                format!("triangle indices below the vertex count {n}"),
                format!("{t:?}"),
            ));
        }
        if n > i32::MAX as usize {
            return Err(FileError::format(
                path,
                "fewer than 2^31 vertices",
                format!("{n}"),
            ));
        }
        let mut face = ElementDef::new("face".into());
        face.properties.add(PropertyDef::new(
            "vertex_indices".into(),
            PropertyType::List(ScalarType::UChar, ScalarType::Int),
        ));
        ply.header.elements.add(face);
        let faces = triangles
            .iter()
            .map(|t| ElemOut::Face(t.map(|i| i as i32)))
            .collect();
        ply.payload.insert("face".into(), faces);
    }
    let file = std::fs::File::create(path).map_err(|e| FileError::io(path, e))?;
    let mut out = std::io::BufWriter::with_capacity(1 << 16, file);
    ply_rs_bw::writer::Writer::new()
        .write_ply(&mut out, &mut ply)
        .map_err(|e| FileError::io(path, e))?;
    std::io::Write::flush(&mut out).map_err(|e| FileError::io(path, e))
}

/// Writes a triangle mesh (binary little-endian), with per-vertex colours when given.
pub fn write_mesh(
    path: &Path,
    mesh: &TriMesh,
    colors: Option<&[[u8; 3]]>,
) -> Result<(), FileError> {
    write_mesh_as(path, mesh, colors, PlyFormat::Binary)
}

/// Writes a triangle mesh given as its parts (binary little-endian), with per-vertex colours
/// when given: for meshes whose triangles are shared between many vertex sets.
pub fn write_mesh_parts(
    path: &Path,
    vertices: &[Vec3],
    triangles: &[[u32; 3]],
    colors: Option<&[[u8; 3]]>,
) -> Result<(), FileError> {
    write_ply(path, vertices, colors, triangles, None, PlyFormat::Binary)
}

/// Writes a triangle mesh in the chosen encoding.
pub fn write_mesh_as(
    path: &Path,
    mesh: &TriMesh,
    colors: Option<&[[u8; 3]]>,
    format: PlyFormat,
) -> Result<(), FileError> {
    write_ply(path, &mesh.vertices, colors, &mesh.triangles, None, format)
}

/// Writes a point cloud (binary little-endian), with its colours when it has them. An
/// organised cloud's grid is recorded in a header comment and restored by [`read_cloud`].
pub fn write_cloud(path: &Path, cloud: &PointCloud) -> Result<(), FileError> {
    write_cloud_as(path, cloud, PlyFormat::Binary)
}

/// Writes a point cloud in the chosen encoding.
pub fn write_cloud_as(path: &Path, cloud: &PointCloud, format: PlyFormat) -> Result<(), FileError> {
    write_ply(
        path,
        &cloud.points,
        cloud.colors.as_deref(),
        &[],
        cloud.organised,
        format,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_a_hand_written_ascii_quad_mesh_with_float_colours() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("quad.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\ncomment hand-made\nelement vertex 4\nproperty double x\n\
             property double y\nproperty double z\nproperty float red\nproperty float green\n\
             property float blue\nelement face 1\nproperty list uchar uint vertex_index\n\
             end_header\n0 0 0 1 0 0\n1 0 0 0 1 0\n1 1 0 0 0 1\n0 1 0 0.5 0.5 0.5\n4 0 1 2 3\n",
        )
        .unwrap();
        let (mesh, colors) = read_mesh_with_colors(&p).unwrap();
        assert_eq!(mesh.vertices.len(), 4);
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(
            colors.unwrap(),
            vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [128, 128, 128]]
        );
    }

    #[test]
    fn data_beyond_the_declared_vertices_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.ply");
        let head = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
        std::fs::write(&p, format!("{head}0 0 0\n1 1 1\n\n")).unwrap();
        assert_eq!(read_cloud(&p).unwrap().points.len(), 2);
        std::fs::write(&p, format!("{head}0 0 0\n1 1 1\n2 2 2\n")).unwrap();
        let err = read_cloud(&p).unwrap_err().to_string();
        assert!(
            err.contains("c.ply") && err.contains("2 vertex") && err.contains("counts are wrong"),
            "{err}"
        );
    }

    #[test]
    fn out_of_range_face_index_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.ply");
        std::fs::write(
            &p,
            "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
             property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
             0 0 0\n1 0 0\n0 1 0\n3 0 1 7\n",
        )
        .unwrap();
        let err = read_mesh(&p).unwrap_err();
        assert!(matches!(err, FileError::Format { .. }));
        assert!(err.to_string().contains("index 7"), "{err}");
    }

    #[test]
    fn nan_points_are_dropped_unless_organised() {
        let cloud = PointCloud {
            points: vec![
                Vec3::ONE,
                Vec3::new(f32::NAN, 0.0, 1.0),
                Vec3::new(0.0, f32::INFINITY, 1.0),
                Vec3::ZERO,
            ],
            colors: Some(vec![[1; 3], [2; 3], [3; 3], [4; 3]]),
            organised: None,
        };
        let (c, r) = sanitise_cloud(cloud.clone());
        assert_eq!(
            r,
            CloudReport {
                declared_points: 4,
                non_finite: 2,
                dropped: 2
            }
        );
        assert_eq!(c.points, vec![Vec3::ONE, Vec3::ZERO]);
        assert_eq!(c.colors.unwrap(), vec![[1; 3], [4; 3]]);
        let (c, r) = sanitise_cloud(PointCloud {
            organised: Some((2, 2)),
            ..cloud
        });
        assert_eq!((r.non_finite, r.dropped), (2, 0));
        assert_eq!(c.points.len(), 4);
        assert!(c.points[2].x.is_nan() && c.points[2].y.is_nan());
    }
}
