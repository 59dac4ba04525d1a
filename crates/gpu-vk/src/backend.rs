//! [`Vulkan`]: the seam's traits (`tensor::Backend`, `nn2d::Ops2d`, `decoder::Ops3d`,
//! `decoder::flosp::LiftOps`) on the [`Gpu`] runtime. Operands arrive checked
//! (`decoder::Op::run`, [`Checked`] params); every op records one or a few dispatches, and
//! nothing runs until a download or [`tensor::Backend::flush`].

use crate::device::{Options, Storage};
use crate::error::Error;
use crate::gpu::{Buffer, Gpu, Kernel};
use crate::kernels as k;
use decoder::flosp::{FlospParams, FlospScale, LiftOps, Sampling, ScaleFusionParams, ScaleReduce};
use decoder::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams, Ops3d,
    Routing,
};
use nn2d::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams,
    ConcatParams, Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, Mlp, Ops2d, PointwiseParams, PoolKind,
    SqueezeExciteParams, SqueezeExciteProjectParams, UpsampleParams,
};
use std::format;
use std::string::ToString;
use std::vec::Vec;
use tensor::{Backend, BackendError, Checked, DType, Result, Shape};

/// A tensor on the device: a pooled buffer, its shape and element type. `u8` tensors are
/// stored four per 32-bit word (little-endian), the buffer rounded up to whole words; `f32`
/// tensors as the buffer's [`Storage`] says (f32, or f16 converted on the way in and out).
pub struct VkTensor {
    buf: Buffer,
    shape: Shape,
    dtype: DType,
}

impl std::fmt::Debug for VkTensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "VkTensor({} {})", self.dtype, self.shape)
    }
}

impl VkTensor {
    /// The device buffer.
    pub fn buffer(&self) -> &Buffer {
        &self.buf
    }
}

/// The Vulkan backend of the seam.
///
/// With [`Storage::F16`] ([`Options::storage`]) the tensors that ops write, and the
/// activation-sized scratch between the dispatches of a fused op, are stored as IEEE half;
/// uploaded tensors (weights, lifting tables, the input image) stay `f32`, and so do the
/// reductions' partial sums. Every kernel computes in `f32`.
pub struct Vulkan {
    gpu: Gpu,
    /// Bound where a kernel's optional weight-like operand (bias, scale, shift) is absent
    /// (never read then): stored as f32, like the uploaded weights.
    dummy: Buffer,
    /// Bound where an optional activation operand (residual, gates, offset) is absent:
    /// stored like the activations, so that the kernel variant is the one of the present
    /// operand (one pipeline, not two, per storage layout).
    dummy_act: Buffer,
}

impl std::fmt::Debug for Vulkan {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Vulkan")
            .field("device", self.gpu.info())
            .finish()
    }
}

/// Maps the runtime's error to the seam's.
pub fn backend_error(e: Error) -> BackendError {
    match e {
        e if e.is_unavailable() => BackendError::Unavailable(e.to_string()),
        Error::DeviceLost | Error::Timeout(_) => BackendError::DeviceLost(e.to_string()),
        Error::Shape(s) => BackendError::Device(format!("shape: {s}")),
        e => BackendError::Device(e.to_string()),
    }
}

trait Vk<T> {
    fn vk(self) -> Result<T>;
}

impl<T> Vk<T> for crate::error::Result<T> {
    fn vk(self) -> Result<T> {
        self.map_err(backend_error)
    }
}

fn act_code(a: Activation) -> (u32, f32) {
    match a {
        Activation::Identity => (0, 0.0),
        Activation::Relu => (1, 0.0),
        Activation::LeakyRelu(s) => (2, s),
        Activation::Silu => (3, 0.0),
        Activation::Gelu => (4, 0.0),
        Activation::Sigmoid => (5, 0.0),
    }
}

fn u(v: usize) -> u32 {
    v as u32
}

fn want(op: &'static str, t: &VkTensor, dtype: DType) -> Result<()> {
    if t.dtype == dtype {
        Ok(())
    } else {
        Err(BackendError::DType {
            op,
            expected: dtype,
            found: t.dtype,
        })
    }
}

/// `[X, Y, Z]` of a channels-last 2D (`Z = 1`) or 3D tensor.
fn dims3(s: Shape) -> [u32; 3] {
    let d = s.spatial();
    match d.len() {
        2 => [u(d[0]), u(d[1]), 1],
        _ => [u(d[0]), u(d[1]), u(d[2])],
    }
}

/// A convolution's geometry as the kernels take it (2D: `Z = 1`, `kz = 1`, `pz = 0`).
struct ConvGeom {
    input: [u32; 3],
    output: [u32; 3],
    kernel: [u32; 3],
    stride: [u32; 3],
    pad: [u32; 3],
}

impl ConvGeom {
    fn new(x: Shape, out: Shape, kernel: usize, stride: usize, pad: usize) -> Self {
        let (kz, sz, pz) = if x.rank() == 3 {
            (1, 1, 0)
        } else {
            (kernel, stride, pad)
        };
        ConvGeom {
            input: dims3(x),
            output: dims3(out),
            kernel: [u(kernel), u(kernel), u(kz)],
            stride: [u(stride), u(stride), u(sz)],
            pad: [u(pad), u(pad), u(pz)],
        }
    }
}

