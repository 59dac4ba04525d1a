//! The calibration-noise protocol.

mod common;

use std::f64::consts::FRAC_PI_2;

use common::{er_view, posed_pal_view};
use lift::{
    CalibrationNoise, EXTRINSIC_STREAM, INTRINSIC_STREAM, LiftError, NoiseMode, ProjectionTable,
    SplitMix64, View,
};
use ocam::Equirect;
use ocam::glam::{DVec2, DVec3};
use voxel::{CartesianGrid, CylindricalGrid};

const MODES: [NoiseMode; 3] = [NoiseMode::Intrinsic, NoiseMode::Extrinsic, NoiseMode::Both];

/// A forward band: azimuth [-90, 90] deg, elevation [-0.6, 0.6] rad, 400 x 200 px.
fn band() -> Equirect {
    Equirect::new(400, 200, [-FRAC_PI_2, FRAC_PI_2], [-0.6, 0.6]).unwrap()
}

/// Grid-frame direction of continuous pixel `uv` of `er`.
fn point_at(er: &Equirect, uv: DVec2) -> DVec3 {
    er.direction(uv) * 5.0
}

fn tables() -> Vec<ProjectionTable> {
    let grid = CartesianGrid::paper(0.4).unwrap();
    let polar = CylindricalGrid::for_cartesian(&grid).unwrap();
    vec![
        ProjectionTable::for_grid(&grid, 1, &er_view(Equirect::full_sphere(512, 256).unwrap()))
            .unwrap(),
        ProjectionTable::for_grid(&polar, 0, &er_view(band())).unwrap(),
        ProjectionTable::for_grid(&grid, 1, &View::from(posed_pal_view().0)).unwrap(),
    ]
}

#[test]
fn splitmix64_reference_values() {
    // The reference implementation's first outputs from state 0.
    let mut rng = SplitMix64::new(0);
    assert_eq!(rng.next_u64(), 0xe220_a839_7b1d_cdaf);
    assert_eq!(rng.next_u64(), 0x6e78_9e6a_a1b9_65f4);
    let x: Vec<f64> = (0..10_000).map(|_| rng.next_signed()).collect();
    assert!(x.iter().all(|v| (-1.0..1.0).contains(v)));
    let mean = x.iter().sum::<f64>() / x.len() as f64;
    assert!(mean.abs() < 0.03, "{mean}");
}

#[test]
fn zero_ratio_changes_nothing() {
    for table in tables() {
        for mode in MODES {
            let noise = CalibrationNoise::new(mode, 0.0, 7).unwrap();
            assert_eq!(noise.intrinsic_factor(3), 1.0);
            assert_eq!(noise.apply(&table, 3), table, "{mode:?}");
        }
    }
}

#[test]
fn deterministic_per_seed_and_frame() {
    for table in tables() {
        for mode in MODES {
            let noise = CalibrationNoise::new(mode, 0.02, 42).unwrap();
            let a = noise.apply(&table, 11);
            assert_eq!(a, noise.apply(&table, 11));
            assert_ne!(a.positions(), table.positions());
            assert_ne!(
                a.positions(),
                noise.apply(&table, 12).positions(),
                "{mode:?}"
            );
            let other_seed = CalibrationNoise::new(mode, 0.02, 43).unwrap();
            assert_ne!(a.positions(), other_seed.apply(&table, 11).positions());
        }
    }
    let noise = CalibrationNoise::new(NoiseMode::Intrinsic, 0.05, 1).unwrap();
    let factors: Vec<f64> = (0..100).map(|f| noise.intrinsic_factor(f)).collect();
    assert!(factors.iter().all(|k| (0.95..1.05).contains(k)));
    assert!(factors.iter().any(|&k| k < 0.99) && factors.iter().any(|&k| k > 1.01));
    let extrinsic = CalibrationNoise::new(NoiseMode::Extrinsic, 0.05, 1).unwrap();
    assert_eq!(extrinsic.intrinsic_factor(5), 1.0);
}

#[test]
fn intrinsic_scales_radially_about_the_image_centre() {
    let er = band();
    let noise = CalibrationNoise::new(NoiseMode::Intrinsic, 0.05, 9).unwrap();
    let k = noise.intrinsic_factor(4);
    // The documented draw: 1 + p (2 (x >> 11) 2^-53 - 1) of the intrinsic stream.
    let r = SplitMix64::for_frame(9, 4, INTRINSIC_STREAM).next_signed();
    assert_eq!(k, 1.0 + 0.05 * r);
    assert!(k != 1.0);
    // Hand check: (300, 50) is 100 px right of and 50 px above the centre (200, 100).
    let t = ProjectionTable::from_points(&[point_at(&er, DVec2::new(300.0, 50.0))], &er_view(er));
    let q = noise.apply(&t, 4).positions()[0];
    let expected = DVec2::new(200.0 + 100.0 * k, 100.0 - 50.0 * k);
    assert!((q - expected).length() < 1e-9, "{q} vs {expected}");
    // Every point that stays visible moved radially by k.
    let grid = CartesianGrid::paper(0.4).unwrap();
    let table = ProjectionTable::for_grid(&grid, 0, &er_view(er)).unwrap();
    let noisy = noise.apply(&table, 4);
    let c = DVec2::new(200.0, 100.0);
    for n in 0..table.len() {
        if noisy.mask()[n] {
            let (a, b) = (table.positions()[n] - c, noisy.positions()[n] - c);
            assert!((b - a * k).length() < 1e-9, "{a} -> {b}");
        }
    }
}

