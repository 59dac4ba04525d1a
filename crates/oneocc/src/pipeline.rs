//! [`Predictor`]: a OneOcc model on a backend, fed a robot's images, giving labelled grids
//! with their geometry, optional class probabilities and the stage timings.

use std::path::Path;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use model::{ModelConfig, RawCamera, StageTimes, Tables, ViewName, Weights};
use voxel::LabelVolume;
use voxel::temporal::softmax_in_place;

use crate::infer::{AnyNet, BackendArg, ModelChoice, input_of};
use crate::strip::Views;

/// The frame id a prediction's grid carries unless [`Predictor::set_frame_id`] says otherwise.
pub const DEFAULT_FRAME_ID: &str = "oneocc_grid";

/// Where a prediction's voxels are: the model's Cartesian grid in the grid frame (X forward,
/// Y left, Z up, metres, origin at the camera centre). Voxel `(i, j, k)` spans
/// `min + voxel_size * [i, j, k]` to `min + voxel_size * [i + 1, j + 1, k + 1]`; volumes are
/// `[X, Y, Z]` in C order (k fastest).
#[derive(Clone, Debug, PartialEq)]
pub struct GridInfo {
    /// The frame the grid is expressed in (e.g. a ROS TF frame name).
    pub frame_id: String,
    /// The grid's lower corner, metres.
    pub min: [f64; 3],
    /// The grid's upper corner, metres.
    pub max: [f64; 3],
    /// The voxel edge, metres.
    pub voxel_size: f64,
    /// Voxels per axis `[X, Y, Z]`.
    pub dims: [usize; 3],
    /// Class names, index = label (0 `empty`; label 255 is "unknown" in ground truth only).
    pub classes: Vec<String>,
}

impl GridInfo {
    /// The grid of `config`, in frame `frame_id`.
    pub fn of(config: &ModelConfig, frame_id: &str) -> Result<Self> {
        let grid = config.cartesian_grid()?;
        Ok(Self {
            frame_id: frame_id.to_owned(),
            min: grid.min().to_array(),
            max: grid.max().to_array(),
            voxel_size: grid.voxel_size(),
            dims: grid.dims(),
            classes: config
                .classes
                .set()
                .names
                .iter()
                .map(|s| (*s).to_owned())
                .collect(),
        })
    }

    /// The JSON sidecar of a volume (`oneocc predict` writes it beside every `.npy`):
    /// `frame_id`, `min`, `max`, `voxel_size`, `dims`, `classes`, `layout`, and the `source`
    /// image and `stamp` (seconds; `null` when unknown).
    pub fn sidecar(&self, source: Option<&str>, stamp: Option<f64>) -> serde_json::Value {
        serde_json::json!({
            "frame_id": self.frame_id,
            "min": self.min,
            "max": self.max,
            "voxel_size": self.voxel_size,
            "dims": self.dims,
            "classes": self.classes,
            "layout": "u8 [X, Y, Z], C order (k fastest); 0 empty, 1..=C classes; voxel (i, j, k) centred at min + voxel_size * (index + 0.5); frame X forward, Y left, Z up",
            "source": source,
            "stamp": stamp,
        })
    }
}

/// One frame's result.
#[derive(Clone, Debug)]
pub struct Prediction {
    /// The label of every voxel, `[X, Y, Z]` ([`GridInfo`] says where they are).
    pub labels: LabelVolume,
    /// With probabilities asked for: the softmax over the labels of every voxel, `f32
    /// [X, Y, Z, L]` channels last (`L` = [`GridInfo::classes`]`.len()`), summing to 1 per
    /// voxel; `labels` is its argmax.
    pub probabilities: Option<Vec<f32>>,
    /// The paper's Table 10 stage breakdown of this frame.
    pub times: StageTimes,
}

/// A OneOcc model on a backend. ER models take full-sphere (or band-limited) equirectangular
/// panoramas ([`Predictor::predict_er`]); raw and dual-projection models take a PAL's raw
/// annulus and compute the ER strip from its calibration ([`Predictor::predict_raw`]).
pub struct Predictor {
    net: AnyNet,
    grid: GridInfo,
    /// How its inputs are made from a frame's images (and the model's configuration).
    views: Views,
}

