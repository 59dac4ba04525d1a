//! The network on a chosen backend, for `predict`, `bench` and `demo`: backend selection
//! (`cpu`, `vulkan`, `auto`), the shipped default weights, and input preparation (resize to the
//! configuration's size, ImageNet normalisation; `docs/network.md` section 2).

use std::path::Path;

use anyhow::{Context, Result, bail};
use clap::ValueEnum;
use image::RgbImage;
use image::imageops::{self, FilterType};
use model::{ModelConfig, NetBackend, Network, StageTimes, Tables, Weights, normalise_rgb};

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

/// The configuration and weights that ship with the tool (`models/tiny/`): what `predict` and
/// `demo` use when no `--weights` is given.
pub const SHIPPED_CONFIG: &str = include_str!("../../../models/tiny/config.json");
/// The shipped weights (safetensors).
pub const SHIPPED_WEIGHTS: &[u8] = include_bytes!("../../../models/tiny/weights.safetensors");

/// The configuration named by `arg` (a file or a preset name), or the shipped one.
pub fn load_config(arg: Option<&str>) -> Result<ModelConfig> {
    match arg {
        Some(a) => Ok(ModelConfig::from_arg(a)?),
        None => Ok(ModelConfig::from_json(
            SHIPPED_CONFIG,
            "models/tiny/config.json",
        )?),
    }
}

/// The weights at `path`, or the shipped ones when `path` is `None` (then `config` must be the
/// shipped configuration).
pub fn load_weights(path: Option<&Path>, config: &ModelConfig) -> Result<Weights> {
    match path {
        Some(p) => Ok(Weights::load(p, config)?),
        None => {
            let shipped = ModelConfig::from_json(SHIPPED_CONFIG, "models/tiny/config.json")?;
            if &shipped != config {
                bail!(
                    "config `{}` has no shipped weights: pass --weights FILE (the shipped model is `{}`)",
                    config.name,
                    shipped.name
                );
            }
            Ok(Weights::from_bytes(
                SHIPPED_WEIGHTS,
                "models/tiny/weights.safetensors",
                config,
            )?)
        }
    }
}

/// `img` at `size` (`[W, H]`), resized with a triangle filter when it is another size (the
/// PyTorch side's PIL bilinear); `warned` makes the warning appear once per run.
pub fn fit_image(img: RgbImage, size: [u32; 2], what: &Path, warned: &mut bool) -> RgbImage {
    let [w, h] = size;
    if img.dimensions() == (w, h) {
        return img;
    }
    if !*warned {
        eprintln!(
            "warning: {} is {}x{}, resized to the config's {w}x{h}",
            what.display(),
            img.width(),
            img.height()
        );
        *warned = true;
    }
    imageops::resize(&img, w, h, FilterType::Triangle)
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
