//! nalgebra interop (feature `nalgebra`): grid lookups taking nalgebra points, and a frame's
//! pose `T_world<-grid` given as an `Isometry3<f64>` for the temporal aggregation. Points and
//! vectors convert with nalgebra's own `From` impls (`convert-glam030`).

use glam::{DAffine3, DMat3, DVec3};
pub use nalgebra;
use nalgebra::{Isometry3, Point3};

use crate::CartesianGrid;

/// The isometry `iso` as the affine pose [`crate::temporal::PosedProbabilities`] takes:
/// `p -> R p + t`.
pub fn affine(iso: &Isometry3<f64>) -> DAffine3 {
    DAffine3 {
        matrix3: DMat3::from(*iso.rotation.to_rotation_matrix().matrix()),
        translation: DVec3::from(iso.translation.vector),
    }
}

impl CartesianGrid {
    /// [`CartesianGrid::index`] of a grid-frame point.
    ///
    /// Feature `nalgebra`.
    pub fn index_of(&self, p: &Point3<f64>) -> Option<[usize; 3]> {
        self.index(DVec3::from(*p))
    }

    /// [`CartesianGrid::centroid`] as an nalgebra point.
    ///
    /// Feature `nalgebra`.
    pub fn centroid_point(&self, ijk: [usize; 3]) -> Point3<f64> {
        Point3::from(self.centroid(ijk))
    }
}
