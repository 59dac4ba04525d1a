//! The Cartesian voxel grid (supplementary Eq. 16) and its levels.

use core::fmt;

use glam::DVec3;

use crate::math::floor;

/// Tolerance for `floor((max - min) / d)` so that 25.6 / 0.4 counts 64 voxels, not 63.
const COUNT_EPS: f64 = 1e-9;

/// The most voxels a grid may hold (2^26, e.g. 512 x 512 x 256; the paper's grids hold
/// 64 x 64 x 8 and 128 x 128 x 16): a bound checked before any count is turned into an
/// integer, so that `len()` never overflows and no size a file or flag states allocates more
/// than a label volume of 64 MiB.
pub const MAX_VOXELS: usize = 1 << 26;

/// A grid that cannot be built.
#[derive(Clone, Debug, PartialEq)]
pub enum GridError {
    /// A bound or size is NaN or infinite.
    NonFinite,
    /// `max <= min` on some axis.
    EmptyBounds,
    /// The voxel size is not positive.
    BadVoxelSize(f64),
    /// Some axis holds no whole voxel.
    ZeroDims,
    /// Level `l` needs every dimension divisible by `2^l`.
    LevelNotDivisible {
        /// The level asked for.
        level: u32,
        /// The level-0 dimensions.
        dims: [usize; 3],
    },
    /// A polar grid needs positive bin counts and `rho_max > 0`.
    BadPolar,
    /// More than [`MAX_VOXELS`] voxels (the count, as a float: it may not fit an integer).
    TooManyVoxels(f64),
}

impl fmt::Display for GridError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NonFinite => write!(f, "grid bounds and sizes must be finite"),
            Self::EmptyBounds => write!(f, "grid bounds must satisfy min < max on every axis"),
            Self::BadVoxelSize(d) => write!(f, "voxel size {d} must be positive"),
            Self::ZeroDims => write!(f, "the bounds hold no whole voxel on some axis"),
            Self::LevelNotDivisible { level, dims } => {
                write!(
                    f,
                    "level {level} needs dims {dims:?} divisible by {}",
                    1u64 << level
                )
            }
            Self::BadPolar => write!(f, "polar grid needs rho_max > 0 and positive bin counts"),
            Self::TooManyVoxels(n) => {
                write!(
                    f,
                    "the grid holds {n:.3e} voxels, above the limit {MAX_VOXELS}"
                )
            }
        }
    }
}

impl core::error::Error for GridError {}

/// An axis-aligned grid of cubic voxels in the grid frame.
///
/// `N = floor((max - min) / d)` voxels per axis, at most [`MAX_VOXELS`] in all; voxel `(i, j, k) = floor((p - min) / d)`
/// (Eq. 16); centroid `min + d (index + 0.5)`. Linear index `(i * Ny + j) * Nz + k` (C order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartesianGrid {
    min: DVec3,
    max: DVec3,
    voxel: f64,
    dims: [usize; 3],
}

impl CartesianGrid {
    /// A grid over `[min, max]` with cubic voxels of size `voxel` (metres).
    pub fn new(min: DVec3, max: DVec3, voxel: f64) -> Result<Self, GridError> {
        if !(min.is_finite() && max.is_finite() && voxel.is_finite()) {
            return Err(GridError::NonFinite);
        }
        if voxel <= 0.0 {
            return Err(GridError::BadVoxelSize(voxel));
        }
        if !(min.cmplt(max).all()) {
            return Err(GridError::EmptyBounds);
        }
        let count = |lo: f64, hi: f64| floor((hi - lo) / voxel + COUNT_EPS);
        let counts = [
            count(min.x, max.x),
            count(min.y, max.y),
            count(min.z, max.z),
        ];
        let voxels = counts[0] * counts[1] * counts[2];
        if voxels > MAX_VOXELS as f64 {
            return Err(GridError::TooManyVoxels(voxels));
        }
        let dims = counts.map(|n| n as usize);
        if dims.contains(&0) {
            return Err(GridError::ZeroDims);
        }
        Ok(Self {
            min,
            max,
            voxel,
            dims,
        })
    }

