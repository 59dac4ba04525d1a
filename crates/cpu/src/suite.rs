//! The conformance suite shared by `cargo test` and `cargo xtask conformance`: every op of the
//! seam on random non-zero inputs (odd and prime sizes, channel counts that are not multiples
//! of any SIMD width, strides 1 and 2), run through any backend by [`run`], compared with the
//! reference by [`compare`] under a named [`Tolerance`].

use decoder::flosp::{FlospParams, Sampling, ScaleFusionParams, ScaleReduce};
use decoder::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams, Routing,
};
use nn2d::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams,
    ConcatParams, Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, PointwiseParams, PoolKind, SqueezeExciteParams,
    SqueezeExciteProjectParams, UpsampleParams,
};
use tensor::{DType, Result, Shape};

pub use decoder::{Op, Seam};

/// How close a backend must be to the reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Tolerance {
    /// Bit-identical (copies, labels).
    Exact,
    /// Max relative error, an element's error being `|got - ref| / max(|ref|, rms(ref))`.
    Rel(f64),
}

/// The seam's per-op `f32` tolerance: max relative error 1e-5 against the reference.
pub const F32_OP: Tolerance = Tolerance::Rel(1e-5);

/// How many storage roundings an op's tolerance allows for on a backend that stores tensors
/// rounded ([`Tolerance::with_storage_roundoff`]): the output's own, the activation-sized
/// scratch of a fused op, and their propagation through its sums and softmax (measured with
/// f16 storage on lavapipe: at most 3.6, in `flosp_softmax`).
pub const STORAGE_ROUNDINGS: f64 = 8.0;

impl Tolerance {
    /// This tolerance on a backend whose stored tensors carry the unit roundoff `u`
    /// (`tensor::Backend::storage_roundoff`; `2^-11` for f16 storage): `Rel(r)` becomes
    /// `Rel(r + STORAGE_ROUNDINGS u)` and `Exact` `Rel(STORAGE_ROUNDINGS u)`; unchanged for
    /// `u = 0`. Labels stay exact (they are compared as labels).
    pub fn with_storage_roundoff(self, u: f64) -> Tolerance {
        match self {
            _ if u == 0.0 => self,
            Tolerance::Exact => Tolerance::Rel(STORAGE_ROUNDINGS * u),
            Tolerance::Rel(r) => Tolerance::Rel(r + STORAGE_ROUNDINGS * u),
        }
    }
}

/// The host data of one input.
#[derive(Clone, Debug)]
pub enum Data {
    /// `f32` elements.
    F32(Vec<f32>),
    /// `u32` elements.
    U32(Vec<u32>),
}

/// One conformance case.
#[derive(Clone, Debug)]
pub struct Case {
    /// The op with its params and operand layout.
    pub op: Op,
    /// A short description of shapes and params for the table.
    pub label: String,
    /// Inputs in the op's operand order.
    pub inputs: Vec<(Shape, Data)>,
    /// The tolerance.
    pub tolerance: Tolerance,
}

/// The output of a case.
#[derive(Clone, Debug, PartialEq)]
pub enum Output {
    /// `f32` elements.
    F32(Vec<f32>),
    /// `u8` labels.
    U8(Vec<u8>),
}

/// A case's tensors on a backend: inputs uploaded, output allocated.
pub struct Prepared<B: tensor::Backend> {
    inputs: Vec<B::Tensor>,
    out: B::Tensor,
    dtype: DType,
}

/// Runs `case` on backend `b`: [`prepare`], [`exec`], [`fetch`].
pub fn run<B: Seam>(b: &mut B, case: &Case) -> Result<Output> {
    let mut p = prepare(b, case)?;
    exec(b, case, &mut p)?;
    fetch(b, &p)
}

/// Uploads the inputs of `case` and allocates its output (shape and type from
/// [`Op::output`]).
pub fn prepare<B: Seam>(b: &mut B, case: &Case) -> Result<Prepared<B>> {
    let mut t = Vec::with_capacity(case.inputs.len());
    let mut operands = Vec::with_capacity(case.inputs.len());
    for (shape, data) in &case.inputs {
        let (tensor, dtype) = match data {
            Data::F32(v) => (b.upload_f32(*shape, v)?, DType::F32),
            Data::U32(v) => (b.upload_u32(*shape, v)?, DType::U32),
        };
        t.push(tensor);
        operands.push((*shape, dtype));
    }
    let (out_shape, dtype) = case.op.output(&operands)?;
    let out = b.alloc(dtype, out_shape)?;
    Ok(Prepared {
        inputs: t,
        out,
        dtype,
    })
}

