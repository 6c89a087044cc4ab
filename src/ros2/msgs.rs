//! The ROS 2 messages the node writes: their `.msg` definitions (embedded as MCAP schemas,
//! encoding `ros2msg`: the type's own definition, then each type it uses after a line of 80
//! `=` and `MSG: package/Type`) and their CDR encoders.
//!
//! The definitions are those of ROS 2's `common_interfaces` (Humble and later), comments
//! left out.

use super::cdr::{CdrError, CdrReader, CdrWriter};
use glam::{Quat, Vec3};

const HEADER: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME: &str = "int32 sec\nuint32 nanosec\n";
const POINT_FIELD: &str = "uint8 INT8    = 1\nuint8 UINT8   = 2\nuint8 INT16   = 3\n\
uint8 UINT16  = 4\nuint8 INT32   = 5\nuint8 UINT32  = 6\nuint8 FLOAT32 = 7\nuint8 FLOAT64 = 8\n\
string name\nuint32 offset\nuint8  datatype\nuint32 count\n";
const POINT_CLOUD2: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
PointField[] fields\nbool    is_bigendian\nuint32  point_step\nuint32  row_step\n\
uint8[] data\nbool is_dense\n";
const TF_MESSAGE: &str = "geometry_msgs/TransformStamped[] transforms\n";
const TRANSFORM_STAMPED: &str =
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n";
const TRANSFORM: &str = "Vector3 translation\nQuaternion rotation\n";
const VECTOR3: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const QUATERNION: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
const DIAGNOSTIC_ARRAY: &str = "std_msgs/Header header\nDiagnosticStatus[] status\n";
const DIAGNOSTIC_STATUS: &str = "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n\
byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n";
const KEY_VALUE: &str = "string key\nstring value\n";
const IMAGE: &str = "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n\
uint8 is_bigendian\nuint32 step\nuint8[] data\n";
const CAMERA_INFO: &str = "std_msgs/Header header\nuint32 height\nuint32 width\n\
string distortion_model\nfloat64[] d\nfloat64[9]  k\nfloat64[9]  r\nfloat64[12] p\n\
uint32 binning_x\nuint32 binning_y\nRegionOfInterest roi\n";
const MARKER: &str = "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\n\
int32 LINE_STRIP=4\nint32 LINE_LIST=5\nint32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\n\
int32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\nint32 TRIANGLE_LIST=11\n\
int32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\n\
geometry_msgs/Pose pose\ngeometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n\
builtin_interfaces/Duration lifetime\nbool frame_locked\ngeometry_msgs/Point[] points\n\
std_msgs/ColorRGBA[] colors\nstring texture_resource\nsensor_msgs/CompressedImage texture\n\
UVCoordinate[] uv_coordinates\nstring text\nstring mesh_resource\nMeshFile mesh_file\n\
bool mesh_use_embedded_materials\n";
const POSE: &str = "Point position\nQuaternion orientation\n";
const POINT: &str = "float64 x\nfloat64 y\nfloat64 z\n";
const COLOR_RGBA: &str = "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n";
const DURATION: &str = "int32 sec\nuint32 nanosec\n";
const COMPRESSED_IMAGE: &str = "std_msgs/Header header\nstring format\nuint8[] data\n";
const UV_COORDINATE: &str = "float32 u\nfloat32 v\n";
const MESH_FILE: &str = "string filename\nuint8[] data\n";
const REGION_OF_INTEREST: &str =
    "uint32 x_offset\nuint32 y_offset\nuint32 height\nuint32 width\nbool do_rectify\n";

/// A message type: its ROS 2 name and its MCAP schema text.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MsgType {
    /// `package/msg/Type`.
    pub name: &'static str,
    definition: &'static str,
    dependencies: &'static [(&'static str, &'static str)],
}

impl MsgType {
    /// A type from its definition and its dependencies' (`package/Type`, definition).
    pub const fn new(
        name: &'static str,
        definition: &'static str,
        dependencies: &'static [(&'static str, &'static str)],
    ) -> Self {
        Self {
            name,
            definition,
            dependencies,
        }
    }

