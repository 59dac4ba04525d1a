//! OneOcc: semantic occupancy from a single panoramic camera, as a library. [`Predictor`]
//! loads a shipped or exported model, opens a backend (`Auto`: Vulkan on a hardware GPU,
//! else the CPU backend) and turns a robot's images into labelled voxel grids.
//!
//! # Example
//!
//! ```
//! use oneocc::{Backend, Predictor};
//! // The shipped H3O model: full-sphere 2:1 equirectangular panoramas (feature
//! // `shipped-models`, on by default). A PAL robot opens `tiny-quadocc` with its
//! // calibration file and calls `predict_raw` on the raw annulus instead.
//! let mut predictor = Predictor::new("tiny", Backend::Cpu, None, None)?;
//! let panorama = image::RgbImage::from_pixel(1024, 512, image::Rgb([120, 120, 110]));
//! let prediction = predictor.predict_er(&panorama, "grey.png", true)?;
//! let grid = predictor.grid();
//! assert_eq!(prediction.labels.dims(), grid.dims); // [X, Y, Z] = [64, 64, 8]
//! assert_eq!((grid.min[0], grid.max[2], grid.voxel_size), (-12.8, 1.2, 0.4));
//! let probs = prediction.probabilities.expect("asked for");
//! let first_voxel: f32 = probs[..grid.classes.len()].iter().sum();
//! assert!((first_voxel - 1.0).abs() < 1e-5); // a softmax per voxel
//! assert!(prediction.times.total > 0.0); // the paper's Table 10 stages, ms
//! # Ok::<(), anyhow::Error>(())
//! ```
//!
//! # Conventions
//! The grid frame is X forward, Y left, Z up (metres, origin at the camera centre); volumes
//! are `[X, Y, Z]` in C order; ER panoramas put forward at the centre column and azimuth
//! growing to the right; raw frames are the calibration's image size (OCamCalib's
//! `calib_results.txt`, pixel centres at integer `[row, col]`). [`GridInfo`] carries the
//! grid's bounds, voxel size, class names and frame id with every prediction.
//!
//! # Features
//! - `shipped-models` (default): the `tiny` and `tiny-quadocc` models embedded (about 2 MB);
//!   without it, [`Predictor::new`] takes model folders only.
//! - `cli` (default): the `oneocc` command-line tool's argument types (clap).

pub mod infer;
mod pipeline;
pub mod ros;
pub mod strip;

pub use infer::BackendArg as Backend;
pub use model::StageTimes;
pub use pipeline::{DEFAULT_FRAME_ID, GridInfo, Prediction, Predictor};
