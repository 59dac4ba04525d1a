//! The ROS 2 messages `oneocc predict --mcap` reads and writes, in ROS 2's CDR encoding
//! (little-endian XCDR1 with the 4-byte encapsulation header `00 01 00 00`; every primitive
//! aligned to its size from the end of that header) with their `ros2msg` schemas:
//! `sensor_msgs/msg/CompressedImage` and `sensor_msgs/msg/Image` in, `sensor_msgs/msg/PointCloud2`
//! and `CompressedImage` out. Decoding checks every length against the bytes present: a
//! malformed message is an error, never a panic or an allocation larger than the message.

use anyhow::{Result, bail};
use image::RgbImage;

/// `builtin_interfaces/Time` and `frame_id`: a message's `std_msgs/Header`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Header {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
    /// The frame the data is in.
    pub frame_id: String,
}

/// The schema name of a compressed image.
pub const COMPRESSED_IMAGE: &str = "sensor_msgs/msg/CompressedImage";
/// The schema name of a raw image.
pub const IMAGE: &str = "sensor_msgs/msg/Image";
/// The schema name of a point cloud.
pub const POINT_CLOUD2: &str = "sensor_msgs/msg/PointCloud2";

const HEADER_DEFS: &str =
    "================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

/// The `ros2msg` schema text of `sensor_msgs/msg/CompressedImage`.
pub fn compressed_image_schema() -> String {
    format!("std_msgs/Header header\nstring format\nuint8[] data\n{HEADER_DEFS}")
}

/// The `ros2msg` schema text of `sensor_msgs/msg/PointCloud2`.
pub fn point_cloud2_schema() -> String {
    format!(
        "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\nbool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n{HEADER_DEFS}================================================================================\nMSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\nstring name\nuint32 offset\nuint8 datatype\nuint32 count\n"
    )
}

/// A CDR little-endian message being written.
struct CdrWriter(Vec<u8>);

impl CdrWriter {
    fn new() -> Self {
        Self(vec![0x00, 0x01, 0x00, 0x00])
    }
    fn align(&mut self, n: usize) {
        while !(self.0.len() - 4).is_multiple_of(n) {
            self.0.push(0);
        }
    }
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn i32(&mut self, v: i32) {
        self.align(4);
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn len(&mut self, n: usize) -> Result<()> {
        let Ok(n) = u32::try_from(n) else {
            bail!("a CDR sequence of {n} elements is too long")
        };
        self.u32(n);
        Ok(())
    }
    fn string(&mut self, s: &str) -> Result<()> {
        self.len(s.len() + 1)?;
        self.0.extend_from_slice(s.as_bytes());
        self.0.push(0);
        Ok(())
    }
    fn bytes(&mut self, b: &[u8]) -> Result<()> {
        self.len(b.len())?;
        self.0.extend_from_slice(b);
        Ok(())
    }
    fn header(&mut self, h: &Header) -> Result<()> {
        self.i32(h.sec);
        self.u32(h.nanosec);
        self.string(&h.frame_id)
    }
}

/// A CDR little-endian message being read; every read is bounds-checked.
struct CdrReader<'a> {
    data: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    fn new(data: &'a [u8]) -> Result<Self> {
        match data {
            [0x00, 0x01, _, _, ..] => Ok(Self { data, pos: 4 }),
            [0x01, 0x00, ..] | [0x00, 0x00, ..] => {
                bail!("a big-endian CDR message (only little-endian CDR is read)")
            }
            _ => bail!("not a CDR message (encapsulation header missing)"),
        }
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.data.len());
        let Some(end) = end else {
            bail!(
                "the CDR message ends at byte {} inside a field of {n} bytes at {}",
                self.data.len(),
                self.pos
            )
        };
        let s = &self.data[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn align(&mut self, n: usize) -> Result<()> {
        let pad = (n - (self.pos - 4) % n) % n;
        self.take(pad).map(|_| ())
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        self.align(4)?;
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }
    fn i32(&mut self) -> Result<i32> {
        Ok(self.u32()? as i32)
    }
    fn bytes(&mut self) -> Result<&'a [u8]> {
        let n = self.u32()? as usize;
        self.take(n)
    }
    fn string(&mut self) -> Result<String> {
        let b = self.bytes()?;
        let b = b.strip_suffix(&[0]).unwrap_or(b);
        match std::str::from_utf8(b) {
            Ok(s) => Ok(s.to_owned()),
            Err(_) => bail!("a CDR string is not UTF-8"),
        }
    }
    fn header(&mut self) -> Result<Header> {
        Ok(Header {
            sec: self.i32()?,
            nanosec: self.u32()?,
            frame_id: self.string()?,
        })
    }
}

/// Encodes a `sensor_msgs/msg/CompressedImage` (`format` `png` or `jpeg`).
pub fn encode_compressed_image(header: &Header, format: &str, data: &[u8]) -> Result<Vec<u8>> {
    let mut w = CdrWriter::new();
    w.header(header)?;
    w.string(format)?;
    w.bytes(data)?;
    Ok(w.0)
}

