//! Safetensors weights: the expected `state_dict` keys and PyTorch shapes of a configuration
//! (`docs/network.md` section 3), loading with one error that lists every missing, unexpected
//! and mis-shaped tensor, BatchNorm folding and the conversion to the seam's layouts.
//!
//! Folding (eps `1e-5`): `w' = w * gamma / sqrt(var + eps)` per output channel,
//! `b' = beta - mean * gamma / sqrt(var + eps)` (+ the conv's own bias times the same scale).
//! Layouts: PyTorch NCHW / NCDHW weights `[Cout, Cin, K...]` become `[K..., Cin, Cout]`,
//! depthwise `[C, 1, K...]` become `[K..., C]`, 1x1 convs and linears `[Cin, Cout]`
//! (`tensor::layout`). Conventions: the crate docs'.

use std::collections::HashMap;
use std::path::Path;

use crate::config::{GridName, ModelConfig, ViewName};
use crate::error::{Error, Result};
use crate::tables::Owned;

/// BatchNorm epsilon of every BatchNorm of the network.
pub const BN_EPS: f32 = 1e-5;

/// Which part of the network a tensor belongs to (the rows of the parameter table).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Part {
    /// The 2D encoder (backbone, UNet decoder, output heads) of a view.
    Encoder(ViewName),
    /// GDC offsets.
    Gdc,
    /// Softmax scale fusion.
    ScaleFusion,
    /// Dual-projection fusion.
    Dual,
    /// Polar-to-Cartesian align and reduce.
    PolarToCart,
    /// DWLite3D (input projections, DW blocks, downsampling, upsampling).
    DwLite3d,
    /// AMoE-3D.
    Amoe,
    /// The segmentation head.
    Head,
    /// The auxiliary heads (training only).
    Aux,
}

/// One tensor of the `state_dict` a configuration expects.
#[derive(Clone, Debug, PartialEq)]
pub struct TensorSpec {
    /// The key.
    pub name: String,
    /// PyTorch shape.
    pub shape: Vec<usize>,
    /// Where it belongs.
    pub part: Part,
    /// A learnt parameter (`false`: BatchNorm running statistics).
    pub learnable: bool,
}

