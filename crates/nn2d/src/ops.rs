//! The [`Ops2d`] trait and the params struct of each op.

use alloc::format;

use tensor::{Backend, BackendError, Checked, Result, Shape, conv_output_len, expect_shape};

use crate::Activation;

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

fn vector(op: &'static str, what: &str, s: Option<Shape>, c: usize) -> Result<()> {
    s.map_or(Ok(()), |s| expect_shape(op, what, s, Shape::from([c])))
}

fn conv_len(op: &'static str, n: usize, k: usize, stride: usize, pad: usize) -> Result<usize> {
    conv_output_len(n, k, stride, pad).ok_or_else(|| {
        BackendError::shape(
            op,
            format!("kernel {k} stride {stride} padding {pad} does not fit input length {n}"),
        )
    })
}

/// Spatial output dims of a `kernel^d` convolution over `spatial` (shared by 2D and 3D ops).
///
/// # Errors
/// A shape error of `op` where the kernel does not fit or the stride is 0.
pub fn conv_spatial<const D: usize>(
    op: &'static str,
    spatial: &[usize],
    kernel: usize,
    stride: usize,
    padding: usize,
) -> Result<[usize; D]> {
    let mut out = [0; D];
    for (o, &n) in out.iter_mut().zip(spatial) {
        *o = conv_len(op, n, kernel, stride, padding)?;
    }
    Ok(out)
}

/// Dense 2D convolution: `kernel x kernel`, `stride`, zero `padding` on every side, dilation 1.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Conv2dParams {
    /// Kernel size (square).
    pub kernel: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (every side).
    pub padding: usize,
    /// Activation applied after the bias.
    pub act: Activation,
}

impl Conv2dParams {
    /// Checks `x [H, W, Cin]`, `w [K, K, Cin, Cout]`, `bias [Cout]`; the output
    /// `[Ho, Wo, Cout]`, `Ho = (H + 2 padding - K) / stride + 1`.
    pub fn output_shape(&self, x: Shape, w: Shape, bias: Option<Shape>) -> Result<Shape> {
        const OP: &str = "conv2d";
        rank(OP, "x", x, 3)?;
        rank(OP, "w", w, 4)?;
        let (k, cin, cout) = (self.kernel, x.channels(), w.channels());
        expect_shape(OP, "w", w, Shape::from([k, k, cin, cout]))?;
        vector(OP, "bias", bias, cout)?;
        let [ho, wo] = conv_spatial(OP, x.spatial(), k, self.stride, self.padding)?;
        Ok(Shape::hwc(ho, wo, cout))
    }
}

/// Depthwise 2D convolution (`groups = C`, one `kernel x kernel` filter per channel).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DepthwiseConv2dParams {
    /// Kernel size (square).
    pub kernel: usize,
    /// Stride (both axes).
    pub stride: usize,
    /// Zero padding (every side).
    pub padding: usize,
    /// Activation applied after the bias.
    pub act: Activation,
}

impl DepthwiseConv2dParams {
    /// Checks `x [H, W, C]`, `w [K, K, C]`, `bias [C]`; the output `[Ho, Wo, C]`.
    pub fn output_shape(&self, x: Shape, w: Shape, bias: Option<Shape>) -> Result<Shape> {
        const OP: &str = "depthwise_conv2d";
        rank(OP, "x", x, 3)?;
        let (k, c) = (self.kernel, x.channels());
        expect_shape(OP, "w", w, Shape::from([k, k, c]))?;
        vector(OP, "bias", bias, c)?;
        let [ho, wo] = conv_spatial(OP, x.spatial(), k, self.stride, self.padding)?;
        Ok(Shape::hwc(ho, wo, c))
    }
}

/// The expand conv of an MBConv block and the depthwise conv after it as one op:
/// `e[n, c] = act_e(b_e[c] + sum_i x[n, i] w_e[i, c])`, then `out[y, x, c] = act_d(b_d[c] +
/// sum_{i, j} epad[y*s + i, x*s + j, c] w_d[i, j, c])`. Equal to a [`PointwiseParams`] then a
/// [`DepthwiseConv2dParams`], without the expanded tensor `e` in memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExpandDepthwise2dParams {
    /// The expand conv (its activation; the bias is an operand).
    pub expand: PointwiseParams,
    /// The depthwise conv on the expanded tensor.
    pub dw: DepthwiseConv2dParams,
}

