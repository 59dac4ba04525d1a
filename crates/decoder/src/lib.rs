//! The 3D ops of the backend seam (DWLite3D, the polar-to-Cartesian gather, hierarchical
//! AMoE-3D and the head), with their reference implementations.
//!
//! # Example
//!
//! ```
//! use decoder::{DepthwiseConv3dParams, Ops3d};
//! use nn2d::Activation;
//! use tensor::{Backend, DType, Reference, Shape};
//! let mut b = Reference;
//! // A 3x3x3 depthwise conv, zero padding 1, over a 3 x 3 x 3 volume of 2 channels of ones.
//! let (xs, ws) = (Shape::new(&[3, 3, 3, 2])?, Shape::new(&[3, 3, 3, 2])?);
//! let x = b.upload_f32(xs, &[1.0; 54])?;
//! let w = b.upload_f32(ws, &[1.0; 54])?;
//! let p = DepthwiseConv3dParams { kernel: 3, stride: 1, padding: 1, act: Activation::Identity };
//! let mut out = b.alloc(DType::F32, p.output_shape(xs, ws, None)?)?;
//! b.depthwise_conv3d(&x, &w, None, &mut out, &p)?;
//! let v = b.to_vec_f32(&out)?;
//! assert_eq!(v[2 * 13], 27.0); // the centre voxel sees all 27 neighbours
//! assert_eq!(v[0], 8.0); // a corner sees 8
//! # Ok::<(), tensor::BackendError>(())
//! ```
//!
//! - [`Ops3d`]: the op trait (extends [`tensor::Backend`]): depthwise conv3d (stride 1 and 2),
//!   dense conv3d, trilinear upsampling, gather by index (`J`), CBAM channel and spatial
//!   attention, GradEnergy3D, the gate (softmax / top-k / uniform), the expert mixture, argmax
//!   to `u8`. The rank-generic channel ops (pointwise 1x1x1, norms, add, concat) are
//!   `nn2d::Ops2d`'s.
//! - One params struct per op, with the `output_shape` that checks the operands.
//! - [`reference`](mod@reference): each op as plain loops (`f64` accumulation), the oracle; the
//!   [`tensor::Reference`] backend implements [`Ops3d`] with them.
//!
//! Layout: channels last, volumes `[X, Y, Z, C]`; see the `tensor` crate docs.
//!
//! `no_std` + `alloc`.
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod ops;
pub mod reference;

pub use ops::{
    ArgmaxParams, CbamChannelParams, CbamSpatialParams, Conv3dParams, DepthwiseConv3dParams,
    ExpertMixtureParams, GateParams, GatherParams, GradEnergyParams, Ops3d, Routing,
};
