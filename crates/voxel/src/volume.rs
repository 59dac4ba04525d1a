//! `u8` label volumes `[Nx, Ny, Nz]` in C order.

use alloc::vec;
use alloc::vec::Vec;

/// Label of an empty voxel.
pub const EMPTY: u8 = 0;
/// Label of an unknown / ignored voxel (never counted by the metrics).
pub const UNKNOWN: u8 = 255;

/// A semantic occupancy volume: `u8 [Nx, Ny, Nz]`, C order (k fastest); 0 empty, 255
/// unknown, `1..=C` classes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LabelVolume {
    dims: [usize; 3],
    data: Vec<u8>,
}

impl LabelVolume {
    /// A volume of `dims` filled with `label`.
    pub fn filled(dims: [usize; 3], label: u8) -> Self {
        Self {
            dims,
            data: vec![label; dims[0] * dims[1] * dims[2]],
        }
    }

    /// Wraps `data` (C order); `None` if its length is not `Nx Ny Nz`.
    pub fn from_vec(dims: [usize; 3], data: Vec<u8>) -> Option<Self> {
        let n = dims[0].checked_mul(dims[1])?.checked_mul(dims[2])?;
        (data.len() == n).then_some(Self { dims, data })
    }

    /// `[Nx, Ny, Nz]`.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }
    /// C-order linear index `(i Ny + j) Nz + k`.
    #[inline]
    pub fn linear(&self, [i, j, k]: [usize; 3]) -> usize {
        (i * self.dims[1] + j) * self.dims[2] + k
    }
    /// Label at `[i, j, k]`, `None` outside.
    #[inline]
    pub fn get(&self, [i, j, k]: [usize; 3]) -> Option<u8> {
        let [nx, ny, nz] = self.dims;
        (i < nx && j < ny && k < nz).then(|| self.data[self.linear([i, j, k])])
    }
    /// Sets the label at `[i, j, k]`.
    ///
    /// # Panics
    /// Outside the volume.
    #[inline]
    pub fn set(&mut self, ijk: [usize; 3], label: u8) {
        assert!(
            ijk.iter().zip(&self.dims).all(|(a, n)| a < n),
            "voxel {ijk:?} outside {:?}",
            self.dims
        );
        let n = self.linear(ijk);
        self.data[n] = label;
    }
    /// The labels in C order.
    pub fn as_slice(&self) -> &[u8] {
        &self.data
    }
    /// The labels in C order, mutable.
    pub fn as_mut_slice(&mut self) -> &mut [u8] {
        &mut self.data
    }
    /// The labels, consuming the volume.
    pub fn into_vec(self) -> Vec<u8> {
        self.data
    }
}
