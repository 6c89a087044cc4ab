//! The frame types that travel through the pipeline (docs/design.md §1).

use crate::camera::CameraConfig;
use glam::Vec3;

/// A 16-bit depth image in the recording's raw units (see [`CameraConfig::depth_scale_per_metre`]).
/// 0 means "no measurement".
#[derive(Clone, Debug, PartialEq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major raw depth, `width·height` samples.
    pub data: Vec<u16>,
}

impl DepthImage {
    /// Raw sample at (u, v); caller guarantees bounds.
    #[inline]
    pub fn at(&self, u: u32, v: u32) -> u16 {
        self.data[(v * self.width + u) as usize]
    }
}

/// An 8-bit RGB image, row-major, 3 bytes a pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `width·height·3` bytes, R G B.
    pub data: Vec<u8>,
}

/// A point cloud as read from a file (PLY/PCD) or produced by preprocessing.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// Points in metres, camera frame (RDF) for sensor data.
    pub points: Vec<Vec3>,
    /// Optional per-point colour, same length as `points`.
    pub colors: Option<Vec<[u8; 3]>>,
    /// `Some((width, height))` when the cloud is organised as an image (row-major);
    /// invalid points are then NaN so indices stay pixel indices.
    pub organised: Option<(u32, u32)>,
}

/// The sensor payload of one decoded frame.
#[derive(Clone, Debug, PartialEq)]
pub enum FrameData {
    /// A depth image, optionally with a registered colour image of the same size.
    Rgbd {
        /// Depth in raw units.
        depth: DepthImage,
        /// Colour, when the recording has it.
        rgb: Option<RgbImage>,
    },
    /// A point cloud frame (PLY/PCD directory).
    Cloud(PointCloud),
}

/// One decoded input frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Position in the recording (0-based, after `--start`).
    pub index: usize,
    /// Sensor timestamp, seconds.
    pub timestamp: f64,
    /// The file this frame came from (for error messages and the viewer).
    pub name: String,
    /// The camera the frame was taken with.
    pub camera: CameraConfig,
    /// Depth/colour images or a point cloud.
    pub data: FrameData,
}
