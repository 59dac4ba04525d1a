//! `calib_results.txt`, the OCamCalib toolbox's export format, read and written exactly as the
//! toolbox does: five value lines (`N a0..a(N-1)`, `M p0..p(M-1)`, `xc yc` = centre ROW then
//! COLUMN, `c d e`, `height width`), each under a `#` comment line and a blank line.

use alloc::format;
use alloc::string::String;
use core::fmt::{self, Write as _};

use crate::model::{ModelError, OcamModel};

/// Longest polynomial accepted from a file (the toolbox writes at most about 20 terms).
pub const MAX_POLY_LEN: usize = 64;

/// The five value lines of a calibration file, in file order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Section {
    /// `N a0 .. a(N-1)`: direct polynomial (`ss`).
    Direct,
    /// `M p0 .. p(M-1)`: inverse polynomial (`invpol`).
    Inverse,
    /// `xc yc`: distortion centre, row then column.
    Centre,
    /// `c d e`: affine parameters.
    Affine,
    /// `height width`: image size in pixels.
    Size,
}

const SECTIONS: [Section; 5] = [
    Section::Direct,
    Section::Inverse,
    Section::Centre,
    Section::Affine,
    Section::Size,
];

impl fmt::Display for Section {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::Direct => "direct-polynomial (ss)",
            Self::Inverse => "inverse-polynomial (invpol)",
            Self::Centre => "centre (row col)",
            Self::Affine => "affine (c d e)",
            Self::Size => "image-size (height width)",
        })
    }
}

/// What is wrong with a calibration file.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibErrorKind {
    /// The bytes are not UTF-8 text.
    NotText,
    /// The file ends before this value line.
    MissingLine(Section),
    /// The last value line has no end of line: the file was cut short.
    Truncated(Section),
    /// A value is not a number.
    NotANumber {
        /// Line being read.
        section: Section,
        /// The offending token (at most 24 characters).
        token: String,
    },
    /// A value is NaN or infinite.
    NonFinite(Section),
    /// A polynomial length that is not an integer in `1..=64`.
    BadLength {
        /// Polynomial line.
        section: Section,
        /// The length token.
        token: String,
    },
    /// A line holds another number of values than it should.
    WrongCount {
        /// Line being read.
        section: Section,
        /// Values the line must hold.
        expected: usize,
        /// Values found.
        found: usize,
    },
    /// Non-comment content after the image-size line.
    TrailingContent,
    /// The numbers parse but do not make a camera.
    Invalid(ModelError),
}

/// A calibration parse error: the 1-based line and the problem.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibError {
    /// 1-based line number the problem is on (the line after the last one for a missing line).
    pub line: usize,
    /// The problem.
    pub kind: CalibErrorKind,
}

impl fmt::Display for CalibError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "line {}: ", self.line)?;
        match &self.kind {
            CalibErrorKind::NotText => write!(f, "not UTF-8 text"),
            CalibErrorKind::MissingLine(s) => write!(f, "file ends before the {s} line"),
            CalibErrorKind::Truncated(s) => {
                write!(f, "the {s} line has no end of line (file truncated?)")
            }
            CalibErrorKind::NotANumber { section, token } => {
                write!(f, "{section} line: {token:?} is not a number")
            }
            CalibErrorKind::NonFinite(s) => write!(f, "{s} line: NaN or infinite value"),
            CalibErrorKind::BadLength { section, token } => write!(
                f,
                "{section} line: length {token:?} is not an integer in 1..={MAX_POLY_LEN}"
            ),
            CalibErrorKind::WrongCount {
                section,
                expected,
                found,
            } => {
                write!(
                    f,
                    "{section} line: expected {expected} values, found {found}"
                )
            }
            CalibErrorKind::TrailingContent => {
                write!(f, "unexpected content after the image-size line")
            }
            CalibErrorKind::Invalid(e) => write!(f, "{e}"),
        }
    }
}

impl core::error::Error for CalibError {}

/// How many digits [`OcamModel::to_calib_string`] writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Precision {
    /// The toolbox's own `printf` formats (`%e` for ss, `%f` elsewhere): byte-identical to the
    /// toolbox's files, but rounds coefficients to 6 digits.
    Toolbox,
    /// Shortest round-trip decimal: parsing the output gives back exactly the same `f64`s.
    RoundTrip,
}

fn truncated_token(t: &str) -> String {
    t.chars().take(24).collect()
}

fn parse_f64(section: Section, token: &str) -> Result<f64, CalibErrorKind> {
    let v: f64 = token.parse().map_err(|_| CalibErrorKind::NotANumber {
        section,
        token: truncated_token(token),
    })?;
    if v.is_finite() {
        Ok(v)
    } else {
        Err(CalibErrorKind::NonFinite(section))
    }
}

