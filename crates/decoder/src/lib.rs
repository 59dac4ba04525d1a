//! The 3D ops of the backend seam (DWLite3D, the polar-to-Cartesian gather, hierarchical
//! AMoE-3D and the head), with their reference implementations.
//!
//! - [`Ops3d`]: the op trait (extends [`tensor::Backend`]): depthwise conv3d (stride 1 and 2),
//!   dense conv3d, trilinear upsampling, gather by index (`J`), CBAM channel and spatial
//!   attention, GradEnergy3D, the gate (softmax / top-k / uniform), the expert mixture, argmax
//!   to `u8`. The rank-generic channel ops (pointwise 1x1x1, norms, add, concat) are
//!   `nn2d::Ops2d`'s.
//! - One params struct per op, with the `output_shape` that checks the operands.
//! - [`reference`]: each op as plain loops (`f64` accumulation), the oracle; the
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
