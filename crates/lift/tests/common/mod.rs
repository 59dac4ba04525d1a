//! Shared test views.
#![allow(dead_code, missing_docs)]

use std::sync::OnceLock;

use lift::{ErView, RawView, View};
use ocam::glam::{DAffine3, DVec3};
use ocam::{Equirect, OcamModel, SyntheticPal, SyntheticPalParams, mount_forward, ypr_rotation};

/// A small synthetic PAL (512 x 512, -50..+10 deg, radii 80 and 240 px), built once.
pub fn pal() -> &'static SyntheticPal {
    static PAL: OnceLock<SyntheticPal> = OnceLock::new();
    PAL.get_or_init(|| {
        SyntheticPal::new(SyntheticPalParams {
            width: 512,
            height: 512,
            r_inner: 80.0,
            r_outer: 240.0,
            ..SyntheticPalParams::default()
        })
        .expect("PAL")
    })
}

/// The real 640 x 480 fisheye calibration of the workspace's test data.
pub fn fisheye() -> OcamModel {
    OcamModel::parse(include_str!(
        "../../../../tests/data/ocam/fisheye_640x480.txt"
    ))
    .expect("fisheye calibration")
}

/// The PAL tilted and offset from the grid origin.
pub fn posed_pal_view() -> (RawView, DAffine3) {
    let p = pal();
    let pose = DAffine3::from_mat3_translation(
        ypr_rotation(0.3, 0.05, -0.04) * p.rotation,
        DVec3::new(0.2, -0.1, 0.5),
    );
    let annulus = Some([p.params.r_inner, p.params.r_outer]);
    (
        RawView::new(p.model.clone(), pose, annulus).expect("pose"),
        pose,
    )
}

/// The fisheye looking forward, yawed left and offset.
pub fn posed_fisheye_view() -> (RawView, DAffine3) {
    let pose = DAffine3::from_mat3_translation(
        ypr_rotation(0.4, -0.1, 0.0) * mount_forward(),
        DVec3::new(0.3, 0.1, -0.2),
    );
    (RawView::new(fisheye(), pose, None).expect("pose"), pose)
}

pub fn er_view(er: Equirect) -> View {
    View::from(ErView::new(er))
}

/// `R^T (p - t)`: the grid point in the camera frame, computed without `DAffine3::inverse`.
pub fn to_camera(pose: DAffine3, p: DVec3) -> DVec3 {
    pose.matrix3.transpose() * (p - pose.translation)
}