impl TensorSpec {
    /// Number of elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }
    /// Whether it has no element (never, for a valid configuration).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

struct Specs {
    out: Vec<TensorSpec>,
    part: Part,
}

impl Specs {
    fn push(&mut self, name: String, shape: &[usize], learnable: bool) {
        self.out.push(TensorSpec {
            name,
            shape: shape.to_vec(),
            part: self.part,
            learnable,
        });
    }
    fn param(&mut self, name: String, shape: &[usize]) {
        self.push(name, shape, true);
    }
    /// `{p}.weight [cout, cin, k...]` (+ `{p}.bias [cout]`).
    fn conv(&mut self, p: &str, cout: usize, cin: usize, k: &[usize], bias: bool) {
        let mut shape = vec![cout, cin];
        shape.extend_from_slice(k);
        self.param(format!("{p}.weight"), &shape);
        if bias {
            self.param(format!("{p}.bias"), &[cout]);
        }
    }
    fn bn(&mut self, p: &str, c: usize) {
        self.param(format!("{p}.weight"), &[c]);
        self.param(format!("{p}.bias"), &[c]);
        self.push(format!("{p}.running_mean"), &[c], false);
        self.push(format!("{p}.running_var"), &[c], false);
    }
    /// `DW(c)` or `Down(a, b)` of DWLite3D.
    fn dw3d(&mut self, p: &str, a: usize, b: usize) {
        self.conv(&format!("{p}.dw"), a, 1, &[3, 3, 3], false);
        self.bn(&format!("{p}.bn1"), a);
        self.conv(&format!("{p}.pw"), b, a, &[1, 1, 1], false);
        self.bn(&format!("{p}.bn2"), b);
    }
}

/// Every tensor `config` expects in a weights file, in module order, with its PyTorch shape
/// (`docs/network.md` section 3; aux heads included when `aux_heads`).
pub fn expected_tensors(config: &ModelConfig) -> Vec<TensorSpec> {
    let c = config.features;
    let s_count = config.scales.len();
    let one3 = [1, 1, 1];
    let mut sp = Specs {
        out: Vec::new(),
        part: Part::Gdc,
    };
    let blocks = config.blocks();
    let taps = config.taps();
    for v in config.views() {
        let e = format!("encoders.{}", v.as_str());
        sp.part = Part::Encoder(v);
        let enc = &config.encoder;
        sp.conv(&format!("{e}.stem.conv"), enc.stem, 3, &[3, 3], false);
        sp.bn(&format!("{e}.stem.bn"), enc.stem);
        for (b, bl) in blocks.iter().enumerate() {
            let p = format!("{e}.blocks.{b}");
            if bl.expand {
                sp.conv(&format!("{p}.expand.conv"), bl.ce, bl.cin, &[1, 1], false);
                sp.bn(&format!("{p}.expand.bn"), bl.ce);
            }
            sp.conv(&format!("{p}.dw.conv"), bl.ce, 1, &[bl.kernel; 2], false);
            sp.bn(&format!("{p}.dw.bn"), bl.ce);
            sp.conv(&format!("{p}.se.reduce"), bl.cs, bl.ce, &[1, 1], true);
            sp.conv(&format!("{p}.se.expand"), bl.ce, bl.cs, &[1, 1], true);
            sp.conv(&format!("{p}.project.conv"), bl.cout, bl.ce, &[1, 1], false);
            sp.bn(&format!("{p}.project.bn"), bl.cout);
        }
        let tc = taps.map_or([0; 3], |t| t.channels);
        let d = enc.decoder;
        for (i, (cout, cin)) in [(d[0], tc[2]), (d[1], d[0] + tc[1]), (d[2], d[1] + tc[0])]
            .into_iter()
            .enumerate()
        {
            sp.conv(&format!("{e}.decoder.{i}.conv"), cout, cin, &[3, 3], false);
            sp.bn(&format!("{e}.decoder.{i}.bn"), cout);
        }
        for (i, &s) in config.scales.iter().enumerate() {
            let ds = config.decoder_width(s);
            sp.param(format!("{e}.heads.{i}.norm.weight"), &[ds]);
            sp.param(format!("{e}.heads.{i}.norm.bias"), &[ds]);
            sp.conv(&format!("{e}.heads.{i}.proj"), c, ds, &[1, 1], true);
        }
    }
    if config.gdc {
        sp.part = Part::Gdc;
        for v in config.views() {
            for i in 0..s_count {
                sp.param(format!("gdc.{}.{i}.weight", v.as_str()), &[2, c]);
                sp.param(format!("gdc.{}.{i}.bias", v.as_str()), &[2]);
            }
        }
    }
    let levels = config.grid.levels as usize;
    if config.fusion == crate::config::Fusion::Softmax {
        sp.part = Part::ScaleFusion;
        for v in config.views() {
            for g in config.grids() {
                for l in 0..levels {
                    let p = format!("lift.{}.{}.{l}", v.as_str(), g.as_str());
                    sp.param(format!("{p}.weight"), &[s_count, c]);
                    sp.param(format!("{p}.bias"), &[s_count]);
                }
            }
        }
    }
    if config.views().len() == 2 {
        sp.part = Part::Dual;
        for g in config.grids() {
            for l in 0..levels {
                sp.conv(&format!("dual.{}.{l}", g.as_str()), c, 2 * c, &one3, true);
            }
        }
    }
    if config.grids().contains(&GridName::Polar) {
        sp.part = Part::PolarToCart;
        let bigrid = config.grids().len() == 2;
        for l in 0..levels {
            sp.conv(&format!("p2c.{l}.align"), c, c, &one3, true);
            if bigrid {
                sp.conv(&format!("p2c.{l}.reduce"), c, 2 * c, &one3, true);
            }
        }
    }
    let w = config.decoder3d;
    sp.part = Part::DwLite3d;
    for (l, &wl) in w.iter().enumerate() {
        sp.conv(&format!("decoder3d.in_proj.{l}"), wl, c, &one3, true);
    }
    for (l, &wl) in w.iter().enumerate() {
        sp.dw3d(&format!("decoder3d.enc.{l}"), wl, wl);
    }
    for l in 0..2 {
        sp.dw3d(&format!("decoder3d.down.{l}"), w[l], w[l + 1]);
    }
    for l in 0..2 {
        sp.conv(&format!("decoder3d.up.{l}"), w[l], w[l + 1], &one3, true);
    }
    for (l, &wl) in w.iter().enumerate().take(2) {
        sp.dw3d(&format!("decoder3d.dec.{l}"), wl, wl);
    }
    if let Some(a) = &config.amoe {
        sp.part = Part::Amoe;
        for (l, &wl) in w.iter().enumerate() {
            let p = format!("decoder3d.amoe.{l}");
            let h = config.cbam_hidden(l);
            let k = a.spatial_kernel;
            sp.conv(&format!("{p}.ca.fc1"), h, wl, &one3, true);
            sp.conv(&format!("{p}.ca.fc2"), wl, h, &one3, true);
            sp.conv(&format!("{p}.sa.conv"), 1, 2, &[k, k, k], true);
            sp.conv(&format!("{p}.gate"), a.experts, 1, &[3, 3, 3], true);
            for e in 0..a.experts {
                sp.conv(&format!("{p}.experts.{e}.fc1"), a.hidden, wl, &one3, true);
                sp.conv(&format!("{p}.experts.{e}.fc2"), wl, a.hidden, &one3, true);
            }
        }
    }
    let n = config.n_classes();
    sp.part = Part::Head;
    sp.conv("decoder3d.head", n, w[0], &one3, true);
    if config.aux_heads {
        sp.part = Part::Aux;
        for (l, &wl) in w.iter().enumerate().skip(1) {
            sp.conv(&format!("decoder3d.aux.{l}"), n, wl, &one3, true);
        }
    }
    sp.out
}

/// The weights of one configuration, checked against [`expected_tensors`], in PyTorch layout
/// (`f32`); [`Weights`] hands them out folded and converted for the network.
#[derive(Clone, Debug, PartialEq)]
pub struct Weights {
    config: ModelConfig,
    tensors: HashMap<String, Vec<f32>>,
}

fn shape_str(s: &[usize]) -> String {
    let parts: Vec<String> = s.iter().map(ToString::to_string).collect();
    format!("[{}]", parts.join(", "))
}

/// The longest safetensors JSON header [`Weights::load`] reads (the shipped models' are 35 KB
/// and 54 KB).
pub const MAX_WEIGHTS_HEADER_BYTES: u64 = 16 << 20;

impl Weights {
    /// Reads `path` (safetensors, `f32`), checks it against `config` (see
    /// [`Weights::from_bytes`]); every error names the file.
    ///
    /// Size before read: the 8-byte header length and the JSON header first (at most
    /// [`MAX_WEIGHTS_HEADER_BYTES`]), then exactly the data bytes its tensors declare, and one
    /// more to see that the file ends there; a file longer or shorter than its header says is
    /// refused without reading the rest.
    pub fn load(path: impl AsRef<Path>, config: &ModelConfig) -> Result<Self> {
        use std::io::Read;
        let path = path.as_ref();
        let fail = |m: String| Error::weights(path.display(), m);
        let io = |e: std::io::Error| Error::read(path, e);
        let mut file = std::fs::File::open(path).map_err(io)?;
        let mut bytes = Vec::new();
        (&mut file).take(8).read_to_end(&mut bytes).map_err(io)?;
        let header = <[u8; 8]>::try_from(bytes.as_slice())
            .map(u64::from_le_bytes)
            .map_err(|_| {
                fail("not a safetensors file: shorter than its 8-byte header length".into())
            })?;
        if header > MAX_WEIGHTS_HEADER_BYTES {
            return Err(fail(format!(
                "not a safetensors file: the header claims {header} bytes, above the limit \
                 {MAX_WEIGHTS_HEADER_BYTES}"
            )));
        }
        (&mut file)
            .take(header)
            .read_to_end(&mut bytes)
            .map_err(io)?;
        // the data extent from the header alone (`SafeTensors::read_metadata` wants the whole
        // file, the very read this avoids); `from_bytes` validates the offsets afterwards
        let json: serde_json::Value = serde_json::from_slice(&bytes[8..])
            .map_err(|e| fail(format!("not a safetensors file: header: {e}")))?;
        let data = json
            .as_object()
            .into_iter()
            .flatten()
            .filter_map(|(_, t)| t.get("data_offsets")?.get(1)?.as_u64())
            .max()
            .unwrap_or(0);
        (&mut file)
            .take(data.saturating_add(1))
            .read_to_end(&mut bytes)
            .map_err(io)?;
        let found = bytes.len() as u64 - 8 - header;
        if found != data {
            return Err(fail(format!(
                "the header's tensors end at data byte {data} but the file holds {} \
                 (truncated or lying header)",
                if found > data {
                    "more".to_string()
                } else {
                    found.to_string()
                }
            )));
        }
        Self::from_bytes(&bytes, &path.display().to_string(), config)
    }

