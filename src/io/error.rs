//! The one error type of reading sensor data: the file readers and writers in [`crate::io`]
//! and the recording layouts in [`crate::source`] (which re-exports it as `SourceError`).

use std::path::{Path, PathBuf};

/// Everything that can go wrong reading or writing one file. Every variant names the file,
/// so a message can be shown to the user as it is.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The OS refused to open, read or write the file.
    #[error("{path}: {source}")]
    Io {
        /// The offending path.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The content is not what the format (or the caller) requires.
    #[error("{path}: expected {expected}, got {got}")]
    Format {
        /// The offending path.
        path: PathBuf,
        /// What the reader needed.
        expected: String,
        /// What it found.
        got: String,
    },
    /// A text header or line could not be parsed.
    #[error("{path}:{line}: {message}")]
    Parse {
        /// The offending file.
        path: PathBuf,
        /// 1-based line number (0 when not line-oriented).
        line: usize,
        /// What was wrong.
        message: String,
    },
    /// The file is well formed but holds nothing usable (no points, no vertices).
    #[error("{path}: empty: {what}")]
    Empty {
        /// The offending path.
        path: PathBuf,
        /// What was missing.
        what: String,
    },
    /// The directory is not any recording layout this crate knows.
    #[error("{path}: not a recording: {why}")]
    UnknownLayout {
        /// The directory or file given.
        path: PathBuf,
        /// What was looked for.
        why: String,
    },
    /// A file the recording lists does not exist.
    #[error("{path}: file not found (expected the frame's {what})")]
    Missing {
        /// The missing file.
        path: PathBuf,
        /// Which file of the frame it was ("depth image", "colour image", …).
        what: &'static str,
    },
}

impl FileError {
    /// Shorthand for [`FileError::Io`].
    pub fn io(path: &Path, source: std::io::Error) -> Self {
        Self::Io {
            path: path.to_path_buf(),
            source,
        }
    }

    /// Shorthand for [`FileError::Format`].
    pub fn format(path: &Path, expected: impl Into<String>, got: impl Into<String>) -> Self {
        Self::Format {
            path: path.to_path_buf(),
            expected: expected.into(),
            got: got.into(),
        }
    }

    /// Shorthand for [`FileError::Parse`].
    pub fn parse(path: &Path, line: usize, message: impl Into<String>) -> Self {
        Self::Parse {
            path: path.to_path_buf(),
            line,
            message: message.into(),
        }
    }

    /// Shorthand for [`FileError::Empty`].
    pub fn empty(path: &Path, what: impl Into<String>) -> Self {
        Self::Empty {
            path: path.to_path_buf(),
            what: what.into(),
        }
    }

    /// The file or directory this error is about.
    pub fn path(&self) -> &Path {
        match self {
            Self::Io { path, .. }
            | Self::Format { path, .. }
            | Self::Parse { path, .. }
            | Self::Empty { path, .. }
            | Self::UnknownLayout { path, .. }
            | Self::Missing { path, .. } => path,
        }
    }
}
