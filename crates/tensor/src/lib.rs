//! The backend seam's base: tensor shapes and layouts, the [`Backend`] trait (allocate, upload,
//! download, flush), its error type, and the host tensor of the reference and CPU backends.
//!
//! # Example
//!
//! ```
//! use tensor::{Backend, DType, Reference, Shape};
//! let mut b = Reference;
//! let x = b.upload_f32(Shape::new(&[2, 3])?, &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0])?;
//! assert_eq!(b.shape(&x).channels(), 3); // channels last: [N, C]
//! assert_eq!(b.dtype(&x), DType::F32);
//! assert_eq!(b.to_vec_f32(&x)?[4], 4.0);
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! The ops themselves live in the crates that own them, each as a trait extending [`Backend`]:
//! `nn2d::Ops2d` (2D and channel ops), `decoder::Ops3d` (3D ops, gating, head) and
//! `decoder::flosp::LiftOps` (FLoSP lifting and scale fusion). One instruction set,
//! `decoder::Op`, checks every call's shapes once ([`Checked`]) and dispatches onto them, so a
//! graph of `Op`s runs unchanged on the [`Reference`] oracle, the CPU backend and the Vulkan
//! backend. `SEAM.md` beside this crate explains the design and how to add an op.
//!
//! # Tensor layout (the one place it is written down)
//! - Element types: [`DType::F32`] for features and weights, [`DType::U32`] for indices and
//!   masks, [`DType::U8`] for labels (argmax output).
//! - Row-major (C order), last axis contiguous, **channels last**:
//!   - 2D feature maps `[H, W, C]` (row `y`, column `x`, channel `c` at `(y * W + x) * C + c`);
//!   - 3D volumes `[X, Y, Z, C]` (voxel `(i, j, k)` at `((i * Y + j) * Z + k) * C + c`, the same
//!     C-order linear voxel index as `voxel`'s grids and label volumes, times `C`);
//!   - vectors `[C]`; per-voxel lists `[N, ...]` with `N` the linear voxel index.
//! - Weights are stored "input axes first, output channels last", so the output channel is
//!   the contiguous (SIMD) axis:
//!   - dense conv2d `[KH, KW, Cin, Cout]`, dense conv3d `[KX, KY, KZ, Cin, Cout]`;
//!   - depthwise conv2d `[KH, KW, C]`, depthwise conv3d `[KX, KY, KZ, C]`;
//!   - pointwise (1x1 / 1x1x1) and linear `[Cin, Cout]` (`y = x W + b`);
//!   - biases and per-channel vectors `[C]`.
//! - PyTorch checkpoints are NCHW / NCDHW with weights `[Cout, Cin, KH, KW]` (conv2d),
//!   `[C, 1, KH, KW]` (depthwise), `[Cout, Cin, KX, KY, KZ]` (conv3d) and `[Out, In]` (linear);
//!   [`layout`] converts them once, at load time. Activations are never transposed at run time.
//!
//! `no_std` + `alloc`; the `std` feature adds nothing but keeps the feature graph uniform.
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod aligned;
mod backend;
mod checked;
mod error;
mod host;
pub mod layout;
mod shape;

pub use aligned::AlignedF32;
pub use backend::Backend;
pub use checked::Checked;
pub use error::{BackendError, Result};
pub use host::{HostBackend, HostData, HostTensor, Reference};
pub use shape::{DType, Shape, conv_output_len, expect_shape};
