//! PCD point clouds (PCL's format, v0.7): `DATA ascii`, `binary` and `binary_compressed`
//! (LZF, fields stored one after another), organised (`HEIGHT > 1`) or not.
//!
//! Coordinates come from the `x y z` fields (`F` 4 or 8 bytes, or integers); colour from an
//! `rgb`/`rgba` field of 4 bytes, packed `0x00RRGGBB` (PCL stores it as the bit pattern of a
//! float, or as an unsigned int). Organised clouds keep invalid points as NaN so point
//! indices remain pixel indices; unorganised clouds drop them (see [`CloudReport`]).

use crate::frame::PointCloud;
use crate::io::lzf;
use crate::io::ply::sanitise_cloud;
use crate::io::{CloudReport, FileError};
use glam::Vec3;
use std::path::Path;

/// How the payload of a PCD file is stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdData {
    /// One text line per point.
    Ascii,
    /// Packed little-endian records, one per point.
    Binary,
    /// LZF-compressed, field after field.
    BinaryCompressed,
}

#[derive(Clone, Debug, PartialEq)]
struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

impl Field {
    fn bytes(&self) -> usize {
        self.size * self.count
    }
}

/// The parsed PCD header.
#[derive(Clone, Debug, PartialEq)]
pub struct PcdHeader {
    fields: Vec<Field>,
    /// Points per row (the whole cloud when unorganised).
    pub width: u32,
    /// Rows (1 when unorganised).
    pub height: u32,
    /// Number of points.
    pub points: usize,
    /// Payload encoding.
    pub data: PcdData,
    /// Byte offset of the payload in the file.
    data_offset: usize,
}

impl PcdHeader {
    /// True when the cloud is an image-shaped grid.
    pub fn is_organised(&self) -> bool {
        self.height > 1
    }

    /// The field names, in file order.
    pub fn field_names(&self) -> Vec<&str> {
        self.fields.iter().map(|f| f.name.as_str()).collect()
    }

    fn point_step(&self) -> usize {
        self.fields.iter().map(Field::bytes).sum()
    }

    fn find(&self, names: &[&str]) -> Option<usize> {
        self.fields
            .iter()
            .position(|f| names.contains(&f.name.as_str()))
    }
}

/// Largest point count we allocate for before checking the payload (a corrupt header must
/// not allocate gigabytes).
const MAX_POINTS: usize = 1 << 27;