#[test]
fn extrinsic_offsets_follow_the_documented_stream() {
    let er = Equirect::full_sphere(512, 256).unwrap();
    let grid = CartesianGrid::paper(0.4).unwrap();
    let table = ProjectionTable::for_grid(&grid, 0, &er_view(er)).unwrap();
    let p = 0.2;
    let noise = CalibrationNoise::new(NoiseMode::Extrinsic, p, 5).unwrap();
    let noisy = noise.apply(&table, 77);
    let mut rng = SplitMix64::for_frame(5, 77, EXTRINSIC_STREAM);
    let (mut wrapped, mut masked) = (0, 0);
    for n in 0..table.len() {
        let du = p * 512.0 * rng.next_signed();
        let dv = p * 256.0 * rng.next_signed();
        let (uv, q) = (table.positions()[n], noisy.positions()[n]);
        let target = uv + DVec2::new(du, dv);
        assert!(
            (0.0..512.0).contains(&q.x) && (0.0..=256.0).contains(&q.y),
            "{q}"
        );
        if (0.0..=256.0).contains(&target.y) {
            assert!(noisy.mask()[n]);
            // Full turn: u wraps around, never masks.
            let turns = (target.x - q.x) / 512.0;
            assert!((turns - turns.round()).abs() < 1e-12, "{target} -> {q}");
            assert!((q.y - target.y).abs() < 1e-12);
            wrapped += usize::from(turns.round() != 0.0);
        } else {
            // Pushed over the top or bottom: masked, v clipped.
            assert!(!noisy.mask()[n]);
            assert_eq!(q.y, target.y.clamp(0.0, 256.0));
            masked += 1;
        }
    }
    assert!(wrapped > 0 && masked > 0, "{wrapped} {masked}");
}

#[test]
fn both_is_the_scaling_then_the_offsets() {
    let er = band();
    let grid = CartesianGrid::paper(0.4).unwrap();
    let table = ProjectionTable::for_grid(&grid, 0, &er_view(er)).unwrap();
    let [intr, extr, both] =
        MODES.map(|m| CalibrationNoise::new(m, 0.03, 8).unwrap().apply(&table, 2));
    let k = CalibrationNoise::new(NoiseMode::Both, 0.03, 8)
        .unwrap()
        .intrinsic_factor(2);
    let c = DVec2::new(200.0, 100.0);
    let mut checked = 0;
    for n in 0..table.len() {
        if intr.mask()[n] && extr.mask()[n] && both.mask()[n] {
            let uv = table.positions()[n];
            let offset = extr.positions()[n] - uv;
            let expected = c + (uv - c) * k + offset;
            assert!((both.positions()[n] - expected).length() < 1e-9);
            assert!((intr.positions()[n] - (c + (uv - c) * k)).length() < 1e-9);
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked}");
}

#[test]
fn pushed_out_points_are_masked_and_clipped() {
    let er = band();
    // A seed whose frame-0 factor is above 1.2 with p = 0.5.
    let noise = (0..)
        .map(|seed| CalibrationNoise::new(NoiseMode::Intrinsic, 0.5, seed).unwrap())
        .find(|n| n.intrinsic_factor(0) > 1.2)
        .unwrap();
    let inside = point_at(&er, DVec2::new(210.0, 100.0));
    let edge = point_at(&er, DVec2::new(395.0, 10.0));
    let t = ProjectionTable::from_points(&[inside, edge], &er_view(er));
    assert_eq!(t.mask(), &[true, true]);
    let noisy = noise.apply(&t, 0);
    assert_eq!(noisy.mask(), &[true, false]);
    // 200 + 195 k > 400 and 100 - 90 k < 0: the corner it left through.
    assert_eq!(noisy.positions()[1], DVec2::new(400.0, 0.0));

    // Large noise on whole tables: the mask only shrinks, positions stay in the image, and a
    // raw view's visible points stay in the annulus.
    let pal = common::pal();
    for table in tables() {
        let (w, h) = (
            f64::from(table.view().width()),
            f64::from(table.view().height()),
        );
        for mode in MODES {
            let large = CalibrationNoise::new(mode, 0.3, 3).unwrap();
            let noisy = large.apply(&table, 9);
            let mut lost = 0;
            for n in 0..table.len() {
                let q = noisy.positions()[n];
                assert!((0.0..=w).contains(&q.x) && (0.0..=h).contains(&q.y), "{q}");
                assert!(!noisy.mask()[n] || table.mask()[n]);
                if !noisy.mask()[n] && table.mask()[n] {
                    lost += 1;
                }
                if !table.mask()[n] {
                    assert_eq!(q, table.positions()[n]);
                }
                if noisy.mask()[n] && matches!(table.view(), View::Raw(_)) {
                    assert!(pal.in_annulus(q.y - 0.5, q.x - 0.5));
                }
            }
            // Offsets of up to 30 % always push some points out; so does a scaling above 1,
            // except in the full sphere, where no centroid is near the poles.
            let grows = large.intrinsic_factor(9) > 1.0 && !table.view().wraps();
            if mode != NoiseMode::Intrinsic || grows {
                assert!(lost > 0, "{mode:?}");
            }
        }
    }
}

#[test]
fn bad_ratios_are_refused() {
    for p in [-0.01, 1.0, f64::NAN, f64::INFINITY] {
        let e = CalibrationNoise::new(NoiseMode::Both, p, 0).unwrap_err();
        assert!(matches!(e, LiftError::BadNoiseRatio(_)));
        assert!(e.to_string().contains("[0, 1)"));
    }
}
