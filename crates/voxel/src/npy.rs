//! Strict NumPy `.npy` reading and writing (format versions 1.0 and 2.0).
//!
//! Label volumes are `|u1` arrays of rank 3 in C order; depth maps are rank-2 `<f4` or `<u2`.
//! The parser checks the magic, the version, the header dictionary (`descr`,
//! `fortran_order`, `shape`, nothing else), and that the data is exactly
//! `prod(shape) * itemsize` bytes before allocating anything, so a lying header can neither
//! panic nor make it allocate more than the file holds.

use alloc::format;
use alloc::string::{String, ToString};
use alloc::vec::Vec;
use core::fmt;

use crate::volume::LabelVolume;

const MAGIC: &[u8; 6] = b"\x93NUMPY";

/// Why bytes are not an acceptable `.npy` array.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum NpyError {
    /// The file does not start with `\x93NUMPY`.
    BadMagic,
    /// A format version other than 1.0 or 2.0.
    UnsupportedVersion(u8, u8),
    /// The file ends inside the preamble or header.
    TruncatedHeader,
    /// The header dictionary is malformed.
    BadHeader(String),
    /// Another element type than expected.
    WrongDtype {
        /// `descr` in the file.
        found: String,
        /// What the caller accepts.
        expected: &'static str,
    },
    /// `fortran_order: True`; only C order is accepted.
    FortranOrder,
    /// Another number of dimensions than expected.
    WrongRank {
        /// Dimensions in the file.
        found: usize,
        /// Dimensions expected.
        expected: usize,
    },
    /// The shape's element count overflows.
    ShapeOverflow,
    /// The data is not exactly `prod(shape) * itemsize` bytes.
    DataLength {
        /// Bytes the shape needs.
        expected: usize,
        /// Bytes present after the header.
        found: usize,
    },
}

impl fmt::Display for NpyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadMagic => write!(f, "not a .npy file (bad magic)"),
            Self::UnsupportedVersion(a, b) => {
                write!(f, ".npy format version {a}.{b} is not supported (1.0, 2.0)")
            }
            Self::TruncatedHeader => write!(f, "file ends inside the .npy header (truncated)"),
            Self::BadHeader(why) => write!(f, "malformed .npy header: {why}"),
            Self::WrongDtype { found, expected } => {
                write!(f, "dtype {found:?}, expected {expected:?}")
            }
            Self::FortranOrder => write!(f, "Fortran-ordered array; only C order is accepted"),
            Self::WrongRank { found, expected } => {
                write!(f, "array has {found} dimensions, expected {expected}")
            }
            Self::ShapeOverflow => write!(f, "the header's shape is too large"),
            Self::DataLength { expected, found } => write!(
                f,
                "the header's shape needs {expected} data bytes but the file holds {found} (truncated or lying header)"
            ),
        }
    }
}

impl core::error::Error for NpyError {}

/// A parsed `.npy` header.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    /// The dtype string, e.g. `|u1`, `<f4`.
    pub descr: String,
    /// Whether the data is in Fortran order.
    pub fortran_order: bool,
    /// The array shape.
    pub shape: Vec<usize>,
}

/// Parses the preamble and header; returns the header and the data bytes after it.
pub fn parse(bytes: &[u8]) -> Result<(NpyHeader, &[u8]), NpyError> {
    if bytes.len() < 8 {
        return Err(if bytes.starts_with(&MAGIC[..bytes.len().min(6)]) {
            NpyError::TruncatedHeader
        } else {
            NpyError::BadMagic
        });
    }
    if &bytes[..6] != MAGIC {
        return Err(NpyError::BadMagic);
    }
    let (major, minor) = (bytes[6], bytes[7]);
    let (header_len, start) = match (major, minor) {
        (1, 0) => {
            let b = bytes.get(8..10).ok_or(NpyError::TruncatedHeader)?;
            (usize::from(u16::from_le_bytes([b[0], b[1]])), 10usize)
        }
        (2, 0) => {
            let b = bytes.get(8..12).ok_or(NpyError::TruncatedHeader)?;
            (u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize, 12)
        }
        _ => return Err(NpyError::UnsupportedVersion(major, minor)),
    };
    let end = start
        .checked_add(header_len)
        .ok_or(NpyError::TruncatedHeader)?;
    let text = bytes.get(start..end).ok_or(NpyError::TruncatedHeader)?;
    let text = core::str::from_utf8(text).map_err(|_| NpyError::BadHeader("not text".into()))?;
    Ok((parse_dict(text)?, &bytes[end..]))
}

