//! The live-frame wire format: one message per frame over a TCP stream, little-endian.
//!
//! ```text
//! offset size  field
//! 0      4     magic "DSF1"
//! 4      4     u32 width            (pixels, 1..=4096)
//! 8      4     u32 height           (pixels, 1..=4096)
//! 12     8     f64 timestamp        (seconds, sensor clock)
//! 20     4     f32 fx   24 4 f32 fy   28 4 f32 cx   32 4 f32 cy   (pixels)
//! 36     4     f32 depth_scale_per_metre
//! 40     1     u8 flags             (bit 0: an RGB8 image follows the depth)
//! 41     3     reserved (0)
//! 44     2·w·h depth, u16 per pixel, row-major
//! …      3·w·h RGB8, when flags bit 0 is set
//! ```

use crate::camera::{CameraConfig, Intrinsics};
use crate::frame::{DepthImage, Frame, FrameData, RgbImage};

/// Magic bytes opening every message.
pub const MAGIC: [u8; 4] = *b"DSF1";
/// Header length in bytes.
pub const HEADER_LEN: usize = 44;
/// Largest accepted image side, pixels (bounds what a peer can make us allocate).
pub const MAX_SIDE: u32 = 4096;

/// Why a message was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ProtocolError {
    /// The stream is not speaking this protocol (or lost sync).
    #[error(
        "bad magic {0:?}: expected \"DSF1\" (is the sender speaking the deformstream protocol?)"
    )]
    BadMagic([u8; 4]),
    /// Image size out of range.
    #[error("frame size {0}x{1} out of range 1..={MAX_SIDE}")]
    BadSize(u32, u32),
    /// Intrinsics or depth scale not finite and positive.
    #[error("bad camera in header: {0}")]
    BadCamera(String),
    /// Flag bits or reserved bytes this version does not know (a newer or confused sender).
    #[error(
        "unknown flags {flags:#04x} / reserved bytes {reserved:?}: expected only bit 0 and zeros"
    )]
    BadFlags {
        /// The flags byte.
        flags: u8,
        /// The three reserved bytes.
        reserved: [u8; 3],
    },
}

/// A parsed header: what follows and how to interpret it.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Sensor timestamp, seconds.
    pub timestamp: f64,
    /// Camera of this frame.
    pub camera: CameraConfig,
    /// Whether an RGB image follows the depth.
    pub has_rgb: bool,
}

impl Header {
    /// Bytes of payload after the header.
    pub fn payload_len(&self) -> usize {
        let px = self.camera.intrinsics.pixel_count();
        px * 2 + if self.has_rgb { px * 3 } else { 0 }
    }
}

