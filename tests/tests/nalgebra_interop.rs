//! The `nalgebra` features of `ocam`, `voxel` and `lift`: poses, rotations, points and vectors
//! convert both ways without loss, and projecting through either type gives the same pixel
//! and the same voxel (a real OCamCalib camera).

use glam::{DAffine3, DMat3, DQuat, DVec3};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

const FISHEYE: &str = include_str!("../data/ocam/fisheye_640x480.txt");

fn camera() -> ocam::OcamModel {
    ocam::OcamModel::parse(FISHEYE).unwrap()
}

/// A random rigid pose: a rotation about a random axis and a translation.
fn pose() -> impl Strategy<Value = DAffine3> {
    (
        prop::array::uniform3(-1.0f64..1.0),
        -3.2f64..3.2,
        prop::array::uniform3(-5.0f64..5.0),
    )
        .prop_filter("an axis", |(a, _, _)| DVec3::from(*a).length() > 1e-3)
        .prop_map(|(axis, angle, t)| {
            let q = DQuat::from_axis_angle(DVec3::from(axis).normalize(), angle);
            DAffine3::from_rotation_translation(q, DVec3::from(t))
        })
}

fn close(a: DAffine3, b: DAffine3, tol: f64) -> bool {
    let (a, b) = (a.to_cols_array(), b.to_cols_array());
    a.iter().zip(&b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn a_quarter_turn_isometry_is_the_quarter_turn_pose() {
    // Hand case: 90 degrees about +Z, then 1 m along +X: X -> Y + (1, 0, 0).
    let iso = Isometry3::from_parts(
        Translation3::new(1.0, 0.0, 0.0),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2),
    );
    let pose = ocam::na::affine(&iso);
    let p = pose.transform_point3(DVec3::X);
    assert!((p - DVec3::new(1.0, 1.0, 0.0)).length() < 1e-15, "{p}");
    assert_eq!(
        voxel::na::affine(&iso),
        pose,
        "voxel's copy agrees with ocam's"
    );
    // A scaled or mirrored map has no isometry.
    assert!(ocam::na::isometry(&DAffine3::from_scale(DVec3::splat(1.01))).is_none());
    let mirror = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(1.0, -1.0, 1.0)));
    assert!(ocam::na::isometry(&mirror).is_none());
    assert!(ocam::na::rotation(DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0))).is_some());
}

proptest! {
    #[test]
    fn poses_round_trip_both_ways(pose in pose()) {
        let iso = ocam::na::isometry(&pose).expect("a rigid pose");
        prop_assert!(close(ocam::na::affine(&iso), pose, 1e-12));
        let back = ocam::na::isometry(&ocam::na::affine(&iso)).unwrap();
        prop_assert!((back.to_homogeneous() - iso.to_homogeneous()).abs().max() <= 1e-12);
        // The rotation alone, and points and vectors through nalgebra's conversions.
        let r = ocam::na::rotation(pose.matrix3).unwrap();
        let diff = (ocam::na::mat3(&r) - pose.matrix3).to_cols_array();
        prop_assert!(diff.iter().all(|e| e.abs() <= 1e-15));
        let p = pose.translation;
        prop_assert_eq!(DVec3::from(Point3::from(p)), p);
        prop_assert_eq!(DVec3::from(Vector3::from(p)), p);
        // The same point moved by either type lands in the same place.
        let q = DVec3::new(0.3, -1.2, 2.5);
        let by_na = iso.transform_point(&Point3::from(q));
        prop_assert!((DVec3::from(by_na) - pose.transform_point3(q)).length() <= 1e-12);
    }

    #[test]
    fn projecting_through_either_type_gives_the_same_pixel(
        x in -2.0f64..2.0, y in -2.0f64..2.0, z in -3.0f64..-0.2,
        row in 10.0f64..470.0, col in 10.0f64..630.0,
    ) {
        let cam = camera();
        let p = DVec3::new(x, y, z);
        prop_assert_eq!(cam.world2cam_point(&Point3::from(p)), cam.world2cam(p));
        prop_assert_eq!(DVec3::from(cam.cam2world_vector(row, col)), cam.cam2world(row, col));
        let er = ocam::Equirect::full_sphere(1024, 512).unwrap();
        let d = DVec3::new(x, y, z).normalize();
        prop_assert_eq!(er.pixel_of(&Vector3::from(d)), er.pixel(d).map(|uv| [uv.x, uv.y]));
    }

    #[test]
    fn a_raw_view_posed_by_an_isometry_projects_as_its_affine_twin(
        pose in pose(), x in -12.0f64..12.0, y in -12.0f64..12.0, z in -2.0f64..1.2,
    ) {
        let iso = ocam::na::isometry(&pose).unwrap();
        let by_na = lift::View::from(lift::RawView::from_isometry(camera(), &iso, None).unwrap());
        let by_glam = lift::View::from(lift::RawView::new(camera(), pose, None).unwrap());
        let p = DVec3::new(x, y, z);
        let (a, b) = (by_na.project_point(&Point3::from(p)), by_glam.project(p));
        prop_assert_eq!(a.in_fov, b.in_fov);
        match (a.uv, b.uv) {
            (Some(a), Some(b)) => prop_assert!((a - b).length() <= 1e-9, "{a} {b}"),
            (a, b) => prop_assert_eq!(a.is_some(), b.is_some()),
        }
        let lift::View::Raw(raw) = by_glam else { unreachable!() };
        let back = raw.isometry();
        prop_assert!((back.to_homogeneous() - iso.to_homogeneous()).abs().max() <= 1e-12);
    }

    #[test]
    fn grid_lookups_of_nalgebra_points_are_the_glam_ones(
        x in -13.0f64..13.0, y in -13.0f64..13.0, z in -2.5f64..1.5,
    ) {
        let grid = voxel::CartesianGrid::paper(0.4).unwrap();
        let p = DVec3::new(x, y, z);
        let ijk = grid.index_of(&Point3::from(p));
        prop_assert_eq!(ijk, grid.index(p));
        if let Some(ijk) = ijk {
            prop_assert_eq!(DVec3::from(grid.centroid_point(ijk)), grid.centroid(ijk));
        }
    }
}
