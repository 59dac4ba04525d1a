//! [`Op`]: the seam's instruction set. One enum names every op with its params and its operand
//! layout; [`Op::output`] is the one place operand shapes and element types are checked, and
//! [`Op::run`] the one dispatch onto the op traits ([`Seam`]). Here too: the params struct of
//! each 3D op (its `output_shape` formula) and the [`Ops3d`] trait; the 2D ops' are `nn2d`'s,
//! the lifting ops' [`crate::flosp`]'s.

use alloc::format;

use nn2d::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams,
    ConcatParams, Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, Mlp, Ops2d, PointwiseParams,
    SqueezeExciteParams, SqueezeExciteProjectParams, UpsampleParams, conv_spatial, mlp_hidden,
};
use tensor::{Backend, BackendError, Checked, DType, Result, Shape, expect_shape};

use crate::flosp::{FlospParams, FlospScale, LiftOps, ScaleFusionParams, ScaleReduce};

fn rank(op: &'static str, what: &str, s: Shape, r: usize) -> Result<()> {
    if s.rank() == r {
        Ok(())
    } else {
        Err(BackendError::shape(
            op,
            format!("{what} {s} must have rank {r}"),
        ))
    }
}

fn bias(op: &'static str, b: Option<Shape>, c: usize) -> Result<()> {
    b.map_or(Ok(()), |b| expect_shape(op, "bias", b, Shape::from([c])))
}

/// Depthwise 3D convolution (`groups = C`): `kernel^3` (3 in the network), `stride` 1 or 2,
/// zero `padding` (1 in the network), dilation 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthwiseConv3dParams {
    /// Kernel size (cubic).
    pub kernel: usize,
    /// Stride (every axis).
    pub stride: usize,
    /// Zero padding (every side).
    pub padding: usize,
    /// Activation applied after the bias.
    pub act: Activation,
}

impl DepthwiseConv3dParams {
    /// Checks `x [X, Y, Z, C]`, `w [K, K, K, C]`, `bias [C]`; the output `[Xo, Yo, Zo, C]`,
    /// `Xo = (X + 2 padding - K) / stride + 1`.
    pub fn output_shape(&self, x: Shape, w: Shape, b: Option<Shape>) -> Result<Shape> {
        const OP: &str = "depthwise_conv3d";
        rank(OP, "x", x, 4)?;
        let (k, c) = (self.kernel, x.channels());
        expect_shape(OP, "w", w, Shape::from([k, k, k, c]))?;
        bias(OP, b, c)?;
        let [a, bb, cc] = conv_spatial(OP, x.spatial(), k, self.stride, self.padding)?;
        Ok(Shape::xyzc(a, bb, cc, c))
    }
}

/// A depthwise conv3d (its bias and activation) and the pointwise conv after it (bias, no
/// activation) as one op, plus the input when the op's flag says so: DWLite3D's
/// `x + W_pw act(dw(x) + b1) + b2`. Equal to [`DepthwiseConv3dParams`] then a pointwise conv
/// (then an add), without the depthwise output in memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthwisePointwise3dParams {
    /// The depthwise conv.
    pub dw: DepthwiseConv3dParams,
}

impl DepthwisePointwise3dParams {
    /// Checks `x [X, Y, Z, C]`, `w_dw [K, K, K, C]`, `b_dw [C]`, `w_pw [C, Cout]`,
    /// `b_pw [Cout]`; the output `[Xo, Yo, Zo, Cout]`, which must be `x`'s shape with the
    /// residual.
    pub fn output_shape(
        &self,
        x: Shape,
        w_dw: Shape,
        b_dw: Shape,
        w_pw: Shape,
        b_pw: Shape,
        residual: bool,
    ) -> Result<Shape> {
        const OP: &str = "depthwise_pointwise3d";
        let h = self.dw.output_shape(x, w_dw, Some(b_dw))?;
        rank(OP, "w_pw", w_pw, 2)?;
        expect_shape(
            OP,
            "w_pw",
            w_pw,
            Shape::from([h.channels(), w_pw.channels()]),
        )?;
        bias(OP, Some(b_pw), w_pw.channels())?;
        let out = h.with_channels(w_pw.channels());
        if residual {
            expect_shape(OP, "output (the residual is x)", out, x)?;
        }
        Ok(out)
    }
}

/// Dense 3D convolution (the 7x7x7 CBAM spatial conv, the 3x3x3 gate conv): `kernel^3`,
/// `stride`, zero `padding`, dilation 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conv3dParams {
    /// Kernel size (cubic).
    pub kernel: usize,
    /// Stride (every axis).
    pub stride: usize,
    /// Zero padding (every side).
    pub padding: usize,
    /// Activation applied after the bias.
    pub act: Activation,
}

impl Conv3dParams {
    /// Checks `x [X, Y, Z, Cin]`, `w [K, K, K, Cin, Cout]`, `bias [Cout]`; the output
    /// `[Xo, Yo, Zo, Cout]`.
    pub fn output_shape(&self, x: Shape, w: Shape, b: Option<Shape>) -> Result<Shape> {
        const OP: &str = "conv3d";
        rank(OP, "x", x, 4)?;
        rank(OP, "w", w, 5)?;
        let (k, cin, cout) = (self.kernel, x.channels(), w.channels());
        expect_shape(OP, "w", w, Shape::from([k, k, k, cin, cout]))?;
        bias(OP, b, cout)?;
        let [a, bb, cc] = conv_spatial(OP, x.spatial(), k, self.stride, self.padding)?;
        Ok(Shape::xyzc(a, bb, cc, cout))
    }
}

/// Gather of per-voxel features by index (`J`, polar -> Cartesian):
/// `out[n, c] = src[index[n], c]`, zeros where `index[n]` is `u32::MAX`
/// (`voxel::CrossIndex::NONE`) or otherwise out of range.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GatherParams {
    /// Spatial dims of the output (the Cartesian level's `[X, Y, Z]`).
    pub dims: [usize; 3],
}

impl GatherParams {
    /// Checks `src [..., C]` (any positions), `index [X * Y * Z]` of `u32`; the output
    /// `[X, Y, Z, C]`.
    pub fn output_shape(&self, src: Shape, index: Shape, index_dtype: DType) -> Result<Shape> {
        const OP: &str = "gather";
        let [x, y, z] = self.dims;
        expect_shape(OP, "index", index, Shape::from([x * y * z]))?;
        if index_dtype != DType::U32 {
            return Err(BackendError::DType {
                op: OP,
                expected: DType::U32,
                found: index_dtype,
            });
        }
        if src.rank() < 2 {
            return Err(BackendError::shape(
                OP,
                format!("src {src} has no positions"),
            ));
        }
        Ok(Shape::xyzc(x, y, z, src.channels()))
    }
}