/// Parses `{'descr': '|u1', 'fortran_order': False, 'shape': (64, 64, 8), }`.
fn parse_dict(text: &str) -> Result<NpyHeader, NpyError> {
    let bad = |why: &str| NpyError::BadHeader(why.to_string());
    let body = text.trim_end_matches(['\n', ' ', '\0']).trim();
    let body = body
        .strip_prefix('{')
        .and_then(|b| b.strip_suffix('}'))
        .ok_or_else(|| bad("not a {...} dictionary"))?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    let mut rest = body.trim_start();
    while !rest.is_empty() {
        let (key, after) = quoted(rest).ok_or_else(|| bad("expected a quoted key"))?;
        let after = after
            .trim_start()
            .strip_prefix(':')
            .ok_or_else(|| bad("expected ':' after a key"))?
            .trim_start();
        let after = match key {
            "descr" => {
                let (v, a) = quoted(after).ok_or_else(|| bad("descr must be a string"))?;
                descr = Some(v.to_string());
                a
            }
            "fortran_order" => {
                if let Some(a) = after.strip_prefix("False") {
                    fortran = Some(false);
                    a
                } else if let Some(a) = after.strip_prefix("True") {
                    fortran = Some(true);
                    a
                } else {
                    return Err(bad("fortran_order must be True or False"));
                }
            }
            "shape" => {
                let inner = after
                    .strip_prefix('(')
                    .ok_or_else(|| bad("shape must be a tuple"))?;
                let close = inner
                    .find(')')
                    .ok_or_else(|| bad("shape tuple is not closed"))?;
                let mut dims = Vec::new();
                for part in inner[..close]
                    .split(',')
                    .map(str::trim)
                    .filter(|p| !p.is_empty())
                {
                    dims.push(
                        part.parse::<usize>()
                            .map_err(|_| bad("shape entries must be non-negative integers"))?,
                    );
                    if dims.len() > 32 {
                        return Err(bad("more than 32 dimensions"));
                    }
                }
                shape = Some(dims);
                &inner[close + 1..]
            }
            other => return Err(NpyError::BadHeader(format!("unexpected key {other:?}"))),
        };
        let after = after.trim_start();
        rest = match after.strip_prefix(',') {
            Some(a) => a.trim_start(),
            None if after.is_empty() => after,
            None => return Err(bad("expected ',' between entries")),
        };
    }
    match (descr, fortran, shape) {
        (Some(descr), Some(fortran_order), Some(shape)) => Ok(NpyHeader {
            descr,
            fortran_order,
            shape,
        }),
        _ => Err(bad("descr, fortran_order and shape are all required")),
    }
}

/// A `'...'` or `"..."` string at the start of `s` and what follows it.
fn quoted(s: &str) -> Option<(&str, &str)> {
    let q = s.chars().next().filter(|&c| c == '\'' || c == '"')?;
    let end = s[1..].find(q)? + 1;
    Some((&s[1..end], &s[end + 1..]))
}

/// Checks dtype, order, rank and data length; returns the shape.
fn check<'a>(
    bytes: &'a [u8],
    dtypes: &[&str],
    expected: &'static str,
    rank: usize,
    itemsize: usize,
) -> Result<(Vec<usize>, &'a [u8]), NpyError> {
    let (header, data) = parse(bytes)?;
    if !dtypes.contains(&header.descr.as_str()) {
        return Err(NpyError::WrongDtype {
            found: header.descr,
            expected,
        });
    }
    if header.fortran_order {
        return Err(NpyError::FortranOrder);
    }
    if header.shape.len() != rank {
        return Err(NpyError::WrongRank {
            found: header.shape.len(),
            expected: rank,
        });
    }
    let need = header
        .shape
        .iter()
        .try_fold(itemsize, |acc, &d| acc.checked_mul(d))
        .ok_or(NpyError::ShapeOverflow)?;
    if need != data.len() {
        return Err(NpyError::DataLength {
            expected: need,
            found: data.len(),
        });
    }
    Ok((header.shape, data))
}

/// Reads a label volume: `|u1`, C order, rank 3.
pub fn read_label_volume(bytes: &[u8]) -> Result<LabelVolume, NpyError> {
    let (shape, data) = check(bytes, &["|u1", "<u1", "u1"], "|u1", 3, 1)?;
    Ok(
        LabelVolume::from_vec([shape[0], shape[1], shape[2]], data.to_vec())
            .expect("length checked against the shape"),
    )
}

/// A rank-2 array (an image-shaped map such as a depth map), row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Array2<T> {
    /// Rows (image height).
    pub rows: usize,
    /// Columns (image width).
    pub cols: usize,
    /// `rows * cols` values, row-major.
    pub data: Vec<T>,
}

/// Reads a rank-2 little-endian `float32` array (`<f4`).
pub fn read_f32_2d(bytes: &[u8]) -> Result<Array2<f32>, NpyError> {
    let (shape, data) = check(bytes, &["<f4"], "<f4", 2, 4)?;
    let data = data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(Array2 {
        rows: shape[0],
        cols: shape[1],
        data,
    })
}

/// Reads a rank-2 little-endian `uint16` array (`<u2`).
pub fn read_u16_2d(bytes: &[u8]) -> Result<Array2<u16>, NpyError> {
    let (shape, data) = check(bytes, &["<u2"], "<u2", 2, 2)?;
    let data = data
        .chunks_exact(2)
        .map(|b| u16::from_le_bytes([b[0], b[1]]))
        .collect();
    Ok(Array2 {
        rows: shape[0],
        cols: shape[1],
        data,
    })
}