    /// The type's own `.msg` definition.
    pub fn definition(&self) -> &'static str {
        self.definition
    }

    /// Every type it uses, directly or not: (`package/Type`, definition).
    pub fn dependencies(&self) -> &'static [(&'static str, &'static str)] {
        self.dependencies
    }

    /// The name DDS and rmw_zenoh use on the wire: `package::msg::dds_::Type_`.
    pub fn dds_name(&self) -> String {
        let mut parts = self.name.split('/');
        let (pkg, kind, ty) = (
            parts.next().unwrap_or(""),
            parts.next().unwrap_or("msg"),
            parts.next().unwrap_or(""),
        );
        format!("{pkg}::{kind}::dds_::{ty}_")
    }

    /// The `ros2msg` schema: the definition, then every dependency's.
    pub fn schema(&self) -> String {
        let mut s = self.definition.to_string();
        for (name, def) in self.dependencies {
            s.push_str(&"=".repeat(80));
            s.push_str("\nMSG: ");
            s.push_str(name);
            s.push('\n');
            s.push_str(def);
        }
        s
    }
}

/// `sensor_msgs/msg/PointCloud2`.
pub const POINT_CLOUD2_TYPE: MsgType = MsgType {
    name: "sensor_msgs/msg/PointCloud2",
    definition: POINT_CLOUD2,
    dependencies: &[
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("sensor_msgs/PointField", POINT_FIELD),
    ],
};

/// `tf2_msgs/msg/TFMessage`.
pub const TF_MESSAGE_TYPE: MsgType = MsgType {
    name: "tf2_msgs/msg/TFMessage",
    definition: TF_MESSAGE,
    dependencies: &[
        ("geometry_msgs/TransformStamped", TRANSFORM_STAMPED),
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Transform", TRANSFORM),
        ("geometry_msgs/Vector3", VECTOR3),
        ("geometry_msgs/Quaternion", QUATERNION),
    ],
};

/// `diagnostic_msgs/msg/DiagnosticArray`.
pub const DIAGNOSTIC_ARRAY_TYPE: MsgType = MsgType {
    name: "diagnostic_msgs/msg/DiagnosticArray",
    definition: DIAGNOSTIC_ARRAY,
    dependencies: &[
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("diagnostic_msgs/DiagnosticStatus", DIAGNOSTIC_STATUS),
        ("diagnostic_msgs/KeyValue", KEY_VALUE),
    ],
};

/// `sensor_msgs/msg/Image`.
pub const IMAGE_TYPE: MsgType = MsgType {
    name: "sensor_msgs/msg/Image",
    definition: IMAGE,
    dependencies: &[
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
    ],
};

/// `sensor_msgs/msg/CameraInfo`.
pub const CAMERA_INFO_TYPE: MsgType = MsgType {
    name: "sensor_msgs/msg/CameraInfo",
    definition: CAMERA_INFO,
    dependencies: &[
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("sensor_msgs/RegionOfInterest", REGION_OF_INTEREST),
    ],
};

/// An `Image` of `height` rows of `step` bytes (little-endian pixels).
#[allow(clippy::too_many_arguments)]
pub fn image(
    w: &mut CdrWriter,
    stamp_s: f64,
    frame_id: &str,
    width: u32,
    height: u32,
    encoding: &str,
    step: u32,
    data: &[u8],
) {
    w.put_header(stamp_s, frame_id);
    w.put_u32(height);
    w.put_u32(width);
    w.put_str(encoding);
    w.put_u8(0);
    w.put_u32(step);
    w.put_bytes(data);
}

/// A `CameraInfo` of an undistorted pinhole camera (`plumb_bob`, zero distortion).
pub fn camera_info(w: &mut CdrWriter, stamp_s: f64, frame_id: &str, i: &crate::Intrinsics) {
    let (fx, fy, cx, cy) = (i.fx as f64, i.fy as f64, i.cx as f64, i.cy as f64);
    w.put_header(stamp_s, frame_id);
    w.put_u32(i.height);
    w.put_u32(i.width);
    w.put_str("plumb_bob");
    w.put_len(5);
    for _ in 0..5 {
        w.put_f64(0.0);
    }
    for v in [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0] {
        w.put_f64(v);
    }
    for v in [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] {
        w.put_f64(v);
    }
    for v in [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0] {
        w.put_f64(v);
    }
    w.put_u32(0);
    w.put_u32(0);
    for _ in 0..4 {
        w.put_u32(0);
    }
    w.put_bool(false);
}