impl ExpandDepthwise2dParams {
    /// Checks `x [H, W, Cin]`, `w_e [Cin, C]`, `b_e [C]`, `w_d [K, K, C]`, `b_d [C]`; the
    /// output `[Ho, Wo, C]`.
    pub fn output_shape(
        &self,
        x: Shape,
        w_e: Shape,
        b_e: Shape,
        w_d: Shape,
        b_d: Shape,
    ) -> Result<Shape> {
        rank("expand_depthwise2d", "x", x, 3)?;
        let e = self.expand.output_shape(x, w_e, Some(b_e))?;
        self.dw.output_shape(e, w_d, Some(b_d))
    }
}

/// Pointwise (1x1 / 1x1x1) convolution of any channels-last tensor: the GEMM
/// `out[N, Cout] = x[N, Cin] w[Cin, Cout] + bias`, `N` = number of positions.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct PointwiseParams {
    /// Activation applied after the bias.
    pub act: Activation,
}

impl PointwiseParams {
    /// Checks `x [..., Cin]`, `w [Cin, Cout]`, `bias [Cout]`; the output `[..., Cout]`.
    pub fn output_shape(&self, x: Shape, w: Shape, bias: Option<Shape>) -> Result<Shape> {
        const OP: &str = "pointwise";
        rank(OP, "w", w, 2)?;
        expect_shape(OP, "w", w, Shape::from([x.channels(), w.channels()]))?;
        vector(OP, "bias", bias, w.channels())?;
        Ok(x.with_channels(w.channels()))
    }
}

/// Fully connected layer `y = x W + b` on a vector `[In]` or a batch `[N, In]` (the small-`N`
/// case of pointwise: backends may use a GEMV kernel).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct LinearParams {
    /// Activation applied after the bias.
    pub act: Activation,
}

impl LinearParams {
    /// Checks `x [In]` or `[N, In]`, `w [In, Out]`, `bias [Out]`; the output `[Out]` or
    /// `[N, Out]`.
    pub fn output_shape(&self, x: Shape, w: Shape, bias: Option<Shape>) -> Result<Shape> {
        const OP: &str = "linear";
        if x.rank() > 2 {
            return Err(BackendError::shape(
                OP,
                format!("x {x} must have rank 1 or 2"),
            ));
        }
        rank(OP, "w", w, 2)?;
        expect_shape(OP, "w", w, Shape::from([x.channels(), w.channels()]))?;
        vector(OP, "bias", bias, w.channels())?;
        Ok(x.with_channels(w.channels()))
    }
}

/// Per-channel bias and activation: `out = act(x + bias[c])`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BiasActParams {
    /// The activation.
    pub act: Activation,
}

impl BiasActParams {
    /// Checks `x [..., C]`, `bias [C]`; the output has the shape of `x`.
    pub fn output_shape(&self, x: Shape, bias: Option<Shape>) -> Result<Shape> {
        vector("bias_act", "bias", bias, x.channels())?;
        Ok(x)
    }
}

/// Folded (inference) BatchNorm: `out = act(x * scale[c] + shift[c])` with
/// [`fold_batch_norm`]'s `scale` and `shift`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct BatchNormParams {
    /// Activation applied after the affine map.
    pub act: Activation,
}

impl BatchNormParams {
    /// Checks `x [..., C]`, `scale [C]`, `shift [C]`; the output has the shape of `x`.
    pub fn output_shape(&self, x: Shape, scale: Shape, shift: Shape) -> Result<Shape> {
        vector("batch_norm", "scale", Some(scale), x.channels())?;
        vector("batch_norm", "shift", Some(shift), x.channels())?;
        Ok(x)
    }
}

