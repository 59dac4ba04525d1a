//! The OneOcc graph (`docs/network.md` section 3), assembled once against the backend seam:
//! 2D encoders (MBConv backbone, UNet decoder, GroupNorm + 1x1 heads), GDC, FLoSP lifting
//! with scale fusion, dual projection, polar-to-Cartesian, DWLite3D with AMoE-3D, head and
//! argmax. Conventions: the crate docs' (channels last, `[H, W, C]` and `[X, Y, Z, C]`).

use std::time::Instant;

use decoder::flosp::{FlospParams, Sampling, ScaleReduce, mask_words};
use decoder::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams, Op,
    Routing, Seam,
};
use nn2d::{
    Activation, AddParams, ConcatConv, ConcatConvParams, Conv2dParams, DepthwiseConv2dParams,
    GlobalPoolParams, GroupNormParams, LinearParams, MbConv2dParams, PointwiseParams, PoolKind,
    SqueezeExciteProjectParams, UpsampleParams,
};
use tensor::layout::{
    conv_weight_from_torch, depthwise_weight_from_torch, linear_weight_from_torch,
};
use tensor::{Backend, Shape};

use crate::config::{
    Exposure, Fusion, GateKind, GridName, GridType, ModelConfig, SamplingKind, ViewName,
};
use crate::error::{Error, Result};
use crate::graph::{Builder, Graph, Id, Phase, Plan};
use crate::tables::Tables;
use crate::weights::Weights;

/// ImageNet mean of the input normalisation (RGB).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviation of the input normalisation (RGB).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The mean luma (of 255) that [`Exposure::Auto`] scales an image to.
pub const AUTO_EXPOSURE_TARGET: f64 = 110.0;
/// The range [`exposure_gain`] clamps its gain to.
pub const AUTO_EXPOSURE_GAIN_RANGE: [f64; 2] = [0.5, 16.0];

/// The auto-exposure gain of an RGB8 image `[H, W, 3]`:
/// `g = clamp(T / max(m, 1), g_lo, g_hi)` with `m` the mean BT.601 luma
/// `0.299 R + 0.587 G + 0.114 B` over all pixels (f64 sums), `T` = [`AUTO_EXPOSURE_TARGET`]
/// and `[g_lo, g_hi]` = [`AUTO_EXPOSURE_GAIN_RANGE`] (`docs/network.md` section 2). An empty
/// image has gain 1.
pub fn exposure_gain(rgb8: &[u8]) -> f32 {
    let pixels = rgb8.len() / 3;
    if pixels == 0 {
        return 1.0;
    }
    let mut sum = [0u64; 3];
    for px in rgb8.chunks_exact(3) {
        for (s, &v) in sum.iter_mut().zip(px) {
            *s += u64::from(v);
        }
    }
    let luma =
        (0.299 * sum[0] as f64 + 0.587 * sum[1] as f64 + 0.114 * sum[2] as f64) / pixels as f64;
    let [lo, hi] = AUTO_EXPOSURE_GAIN_RANGE;
    (AUTO_EXPOSURE_TARGET / luma.max(1.0)).clamp(lo, hi) as f32
}

/// The network input of an RGB8 image `[H, W, 3]` (row 0 at the top): per channel
/// `x = (min(g rgb, 255) / 255 - mean) / std` with the ImageNet mean and std and `g` = 1
/// ([`Exposure::Fixed`]) or [`exposure_gain`] ([`Exposure::Auto`]) (`docs/network.md`
/// section 2), `[H, W, 3]` f32.
pub fn normalise_rgb(rgb8: &[u8], exposure: Exposure) -> Vec<f32> {
    let gain = match exposure {
        Exposure::Fixed => 1.0,
        Exposure::Auto => exposure_gain(rgb8),
    };
    rgb8.iter()
        .enumerate()
        .map(|(i, &v)| {
            ((f32::from(v) * gain).min(255.0) / 255.0 - IMAGENET_MEAN[i % 3]) / IMAGENET_STD[i % 3]
        })
        .collect()
}

/// Wall-clock time of each part of one frame, milliseconds (the paper's Table 10), measured
/// with `Backend::flush` at the part boundaries.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// 2D encoders + decoders + GDC (input upload included).
    pub enc2d: f64,
    /// Cartesian lifting + scale fusion (+ dual fusion of the Cartesian volumes).
    pub lift2cart: f64,
    /// Polar lifting + scale fusion (+ dual) + gather + align + reduce.
    pub cart2polar: f64,
    /// DWLite3D + AMoE-3D + head + argmax.
    pub decoder3d: f64,
    /// The whole frame.
    pub total: f64,
}

/// The network's buffers in bytes (the paper's Mem columns, without allocator slack or the
/// host's image and table copies): the constants (weights and projection tables), the
/// activation buffers (each shared by steps whose values are never live at once), and per
/// Table 10 stage the activation buffers its steps write (a buffer two stages share counts in
/// both; the input images count in none).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Workspace {
    /// Weights and projection tables.
    pub constants: usize,
    /// Every activation buffer, inputs included.
    pub activations: usize,
    /// Written by the 2D encoders + decoders + GDC.
    pub enc2d: usize,
    /// Written by the Cartesian lifting and fusion.
    pub lift2cart: usize,
    /// Written by the polar lifting, fusion, gather, align and reduce.
    pub cart2polar: usize,
    /// Written by DWLite3D, AMoE-3D, the head and the argmax.
    pub decoder3d: usize,
    /// The largest intermediate one op holds whole beside the buffers (an MBConv block's
    /// depthwise output, between its pooling and its projection).
    pub op_scratch: usize,
}

impl core::fmt::Display for Workspace {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        let mib = |b: usize| b as f64 / (1024.0 * 1024.0);
        writeln!(f, "{:<24} {:>9}", "network buffers", "MiB")?;
        for (name, v) in [
            ("weights + tables", self.constants),
            ("activations (all)", self.activations),
            ("  written by 2D enc+dec", self.enc2d),
            ("  written by Lift2Cart", self.lift2cart),
            ("  written by Cart2Polar", self.cart2polar),
            ("  written by 3D decoder", self.decoder3d),
            ("op scratch (largest)", self.op_scratch),
        ] {
            writeln!(f, "{name:<24} {:>9.2}", mib(v))?;
        }
        write!(f, "{:<24} {:>9.2}", "buffers total", mib(self.total()))
    }
}

