//! A fragment of the network recorded on Vulkan as one graph (one command buffer, one download
//! at the end) under the validation layer: encoder-style 2D ops, lifting, 3D decoder ops, gate
//! and mixture, argmax, each through `decoder::Op::run`. The op-by-op conformance cases are
//! the shared suite's (`tests/suite.rs`). Skips (with a message) without a device or the layer.

use cpu::suite::{self, Output, Rng};
use decoder::flosp::{FlospParams, Sampling, ScaleReduce};
use decoder::{
    ArgmaxParams, Conv3dParams, DepthwiseConv3dParams, ExpertMixtureParams, GateParams,
    GradEnergyParams, Op, Routing, Seam,
};
use gpu_vk::{Options, Storage, Vulkan};
use nn2d::{
    Activation, ConcatParams, Conv2dParams, GroupNormParams, PointwiseParams, SqueezeExciteParams,
    UpsampleParams,
};
use tensor::{Backend, BackendError, Reference, Shape};

/// A host operand.
enum Input {
    F32(Shape, Vec<f32>),
    U32(Shape, Vec<u32>),
}

fn f32s(rng: &mut Rng, dims: &[usize]) -> Input {
    let s = Shape::new(dims).unwrap();
    Input::F32(s, rng.nonzero(s.len(), 1.0))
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

/// Allocates the output of `op` on `operands` and runs it.
fn step<B: Seam>(b: &mut B, op: Op, operands: &[&B::Tensor]) -> tensor::Result<B::Tensor> {
    let shapes: Vec<_> = operands.iter().map(|t| (b.shape(t), b.dtype(t))).collect();
    let (shape, dtype) = op.output(&shapes)?;
    let mut out = b.alloc(dtype, shape)?;
    op.run(b, operands, &mut out)?;
    Ok(out)
}

/// The fragment: conv s2 -> GroupNorm+SiLU -> SE -> bilinear x2 -> concat skip -> pointwise ->
/// FLoSP into 6x5x4 -> depthwise conv3d -> GradEnergy -> gate conv -> top-2 gate -> experts ->
/// argmax. Returns the mixture's scores (labels can tie; they still run).
fn graph<B: Seam>(b: &mut B, t: &[B::Tensor]) -> tensor::Result<B::Tensor> {
    let conv = Conv2dParams {
        kernel: 3,
        stride: 2,
        padding: 1,
        act: Activation::Identity,
    };
    let c1 = step(b, Op::Conv2d(conv, false), &[&t[0], &t[1]])?;
    let gn = GroupNormParams {
        groups: 2,
        eps: 1e-5,
        act: Activation::Silu,
    };
    let g1 = step(b, Op::GroupNorm(gn), &[&c1, &t[2], &t[3]])?;
    let se = SqueezeExciteParams {
        act: Activation::Silu,
    };
    let s1 = step(b, Op::SqueezeExcite(se), &[&g1, &t[4], &t[5], &t[6], &t[7]])?;
    let u1 = step(
        b,
        Op::UpsampleBilinear(UpsampleParams { factor: 2 }),
        &[&s1],
    )?;
    let k1 = step(b, Op::Concat(ConcatParams), &[&u1, &t[0]])?;
    let pw = PointwiseParams {
        act: Activation::Relu,
    };
    let f = step(b, Op::Pointwise(pw, false), &[&k1, &t[8]])?;
    let lift = FlospParams {
        dims: [6, 5, 4],
        sampling: Sampling::Bilinear,
        wrap: true,
        reduce: ScaleReduce::Stack,
    };
    let v = step(b, Op::Flosp(lift, 1, true), &[&f, &t[9], &t[10], &t[11]])?;
    let dw = DepthwiseConv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Gelu,
    };
    let d = step(b, Op::DepthwiseConv3d(dw, false), &[&v, &t[12]])?;
    let e = step(b, Op::GradEnergy(GradEnergyParams), &[&d])?;
    let gate_conv = Conv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let logits = step(b, Op::Conv3d(gate_conv, false), &[&e, &t[13]])?;
    let top2 = GateParams {
        routing: Routing::TopK(2),
    };
    let g = step(b, Op::Gate(top2), &[&logits])?;
    let mix = ExpertMixtureParams {
        act: Activation::Gelu,
    };
    let y = step(
        b,
        Op::ExpertMixture(mix),
        &[&d, &g, &t[14], &t[15], &t[16], &t[17]],
    )?;
    drop(step(b, Op::Argmax(ArgmaxParams), &[&y])?);
    Ok(y)
}

