//! The OCam/Taylor model against the real calibrations: known values, round trips, refits,
//! Jacobians and the batch forms.

mod common;

use common::{HAND_VALUES, dist, real_models};
use glam::DVec3;
use ocam::OcamModel;
use proptest::prelude::*;

fn model(i: usize) -> OcamModel {
    real_models().swap_remove(i).1
}

#[test]
fn centre_pixel_is_the_optical_axis() {
    for (name, m) in real_models() {
        let [xc, yc] = m.centre();
        let axis = m.cam2world(xc, yc);
        assert!(
            (axis - DVec3::new(0.0, 0.0, -1.0)).length() < 1e-15,
            "{name}: {axis}"
        );
        assert_eq!(m.world2cam(DVec3::new(0.0, 0.0, -2.5)), [xc, yc], "{name}");
        assert_eq!(
            m.world2cam_exact(DVec3::new(0.0, 0.0, -1.0)),
            Some([xc, yc]),
            "{name}"
        );
    }
}

#[test]
fn hand_computed_values_of_fisheye_640x480() {
    let m = model(1);
    let mut checked = 0;
    for line in HAND_VALUES.lines().filter(|l| !l.starts_with('#')) {
        let mut it = line.split_whitespace();
        let kind = it.next().unwrap();
        let v: Vec<f64> = it.map(|t| t.parse().unwrap()).collect();
        match kind {
            "cam2world" => {
                let ray = m.cam2world(v[0], v[1]);
                let want = DVec3::new(v[2], v[3], v[4]);
                assert!((ray - want).length() < 1e-14, "{line}: {ray}");
            }
            "world2cam" => {
                let px = m.world2cam(DVec3::new(v[0], v[1], v[2]));
                assert!(dist(px, [v[3], v[4]]) < 1e-10, "{line}: {px:?}");
            }
            _ => panic!("unknown kind {kind}"),
        }
        checked += 1;
    }
    assert_eq!(checked, 11);
}

#[test]
fn valid_radius_is_the_toolbox_fitting_radius() {
    // These fisheye lenses are monotonic over the whole image, so the valid radius is the
    // radius of the last angle on the toolbox's 0.01 rad grid (from -pi/2) whose radius is
    // below half the image diagonal.
    for (name, m) in real_models() {
        let half_diagonal = 0.5 * f64::from(m.width()).hypot(f64::from(m.height()));
        let r = m.valid_radius();
        assert!(
            r < half_diagonal && r > half_diagonal - 3.0,
            "{name}: {r} vs {half_diagonal}"
        );
        let steps = (m.theta_of_radius(r) + std::f64::consts::FRAC_PI_2) / 0.01;
        assert!((steps - steps.round()).abs() < 1e-9, "{name}: {steps}");
        let next = -std::f64::consts::FRAC_PI_2 + 0.01 * (steps.round() + 1.0);
        assert!(next > m.theta_of_radius(half_diagonal), "{name}");
        assert!(m.is_valid_pixel(m.centre()[0], m.centre()[1]));
        assert!(!m.is_valid_pixel(-1.0, 0.0));
    }
}

#[test]
fn file_invpols_are_within_a_hundredth_of_a_pixel_everywhere_valid() {
    // The dense angular check (4000 angles over the valid range) of the toolbox's own invpol.
    for (name, m) in real_models() {
        let err = m.invpol_error_px();
        assert!(err < 0.01 && err > 1e-4, "{name}: {err}");
    }
}

/// Max distance world2cam(cam2world(p)) - p over a dense grid of valid pixels.
fn max_round_trip_error(m: &OcamModel, exact: bool) -> f64 {
    let mut worst: f64 = 0.0;
    let step = (m.height().max(m.width()) / 97).max(1) as usize;
    for row in (0..m.height()).step_by(step) {
        for col in (0..m.width()).step_by(step) {
            let (r, c) = (f64::from(row), f64::from(col));
            if !m.is_valid_pixel(r, c) {
                continue;
            }
            let ray = m.cam2world(r, c);
            let back = if exact {
                m.world2cam_exact(ray).unwrap()
            } else {
                m.world2cam(ray)
            };
            worst = worst.max(dist(back, [r, c]));
        }
    }
    worst
}

