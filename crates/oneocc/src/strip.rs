//! A model's input images: the ER strip of a calibrated camera's images (a PAL's raw annulus
//! unwarped onto the model's equirectangular band, [`StripUnwarp`], also `oneocc unwarp`'s)
//! and the views of a frame ([`Views`]), shared by `oneocc predict`, the demos and
//! [`crate::Predictor`].

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use image::RgbImage;
use model::{ModelConfig, RawCamera, ViewName};
use ocam::glam::DMat3;
use ocam::{Equirect, OcamModel, UnwarpMap};

use crate::infer::{check_er_aspect, resized};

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

/// How a model's views of a frame are made from its images, the same for every frame: the
/// ER view from an ER image (resized to the model's size; refused at another aspect) or
/// unwarped from the raw frame ([`StripUnwarp`]), the raw view resized to the model's raw size.
/// `oneocc predict`, the demos and [`crate::Predictor`] all make their inputs here.
pub struct Views {
    config: ModelConfig,
    /// The ER strip of the raw frame, when the model lifts an ER view and no ER image is given.
    strip: Option<StripUnwarp>,
    /// The calibration file and its image size `[W, H]`, when raw frames are given.
    calib: Option<(PathBuf, [u32; 2])>,
}

impl Views {
    /// The views of `config` from ER images (`er_given`) and/or raw frames of the camera
    /// `raw` (its calibration file and model); the strip is computed when the model lifts an
    /// ER view and `er_given` is false.
    pub fn new(
        config: &ModelConfig,
        er_given: bool,
        raw: Option<(&Path, &RawCamera)>,
    ) -> Result<Self> {
        let strip = match raw {
            Some((calib, cam)) if config.views().contains(&ViewName::Er) && !er_given => {
                let er = config
                    .er
                    .equirect()
                    .with_context(|| format!("config `{}`", config.name))?;
                let rotation = config.raw_mount.rotation();
                Some(StripUnwarp::new(
                    calib,
                    &cam.model,
                    &er,
                    rotation,
                    cam.annulus,
                )?)
            }
            _ => None,
        };
        let calib =
            raw.map(|(calib, cam)| (calib.to_path_buf(), [cam.model.width(), cam.model.height()]));
        Ok(Self {
            config: config.clone(),
            strip,
            calib,
        })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The calibration file and its image size `[W, H]`, when raw frames are taken.
    pub fn calib(&self) -> Option<(&Path, [u32; 2])> {
        self.calib.as_ref().map(|(p, s)| (p.as_path(), *s))
    }

    /// The network's ER and raw images of one frame from its ER image and/or raw frame (each
    /// with the name its errors give): the raw frame must be the calibration's size, the ER
    /// image of the model's aspect ratio.
    pub fn prepare(
        &self,
        er: Option<(&Path, RgbImage)>,
        raw: Option<(&Path, RgbImage)>,
    ) -> Result<(Option<RgbImage>, Option<RgbImage>)> {
        if let Some((path, img)) = &raw {
            let Some((calib, size)) = self.calib() else {
                bail!(
                    "{}: a raw frame, but model `{}` was given no calibration",
                    path.display(),
                    self.config.name
                );
            };
            check_calib_size(path, [img.width(), img.height()], calib, size)?;
        }
        let er_img = match (er, &self.strip, &raw) {
            (Some((path, img)), _, _) => {
                check_er_aspect(path, [img.width(), img.height()], &self.config)?;
                let size = self.config.image_size(ViewName::Er).expect("an ER view");
                Some(resized(img, size))
            }
            (None, Some(strip), Some((path, img))) => Some(strip.apply(path, img)?),
            _ => None,
        };
        let raw_img = match (raw, self.config.image_size(ViewName::Raw)) {
            (Some((_, img)), Some(size)) => Some(resized(img, size)),
            _ => None,
        };
        Ok((er_img, raw_img))
    }
}