/// Runs the op of `case` on prepared tensors (again and again, for benchmarks) through
/// [`Op::run`], the dispatch the network runs.
pub fn exec<B: Seam>(b: &mut B, case: &Case, p: &mut Prepared<B>) -> Result<()> {
    let operands: Vec<&B::Tensor> = p.inputs.iter().collect();
    case.op.run(b, &operands, &mut p.out)
}

/// Downloads the output of a prepared case.
pub fn fetch<B: Seam>(b: &mut B, p: &Prepared<B>) -> Result<Output> {
    Ok(match p.dtype {
        DType::U8 => Output::U8(b.to_vec_u8(&p.out)?),
        _ => Output::F32(b.to_vec_f32(&p.out)?),
    })
}

/// The errors of one comparison.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Errors {
    /// Max absolute error (labels: max label difference).
    pub max_abs: f64,
    /// Max relative error (labels: fraction of labels that differ).
    pub max_rel: f64,
    /// Within the tolerance.
    pub pass: bool,
}

/// Compares `got` with the reference output `want` under `tol`.
pub fn compare(got: &Output, want: &Output, tol: Tolerance) -> Errors {
    match (got, want) {
        (Output::F32(g), Output::F32(w)) if g.len() == w.len() => {
            let rms = (w.iter().map(|&v| f64::from(v) * f64::from(v)).sum::<f64>()
                / w.len().max(1) as f64)
                .sqrt();
            let (mut max_abs, mut max_rel) = (0.0f64, 0.0f64);
            for (&a, &b) in g.iter().zip(w) {
                let (a, b) = (f64::from(a), f64::from(b));
                let e = if a.is_nan() || b.is_nan() {
                    f64::INFINITY
                } else {
                    (a - b).abs()
                };
                max_abs = max_abs.max(e);
                max_rel = max_rel.max(e / b.abs().max(rms).max(f64::MIN_POSITIVE));
            }
            let pass = match tol {
                Tolerance::Exact => max_abs == 0.0,
                Tolerance::Rel(r) => max_rel <= r,
            };
            Errors {
                max_abs,
                max_rel,
                pass,
            }
        }
        (Output::U8(g), Output::U8(w)) if g.len() == w.len() => {
            let diff = g.iter().zip(w).filter(|(a, b)| a != b).count();
            let max_abs = g
                .iter()
                .zip(w)
                .map(|(&a, &b)| a.abs_diff(b))
                .max()
                .unwrap_or(0);
            Errors {
                max_abs: f64::from(max_abs),
                max_rel: diff as f64 / w.len().max(1) as f64,
                pass: diff == 0,
            }
        }
        _ => Errors {
            max_abs: f64::INFINITY,
            max_rel: f64::INFINITY,
            pass: false,
        },
    }
}

/// A deterministic xorshift stream of non-zero test values.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A stream from `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1)
    }
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f32 {
        (self.next() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in `[lo, hi)`.
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform below `n`.
    pub fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    /// `n` values of magnitude in `[0.05, scale)` with random signs: never zero.
    pub fn nonzero(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n)
            .map(|_| {
                let m = self.range(0.05, scale.max(0.06));
                if self.next() & 1 == 0 { m } else { -m }
            })
            .collect()
    }
}

/// Builds the cases.
struct Builder {
    rng: Rng,
    cases: Vec<Case>,
}

impl Builder {
    fn f(&mut self, dims: &[usize], scale: f32) -> (Shape, Data) {
        let s = Shape::new(dims).expect("test shapes have rank 1..=6");
        (s, Data::F32(self.rng.nonzero(s.len(), scale)))
    }
    /// Weights scaled by `1 / sqrt(fan_in)` so outputs stay O(1).
    fn w(&mut self, dims: &[usize], fan_in: usize) -> (Shape, Data) {
        self.f(dims, 1.0 / (fan_in as f32).sqrt() * 1.5)
    }
    fn push(&mut self, label: String, inputs: Vec<(Shape, Data)>, op: Op, tolerance: Tolerance) {
        self.cases.push(Case {
            op,
            label,
            inputs,
            tolerance,
        });
    }
}

fn dims_label(d: &[usize]) -> String {
    d.iter().map(usize::to_string).collect::<Vec<_>>().join("x")
}

/// Every case (deterministic).
pub fn cases() -> Vec<Case> {
    let mut b = Builder {
        rng: Rng::new(5),
        cases: Vec::new(),
    };
    dense_2d_cases(&mut b);
    channel_cases(&mut b);
    volume_cases(&mut b);
    lift_cases(&mut b);
    b.cases
}