#[test]
fn toolbox_invpol_is_good_to_a_hundredth_of_a_pixel() {
    for (name, m) in real_models() {
        let err = max_round_trip_error(&m, false);
        assert!(err < 0.01, "{name}: {err} px");
    }
}

#[test]
fn refit_of_higher_degree_is_good_to_a_thousandth() {
    for (name, m) in real_models() {
        let fit = m.fit_invpol(m.invpol().len() + 5).unwrap();
        assert!(
            fit.max_error_px < 1e-3,
            "{name}: reported {}",
            fit.max_error_px
        );
        let measured = max_round_trip_error(&fit.model, false);
        assert!(measured < 1e-3, "{name}: {measured} px");
        // The report is honest: it is at least what a dense independent check finds.
        assert!(
            measured <= fit.max_error_px * 1.5 + 1e-9,
            "{name}: {measured} > {}",
            fit.max_error_px
        );
        assert!((fit.theta_range[0] + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }
}

#[test]
fn a_low_degree_refit_reports_its_larger_error() {
    let m = model(0);
    let fit = m.fit_invpol(4).unwrap();
    let measured = max_round_trip_error(&fit.model, false);
    assert!(fit.max_error_px > 0.05, "{}", fit.max_error_px);
    assert!(
        measured <= fit.max_error_px * 1.01,
        "{measured} vs {}",
        fit.max_error_px
    );
}

#[test]
fn exact_solver_refuses_rays_outside_the_lens() {
    let m = model(1);
    // Straight behind the lens is outside every fisheye's range.
    assert_eq!(m.world2cam_exact(DVec3::new(0.0, 0.0, 1.0)), None);
    assert_eq!(m.world2cam_exact(DVec3::new(0.01, 0.0, 1.0)), None);
}

#[test]
fn batch_forms_equal_the_scalar_forms() {
    let m = model(0);
    let mut points: Vec<DVec3> = (0..1003)
        .map(|i| {
            let t = i as f64 * 0.37;
            DVec3::new(t.sin() * 3.0, (1.7 * t).cos() * 2.0, -1.0 + (0.3 * t).sin())
        })
        .collect();
    points[5] = DVec3::new(0.0, 0.0, -1.0);
    points[1000] = DVec3::new(0.0, 0.0, 4.0);
    let mut out = vec![[0.0; 2]; points.len()];
    m.world2cam_batch(&points, &mut out);
    let mut par = vec![[0.0; 2]; points.len()];
    m.world2cam_batch_par(&points, &mut par);
    for (i, p) in points.iter().enumerate() {
        assert_eq!(out[i], m.world2cam(*p), "point {i}");
        assert_eq!(par[i], out[i], "point {i}");
    }
    let pixels: Vec<[f64; 2]> = out.iter().take(50).copied().collect();
    let mut rays = vec![DVec3::ZERO; 50];
    m.cam2world_batch(&pixels, &mut rays);
    for (px, ray) in pixels.iter().zip(&rays) {
        assert_eq!(*ray, m.cam2world(px[0], px[1]));
    }
}

fn any_model() -> impl Strategy<Value = OcamModel> {
    (0usize..3).prop_map(model)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(3000))]

    #[test]
    fn round_trip_over_the_valid_area(m in any_model(), fr in 0.0f64..1.0, fc in 0.0f64..1.0) {
        let row = -0.5 + fr * f64::from(m.height());
        let col = -0.5 + fc * f64::from(m.width());
        prop_assume!(m.is_valid_pixel(row, col));
        let ray = m.cam2world(row, col);
        prop_assert!((ray.length() - 1.0).abs() < 1e-14);
        prop_assert!(dist(m.world2cam(ray), [row, col]) < 0.01);
        let exact = m.world2cam_exact(ray * 3.7).unwrap();
        prop_assert!(dist(exact, [row, col]) < 1e-9, "{:?} vs {:?}", exact, [row, col]);
    }

    #[test]
    fn jacobian_matches_central_differences(m in any_model(), fr in 0.02f64..0.98, fc in 0.02f64..0.98, scale in 0.1f64..10.0) {
        let (row, col) = (fr * f64::from(m.height()), fc * f64::from(m.width()));
        prop_assume!(m.is_valid_pixel(row, col) && m.sensor_radius(row, col) > 1.0);
        let p = m.cam2world(row, col) * scale;
        let (px, jac) = m.world2cam_jacobian(p).unwrap();
        prop_assert_eq!(px, m.world2cam(p));
        // Central differences err by h^2 |f'''| / 6 (truncation) plus eps |f| / h (rounding), and
        // the rounding is that of the whole row: judge each entry on its row's largest entry.
        let h = 1e-5 * scale;
        let row_scale = jac.map(|r| r.iter().fold(0.0f64, |m, v| m.max(v.abs())));
        for axis in 0..3 {
            let mut e = DVec3::ZERO;
            e[axis] = h;
            let (a, b) = (m.world2cam(p + e), m.world2cam(p - e));
            for out in 0..2 {
                let numeric = (a[out] - b[out]) / (2.0 * h);
                let tol = 1e-6 * (1.0 + row_scale[out]);
                prop_assert!((numeric - jac[out][axis]).abs() < tol,
                    "d{out}/d{axis}: analytic {} numeric {numeric}", jac[out][axis]);
            }
        }
    }
}

