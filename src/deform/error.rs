//! Errors of the deformation basis.

use std::path::PathBuf;

/// Everything that can go wrong while sampling nodes, building, caching or applying a basis.
#[derive(Debug, thiserror::Error)]
pub enum DeformError {
    /// The template has no vertices, or a triangle names a vertex that does not exist.
    #[error("template: {0}")]
    BadTemplate(String),

    /// Some template vertices (or nodes) are not supported by enough well-conditioned nodes.
    /// The message names how many, where they are and what the worst one looks like.
    #[error("{0}")]
    Uncovered(String),

    /// A caller buffer has the wrong length for this basis.
    #[error("{what}: expected {expected} entries, got {got}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// Length the basis needs.
        expected: usize,
        /// Length that was passed.
        got: usize,
    },

    /// A point has fewer than four non-coplanar supporting nodes (docs/design.md §3: M must be invertible).
    #[error(
        "point ({x:.4}, {y:.4}, {z:.4}) is supported by {count} nodes with moment-matrix \
         condition {condition:.3e} (needs ≥ 4 non-coplanar nodes)"
    )]
    Unsupported {
        /// Point coordinates.
        x: f64,
        /// Point coordinates.
        y: f64,
        /// Point coordinates.
        z: f64,
        /// Number of nodes within the support radius.
        count: usize,
        /// Condition number of the moment matrix (∞ when singular).
        condition: f64,
    },

    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },

    /// A node file or cache file is malformed or belongs to another template.
    #[error("{path}: {message}")]
    BadFile {
        /// The file.
        path: PathBuf,
        /// What was wrong with it.
        message: String,
    },

    /// Invalid configuration value.
    #[error("invalid configuration: {0}")]
    Config(String),

    /// The sparse-to-dense solve failed (no keypoints, or non-finite values).
    #[error("densify: {0}")]
    Densify(String),
}

impl DeformError {
    /// Shorthand for a dimension check.
    pub(crate) fn check_len(what: &'static str, expected: usize, got: usize) -> Result<(), Self> {
        if expected == got {
            Ok(())
        } else {
            Err(Self::Dimension {
                what,
                expected,
                got,
            })
        }
    }
}
