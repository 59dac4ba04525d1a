//! The network on a chosen backend, for `predict`, `bench` and `demo`: backend selection
//! (`cpu`, `vulkan`, `auto`), the shipped models and `--model` choice, and input preparation (resize to the
//! configuration's size, ImageNet normalisation; `docs/network.md` section 2).

use std::path::Path;

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use image::RgbImage;
use image::imageops::{self, FilterType};
use model::{
    ModelConfig, NetBackend, Network, StageTimes, Tables, Weights, Workspace, normalise_rgb,
};

/// Which backend runs the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum BackendArg {
    /// The pure-CPU SIMD backend.
    Cpu,
    /// The Vulkan backend (any device, lavapipe included).
    Vulkan,
    /// Vulkan on a hardware GPU when there is one, else the CPU backend.
    Auto,
}

/// A model that ships inside the binary (`models/NAME/`: `config.json`, `weights.safetensors`).
pub struct ShippedModel {
    /// Its name (`--model NAME`).
    pub name: &'static str,
    config: &'static str,
    weights: &'static [u8],
}

/// `tiny`: the H3O full-sphere ER model (the default for `--er`).
pub const TINY: &str = "tiny";
/// `tiny-quadocc`: the QuadOcc dual-projection model (the default for `--raw`).
pub const TINY_QUADOCC: &str = "tiny-quadocc";

/// The shipped models.
pub const SHIPPED_MODELS: [ShippedModel; 2] = [
    ShippedModel {
        name: TINY,
        config: include_str!("../models/tiny/config.json"),
        weights: include_bytes!("../models/tiny/weights.safetensors"),
    },
    ShippedModel {
        name: TINY_QUADOCC,
        config: include_str!("../models/tiny-quadocc/config.json"),
        weights: include_bytes!("../models/tiny-quadocc/weights.safetensors"),
    },
];

impl ShippedModel {
    /// The shipped model called `name`.
    pub fn named(name: &str) -> Option<&'static Self> {
        SHIPPED_MODELS.iter().find(|m| m.name == name)
    }

    /// Its configuration.
    pub fn config(&self) -> Result<ModelConfig> {
        let source = format!("models/{}/config.json", self.name);
        Ok(ModelConfig::from_json(self.config, &source)?)
    }

    /// Its weights, checked against `config`.
    pub fn weights(&self, config: &ModelConfig) -> Result<Weights> {
        let source = format!("models/{}/weights.safetensors", self.name);
        Ok(Weights::from_bytes(self.weights, &source, config)?)
    }
}

/// The shipped models' names, `a, b`.
pub fn shipped_names() -> String {
    SHIPPED_MODELS.map(|m| m.name).join(", ")
}

/// How a command names its network: `--model NAME|DIR`, or `--config FILE|PRESET` and
/// `--weights FILE` (each optional), falling back to the shipped model `default`.
#[derive(Clone, Copy, Debug)]
pub struct ModelChoice<'a> {
    /// `--model`: a shipped model's name or a folder with `config.json` and
    /// `weights.safetensors`.
    pub model: Option<&'a str>,
    /// `--config`.
    pub config: Option<&'a str>,
    /// `--weights`.
    pub weights: Option<&'a Path>,
    /// The shipped model used for what is not given.
    pub default: &'a str,
}

impl ModelChoice<'_> {
    /// The configuration and weights chosen ([`ModelChoice::config`],
    /// [`ModelChoice::weights`]).
    pub fn load(&self) -> Result<(ModelConfig, Weights)> {
        let config = self.config()?;
        let weights = self.weights(&config)?;
        Ok((config, weights))
    }

    /// The configuration chosen: the `--model`'s (a shipped name wins over a folder of that
    /// name; `./tiny` names the folder), else `--config`, else the default model's.
    pub fn config(&self) -> Result<ModelConfig> {
        match (self.model, self.config) {
            (Some(model), _) => match ShippedModel::named(model) {
                Some(shipped) => shipped.config(),
                None => Ok(ModelConfig::load(model_dir(model)?.join("config.json"))?),
            },
            (None, Some(arg)) => Ok(ModelConfig::from_arg(arg)?),
            (None, None) => ShippedModel::named(self.default)
                .expect("a shipped default")
                .config(),
        }
    }

    /// The weights of `config` chosen: the `--model`'s, else `--weights`, else the shipped
    /// weights of exactly this configuration.
    pub fn weights(&self, config: &ModelConfig) -> Result<Weights> {
        match (self.model, self.weights) {
            (Some(model), _) => match ShippedModel::named(model) {
                Some(shipped) => shipped.weights(config),
                None => Ok(Weights::load(
                    model_dir(model)?.join("weights.safetensors"),
                    config,
                )?),
            },
            (None, Some(path)) => Ok(Weights::load(path, config)?),
            (None, None) => shipped_weights_of(config),
        }
    }
}

/// The folder `--model DIR` names.
fn model_dir(model: &str) -> Result<&Path> {
    let dir = Path::new(model);
    if !dir.is_dir() {
        bail!(
            "--model {model}: neither a shipped model ({}) nor a folder with config.json and weights.safetensors",
            shipped_names()
        );
    }
    Ok(dir)
}

