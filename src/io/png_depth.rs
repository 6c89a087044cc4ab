//! 16-bit grayscale PNG depth images (TUM, Redwood, Skeltrack conversions).
//!
//! This is on the per-frame hot path, so it drives the `png` crate directly: no colour
//! transformations, the decoder writes straight into the `u16` buffer of the
//! [`DepthImage`] (viewed as bytes) and a single in-place pass turns PNG's big-endian
//! samples into native `u16`. [`DepthPngReader`] also keeps the compressed file bytes in a
//! reused buffer, so steady-state decoding allocates nothing but the output image.

use crate::frame::DepthImage;
use crate::io::FileError;
use std::io::Read;
use std::path::Path;

/// Largest image we agree to allocate for (8192×8192): a corrupt header must not make us
/// try to allocate gigabytes.
pub const MAX_PIXELS: u64 = 1 << 26;

/// What a PNG's header says about the image, read without decoding pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PngHeader {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Colour type as stored.
    pub color: png::ColorType,
    /// Bits per sample as stored.
    pub bit_depth: png::BitDepth,
}

impl PngHeader {
    /// True for the one layout a depth PNG may have: 16-bit, one channel.
    pub fn is_depth16(&self) -> bool {
        self.color == png::ColorType::Grayscale && self.bit_depth == png::BitDepth::Sixteen
    }

    /// Human-readable "8-bit RGB"-style description, for error messages.
    pub fn describe(&self) -> String {
        describe_layout(self.color, self.bit_depth)
    }
}

/// "16-bit grayscale", "8-bit RGB", … for error messages.
pub fn describe_layout(color: png::ColorType, bit_depth: png::BitDepth) -> String {
    let bits = match bit_depth {
        png::BitDepth::One => 1,
        png::BitDepth::Two => 2,
        png::BitDepth::Four => 4,
        png::BitDepth::Eight => 8,
        png::BitDepth::Sixteen => 16,
    };
    let color = match color {
        png::ColorType::Grayscale => "grayscale",
        png::ColorType::Rgb => "RGB",
        png::ColorType::Indexed => "palette",
        png::ColorType::GrayscaleAlpha => "grayscale+alpha",
        png::ColorType::Rgba => "RGBA",
    };
    format!("{bits}-bit {color}")
}

const EXPECTED: &str = "a 16-bit grayscale depth PNG";

/// Reads only the PNG header (IHDR) of `path`.
pub fn probe_png(path: &Path) -> Result<PngHeader, FileError> {
    let file = std::fs::File::open(path).map_err(|e| FileError::io(path, e))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::with_capacity(256, file));
    let info = decoder.read_header_info().map_err(|e| {
        FileError::format(path, "a PNG image", format!("an unreadable header ({e})"))
    })?;
    Ok(PngHeader {
        width: info.width,
        height: info.height,
        color: info.color_type,
        bit_depth: info.bit_depth,
    })
}

/// Decodes a 16-bit grayscale PNG held in memory into `out`, reusing `out.data`'s
/// allocation. `path` is only used in error messages.
pub fn decode_depth_png(bytes: &[u8], path: &Path, out: &mut DepthImage) -> Result<(), FileError> {
    let corrupt = |e: png::DecodingError| {
        FileError::format(path, EXPECTED, format!("corrupt or truncated data ({e})"))
    };
    let mut decoder = png::Decoder::new(bytes);
    decoder.set_transformations(png::Transformations::IDENTITY);
    let mut reader = decoder.read_info().map_err(corrupt)?;
    let (width, height, color, bit_depth) = {
        let info = reader.info();
        (info.width, info.height, info.color_type, info.bit_depth)
    };
    if color != png::ColorType::Grayscale || bit_depth != png::BitDepth::Sixteen {
        return Err(FileError::format(
            path,
            EXPECTED,
            describe_layout(color, bit_depth),
        ));
    }
    let pixels = u64::from(width) * u64::from(height);
    if pixels == 0 || pixels > MAX_PIXELS {
        return Err(FileError::format(
            path,
            format!("{EXPECTED} of 1 to {MAX_PIXELS} pixels"),
            format!("{width}×{height}"),
        ));
    }
    let n = pixels as usize;
    out.data.clear();
    out.data.resize(n, 0);
    let bytes_out: &mut [u8] = bytemuck::cast_slice_mut(&mut out.data);
    if reader.output_buffer_size() != bytes_out.len() {
        return Err(FileError::format(
            path,
            format!("{} bytes of 16-bit samples", bytes_out.len()),
            format!("a decoder buffer of {} bytes", reader.output_buffer_size()),
        ));
    }
    reader.next_frame(bytes_out).map_err(corrupt)?;
    // PNG stores 16-bit samples big-endian; one pass turns them into native u16.
    for v in &mut out.data {
        *v = u16::from_be(*v);
    }
    out.width = width;
    out.height = height;
    Ok(())
}