/// `visualization_msgs/msg/Marker` (Humble and later: with the texture and mesh-file fields).
pub const MARKER_TYPE: MsgType = MsgType {
    name: "visualization_msgs/msg/Marker",
    definition: MARKER,
    dependencies: &[
        ("std_msgs/Header", HEADER),
        ("builtin_interfaces/Time", TIME),
        ("geometry_msgs/Pose", POSE),
        ("geometry_msgs/Point", POINT),
        ("geometry_msgs/Quaternion", QUATERNION),
        ("geometry_msgs/Vector3", VECTOR3),
        ("std_msgs/ColorRGBA", COLOR_RGBA),
        ("builtin_interfaces/Duration", DURATION),
        ("sensor_msgs/CompressedImage", COMPRESSED_IMAGE),
        ("visualization_msgs/UVCoordinate", UV_COORDINATE),
        ("visualization_msgs/MeshFile", MESH_FILE),
    ],
};

/// A `Marker` of type `TRIANGLE_LIST` in `frame_id` (identity pose), `id` in namespace `ns`:
/// every triangle's three corners in order, each with its vertex colour.
pub fn triangle_list_marker(
    w: &mut CdrWriter,
    stamp_s: f64,
    frame_id: &str,
    (ns, id): (&str, i32),
    vertices: &[Vec3],
    triangles: &[[u32; 3]],
    colors: &[[u8; 3]],
) {
    w.put_header(stamp_s, frame_id);
    w.put_str(ns);
    w.put_i32(id);
    w.put_i32(11); // TRIANGLE_LIST
    w.put_i32(0); // ADD
    for v in [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0] {
        w.put_f64(v); // pose: position, orientation
    }
    for v in [1.0, 1.0, 1.0] {
        w.put_f64(v); // scale
    }
    for v in [1.0, 1.0, 1.0, 1.0] {
        w.put_f32(v); // color
    }
    w.put_i32(0); // lifetime: forever
    w.put_u32(0);
    w.put_bool(false); // frame_locked
    let corner = |i: u32| vertices.get(i as usize).copied().unwrap_or(Vec3::NAN);
    w.put_len(3 * triangles.len());
    for t in triangles {
        for &i in t {
            for c in corner(i).to_array() {
                w.put_f64(c as f64);
            }
        }
    }
    w.put_len(3 * triangles.len());
    for t in triangles {
        for &i in t {
            let c = colors.get(i as usize).copied().unwrap_or([255; 3]);
            for v in c {
                w.put_f32(v as f32 / 255.0);
            }
            w.put_f32(1.0);
        }
    }
    w.put_str(""); // texture_resource
    w.put_header(0.0, ""); // texture: an empty CompressedImage
    w.put_str("");
    w.put_len(0);
    w.put_len(0); // uv_coordinates
    w.put_str(""); // text
    w.put_str(""); // mesh_resource
    w.put_str(""); // mesh_file
    w.put_len(0);
    w.put_bool(false); // mesh_use_embedded_materials
}

/// `sensor_msgs/msg/PointField` datatypes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum PointType {
    /// `UINT32`.
    U32 = 6,
    /// `FLOAT32`.
    F32 = 7,
}

/// One field of a point record: name, byte offset, type.
pub type PointFieldDef = (&'static str, u32, PointType);

/// An unorganised `PointCloud2` (height 1) of `width` packed little-endian records of
/// `point_step` bytes, laid out as `fields` says.
pub fn point_cloud2(
    w: &mut CdrWriter,
    stamp_s: f64,
    frame_id: &str,
    fields: &[PointFieldDef],
    point_step: u32,
    data: &[u8],
) {
    let width = data.len() as u32 / point_step.max(1);
    point_cloud2_grid(w, stamp_s, frame_id, fields, point_step, (width, 1), data);
}

/// A `PointCloud2` of `grid` = (width, height) points, row-major (an organised cloud when
/// the height is above 1: invalid points stay in place as NaN).
pub fn point_cloud2_grid(
    w: &mut CdrWriter,
    stamp_s: f64,
    frame_id: &str,
    fields: &[PointFieldDef],
    point_step: u32,
    grid: (u32, u32),
    data: &[u8],
) {
    let (width, height) = grid;
    w.put_header(stamp_s, frame_id);
    w.put_u32(height);
    w.put_u32(width);
    w.put_len(fields.len());
    for &(name, offset, ty) in fields {
        w.put_str(name);
        w.put_u32(offset);
        w.put_u8(ty as u8);
        w.put_u32(1);
    }
    w.put_bool(false);
    w.put_u32(point_step);
    w.put_u32(point_step * width);
    w.put_bytes(data);
    w.put_bool(height == 1);
}

/// One transform of a `TFMessage`: `child` in the message's parent frame
/// (p_parent = R·p_child + t).
pub struct Transform<'a> {
    /// The child frame id.
    pub child: &'a str,
    /// R.
    pub rotation: Quat,
    /// t, metres.
    pub translation: Vec3,
}

