//! The CPU backend against the reference, op by op, on every instruction-set path this CPU
//! has (the conformance suite's cases: odd sizes, strides 1 and 2, non-zero inputs).

use cpu::suite::{self, Case, Op};
use cpu::{Cpu, Isa};
use tensor::Reference;

/// Every available kernel path: the best one, AVX2 where the best is AVX-512, and scalar.
fn backends() -> Vec<Cpu> {
    Isa::available()
        .into_iter()
        .map(|isa| Cpu::with_isa(2, isa).expect("detected ISA"))
        .collect()
}

/// Every op of the seam (`Op::NAMES`, the instruction set's list) has cases, and each case
/// runs through `Op::run` on every kernel path, deterministically, within its tolerance.
#[test]
fn every_op_matches_the_reference_on_every_isa() {
    let cases = suite::cases();
    let mut misses = Vec::new();
    for op in Op::NAMES {
        let of_op: Vec<&Case> = cases.iter().filter(|c| c.op.name() == op).collect();
        assert!(!of_op.is_empty(), "no case for {op}");
        for case in of_op {
            let want = suite::run(&mut Reference, case).expect("reference runs");
            for mut cpu in backends() {
                let got = suite::run(&mut cpu, case).expect("cpu runs");
                // Twice: the second call reuses the first one's scratch.
                let again = suite::run(&mut cpu, case).expect("cpu runs again");
                assert_eq!(got, again, "{op} {}: not deterministic", case.label);
                let e = suite::compare(&got, &want, case.tolerance);
                if !e.pass {
                    misses.push(format!(
                        "{op} {} on {:?}: {e:?} (tolerance {:?})",
                        case.label,
                        cpu.isa(),
                        case.tolerance
                    ));
                }
            }
        }
    }
    assert!(misses.is_empty(), "misses:\n{}", misses.join("\n"));
}

#[test]
fn shape_errors_are_errors_before_any_kernel_runs() {
    use nn2d::PointwiseParams;
    use tensor::{Backend, BackendError, DType, Shape};
    let mut cpu = Cpu::with_threads(1).expect("cpu");
    let x = cpu.alloc(DType::F32, Shape::hwc(3, 3, 4)).expect("alloc");
    let w = cpu.alloc(DType::F32, Shape::from([5, 2])).expect("alloc");
    let mut out = cpu.alloc(DType::F32, Shape::hwc(3, 3, 2)).expect("alloc");
    let op = Op::Pointwise(PointwiseParams::default(), false);
    let e = op.run(&mut cpu, &[&x, &w], &mut out);
    assert!(
        matches!(
            e,
            Err(BackendError::Shape {
                op: "pointwise",
                ..
            })
        ),
        "{e:?}"
    );
    // Fitting operands but a wrong output, and a wrong operand count.
    let w = cpu.alloc(DType::F32, Shape::from([4, 3])).expect("alloc");
    let e = op.run(&mut cpu, &[&x, &w], &mut out);
    assert!(matches!(e, Err(BackendError::Shape { .. })), "{e:?}");
    let e = op.run(&mut cpu, &[&x], &mut out);
    assert!(matches!(e, Err(BackendError::Shape { .. })), "{e:?}");
    // A u32 where f32 is due.
    let idx = cpu
        .upload_u32(Shape::from([4, 3]), &[0; 12])
        .expect("upload");
    let e = op.run(&mut cpu, &[&x, &idx], &mut out);
    assert!(matches!(e, Err(BackendError::DType { .. })), "{e:?}");
}

