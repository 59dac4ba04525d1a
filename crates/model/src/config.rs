//! The network configuration: exactly the JSON schema of `docs/network.md` section 1, read by
//! both the PyTorch reference and this crate (unknown keys are errors on both sides).
//!
//! Conventions (grid frame X forward, Y left, Z up; metres; ER images cover a
//! full azimuth turn and an elevation band).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The presets shipped in `configs/`: `(name, JSON text)`.
const PRESETS: [(&str, &str); 3] = [
    ("tiny", include_str!("../configs/tiny.json")),
    ("paper-h3o", include_str!("../configs/paper-h3o.json")),
    (
        "paper-quadocc",
        include_str!("../configs/paper-quadocc.json"),
    ),
];

/// The largest configuration file [`ModelConfig::load`] reads (the presets are about 2 KB).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The deepest feature scale of the 2D decoder: every image side must be a multiple of it.
pub const MAX_SCALE: u32 = 16;

/// Ceilings on the sizes a configuration may state, checked by [`ModelConfig::validate`] before
/// anything is derived from them. Far above every preset (the largest, `paper-quadocc`: a
/// 1280 x 384 strip, a 1024 x 1024 annulus, 64 features, 64 x 64 x 8 voxels), and low enough
/// that no product of them overflows; [`limits::ACTIVATION_BYTES`] bounds the memory they imply.
pub mod limits {
    /// Image side, pixels (`er`, `raw`).
    pub const IMAGE_SIDE: u32 = 8192;
    /// Any width: stem, stage channels, 2D decoder, `features`, `decoder3d`, AMoE hidden and
    /// reduction, `gn_groups`.
    pub const CHANNELS: usize = 4096;
    /// Encoder stages.
    pub const STAGES: usize = 32;
    /// Repeats of one stage.
    pub const REPEATS: usize = 64;
    /// MBConv expansion factor.
    pub const EXPAND: usize = 16;
    /// Kernel side (encoder stages, AMoE spatial attention).
    pub const KERNEL: usize = 31;
    /// AMoE experts.
    pub const EXPERTS: usize = 64;
    /// Bins along one polar axis (`rho_bins`, `phi_bins`).
    pub const POLAR_BINS: usize = 4096;
    /// Voxels of one level-0 grid (Cartesian or polar): 2^24, 512 times the presets' 64 x 64 x 8.
    pub const GRID_VOXELS: usize = 1 << 24;
    /// The largest single activation tensor the network would hold, f32 bytes (4 GiB):
    /// [`super::ModelConfig::largest_activation_bytes`].
    pub const ACTIVATION_BYTES: u64 = 1 << 32;
}

/// One OneOcc model (`docs/network.md` section 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// A name for logs and weight files.
    pub name: String,
    /// The class set: `h3o` (11 labels incl. empty) or `quadocc` (7).
    pub classes: Classes,
    /// The equirectangular panorama.
    pub er: ErConfig,
    /// The raw camera image (needs a calibration file); `null` when there is none (the key
    /// itself is required, like every key).
    #[serde(deserialize_with = "Option::deserialize")]
    pub raw: Option<RawConfig>,
    /// How the raw camera sits in the grid frame (`T_grid<-cam`).
    pub raw_mount: RawMount,
    /// The Cartesian grid of level 0.
    pub grid: GridConfig,
    /// The polar grid of level 0 (z bins = the Cartesian ones).
    pub polar: PolarConfig,
    /// The 2D encoder (EfficientNet MBConv stages and the UNet decoder).
    pub encoder: EncoderConfig,
    /// `C_feat` of every lifted volume.
    pub features: usize,
    /// Groups of the GroupNorm of every output head.
    pub gn_groups: usize,
    /// Feature scales lifted, a subset of `{4, 8, 16}` in any order (`{i}` of the key names).
    pub scales: Vec<u32>,
    /// How FLoSP samples a position.
    pub sampling: SamplingKind,
    /// How the scales are fused.
    pub fusion: Fusion,
    /// Whether the GDC offsets are learnt (`false`: zero).
    pub gdc: bool,
    /// Which grids are lifted.
    pub grid_type: GridType,
    /// Which views are lifted.
    pub projection: ProjectionKind,
    /// DWLite3D widths at levels 0, 1, 2.
    pub decoder3d: [usize; 3],
    /// AMoE-3D at each decoder level; `null` = identity (the key itself is required).
    #[serde(deserialize_with = "Option::deserialize")]
    pub amoe: Option<AmoeConfig>,
    /// Whether the (training-only) auxiliary heads exist in the weights.
    pub aux_heads: bool,
    /// The input's exposure normalisation (`docs/network.md` section 2). The one optional
    /// key: configurations written before it existed mean `fixed`.
    #[serde(default)]
    pub exposure: Exposure,
}