/// What a GEMM dispatch computes (see `kernels/gemm.wgsl`).
struct Gemm<'a> {
    a: &'a Buffer,
    b: &'a Buffer,
    b_off: u32,
    bias: Option<(&'a Buffer, u32)>,
    /// `(resid, gates, gate index, gate stride)`: the expert-mixture epilogue.
    mix: Option<(&'a Buffer, &'a Buffer, u32, u32)>,
    /// `A`'s columns scaled by `scale [K]` as they load (squeeze-excite; never with `mix`).
    scale: Option<&'a Buffer>,
    /// `resid [M, N]` added after the activation (never with `mix`).
    resid: Option<&'a Buffer>,
    m: u32,
    n: u32,
    k: u32,
    act: Activation,
    conv: Option<(ConvGeom, u32)>,
}

impl Vulkan {
    /// Opens the device chosen by [`Options::from_env`] (`ONEOCC_VK_DEVICE`, ...). No loader
    /// or no device gives [`BackendError::Unavailable`]: use the CPU backend then.
    pub fn new() -> Result<Self> {
        Self::with_options(Options::from_env())
    }

    /// Opens the device chosen by `options`.
    pub fn with_options(options: Options) -> Result<Self> {
        let gpu = Gpu::new(options).vk()?;
        let dummy = gpu.alloc(256).vk()?;
        gpu.fill(&dummy, 256, 0).vk()?;
        let dummy_act = gpu.alloc_reals(128, gpu.options().storage).vk()?;
        gpu.fill(&dummy_act, dummy_act.len(), 0).vk()?;
        Ok(Vulkan {
            gpu,
            dummy,
            dummy_act,
        })
    }

    /// Opens the device of [`Options::from_env`] with [`Storage::F16`] activations.
    pub fn f16() -> Result<Self> {
        Self::with_options(Options {
            storage: Storage::F16,
            ..Options::from_env()
        })
    }

    /// How the tensors that ops write are stored ([`Options::storage`]).
    pub fn storage(&self) -> Storage {
        self.gpu.options().storage
    }

    /// The runtime (device info, timings, validation messages).
    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    /// A tensor whose real elements (if `dtype` is `f32`) are stored as `storage`.
    fn tensor(&self, dtype: DType, shape: Shape, storage: Storage) -> Result<VkTensor> {
        let buf = match dtype {
            DType::F32 => self.gpu.alloc_reals(shape.len() as u64, storage),
            _ => self
                .gpu
                .alloc(((shape.len() * dtype.size()).div_ceil(4) * 4) as u64),
        }
        .vk()?;
        Ok(VkTensor { buf, shape, dtype })
    }

    /// `f32` scratch: the partial sums and small vectors of reductions.
    fn tmp(&self, floats: usize) -> Result<Buffer> {
        self.gpu.alloc(4 * floats as u64).vk()
    }

    /// Activation-sized scratch between the dispatches of one op, in the backend's storage.
    fn tmp_activations(&self, floats: usize) -> Result<Buffer> {
        self.gpu.alloc_reals(floats as u64, self.storage()).vk()
    }

    /// `data` in the byte layout of `storage`.
    fn encode(data: &[f32], storage: Storage) -> Vec<u8> {
        match storage {
            Storage::F32 => data.iter().flat_map(|v| v.to_ne_bytes()).collect(),
            Storage::F16 => data
                .iter()
                .flat_map(|&v| half::f16::from_f32(v).to_ne_bytes())
                .collect(),
        }
    }

    /// A 1D launch of `threads` threads in 256-wide workgroups, spread over a second grid
    /// axis past the device's workgroup-count limit (`linear_id` in `common.wgsl`).
    fn groups_1d(&self, threads: usize) -> [u32; 3] {
        let g = threads.div_ceil(256) as u64;
        let max = u64::from(self.gpu.max_groups_x());
        if g <= max {
            [g as u32, 1, 1]
        } else {
            [max as u32, g.div_ceil(max) as u32, 1]
        }
    }

    /// Records a dispatch of one of this crate's kernels.
    ///
    /// Every caller runs under `decoder::Op::run`'s checks ([`Checked`] params) and passes the
    /// element counts the kernel guards its indices with, derived from those shapes.
    fn run(&self, kernel: Kernel, bufs: &[&Buffer], push: &[u32], groups: [u32; 3]) -> Result<()> {
        // SAFETY: the crate's kernels index only below the counts in `push`, which the
        // callers derive from shapes checked against the buffers' tensors (each buffer holds
        // at least its tensor's elements); every loop is bounded by an immediate.
        unsafe { self.gpu.dispatch(kernel, bufs, push, groups) }.vk()
    }

    fn gemm(&self, g: Gemm<'_>, out: &Buffer) -> Result<()> {
        let (act, slope) = act_code(g.act);
        let flags = u32::from(g.bias.is_some())
            | (u32::from(g.mix.is_some()) << 1)
            | (u32::from(g.resid.is_some()) << 2);
        let (bias, bias_off) = g.bias.unwrap_or((&self.dummy, 0));
        let (resid, gates, gate_k, gate_stride) = g.mix.unwrap_or((
            g.resid.unwrap_or(&self.dummy_act),
            g.scale.unwrap_or(&self.dummy_act),
            0,
            0,
        ));
        let mut push = std::vec![
            g.m,
            g.n,
            g.k,
            act,
            slope.to_bits(),
            flags,
            gate_k,
            gate_stride,
            g.b_off,
            bias_off
        ];
        let narrow = g.n <= 16;
        let kernel = match (&g.conv, g.scale.is_some(), narrow) {
            (None, false, false) => k::GEMM_WIDE,
            (None, false, true) => k::GEMM_NARROW,
            (None, true, false) => k::GEMM_SCALED_WIDE,
            (None, true, true) => k::GEMM_SCALED_NARROW,
            (Some(_), _, false) => k::CONV_WIDE,
            (Some(_), _, true) => k::CONV_NARROW,
        };
        match &g.conv {
            Some((c, cin)) => push.extend([
                c.input[0],
                c.input[1],
                c.input[2],
                *cin,
                c.output[1],
                c.output[2],
                c.kernel[0],
                c.kernel[1],
                c.kernel[2],
                c.stride[0],
                c.stride[1],
                c.stride[2],
                c.pad[0],
                c.pad[1],
                c.pad[2],
            ]),
            None => push.extend([0; 15]),
        }
        let bn = if narrow { 16 } else { 64 };
        let groups = [g.n.div_ceil(bn), g.m.div_ceil(64), 1];
        self.run(kernel, &[g.a, g.b, bias, resid, gates, out], &push, groups)
    }

