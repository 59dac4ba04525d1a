//! The seam's instruction set ([`Op`]) and its 3D and lifting ops (DWLite3D, the
//! polar-to-Cartesian gather, hierarchical AMoE-3D, the head, FLoSP lifting), with their
//! reference implementations.
//!
//! # Example
//!
//! ```
//! use decoder::{DepthwiseConv3dParams, Op};
//! use nn2d::Activation;
//! use tensor::{Backend, DType, Reference, Shape};
//! let mut b = Reference;
//! // A 3x3x3 depthwise conv, zero padding 1, over a 3 x 3 x 3 volume of 2 channels of ones.
//! let (xs, ws) = (Shape::new(&[3, 3, 3, 2])?, Shape::new(&[3, 3, 3, 2])?);
//! let x = b.upload_f32(xs, &[1.0; 54])?;
//! let w = b.upload_f32(ws, &[1.0; 54])?;
//! let p = DepthwiseConv3dParams { kernel: 3, stride: 1, padding: 1, act: Activation::Identity };
//! let op = Op::DepthwiseConv3d(p, false); // operands [x, w], no bias
//! let (shape, dtype) = op.output(&[(xs, DType::F32), (ws, DType::F32)])?;
//! let mut out = b.alloc(dtype, shape)?;
//! op.run(&mut b, &[&x, &w], &mut out)?;
//! let v = b.to_vec_f32(&out)?;
//! assert_eq!(v[2 * 13], 27.0); // the centre voxel sees all 27 neighbours
//! assert_eq!(v[0], 8.0); // a corner sees 8
//! // Operands that do not fit are an error before any backend code runs.
//! assert!(op.run(&mut b, &[&w, &x, &x], &mut out).is_err());
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! - [`Op`]: every op of the seam (2D, 3D and lifting) with its params and operand layout;
//!   [`Op::output`] is the only shape and dtype check, [`Op::run`] the one dispatch onto a
//!   [`Seam`] backend (the three op traits), handing it [`tensor::Checked`] params.
//! - [`Ops3d`]: the 3D op trait (extends [`tensor::Backend`]): depthwise conv3d (stride 1 and
//!   2; alone, or fused with the pointwise conv and residual sum after it), dense conv3d, trilinear upsampling, gather by index (`J`), CBAM channel and spatial
//!   attention, GradEnergy3D, the gate (softmax / top-k / uniform), the expert mixture, argmax
//!   to `u8`. The rank-generic channel ops (pointwise 1x1x1, norms, add, concat) are
//!   `nn2d::Ops2d`'s.
//! - [`flosp`]: FLoSP lifting and softmax scale fusion ([`flosp::LiftOps`]), alone or in one
//!   op, with their params and reference.
//! - One params struct per op, with the `output_shape` formula [`Op::output`] applies.
//! - [`reference`](mod@reference): each op as plain loops (`f64` accumulation), the oracle; the
//!   [`tensor::Reference`] backend implements [`Ops3d`] with them.
//!
//! Layout: channels last, volumes `[X, Y, Z, C]`, weights input axes first and output channel
//! last (`[K, K, K, C]` depthwise, `[K, K, K, Cin, Cout]` dense); row-major.
//!
//! `no_std` + `alloc`.
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

pub mod flosp;
mod op;
pub mod reference;

pub use op::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams,
    MAX_OPERANDS, Op, Ops3d, Routing, Seam,
};