/// Folds BatchNorm statistics into `(scale, shift)` (at load time, in `f64`):
/// `scale = gamma / sqrt(var + eps)`, `shift = beta - mean * scale`.
pub fn fold_batch_norm(
    gamma: &[f32],
    beta: &[f32],
    mean: &[f32],
    var: &[f32],
    eps: f32,
) -> (alloc::vec::Vec<f32>, alloc::vec::Vec<f32>) {
    gamma
        .iter()
        .zip(beta)
        .zip(mean.iter().zip(var))
        .map(|((&g, &b), (&m, &v))| {
            let s = f64::from(g) / libm::sqrt(f64::from(v) + f64::from(eps));
            (s as f32, (f64::from(b) - f64::from(m) * s) as f32)
        })
        .unzip()
}

/// GroupNorm (PyTorch `nn.GroupNorm`, one sample): channels split into `groups` contiguous
/// groups; each group is normalised by the mean and (biased) variance over all its positions
/// and channels, then `out = act(xhat * gamma[c] + beta[c])`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GroupNormParams {
    /// Number of groups; divides `C`.
    pub groups: usize,
    /// Added to the variance (PyTorch default 1e-5).
    pub eps: f32,
    /// Activation applied after the affine map.
    pub act: Activation,
}

impl GroupNormParams {
    /// Checks `x [..., C]` (`groups` divides `C`), `gamma [C]`, `beta [C]`; the output has the
    /// shape of `x`.
    pub fn output_shape(&self, x: Shape, gamma: Shape, beta: Shape) -> Result<Shape> {
        const OP: &str = "group_norm";
        if self.groups == 0 || !x.channels().is_multiple_of(self.groups) {
            return Err(BackendError::shape(
                OP,
                format!(
                    "{} groups do not divide {} channels",
                    self.groups,
                    x.channels()
                ),
            ));
        }
        vector(OP, "gamma", Some(gamma), x.channels())?;
        vector(OP, "beta", Some(beta), x.channels())?;
        Ok(x)
    }
}

/// The weights of a two-layer MLP `y = W2 act(W1 x + b1) + b2` (squeeze-excite, CBAM's channel
/// MLP; stacked per expert in `decoder`'s expert mixture).
#[derive(Debug)]
pub struct Mlp<'a, T: ?Sized> {
    /// First layer `[C, H]`.
    pub w1: &'a T,
    /// First bias `[H]`.
    pub b1: &'a T,
    /// Second layer `[H, C]`.
    pub w2: &'a T,
    /// Second bias `[C]`.
    pub b2: &'a T,
}

impl<T: ?Sized> Clone for Mlp<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T: ?Sized> Copy for Mlp<'_, T> {}

impl<'a> Mlp<'a, tensor::HostTensor> {
    /// The weights' `f32` elements (`op` names the caller in the error).
    pub fn slices(&self, op: &'static str) -> Result<Mlp<'a, [f32]>> {
        Ok(Mlp {
            w1: self.w1.f32(op)?,
            b1: self.b1.f32(op)?,
            w2: self.w2.f32(op)?,
            b2: self.b2.f32(op)?,
        })
    }
}

/// Shapes of an [`Mlp`] of `c -> hidden -> c`, checked: returns `hidden`.
///
/// # Errors
/// A shape error of `op` where the four shapes are not `[c, H]`, `[H]`, `[H, c]`, `[c]`.
pub fn mlp_hidden(
    op: &'static str,
    c: usize,
    w1: Shape,
    b1: Shape,
    w2: Shape,
    b2: Shape,
) -> Result<usize> {
    rank(op, "w1", w1, 2)?;
    let h = w1.channels();
    expect_shape(op, "w1", w1, Shape::from([c, h]))?;
    expect_shape(op, "b1", b1, Shape::from([h]))?;
    expect_shape(op, "w2", w2, Shape::from([h, c]))?;
    expect_shape(op, "b2", b2, Shape::from([c]))?;
    Ok(h)
}

/// Squeeze-excite: `s = sigmoid(W2 act(W1 GAP(x) + b1) + b2)`, `out = x * s[c]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SqueezeExciteParams {
    /// Activation between the two layers (SiLU in EfficientNet).
    pub act: Activation,
}

