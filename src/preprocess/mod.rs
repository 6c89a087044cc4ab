//! Preprocess stage (docs/design.md §1): one decoded [`Frame`](crate::frame::Frame) in, the
//! segmented, downsampled person with normals out, as a [`Scan`].
//!
//! Steps, per frame (organised input, i.e. depth images and image-shaped clouds):
//! 1. **Floor** ([`floor`]): RANSAC on every n-th pixel's point, constrained to roughly
//!    horizontal planes with nothing underneath; the plane is tracked from frame to frame
//!    and only re-searched when it stops fitting.
//! 2. **Back-projection** ([`backproject`]): every pixel to a camera-frame point (docs/design.md §2),
//!    keeping the working range and dropping the floor (rayon over rows).
//! 3. **Person** ([`components`], [`person`]): connected components on the pixel grid with
//!    a depth-discontinuity threshold, O(pixels); people side by side cut apart at the
//!    valleys of the height profile ([`split`]); the plausible cluster nearest the previous
//!    frame's person, else the largest, plus the body parts self-occlusion cut off.
//! 4. **Downsampling** ([`downsample`]): voxel centroids, the voxel edge searched to hit the
//!    target count.
//! 5. **Normals** ([`normals`]): from the depth image's neighbours, oriented to the camera.
//!
//! Unorganised clouds take the same steps with a cell grid for the clusters
//! ([`cell_clusters`]) and k-nearest-neighbour PCA for the normals.
//!
//! Everything is in the camera frame (RDF, metres). The floor normal of a [`Scan`] points up,
//! which is the up axis registration canonicalises with (docs/design.md §5).

pub mod backproject;
pub mod cell_clusters;
pub mod components;
pub mod config;
pub mod downsample;
pub mod eigen;
pub mod error;
pub mod floor;
pub mod normals;
pub mod person;
pub mod plane;
pub mod preprocessor;
pub mod scan;
pub mod split;
pub mod voxel_map;

pub use config::{ClusterConfig, FloorConfig, PreprocessConfig};
pub use error::PreprocessError;
pub use floor::FloorStatus;
pub use plane::Plane;
pub use preprocessor::{FrameView, Preprocessor};
pub use scan::{EmptyReason, PreprocessStats, Scan, StepTimes};