/// [`GatherParams`]'s gather, then the pointwise conv of the gathered rows: `out[n] =
/// act(src[index[n]] w + bias)` (the zero row where `index[n]` is out of range), the
/// gathered tensor never stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GatherPointwiseParams {
    /// The gather.
    pub gather: GatherParams,
    /// The pointwise conv after it.
    pub pointwise: PointwiseParams,
}

impl GatherPointwiseParams {
    /// Checks `src [..., C]`, `index [X * Y * Z]` of `u32` ([`GatherParams::output_shape`]),
    /// `w [C, Cout]`, `bias [Cout]`; the output `[X, Y, Z, Cout]`.
    pub fn output_shape(
        &self,
        src: Shape,
        index: Shape,
        index_dtype: DType,
        w: Shape,
        bias: Option<Shape>,
    ) -> Result<Shape> {
        let gathered = self.gather.output_shape(src, index, index_dtype)?;
        self.pointwise.output_shape(gathered, w, bias)
    }
}

/// The pointwise conv of the channel concatenation of `a` and [`GatherParams`]'s gather of
/// `src`: `out[n] = act([a[n], src[index[n]]] w + bias)` (`src`'s part the zero row where
/// `index[n]` is out of range), neither the gathered tensor nor the concatenation stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GatherConcatPointwiseParams {
    /// The gather of the second input.
    pub gather: GatherParams,
    /// The pointwise conv of the concatenation (its weight's input channels `a`'s, then
    /// `src`'s).
    pub pointwise: PointwiseParams,
}

impl GatherConcatPointwiseParams {
    /// Checks `a [X, Y, Z, Ca]` (the gather's dims), `src [..., Cs]`, `index [X * Y * Z]` of
    /// `u32` ([`GatherParams::output_shape`]), `w [Ca + Cs, Cout]`, `bias [Cout]`; the output
    /// `[X, Y, Z, Cout]`.
    pub fn output_shape(
        &self,
        a: Shape,
        src: Shape,
        (index, index_dtype): (Shape, DType),
        w: Shape,
        bias: Option<Shape>,
    ) -> Result<Shape> {
        let gathered = self.gather.output_shape(src, index, index_dtype)?;
        let cc = ConcatConvParams {
            conv: ConcatConv::Pointwise(self.pointwise),
        };
        cc.output_shape(a, gathered, w, bias)
    }
}

/// CBAM channel attention: `a = sigmoid(MLP(GAP(x)) + MLP(GMP(x)))` with the MLP
/// `W2 act(W1 v + b1) + b2` applied to each pooled vector (so `b2` counts twice, as in
/// CBAM), `out = x * a[c]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CbamChannelParams {
    /// Activation inside the MLP (ReLU in CBAM).
    pub act: Activation,
}

impl CbamChannelParams {
    /// Checks `x [..., C]` (at least one position) and the MLP `C -> H -> C`; the output has
    /// the shape of `x`.
    pub fn output_shape(
        &self,
        x: Shape,
        w1: Shape,
        b1: Shape,
        w2: Shape,
        b2: Shape,
    ) -> Result<Shape> {
        if x.rank() < 2 || x.positions() == 0 {
            return Err(BackendError::shape(
                "cbam_channel",
                format!("x {x} has no positions"),
            ));
        }
        mlp_hidden("cbam_channel", x.channels(), w1, b1, w2, b2)?;
        Ok(x)
    }
}

/// CBAM spatial attention of a volume: `m = [mean_c x; max_c x]` (`[X, Y, Z, 2]`, mean first),
/// `a = sigmoid(conv3d(m, w, b))` with a `kernel^3` conv, stride 1, zero padding
/// `kernel / 2`, `out = x * a` (broadcast over channels).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CbamSpatialParams {
    /// Odd kernel size (7 in the network).
    pub kernel: usize,
}

impl CbamSpatialParams {
    /// Checks `x [X, Y, Z, C]`, `w [K, K, K, 2, 1]`, `b [1]`; the output has the shape of `x`.
    pub fn output_shape(&self, x: Shape, w: Shape, b: Shape) -> Result<Shape> {
        const OP: &str = "cbam_spatial";
        rank(OP, "x", x, 4)?;
        if self.kernel.is_multiple_of(2) {
            return Err(BackendError::shape(
                OP,
                format!("kernel {} is even", self.kernel),
            ));
        }
        let k = self.kernel;
        expect_shape(OP, "w", w, Shape::from([k, k, k, 2, 1]))?;
        expect_shape(OP, "b", b, Shape::from([1]))?;
        Ok(x)
    }
}

/// A whole CBAM block: [`CbamChannelParams`]'s channel attention, then
/// [`CbamSpatialParams`]'s spatial attention of its output, `out = (x * a_c[c]) * a_s`, the
/// channel-attended volume never stored.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CbamParams {
    /// The channel attention.
    pub channel: CbamChannelParams,
    /// The spatial attention after it.
    pub spatial: CbamSpatialParams,
}

impl CbamParams {
    /// Checks `x [X, Y, Z, C]`, the channel MLP `C -> H -> C` and the spatial conv `w [K, K, K,
    /// 2, 1]`, `b [1]`; the output has the shape of `x`.
    #[allow(clippy::too_many_arguments)]
    pub fn output_shape(
        &self,
        x: Shape,
        w1: Shape,
        b1: Shape,
        w2: Shape,
        b2: Shape,
        w: Shape,
        b: Shape,
    ) -> Result<Shape> {
        let attended = self.channel.output_shape(x, w1, b1, w2, b2)?;
        self.spatial.output_shape(attended, w, b)
    }
}

/// GradEnergy3D: `out[v] = (1 / C) sum_c sum_{axis} ((x[v + e] - x[v - e]) / 2)^2` over the
/// three axes, with replicate border (indices clamped into the volume).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct GradEnergyParams;

impl GradEnergyParams {
    /// Checks `x [X, Y, Z, C]`; the output `[X, Y, Z, 1]`.
    pub fn output_shape(&self, x: Shape) -> Result<Shape> {
        rank("grad_energy", "x", x, 4)?;
        Ok(x.with_channels(1))
    }
}

/// How the AMoE gate turns logits into expert weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Routing {
    /// `softmax` over the `K` logits.
    Softmax,
    /// Softmax over the `k` largest logits, zero for the others (ties: the lower expert wins).
    TopK(usize),
    /// `1 / K` for every expert (the logits are not read).
    Uniform,
}

/// Per-voxel gate: logits `[..., K]` to expert weights `[..., K]` by [`Routing`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GateParams {
    /// Softmax, top-k or uniform.
    pub routing: Routing,
}

impl GateParams {
    /// Checks `logits [..., K]` (`1 <= k <= K` for top-k); the output has the same shape.
    pub fn output_shape(&self, logits: Shape) -> Result<Shape> {
        let top = match self.routing {
            Routing::TopK(k) => Some(k),
            _ => None,
        };
        if let Some(k) = top.filter(|&k| k == 0 || k > logits.channels()) {
            return Err(BackendError::shape(
                "gate",
                format!("top-{k} of {} experts", logits.channels()),
            ));
        }
        Ok(logits)
    }
}