/// Parses the header of PCD bytes; `path` names the file in errors.
pub fn parse_header(bytes: &[u8], path: &Path) -> Result<PcdHeader, FileError> {
    let mut fields: Vec<Field> = Vec::new();
    let (mut sizes, mut kinds, mut counts) =
        (None::<Vec<usize>>, None::<Vec<u8>>, None::<Vec<usize>>);
    let (mut width, mut height, mut points) = (None::<u32>, None::<u32>, None::<usize>);
    let mut pos = 0;
    let mut line_no = 0;
    loop {
        line_no += 1;
        let rest = bytes.get(pos..).unwrap_or(&[]);
        if rest.is_empty() {
            return Err(FileError::parse(
                path,
                line_no,
                "PCD header ended before a DATA line",
            ));
        }
        let end = rest
            .iter()
            .position(|&b| b == b'\n')
            .map_or(rest.len(), |e| e + 1);
        let line = std::str::from_utf8(&rest[..end])
            .map_err(|_| FileError::parse(path, line_no, "PCD header line is not text"))?
            .trim();
        pos += end;
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut tok = line.split_whitespace();
        let key = tok.next().unwrap_or_default().to_ascii_uppercase();
        let values: Vec<&str> = tok.collect();
        let num = |v: &str| -> Result<usize, FileError> {
            v.parse::<usize>().map_err(|_| {
                FileError::parse(
                    path,
                    line_no,
                    format!("{key}: `{v}` is not a non-negative integer"),
                )
            })
        };
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => {
                fields = values
                    .iter()
                    .map(|n| Field {
                        name: n.to_string(),
                        size: 0,
                        kind: b'F',
                        count: 1,
                    })
                    .collect()
            }
            "SIZE" => sizes = Some(values.iter().map(|v| num(v)).collect::<Result<_, _>>()?),
            "COUNT" => counts = Some(values.iter().map(|v| num(v)).collect::<Result<_, _>>()?),
            "TYPE" => {
                kinds = Some(
                    values
                        .iter()
                        .map(|v| match v.as_bytes() {
                            [k @ (b'F' | b'I' | b'U')] => Ok(*k),
                            _ => Err(FileError::parse(
                                path,
                                line_no,
                                format!("TYPE `{v}`: expected F, I or U"),
                            )),
                        })
                        .collect::<Result<_, _>>()?,
                )
            }
            "WIDTH" | "HEIGHT" | "POINTS" => {
                let v = values.first().ok_or_else(|| {
                    FileError::parse(path, line_no, format!("{key} needs a value"))
                })?;
                let v = num(v)?;
                let as_u32 = || {
                    u32::try_from(v).map_err(|_| {
                        FileError::parse(path, line_no, format!("{key} {v} is too large"))
                    })
                };
                match key.as_str() {
                    "WIDTH" => width = Some(as_u32()?),
                    "HEIGHT" => height = Some(as_u32()?),
                    _ => points = Some(v),
                }
            }
            "DATA" => {
                let data = match values.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                    Some("ascii") => PcdData::Ascii,
                    Some("binary") => PcdData::Binary,
                    Some("binary_compressed") => PcdData::BinaryCompressed,
                    other => {
                        return Err(FileError::parse(
                            path,
                            line_no,
                            format!(
                                "DATA {}: expected ascii, binary or binary_compressed",
                                other.unwrap_or("")
                            ),
                        ))
                    }
                };
                let n = fields.len();
                if n == 0 {
                    return Err(FileError::parse(path, line_no, "no FIELDS before DATA"));
                }
                let sizes =
                    sizes.ok_or_else(|| FileError::parse(path, line_no, "no SIZE before DATA"))?;
                let kinds =
                    kinds.ok_or_else(|| FileError::parse(path, line_no, "no TYPE before DATA"))?;
                let counts = counts.unwrap_or_else(|| vec![1; n]);
                if sizes.len() != n || kinds.len() != n || counts.len() != n {
                    return Err(FileError::parse(
                        path,
                        line_no,
                        format!(
                            "{n} FIELDS but {} SIZE, {} TYPE and {} COUNT entries",
                            sizes.len(),
                            kinds.len(),
                            counts.len()
                        ),
                    ));
                }
                for (i, f) in fields.iter_mut().enumerate() {
                    f.size = sizes[i];
                    f.kind = kinds[i];
                    f.count = counts[i];
                    let ok = match f.kind {
                        b'F' => matches!(f.size, 4 | 8),
                        _ => matches!(f.size, 1 | 2 | 4 | 8),
                    };
                    if !ok || f.count == 0 {
                        return Err(FileError::parse(
                            path,
                            line_no,
                            format!(
                                "field `{}`: TYPE {} SIZE {} COUNT {} is not valid",
                                f.name, f.kind as char, f.size, f.count
                            ),
                        ));
                    }
                }
                let width =
                    width.ok_or_else(|| FileError::parse(path, line_no, "no WIDTH before DATA"))?;
                let height = height.unwrap_or(1).max(1);
                let grid = width as usize * height as usize;
                let points = points.unwrap_or(grid);
                if points != grid {
                    return Err(FileError::parse(
                        path,
                        line_no,
                        format!("POINTS {points} but WIDTH×HEIGHT = {width}×{height} = {grid}"),
                    ));
                }
                if points > MAX_POINTS {
                    return Err(FileError::parse(
                        path,
                        line_no,
                        format!("POINTS {points} exceeds {MAX_POINTS}"),
                    ));
                }
                return Ok(PcdHeader {
                    fields,
                    width,
                    height,
                    points,
                    data,
                    data_offset: pos,
                });
            }
            other => {
                return Err(FileError::parse(
                    path,
                    line_no,
                    format!("unknown PCD header keyword `{other}`"),
                ));
            }
        }
    }
}