impl SqueezeExciteParams {
    /// Checks `x [..., C]` and the MLP `C -> H -> C`; the output has the shape of `x`.
    pub fn output_shape(
        &self,
        x: Shape,
        w1: Shape,
        b1: Shape,
        w2: Shape,
        b2: Shape,
    ) -> Result<Shape> {
        mlp_hidden("squeeze_excite", x.channels(), w1, b1, w2, b2)?;
        Ok(x)
    }
}

/// Squeeze-excite and the projection that follows it (the tail of an MBConv block) as one op:
/// `s = sigmoid(W2 act(W1 GAP(x) + b1) + b2)`, `out[n, o] = bias[o] + sum_c x[n, c] s[c]
/// wp[c, o]`, plus `resid[n, o]` when the op's flag says so. Equal to
/// [`SqueezeExciteParams`] then a [`PointwiseParams`] without activation (then an
/// [`AddParams`] without activation), without the scaled tensor in memory.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SqueezeExciteProjectParams {
    /// Activation between the two squeeze-excite layers (SiLU in EfficientNet).
    pub act: Activation,
}

impl SqueezeExciteProjectParams {
    /// Checks `x [..., C]`, the MLP `C -> H -> C`, `wp [C, Cout]`, `bias [Cout]` and the
    /// residual `[..., Cout]`; the output `[..., Cout]`.
    #[allow(clippy::too_many_arguments)]
    pub fn output_shape(
        &self,
        x: Shape,
        w1: Shape,
        b1: Shape,
        w2: Shape,
        b2: Shape,
        wp: Shape,
        bias: Shape,
        resid: Option<Shape>,
    ) -> Result<Shape> {
        const OP: &str = "squeeze_excite_project";
        mlp_hidden(OP, x.channels(), w1, b1, w2, b2)?;
        rank(OP, "wp", wp, 2)?;
        expect_shape(OP, "wp", wp, Shape::from([x.channels(), wp.channels()]))?;
        vector(OP, "bias", Some(bias), wp.channels())?;
        let out = x.with_channels(wp.channels());
        resid.map_or(Ok(()), |r| expect_shape(OP, "resid", r, out))?;
        Ok(out)
    }
}

/// An MBConv block after its input as one op: the expand conv (when the block has one), the
/// depthwise conv, squeeze-excite, the projection and the residual sum. With `x [H, W, Cin]`:
/// `e = act_e(x w_e + b_e)` (or `e = x` without an expand conv), `d = act_d(dw(e) + b_d)`
/// ([`ExpandDepthwise2dParams`]), `s = sigmoid(W2 act(W1 mean(d) + b1) + b2)` over `d`'s
/// positions, `out[n, o] = b_p[o] + sum_c d[n, c] s[c] w_p[c, o] (+ x[n, o])`. Equal to
/// [`ExpandDepthwise2dParams`] (or [`DepthwiseConv2dParams`]) then
/// [`SqueezeExciteProjectParams`] with `x` as the residual; `d` is stored as `f32`, as that
/// pair stores it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MbConv2dParams {
    /// The expand conv (its activation; weight and bias are operands), or `None`: the block
    /// has no expand conv (expansion 1).
    pub expand: Option<PointwiseParams>,
    /// The depthwise conv.
    pub dw: DepthwiseConv2dParams,
    /// Squeeze-excite's activation.
    pub se: SqueezeExciteProjectParams,
    /// `+ x` (the output must have `x`'s shape: stride 1, `Cout = Cin`).
    pub residual: bool,
}

/// The `f32` elements of an MBConv block's expand weights `[w_e, b_e]`, when it has them
/// (`op` names the caller in the error): the host backends' form of `mbconv2d`'s operand.
pub fn expand_slices<'a>(
    expand: Option<[&'a tensor::HostTensor; 2]>,
    op: &'static str,
) -> Result<Option<[&'a [f32]; 2]>> {
    expand
        .map(|[w, b]| Ok([w.f32(op)?, b.f32(op)?]))
        .transpose()
}