/// The shipped weights of `config`: those of the shipped model with exactly this
/// configuration.
fn shipped_weights_of(config: &ModelConfig) -> Result<Weights> {
    for shipped in &SHIPPED_MODELS {
        if shipped.config()? == *config {
            return shipped.weights(config);
        }
    }
    bail!(
        "config `{}` has no shipped weights: pass --weights FILE (the shipped models are {})",
        config.name,
        shipped_names()
    )
}

/// `img` at `size` (`[W, H]`), resized with a triangle filter (the PyTorch side's PIL
/// bilinear) when it is another size.
pub fn resized(img: RgbImage, size: [u32; 2]) -> RgbImage {
    let [w, h] = size;
    if img.dimensions() == (w, h) {
        return img;
    }
    imageops::resize(&img, w, h, FilterType::Triangle)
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
    resized(img, size)
}

/// The network assembled on one backend.
pub enum AnyNet {
    /// On the CPU backend.
    Cpu(Box<(cpu::Cpu, Network<cpu::Cpu>)>),
    /// On the Vulkan backend.
    Vulkan(Box<(gpu_vk::Vulkan, Network<gpu_vk::Vulkan>)>),
}

fn build<B: NetBackend>(
    mut b: B,
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
) -> Result<(B, Network<B>)> {
    let net = Network::new(&mut b, config, weights, tables)?;
    Ok((b, net))
}

impl AnyNet {
    /// The network on the backend `which` asks for. `auto` takes Vulkan only on a discrete or
    /// integrated GPU (a software rasteriser is slower than the CPU backend) and otherwise the
    /// CPU backend; an explicit `vulkan` without a device is an error naming the reason.
    pub fn new(
        which: BackendArg,
        config: &ModelConfig,
        weights: &Weights,
        tables: &Tables,
    ) -> Result<Self> {
        let vulkan = |strict: bool| -> Result<Option<gpu_vk::Vulkan>> {
            match gpu_vk::Vulkan::new() {
                Ok(v) => {
                    use gpu_vk::DeviceKind::{Discrete, Integrated};
                    let hw = matches!(v.gpu().info().kind, Discrete | Integrated);
                    Ok((strict || hw).then_some(v))
                }
                Err(e) if strict => Err(e).context("--backend vulkan: no usable Vulkan device"),
                Err(_) => Ok(None),
            }
        };
        let cpu = || -> Result<Self> {
            let b = cpu::Cpu::new().context("CPU backend")?;
            Ok(Self::Cpu(Box::new(build(b, config, weights, tables)?)))
        };
        match which {
            BackendArg::Cpu => cpu(),
            BackendArg::Vulkan | BackendArg::Auto => match vulkan(which == BackendArg::Vulkan)? {
                Some(v) => Ok(Self::Vulkan(Box::new(build(v, config, weights, tables)?))),
                None => cpu(),
            },
        }
    }

    /// Whether it runs on a hardware (discrete or integrated) GPU.
    pub fn on_gpu(&self) -> bool {
        use gpu_vk::DeviceKind::{Discrete, Integrated};
        matches!(self, Self::Vulkan(n) if matches!(n.0.gpu().info().kind, Discrete | Integrated))
    }

    /// `cpu` or `vulkan (device name)`.
    pub fn describe(&self) -> String {
        match self {
            Self::Cpu(n) => format!("cpu ({:?})", n.0.isa()),
            Self::Vulkan(n) => format!("vulkan ({})", n.0.gpu().info().name),
        }
    }

    /// Runs one frame: normalised `er` `[H, W, 3]` (and `raw`) -> labels `[X, Y, Z]`.
    pub fn run(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<Vec<u8>> {
        Ok(match self {
            Self::Cpu(n) => n.1.run(&mut n.0, er, raw)?,
            Self::Vulkan(n) => n.1.run(&mut n.0, er, raw)?,
        })
    }

    /// The logits of the last frame, `[X, Y, Z, n_classes]` channels last.
    pub fn logits(&mut self) -> Result<Vec<f32>> {
        Ok(match self {
            Self::Cpu(n) => n.1.logits(&mut n.0)?,
            Self::Vulkan(n) => n.1.logits(&mut n.0)?,
        })
    }

    /// The bytes of the network's buffers.
    pub fn workspace(&self) -> Workspace {
        match self {
            Self::Cpu(n) => n.1.workspace(),
            Self::Vulkan(n) => n.1.workspace(),
        }
    }

    /// [`AnyNet::run`] with the Table 10 stage breakdown.
    pub fn run_timed(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<(Vec<u8>, StageTimes)> {
        Ok(match self {
            Self::Cpu(n) => n.1.run_timed(&mut n.0, er, raw)?,
            Self::Vulkan(n) => n.1.run_timed(&mut n.0, er, raw)?,
        })
    }
}

/// The normalised network input of an RGB8 image under `config`'s exposure
/// (`docs/network.md` section 2).
pub fn input_of(config: &ModelConfig, img: &RgbImage) -> Vec<f32> {
    normalise_rgb(img.as_raw(), config.exposure)
}

/// The element-wise median of stage breakdowns (`times` non-empty).
pub fn median_times(times: &[StageTimes]) -> StageTimes {
    let med = |f: fn(&StageTimes) -> f64| {
        let mut v: Vec<f64> = times.iter().map(f).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    StageTimes {
        enc2d: med(|t| t.enc2d),
        lift2cart: med(|t| t.lift2cart),
        cart2polar: med(|t| t.cart2polar),
        decoder3d: med(|t| t.decoder3d),
        total: med(|t| t.total),
    }
}