/// Every activation's SIMD formula (GELU through the rational `erf`, SiLU and sigmoid through
/// `exp`) against its `f64` definition in `nn2d` on a dense sweep of `x` in `[-12, 12]`, on
/// every kernel path, through a 1x1 pointwise op with weight 1 and bias 0 (exact, so only the
/// activation rounds): `|got - want| <= 4e-7 max(1, |want|)`.
#[test]
fn activations_match_their_definition_on_a_dense_sweep() {
    use nn2d::{Activation, PointwiseParams};
    use suite::{Data, Output};
    use tensor::Shape;
    let n = 480_001;
    let x: Vec<f32> = (0..n)
        .map(|i| -12.0 + 24.0 * i as f32 / (n - 1) as f32)
        .collect();
    for act in [Activation::Gelu, Activation::Silu, Activation::Sigmoid] {
        let case = Case {
            op: Op::Pointwise(PointwiseParams { act }, true),
            label: format!("{act:?} sweep"),
            inputs: vec![
                (Shape::from([n, 1]), Data::F32(x.clone())),
                (Shape::from([1, 1]), Data::F32(vec![1.0])),
                (Shape::from([1]), Data::F32(vec![0.0])),
            ],
            tolerance: suite::F32_OP,
        };
        for mut cpu in backends() {
            let Output::F32(got) = suite::run(&mut cpu, &case).expect("cpu runs") else {
                panic!("{act:?}: not f32");
            };
            let (mut worst, mut at) = (0.0f64, 0.0f32);
            for (&xi, &g) in x.iter().zip(&got) {
                let want = act.apply(f64::from(xi));
                let e = (f64::from(g) - want).abs() / want.abs().max(1.0);
                if e > worst {
                    (worst, at) = (e, xi);
                }
            }
            assert!(
                worst <= 4e-7,
                "{act:?} on {:?}: error {worst:e} at x = {at}",
                cpu.isa()
            );
        }
    }
}

/// One op of the seam on `inputs`, through the suite's path.
fn step(cpu: &mut Cpu, op: Op, inputs: Vec<(tensor::Shape, suite::Data)>) -> suite::Output {
    let case = Case {
        op,
        label: String::new(),
        inputs,
        tolerance: suite::F32_OP,
    };
    suite::run(cpu, &case).unwrap_or_else(|e| panic!("{op}: {e}"))
}

/// An `f32` output as an input of the next op, of `shape`.
fn input(out: suite::Output, shape: tensor::Shape) -> (tensor::Shape, suite::Data) {
    match out {
        suite::Output::F32(v) => (shape, suite::Data::F32(v)),
        suite::Output::U8(_) => panic!("an f32 output"),
    }
}

/// The output shape of case `c` ([`Op::output`] of its inputs, all `f32`).
fn output_shape(c: &Case) -> tensor::Shape {
    let shapes: Vec<_> = c
        .inputs
        .iter()
        .map(|(s, _)| (*s, tensor::DType::F32))
        .collect();
    c.op.output(&shapes).expect("the case fits").0
}

/// Every suite case of the fused op `name`, on every kernel path, gives the bits that
/// `unfused` gives by running the ops it replaces one after the other.
fn fused_is_unfused_bit_for_bit(name: &str, unfused: impl Fn(&mut Cpu, &Case) -> suite::Output) {
    let cases = suite::cases();
    let fused: Vec<&Case> = cases.iter().filter(|c| c.op.name() == name).collect();
    assert!(!fused.is_empty(), "no case for {name}");
    for c in fused {
        for mut cpu in backends() {
            let got = suite::run(&mut cpu, c).expect("fused op runs");
            let want = unfused(&mut cpu, c);
            assert_eq!(got, want, "{name} {} on {:?}", c.label, cpu.isa());
        }
    }
}

/// The fused MBConv tail equals squeeze-excite, the projection and the residual sum run one
/// after the other: the network's outputs do not move when its graph fuses them.
#[test]
fn squeeze_excite_project_is_its_unfused_ops_bit_for_bit() {
    use nn2d::{AddParams, PointwiseParams, SqueezeExciteParams};
    fused_is_unfused_bit_for_bit("squeeze_excite_project", |cpu, c| {
        let Op::SqueezeExciteProject(p, residual) = c.op else {
            unreachable!()
        };
        let x = c.inputs[0].0;
        let se = Op::SqueezeExcite(SqueezeExciteParams { act: p.act });
        let scaled = input(step(cpu, se, c.inputs[..5].to_vec()), x);
        let pw = Op::Pointwise(PointwiseParams::default(), true);
        let y = step(
            cpu,
            pw,
            vec![scaled, c.inputs[5].clone(), c.inputs[6].clone()],
        );
        if !residual {
            return y;
        }
        let y = input(y, x.with_channels(c.inputs[5].0.channels()));
        step(
            cpu,
            Op::Add(AddParams::default()),
            vec![y, c.inputs[7].clone()],
        )
    });
}

