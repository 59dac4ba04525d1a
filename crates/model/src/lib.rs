//! The OneOcc network (`docs/network.md`, SPEC section 5): its configuration, the projection
//! tables of a camera set-up, safetensors weights, and the graph, written once against the
//! backend seam (`B: nn2d::Ops2d + decoder::Ops3d + lift::flosp::LiftOps`) so it runs on the
//! reference oracle, the CPU backend and the Vulkan backend alike.
//!
//! - [`ModelConfig`]: the JSON schema shared with the PyTorch reference; presets `tiny`,
//!   `paper-h3o`, `paper-quadocc`.
//! - [`Tables`]: sample positions, FoV masks and cross-grid indices, and their safetensors
//!   file (`oneocc tables`).
//! - [`Weights`]: the expected `state_dict` keys ([`expected_tensors`]), loading with one error
//!   listing every misfit, BatchNorm folding; [`Weights::random`] for benchmarks.
//! - [`Network`]: the graph on any backend ([`NetBackend`]), assembled once; `run`,
//!   `run_traced` (golden stages), `run_timed` (Table 10 breakdown, [`StageTimes`]).
//! - [`ParamCounts`]: parameters per part (the paper's Tables 8-9).
//! - [`golden`]: parity with the PyTorch reference's golden tensors on any backend.
//!
//! # Conventions (SPEC section 2)
//! Grid frame X forward, Y left, Z up; metres, radians; tensors channels last (`[H, W, C]`,
//! `[X, Y, Z, C]`, `tensor` crate docs); PyTorch weights are converted at load.

mod config;
mod error;
pub mod golden;
mod graph;
mod network;
mod params;
mod tables;
mod weights;

pub use config::{
    AmoeConfig, BlockSpec, Classes, EncoderConfig, ErConfig, Exposure, Fusion, GateKind,
    GridConfig, GridName, GridType, MAX_CONFIG_BYTES, MAX_SCALE, ModelConfig, PolarConfig,
    ProjectionKind, RawConfig, RawMount, SamplingKind, StageConfig, Taps, ViewName, limits,
};
pub use error::{Error, Result};
pub use graph::NetBackend;
pub use network::{
    AUTO_EXPOSURE_GAIN_RANGE, AUTO_EXPOSURE_TARGET, IMAGENET_MEAN, IMAGENET_STD, Network,
    StageTimes, Trace, Workspace, exposure_gain, normalise_rgb,
};
pub use params::ParamCounts;
pub use tables::{RawCamera, Tables, ViewTables};
pub use weights::{BN_EPS, MAX_WEIGHTS_HEADER_BYTES, Part, TensorSpec, Weights, expected_tensors};
