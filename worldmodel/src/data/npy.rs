//! The numpy `.npy` container for the frame arrays: uint8, C order, 3-D `[N, H, W]`.
//!
//! Written as format version 1.0 (what `numpy.save` writes for such a header); versions 2.0 and
//! 3.0 (a 4-byte header length) are read too, so arrays saved by any numpy load. Only what the
//! dataset needs is supported: other dtypes, Fortran order or other ranks are rejected by name.

use std::io::Write;
use std::path::Path;

use super::error::DataError;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// A 3-D uint8 array in C order.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyU8 {
    pub shape: [usize; 3],
    pub data: Vec<u8>,
}

/// The bytes of a version 1.0 `.npy` file holding `data` with `shape`.
pub fn encode_u8(shape: [usize; 3], data: &[u8]) -> Vec<u8> {
    debug_assert_eq!(shape.iter().product::<usize>(), data.len());
    let dict = format!(
        "{{'descr': '|u1', 'fortran_order': False, 'shape': ({}, {}, {}), }}",
        shape[0], shape[1], shape[2]
    );
    // magic (6) + version (2) + header length (2) + dict + padding + '\n', a multiple of 64
    // bytes (numpy aligns the data so it can be memory-mapped).
    let unpadded = 10 + dict.len() + 1;
    let pad = (64 - unpadded % 64) % 64;
    let header_len = dict.len() + pad + 1;
    let mut out = Vec::with_capacity(10 + header_len + data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header_len as u16).to_le_bytes());
    out.extend_from_slice(dict.as_bytes());
    out.extend(std::iter::repeat_n(b' ', pad));
    out.push(b'\n');
    out.extend_from_slice(data);
    out
}

/// Writes `data` with `shape` to `path` as a version 1.0 `.npy` file.
pub fn write_u8(path: &Path, shape: [usize; 3], data: &[u8]) -> Result<(), DataError> {
    let bytes = encode_u8(shape, data);
    let mut f = std::fs::File::create(path).map_err(|e| DataError::io(path, e))?;
    f.write_all(&bytes).map_err(|e| DataError::io(path, e))?;
    Ok(())
}

/// Reads a uint8 `[N, H, W]` `.npy` file.
pub fn read_u8(path: &Path) -> Result<NpyU8, DataError> {
    let bytes = std::fs::read(path).map_err(|e| DataError::io(path, e))?;
    decode_u8(&bytes).map_err(|message| DataError::Npy {
        path: path.to_path_buf(),
        message,
    })
}

/// Parses the bytes of a `.npy` file; the error says what was expected.
pub fn decode_u8(bytes: &[u8]) -> Result<NpyU8, String> {
    if bytes.len() < 10 || &bytes[..6] != MAGIC {
        return Err("not a numpy .npy file: expected the magic bytes \\x93NUMPY".into());
    }
    let major = bytes[6];
    let (header_len, start): (usize, usize) = match major {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err("truncated .npy header".into());
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => {
            return Err(format!(
                "npy format version {v}.{}: expected 1.0 (or 2.0/3.0)",
                bytes[7]
            ))
        }
    };
    let end = start
        .checked_add(header_len)
        .filter(|e| *e <= bytes.len())
        .ok_or("truncated .npy header: the header length runs past the end of the file")?;
    let header = std::str::from_utf8(&bytes[start..end])
        .map_err(|_| "the .npy header is not text (expected a Python dict literal)")?;
    let descr = dict_value(header, "descr").ok_or("the .npy header has no 'descr'")?;
    let descr = descr.trim_matches(|c| c == '\'' || c == '"');
    if !matches!(descr, "|u1" | "u1" | "<u1" | ">u1" | "=u1") {
        return Err(format!(
            "dtype '{descr}': expected uint8 ('|u1'); convert with frames.astype(np.uint8)"
        ));
    }
    let fortran =
        dict_value(header, "fortran_order").ok_or("the .npy header has no 'fortran_order'")?;
    if fortran != "False" {
        return Err(format!(
            "fortran_order {fortran}: expected False (C order; use np.ascontiguousarray)"
        ));
    }
    let shape_text = dict_value(header, "shape").ok_or("the .npy header has no 'shape'")?;
    let dims: Vec<usize> = shape_text
        .trim_start_matches('(')
        .trim_end_matches(')')
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| s.parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("shape {shape_text}: expected a tuple of integers"))?;
    let shape: [usize; 3] = dims.as_slice().try_into().map_err(|_| {
        format!(
            "shape {shape_text}: expected 3 dimensions [frames, height, width], got {}",
            dims.len()
        )
    })?;
    let count = shape
        .iter()
        .try_fold(1usize, |acc, d| acc.checked_mul(*d))
        .ok_or_else(|| format!("shape {shape_text}: too large"))?;
    let data = &bytes[end..];
    if data.len() != count {
        return Err(format!(
            "shape {shape_text} needs {count} bytes of data, the file holds {}",
            data.len()
        ));
    }
    Ok(NpyU8 {
        shape,
        data: data.to_vec(),
    })
}

/// The text of `'key': value` in a numpy header dict (a tuple value up to its `)`).
fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let at = header
        .find(&format!("'{key}'"))
        .or_else(|| header.find(&format!("\"{key}\"")))?;
    let rest = &header[at + key.len() + 2..];
    let rest = rest.trim_start().strip_prefix(':')?.trim_start();
    let end = if rest.starts_with('(') {
        rest.find(')')? + 1
    } else {
        rest.find([',', '}'])?
    };
    Some(rest[..end].trim())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_is_what_numpy_writes() {
        let bytes = encode_u8([2, 3, 4], &[7u8; 24]);
        assert_eq!((bytes.len() - 24) % 64, 0);
        let header = std::str::from_utf8(&bytes[10..bytes.len() - 24]).unwrap();
        assert!(
            header.starts_with("{'descr': '|u1', 'fortran_order': False, 'shape': (2, 3, 4), }")
        );
        assert!(header.ends_with('\n'));
        let back = decode_u8(&bytes).unwrap();
        assert_eq!(back.shape, [2, 3, 4]);
        assert_eq!(back.data, vec![7u8; 24]);
    }

    /// `bytes` with the first `from` replaced by `to` (same length keeps the header valid).
    fn replaced(bytes: &[u8], from: &str, to: &str) -> Vec<u8> {
        let at = bytes
            .windows(from.len())
            .position(|w| w == from.as_bytes())
            .expect("pattern present");
        let mut out = bytes[..at].to_vec();
        out.extend_from_slice(to.as_bytes());
        out.extend_from_slice(&bytes[at + from.len()..]);
        out
    }

    #[test]
    fn wrong_dtype_rank_and_length_are_named() {
        let good = encode_u8([1, 2, 2], &[1, 2, 3, 4]);
        let f32_file = replaced(&good, "'|u1'", "'<f4'");
        assert!(decode_u8(&f32_file).unwrap_err().contains("expected uint8"));
        let rank2 = replaced(&good, "(1, 2, 2)", "(2, 2)   ");
        assert!(decode_u8(&rank2)
            .unwrap_err()
            .contains("expected 3 dimensions"));
        let short = &good[..good.len() - 1];
        assert!(decode_u8(short).unwrap_err().contains("needs 4 bytes"));
        let fortran = replaced(&good, "False", "True ");
        assert!(decode_u8(&fortran).unwrap_err().contains("expected False"));
        assert!(decode_u8(b"hello world").unwrap_err().contains("magic"));
    }
}