/// conv2d, depthwise conv2d, pointwise, linear.
fn dense_2d_cases(b: &mut Builder) {
    // conv2d: [h, w, cin] -> cout, (k, stride, pad); the stem's shape (3 channels in, so the
    // im2col copies of 3 to 9 values); the last four reach the Vulkan kernel's direct
    // (cout <= 8), narrow and wide GEMM-tile paths.
    for &(h, w, cin, cout, k, s, p, act) in &[
        (17, 13, 7, 11, 3, 1, 1, Activation::Relu),
        (17, 13, 7, 11, 3, 2, 1, Activation::Silu),
        (11, 9, 5, 3, 5, 2, 2, Activation::Identity),
        (15, 19, 3, 16, 3, 2, 1, Activation::Relu),
        (13, 7, 19, 23, 1, 1, 0, Activation::Gelu),
        (13, 11, 7, 19, 3, 1, 1, Activation::Gelu),
        (13, 11, 7, 5, 3, 2, 1, Activation::Silu),
        (17, 9, 5, 12, 5, 2, 2, Activation::LeakyRelu(0.01)),
        (9, 7, 33, 67, 3, 1, 1, Activation::Relu),
    ] {
        let p = Conv2dParams {
            kernel: k,
            stride: s,
            padding: p,
            act,
        };
        let inputs = vec![
            b.f(&[h, w, cin], 1.0),
            b.w(&[k, k, cin, cout], k * k * cin),
            b.f(&[cout], 0.5),
        ];
        b.push(
            format!("{} k{k} s{s} -> {cout} {act:?}", dims_label(&[h, w, cin])),
            inputs,
            Op::Conv2d(p, true),
            F32_OP,
        );
    }
    for &(h, w, c, k, s, act, bias) in &[
        (19, 23, 37, 3, 1, Activation::Silu, true),
        (19, 23, 37, 3, 2, Activation::Identity, true),
        (13, 11, 21, 5, 1, Activation::Relu, false),
        (13, 11, 21, 5, 2, Activation::Gelu, true),
    ] {
        let p = DepthwiseConv2dParams {
            kernel: k,
            stride: s,
            padding: k / 2,
            act,
        };
        let mut inputs = vec![b.f(&[h, w, c], 1.0), b.w(&[k, k, c], k * k)];
        if bias {
            inputs.push(b.f(&[c], 0.5));
        }
        b.push(
            format!("{} k{k} s{s} {act:?}", dims_label(&[h, w, c])),
            inputs,
            Op::DepthwiseConv2d(p, bias),
            F32_OP,
        );
    }
    for &(ref d, cout, act) in &[
        (vec![13usize, 11, 7, 37], 29, Activation::Gelu),
        (vec![29, 31, 19], 5, Activation::Relu),
        (vec![7, 5, 3, 32], 64, Activation::Identity),
        (vec![7, 5, 3, 33], 65, Activation::Relu),
        (vec![131, 17], 5, Activation::Relu),
        (vec![11, 13, 32], 64, Activation::Relu),
    ] {
        let cin = d[d.len() - 1];
        let inputs = vec![b.f(d, 1.0), b.w(&[cin, cout], cin), b.f(&[cout], 0.5)];
        b.push(
            format!("{} -> {cout} {act:?}", dims_label(d)),
            inputs,
            Op::Pointwise(PointwiseParams { act }, true),
            F32_OP,
        );
    }
    for &(ref d, cout) in &[
        (vec![37usize], 2),
        (vec![3, 19], 23),
        (vec![37], 11),
        (vec![3, 37], 70),
    ] {
        let cin = d[d.len() - 1];
        let inputs = vec![b.f(d, 1.0), b.w(&[cin, cout], cin), b.f(&[cout], 0.5)];
        b.push(
            format!("{} -> {cout}", dims_label(d)),
            inputs,
            Op::Linear(LinearParams::default(), true),
            F32_OP,
        );
    }
}

/// Every activation (leaky ReLU with slope 0.1), as the cases exercise them.
pub const ACTIVATIONS: [Activation; 6] = [
    Activation::Identity,
    Activation::Relu,
    Activation::LeakyRelu(0.1),
    Activation::Silu,
    Activation::Gelu,
    Activation::Sigmoid,
];