    /// Dense conv (2D or 3D): direct for few output channels, implicit GEMM otherwise.
    #[allow(clippy::too_many_arguments)]
    fn conv(
        &self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &VkTensor,
        kernel: usize,
        stride: usize,
        pad: usize,
        act: Activation,
    ) -> Result<()> {
        let (cin, cout) = (u(x.shape.channels()), u(out.shape.channels()));
        let g = ConvGeom::new(x.shape, out.shape, kernel, stride, pad);
        if cout <= 8 {
            return self.conv_direct(x, w, bias, out, &g, [cin, cout], act);
        }
        let kred = g.kernel.iter().product::<u32>() * cin;
        let gemm = Gemm {
            a: &x.buf,
            b: &w.buf,
            b_off: 0,
            bias: bias.map(|b| (&b.buf, 0)),
            mix: None,
            scale: None,
            resid: None,
            m: u(out.shape.positions()),
            n: cout,
            k: kred,
            act,
            conv: Some((g, cin)),
        };
        self.gemm(gemm, &out.buf)
    }

    #[allow(clippy::too_many_arguments)]
    fn depthwise(
        &self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &VkTensor,
        kernel: usize,
        stride: usize,
        pad: usize,
        act: Activation,
    ) -> Result<()> {
        let g = ConvGeom::new(x.shape, out.shape, kernel, stride, pad);
        self.conv_direct(x, w, bias, out, &g, [1, 1], act)
    }

    /// `kernels/conv_direct.wgsl`: one thread per output element, each output channel over
    /// the `cin_g` input channels of its group (`[cin_g, cout_g]`: `[CIN, COUT]` dense,
    /// `[1, 1]` depthwise).
    #[allow(clippy::too_many_arguments)]
    fn conv_direct(
        &self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &VkTensor,
        g: &ConvGeom,
        [cin_g, cout_g]: [u32; 2],
        act: Activation,
    ) -> Result<()> {
        let (a, slope) = act_code(act);
        let push = [
            u(out.shape.len()),
            u(out.shape.channels()),
            u(x.shape.channels()),
            cin_g,
            cout_g,
            a,
            slope.to_bits(),
            u32::from(bias.is_some()),
            g.input[0],
            g.input[1],
            g.input[2],
            g.output[1],
            g.output[2],
            g.kernel[0],
            g.kernel[1],
            g.kernel[2],
            g.stride[0],
            g.stride[1],
            g.stride[2],
            g.pad[0],
            g.pad[1],
            g.pad[2],
        ];
        let b = bias.map_or(&self.dummy, |b| &b.buf);
        self.run(
            k::wgsl!("conv_direct"),
            &[&x.buf, &w.buf, b, &out.buf],
            &push,
            self.groups_1d(out.shape.len()),
        )
    }

    fn matmul(
        &self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &VkTensor,
        act: Activation,
    ) -> Result<()> {
        let gemm = Gemm {
            a: &x.buf,
            b: &w.buf,
            b_off: 0,
            bias: bias.map(|b| (&b.buf, 0)),
            mix: None,
            scale: None,
            resid: None,
            m: u(x.shape.len() / x.shape.channels().max(1)),
            n: u(w.shape.channels()),
            k: u(x.shape.channels()),
            act,
            conv: None,
        };
        self.gemm(gemm, &out.buf)
    }

    fn affine(
        &self,
        x: &VkTensor,
        scale: Option<&VkTensor>,
        shift: Option<&VkTensor>,
        out: &VkTensor,
        act: Activation,
    ) -> Result<()> {
        let (a, slope) = act_code(act);
        let flags = u32::from(scale.is_some()) | (u32::from(shift.is_some()) << 1);
        let n = x.shape.len();
        let push = [u(n), u(x.shape.channels()), a, slope.to_bits(), flags];
        let sc = scale.map_or(&self.dummy, |t| &t.buf);
        let sh = shift.map_or(&self.dummy, |t| &t.buf);
        self.run(
            k::wgsl!("affine"),
            &[&x.buf, sc, sh, &out.buf],
            &push,
            self.groups_1d(n),
        )
    }

    /// Global pooling of `x [..., C]` into `dst[off..off + C]`.
    fn pool_into(&self, x: &VkTensor, kind: PoolKind, dst: &Buffer, off: usize) -> Result<()> {
        const CHUNK: usize = 64;
        let (pos, c) = (x.shape.positions(), x.shape.channels());
        let chunks = pos.div_ceil(CHUNK);
        let mode = u32::from(kind == PoolKind::Max);
        let part = self.tmp(chunks * c)?;
        self.run(
            k::wgsl!("pool_partial"),
            &[&x.buf, &part],
            &[u(pos), u(c), u(CHUNK), u(chunks), mode],
            self.groups_1d(chunks * c),
        )?;
        self.run(
            k::wgsl!("pool_final"),
            &[&part, dst],
            &[u(pos), u(c), u(chunks), mode, u(off)],
            [u(c), 1, 1],
        )
    }

