//! The camera-centred cylindrical (polar) grid and the cross-grid index `J`.

use alloc::vec::Vec;
use core::f64::consts::{PI, TAU};

use glam::DVec3;

use crate::grid::{CartesianGrid, GridError};
use crate::math::{atan2, floor, sin_cos, sqrt};

/// A cylindrical grid `(rho, phi, z)` around the grid-frame Z axis: `rho in [0, rho_max)`,
/// `phi = atan2(y, x) in [-pi, pi)`, `z in [z_min, z_max)`, with `[N_rho, N_phi, N_z]` equal
/// bins. Voxel `(r, a, k) = floor((rho / d_rho, (phi + pi) / d_phi, (z - z_min) / d_z))`,
/// centroid at the bin centres; linear index `(r N_phi + a) N_z + k` (C order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CylindricalGrid {
    rho_max: f64,
    z_min: f64,
    z_max: f64,
    dims: [usize; 3],
}

impl CylindricalGrid {
    /// A grid of `dims = [N_rho, N_phi, N_z]` bins over `rho < rho_max`, `z_min <= z < z_max`.
    pub fn new(rho_max: f64, z_range: [f64; 2], dims: [usize; 3]) -> Result<Self, GridError> {
        let [z_min, z_max] = z_range;
        if !(rho_max.is_finite() && z_min.is_finite() && z_max.is_finite()) {
            return Err(GridError::NonFinite);
        }
        if rho_max <= 0.0 || dims.contains(&0) {
            return Err(GridError::BadPolar);
        }
        let voxels = dims.iter().map(|&n| n as f64).product::<f64>();
        if voxels > crate::grid::MAX_VOXELS as f64 {
            return Err(GridError::TooManyVoxels(voxels));
        }
        if z_min >= z_max {
            return Err(GridError::EmptyBounds);
        }
        Ok(Self {
            rho_max,
            z_min,
            z_max,
            dims,
        })
    }

    /// The paper's default for a Cartesian grid: `32 x 128` (rho, phi) bins with
    /// `rho_max = max(|x|, |y| bound) * sqrt(2)` (12.8 sqrt 2 for the paper's bounds, so the
    /// whole square footprint is covered) and exactly the Cartesian z bins.
    pub fn for_cartesian(cart: &CartesianGrid) -> Result<Self, GridError> {
        let half = cart.xy_half_extent();
        let nz = cart.dims()[2];
        let z_min = cart.min().z;
        Self::new(
            half * sqrt(2.0),
            [z_min, z_min + nz as f64 * cart.voxel_size()],
            [32, 128, nz],
        )
    }

