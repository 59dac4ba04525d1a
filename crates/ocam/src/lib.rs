//! Camera models for panoramic semantic occupancy: Scaramuzza's OCam/Taylor model (PAL and
//! fisheye lenses) exactly as the OCamCalib toolbox defines it, the equirectangular (ER) model,
//! a synthetic panoramic annular lens (PAL), and unwarp lookup tables with bilinear remaps.
//!
//! # Example
//!
//! ```
//! // A real OCamCalib `calib_results.txt` (a 640 x 480 fisheye), as the toolbox writes it.
//! let text = "#polynomial coefficients for the DIRECT mapping function\n\n\
//!     5 -3.258881e+02 0.000000e+00 8.612196e-04 -3.553896e-08 6.737619e-09 \n\n\
//!     #polynomial coefficients for the inverse mapping function\n\n\
//!     11 407.216320 159.672870 -53.191585 -211.811262 -963.324864 -2189.874282 \
//!     -3125.470126 -2753.680698 -1427.890554 -398.461428 -46.187761 \n\n\
//!     #center: \"row\" and \"column\", starting from 0 (C convention)\n\n\
//!     261.744395 326.939156\n\n#affine parameters \"c\", \"d\", \"e\"\n\n\
//!     1.001968 0.001400 0.000113\n\n#image size: \"height\" and \"width\"\n\n480 640\n";
//! let cam = ocam::OcamModel::parse(text)?;
//! // Pixel [row, col] (toolbox C convention) -> ray in the OCam camera frame -> pixel.
//! let ray = cam.cam2world(200.0, 300.0);
//! let [row, col] = cam.world2cam(ray);
//! assert!((row - 200.0).abs() < 0.1 && (col - 300.0).abs() < 0.1);
//! // Continuous image coordinates (u, v) put the pixel centre at +0.5.
//! let uv = ocam::ocam_to_continuous([row, col]);
//! assert!((uv.x - 300.5).abs() < 0.1);
//!
//! // A full-sphere equirectangular panorama: the centre column looks forward (+X).
//! let er = ocam::Equirect::full_sphere(1024, 512)?;
//! let forward = er.pixel(ocam::glam::DVec3::X).expect("forward is in the band");
//! assert!((forward.x - 512.0).abs() < 1e-9 && (forward.y - 256.0).abs() < 1e-9);
//! # Ok::<(), Box<dyn core::error::Error>>(())
//! ```
//!
//! `no_std` + `alloc` by default-off features; `std` adds file I/O and multi-threaded batches,
//! `image` adds `image::RgbImage` helpers, `nalgebra` the conversions and projections of
//! the `na` module (poses as `Isometry3`, points, vectors, rotations).
//!
//! # Conventions (written once; every crate of the workspace uses them)
//! - Units are metres and radians; all geometry is `f64`.
//! - **Grid frame**: X forward, Y left, Z up (REP-103), origin at the camera centre.
//! - **OCam pixel coordinates** are the toolbox's C convention: `[row, col]`, 0-based, the
//!   integer coordinate is the *centre* of a pixel. The continuous image coordinates
//!   (pixel `(c, r)` covers `[c, c+1) x [r, r+1)`) are `(u, v) = (col + 0.5, row + 0.5)`;
//!   [`ocam_to_continuous`] and [`continuous_to_ocam`] convert.
//! - **OCam camera frame**: the toolbox's: x along image rows (down), y along image columns
//!   (right), z = x × y, so rays in front of the lens have negative z (`a0 < 0`).
//!   A pose `T_grid<-cam` ([`glam::DAffine3`]) places the camera in the grid frame.
//! - **ER pixel coordinates** are continuous `(u, v)` as above: `u` grows with azimuth to the
//!   right of forward, the centre column looks forward (+X), `v` grows downward (top = `el_max`).
#![no_std]
#![cfg_attr(docsrs, feature(doc_cfg))]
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
#[cfg(feature = "nalgebra")]
#[cfg_attr(docsrs, doc(cfg(feature = "nalgebra")))]
pub mod na;

pub use atan::{atan_fast, atan2_fast};
pub use calib::{CalibError, CalibErrorKind, MAX_POLY_LEN, Precision, Section as CalibSection};
#[cfg(feature = "std")]
#[cfg_attr(docsrs, doc(cfg(feature = "std")))]
pub use calib::{LoadError, LoadErrorSource, MAX_CALIB_BYTES};
pub use equirect::{Equirect, EquirectError};
pub use model::{InvpolFit, MAX_AFFINE_CONDITION, ModelError, OcamModel};
pub use mount::{mount_forward, mount_up, ypr_rotation};
pub use pal::{PalError, SyntheticPal, SyntheticPalParams};
pub use poly::{PolyFitError, polyfit, polyval};
pub use unwarp::{RemapError, UnwarpMap};

pub use glam;

/// OCam `[row, col]` (integer = pixel centre) to continuous `(u, v)`: `u = col + 0.5`,
/// `v = row + 0.5`.
#[inline]
pub fn ocam_to_continuous(rc: [f64; 2]) -> glam::DVec2 {
    glam::DVec2::new(rc[1] + 0.5, rc[0] + 0.5)
}

/// Continuous `(u, v)` to OCam `[row, col]`: `row = v - 0.5`, `col = u - 0.5`.
#[inline]
pub fn continuous_to_ocam(uv: glam::DVec2) -> [f64; 2] {
    [uv.y - 0.5, uv.x - 0.5]
}
