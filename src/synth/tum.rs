//! Writing the TUM RGB-D layout: `rgb/` and `depth/` PNGs named by timestamp, the
//! `rgb.txt`, `depth.txt` and `associations.txt` indexes, and `camera.toml`.

use crate::camera::CameraConfig;
use crate::frame::{DepthImage, RgbImage};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A TUM-layout write error, naming the file.
#[derive(Debug, thiserror::Error)]
pub enum TumWriteError {
    /// The file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The PNG or JPEG encoder failed.
    #[error("{path}: image encoding failed: {message}")]
    Png {
        /// The file.
        path: PathBuf,
        /// The encoder's message.
        message: String,
    },
    /// The image buffer does not match its size.
    #[error("{path}: image is {width}×{height} but holds {len} samples")]
    BadImage {
        /// The file.
        path: PathBuf,
        /// Declared width.
        width: u32,
        /// Declared height.
        height: u32,
        /// Samples present.
        len: usize,
    },
}

/// How the colour images are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RgbFormat {
    /// Lossless 8-bit RGB PNG (what TUM recordings use).
    Png,
    /// Baseline JPEG at the given quality (1–100): about a third of the PNG's size for the
    /// shaded images of the virtual Kinect, for recordings that must stay small.
    Jpeg {
        /// JPEG quality, 1–100.
        quality: u8,
    },
}

impl RgbFormat {
    /// File extension without the dot.
    pub fn extension(self) -> &'static str {
        match self {
            RgbFormat::Png => "png",
            RgbFormat::Jpeg { .. } => "jpg",
        }
    }
}

/// The timestamp string of a frame: seconds with six decimals, as TUM names its files.
pub fn timestamp_name(t: f64) -> String {
    format!("{t:.6}")
}

fn encode_png(
    path: &Path,
    width: u32,
    height: u32,
    color: png::ColorType,
    depth: png::BitDepth,
    bytes: &[u8],
) -> Result<Vec<u8>, TumWriteError> {
    let png_err = |e: png::EncodingError| TumWriteError::Png {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, width, height);
        enc.set_color(color);
        enc.set_depth(depth);
        // Best compression keeps the shipped recordings small; noisy 16-bit depth gains
        // most from the per-row adaptive filter choice.
        enc.set_compression(png::Compression::Best);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut w = enc.write_header().map_err(png_err)?;
        w.write_image_data(bytes).map_err(png_err)?;
        w.finish().map_err(png_err)?;
    }
    Ok(out)
}

/// Encodes a 16-bit grayscale depth PNG (big-endian samples, as PNG requires).
pub fn encode_depth_png(path: &Path, depth: &DepthImage) -> Result<Vec<u8>, TumWriteError> {
    if depth.data.len() != depth.width as usize * depth.height as usize {
        return Err(TumWriteError::BadImage {
            path: path.to_path_buf(),
            width: depth.width,
            height: depth.height,
            len: depth.data.len(),
        });
    }
    let be: Vec<u8> = depth.data.iter().flat_map(|d| d.to_be_bytes()).collect();
    encode_png(
        path,
        depth.width,
        depth.height,
        png::ColorType::Grayscale,
        png::BitDepth::Sixteen,
        &be,
    )
}

/// Encodes an 8-bit RGB PNG.
pub fn encode_rgb_png(path: &Path, rgb: &RgbImage) -> Result<Vec<u8>, TumWriteError> {
    if rgb.data.len() != rgb.width as usize * rgb.height as usize * 3 {
        return Err(TumWriteError::BadImage {
            path: path.to_path_buf(),
            width: rgb.width,
            height: rgb.height,
            len: rgb.data.len() / 3,
        });
    }
    encode_png(
        path,
        rgb.width,
        rgb.height,
        png::ColorType::Rgb,
        png::BitDepth::Eight,
        &rgb.data,
    )
}