/// Reads the little-endian scalar at `b` as f64 according to the field's type.
#[inline]
fn scalar(b: &[u8], f: &Field) -> f64 {
    let mut a = [0u8; 8];
    a[..f.size].copy_from_slice(&b[..f.size]);
    match (f.kind, f.size) {
        (b'F', 4) => f32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        (b'F', _) => f64::from_le_bytes(a),
        (b'U', 1) => a[0] as f64,
        (b'U', 2) => u16::from_le_bytes([a[0], a[1]]) as f64,
        (b'U', 4) => u32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        (b'U', _) => u64::from_le_bytes(a) as f64,
        (_, 1) => a[0] as i8 as f64,
        (_, 2) => i16::from_le_bytes([a[0], a[1]]) as f64,
        (_, 4) => i32::from_le_bytes([a[0], a[1], a[2], a[3]]) as f64,
        _ => i64::from_le_bytes(a) as f64,
    }
}

/// The common case (`F 4`) without the generic widening.
#[inline]
fn scalar_f32(b: &[u8], f: &Field) -> f32 {
    if f.kind == b'F' && f.size == 4 {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    } else {
        scalar(b, f) as f32
    }
}

#[inline]
fn unpack_rgb(bits: u32) -> [u8; 3] {
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8]
}

/// Reads a PCD cloud; see [`read_pcd_report`] for the NaN/Inf handling.
pub fn read_pcd(path: &Path) -> Result<PointCloud, FileError> {
    read_pcd_report(path).map(|(c, _)| c)
}

/// Reads a PCD cloud and reports how many points were non-finite or dropped.
pub fn read_pcd_report(path: &Path) -> Result<(PointCloud, CloudReport), FileError> {
    let bytes = std::fs::read(path).map_err(|e| FileError::io(path, e))?;
    decode_pcd(&bytes, path)
}