/// A depth PNG reader that keeps its file buffer between frames.
#[derive(Debug, Default)]
pub struct DepthPngReader {
    file_bytes: Vec<u8>,
}

impl DepthPngReader {
    /// A reader with empty buffers (they grow on the first frame).
    pub fn new() -> Self {
        Self::default()
    }

    /// Reads and decodes `path` into `out` (reusing both buffers).
    pub fn read_into(&mut self, path: &Path, out: &mut DepthImage) -> Result<(), FileError> {
        self.file_bytes.clear();
        std::fs::File::open(path)
            .and_then(|mut f| f.read_to_end(&mut self.file_bytes))
            .map_err(|e| FileError::io(path, e))?;
        decode_depth_png(&self.file_bytes, path, out)
    }

    /// Reads and decodes `path` into a new image.
    pub fn read(&mut self, path: &Path) -> Result<DepthImage, FileError> {
        let mut out = DepthImage {
            width: 0,
            height: 0,
            data: Vec::new(),
        };
        self.read_into(path, &mut out)?;
        Ok(out)
    }
}

/// Reads a 16-bit grayscale depth PNG.
pub fn read_depth_png(path: &Path) -> Result<DepthImage, FileError> {
    DepthPngReader::new().read(path)
}

/// Writes `depth` as a 16-bit grayscale PNG (fast compression: these are test fixtures and
/// synthetic recordings, written once and read many times).
pub fn write_depth_png(path: &Path, depth: &DepthImage) -> Result<(), FileError> {
    let n = depth.width as usize * depth.height as usize;
    if depth.data.len() != n || n == 0 {
        return Err(FileError::format(
            path,
            format!(
                "{}×{} = {n} depth samples (non-empty)",
                depth.width, depth.height
            ),
            format!("{} samples", depth.data.len()),
        ));
    }
    let file = std::fs::File::create(path).map_err(|e| FileError::io(path, e))?;
    let mut encoder = png::Encoder::new(std::io::BufWriter::new(file), depth.width, depth.height);
    encoder.set_color(png::ColorType::Grayscale);
    encoder.set_depth(png::BitDepth::Sixteen);
    encoder.set_compression(png::Compression::Fast);
    let to_io = |e: png::EncodingError| FileError::io(path, std::io::Error::other(e));
    let mut writer = encoder.write_header().map_err(to_io)?;
    let be: Vec<u8> = depth.data.iter().flat_map(|v| v.to_be_bytes()).collect();
    writer.write_image_data(&be).map_err(to_io)?;
    writer.finish().map_err(to_io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: u32, h: u32) -> DepthImage {
        DepthImage {
            width: w,
            height: h,
            data: (0..w * h).map(|i| (i * 37 % 65_521) as u16).collect(),
        }
    }

    #[test]
    fn round_trips_and_reuses_the_buffer() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let img = gradient(33, 17);
        write_depth_png(&p, &img).unwrap();
        let header = probe_png(&p).unwrap();
        assert!(header.is_depth16());
        assert_eq!((header.width, header.height), (33, 17));
        let mut reader = DepthPngReader::new();
        let mut out = DepthImage {
            width: 0,
            height: 0,
            data: Vec::with_capacity(4096),
        };
        let cap = out.data.capacity();
        reader.read_into(&p, &mut out).unwrap();
        assert_eq!(out, img);
        assert_eq!(out.data.capacity(), cap, "the output buffer must be reused");
    }

    #[test]
    fn rejects_8bit_and_truncated_files() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.png");
        let f = std::fs::File::create(&p).unwrap();
        let mut enc = png::Encoder::new(f, 4, 4);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.write_header()
            .unwrap()
            .write_image_data(&[7u8; 48])
            .unwrap();
        let err = read_depth_png(&p).unwrap_err();
        assert!(matches!(err, FileError::Format { .. }));
        assert!(err.to_string().contains("8-bit RGB"), "{err}");

        let good = dir.path().join("good.png");
        write_depth_png(&good, &gradient(64, 64)).unwrap();
        let bytes = std::fs::read(&good).unwrap();
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let err = read_depth_png(&cut).unwrap_err();
        assert!(matches!(err, FileError::Format { .. }), "{err}");
        assert!(err.to_string().contains("cut.png"));
    }
}
