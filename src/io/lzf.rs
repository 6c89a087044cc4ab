//! LZF decompression (the codec of PCD's `DATA binary_compressed`).
//!
//! Format (liblzf): a stream of runs, each starting with a control byte `c`.
//! - `c < 32`: a literal run of `c + 1` bytes follows.
//! - otherwise a back-reference: length `c >> 5` (7 means "7 + next byte"), plus 2;
//!   offset `((c & 31) << 8 | next byte) + 1` bytes back from the end of the output.
//!   The copy may overlap its own output (run-length style), so it goes byte by byte.

/// Why an LZF stream could not be decoded.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum LzfError {
    /// The input ended inside a run.
    #[error("LZF stream truncated at input byte {0}")]
    Truncated(usize),
    /// A back-reference points before the start of the output.
    #[error("LZF back-reference at input byte {at} reaches {offset} bytes back, only {available} decoded")]
    BadReference {
        /// Input position of the control byte.
        at: usize,
        /// The offset it asked for.
        offset: usize,
        /// Bytes decoded so far.
        available: usize,
    },
    /// The stream decodes to more bytes than the header announced.
    #[error("LZF stream decodes to more than the announced {0} bytes")]
    Overflow(usize),
    /// The stream decodes to fewer bytes than announced.
    #[error("LZF stream decodes to {got} bytes, {expected} announced")]
    Short {
        /// Announced size.
        expected: usize,
        /// Decoded size.
        got: usize,
    },
}

/// Decompresses `input` into exactly `expected_len` bytes, appended to a cleared `out`.
pub fn decompress_into(
    input: &[u8],
    expected_len: usize,
    out: &mut Vec<u8>,
) -> Result<(), LzfError> {
    out.clear();
    out.reserve(expected_len);
    let mut i = 0;
    while let Some(&ctrl) = input.get(i) {
        let at = i;
        i += 1;
        if ctrl < 32 {
            let len = ctrl as usize + 1;
            let run = input.get(i..i + len).ok_or(LzfError::Truncated(at))?;
            if out.len() + len > expected_len {
                return Err(LzfError::Overflow(expected_len));
            }
            out.extend_from_slice(run);
            i += len;
        } else {
            let mut len = (ctrl >> 5) as usize;
            if len == 7 {
                len += *input.get(i).ok_or(LzfError::Truncated(at))? as usize;
                i += 1;
            }
            len += 2;
            let low = *input.get(i).ok_or(LzfError::Truncated(at))? as usize;
            i += 1;
            let offset = (((ctrl & 0x1f) as usize) << 8 | low) + 1;
            if offset > out.len() {
                return Err(LzfError::BadReference {
                    at,
                    offset,
                    available: out.len(),
                });
            }
            if out.len() + len > expected_len {
                return Err(LzfError::Overflow(expected_len));
            }
            let start = out.len() - offset;
            if offset >= len {
                out.extend_from_within(start..start + len);
            } else {
                // Overlapping copy: the output from `start` is periodic with period
                // `offset`, so copying its own growing prefix extends it correctly.
                let mut remaining = len;
                while remaining > 0 {
                    let k = remaining.min(out.len() - start);
                    out.extend_from_within(start..start + k);
                    remaining -= k;
                }
            }
        }
    }
    if out.len() != expected_len {
        return Err(LzfError::Short {
            expected: expected_len,
            got: out.len(),
        });
    }
    Ok(())
}

/// Decompresses `input` into a new buffer of exactly `expected_len` bytes.
pub fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, LzfError> {
    let mut out = Vec::new();
    decompress_into(input, expected_len, &mut out)?;
    Ok(out)
}

/// Encodes `data` as a valid LZF stream of literal runs only (no compression). Enough
/// to write `binary_compressed` PCD files that any LZF decoder reads.
pub fn encode_literal(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(data.len() + data.len() / 32 + 1);
    for chunk in data.chunks(32) {
        out.push((chunk.len() - 1) as u8);
        out.extend_from_slice(chunk);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn literal_runs_round_trip() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        assert_eq!(
            decompress(&encode_literal(&data), data.len()).unwrap(),
            data
        );
        assert_eq!(decompress(&[], 0).unwrap(), Vec::<u8>::new());
    }

    #[test]
    fn short_and_long_back_references() {
        // "abc" then a reference of length 3+2=5... encoded by hand:
        // literal run of 3: [2, a, b, c]; back-ref len field 3 (len 5), offset 3 -> ctrl = 3<<5 | 0, low = 2.
        let stream = [2, b'a', b'b', b'c', 3 << 5, 2];
        assert_eq!(decompress(&stream, 8).unwrap(), b"abcabcab");
        // Overlapping run: one 'x' then a reference offset 1, length 7+3+2 = 12 (extended length byte).
        let stream = [0, b'x', 7 << 5, 3, 0];
        assert_eq!(decompress(&stream, 13).unwrap(), vec![b'x'; 13]);
    }

    #[test]
    fn corrupt_streams_are_errors_not_panics() {
        assert_eq!(decompress(&[5, 1, 2], 6), Err(LzfError::Truncated(0)));
        assert!(matches!(
            decompress(&[0, 1, 1 << 5, 9], 4),
            Err(LzfError::BadReference { .. })
        ));
        assert_eq!(decompress(&[1, 1, 2], 1), Err(LzfError::Overflow(1)));
        assert_eq!(
            decompress(&[0, 1], 2),
            Err(LzfError::Short {
                expected: 2,
                got: 1
            })
        );
        assert_eq!(decompress(&[7 << 5], 9), Err(LzfError::Truncated(0)));
        // Arbitrary garbage never panics.
        let mut state = 12345u32;
        for _ in 0..2000 {
            let n = (state % 64) as usize;
            let junk: Vec<u8> = (0..n)
                .map(|_| {
                    state = state.wrapping_mul(1_103_515_245).wrapping_add(12_345);
                    (state >> 16) as u8
                })
                .collect();
            let _ = decompress(&junk, (state % 200) as usize);
        }
    }
}