    /// `[N_rho, N_phi, N_z]`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    /// Number of voxels.
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }
    /// Never true.
    pub fn is_empty(&self) -> bool {
        false
    }
    /// Outer radius, metres.
    pub fn rho_max(&self) -> f64 {
        self.rho_max
    }
    /// `[z_min, z_max]`, metres.
    pub fn z_range(&self) -> [f64; 2] {
        [self.z_min, self.z_max]
    }
    /// Bin sizes `[d_rho (m), d_phi (rad), d_z (m)]`.
    pub fn steps(&self) -> [f64; 3] {
        [
            self.rho_max / self.dims[0] as f64,
            TAU / self.dims[1] as f64,
            (self.z_max - self.z_min) / self.dims[2] as f64,
        ]
    }

    /// Level `l`: every bin count halved `l` times over the same ranges.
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
            ..*self
        })
    }

    /// Voxel holding `p`, `None` outside.
    #[inline]
    pub fn index(&self, p: DVec3) -> Option<[usize; 3]> {
        let [dr, dp, dz] = self.steps();
        let rho = sqrt(p.x * p.x + p.y * p.y);
        let mut phi = atan2(p.y, p.x);
        if phi >= PI {
            phi -= TAU;
        }
        let r = floor(rho / dr);
        let k = floor((p.z - self.z_min) / dz);
        if !(r >= 0.0 && r < self.dims[0] as f64 && k >= 0.0 && k < self.dims[2] as f64) {
            return None;
        }
        // Rounding can put phi = pi - tiny at bin N_phi; it belongs to the last bin.
        let a = (floor((phi + PI) / dp) as usize).min(self.dims[1] - 1);
        Some([r as usize, a, k as usize])
    }

    /// Centroid (grid frame) of voxel `[r, a, k]`: `(rho_c cos phi_c, rho_c sin phi_c, z_c)`.
    #[inline]
    pub fn centroid(&self, [r, a, k]: [usize; 3]) -> DVec3 {
        let [dr, dp, dz] = self.steps();
        let rho = (r as f64 + 0.5) * dr;
        let (s, c) = sin_cos(-PI + (a as f64 + 0.5) * dp);
        DVec3::new(rho * c, rho * s, self.z_min + (k as f64 + 0.5) * dz)
    }

    /// C-order linear index.
    #[inline]
    pub fn linear(&self, [r, a, k]: [usize; 3]) -> usize {
        (r * self.dims[1] + a) * self.dims[2] + k
    }

    /// Inverse of [`CylindricalGrid::linear`].
    #[inline]
    pub fn unlinear(&self, n: usize) -> [usize; 3] {
        let [_, na, nz] = self.dims;
        [n / (na * nz), (n / nz) % na, n % nz]
    }

    /// All centroids in linear-index order (one `sin_cos` per azimuth bin, not per voxel).
    pub fn centroids(&self) -> Vec<DVec3> {
        let [nr, na, nz] = self.dims;
        let [dr, dp, dz] = self.steps();
        let rays: Vec<(f64, f64)> = (0..na)
            .map(|a| sin_cos(-PI + (a as f64 + 0.5) * dp))
            .collect();
        let mut out = Vec::with_capacity(self.len());
        for r in 0..nr {
            let rho = (r as f64 + 0.5) * dr;
            for &(s, c) in &rays {
                out.extend(
                    (0..nz)
                        .map(|k| DVec3::new(rho * c, rho * s, self.z_min + (k as f64 + 0.5) * dz)),
                );
            }
        }
        out
    }

    /// The cross-grid index `J` from `cart` to this grid: for every Cartesian voxel (linear
    /// order) the polar voxel that holds its centroid.
    pub fn cross_index(&self, cart: &CartesianGrid) -> CrossIndex {
        let map = (0..cart.len())
            .map(|n| {
                self.index(cart.centroid(cart.unlinear(n)))
                    .map_or(CrossIndex::NONE, |v| self.linear(v) as u32)
            })
            .collect();
        CrossIndex {
            cart_dims: cart.dims(),
            polar_dims: self.dims,
            map,
        }
    }

    /// `J` for levels `0..levels` of both grids (level `l` of `cart` to level `l` of this grid).
    pub fn cross_indices(
        &self,
        cart: &CartesianGrid,
        levels: u32,
    ) -> Result<Vec<CrossIndex>, GridError> {
        (0..levels)
            .map(|l| Ok(self.level(l)?.cross_index(&cart.level(l)?)))
            .collect()
    }
}

/// The cross-grid index `J`: Cartesian voxel (linear index) -> polar voxel (linear index).
#[derive(Clone, Debug, PartialEq)]
pub struct CrossIndex {
    cart_dims: [usize; 3],
    polar_dims: [usize; 3],
    map: Vec<u32>,
}

impl CrossIndex {
    /// Marks a Cartesian voxel whose centroid lies outside the polar grid.
    pub const NONE: u32 = u32::MAX;

    /// Polar voxel of Cartesian voxel `n`, `None` outside the polar grid.
    #[inline]
    pub fn get(&self, n: usize) -> Option<usize> {
        self.map
            .get(n)
            .copied()
            .filter(|&v| v != Self::NONE)
            .map(|v| v as usize)
    }
    /// The raw map (`NONE` for none), one entry per Cartesian voxel: what a gather kernel reads.
    pub fn as_slice(&self) -> &[u32] {
        &self.map
    }
    /// Cartesian dimensions.
    pub fn cart_dims(&self) -> [usize; 3] {
        self.cart_dims
    }
    /// Polar dimensions.
    pub fn polar_dims(&self) -> [usize; 3] {
        self.polar_dims
    }
}
