//! Synthetic PAL, equirectangular round trips and the unwarp maps.

mod common;

use std::f64::consts::{FRAC_PI_2, PI, TAU};

use common::dist;
use glam::{DVec2, DVec3};
use ocam::{Equirect, SyntheticPal, SyntheticPalParams, UnwarpMap};
use proptest::prelude::*;

fn default_pal() -> SyntheticPal {
    SyntheticPal::new(SyntheticPalParams::default()).unwrap()
}

fn elevation(d: DVec3) -> f64 {
    d.z.atan2(d.x.hypot(d.y))
}

#[test]
fn pal_circles_see_their_elevations() {
    let pal = default_pal();
    let p = pal.params;
    let [xc, yc] = pal.model.centre();
    assert_eq!([xc, yc], [511.5, 511.5]);
    // Inner circle straight above the centre (image top = forward): el_max, forward.
    let inner = pal.ray(xc - p.r_inner, yc);
    assert!((elevation(inner) - p.el_max).abs() < 1e-12, "{inner}");
    assert!(inner.x > 0.0 && inner.y.abs() < 1e-12);
    // Outer circle on the left of the image: el_min, towards the grid's right (-Y).
    let outer = pal.ray(xc, yc - p.r_outer);
    assert!((elevation(outer) - p.el_min).abs() < 1e-12, "{outer}");
    assert!(outer.y < 0.0 && outer.x.abs() < 1e-12);
    // Optical axis straight up; a0 < 0 and a1 = 0 like the toolbox's fits.
    assert!((pal.ray(xc, yc) - DVec3::Z).length() < 1e-15);
    assert!(pal.model.ss()[0] < 0.0 && pal.model.ss()[1] == 0.0);
    assert!(pal.invpol_error_px <= p.invpol_tolerance_px);
}

#[test]
fn bad_pal_parameters_are_refused() {
    let base = SyntheticPalParams::default();
    let bad = |p: SyntheticPalParams| SyntheticPal::new(p).is_err();
    assert!(bad(SyntheticPalParams {
        r_inner: 600.0,
        ..base
    }));
    assert!(bad(SyntheticPalParams {
        r_outer: 600.0,
        ..base
    }));
    assert!(bad(SyntheticPalParams {
        el_min: 0.5,
        el_max: 0.4,
        ..base
    }));
    assert!(bad(SyntheticPalParams {
        el_max: FRAC_PI_2,
        ..base
    }));
    // A band entirely below the horizon squeezed into a thin ring cannot have a0 < 0.
    assert!(bad(SyntheticPalParams {
        el_min: -1.2,
        el_max: -1.1,
        r_inner: 100.0,
        r_outer: 200.0,
        ..base
    }));
}