    /// `out[n] = src[index[n]]` (zeros out of range): the `gather` kernel.
    fn gather_into(&self, src: &VkTensor, index: &VkTensor, out: &VkTensor) -> Result<()> {
        let n = out.shape.len();
        let push = [u(n), u(src.shape.channels()), u(src.shape.positions())];
        self.run(
            k::wgsl!("gather"),
            &[&src.buf, &index.buf, &out.buf],
            &push,
            self.groups_1d(n),
        )
    }

    /// An activation-sized `f32` temporary of `shape` ([`Vulkan::tmp_activations`]).
    fn tmp_tensor(&self, shape: Shape) -> Result<VkTensor> {
        Ok(VkTensor {
            buf: self.tmp_activations(shape.len())?,
            shape,
            dtype: DType::F32,
        })
    }

    /// The head of an MBConv block: the expand conv `act(x w_e + b_e)` into a temporary when
    /// `expand` is given (else `x` itself), then the depthwise conv `dw` into `out`.
    fn expand_then_depthwise(
        &self,
        x: &VkTensor,
        expand: Option<([&VkTensor; 2], Activation)>,
        [w_d, b_d]: [&VkTensor; 2],
        dw: DepthwiseConv2dParams,
        out: &VkTensor,
    ) -> Result<()> {
        let e = match expand {
            Some(([w_e, b_e], act)) => {
                let e = self.tmp_tensor(x.shape.with_channels(out.shape.channels()))?;
                self.matmul(x, w_e, Some(b_e), &e, act)?;
                Some(e)
            }
            None => None,
        };
        let src = e.as_ref().unwrap_or(x);
        let (k, s, pad) = (dw.kernel, dw.stride, dw.padding);
        self.depthwise(src, w_d, Some(b_d), out, k, s, pad, dw.act)
    }

    /// The channel concatenation of `inputs` into `out`: one `concat` dispatch per input.
    fn concat_into(&self, inputs: &[&VkTensor], out: &VkTensor) -> Result<()> {
        let co = out.shape.channels();
        let mut off = 0;
        for t in inputs {
            let (n, cx) = (t.shape.len(), t.shape.channels());
            if n > 0 {
                self.run(
                    k::wgsl!("concat"),
                    &[&t.buf, &out.buf],
                    &[u(n), u(cx), u(co), u(off)],
                    self.groups_1d(n),
                )?;
            }
            off += cx;
        }
        Ok(())
    }

    /// Squeeze-excite of `x` (the MLP's activation `act`), then the projection `wp` with its
    /// bias and `+ resid`: the pooled vector, the attention vector, one GEMM whose epilogue
    /// scales its `A` operand's columns.
    #[allow(clippy::too_many_arguments)]
    fn se_project(
        &self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        wp: &VkTensor,
        bias: &VkTensor,
        resid: Option<&VkTensor>,
        out: &VkTensor,
        act: Activation,
    ) -> Result<()> {
        let c = x.shape.channels();
        let pooled = self.tmp(c)?;
        self.pool_into(x, PoolKind::Avg, &pooled, 0)?;
        let s = self.channel_attention(c, &pooled, 1, mlp, act)?;
        let gemm = Gemm {
            a: &x.buf,
            b: &wp.buf,
            b_off: 0,
            bias: Some((&bias.buf, 0)),
            mix: None,
            scale: Some(&s),
            resid: resid.map(|r| &r.buf),
            m: u(x.shape.positions()),
            n: u(wp.shape.channels()),
            k: u(c),
            act: Activation::Identity,
            conv: None,
        };
        self.gemm(gemm, &out.buf)
    }

    /// The channel attention vector `s = sigmoid(sum_r MLP(v_r))` of the `rows` pooled
    /// vectors in `pooled [rows, C]`.
    fn channel_attention(
        &self,
        c: usize,
        pooled: &Buffer,
        rows: usize,
        mlp: Mlp<'_, VkTensor>,
        act: Activation,
    ) -> Result<Buffer> {
        let h = mlp.w1.shape.channels();
        let (a, slope) = act_code(act);
        let hid = self.tmp(rows * h)?;
        self.run(
            k::wgsl!("mlp_hidden"),
            &[pooled, &mlp.w1.buf, &mlp.b1.buf, &hid],
            &[u(rows), u(c), u(h), a, slope.to_bits()],
            self.groups_1d(rows * h),
        )?;
        let s = self.tmp(c)?;
        self.run(
            k::wgsl!("mlp_out"),
            &[&hid, &mlp.w2.buf, &mlp.b2.buf, &s],
            &[u(rows), u(c), u(h)],
            self.groups_1d(c),
        )?;
        Ok(s)
    }

    /// CBAM's channel attention: `x`'s average and max pools, then [`Self::channel_mlp_apply`].
    fn cbam_channel_into(
        &self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        act: Activation,
        out: &VkTensor,
    ) -> Result<()> {
        let c = x.shape.channels();
        let pooled = self.tmp(2 * c)?;
        self.pool_into(x, PoolKind::Avg, &pooled, 0)?;
        self.pool_into(x, PoolKind::Max, &pooled, c)?;
        self.channel_mlp_apply(x, &pooled, 2, mlp, act, out)
    }