/// Encodes a `sensor_msgs/msg/Image` of an RGB8 image (`rgb8`, rows of `3 width` bytes).
pub fn encode_image(header: &Header, image: &RgbImage) -> Result<Vec<u8>> {
    let mut w = CdrWriter::new();
    w.header(header)?;
    w.u32(image.height());
    w.u32(image.width());
    w.string("rgb8")?;
    w.u8(0);
    w.u32(image.width() * 3);
    w.bytes(image.as_raw())?;
    Ok(w.0)
}

/// The image of a `CompressedImage` (PNG or JPEG, whatever `format` says: the bytes decide)
/// or an `Image` (`rgb8` or `bgr8`) message of schema `schema`, and its header.
pub fn decode_image(schema: &str, message: &[u8]) -> Result<(Header, RgbImage)> {
    let mut r = CdrReader::new(message)?;
    let header = r.header()?;
    match schema {
        COMPRESSED_IMAGE => {
            let _format = r.string()?;
            let data = r.bytes()?;
            let img = image::load_from_memory(data)
                .map_err(|e| anyhow::anyhow!("the compressed image does not decode: {e}"))?;
            Ok((header, img.into_rgb8()))
        }
        IMAGE => {
            let (height, width) = (r.u32()?, r.u32()?);
            let encoding = r.string()?;
            let _big_endian = r.u8()?;
            let step = r.u32()?;
            let data = r.bytes()?;
            let bgr = match encoding.as_str() {
                "rgb8" => false,
                "bgr8" => true,
                other => bail!("image encoding `{other}` (rgb8 and bgr8 are read)"),
            };
            let row = u64::from(width) * 3;
            let need = u64::from(step) * u64::from(height.saturating_sub(1)) + row;
            if u64::from(step) < row || (height > 0 && (data.len() as u64) < need) {
                bail!(
                    "a {width}x{height} image with step {step} needs {need} bytes, the message has {}",
                    data.len()
                );
            }
            let (w, h) = (width as usize, height as usize);
            let mut rgb = Vec::with_capacity(w * h * 3);
            for y in 0..h {
                let line = &data[y * step as usize..][..w * 3];
                for px in line.chunks_exact(3) {
                    let [a, b, c] = [px[0], px[1], px[2]];
                    rgb.extend_from_slice(&if bgr { [c, b, a] } else { [a, b, c] });
                }
            }
            let img = RgbImage::from_raw(width, height, rgb).expect("sized above");
            Ok((header, img))
        }
        other => bail!("schema `{other}` is not an image ({COMPRESSED_IMAGE} or {IMAGE})"),
    }
}

/// A point of the occupancy cloud: a voxel centre and its class id.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LabelledPoint {
    /// The centre, metres, in the header's frame.
    pub xyz: [f32; 3],
    /// The class id (the label, 1..=C).
    pub label: u8,
}

/// Bytes per point of [`encode_point_cloud`]: x, y, z `FLOAT32` at 0, 4, 8, `label` `UINT8` at
/// 12, padded to 16.
pub const POINT_STEP: u32 = 16;

/// Encodes a `sensor_msgs/msg/PointCloud2` of `points` (an unordered cloud: height 1).
pub fn encode_point_cloud(header: &Header, points: &[LabelledPoint]) -> Result<Vec<u8>> {
    let mut w = CdrWriter::new();
    w.header(header)?;
    w.u32(1);
    w.len(points.len())?;
    let fields: [(&str, u32, u8); 4] = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("label", 12, 2)];
    w.len(fields.len())?;
    for (name, offset, datatype) in fields {
        w.string(name)?;
        w.u32(offset);
        w.u8(datatype);
        w.u32(1);
    }
    w.u8(0);
    w.u32(POINT_STEP);
    w.len(points.len() * POINT_STEP as usize)?; // row_step, checked to fit u32
    let mut data = Vec::with_capacity(points.len() * POINT_STEP as usize);
    for p in points {
        for v in p.xyz {
            data.extend_from_slice(&v.to_le_bytes());
        }
        data.extend_from_slice(&[p.label, 0, 0, 0]);
    }
    w.bytes(&data)?;
    w.u8(1);
    Ok(w.0)
}

