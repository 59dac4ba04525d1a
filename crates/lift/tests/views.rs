//! Table positions and FoV masks against `ocam` and against independent checks.

mod common;

use std::f64::consts::{FRAC_PI_2, PI};

use common::{er_view, posed_fisheye_view, posed_pal_view, to_camera};
use lift::{LiftError, ProjectionTable, RawView, View};
use ocam::glam::{DAffine3, DMat3, DVec2, DVec3};
use ocam::{Equirect, ocam_to_continuous};
use proptest::prelude::*;
use voxel::{CartesianGrid, CylindricalGrid};

/// A random Cartesian grid of at most 16 x 16 x 8 voxels somewhere around the origin.
fn small_grid() -> impl Strategy<Value = CartesianGrid> {
    (
        (-9.0..-0.5f64, -9.0..-0.5f64, -3.0..-0.1f64),
        (0.3..1.2f64),
        (1usize..=16, 1usize..=16, 1usize..=8),
    )
        .prop_map(|((x, y, z), d, (nx, ny, nz))| {
            let min = DVec3::new(x, y, z);
            let extent = DVec3::new(nx as f64, ny as f64, nz as f64) * d;
            CartesianGrid::new(min, min + extent + 1e-6, d).expect("grid")
        })
}

/// A random ER band (sometimes a full turn).
fn equirect() -> impl Strategy<Value = Equirect> {
    (
        prop_oneof![Just(None), (0.3..PI, 0.3..PI).prop_map(Some)],
        (-FRAC_PI_2..-0.05, 0.05..FRAC_PI_2),
        (8u32..400, 8u32..200),
    )
        .prop_map(|(az, (el0, el1), (w, h))| {
            let az = az.map_or([-PI, PI], |(l, r)| [-l, r]);
            Equirect::new(w, h, az, [el0, el1]).expect("equirect")
        })
}

/// Independent ER FoV test (elevation by asin, azimuth band by angle difference); `None`
/// within `tol` radians of a band edge.
fn er_in_fov(er: &Equirect, p: DVec3, tol: f64) -> Option<bool> {
    let el = (p.z / p.length()).asin();
    let az = (-p.y).atan2(p.x);
    let [e0, e1] = er.elevation_range();
    let [a0, a1] = er.azimuth_range();
    let mut edges = vec![el - e0, el - e1];
    let in_el = el >= e0 && el <= e1;
    let in_az = if er.is_full_turn() {
        true
    } else {
        edges.extend([az - a0, az - a1, az.abs() - PI]);
        az >= a0 && az <= a1
    };
    (edges.iter().all(|e| e.abs() > tol)).then_some(in_el && in_az)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn er_positions_and_mask_agree_with_ocam(grid in small_grid(), er in equirect(), level in 0u32..2) {
        let view = er_view(er);
        let Ok(table) = ProjectionTable::for_grid(&grid, level, &view) else {
            // The level does not divide this grid's dims.
            prop_assert!(grid.level(level).is_err());
            return Ok(());
        };
        let centroids = grid.level(level).unwrap().centroids();
        prop_assert_eq!(table.len(), centroids.len());
        let (w, h) = (f64::from(er.width()), f64::from(er.height()));
        for (n, p) in centroids.iter().enumerate() {
            let (uv, m) = (table.positions()[n], table.mask()[n]);
            match er.pixel(*p) {
                Some(expected) => {
                    prop_assert!(m);
                    prop_assert_eq!(uv, expected);
                }
                None => prop_assert!(!m),
            }
            // Masked positions are clipped into the image too.
            prop_assert!((0.0..=w).contains(&uv.x) && (0.0..=h).contains(&uv.y), "{uv}");
            if let Some(inside) = er_in_fov(&er, *p, 1e-9) {
                prop_assert_eq!(m, inside, "point {} at {}", p, uv);
            }
        }
    }

    #[test]
    fn raw_positions_and_mask_agree_with_ocam(grid in small_grid(), fisheye in any::<bool>()) {
        let (view, pose) = if fisheye { posed_fisheye_view() } else { posed_pal_view() };
        let model = view.model().clone();
        let pal = common::pal();
        let table = ProjectionTable::for_grid(&grid, 0, &View::from(view)).unwrap();
        let (hmax, wmax) = (f64::from(model.height()) - 0.5, f64::from(model.width()) - 0.5);
        for (n, p) in grid.centroids().iter().enumerate() {
            let (uv, m) = (table.positions()[n], table.mask()[n]);
            let q = to_camera(pose, *p);
            if model.world2cam_exact(q).is_none() {
                prop_assert!(!m);
                continue;
            }
            let rc = model.world2cam(q);
            let expected = ocam_to_continuous(rc);
            let [row, col] = rc;
            let in_rect = (-0.5..=hmax).contains(&row) && (-0.5..=wmax).contains(&col);
            let rho = model.sensor_radius(row, col);
            let in_annulus = fisheye || pal.in_annulus(row, col);
            let near_edge = [row + 0.5, row - hmax, col + 0.5, col - wmax]
                .iter()
                .chain(&if fisheye { [1.0, 1.0] } else {
                    [rho - pal.params.r_inner, rho - pal.params.r_outer]
                })
                .any(|e| e.abs() < 1e-6);
            if !near_edge {
                prop_assert_eq!(m, in_rect && in_annulus, "{} -> {:?}", p, rc);
            }
            if m {
                prop_assert!((uv - expected).length() < 1e-6, "{uv} vs {expected}");
            }
        }
    }
}

