//! Camera models for panoramic semantic occupancy: Scaramuzza's OCam/Taylor model (PAL and
//! fisheye lenses) exactly as the OCamCalib toolbox defines it, the equirectangular (ER) model,
//! a synthetic panoramic annular lens (PAL), and unwarp lookup tables with bilinear remaps.
//!
//! `no_std` + `alloc` by default-off features; `std` adds file I/O and multi-threaded batches,
//! `image` adds `image::RgbImage` helpers.
//!
//! # Conventions (SPEC section 2, written once)
//! - Units are metres and radians; all geometry is `f64`.
//! - **Grid frame**: X forward, Y left, Z up (REP-103), origin at the camera centre.
//! - **OCam pixel coordinates** are the toolbox's C convention: `[row, col]`, 0-based, the
//!   integer coordinate is the *centre* of a pixel. The SPEC's continuous image coordinates
//!   (pixel `(c, r)` covers `[c, c+1) x [r, r+1)`) are `(u, v) = (col + 0.5, row + 0.5)`;
//!   [`ocam_to_continuous`] and [`continuous_to_ocam`] convert.
//! - **OCam camera frame**: the toolbox's: x along image rows (down), y along image columns
//!   (right), z = x × y, so rays in front of the lens have negative z (`a0 < 0`).
//!   A pose `T_grid<-cam` ([`glam::DAffine3`]) places the camera in the grid frame.
//! - **ER pixel coordinates** are continuous `(u, v)` as above: `u` grows with azimuth to the
//!   right of forward, the centre column looks forward (+X), `v` grows downward (top = `el_max`).
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod atan;
mod calib;
mod equirect;
mod math;
mod model;
mod mount;
mod pal;
mod poly;
mod unwarp;

#[cfg(feature = "std")]
mod host;

pub use atan::{atan_fast, atan2_fast};
pub use calib::{CalibError, CalibErrorKind, MAX_POLY_LEN, Precision, Section as CalibSection};
#[cfg(feature = "std")]
pub use calib::{LoadError, LoadErrorSource, MAX_CALIB_BYTES};
pub use equirect::{Equirect, EquirectError};
pub use model::{InvpolFit, MAX_AFFINE_CONDITION, ModelError, OcamModel};
pub use mount::{mount_forward, mount_up, ypr_rotation};
pub use pal::{PalError, SyntheticPal, SyntheticPalParams};
pub use poly::{PolyFitError, polyfit, polyval};
pub use unwarp::{RemapError, UnwarpMap};

pub use glam;

/// OCam `[row, col]` (integer = pixel centre) to SPEC continuous `(u, v)`: `u = col + 0.5`,
/// `v = row + 0.5`.
#[inline]
pub fn ocam_to_continuous(rc: [f64; 2]) -> glam::DVec2 {
    glam::DVec2::new(rc[1] + 0.5, rc[0] + 0.5)
}

/// SPEC continuous `(u, v)` to OCam `[row, col]`: `row = v - 0.5`, `col = u - 0.5`.
#[inline]
pub fn continuous_to_ocam(uv: glam::DVec2) -> [f64; 2] {
    [uv.y - 0.5, uv.x - 0.5]
}