/// The whole MBConv block equals its head (expand_depthwise2d, or depthwise_conv2d without an
/// expand conv), then squeeze_excite_project with the block input as the residual: its
/// pooling while the depthwise output is made adds in the reductions' one order.
#[test]
fn mbconv2d_is_its_head_then_its_tail_bit_for_bit() {
    use nn2d::ExpandDepthwise2dParams;
    fused_is_unfused_bit_for_bit("mbconv2d", |cpu, c| {
        let Op::MbConv2d(p) = c.op else {
            unreachable!()
        };
        let e = p.expand_operands();
        let ce = c.inputs[e + 2].0.channels();
        let out = output_shape(c);
        let head = match p.expand {
            Some(expand) => Op::ExpandDepthwise2d(ExpandDepthwise2dParams { expand, dw: p.dw }),
            None => Op::DepthwiseConv2d(p.dw, true),
        };
        let d = input(
            step(cpu, head, c.inputs[..e + 3].to_vec()),
            out.with_channels(ce),
        );
        let mut tail = vec![d];
        tail.extend(c.inputs[e + 3..].iter().cloned());
        if p.residual {
            tail.push(c.inputs[0].clone());
        }
        step(cpu, Op::SqueezeExciteProject(p.se, p.residual), tail)
    });
}

/// The conv of a concatenation equals concat, then pointwise or conv2d.
#[test]
fn concat_conv_is_concat_then_the_conv_bit_for_bit() {
    use nn2d::{ConcatConv, ConcatParams};
    fused_is_unfused_bit_for_bit("concat_conv", |cpu, c| {
        let Op::ConcatConv(p, bias) = c.op else {
            unreachable!()
        };
        let (a, cb) = (c.inputs[0].0, c.inputs[1].0.channels());
        let cat = step(cpu, Op::Concat(ConcatParams), c.inputs[..2].to_vec());
        let cat = input(cat, a.with_channels(a.channels() + cb));
        let conv = match p.conv {
            ConcatConv::Pointwise(pw) => Op::Pointwise(pw, bias),
            ConcatConv::Conv2d(cv) => Op::Conv2d(cv, bias),
        };
        let mut operands = vec![cat];
        operands.extend(c.inputs[2..].iter().cloned());
        step(cpu, conv, operands)
    });
}

/// The fused lifting equals FLoSP with stacked scales, then the softmax scale fusion.
#[test]
fn flosp_softmax_is_flosp_then_scale_fusion_bit_for_bit() {
    use decoder::flosp::ScaleFusionParams;
    fused_is_unfused_bit_for_bit("flosp_softmax", |cpu, c| {
        let Op::FlospSoftmax(p, scales, offsets) = c.op else {
            unreachable!()
        };
        let n = c.inputs.len();
        let stacked = step(
            cpu,
            Op::Flosp(p, scales, offsets),
            c.inputs[..n - 2].to_vec(),
        );
        let [x, y, z] = p.dims;
        let c_stacked = scales * c.inputs[0].0.channels();
        let stacked = input(stacked, tensor::Shape::xyzc(x, y, z, c_stacked));
        let fuse = Op::ScaleFusion(ScaleFusionParams { scales });
        step(
            cpu,
            fuse,
            vec![stacked, c.inputs[n - 2].clone(), c.inputs[n - 1].clone()],
        )
    });
}

/// The fused DWLite3D block equals the depthwise conv3d, the pointwise conv and the residual
/// sum run one after the other (row blocks whose height does and does not divide the GEMM's).
#[test]
fn depthwise_pointwise3d_is_its_unfused_ops_bit_for_bit() {
    use nn2d::{AddParams, PointwiseParams};
    fused_is_unfused_bit_for_bit("depthwise_pointwise3d", |cpu, c| {
        let Op::DepthwisePointwise3d(p, residual) = c.op else {
            unreachable!()
        };
        let out = output_shape(c);
        let h = step(cpu, Op::DepthwiseConv3d(p.dw, true), c.inputs[..3].to_vec());
        let h = input(h, out.with_channels(c.inputs[0].0.channels()));
        let pw = Op::Pointwise(PointwiseParams::default(), true);
        let y = step(cpu, pw, vec![h, c.inputs[3].clone(), c.inputs[4].clone()]);
        if !residual {
            return y;
        }
        step(
            cpu,
            Op::Add(AddParams::default()),
            vec![input(y, out), c.inputs[0].clone()],
        )
    });
}