/// Parses one value line into `out`; returns how many values it holds.
fn parse_values(
    section: Section,
    line: &str,
    out: &mut [f64; MAX_POLY_LEN],
) -> Result<usize, CalibErrorKind> {
    let mut tokens = line.split_ascii_whitespace();
    let fixed = match section {
        Section::Direct | Section::Inverse => None,
        Section::Centre | Section::Size => Some(2),
        Section::Affine => Some(3),
    };
    let expected = match fixed {
        Some(n) => n,
        None => {
            let token = tokens.next().unwrap_or("");
            match token.parse::<usize>() {
                Ok(n) if (1..=MAX_POLY_LEN).contains(&n) => n,
                _ => {
                    return Err(CalibErrorKind::BadLength {
                        section,
                        token: truncated_token(token),
                    });
                }
            }
        }
    };
    let mut found = 0;
    for token in tokens {
        if found < expected {
            out[found] = parse_f64(section, token)?;
        }
        found += 1;
    }
    if found != expected {
        return Err(CalibErrorKind::WrongCount {
            section,
            expected,
            found,
        });
    }
    Ok(found)
}

fn parse_size(section: Section, line: &str) -> Result<[u32; 2], CalibErrorKind> {
    let mut v = [0u32; 2];
    let mut found = 0;
    for token in line.split_ascii_whitespace() {
        if found < 2 {
            v[found] = token.parse().map_err(|_| CalibErrorKind::NotANumber {
                section,
                token: truncated_token(token),
            })?;
        }
        found += 1;
    }
    if found != 2 {
        return Err(CalibErrorKind::WrongCount {
            section,
            expected: 2,
            found,
        });
    }
    Ok(v)
}

impl OcamModel {
    /// Parses the bytes of a `calib_results.txt` (see [`OcamModel::parse`]).
    pub fn parse_bytes(bytes: &[u8]) -> Result<Self, CalibError> {
        match core::str::from_utf8(bytes) {
            Ok(text) => Self::parse(text),
            Err(e) => {
                let line = 1 + bytes[..e.valid_up_to()]
                    .iter()
                    .filter(|&&b| b == b'\n')
                    .count();
                Err(CalibError {
                    line,
                    kind: CalibErrorKind::NotText,
                })
            }
        }
    }

    /// Parses a `calib_results.txt`.
    ///
    /// Blank lines and `#` comment lines are skipped; exactly the five value lines must follow in
    /// order, the last one ended by a newline. Every problem is an error naming its line; the
    /// parser never panics and allocates only for the coefficients it has actually read.
    pub fn parse(text: &str) -> Result<Self, CalibError> {
        let mut sections = SECTIONS.iter();
        let mut next = sections.next();
        let mut buf = [0.0f64; MAX_POLY_LEN];
        let mut ss = alloc::vec::Vec::new();
        let mut invpol = alloc::vec::Vec::new();
        let mut centre = [0.0; 2];
        let mut affine = [0.0; 3];
        let mut size = [0u32; 2];
        let mut section_lines = [0usize; 5];
        let mut line_no = 0;
        for raw in text.split_inclusive('\n') {
            line_no += 1;
            let ended = raw.ends_with('\n');
            let line = raw.trim_end_matches(['\n', '\r']);
            let content = line.trim();
            if content.is_empty() || content.starts_with('#') {
                continue;
            }
            let err = |kind| CalibError {
                line: line_no,
                kind,
            };
            let Some(&section) = next else {
                return Err(err(CalibErrorKind::TrailingContent));
            };
            match section {
                Section::Direct | Section::Inverse | Section::Centre | Section::Affine => {
                    let n = parse_values(section, content, &mut buf).map_err(err)?;
                    match section {
                        Section::Direct => ss = buf[..n].to_vec(),
                        Section::Inverse => invpol = buf[..n].to_vec(),
                        Section::Centre => centre.copy_from_slice(&buf[..2]),
                        _ => affine.copy_from_slice(&buf[..3]),
                    }
                }
                Section::Size => size = parse_size(section, content).map_err(err)?,
            }
            if !ended {
                return Err(err(CalibErrorKind::Truncated(section)));
            }
            section_lines[section as usize] = line_no;
            next = sections.next();
        }
        if let Some(&section) = next {
            return Err(CalibError {
                line: line_no + 1,
                kind: CalibErrorKind::MissingLine(section),
            });
        }
        let [height, width] = size;
        OcamModel::new(ss, invpol, centre, affine, [height, width]).map_err(|e| {
            // Name the line that holds the offending numbers.
            let section = match e {
                ModelError::EmptyInverse => Section::Inverse,
                ModelError::SingularAffine(_) | ModelError::IllConditionedAffine(_) => {
                    Section::Affine
                }
                ModelError::ZeroSize => Section::Size,
                _ => Section::Direct,
            };
            CalibError {
                line: section_lines[section as usize],
                kind: CalibErrorKind::Invalid(e),
            }
        })
    }