impl core::fmt::Display for StageTimes {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        writeln!(f, "{:<14} {:>9}", "stage", "ms")?;
        for (name, v) in [
            (Phase::Enc2d.name(), self.enc2d),
            (Phase::Lift2Cart.name(), self.lift2cart),
            (Phase::Cart2Polar.name(), self.cart2polar),
            (Phase::Decoder3d.name(), self.decoder3d),
            ("total", self.total),
        ] {
            writeln!(f, "{name:<14} {v:>9.2}")?;
        }
        let fps = if self.total > 0.0 {
            1e3 / self.total
        } else {
            0.0
        };
        write!(f, "{:<14} {fps:>9.1}", "frames/s")
    }
}

/// One op's share of a frame ([`Network::op_profile`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpTime {
    /// The Table 10 stage (`2D enc+dec`, `Lift2Cart`, `Cart2Polar`, `3D decoder`).
    pub stage: &'static str,
    /// The op (`decoder::Op::name`).
    pub op: &'static str,
    /// Its steps in one frame.
    pub calls: usize,
    /// Their wall time in one frame, ms (each step flushed and timed alone).
    pub ms: f64,
    /// Their FLOPs in one frame ([`decoder::Op::flops`]).
    pub flops: u64,
}

/// Every golden stage of one frame (`docs/network.md` section 5), downloaded.
#[derive(Clone, Debug, PartialEq)]
pub struct Trace {
    /// `(name, shape, values)` of every `f32` stage, in graph order: `input.{v}`,
    /// `enc.{v}.{i}`, `gdc.{v}.{i}`, `lift.{v}.{g}.{l}`, `level.{l}` (Cartesian grid) or
    /// `in_proj.{l}` (through the polar grid), `dec.{l}`, `logits`.
    pub stages: Vec<(String, Shape, Vec<f32>)>,
    /// The golden stages this network does not make: composed with the step after them
    /// (`level.{l}` through the polar grid, whose value only `in_proj.{l}` shows).
    pub folded: Vec<String>,
    /// `labels` `[X, Y, Z]`.
    pub labels: Vec<u8>,
}

impl Trace {
    /// The stage called `name`.
    pub fn stage(&self, name: &str) -> Option<&[f32]> {
        self.stages
            .iter()
            .find(|(n, _, _)| n == name)
            .map(|(_, _, v)| v.as_slice())
    }
}

/// The OneOcc network on backend `B`: weights and tables uploaded, every activation
/// preallocated; a frame runs the recorded steps and allocates nothing.
pub struct Network<B: Seam> {
    backend: B,
    config: ModelConfig,
    graph: Graph<B>,
    inputs: Vec<(ViewName, Id)>,
    stages: Vec<(String, Id)>,
    folded: Vec<String>,
    logits: Id,
    labels: Id,
}

/// Uploads weights in the seam's layouts: the helpers of one assembly.
struct Loader<'a, 'b, B: Backend> {
    bld: Builder<'b, B>,
    w: &'a Weights,
    /// The golden stages recorded so far (name, value), pinned at the end.
    stages: Vec<(String, Id)>,
    /// The golden stages the graph does not make: composed into the step after them.
    folded: Vec<String>,
}

/// The decoder's input of one level.
#[derive(Clone, Copy, Debug)]
enum LevelInput {
    /// `L_l`, before the decoder's first conv `in_proj.{l}`.
    Level(Id),
    /// `X_l = W_in L_l + b_in`, with `in_proj.{l}` composed into the step that made it.
    Projected(Id),
}

/// `a b` for row-major `a [rows, k]` and `b [k, m]` (`rows = a.len() / k`), in `f64`.
fn matmul_f64(a: &[f64], k: usize, b: &[f64], m: usize) -> Vec<f64> {
    let mut out = vec![0.0; a.len() / k * m];
    for (o, row) in out.chunks_exact_mut(m).zip(a.chunks_exact(k)) {
        for (&x, br) in row.iter().zip(b.chunks_exact(m)) {
            for (d, &w) in o.iter_mut().zip(br) {
                *d += x * w;
            }
        }
    }
    out
}

/// One view's input and 2D features: the input image, `F_{v,s}` per scale and its GDC offset.
struct ViewFeatures {
    view: ViewName,
    input: Id,
    features: Vec<Id>,
    offsets: Vec<Option<Id>>,
}

fn silu() -> Activation {
    Activation::Silu
}

impl<B: Backend> Loader<'_, '_, B> {
    fn vec(&mut self, name: &str) -> Result<Id> {
        let v = self.w.get(name)?;
        self.bld.konst(&[v.len()], v)
    }

    /// Conv `{conv}` with BatchNorm `{bn}` folded: its weight from PyTorch's layout through
    /// `convert`, as `shape`, and its bias `[cout]`.
    fn folded(
        &mut self,
        [conv, bn]: [&str; 2],
        cout: usize,
        shape: &[usize],
        convert: impl FnOnce(&[f32]) -> tensor::Result<Vec<f32>>,
    ) -> Result<[Id; 2]> {
        let (w, b) = self.w.conv_bn(conv, bn, cout)?;
        let w = convert(&w)?;
        Ok([self.bld.konst(shape, &w)?, self.bld.konst(&[cout], &b)?])
    }

    /// Dense conv2d `{conv}` (`[cout, cin, k, k]`) with BatchNorm `{bn}` folded:
    /// `[k, k, cin, cout]` and bias `[cout]`.
    fn conv2d_bn(
        &mut self,
        conv: &str,
        bn: &str,
        cout: usize,
        cin: usize,
        k: usize,
    ) -> Result<[Id; 2]> {
        self.folded([conv, bn], cout, &[k, k, cin, cout], |w| {
            conv_weight_from_torch(w, cout, cin, &[k, k])
        })
    }

    /// Depthwise conv `{conv}` (`[c, 1, k...]`, `dims` kernel axes) with BatchNorm folded:
    /// `[k..., c]` and bias `[c]`.
    fn depthwise_bn(
        &mut self,
        conv: &str,
        bn: &str,
        c: usize,
        k: usize,
        dims: usize,
    ) -> Result<[Id; 2]> {
        let mut shape = vec![k; dims];
        shape.push(c);
        self.folded([conv, bn], c, &shape, |w| {
            depthwise_weight_from_torch(w, c, &shape[..dims])
        })
    }

    /// 1x1 (x1) conv `{conv}` (`[cout, cin, 1...]`) with BatchNorm folded: `[cin, cout]`,
    /// bias `[cout]`.
    fn pointwise_bn(&mut self, conv: &str, bn: &str, cout: usize, cin: usize) -> Result<[Id; 2]> {
        self.folded([conv, bn], cout, &[cin, cout], |w| {
            linear_weight_from_torch(w, cout, cin)
        })
    }

