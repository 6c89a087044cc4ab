//! CDR, the wire encoding of ROS 2 messages (OMG XCDR1, little-endian, as `rmw` writes
//! it): a four-byte encapsulation header (`00 01 00 00`: CDR, little-endian), then the
//! fields in order, each primitive aligned to its own size (at most 8) counted from the end
//! of the header. A string is a `u32` length that counts a closing NUL, the bytes and the
//! NUL; a sequence is a `u32` element count and the elements; a fixed-size array is its
//! elements alone.

/// Encodes one message. The `put_*` methods append fields in declaration order.
#[derive(Clone, Debug)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl Default for CdrWriter {
    fn default() -> Self {
        Self::new()
    }
}

impl CdrWriter {
    /// A message with its encapsulation header.
    pub fn new() -> Self {
        Self::reusing(Vec::new())
    }

    /// A message written into `buf` (cleared), for reuse across messages.
    pub fn reusing(mut buf: Vec<u8>) -> Self {
        buf.clear();
        buf.extend_from_slice(&CDR_LE);
        Self { buf }
    }

    /// The encoded message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }

    /// The bytes so far.
    pub fn as_bytes(&self) -> &[u8] {
        &self.buf
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - CDR_LE.len();
        let pad = offset.next_multiple_of(n) - offset;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    /// `uint8`, `byte`, `char`.
    pub fn put_u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// `bool`.
    pub fn put_bool(&mut self, v: bool) {
        self.buf.push(v as u8);
    }

    /// `uint32`.
    pub fn put_u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `int32`.
    pub fn put_i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float32`.
    pub fn put_f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float64`.
    pub fn put_f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `string`.
    pub fn put_str(&mut self, s: &str) {
        self.put_u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// The element count of a sequence (`T[]`); the elements follow.
    pub fn put_len(&mut self, n: usize) {
        self.put_u32(n as u32);
    }

    /// `uint8[]`.
    pub fn put_bytes(&mut self, bytes: &[u8]) {
        self.put_len(bytes.len());
        self.buf.extend_from_slice(bytes);
    }

    /// `builtin_interfaces/Time` from seconds (negative times clamp to zero).
    pub fn put_time(&mut self, seconds: f64) {
        let (sec, nanosec) = split_time(seconds);
        self.put_i32(sec);
        self.put_u32(nanosec);
    }

    /// `std_msgs/Header`.
    pub fn put_header(&mut self, seconds: f64, frame_id: &str) {
        self.put_time(seconds);
        self.put_str(frame_id);
    }
}

/// What is wrong with a CDR message.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// The message ends inside a field.
    #[error("truncated: {field} needs {need} bytes at offset {at}, the message has {len}")]
    Truncated {
        /// The field being read.
        field: &'static str,
        /// Bytes it needs.
        need: usize,
        /// Where it starts.
        at: usize,
        /// The message length.
        len: usize,
    },
    /// Not little- or big-endian plain CDR.
    #[error("encapsulation {0:02x?} is not plain CDR (00 00 or 00 01)")]
    Encapsulation([u8; 2]),
    /// A string that is not NUL-terminated UTF-8.
    #[error("{0} is not a NUL-terminated UTF-8 string")]
    BadString(&'static str),
}

/// Decodes one message written as [`CdrWriter`] writes (either byte order). Every read
/// names its field, so a damaged message says which field it ends in.
#[derive(Clone, Debug)]
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

impl<'a> CdrReader<'a> {
    /// A reader after the encapsulation header.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::Truncated {
                field: "encapsulation header",
                need: 4,
                at: 0,
                len: buf.len(),
            });
        }
        let little = match [buf[0], buf[1]] {
            [0, 1] => true,
            [0, 0] => false,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(Self {
            buf,
            pos: 4,
            little,
        })
    }

    fn take(&mut self, field: &'static str, n: usize, align: usize) -> Result<&'a [u8], CdrError> {
        let offset = self.pos - 4;
        let start = self.pos + (offset.next_multiple_of(align) - offset);
        let end = start.checked_add(n).filter(|&e| e <= self.buf.len());
        let Some(end) = end else {
            return Err(CdrError::Truncated {
                field,
                need: n,
                at: start,
                len: self.buf.len(),
            });
        };
        self.pos = end;
        Ok(&self.buf[start..end])
    }

    fn array<const N: usize>(&mut self, field: &'static str) -> Result<[u8; N], CdrError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(field, N, N)?);
        if !self.little {
            a.reverse();
        }
        Ok(a)
    }

    /// `uint8`, `byte`, `bool` (as 0/1).
    pub fn u8(&mut self, field: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(field, 1, 1)?[0])
    }

    /// `uint32`.
    pub fn u32(&mut self, field: &'static str) -> Result<u32, CdrError> {
        self.array(field).map(u32::from_le_bytes)
    }

    /// `int32`.
    pub fn i32(&mut self, field: &'static str) -> Result<i32, CdrError> {
        self.array(field).map(i32::from_le_bytes)
    }

    /// `float64`.
    pub fn f64(&mut self, field: &'static str) -> Result<f64, CdrError> {
        self.array(field).map(f64::from_le_bytes)
    }

    /// `string`.
    pub fn string(&mut self, field: &'static str) -> Result<&'a str, CdrError> {
        let n = self.u32(field)? as usize;
        let bytes = self.take(field, n, 1)?;
        match bytes.split_last() {
            Some((0, s)) => std::str::from_utf8(s).map_err(|_| CdrError::BadString(field)),
            None => Ok(""),
            _ => Err(CdrError::BadString(field)),
        }
    }

    /// `uint8[]`: the bytes, borrowed.
    pub fn bytes(&mut self, field: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.u32(field)? as usize;
        self.take(field, n, 1)
    }

    /// `float64[N]` (fixed size).
    pub fn f64_array<const N: usize>(&mut self, field: &'static str) -> Result<[f64; N], CdrError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64(field)?;
        }
        Ok(a)
    }

    /// `builtin_interfaces/Time` as seconds.
    pub fn time(&mut self, field: &'static str) -> Result<f64, CdrError> {
        let sec = self.i32(field)?;
        let nanosec = self.u32(field)?;
        Ok(sec as f64 + nanosec as f64 * 1e-9)
    }

    /// Whether the message is little-endian (its multi-byte payloads, such as image data,
    /// keep their own `is_bigendian` flag).
    pub fn little_endian(&self) -> bool {
        self.little
    }
}