/// How an input image's brightness is normalised before the ImageNet standardisation.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Exposure {
    /// The image as it is.
    #[default]
    Fixed,
    /// One gain per image scales its mean luma to [`crate::AUTO_EXPOSURE_TARGET`]
    /// ([`crate::exposure_gain`]), as a camera's auto-exposure would.
    Auto,
}

/// The class set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Classes {
    /// Human360Occ: 11 labels including empty.
    H3o,
    /// QuadOcc: 7 labels including empty.
    Quadocc,
}

impl Classes {
    /// The class set of `voxel` (names, palette).
    pub fn set(self) -> &'static voxel::ClassSet {
        match self {
            Self::H3o => &voxel::H3O,
            Self::Quadocc => &voxel::QUADOCC,
        }
    }
}

/// The equirectangular view: `width x height` over `azimuth_deg` (the full turn unless a FoV
/// crop narrowed it) and `elevation_deg`. Column `u` grows with azimuth to the right of
/// forward (+X), row `v` downward from `el_max`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErConfig {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// `[el_min, el_max]`, degrees.
    pub elevation_deg: [f64; 2],
    /// `[az_min, az_max]`, degrees: `[-180, 180]` (omitted in JSON) for a panorama, a
    /// forward-centred band for an input cropped to a narrower field of view
    /// ([`ModelConfig::crop_fov`]).
    #[serde(default = "full_turn", skip_serializing_if = "is_full_turn")]
    pub azimuth_deg: [f64; 2],
}

fn full_turn() -> [f64; 2] {
    [-180.0, 180.0]
}

fn is_full_turn(az: &[f64; 2]) -> bool {
    *az == full_turn()
}

impl ErConfig {
    /// The ER camera of this view (radians inside).
    pub fn equirect(&self) -> Result<ocam::Equirect> {
        let [a0, a1] = self.azimuth_deg.map(f64::to_radians);
        let [e0, e1] = self.elevation_deg.map(f64::to_radians);
        ocam::Equirect::new(self.width, self.height, [a0, a1], [e0, e1])
            .map_err(|e| Error::config("er view", e.to_string()))
    }
}

/// The raw camera view's image size (the calibration file must have it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RawConfig {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// The raw camera's mount (`ocam::mount_up`, `ocam::mount_forward`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RawMount {
    /// Optical axis up, image top forward (a PAL on a legged robot).
    Up,
    /// Optical axis forward, image top up.
    Forward,
}

impl RawMount {
    /// `R_grid<-cam`.
    pub fn rotation(self) -> glam::DMat3 {
        match self {
            Self::Up => ocam::mount_up(),
            Self::Forward => ocam::mount_forward(),
        }
    }
}

/// The Cartesian grid: bounds in metres in the grid frame, voxel edge, pyramid levels.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// `[xmin, ymin, zmin]`, metres.
    pub min: [f64; 3],
    /// `[xmax, ymax, zmax]`, metres.
    pub max: [f64; 3],
    /// Voxel size, metres.
    pub voxel: f64,
    /// Number of levels (3: the decoder has three).
    pub levels: u32,
}

/// The polar grid's bins at level 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolarConfig {
    /// Radial bins.
    pub rho_bins: usize,
    /// Azimuth bins over `[-pi, pi)`.
    pub phi_bins: usize,
}