    /// 1x1 (x1) conv or linear `{p}.weight` (`[cout, cin, 1...]`) + `{p}.bias`: `[cin, cout]`,
    /// `[cout]`.
    fn pointwise(&mut self, p: &str, cout: usize, cin: usize) -> Result<[Id; 2]> {
        let w = linear_weight_from_torch(self.w.get(&format!("{p}.weight"))?, cout, cin)?;
        Ok([
            self.bld.konst(&[cin, cout], &w)?,
            self.vec(&format!("{p}.bias"))?,
        ])
    }

    /// Dense conv3d `{p}.weight` (`[cout, cin, k, k, k]`) + `{p}.bias`:
    /// `[k, k, k, cin, cout]`, `[cout]`.
    fn conv3d(&mut self, p: &str, cout: usize, cin: usize, k: usize) -> Result<[Id; 2]> {
        let w = conv_weight_from_torch(self.w.get(&format!("{p}.weight"))?, cout, cin, &[k; 3])?;
        Ok([
            self.bld.konst(&[k, k, k, cin, cout], &w)?,
            self.vec(&format!("{p}.bias"))?,
        ])
    }

    /// `y = x W + b` through a 1x1 conv `{p}` (`act` fused).
    fn apply_pointwise(
        &mut self,
        x: Id,
        p: &str,
        cout: usize,
        cin: usize,
        act: Activation,
    ) -> Result<Id> {
        let [w, b] = self.pointwise(p, cout, cin)?;
        self.bld
            .op(Op::Pointwise(PointwiseParams { act }, true), &[x, w, b])
    }

    /// The pointwise conv `p` (with its bias) of the channel concatenation `[a, b]`, in one op
    /// (the concatenation never stored); `cin` counts both inputs' channels.
    fn concat_pointwise(
        &mut self,
        [a, b]: [Id; 2],
        p: &str,
        cout: usize,
        cin: usize,
    ) -> Result<Id> {
        let [w, bias] = self.pointwise(p, cout, cin)?;
        let cc = ConcatConvParams {
            conv: ConcatConv::Pointwise(PointwiseParams::default()),
        };
        self.bld.op(Op::ConcatConv(cc, true), &[a, b, w, bias])
    }

    /// The 2D encoder of view `v` on input `x`: `F_{v,s}` for every entry of `scales`.
    ///
    /// `stem = SiLU(BN(conv3x3/2(x)))`; MBConv `y = BN(W_p SE(SiLU(BN(dw(SiLU(BN(W_e x))))))) (+ x)`;
    /// UNet `d16 = CBA(e16)`, `d8 = CBA([up2(d16), e8])`, `d4 = CBA([up2(d8), e4])`;
    /// heads `F_s = W GN(d_s) + b`.
    fn encoder(&mut self, cfg: &ModelConfig, v: ViewName, x: Id) -> Result<Vec<Id>> {
        let e = format!("encoders.{}", v.as_str());
        let enc = &cfg.encoder;
        let [w, b] = self.conv2d_bn(
            &format!("{e}.stem.conv"),
            &format!("{e}.stem.bn"),
            enc.stem,
            3,
            3,
        )?;
        let stem = Conv2dParams {
            kernel: 3,
            stride: 2,
            padding: 1,
            act: silu(),
        };
        let mut x = self.bld.op(Op::Conv2d(stem, true), &[x, w, b])?;
        let taps = cfg.taps().ok_or_else(|| {
            Error::config(format!("config `{}`", cfg.name), "the encoder misses a tap")
        })?;
        let mut e_taps = [x; 3];
        for (i, bl) in cfg.blocks().iter().enumerate() {
            let p = format!("{e}.blocks.{i}");
            let expand = if bl.expand {
                Some(self.pointwise_bn(
                    &format!("{p}.expand.conv"),
                    &format!("{p}.expand.bn"),
                    bl.ce,
                    bl.cin,
                )?)
            } else {
                None
            };
            let [w, b] = self.depthwise_bn(
                &format!("{p}.dw.conv"),
                &format!("{p}.dw.bn"),
                bl.ce,
                bl.kernel,
                2,
            )?;
            let dw = DepthwiseConv2dParams {
                kernel: bl.kernel,
                stride: bl.stride,
                padding: bl.kernel / 2,
                act: silu(),
            };
            let [w1, b1] = self.pointwise(&format!("{p}.se.reduce"), bl.cs, bl.ce)?;
            let [w2, b2] = self.pointwise(&format!("{p}.se.expand"), bl.ce, bl.cs)?;
            let [wp, bp] = self.pointwise_bn(
                &format!("{p}.project.conv"),
                &format!("{p}.project.bn"),
                bl.cout,
                bl.ce,
            )?;
            // The whole block in one op: the expanded tensor never reaches memory, the
            // depthwise output is pooled as it is made and scaled in cache by the projection.
            let mb = MbConv2dParams {
                expand: expand.map(|_| PointwiseParams { act: silu() }),
                dw,
                se: SqueezeExciteProjectParams { act: silu() },
                residual: bl.residual,
            };
            let mut operands = vec![x];
            operands.extend(expand.into_iter().flatten());
            operands.extend([w, b, w1, b1, w2, b2, wp, bp]);
            x = self.bld.op(Op::MbConv2d(mb), &operands)?;
            for (t, &tb) in taps.blocks.iter().enumerate() {
                if tb == i {
                    e_taps[t] = x;
                }
            }
        }
        let cba = Conv2dParams {
            kernel: 3,
            stride: 1,
            padding: 1,
            act: silu(),
        };
        let d = enc.decoder;
        let tc = taps.channels;
        // ConvBnAct of `x`, or of the concatenation `[x, skip]` in one op (never stored).
        let dec = |ld: &mut Self, i: usize, x: Id, skip: Option<Id>, cout: usize, cin: usize| {
            let p = format!("{e}.decoder.{i}");
            let [w, b] = ld.conv2d_bn(&format!("{p}.conv"), &format!("{p}.bn"), cout, cin, 3)?;
            match skip {
                Some(s) => {
                    let cc = ConcatConvParams {
                        conv: ConcatConv::Conv2d(cba),
                    };
                    ld.bld.op(Op::ConcatConv(cc, true), &[x, s, w, b])
                }
                None => ld.bld.op(Op::Conv2d(cba, true), &[x, w, b]),
            }
        };
        let up2 = Op::UpsampleBilinear(UpsampleParams { factor: 2 });
        let d16 = dec(self, 0, e_taps[2], None, d[0], tc[2])?;
        let up = self.bld.op(up2, &[d16])?;
        let d8 = dec(self, 1, up, Some(e_taps[1]), d[1], d[0] + tc[1])?;
        let up = self.bld.op(up2, &[d8])?;
        let d4 = dec(self, 2, up, Some(e_taps[0]), d[2], d[1] + tc[0])?;
        let mut feats = Vec::new();
        for (i, &s) in cfg.scales.iter().enumerate() {
            let ds = match s {
                16 => d16,
                8 => d8,
                _ => d4,
            };
            let p = format!("{e}.heads.{i}");
            let gamma = self.vec(&format!("{p}.norm.weight"))?;
            let beta = self.vec(&format!("{p}.norm.bias"))?;
            let gn = GroupNormParams {
                groups: cfg.gn_groups,
                eps: 1e-5,
                act: Activation::Identity,
            };
            let n = self.bld.op(Op::GroupNorm(gn), &[ds, gamma, beta])?;
            let f = self.apply_pointwise(
                n,
                &format!("{p}.proj"),
                cfg.features,
                cfg.decoder_width(s),
                Activation::Identity,
            )?;
            feats.push(f);
        }
        Ok(feats)
    }