impl MbConv2dParams {
    /// The operands of the expand conv (`w_e, b_e`: 2, or 0 without one): where the block's
    /// other weights sit in an operand list `[x, w_e?, b_e?, w_d, b_d, ...]`.
    pub fn expand_operands(&self) -> usize {
        2 * usize::from(self.expand.is_some())
    }

    /// Checks `x [H, W, Cin]`, `[w_e [Cin, C], b_e [C]]` (exactly when `expand` is set),
    /// `w_d [K, K, C]`, `b_d [C]`, the MLP `C -> H -> C`, `wp [C, Cout]`, `bias [Cout]`; the
    /// output `[Ho, Wo, Cout]` (`x`'s shape with the residual).
    #[allow(clippy::too_many_arguments)]
    pub fn output_shape(
        &self,
        x: Shape,
        expand: Option<[Shape; 2]>,
        w_d: Shape,
        b_d: Shape,
        mlp: [Shape; 4],
        wp: Shape,
        bias: Shape,
    ) -> Result<Shape> {
        const OP: &str = "mbconv2d";
        rank(OP, "x", x, 3)?;
        let d = match (self.expand, expand) {
            (Some(e), Some([w_e, b_e])) => {
                let p = ExpandDepthwise2dParams {
                    expand: e,
                    dw: self.dw,
                };
                p.output_shape(x, w_e, b_e, w_d, b_d)?
            }
            (None, None) => self.dw.output_shape(x, w_d, Some(b_d))?,
            _ => {
                return Err(BackendError::shape(
                    OP,
                    "the expand weights must be given exactly when the params have an expand conv",
                ));
            }
        };
        let [w1, b1, w2, b2] = mlp;
        let resid = self.residual.then_some(x);
        self.se.output_shape(d, w1, b1, w2, b2, wp, bias, resid)
    }
}

/// Which global pooling.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PoolKind {
    /// Mean over positions.
    Avg,
    /// Maximum over positions.
    Max,
}

/// Global pooling over all positions of `[..., C]`, giving `[C]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GlobalPoolParams {
    /// Average or maximum.
    pub kind: PoolKind,
}

impl GlobalPoolParams {
    /// Checks `x [..., C]` (rank >= 2, at least one position); the output `[C]`.
    pub fn output_shape(&self, x: Shape) -> Result<Shape> {
        if x.rank() < 2 || x.positions() == 0 {
            return Err(BackendError::shape(
                "global_pool",
                format!("x {x} has no positions"),
            ));
        }
        Ok(Shape::from([x.channels()]))
    }
}

/// Integer-factor upsampling, bilinear in 2D (`Ops2d::upsample_bilinear`) and trilinear in 3D
/// (`decoder::Ops3d::upsample_trilinear`), `align_corners=False` (PyTorch `interpolate` with
/// `scale_factor`): output index `o` reads input coordinate `max((o + 0.5) / factor - 0.5, 0)`,
/// linear between the two neighbours, the upper one clamped to the last.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct UpsampleParams {
    /// Scale factor on every spatial axis (2 in the network).
    pub factor: usize,
}

impl UpsampleParams {
    /// Checks `x` of rank `spatial + 1`; the output has every spatial axis times `factor`.
    pub fn output_shape(&self, x: Shape, spatial: usize) -> Result<Shape> {
        const OP: &str = "upsample";
        rank(OP, "x", x, spatial + 1)?;
        if self.factor == 0 {
            return Err(BackendError::shape(OP, "factor 0"));
        }
        let mut d = [0; Shape::MAX_RANK];
        for (o, &n) in d.iter_mut().zip(x.spatial()) {
            *o = n * self.factor;
        }
        d[spatial] = x.channels();
        Shape::new(&d[..=spatial])
    }
}

/// Concatenation along the channel (last) axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub struct ConcatParams;