/// The rank-generic channel ops: bias + activation (every activation), BatchNorm, GroupNorm,
/// squeeze-excite, pooling, bilinear upsampling, concat, add.
fn channel_cases(b: &mut Builder) {
    for act in ACTIVATIONS {
        // Wide inputs reach the activations' tails.
        let inputs = vec![b.f(&[7, 11, 37], 6.0), b.f(&[37], 0.5)];
        b.push(
            format!("7x11x37 {act:?}"),
            inputs,
            Op::BiasAct(BiasActParams { act }, true),
            F32_OP,
        );
    }
    let inputs = vec![b.f(&[5, 3, 19], 1.0)];
    b.push(
        "5x3x19 Gelu, no bias".into(),
        inputs,
        Op::BiasAct(
            BiasActParams {
                act: Activation::Gelu,
            },
            false,
        ),
        F32_OP,
    );
    let inputs = vec![b.f(&[13, 11, 37], 2.0), b.f(&[37], 1.0), b.f(&[37], 1.0)];
    b.push(
        "13x11x37 Silu".into(),
        inputs,
        Op::BatchNorm(BatchNormParams {
            act: Activation::Silu,
        }),
        F32_OP,
    );
    for &(ref d, groups, act) in &[
        (vec![9usize, 7, 5, 36], 4, Activation::Gelu),
        (vec![17, 13, 21], 3, Activation::Identity),
    ] {
        let c = d[d.len() - 1];
        let (x, g, be) = (b.f(d, 2.0), b.f(&[c], 1.0), b.f(&[c], 1.0));
        let p = GroupNormParams {
            groups,
            eps: 1e-5,
            act,
        };
        b.push(
            format!("{} g{groups} {act:?}", dims_label(d)),
            vec![x, g, be],
            Op::GroupNorm(p),
            F32_OP,
        );
    }
    {
        let (c, h) = (37, 5);
        let inputs = vec![
            b.f(&[13, 17, c], 1.0),
            b.w(&[c, h], c),
            b.f(&[h], 0.5),
            b.w(&[h, c], h),
            b.f(&[c], 0.5),
        ];
        b.push(
            "13x17x37 hidden 5".into(),
            inputs,
            Op::SqueezeExcite(SqueezeExciteParams {
                act: Activation::Silu,
            }),
            F32_OP,
        );
    }
    // The fused MBConv head: small maps (one step of the CPU backend's 2 MiB window a thread)
    // and maps of 2 and 5 steps a band on 2 threads (rows carried over between steps; GEMM
    // blocks across row ends), strides 1 and 2, kernels 3 and 5, channel counts off every
    // SIMD width.
    for &(h, w, cin, c, k, s) in &[
        (19usize, 23usize, 7usize, 37usize, 3usize, 1usize),
        (13, 11, 5, 21, 5, 2),
        (24, 97, 6, 540, 3, 1),
        (40, 89, 5, 600, 5, 2),
    ] {
        let p = ExpandDepthwise2dParams {
            expand: PointwiseParams {
                act: Activation::Silu,
            },
            dw: DepthwiseConv2dParams {
                kernel: k,
                stride: s,
                padding: k / 2,
                act: Activation::Silu,
            },
        };
        let inputs = vec![
            b.f(&[h, w, cin], 1.0),
            b.w(&[cin, c], cin),
            b.f(&[c], 0.5),
            b.w(&[k, k, c], k * k),
            b.f(&[c], 0.5),
        ];
        b.push(
            format!("{} -> {c} k{k} s{s}", dims_label(&[h, w, cin])),
            inputs,
            Op::ExpandDepthwise2d(p),
            F32_OP,
        );
    }
    // The fused MBConv tail: rows over several GEMM row blocks, K off every tile width, wide
    // and narrow outputs, with and without the residual.
    for (dims, cout, residual) in [([23, 29], 20, true), ([13, 17], 11, false)] {
        let (c, h) = (37, 5);
        let [hh, ww] = dims;
        let mut inputs = vec![
            b.f(&[hh, ww, c], 1.0),
            b.w(&[c, h], c),
            b.f(&[h], 0.5),
            b.w(&[h, c], h),
            b.f(&[c], 0.5),
            b.w(&[c, cout], c),
            b.f(&[cout], 0.5),
        ];
        if residual {
            inputs.push(b.f(&[hh, ww, cout], 1.0));
        }
        b.push(
            format!("{hh}x{ww}x{c} hidden {h} -> {cout} residual {residual}"),
            inputs,
            Op::SqueezeExciteProject(
                SqueezeExciteProjectParams {
                    act: Activation::Silu,
                },
                residual,
            ),
            F32_OP,
        );
    }
    // A conv of a channel concatenation: pointwise over a volume (rows over several GEMM
    // blocks, K off every tile width) and a 2D map, conv2d 3x3 stride 1 and 5x5 stride 2,
    // with and without a bias.
    for &(dims, ca, cb, m, kernel, stride, bias) in &[
        (
            &[23usize, 29, 3][..],
            37usize,
            20usize,
            11usize,
            0usize,
            1usize,
            true,
        ),
        (&[13, 17][..], 64, 64, 64, 0, 1, false),
        (&[13, 17][..], 21, 6, 16, 3, 1, true),
        (&[11, 14][..], 5, 9, 7, 5, 2, false),
    ] {
        let silu = Activation::Silu;
        let conv = if kernel == 0 {
            ConcatConv::Pointwise(PointwiseParams { act: silu })
        } else {
            ConcatConv::Conv2d(Conv2dParams {
                kernel,
                stride,
                padding: kernel / 2,
                act: silu,
            })
        };
        let with = |c: usize| [dims, &[c]].concat();
        let w_dims = if kernel == 0 {
            vec![ca + cb, m]
        } else {
            vec![kernel, kernel, ca + cb, m]
        };
        let fan_in = (ca + cb) * kernel.max(1) * kernel.max(1);
        let mut inputs = vec![
            b.f(&with(ca), 1.0),
            b.f(&with(cb), 1.0),
            b.w(&w_dims, fan_in),
        ];
        if bias {
            inputs.push(b.f(&[m], 0.5));
        }
        let what = if kernel == 0 {
            "pointwise".to_string()
        } else {
            format!("conv2d k{kernel} s{stride}")
        };
        b.push(
            format!("{} + {cb} {what} -> {m} bias {bias}", dims_label(&with(ca))),
            inputs,
            Op::ConcatConv(ConcatConvParams { conv }, bias),
            F32_OP,
        );
    }
    // The whole MBConv block: with and without the expand conv, strides 1 and 2, kernels 3
    // and 5, rows of one and of two pooling runs (97, 70 and 65 positions), maps of one and
    // of several window steps a band, with and without the residual.
    for &(h, w, cin, c, k, s, cout, expand) in &[
        (
            19usize, 23usize, 7usize, 37usize, 3usize, 1usize, 7usize, true,
        ),
        (13, 11, 5, 21, 5, 2, 9, true),
        (24, 97, 6, 540, 3, 1, 6, true),
        (29, 70, 37, 37, 3, 1, 37, false),
        (17, 130, 20, 20, 5, 2, 11, false),
    ] {
        let silu = Activation::Silu;
        let residual = s == 1 && cout == cin;
        let p = MbConv2dParams {
            expand: expand.then_some(PointwiseParams { act: silu }),
            dw: DepthwiseConv2dParams {
                kernel: k,
                stride: s,
                padding: k / 2,
                act: silu,
            },
            se: SqueezeExciteProjectParams { act: silu },
            residual,
        };
        let hidden = (c / 4).max(1);
        let mut inputs = vec![b.f(&[h, w, cin], 1.0)];
        if expand {
            inputs.extend([b.w(&[cin, c], cin), b.f(&[c], 0.5)]);
        }
        inputs.extend([
            b.w(&[k, k, c], k * k),
            b.f(&[c], 0.5),
            b.w(&[c, hidden], c),
            b.f(&[hidden], 0.5),
            b.w(&[hidden, c], hidden),
            b.f(&[c], 0.5),
            b.w(&[c, cout], c),
            b.f(&[cout], 0.5),
        ]);
        let head = if expand {
            format!(" -> {c}")
        } else {
            String::new()
        };
        b.push(
            format!(
                "{}{head} k{k} s{s} -> {cout} residual {residual}",
                dims_label(&[h, w, cin])
            ),
            inputs,
            Op::MbConv2d(p),
            F32_OP,
        );
    }
    for kind in [PoolKind::Avg, PoolKind::Max] {
        let inputs = vec![b.f(&[7, 9, 5, 37], 1.0)];
        b.push(
            format!("7x9x5x37 {kind:?}"),
            inputs,
            Op::GlobalPool(GlobalPoolParams { kind }),
            F32_OP,
        );
    }
    for d in [[7usize, 11, 37], [1, 3, 5]] {
        let inputs = vec![b.f(&d, 1.0)];
        b.push(
            format!("{} x2", dims_label(&d)),
            inputs,
            Op::UpsampleBilinear(UpsampleParams { factor: 2 }),
            F32_OP,
        );
    }
    let inputs = vec![
        b.f(&[7, 5, 3, 13], 1.0),
        b.f(&[7, 5, 3, 19], 1.0),
        b.f(&[7, 5, 3, 1], 1.0),
    ];
    b.push(
        "7x5x3 x (13, 19, 1)".into(),
        inputs,
        Op::Concat(ConcatParams),
        Tolerance::Exact,
    );
    let inputs = vec![b.f(&[11, 7, 5, 37], 1.0), b.f(&[11, 7, 5, 37], 1.0)];
    b.push(
        "11x7x5x37 Relu".into(),
        inputs,
        Op::Add(AddParams {
            act: Activation::Relu,
        }),
        F32_OP,
    );
}