fn f32_at(b: &[u8; HEADER_LEN], at: usize) -> f32 {
    f32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn u32_at(b: &[u8; HEADER_LEN], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Parses and validates a header.
pub fn parse_header(b: &[u8; HEADER_LEN]) -> Result<Header, ProtocolError> {
    let magic = [b[0], b[1], b[2], b[3]];
    if magic != MAGIC {
        return Err(ProtocolError::BadMagic(magic));
    }
    let (w, h) = (u32_at(b, 4), u32_at(b, 8));
    if !(1..=MAX_SIDE).contains(&w) || !(1..=MAX_SIDE).contains(&h) {
        return Err(ProtocolError::BadSize(w, h));
    }
    let mut ts = [0u8; 8];
    ts.copy_from_slice(&b[12..20]);
    let timestamp = f64::from_le_bytes(ts);
    let (fx, fy, cx, cy, scale) = (
        f32_at(b, 20),
        f32_at(b, 24),
        f32_at(b, 28),
        f32_at(b, 32),
        f32_at(b, 36),
    );
    let positive = |v: f32| v.is_finite() && v > 0.0;
    let sane = positive(fx)
        && positive(fy)
        && cx.is_finite()
        && cy.is_finite()
        && positive(scale)
        && timestamp.is_finite();
    if !sane {
        return Err(ProtocolError::BadCamera(format!(
            "fx {fx} fy {fy} cx {cx} cy {cy} scale {scale} timestamp {timestamp}"
        )));
    }
    let reserved = [b[41], b[42], b[43]];
    if b[40] & !1 != 0 || reserved != [0; 3] {
        return Err(ProtocolError::BadFlags {
            flags: b[40],
            reserved,
        });
    }
    Ok(Header {
        timestamp,
        has_rgb: b[40] & 1 != 0,
        camera: CameraConfig {
            name: "live".into(),
            intrinsics: Intrinsics {
                width: w,
                height: h,
                fx,
                fy,
                cx,
                cy,
            },
            depth_scale_per_metre: scale,
        },
    })
}

/// Builds a frame from a header and its payload (`payload.len() == header.payload_len()`).
pub fn frame_from_payload(header: Header, payload: &[u8], index: usize, peer: &str) -> Frame {
    let k = header.camera.intrinsics;
    let px = k.pixel_count();
    let depth: Vec<u16> = payload[..2 * px]
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    let rgb = header.has_rgb.then(|| RgbImage {
        width: k.width,
        height: k.height,
        data: payload[2 * px..5 * px].to_vec(),
    });
    Frame {
        index,
        timestamp: header.timestamp,
        name: format!("{peer}#{index}"),
        camera: header.camera,
        data: FrameData::Rgbd {
            depth: DepthImage {
                width: k.width,
                height: k.height,
                data: depth,
            },
            rgb,
        },
    }
}

/// Serialises a depth (+ optional RGB) frame into one message.
pub fn encode(
    timestamp: f64,
    camera: &CameraConfig,
    depth: &DepthImage,
    rgb: Option<&RgbImage>,
    out: &mut Vec<u8>,
) {
    let k = &camera.intrinsics;
    out.clear();
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&depth.width.to_le_bytes());
    out.extend_from_slice(&depth.height.to_le_bytes());
    out.extend_from_slice(&timestamp.to_le_bytes());
    for v in [k.fx, k.fy, k.cx, k.cy, camera.depth_scale_per_metre] {
        out.extend_from_slice(&v.to_le_bytes());
    }
    let rgb = rgb.filter(|c| c.width == depth.width && c.height == depth.height);
    out.extend_from_slice(&[u8::from(rgb.is_some()), 0, 0, 0]);
    for d in &depth.data {
        out.extend_from_slice(&d.to_le_bytes());
    }
    if let Some(c) = rgb {
        out.extend_from_slice(&c.data);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let cam = CameraConfig::kinect_v1_mm();
        let depth = DepthImage {
            width: 4,
            height: 3,
            data: (0..12).map(|i| i * 100).collect(),
        };
        let rgb = RgbImage {
            width: 4,
            height: 3,
            data: (0..36).collect(),
        };
        let mut buf = Vec::new();
        encode(12.5, &cam, &depth, Some(&rgb), &mut buf);
        let mut h = [0u8; HEADER_LEN];
        h.copy_from_slice(&buf[..HEADER_LEN]);
        let header = parse_header(&h).unwrap();
        assert_eq!(header.payload_len(), buf.len() - HEADER_LEN);
        let f = frame_from_payload(header, &buf[HEADER_LEN..], 7, "peer");
        assert_eq!(f.timestamp, 12.5);
        match f.data {
            FrameData::Rgbd {
                depth: d,
                rgb: Some(c),
            } => {
                assert_eq!(d, depth);
                assert_eq!(c, rgb);
            }
            other => panic!("unexpected {other:?}"),
        }
        let mut bad = h;
        bad[0] = b'X';
        assert!(matches!(
            parse_header(&bad),
            Err(ProtocolError::BadMagic(_))
        ));
        let mut bad = h;
        bad[4..8].copy_from_slice(&100_000u32.to_le_bytes());
        assert_eq!(parse_header(&bad), Err(ProtocolError::BadSize(100_000, 3)));
        let mut bad = h;
        bad[20..24].copy_from_slice(&f32::NAN.to_le_bytes());
        assert!(matches!(
            parse_header(&bad),
            Err(ProtocolError::BadCamera(_))
        ));
        let mut bad = h;
        bad[40] = 7;
        assert!(matches!(
            parse_header(&bad),
            Err(ProtocolError::BadFlags { flags: 7, .. })
        ));
        let mut bad = h;
        bad[43] = 1;
        assert!(matches!(
            parse_header(&bad),
            Err(ProtocolError::BadFlags { .. })
        ));
    }
}