/// A `TFMessage` with `transforms`, each of its child frame in `parent`.
pub fn tf_message(w: &mut CdrWriter, stamp_s: f64, parent: &str, transforms: &[Transform]) {
    w.put_len(transforms.len());
    for t in transforms {
        w.put_header(stamp_s, parent);
        w.put_str(t.child);
        for v in t.translation.to_array() {
            w.put_f64(v as f64);
        }
        for v in t.rotation.normalize().to_array() {
            w.put_f64(v as f64);
        }
    }
}

/// `diagnostic_msgs/DiagnosticStatus` levels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Level {
    /// `OK`.
    Ok = 0,
    /// `WARN`.
    Warn = 1,
    /// `ERROR`.
    Error = 2,
    /// `STALE`.
    Stale = 3,
}

/// One `DiagnosticStatus` (hardware id `deformstream`).
pub struct Status<'a> {
    /// Its level.
    pub level: Level,
    /// Its name.
    pub name: &'a str,
    /// Its message.
    pub message: &'a str,
    /// Its key-value pairs.
    pub values: &'a [(&'a str, String)],
}

/// A `DiagnosticArray` of `statuses`.
pub fn diagnostic_array(w: &mut CdrWriter, stamp_s: f64, frame_id: &str, statuses: &[Status]) {
    w.put_header(stamp_s, frame_id);
    w.put_len(statuses.len());
    for s in statuses {
        w.put_u8(s.level as u8);
        w.put_str(s.name);
        w.put_str(s.message);
        w.put_str("deformstream");
        w.put_len(s.values.len());
        for (k, v) in s.values {
            w.put_str(k);
            w.put_str(v);
        }
    }
}

/// A decoded `sensor_msgs/msg/Image` (its pixels borrowed from the message).
#[derive(Clone, Debug)]
pub struct Image<'a> {
    /// Header stamp, seconds.
    pub stamp_s: f64,
    /// Header frame id.
    pub frame_id: &'a str,
    /// Rows.
    pub height: u32,
    /// Columns.
    pub width: u32,
    /// `16UC1`, `32FC1`, `rgb8`, `bgr8`, …
    pub encoding: &'a str,
    /// Pixel data byte order.
    pub is_bigendian: bool,
    /// Bytes per row.
    pub step: u32,
    /// The pixels.
    pub data: &'a [u8],
}

/// Decodes a `sensor_msgs/msg/Image`.
pub fn decode_image(msg: &[u8]) -> Result<Image<'_>, CdrError> {
    let mut r = CdrReader::new(msg)?;
    Ok(Image {
        stamp_s: r.time("header.stamp")?,
        frame_id: r.string("header.frame_id")?,
        height: r.u32("height")?,
        width: r.u32("width")?,
        encoding: r.string("encoding")?,
        is_bigendian: r.u8("is_bigendian")? != 0,
        step: r.u32("step")?,
        data: r.bytes("data")?,
    })
}

/// Decodes a `sensor_msgs/msg/CompressedImage`: its `format` (`jpeg`, `png`, `rgb8; jpeg
/// compressed bgr8`, …) and the compressed bytes.
pub fn decode_compressed_image(msg: &[u8]) -> Result<(&str, &[u8]), CdrError> {
    let mut r = CdrReader::new(msg)?;
    r.time("header.stamp")?;
    r.string("header.frame_id")?;
    let format = r.string("format")?;
    Ok((format, r.bytes("data")?))
}

/// The header stamp of any stamped message (one that opens with a `std_msgs/Header`).
pub fn decode_header_stamp(msg: &[u8]) -> Result<f64, CdrError> {
    CdrReader::new(msg)?.time("header.stamp")
}

/// The parts of a `sensor_msgs/msg/CameraInfo` the node uses.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraInfo {
    /// Header stamp, seconds.
    pub stamp_s: f64,
    /// Image rows.
    pub height: u32,
    /// Image columns.
    pub width: u32,
    /// The intrinsic matrix K, row-major: fx 0 cx / 0 fy cy / 0 0 1.
    pub k: [f64; 9],
}

/// Decodes a `sensor_msgs/msg/CameraInfo` (up to K; the rest is not needed).
pub fn decode_camera_info(msg: &[u8]) -> Result<CameraInfo, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let stamp_s = r.time("header.stamp")?;
    r.string("header.frame_id")?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    r.string("distortion_model")?;
    let nd = r.u32("d")?;
    for _ in 0..nd {
        r.f64("d")?;
    }
    let k = r.f64_array::<9>("k")?;
    Ok(CameraInfo {
        stamp_s,
        height,
        width,
        k,
    })
}

