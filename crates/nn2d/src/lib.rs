//! 2D network ops of the backend seam, and the channel ops every rank shares, with their
//! reference implementations.
//!
//! # Example
//!
//! ```
//! use nn2d::{Activation, PointwiseParams, reference};
//! use tensor::Shape;
//! // A 1x1 conv of a 2 x 2 map with 3 channels to 2: out[n, o] = sum_c x[n, c] w[c, o].
//! let p = PointwiseParams { act: Activation::Identity };
//! let out_shape = p.output_shape(Shape::new(&[2, 2, 3])?, Shape::new(&[3, 2])?, None)?;
//! assert_eq!(out_shape.dims(), &[2, 2, 2]);
//! let w = [0.5, 1.0, 0.5, 1.0, 0.5, 1.0];
//! let mut out = [0.0; 8];
//! reference::matmul_bias_act(&[1.0; 12], 3, &w, 2, None, p.act, &mut out);
//! assert_eq!(out[..2], [1.5, 3.0]);
//! // Too few weight rows for 3 input channels: refused by the shape rule.
//! assert!(p.output_shape(Shape::new(&[2, 2, 3])?, Shape::new(&[2, 2])?, None).is_err());
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! - [`Ops2d`]: the op trait (extends [`tensor::Backend`]): conv2d (dense and depthwise),
//!   pointwise 1x1 / 1x1x1 as GEMM, the expand conv fused with the depthwise conv after it,
//!   linear, bias + activation, folded BatchNorm, GroupNorm,
//!   squeeze-excite (alone, or fused with the projection and residual sum after it), a whole
//!   MBConv block after its input (expand, depthwise, squeeze-excite, projection, residual), global
//!   average / max pooling, bilinear upsampling, concat, a conv of a concatenation, add. A backend
//!   implements it; callers run the ops through the seam's instruction set (`decoder::Op`,
//!   which checks the operands once and hands the backend [`tensor::Checked`] params).
//! - One params struct per op; its `output_shape` is the op's shape rule (the formula and
//!   every operand check), so a graph allocates its outputs once.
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
    AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams, ConcatParams,
    Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, Mlp, Ops2d, PointwiseParams, PoolKind,
    SqueezeExciteParams, SqueezeExciteProjectParams, UpsampleParams, conv_spatial, expand_slices,
    fold_batch_norm, mlp_hidden,
};