impl ConcatParams {
    /// Checks that the inputs agree on all axes but the last; the output has the summed
    /// channels.
    pub fn output_shape(&self, inputs: &[Shape]) -> Result<Shape> {
        let Some(first) = inputs.first() else {
            return Err(BackendError::shape("concat", "no inputs"));
        };
        let mut c = 0;
        for s in inputs {
            if s.spatial() != first.spatial() || s.rank() != first.rank() {
                return Err(BackendError::shape(
                    "concat",
                    format!("{s} and {first} differ"),
                ));
            }
            c += s.channels();
        }
        Ok(first.with_channels(c))
    }
}

/// The conv that [`ConcatConvParams`] applies to its concatenation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ConcatConv {
    /// A pointwise conv ([`PointwiseParams`]) of any channels-last tensors.
    Pointwise(PointwiseParams),
    /// A dense conv2d ([`Conv2dParams`]) of `[H, W, C]` maps.
    Conv2d(Conv2dParams),
}

/// A conv of the channel concatenation of two tensors, the concatenation never stored:
/// `out = conv(concat[a, b])` with `concat[a, b][n, ..]` = `a[n, ..]` then `b[n, ..]`
/// ([`ConcatParams`]) and the conv as [`PointwiseParams`] or [`Conv2dParams`] state it (its
/// weight's input channels are `a`'s, then `b`'s).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConcatConvParams {
    /// The conv.
    pub conv: ConcatConv,
}

impl ConcatConvParams {
    /// Checks `a [..., Ca]` and `b [..., Cb]` (the same positions), `w` and `bias` as the
    /// conv's rule takes them for `Ca + Cb` input channels; the conv's output.
    pub fn output_shape(&self, a: Shape, b: Shape, w: Shape, bias: Option<Shape>) -> Result<Shape> {
        let cat = ConcatParams.output_shape(&[a, b])?;
        match self.conv {
            ConcatConv::Pointwise(p) => p.output_shape(cat, w, bias),
            ConcatConv::Conv2d(p) => p.output_shape(cat, w, bias),
        }
    }
}

/// Elementwise sum of two tensors of one shape, then an activation: `out = act(a + b)`.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct AddParams {
    /// Activation applied after the sum.
    pub act: Activation,
}

impl AddParams {
    /// Checks that `a` and `b` have one shape; the output has it too.
    pub fn output_shape(&self, a: Shape, b: Shape) -> Result<Shape> {
        expect_shape("add", "b", b, a)?;
        Ok(a)
    }
}

/// The 2D and channel ops of the seam, called through the instruction set (`decoder::Op::run`).
/// Every method follows the contract of [`tensor::Backend`]: operands by reference (checked),
/// a caller-allocated `out` of the params struct's `output_shape`, fully overwritten; `f32`
/// unless said otherwise.
pub trait Ops2d: Backend {
    /// Dense conv2d: `out[y, x, o] = act(bias[o] + sum_{i, j, c} xpad[y*s + i, x*s + j, c] *
    /// w[i, j, c, o])` with zero padding. Shapes: [`Conv2dParams::output_shape`].
    fn conv2d(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<Conv2dParams>,
    ) -> Result<()>;

    /// Depthwise conv2d: `out[y, x, c] = act(bias[c] + sum_{i, j} xpad[y*s + i, x*s + j, c] *
    /// w[i, j, c])`. Shapes: [`DepthwiseConv2dParams::output_shape`].
    fn depthwise_conv2d(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<DepthwiseConv2dParams>,
    ) -> Result<()>;

    /// The expand conv, then the depthwise conv on its output (see
    /// [`ExpandDepthwise2dParams`]).
    #[allow(clippy::too_many_arguments)]
    fn expand_depthwise2d(
        &mut self,
        x: &Self::Tensor,
        w_e: &Self::Tensor,
        b_e: &Self::Tensor,
        w_d: &Self::Tensor,
        b_d: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<ExpandDepthwise2dParams>,
    ) -> Result<()>;

    /// Pointwise 1x1 / 1x1x1 conv (GEMM) over any channels-last tensor:
    /// `out[n, o] = act(bias[o] + sum_c x[n, c] w[c, o])`. Shapes:
    /// [`PointwiseParams::output_shape`].
    fn pointwise(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<PointwiseParams>,
    ) -> Result<()>;