    /// `DW(c)`: `x + BN2(W_pw GELU(BN1(dw3(x))))`; `Down(a, b)` (stride 2, `a -> b`): no
    /// residual.
    fn dw3d(&mut self, p: &str, x: Id, a: usize, b: usize, stride: usize) -> Result<Id> {
        let [w, bias] = self.depthwise_bn(&format!("{p}.dw"), &format!("{p}.bn1"), a, 3, 3)?;
        let dp = DepthwiseConv3dParams {
            kernel: 3,
            stride,
            padding: 1,
            act: Activation::Gelu,
        };
        let [wp, bp] = self.pointwise_bn(&format!("{p}.pw"), &format!("{p}.bn2"), b, a)?;
        // The depthwise conv, the pointwise conv and the residual sum in one op: the
        // depthwise output stays in cache.
        let block = Op::DepthwisePointwise3d(DepthwisePointwise3dParams { dw: dp }, stride == 1);
        self.bld.op(block, &[x, w, bias, wp, bp])
    }

    /// AMoE-3D at level `l` of width `c`: `X1 = X sigmoid(mlp(GAP) + mlp(GMP))`,
    /// `Y = X1 sigmoid(conv_k([mean_c; max_c]))`, `alpha = route(conv3(GradEnergy3D(Y)))`,
    /// `Y' = Y + sum_k alpha_k W2_k GELU(W1_k Y + b1_k) + b2_k`.
    fn amoe(&mut self, cfg: &ModelConfig, l: usize, x: Id) -> Result<Id> {
        let Some(a) = &cfg.amoe else {
            return Ok(x);
        };
        let p = format!("decoder3d.amoe.{l}");
        let c = cfg.decoder3d[l];
        let h = cfg.cbam_hidden(l);
        let [w1, b1] = self.pointwise(&format!("{p}.ca.fc1"), h, c)?;
        let [w2, b2] = self.pointwise(&format!("{p}.ca.fc2"), c, h)?;
        let k = a.spatial_kernel;
        let [sw, sb] = self.conv3d(&format!("{p}.sa.conv"), 1, 2, k)?;
        // both attentions in one op: `X1` is scaled where the spatial attention reads it
        let cbam = CbamParams {
            channel: CbamChannelParams {
                act: Activation::Relu,
            },
            spatial: CbamSpatialParams { kernel: k },
        };
        let y = self.bld.op(Op::Cbam(cbam), &[x, w1, b1, w2, b2, sw, sb])?;
        let n = a.experts;
        let gates = match a.gate {
            GateKind::Uniform => {
                let shape = self.bld.shape(y).with_channels(n);
                let ones = vec![1.0 / n as f32; shape.len()];
                self.bld.konst(shape.dims(), &ones)?
            }
            kind => {
                let e = self.bld.op(Op::GradEnergy(GradEnergyParams), &[y])?;
                let [gw, gb] = self.conv3d(&format!("{p}.gate"), n, 1, 3)?;
                let cp = Conv3dParams {
                    kernel: 3,
                    stride: 1,
                    padding: 1,
                    act: Activation::Identity,
                };
                let logits = self.bld.op(Op::Conv3d(cp, true), &[e, gw, gb])?;
                let routing = if kind == GateKind::Topk {
                    Routing::TopK(2)
                } else {
                    Routing::Softmax
                };
                self.bld.op(Op::Gate(GateParams { routing }), &[logits])?
            }
        };
        let hid = a.hidden;
        let (mut w1, mut b1, mut w2, mut b2) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for e in 0..n {
            let q = format!("{p}.experts.{e}");
            w1.extend(linear_weight_from_torch(
                self.w.get(&format!("{q}.fc1.weight"))?,
                hid,
                c,
            )?);
            b1.extend_from_slice(self.w.get(&format!("{q}.fc1.bias"))?);
            w2.extend(linear_weight_from_torch(
                self.w.get(&format!("{q}.fc2.weight"))?,
                c,
                hid,
            )?);
            b2.extend_from_slice(self.w.get(&format!("{q}.fc2.bias"))?);
        }
        let mlp = [
            self.bld.konst(&[n, c, hid], &w1)?,
            self.bld.konst(&[n, hid], &b1)?,
            self.bld.konst(&[n, hid, c], &w2)?,
            self.bld.konst(&[n, c], &b2)?,
        ];
        self.bld.op(
            Op::ExpertMixture(ExpertMixtureParams {
                act: Activation::Gelu,
            }),
            &[y, gates, mlp[0], mlp[1], mlp[2], mlp[3]],
        )
    }
}

impl<B: Backend> Loader<'_, '_, B> {
    /// Phase 1 (`Enc2d`): per view, the input, the 2D encoder's features and (with GDC) the
    /// offset of each scale, `(dx, dy) = W GAP(F_{v,s}) + b`.
    fn encode_views(&mut self, config: &ModelConfig) -> Result<Vec<ViewFeatures>> {
        let mut out = Vec::new();
        for v in config.views() {
            let [w, h] = config.image_size(v).unwrap_or([0, 0]);
            let x = self.bld.input(Shape::hwc(h as usize, w as usize, 3));
            self.stages.push((format!("input.{}", v.as_str()), x));
            let features = self.encoder(config, v, x)?;
            let mut offsets = Vec::new();
            for (i, &f) in features.iter().enumerate() {
                self.stages.push((format!("enc.{}.{i}", v.as_str()), f));
                offsets.push(if config.gdc {
                    let avg = GlobalPoolParams {
                        kind: PoolKind::Avg,
                    };
                    let m = self.bld.op(Op::GlobalPool(avg), &[f])?;
                    let name = format!("gdc.{}.{i}", v.as_str());
                    let [w, b] = self.pointwise(&name, 2, config.features)?;
                    let o = self
                        .bld
                        .op(Op::Linear(LinearParams::default(), true), &[m, w, b])?;
                    self.stages.push((name, o));
                    Some(o)
                } else {
                    None
                });
            }
            out.push(ViewFeatures {
                view: v,
                input: x,
                features,
                offsets,
            });
        }
        Ok(out)
    }