    /// CBAM's spatial attention of `x [X, Y, Z, C]` with the `kernel^3` conv `w`, `b`:
    /// `channel_stats` (mean, max over channels), then `cbam_spatial` (conv, sigmoid, scale).
    fn cbam_spatial_into(
        &self,
        x: &VkTensor,
        w: &VkTensor,
        b: &VkTensor,
        kernel: usize,
        out: &VkTensor,
    ) -> Result<()> {
        let (pos, c) = (x.shape.positions(), x.shape.channels());
        let [dx, dy, dz] = dims3(x.shape);
        let m = self.tmp(2 * pos)?;
        self.run(
            k::wgsl!("channel_stats"),
            &[&x.buf, &m],
            &[u(pos), u(c)],
            self.groups_1d(pos),
        )?;
        self.run(
            k::wgsl!("cbam_spatial"),
            &[&x.buf, &m, &w.buf, &b.buf, &out.buf],
            &[u(pos), u(c), dx, dy, dz, u(kernel)],
            self.groups_1d(pos),
        )
    }

    /// [`Self::channel_attention`], then `out = x * s[c]`.
    fn channel_mlp_apply(
        &self,
        x: &VkTensor,
        pooled: &Buffer,
        rows: usize,
        mlp: Mlp<'_, VkTensor>,
        act: Activation,
        out: &VkTensor,
    ) -> Result<()> {
        let c = x.shape.channels();
        let s = self.channel_attention(c, pooled, rows, mlp, act)?;
        let n = x.shape.len();
        self.run(
            k::wgsl!("scale_channels"),
            &[&x.buf, &s, &out.buf],
            &[u(n), u(c)],
            self.groups_1d(n),
        )
    }

    /// The softmax fusion of `stacked [positions of out, scales * C]` into `out [.., C]`.
    fn fuse_scales(
        &self,
        stacked: &Buffer,
        scales: usize,
        w: &VkTensor,
        b: &VkTensor,
        out: &VkTensor,
    ) -> Result<()> {
        let pos = out.shape.positions();
        self.run(
            k::wgsl!("scale_fusion"),
            &[stacked, &w.buf, &b.buf, &out.buf],
            &[u(pos), u(scales), u(out.shape.channels())],
            self.groups_1d(pos),
        )
    }

    /// FLoSP of `scales` into `out` (`oc` channels a voxel: stacked or summed by `p.reduce`).
    fn flosp_into(
        &self,
        scales: &[FlospScale<'_, VkTensor>],
        mask: &VkTensor,
        out: &Buffer,
        oc: usize,
        p: &FlospParams,
    ) -> Result<()> {
        let n = p.dims.iter().product::<usize>();
        for (s, sc) in scales.iter().enumerate() {
            let f = sc.features.shape;
            let c = f.channels();
            let (coff, accumulate) = match p.reduce {
                ScaleReduce::Stack => (s * c, false),
                ScaleReduce::Sum => (0, s > 0),
            };
            let flags = u32::from(p.sampling == Sampling::Nearest)
                | (u32::from(p.wrap) << 1)
                | (u32::from(accumulate) << 2)
                | (u32::from(sc.offset.is_some()) << 3);
            let offset = sc.offset.map_or(&self.dummy_act, |o| &o.buf);
            let push = [
                u(n),
                u(c),
                u(f.dims()[0]),
                u(f.dims()[1]),
                u(oc),
                u(coff),
                flags,
            ];
            self.run(
                k::wgsl!("flosp"),
                &[&sc.features.buf, &sc.positions.buf, offset, &mask.buf, out],
                &push,
                self.groups_1d(n * c),
            )?;
        }
        Ok(())
    }

    /// Multilinear upsampling of `x` into `out`, plus `skip` where given.
    fn upsample(
        &self,
        x: &VkTensor,
        skip: Option<&VkTensor>,
        out: &VkTensor,
        factor: usize,
    ) -> Result<()> {
        let [ix, iy, iz] = dims3(x.shape);
        let fz = if x.shape.rank() == 3 { 1 } else { u(factor) };
        let n = out.shape.len();
        let push = [
            u(n),
            u(x.shape.channels()),
            ix,
            iy,
            iz,
            u(factor),
            u(factor),
            fz,
            u32::from(skip.is_some()),
        ];
        let skip = skip.map_or(&self.dummy_act, |t| &t.buf);
        self.run(
            k::wgsl!("upsample"),
            &[&x.buf, skip, &out.buf],
            &push,
            self.groups_1d(n),
        )
    }
}

impl Backend for Vulkan {
    type Tensor = VkTensor;

    fn name(&self) -> &str {
        "vulkan"
    }

    fn alloc(&mut self, dtype: DType, shape: Shape) -> Result<VkTensor> {
        let t = self.tensor(dtype, shape, self.storage())?;
        self.gpu.fill(&t.buf, t.buf.len(), 0).vk()?;
        Ok(t)
    }

    fn upload_f32(&mut self, shape: Shape, data: &[f32]) -> Result<VkTensor> {
        if data.len() != shape.len() {
            return Err(BackendError::Length {
                shape,
                len: data.len(),
            });
        }
        let t = self.tensor(DType::F32, shape, Storage::F32)?;
        self.gpu
            .upload(&t.buf, 0, &Self::encode(data, Storage::F32))
            .vk()?;
        Ok(t)
    }

    fn upload_u32(&mut self, shape: Shape, data: &[u32]) -> Result<VkTensor> {
        if data.len() != shape.len() {
            return Err(BackendError::Length {
                shape,
                len: data.len(),
            });
        }
        let t = self.tensor(DType::U32, shape, Storage::F32)?;
        let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_ne_bytes()).collect();
        self.gpu.upload(&t.buf, 0, &bytes).vk()?;
        Ok(t)
    }

    fn write_f32(&mut self, t: &mut VkTensor, data: &[f32]) -> Result<()> {
        want("write_f32", t, DType::F32)?;
        if data.len() != t.shape.len() {
            return Err(BackendError::Length {
                shape: t.shape,
                len: data.len(),
            });
        }
        let bytes = Self::encode(data, t.buf.storage());
        self.gpu.upload(&t.buf, 0, &bytes).vk()
    }