    /// Parses a safetensors buffer (`origin` names it in errors) and checks it against
    /// `config`: the `config` metadata, when present, must be the same configuration (up to
    /// its name); every expected tensor must be there with its shape and `f32`, finite, and a
    /// BatchNorm `running_var` non-negative; BatchNorm's `num_batches_tracked` is ignored. All
    /// misfits are reported in one error.
    pub fn from_bytes(bytes: &[u8], origin: &str, config: &ModelConfig) -> Result<Self> {
        let fail = |m: String| Error::weights(origin, m);
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| fail(format!("not a safetensors file: {e}")))?;
        if let Some(text) = meta.metadata().as_ref().and_then(|m| m.get("config")) {
            let theirs: ModelConfig = serde_json::from_str(text)
                .map_err(|e| fail(format!("the `config` metadata is not a valid config: {e}")))?;
            let diff = config_diff(&theirs, config);
            if !diff.is_empty() {
                return Err(fail(format!(
                    "weights were exported for config `{}`, which differs from `{}` in: {}",
                    theirs.name,
                    config.name,
                    diff.join(", ")
                )));
            }
        }
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| fail(format!("not a safetensors file: {e}")))?;
        let expected = expected_tensors(config);
        let mut missing = Vec::new();
        let mut misfit = Vec::new();
        let mut bad = Vec::new();
        let mut tensors = HashMap::new();
        for spec in &expected {
            let Ok(t) = st.tensor(&spec.name) else {
                missing.push(format!("{} {}", spec.name, shape_str(&spec.shape)));
                continue;
            };
            if t.shape() != spec.shape.as_slice() {
                misfit.push(format!(
                    "{} is {} instead of {}",
                    spec.name,
                    shape_str(t.shape()),
                    shape_str(&spec.shape)
                ));
            } else if t.dtype() != safetensors::Dtype::F32 {
                misfit.push(format!("{} is {:?} instead of F32", spec.name, t.dtype()));
            } else {
                let data: Vec<f32> = t
                    .data()
                    .chunks_exact(4)
                    .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                    .collect();
                if let Some(i) = data.iter().position(|v| !v.is_finite()) {
                    bad.push(format!("{} holds {} at element {i}", spec.name, data[i]));
                } else if let Some(i) = spec
                    .name
                    .ends_with(".running_var")
                    .then(|| data.iter().position(|&v| v < 0.0))
                    .flatten()
                {
                    bad.push(format!(
                        "{} holds the negative variance {} at element {i}",
                        spec.name, data[i]
                    ));
                }
                tensors.insert(spec.name.clone(), data);
            }
        }
        let known: std::collections::HashSet<&str> =
            expected.iter().map(|s| s.name.as_str()).collect();
        let mut unexpected: Vec<String> = st
            .names()
            .into_iter()
            .filter(|n| !known.contains(n) && !n.ends_with(".num_batches_tracked"))
            .map(String::from)
            .collect();
        unexpected.sort();
        if missing.is_empty() && misfit.is_empty() && bad.is_empty() && unexpected.is_empty() {
            return Ok(Self {
                config: config.clone(),
                tensors,
            });
        }
        let mut parts = Vec::new();
        for (what, list) in [
            ("missing", &missing),
            ("unexpected", &unexpected),
            ("mis-shaped", &misfit),
            ("with bad values", &bad),
        ] {
            if !list.is_empty() {
                parts.push(format!("{} {what} ({})", list.len(), list.join(", ")));
            }
        }
        Err(fail(format!(
            "weights do not fit config `{}`: {}",
            config.name,
            parts.join("; ")
        )))
    }

    /// Seeded random weights for `config` (benchmarks and tests): conv / linear weights
    /// uniform in `+-sqrt(3 / fan_in)` (unit gain), biases in `+-0.1`, BatchNorm / GroupNorm
    /// scales in `[0.5, 1.5]`, shifts and running means in `+-0.2`, running variances in
    /// `[0.5, 1.5]`.
    pub fn random(config: &ModelConfig, seed: u64) -> Self {
        let mut rng = lift::SplitMix64::new(seed);
        let mut uniform = move |lo: f64, hi: f64| lo + (hi - lo) * 0.5 * (rng.next_signed() + 1.0);
        let tensors = expected_tensors(config)
            .into_iter()
            .map(|spec| {
                let norm = [".bn", ".bn1", ".bn2", ".norm"]
                    .iter()
                    .any(|p| spec.name.contains(&format!("{p}.")));
                let (lo, hi) = if spec.name.ends_with("running_var") {
                    (0.5, 1.5)
                } else if spec.name.ends_with("running_mean") {
                    (-0.2, 0.2)
                } else if norm && spec.name.ends_with(".weight") {
                    (0.5, 1.5)
                } else if norm || spec.name.ends_with(".bias") {
                    (-0.1, 0.1)
                } else {
                    let fan_in: usize = spec.shape[1..].iter().product();
                    let a = (3.0 / fan_in.max(1) as f64).sqrt();
                    (-a, a)
                };
                let data = (0..spec.len()).map(|_| uniform(lo, hi) as f32).collect();
                (spec.name, data)
            })
            .collect();
        Self {
            config: config.clone(),
            tensors,
        }
    }

    /// The configuration the weights were checked against.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The same weights checked against `crop`, a FoV crop of their configuration
    /// ([`ModelConfig::crop_fov`]): no tensor depends on the ER image's width or azimuth
    /// band. A `crop` that differs in anything else is an error.
    pub fn for_crop(&self, crop: &ModelConfig) -> Result<Self> {
        let mut uncropped = crop.clone();
        uncropped.er.width = self.config.er.width;
        uncropped.er.azimuth_deg = self.config.er.azimuth_deg;
        if uncropped != self.config {
            return Err(Error::Weights {
                origin: None,
                problem: format!(
                    "config `{}` is not a FoV crop of `{}`, the weights' config",
                    crop.name, self.config.name
                ),
            });
        }
        Ok(Self {
            config: crop.clone(),
            tensors: self.tensors.clone(),
        })
    }

    /// The weights as a safetensors file (PyTorch layout, metadata `config` = the
    /// configuration's JSON), as the PyTorch exporter writes it.
    pub fn to_safetensors(&self) -> Result<Vec<u8>> {
        let tensors: Vec<(String, Owned)> = expected_tensors(&self.config)
            .into_iter()
            .filter_map(|spec| {
                let data = self.tensors.get(&spec.name)?;
                let bytes = data.iter().flat_map(|v| v.to_le_bytes()).collect();
                Some((
                    spec.name,
                    Owned::new(safetensors::Dtype::F32, spec.shape, bytes),
                ))
            })
            .collect();
        let meta = HashMap::from([("config".to_string(), self.config.to_json())]);
        safetensors::serialize(tensors, Some(meta)).map_err(|e| Error::Weights {
            origin: None,
            problem: format!("cannot serialise the weights: {e}"),
        })
    }

    /// The tensor `name` in PyTorch layout.
    pub fn get(&self, name: &str) -> Result<&[f32]> {
        self.tensors
            .get(name)
            .map(Vec::as_slice)
            .ok_or_else(|| Error::MissingTensor {
                name: name.to_string(),
            })
    }

    /// Conv `{conv}.weight` (`cout` output channels, PyTorch layout) with BatchNorm `{bn}`
    /// folded in: `(w * scale[o], shift)` with `scale = gamma / sqrt(var + eps)`,
    /// `shift = beta - mean * scale` (`nn2d::fold_batch_norm`).
    pub fn conv_bn(&self, conv: &str, bn: &str, cout: usize) -> Result<(Vec<f32>, Vec<f32>)> {
        let w = self.get(&format!("{conv}.weight"))?;
        let (scale, shift) = nn2d::fold_batch_norm(
            self.get(&format!("{bn}.weight"))?,
            self.get(&format!("{bn}.bias"))?,
            self.get(&format!("{bn}.running_mean"))?,
            self.get(&format!("{bn}.running_var"))?,
            BN_EPS,
        );
        let per = w.len() / cout.max(1);
        let folded = w
            .chunks(per.max(1))
            .zip(&scale)
            .flat_map(|(row, &s)| row.iter().map(move |&x| x * s))
            .collect();
        Ok((folded, shift))
    }
}

/// The top-level keys in which two configurations differ (`name` excluded: it does not change
/// the network).
fn config_diff(a: &ModelConfig, b: &ModelConfig) -> Vec<String> {
    let (Ok(serde_json::Value::Object(a)), Ok(serde_json::Value::Object(b))) =
        (serde_json::to_value(a), serde_json::to_value(b))
    else {
        return vec!["(unserialisable)".into()];
    };
    a.iter()
        .filter(|(k, v)| k.as_str() != "name" && b.get(k.as_str()) != Some(v))
        .map(|(k, _)| k.clone())
        .collect()
}
