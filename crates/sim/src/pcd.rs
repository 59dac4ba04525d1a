//! PCD (Point Cloud Library format v0.7) writing and reading: `x y z intensity` scans and
//! `x y z rgb` coloured voxel centres, `DATA ascii` or `DATA binary` (little-endian, packed
//! records), as PCL's `pcl::io::loadPCDFile` and Open3D's `read_point_cloud` read them.
//! `rgb` is PCL's packed float: the bits of `0x00RRGGBB` stored as an `F 4` field.

use std::fmt::Write as _;

/// How the point records are stored.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdEncoding {
    /// One text line per point.
    Ascii,
    /// Packed little-endian records after the header.
    Binary,
}

fn header(fields: &[&str], n: usize, encoding: PcdEncoding) -> String {
    let ones = vec!["1"; fields.len()].join(" ");
    let fours = vec!["4"; fields.len()].join(" ");
    let types = vec!["F"; fields.len()].join(" ");
    let data = match encoding {
        PcdEncoding::Ascii => "ascii",
        PcdEncoding::Binary => "binary",
    };
    format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {fours}\nTYPE {types}\nCOUNT {ones}\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n",
        fields.join(" ")
    )
}

fn write_records(
    fields: &[&str],
    records: &[[f32; 4]],
    width: usize,
    encoding: PcdEncoding,
    exp: &[bool],
) -> Vec<u8> {
    let mut out = header(&fields[..width], records.len(), encoding).into_bytes();
    match encoding {
        PcdEncoding::Ascii => {
            let mut line = String::new();
            for r in records {
                line.clear();
                for (k, v) in r[..width].iter().enumerate() {
                    if k > 0 {
                        line.push(' ');
                    }
                    if exp[k] {
                        let _ = write!(line, "{v:e}");
                    } else {
                        let _ = write!(line, "{v}");
                    }
                }
                line.push('\n');
                out.extend_from_slice(line.as_bytes());
            }
        }
        PcdEncoding::Binary => {
            for r in records {
                for v in &r[..width] {
                    out.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    out
}

/// A scan as a PCD file with fields `x y z intensity` (all `F 4`).
pub fn write_xyzi(points: &[[f32; 4]], encoding: PcdEncoding) -> Vec<u8> {
    write_records(
        &["x", "y", "z", "intensity"],
        points,
        4,
        encoding,
        &[false; 4],
    )
}

/// PCL's packed `rgb` float of an RGB8 colour.
pub fn pack_rgb(rgb: [u8; 3]) -> f32 {
    f32::from_bits(u32::from(rgb[0]) << 16 | u32::from(rgb[1]) << 8 | u32::from(rgb[2]))
}

/// Coloured points as a PCD file with fields `x y z rgb` (`rgb` packed, see the module docs).
pub fn write_xyzrgb(points: &[([f32; 3], [u8; 3])], encoding: PcdEncoding) -> Vec<u8> {
    let records: Vec<[f32; 4]> = points
        .iter()
        .map(|(p, c)| [p[0], p[1], p[2], pack_rgb(*c)])
        .collect();
    write_records(
        &["x", "y", "z", "rgb"],
        &records,
        4,
        encoding,
        &[false, false, false, true],
    )
}

struct Field {
    name: String,
    size: usize,
    kind: u8,
    count: usize,
}

/// A header line's numbers (`SIZE`, `COUNT`); a word that is not one reads 0 (refused later).
fn counts_of(words: &[&str]) -> Vec<usize> {
    words
        .iter()
        .map(|s| s.parse::<usize>().unwrap_or(0))
        .collect()
}

fn read_value(bytes: &[u8], kind: u8) -> Option<f64> {
    Some(match (kind, bytes.len()) {
        (b'F', 4) => f64::from(f32::from_le_bytes(bytes.try_into().ok()?)),
        (b'F', 8) => f64::from_le_bytes(bytes.try_into().ok()?),
        (b'U', 1) => f64::from(bytes[0]),
        (b'U', 2) => f64::from(u16::from_le_bytes(bytes.try_into().ok()?)),
        (b'U', 4) => f64::from(u32::from_le_bytes(bytes.try_into().ok()?)),
        (b'I', 1) => f64::from(bytes[0] as i8),
        (b'I', 2) => f64::from(i16::from_le_bytes(bytes.try_into().ok()?)),
        (b'I', 4) => f64::from(i32::from_le_bytes(bytes.try_into().ok()?)),
        _ => return None,
    })
}

/// Reads the `x y z intensity` fields of a PCD file (`DATA ascii` or `binary`; other fields
/// are skipped; a missing `intensity` reads as 0). Errors are one line without the path.
pub fn read_xyzi(bytes: &[u8]) -> Result<Vec<[f32; 4]>, String> {
    let mut fields: Vec<Field> = Vec::new();
    let (mut points, mut pos) = (None::<usize>, 0usize);
    let mut data = None;
    let (mut sizes, mut types, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    while pos < bytes.len() {
        let end = bytes[pos..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |e| pos + e);
        let line = std::str::from_utf8(&bytes[pos..end])
            .map_err(|_| "PCD header is not text".to_string())?;
        pos = (end + 1).min(bytes.len());
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let mut words = line.split_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        match key.as_str() {
            "FIELDS" => {
                fields = rest
                    .iter()
                    .map(|n| Field {
                        name: n.to_string(),
                        size: 4,
                        kind: b'F',
                        count: 1,
                    })
                    .collect()
            }
            "SIZE" => sizes = counts_of(&rest),
            "TYPE" => {
                types = rest
                    .iter()
                    .map(|s| s.as_bytes().first().copied().unwrap_or(0))
                    .collect()
            }
            "COUNT" => counts = counts_of(&rest),
            "POINTS" => points = rest.first().and_then(|s| s.parse().ok()),
            "DATA" => {
                data = rest.first().map(|s| s.to_ascii_lowercase());
                break;
            }
            _ => {}
        }
    }
    let data = data.ok_or("PCD has no DATA line")?;
    let n = points.ok_or("PCD has no valid POINTS line")?;
    if sizes.len() != fields.len()
        || types.len() != fields.len()
        || (!counts.is_empty() && counts.len() != fields.len())
    {
        return Err("PCD FIELDS, SIZE, TYPE and COUNT disagree in length".into());
    }
    for (k, f) in fields.iter_mut().enumerate() {
        f.size = sizes[k];
        f.kind = types[k];
        f.count = counts.get(k).copied().unwrap_or(1);
        if !matches!(f.size, 1 | 2 | 4 | 8)
            || read_value(&[0u8; 8][..f.size], f.kind).is_none()
            || f.count == 0
        {
            return Err(format!(
                "PCD field {} has unsupported SIZE {} TYPE {}",
                f.name, f.size, f.kind as char
            ));
        }
    }
    let find = |name: &str| fields.iter().position(|f| f.name == name);
    let (ix, iy, iz) = match (find("x"), find("y"), find("z")) {
        (Some(a), Some(b), Some(c)) => (a, b, c),
        _ => return Err("PCD lacks the x y z fields".into()),
    };
    let ii = find("intensity");
    let wanted = [Some(ix), Some(iy), Some(iz), ii];
    let mut out = Vec::with_capacity(n.min(bytes.len()));
    match data.as_str() {
        "ascii" => {
            let text = std::str::from_utf8(&bytes[pos..])
                .map_err(|_| "PCD ascii data is not text".to_string())?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            for p in 0..n {
                let line = lines
                    .next()
                    .ok_or_else(|| format!("PCD ends after {p} of {n} points"))?;
                let values: Vec<&str> = line.split_whitespace().collect();
                let mut rec = [0f32; 4];
                for (slot, w) in wanted.iter().enumerate() {
                    if let Some(f) = w {
                        let col: usize = fields[..*f].iter().map(|f| f.count).sum();
                        let v: f64 =
                            values
                                .get(col)
                                .and_then(|s| s.parse().ok())
                                .ok_or_else(|| {
                                    format!("PCD point {p}: bad or missing {}", fields[*f].name)
                                })?;
                        rec[slot] = v as f32;
                    }
                }
                out.push(rec);
            }
        }
        "binary" => {
            let stride: usize = fields.iter().map(|f| f.size * f.count).sum();
            let body = &bytes[pos..];
            if n.checked_mul(stride).is_none_or(|need| body.len() < need) {
                return Err(format!(
                    "PCD binary data holds {} bytes, {n} points need {}",
                    body.len(),
                    n * stride
                ));
            }
            let offsets: Vec<usize> = fields
                .iter()
                .scan(0, |acc, f| {
                    let o = *acc;
                    *acc += f.size * f.count;
                    Some(o)
                })
                .collect();
            for rec_bytes in body.chunks_exact(stride).take(n) {
                let mut rec = [0f32; 4];
                for (slot, w) in wanted.iter().enumerate() {
                    if let Some(f) = w {
                        let field = &fields[*f];
                        let b = &rec_bytes[offsets[*f]..offsets[*f] + field.size];
                        rec[slot] = read_value(b, field.kind).unwrap_or(0.0) as f32;
                    }
                }
                out.push(rec);
            }
        }
        other => {
            return Err(format!(
                "PCD DATA {other} is not supported (ascii or binary)"
            ));
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ascii_and_binary_round_trip() {
        let pts = vec![[1.5f32, -2.25, 0.125, 17.0], [0.1, 0.2, 0.3, 255.0]];
        for enc in [PcdEncoding::Ascii, PcdEncoding::Binary] {
            let bytes = write_xyzi(&pts, enc);
            assert_eq!(read_xyzi(&bytes).unwrap(), pts);
        }
        let text = String::from_utf8(write_xyzi(&pts, PcdEncoding::Ascii)).unwrap();
        assert!(text.contains(
            "FIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\n"
        ));
        let rgb = write_xyzrgb(&[([1.0, 2.0, 3.0], [255, 128, 1])], PcdEncoding::Ascii);
        let back = read_xyzi(&rgb).unwrap();
        assert_eq!(back, vec![[1.0, 2.0, 3.0, 0.0]]);
        assert_eq!(pack_rgb([255, 128, 1]).to_bits(), 0x00ff_8001);
        assert!(
            read_xyzi(b"VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nPOINTS 0\nDATA ascii\n")
                .is_err()
        );
        let mut truncated = write_xyzi(&pts, PcdEncoding::Binary);
        truncated.truncate(truncated.len() - 3);
        assert!(read_xyzi(&truncated).is_err());
    }
}
