//! The MakeHuman body: asset, shaping, skinning, motion (docs/design.md §8).
//!
//! - [`BodyModel`] holds the project's body asset (built from the CC0 MakeHuman / MPFB2 data by
//!   `deformstream body build`, committed under `assets/body/`, embedded in the library).
//! - [`BodyModel::shape`] applies the macro shape targets ([`ShapeParams`]) and gives a
//!   [`ShapedBody`]: 13,380-vertex rest mesh, joints, [`Skeleton`].
//! - [`ShapedBody::pose_into`] poses it by forward kinematics and linear blend skinning from a
//!   [`Pose`]; [`motion`] has built-in procedural motions and [`bvh`] imports motion capture.
//! - [`BodyModel::template`] is the decimated registration [`Template`] with part labels and
//!   its maps to and from the full mesh, whose indices are the ground truth of synthetic
//!   recordings.
//!
//! **Template frame** (used by everything here): metres, **Y up, the body facing +Z, its left
//! on +X, feet on y = 0, x/z origin under the pelvis joint**, rest pose (MakeHuman's A-pose,
//! upper arms about 50° below horizontal).

pub mod asset;
pub mod build;
pub mod bvh;
pub mod decimate;
pub mod makehuman;
mod model;
pub mod motion;
pub mod parts;
pub mod pose;
pub mod shape;
pub mod skeleton;
pub mod skinning;
pub mod template;

use std::path::PathBuf;

pub use model::{BodyModel, ShapedBody};
pub use motion::Motion;
pub use pose::Pose;
pub use shape::{ShapeError, ShapeParams};
pub use skeleton::{BoneTransforms, Skeleton, BONE_NAMES, NUM_BONES};
pub use template::{Template, TemplatePoint};

/// Errors of loading or building the body asset.
#[derive(Debug, thiserror::Error)]
pub enum BodyError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Asset bytes that are not a valid body asset (embedded or in memory).
    #[error("body asset: {what}")]
    Asset {
        /// What was wrong.
        what: String,
    },
    /// An asset file that is not a valid body asset.
    #[error("{}: not a valid body asset: {what}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        what: String,
    },
    /// MakeHuman input that does not look as expected.
    #[error("{}: {what}", path.display())]
    Build {
        /// The MakeHuman file (or folder).
        path: PathBuf,
        /// What was expected.
        what: String,
    },
    /// Decimating the registration template failed.
    #[error("decimating the template: {0}")]
    Decimate(#[from] decimate::DecimateError),
}