    /// Phases 2 and 3 (`Lift2Cart`, `Cart2Polar`), one grid: per level, every view lifted
    /// ([`Loader::lift_view`]) and, with two views, the dual fusion `W [V_er; V_raw] + b`.
    fn lift_grid(
        &mut self,
        config: &ModelConfig,
        tables: &Tables,
        g: GridName,
        views: &[ViewFeatures],
    ) -> Result<Vec<Id>> {
        let c = config.features;
        let mut per_level = Vec::new();
        for l in 0..config.grid.levels as usize {
            let mut vols = Vec::new();
            for vf in views {
                vols.push(self.lift_view(config, tables, g, l, vf)?);
            }
            per_level.push(match vols[..] {
                [a, b] => {
                    let name = format!("dual.{}.{l}", g.as_str());
                    self.concat_pointwise([a, b], &name, c, 2 * c)?
                }
                _ => vols[0],
            });
        }
        Ok(per_level)
    }

    /// FLoSP lifting of view `vf` into level `l` of grid `g` (the tables' positions and mask,
    /// the view's GDC offsets), then the softmax scale fusion (or the sum over scales).
    fn lift_view(
        &mut self,
        config: &ModelConfig,
        tables: &Tables,
        g: GridName,
        l: usize,
        vf: &ViewFeatures,
    ) -> Result<Id> {
        let v = vf.view;
        let dims = tables.dims(g, l).ok_or_else(|| Error::TablesLack {
            what: format!("the {} grid's level {l}", g.as_str()),
        })?;
        let vt = tables.view(v).ok_or_else(|| Error::TablesLack {
            what: format!("the {} view", v.as_str()),
        })?;
        let lt = tables.level(v, g, l).ok_or_else(|| Error::TablesLack {
            what: format!("{}.{}.{l}", v.as_str(), g.as_str()),
        })?;
        let n = lt.table.len();
        // Operands [features, positions, offset?] per scale, then the mask.
        let mut operands = Vec::new();
        for (i, smp) in lt.samples.iter().enumerate() {
            let flat: Vec<f32> = smp.positions.iter().flatten().copied().collect();
            operands.push(vf.features[i]);
            operands.push(self.bld.konst(&[n, 2], &flat)?);
            operands.extend(vf.offsets[i]);
        }
        operands.push(self.bld.konst_u32(&[n], &mask_words(lt.table.mask()))?);
        let scales = lt.samples.len();
        let with_offsets = vf.offsets[..scales].iter().all(Option::is_some);
        let p = FlospParams {
            dims,
            sampling: match config.sampling {
                SamplingKind::Bilinear => Sampling::Bilinear,
                SamplingKind::Nearest => Sampling::Nearest,
            },
            wrap: vt.wrap,
            reduce: match config.fusion {
                Fusion::Softmax => ScaleReduce::Stack,
                Fusion::Sum => ScaleReduce::Sum,
            },
        };
        let name = format!("lift.{}.{}.{l}", v.as_str(), g.as_str());
        let vol = match config.fusion {
            Fusion::Sum => self.bld.op(Op::Flosp(p, scales, with_offsets), &operands)?,
            // Lifting and the softmax scale fusion in one op: the stacked volume stays in
            // cache.
            Fusion::Softmax => {
                let w = self.w.get(&format!("{name}.weight"))?;
                operands.push(self.bld.konst(&[scales, config.features], w)?);
                operands.push(self.vec(&format!("{name}.bias"))?);
                self.bld
                    .op(Op::FlospSoftmax(p, scales, with_offsets), &operands)?
            }
        };
        self.stages.push((name, vol));
        Ok(vol)
    }

    /// The decoder's input per level. On the Cartesian grid, the Cartesian volume `L_l` (the
    /// decoder's first conv `in_proj.{l}` still to come). Through the polar grid, `X_l =
    /// W_in L_l + b_in` straight away: `L_l` is the polar volume gathered onto the Cartesian
    /// grid by `J` and aligned (`W_a P + b_a`), on the bi-grid then reduced with the
    /// Cartesian one (`W_r [C; P'] + b_r`), and every one of those maps is affine, so they are
    /// composed at load into the one conv of a single op
    /// ([`Loader::compose_into_gather`]); `L_l` itself is never made, and its golden stage
    /// gives way to `in_proj.{l}`.
    fn cross_grid(
        &mut self,
        config: &ModelConfig,
        tables: &Tables,
        volumes: &[(GridName, Vec<Id>)],
    ) -> Result<Vec<LevelInput>> {
        let of = |grid: GridName| volumes.iter().find(|(g, _)| *g == grid).map(|(_, v)| v);
        let (cart, polar) = (of(GridName::Cart), of(GridName::Polar));
        let mut levels = Vec::new();
        for l in 0..config.grid.levels as usize {
            let lv = match (config.grid_type, cart, polar) {
                (GridType::Cartesian, Some(cv), _) => {
                    self.stages.push((format!("level.{l}"), cv[l]));
                    LevelInput::Level(cv[l])
                }
                (_, _, Some(pv)) => {
                    let cross = tables.cross.get(l).ok_or_else(|| Error::TablesLack {
                        what: format!("J of level {l}"),
                    })?;
                    let j = self
                        .bld
                        .konst_u32(&[cross.as_slice().len()], cross.as_slice())?;
                    let gather = GatherParams {
                        dims: cross.cart_dims(),
                    };
                    let x = self.compose_into_gather(
                        config,
                        cart.map(|cv| cv[l]),
                        pv[l],
                        j,
                        gather,
                        l,
                    )?;
                    self.stages.push((format!("in_proj.{l}"), x));
                    self.folded.push(format!("level.{l}"));
                    LevelInput::Projected(x)
                }
                _ => {
                    return Err(Error::config(
                        format!("config `{}`", config.name),
                        "no grid to decode",
                    ));
                }
            };
            levels.push(lv);
        }
        Ok(levels)
    }