fn any_pal() -> impl Strategy<Value = SyntheticPal> {
    (-70.0f64..-20.0, 0.0f64..30.0, 60.0f64..200.0, 0.4f64..0.95).prop_map(
        |(lo, hi, r_in, frac)| {
            SyntheticPal::new(SyntheticPalParams {
                el_min: lo.to_radians(),
                el_max: hi.to_radians(),
                r_inner: r_in,
                r_outer: r_in + frac * (500.0 - r_in),
                ..SyntheticPalParams::default()
            })
            .unwrap()
        },
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn pal_round_trips_over_the_annulus(pal in any_pal(), r in 0.0f64..1.0, a in -PI..PI) {
        let p = pal.params;
        let rho = p.r_inner + r * (p.r_outer - p.r_inner);
        let [xc, yc] = pal.model.centre();
        let (row, col) = (xc + rho * a.cos(), yc + rho * a.sin());
        let ray = pal.ray(row, col);
        let el = elevation(ray);
        prop_assert!(el >= p.el_min - 1e-12 && el <= p.el_max + 1e-12);
        let back = pal.pixel(ray).unwrap();
        prop_assert!(dist(back, [row, col]) <= pal.invpol_error_px + 1e-9);
        let cam = pal.rotation.transpose() * ray;
        prop_assert!(dist(pal.model.world2cam_exact(cam).unwrap(), [row, col]) < 1e-9);
    }

    #[test]
    fn equirect_pixel_direction_pixel(w in 1u32..4000, h in 1u32..2000, u in 0.0f64..1.0, v in 0.0f64..1.0,
                                      lo in -90.0f64..80.0, span in 1.0f64..360.0, el_span in 1.0f64..90.0) {
        let el_lo = lo.max(-90.0);
        let el_hi = (el_lo + el_span).min(90.0);
        let az0 = -0.5 * span;
        let er = Equirect::new(w, h, [az0.to_radians(), (az0 + span).to_radians()], [el_lo.to_radians(), el_hi.to_radians()]).unwrap();
        // Keep away from the poles, where azimuth is undefined.
        let uv = DVec2::new(u * f64::from(w), (0.01 + 0.98 * v) * f64::from(h));
        prop_assume!(er.elevation(uv.y).abs() < FRAC_PI_2 - 1e-6);
        let d = er.direction(uv);
        prop_assert!((d.length() - 1.0).abs() < 1e-12);
        let back = er.pixel(d * 2.5).unwrap();
        let du = (back.x - uv.x).abs();
        let du = if er.is_full_turn() { du.min(f64::from(w) - du) } else { du };
        prop_assert!(du < 1e-7 && (back.y - uv.y).abs() < 1e-7, "{uv} -> {back}");
    }

    #[test]
    fn full_sphere_wraps_at_the_seam(w in 2u32..4096, h in 2u32..2048, v in 0.05f64..0.95, eps in -1e-3f64..1e-3) {
        let er = Equirect::full_sphere(w, h).unwrap();
        // Directions just either side of straight behind (azimuth +-pi, the seam u = 0 = W).
        let el = er.elevation(v * f64::from(h));
        let az = PI + eps;
        let d = DVec3::new(el.cos() * az.cos(), -el.cos() * az.sin(), el.sin());
        let uv = er.pixel(d).unwrap();
        prop_assert!((0.0..f64::from(w)).contains(&uv.x));
        let expected = eps / TAU * f64::from(w);
        let expected = if expected < 0.0 { f64::from(w) + expected } else { expected };
        let err = (uv.x - expected).abs();
        prop_assert!(err.min(f64::from(w) - err) < 1e-8, "{} vs {}", uv.x, expected);
        prop_assert!((er.direction(uv) - d).length() < 1e-9);
    }
}

/// Eight azimuth sectors of 45 deg, each its own colour; rings of 10 deg elevation alternate
/// the blue channel.
fn sector_colour(d: DVec3) -> [u8; 3] {
    let az = (-d.y).atan2(d.x); // right of forward
    let sector = (((az + PI) / (PI / 4.0)).floor() as i64).rem_euclid(8) as u8;
    let ring = ((elevation(d).to_degrees() + 90.0) / 10.0).floor() as i64;
    [
        30 * sector + 10,
        255 - 30 * sector,
        if ring % 2 == 0 { 40 } else { 200 },
    ]
}

#[test]
fn unwarped_azimuth_sectors_are_vertical_stripes_at_the_right_columns() {
    let pal = default_pal();
    let raw = pal.render_rgb8(sector_colour);
    let p = pal.params;
    let er = Equirect::panorama(1024, 256, [p.el_min, p.el_max]).unwrap();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c)).unwrap();
    let mut out = vec![0u8; 1024 * 256 * 3];
    map.remap_rgb8(&raw, &mut out).unwrap();
    let (mut checked, mut valid) = (0, 0);
    for row in 0..256usize {
        for col in 0..1024usize {
            valid += usize::from(map.valid()[row * 1024 + col]);
            let (u, v) = (col as f64 + 0.5, row as f64 + 0.5);
            // Sector k covers columns [128 k, 128 (k + 1)); rings cover 10 deg = 256/6 rows.
            let near_sector_edge = (u / 128.0 - (u / 128.0).round()).abs() * 128.0 < 3.0;
            let ring_pos = (er.elevation(v).to_degrees() + 90.0) / 10.0;
            let near_ring_edge = (ring_pos - ring_pos.round()).abs() * 256.0 / 6.0 < 3.0;
            let near_band_edge = !(3..=252).contains(&row);
            if near_sector_edge || near_ring_edge || near_band_edge {
                continue;
            }
            let want = sector_colour(er.direction(DVec2::new(u, v)));
            let got = &out[(row * 1024 + col) * 3..][..3];
            assert_eq!(got, want, "ER pixel ({col}, {row})");
            // And sector k is where k says: columns 128 k .. 128 k + 127.
            assert_eq!(want[0], 30 * (col / 128) as u8 + 10);
            checked += 1;
        }
    }
    assert_eq!(
        valid,
        1024 * 256,
        "the band is inside the annulus everywhere"
    );
    assert!(checked > 150_000, "{checked}");
}

