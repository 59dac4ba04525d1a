//! The ER strip of a calibrated camera's images (a PAL's raw annulus unwarped onto the model's
//! equirectangular band), shared by `oneocc unwarp`, `oneocc predict --raw` and
//! [`crate::Predictor`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use ocam::glam::DMat3;
use ocam::{Equirect, OcamModel, UnwarpMap};

/// The equirectangular view of a calibrated camera's images: one [`UnwarpMap`] (bilinear,
/// zeros where no ray lands) from the full-resolution image of the calibration's size to the
/// ER geometry `er`, the camera posed by `R_grid<-cam`. `oneocc unwarp` and `oneocc predict
/// --raw` (and the QuadOcc demo) all make their ER strips here, so the PyTorch side's strips
/// (made with `oneocc unwarp`) are exactly the pixels `predict` feeds the network.
pub struct StripUnwarp {
    map: UnwarpMap,
    calib: PathBuf,
    size: [u32; 2],
}

impl StripUnwarp {
    /// The map of `model` (loaded from `calib`) onto `er`; with `annulus = [r_in, r_out]`
    /// only source pixels whose sensor radius (calibration pixels) lies in it are sampled.
    pub fn new(
        calib: &Path,
        model: &OcamModel,
        er: &Equirect,
        rotation: DMat3,
        annulus: Option<[f64; 2]>,
    ) -> Result<Self> {
        let annulus = match annulus {
            Some([lo, hi]) if lo >= 0.0 && lo < hi => Some((lo, hi)),
            Some(_) => bail!("--annulus must be R_INNER,R_OUTER with 0 <= R_INNER < R_OUTER"),
            None => None,
        };
        let map = UnwarpMap::build(er, model, rotation, |row, col| {
            annulus.is_none_or(|(lo, hi)| (lo..=hi).contains(&model.sensor_radius(row, col)))
        })
        .with_context(|| format!("{}: cannot unwarp", calib.display()))?;
        Ok(Self {
            map,
            calib: calib.to_path_buf(),
            size: [model.width(), model.height()],
        })
    }

    /// Refuses an image of `path` whose `[width, height]` is not the calibration's.
    pub fn check_size(&self, path: &Path, size: [u32; 2]) -> Result<()> {
        check_calib_size(path, size, &self.calib, self.size)
    }

    /// The ER image of `img` (read from `path`, of the calibration's size).
    pub fn apply(&self, path: &Path, img: &RgbImage) -> Result<RgbImage> {
        self.check_size(path, [img.width(), img.height()])?;
        self.map
            .remap_image(img)
            .with_context(|| format!("{}: cannot unwarp", path.display()))
    }

    /// The fraction of ER pixels that see the image.
    pub fn seen_fraction(&self) -> f64 {
        let valid = self.map.valid();
        valid.iter().filter(|&&v| v).count() as f64 / valid.len().max(1) as f64
    }
}

/// Refuses a camera image (`path`, `[width, height]`) of another size than its calibration
/// `calib` (`calib_size`): the calibration's pixels are only that image's.
pub fn check_calib_size(
    path: &Path,
    size: [u32; 2],
    calib: &Path,
    calib_size: [u32; 2],
) -> Result<()> {
    if size != calib_size {
        bail!(
            "{}: image is {}x{} but the calibration {} is for {}x{}",
            path.display(),
            size[0],
            size[1],
            calib.display(),
            calib_size[0],
            calib_size[1]
        );
    }
    Ok(())
}