/// Decodes a `PointCloud2` of [`encode_point_cloud`]'s layout (x, y, z `FLOAT32`, `label`
/// `UINT8`, any `point_step` holding them).
pub fn decode_point_cloud(message: &[u8]) -> Result<(Header, Vec<LabelledPoint>)> {
    let mut r = CdrReader::new(message)?;
    let header = r.header()?;
    let (height, width) = (r.u32()?, r.u32()?);
    let n_fields = r.u32()?;
    let mut offsets = [None; 4];
    for _ in 0..n_fields {
        let name = r.string()?;
        let (offset, datatype, _count) = (r.u32()?, r.u8()?, r.u32()?);
        let slot = match (name.as_str(), datatype) {
            ("x", 7) => 0,
            ("y", 7) => 1,
            ("z", 7) => 2,
            ("label", 2) => 3,
            _ => continue,
        };
        offsets[slot] = Some(offset as usize);
    }
    let _big_endian = r.u8()?;
    let (step, _row_step) = (r.u32()? as usize, r.u32()?);
    let data = r.bytes()?;
    let [Some(x), Some(y), Some(z), Some(label)] = offsets else {
        bail!("the cloud lacks FLOAT32 x, y, z or a UINT8 label field");
    };
    let n = u64::from(height) * u64::from(width);
    let bytes = n.checked_mul(step as u64);
    if [x, y, z].iter().any(|&o| o + 4 > step)
        || label >= step
        || bytes.is_none_or(|b| b > data.len() as u64)
    {
        bail!(
            "the cloud's fields, point step {step} and {n} points do not fit its {} bytes",
            data.len()
        );
    }
    let f = |p: &[u8], o: usize| f32::from_le_bytes([p[o], p[o + 1], p[o + 2], p[o + 3]]);
    let points = data
        .chunks_exact(step)
        .take(n as usize)
        .map(|p| LabelledPoint {
            xyz: [f(p, x), f(p, y), f(p, z)],
            label: p[label],
        })
        .collect();
    Ok((header, points))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            sec: 1_700_000_000,
            nanosec: 250_000_000,
            frame_id: "base_link".into(),
        }
    }

    #[test]
    fn a_point_cloud_round_trips_with_the_layout_ros_expects() {
        let points = [
            LabelledPoint {
                xyz: [1.0, -2.5, 0.2],
                label: 3,
            },
            LabelledPoint {
                xyz: [-12.6, 12.6, -1.8],
                label: 10,
            },
        ];
        let bytes = encode_point_cloud(&header(), &points).unwrap();
        // Hand-checked CDR: encapsulation, sec, nanosec, frame_id "base_link\0" (len 10).
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        assert_eq!(&bytes[4..8], &1_700_000_000i32.to_le_bytes());
        assert_eq!(&bytes[12..16], &10u32.to_le_bytes());
        assert_eq!(&bytes[16..26], b"base_link\0");
        let (h, back) = decode_point_cloud(&bytes).unwrap();
        assert_eq!((h, &back[..]), (header(), &points[..]));
    }

    #[test]
    fn images_decode_from_both_message_types_and_bgr_is_swapped() {
        let img = RgbImage::from_fn(5, 3, |x, y| image::Rgb([x as u8, y as u8, 200]));
        let (h, back) = decode_image(IMAGE, &encode_image(&header(), &img).unwrap()).unwrap();
        assert_eq!((h, &back), (header(), &img));
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let msg = encode_compressed_image(&header(), "png", &png).unwrap();
        assert_eq!(decode_image(COMPRESSED_IMAGE, &msg).unwrap().1, img);
        // bgr8 with a padded step: the same pixels.
        let mut w = CdrWriter::new();
        w.header(&header()).unwrap();
        w.u32(3);
        w.u32(5);
        w.string("bgr8").unwrap();
        w.u8(0);
        w.u32(16);
        let mut data = Vec::new();
        for y in 0..3 {
            for x in 0..5 {
                let p = img.get_pixel(x, y).0;
                data.extend_from_slice(&[p[2], p[1], p[0]]);
            }
            data.push(0);
        }
        w.bytes(&data).unwrap();
        assert_eq!(decode_image(IMAGE, &w.0).unwrap().1, img);
    }

    #[test]
    fn every_truncation_of_a_message_is_an_error_not_a_panic() {
        let img = RgbImage::from_pixel(4, 2, image::Rgb([1, 2, 3]));
        let image_msg = encode_image(&header(), &img).unwrap();
        let cloud = encode_point_cloud(
            &header(),
            &[LabelledPoint {
                xyz: [0.0; 3],
                label: 1,
            }],
        )
        .unwrap();
        for n in 0..image_msg.len() {
            assert!(decode_image(IMAGE, &image_msg[..n]).is_err(), "{n}");
        }
        for n in 0..cloud.len() - 1 {
            assert!(decode_point_cloud(&cloud[..n]).is_err(), "{n}");
        }
        // A length field claiming 4 GB is refused without allocating it.
        let mut huge = image_msg.clone();
        let at = huge.len() - img.as_raw().len() - 4;
        huge[at..at + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_image(IMAGE, &huge).is_err());
        assert!(decode_image("std_msgs/msg/String", &image_msg).is_err());
        // A cloud claiming 2^64 points of 16 bytes: refused, the product does not wrap.
        let mut big = cloud.clone();
        // Encapsulation 4, stamp 8, frame_id length 4 + "base_link\0" 10 = 26, padded to 28.
        let (h, w) = (28, 32);
        assert_eq!(&big[h..w], &1u32.to_le_bytes(), "height 1 sits here");
        big[h..h + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        big[w..w + 4].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(decode_point_cloud(&big).is_err());
    }
}