/// Expert mixture `out = y + sum_k g[k] E_k(y)`, `E_k(y) = W2_k act(W1_k y + b1_k) + b2_k`
/// per voxel, with the experts' [`Mlp`] weights stacked: `w1 [K, C, H]`, `b1 [K, H]`,
/// `w2 [K, H, C]`, `b2 [K, C]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpertMixtureParams {
    /// Activation inside each expert (GELU in the network).
    pub act: Activation,
}

impl ExpertMixtureParams {
    /// Checks `y [..., C]`, `gates [..., K]` and the stacked experts; the output has the shape
    /// of `y`.
    pub fn output_shape(
        &self,
        y: Shape,
        gates: Shape,
        w1: Shape,
        b1: Shape,
        w2: Shape,
        b2: Shape,
    ) -> Result<Shape> {
        const OP: &str = "expert_mixture";
        let (c, k) = (y.channels(), gates.channels());
        if k == 0 {
            return Err(BackendError::shape(OP, "no experts"));
        }
        expect_shape(OP, "gates", gates, y.with_channels(k))?;
        rank(OP, "w1", w1, 3)?;
        let h = w1.channels();
        expect_shape(OP, "w1", w1, Shape::from([k, c, h]))?;
        expect_shape(OP, "b1", b1, Shape::from([k, h]))?;
        expect_shape(OP, "w2", w2, Shape::from([k, h, c]))?;
        expect_shape(OP, "b2", b2, Shape::from([k, c]))?;
        Ok(y)
    }
}

/// Argmax over channels to `u8` labels (ties: the lower channel; `C <= 256`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ArgmaxParams;

impl ArgmaxParams {
    /// Checks `x [..., C]` (rank >= 2, `1 <= C <= 256`); the output `[...]` of `u8`.
    pub fn output_shape(&self, x: Shape) -> Result<Shape> {
        if x.rank() < 2 || x.channels() == 0 || x.channels() > 256 {
            return Err(BackendError::shape(
                "argmax",
                format!("x {x}: need rank >= 2, 1..=256 channels"),
            ));
        }
        x.without_channels()
    }
}

/// The 3D ops of the seam (DWLite3D, polar-to-Cartesian gather, AMoE-3D, head), called
/// through [`crate::Op::run`]. Every method follows the contract of [`tensor::Backend`]:
/// operands by reference (checked), a caller-allocated `out` of the params struct's
/// `output_shape`, fully overwritten; `f32` unless said otherwise. Pointwise 1x1x1 convs,
/// norms and adds are `nn2d::Ops2d`'s (rank-generic).
pub trait Ops3d: Backend {
    /// Depthwise conv3d: `out[v, c] = act(bias[c] + sum_t xpad[v*s + t, c] w[t, c])`. Shapes:
    /// [`DepthwiseConv3dParams::output_shape`].
    fn depthwise_conv3d(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<DepthwiseConv3dParams>,
    ) -> Result<()>;

    /// Depthwise conv3d, then the pointwise conv, then `+ x` when `residual` (see
    /// [`DepthwisePointwise3dParams`]).
    #[allow(clippy::too_many_arguments)]
    fn depthwise_pointwise3d(
        &mut self,
        x: &Self::Tensor,
        w_dw: &Self::Tensor,
        b_dw: &Self::Tensor,
        w_pw: &Self::Tensor,
        b_pw: &Self::Tensor,
        residual: bool,
        out: &mut Self::Tensor,
        p: &Checked<DepthwisePointwise3dParams>,
    ) -> Result<()>;

    /// Dense conv3d: `out[v, o] = act(bias[o] + sum_{t, c} xpad[v*s + t, c] w[t, c, o])`.
    /// Shapes: [`Conv3dParams::output_shape`].
    fn conv3d(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<Conv3dParams>,
    ) -> Result<()>;