    fn download_f32(&mut self, t: &VkTensor, out: &mut [f32]) -> Result<()> {
        want("download_f32", t, DType::F32)?;
        if out.len() != t.shape.len() {
            return Err(BackendError::Length {
                shape: t.shape,
                len: out.len(),
            });
        }
        let storage = t.buf.storage();
        let bytes = self
            .gpu
            .download(&t.buf, (storage.bytes() * out.len()) as u64)
            .vk()?;
        match storage {
            Storage::F32 => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
                    *o = f32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
                }
            }
            Storage::F16 => {
                for (o, b) in out.iter_mut().zip(bytes.chunks_exact(2)) {
                    *o = half::f16::from_ne_bytes([b[0], b[1]]).to_f32();
                }
            }
        }
        Ok(())
    }

    fn download_u32(&mut self, t: &VkTensor, out: &mut [u32]) -> Result<()> {
        want("download_u32", t, DType::U32)?;
        if out.len() != t.shape.len() {
            return Err(BackendError::Length {
                shape: t.shape,
                len: out.len(),
            });
        }
        let bytes = self.gpu.download(&t.buf, 4 * out.len() as u64).vk()?;
        for (o, b) in out.iter_mut().zip(bytes.chunks_exact(4)) {
            *o = u32::from_ne_bytes([b[0], b[1], b[2], b[3]]);
        }
        Ok(())
    }

    fn download_u8(&mut self, t: &VkTensor, out: &mut [u8]) -> Result<()> {
        want("download_u8", t, DType::U8)?;
        if out.len() != t.shape.len() {
            return Err(BackendError::Length {
                shape: t.shape,
                len: out.len(),
            });
        }
        let bytes = self.gpu.download(&t.buf, out.len() as u64).vk()?;
        out.copy_from_slice(&bytes);
        Ok(())
    }

    fn shape(&self, t: &VkTensor) -> Shape {
        t.shape
    }

    fn dtype(&self, t: &VkTensor) -> DType {
        t.dtype
    }

    fn flush(&mut self) -> Result<()> {
        self.gpu.flush().vk()
    }

    fn storage_roundoff(&self) -> f64 {
        self.storage().unit_roundoff()
    }
}

impl Ops2d for Vulkan {
    fn conv2d(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<Conv2dParams>,
    ) -> Result<()> {
        self.conv(x, w, bias, out, p.kernel, p.stride, p.padding, p.act)
    }

    fn depthwise_conv2d(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<DepthwiseConv2dParams>,
    ) -> Result<()> {
        self.depthwise(x, w, bias, out, p.kernel, p.stride, p.padding, p.act)
    }

    fn pointwise(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<PointwiseParams>,
    ) -> Result<()> {
        self.matmul(x, w, bias, out, p.act)
    }

    fn expand_depthwise2d(
        &mut self,
        x: &VkTensor,
        w_e: &VkTensor,
        b_e: &VkTensor,
        w_d: &VkTensor,
        b_d: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<ExpandDepthwise2dParams>,
    ) -> Result<()> {
        let expand = Some(([w_e, b_e], p.expand.act));
        self.expand_then_depthwise(x, expand, [w_d, b_d], p.dw, out)
    }

    fn linear(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<LinearParams>,
    ) -> Result<()> {
        self.matmul(x, w, bias, out, p.act)
    }

    fn bias_act(
        &mut self,
        x: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<BiasActParams>,
    ) -> Result<()> {
        self.affine(x, None, bias, out, p.act)
    }

    fn batch_norm(
        &mut self,
        x: &VkTensor,
        scale: &VkTensor,
        shift: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<BatchNormParams>,
    ) -> Result<()> {
        self.affine(x, Some(scale), Some(shift), out, p.act)
    }

    fn group_norm(
        &mut self,
        x: &VkTensor,
        gamma: &VkTensor,
        beta: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<GroupNormParams>,
    ) -> Result<()> {
        const OP: &str = "group_norm";
        let (pos, c) = (x.shape.positions(), x.shape.channels());
        let cpg = c / p.groups;
        let chunks = pos.div_ceil(256);
        if chunks > self.gpu.max_groups_x() as usize {
            return Err(BackendError::unsupported(OP, format!("{pos} positions")));
        }
        let part = self.tmp(p.groups * chunks * 3)?;
        self.run(
            k::wgsl!("gn_moments"),
            &[&x.buf, &part],
            &[u(pos), u(c), u(cpg), u(chunks)],
            [u(chunks), u(p.groups), 1],
        )?;
        let stats = self.tmp(2 * p.groups)?;
        self.run(
            k::wgsl!("gn_combine"),
            &[&part, &stats],
            &[u(p.groups), u(chunks), p.eps.to_bits()],
            [u(p.groups).div_ceil(64), 1, 1],
        )?;
        let (a, slope) = act_code(p.act);
        let n = x.shape.len();
        self.run(
            k::wgsl!("gn_apply"),
            &[&x.buf, &stats, &gamma.buf, &beta.buf, &out.buf],
            &[u(n), u(c), u(cpg), a, slope.to_bits()],
            self.groups_1d(n),
        )
    }

    fn squeeze_excite(
        &mut self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        out: &mut VkTensor,
        p: &Checked<SqueezeExciteParams>,
    ) -> Result<()> {
        let pooled = self.tmp(x.shape.channels())?;
        self.pool_into(x, PoolKind::Avg, &pooled, 0)?;
        self.channel_mlp_apply(x, &pooled, 1, mlp, p.act, out)
    }

