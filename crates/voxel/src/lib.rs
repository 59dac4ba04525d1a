//! Voxel geometry for panoramic semantic occupancy: the Cartesian grid and the camera-centred
//! cylindrical (polar) grid with their multi-level views and the cross-grid index `J`, `u8`
//! label volumes with strict `.npy` I/O, the ground-truth voxel operations of the OneOcc
//! supplementary (Sec. 4.5-4.6, 5.3-5.5), the occupancy metrics (MonoScene definitions), and
//! the temporal aggregation of predicted probabilities by pose ([`temporal`]).
//!
//! `no_std` + `alloc`; the `std` feature adds file reading and writing.
//!
//! # Conventions (SPEC section 2)
//! - Grid frame X forward, Y left, Z up, origin at the camera centre; metres; `f64` geometry.
//! - Cartesian voxel `(i, j, k) = floor((p - min) / d)` (supplementary Eq. 16), centroid
//!   `min + d (index + 0.5)`, `N = floor((max - min) / d)` per axis.
//! - Cylindrical voxel over `rho in [0, rho_max]`, `phi = atan2(y, x) in [-pi, pi)`, and the
//!   Cartesian z bins; equal steps in each.
//! - Volumes are `u8 [Nx, Ny, Nz]` in C order (k fastest): 0 empty, 255 unknown, 1..=C classes.
#![no_std]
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
pub mod npy;
pub mod temporal;
mod volume;

pub use classes::{ClassSet, H3O, QUADOCC};
pub use cylinder::{CrossIndex, CylindricalGrid};
pub use grid::{CartesianGrid, GridError, MAX_VOXELS};
pub use volume::{EMPTY, LabelVolume, UNKNOWN};
