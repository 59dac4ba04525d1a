//! Voxel geometry for panoramic semantic occupancy: the Cartesian grid and the camera-centred
//! cylindrical (polar) grid with their multi-level views and the cross-grid index `J`, `u8`
//! label volumes with strict `.npy` I/O, the ground-truth voxel operations of the OneOcc
//! supplementary (Sec. 4.5-4.6, 5.3-5.5), the occupancy metrics (MonoScene definitions), and
//! the temporal aggregation of predicted probabilities by pose ([`temporal`]).
//!
//! # Example
//!
//! ```
//! use voxel::glam::DVec3;
//! // The paper's grid: x, y in [-12.8, 12.8] m, z in [-2.0, 1.2] m, 0.4 m voxels.
//! let grid = voxel::CartesianGrid::paper(0.4)?;
//! assert_eq!(grid.dims(), [64, 64, 8]);
//! let ijk = grid.index(DVec3::new(1.0, -0.3, 0.1)).expect("inside");
//! assert_eq!(ijk, [34, 31, 5]); // floor((p - min) / d)
//! // A label volume through .npy and back, then MonoScene's metrics.
//! let mut labels = voxel::LabelVolume::filled(grid.dims(), 0);
//! labels.as_mut_slice()[grid.linear(ijk)] = 1;
//! let back = voxel::npy::read_label_volume(&voxel::npy::write_label_volume(&labels))?;
//! let mut confusion = voxel::metrics::Confusion::new(3);
//! confusion.add(back.as_slice(), labels.as_slice(), None)?;
//! let scores = confusion.scores();
//! assert_eq!(scores.iou, Some(100.0));
//! // Class 2 is absent and scores 0, as in MonoScene (whose `1e-5` is in each denominator).
//! assert!((scores.miou.unwrap() - 50.0).abs() < 1e-3);
//! # Ok::<(), Box<dyn core::error::Error>>(())
//! ```
//!
//! `no_std` + `alloc`; the `std` feature adds file reading and writing, `nalgebra` the
//! lookups and pose conversion of the `na` module.
//!
//! # Conventions
//! - Grid frame X forward, Y left, Z up, origin at the camera centre; metres; `f64` geometry.
//! - Cartesian voxel `(i, j, k) = floor((p - min) / d)` (supplementary Eq. 16), centroid
//!   `min + d (index + 0.5)`, `N = floor((max - min) / d)` per axis.
//! - Cylindrical voxel over `rho in [0, rho_max]`, `phi = atan2(y, x) in [-pi, pi)`, and the
//!   Cartesian z bins; equal steps in each.
//! - Volumes are `u8 [Nx, Ny, Nz]` in C order (k fastest): 0 empty, 255 unknown, 1..=C classes.
#![no_std]
#![cfg_attr(docsrs, feature(doc_cfg))]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod classes;
mod cylinder;
mod grid;
pub mod gt;
mod math;
pub mod metrics;
#[cfg(feature = "nalgebra")]
#[cfg_attr(docsrs, doc(cfg(feature = "nalgebra")))]
pub mod na;
pub mod npy;
pub mod temporal;
mod volume;

pub use classes::{ClassSet, H3O, QUADOCC};
pub use cylinder::{CrossIndex, CylindricalGrid};
/// The `glam` this crate's API uses (`DVec3` points).
pub use glam;
pub use grid::{CartesianGrid, GridError, MAX_VOXELS};
pub use volume::{EMPTY, LabelVolume, UNKNOWN};