/// A version 1.0 `.npy` file: header padded with spaces to a multiple of 64 bytes, as NumPy
/// writes it.
fn write(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
    let shape = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = MAGIC.len() + 4 + header.len() + 1;
    header.extend(core::iter::repeat_n(
        ' ',
        unpadded.next_multiple_of(64) - unpadded,
    ));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

/// A label volume as `.npy` bytes (v1.0, `|u1`, C order): NumPy reads it with `np.load`.
pub fn write_label_volume(volume: &LabelVolume) -> Vec<u8> {
    write("|u1", &volume.dims(), volume.as_slice())
}

/// A rank-2 `float32` array as `.npy` bytes (v1.0, `<f4`).
pub fn write_f32_2d(array: &Array2<f32>) -> Vec<u8> {
    let bytes: Vec<u8> = array.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write("<f4", &[array.rows, array.cols], &bytes)
}

/// A `float32` array of any rank as `.npy` bytes (v1.0, `<f4`, C order), e.g. per-voxel class
/// probabilities `[X, Y, Z, C]`.
///
/// # Errors
/// [`NpyError::DataLength`] where `data` does not hold exactly `prod(shape)` elements,
/// [`NpyError::ShapeOverflow`] where that product overflows.
pub fn write_f32(shape: &[usize], data: &[f32]) -> Result<Vec<u8>, NpyError> {
    let n = shape
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .ok_or(NpyError::ShapeOverflow)?;
    if n != data.len() {
        return Err(NpyError::DataLength {
            expected: n.saturating_mul(4),
            found: data.len().saturating_mul(4),
        });
    }
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    Ok(write("<f4", shape, &bytes))
}

/// A rank-2 `uint16` array as `.npy` bytes (v1.0, `<u2`).
pub fn write_u16_2d(array: &Array2<u16>) -> Vec<u8> {
    let bytes: Vec<u8> = array.data.iter().flat_map(|v| v.to_le_bytes()).collect();
    write("<u2", &[array.rows, array.cols], &bytes)
}

/// A `.npy` file that could not be read: names the file and the problem.
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
#[derive(Debug)]
pub struct NpyFileError {
    /// The file.
    pub path: std::path::PathBuf,
    /// What went wrong (I/O or format), as one line.
    pub message: String,
}

#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl fmt::Display for NpyFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl std::error::Error for NpyFileError {}

/// The longest `.npy` header [`load`] reads (NumPy writes 128 bytes or a few more).
pub const MAX_HEADER_BYTES: usize = 1 << 16;

/// Reads a file and parses it with `read`; the error names the file. Size before read: the
/// preamble and header first (at most [`MAX_HEADER_BYTES`]), then exactly the data bytes the
/// header's shape and dtype declare, one more to see that the file ends there; so a file much
/// longer than its header says costs no more than a correct one (`/dev/zero` included).
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
pub fn load<T>(
    path: impl AsRef<std::path::Path>,
    read: fn(&[u8]) -> Result<T, NpyError>,
) -> Result<T, NpyFileError> {
    use std::io::Read;
    let path = path.as_ref();
    let fail = |message: String| NpyFileError {
        path: path.to_path_buf(),
        message,
    };
    let io = |e: std::io::Error| fail(e.to_string());
    let mut file = std::fs::File::open(path).map_err(io)?;
    let mut bytes = Vec::new();
    (&mut file).take(12).read_to_end(&mut bytes).map_err(io)?;
    let header_len = match bytes.get(6..8) {
        Some([1, 0]) => bytes
            .get(8..10)
            .map(|b| 10 + usize::from(u16::from_le_bytes([b[0], b[1]]))),
        Some([2, 0]) => bytes
            .get(8..12)
            .map(|b| 12 + u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as usize),
        _ => None,
    };
    let Some(header_len) = header_len else {
        return read(&bytes).map_err(|e| fail(e.to_string())); // the parser's own error
    };
    if header_len > MAX_HEADER_BYTES {
        return Err(fail(format!(
            "the .npy header claims {header_len} bytes, above the limit {MAX_HEADER_BYTES}"
        )));
    }
    (&mut file)
        .take((header_len - bytes.len().min(header_len)) as u64)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    let (header, _) = parse(&bytes).map_err(|e| fail(e.to_string()))?;
    let item = header
        .descr
        .trim_start_matches(['<', '>', '|', '='])
        .get(1..)
        .and_then(|n| n.parse::<usize>().ok())
        .unwrap_or(1);
    let data = header
        .shape
        .iter()
        .try_fold(item, |n, &d| n.checked_mul(d))
        .filter(|&n| n <= isize::MAX as usize - header_len)
        .ok_or_else(|| fail(NpyError::ShapeOverflow.to_string()))?;
    (&mut file)
        .take(data as u64 + 1)
        .read_to_end(&mut bytes)
        .map_err(io)?;
    if bytes.len() > header_len + data {
        return Err(fail(format!(
            "the header's shape needs {data} data bytes but the file holds more (lying header)"
        )));
    }
    read(&bytes).map_err(|e| fail(e.to_string()))
}