    /// Trilinear upsampling of `[X, Y, Z, C]` by an integer factor, `align_corners=False`
    /// (see [`UpsampleParams`], with `spatial = 3`).
    fn upsample_trilinear(
        &mut self,
        x: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()>;

    /// [`Ops3d::upsample_trilinear`] of `x`, plus `skip` (the upsampled shape): `out = up(x) +
    /// skip`, the upsampled tensor never stored.
    fn upsample_add(
        &mut self,
        x: &Self::Tensor,
        skip: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()>;

    /// Gather by index (see [`GatherParams`]); `index` is `u32`.
    fn gather(
        &mut self,
        src: &Self::Tensor,
        index: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GatherParams>,
    ) -> Result<()>;

    /// The gather, then the pointwise conv of its rows (see [`GatherPointwiseParams`]);
    /// `index` is `u32`.
    fn gather_pointwise(
        &mut self,
        src: &Self::Tensor,
        index: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<GatherPointwiseParams>,
    ) -> Result<()>;

    /// The pointwise conv of `[a, gather(src)]` (see [`GatherConcatPointwiseParams`]);
    /// `index` is `u32`.
    #[allow(clippy::too_many_arguments)]
    fn gather_concat_pointwise(
        &mut self,
        a: &Self::Tensor,
        src: &Self::Tensor,
        index: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<GatherConcatPointwiseParams>,
    ) -> Result<()>;

    /// CBAM channel attention (see [`CbamChannelParams`]).
    fn cbam_channel(
        &mut self,
        x: &Self::Tensor,
        mlp: Mlp<'_, Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<CbamChannelParams>,
    ) -> Result<()>;

    /// CBAM spatial attention (see [`CbamSpatialParams`]).
    fn cbam_spatial(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        b: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<CbamSpatialParams>,
    ) -> Result<()>;

    /// CBAM's channel attention, then its spatial attention (see [`CbamParams`]).
    fn cbam(
        &mut self,
        x: &Self::Tensor,
        mlp: Mlp<'_, Self::Tensor>,
        w: &Self::Tensor,
        b: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<CbamParams>,
    ) -> Result<()>;

    /// GradEnergy3D (see [`GradEnergyParams`]).
    fn grad_energy(
        &mut self,
        x: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GradEnergyParams>,
    ) -> Result<()>;

    /// Gate logits to expert weights (see [`GateParams`]).
    fn gate(
        &mut self,
        logits: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GateParams>,
    ) -> Result<()>;

    /// Expert mixture (see [`ExpertMixtureParams`]); `experts` holds the stacked weights.
    fn expert_mixture(
        &mut self,
        y: &Self::Tensor,
        gates: &Self::Tensor,
        experts: Mlp<'_, Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<ExpertMixtureParams>,
    ) -> Result<()>;

    /// Argmax over channels into a `u8` tensor (see [`ArgmaxParams`]).
    fn argmax(
        &mut self,
        x: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<ArgmaxParams>,
    ) -> Result<()>;
}

/// A backend that runs every op of the seam: the three op traits.
pub trait Seam: Ops2d + Ops3d + LiftOps {}

impl<B: Ops2d + Ops3d + LiftOps> Seam for B {}

/// One op of the seam with its params and its operand layout (the operand order of
/// [`Op::output`] and [`Op::run`] is given per variant; `?` marks an operand present when the
/// variant's flag says so). Every operand is `f32` unless said otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Op {
    /// `[x, w, bias?]`: dense conv2d ([`Ops2d::conv2d`]); the flag: with a bias.
    Conv2d(Conv2dParams, bool),
    /// `[x, w, bias?]`: depthwise conv2d.
    DepthwiseConv2d(DepthwiseConv2dParams, bool),
    /// `[x, w, bias?]`: pointwise 1x1 / 1x1x1 conv of any channels-last tensor.
    Pointwise(PointwiseParams, bool),
    /// `[x, w, bias?]`: linear layer on `[In]` or `[N, In]`.
    Linear(LinearParams, bool),
    /// `[x, bias?]`: per-channel bias and activation.
    BiasAct(BiasActParams, bool),
    /// `[x, scale, shift]`: folded BatchNorm.
    BatchNorm(BatchNormParams),
    /// `[x, gamma, beta]`: GroupNorm.
    GroupNorm(GroupNormParams),
    /// `[x, w1, b1, w2, b2]`: squeeze-excite.
    SqueezeExcite(SqueezeExciteParams),
    /// `[x]`: global average or max pooling.
    GlobalPool(GlobalPoolParams),
    /// `[x]` of `[H, W, C]`: bilinear upsampling.
    UpsampleBilinear(UpsampleParams),
    /// `[x_1 .. x_n]`, `1 <= n <=` [`Op::MAX_CONCAT`]: concatenation along channels.
    Concat(ConcatParams),
    /// `[a, b]`: elementwise sum and activation.
    Add(AddParams),
    /// `[x, w, bias?]`: depthwise conv3d.
    DepthwiseConv3d(DepthwiseConv3dParams, bool),
    /// `[x, w, bias?]`: dense conv3d.
    Conv3d(Conv3dParams, bool),
    /// `[x]` of `[X, Y, Z, C]`: trilinear upsampling.
    UpsampleTrilinear(UpsampleParams),
    /// `[src, index]`, `index` of `u32`: gather by index.
    Gather(GatherParams),
    /// `[x, w1, b1, w2, b2]`: CBAM channel attention.
    CbamChannel(CbamChannelParams),
    /// `[x, w, b]`: CBAM spatial attention.
    CbamSpatial(CbamSpatialParams),
    /// `[x]`: GradEnergy3D.
    GradEnergy(GradEnergyParams),
    /// `[logits]`: the AMoE gate.
    Gate(GateParams),
    /// `[y, gates, w1, b1, w2, b2]`: the expert mixture.
    ExpertMixture(ExpertMixtureParams),
    /// `[x]`: argmax over channels; the output is `u8`.
    Argmax(ArgmaxParams),
    /// `[features, positions, offset?]` per scale, then `mask` (`u32`): FLoSP lifting of
    /// `scales` scales (`1 ..=` [`Op::MAX_SCALES`]); the flag: every scale has a GDC offset.
    Flosp(FlospParams, usize, bool),
    /// `[stacked, w, b]`: softmax scale fusion.
    ScaleFusion(ScaleFusionParams),
    /// `[x, w1, b1, w2, b2, wp, bias, resid?]`: squeeze-excite then the projection; the flag:
    /// with a residual.
    SqueezeExciteProject(SqueezeExciteProjectParams, bool),
    /// `[features, positions, offset?]` per scale, then `mask` (`u32`), `w`, `b`: FLoSP with
    /// the scales stacked (`reduce` must be [`ScaleReduce::Stack`]) and their softmax fusion
    /// in one op (the output `[X, Y, Z, C]`); the flag as [`Op::Flosp`]'s.
    FlospSoftmax(FlospParams, usize, bool),
    /// `[x, w_dw, b_dw, w_pw, b_pw]`: depthwise conv3d then pointwise; the flag: `+ x`.
    DepthwisePointwise3d(DepthwisePointwise3dParams, bool),
    /// `[x, w_e, b_e, w_d, b_d]`: the expand conv, then the depthwise conv2d on its output.
    ExpandDepthwise2d(ExpandDepthwise2dParams),
    /// `[x, w_e, b_e, w_d, b_d, w1, b1, w2, b2, wp, bias]` (`w_e, b_e` only when the params
    /// have an expand conv): an MBConv block after its input (residual `+ x` per the params).
    MbConv2d(MbConv2dParams),
    /// `[a, b, w, bias?]`: the conv of the channel concatenation `[a, b]`; the flag: with a
    /// bias.
    ConcatConv(ConcatConvParams, bool),
    /// `[x, skip]`: trilinear upsampling of `x [X, Y, Z, C]`, plus `skip` of the upsampled
    /// shape.
    UpsampleAdd(UpsampleParams),
    /// `[src, index, w, bias?]`, `index` of `u32`: the gather, then the pointwise conv; the
    /// flag: with a bias.
    GatherPointwise(GatherPointwiseParams, bool),
    /// `[x, w1, b1, w2, b2, w, b]`: CBAM's channel attention (the MLP `w1 .. b2`), then its
    /// spatial attention (the conv `w`, `b`).
    Cbam(CbamParams),
    /// `[a, src, index, w, bias?]`, `index` of `u32`: the pointwise conv of `a` concatenated
    /// with the gather of `src`; the flag: with a bias.
    GatherConcatPointwise(GatherConcatPointwiseParams, bool),
}

/// Most operands of one op ([`Op::MAX_SCALES`] FLoSP scales with offsets, the mask and the
/// softmax fusion's two weights).
pub const MAX_OPERANDS: usize = 3 * Op::MAX_SCALES + 3;

impl Op {
    /// Most inputs of one [`Op::Concat`].
    pub const MAX_CONCAT: usize = 8;
    /// Most feature scales of one [`Op::Flosp`] or [`Op::ScaleFusion`].
    pub const MAX_SCALES: usize = crate::flosp::MAX_SCALES;

    /// Every op's name (the op-trait method it dispatches to), in the enum's order.
    pub const NAMES: [&'static str; 34] = [
        "conv2d",
        "depthwise_conv2d",
        "pointwise",
        "linear",
        "bias_act",
        "batch_norm",
        "group_norm",
        "squeeze_excite",
        "global_pool",
        "upsample_bilinear",
        "concat",
        "add",
        "depthwise_conv3d",
        "conv3d",
        "upsample_trilinear",
        "gather",
        "cbam_channel",
        "cbam_spatial",
        "grad_energy",
        "gate",
        "expert_mixture",
        "argmax",
        "flosp",
        "scale_fusion",
        "squeeze_excite_project",
        "flosp_softmax",
        "depthwise_pointwise3d",
        "expand_depthwise2d",
        "mbconv2d",
        "concat_conv",
        "upsample_add",
        "gather_pointwise",
        "cbam",
        "gather_concat_pointwise",
    ];