    /// `X_l = W_in L_l + b_in` of level `l` (`in_proj.{l}`, `C -> D` channels) with `L_l`
    /// the polar volume `P` gathered by `J` and aligned (`p2c.{l}.align`, `P' = W_a P[J] +
    /// b_a`), on the bi-grid reduced with the Cartesian volume `V` (`p2c.{l}.reduce`, `L_l =
    /// W_r [V; P'] + b_r`, `W_r = [W_r1; W_r2]` rows per input channel), as one op: on the
    /// bi-grid `gather_concat_pointwise` of `[V, P[J]]` by `[W_r1 W_in; W_a W_r2 W_in]` and
    /// `(b_a W_r2 + b_r) W_in + b_in`, on the polar grid `gather_pointwise` of `P[J]` by `W_a
    /// W_in` and `b_a W_in + b_in`. The products are taken in `f64` and rounded once. A
    /// Cartesian voxel outside the polar grid (a zero gathered row) gets the composed bias,
    /// as the reference's zero row through the three convs gives it. Neither the aligned
    /// volume nor `L_l` is stored; the op does `2C D` products a voxel where the three convs
    /// do `3C^2 + C D` (fewer for `D < 3C`: paper-h3o's 64, 96 and 128 of 64), and its work
    /// counts theirs.
    fn compose_into_gather(
        &mut self,
        config: &ModelConfig,
        cart: Option<Id>,
        polar: Id,
        j: Id,
        gather: GatherParams,
        l: usize,
    ) -> Result<Id> {
        let (c, d) = (config.features, config.decoder3d[l]);
        let (align, proj) = (format!("p2c.{l}.align"), format!("decoder3d.in_proj.{l}"));
        let wide = |v: Vec<f32>| -> Vec<f64> { v.into_iter().map(f64::from).collect() };
        let wa = wide(linear_weight_from_torch(
            self.w.get(&format!("{align}.weight"))?,
            c,
            c,
        )?);
        let ba = wide(self.w.get(&format!("{align}.bias"))?.to_vec());
        let w_in = wide(linear_weight_from_torch(
            self.w.get(&format!("{proj}.weight"))?,
            d,
            c,
        )?);
        let b_in = wide(self.w.get(&format!("{proj}.bias"))?.to_vec());
        let voxels = gather.dims.iter().product::<usize>();
        // the op, its volume operands, its conv (W's rows, W, b), the reference's products a
        // voxel
        let (op, mut operands, rows, w, mut b, reference) = match cart {
            Some(cart) => {
                let reduce = format!("p2c.{l}.reduce");
                let wr =
                    linear_weight_from_torch(self.w.get(&format!("{reduce}.weight"))?, c, 2 * c)?;
                let wr = wide(wr);
                let (wr1, wr2) = wr.split_at(c * c);
                let wr2_in = matmul_f64(wr2, c, &w_in, d);
                let mut w = matmul_f64(wr1, c, &w_in, d);
                w.extend(matmul_f64(&wa, c, &wr2_in, d));
                let br = wide(self.w.get(&format!("{reduce}.bias"))?.to_vec());
                let b = matmul_f64(&ba, c, &wr2_in, d);
                let b_r = matmul_f64(&br, c, &w_in, d);
                let b: Vec<f64> = b.iter().zip(&b_r).map(|(x, y)| x + y).collect();
                let p = GatherConcatPointwiseParams {
                    gather,
                    pointwise: PointwiseParams::default(),
                };
                let op = Op::GatherConcatPointwise(p, true);
                (op, vec![cart, polar, j], 2 * c, w, b, 3 * c * c + c * d)
            }
            None => {
                let p = GatherPointwiseParams {
                    gather,
                    pointwise: PointwiseParams::default(),
                };
                let (w, b) = (matmul_f64(&wa, c, &w_in, d), matmul_f64(&ba, c, &w_in, d));
                (
                    Op::GatherPointwise(p, true),
                    vec![polar, j],
                    c,
                    w,
                    b,
                    c * c + c * d,
                )
            }
        };
        for (o, y) in b.iter_mut().zip(&b_in) {
            *o += y;
        }
        let narrow = |v: &[f64]| -> Vec<f32> { v.iter().map(|&x| x as f32).collect() };
        operands.push(self.bld.konst(&[rows, d], &narrow(&w))?);
        operands.push(self.bld.konst(&[d], &narrow(&b))?);
        self.bld
            .op_composed(op, &operands, 2 * (voxels * reference) as u64)
    }

    /// Phase 4 (`Decoder3d`): DWLite3D over the three levels with AMoE-3D at each, and the
    /// head; returns the logits of level 0.
    fn decode(&mut self, config: &ModelConfig, levels: &[LevelInput]) -> Result<Id> {
        let (wd, c, id) = (config.decoder3d, config.features, Activation::Identity);
        let add = Op::Add(AddParams::default());
        let up_add = Op::UpsampleAdd(UpsampleParams { factor: 2 });
        let in_proj = |ld: &mut Self, l: usize| match levels[l] {
            LevelInput::Level(x) => {
                ld.apply_pointwise(x, &format!("decoder3d.in_proj.{l}"), wd[l], c, id)
            }
            LevelInput::Projected(x) => Ok(x),
        };
        let x0 = in_proj(self, 0)?;
        let e0 = self.dw3d("decoder3d.enc.0", x0, wd[0], wd[0], 1)?;
        let d0 = self.dw3d("decoder3d.down.0", e0, wd[0], wd[1], 2)?;
        let p1 = in_proj(self, 1)?;
        let x1 = self.bld.op(add, &[d0, p1])?;
        let e1 = self.dw3d("decoder3d.enc.1", x1, wd[1], wd[1], 1)?;
        let d1 = self.dw3d("decoder3d.down.1", e1, wd[1], wd[2], 2)?;
        let p2 = in_proj(self, 2)?;
        let x2 = self.bld.op(add, &[d1, p2])?;
        let e2 = self.dw3d("decoder3d.enc.2", x2, wd[2], wd[2], 1)?;
        let y2 = self.amoe(config, 2, e2)?;
        let u = self.apply_pointwise(y2, "decoder3d.up.1", wd[1], wd[2], id)?;
        // the upsampling and the skip sum in one op: the upsampled volume is never stored
        let s = self.bld.op(up_add, &[u, e1])?;
        let s = self.dw3d("decoder3d.dec.1", s, wd[1], wd[1], 1)?;
        let y1 = self.amoe(config, 1, s)?;
        let u = self.apply_pointwise(y1, "decoder3d.up.0", wd[0], wd[1], id)?;
        let s = self.bld.op(up_add, &[u, e0])?;
        let s = self.dw3d("decoder3d.dec.0", s, wd[0], wd[0], 1)?;
        let y0 = self.amoe(config, 0, s)?;
        for (l, y) in [y0, y1, y2].into_iter().enumerate() {
            self.stages.push((format!("dec.{l}"), y));
        }
        let logits = self.apply_pointwise(y0, "decoder3d.head", config.n_classes(), wd[0], id)?;
        self.stages.push(("logits".into(), logits));
        Ok(logits)
    }
}