/// The 3D ops: depthwise and dense conv3d, trilinear upsampling, gather, CBAM, GradEnergy,
/// the gates, the expert mixture, argmax.
fn volume_cases(b: &mut Builder) {
    // DWLite3D fused: several GEMM row blocks, Z off and on the block width, with the
    // residual (stride 1) and without (stride 2, another width out).
    for &(ref d, s, cout, residual) in &[
        (vec![9usize, 11, 8, 20], 1, 20, true),
        (vec![7, 9, 5, 37], 2, 13, false),
        (vec![13, 11, 7, 24], 1, 24, true),
    ] {
        let c = d[3];
        let p = DepthwisePointwise3dParams {
            dw: DepthwiseConv3dParams {
                kernel: 3,
                stride: s,
                padding: 1,
                act: Activation::Gelu,
            },
        };
        let inputs = vec![
            b.f(d, 1.0),
            b.w(&[3, 3, 3, c], 27),
            b.f(&[c], 0.5),
            b.w(&[c, cout], c),
            b.f(&[cout], 0.5),
        ];
        b.push(
            format!("{} s{s} -> {cout} residual {residual}", dims_label(d)),
            inputs,
            Op::DepthwisePointwise3d(p, residual),
            F32_OP,
        );
    }
    for &(ref d, s, act) in &[
        (vec![13usize, 11, 7, 37], 1, Activation::Identity),
        (vec![13, 11, 7, 37], 2, Activation::Gelu),
        (vec![9, 9, 8, 32], 1, Activation::Gelu),
        (vec![9, 9, 8, 32], 2, Activation::Identity),
        (vec![5, 3, 17, 3], 1, Activation::Relu),
    ] {
        let c = d[3];
        let p = DepthwiseConv3dParams {
            kernel: 3,
            stride: s,
            padding: 1,
            act,
        };
        let inputs = vec![b.f(d, 1.0), b.w(&[3, 3, 3, c], 27), b.f(&[c], 0.5)];
        b.push(
            format!("{} s{s} {act:?}", dims_label(d)),
            inputs,
            Op::DepthwiseConv3d(p, true),
            F32_OP,
        );
    }
    for &(ref d, cout, k, s, act) in &[
        (vec![11usize, 9, 7, 2], 1, 7, 1, Activation::Sigmoid),
        (vec![9, 7, 5, 1], 4, 3, 1, Activation::Identity),
        (vec![9, 7, 5, 3], 5, 3, 2, Activation::Relu),
    ] {
        let cin = d[3];
        let p = Conv3dParams {
            kernel: k,
            stride: s,
            padding: k / 2,
            act,
        };
        let inputs = vec![
            b.f(d, 1.0),
            b.w(&[k, k, k, cin, cout], k * k * k * cin),
            b.f(&[cout], 0.5),
        ];
        b.push(
            format!("{} k{k} s{s} -> {cout} {act:?}", dims_label(d)),
            inputs,
            Op::Conv3d(p, true),
            F32_OP,
        );
    }
    for d in [[5usize, 7, 3, 19], [3, 2, 1, 5]] {
        let inputs = vec![b.f(&d, 1.0)];
        b.push(
            format!("{} x2", dims_label(&d)),
            inputs.clone(),
            Op::UpsampleTrilinear(UpsampleParams { factor: 2 }),
            F32_OP,
        );
        let up = [2 * d[0], 2 * d[1], 2 * d[2], d[3]];
        let skip = b.f(&up, 1.0);
        b.push(
            format!("{} x2 + {}", dims_label(&d), dims_label(&up)),
            vec![inputs[0].clone(), skip],
            Op::UpsampleAdd(UpsampleParams { factor: 2 }),
            F32_OP,
        );
    }
    {
        let (src_n, c, dims) = (5 * 13 * 3, 37, [7usize, 11, 3]);
        let n = dims.iter().product::<usize>();
        let idx: Vec<u32> = (0..n)
            .map(|_| match b.rng.below(10) {
                0 => u32::MAX,
                1 => (src_n + b.rng.below(5)) as u32,
                _ => b.rng.below(src_n) as u32,
            })
            .collect();
        let inputs = vec![b.f(&[5, 13, 3, c], 1.0), (Shape::from([n]), Data::U32(idx))];
        b.push(
            "5x13x3x37 -> 7x11x3".into(),
            inputs.clone(),
            Op::Gather(GatherParams { dims }),
            Tolerance::Exact,
        );
        // the gather with the pointwise conv after it: with a bias, and without one but with
        // an activation and an output width no register tile divides
        for (cout, bias, act) in [
            (24, true, Activation::Identity),
            (13, false, Activation::Gelu),
        ] {
            let mut with_w = inputs.clone();
            with_w.push(b.w(&[c, cout], c));
            if bias {
                with_w.push(b.f(&[cout], 0.5));
            }
            let p = GatherPointwiseParams {
                gather: GatherParams { dims },
                pointwise: PointwiseParams { act },
            };
            b.push(
                format!("5x13x3x37 -> 7x11x3 -> {cout} bias={bias} {act:?}"),
                with_w,
                Op::GatherPointwise(p, bias),
                F32_OP,
            );
        }
        // the conv of a volume concatenated with the gathered rows: with a bias, and without
        // one but with an activation and widths no vector divides
        for (ca, cout, bias, act) in [
            (16, 24, true, Activation::Identity),
            (5, 13, false, Activation::Gelu),
        ] {
            let mut with_a = vec![b.f(&[dims[0], dims[1], dims[2], ca], 1.0)];
            with_a.extend(inputs.iter().cloned());
            with_a.push(b.w(&[ca + c, cout], ca + c));
            if bias {
                with_a.push(b.f(&[cout], 0.5));
            }
            let p = GatherConcatPointwiseParams {
                gather: GatherParams { dims },
                pointwise: PointwiseParams { act },
            };
            b.push(
                format!("7x11x3x{ca} ++ 5x13x3x37 -> 7x11x3 -> {cout} bias={bias} {act:?}"),
                with_a,
                Op::GatherConcatPointwise(p, bias),
                F32_OP,
            );
        }
    }
    {
        let (c, h) = (37, 5);
        let inputs = vec![
            b.f(&[7, 9, 5, c], 1.0),
            b.w(&[c, h], c),
            b.f(&[h], 0.5),
            b.w(&[h, c], h),
            b.f(&[c], 0.5),
        ];
        b.push(
            "7x9x5x37 hidden 5".into(),
            inputs.clone(),
            Op::CbamChannel(CbamChannelParams {
                act: Activation::Relu,
            }),
            F32_OP,
        );
        // the whole block: the channel attention, then the spatial attention of its output
        for k in [7, 3] {
            let mut with_spatial = inputs.clone();
            with_spatial.push(b.w(&[k, k, k, 2, 1], k * k * k * 2));
            with_spatial.push(b.f(&[1], 0.5));
            let p = CbamParams {
                channel: CbamChannelParams {
                    act: Activation::Relu,
                },
                spatial: CbamSpatialParams { kernel: k },
            };
            b.push(
                format!("7x9x5x37 hidden 5 k{k}"),
                with_spatial,
                Op::Cbam(p),
                F32_OP,
            );
        }
    }
    for &(ref d, k) in &[(vec![9usize, 7, 5, 37], 7), (vec![5, 5, 3, 19], 3)] {
        let inputs = vec![
            b.f(d, 1.0),
            b.w(&[k, k, k, 2, 1], k * k * k * 2),
            b.f(&[1], 0.5),
        ];
        b.push(
            format!("{} k{k}", dims_label(d)),
            inputs,
            Op::CbamSpatial(CbamSpatialParams { kernel: k }),
            F32_OP,
        );
    }
    for d in [[9usize, 7, 5, 37], [3, 1, 2, 5]] {
        let inputs = vec![b.f(&d, 1.0)];
        b.push(
            dims_label(&d),
            inputs,
            Op::GradEnergy(GradEnergyParams),
            F32_OP,
        );
    }
    for (routing, k) in [
        (Routing::Softmax, 4usize),
        (Routing::TopK(2), 5),
        (Routing::Uniform, 3),
    ] {
        let inputs = vec![b.f(&[7, 5, 3, k], 3.0)];
        b.push(
            format!("7x5x3x{k} {routing:?}"),
            inputs,
            Op::Gate(GateParams { routing }),
            F32_OP,
        );
    }
    // One expert, and the network's width (32 channels, 4 experts of 32 hidden).
    for &(c, k, h) in &[(37usize, 3usize, 11usize), (7, 1, 3), (32, 4, 32)] {
        let d = [7usize, 5, 3];
        let n: usize = d.iter().product();
        let gates = (
            Shape::xyzc(d[0], d[1], d[2], k),
            Data::F32((0..n * k).map(|_| b.rng.range(0.05, 1.0)).collect()),
        );
        let inputs = vec![
            b.f(&[d[0], d[1], d[2], c], 1.0),
            gates,
            b.w(&[k, c, h], c),
            b.f(&[k, h], 0.5),
            b.w(&[k, h, c], h),
            b.f(&[k, c], 0.5),
        ];
        b.push(
            format!("7x5x3x{c} K{k} H{h} Gelu"),
            inputs,
            Op::ExpertMixture(ExpertMixtureParams {
                act: Activation::Gelu,
            }),
            F32_OP,
        );
    }
    {
        let (n, c) = (11 * 9 * 7, 11);
        let mut v = b.rng.nonzero(n * c, 1.0);
        for row in v.chunks_mut(c) {
            // A clear winner per voxel: ties are not the question here.
            let w = b.rng.below(c);
            row[w] = 1.5;
        }
        b.push(
            "11x9x7x11".into(),
            vec![(Shape::xyzc(11, 9, 7, c), Data::F32(v))],
            Op::Argmax(ArgmaxParams),
            Tolerance::Exact,
        );
    }
}

