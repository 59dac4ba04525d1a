//! The pure-CPU backend: every op of the seam (`nn2d::Ops2d`, `decoder::Ops3d`,
//! `decoder::flosp::LiftOps`) with SIMD kernels (AVX-512F, AVX2 + FMA, or portable scalar, chosen
//! at run time: [`Isa`]), multi-threaded over a rayon pool of the machine's cores, pointwise
//! 1x1 / 1x1x1 convs and dense convs as GEMM through faer (narrow outputs in register tiles of
//! this crate's, equal to faer's bit for bit; dense 2D convs read their taps from a ring of
//! zero-padded input rows into those tiles, dense 3D convs go through blocked im2col).
//!
//! Run whole frames inside the backend's pool ([`Cpu::thread_pool`]): each op's parallel
//! loops then start on the pool's own threads instead of waking and putting to sleep the
//! calling thread (the 89 steps of a `tiny` frame: 10.3 -> 8.8 ms on 2 cores).
//!
//! # Example
//!
//! ```
//! use decoder::Op;
//! use nn2d::{Activation, PointwiseParams};
//! use tensor::{Backend, DType, Reference, Shape};
//! let mut cpu = cpu::Cpu::new()?;
//! let (xs, ws) = (Shape::new(&[8, 8, 16])?, Shape::new(&[16, 4])?);
//! let xd: Vec<f32> = (0..xs.len()).map(|i| (i % 7) as f32 - 3.0).collect();
//! let wd: Vec<f32> = (0..ws.len()).map(|i| (i % 5) as f32 * 0.25).collect();
//! let op = Op::Pointwise(PointwiseParams { act: Activation::Gelu }, false);
//! let (shape, dtype) = op.output(&[(xs, DType::F32), (ws, DType::F32)])?;
//! // The same op on the CPU backend and on the reference oracle agree within 1e-5.
//! let (x, w) = (cpu.upload_f32(xs, &xd)?, cpu.upload_f32(ws, &wd)?);
//! let mut out = cpu.alloc(dtype, shape)?;
//! op.run(&mut cpu, &[&x, &w], &mut out)?;
//! let fast = cpu.to_vec_f32(&out)?;
//! let mut r = Reference;
//! let (x, w) = (r.upload_f32(xs, &xd)?, r.upload_f32(ws, &wd)?);
//! let mut out = r.alloc(dtype, shape)?;
//! op.run(&mut r, &[&x, &w], &mut out)?;
//! let slow = r.to_vec_f32(&out)?;
//! assert!(fast.iter().zip(&slow).all(|(a, b)| (a - b).abs() <= 1e-5 * b.abs().max(1.0)));
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! Tensors are [`tensor::HostTensor`]s. Ops run at the call, through `decoder::Op::run` (which
//! checks the operands once); the caller allocates outputs once (`Op::output`), and kernel scratch is per thread and grows only, so
//! steady-state calls do not allocate.
//!
//! [`suite`] is the shared conformance suite (cases and a runner generic over backends) used by
//! this crate's tests and by `cargo xtask conformance`.

mod gemm;
mod kernels;
mod ops;
pub mod peak;
mod simd;
pub mod suite;

use std::sync::Arc;

pub use gemm::matmul_faer_par;
pub use simd::Isa;
use tensor::{AlignedF32, BackendError, HostBackend, Result};

/// The CPU backend.
pub struct Cpu {
    isa: Isa,
    pool: Arc<rayon::ThreadPool>,
    /// The reductions' channel totals (`C`), reused.
    sums: Vec<f64>,
    /// The reductions' `f32` run sums (`kernels::channel_runs`), reused.
    runs: Vec<f32>,
    /// Per-chunk channel maxima, reused.
    maxes: Vec<f32>,
    /// Small per-call vectors (per-channel scale and shift, pooled vectors), reused.
    vecs: Vec<f32>,
    /// Small per-call host values in `f64` (group means, the channel-attention MLP), reused.
    host: Vec<f64>,
    /// A per-position map (CBAM's attention), reused.
    att: AlignedF32,
    /// Upsampling source tables, reused.
    sources: Vec<kernels::Source>,
    /// Small dense convs: the zero-padded input planes `[cin, X + 2p, Y + 2p, Z + 2p]`, reused.
    rep: AlignedF32,
    /// Small stride-1 convs: every `(co, ci)`'s `(offset, weight)` tap list, reused.
    taps: Vec<(usize, f32)>,
    /// An MBConv block's depthwise output, between its pooling and its projection, reused.
    block: AlignedF32,
}

impl core::fmt::Debug for Cpu {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Cpu")
            .field("isa", &self.isa)
            .field("threads", &self.threads())
            .finish()
    }
}

impl Cpu {
    /// A backend on all cores with the best instruction set of this CPU.
    pub fn new() -> Result<Self> {
        Self::with_threads(std::thread::available_parallelism().map_or(1, |n| n.get()))
    }

    /// A backend on `threads` threads with the best instruction set ([`Isa::detect`]).
    pub fn with_threads(threads: usize) -> Result<Self> {
        Self::with_isa(threads, Isa::detect())
    }

    /// A backend on `threads` threads with `isa` (which must not exceed [`Isa::detect`]).
    pub fn with_isa(threads: usize, isa: Isa) -> Result<Self> {
        let best = Isa::detect();
        if isa.lanes() > best.lanes() {
            return Err(BackendError::Unavailable(format!(
                "this CPU lacks {} (best: {})",
                isa.name(),
                best.name()
            )));
        }
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads.max(1))
            .thread_name(|i| format!("oneocc-cpu-{i}"))
            .build()
            .map_err(|e| BackendError::Unavailable(format!("cannot start threads: {e}")))?;
        Ok(Self {
            isa,
            pool: Arc::new(pool),
            sums: Vec::new(),
            runs: Vec::new(),
            maxes: Vec::new(),
            vecs: Vec::new(),
            host: Vec::new(),
            att: AlignedF32::new(),
            sources: Vec::new(),
            rep: AlignedF32::new(),
            taps: Vec::new(),
            block: AlignedF32::new(),
        })
    }

    /// The instruction set in use.
    pub fn isa(&self) -> Isa {
        self.isa
    }

    /// Number of worker threads.
    pub fn threads(&self) -> usize {
        self.pool.current_num_threads()
    }

    /// Runs `f` on this backend's thread pool (so faer and rayon use its threads).
    pub fn install<R: Send>(&self, f: impl FnOnce() -> R + Send) -> R {
        self.pool.install(f)
    }

    /// This backend's thread pool. Each op runs its loops in `pool.install`, which, called
    /// from a thread outside the pool, hands the work over and puts the caller to sleep until
    /// it is done: a caller that runs a whole frame inside `pool.install` (with the network
    /// that owns this backend) saves every op that hand-over.
    pub fn thread_pool(&self) -> Arc<rayon::ThreadPool> {
        Arc::clone(&self.pool)
    }
}

impl HostBackend for Cpu {
    fn host_name(&self) -> &str {
        "cpu"
    }
}