/// The 2D encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EncoderConfig {
    /// Stem width (3x3 stride-2 conv).
    pub stem: usize,
    /// MBConv stages, in order.
    pub stages: Vec<StageConfig>,
    /// Squeeze-excite ratio: `cs = max(1, floor(cin * se_ratio))`.
    pub se_ratio: f64,
    /// UNet decoder widths at scales 16, 8, 4.
    pub decoder: [usize; 3],
}

/// One EfficientNet MBConv stage.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageConfig {
    /// Expansion ratio (1: no expand conv).
    pub expand: usize,
    /// Depthwise kernel (odd).
    pub kernel: usize,
    /// Stride of the stage's first block (1 or 2).
    pub stride: usize,
    /// Output channels.
    pub channels: usize,
    /// Number of blocks.
    pub repeats: usize,
}

/// FLoSP sampling.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplingKind {
    /// Bilinear (OneOcc).
    Bilinear,
    /// Nearest pixel (MonoScene).
    Nearest,
}

/// Scale fusion.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Fusion {
    /// Learnt per-voxel softmax over the scales.
    Softmax,
    /// Plain sum (MonoScene).
    Sum,
}

/// Which grids are lifted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GridType {
    /// Cartesian only.
    Cartesian,
    /// Polar only (gathered into the Cartesian grid).
    Polar,
    /// Both, fused by the polar-to-Cartesian reduce.
    Bigrid,
}

/// Which views are lifted.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ProjectionKind {
    /// The equirectangular panorama.
    Er,
    /// The raw camera image.
    Raw,
    /// Both, fused by the dual 1x1x1 conv.
    Dual,
}

/// AMoE-3D.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AmoeConfig {
    /// Number of experts `K`.
    pub experts: usize,
    /// How the gate weighs the experts.
    pub gate: GateKind,
    /// Hidden width of each expert.
    pub hidden: usize,
    /// CBAM channel-MLP reduction: `h = max(1, c / reduction)`.
    pub reduction: usize,
    /// CBAM spatial kernel (odd).
    pub spatial_kernel: usize,
}

/// The AMoE gate.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum GateKind {
    /// Softmax of the gate conv of GradEnergy3D.
    Gradenergy,
    /// `1 / K` (the gate conv exists and is not read).
    Uniform,
    /// Softmax over the 2 largest gate logits.
    Topk,
}

/// A camera view of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ViewName {
    /// The equirectangular panorama (`er`).
    Er,
    /// The raw camera image (`raw`).
    Raw,
}

impl ViewName {
    /// The key name (`er`, `raw`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Er => "er",
            Self::Raw => "raw",
        }
    }
}

/// A lifting grid of the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum GridName {
    /// The Cartesian grid (`cart`).
    Cart,
    /// The polar grid (`polar`).
    Polar,
}

impl GridName {
    /// The key name (`cart`, `polar`).
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Cart => "cart",
            Self::Polar => "polar",
        }
    }
}

/// One MBConv block of the encoder, derived from the stages (`docs/network.md` section 3).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BlockSpec {
    /// Input channels.
    pub cin: usize,
    /// Expanded channels `cin * expand`.
    pub ce: usize,
    /// Squeeze-excite width `max(1, floor(cin * se_ratio))`.
    pub cs: usize,
    /// Output channels.
    pub cout: usize,
    /// Depthwise kernel.
    pub kernel: usize,
    /// Stride of the depthwise conv.
    pub stride: usize,
    /// Whether the block has the expand conv (`expand != 1`).
    pub expand: bool,
    /// Whether the block adds its input (stride 1 and `cin == cout`).
    pub residual: bool,
    /// Cumulative stride of the block's output (stem = 2).
    pub out_stride: usize,
}

/// The encoder's taps: the index of the last block whose cumulative stride is 4, 8, 16, and
/// the channels there.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Taps {
    /// Block index of `e4`, `e8`, `e16`.
    pub blocks: [usize; 3],
    /// Channels of `e4`, `e8`, `e16`.
    pub channels: [usize; 3],
}