/// The fused MBConv head equals the expand conv, then the depthwise conv (maps of one window
/// step and of several, strides 1 and 2).
#[test]
fn expand_depthwise2d_is_its_unfused_ops_bit_for_bit() {
    fused_is_unfused_bit_for_bit("expand_depthwise2d", |cpu, c| {
        let Op::ExpandDepthwise2d(p) = c.op else {
            unreachable!()
        };
        let ce = c.inputs[2].0.channels();
        let e = step(cpu, Op::Pointwise(p.expand, true), c.inputs[..3].to_vec());
        let e = input(e, c.inputs[0].0.with_channels(ce));
        let dw = Op::DepthwiseConv2d(p.dw, true);
        step(cpu, dw, vec![e, c.inputs[3].clone(), c.inputs[4].clone()])
    });
}

/// The upsampling with the skip sum equals the trilinear upsampling, then the sum.
#[test]
fn upsample_add_is_upsample_then_add_bit_for_bit() {
    use nn2d::AddParams;
    fused_is_unfused_bit_for_bit("upsample_add", |cpu, c| {
        let Op::UpsampleAdd(p) = c.op else {
            unreachable!()
        };
        let up = step(cpu, Op::UpsampleTrilinear(p), c.inputs[..1].to_vec());
        let add = Op::Add(AddParams::default());
        step(
            cpu,
            add,
            vec![input(up, output_shape(c)), c.inputs[1].clone()],
        )
    });
}

/// The gather with its pointwise conv equals the gather, then the pointwise conv.
#[test]
fn gather_pointwise_is_gather_then_pointwise_bit_for_bit() {
    fused_is_unfused_bit_for_bit("gather_pointwise", |cpu, c| {
        let Op::GatherPointwise(p, bias) = c.op else {
            unreachable!()
        };
        let rows = step(cpu, Op::Gather(p.gather), c.inputs[..2].to_vec());
        let [x, y, z] = p.gather.dims;
        let gathered = tensor::Shape::xyzc(x, y, z, c.inputs[0].0.channels());
        let mut operands = vec![input(rows, gathered)];
        operands.extend(c.inputs[2..].iter().cloned());
        step(cpu, Op::Pointwise(p.pointwise, bias), operands)
    });
}

/// The conv of a volume and gathered rows equals the gather, then the conv of the
/// concatenation.
#[test]
fn gather_concat_pointwise_is_gather_then_concat_conv_bit_for_bit() {
    use nn2d::{ConcatConv, ConcatConvParams};
    fused_is_unfused_bit_for_bit("gather_concat_pointwise", |cpu, c| {
        let Op::GatherConcatPointwise(p, bias) = c.op else {
            unreachable!()
        };
        let rows = step(cpu, Op::Gather(p.gather), c.inputs[1..3].to_vec());
        let gathered = c.inputs[0].0.with_channels(c.inputs[1].0.channels());
        let mut operands = vec![c.inputs[0].clone(), input(rows, gathered)];
        operands.extend(c.inputs[3..].iter().cloned());
        let cc = ConcatConvParams {
            conv: ConcatConv::Pointwise(p.pointwise),
        };
        step(cpu, Op::ConcatConv(cc, bias), operands)
    });
}

/// The CBAM block equals the channel attention, then the spatial attention of its output.
#[test]
fn cbam_is_channel_then_spatial_attention_bit_for_bit() {
    fused_is_unfused_bit_for_bit("cbam", |cpu, c| {
        let Op::Cbam(p) = c.op else { unreachable!() };
        let attended = step(cpu, Op::CbamChannel(p.channel), c.inputs[..5].to_vec());
        let mut operands = vec![input(attended, c.inputs[0].0)];
        operands.extend(c.inputs[5..].iter().cloned());
        step(cpu, Op::CbamSpatial(p.spatial), operands)
    });
}
