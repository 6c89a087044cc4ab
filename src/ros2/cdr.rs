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
    fn times_split_into_seconds_and_nanoseconds() {
        assert_eq!(split_time(1.5), (1, 500_000_000));
        assert_eq!(split_time(-3.0), (0, 0));
        assert_eq!(split_time(f64::NAN), (0, 0));
        assert_eq!(split_time(2.999_999_999_9), (3, 0));
    }
}
