//! File formats that are not recordings by themselves: PLY and PCD point clouds and meshes,
//! 16-bit PNG depth, raw `u16` depth dumps, colour images. Every reader returns a
//! [`FileError`] naming the file and what was expected; none panics on bad input.

pub mod cloud_report;
pub mod error;
pub mod lzf;
pub mod npy;
pub mod pcd;
pub mod ply;
pub mod png_depth;
pub mod raw_depth;
pub mod rgb_image;

pub use cloud_report::CloudReport;
pub use error::FileError;

use crate::frame::PointCloud;
use std::path::Path;

/// Reads a `.ply` or `.pcd` point cloud, chosen by extension (case-insensitive).
pub fn read_point_cloud(path: &Path) -> Result<(PointCloud, CloudReport), FileError> {
    match extension_lowercase(path).as_deref() {
        Some("ply") => ply::read_cloud_report(path),
        Some("pcd") => pcd::read_pcd_report(path),
        other => Err(FileError::format(
            path,
            "a .ply or .pcd point cloud",
            format!("extension {:?}", other.unwrap_or("")),
        )),
    }
}

/// The file's extension in lower case, if it has one.
pub fn extension_lowercase(path: &Path) -> Option<String> {
    path.extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
}