/// Decodes PCD bytes already in memory; `path` names the file in errors.
pub fn decode_pcd(bytes: &[u8], path: &Path) -> Result<(PointCloud, CloudReport), FileError> {
    let h = parse_header(bytes, path)?;
    if h.points == 0 {
        return Err(FileError::empty(path, "a PCD cloud with POINTS 0"));
    }
    let (ix, iy, iz) = match (h.find(&["x"]), h.find(&["y"]), h.find(&["z"])) {
        (Some(x), Some(y), Some(z)) => (x, y, z),
        _ => {
            return Err(FileError::format(
                path,
                "PCD fields x, y and z",
                format!("FIELDS {}", h.field_names().join(" ")),
            ))
        }
    };
    let icolor = h.find(&["rgb", "rgba"]).filter(|&i| h.fields[i].size == 4);
    let payload = bytes.get(h.data_offset..).unwrap_or(&[]);
    let n = h.points;
    let mut points = Vec::with_capacity(n);
    let mut colors = icolor.map(|_| Vec::with_capacity(n));
    match h.data {
        PcdData::Ascii => {
            let mut lines = payload
                .split(|&b| b == b'\n')
                .map(|l| l.strip_suffix(b"\r").unwrap_or(l))
                .filter(|l| !l.iter().all(u8::is_ascii_whitespace));
            // Token index of each field's first value.
            let mut first = Vec::with_capacity(h.fields.len());
            let mut t = 0;
            for f in &h.fields {
                first.push(t);
                t += f.count;
            }
            let per_line = t;
            let mut tokens: Vec<&str> = Vec::with_capacity(per_line);
            for i in 0..n {
                let line = lines.next().ok_or_else(|| {
                    FileError::format(
                        path,
                        format!("{n} ascii points"),
                        format!("{i} (file truncated)"),
                    )
                })?;
                let line = std::str::from_utf8(line)
                    .map_err(|_| FileError::parse(path, 0, format!("point {i}: not text")))?;
                tokens.clear();
                tokens.extend(line.split_whitespace());
                if tokens.len() != per_line {
                    return Err(FileError::parse(
                        path,
                        0,
                        format!(
                            "point {i}: expected {per_line} values, got {}",
                            tokens.len()
                        ),
                    ));
                }
                let value = |fi: usize| -> Result<f64, FileError> {
                    let s = tokens[first[fi]];
                    s.parse::<f64>().map_err(|_| {
                        FileError::parse(path, 0, format!("point {i}: `{s}` is not a number"))
                    })
                };
                points.push(Vec3::new(
                    value(ix)? as f32,
                    value(iy)? as f32,
                    value(iz)? as f32,
                ));
                if let (Some(ic), Some(colors)) = (icolor, colors.as_mut()) {
                    let s = tokens[first[ic]];
                    // PCL writes float-typed rgb as the float whose bits are the packed colour.
                    let bits = if h.fields[ic].kind == b'F' {
                        s.parse::<f32>().map(f32::to_bits).ok()
                    } else {
                        s.parse::<u32>()
                            .ok()
                            .or_else(|| s.parse::<i64>().ok().map(|v| v as u32))
                    }
                    .ok_or_else(|| {
                        FileError::parse(
                            path,
                            0,
                            format!("point {i}: colour `{s}` is not a number"),
                        )
                    })?;
                    colors.push(unpack_rgb(bits));
                }
            }
            if lines.next().is_some() {
                return Err(FileError::format(
                    path,
                    format!("{n} ascii points (POINTS {n})"),
                    "more lines of points after them: the header's count is wrong",
                ));
            }
        }
        PcdData::Binary | PcdData::BinaryCompressed => {
            let step = h.point_step();
            let need = step * n;
            let decompressed;
            let (data, aos) = if h.data == PcdData::Binary {
                if payload.len() < need {
                    return Err(FileError::format(
                        path,
                        format!("{need} bytes of binary point data ({n} points × {step} bytes)"),
                        format!("{} bytes (file truncated)", payload.len()),
                    ));
                }
                // Less than a point of padding (a newline) is tolerated; whole points are not.
                if payload.len() - need >= step.max(1) {
                    return Err(FileError::format(
                        path,
                        format!("{need} bytes of binary point data ({n} points × {step} bytes)"),
                        format!("{} bytes: the header's point count is wrong", payload.len()),
                    ));
                }
                (payload, true)
            } else {
                let word = |k: usize| {
                    payload
                        .get(k..k + 4)
                        .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize)
                };
                let (Some(csize), Some(usize_)) = (word(0), word(4)) else {
                    return Err(FileError::format(
                        path,
                        "compressed and uncompressed sizes after DATA",
                        "end of file",
                    ));
                };
                if usize_ != need {
                    return Err(FileError::format(
                        path,
                        format!("an uncompressed size of {need} bytes ({n} points × {step} bytes)"),
                        format!("{usize_}"),
                    ));
                }
                let compressed = payload.get(8..8 + csize).ok_or_else(|| {
                    FileError::format(
                        path,
                        format!("{csize} bytes of LZF data"),
                        format!("{} bytes (file truncated)", payload.len().saturating_sub(8)),
                    )
                })?;
                decompressed = lzf::decompress(compressed, need).map_err(|e| {
                    FileError::format(path, "valid LZF-compressed point data", e.to_string())
                })?;
                (&decompressed[..], false)
            };
            // binary: records of `step` bytes; binary_compressed: each field's values for all
            // points stored contiguously, fields in header order.
            let mut soa_start = Vec::with_capacity(h.fields.len());
            let mut aos_offset = Vec::with_capacity(h.fields.len());
            let (mut s, mut o) = (0, 0);
            for f in &h.fields {
                soa_start.push(s);
                aos_offset.push(o);
                s += n * f.bytes();
                o += f.bytes();
            }
            // (first byte, stride) of a field's values; the sizes were checked above, so
            // every slice below lies inside `data`.
            let column = |fi: usize| {
                if aos {
                    (aos_offset[fi], step)
                } else {
                    (soa_start[fi], h.fields[fi].bytes())
                }
            };
            let values = |fi: usize| {
                let (start, stride) = column(fi);
                let f = &h.fields[fi];
                data[start..]
                    .chunks(stride)
                    .take(n)
                    .map(move |c| scalar_f32(c, f))
            };
            points.extend(
                values(ix)
                    .zip(values(iy))
                    .zip(values(iz))
                    .map(|((x, y), z)| Vec3::new(x, y, z)),
            );
            if let (Some(ic), Some(colors)) = (icolor, colors.as_mut()) {
                let (start, stride) = column(ic);
                colors.extend(
                    data[start..]
                        .chunks(stride)
                        .take(n)
                        .map(|b| unpack_rgb(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
                );
            }
        }
    }
    let cloud = PointCloud {
        points,
        colors,
        organised: h.is_organised().then_some((h.width, h.height)),
    };
    let (cloud, report) = sanitise_cloud(cloud);
    if cloud.points.is_empty() {
        return Err(FileError::empty(
            path,
            format!("all {n} points have NaN/Inf coordinates"),
        ));
    }
    Ok((cloud, report))
}

/// Writes a cloud as PCD (`x y z` float, plus `rgb` as a packed unsigned int when the cloud
/// has colours). Organised clouds keep their grid. `BinaryCompressed` writes a valid LZF
/// stream made of literal runs (correct but not smaller).
pub fn write_pcd(path: &Path, cloud: &PointCloud, data: PcdData) -> Result<(), FileError> {
    let n = cloud.points.len();
    if let Some(c) = &cloud.colors {
        if c.len() != n {
            return Err(FileError::format(
                path,
                format!("{n} colours (one per point)"),
                format!("{}", c.len()),
            ));
        }
    }
    let (w, h) = match cloud.organised {
        Some((w, h)) if w as usize * h as usize == n => (w, h),
        Some((w, h)) => {
            return Err(FileError::format(
                path,
                format!("{w}×{h} points for the organised grid"),
                format!("{n}"),
            ))
        }
        None => (
            u32::try_from(n)
                .map_err(|_| FileError::format(path, "fewer than 2^32 points", format!("{n}")))?,
            1,
        ),
    };
    let color = cloud.colors.as_deref();
    let packed = |i: usize| color.map(|c| u32::from_be_bytes([0, c[i][0], c[i][1], c[i][2]]));
    let mut out = String::new();
    out.push_str(
        "# .PCD v0.7 - Point Cloud Data file format (written by deformstream)\nVERSION 0.7\n",
    );
    if color.is_some() {
        out.push_str("FIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F U\nCOUNT 1 1 1 1\n");
    } else {
        out.push_str("FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n");
    }
    let mode = match data {
        PcdData::Ascii => "ascii",
        PcdData::Binary => "binary",
        PcdData::BinaryCompressed => "binary_compressed",
    };
    out.push_str(&format!(
        "WIDTH {w}\nHEIGHT {h}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {mode}\n"
    ));
    let mut bytes = out.into_bytes();
    match data {
        PcdData::Ascii => {
            let mut text = String::new();
            for (i, p) in cloud.points.iter().enumerate() {
                text.push_str(&format!("{} {} {}", p.x, p.y, p.z));
                if let Some(c) = packed(i) {
                    text.push_str(&format!(" {c}"));
                }
                text.push('\n');
            }
            bytes.extend_from_slice(text.as_bytes());
        }
        PcdData::Binary => {
            for (i, p) in cloud.points.iter().enumerate() {
                for v in p.to_array() {
                    bytes.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(c) = packed(i) {
                    bytes.extend_from_slice(&c.to_le_bytes());
                }
            }
        }
        PcdData::BinaryCompressed => {
            let mut soa = Vec::with_capacity(n * 16);
            for axis in 0..3 {
                for p in &cloud.points {
                    soa.extend_from_slice(&p[axis].to_le_bytes());
                }
            }
            if color.is_some() {
                for i in 0..n {
                    soa.extend_from_slice(&packed(i).unwrap_or(0).to_le_bytes());
                }
            }
            let compressed = lzf::encode_literal(&soa);
            let len32 = |v: usize| {
                u32::try_from(v).map_err(|_| {
                    FileError::format(path, "under 4 GiB of point data", format!("{v} bytes"))
                })
            };
            bytes.extend_from_slice(&len32(compressed.len())?.to_le_bytes());
            bytes.extend_from_slice(&len32(soa.len())?.to_le_bytes());
            bytes.extend_from_slice(&compressed);
        }
    }
    std::fs::write(path, bytes).map_err(|e| FileError::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_a_hand_written_ascii_pcd_with_float_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.pcd");
        // 4.2108e+06 is the float whose bits are 0x00_40_40_40 -> (64,64,64).
        let rgb = f32::from_bits(0x0040_4040);
        std::fs::write(
            &p,
            format!(
                "# comment\nVERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n\
                 WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n\
                 1 2 3 {rgb:e}\nnan nan nan {rgb:e}\n-1 0.5 2 {rgb:e}\n"
            ),
        )
        .unwrap();
        let (c, r) = read_pcd_report(&p).unwrap();
        assert_eq!(
            r,
            CloudReport {
                declared_points: 3,
                non_finite: 1,
                dropped: 1
            }
        );
        assert_eq!(
            c.points,
            vec![Vec3::new(1.0, 2.0, 3.0), Vec3::new(-1.0, 0.5, 2.0)]
        );
        assert_eq!(c.colors.unwrap(), vec![[64, 64, 64]; 2]);
        assert_eq!(c.organised, None);
    }

    #[test]
    fn all_three_encodings_round_trip_organised_with_colour() {
        let dir = tempfile::tempdir().unwrap();
        let points: Vec<Vec3> = (0..12)
            .map(|i| {
                if i == 5 {
                    Vec3::NAN
                } else {
                    Vec3::new(i as f32 * 0.25, -(i as f32), 1.0 + i as f32 / 7.0)
                }
            })
            .collect();
        let colors: Vec<[u8; 3]> = (0..12u8)
            .map(|i| [i, 255 - i, i.wrapping_mul(17)])
            .collect();
        let cloud = PointCloud {
            points,
            colors: Some(colors),
            organised: Some((4, 3)),
        };
        for mode in [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed] {
            let p = dir.path().join(format!("{mode:?}.pcd"));
            write_pcd(&p, &cloud, mode).unwrap();
            let (back, report) = read_pcd_report(&p).unwrap();
            assert_eq!(report.non_finite, 1, "{mode:?}");
            assert_eq!(back.organised, Some((4, 3)));
            assert_eq!(back.colors, cloud.colors);
            for (a, b) in back.points.iter().zip(&cloud.points) {
                assert!(a == b || (a.is_nan() && b.is_nan()), "{mode:?}: {a} vs {b}");
            }
        }
    }

    #[test]
    fn truncated_and_inconsistent_files_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let cloud = PointCloud {
            points: vec![Vec3::ONE; 10],
            colors: None,
            organised: None,
        };
        for mode in [PcdData::Ascii, PcdData::Binary, PcdData::BinaryCompressed] {
            let p = dir.path().join("t.pcd");
            write_pcd(&p, &cloud, mode).unwrap();
            let bytes = std::fs::read(&p).unwrap();
            std::fs::write(&p, &bytes[..bytes.len() - 20]).unwrap();
            let err = read_pcd(&p).unwrap_err();
            assert!(err.to_string().contains("t.pcd"), "{mode:?}: {err}");
        }
        let p = dir.path().join("h.pcd");
        std::fs::write(&p, "FIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n0 0 0\n1 1 1\n").unwrap();
        assert!(matches!(read_pcd(&p), Err(FileError::Parse { .. })));
        std::fs::write(&p, "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n0 0 0\n").unwrap();
        assert!(matches!(read_pcd(&p), Err(FileError::Parse { .. })));
        std::fs::write(
            &p,
            "FIELDS a b\nSIZE 4 4\nTYPE F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n0 0\n",
        )
        .unwrap();
        assert!(matches!(read_pcd(&p), Err(FileError::Format { .. })));
        // More points than the header declares: an error, not a silent cut.
        std::fs::write(
            &p,
            "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n0 0 0\n1 1 1\n",
        )
        .unwrap();
        let err = read_pcd(&p).unwrap_err().to_string();
        assert!(
            err.contains("h.pcd") && err.contains("count is wrong"),
            "{err}"
        );
        let b = dir.path().join("b.pcd");
        write_pcd(&b, &cloud, PcdData::Binary).unwrap();
        let mut bytes = std::fs::read(&b).unwrap();
        bytes.extend_from_slice(&[0x3f; 12]);
        std::fs::write(&b, &bytes).unwrap();
        let err = read_pcd(&b).unwrap_err().to_string();
        assert!(err.contains("count is wrong"), "{err}");
        bytes.truncate(bytes.len() - 12);
        bytes.push(b'\n');
        std::fs::write(&b, &bytes).unwrap();
        assert_eq!(
            read_pcd(&b).unwrap().points.len(),
            10,
            "a trailing newline is fine"
        );
    }
}