    /// Writes the model in the toolbox's `calib_results.txt` layout.
    pub fn to_calib_string(&self, precision: Precision) -> String {
        let mut s = String::new();
        let num = |s: &mut String, v: f64, sci: bool| match (precision, sci) {
            (Precision::Toolbox, true) => s.push_str(&c_printf_e(v)),
            (Precision::Toolbox, false) => {
                let _ = write!(s, "{v:.6}");
            }
            (Precision::RoundTrip, true) => {
                let _ = write!(s, "{v:e}");
            }
            (Precision::RoundTrip, false) => {
                let _ = write!(s, "{v}");
            }
        };
        s.push_str("#polynomial coefficients for the DIRECT mapping function (ocam_model.ss in MATLAB). These are used by cam2world\n\n");
        let _ = write!(s, "{} ", self.ss().len());
        for &a in self.ss() {
            num(&mut s, a, true);
            s.push(' ');
        }
        s.push_str("\n\n#polynomial coefficients for the inverse mapping function (ocam_model.invpol in MATLAB). These are used by world2cam\n\n");
        let _ = write!(s, "{} ", self.invpol().len());
        for &p in self.invpol() {
            num(&mut s, p, false);
            s.push(' ');
        }
        s.push_str("\n\n#center: \"row\" and \"column\", starting from 0 (C convention)\n\n");
        let [xc, yc] = self.centre();
        num(&mut s, xc, false);
        s.push(' ');
        num(&mut s, yc, false);
        s.push_str("\n\n#affine parameters \"c\", \"d\", \"e\"\n\n");
        let [c, d, e] = self.affine();
        for (i, v) in [c, d, e].into_iter().enumerate() {
            if i > 0 {
                s.push(' ');
            }
            num(&mut s, v, false);
        }
        s.push_str("\n\n#image size: \"height\" and \"width\"\n\n");
        let _ = write!(s, "{} {}\n\n", self.height(), self.width());
        s
    }
}

/// C's `printf("%e", v)`: 6 mantissa digits, exponent with sign and at least two digits.
fn c_printf_e(v: f64) -> String {
    let rust = format!("{v:.6e}");
    match rust.split_once('e') {
        Some((mantissa, exp)) => {
            let (sign, digits) = match exp.strip_prefix('-') {
                Some(d) => ('-', d),
                None => ('+', exp),
            };
            format!("{mantissa}e{sign}{digits:0>2}")
        }
        None => rust,
    }
}

/// A calibration file that could not be loaded: names the file and the problem.
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
#[derive(Debug)]
pub struct LoadError {
    /// The file.
    pub path: std::path::PathBuf,
    /// Reading failed, or the contents are malformed.
    pub source: LoadErrorSource,
}

/// Why a calibration file could not be loaded.
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
#[derive(Debug)]
pub enum LoadErrorSource {
    /// Reading or writing the file failed.
    Io(std::io::Error),
    /// The contents are malformed.
    Parse(CalibError),
}

#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.source {
            LoadErrorSource::Io(e) => write!(f, "{}: {e}", self.path.display()),
            LoadErrorSource::Parse(e) => write!(f, "{}: {e}", self.path.display()),
        }
    }
}

/// The message already holds the cause, so `source()` is `None` (no repeats in error chains).
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl std::error::Error for LoadError {}

/// The largest calibration file [`OcamModel::load`] reads (a toolbox file is about 1 KB).
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
pub const MAX_CALIB_BYTES: u64 = 1 << 20;

/// The bytes of `path` if there are at most `limit` (no more than `limit + 1` are read).
#[cfg(feature = "std")]
fn read_capped(path: &std::path::Path, limit: u64) -> std::io::Result<std::vec::Vec<u8>> {
    use std::io::Read;
    let mut bytes = std::vec::Vec::new();
    std::fs::File::open(path)?
        .take(limit + 1)
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > limit {
        let why = format!("larger than the limit of {limit} bytes for a calibration");
        return Err(std::io::Error::new(std::io::ErrorKind::InvalidData, why));
    }
    Ok(bytes)
}

#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
impl OcamModel {
    /// Reads and parses a `calib_results.txt` (at most [`MAX_CALIB_BYTES`]); the error names
    /// the file.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self, LoadError> {
        let path = path.as_ref();
        let fail = |source| LoadError {
            path: path.to_path_buf(),
            source,
        };
        let bytes = read_capped(path, MAX_CALIB_BYTES).map_err(|e| fail(LoadErrorSource::Io(e)))?;
        Self::parse_bytes(&bytes).map_err(|e| fail(LoadErrorSource::Parse(e)))
    }

    /// Writes the model to `path` atomically (a temporary file in the same folder, then a
    /// rename), so a failure never leaves a half-written file.
    pub fn save(
        &self,
        path: impl AsRef<std::path::Path>,
        precision: Precision,
    ) -> Result<(), LoadError> {
        let path = path.as_ref();
        staging::write_atomic(path, self.to_calib_string(precision).as_bytes()).map_err(|e| {
            LoadError {
                path: path.to_path_buf(),
                source: LoadErrorSource::Io(e),
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn printf_e_matches_c() {
        assert_eq!(c_printf_e(-746.3674), "-7.463674e+02");
        assert_eq!(c_printf_e(0.0), "0.000000e+00");
        assert_eq!(c_printf_e(9.40664e-10), "9.406640e-10");
        assert_eq!(c_printf_e(1.5e123), "1.500000e+123");
    }
}