impl<B: Seam> Network<B> {
    /// Assembles the network of `config` on `backend`, which it keeps: uploads the (folded,
    /// converted) weights and the tables, records every step and preallocates every
    /// activation. `weights` must have been checked against the same configuration, `tables`
    /// built for it.
    pub fn new(
        mut backend: B,
        config: &ModelConfig,
        weights: &Weights,
        tables: &Tables,
    ) -> Result<Self> {
        let a = assemble(&mut backend, config, weights, tables)?;
        Ok(Self {
            backend,
            config: config.clone(),
            graph: a.graph,
            inputs: a.inputs,
            stages: a.stages,
            folded: a.folded,
            logits: a.logits,
            labels: a.labels,
        })
    }

    /// The backend the network runs on.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The backend, writable (its own settings; the network's buffers stay its own).
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    /// Gives the backend back, dropping the network's buffers.
    pub fn into_backend(self) -> B {
        self.backend
    }

    /// The configuration.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Number of device buffers (weights, tables and activations together).
    pub fn buffers(&self) -> usize {
        self.graph.buffers()
    }

    /// The bytes of its buffers ([`Workspace`]).
    pub fn workspace(&self) -> Workspace {
        workspace_of(&self.graph)
    }

    /// The FLOPs and compulsory bytes of one frame per stage ([`Work`]).
    pub fn work(&self) -> Work {
        work_of(&self.graph)
    }

    /// Shape of the logits, `[X, Y, Z, n_classes]`.
    pub fn logits_shape(&self) -> Shape {
        self.graph.shape(self.logits)
    }