    /// The op's position in [`Op::NAMES`].
    pub const fn index(&self) -> usize {
        match self {
            Self::Conv2d(..) => 0,
            Self::DepthwiseConv2d(..) => 1,
            Self::Pointwise(..) => 2,
            Self::Linear(..) => 3,
            Self::BiasAct(..) => 4,
            Self::BatchNorm(_) => 5,
            Self::GroupNorm(_) => 6,
            Self::SqueezeExcite(_) => 7,
            Self::GlobalPool(_) => 8,
            Self::UpsampleBilinear(_) => 9,
            Self::Concat(_) => 10,
            Self::Add(_) => 11,
            Self::DepthwiseConv3d(..) => 12,
            Self::Conv3d(..) => 13,
            Self::UpsampleTrilinear(_) => 14,
            Self::Gather(_) => 15,
            Self::CbamChannel(_) => 16,
            Self::CbamSpatial(_) => 17,
            Self::GradEnergy(_) => 18,
            Self::Gate(_) => 19,
            Self::ExpertMixture(_) => 20,
            Self::Argmax(_) => 21,
            Self::Flosp(..) => 22,
            Self::ScaleFusion(_) => 23,
            Self::SqueezeExciteProject(..) => 24,
            Self::FlospSoftmax(..) => 25,
            Self::DepthwisePointwise3d(..) => 26,
            Self::ExpandDepthwise2d(_) => 27,
            Self::MbConv2d(_) => 28,
            Self::ConcatConv(..) => 29,
            Self::UpsampleAdd(_) => 30,
            Self::GatherPointwise(..) => 31,
            Self::Cbam(_) => 32,
            Self::GatherConcatPointwise(..) => 33,
        }
    }

    /// The op's name (the op-trait method it dispatches to).
    pub const fn name(&self) -> &'static str {
        Self::NAMES[self.index()]
    }

    /// The number of operands the layout takes, or `None` for [`Op::Concat`] (any number in
    /// `1 ..=` [`Op::MAX_CONCAT`]).
    pub fn arity(&self) -> Option<usize> {
        let with = usize::from;
        Some(match *self {
            Self::Conv2d(_, b)
            | Self::DepthwiseConv2d(_, b)
            | Self::Pointwise(_, b)
            | Self::Linear(_, b)
            | Self::DepthwiseConv3d(_, b)
            | Self::Conv3d(_, b) => 2 + with(b),
            Self::BiasAct(_, b) => 1 + with(b),
            Self::ConcatConv(_, b) | Self::GatherPointwise(_, b) => 3 + with(b),
            Self::BatchNorm(_) | Self::GroupNorm(_) | Self::CbamSpatial(_) => 3,
            Self::ScaleFusion(_) => 3,
            Self::SqueezeExcite(_)
            | Self::CbamChannel(_)
            | Self::DepthwisePointwise3d(..)
            | Self::ExpandDepthwise2d(_) => 5,
            Self::ExpertMixture(_) => 6,
            Self::Cbam(_) => 7,
            Self::GatherConcatPointwise(_, b) => 4 + with(b),
            Self::SqueezeExciteProject(_, r) => 7 + with(r),
            Self::MbConv2d(p) => 9 + p.expand_operands(),
            Self::GlobalPool(_)
            | Self::UpsampleBilinear(_)
            | Self::UpsampleTrilinear(_)
            | Self::GradEnergy(_)
            | Self::Gate(_)
            | Self::Argmax(_) => 1,
            Self::Add(_) | Self::Gather(_) | Self::UpsampleAdd(_) => 2,
            Self::Concat(_) => return None,
            Self::Flosp(_, scales, offsets) => scales * (2 + with(offsets)) + 1,
            Self::FlospSoftmax(_, scales, offsets) => scales * (2 + with(offsets)) + 3,
        })
    }

    /// The element type operand `i` must have: `u32` for the gather index and the FLoSP
    /// mask, `f32` otherwise.
    fn operand_dtype(&self, i: usize, count: usize) -> DType {
        match self {
            Self::Gather(_) | Self::GatherPointwise(..) if i == 1 => DType::U32,
            Self::GatherConcatPointwise(..) if i == 2 => DType::U32,
            Self::Flosp(..) if i + 1 == count => DType::U32,
            Self::FlospSoftmax(..) if i + 3 == count => DType::U32,
            _ => DType::F32,
        }
    }

