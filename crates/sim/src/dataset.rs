//! Dataset formats: writers and strict readers for the H3O and QuadOcc layouts (documented
//! in the README, section "Synthetic datasets"). Every writer stages its file in a
//! [`Staged`] set (hidden temporary name, renamed into place when the caller commits the set),
//! so a folder only ever holds complete files and a failed command leaves none of its own;
//! every reader error names the file.
//!
//! H3O, one folder per sequence:
//! - `panorama_rgb/%06d.png` RGB8; `depth/%06d.npy` float32 `[H, W]`, metres along the ray,
//!   0 or inf = no return; `semantic/%06d.png` 8-bit H3O ids, 0 = none / sky;
//! - `ground_truth/%06d.json`: `{"T_world_cam": 4x4 row-major, "actors": [{"id", "class",
//!   "T_world_box": 4x4, "extent": [ex, ey, ez]}], "ego": {"speed": m/s}, "frame", "time"}`
//!   with the camera frame of Eq. 11-12 (X forward, Y right, Z up; `T_world_cam` has
//!   determinant -1) and `extent` the OBB half sizes (CARLA's convention);
//! - `sequence_meta.json`, written last.
//!
//! QuadOcc, `sequences/<seq>/`: `images_raw/%06d.png` (PAL annulus), `images_unfold/%06d.png`
//! (its ER unwrap), `semantic/%06d.png` (`S_t`, QuadOcc ids on the unwrap), `confidence/
//! %06d.npy` (`Q_t`, float32 `[H, W]` in `[0, 1]`), `lidar/%06d.pcd`, `calib_results.txt`,
//! `lidar_to_camera.json`, `poses.txt`, `sequence_meta.json`; `gt quadocc` adds `labels/`
//! and `review/`.

use std::path::{Path, PathBuf};

use glam::{DAffine3, DMat3, DMat4, DVec3, DVec4};
use serde_json::{Value, json};
pub use staging::Staged;
use voxel::CartesianGrid;
use voxel::npy::{self, Array2};

/// Bad or unreadable data: the file and the problem, shown as `path: problem`.
#[derive(Debug)]
pub struct DatasetError {
    /// The file (or folder).
    pub path: PathBuf,
    /// What is wrong, one line.
    pub message: String,
}

impl std::fmt::Display for DatasetError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for DatasetError {}

