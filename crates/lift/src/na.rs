//! nalgebra interop (feature `nalgebra`): a raw camera posed by an `Isometry3<f64>`
//! (`T_grid<-cam`), and projections of nalgebra points. The conversions themselves are
//! `ocam::na`'s and `voxel::na`'s.

use glam::DVec3;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use ocam::OcamModel;

use crate::{LiftError, Projection, RawView, View};

impl RawView {
    /// [`RawView::new`] with the pose `T_grid<-cam` as an isometry.
    ///
    /// Feature `nalgebra`.
    pub fn from_isometry(
        model: OcamModel,
        pose: &Isometry3<f64>,
        annulus: Option<[f64; 2]>,
    ) -> Result<Self, LiftError> {
        Self::new(model, ocam::na::affine(pose), annulus)
    }

    /// The pose `T_grid<-cam` as an isometry: its rotation block made exactly orthonormal
    /// (the nearest rotation; [`RawView::new`] accepts blocks within 1e-6 of one).
    ///
    /// Feature `nalgebra`.
    pub fn isometry(&self) -> Isometry3<f64> {
        let pose = self.pose();
        let r = Rotation3::from_matrix(&Matrix3::from(pose.matrix3));
        Isometry3::from_parts(
            Translation3::from(Vector3::from(pose.translation)),
            UnitQuaternion::from_rotation_matrix(&r),
        )
    }
}

impl View {
    /// [`View::project`] of a grid-frame point.
    ///
    /// Feature `nalgebra`.
    pub fn project_point(&self, p: &Point3<f64>) -> Projection {
        self.project(DVec3::from(*p))
    }
}