    /// Linear layer `out = act(x W + b)` on `[In]` or `[N, In]`. Shapes:
    /// [`LinearParams::output_shape`].
    fn linear(
        &mut self,
        x: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<LinearParams>,
    ) -> Result<()>;

    /// `out = act(x + bias[c])` (no bias: `act(x)`). Shapes: [`BiasActParams::output_shape`].
    fn bias_act(
        &mut self,
        x: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<BiasActParams>,
    ) -> Result<()>;

    /// Folded BatchNorm `out = act(x * scale[c] + shift[c])`. Shapes:
    /// [`BatchNormParams::output_shape`].
    fn batch_norm(
        &mut self,
        x: &Self::Tensor,
        scale: &Self::Tensor,
        shift: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<BatchNormParams>,
    ) -> Result<()>;

    /// GroupNorm of `[..., C]` (see [`GroupNormParams`]).
    fn group_norm(
        &mut self,
        x: &Self::Tensor,
        gamma: &Self::Tensor,
        beta: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GroupNormParams>,
    ) -> Result<()>;

    /// Squeeze-excite of `[..., C]` (see [`SqueezeExciteParams`]); `mlp` is `C -> H -> C`.
    fn squeeze_excite(
        &mut self,
        x: &Self::Tensor,
        mlp: Mlp<'_, Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<SqueezeExciteParams>,
    ) -> Result<()>;

    /// Squeeze-excite, then the projection `wp` with its bias, then `+ resid` when given (see
    /// [`SqueezeExciteProjectParams`]); `mlp` is `C -> H -> C`.
    #[allow(clippy::too_many_arguments)]
    fn squeeze_excite_project(
        &mut self,
        x: &Self::Tensor,
        mlp: Mlp<'_, Self::Tensor>,
        wp: &Self::Tensor,
        bias: &Self::Tensor,
        resid: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<SqueezeExciteProjectParams>,
    ) -> Result<()>;

    /// An MBConv block after its input (see [`MbConv2dParams`]): `expand` is `[w_e, b_e]`
    /// when the params have an expand conv, `mlp` is `C -> H -> C`.
    #[allow(clippy::too_many_arguments)]
    fn mbconv2d(
        &mut self,
        x: &Self::Tensor,
        expand: Option<[&Self::Tensor; 2]>,
        w_d: &Self::Tensor,
        b_d: &Self::Tensor,
        mlp: Mlp<'_, Self::Tensor>,
        wp: &Self::Tensor,
        bias: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<MbConv2dParams>,
    ) -> Result<()>;

    /// Global average or max pooling `[..., C] -> [C]`.
    fn global_pool(
        &mut self,
        x: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<GlobalPoolParams>,
    ) -> Result<()>;

    /// Bilinear upsampling of `[H, W, C]` by an integer factor, `align_corners=False` (see
    /// [`UpsampleParams`]).
    fn upsample_bilinear(
        &mut self,
        x: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()>;

    /// Concatenation along channels: `out[n, ..]` is `inputs[0][n, ..]`, then `inputs[1][n, ..]`,
    /// and so on. Shapes: [`ConcatParams::output_shape`].
    fn concat(
        &mut self,
        inputs: &[&Self::Tensor],
        out: &mut Self::Tensor,
        p: &Checked<ConcatParams>,
    ) -> Result<()>;

    /// The conv of the concatenation `[a, b]` (see [`ConcatConvParams`]).
    fn concat_conv(
        &mut self,
        a: &Self::Tensor,
        b: &Self::Tensor,
        w: &Self::Tensor,
        bias: Option<&Self::Tensor>,
        out: &mut Self::Tensor,
        p: &Checked<ConcatConvParams>,
    ) -> Result<()>;

    /// `out = act(a + b)`, elementwise. Shapes: [`AddParams::output_shape`].
    fn add(
        &mut self,
        a: &Self::Tensor,
        b: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<AddParams>,
    ) -> Result<()>;
}