/// A decoded `sensor_msgs/msg/PointCloud2` (its data borrowed from the message).
#[derive(Clone, Debug)]
pub struct PointCloud2<'a> {
    /// Header stamp, seconds.
    pub stamp_s: f64,
    /// Rows (1 for an unorganised cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// `(name, offset, datatype, count)` of every field.
    pub fields: Vec<(&'a str, u32, u8, u32)>,
    /// Data byte order.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points.
    pub data: &'a [u8],
}

/// Decodes a `sensor_msgs/msg/PointCloud2`.
pub fn decode_point_cloud2(msg: &[u8]) -> Result<PointCloud2<'_>, CdrError> {
    let mut r = CdrReader::new(msg)?;
    let stamp_s = r.time("header.stamp")?;
    r.string("header.frame_id")?;
    let height = r.u32("height")?;
    let width = r.u32("width")?;
    let n = r.u32("fields")?;
    let mut fields = Vec::with_capacity(n.min(64) as usize);
    for _ in 0..n {
        let name = r.string("fields.name")?;
        let offset = r.u32("fields.offset")?;
        let datatype = r.u8("fields.datatype")?;
        let count = r.u32("fields.count")?;
        fields.push((name, offset, datatype, count));
    }
    Ok(PointCloud2 {
        stamp_s,
        height,
        width,
        fields,
        is_bigendian: r.u8("is_bigendian")? != 0,
        point_step: r.u32("point_step")?,
        row_step: r.u32("row_step")?,
        data: r.bytes("data")?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schemas_name_every_dependency_after_a_separator() {
        let s = TF_MESSAGE_TYPE.schema();
        assert!(s.starts_with("geometry_msgs/TransformStamped[] transforms\n"));
        assert_eq!(s.matches(&"=".repeat(80)).count(), 6);
        assert!(s.contains("\nMSG: geometry_msgs/Quaternion\nfloat64 x 0\n"));
    }

    #[test]
    fn camera_info_and_image_decode_as_they_were_encoded() {
        let i = crate::Intrinsics::KINECT_V1;
        let mut w = CdrWriter::new();
        camera_info(&mut w, 3.0, "camera", &i);
        let ci = decode_camera_info(&w.finish()).unwrap();
        assert_eq!((ci.width, ci.height), (640, 480));
        assert_eq!(ci.k, [525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]);
        let mut w = CdrWriter::new();
        image(&mut w, 3.0, "camera", 2, 1, "16UC1", 4, &[1, 0, 2, 0]);
        let b = w.finish();
        let img = decode_image(&b).unwrap();
        assert_eq!(
            (img.width, img.height, img.step, img.encoding),
            (2, 1, 4, "16UC1")
        );
        assert_eq!(img.data, &[1, 0, 2, 0]);
    }

    #[test]
    fn a_point_cloud_decodes_as_it_was_encoded() {
        let mut w = CdrWriter::new();
        let fields = [("x", 0, PointType::F32), ("vertex", 4, PointType::U32)];
        point_cloud2(&mut w, 2.5, "camera", &fields, 8, &[7u8; 16]);
        let b = w.finish();
        let c = decode_point_cloud2(&b).unwrap();
        assert_eq!((c.height, c.width, c.point_step, c.row_step), (1, 2, 8, 16));
        assert_eq!(c.fields, [("x", 0, 7, 1), ("vertex", 4, 6, 1)]);
        assert_eq!(c.data, &[7u8; 16]);
        assert!((c.stamp_s - 2.5).abs() < 1e-9);
    }

    #[test]
    fn a_point_cloud_counts_its_points_from_the_data() {
        let mut w = CdrWriter::new();
        let fields = [("x", 0, PointType::F32), ("vertex", 4, PointType::U32)];
        point_cloud2(&mut w, 1.0, "camera", &fields, 8, &[0u8; 24]);
        let b = w.finish();
        // Header: stamp (8), frame_id "camera" (4 + 7), then height 1 and width 3.
        let at = 4 + 8 + 4 + 7 + 1; // aligned to 4 after the string
        assert_eq!(&b[at..at + 4], &1u32.to_le_bytes());
        assert_eq!(&b[at + 4..at + 8], &3u32.to_le_bytes());
        assert_eq!(*b.last().unwrap(), 1, "is_dense");
    }
}