/// Seconds as ROS 2 `(sec, nanosec)`, clamped to what `int32` seconds hold.
pub fn split_time(seconds: f64) -> (i32, u32) {
    if !seconds.is_finite() || seconds <= 0.0 {
        return (0, 0);
    }
    let seconds = seconds.min(i32::MAX as f64);
    let mut sec = seconds.floor();
    let mut nanosec = ((seconds - sec) * 1e9).round();
    if nanosec >= 1e9 {
        sec += 1.0;
        nanosec = 0.0;
    }
    (sec as i32, nanosec as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_are_aligned_from_the_end_of_the_header() {
        let mut w = CdrWriter::new();
        w.put_u8(7);
        w.put_u32(1);
        w.put_u8(2);
        w.put_f64(0.5);
        w.put_str("ab");
        let b = w.finish();
        assert_eq!(&b[..4], &CDR_LE);
        // u8 at 0, u32 at 4, u8 at 8, f64 at 16, string length at 24, "ab\0" at 28.
        assert_eq!(b[4], 7);
        assert_eq!(&b[8..12], &1u32.to_le_bytes());
        assert_eq!(b[12], 2);
        assert_eq!(&b[20..28], &0.5f64.to_le_bytes());
        assert_eq!(&b[28..32], &3u32.to_le_bytes());
        assert_eq!(&b[32..35], b"ab\0");
        assert_eq!(b.len(), 35);
    }

    #[test]
    fn what_the_writer_writes_the_reader_reads_and_a_cut_message_names_its_field() {
        let mut w = CdrWriter::new();
        w.put_header(12.25, "camera");
        w.put_u32(480);
        w.put_bytes(&[1, 2, 3]);
        w.put_f64(-0.5);
        let b = w.finish();
        let mut r = CdrReader::new(&b).unwrap();
        assert!((r.time("stamp").unwrap() - 12.25).abs() < 1e-9);
        assert_eq!(r.string("frame_id").unwrap(), "camera");
        assert_eq!(r.u32("height").unwrap(), 480);
        assert_eq!(r.bytes("data").unwrap(), &[1, 2, 3]);
        assert_eq!(r.f64("k").unwrap(), -0.5);
        let mut r = CdrReader::new(&b[..b.len() - 3]).unwrap();
        r.time("stamp").unwrap();
        r.string("frame_id").unwrap();
        r.u32("height").unwrap();
        r.bytes("data").unwrap();
        let e = r.f64("k").unwrap_err();
        assert!(
            e.to_string().starts_with("truncated: k needs 8 bytes"),
            "{e}"
        );
        assert!(matches!(
            CdrReader::new(&[0, 7, 0, 0]),
            Err(CdrError::Encapsulation([0, 7]))
        ));
    }

    #[test]
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(split_time(1.5), (1, 500_000_000));
        assert_eq!(split_time(-3.0), (0, 0));
        assert_eq!(split_time(f64::NAN), (0, 0));
        assert_eq!(split_time(2.999_999_999_9), (3, 0));
    }
}
