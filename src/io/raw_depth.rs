//! Headerless little-endian `u16` depth dumps (the Kinect/libfreenect "raw" format).
//!
//! Such a file carries no size, so the caller supplies it (from `camera.toml` or the
//! default 640×480) and a file is only accepted when it is exactly `2·w·h` bytes long.

use crate::frame::DepthImage;
use crate::io::FileError;
use std::path::Path;

/// Reads a raw dump of `width×height` little-endian `u16` samples.
pub fn read_raw_depth(path: &Path, width: u32, height: u32) -> Result<DepthImage, FileError> {
    let bytes = std::fs::read(path).map_err(|e| FileError::io(path, e))?;
    decode_raw_depth(&bytes, path, width, height)
}

/// Decodes raw dump bytes already in memory; `path` names the file in errors.
pub fn decode_raw_depth(
    bytes: &[u8],
    path: &Path,
    width: u32,
    height: u32,
) -> Result<DepthImage, FileError> {
    let n = width as usize * height as usize;
    if n == 0 {
        return Err(FileError::empty(path, "a raw depth size of 0 pixels"));
    }
    if bytes.len() != 2 * n {
        return Err(FileError::format(
            path,
            format!(
                "{} bytes (a headerless {width}×{height} little-endian u16 depth dump)",
                2 * n
            ),
            format!("{} bytes", bytes.len()),
        ));
    }
    let data = bytes
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    Ok(DepthImage {
        width,
        height,
        data,
    })
}

/// Writes `depth` as a headerless little-endian `u16` dump.
pub fn write_raw_depth(path: &Path, depth: &DepthImage) -> Result<(), FileError> {
    let bytes: Vec<u8> = depth.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).map_err(|e| FileError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_size_check() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("frame.raw");
        let img = DepthImage {
            width: 3,
            height: 2,
            data: vec![0, 1, 256, 65535, 1000, 4242],
        };
        write_raw_depth(&p, &img).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 12);
        assert_eq!(read_raw_depth(&p, 3, 2).unwrap(), img);
        let err = read_raw_depth(&p, 4, 2).unwrap_err();
        assert!(matches!(err, FileError::Format { .. }));
        assert!(
            err.to_string().contains("frame.raw") && err.to_string().contains("16 bytes"),
            "{err}"
        );
    }
}
