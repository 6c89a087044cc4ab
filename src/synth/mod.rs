//! Synthetic recordings with ground truth from a virtual Kinect (docs/design.md §8).
//!
//! - [`sensor`]: camera presets and the Kinect v1 noise model (docs/design.md §2);
//! - [`gaussian`]: fast table-based N(0, 1) samples for the per-pixel noise;
//! - [`primitives`]: sphere, box and rectangle meshes with known geometry;
//! - [`raster`]: the z-buffer rasteriser (triangles and planes, exact edge functions);
//! - [`kinect`]: the virtual Kinect that turns a posed mesh into depth, RGB and per-pixel
//!   ground truth;
//! - [`human`]: the MakeHuman body as the subject (clothing colours, motion playback);
//! - [`framing`]: the subject's start and heading, its placement before the camera, a camera
//!   that follows it, and the check that it stays in view;
//! - [`recording`]: a whole recording, rendered in parallel, in TUM layout ([`tum`]) with
//!   ground truth;
//! - [`groundtruth`]: the `groundtruth/` files of a recording, writers and readers;
//! - [`training`]: the training set of posed full surfaces and partial scans, and
//!   [`shapes`], which generates it.

mod binio;
pub mod crowd;
pub mod framing;
pub mod gaussian;
pub mod groundtruth;
pub mod human;
pub mod kinect;
pub mod primitives;
pub mod raster;
pub mod recording;
pub mod sensor;
pub mod shapes;
pub mod training;
pub mod tum;

pub use groundtruth::{
    read_frame_gt, read_meta, read_rest_mesh, FrameGroundTruth, GroundTruthMeta, GtError,
};
pub use kinect::{
    look_at, Albedo, PixelCorrespondence, Room, SceneMesh, SynthFrame, VirtualKinect,
};
pub use raster::{BadTriangle, Culling, Rasteriser, ZBuffer};
pub use recording::{
    write_recording, FramePose, FrameSource, RecordingSpec, RecordingSummary, SceneDescription,
};
pub use sensor::{SensorModel, SensorPreset, SENSOR_PRESET_NAMES};
pub use tum::TumWriteError;

/// Errors of the synthetic generator.
#[derive(Debug, thiserror::Error)]
pub enum SynthError {
    /// A mesh triangle names a vertex that does not exist.
    #[error(transparent)]
    BadTriangle(#[from] BadTriangle),
    /// Per-triangle colours do not match the triangle count.
    #[error("{colors} per-triangle colours given for {triangles} triangles")]
    AlbedoLength {
        /// Colours supplied.
        colors: usize,
        /// Triangles in the mesh.
        triangles: usize,
    },
    /// The recording specification cannot be rendered.
    #[error("invalid recording specification: {0}")]
    Spec(String),
    /// Writing the TUM layout failed.
    #[error(transparent)]
    Tum(#[from] TumWriteError),
    /// Writing or reading ground truth failed.
    #[error(transparent)]
    GroundTruth(#[from] GtError),
}