#[test]
fn straight_ahead_is_the_centre_column_and_behind_wraps() {
    let er = Equirect::full_sphere(2048, 1024).unwrap();
    let view = er_view(er);
    // Centroids on the X axis: x = -12.6 .. 12.6, y = z = 0.
    let axis = CartesianGrid::new(
        DVec3::new(-12.8, -0.2, -0.2),
        DVec3::new(12.8, 0.2, 0.2),
        0.4,
    )
    .unwrap();
    let table = ProjectionTable::for_grid(&axis, 0, &view).unwrap();
    assert_eq!(table.dims(), [64, 1, 1]);
    for (p, (uv, m)) in axis
        .centroids()
        .iter()
        .zip(table.positions().iter().zip(table.mask()))
    {
        assert!(m);
        if p.x > 0.0 {
            assert_eq!(*uv, DVec2::new(1024.0, 512.0), "{p}");
        } else {
            // Straight behind: azimuth -pi (atan2(-0, -x)), the first column's left edge.
            assert_eq!(*uv, DVec2::new(0.0, 512.0), "{p}");
        }
    }
    // Just behind, a hair to the left (azimuth -180 + e) or right (+180 - e).
    let pts = [DVec3::new(-5.0, 1e-6, 0.0), DVec3::new(-5.0, -1e-6, 0.0)];
    let t = ProjectionTable::from_points(&pts, &view);
    assert!(t.mask().iter().all(|&m| m));
    let [left, right] = [t.positions()[0], t.positions()[1]];
    assert!(left.x > 0.0 && left.x < 1e-3, "{left}");
    assert!(right.x < 2048.0 && right.x > 2048.0 - 1e-3, "{right}");
}

