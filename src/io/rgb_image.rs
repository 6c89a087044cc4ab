//! 8-bit colour images (JPEG/PNG) through the `image` crate.

use crate::frame::RgbImage;
use crate::io::FileError;
use std::path::Path;

/// Reads a JPEG or PNG colour image as 8-bit RGB (grayscale and 16-bit inputs are
/// converted; alpha is dropped).
pub fn read_rgb(path: &Path) -> Result<RgbImage, FileError> {
    let reader = image::ImageReader::open(path)
        .map_err(|e| FileError::io(path, e))?
        .with_guessed_format()
        .map_err(|e| FileError::io(path, e))?;
    let img = reader.decode().map_err(|e| match e {
        image::ImageError::IoError(io) => FileError::io(path, io),
        other => FileError::format(
            path,
            "a JPEG or PNG colour image",
            format!("undecodable data ({other})"),
        ),
    })?;
    to_rgb(img).ok_or_else(|| FileError::empty(path, "a 0-pixel colour image"))
}

/// A decoded image as 8-bit RGB; `None` when it has no pixels.
fn to_rgb(img: image::DynamicImage) -> Option<RgbImage> {
    let rgb = img.into_rgb8();
    let (width, height) = rgb.dimensions();
    (width > 0 && height > 0).then(|| RgbImage {
        width,
        height,
        data: rgb.into_raw(),
    })
}

/// Decodes JPEG or PNG bytes (a ROS `CompressedImage`'s data) as 8-bit RGB; the error is
/// what is wrong with the data, for the caller to name its source.
pub fn decode_rgb(bytes: &[u8]) -> Result<RgbImage, String> {
    let img = image::load_from_memory(bytes).map_err(|e| format!("undecodable data ({e})"))?;
    to_rgb(img).ok_or_else(|| "a 0-pixel image".into())
}

/// Writes an RGB image as PNG (tests and synthetic recordings).
pub fn write_rgb_png(path: &Path, rgb: &RgbImage) -> Result<(), FileError> {
    image::save_buffer_with_format(
        path,
        &rgb.data,
        rgb.width,
        rgb.height,
        image::ExtendedColorType::Rgb8,
        image::ImageFormat::Png,
    )
    .map_err(|e| match e {
        image::ImageError::IoError(io) => FileError::io(path, io),
        other => FileError::format(
            path,
            format!("{}×{} RGB8 pixels", rgb.width, rgb.height),
            other.to_string(),
        ),
    })
}