    fn write_inputs(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<()> {
        let reads = |v: ViewName| self.inputs.iter().any(|(w, _)| *w == v);
        if !reads(ViewName::Er) && !er.is_empty() {
            return Err(Error::Input {
                problem: format!(
                    "the projection of config `{}` reads no ER image; pass an empty one",
                    self.config.name
                ),
            });
        }
        if !reads(ViewName::Raw) && raw.is_some() {
            return Err(Error::Input {
                problem: format!(
                    "the projection of config `{}` reads no raw image",
                    self.config.name
                ),
            });
        }
        for k in 0..self.inputs.len() {
            let (v, id) = self.inputs[k];
            let data = match v {
                ViewName::Er => er,
                ViewName::Raw => raw.ok_or_else(|| Error::Input {
                    problem: format!("config `{}` needs the raw image", self.config.name),
                })?,
            };
            let want = self.graph.shape(id);
            if data.len() != want.len() {
                return Err(Error::InputLength {
                    view: v,
                    found: data.len(),
                    shape: want,
                });
            }
            let t = self.graph.tensor_mut(id)?;
            self.backend.write_f32(t, data)?;
        }
        Ok(())
    }

    /// Runs one frame without reading anything back: `er` is the normalised panorama
    /// `[H, W, 3]` ([`normalise_rgb`]; empty when the projection is `raw`), `raw` the
    /// normalised raw image (projections `raw` and `dual`). A recording backend may still be
    /// running it; the downloads wait.
    pub fn forward(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<()> {
        self.write_inputs(er, raw)?;
        self.graph.run(&mut self.backend, |_, _| Ok(()))
    }

    /// Runs one frame and returns the labels `[X, Y, Z]` (C order, `u8`, argmax of the
    /// logits).
    pub fn run(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<Vec<u8>> {
        self.forward(er, raw)?;
        self.labels()
    }

    /// The labels of the last frame, `[X, Y, Z]`.
    pub fn labels(&mut self) -> Result<Vec<u8>> {
        Ok(self.backend.to_vec_u8(self.graph.tensor(self.labels)?)?)
    }

    /// The labels of the last frame into `out` (`X * Y * Z` values; allocates nothing).
    pub fn labels_into(&mut self, out: &mut [u8]) -> Result<()> {
        Ok(self
            .backend
            .download_u8(self.graph.tensor(self.labels)?, out)?)
    }

    /// The logits of the last frame, `[X, Y, Z, n_classes]` channels last.
    pub fn logits(&mut self) -> Result<Vec<f32>> {
        Ok(self.backend.to_vec_f32(self.graph.tensor(self.logits)?)?)
    }

    /// Runs one frame and downloads every golden stage (`docs/network.md` section 5).
    pub fn run_traced(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<Trace> {
        self.forward(er, raw)?;
        let mut stages = Vec::new();
        for (name, id) in &self.stages {
            let t = self.graph.tensor(*id)?;
            stages.push((
                name.clone(),
                self.backend.shape(t),
                self.backend.to_vec_f32(t)?,
            ));
        }
        Ok(Trace {
            stages,
            folded: self.folded.clone(),
            labels: self.labels()?,
        })
    }

    /// Runs `frames` frames, flushing after every step, and returns the mean time of each op
    /// per Table 10 stage, largest first.
    pub fn op_profile(
        &mut self,
        er: &[f32],
        raw: Option<&[f32]>,
        frames: usize,
    ) -> Result<Vec<OpTime>> {
        let n = frames.max(1);
        let mut times = std::collections::BTreeMap::new();
        for _ in 0..n {
            self.write_inputs(er, raw)?;
            self.graph.run_profiled(&mut self.backend, &mut times)?;
        }
        let mut rows: Vec<OpTime> = times
            .into_iter()
            .map(|((phase, op), (calls, ms, flops))| OpTime {
                stage: phase.name(),
                op,
                calls: calls / n,
                ms: ms / n as f64,
                flops: flops / n as u64,
            })
            .collect();
        rows.sort_by(|a, b| b.ms.total_cmp(&a.ms));
        Ok(rows)
    }

    /// Runs one frame, flushing the backend at the boundaries of the paper's Table 10 parts,
    /// and returns the labels and the time of each part.
    pub fn run_timed(&mut self, er: &[f32], raw: Option<&[f32]>) -> Result<(Vec<u8>, StageTimes)> {
        let start = Instant::now();
        let (mut mark, mut ms) = (start, [0.0; 4]);
        self.run_stages(er, raw, |b, stage| {
            b.flush()?;
            let now = Instant::now();
            ms[stage] += (now - mark).as_secs_f64() * 1e3;
            mark = now;
            Ok(())
        })?;
        let [enc2d, lift2cart, cart2polar, decoder3d] = ms;
        let total = (Instant::now() - start).as_secs_f64() * 1e3;
        let t = StageTimes {
            enc2d,
            lift2cart,
            cart2polar,
            decoder3d,
            total,
        };
        Ok((self.labels()?, t))
    }

    /// Runs one frame, calling `stage_done(backend, stage)` after the last step of each run of
    /// steps of one paper Table 10 stage (`stage` indexes [`Work::STAGES`]; the input upload
    /// belongs to the first), for example to flush and read a clock or the GPU's timestamps.
    pub fn run_stages(
        &mut self,
        er: &[f32],
        raw: Option<&[f32]>,
        mut stage_done: impl FnMut(&mut B, usize) -> Result<()>,
    ) -> Result<()> {
        self.write_inputs(er, raw)?;
        let mut current: Option<Phase> = None;
        self.graph.run(&mut self.backend, |b, next| {
            if let Some(stage) = current {
                stage_done(b, stage as usize)?;
            }
            current = next;
            Ok(())
        })
    }
}

/// A recorded network: its graph and the ids of its inputs, golden stages, logits and labels.
struct Assembly<B: Backend> {
    graph: Graph<B>,
    inputs: Vec<(ViewName, Id)>,
    stages: Vec<(String, Id)>,
    folded: Vec<String>,
    logits: Id,
    labels: Id,
}

/// Records the network of `config` on `backend` (see [`Network::new`]): on a shape-only
/// backend, the buffer plan without the memory.
fn assemble<B: Backend>(
    backend: &mut B,
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
) -> Result<Assembly<B>> {
    if weights.config() != config {
        return Err(Error::Weights {
            origin: None,
            problem: format!(
                "the weights were checked against config `{}`, not `{}`",
                weights.config().name,
                config.name
            ),
        });
    }
    check_tables(config, tables)?;
    let mut ld = Loader {
        bld: Builder::new(backend),
        w: weights,
        stages: Vec::new(),
        folded: Vec::new(),
    };
    let views = ld.encode_views(config)?;
    let mut volumes = Vec::new();
    for g in config.grids() {
        ld.bld.set_phase(match g {
            GridName::Cart => Phase::Lift2Cart,
            GridName::Polar => Phase::Cart2Polar,
        });
        volumes.push((g, ld.lift_grid(config, tables, g, &views)?));
    }
    let levels = ld.cross_grid(config, tables, &volumes)?;
    ld.bld.set_phase(Phase::Decoder3d);
    let logits = ld.decode(config, &levels)?;
    let labels = ld.bld.op(Op::Argmax(ArgmaxParams), &[logits])?;
    ld.bld.pin(labels);
    let stages = ld.stages;
    for &(_, s) in &stages {
        ld.bld.pin(s);
    }
    Ok(Assembly {
        graph: ld.bld.finish()?,
        inputs: views.iter().map(|v| (v.view, v.input)).collect(),
        stages,
        folded: ld.folded,
        logits,
        labels,
    })
}

/// The [`Workspace`] of a graph.
fn workspace_of<B: Backend>(graph: &Graph<B>) -> Workspace {
    let (constants, activations, [enc2d, lift2cart, cart2polar, decoder3d]) = graph.buffer_bytes();
    Workspace {
        constants,
        activations,
        enc2d,
        lift2cart,
        cart2polar,
        decoder3d,
        op_scratch: graph.scratch_bytes(),
    }
}

impl Workspace {
    /// The network's buffers planned from the configuration, the weights and the tables
    /// without allocating them: the graph recorded on a shape-only backend. Equal to
    /// [`Network::workspace`] of the network built from the same three.
    pub fn plan(config: &ModelConfig, weights: &Weights, tables: &Tables) -> Result<Self> {
        Ok(workspace_of(
            &assemble(&mut Plan, config, weights, tables)?.graph,
        ))
    }

    /// Bytes of every buffer, constants and activations, and the largest op scratch.
    pub fn total(&self) -> usize {
        self.constants + self.activations + self.op_scratch
    }
}

/// The arithmetic and the compulsory memory traffic of one frame per paper Table 10 stage, in
/// [`Work::STAGES`] order: FLOPs as PyTorch's FLOP counter counts them on the reference
/// ([`decoder::Op::flops`]) and bytes with every operand of every step read once and its
/// output written once ([`decoder::Op::traffic_bytes`]), the two axes of a roofline.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Work {
    /// FLOPs per stage.
    pub flops: [u64; 4],
    /// Bytes per stage.
    pub bytes: [u64; 4],
}

impl Work {
    /// The stages' names: `2D enc+dec`, `Lift2Cart`, `Cart2Polar`, `3D decoder`.
    pub const STAGES: [&'static str; 4] = [
        Phase::Enc2d.name(),
        Phase::Lift2Cart.name(),
        Phase::Cart2Polar.name(),
        Phase::Decoder3d.name(),
    ];

    /// The work of a network planned from the configuration, the weights and the tables
    /// without allocating it (as [`Workspace::plan`]); equal to [`Network::work`].
    pub fn plan(config: &ModelConfig, weights: &Weights, tables: &Tables) -> Result<Self> {
        Ok(work_of(
            &assemble(&mut Plan, config, weights, tables)?.graph,
        ))
    }
}

/// The [`Work`] of a graph.
fn work_of<B: Backend>(graph: &Graph<B>) -> Work {
    let w = graph.work();
    Work {
        flops: w.map(|(f, _)| f),
        bytes: w.map(|(_, b)| b),
    }
}

/// Checks that `tables` were built for `config`'s views, grids, levels and scales.
fn check_tables(config: &ModelConfig, tables: &Tables) -> Result<()> {
    let fail = |m: String| {
        Err(Error::Tables {
            problem: format!("tables do not fit config `{}`: {m}", config.name),
        })
    };
    let cart = config.cartesian_grid()?;
    for l in 0..config.grid.levels as usize {
        let want = cart.level(l as u32).map(|g| g.dims()).ok();
        if tables.dims(GridName::Cart, l) != want {
            return fail(format!(
                "Cartesian level {l} is {:?}, need {want:?}",
                tables.dims(GridName::Cart, l)
            ));
        }
    }
    if config.grids().contains(&GridName::Polar) {
        let polar = config.polar_grid()?;
        for l in 0..config.grid.levels as usize {
            let want = polar.level(l as u32).map(|g| g.dims()).ok();
            if tables.dims(GridName::Polar, l) != want || tables.cross.len() <= l {
                return fail(format!(
                    "polar level {l} is {:?}, need {want:?} and its J",
                    tables.dims(GridName::Polar, l)
                ));
            }
        }
    }
    let views: Vec<ViewName> = tables.views.iter().map(|v| v.view).collect();
    if views != config.views() {
        return fail(format!("views {views:?}, need {:?}", config.views()));
    }
    for vt in &tables.views {
        let grids: Vec<GridName> = vt.grids.iter().map(|(g, _)| *g).collect();
        if grids != config.grids() {
            return fail(format!("grids {grids:?}, need {:?}", config.grids()));
        }
        for (_, levels) in &vt.grids {
            for lt in levels {
                let scales: Vec<u32> = lt.samples.iter().map(|s| s.scale).collect();
                if scales != config.scales {
                    return fail(format!("scales {scales:?}, need {:?}", config.scales));
                }
            }
        }
    }
    Ok(())
}