/// A [`DatasetError`] for `path`.
pub fn err(path: &Path, message: impl Into<String>) -> DatasetError {
    DatasetError {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// The file name of frame `index`: `%06d.ext`.
pub fn frame_name(index: usize, ext: &str) -> String {
    format!("{index:06}.{ext}")
}

/// Stages `bytes` for `path` in `out` (creating the parent folder); the file lands when `out`
/// is committed.
pub fn write_file(out: &Staged, path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    out.write(path, bytes)
        .map_err(|e| err(path, format!("cannot write: {e}")))
}

/// The largest file [`read_file`] reads (a PCD scan of 10^7 points is 160 MB).
pub const MAX_FILE_BYTES: u64 = 1 << 30;
/// The largest text file (JSON, poses) [`read_text_file`] reads.
pub const MAX_TEXT_BYTES: u64 = 64 << 20;

/// Reads a whole file of at most `limit` bytes (never more than `limit + 1` are read, so
/// `/dev/zero` is refused too).
fn read_capped(path: &Path, limit: u64) -> Result<Vec<u8>, DatasetError> {
    use std::io::Read;
    let mut bytes = Vec::new();
    let file = std::fs::File::open(path).map_err(|e| err(path, format!("cannot read: {e}")))?;
    file.take(limit + 1)
        .read_to_end(&mut bytes)
        .map_err(|e| err(path, format!("cannot read: {e}")))?;
    if bytes.len() as u64 > limit {
        return Err(err(path, format!("larger than the limit of {limit} bytes")));
    }
    Ok(bytes)
}

/// Reads a whole file (at most [`MAX_FILE_BYTES`]).
pub fn read_file(path: &Path) -> Result<Vec<u8>, DatasetError> {
    read_capped(path, MAX_FILE_BYTES)
}

/// Reads a whole text file: JSON, poses (at most [`MAX_TEXT_BYTES`]).
pub fn read_text_file(path: &Path) -> Result<Vec<u8>, DatasetError> {
    read_capped(path, MAX_TEXT_BYTES)
}

/// Encodes and writes an 8-bit PNG of `width x height x channels` bytes: 3 channels RGB,
/// 1 channel grayscale (class ids).
pub fn write_png_u8(
    out: &Staged,
    path: &Path,
    [width, height]: [u32; 2],
    channels: u8,
    data: &[u8],
) -> Result<(), DatasetError> {
    let mismatch = || err(path, "pixel buffer does not match the image size");
    let img: image::DynamicImage = match channels {
        3 => image::RgbImage::from_raw(width, height, data.to_vec())
            .ok_or_else(mismatch)?
            .into(),
        1 => image::GrayImage::from_raw(width, height, data.to_vec())
            .ok_or_else(mismatch)?
            .into(),
        _ => {
            return Err(err(
                path,
                format!("{channels} channels: PNGs here are RGB or gray"),
            ));
        }
    };
    write_png(out, path, img)
}

/// Encodes `img` as PNG and writes it.
fn write_png(out: &Staged, path: &Path, img: image::DynamicImage) -> Result<(), DatasetError> {
    let mut bytes = Vec::new();
    img.write_to(
        &mut std::io::Cursor::new(&mut bytes),
        image::ImageFormat::Png,
    )
    .map_err(|e| err(path, format!("cannot encode PNG: {e}")))?;
    write_file(out, path, &bytes)
}

/// Reads an 8-bit grayscale class-id PNG of exactly `width x height` with ids `<= max_id`.
pub fn read_png_labels(
    path: &Path,
    width: u32,
    height: u32,
    max_id: u8,
) -> Result<Vec<u8>, DatasetError> {
    let bytes = read_file(path)?;
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
        .map_err(|e| err(path, format!("not a readable PNG: {e}")))?;
    let image::DynamicImage::ImageLuma8(img) = img else {
        return Err(err(
            path,
            format!(
                "expected an 8-bit grayscale PNG of class ids, found {:?}",
                img.color()
            ),
        ));
    };
    if img.dimensions() != (width, height) {
        let (w, h) = img.dimensions();
        return Err(err(
            path,
            format!("image is {w}x{h}, sequence_meta.json says {width}x{height}"),
        ));
    }
    if let Some(&bad) = img.as_raw().iter().find(|&&v| v > max_id) {
        return Err(err(path, format!("class id {bad} is outside 0..={max_id}")));
    }
    Ok(img.into_raw())
}

/// Writes a float32 `[H, W]` map as `.npy`.
pub fn write_f32_map(
    out: &Staged,
    path: &Path,
    width: u32,
    height: u32,
    data: &[f32],
) -> Result<(), DatasetError> {
    let array = Array2 {
        rows: height as usize,
        cols: width as usize,
        data: data.to_vec(),
    };
    write_file(out, path, &npy::write_f32_2d(&array))
}

/// Reads a float32 `[H, W]` `.npy` map of exactly `width x height`.
pub fn read_f32_map(path: &Path, width: u32, height: u32) -> Result<Vec<f32>, DatasetError> {
    let a = npy::load(path, npy::read_f32_2d).map_err(|e| err(path, e.message))?;
    if (a.cols, a.rows) != (width as usize, height as usize) {
        return Err(err(
            path,
            format!(
                "map is {}x{} (W x H), sequence_meta.json says {width}x{height}",
                a.cols, a.rows
            ),
        ));
    }
    Ok(a.data)
}

/// A 4x4 matrix as JSON rows.
pub fn mat4_json(m: DMat4) -> Value {
    let r = m.transpose();
    json!([
        r.x_axis.to_array(),
        r.y_axis.to_array(),
        r.z_axis.to_array(),
        r.w_axis.to_array()
    ])
}

fn number(v: &Value, path: &Path, what: &str) -> Result<f64, DatasetError> {
    v.as_f64()
        .filter(|x| x.is_finite())
        .ok_or_else(|| err(path, format!("{what} must be a finite number, found {v}")))
}

/// Parses a 4x4 row-major JSON matrix with finite entries and last row `0 0 0 1`.
pub fn parse_mat4(v: &Value, path: &Path, what: &str) -> Result<DMat4, DatasetError> {
    let rows = v
        .as_array()
        .filter(|r| r.len() == 4)
        .ok_or_else(|| err(path, format!("{what} must be a 4x4 array of rows")))?;
    let mut m = [[0f64; 4]; 4];
    for (i, row) in rows.iter().enumerate() {
        let row = row
            .as_array()
            .filter(|r| r.len() == 4)
            .ok_or_else(|| err(path, format!("{what} must be a 4x4 array of rows")))?;
        for (j, x) in row.iter().enumerate() {
            m[i][j] = number(x, path, what)?;
        }
    }
    if m[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(err(path, format!("{what} last row must be [0, 0, 0, 1]")));
    }
    let rows = DMat4::from_cols_array_2d(&m);
    Ok(rows.transpose())
}

/// The affine part of a 4x4 matrix (last row `0 0 0 1`).
pub fn affine_of(m: DMat4) -> DAffine3 {
    DAffine3::from_mat3_translation(DMat3::from_mat4(m), m.w_axis.truncate())
}

/// `m` (from [`parse_mat4`]) as a rigid transform, refusing (naming `path` and `what`) one
/// whose 3x3 block is not a rotation within 1e-3 (`|R^T R - I|` entries, `det R` near +1): a
/// zero, scaled or mirrored "rotation" is a broken file, not a pose.
pub fn rigid_of(m: DMat4, path: &Path, what: &str) -> Result<DAffine3, DatasetError> {
    orthonormal_of(m, 1.0, path, what)
}

/// `m` as an orthonormal transform whose 3x3 block has determinant `det` (+1: a rotation;
/// -1: a rotation times a mirror, as `T_world_cam` of the H3O camera frame), within 1e-3.
pub fn orthonormal_of(
    m: DMat4,
    det: f64,
    path: &Path,
    what: &str,
) -> Result<DAffine3, DatasetError> {
    let a = affine_of(m);
    let r = a.matrix3;
    let off = (r.transpose() * r - DMat3::IDENTITY).to_cols_array();
    let orthonormal = off.iter().all(|v| v.abs() <= 1e-3) && (r.determinant() - det).abs() <= 1e-3;
    if !orthonormal {
        return Err(err(
            path,
            format!(
                "{what} is not a rigid transform (its 3x3 block is not orthonormal with det {det:+})"
            ),
        ));
    }
    Ok(a)
}

/// An affine transform as a 4x4 matrix.
pub fn mat4_of(a: DAffine3) -> DMat4 {
    DMat4::from_cols(
        a.matrix3.x_axis.extend(0.0),
        a.matrix3.y_axis.extend(0.0),
        a.matrix3.z_axis.extend(0.0),
        DVec4::new(a.translation.x, a.translation.y, a.translation.z, 1.0),
    )
}

/// One actor's oriented box in `ground_truth/*.json`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActorBox {
    /// Actor id, stable over the sequence.
    pub id: u32,
    /// H3O class id (5 car, 6 truck, 7 bus, 8 two-wheeler, 9 person).
    pub class: u8,
    /// `T_world<-box`: box frame (origin at the centre, X along the heading) to world.
    pub t_world_box: DAffine3,
    /// Half extents, metres.
    pub extent: DVec3,
}

/// One frame of `ground_truth/*.json`.
#[derive(Clone, Debug, PartialEq)]
pub struct FrameTruth {
    /// Frame index.
    pub frame: usize,
    /// Time since the sequence start, s.
    pub time: f64,
    /// `T_world<-cam` with the Eq. 11-12 camera frame (X forward, Y right, Z up).
    pub t_world_cam: DAffine3,
    /// The actors.
    pub actors: Vec<ActorBox>,
    /// Ego speed, m/s.
    pub ego_speed: f64,
}

impl FrameTruth {
    /// The JSON text (keys sorted, shortest round-trip numbers: byte-identical reruns).
    pub fn to_json(&self) -> String {
        let actors: Vec<Value> = self
            .actors
            .iter()
            .map(|a| {
                json!({
                    "id": a.id,
                    "class": voxel::H3O.names.get(usize::from(a.class)).copied().unwrap_or("unknown"),
                    "T_world_box": mat4_json(mat4_of(a.t_world_box)),
                    "extent": a.extent.to_array(),
                })
            })
            .collect();
        let doc = json!({
            "frame": self.frame,
            "time": self.time,
            "T_world_cam": mat4_json(mat4_of(self.t_world_cam)),
            "actors": actors,
            "ego": {"speed": self.ego_speed},
        });
        serde_json::to_string(&doc).unwrap_or_default() + "\n"
    }

    /// Parses and checks a `ground_truth/*.json` (rigid poses: `T_world_cam` with det -1, boxes
    /// det +1; known classes, positive extents); errors name `path`.
    pub fn parse(text: &str, path: &Path) -> Result<Self, DatasetError> {
        let v: Value =
            serde_json::from_str(text).map_err(|e| err(path, format!("not valid JSON: {e}")))?;
        // The camera frame (X forward, Y right, Z up) is the world's mirrored: det -1.
        let t_world_cam = orthonormal_of(
            parse_mat4(&v["T_world_cam"], path, "T_world_cam")?,
            -1.0,
            path,
            "T_world_cam",
        )?;
        let ego_speed = number(&v["ego"]["speed"], path, "ego.speed")?;
        let frame = v["frame"].as_u64().unwrap_or(0) as usize;
        let time = v["time"].as_f64().unwrap_or(0.0);
        let mut actors = Vec::new();
        for a in v["actors"]
            .as_array()
            .ok_or_else(|| err(path, "actors must be an array"))?
        {
            let id = a["id"]
                .as_u64()
                .and_then(|i| u32::try_from(i).ok())
                .ok_or_else(|| err(path, "actor id must be a non-negative integer"))?;
            let name = a["class"]
                .as_str()
                .ok_or_else(|| err(path, format!("actor {id}: class must be a string")))?;
            let class = voxel::H3O
                .names
                .iter()
                .position(|n| *n == name)
                .filter(|&c| c > 0)
                .ok_or_else(|| err(path, format!("actor {id}: unknown class {name:?}")))?
                as u8;
            let t_world_box = rigid_of(
                parse_mat4(&a["T_world_box"], path, "T_world_box")?,
                path,
                "T_world_box",
            )?;
            let e = a["extent"]
                .as_array()
                .filter(|e| e.len() == 3)
                .ok_or_else(|| err(path, format!("actor {id}: extent must be [ex, ey, ez]")))?;
            let extent = DVec3::new(
                number(&e[0], path, "extent")?,
                number(&e[1], path, "extent")?,
                number(&e[2], path, "extent")?,
            );
            if extent.min_element() <= 0.0 {
                return Err(err(path, format!("actor {id}: extents must be positive")));
            }
            actors.push(ActorBox {
                id,
                class,
                t_world_box,
                extent,
            });
        }
        Ok(Self {
            frame,
            time,
            t_world_cam,
            actors,
            ego_speed,
        })
    }

    /// Reads and parses `path`.
    pub fn load(path: &Path) -> Result<Self, DatasetError> {
        let bytes = read_text_file(path)?;
        let text = std::str::from_utf8(&bytes).map_err(|_| err(path, "not UTF-8 text"))?;
        Self::parse(text, path)
    }
}

/// The grid of `sequence_meta.json`: bounds and native voxel size.
pub fn grid_json(grid: &CartesianGrid) -> Value {
    json!({
        "min": grid.min().to_array(),
        "max": grid.max().to_array(),
        "voxel": grid.voxel_size(),
        "dims": grid.dims(),
    })
}

/// Parses the `grid` entry of a `sequence_meta.json`.
pub fn parse_grid(v: &Value, path: &Path) -> Result<CartesianGrid, DatasetError> {
    let vec3 = |x: &Value, what: &str| -> Result<DVec3, DatasetError> {
        let a = x
            .as_array()
            .filter(|a| a.len() == 3)
            .ok_or_else(|| err(path, format!("grid.{what} must be [x, y, z]")))?;
        Ok(DVec3::new(
            number(&a[0], path, what)?,
            number(&a[1], path, what)?,
            number(&a[2], path, what)?,
        ))
    };
    let grid = CartesianGrid::new(
        vec3(&v["min"], "min")?,
        vec3(&v["max"], "max")?,
        number(&v["voxel"], path, "grid.voxel")?,
    )
    .map_err(|e| err(path, format!("bad grid: {e}")))?;
    Ok(grid)
}

/// The parts of `sequence_meta.json` the pipelines need (the file holds more).
#[derive(Clone, Debug, PartialEq)]
pub struct SequenceMeta {
    /// `h3o` or `quadocc`.
    pub preset: String,
    /// Frames in the sequence.
    pub frames: usize,
    /// ER image size `[W, H]` (H3O panorama, QuadOcc unwrap).
    pub image_size: [u32; 2],
    /// Elevation band of the ER image, radians.
    pub elevation: [f64; 2],
    /// The native occupancy grid.
    pub grid: CartesianGrid,
    /// Simulation tick rate, Hz.
    pub tick_rate: f64,
    /// The whole document.
    pub json: Value,
}

impl SequenceMeta {
    /// Reads and checks `dir/sequence_meta.json`.
    pub fn load(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join("sequence_meta.json");
        Self::parse(&read_text_file(&path)?, &path)
    }

    /// Parses and checks the bytes of a `sequence_meta.json`; errors name `path`.
    pub fn parse(bytes: &[u8], path: &Path) -> Result<Self, DatasetError> {
        let v: Value =
            serde_json::from_slice(bytes).map_err(|e| err(path, format!("not valid JSON: {e}")))?;
        let preset = v["preset"]
            .as_str()
            .ok_or_else(|| err(path, "preset must be a string"))?
            .to_string();
        let frames = v["frames"]
            .as_u64()
            .filter(|&n| n > 0)
            .ok_or_else(|| err(path, "frames must be a positive integer"))?
            as usize;
        let size = v["image_size"]
            .as_array()
            .filter(|a| a.len() == 2)
            .ok_or_else(|| err(path, "image_size must be [W, H]"))?;
        let dim = |x: &Value| {
            x.as_u64()
                .and_then(|n| u32::try_from(n).ok())
                .filter(|&n| n > 0)
        };
        let image_size = [
            dim(&size[0]).ok_or_else(|| err(path, "image_size must be positive integers"))?,
            dim(&size[1]).ok_or_else(|| err(path, "image_size must be positive integers"))?,
        ];
        let el = v["elevation_deg"]
            .as_array()
            .filter(|a| a.len() == 2)
            .ok_or_else(|| err(path, "elevation_deg must be [min, max]"))?;
        let elevation = [
            number(&el[0], path, "elevation_deg")?.to_radians(),
            number(&el[1], path, "elevation_deg")?.to_radians(),
        ];
        let grid = parse_grid(&v["grid"], path)?;
        let tick_rate = number(&v["tick_rate_hz"], path, "tick_rate_hz")?;
        if tick_rate <= 0.0 {
            return Err(err(
                path,
                format!("tick_rate_hz {tick_rate} must be positive"),
            ));
        }
        Ok(Self {
            preset,
            frames,
            image_size,
            elevation,
            grid,
            tick_rate,
            json: v,
        })
    }
}

/// The sequence folders under `dir`: `dir` itself when it holds a `sequence_meta.json`,
/// else its sub-folders (and those of `dir/sequences`) that do, sorted by name.
pub fn sequence_dirs(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    if dir.join("sequence_meta.json").is_file() {
        return Ok(vec![dir.to_path_buf()]);
    }
    let mut out = Vec::new();
    for root in [dir.to_path_buf(), dir.join("sequences")] {
        let Ok(entries) = std::fs::read_dir(&root) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            if p.join("sequence_meta.json").is_file() {
                out.push(p);
            }
        }
    }
    if !dir.is_dir() {
        return Err(err(dir, "no such folder"));
    }
    out.sort();
    if out.is_empty() {
        return Err(err(
            dir,
            "no sequence folders (with a sequence_meta.json) here",
        ));
    }
    Ok(out)
}