#[test]
fn resized_by_hand() {
    // 100x50 image, centre (row 24.5, col 49.5) = the image centre; halved to 50x25: the
    // centre stays the image centre (12, 24.5), a_i' = a_i 0.5^(1 - i), p_i' = 0.5 p_i,
    // and A keeps c when both axes halve.
    let m = OcamModel::new(
        vec![-40.0, 0.0, 0.002, 1e-5],
        vec![30.0, 12.0, 1.5],
        [24.5, 49.5],
        [1.01, 0.002, -0.003],
        [50, 100],
    )
    .unwrap();
    let r = m.resized(50, 25).unwrap();
    assert_eq!(r.centre(), [12.0, 24.5]);
    assert_eq!(r.ss(), &[-20.0, 0.0, 0.004, 4e-5]);
    assert_eq!(r.invpol(), &[15.0, 6.0, 0.75]);
    assert_eq!(r.affine(), [1.01, 0.002, -0.003]);
    assert_eq!([r.height(), r.width()], [25, 50]);
    // anisotropic: rows x 2, columns x 1: c and d double, e stays
    let a = m.resized(100, 100).unwrap();
    assert_eq!(a.affine(), [2.02, 0.004, -0.003]);
    assert_eq!(a.centre(), [49.5, 49.5]);
    assert_eq!(a.ss(), m.ss());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// A resized model sees the scene through the resized pixel grid: the pixel whose
    /// continuous coordinate is `s (p + 0.5)` has the same ray, and every point lands there.
    #[test]
    fn resized_model_keeps_every_ray(m in any_model(), w in 32u32..2500, h in 32u32..2500,
                                     fr in 0.0f64..1.0, fc in 0.0f64..1.0) {
        let r = m.resized(w, h).unwrap();
        let (sr, sc) = (f64::from(h) / f64::from(m.height()), f64::from(w) / f64::from(m.width()));
        let row = -0.5 + fr * f64::from(m.height());
        let col = -0.5 + fc * f64::from(m.width());
        prop_assume!(m.is_valid_pixel(row, col));
        let moved = [sr * (row + 0.5) - 0.5, sc * (col + 0.5) - 0.5];
        let (a, b) = (m.cam2world(row, col), r.cam2world(moved[0], moved[1]));
        prop_assert!((a - b).length() < 1e-12, "{a} vs {b}");
        let p = a * 2.3;
        let (pa, pb) = (m.world2cam(p), r.world2cam(p));
        let back = [sr * (pa[0] + 0.5) - 0.5, sc * (pa[1] + 0.5) - 0.5];
        prop_assert!(dist(back, pb) < 1e-9 * (1.0 + f64::from(w.max(h))), "{back:?} vs {pb:?}");
    }
}
