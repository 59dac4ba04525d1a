//! Property tests: the CPU backend matches the reference on random shapes, strides, channel
//! counts and sample positions (beyond the suite's fixed cases).

use cpu::Cpu;
use cpu::suite::{self, Case, Data, F32_OP, Op, Rng};
use decoder::DepthwiseConv3dParams;
use decoder::flosp::{FlospParams, Sampling, ScaleReduce};
use nn2d::{Activation, PointwiseParams};
use proptest::prelude::*;
use tensor::{Reference, Shape};

fn f(rng: &mut Rng, dims: &[usize], scale: f32) -> (Shape, Data) {
    let s = Shape::new(dims).expect("rank 1..=6");
    (s, Data::F32(rng.nonzero(s.len(), scale)))
}

fn agrees(case: &Case) -> Result<(), TestCaseError> {
    let want = suite::run(&mut Reference, case).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let mut cpu = Cpu::with_threads(2).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let got = suite::run(&mut cpu, case).map_err(|e| TestCaseError::fail(e.to_string()))?;
    let e = suite::compare(&got, &want, case.tolerance);
    prop_assert!(e.pass, "{}: {e:?}", case.label);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn depthwise_conv3d_any_shape(x in 1usize..9, y in 1usize..9, z in 1usize..19, c in 1usize..41,
                                  stride in 1usize..3, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let p = DepthwiseConv3dParams { kernel: 3, stride, padding: 1, act: Activation::Gelu };
        let inputs = vec![f(&mut rng, &[x, y, z, c], 1.0), f(&mut rng, &[3, 3, 3, c], 0.3), f(&mut rng, &[c], 0.5)];
        agrees(&Case { op: Op::DepthwiseConv3d(p, true), label: format!("{x}x{y}x{z}x{c} s{stride}"), inputs, tolerance: F32_OP })?;
    }

    #[test]
    fn pointwise_any_shape(n in 1usize..700, cin in 1usize..70, cout in 1usize..70, seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let inputs = vec![f(&mut rng, &[n, cin], 1.0), f(&mut rng, &[cin, cout], 0.3), f(&mut rng, &[cout], 0.5)];
        agrees(&Case { op: Op::Pointwise(PointwiseParams { act: Activation::Silu }, true), label: format!("{n}x{cin} -> {cout}"), inputs, tolerance: F32_OP })?;
    }

    #[test]
    fn flosp_any_positions(h in 1usize..12, w in 1usize..20, c in 1usize..35, wrap in any::<bool>(),
                           bilinear in any::<bool>(), seed in any::<u64>()) {
        let mut rng = Rng::new(seed);
        let dims = [3usize, 4, 5];
        let n = 60;
        let pos: Vec<f32> = (0..n).flat_map(|_| [rng.range(-3.0, w as f32 + 2.0), rng.range(-2.0, h as f32 + 1.0)]).collect();
        let mask: Vec<u32> = (0..n).map(|_| u32::from(rng.below(4) != 0)).collect();
        let inputs = vec![
            f(&mut rng, &[h, w, c], 1.0),
            (Shape::from([n, 2]), Data::F32(pos)),
            (Shape::from([2]), Data::F32(vec![rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)])),
            (Shape::from([n]), Data::U32(mask)),
        ];
        let sampling = if bilinear { Sampling::Bilinear } else { Sampling::Nearest };
        let p = FlospParams { dims, sampling, wrap, reduce: ScaleReduce::Stack };
        agrees(&Case { op: Op::Flosp(p, 1, true), label: format!("{h}x{w}x{c} wrap={wrap} {sampling:?}"), inputs, tolerance: F32_OP })?;
    }
}