    /// Checks `operands` (shape and element type of each, in the variant's layout) against
    /// the op's rule and returns the output's shape and element type: the only shape check of
    /// the seam (backends compute without checking again).
    ///
    /// # Errors
    /// A shape or dtype error naming the op and the operand.
    pub fn output(&self, operands: &[(Shape, DType)]) -> Result<(Shape, DType)> {
        let op = self.name();
        let n = operands.len();
        match self.arity() {
            Some(want) if want != n => {
                return Err(BackendError::shape(
                    op,
                    format!("{n} operands, the layout takes {want}"),
                ));
            }
            None if n == 0 || n > Self::MAX_CONCAT => {
                return Err(BackendError::shape(
                    op,
                    format!("{n} inputs, need 1 to {}", Self::MAX_CONCAT),
                ));
            }
            _ => {}
        }
        for (i, &(_, found)) in operands.iter().enumerate() {
            let expected = self.operand_dtype(i, n);
            if found != expected {
                return Err(BackendError::DType {
                    op,
                    expected,
                    found,
                });
            }
        }
        let s = |i: usize| operands[i].0;
        let opt = |has: bool, i: usize| has.then(|| s(i));
        let shape = match self {
            Self::Conv2d(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::DepthwiseConv2d(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::Pointwise(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::ConcatConv(p, b) => p.output_shape(s(0), s(1), s(2), opt(*b, 3))?,
            Self::Linear(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::BiasAct(p, b) => p.output_shape(s(0), opt(*b, 1))?,
            Self::BatchNorm(p) => p.output_shape(s(0), s(1), s(2))?,
            Self::GroupNorm(p) => p.output_shape(s(0), s(1), s(2))?,
            Self::SqueezeExcite(p) => p.output_shape(s(0), s(1), s(2), s(3), s(4))?,
            Self::GlobalPool(p) => p.output_shape(s(0))?,
            Self::UpsampleBilinear(p) => p.output_shape(s(0), 2)?,
            Self::Concat(p) => {
                let mut shapes = [s(0); Self::MAX_CONCAT];
                for (d, &(sh, _)) in shapes.iter_mut().zip(operands) {
                    *d = sh;
                }
                p.output_shape(&shapes[..n])?
            }
            Self::Add(p) => p.output_shape(s(0), s(1))?,
            Self::DepthwiseConv3d(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::Conv3d(p, b) => p.output_shape(s(0), s(1), opt(*b, 2))?,
            Self::UpsampleTrilinear(p) => p.output_shape(s(0), 3)?,
            Self::UpsampleAdd(p) => {
                let up = p.output_shape(s(0), 3)?;
                expect_shape(op, "skip", s(1), up)?;
                up
            }
            Self::Gather(p) => p.output_shape(s(0), s(1), operands[1].1)?,
            Self::GatherPointwise(p, b) => {
                p.output_shape(s(0), s(1), operands[1].1, s(2), opt(*b, 3))?
            }
            Self::CbamChannel(p) => p.output_shape(s(0), s(1), s(2), s(3), s(4))?,
            Self::CbamSpatial(p) => p.output_shape(s(0), s(1), s(2))?,
            Self::Cbam(p) => p.output_shape(s(0), s(1), s(2), s(3), s(4), s(5), s(6))?,
            Self::GatherConcatPointwise(p, b) => {
                p.output_shape(s(0), s(1), operands[2], s(3), opt(*b, 4))?
            }
            Self::GradEnergy(p) => p.output_shape(s(0))?,
            Self::Gate(p) => p.output_shape(s(0))?,
            Self::ExpertMixture(p) => p.output_shape(s(0), s(1), s(2), s(3), s(4), s(5))?,
            Self::Argmax(p) => p.output_shape(s(0))?,
            Self::Flosp(p, scales, offsets) => lifted(op, p, *scales, *offsets, &operands[..n])?,
            Self::DepthwisePointwise3d(p, r) => p.output_shape(s(0), s(1), s(2), s(3), s(4), *r)?,
            Self::ExpandDepthwise2d(p) => p.output_shape(s(0), s(1), s(2), s(3), s(4))?,
            Self::FlospSoftmax(p, scales, offsets) => {
                if p.reduce != ScaleReduce::Stack {
                    return Err(BackendError::shape(
                        op,
                        "the scales it fuses must be stacked (reduce Stack)",
                    ));
                }
                let stacked = lifted(op, p, *scales, *offsets, &operands[..n - 2])?;
                ScaleFusionParams { scales: *scales }.output_shape(stacked, s(n - 2), s(n - 1))?
            }
            Self::ScaleFusion(p) => p.output_shape(s(0), s(1), s(2))?,
            Self::SqueezeExciteProject(p, r) => {
                p.output_shape(s(0), s(1), s(2), s(3), s(4), s(5), s(6), opt(*r, 7))?
            }
            Self::MbConv2d(p) => {
                let e = p.expand_operands();
                let mlp = [s(e + 3), s(e + 4), s(e + 5), s(e + 6)];
                let expand = p.expand.map(|_| [s(1), s(2)]);
                p.output_shape(s(0), expand, s(e + 1), s(e + 2), mlp, s(e + 7), s(e + 8))?
            }
        };
        let dtype = match self {
            Self::Argmax(_) => DType::U8,
            _ => DType::F32,
        };
        Ok((shape, dtype))
    }

    /// The op's arithmetic as PyTorch's FLOP counter (`torch.utils.flop_counter`) counts it on
    /// the reference network: two FLOPs per multiply-accumulate of a convolution, matrix
    /// product or linear layer, that is `2 P |w|` for `P` output positions and a weight of
    /// `|w|` elements (dense, depthwise and pointwise alike; the experts of a mixture each
    /// over every position, the channel-attention MLPs once per pooled vector); elementwise
    /// work, norms, pooling, sampling and reductions count zero. `operands` are the shapes in
    /// the variant's layout, `out` the output's ([`Op::output`]).
    pub fn flops(&self, operands: &[Shape], out: Shape) -> u64 {
        let len = |i: usize| operands.get(i).map_or(0, |s| s.len() as u64);
        let positions = out.positions() as u64;
        // an expand conv's positions: its input's
        let inputs = operands.first().map_or(0, |s| s.positions() as u64);
        let macs = match self {
            Self::Conv2d(..)
            | Self::DepthwiseConv2d(..)
            | Self::Pointwise(..)
            | Self::Linear(..)
            | Self::DepthwiseConv3d(..)
            | Self::Conv3d(..)
            | Self::CbamSpatial(_) => positions * len(1),
            Self::ConcatConv(..) | Self::GatherPointwise(..) => positions * len(2),
            Self::SqueezeExcite(_) => len(1) + len(3),
            Self::SqueezeExciteProject(..) => len(1) + len(3) + positions * len(5),
            Self::MbConv2d(p) => {
                let e = p.expand_operands();
                inputs * if e > 0 { len(1) } else { 0 }
                    + positions * len(e + 1)
                    + len(e + 3)
                    + len(e + 5)
                    + positions * len(e + 7)
            }
            Self::DepthwisePointwise3d(..) => positions * (len(1) + len(3)),
            Self::ExpandDepthwise2d(_) => inputs * len(1) + positions * len(3),
            Self::CbamChannel(_) => 2 * (len(1) + len(3)),
            Self::Cbam(_) => 2 * (len(1) + len(3)) + positions * len(5),
            Self::GatherConcatPointwise(..) => positions * len(3),
            Self::ExpertMixture(_) => positions * (len(2) + len(4)),
            _ => 0,
        };
        2 * macs
    }

    /// The `f32` elements of the intermediate the op holds whole between two passes, beside its
    /// operands and output: [`Op::MbConv2d`]'s depthwise output (`Ho Wo C`, as squeeze-excite
    /// pools all of it before the projection reads it); 0 for the others, whose scratch is a
    /// few cache-sized blocks. `operands` and `out` as [`Op::flops`] takes them.
    pub fn scratch_elements(&self, operands: &[Shape], out: Shape) -> usize {
        match self {
            Self::MbConv2d(p) => {
                let b_d = p.expand_operands() + 2;
                out.positions() * operands.get(b_d).map_or(0, |s| s.channels())
            }
            _ => 0,
        }
    }

    /// The bytes the op must move at least: every operand read once and the output written
    /// once (the roofline's compulsory traffic; a gather or a sampling may read less of its
    /// source, a kernel that re-reads more).
    pub fn traffic_bytes(operands: &[(Shape, DType)], out: (Shape, DType)) -> u64 {
        operands
            .iter()
            .chain([&out])
            .map(|(s, d)| (s.len() * d.size()) as u64)
            .sum()
    }

    /// Checks the operands and `out` ([`Op::output`]) and runs the op on `b`: the one dispatch
    /// of the seam, the path the network and the conformance suite both take.
    ///
    /// # Errors
    /// [`Op::output`]'s errors, a shape error where `out` does not have the output's shape
    /// and type, and the backend's own.
    pub fn run<B: Seam>(
        &self,
        b: &mut B,
        operands: &[&B::Tensor],
        out: &mut B::Tensor,
    ) -> Result<()> {
        let op = self.name();
        let n = operands.len();
        if n > MAX_OPERANDS {
            return Err(BackendError::shape(op, format!("{n} operands")));
        }
        let mut shapes = [(Shape::from([1]), DType::F32); MAX_OPERANDS];
        for (s, t) in shapes.iter_mut().zip(operands) {
            *s = (b.shape(t), b.dtype(t));
        }
        let (shape, dtype) = self.output(&shapes[..n])?;
        expect_shape(op, "out", b.shape(out), shape)?;
        if b.dtype(out) != dtype {
            return Err(BackendError::DType {
                op,
                expected: dtype,
                found: b.dtype(out),
            });
        }
        // SAFETY (for every `Checked::assume` below): `output` accepted exactly these operands
        // and `out` has the shape and type it computed.
        self.dispatch(b, operands, out)
    }

    /// The call of the op's trait method, after [`Op::run`]'s checks.
    fn dispatch<B: Seam>(&self, b: &mut B, t: &[&B::Tensor], out: &mut B::Tensor) -> Result<()> {
        macro_rules! ok {
            ($p:expr) => {
                // SAFETY: only `run` calls `dispatch`, after `output` accepted the operands.
                &unsafe { Checked::assume($p) }
            };
        }
        let opt = |has: bool, i: usize| has.then(|| t[i]);
        let mlp = |i: usize| Mlp {
            w1: t[i],
            b1: t[i + 1],
            w2: t[i + 2],
            b2: t[i + 3],
        };
        match *self {
            Self::Conv2d(p, bi) => b.conv2d(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::DepthwiseConv2d(p, bi) => b.depthwise_conv2d(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::Pointwise(p, bi) => b.pointwise(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::ConcatConv(p, bi) => b.concat_conv(t[0], t[1], t[2], opt(bi, 3), out, ok!(p)),
            Self::Linear(p, bi) => b.linear(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::BiasAct(p, bi) => b.bias_act(t[0], opt(bi, 1), out, ok!(p)),
            Self::BatchNorm(p) => b.batch_norm(t[0], t[1], t[2], out, ok!(p)),
            Self::GroupNorm(p) => b.group_norm(t[0], t[1], t[2], out, ok!(p)),
            Self::SqueezeExcite(p) => b.squeeze_excite(t[0], mlp(1), out, ok!(p)),
            Self::GlobalPool(p) => b.global_pool(t[0], out, ok!(p)),
            Self::UpsampleBilinear(p) => b.upsample_bilinear(t[0], out, ok!(p)),
            Self::Concat(p) => b.concat(t, out, ok!(p)),
            Self::Add(p) => b.add(t[0], t[1], out, ok!(p)),
            Self::DepthwiseConv3d(p, bi) => b.depthwise_conv3d(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::Conv3d(p, bi) => b.conv3d(t[0], t[1], opt(bi, 2), out, ok!(p)),
            Self::UpsampleTrilinear(p) => b.upsample_trilinear(t[0], out, ok!(p)),
            Self::UpsampleAdd(p) => b.upsample_add(t[0], t[1], out, ok!(p)),
            Self::Gather(p) => b.gather(t[0], t[1], out, ok!(p)),
            Self::GatherPointwise(p, bi) => {
                b.gather_pointwise(t[0], t[1], t[2], opt(bi, 3), out, ok!(p))
            }
            Self::CbamChannel(p) => b.cbam_channel(t[0], mlp(1), out, ok!(p)),
            Self::CbamSpatial(p) => b.cbam_spatial(t[0], t[1], t[2], out, ok!(p)),
            Self::Cbam(p) => b.cbam(t[0], mlp(1), t[5], t[6], out, ok!(p)),
            Self::GatherConcatPointwise(p, bi) => {
                b.gather_concat_pointwise(t[0], t[1], t[2], t[3], opt(bi, 4), out, ok!(p))
            }
            Self::GradEnergy(p) => b.grad_energy(t[0], out, ok!(p)),
            Self::Gate(p) => b.gate(t[0], out, ok!(p)),
            Self::ExpertMixture(p) => b.expert_mixture(t[0], t[1], mlp(2), out, ok!(p)),
            Self::Argmax(p) => b.argmax(t[0], out, ok!(p)),
            Self::Flosp(p, scales, offsets) => {
                let list = scale_list(scales, offsets, |i| t[i]);
                b.flosp(&list[..scales], t[t.len() - 1], out, ok!(p))
            }
            Self::DepthwisePointwise3d(p, r) => {
                b.depthwise_pointwise3d(t[0], t[1], t[2], t[3], t[4], r, out, ok!(p))
            }
            Self::ExpandDepthwise2d(p) => {
                b.expand_depthwise2d(t[0], t[1], t[2], t[3], t[4], out, ok!(p))
            }
            Self::FlospSoftmax(p, scales, offsets) => {
                let list = scale_list(scales, offsets, |i| t[i]);
                let n = t.len();
                b.flosp_softmax(&list[..scales], t[n - 3], t[n - 2], t[n - 1], out, ok!(p))
            }
            Self::ScaleFusion(p) => b.scale_fusion(t[0], t[1], t[2], out, ok!(p)),
            Self::SqueezeExciteProject(p, r) => {
                b.squeeze_excite_project(t[0], mlp(1), t[5], t[6], opt(r, 7), out, ok!(p))
            }
            Self::MbConv2d(p) => {
                let e = p.expand_operands();
                let expand = p.expand.map(|_| [t[1], t[2]]);
                let (wd, bd, wp, bp) = (t[e + 1], t[e + 2], t[e + 7], t[e + 8]);
                b.mbconv2d(t[0], expand, wd, bd, mlp(e + 3), wp, bp, out, ok!(p))
            }
        }
    }
}

/// The FLoSP output shape of `operands` (`[features, positions, offset?]` per scale, then the
/// mask).
fn lifted(
    op: &'static str,
    p: &FlospParams,
    scales: usize,
    offsets: bool,
    operands: &[(Shape, DType)],
) -> Result<Shape> {
    if scales == 0 || scales > Op::MAX_SCALES {
        return Err(BackendError::shape(
            op,
            format!("{scales} scales, need 1 to {}", Op::MAX_SCALES),
        ));
    }
    let list = scale_list(scales, offsets, |i| &operands[i].0);
    p.output_shape(&list[..scales], &operands[operands.len() - 1].0, |x| *x)
}

/// The first `scales` scales of a FLoSP layout as [`FlospScale`]s, operand `i` being `at(i)`
/// (`[features, positions, offset?]` per scale).
fn scale_list<'a, T>(
    scales: usize,
    offsets: bool,
    at: impl Fn(usize) -> &'a T,
) -> [FlospScale<'a, T>; Op::MAX_SCALES] {
    let per = 2 + usize::from(offsets);
    let scale = |i: usize| FlospScale {
        features: at(i * per),
        positions: at(i * per + 1),
        offset: offsets.then(|| at(i * per + 2)),
    };
    let mut list = [scale(0); Op::MAX_SCALES];
    for (i, l) in list.iter_mut().enumerate().take(scales) {
        *l = scale(i);
    }
    list
}

impl core::fmt::Display for Op {
    /// The op's name ([`Op::name`]).
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use nn2d::Activation;

    use super::*;

    /// Shapes of `op`'s operands and its output, through [`Op::output`].
    fn flops_of(op: Op, operands: &[&[usize]]) -> u64 {
        let shapes: alloc::vec::Vec<Shape> = operands
            .iter()
            .map(|d| Shape::new(d).expect("shape"))
            .collect();
        let typed: alloc::vec::Vec<(Shape, DType)> =
            shapes.iter().map(|&s| (s, DType::F32)).collect();
        let (out, _) = op.output(&typed).expect("fitting operands");
        op.flops(&shapes, out)
    }

    /// Hand-counted multiply-adds, two FLOPs each, as PyTorch's counter takes them.
    #[test]
    fn flops_are_two_per_multiply_add() {
        let act = Activation::Relu;
        // 3x3 conv, stride 2, 4 -> 6 channels on 8x8: 4x4 outputs x 6 x (3 x 3 x 4) taps.
        let conv = Op::Conv2d(
            Conv2dParams {
                kernel: 3,
                stride: 2,
                padding: 1,
                act,
            },
            true,
        );
        let f = flops_of(conv, &[&[8, 8, 4], &[3, 3, 4, 6], &[6]]);
        assert_eq!(f, 2 * 16 * 6 * 36);
        // Depthwise 3x3 on 8x8x4, stride 1: every output takes 9 taps of its own channel.
        let dw = Op::DepthwiseConv2d(
            DepthwiseConv2dParams {
                kernel: 3,
                stride: 1,
                padding: 1,
                act,
            },
            false,
        );
        assert_eq!(flops_of(dw, &[&[8, 8, 4], &[3, 3, 4]]), 2 * 64 * 4 * 9);
        // Four experts 16 -> 32 -> 16 over 10 positions, each expert over every position.
        let moe = Op::ExpertMixture(ExpertMixtureParams {
            act: Activation::Gelu,
        });
        let f = flops_of(
            moe,
            &[
                &[10, 16],
                &[10, 4],
                &[4, 16, 32],
                &[4, 32],
                &[4, 32, 16],
                &[4, 16],
            ],
        );
        assert_eq!(f, 2 * 10 * 4 * (16 * 32 + 32 * 16));
        // Squeeze-excite 8 -> 2 -> 8 once (the pooled vector), then 8 -> 3 over 6x5 positions:
        // the FLOPs of the two ops it fuses.
        let sep = Op::SqueezeExciteProject(SqueezeExciteProjectParams { act }, true);
        let f = flops_of(
            sep,
            &[
                &[6, 5, 8],
                &[8, 2],
                &[2],
                &[2, 8],
                &[8],
                &[8, 3],
                &[3],
                &[6, 5, 3],
            ],
        );
        assert_eq!(f, 2 * (8 * 2 + 2 * 8) + 2 * 30 * 8 * 3);
        // Expand 3 -> 8 over 6x4 input positions, then a stride-2 depthwise 3x3 over the 3x2
        // outputs: the FLOPs of the two ops it fuses, each over its own positions.
        let dw = DepthwiseConv2dParams {
            kernel: 3,
            stride: 2,
            padding: 1,
            act,
        };
        let ed = Op::ExpandDepthwise2d(ExpandDepthwise2dParams {
            expand: PointwiseParams { act },
            dw,
        });
        let f = flops_of(ed, &[&[6, 4, 3], &[3, 8], &[8], &[3, 3, 8], &[8]]);
        assert_eq!(f, 2 * 24 * 3 * 8 + 2 * 6 * 8 * 9);
        // The whole MBConv block: the same expand and depthwise, squeeze-excite 8 -> 2 -> 8
        // once, the projection 8 -> 5 over the 3x2 outputs; without the expand conv, the
        // depthwise 3x3 over 3 channels.
        let se = SqueezeExciteProjectParams { act };
        let mut mb = MbConv2dParams {
            expand: Some(PointwiseParams { act }),
            dw,
            se,
            residual: false,
        };
        let tail: [&[usize]; 6] = [&[8, 2], &[2], &[2, 8], &[8], &[8, 5], &[5]];
        let mut with = alloc::vec![&[6usize, 4, 3][..], &[3, 8], &[8], &[3, 3, 8], &[8]];
        with.extend(tail);
        let f = flops_of(Op::MbConv2d(mb), &with);
        assert_eq!(f, 2 * (24 * 3 * 8 + 6 * 8 * 9 + 8 * 2 + 2 * 8 + 6 * 8 * 5));
        mb.expand = None;
        let tail: [&[usize]; 6] = [&[3, 2], &[2], &[2, 3], &[3], &[3, 5], &[5]];
        let mut without = alloc::vec![&[6usize, 4, 3][..], &[3, 3, 3], &[3]];
        without.extend(tail);
        let f = flops_of(Op::MbConv2d(mb), &without);
        assert_eq!(f, 2 * (6 * 3 * 9 + 3 * 2 + 2 * 3 + 6 * 3 * 5));
        // Elementwise work counts zero.
        let add = Op::Add(AddParams { act });
        assert_eq!(flops_of(add, &[&[5, 3], &[5, 3]]), 0);
    }

    /// The fused lifting's output is the fused volume, `[X, Y, Z, C]`; summed scales have
    /// nothing to fuse and are refused, as are fusion weights of another width.
    #[test]
    fn flosp_softmax_fuses_stacked_scales_only() {
        use crate::flosp::Sampling;
        let f = |d: &[usize]| (Shape::new(d).expect("shape"), DType::F32);
        let mut p = FlospParams {
            dims: [2, 3, 4],
            sampling: Sampling::Bilinear,
            wrap: true,
            reduce: ScaleReduce::Stack,
        };
        let mask = (Shape::from([24]), DType::U32);
        let ops = |w: &[usize]| {
            [
                f(&[5, 7, 6]),
                f(&[24, 2]),
                f(&[3, 4, 6]),
                f(&[24, 2]),
                mask,
                f(w),
                f(&[2]),
            ]
        };
        let op = Op::FlospSoftmax(p, 2, false);
        let (out, _) = op.output(&ops(&[2, 6])).expect("fits");
        assert_eq!(out, Shape::xyzc(2, 3, 4, 6));
        assert!(op.output(&ops(&[2, 5])).is_err());
        p.reduce = ScaleReduce::Sum;
        assert!(Op::FlospSoftmax(p, 2, false).output(&ops(&[2, 6])).is_err());
    }

    #[test]
    fn traffic_is_every_operand_and_the_output_once() {
        let a = (Shape::from([5, 3]), DType::F32);
        let idx = (Shape::from([7]), DType::U32);
        let out = (Shape::from([7, 3]), DType::U8);
        assert_eq!(Op::traffic_bytes(&[a, idx], out), 60 + 28 + 21);
    }
}