fn graph_inputs(rng: &mut Rng) -> Vec<Input> {
    let (h, w, c) = (12, 14, 6);
    let n = 6 * 5 * 4;
    let pos: Vec<f32> = (0..n)
        .flat_map(|_| [rng.range(-1.5, 15.0), rng.range(-1.0, 12.5)])
        .collect();
    let mask: Vec<u32> = (0..n).map(|i| u32::from(i % 9 != 4)).collect();
    vec![
        f32s(rng, &[h, w, c]),                // 0 x
        f32s(rng, &[3, 3, c, 8]),             // 1 conv w
        f32s(rng, &[8]),                      // 2 gamma
        f32s(rng, &[8]),                      // 3 beta
        f32s(rng, &[8, 3]),                   // 4 se w1
        f32s(rng, &[3]),                      // 5 se b1
        f32s(rng, &[3, 8]),                   // 6 se w2
        f32s(rng, &[8]),                      // 7 se b2
        f32s(rng, &[8 + c, 5]),               // 8 pointwise
        Input::F32(Shape::from([n, 2]), pos), // 9 positions
        f32s(rng, &[2]),                      // 10 offset
        Input::U32(Shape::from([n]), mask),   // 11 mask
        f32s(rng, &[3, 3, 3, 5]),             // 12 dw3d
        f32s(rng, &[3, 3, 3, 1, 3]),          // 13 gate conv
        f32s(rng, &[3, 5, 4]),                // 14 experts w1
        f32s(rng, &[3, 4]),                   // 15 b1
        f32s(rng, &[3, 4, 5]),                // 16 w2
        f32s(rng, &[3, 5]),                   // 17 b2
    ]
}

#[test]
fn whole_graph_in_one_submission_is_validation_clean() {
    validation_clean(Storage::F32);
}

/// The same with f16 activations: the f16 kernels' SPIR-V capabilities are the features the
/// device was opened with (the layer checks them), and the scores stay within the tolerance
/// widened by f16's roundings.
#[test]
fn whole_graph_with_f16_storage_is_validation_clean() {
    validation_clean(Storage::F16);
}

fn validation_clean(storage: Storage) {
    if !gpu_vk::validation_layer_available() {
        eprintln!("SKIP: VK_LAYER_KHRONOS_validation is not installed (vulkan-validationlayers)");
        return;
    }
    let options = Options {
        validation: true,
        storage,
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
    let inputs = graph_inputs(&mut Rng::new(7));
    let mut r = Reference;
    let rt = upload(&mut r, &inputs);
    let want = graph(&mut r, &rt).unwrap();
    let want = Output::F32(r.to_vec_f32(&want).unwrap());
    let vt = upload(&mut vk, &inputs);
    let got = graph(&mut vk, &vt).unwrap();
    let got = Output::F32(vk.to_vec_f32(&got).unwrap());
    let timings = vk.gpu().last_timings();
    // Everything (uploads, every dispatch, the download) went into the one flush.
    let kernels = timings
        .iter()
        .filter(|t| !matches!(t.name, "upload" | "download" | "fill"));
    assert!(kernels.count() >= 20, "{timings:?}");
    assert_eq!(timings.iter().filter(|t| t.name == "download").count(), 1);
    let tol = suite::F32_OP.with_storage_roundoff(vk.storage_roundoff());
    let e = suite::compare(&got, &want, tol);
    assert!(e.pass, "graph 12x14x6 -> 6x5x4x5: {e:?}");
    let msgs = vk.gpu().validation_messages();
    assert!(msgs.is_empty(), "validation messages:\n{}", msgs.join("\n"));
}
