//! The machine's roofline on this backend's threads, measured: the f32 GEMM peak and the
//! memory bandwidth, the two bounds against which a stage's FLOPs and bytes are read.

use std::time::Instant;

use rayon::prelude::*;

use crate::Cpu;

/// Best of `runs` timings of `f`, in seconds (after one warm-up call).
fn best_seconds(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..runs.max(1))
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

/// The f32 GEMM peak in GFLOP/s: faer's multi-threaded `C = A B` of three 1024 x 1024
/// matrices on the backend's pool, `2 n^3` FLOPs, best of 5.
pub fn gemm_gflops(cpu: &Cpu) -> f64 {
    const N: usize = 1024;
    let a: Vec<f32> = (0..N * N).map(|i| (i % 17) as f32 * 0.01).collect();
    let b: Vec<f32> = (0..N * N).map(|i| (i % 13) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; N * N];
    let s = best_seconds(5, || {
        cpu.install(|| crate::gemm::matmul_faer_par(&a, N, &b, N, &mut c));
    });
    2.0 * (N * N * N) as f64 / s / 1e9
}

/// The memory bandwidth in GB/s: a parallel copy of 64 MiB of f32 into another 64 MiB on the
/// backend's pool, counted as STREAM counts it (bytes read plus bytes written), best of 5.
pub fn copy_gbs(cpu: &Cpu) -> f64 {
    const LEN: usize = 16 << 20;
    let src: Vec<f32> = (0..LEN).map(|i| i as f32).collect();
    let mut dst = vec![0.0f32; LEN];
    let chunk = LEN / (cpu.threads() * 4).max(1);
    let s = best_seconds(5, || {
        cpu.install(|| {
            dst.par_chunks_mut(chunk)
                .zip(src.par_chunks(chunk))
                .for_each(|(d, s)| d.copy_from_slice(s));
        });
    });
    (2 * LEN * 4) as f64 / s / 1e9
}
