//! deformstream: streaming non-rigid registration of a deformable human template to live
//! Kinect-style point clouds, with dense correspondence, streamed to the rerun viewer.
//!
//! The modules follow the data flow of docs/design.md §1:
//! [`source`] → [`preprocess`] → register → correspond → [`viz`], joined by [`pipeline`];
//! [`deform`] is the mesh-free deformation basis, [`body`] the human template and its
//! motion, [`synth`] the virtual Kinect that renders recordings with ground truth,
//! [`people`] the tracks and identities of several people in one view.
#![warn(missing_docs)]

pub mod body;
pub mod camera;
pub mod config;
pub mod deform;
pub mod eval;
pub mod export;
pub mod frame;
pub mod geom;
pub mod io;
pub mod live;
pub mod model;
pub mod people;
pub mod pipeline;
pub mod preprocess;
pub mod register;
pub mod ros2;
pub mod source;
pub mod synth;
pub mod viz;

pub use camera::{CameraConfig, Intrinsics};
pub use frame::{DepthImage, Frame, FrameData, PointCloud, RgbImage};
pub use geom::TriMesh;
