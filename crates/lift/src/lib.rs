//! Lifting geometry: where every voxel centroid lands in each camera view.
//!
//! # Example
//!
//! ```
//! // Where the centroids of a coarse grid land in a 64 x 32 full-sphere panorama, per
//! // feature scale 4 and 8 (index space of `grid_sample(align_corners=False)`).
//! let er = ocam::Equirect::full_sphere(64, 32)?;
//! let view = lift::View::from(lift::ErView::new(er));
//! let grid = voxel::CartesianGrid::paper(1.6)?;
//! let levels = lift::for_levels(&grid, 1, &view, &[4, 8])?;
//! let table = &levels[0].table;
//! assert_eq!(table.positions().len(), grid.len());
//! assert!(table.visible() > 0);
//! # Ok::<(), Box<dyn core::error::Error>>(())
//! ```
//!
//! - [`View`]: the equirectangular panorama ([`ErView`], camera at the grid origin) or the raw
//!   OCam/Taylor image ([`RawView`], posed by `T_grid<-cam`, optional PAL annulus); each gives
//!   a point's continuous image position and FoV test.
//! - [`ProjectionTable`]: positions and FoV mask of a list of points or a grid level's
//!   centroids ([`VoxelGrid`]: Cartesian and cylindrical), the index-space sample positions of
//!   each feature scale ([`feature_index`]), forward-centred FoV crops
//!   ([`ProjectionTable::crop_fov`]); [`for_levels`] builds a grid's levels at several scales.
//! - [`CalibrationNoise`]: the supplementary's calibration-noise protocol (Sec. 1.6),
//!   deterministic per `(seed, frame id)` ([`SplitMix64`]).
//!
//! `no_std` + `alloc`; `std` builds tables on all cores.
//!
//! # Conventions
//! - Grid frame X forward, Y left, Z up; metres, radians; geometry in `f64`.
//! - Continuous image coordinates `(u, v)`: `u` along the columns, pixel `(c, r)` covers
//!   `[c, c+1) x [r, r+1)`; OCam `[row, col] = [v - 0.5, u - 0.5]`. Nothing is rounded.
//! - A feature map of `h x w` covering an `H x W` image (scale `s = H / h`) samples point
//!   `(u, v)` at index space `(u / s - 0.5, v / s - 0.5)` (`grid_sample`,
//!   `align_corners=False`); the GDC offset is added by the lifting op (`decoder::flosp`,
//!   which reads these positions).
//! - Voxels outside a view's FoV mask lift to zeros.
#![no_std]
#![warn(missing_docs)]

extern crate alloc;
#[cfg(feature = "std")]
extern crate std;

mod error;
mod math;
#[cfg(feature = "nalgebra")]
#[cfg_attr(docsrs, doc(cfg(feature = "nalgebra")))]
mod na;
mod noise;
mod tables;
mod view;

pub use error::LiftError;
pub use noise::{CalibrationNoise, EXTRINSIC_STREAM, INTRINSIC_STREAM, NoiseMode, SplitMix64};
pub use tables::{
    FEATURE_SCALES, LevelTables, ProjectionTable, ScaleSamples, VoxelGrid, feature_index,
    for_levels,
};
pub use view::{ErView, Projection, RawView, View};