/// FLoSP lifting (both samplings, wrap, stack and sum, with and without offsets) and scale
/// fusion.
fn lift_cases(b: &mut Builder) {
    for &(sampling, wrap, reduce, offsets) in &[
        (Sampling::Bilinear, true, ScaleReduce::Stack, true),
        (Sampling::Bilinear, false, ScaleReduce::Stack, true),
        (Sampling::Nearest, false, ScaleReduce::Sum, false),
        (Sampling::Nearest, true, ScaleReduce::Stack, true),
    ] {
        let dims = [7usize, 9, 5];
        let n: usize = dims.iter().product();
        let c = 37;
        let mut inputs = Vec::new();
        for &(h, w) in &[(13usize, 29usize), (7, 15), (3, 7)] {
            inputs.push(b.f(&[h, w, c], 1.0));
            let pos: Vec<f32> = (0..n)
                .flat_map(|_| {
                    [
                        b.rng.range(-1.7, w as f32 + 0.7),
                        b.rng.range(-1.7, h as f32 + 0.7),
                    ]
                })
                .collect();
            inputs.push((Shape::from([n, 2]), Data::F32(pos)));
            if offsets {
                inputs.push((
                    Shape::from([2]),
                    Data::F32(vec![b.rng.range(-1.5, 1.5), b.rng.range(-1.5, 1.5)]),
                ));
            }
        }
        let mask: Vec<u32> = (0..n).map(|_| u32::from(b.rng.below(5) != 0)).collect();
        inputs.push((Shape::from([n]), Data::U32(mask)));
        let p = FlospParams {
            dims,
            sampling,
            wrap,
            reduce,
        };
        if reduce == ScaleReduce::Stack {
            // The same lifting with its softmax fusion in the op.
            let mut fused = inputs.clone();
            fused.push(b.w(&[3, c], c));
            fused.push(b.f(&[3], 0.5));
            b.push(
                format!("7x9x5 from 13x29,7x15,3x7 x37 {sampling:?} wrap={wrap} softmax"),
                fused,
                Op::FlospSoftmax(p, 3, offsets),
                F32_OP,
            );
        }
        b.push(
            format!("7x9x5 from 13x29,7x15,3x7 x37 {sampling:?} wrap={wrap} {reduce:?}"),
            inputs,
            Op::Flosp(p, 3, offsets),
            F32_OP,
        );
    }
    {
        let (s, c) = (3, 37);
        let inputs = vec![b.f(&[7, 9, 5, s * c], 1.0), b.w(&[s, c], c), b.f(&[s], 0.5)];
        b.push(
            "7x9x5 x 3x37".into(),
            inputs,
            Op::ScaleFusion(ScaleFusionParams { scales: s }),
            F32_OP,
        );
    }
}