/// The sequence folders of [`sequence_dirs`] whose `sequence_meta.json` names `preset`; an
/// error when there are none.
pub fn sequence_dirs_of(dir: &Path, preset: &str) -> Result<Vec<PathBuf>, DatasetError> {
    let mut out = Vec::new();
    for d in sequence_dirs(dir)? {
        if SequenceMeta::load(&d)?.preset == preset {
            out.push(d);
        }
    }
    if out.is_empty() {
        return Err(err(
            dir,
            format!("no {preset} sequences here (sequence_meta.json preset)"),
        ));
    }
    Ok(out)
}

/// Writes a `poses.txt`: per frame `id r00 r01 r02 t0 r10 r11 r12 t1 r20 r21 r22 t2`
/// (`T_world<-grid`, 3x4 row-major).
pub fn poses_text(poses: &[DAffine3]) -> String {
    let mut s = String::from(
        "# frame T_world_grid (3x4 row-major: r00 r01 r02 t0 r10 r11 r12 t1 r20 r21 r22 t2)\n",
    );
    for (i, p) in poses.iter().enumerate() {
        let m = mat4_of(*p).transpose();
        let rows = [m.x_axis, m.y_axis, m.z_axis];
        let nums: Vec<String> = rows
            .iter()
            .flat_map(|r| r.to_array())
            .map(|v| v.to_string())
            .collect();
        s.push_str(&format!("{i:06} {}\n", nums.join(" ")));
    }
    s
}

