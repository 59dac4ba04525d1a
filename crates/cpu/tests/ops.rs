//! The CPU backend against the reference, op by op, on every instruction-set path this CPU
//! has (the conformance suite's cases: odd sizes, strides 1 and 2, non-zero inputs).

use cpu::suite::{self, Case, Output};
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

fn check_op(op: &str) {
    let cases: Vec<Case> = suite::cases().into_iter().filter(|c| c.op == op).collect();
    assert!(!cases.is_empty(), "no case for {op}");
    for case in &cases {
        let want = suite::run(&mut Reference, case).expect("reference runs");
        for mut cpu in backends() {
            let got = suite::run(&mut cpu, case).expect("cpu runs");
            // Twice: the second call reuses the first one's scratch.
            let again = suite::run(&mut cpu, case).expect("cpu runs again");
            assert_eq!(got, again, "{op} {}: not deterministic", case.label);
            let e = suite::compare(&got, &want, case.tolerance);
            assert!(
                e.pass,
                "{op} {} on {:?}: {e:?} (tolerance {:?})",
                case.label,
                cpu.isa(),
                case.tolerance
            );
        }
    }
}

macro_rules! op_tests {
    ($($name:ident),* $(,)?) => {
        $(#[test] fn $name() { check_op(stringify!($name)); })*
        /// Every op of the seam has a test here.
        #[test]
        fn every_op_is_tested() {
            let tested = [$(stringify!($name)),*];
            for op in suite::OPS {
                assert!(tested.contains(op), "{op} has no test");
            }
        }
    };
}

op_tests!(
    conv2d,
    depthwise_conv2d,
    pointwise,
    linear,
    bias_act,
    batch_norm,
    group_norm,
    squeeze_excite,
    global_pool,
    upsample_bilinear,
    concat,
    add,
    depthwise_conv3d,
    conv3d,
    upsample_trilinear,
    gather,
    cbam_channel,
    cbam_spatial,
    grad_energy,
    gate,
    expert_mixture,
    argmax,
    flosp,
    scale_fusion,
);

#[test]
fn shape_errors_are_errors() {
    use nn2d::{Ops2d, PointwiseParams};
    use tensor::{Backend, BackendError, DType, Shape};
    let mut cpu = Cpu::with_threads(1).expect("cpu");
    let x = cpu.alloc(DType::F32, Shape::hwc(3, 3, 4)).expect("alloc");
    let w = cpu.alloc(DType::F32, Shape::from([5, 2])).expect("alloc");
    let mut out = cpu.alloc(DType::F32, Shape::hwc(3, 3, 2)).expect("alloc");
    let e = cpu.pointwise(&x, &w, None, &mut out, &PointwiseParams::default());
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
    let _ = Output::U8(vec![]);
}
