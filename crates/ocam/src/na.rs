//! nalgebra interop (feature `nalgebra`): the poses, rotations, points and vectors a robotics
//! stack holds as nalgebra types, to and from the `glam` types of this crate, and the camera
//! models' projections taking them directly. Points and vectors convert with nalgebra's own
//! `From` impls (`convert-glam030`); a pose `T_a<-b` is an `Isometry3<f64>` on the nalgebra
//! side and a [`DAffine3`] here.

use glam::{DAffine3, DMat3, DVec3};
pub use nalgebra;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};

use crate::{Equirect, OcamModel};

/// How far from orthonormal (largest entry of `R^T R - I`) a rotation block may be.
pub const ROTATION_TOLERANCE: f64 = 1e-9;

/// The rotation `m` if it is one (orthonormal within [`ROTATION_TOLERANCE`], determinant +1).
pub fn rotation(m: DMat3) -> Option<Rotation3<f64>> {
    let off = (m.transpose() * m - DMat3::IDENTITY).to_cols_array();
    let rigid =
        m.is_finite() && off.iter().all(|e| e.abs() <= ROTATION_TOLERANCE) && m.determinant() > 0.0;
    rigid.then(|| Rotation3::from_matrix_unchecked(Matrix3::from(m)))
}

/// The rotation matrix of `r`.
pub fn mat3(r: &Rotation3<f64>) -> DMat3 {
    DMat3::from(*r.matrix())
}

/// The rigid pose `pose` as an isometry (`None` where its 3x3 block is not a rotation: a
/// scaled or mirrored affine map has no isometry).
pub fn isometry(pose: &DAffine3) -> Option<Isometry3<f64>> {
    let r = rotation(pose.matrix3)?;
    let t = Translation3::from(Vector3::from(pose.translation));
    Some(Isometry3::from_parts(
        t,
        UnitQuaternion::from_rotation_matrix(&r),
    ))
}

/// The isometry `iso` as an affine pose: `p -> R p + t`.
pub fn affine(iso: &Isometry3<f64>) -> DAffine3 {
    DAffine3 {
        matrix3: DMat3::from(*iso.rotation.to_rotation_matrix().matrix()),
        translation: DVec3::from(iso.translation.vector),
    }
}

impl OcamModel {
    /// [`OcamModel::world2cam`] of a point in the OCam camera frame.
    ///
    /// Feature `nalgebra`.
    pub fn world2cam_point(&self, p: &Point3<f64>) -> [f64; 2] {
        self.world2cam(DVec3::from(*p))
    }

    /// [`OcamModel::cam2world`] as an nalgebra unit vector.
    ///
    /// Feature `nalgebra`.
    pub fn cam2world_vector(&self, row: f64, col: f64) -> Vector3<f64> {
        Vector3::from(self.cam2world(row, col))
    }
}

impl Equirect {
    /// [`Equirect::pixel`] of a grid-frame direction.
    ///
    /// Feature `nalgebra`.
    pub fn pixel_of(&self, dir: &Vector3<f64>) -> Option<[f64; 2]> {
        self.pixel(DVec3::from(*dir)).map(|uv| [uv.x, uv.y])
    }
}
