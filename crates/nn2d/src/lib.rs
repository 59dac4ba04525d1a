//! 2D network ops of the backend seam, and the channel ops every rank shares, with their
//! reference implementations.
//!
//! # Example
//!
//! ```
//! use nn2d::{Activation, Ops2d, PointwiseParams};
//! use tensor::{Backend, DType, Reference, Shape};
//! let mut b = Reference;
//! // A 1x1 conv of a 2 x 2 map with 3 channels to 2: out[n, o] = sum_c x[n, c] w[c, o].
//! let (xs, ws) = (Shape::new(&[2, 2, 3])?, Shape::new(&[3, 2])?);
//! let x = b.upload_f32(xs, &[1.0; 12])?;
//! let w = b.upload_f32(ws, &[0.5, 1.0, 0.5, 1.0, 0.5, 1.0])?;
//! let p = PointwiseParams { act: Activation::Identity };
//! let mut out = b.alloc(DType::F32, p.output_shape(xs, ws, None)?)?;
//! b.pointwise(&x, &w, None, &mut out, &p)?;
//! assert_eq!(b.to_vec_f32(&out)?[..2], [1.5, 3.0]);
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! - [`Ops2d`]: the op trait (extends [`tensor::Backend`]): conv2d (dense and depthwise),
//!   pointwise 1x1 / 1x1x1 as GEMM, linear, bias + activation, folded BatchNorm, GroupNorm,
//!   squeeze-excite, global average / max pooling, bilinear upsampling, concat, add.
//! - One params struct per op; its `output_shape` checks the operands and gives the output's
//!   shape, so a graph allocates its outputs once and every backend checks the same way.
//! - [`reference`](mod@reference): each op as plain loops on slices (`f64` accumulation), the oracle; the
//!   [`tensor::Reference`] backend implements [`Ops2d`] with them.
//!
//! Layout: channels last (`[H, W, C]`, or any `[..., C]` for the channel ops), weights
//! "input axes first, output channel last"; see the `tensor` crate docs.
//!
//! `no_std` + `alloc`.
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod activation;
mod ops;
pub mod reference;

pub use activation::Activation;
pub use ops::{
    AddParams, BatchNormParams, BiasActParams, ConcatParams, Conv2dParams, DepthwiseConv2dParams,
    GlobalPoolParams, GroupNormParams, LinearParams, Mlp, Ops2d, PointwiseParams, PoolKind,
    SqueezeExciteParams, UpsampleParams, conv_spatial, fold_batch_norm, mlp_hidden,
};
