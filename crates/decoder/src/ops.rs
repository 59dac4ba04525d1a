//! The [`Ops3d`] trait and the params struct of each op.

use alloc::format;

use nn2d::{Activation, Mlp, UpsampleParams, conv_spatial, mlp_hidden};
use tensor::{Backend, BackendError, Checked, DType, Result, Shape, expect_shape};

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

    /// Gather by index (see [`GatherParams`]); `index` is `u32`.
    fn gather(
        &mut self,
        src: &Self::Tensor,
        index: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GatherParams>,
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