/// Reads a `poses.txt` with exactly `frames` poses, ids `0..frames` in order, finite entries.
pub fn read_poses(path: &Path, frames: usize) -> Result<Vec<DAffine3>, DatasetError> {
    let out = read_pose_file(path)?;
    if out.len() != frames {
        return Err(err(
            path,
            format!(
                "holds {} poses, sequence_meta.json says {frames} frames",
                out.len()
            ),
        ));
    }
    Ok(out)
}

/// Reads a `poses.txt` (`T_world<-grid` per frame, ids `0, 1, ...` in order, finite entries,
/// each a rigid transform; `#` lines are comments).
pub fn read_pose_file(path: &Path) -> Result<Vec<DAffine3>, DatasetError> {
    parse_poses(&read_text_file(path)?, path)
}

/// Parses the bytes of a `poses.txt` ([`read_pose_file`]); errors name `path`.
pub fn parse_poses(bytes: &[u8], path: &Path) -> Result<Vec<DAffine3>, DatasetError> {
    let text = std::str::from_utf8(bytes).map_err(|_| err(path, "not UTF-8 text"))?;
    let mut out = Vec::new();
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let words: Vec<&str> = line.split_whitespace().collect();
        let bad = |m: &str| err(path, format!("line {}: {m}", n + 1));
        if words.len() != 13 {
            return Err(bad("expected a frame id and 12 numbers"));
        }
        let id: usize = words[0].parse().map_err(|_| bad("bad frame id"))?;
        if id != out.len() {
            return Err(bad(&format!("frame id {id}, expected {}", out.len())));
        }
        let v: Vec<f64> = words[1..]
            .iter()
            .map(|w| w.parse::<f64>().ok().filter(|x| x.is_finite()))
            .collect::<Option<_>>()
            .ok_or_else(|| bad("pose entries must be finite numbers"))?;
        let rows = DMat4::from_cols_array(&[
            v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8], v[9], v[10], v[11], 0.0, 0.0,
            0.0, 1.0,
        ]);
        let what = format!("line {}: the pose", n + 1);
        out.push(rigid_of(rows.transpose(), path, &what)?);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_truth_round_trips_and_rejects_nan() {
        let t = FrameTruth {
            frame: 3,
            time: 0.3,
            t_world_cam: DAffine3::from_mat3_translation(
                DMat3::from_diagonal(DVec3::new(1.0, -1.0, 1.0)),
                DVec3::new(1.0, 2.0, 1.4),
            ),
            actors: vec![ActorBox {
                id: 7,
                class: 5,
                t_world_box: DAffine3::from_rotation_z(0.5)
                    * DAffine3::from_translation(DVec3::new(3.0, 1.0, 0.75)),
                extent: DVec3::new(2.2, 0.9, 0.75),
            }],
            ego_speed: 1.25,
        };
        let p = Path::new("x.json");
        let text = t.to_json();
        assert!(text.contains("\"class\":\"car\""));
        let back = FrameTruth::parse(&text, p).unwrap();
        assert_eq!(back, t);
        let bad = text.replacen("1.4", "NaN", 1);
        let e = FrameTruth::parse(&bad, p).unwrap_err();
        assert!(e.to_string().starts_with("x.json: "), "{e}");
        let poses = vec![actor_pose(), DAffine3::IDENTITY];
        let dir = std::env::temp_dir().join(format!("sim-poses-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("poses.txt");
        std::fs::write(&path, poses_text(&poses)).unwrap();
        assert_eq!(read_poses(&path, 2).unwrap(), poses);
        assert!(read_poses(&path, 3).is_err());
        let _ = std::fs::remove_dir_all(dir);
    }

    fn actor_pose() -> DAffine3 {
        DAffine3::from_rotation_z(0.5) * DAffine3::from_translation(DVec3::new(3.0, 1.0, 0.75))
    }

    #[test]
    fn poses_that_are_not_rigid_are_refused_naming_the_file_and_the_pose() {
        let p = Path::new("g.json");
        let mirrored = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(1.0, -1.0, 1.0)));
        let truth = |cam: DAffine3, actor: DAffine3| FrameTruth {
            frame: 0,
            time: 0.0,
            t_world_cam: cam,
            actors: vec![ActorBox {
                id: 1,
                class: 5,
                t_world_box: actor,
                extent: DVec3::ONE,
            }],
            ego_speed: 0.0,
        };
        assert!(FrameTruth::parse(&truth(mirrored, actor_pose()).to_json(), p).is_ok());
        let cases = [
            (
                truth(DAffine3::IDENTITY, actor_pose()),
                "T_world_cam is not a rigid transform",
            ),
            (
                truth(
                    mirrored * DAffine3::from_scale(DVec3::splat(2.0)),
                    actor_pose(),
                ),
                "T_world_cam",
            ),
            (
                truth(mirrored, mirrored),
                "T_world_box is not a rigid transform",
            ),
            (
                truth(mirrored, DAffine3::from_scale(DVec3::ZERO)),
                "T_world_box",
            ),
        ];
        for (t, message) in cases {
            let e = FrameTruth::parse(&t.to_json(), p).unwrap_err().to_string();
            assert!(e.starts_with("g.json: ") && e.contains(message), "{e}");
        }
        let dir = std::env::temp_dir().join(format!("sim-rigid-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("poses.txt");
        let mut sheared = actor_pose();
        sheared.matrix3.x_axis.y += 0.01;
        for bad in [sheared, mirrored, DAffine3::from_scale(DVec3::splat(1.01))] {
            std::fs::write(&path, poses_text(&[DAffine3::IDENTITY, bad])).unwrap();
            let e = read_pose_file(&path).unwrap_err().to_string();
            assert!(
                e.contains("poses.txt: line 3: the pose is not a rigid"),
                "{e}"
            );
        }
        let _ = std::fs::remove_dir_all(dir);
    }
}
