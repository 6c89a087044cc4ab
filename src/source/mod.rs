//! Recording readers: a [`Recording`] lists its frames lazily as [`FrameRef`]s (paths and
//! timestamps, no pixel data) and [`decode`] reads one frame from disk. Splitting listing
//! from decoding lets the pipeline run decoding on its own thread and never hold a whole
//! recording in memory.
//!
//! Layouts (see `open`): TUM RGB-D (`rgb.txt`/`depth.txt`), Redwood/Open3D
//! (`color/` + `depth/`), raw little-endian u16 depth dumps, and directories of PLY/PCD
//! point-cloud frames. A `camera.toml` inside the recording beats any preset.

use crate::camera::CameraConfig;
use crate::frame::Frame;
use std::path::{Path, PathBuf};

/// Everything that can go wrong reading a recording. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The file or directory could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The offending path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The content is not what the layout requires.
    #[error("{path}: expected {expected}, got {got}")]
    Format {
        /// The offending path.
        path: PathBuf,
        /// What the reader needed.
        expected: String,
        /// What it found.
        got: String,
    },
    /// A text index (`rgb.txt`, a PLY/PCD header, `camera.toml`) could not be parsed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The offending file.
        path: PathBuf,
        /// 1-based line number (0 when not line-oriented).
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The directory is not any recording layout this crate knows.
    #[error("{path}: not a recording: {why}")]
    UnknownLayout {
        /// The directory or file given.
        path: PathBuf,
        /// What was looked for.
        why: String,
    },
}

/// The layout a recording was recognised as.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RecordingFormat {
    /// TUM RGB-D benchmark layout.
    Tum,
    /// Redwood / Open3D `color/` + `depth/` layout.
    Redwood,
    /// Headerless little-endian u16 depth dumps.
    RawDepth,
    /// A directory of PLY point-cloud frames.
    Ply,
    /// A directory of PCD point-cloud frames.
    Pcd,
}

/// Where one frame lives on disk; decoded by [`decode`].
#[derive(Clone, Debug, PartialEq)]
pub struct FrameRef {
    /// 0-based position in the recording.
    pub index: usize,
    /// Sensor timestamp in seconds (synthesised at 30 Hz for layouts without timestamps).
    pub timestamp: f64,
    /// The depth image, raw dump or point-cloud file.
    pub path: PathBuf,
    /// The colour image, when the layout pairs one with the depth.
    pub rgb_path: Option<PathBuf>,
}

/// An opened recording: its layout, camera and frame list.
#[derive(Clone, Debug)]
pub struct Recording {
    /// The directory (or single file) that was opened.
    pub root: PathBuf,
    /// Recognised layout.
    pub format: RecordingFormat,
    /// Camera model: `camera.toml` in the recording, else the override, else the layout default.
    pub camera: CameraConfig,
    /// Frames in timestamp order.
    pub frames: Vec<FrameRef>,
    /// Non-fatal problems found while listing (e.g. an unmatched depth image).
    pub warnings: Vec<String>,
}

impl Recording {
    /// Duration from first to last timestamp, seconds.
    pub fn duration(&self) -> f64 {
        match (self.frames.first(), self.frames.last()) {
            (Some(a), Some(b)) => b.timestamp - a.timestamp,
            _ => 0.0,
        }
    }
}

/// Opens a recording directory (or a single frame file), recognising its layout.
/// `camera` is used when the recording has no `camera.toml` of its own.
pub fn open(path: &Path, camera: Option<&CameraConfig>) -> Result<Recording, SourceError> {
    let _ = camera;
    Err(SourceError::UnknownLayout {
        path: path.to_path_buf(),
        why: "readers not built yet".into(),
    })
}

/// Reads and decodes one frame.
pub fn decode(frame: &FrameRef, recording: &Recording) -> Result<Frame, SourceError> {
    let _ = recording;
    Err(SourceError::UnknownLayout {
        path: frame.path.clone(),
        why: "readers not built yet".into(),
    })
}
