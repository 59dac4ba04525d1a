//! File helpers shared by the subcommands: image reading (PNG, JPEG), PNG and volume writing
//! (atomic for one file, staged for a command's many), and calibration loading.

use std::io::Cursor;
use std::path::Path;

use anyhow::{Context, Result};
use image::RgbImage;
use ocam::OcamModel;
use staging::Staged;

/// Loads a `calib_results.txt`; the error names the file, the line and the problem.
pub fn load_calib(path: &Path) -> Result<OcamModel> {
    Ok(OcamModel::load(path)?)
}

/// The raw camera of `--calib FILE [--annulus R_IN,R_OUT]`, if a calibration is given.
pub fn raw_camera(
    calib: Option<&Path>,
    annulus: Option<[f64; 2]>,
) -> Result<Option<model::RawCamera>> {
    calib
        .map(|path| {
            Ok(model::RawCamera {
                model: load_calib(path)?,
                annulus,
            })
        })
        .transpose()
}

/// Writes a label volume as `.npy` atomically.
pub fn write_volume(path: &Path, volume: &voxel::LabelVolume) -> Result<()> {
    staging::write_atomic(path, &voxel::npy::write_label_volume(volume))
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// `value` as pretty JSON with a final newline.
fn json_text(value: &serde_json::Value) -> Result<String> {
    Ok(serde_json::to_string_pretty(value).context("JSON")? + "\n")
}

/// Stages `value` as pretty JSON in `out` (it lands when `out` is committed).
pub fn stage_json(out: &Staged, path: &Path, value: &serde_json::Value) -> Result<()> {
    out.write(path, json_text(value)?.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// Writes `value` as pretty JSON atomically.
pub fn write_json(path: &Path, value: &serde_json::Value) -> Result<()> {
    staging::write_atomic(path, json_text(value)?.as_bytes())
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// Writes the grid sidecar of a volume (`GridInfo::sidecar`, from the image `source`)
/// atomically.
pub fn write_sidecar(path: &Path, grid: &oneocc::GridInfo, source: &Path) -> Result<()> {
    write_json(
        path,
        &grid.sidecar(Some(&source.display().to_string()), None),
    )
}

/// Stages a label volume as `.npy` in `out` (it lands when `out` is committed).
pub fn stage_volume(out: &Staged, path: &Path, volume: &voxel::LabelVolume) -> Result<()> {
    out.write(path, &voxel::npy::write_label_volume(volume))
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// Moves every file staged in `out` into place.
pub fn commit(out: Staged) -> Result<()> {
    out.commit()
        .map_err(|(path, e)| anyhow::anyhow!("{}: cannot move into place: {e}", path.display()))
}

/// Reads a PNG or JPEG (any format the `image` build decodes, found from the content) as RGB8.
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    let img = image::ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .decode()
        .with_context(|| format!("{}: not a readable image", path.display()))?;
    Ok(img.into_rgb8())
}

/// The `[width, height]` of an image file, from its header only.
pub fn image_size(path: &Path) -> Result<[u32; 2]> {
    let (w, h) = image::ImageReader::open(path)
        .with_context(|| format!("{}: cannot open", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("{}: cannot read", path.display()))?
        .into_dimensions()
        .with_context(|| format!("{}: not a readable image", path.display()))?;
    Ok([w, h])
}

/// An RGB8 image encoded as PNG, in memory.
fn png_bytes(path: &Path, img: &RgbImage) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    img.write_to(&mut Cursor::new(&mut bytes), image::ImageFormat::Png)
        .with_context(|| format!("{}: cannot encode PNG", path.display()))?;
    Ok(bytes)
}

/// Writes an RGB8 PNG atomically: encoded in memory, then a temporary file renamed into place.
pub fn write_png(path: &Path, img: &RgbImage) -> Result<()> {
    staging::write_atomic(path, &png_bytes(path, img)?)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// Stages an RGB8 PNG in `out` (it lands when `out` is committed).
pub fn stage_png(out: &Staged, path: &Path, img: &RgbImage) -> Result<()> {
    out.write(path, &png_bytes(path, img)?)
        .with_context(|| format!("{}: cannot write", path.display()))
}

/// [`resized`] with a warning naming `what`, once per run (`warned`).
pub fn fit_image(img: RgbImage, size: [u32; 2], what: &Path, warned: &mut bool) -> RgbImage {
    let [w, h] = size;
    if img.dimensions() != (w, h) && !*warned {
        eprintln!(
            "warning: {} is {}x{}, resized to the config's {w}x{h}",
            what.display(),
            img.width(),
            img.height()
        );
        *warned = true;
    }
    oneocc::infer::resized(img, size)
}
