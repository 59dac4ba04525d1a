//! The network on a chosen backend: backend selection (`cpu`, `vulkan`, `auto`), the shipped
//! models and the choice between them and model folders, and input preparation (the ER
//! aspect check, resizing to the configuration's size, ImageNet normalisation).

use std::path::Path;

use anyhow::{Context, Result, bail};
use image::RgbImage;
use image::imageops::{self, FilterType};
use model::{
    ModelConfig, Network, OpTime, RawMount, Seam, StageTimes, Tables, Weights, Workspace,
    normalise_rgb,
};

/// Which backend runs the network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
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

/// The shipped models (none without the `shipped-models` feature).
#[cfg(feature = "shipped-models")]
pub const SHIPPED_MODELS: &[ShippedModel] = &[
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

/// The shipped models (none without the `shipped-models` feature).
#[cfg(not(feature = "shipped-models"))]
pub const SHIPPED_MODELS: &[ShippedModel] = &[];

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
    SHIPPED_MODELS
        .iter()
        .map(|m| m.name)
        .collect::<Vec<_>>()
        .join(", ")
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
    for shipped in SHIPPED_MODELS {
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

/// The network assembled on one backend.
pub enum AnyNet {
    /// On the CPU backend.
    Cpu(Box<Network<cpu::Cpu>>),
    /// On the Vulkan backend.
    Vulkan(Box<Network<gpu_vk::Vulkan>>),
}

/// `$body` with `$n` bound to the network of whichever backend `$net` holds.
macro_rules! on_net {
    ($net:expr, $n:ident => $body:expr) => {
        match $net {
            AnyNet::Cpu($n) => $body,
            AnyNet::Vulkan($n) => $body,
        }
    };
}

/// [`on_net!`] for running frames: a CPU network runs inside its backend's thread pool
/// (`cpu::Cpu::thread_pool`), so its ops do not each wake the calling thread.
macro_rules! on_net_in_pool {
    ($net:expr, $n:ident => $body:expr) => {
        match $net {
            AnyNet::Cpu($n) => {
                let pool = $n.backend().thread_pool();
                pool.install(|| $body)
            }
            AnyNet::Vulkan($n) => $body,
        }
    };
}

fn build<B: Seam>(
    b: B,
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
) -> Result<Box<Network<B>>> {
    Ok(Box::new(Network::new(b, config, weights, tables)?))
}

/// The `--max-memory` limit of this process, once set ([`set_max_memory`]).
static MAX_MEMORY: std::sync::OnceLock<u64> = std::sync::OnceLock::new();

/// Sets the most bytes a network's buffers may take in this process (`--max-memory`); the
/// first call wins. Without it the limit is the machine's physical memory.
pub fn set_max_memory(bytes: u64) {
    let _ = MAX_MEMORY.set(bytes);
}

/// The memory limit a network is checked against before it is built: `--max-memory`, else the
/// machine's physical memory (`MemTotal` of `/proc/meminfo`), else none.
pub fn max_memory() -> Option<u64> {
    MAX_MEMORY.get().copied().or_else(|| {
        let info = std::fs::read_to_string("/proc/meminfo").ok()?;
        let line = info.lines().find(|l| l.starts_with("MemTotal:"))?;
        let kib: u64 = line["MemTotal:".len()..]
            .trim()
            .strip_suffix("kB")?
            .trim()
            .parse()
            .ok()?;
        kib.checked_mul(1024)
    })
}

/// `SIZE` of `--max-memory`: bytes, or a number with a binary suffix `K`, `M`, `G` or `T`
/// (`512M`, `1.5G`; `KiB`, `MB`-style spellings are read the same way).
pub fn parse_bytes(text: &str) -> Result<u64> {
    let not_a_size =
        || anyhow::anyhow!("{text:?} is not a size (bytes, or a number with K, M, G or T)");
    let t = text.trim();
    let digits = t.trim_end_matches(|c: char| c.is_ascii_alphabetic());
    let unit = t[digits.len()..].to_ascii_uppercase();
    let scale: u64 = match unit.trim_end_matches('B').trim_end_matches('I') {
        "" => 1,
        "K" => 1 << 10,
        "M" => 1 << 20,
        "G" => 1 << 30,
        "T" => 1 << 40,
        _ => return Err(not_a_size()),
    };
    let v: f64 = digits
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite() && *v > 0.0)
        .ok_or_else(not_a_size)?;
    let bytes = v * scale as f64;
    if bytes >= u64::MAX as f64 {
        bail!("{text:?} is too large a size");
    }
    Ok(bytes as u64)
}

/// Refuses a network whose planned buffers ([`Workspace::plan`]: the weights and tables as
/// uploaded, and every activation) exceed [`max_memory`], before anything is allocated.
fn check_memory(config: &ModelConfig, weights: &Weights, tables: &Tables) -> Result<()> {
    let Some(limit) = max_memory() else {
        return Ok(());
    };
    let plan = Workspace::plan(config, weights, tables)?;
    let mib = |b: u64| b as f64 / f64::from(1 << 20);
    if plan.total() as u64 > limit {
        bail!(
            "config `{}` needs {:.1} MiB of network buffers ({:.1} weights and tables, {:.1} \
             activations), more than the memory limit of {:.1} MiB (--max-memory)",
            config.name,
            mib(plan.total() as u64),
            mib(plan.constants as u64),
            mib(plan.activations as u64),
            mib(limit)
        );
    }
    Ok(())
}

impl AnyNet {
    /// The network on the backend `which` asks for. `auto` takes Vulkan only on a discrete or
    /// integrated GPU (a software rasteriser is slower than the CPU backend) and otherwise the
    /// CPU backend; an explicit `vulkan` without a device is an error naming the reason. A
    /// network whose buffers exceed [`max_memory`] is refused before it is built.
    pub fn new(
        which: BackendArg,
        config: &ModelConfig,
        weights: &Weights,
        tables: &Tables,
    ) -> Result<Self> {
        check_memory(config, weights, tables)?;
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
            Ok(Self::Cpu(build(b, config, weights, tables)?))
        };
        match which {
            BackendArg::Cpu => cpu(),
            BackendArg::Vulkan | BackendArg::Auto => match vulkan(which == BackendArg::Vulkan)? {
                Some(v) => Ok(Self::Vulkan(build(v, config, weights, tables)?)),
                None => cpu(),
            },
        }
    }

    /// Whether it runs on a hardware (discrete or integrated) GPU.
    pub fn on_gpu(&self) -> bool {
        use gpu_vk::DeviceKind::{Discrete, Integrated};
        matches!(self, Self::Vulkan(n) if matches!(n.backend().gpu().info().kind, Discrete | Integrated))
    }

    /// `cpu (ISA)` or `vulkan (device name)`, `vulkan (device name, f16 storage)`.
    pub fn describe(&self) -> String {
        match self {
            Self::Cpu(n) => format!("cpu ({:?})", n.backend().isa()),
            Self::Vulkan(n) => {
                let b = n.backend();
                let f16 = if b.storage() == gpu_vk::Storage::F16 {
                    ", f16 storage"
                } else {
                    ""
                };
                format!("vulkan ({}{f16})", b.gpu().info().name)
            }
        }
    }

    /// The same network rebuilt on its own backend with other `tables` of the same
    /// configuration (per-frame calibration noise): the backend is kept, and the memory plan,
    /// which depends only on the shapes, is not made again.
    pub fn with_tables(
        self,
        config: &ModelConfig,
        weights: &Weights,
        tables: &Tables,
    ) -> Result<Self> {
        Ok(match self {
            Self::Cpu(n) => Self::Cpu(build(n.into_backend(), config, weights, tables)?),
            Self::Vulkan(n) => Self::Vulkan(build(n.into_backend(), config, weights, tables)?),
        })
    }

    /// Runs one frame: normalised `er` `[H, W, 3]` (and `raw`) -> labels `[X, Y, Z]`.
    pub fn run(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<Vec<u8>> {
        Ok(on_net_in_pool!(self, n => n.run(er, raw))?)
    }

    /// The logits of the last frame, `[X, Y, Z, n_classes]` channels last.
    pub fn logits(&mut self) -> Result<Vec<f32>> {
        Ok(on_net!(self, n => n.logits()?))
    }

    /// The bytes of the network's buffers.
    pub fn workspace(&self) -> Workspace {
        on_net!(self, n => n.workspace())
    }

    /// The FLOPs and compulsory bytes of one frame per stage ([`model::Work`]).
    pub fn work(&self) -> model::Work {
        on_net!(self, n => n.work())
    }

    /// [`Network::op_profile`]: the mean time of each op per stage over `frames` frames.
    pub fn op_profile(
        &mut self,
        er: &[f32],
        raw: Option<&[f32]>,
        frames: usize,
    ) -> Result<Vec<OpTime>> {
        Ok(on_net_in_pool!(self, n => n.op_profile(er, raw, frames))?)
    }

    /// [`AnyNet::run`] with the Table 10 stage breakdown.
    pub fn run_timed(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<(Vec<u8>, StageTimes)> {
        Ok(on_net_in_pool!(self, n => n.run_timed(er, raw))?)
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

/// The largest relative difference `|(w / h) / (W / H) - 1|` between an ER image's aspect
/// ratio and the model's ER view that is resized rather than refused: 1%.
pub const ASPECT_TOLERANCE: f64 = 0.01;

/// `w:h` in lowest terms (`384x64` -> `6:1`).
fn ratio(w: u32, h: u32) -> String {
    let gcd = |mut a: u32, mut b: u32| {
        while b != 0 {
            (a, b) = (b, a % b);
        }
        a.max(1)
    };
    let g = gcd(w, h);
    format!("{}:{}", w / g, h / g)
}

/// What ER image `config` takes and how to make one: a full-sphere panorama, or for a
/// band-limited view the `oneocc unwarp` line (or `--raw --calib`, which computes it).
fn er_fit_hint(config: &ModelConfig) -> String {
    let (w, h) = (config.er.width, config.er.height);
    let [e0, e1] = config.er.elevation_deg;
    let aspect = format!(
        "{} (another size within {}% of that aspect is resized)",
        ratio(w, h),
        ASPECT_TOLERANCE * 100.0
    );
    if e0 <= -90.0 && e1 >= 90.0 {
        return format!(
            "a full-sphere equirectangular panorama (azimuth -180..180, elevation -90..90 deg) of {w}x{h}, {aspect}; for a PAL camera pass --raw ANNULUS.png --calib calib_results.txt (model `{TINY_QUADOCC}`)"
        );
    }
    let mount = match config.raw_mount {
        RawMount::Up => "up",
        RawMount::Forward => "forward",
    };
    format!(
        "an ER strip over elevation {e0}..{e1} deg of {w}x{h}, {aspect}: make it with `oneocc unwarp --calib calib_results.txt --in RAW.png --out ER.png --width {w} --height {h} --el-min {e0} --el-max {e1} --mount {mount}`, or pass --raw RAW.png --calib calib_results.txt instead of --er"
    )
}

/// Refuses an ER image (`path`, `[w, h]`) whose aspect ratio is not `config`'s ER view's
/// within [`ASPECT_TOLERANCE`]: it covers another field of view, and stretching it would put
/// its pixels on the wrong rays.
pub fn check_er_aspect(path: &Path, size: [u32; 2], config: &ModelConfig) -> Result<()> {
    let [w, h] = size;
    let found = f64::from(w) / f64::from(h.max(1));
    let want = f64::from(config.er.width) / f64::from(config.er.height);
    if (found / want - 1.0).abs() <= ASPECT_TOLERANCE {
        return Ok(());
    }
    bail!(
        "{}: {w}x{h} ({}) does not fit model `{}`: it takes {}",
        path.display(),
        ratio(w, h),
        config.name,
        er_fit_hint(config)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_read_with_binary_suffixes_and_refuse_the_rest() {
        assert_eq!(parse_bytes("4096").unwrap(), 4096);
        assert_eq!(parse_bytes("512M").unwrap(), 512 << 20);
        assert_eq!(parse_bytes("1.5G").unwrap(), 3 << 29);
        assert_eq!(parse_bytes("2GiB").unwrap(), 2 << 30);
        assert_eq!(parse_bytes("8k").unwrap(), 8 << 10);
        for bad in ["", "G", "-1G", "0", "1X", "nanM", "1e30T", "12 apples"] {
            assert!(parse_bytes(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    #[cfg(target_os = "linux")]
    fn the_machine_limit_is_its_physical_memory() {
        // On Linux the default is MemTotal: more than a MiB, less than an exabyte.
        let b = max_memory().expect("MemTotal of /proc/meminfo");
        assert!(b > 1 << 20 && b < 1 << 60, "{b}");
    }
}