/// Encodes a colour image in `format`.
pub fn encode_rgb(
    path: &Path,
    rgb: &RgbImage,
    format: RgbFormat,
) -> Result<Vec<u8>, TumWriteError> {
    match format {
        RgbFormat::Png => encode_rgb_png(path, rgb),
        RgbFormat::Jpeg { quality } => {
            if rgb.data.len() != rgb.width as usize * rgb.height as usize * 3 {
                return Err(TumWriteError::BadImage {
                    path: path.to_path_buf(),
                    width: rgb.width,
                    height: rgb.height,
                    len: rgb.data.len() / 3,
                });
            }
            let mut out = Vec::new();
            image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, quality.clamp(1, 100))
                .encode(
                    &rgb.data,
                    rgb.width,
                    rgb.height,
                    image::ExtendedColorType::Rgb8,
                )
                .map_err(|e| TumWriteError::Png {
                    path: path.to_path_buf(),
                    message: e.to_string(),
                })?;
            Ok(out)
        }
    }
}

/// Writes `data` to `path`, creating parent folders.
pub fn write_bytes(path: &Path, data: &[u8]) -> Result<(), TumWriteError> {
    let io = |source| TumWriteError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(io)?;
    }
    std::fs::write(path, data).map_err(io)
}

/// Writes `rgb.txt`, `depth.txt` and `associations.txt` for frames at `timestamps`
/// (RGB and depth share each timestamp; colour files end in `rgb_extension`), plus
/// `camera.toml`.
pub fn write_indexes(
    root: &Path,
    timestamps: &[f64],
    rgb_extension: &str,
    camera: &CameraConfig,
    generator: &str,
) -> Result<(), TumWriteError> {
    let mut rgb = String::new();
    let mut depth = String::new();
    let mut assoc = String::new();
    rgb.push_str(&format!(
        "# color images\n# file: '{generator}'\n# timestamp filename\n"
    ));
    depth.push_str(&format!(
        "# depth maps\n# file: '{generator}'\n# timestamp filename\n"
    ));
    for &t in timestamps {
        let s = timestamp_name(t);
        let e = rgb_extension;
        rgb.push_str(&format!("{s} rgb/{s}.{e}\n"));
        depth.push_str(&format!("{s} depth/{s}.png\n"));
        assoc.push_str(&format!("{s} rgb/{s}.{e} {s} depth/{s}.png\n"));
    }
    write_bytes(&root.join("rgb.txt"), rgb.as_bytes())?;
    write_bytes(&root.join("depth.txt"), depth.as_bytes())?;
    write_bytes(&root.join("associations.txt"), assoc.as_bytes())?;
    let toml = toml::to_string(camera).map_err(|e| TumWriteError::Io {
        path: root.join("camera.toml"),
        source: std::io::Error::other(e.to_string()),
    })?;
    let mut text = Vec::new();
    let _ = writeln!(
        text,
        "# Camera of this recording (deformstream CameraConfig): pinhole intrinsics in pixels,\n\
         # depth PNG units per metre."
    );
    text.extend_from_slice(toml.as_bytes());
    write_bytes(&root.join("camera.toml"), &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_png_round_trips_through_the_png_decoder() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("d.png");
        let depth = DepthImage {
            width: 5,
            height: 2,
            data: vec![0, 1, 400, 1234, 4500, 65535, 7, 8, 9, 10],
        };
        let bytes = encode_depth_png(&path, &depth).unwrap();
        let dec = png::Decoder::new(std::io::Cursor::new(bytes));
        let mut r = dec.read_info().unwrap();
        let mut buf = vec![0u8; r.output_buffer_size()];
        let info = r.next_frame(&mut buf).unwrap();
        assert_eq!(info.bit_depth, png::BitDepth::Sixteen);
        let back: Vec<u16> = buf[..info.buffer_size()]
            .chunks(2)
            .map(|c| u16::from_be_bytes([c[0], c[1]]))
            .collect();
        assert_eq!(back, depth.data);
        let bad = DepthImage {
            width: 5,
            height: 3,
            data: vec![0; 10],
        };
        assert!(encode_depth_png(&path, &bad).is_err());
    }
}
