//! Every op of the seam on the Vulkan backend against the `tensor::Reference` oracle, with
//! the seam's named tolerance (max relative error 1e-5, relative to `max(|ref|, rms(ref))`),
//! on random non-zero inputs with odd / prime sizes, strides 1 and 2. Skips (with a message)
//! where no Vulkan device exists; `cargo xtask conformance` runs the same ops in its table.

use decoder::{
    ArgmaxParams, CbamChannelParams, CbamSpatialParams, Conv3dParams, DepthwiseConv3dParams,
    ExpertMixtureParams, GateParams, GatherParams, GradEnergyParams, Ops3d, Routing,
};
use gpu_vk::{Options, Vulkan};
use lift::flosp::{FlospParams, FlospScale, LiftOps, Sampling, ScaleFusionParams, ScaleReduce};
use nn2d::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatParams, Conv2dParams,
    DepthwiseConv2dParams, GlobalPoolParams, GroupNormParams, LinearParams, Mlp, Ops2d,
    PointwiseParams, PoolKind, SqueezeExciteParams, UpsampleParams,
};
use tensor::{Backend, BackendError, DType, Reference, Shape};

const TOL: f64 = 1e-5;

/// A host operand.
enum Input {
    F32(Shape, Vec<f32>),
    U32(Shape, Vec<u32>),
}

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in `[lo, hi)`.
    fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next() >> 40) as f32 / (1u64 << 24) as f32)
    }
    /// Never zero: magnitude in [0.05, 1), random sign.
    fn value(&mut self) -> f32 {
        let m = self.uniform(0.05, 1.0);
        if self.next() & 1 == 0 { m } else { -m }
    }
    fn tensor(&mut self, dims: &[usize]) -> Input {
        let s = Shape::new(dims).unwrap();
        Input::F32(s, (0..s.len()).map(|_| self.value()).collect())
    }
}

/// What an op produced, downloaded.
enum Output {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

fn upload<B: Backend>(b: &mut B, inputs: &[Input]) -> Vec<B::Tensor> {
    inputs
        .iter()
        .map(|i| match i {
            Input::F32(s, d) => b.upload_f32(*s, d).unwrap(),
            Input::U32(s, d) => b.upload_u32(*s, d).unwrap(),
        })
        .collect()
}

fn download<B: Backend>(b: &mut B, t: &B::Tensor) -> Output {
    match b.dtype(t) {
        DType::U8 => Output::U8(b.to_vec_u8(t).unwrap()),
        _ => Output::F32(b.to_vec_f32(t).unwrap()),
    }
}

struct Env {
    vk: Vulkan,
    rows: Vec<String>,
    failures: Vec<String>,
}

fn open() -> Option<Env> {
    match Vulkan::with_options(Options::from_env()) {
        Ok(vk) => {
            eprintln!("device: {:?}", vk.gpu().info());
            Some(Env {
                vk,
                rows: Vec::new(),
                failures: Vec::new(),
            })
        }
        Err(BackendError::Unavailable(why)) => {
            eprintln!("SKIP: no Vulkan device ({why})");
            None
        }
        Err(e) => panic!("{e}"),
    }
}

impl Env {
    fn compare(&mut self, op: &str, shape: &str, want: Output, got: Output) {
        let (abs, rel, ok) = match (want, got) {
            (Output::F32(w), Output::F32(g)) => {
                assert_eq!(w.len(), g.len());
                let rms = (w.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>()
                    / w.len().max(1) as f64)
                    .sqrt();
                let (mut abs, mut rel) = (0.0f64, 0.0f64);
                for (a, b) in w.iter().zip(&g) {
                    let e = (f64::from(*a) - f64::from(*b)).abs();
                    abs = abs.max(e);
                    let d = f64::from(*a).abs().max(rms);
                    rel = rel.max(if d > 0.0 { e / d } else { e });
                    if !b.is_finite() {
                        rel = f64::INFINITY;
                    }
                }
                (abs, rel, rel <= TOL)
            }
            (Output::U8(w), Output::U8(g)) => {
                let miss = w.iter().zip(&g).filter(|(a, b)| a != b).count();
                (miss as f64, miss as f64, miss == 0 && w.len() == g.len())
            }
            _ => panic!("{op}: output types differ"),
        };
        let row = format!(
            "{op:<20} {shape:<34} vulkan  {abs:>10.3e} {rel:>10.3e}  {}",
            if ok { "pass" } else { "FAIL" }
        );
        eprintln!("{row}");
        if !ok {
            self.failures.push(row.clone());
        }
        self.rows.push(row);
    }

