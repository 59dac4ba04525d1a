//! The OneOcc network (the OneOcc paper's network): its configuration, the projection
//! tables of a camera set-up, safetensors weights, and the graph, a list of the seam's
//! instructions (`decoder::Op`) run on any [`Seam`] backend, so it runs on the reference
//! oracle, the CPU backend and the Vulkan backend alike.
//!
//! # Example
//!
//! ```
//! use model::{ModelConfig, Network, ParamCounts, Tables, Weights};
//! // The `tiny` preset with seeded random weights on the CPU backend (a trained model loads
//! // with `Weights::load(path, &config)`).
//! let config = ModelConfig::preset("tiny")?;
//! let weights = Weights::random(&config, 7);
//! let tables = Tables::build(&config, None)?; // an ER-only model needs no calibration
//! let mut net = Network::new(cpu::Cpu::new()?, &config, &weights, &tables)?;
//! // The input: the normalised RGB panorama, [H, W, 3] channels last.
//! let (w, h) = (config.er.width as usize, config.er.height as usize);
//! let labels = net.run(&vec![0.1; h * w * 3], None)?;
//! assert_eq!(labels.len(), 64 * 64 * 8); // the grid [X, Y, Z], C order
//! assert!(labels.iter().all(|&c| usize::from(c) <= config.n_classes()));
//! assert!(ParamCounts::of(&config).head > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! - [`ModelConfig`]: the JSON schema shared with the PyTorch reference; presets `tiny`,
//!   `paper-h3o`, `paper-quadocc`.
//! - [`Tables`]: sample positions, FoV masks and cross-grid indices, and their safetensors
//!   file (`oneocc tables`).
//! - [`Weights`]: the expected `state_dict` keys ([`expected_tensors`]), loading with one error
//!   listing every misfit, BatchNorm folding; [`Weights::random`] for benchmarks.
//! - [`Network`]: the graph on any backend ([`Seam`]), assembled once; `run`,
//!   `run_traced` (golden stages), `run_timed` (Table 10 breakdown, [`StageTimes`]).
//! - [`ParamCounts`]: parameters per part (the paper's Tables 8-9).
//! - [`golden`]: parity with the PyTorch reference's golden tensors on any backend.
//!
//! # Conventions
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
pub use decoder::Seam;
pub use error::{Error, Result};
pub use network::{
    AUTO_EXPOSURE_GAIN_RANGE, AUTO_EXPOSURE_TARGET, IMAGENET_MEAN, IMAGENET_STD, Network, OpTime,
    StageTimes, Trace, Work, Workspace, exposure_gain, normalise_rgb,
};
pub use params::ParamCounts;
pub use tables::{RawCamera, Tables, ViewTables};
pub use weights::{BN_EPS, MAX_WEIGHTS_HEADER_BYTES, Part, TensorSpec, Weights, expected_tensors};