#[test]
fn f32_remap_interpolates_linear_images_exactly() {
    // A source that is linear in (row, col) is reproduced exactly by bilinear sampling.
    let pal = default_pal();
    let (h, w) = (1024usize, 1024usize);
    let src: Vec<f32> = (0..h * w)
        .flat_map(|i| [(i / w) as f32, (i % w) as f32])
        .collect();
    let er = Equirect::panorama(360, 60, [pal.params.el_min, pal.params.el_max]).unwrap();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c)).unwrap();
    let mut out = vec![0f32; 360 * 60 * 2];
    map.remap_f32(&src, 2, &mut out).unwrap();
    for (i, pos) in map.source_positions().iter().enumerate() {
        assert!(map.valid()[i]);
        assert!((out[2 * i] - pos[0]).abs() < 1e-3 && (out[2 * i + 1] - pos[1]).abs() < 1e-3);
    }
    assert!(map.remap_f32(&src[1..], 2, &mut out).is_err());
}

#[test]
fn pixels_outside_the_annulus_are_invalid_and_black() {
    let pal = default_pal();
    let raw = vec![255u8; 1024 * 1024 * 3];
    // A band wider than the lens: the rows above el_max are outside the annulus.
    let er = Equirect::panorama(64, 90, [-50f64.to_radians(), 40f64.to_radians()]).unwrap();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c)).unwrap();
    let mut out = vec![7u8; 64 * 90 * 3];
    map.remap_rgb8(&raw, &mut out).unwrap();
    for row in 0..90 {
        let el = er.elevation(row as f64 + 0.5).to_degrees();
        for col in 0..64 {
            let i = row * 64 + col;
            assert_eq!(map.valid()[i], el <= 10.0, "row {row} el {el}");
            let want = if map.valid()[i] { 255 } else { 0 };
            assert_eq!(out[i * 3], want, "row {row}");
        }
    }
}

#[test]
fn real_fisheye_unwarps_forward() {
    // A forward-looking fisheye: its centre pixel is the ER image's forward direction.
    let m = common::real_models().swap_remove(1).1;
    let rotation = glam::DMat3::from_cols(-DVec3::Z, -DVec3::Y, -DVec3::X);
    let er = Equirect::new(
        181,
        91,
        [-FRAC_PI_2, FRAC_PI_2],
        [-FRAC_PI_2 / 2.0, FRAC_PI_2 / 2.0],
    )
    .unwrap();
    let map = UnwarpMap::build(&er, &m, rotation, |_, _| true).unwrap();
    let centre = map.source_positions()[45 * 181 + 90];
    assert!(
        dist([f64::from(centre[0]), f64::from(centre[1])], m.centre()) < 1e-3,
        "{centre:?}"
    );
    // Looking right in the grid (-Y) is the image's right (larger column).
    let right = map.source_positions()[45 * 181 + 150];
    assert!(f64::from(right[1]) > m.centre()[1] + 50.0);
}