#[test]
fn hand_computed_er_case() {
    // 360 x 180 full sphere: one pixel per degree.
    let view = er_view(Equirect::full_sphere(360, 180).unwrap());
    let pts = [
        DVec3::new(1.0, -1.0, 0.0),                 // 45 deg right, horizon
        DVec3::new(2.0, 0.0, 2.0),                  // forward, 45 deg up
        DVec3::new(0.0, 3.0, -3.0f64.sqrt() * 3.0), // 90 deg left, 60 deg down
    ];
    let t = ProjectionTable::from_points(&pts, &view);
    let expected = [(225.0, 90.0), (180.0, 45.0), (90.0, 150.0)];
    for (uv, (u, v)) in t.positions().iter().zip(expected) {
        assert!(
            (uv.x - u).abs() < 1e-9 && (uv.y - v).abs() < 1e-9,
            "{uv} vs ({u}, {v})"
        );
    }
    assert_eq!(t.visible(), 3);
    // Forward-only band [-90, 90] x [-30, 30] deg, 180 x 60 px: the same first point is at
    // (135, 30); the other two are outside and clipped to where they left the image.
    let band = Equirect::new(
        180,
        60,
        [-FRAC_PI_2, FRAC_PI_2],
        [-30f64.to_radians(), 30f64.to_radians()],
    )
    .unwrap();
    let t = ProjectionTable::from_points(&pts, &er_view(band));
    assert_eq!(t.mask(), &[true, false, false]);
    assert!((t.positions()[0] - DVec2::new(135.0, 30.0)).length() < 1e-9);
    // 45 deg up leaves through the top: v clipped to 0, u forward.
    assert!((t.positions()[1] - DVec2::new(90.0, 0.0)).length() < 1e-9);
    // 90 deg left is the band's left edge, 60 deg down is below: (0, 60).
    assert!((t.positions()[2] - DVec2::new(0.0, 60.0)).length() < 1e-9);
}

#[test]
fn raw_points_behind_or_at_the_camera_have_no_image() {
    let (view, pose) = posed_pal_view();
    let centre = pose.translation;
    let below = centre - DVec3::Z; // the PAL looks up: straight down is behind the lens
    let up = centre + DVec3::new(3.0, 0.0, 0.3); // forward, a little up: in the annulus
    let t = ProjectionTable::from_points(&[centre, below, up], &View::from(view));
    assert_eq!(t.mask(), &[false, false, true]);
    assert_eq!(t.positions()[0], DVec2::ZERO);
    assert_eq!(t.positions()[1], DVec2::ZERO);
}

#[test]
fn cylindrical_grid_is_fully_visible_in_a_full_sphere() {
    let cart = CartesianGrid::paper(0.4).unwrap();
    let polar = CylindricalGrid::for_cartesian(&cart).unwrap();
    let view = er_view(Equirect::full_sphere(1024, 512).unwrap());
    let t = ProjectionTable::for_grid(&polar, 0, &view).unwrap();
    assert_eq!(t.dims(), [32, 128, 8]);
    assert_eq!(t.visible(), t.len());
    for (p, uv) in polar.centroids().iter().zip(t.positions()) {
        assert_eq!(
            Some(*uv),
            Equirect::full_sphere(1024, 512).unwrap().pixel(*p)
        );
    }
}

#[test]
fn bad_views_are_refused() {
    let model = common::fisheye();
    let scaled = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::splat(2.0)));
    assert_eq!(
        RawView::new(model.clone(), scaled, None),
        Err(LiftError::BadPose)
    );
    let mirrored = DAffine3::from_mat3(DMat3::from_diagonal(DVec3::new(1.0, 1.0, -1.0)));
    assert_eq!(
        RawView::new(model.clone(), mirrored, None),
        Err(LiftError::BadPose)
    );
    let nan = DAffine3::from_translation(DVec3::new(f64::NAN, 0.0, 0.0));
    assert_eq!(
        RawView::new(model.clone(), nan, None),
        Err(LiftError::BadPose)
    );
    for annulus in [[5.0, 5.0], [-1.0, 3.0], [1.0, f64::INFINITY]] {
        let e = RawView::new(model.clone(), DAffine3::IDENTITY, Some(annulus)).unwrap_err();
        assert!(matches!(e, LiftError::BadAnnulus(_)), "{e}");
        assert!(e.to_string().contains("annulus"));
    }
    let v = RawView::from_pal(common::pal());
    assert_eq!(v.annulus(), Some([80.0, 240.0]));
    assert_eq!(v.pose(), DAffine3::from_mat3(common::pal().rotation));
}