    fn squeeze_excite_project(
        &mut self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        wp: &VkTensor,
        bias: &VkTensor,
        resid: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<SqueezeExciteProjectParams>,
    ) -> Result<()> {
        self.se_project(x, mlp, wp, bias, resid, out, p.act)
    }

    fn mbconv2d(
        &mut self,
        x: &VkTensor,
        expand: Option<[&VkTensor; 2]>,
        w_d: &VkTensor,
        b_d: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        wp: &VkTensor,
        bias: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<MbConv2dParams>,
    ) -> Result<()> {
        let d = self.tmp_tensor(out.shape.with_channels(b_d.shape.channels()))?;
        let expand = expand.zip(p.expand).map(|(w, e)| (w, e.act));
        self.expand_then_depthwise(x, expand, [w_d, b_d], p.dw, &d)?;
        let resid = p.residual.then_some(x);
        self.se_project(&d, mlp, wp, bias, resid, out, p.se.act)
    }

    fn global_pool(
        &mut self,
        x: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<GlobalPoolParams>,
    ) -> Result<()> {
        self.pool_into(x, p.kind, &out.buf, 0)
    }

    fn upsample_bilinear(
        &mut self,
        x: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, None, out, p.factor)
    }

    fn concat(
        &mut self,
        inputs: &[&VkTensor],
        out: &mut VkTensor,
        _p: &Checked<ConcatParams>,
    ) -> Result<()> {
        self.concat_into(inputs, out)
    }

    fn concat_conv(
        &mut self,
        a: &VkTensor,
        b: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<ConcatConvParams>,
    ) -> Result<()> {
        let (ca, cb) = (a.shape.channels(), b.shape.channels());
        let cat = self.tmp_tensor(a.shape.with_channels(ca + cb))?;
        self.concat_into(&[a, b], &cat)?;
        match p.conv {
            ConcatConv::Pointwise(pw) => self.matmul(&cat, w, bias, out, pw.act),
            ConcatConv::Conv2d(c) => {
                self.conv(&cat, w, bias, out, c.kernel, c.stride, c.padding, c.act)
            }
        }
    }

    fn add(
        &mut self,
        a: &VkTensor,
        b: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<AddParams>,
    ) -> Result<()> {
        let (ac, slope) = act_code(p.act);
        let n = a.shape.len();
        self.run(
            k::wgsl!("add"),
            &[&a.buf, &b.buf, &out.buf],
            &[u(n), ac, slope.to_bits()],
            self.groups_1d(n),
        )
    }
}

impl Ops3d for Vulkan {
    fn depthwise_conv3d(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<DepthwiseConv3dParams>,
    ) -> Result<()> {
        self.depthwise(x, w, bias, out, p.kernel, p.stride, p.padding, p.act)
    }

    fn depthwise_pointwise3d(
        &mut self,
        x: &VkTensor,
        w_dw: &VkTensor,
        b_dw: &VkTensor,
        w_pw: &VkTensor,
        b_pw: &VkTensor,
        residual: bool,
        out: &mut VkTensor,
        p: &Checked<DepthwisePointwise3dParams>,
    ) -> Result<()> {
        let d = p.dw;
        let h = self.tmp_tensor(out.shape.with_channels(x.shape.channels()))?;
        self.depthwise(
            x,
            w_dw,
            Some(b_dw),
            &h,
            d.kernel,
            d.stride,
            d.padding,
            d.act,
        )?;
        let gemm = Gemm {
            a: &h.buf,
            b: &w_pw.buf,
            b_off: 0,
            bias: Some((&b_pw.buf, 0)),
            mix: None,
            scale: None,
            resid: residual.then_some(&x.buf),
            m: u(out.shape.positions()),
            n: u(out.shape.channels()),
            k: u(x.shape.channels()),
            act: Activation::Identity,
            conv: None,
        };
        self.gemm(gemm, &out.buf)
    }

    fn conv3d(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<Conv3dParams>,
    ) -> Result<()> {
        self.conv(x, w, bias, out, p.kernel, p.stride, p.padding, p.act)
    }

