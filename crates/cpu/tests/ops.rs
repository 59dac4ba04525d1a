//! The CPU backend against the reference, op by op, on every instruction-set path this CPU
//! has (the conformance suite's cases: odd sizes, strides 1 and 2, non-zero inputs).

use cpu::suite::{self, Case, Op};
use cpu::{Cpu, Isa};
use tensor::Reference;

/// Every available kernel path: the best one, AVX2 where the best is AVX-512, and scalar.
fn backends() -> Vec<Cpu> {
    let mut isas = vec![Isa::detect()];
    if Isa::detect() == Isa::Avx512 {
        isas.push(Isa::Avx2);
    }
    if Isa::detect() != Isa::Scalar {
        isas.push(Isa::Scalar);
    }
    isas.into_iter()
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

/// The fused MBConv tail equals its three ops run one after the other (squeeze-excite, the
/// projection, the residual sum) bit for bit on every kernel path: the network's outputs do
/// not move when its graph fuses them.
#[test]
fn squeeze_excite_project_is_its_unfused_ops_bit_for_bit() {
    use nn2d::{AddParams, PointwiseParams, SqueezeExciteParams};
    use suite::{Data, Output};
    let cases = suite::cases();
    let fused: Vec<&Case> = cases
        .iter()
        .filter(|c| c.op.name() == "squeeze_excite_project")
        .collect();
    assert!(!fused.is_empty());
    let case = |op, inputs: Vec<(tensor::Shape, Data)>| Case {
        op,
        label: String::new(),
        inputs,
        tolerance: suite::F32_OP,
    };
    let f32s = |o: Output, shape| match o {
        Output::F32(v) => (shape, Data::F32(v)),
        Output::U8(_) => panic!("f32 output"),
    };
    for c in fused {
        let Op::SqueezeExciteProject(p, residual) = c.op else {
            unreachable!()
        };
        for mut cpu in backends() {
            let got = suite::run(&mut cpu, c).expect("fused");
            let x = c.inputs[0].clone();
            let se = case(
                Op::SqueezeExcite(SqueezeExciteParams { act: p.act }),
                c.inputs[..5].to_vec(),
            );
            let scaled = f32s(suite::run(&mut cpu, &se).expect("se"), x.0);
            let out_shape = x.0.with_channels(c.inputs[5].0.channels());
            let proj = case(
                Op::Pointwise(PointwiseParams::default(), true),
                vec![scaled, c.inputs[5].clone(), c.inputs[6].clone()],
            );
            let mut want = suite::run(&mut cpu, &proj).expect("project");
            if residual {
                let add = case(
                    Op::Add(AddParams::default()),
                    vec![f32s(want, out_shape), c.inputs[7].clone()],
                );
                want = suite::run(&mut cpu, &add).expect("add");
            }
            assert_eq!(got, want, "{} on {:?}", c.label, cpu.isa());
        }
    }
}

/// The fused lifting equals FLoSP with stacked scales, then the softmax scale fusion, bit for
/// bit on every kernel path.
#[test]
fn flosp_softmax_is_flosp_then_scale_fusion_bit_for_bit() {
    use decoder::flosp::ScaleFusionParams;
    use suite::{Data, Output};
    let cases = suite::cases();
    let fused: Vec<&Case> = cases
        .iter()
        .filter(|c| c.op.name() == "flosp_softmax")
        .collect();
    assert!(!fused.is_empty());
    for c in fused {
        let Op::FlospSoftmax(p, scales, offsets) = c.op else {
            unreachable!()
        };
        let n = c.inputs.len();
        for mut cpu in backends() {
            let got = suite::run(&mut cpu, c).expect("fused");
            let lift = Case {
                op: Op::Flosp(p, scales, offsets),
                label: String::new(),
                inputs: c.inputs[..n - 2].to_vec(),
                tolerance: suite::F32_OP,
            };
            let Output::F32(stacked) = suite::run(&mut cpu, &lift).expect("flosp") else {
                panic!("f32 output")
            };
            let [x, y, z] = p.dims;
            let stacked_shape = tensor::Shape::xyzc(x, y, z, stacked.len() / (x * y * z));
            let fuse = Case {
                op: Op::ScaleFusion(ScaleFusionParams { scales }),
                label: String::new(),
                inputs: vec![
                    (stacked_shape, Data::F32(stacked)),
                    c.inputs[n - 2].clone(),
                    c.inputs[n - 1].clone(),
                ],
                tolerance: suite::F32_OP,
            };
            let want = suite::run(&mut cpu, &fuse).expect("scale fusion");
            assert_eq!(got, want, "{} on {:?}", c.label, cpu.isa());
        }
    }
}

/// The fused DWLite3D block equals the depthwise conv3d, the pointwise conv and the residual
/// sum run one after the other, bit for bit on every kernel path.
#[test]
fn depthwise_pointwise3d_is_its_unfused_ops_bit_for_bit() {
    use nn2d::{AddParams, PointwiseParams};
    use suite::{Data, Output};
    let cases = suite::cases();
    let fused: Vec<&Case> = cases
        .iter()
        .filter(|c| c.op.name() == "depthwise_pointwise3d")
        .collect();
    assert!(!fused.is_empty());
    let case = |op, inputs: Vec<(tensor::Shape, Data)>| Case {
        op,
        label: String::new(),
        inputs,
        tolerance: suite::F32_OP,
    };
    for c in fused {
        let Op::DepthwisePointwise3d(p, residual) = c.op else {
            unreachable!()
        };
        for mut cpu in backends() {
            let got = suite::run(&mut cpu, c).expect("fused");
            let dw = case(Op::DepthwiseConv3d(p.dw, true), c.inputs[..3].to_vec());
            let Output::F32(h) = suite::run(&mut cpu, &dw).expect("depthwise") else {
                panic!("f32 output")
            };
            let (out_shape, _) =
                c.op.output(
                    &c.inputs
                        .iter()
                        .map(|(s, _)| (*s, tensor::DType::F32))
                        .collect::<Vec<_>>(),
                )
                .expect("fits");
            let h_shape = out_shape.with_channels(c.inputs[0].0.channels());
            let pw = case(
                Op::Pointwise(PointwiseParams::default(), true),
                vec![
                    (h_shape, Data::F32(h)),
                    c.inputs[3].clone(),
                    c.inputs[4].clone(),
                ],
            );
            let mut want = suite::run(&mut cpu, &pw).expect("pointwise");
            if residual {
                let Output::F32(y) = want else {
                    panic!("f32 output")
                };
                let add = case(
                    Op::Add(AddParams::default()),
                    vec![(out_shape, Data::F32(y)), c.inputs[0].clone()],
                );
                want = suite::run(&mut cpu, &add).expect("add");
            }
            assert_eq!(got, want, "{} on {:?}", c.label, cpu.isa());
        }
    }
}