    /// The paper's default: x, y in [-12.8, 12.8], z in [-2.0, 1.2] m with `voxel` metres
    /// (0.4 gives 64 x 64 x 8, 0.2 gives 128 x 128 x 16).
    pub fn paper(voxel: f64) -> Result<Self, GridError> {
        Self::new(
            DVec3::new(-12.8, -12.8, -2.0),
            DVec3::new(12.8, 12.8, 1.2),
            voxel,
        )
    }

    /// Lower bounds.
    pub fn min(&self) -> DVec3 {
        self.min
    }
    /// Upper bounds as configured (the voxels cover `min + N d`, at most this).
    pub fn max(&self) -> DVec3 {
        self.max
    }
    /// Voxel edge length, metres.
    pub fn voxel_size(&self) -> f64 {
        self.voxel
    }
    /// Voxel volume `d^3`, m^3.
    pub fn voxel_volume(&self) -> f64 {
        self.voxel * self.voxel * self.voxel
    }
    /// `[Nx, Ny, Nz]`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    /// `Nx Ny Nz`.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }
    /// Never true: a grid holds at least one voxel.
    pub fn is_empty(&self) -> bool {
        false
    }

    /// Largest `|x|` or `|y|` bound: the half-width of the square XY footprint around the ego
    /// (12.8 m for the paper's bounds).
    pub fn xy_half_extent(&self) -> f64 {
        self.min
            .x
            .abs()
            .max(self.max.x.abs())
            .max(self.min.y.abs())
            .max(self.max.y.abs())
    }

    /// Level `l`: every dimension halved `l` times, voxel size doubled `l` times, same bounds
    /// (at 0.4 m: 64x64x8, 32x32x4, 16x16x2).
    pub fn level(&self, l: u32) -> Result<Self, GridError> {
        let f = 1usize.checked_shl(l).unwrap_or(0);
        if f == 0 || self.dims.iter().any(|&n| n % f != 0) {
            return Err(GridError::LevelNotDivisible {
                level: l,
                dims: self.dims,
            });
        }
        Ok(Self {
            dims: self.dims.map(|n| n / f),
            voxel: self.voxel * f as f64,
            ..*self
        })
    }

    /// Voxel holding `p` (Eq. 16), `None` outside the grid.
    #[inline]
    pub fn index(&self, p: DVec3) -> Option<[usize; 3]> {
        let q = (p - self.min) / self.voxel;
        let axis = |v: f64, n: usize| {
            let i = floor(v);
            (i >= 0.0 && i < n as f64).then_some(i as usize)
        };
        Some([
            axis(q.x, self.dims[0])?,
            axis(q.y, self.dims[1])?,
            axis(q.z, self.dims[2])?,
        ])
    }

    /// Centroid `min + d (index + 0.5)` of voxel `[i, j, k]`.
    #[inline]
    pub fn centroid(&self, [i, j, k]: [usize; 3]) -> DVec3 {
        self.min + self.voxel * (DVec3::new(i as f64, j as f64, k as f64) + 0.5)
    }

    /// C-order linear index `(i Ny + j) Nz + k`.
    #[inline]
    pub fn linear(&self, [i, j, k]: [usize; 3]) -> usize {
        (i * self.dims[1] + j) * self.dims[2] + k
    }

    /// Inverse of [`CartesianGrid::linear`].
    #[inline]
    pub fn unlinear(&self, n: usize) -> [usize; 3] {
        let [_, ny, nz] = self.dims;
        [n / (ny * nz), (n / nz) % ny, n % nz]
    }

    /// All centroids in linear-index order (nested loops: no index divisions).
    pub fn centroids(&self) -> alloc::vec::Vec<DVec3> {
        let [nx, ny, nz] = self.dims;
        let axis = |n: usize, lo: f64| (0..n).map(move |i| lo + self.voxel * (i as f64 + 0.5));
        let mut out = alloc::vec::Vec::with_capacity(self.len());
        for x in axis(nx, self.min.x) {
            for y in axis(ny, self.min.y) {
                out.extend(axis(nz, self.min.z).map(|z| DVec3::new(x, y, z)));
            }
        }
        out
    }
}