impl Predictor {
    /// The model `model` (a shipped model's name, `tiny` or `tiny-quadocc`, or a folder with
    /// `config.json` and `weights.safetensors`) on `backend`. A model that lifts a raw view
    /// needs its camera: `calib` (an OCamCalib `calib_results.txt`) and optionally the
    /// annulus `[r_in, r_out]` in calibration pixels.
    pub fn new(
        model: &str,
        backend: BackendArg,
        calib: Option<&Path>,
        annulus: Option<[f64; 2]>,
    ) -> Result<Self> {
        let (config, weights) = ModelChoice {
            model: Some(model),
            config: None,
            weights: None,
            default: model,
        }
        .load()?;
        Self::with_weights(config, &weights, backend, calib, annulus)
    }

    /// [`Predictor::new`] from a configuration and its checked weights.
    pub fn with_weights(
        config: ModelConfig,
        weights: &Weights,
        backend: BackendArg,
        calib: Option<&Path>,
        annulus: Option<[f64; 2]>,
    ) -> Result<Self> {
        let lifts_raw = config.views().contains(&ViewName::Raw);
        let camera = match calib {
            Some(path) => Some((
                path,
                RawCamera {
                    model: ocam::OcamModel::load(path)?,
                    annulus,
                },
            )),
            None => None,
        };
        if lifts_raw && camera.is_none() {
            bail!(
                "model `{}` lifts the raw view: it needs the camera's calibration file",
                config.name
            );
        }
        let lifted = camera.as_ref().filter(|_| lifts_raw).map(|(_, c)| c);
        let tables = Tables::build(&config, lifted)
            .with_context(|| format!("projection tables of model `{}`", config.name))?;
        let views = Views::new(&config, false, camera.as_ref().map(|(p, c)| (*p, c)))?;
        let net = AnyNet::new(backend, &config, weights, &tables)?;
        let grid = GridInfo::of(&config, DEFAULT_FRAME_ID)?;
        Ok(Self { net, grid, views })
    }

    /// The model's configuration.
    pub fn config(&self) -> &ModelConfig {
        self.views.config()
    }

    /// Where the predictions' voxels are.
    pub fn grid(&self) -> &GridInfo {
        &self.grid
    }

    /// Names the frame of the predictions' grid (default [`DEFAULT_FRAME_ID`]).
    pub fn set_frame_id(&mut self, frame_id: &str) {
        self.grid.frame_id = frame_id.to_owned();
    }

    /// The backend it runs on: `cpu (Avx2)`, `vulkan (device name)`.
    pub fn backend(&self) -> String {
        self.net.describe()
    }

    /// One ER panorama (any size of the model's aspect ratio, within 1%: resized; another
    /// aspect is refused, never stretched). `name` labels errors (a file name, a topic).
    pub fn predict_er(
        &mut self,
        panorama: &RgbImage,
        name: &str,
        probabilities: bool,
    ) -> Result<Prediction> {
        let views = self.views.config().views();
        if !views.contains(&ViewName::Er) || views.contains(&ViewName::Raw) {
            bail!(
                "model `{}` does not take an ER panorama alone: use predict_raw",
                self.views.config().name
            );
        }
        let (er, _) = self
            .views
            .prepare(Some((Path::new(name), panorama.clone())), None)?;
        self.run(er.as_ref(), None, probabilities)
    }

    /// One raw frame of the calibrated camera (of the calibration's size): the ER strip is
    /// unwarped from it when the model lifts one, the raw view resized to the model's.
    pub fn predict_raw(
        &mut self,
        frame: &RgbImage,
        name: &str,
        probabilities: bool,
    ) -> Result<Prediction> {
        if self.views.calib().is_none() {
            bail!(
                "model `{}` was opened without a calibration: it takes ER panoramas (predict_er)",
                self.views.config().name
            );
        }
        let (er, raw) = self
            .views
            .prepare(None, Some((Path::new(name), frame.clone())))?;
        self.run(er.as_ref(), raw.as_ref(), probabilities)
    }

    fn run(
        &mut self,
        er: Option<&RgbImage>,
        raw: Option<&RgbImage>,
        probabilities: bool,
    ) -> Result<Prediction> {
        let er_in = er
            .map(|i| input_of(self.views.config(), i))
            .unwrap_or_default();
        let raw_in = raw.map(|i| input_of(self.views.config(), i));
        let (labels, times) = self.net.run_timed(&er_in, raw_in.as_deref())?;
        let labels =
            LabelVolume::from_vec(self.grid.dims, labels).context("network output size")?;
        let probabilities = if probabilities {
            let mut p = self.net.logits()?;
            softmax_in_place(&mut p, self.grid.classes.len());
            Some(p)
        } else {
            None
        };
        Ok(Prediction {
            labels,
            probabilities,
            times,
        })
    }
}