    fn upsample_trilinear(
        &mut self,
        x: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, None, out, p.factor)
    }

    fn upsample_add(
        &mut self,
        x: &VkTensor,
        skip: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, Some(skip), out, p.factor)
    }

    fn gather(
        &mut self,
        src: &VkTensor,
        index: &VkTensor,
        out: &mut VkTensor,
        _p: &Checked<GatherParams>,
    ) -> Result<()> {
        self.gather_into(src, index, out)
    }

    fn gather_pointwise(
        &mut self,
        src: &VkTensor,
        index: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<GatherPointwiseParams>,
    ) -> Result<()> {
        let rows = self.tmp_tensor(out.shape.with_channels(src.shape.channels()))?;
        self.gather_into(src, index, &rows)?;
        self.matmul(&rows, w, bias, out, p.pointwise.act)
    }

    fn gather_concat_pointwise(
        &mut self,
        a: &VkTensor,
        src: &VkTensor,
        index: &VkTensor,
        w: &VkTensor,
        bias: Option<&VkTensor>,
        out: &mut VkTensor,
        p: &Checked<GatherConcatPointwiseParams>,
    ) -> Result<()> {
        let (ca, cs) = (a.shape.channels(), src.shape.channels());
        let rows = self.tmp_tensor(a.shape.with_channels(cs))?;
        self.gather_into(src, index, &rows)?;
        let cat = self.tmp_tensor(a.shape.with_channels(ca + cs))?;
        self.concat_into(&[a, &rows], &cat)?;
        self.matmul(&cat, w, bias, out, p.pointwise.act)
    }

    fn cbam_channel(
        &mut self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        out: &mut VkTensor,
        p: &Checked<CbamChannelParams>,
    ) -> Result<()> {
        self.cbam_channel_into(x, mlp, p.act, out)
    }

    fn cbam_spatial(
        &mut self,
        x: &VkTensor,
        w: &VkTensor,
        b: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<CbamSpatialParams>,
    ) -> Result<()> {
        self.cbam_spatial_into(x, w, b, p.kernel, out)
    }

    fn cbam(
        &mut self,
        x: &VkTensor,
        mlp: Mlp<'_, VkTensor>,
        w: &VkTensor,
        b: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<CbamParams>,
    ) -> Result<()> {
        let attended = self.tmp_tensor(x.shape)?;
        self.cbam_channel_into(x, mlp, p.channel.act, &attended)?;
        self.cbam_spatial_into(&attended, w, b, p.spatial.kernel, out)
    }

    fn grad_energy(
        &mut self,
        x: &VkTensor,
        out: &mut VkTensor,
        _p: &Checked<GradEnergyParams>,
    ) -> Result<()> {
        let pos = x.shape.positions();
        let [dx, dy, dz] = dims3(x.shape);
        self.run(
            k::wgsl!("grad_energy"),
            &[&x.buf, &out.buf],
            &[u(pos), u(x.shape.channels()), dx, dy, dz],
            self.groups_1d(pos),
        )
    }

    fn gate(
        &mut self,
        logits: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<GateParams>,
    ) -> Result<()> {
        const OP: &str = "gate";
        let kk = logits.shape.channels();
        if kk > 32 {
            return Err(BackendError::unsupported(
                OP,
                format!("{kk} experts (at most 32)"),
            ));
        }
        let (mode, top) = match p.routing {
            Routing::Softmax => (0, 0),
            Routing::TopK(t) => (1, u(t)),
            Routing::Uniform => (2, 0),
        };
        let pos = logits.shape.positions();
        self.run(
            k::wgsl!("gate"),
            &[&logits.buf, &out.buf],
            &[u(pos), u(kk), mode, top],
            self.groups_1d(pos),
        )
    }

    fn expert_mixture(
        &mut self,
        y: &VkTensor,
        gates: &VkTensor,
        experts: Mlp<'_, VkTensor>,
        out: &mut VkTensor,
        p: &Checked<ExpertMixtureParams>,
    ) -> Result<()> {
        let Mlp { w1, b1, w2, b2 } = experts;
        let (n, c, kk, h) = (
            u(y.shape.positions()),
            u(y.shape.channels()),
            u(gates.shape.channels()),
            u(w1.shape.channels()),
        );
        let hid = self.tmp_activations((n * h) as usize)?;
        let spare = if kk > 1 {
            Some(self.tmp_activations((n * c) as usize)?)
        } else {
            None
        };
        // Experts accumulate by ping-pong between `out` and `spare`, ending in `out`.
        let mut src: &Buffer = &y.buf;
        for e in 0..kk {
            self.gemm(
                Gemm {
                    a: &y.buf,
                    b: &w1.buf,
                    b_off: e * c * h,
                    bias: Some((&b1.buf, e * h)),
                    mix: None,
                    scale: None,
                    resid: None,
                    m: n,
                    n: h,
                    k: c,
                    act: p.act,
                    conv: None,
                },
                &hid,
            )?;
            let dst: &Buffer = match &spare {
                Some(s) if (kk - 1 - e) % 2 == 1 => s,
                _ => &out.buf,
            };
            self.gemm(
                Gemm {
                    a: &hid,
                    b: &w2.buf,
                    b_off: e * h * c,
                    bias: Some((&b2.buf, e * c)),
                    mix: Some((src, &gates.buf, e, kk)),
                    scale: None,
                    resid: None,
                    m: n,
                    n: c,
                    k: h,
                    act: Activation::Identity,
                    conv: None,
                },
                dst,
            )?;
            src = dst;
        }
        Ok(())
    }

    fn argmax(
        &mut self,
        x: &VkTensor,
        out: &mut VkTensor,
        _p: &Checked<ArgmaxParams>,
    ) -> Result<()> {
        let pos = x.shape.positions();
        let words = pos.div_ceil(4);
        self.run(
            k::wgsl!("argmax"),
            &[&x.buf, &out.buf],
            &[u(pos), u(x.shape.channels()), u(words)],
            self.groups_1d(words),
        )
    }
}

impl LiftOps for Vulkan {
    fn flosp(
        &mut self,
        scales: &[FlospScale<'_, VkTensor>],
        mask: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<FlospParams>,
    ) -> Result<()> {
        self.flosp_into(scales, mask, &out.buf, out.shape.channels(), p)
    }

    fn flosp_softmax(
        &mut self,
        scales: &[FlospScale<'_, VkTensor>],
        mask: &VkTensor,
        w: &VkTensor,
        b: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<FlospParams>,
    ) -> Result<()> {
        let oc = scales.len() * out.shape.channels();
        let stacked = self.tmp_activations(out.shape.positions() * oc)?;
        self.flosp_into(scales, mask, &stacked, oc, p)?;
        self.fuse_scales(&stacked, scales.len(), w, b, out)
    }

    fn scale_fusion(
        &mut self,
        stacked: &VkTensor,
        w: &VkTensor,
        b: &VkTensor,
        out: &mut VkTensor,
        p: &Checked<ScaleFusionParams>,
    ) -> Result<()> {
        self.fuse_scales(&stacked.buf, p.scales, w, b, out)
    }
}
