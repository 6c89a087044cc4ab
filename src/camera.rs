//! Pinhole camera model and depth conventions (docs/design.md §2).
//!
//! Camera frame: RDF (x right, y down, z forward), metres. Projection `u = fx·x/z + cx`,
//! back-projection `x = (u − cx)·z/fx`, `y = (v − cy)·z/fy`. This is rerun's `Pinhole`
//! default, so a `DepthImage` logged with `meter = depth_scale_per_metre` under the same
//! pinhole lands on our back-projected cloud.

use glam::{Vec2, Vec3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in pixels plus the image size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f32,
    /// Focal length along y, pixels.
    pub fy: f32,
    /// Principal point x, pixels.
    pub cx: f32,
    /// Principal point y, pixels.
    pub cy: f32,
}

impl Intrinsics {
    /// Kinect v1 defaults (TUM's recommended set): 525/525/319.5/239.5 at 640×480.
    pub const KINECT_V1: Intrinsics = Intrinsics {
        width: 640,
        height: 480,
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    /// Back-projects pixel (u, v) at depth `z` metres into the camera frame.
    #[inline]
    pub fn backproject(&self, u: f32, v: f32, z: f32) -> Vec3 {
        Vec3::new((u - self.cx) * z / self.fx, (v - self.cy) * z / self.fy, z)
    }

    /// Projects a camera-frame point to pixel coordinates; `None` behind the camera.
    #[inline]
    pub fn project(&self, p: Vec3) -> Option<Vec2> {
        if p.z <= 0.0 {
            return None;
        }
        Some(Vec2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// Number of pixels, `width·height`.
    pub fn pixel_count(&self) -> usize {
        self.width as usize * self.height as usize
    }
}

/// Everything needed to turn a recording's depth image into metres and points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Human-readable name of the preset or file this came from.
    #[serde(default)]
    pub name: String,
    /// Pinhole intrinsics.
    #[serde(flatten)]
    pub intrinsics: Intrinsics,
    /// Raw depth units per metre (TUM: 5000, most SDKs and raw Kinect dumps: 1000).
    pub depth_scale_per_metre: f32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self::kinect_v1_mm()
    }
}

impl CameraConfig {
    /// Kinect v1 intrinsics, depth in millimetres (raw dumps, Redwood, OpenNI).
    pub fn kinect_v1_mm() -> Self {
        Self {
            name: "kinect-v1 (assumed defaults)".into(),
            intrinsics: Intrinsics::KINECT_V1,
            depth_scale_per_metre: 1000.0,
        }
    }

    /// Kinect v1 intrinsics, depth in TUM units (5000 per metre).
    pub fn tum() -> Self {
        Self {
            name: "tum (kinect-v1)".into(),
            intrinsics: Intrinsics::KINECT_V1,
            depth_scale_per_metre: 5000.0,
        }
    }

    /// Converts a raw depth sample to metres (0 stays 0 = invalid).
    #[inline]
    pub fn depth_m(&self, raw: u16) -> f32 {
        raw as f32 / self.depth_scale_per_metre
    }
}
