//! Per-op GPU time (timestamp queries) of a few network-sized ops on the selected device:
//! `cargo run -p gpu-vk --release --example timings`. Each op is recorded `REPS` times in one
//! submission; the median of its timestamps is printed.

use decoder::flosp::{FlospParams, Sampling, ScaleReduce};
use decoder::{DepthwiseConv3dParams, Op};
use gpu_vk::Vulkan;
use nn2d::{Activation, Conv2dParams, GroupNormParams, PointwiseParams};
use tensor::{Backend, DType, Shape};

const REPS: usize = 5;

fn random(b: &mut Vulkan, dims: &[usize], seed: u32) -> tensor::Result<gpu_vk::VkTensor> {
    let s = Shape::new(dims)?;
    let mut x = seed.wrapping_mul(2_654_435_761) | 1;
    let data: Vec<f32> = (0..s.len())
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            (x >> 8) as f32 / (1u32 << 24) as f32 - 0.5
        })
        .collect();
    b.upload_f32(s, &data)
}

fn report(b: &mut Vulkan, label: &str, kernels: &[&str], work: f64, unit: &str) {
    let t = b.gpu().last_timings();
    let mut per: Vec<f64> = Vec::new();
    // Sum the op's kernels per repetition (ops of several dispatches).
    let ops: Vec<_> = t.iter().filter(|t| kernels.contains(&t.name)).collect();
    for rep in ops.chunks(kernels.len()) {
        per.push(rep.iter().map(|t| t.gpu_ns).sum());
    }
    per.sort_by(f64::total_cmp);
    let med = per.get(per.len() / 2).copied().unwrap_or(f64::NAN);
    println!(
        "{label:<52} {:>9.3} ms  {:>8.2} {unit}",
        med / 1e6,
        work / med
    );
}

/// Records `op` `REPS` times in one submission and prints the median of its kernels' time
/// with `work / time` in `unit`.
#[allow(clippy::too_many_arguments)]
fn time(
    b: &mut Vulkan,
    op: Op,
    operands: &[&gpu_vk::VkTensor],
    out: &mut gpu_vk::VkTensor,
    label: &str,
    kernels: &[&str],
    work: f64,
    unit: &str,
) -> tensor::Result<()> {
    for _ in 0..REPS {
        op.run(b, operands, out)?;
    }
    b.flush()?;
    report(b, label, kernels, work, unit);
    Ok(())
}

fn main() -> tensor::Result<()> {
    let mut b = match Vulkan::new() {
        Ok(b) => b,
        Err(e) => {
            eprintln!("no Vulkan device: {e}");
            return Ok(());
        }
    };
    println!("device: {:?}", b.gpu().info());
    let (x, y, z) = (64, 64, 8);
    let pos = x * y * z;

    // Depthwise conv3d 3x3x3 on 64x64x8 x 32.
    let v = random(&mut b, &[x, y, z, 32], 1)?;
    let w = random(&mut b, &[3, 3, 3, 32], 2)?;
    let p = DepthwiseConv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let mut o = b.alloc(DType::F32, Shape::xyzc(x, y, z, 32))?;
    let gflop = (pos * 32 * 27 * 2) as f64;
    time(
        &mut b,
        Op::DepthwiseConv3d(p, false),
        &[&v, &w],
        &mut o,
        "depthwise_conv3d 3x3x3 64x64x8x32",
        &["conv_direct"],
        gflop,
        "GFLOP/s",
    )?;

    // Pointwise 32 -> 64 over 64x64x8.
    let w = random(&mut b, &[32, 64], 3)?;
    let mut o = b.alloc(DType::F32, Shape::xyzc(x, y, z, 64))?;
    let p = PointwiseParams {
        act: Activation::Identity,
    };
    let gflop = (pos * 32 * 64 * 2) as f64;
    time(
        &mut b,
        Op::Pointwise(p, false),
        &[&v, &w],
        &mut o,
        "pointwise 1x1x1 32->64 64x64x8",
        &["gemm_64x64"],
        gflop,
        "GFLOP/s",
    )?;

    // FLoSP of 64x64x8 from 3 scales of 32 channels (a 512x1024 ER image at 4, 8, 16).
    let sizes = [(128, 256), (64, 128), (32, 64)];
    let mut feats = Vec::new();
    let mut posv = Vec::new();
    for (i, &(h, wd)) in sizes.iter().enumerate() {
        feats.push(random(&mut b, &[h, wd, 32], 10 + i as u32)?);
        let p: Vec<f32> = (0..pos)
            .flat_map(|n| {
                let t = n as f32 / pos as f32;
                [t * wd as f32, (t * 7919.0) % h as f32]
            })
            .collect();
        posv.push(b.upload_f32(Shape::from([pos, 2]), &p)?);
    }
    let mask = b.upload_u32(Shape::from([pos]), &vec![1; pos])?;
    let operands = [
        &feats[0], &posv[0], &feats[1], &posv[1], &feats[2], &posv[2], &mask,
    ];
    let fp = FlospParams {
        dims: [x, y, z],
        sampling: Sampling::Bilinear,
        wrap: true,
        reduce: ScaleReduce::Stack,
    };
    let mut o = b.alloc(DType::F32, Shape::xyzc(x, y, z, 96))?;
    let gbytes = (pos * 96 * 4 * 5) as f64; // 4 taps read + 1 write per output
    time(
        &mut b,
        Op::Flosp(fp, 3, false),
        &operands,
        &mut o,
        "flosp 64x64x8 <- 3 scales x 32 ch (per scale)",
        &["flosp"],
        gbytes / 3.0,
        "GB/s",
    )?;

    // Conv2d 3x3 32 -> 32 on 128x256 and GroupNorm 8 groups on it.
    let f = &feats[0];
    let w = random(&mut b, &[3, 3, 32, 32], 4)?;
    let cp = Conv2dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Silu,
    };
    let mut o = b.alloc(DType::F32, Shape::hwc(128, 256, 32))?;
    let gflop = (128 * 256 * 32 * 9 * 32 * 2) as f64;
    time(
        &mut b,
        Op::Conv2d(cp, false),
        &[f, &w],
        &mut o,
        "conv2d 3x3 32->32 128x256",
        &["conv_gemm_64x64"],
        gflop,
        "GFLOP/s",
    )?;

    let g = random(&mut b, &[32], 5)?;
    let be = random(&mut b, &[32], 6)?;
    let gp = GroupNormParams {
        groups: 8,
        eps: 1e-5,
        act: Activation::Gelu,
    };
    let mut o2 = b.alloc(DType::F32, Shape::hwc(128, 256, 32))?;
    let gbytes = (128 * 256 * 32 * 4 * 3) as f64;
    time(
        &mut b,
        Op::GroupNorm(gp),
        &[&o, &g, &be],
        &mut o2,
        "group_norm g8 128x256x32 (3 kernels)",
        &["gn_moments", "gn_combine", "gn_apply"],
        gbytes,
        "GB/s",
    )?;
    Ok(())
}
