//! The crate's one error type.

use core::fmt;

use ocam::EquirectError;
use voxel::GridError;

/// Why a view, table, crop or noise setting cannot be built.
#[derive(Clone, Debug, PartialEq)]
pub enum LiftError {
    /// A raw view's pose `T_grid<-cam` is not finite or its linear part is not a rotation.
    BadPose,
    /// An annulus `[r_inner, r_outer]` that is not `0 <= r_inner < r_outer` (finite).
    BadAnnulus([f64; 2]),
    /// A feature scale that is zero or does not divide the image size.
    BadScale {
        /// The scale `s = H / h` asked for.
        scale: u32,
        /// Image width `W`, pixels.
        width: u32,
        /// Image height `H`, pixels.
        height: u32,
    },
    /// A FoV crop asked of a table that is not of an ER view.
    NotEquirect,
    /// The ER image cannot be cropped to this FoV.
    Crop(EquirectError),
    /// The grid has no such level.
    Grid(GridError),
    /// A calibration-noise ratio `p` outside `[0, 1)` or not finite.
    BadNoiseRatio(f64),
}

impl fmt::Display for LiftError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadPose => write!(f, "camera pose must be a finite rotation plus translation"),
            Self::BadAnnulus([a, b]) => {
                write!(
                    f,
                    "annulus [{a}, {b}] px must satisfy 0 <= r_inner < r_outer"
                )
            }
            Self::BadScale {
                scale,
                width,
                height,
            } => write!(
                f,
                "feature scale {scale} must be positive and divide the {width} x {height} image"
            ),
            Self::NotEquirect => write!(f, "FoV crops apply to equirectangular views only"),
            Self::Crop(e) => write!(f, "{e}"),
            Self::Grid(e) => write!(f, "{e}"),
            Self::BadNoiseRatio(p) => {
                write!(f, "calibration-noise ratio {p} must lie in [0, 1)")
            }
        }
    }
}

impl core::error::Error for LiftError {}

impl From<EquirectError> for LiftError {
    fn from(e: EquirectError) -> Self {
        Self::Crop(e)
    }
}

impl From<GridError> for LiftError {
    fn from(e: GridError) -> Self {
        Self::Grid(e)
    }
}