impl ModelConfig {
    /// Parses a configuration from JSON text and validates it; `origin` names the source in
    /// errors (a file name, `preset tiny`).
    pub fn from_json(text: &str, origin: &str) -> Result<Self> {
        let cfg: Self = serde_json::from_str(text)
            .map_err(|e| Error::config(origin, format!("invalid config: {e}")))?;
        cfg.validate()
            .map_err(|problem| Error::config(origin, problem))?;
        Ok(cfg)
    }

    /// Reads, parses and validates a configuration file (at most [`MAX_CONFIG_BYTES`]); errors
    /// name the file and the problem.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        use std::io::Read;
        let path = path.as_ref();
        let mut text = String::new();
        std::fs::File::open(path)
            .and_then(|f| f.take(MAX_CONFIG_BYTES + 1).read_to_string(&mut text))
            .map_err(|e| Error::read(path, e))?;
        if text.len() as u64 > MAX_CONFIG_BYTES {
            return Err(Error::config(
                path.display(),
                format!("larger than the limit of {MAX_CONFIG_BYTES} bytes for a config"),
            ));
        }
        Self::from_json(&text, &path.display().to_string())
    }

    /// The shipped preset `name` (`tiny`, `paper-h3o`, `paper-quadocc`).
    pub fn preset(name: &str) -> Result<Self> {
        let (_, text) = PRESETS.iter().find(|(n, _)| *n == name).ok_or_else(|| {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            Error::Config {
                origin: None,
                problem: format!("no preset `{name}` (presets: {})", names.join(", ")),
            }
        })?;
        Self::from_json(text, &format!("preset `{name}`"))
    }

    /// [`ModelConfig::preset`] when `arg` names a preset, else [`ModelConfig::load`] of the
    /// file `arg` (what a `--config FILE|PRESET` flag takes).
    pub fn from_arg(arg: &str) -> Result<Self> {
        if PRESETS.iter().any(|(n, _)| *n == arg) {
            return Self::preset(arg);
        }
        let path = Path::new(arg);
        if !path.exists() && path.extension().is_none() && path.components().count() == 1 {
            return Err(Error::Config {
                origin: None,
                problem: format!(
                    "`{arg}` is neither a preset ({}) nor a file",
                    Self::preset_names().join(", ")
                ),
            });
        }
        Self::load(path)
    }

    /// The names of the shipped presets.
    pub fn preset_names() -> [&'static str; 3] {
        PRESETS.map(|(n, _)| n)
    }

    /// The configuration as pretty JSON (the schema of [`ModelConfig::from_json`]).
    pub fn to_json(&self) -> String {
        // A struct of plain fields always serialises.
        serde_json::to_string_pretty(self).unwrap_or_default()
    }

    /// Number of labels including empty.
    pub fn n_classes(&self) -> usize {
        self.classes.set().len()
    }

    /// The views lifted, in key order (`er` before `raw`).
    pub fn views(&self) -> Vec<ViewName> {
        match self.projection {
            ProjectionKind::Er => vec![ViewName::Er],
            ProjectionKind::Raw => vec![ViewName::Raw],
            ProjectionKind::Dual => vec![ViewName::Er, ViewName::Raw],
        }
    }

    /// The grids lifted (`cart` before `polar`).
    pub fn grids(&self) -> Vec<GridName> {
        match self.grid_type {
            GridType::Cartesian => vec![GridName::Cart],
            GridType::Polar => vec![GridName::Polar],
            GridType::Bigrid => vec![GridName::Cart, GridName::Polar],
        }
    }

    /// Image size `[width, height]` of `view` (`None`: a raw view without a `raw` entry).
    pub fn image_size(&self, view: ViewName) -> Option<[u32; 2]> {
        match view {
            ViewName::Er => Some([self.er.width, self.er.height]),
            ViewName::Raw => self.raw.as_ref().map(|r| [r.width, r.height]),
        }
    }

    /// This configuration with its ER input cropped to the forward-centred horizontal field
    /// of view `fov_deg` (supplementary Sec. 1.2: the network sees only those columns, the
    /// same weights), and the first panorama column the crop keeps: columns
    /// `first..first + er.width` of the full-size ER image are the cropped input. The crop
    /// must be a whole number of columns, centred on forward, whose width is a multiple of
    /// [`MAX_SCALE`].
    pub fn crop_fov(&self, fov_deg: f64) -> Result<(Self, u32)> {
        let fail = |m: String| Error::config(format!("--fov {fov_deg}"), m);
        let (crop, first) = self
            .er
            .equirect()?
            .crop_fov(fov_deg.to_radians())
            .map_err(|e| fail(e.to_string()))?;
        if crop.width() % MAX_SCALE != 0 {
            return Err(fail(format!(
                "the crop is {} of the {} columns of model `{}`, not a multiple of {MAX_SCALE}",
                crop.width(),
                self.er.width,
                self.name
            )));
        }
        let mut out = self.clone();
        if crop.is_full_turn() {
            return Ok((out, first));
        }
        out.er.width = crop.width();
        out.er.azimuth_deg = crop.azimuth_range().map(f64::to_degrees);
        Ok((out, first))
    }

    /// The Cartesian grid of level 0.
    pub fn cartesian_grid(&self) -> Result<voxel::CartesianGrid> {
        let g = &self.grid;
        voxel::CartesianGrid::new(g.min.into(), g.max.into(), g.voxel)
            .map_err(|e| Error::config("grid", e.to_string()))
    }

    /// The polar grid of level 0: `CylindricalGrid::new(rho_max, [zmin, zmin + Nz d],
    /// [rho_bins, phi_bins, Nz])` with `rho_max = max(|xmin|, |xmax|, |ymin|, |ymax|) sqrt 2`
    /// and the z bins of the Cartesian grid (`zmin + Nz d = zmax` when `d` divides the range).
    pub fn polar_grid(&self) -> Result<voxel::CylindricalGrid> {
        let cart = self.cartesian_grid()?;
        let g = &self.grid;
        let half = [g.min[0], g.max[0], g.min[1], g.max[1]]
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs()));
        let nz = cart.dims()[2];
        let z0 = g.min[2];
        voxel::CylindricalGrid::new(
            half * std::f64::consts::SQRT_2,
            [z0, z0 + nz as f64 * g.voxel],
            [self.polar.rho_bins, self.polar.phi_bins, nz],
        )
        .map_err(|e| Error::config("polar grid", e.to_string()))
    }

    /// The MBConv blocks of the encoder, in order (`b` of `blocks.{b}`).
    pub fn blocks(&self) -> Vec<BlockSpec> {
        let e = &self.encoder;
        let mut cin = e.stem;
        let mut stride = 2;
        let mut out = Vec::new();
        for st in &e.stages {
            for r in 0..st.repeats {
                let s = if r == 0 { st.stride } else { 1 };
                stride *= s;
                let ce = cin * st.expand;
                out.push(BlockSpec {
                    cin,
                    ce,
                    cs: ((cin as f64 * e.se_ratio).floor() as usize).max(1),
                    cout: st.channels,
                    kernel: st.kernel,
                    stride: s,
                    expand: st.expand != 1,
                    residual: s == 1 && cin == st.channels,
                    out_stride: stride,
                });
                cin = st.channels;
            }
        }
        out
    }

    /// The encoder taps `e4, e8, e16` (`None` where the stages do not reach one).
    pub fn taps(&self) -> Option<Taps> {
        let blocks = self.blocks();
        let mut taps = Taps {
            blocks: [0; 3],
            channels: [0; 3],
        };
        for (t, s) in [4, 8, 16].into_iter().enumerate() {
            let b = blocks.iter().rposition(|b| b.out_stride == s)?;
            taps.blocks[t] = b;
            taps.channels[t] = blocks[b].cout;
        }
        Some(taps)
    }

    /// UNet decoder width at feature scale `s` (`decoder[0]` at 16, `[1]` at 8, `[2]` at 4).
    pub fn decoder_width(&self, scale: u32) -> usize {
        match scale {
            16 => self.encoder.decoder[0],
            8 => self.encoder.decoder[1],
            _ => self.encoder.decoder[2],
        }
    }

    /// The CBAM hidden width at decoder level `l`: `max(1, c_l / reduction)`.
    pub fn cbam_hidden(&self, level: usize) -> usize {
        let r = self.amoe.as_ref().map_or(1, |a| a.reduction.max(1));
        (self.decoder3d[level] / r).max(1)
    }

    /// Checks everything the schema cannot: every size within [`limits`] (first, so nothing
    /// below overflows or allocates), image sides divisible by 16, the stages reach the
    /// taps 4 / 8 / 16 and go no deeper, 3 levels whose grids halve evenly, a `raw` entry for
    /// the raw / dual projections, GroupNorm groups dividing the head widths, odd kernels,
    /// positive widths. The error is the problem, without the file name.
    pub fn validate(&self) -> core::result::Result<(), String> {
        self.check_limits()?;
        let positive = |what: &str, v: usize| {
            if v == 0 {
                Err(format!("{what} must be positive"))
            } else {
                Ok(())
            }
        };
        let side = |what: &str, v: u32| {
            if v == 0 || !v.is_multiple_of(MAX_SCALE) {
                Err(format!(
                    "{what} {v} is not a positive multiple of {MAX_SCALE}"
                ))
            } else {
                Ok(())
            }
        };
        side("er.width", self.er.width)?;
        side("er.height", self.er.height)?;
        let [el0, el1] = self.er.elevation_deg;
        if !(el0.is_finite() && el1.is_finite() && -90.0 <= el0 && el0 < el1 && el1 <= 90.0) {
            return Err(format!(
                "er.elevation_deg [{el0}, {el1}] is not a band inside [-90, 90]"
            ));
        }
        let [az0, az1] = self.er.azimuth_deg;
        if !(az0.is_finite() && az1.is_finite() && -180.0 <= az0 && az0 < az1 && az1 <= 180.0) {
            return Err(format!(
                "er.azimuth_deg [{az0}, {az1}] is not a band inside [-180, 180]"
            ));
        }
        match (&self.raw, self.projection) {
            (Some(r), _) => {
                side("raw.width", r.width)?;
                side("raw.height", r.height)?;
            }
            (None, ProjectionKind::Raw | ProjectionKind::Dual) => {
                return Err(format!(
                    "projection `{}` needs a `raw` entry",
                    if self.projection == ProjectionKind::Raw {
                        "raw"
                    } else {
                        "dual"
                    }
                ));
            }
            (None, ProjectionKind::Er) => {}
        }
        if self.grid.levels != 3 {
            return Err(format!(
                "grid.levels is {}, must be 3 (the decoder has three levels)",
                self.grid.levels
            ));
        }
        let cart = self.cartesian_grid().map_err(|e| e.to_string())?;
        let quarter = |what: &str, dims: [usize; 3]| {
            if dims.iter().any(|&n| n % 4 != 0) {
                Err(format!(
                    "{what} dims {dims:?} do not halve twice (each must be a multiple of 4)"
                ))
            } else {
                Ok(())
            }
        };
        quarter("grid", cart.dims())?;
        if self.grid_type != GridType::Cartesian {
            let polar = self.polar_grid().map_err(|e| e.to_string())?;
            quarter("polar grid", polar.dims())?;
        }
        let e = &self.encoder;
        positive("encoder.stem", e.stem)?;
        if e.stages.is_empty() {
            return Err("encoder.stages is empty".into());
        }
        for (i, st) in e.stages.iter().enumerate() {
            let at = format!("encoder.stages[{i}]");
            positive(&format!("{at}.expand"), st.expand)?;
            positive(&format!("{at}.channels"), st.channels)?;
            positive(&format!("{at}.repeats"), st.repeats)?;
            if st.kernel % 2 == 0 {
                return Err(format!("{at}.kernel {} must be odd", st.kernel));
            }
            if !matches!(st.stride, 1 | 2) {
                return Err(format!("{at}.stride {} must be 1 or 2", st.stride));
            }
        }
        if !(e.se_ratio.is_finite() && e.se_ratio > 0.0) {
            return Err(format!("encoder.se_ratio {} must be positive", e.se_ratio));
        }
        let blocks = self.blocks();
        if let Some(b) = blocks.iter().position(|b| b.out_stride > 16) {
            return Err(format!(
                "encoder block {b} reaches stride {}; the deepest tap is 16",
                blocks[b].out_stride
            ));
        }
        if self.taps().is_none() {
            let reached: Vec<String> = blocks.iter().map(|b| b.out_stride.to_string()).collect();
            return Err(format!(
                "encoder stages must reach the taps 4, 8 and 16 (block strides: {})",
                reached.join(", ")
            ));
        }
        for (i, &d) in e.decoder.iter().enumerate() {
            positive(&format!("encoder.decoder[{i}]"), d)?;
        }
        positive("features", self.features)?;
        positive("gn_groups", self.gn_groups)?;
        if self.scales.is_empty() {
            return Err("scales is empty".into());
        }
        for (i, &s) in self.scales.iter().enumerate() {
            if !matches!(s, 4 | 8 | 16) {
                return Err(format!("scales[{i}] = {s} is not one of 4, 8, 16"));
            }
            if self.scales[..i].contains(&s) {
                return Err(format!("scale {s} is listed twice"));
            }
            let d = self.decoder_width(s);
            if !d.is_multiple_of(self.gn_groups) {
                return Err(format!(
                    "gn_groups {} does not divide the decoder width {d} at scale {s}",
                    self.gn_groups
                ));
            }
        }
        for (l, &c) in self.decoder3d.iter().enumerate() {
            positive(&format!("decoder3d[{l}]"), c)?;
        }
        if let Some(a) = &self.amoe {
            positive("amoe.experts", a.experts)?;
            positive("amoe.hidden", a.hidden)?;
            positive("amoe.reduction", a.reduction)?;
            if a.spatial_kernel % 2 == 0 {
                return Err(format!(
                    "amoe.spatial_kernel {} must be odd",
                    a.spatial_kernel
                ));
            }
            if a.gate == GateKind::Topk && a.experts < 2 {
                return Err(format!(
                    "amoe.gate `topk` routes to 2 experts but there are {}",
                    a.experts
                ));
            }
        }
        Ok(())
    }

    /// The sizes against [`limits`], each error naming the field, its value and the ceiling.
    fn check_limits(&self) -> core::result::Result<(), String> {
        fn within<T: PartialOrd + core::fmt::Display>(
            what: &str,
            v: T,
            max: T,
        ) -> core::result::Result<(), String> {
            if v > max {
                Err(format!("{what} = {v} exceeds the limit {max}"))
            } else {
                Ok(())
            }
        }
        use limits::*;
        within("er.width", self.er.width, IMAGE_SIDE)?;
        within("er.height", self.er.height, IMAGE_SIDE)?;
        if let Some(r) = &self.raw {
            within("raw.width", r.width, IMAGE_SIDE)?;
            within("raw.height", r.height, IMAGE_SIDE)?;
        }
        let e = &self.encoder;
        within("encoder.stem", e.stem, CHANNELS)?;
        within("encoder.stages (count)", e.stages.len(), STAGES)?;
        for (i, st) in e.stages.iter().enumerate() {
            let at = format!("encoder.stages[{i}]");
            within(&format!("{at}.expand"), st.expand, EXPAND)?;
            within(&format!("{at}.kernel"), st.kernel, KERNEL)?;
            within(&format!("{at}.channels"), st.channels, CHANNELS)?;
            within(&format!("{at}.repeats"), st.repeats, REPEATS)?;
        }
        if e.se_ratio > 1.0 {
            return Err(format!(
                "encoder.se_ratio = {:?} exceeds the limit 1",
                e.se_ratio
            ));
        }
        for (i, &d) in e.decoder.iter().enumerate() {
            within(&format!("encoder.decoder[{i}]"), d, CHANNELS)?;
        }
        within("features", self.features, CHANNELS)?;
        within("gn_groups", self.gn_groups, CHANNELS)?;
        for (l, &c) in self.decoder3d.iter().enumerate() {
            within(&format!("decoder3d[{l}]"), c, CHANNELS)?;
        }
        if let Some(a) = &self.amoe {
            within("amoe.experts", a.experts, EXPERTS)?;
            within("amoe.hidden", a.hidden, CHANNELS)?;
            within("amoe.reduction", a.reduction, CHANNELS)?;
            within("amoe.spatial_kernel", a.spatial_kernel, KERNEL)?;
        }
        within("polar.rho_bins", self.polar.rho_bins, POLAR_BINS)?;
        within("polar.phi_bins", self.polar.phi_bins, POLAR_BINS)?;
        // the grid's voxel count in f64, before the grid type derives integer dims from it
        let g = &self.grid;
        let mut voxels = 1.0f64;
        for a in 0..3 {
            let n = (g.max[a] - g.min[a]) / g.voxel;
            if n.is_finite() && n > 0.0 {
                voxels *= n.ceil();
            }
        }
        if voxels > GRID_VOXELS as f64 {
            return Err(format!(
                "grid {:?}..{:?} at voxel {} m has {voxels:.3e} voxels, above the limit {GRID_VOXELS}",
                g.min, g.max, g.voxel
            ));
        }
        let nz = ((g.max[2] - g.min[2]) / g.voxel).ceil().max(1.0);
        let polar = (self.polar.rho_bins * self.polar.phi_bins) as f64 * nz;
        if self.grid_type != GridType::Cartesian && polar > GRID_VOXELS as f64 {
            return Err(format!(
                "polar grid {} x {} x {nz} has {polar:.3e} voxels, above the limit {GRID_VOXELS}",
                self.polar.rho_bins, self.polar.phi_bins
            ));
        }
        let bytes = self.largest_activation_bytes(voxels.max(polar) as u64);
        if bytes > ACTIVATION_BYTES {
            return Err(format!(
                "the network's largest activation would be {bytes} bytes ({:.1} GiB), above the limit \
                 {ACTIVATION_BYTES} (4 GiB)",
                bytes as f64 / (1u64 << 30) as f64
            ));
        }
        Ok(())
    }

    /// An upper bound on the f32 bytes of the largest single activation: over each view, the
    /// stem output (`H/2 x W/2 x stem`), each MBConv block's expanded tensor at its input
    /// resolution (`H/s x W/s x cin expand`) and the 2D decoder at stride 4; over the 3D side,
    /// `voxels x` the widest of `features`, `decoder3d`, the AMoE hidden layer of all experts.
    /// Saturating arithmetic on values already within [`limits`].
    pub fn largest_activation_bytes(&self, voxels: u64) -> u64 {
        let mut views = vec![(u64::from(self.er.width), u64::from(self.er.height))];
        if let Some(r) = &self.raw {
            views.push((u64::from(r.width), u64::from(r.height)));
        }
        let e = &self.encoder;
        let mut widest_2d = 0u64;
        for (w, h) in views {
            let pixels = |stride: u64| (w / stride.max(1)).saturating_mul(h / stride.max(1));
            widest_2d = widest_2d.max(pixels(2).saturating_mul(e.stem as u64));
            let mut stride = 2u64;
            let mut cin = e.stem as u64;
            for st in &e.stages {
                for _ in 0..st.repeats {
                    let ce = cin.saturating_mul(st.expand as u64);
                    widest_2d = widest_2d.max(pixels(stride).saturating_mul(ce));
                    cin = st.channels as u64;
                }
                stride = stride.saturating_mul(st.stride as u64);
            }
            let d = e.decoder.iter().copied().max().unwrap_or(0) as u64;
            widest_2d = widest_2d.max(pixels(4).saturating_mul(d));
        }
        let hidden = self
            .amoe
            .as_ref()
            .map_or(0, |a| a.hidden.saturating_mul(a.experts)) as u64;
        let width_3d = [self.features as u64, hidden]
            .into_iter()
            .chain(self.decoder3d.iter().map(|&c| c as u64))
            .max()
            .unwrap_or(0);
        widest_2d
            .max(voxels.saturating_mul(width_3d))
            .saturating_mul(4)
    }
}
