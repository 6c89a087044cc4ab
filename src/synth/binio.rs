//! Little-endian encoding helpers for the ground-truth and training-set files: a growable
//! writer and a bounds-checked reader that reports truncation instead of panicking.

use glam::{Quat, Vec3};

/// Appends little-endian values to a byte buffer.
#[derive(Debug, Default)]
pub(crate) struct Writer {
    pub buf: Vec<u8>,
}

impl Writer {
    pub fn bytes(&mut self, b: &[u8]) {
        self.buf.extend_from_slice(b);
    }
    pub fn u32(&mut self, v: u32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn u16(&mut self, v: u16) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f32(&mut self, v: f32) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn f64(&mut self, v: f64) {
        self.buf.extend_from_slice(&v.to_le_bytes());
    }
    pub fn vec3(&mut self, v: Vec3) {
        self.f32(v.x);
        self.f32(v.y);
        self.f32(v.z);
    }
    pub fn quat(&mut self, q: Quat) {
        for c in q.to_array() {
            self.f32(c);
        }
    }
    /// A length-prefixed (u32) UTF-8 string.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32);
        self.bytes(s.as_bytes());
    }
}

/// Reads little-endian values; every read fails with a description once the data runs out.
#[derive(Debug)]
pub(crate) struct Reader<'a> {
    data: &'a [u8],
    pos: usize,
}

/// What went wrong while decoding (the caller adds the file name).
pub(crate) type DecodeResult<T> = Result<T, String>;

impl<'a> Reader<'a> {
    pub fn new(data: &'a [u8]) -> Self {
        Self { data, pos: 0 }
    }
    pub fn take(&mut self, n: usize, what: &str) -> DecodeResult<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        match end {
            Some(end) => {
                let s = &self.data[self.pos..end];
                self.pos = end;
                Ok(s)
            }
            None => Err(format!(
                "truncated: expected {n} bytes of {what} at offset {}, file has {}",
                self.pos,
                self.data.len()
            )),
        }
    }
    fn arr<const N: usize>(&mut self, what: &str) -> DecodeResult<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }
    pub fn u32(&mut self, what: &str) -> DecodeResult<u32> {
        self.arr::<4>(what).map(u32::from_le_bytes)
    }
    pub fn u16(&mut self, what: &str) -> DecodeResult<u16> {
        self.arr::<2>(what).map(u16::from_le_bytes)
    }
    pub fn f32(&mut self, what: &str) -> DecodeResult<f32> {
        self.arr::<4>(what).map(f32::from_le_bytes)
    }
    pub fn f64(&mut self, what: &str) -> DecodeResult<f64> {
        self.arr::<8>(what).map(f64::from_le_bytes)
    }
    pub fn vec3(&mut self, what: &str) -> DecodeResult<Vec3> {
        Ok(Vec3::new(self.f32(what)?, self.f32(what)?, self.f32(what)?))
    }
    pub fn quat(&mut self, what: &str) -> DecodeResult<Quat> {
        Ok(Quat::from_xyzw(
            self.f32(what)?,
            self.f32(what)?,
            self.f32(what)?,
            self.f32(what)?,
        ))
    }
    pub fn string(&mut self, what: &str) -> DecodeResult<String> {
        let n = self.u32(what)? as usize;
        let b = self.take(n, what)?;
        String::from_utf8(b.to_vec()).map_err(|_| format!("{what} is not UTF-8"))
    }
    /// Checks that a count read from the file fits in the remaining bytes at `item_size`
    /// bytes an item, so a corrupt count cannot trigger a huge allocation.
    pub fn check_count(&self, count: usize, item_size: usize, what: &str) -> DecodeResult<()> {
        let need = count.checked_mul(item_size);
        match need {
            Some(n) if n <= self.data.len() - self.pos => Ok(()),
            _ => Err(format!(
                "{what}: count {count} needs more data than the {} bytes left",
                self.data.len() - self.pos
            )),
        }
    }
    pub fn finished(&self) -> bool {
        self.pos == self.data.len()
    }
}

/// gzip-compresses `data` (level 6: the best size/time trade-off for these files).
pub(crate) fn gzip(data: &[u8]) -> std::io::Result<Vec<u8>> {
    use std::io::Write;
    let mut enc = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(6));
    enc.write_all(data)?;
    enc.finish()
}

/// Decompresses gzip data.
pub(crate) fn gunzip(data: &[u8]) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data).read_to_end(&mut out)?;
    Ok(out)
}

/// Quantises a barycentric weight in [0, 1] to u16 (1/65535 steps).
#[inline]
pub(crate) fn bary_to_u16(b: f32) -> u16 {
    (b.clamp(0.0, 1.0) * 65535.0).round() as u16
}

/// Inverse of [`bary_to_u16`].
#[inline]
pub(crate) fn bary_from_u16(q: u16) -> f32 {
    q as f32 / 65535.0
}
