//! Errors of the preprocess stage. An empty frame or a frame without a person is not an
//! error (the [`Scan`](super::Scan) is empty and its stats say why); these are for input
//! that contradicts itself.

/// Inconsistent input or configuration. Every frame variant names the frame.
#[derive(Debug, thiserror::Error)]
pub enum PreprocessError {
    /// A buffer's length does not match the size the frame declares.
    #[error("frame {index} ({name}): {what} holds {got} samples, expected {expected}")]
    BufferSize {
        /// Frame index in the recording.
        index: usize,
        /// Frame file name.
        name: String,
        /// Which buffer ("depth", "rgb", "cloud colours", …).
        what: &'static str,
        /// Its length.
        got: usize,
        /// The length the declared size implies.
        expected: usize,
    },
    /// The colour image is not the size of the depth image it should be registered to.
    #[error(
        "frame {index} ({name}): colour image is {rgb_width}×{rgb_height}, depth is \
         {width}×{height}; expected a registered colour image of the same size"
    )]
    RgbSizeMismatch {
        /// Frame index in the recording.
        index: usize,
        /// Frame file name.
        name: String,
        /// Depth width.
        width: u32,
        /// Depth height.
        height: u32,
        /// Colour width.
        rgb_width: u32,
        /// Colour height.
        rgb_height: u32,
    },
    /// The camera model cannot describe this frame.
    #[error("frame {index} ({name}): camera {camera:?}: {why}")]
    Camera {
        /// Frame index in the recording.
        index: usize,
        /// Frame file name.
        name: String,
        /// The camera's name.
        camera: String,
        /// What is wrong with it.
        why: String,
    },
    /// The configuration is contradictory.
    #[error("preprocess configuration: {what}")]
    Config {
        /// What is wrong.
        what: String,
    },
}
