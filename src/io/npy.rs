//! NumPy `.npy` files (format version 1.0): a one-dimensional array of fixed-size records,
//! read by `numpy.load` as a structured array whose fields are named by the caller.
//!
//! The format is a magic string, a version, a little-endian header length and a Python
//! dict literal (`descr`, `fortran_order`, `shape`) padded with spaces so the data starts at
//! a multiple of 64 bytes, then the records, packed (NumPy's spec:
//! <https://numpy.org/doc/stable/reference/generated/numpy.lib.format.html>).

use super::FileError;
use std::io::Write;
use std::path::Path;

/// One field of a record: its name, NumPy type string (`<f4`, `<u4`, …) and element count
/// (1 for a scalar, 3 for a `(3,)` sub-array).
#[derive(Clone, Copy, Debug)]
pub struct Field {
    /// Field name (ASCII, no quotes).
    pub name: &'static str,
    /// NumPy type string, little-endian.
    pub dtype: &'static str,
    /// Elements (sub-array length; 1 for a scalar).
    pub count: usize,
}

impl Field {
    /// A scalar field.
    pub const fn scalar(name: &'static str, dtype: &'static str) -> Self {
        Self::array(name, dtype, 1)
    }

    /// A fixed-length sub-array field (`(count,)`).
    pub const fn array(name: &'static str, dtype: &'static str, count: usize) -> Self {
        Self { name, dtype, count }
    }
}

/// The header of a `.npy` file holding `len` records of `fields`.
pub fn header(fields: &[Field], len: usize) -> Vec<u8> {
    let descr: Vec<String> = fields
        .iter()
        .map(|f| {
            if f.count == 1 {
                format!("('{}', '{}')", f.name, f.dtype)
            } else {
                format!("('{}', '{}', ({},))", f.name, f.dtype, f.count)
            }
        })
        .collect();
    let mut dict = format!(
        "{{'descr': [{}], 'fortran_order': False, 'shape': ({len},), }}",
        descr.join(", ")
    );
    // Magic (6) + version (2) + length (2) + dict + '\n', padded to a multiple of 64.
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat(unpadded.next_multiple_of(64) - unpadded));
    dict.push('\n');
    let mut out = Vec::with_capacity(10 + dict.len());
    out.extend_from_slice(b"\x93NUMPY\x01\x00");
    out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out
}

/// Writes `len` records to `path`: the header, then `records` (already packed, little-endian,
/// `len` times the record size). A record stream of the wrong length is an error naming the
/// file, not a file NumPy would refuse.
pub fn write_records(
    path: &Path,
    fields: &[Field],
    len: usize,
    records: &[u8],
) -> Result<(), FileError> {
    let size: usize = fields.iter().map(|f| f.count * type_size(f.dtype)).sum();
    if records.len() != len * size {
        return Err(FileError::format(
            path,
            format!("{len} records of {size} bytes"),
            format!("{} bytes", records.len()),
        ));
    }
    let mut file =
        std::io::BufWriter::new(std::fs::File::create(path).map_err(|e| FileError::io(path, e))?);
    file.write_all(&header(fields, len))
        .and_then(|_| file.write_all(records))
        .and_then(|_| file.flush())
        .map_err(|e| FileError::io(path, e))
}

/// Bytes of one element of a NumPy type string (`<f4` → 4).
fn type_size(dtype: &str) -> usize {
    dtype
        .trim_start_matches(['<', '>', '|', '='])
        .get(1..)
        .and_then(|n| n.parse().ok())
        .unwrap_or(0)
}

#[cfg(test)]
mod tests {
    use super::*;

    const FIELDS: [Field; 2] = [
        Field::array("xyz", "<f4", 3),
        Field::scalar("vertex", "<u4"),
    ];

    #[test]
    fn the_header_is_padded_so_the_records_start_on_64_bytes() {
        for len in [0, 7, 123_456] {
            let h = header(&FIELDS, len);
            assert_eq!(h.len() % 64, 0);
            assert!(h.starts_with(b"\x93NUMPY\x01\x00"));
            assert_eq!(*h.last().unwrap(), b'\n');
            let dict = std::str::from_utf8(&h[10..]).unwrap();
            assert!(dict.contains("('xyz', '<f4', (3,)), ('vertex', '<u4')"));
            assert!(dict.contains(&format!("'shape': ({len},)")));
            assert_eq!(u16::from_le_bytes([h[8], h[9]]) as usize, h.len() - 10);
        }
    }

    #[test]
    fn records_of_the_wrong_size_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let err = write_records(&p, &FIELDS, 2, &[0u8; 17]).unwrap_err();
        assert!(err.to_string().contains("2 records of 16 bytes"), "{err}");
        write_records(&p, &FIELDS, 2, &[0u8; 32]).unwrap();
        assert_eq!(std::fs::metadata(&p).unwrap().len(), 128 + 32);
    }
}