    fn finish(self) {
        let timings = self.vk.gpu().last_timings();
        eprintln!(
            "{} cases; last flush: {} timed commands",
            self.rows.len(),
            timings.len()
        );
        assert!(
            self.failures.is_empty(),
            "conformance misses:\n{}",
            self.failures.join("\n")
        );
    }
}

/// Runs `$body` (a graph fragment over `$t`, the uploaded inputs, returning the output
/// tensor) on the reference and on Vulkan, and compares.
macro_rules! case {
    ($env:expr, $op:expr, $shape:expr, $inputs:expr, $q:expr, |$b:ident, $t:ident, $qi:ident| $body:block) => {{
        #[allow(unused_variables)]
        fn run<B: Ops2d + Ops3d + LiftOps>(
            $b: &mut B,
            $t: &[B::Tensor],
            $qi: &Q,
        ) -> tensor::Result<B::Tensor> {
            $body
        }
        let inputs: Vec<Input> = $inputs;
        let q: Q = $q;
        let mut r = Reference;
        let rt = upload(&mut r, &inputs);
        let want = run(&mut r, &rt, &q).unwrap();
        let want = download(&mut r, &want);
        let vt = upload(&mut $env.vk, &inputs);
        let got = run(&mut $env.vk, &vt, &q).unwrap_or_else(|e| panic!("{}: {e}", $op));
        let got = download(&mut $env.vk, &got);
        let shape = String::from($shape);
        $env.compare($op, &shape, want, got);
    }};
}

const ACTS: [Activation; 6] = [
    Activation::Identity,
    Activation::Relu,
    Activation::LeakyRelu(0.01),
    Activation::Silu,
    Activation::Gelu,
    Activation::Sigmoid,
];

/// The parameters of a case (the generic `run` of `case!` cannot capture them).
struct Q {
    act: Activation,
    v: Vec<usize>,
}

fn q(act: Activation, v: &[usize]) -> Q {
    Q { act, v: v.to_vec() }
}

fn out<B: Backend>(b: &mut B, dims: Shape) -> tensor::Result<B::Tensor> {
    b.alloc(DType::F32, dims)
}

#[test]
fn every_op_matches_the_reference() {
    let Some(mut env) = open() else { return };
    let mut rng = Rng(0x5EED);

    // conv2d: [H, W, Cin], k, s, p, Cout — the direct (Cout <= 8), narrow and wide GEMM paths.
    for (h, w, cin, k, s, p, cout, act, bias) in [
        (13, 11, 7, 3, 1, 1, 19, Activation::Gelu, true),
        (13, 11, 7, 3, 2, 1, 5, Activation::Silu, true),
        (17, 9, 5, 5, 2, 2, 12, Activation::LeakyRelu(0.01), false),
        (9, 7, 33, 3, 1, 1, 67, Activation::Relu, true),
    ] {
        let inputs = vec![
            rng.tensor(&[h, w, cin]),
            rng.tensor(&[k, k, cin, cout]),
            rng.tensor(&[cout]),
        ];
        let label = format!("{h}x{w}x{cin} k{k} s{s} p{p} -> {cout}");
        case!(
            env,
            "conv2d",
            label,
            inputs,
            q(act, &[k, s, p, usize::from(bias)]),
            |b, t, q| {
                let v = &q.v;
                let p = Conv2dParams {
                    kernel: v[0],
                    stride: v[1],
                    padding: v[2],
                    act: q.act,
                };
                let bias = (v[3] == 1).then_some(&t[2]);
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), bias.map(|x| b.shape(x)))?;
                let mut o = out(b, s)?;
                b.conv2d(&t[0], &t[1], bias, &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for (h, w, c, k, s, p) in [
        (17, 13, 9, 3, 1, 1),
        (17, 13, 9, 5, 2, 2),
        (8, 11, 3, 3, 2, 1),
    ] {
        let inputs = vec![
            rng.tensor(&[h, w, c]),
            rng.tensor(&[k, k, c]),
            rng.tensor(&[c]),
        ];
        let label = format!("{h}x{w}x{c} k{k} s{s} p{p}");
        case!(
            env,
            "depthwise_conv2d",
            label,
            inputs,
            q(Activation::Silu, &[k, s, p]),
            |b, t, q| {
                let v = &q.v;
                let p = DepthwiseConv2dParams {
                    kernel: v[0],
                    stride: v[1],
                    padding: v[2],
                    act: q.act,
                };
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), Some(b.shape(&t[2])))?;
                let mut o = out(b, s)?;
                b.depthwise_conv2d(&t[0], &t[1], Some(&t[2]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for (dims, cout) in [
        (vec![7, 5, 3, 33], 65),
        (vec![131, 17], 5),
        (vec![11, 13, 32], 64),
    ] {
        let cin = *dims.last().unwrap();
        let label = format!("{dims:?} -> {cout}");
        let inputs = vec![
            rng.tensor(&dims),
            rng.tensor(&[cin, cout]),
            rng.tensor(&[cout]),
        ];
        case!(
            env,
            "pointwise",
            label,
            inputs,
            q(Activation::Relu, &[]),
            |b, t, q| {
                let p = PointwiseParams { act: q.act };
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), Some(b.shape(&t[2])))?;
                let mut o = out(b, s)?;
                b.pointwise(&t[0], &t[1], Some(&t[2]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for (dims, o_n) in [(vec![37], 11), (vec![3, 37], 70)] {
        let i_n = *dims.last().unwrap();
        let label = format!("{dims:?} -> {o_n}");
        let inputs = vec![
            rng.tensor(&dims),
            rng.tensor(&[i_n, o_n]),
            rng.tensor(&[o_n]),
        ];
        case!(
            env,
            "linear",
            label,
            inputs,
            q(Activation::Sigmoid, &[]),
            |b, t, q| {
                let p = LinearParams { act: q.act };
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), Some(b.shape(&t[2])))?;
                let mut o = out(b, s)?;
                b.linear(&t[0], &t[1], Some(&t[2]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for act in ACTS {
        // Wider inputs for the activations' tails.
        let x = Input::F32(
            Shape::from([31, 7, 5]),
            (0..31 * 35).map(|_| rng.uniform(-8.0, 8.0)).collect(),
        );
        let inputs = vec![x, rng.tensor(&[5])];
        case!(
            env,
            "bias_act",
            format!("31x7x5 {act:?}"),
            inputs,
            q(act, &[]),
            |b, t, q| {
                let p = BiasActParams { act: q.act };
                let mut o = out(b, b.shape(&t[0]))?;
                b.bias_act(&t[0], Some(&t[1]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    let inputs = vec![
        rng.tensor(&[9, 7, 5, 11]),
        rng.tensor(&[11]),
        rng.tensor(&[11]),
    ];
    case!(
        env,
        "batch_norm",
        "9x7x5x11 relu",
        inputs,
        q(Activation::Relu, &[]),
        |b, t, q| {
            let p = BatchNormParams { act: q.act };
            let mut o = out(b, b.shape(&t[0]))?;
            b.batch_norm(&t[0], &t[1], &t[2], &mut o, &p)?;
            Ok(o)
        }
    );

    for (dims, groups) in [
        (vec![9, 7, 5, 12], 3),
        (vec![13, 11, 24], 4),
        (vec![31, 29, 16], 1),
    ] {
        let c = *dims.last().unwrap();
        let label = format!("{dims:?} g{groups}");
        let inputs = vec![rng.tensor(&dims), rng.tensor(&[c]), rng.tensor(&[c])];
        case!(
            env,
            "group_norm",
            label,
            inputs,
            q(Activation::Gelu, &[groups]),
            |b, t, q| {
                let p = GroupNormParams {
                    groups: q.v[0],
                    eps: 1e-5,
                    act: q.act,
                };
                let mut o = out(b, b.shape(&t[0]))?;
                b.group_norm(&t[0], &t[1], &t[2], &mut o, &p)?;
                Ok(o)
            }
        );
    }

    let (c, hd) = (24, 6);
    let inputs = vec![
        rng.tensor(&[11, 9, c]),
        rng.tensor(&[c, hd]),
        rng.tensor(&[hd]),
        rng.tensor(&[hd, c]),
        rng.tensor(&[c]),
    ];
    let label = "11x9x24 mlp 24-6-24";
    case!(
        env,
        "squeeze_excite",
        label,
        inputs,
        q(Activation::Silu, &[]),
        |b, t, q| {
            let p = SqueezeExciteParams { act: q.act };
            let mut o = out(b, b.shape(&t[0]))?;
            let mlp = Mlp {
                w1: &t[1],
                b1: &t[2],
                w2: &t[3],
                b2: &t[4],
            };
            b.squeeze_excite(&t[0], mlp, &mut o, &p)?;
            Ok(o)
        }
    );

    for (kind, dims) in [
        (PoolKind::Avg, vec![23, 19, 13]),
        (PoolKind::Max, vec![23, 19, 13]),
        (PoolKind::Avg, vec![64, 64, 8, 3]),
    ] {
        let label = format!("{dims:?} {kind:?}");
        let inputs = vec![rng.tensor(&dims)];
        let params = q(Activation::Identity, &[usize::from(kind == PoolKind::Max)]);
        case!(env, "global_pool", label, inputs, params, |b, t, q| {
            let max = q.v[0] == 1;
            let p = GlobalPoolParams {
                kind: if max { PoolKind::Max } else { PoolKind::Avg },
            };
            let mut o = out(b, p.output_shape(b.shape(&t[0]))?)?;
            b.global_pool(&t[0], &mut o, &p)?;
            Ok(o)
        });
    }

    let inputs = vec![rng.tensor(&[7, 5, 3])];
    case!(
        env,
        "upsample_bilinear",
        "7x5x3 x2",
        inputs,
        q(Activation::Identity, &[2]),
        |b, t, q| {
            let p = UpsampleParams { factor: q.v[0] };
            let mut o = out(b, p.output_shape(b.shape(&t[0]), 2)?)?;
            b.upsample_bilinear(&t[0], &mut o, &p)?;
            Ok(o)
        }
    );
    let inputs = vec![rng.tensor(&[5, 3, 7, 3])];
    case!(
        env,
        "upsample_trilinear",
        "5x3x7x3 x2",
        inputs,
        q(Activation::Identity, &[2]),
        |b, t, q| {
            let p = UpsampleParams { factor: q.v[0] };
            let mut o = out(b, p.output_shape(b.shape(&t[0]), 3)?)?;
            b.upsample_trilinear(&t[0], &mut o, &p)?;
            Ok(o)
        }
    );

    let inputs = vec![
        rng.tensor(&[7, 5, 3]),
        rng.tensor(&[7, 5, 4]),
        rng.tensor(&[7, 5, 1]),
    ];
    case!(
        env,
        "concat",
        "7x5x{3,4,1}",
        inputs,
        q(Activation::Identity, &[]),
        |b, t, q| {
            let p = ConcatParams;
            let s = p.output_shape(&[b.shape(&t[0]), b.shape(&t[1]), b.shape(&t[2])])?;
            let mut o = out(b, s)?;
            b.concat(&[&t[0], &t[1], &t[2]], &mut o, &p)?;
            Ok(o)
        }
    );

    let inputs = vec![rng.tensor(&[9, 7, 5, 3]), rng.tensor(&[9, 7, 5, 3])];
    case!(
        env,
        "add",
        "9x7x5x3 relu",
        inputs,
        q(Activation::Relu, &[]),
        |b, t, q| {
            let p = AddParams { act: q.act };
            let mut o = out(b, b.shape(&t[0]))?;
            b.add(&t[0], &t[1], &mut o, &p)?;
            Ok(o)
        }
    );

    for (dims, s) in [([9, 7, 5, 11], 1), ([9, 7, 5, 11], 2), ([16, 16, 4, 32], 2)] {
        let c = dims[3];
        let inputs = vec![
            rng.tensor(&dims),
            rng.tensor(&[3, 3, 3, c]),
            rng.tensor(&[c]),
        ];
        let label = format!("{dims:?} k3 s{s} p1");
        case!(
            env,
            "depthwise_conv3d",
            label,
            inputs,
            q(Activation::Gelu, &[s]),
            |b, t, q| {
                let p = DepthwiseConv3dParams {
                    kernel: 3,
                    stride: q.v[0],
                    padding: 1,
                    act: q.act,
                };
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), Some(b.shape(&t[2])))?;
                let mut o = out(b, s)?;
                b.depthwise_conv3d(&t[0], &t[1], Some(&t[2]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for (dims, k, s, p, cout) in [
        ([7, 5, 3, 3], 3, 1, 1, 2),
        ([7, 6, 5, 5], 3, 2, 1, 17),
        ([9, 7, 5, 1], 3, 1, 1, 4),
    ] {
        let cin = dims[3];
        let inputs = vec![
            rng.tensor(&dims),
            rng.tensor(&[k, k, k, cin, cout]),
            rng.tensor(&[cout]),
        ];
        let label = format!("{dims:?} k{k} s{s} p{p} -> {cout}");
        case!(
            env,
            "conv3d",
            label,
            inputs,
            q(Activation::Relu, &[k, s, p]),
            |b, t, q| {
                let v = &q.v;
                let p = Conv3dParams {
                    kernel: v[0],
                    stride: v[1],
                    padding: v[2],
                    act: q.act,
                };
                let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), Some(b.shape(&t[2])))?;
                let mut o = out(b, s)?;
                b.conv3d(&t[0], &t[1], Some(&t[2]), &mut o, &p)?;
                Ok(o)
            }
        );
    }

    let (src_n, dims) = (5 * 4 * 3, [7usize, 5, 3]);
    let n = dims.iter().product::<usize>();
    let index: Vec<u32> = (0..n)
        .map(|i| match i % 7 {
            0 => u32::MAX,
            1 => src_n as u32 + 3,
            _ => (rng.next() % src_n as u64) as u32,
        })
        .collect();
    let inputs = vec![
        rng.tensor(&[5, 4, 3, 7]),
        Input::U32(Shape::from([n]), index),
    ];
    case!(
        env,
        "gather",
        "src 5x4x3x7 -> 7x5x3",
        inputs,
        q(Activation::Identity, &[]),
        |b, t, q| {
            let p = GatherParams { dims: [7, 5, 3] };
            let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), b.dtype(&t[1]))?;
            let mut o = out(b, s)?;
            b.gather(&t[0], &t[1], &mut o, &p)?;
            Ok(o)
        }
    );

    let (c, hd) = (13, 3);
    let inputs = vec![
        rng.tensor(&[7, 5, 3, c]),
        rng.tensor(&[c, hd]),
        rng.tensor(&[hd]),
        rng.tensor(&[hd, c]),
        rng.tensor(&[c]),
    ];
    let label = "7x5x3x13 mlp 13-3-13";
    case!(
        env,
        "cbam_channel",
        label,
        inputs,
        q(Activation::Relu, &[]),
        |b, t, q| {
            let p = CbamChannelParams { act: q.act };
            let mut o = out(b, b.shape(&t[0]))?;
            let mlp = Mlp {
                w1: &t[1],
                b1: &t[2],
                w2: &t[3],
                b2: &t[4],
            };
            b.cbam_channel(&t[0], mlp, &mut o, &p)?;
            Ok(o)
        }
    );

    let inputs = vec![
        rng.tensor(&[9, 7, 5, 6]),
        rng.tensor(&[7, 7, 7, 2, 1]),
        rng.tensor(&[1]),
    ];
    case!(
        env,
        "cbam_spatial",
        "9x7x5x6 k7",
        inputs,
        q(Activation::Identity, &[7]),
        |b, t, q| {
            let p = CbamSpatialParams { kernel: q.v[0] };
            let mut o = out(b, b.shape(&t[0]))?;
            b.cbam_spatial(&t[0], &t[1], &t[2], &mut o, &p)?;
            Ok(o)
        }
    );

    let inputs = vec![rng.tensor(&[9, 7, 5, 6])];
    case!(
        env,
        "grad_energy",
        "9x7x5x6",
        inputs,
        q(Activation::Identity, &[]),
        |b, t, q| {
            let p = GradEnergyParams;
            let mut o = out(b, p.output_shape(b.shape(&t[0]))?)?;
            b.grad_energy(&t[0], &mut o, &p)?;
            Ok(o)
        }
    );

    for (mode, label) in [(0, "softmax"), (1, "top-2"), (2, "uniform")] {
        let inputs = vec![rng.tensor(&[7, 5, 3, 5])];
        let params = q(Activation::Identity, &[mode]);
        case!(
            env,
            "gate",
            format!("7x5x3x5 {label}"),
            inputs,
            params,
            |b, t, q| {
                let routing = match q.v[0] {
                    0 => Routing::Softmax,
                    1 => Routing::TopK(2),
                    _ => Routing::Uniform,
                };
                let p = GateParams { routing };
                let mut o = out(b, b.shape(&t[0]))?;
                b.gate(&t[0], &mut o, &p)?;
                Ok(o)
            }
        );
    }

    for (kk, c, hd) in [(3, 6, 5), (1, 7, 3), (4, 32, 32)] {
        let inputs = vec![
            rng.tensor(&[7, 5, 3, c]),
            rng.tensor(&[7, 5, 3, kk]),
            rng.tensor(&[kk, c, hd]),
            rng.tensor(&[kk, hd]),
            rng.tensor(&[kk, hd, c]),
            rng.tensor(&[kk, c]),
        ];
        let label = format!("7x5x3x{c} K{kk} H{hd}");
        case!(
            env,
            "expert_mixture",
            label,
            inputs,
            q(Activation::Gelu, &[]),
            |b, t, q| {
                let p = ExpertMixtureParams { act: q.act };
                let mut o = out(b, b.shape(&t[0]))?;
                let e = Mlp {
                    w1: &t[2],
                    b1: &t[3],
                    w2: &t[4],
                    b2: &t[5],
                };
                b.expert_mixture(&t[0], &t[1], e, &mut o, &p)?;
                Ok(o)
            }
        );
    }

    let inputs = vec![rng.tensor(&[9, 7, 5, 11])];
    case!(
        env,
        "argmax",
        "9x7x5x11 -> u8",
        inputs,
        q(Activation::Identity, &[]),
        |b, t, q| {
            let p = ArgmaxParams;
            let mut o = b.alloc(DType::U8, p.output_shape(b.shape(&t[0]))?)?;
            b.argmax(&t[0], &mut o, &p)?;
            Ok(o)
        }
    );

    // FLoSP: 3 scales of 7 channels, 5x4x3 voxels, positions partly outside, a GDC offset on
    // two scales, some voxels masked.
    let (dims, c) = ([5usize, 4, 3], 7);
    let n = dims.iter().product::<usize>();
    let sizes = [(13usize, 17usize), (7, 9), (4, 5)];
    for (sampling, wrap, reduce) in [
        (Sampling::Bilinear, false, ScaleReduce::Stack),
        (Sampling::Bilinear, true, ScaleReduce::Stack),
        (Sampling::Nearest, false, ScaleReduce::Sum),
        (Sampling::Nearest, true, ScaleReduce::Sum),
    ] {
        let mut inputs = Vec::new();
        for (i, &(h, w)) in sizes.iter().enumerate() {
            inputs.push(rng.tensor(&[h, w, c]));
            let pos: Vec<f32> = (0..n)
                .flat_map(|_| {
                    [
                        rng.uniform(-2.5, w as f32 + 1.5),
                        rng.uniform(-1.5, h as f32 + 0.5),
                    ]
                })
                .collect();
            inputs.push(Input::F32(Shape::from([n, 2]), pos));
            let off = if i == 2 {
                vec![0.0, 0.0]
            } else {
                vec![rng.value(), rng.value()]
            };
            inputs.push(Input::F32(Shape::from([2]), off));
        }
        let mask: Vec<u32> = (0..n).map(|i| u32::from(i % 5 != 2)).collect();
        inputs.push(Input::U32(Shape::from([n]), mask));
        let params = q(
            Activation::Identity,
            &[
                usize::from(sampling == Sampling::Nearest),
                usize::from(wrap),
                usize::from(reduce == ScaleReduce::Sum),
            ],
        );
        let label = format!("5x4x3 3 scales C7 {sampling:?} wrap={wrap} {reduce:?}");
        case!(env, "flosp", label, inputs, params, |b, t, q| {
            let v = &q.v;
            let p = FlospParams {
                dims: [5, 4, 3],
                sampling: if v[0] == 1 {
                    Sampling::Nearest
                } else {
                    Sampling::Bilinear
                },
                wrap: v[1] == 1,
                reduce: if v[2] == 1 {
                    ScaleReduce::Sum
                } else {
                    ScaleReduce::Stack
                },
            };
            let scales: Vec<FlospScale<'_, B::Tensor>> = (0..3)
                .map(|s| FlospScale {
                    features: &t[3 * s],
                    positions: &t[3 * s + 1],
                    offset: (s != 2).then(|| &t[3 * s + 2]),
                })
                .collect();
            let shape = p.output_shape(&scales, &t[9], |x| b.shape(x))?;
            let mut o = out(b, shape)?;
            b.flosp(&scales, &t[9], &mut o, &p)?;
            Ok(o)
        });
    }

    let inputs = vec![
        rng.tensor(&[5, 4, 3, 21]),
        rng.tensor(&[3, 7]),
        rng.tensor(&[3]),
    ];
    case!(
        env,
        "scale_fusion",
        "5x4x3 S3 C7",
        inputs,
        q(Activation::Identity, &[3]),
        |b, t, q| {
            let p = ScaleFusionParams { scales: q.v[0] };
            let s = p.output_shape(b.shape(&t[0]), b.shape(&t[1]), b.shape(&t[2]))?;
            let mut o = out(b, s)?;
            b.scale_fusion(&t[0], &t[1], &t[2], &mut o, &p)?;
            Ok(o)
        }
    );

    env.finish();
}

/// A fragment of the network recorded as one graph (one command buffer, one download at the
/// end): encoder-style 2D ops, lifting, 3D decoder ops, gate and mixture, argmax.
fn graph<B: Ops2d + Ops3d + LiftOps>(b: &mut B, t: &[B::Tensor]) -> tensor::Result<B::Tensor> {
    let sh = |b: &B, x: &B::Tensor| b.shape(x);
    // 2D: conv s2 -> GroupNorm+SiLU -> SE -> bilinear x2 -> concat skip -> pointwise.
    let cp = Conv2dParams {
        kernel: 3,
        stride: 2,
        padding: 1,
        act: Activation::Identity,
    };
    let mut c1 = b.alloc(
        DType::F32,
        cp.output_shape(sh(b, &t[0]), sh(b, &t[1]), None)?,
    )?;
    b.conv2d(&t[0], &t[1], None, &mut c1, &cp)?;
    let gp = GroupNormParams {
        groups: 2,
        eps: 1e-5,
        act: Activation::Silu,
    };
    let mut g1 = b.alloc(DType::F32, sh(b, &c1))?;
    b.group_norm(&c1, &t[2], &t[3], &mut g1, &gp)?;
    let mut s1 = b.alloc(DType::F32, sh(b, &g1))?;
    let mlp = Mlp {
        w1: &t[4],
        b1: &t[5],
        w2: &t[6],
        b2: &t[7],
    };
    b.squeeze_excite(
        &g1,
        mlp,
        &mut s1,
        &SqueezeExciteParams {
            act: Activation::Silu,
        },
    )?;
    let up = UpsampleParams { factor: 2 };
    let mut u1 = b.alloc(DType::F32, up.output_shape(sh(b, &s1), 2)?)?;
    b.upsample_bilinear(&s1, &mut u1, &up)?;
    let cat = ConcatParams;
    let mut k1 = b.alloc(DType::F32, cat.output_shape(&[sh(b, &u1), sh(b, &t[0])])?)?;
    b.concat(&[&u1, &t[0]], &mut k1, &cat)?;
    let pw = PointwiseParams {
        act: Activation::Relu,
    };
    let mut f = b.alloc(DType::F32, pw.output_shape(sh(b, &k1), sh(b, &t[8]), None)?)?;
    b.pointwise(&k1, &t[8], None, &mut f, &pw)?;
    // Lift the map into a 6x5x4 volume, then 3D ops.
    let fp = FlospParams {
        dims: [6, 5, 4],
        sampling: Sampling::Bilinear,
        wrap: true,
        reduce: ScaleReduce::Stack,
    };
    let scales = [FlospScale {
        features: &f,
        positions: &t[9],
        offset: Some(&t[10]),
    }];
    let mut v = b.alloc(
        DType::F32,
        fp.output_shape(&scales, &t[11], |x| b.shape(x))?,
    )?;
    b.flosp(&scales, &t[11], &mut v, &fp)?;
    let dp = DepthwiseConv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Gelu,
    };
    let mut d = b.alloc(DType::F32, sh(b, &v))?;
    b.depthwise_conv3d(&v, &t[12], None, &mut d, &dp)?;
    let mut e = b.alloc(DType::F32, GradEnergyParams.output_shape(sh(b, &d))?)?;
    b.grad_energy(&d, &mut e, &GradEnergyParams)?;
    let gc = Conv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let mut logits = b.alloc(DType::F32, gc.output_shape(sh(b, &e), sh(b, &t[13]), None)?)?;
    b.conv3d(&e, &t[13], None, &mut logits, &gc)?;
    let mut g = b.alloc(DType::F32, sh(b, &logits))?;
    b.gate(
        &logits,
        &mut g,
        &GateParams {
            routing: Routing::TopK(2),
        },
    )?;
    let mut y = b.alloc(DType::F32, sh(b, &d))?;
    let experts = Mlp {
        w1: &t[14],
        b1: &t[15],
        w2: &t[16],
        b2: &t[17],
    };
    b.expert_mixture(
        &d,
        &g,
        experts,
        &mut y,
        &ExpertMixtureParams {
            act: Activation::Gelu,
        },
    )?;
    let mut labels = b.alloc(DType::U8, ArgmaxParams.output_shape(sh(b, &y))?)?;
    b.argmax(&y, &mut labels, &ArgmaxParams)?;
    // Scores rather than labels are compared (labels can tie); the labels still run.
    drop(labels);
    Ok(y)
}

fn graph_inputs(rng: &mut Rng) -> Vec<Input> {
    let (h, w, c) = (12, 14, 6);
    let n = 6 * 5 * 4;
    let pos: Vec<f32> = (0..n)
        .flat_map(|_| [rng.uniform(-1.5, 15.0), rng.uniform(-1.0, 12.5)])
        .collect();
    let mask: Vec<u32> = (0..n).map(|i| u32::from(i % 9 != 4)).collect();
    vec![
        rng.tensor(&[h, w, c]),               // 0 x
        rng.tensor(&[3, 3, c, 8]),            // 1 conv w
        rng.tensor(&[8]),                     // 2 gamma
        rng.tensor(&[8]),                     // 3 beta
        rng.tensor(&[8, 3]),                  // 4 se w1
        rng.tensor(&[3]),                     // 5 se b1
        rng.tensor(&[3, 8]),                  // 6 se w2
        rng.tensor(&[8]),                     // 7 se b2
        rng.tensor(&[8 + c, 5]),              // 8 pointwise
        Input::F32(Shape::from([n, 2]), pos), // 9 positions
        rng.tensor(&[2]),                     // 10 offset
        Input::U32(Shape::from([n]), mask),   // 11 mask
        rng.tensor(&[3, 3, 3, 5]),            // 12 dw3d
        rng.tensor(&[3, 3, 3, 1, 3]),         // 13 gate conv
        rng.tensor(&[3, 5, 4]),               // 14 experts w1
        rng.tensor(&[3, 4]),                  // 15 b1
        rng.tensor(&[3, 4, 5]),               // 16 w2
        rng.tensor(&[3, 5]),                  // 17 b2
    ]
}

#[test]
fn whole_graph_in_one_submission_is_validation_clean() {
    if !gpu_vk::validation_layer_available() {
        eprintln!("SKIP: VK_LAYER_KHRONOS_validation is not installed (vulkan-validationlayers)");
        return;
    }
    let options = Options {
        validation: true,
        ..Options::from_env()
    };
    let mut vk = match Vulkan::with_options(options) {
        Ok(v) => v,
        Err(BackendError::Unavailable(why)) => {
            eprintln!("SKIP: no Vulkan device ({why})");
            return;
        }
        Err(e) => panic!("{e}"),
    };
    let inputs = graph_inputs(&mut Rng(7));
    let mut r = Reference;
    let rt = upload(&mut r, &inputs);
    let want = graph(&mut r, &rt).unwrap();
    let want = download(&mut r, &want);
    let vt = upload(&mut vk, &inputs);
    let got = graph(&mut vk, &vt).unwrap();
    let got = download(&mut vk, &got);
    let timings = vk.gpu().last_timings();
    // Everything (uploads, every dispatch, the download) went into the one flush.
    let kernels = timings
        .iter()
        .filter(|t| !matches!(t.name, "upload" | "download" | "fill"));
    assert!(kernels.count() >= 20, "{timings:?}");
    assert_eq!(timings.iter().filter(|t| t.name == "download").count(), 1);
    let mut env = Env {
        vk,
        rows: Vec::new(),
        failures: Vec::new(),
    };
    env.compare("graph", "12x14x6 -> 6x5x4x5", want, got);
    let msgs = env.vk.gpu().validation_messages();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
    env.finish();
}
