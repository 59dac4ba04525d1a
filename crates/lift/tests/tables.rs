//! Feature scales, multi-level tables and FoV crops.

mod common;

use std::f64::consts::PI;

use common::{er_view, posed_pal_view};
use lift::{FEATURE_SCALES, LiftError, ProjectionTable, View, feature_index, for_levels};
use ocam::Equirect;
use ocam::glam::{DVec2, DVec3};
use voxel::{CartesianGrid, CylindricalGrid, GridError};

#[test]
fn scale_conversion_hand_values() {
    let uv = DVec2::new(10.0, 6.0);
    assert_eq!(feature_index(uv, 4), DVec2::new(2.0, 1.0));
    assert_eq!(feature_index(uv, 8), DVec2::new(0.75, 0.25));
    assert_eq!(
        feature_index(DVec2::new(8.0, 8.0), 16),
        DVec2::new(0.0, 0.0)
    );
    // The image's left edge is half a feature pixel left of the first sample centre.
    assert_eq!(feature_index(DVec2::ZERO, 4), DVec2::splat(-0.5));
}

#[test]
fn sample_positions_of_a_hand_case() {
    // 360 x 180 full sphere: (1, -1, 0) is at (225, 90).
    let t = ProjectionTable::from_points(
        &[DVec3::new(1.0, -1.0, 0.0)],
        &er_view(Equirect::full_sphere(360, 180).unwrap()),
    );
    let s4 = t.sample_positions(4).unwrap();
    assert!(
        (s4[0][0] - 55.75).abs() < 1e-5 && (s4[0][1] - 22.0).abs() < 1e-5,
        "{s4:?}"
    );
    assert_eq!(t.feature_size(4).unwrap(), [45, 90]);
    // 360 / 16 is not whole, and zero is no scale.
    for s in [0, 16] {
        assert_eq!(
            t.sample_positions(s),
            Err(LiftError::BadScale {
                scale: s,
                width: 360,
                height: 180
            })
        );
    }
}

#[test]
fn levels_at_the_three_scales() {
    let grid = CartesianGrid::paper(0.4).unwrap();
    let view = er_view(Equirect::full_sphere(512, 256).unwrap());
    let levels = for_levels(&grid, 3, &view, &FEATURE_SCALES).unwrap();
    let dims: Vec<_> = levels.iter().map(|l| l.table.dims()).collect();
    assert_eq!(dims, [[64, 64, 8], [32, 32, 4], [16, 16, 2]]);
    for (l, lt) in levels.iter().enumerate() {
        assert_eq!(lt.level, l as u32);
        assert_eq!(
            lt.table,
            ProjectionTable::for_grid(&grid, l as u32, &view).unwrap()
        );
        let scales: Vec<_> = lt
            .samples
            .iter()
            .map(|s| (s.scale, s.feature_size))
            .collect();
        assert_eq!(scales, [(4, [64, 128]), (8, [32, 64]), (16, [16, 32])]);
        for s in &lt.samples {
            assert_eq!(s.positions.len(), lt.table.len());
            for (q, uv) in s.positions.iter().zip(lt.table.positions()) {
                let e = feature_index(*uv, s.scale);
                assert_eq!(*q, [e.x as f32, e.y as f32]);
            }
        }
    }
    // Level 3 is 8 x 8 x 1; level 4 does not exist.
    assert_eq!(
        for_levels(&grid, 5, &view, &FEATURE_SCALES).err(),
        Some(LiftError::Grid(GridError::LevelNotDivisible {
            level: 4,
            dims: [64, 64, 8]
        }))
    );
    let polar = CylindricalGrid::for_cartesian(&grid).unwrap();
    let levels = for_levels(&polar, 3, &view, &FEATURE_SCALES).unwrap();
    assert_eq!(levels[2].table.dims(), [8, 32, 2]);
}

/// Checks `crop(table(full))` against `table(crop(full))`: positions within 1e-6 px, masks
/// equal except for points within 1e-6 px of the crop's left or right edge.
fn assert_crop_equivalence(full: &ProjectionTable, direct: &ProjectionTable, width: f64) {
    assert_eq!(full.dims(), direct.dims());
    assert_eq!(full.view(), direct.view());
    let mut edge = 0;
    for n in 0..full.len() {
        let (a, b) = (full.positions()[n], direct.positions()[n]);
        assert!((a - b).length() < 1e-6, "point {n}: {a} vs {b}");
        if full.mask()[n] != direct.mask()[n] {
            assert!(
                a.x.abs() < 1e-6 || (a.x - width).abs() < 1e-6,
                "point {n} at {a}"
            );
            edge += 1;
        }
    }
    assert!(edge <= full.len() / 100, "{edge} edge disagreements");
}

#[test]
fn crop_equals_the_table_of_the_cropped_image() {
    let cart = CartesianGrid::paper(0.4).unwrap();
    let polar = CylindricalGrid::for_cartesian(&cart).unwrap();
    let images = [
        Equirect::full_sphere(1024, 512).unwrap(),
        Equirect::panorama(1280, 384, [-50f64.to_radians(), 10f64.to_radians()]).unwrap(),
    ];
    let builders: [&dyn Fn(&View) -> ProjectionTable; 2] =
        [&|v| ProjectionTable::for_grid(&cart, 1, v).unwrap(), &|v| {
            ProjectionTable::for_grid(&polar, 0, v).unwrap()
        }];
    for er in images {
        for build in builders {
            let table = build(&er_view(er));
            let mut visible = Vec::new();
            for deg in [90.0f64, 180.0, 270.0, 360.0] {
                let fov = deg.to_radians();
                let cropped = table.crop_fov(fov).unwrap();
                let (er_c, first) = er.crop_fov(fov).unwrap();
                let direct = build(&er_view(er_c));
                assert_crop_equivalence(&cropped, &direct, f64::from(er_c.width()));
                // A visible point of the crop is visible in the full image, `first` columns on.
                for n in 0..table.len() {
                    if cropped.mask()[n] {
                        assert!(table.mask()[n]);
                        let shifted = table.positions()[n] - DVec2::new(f64::from(first), 0.0);
                        assert_eq!(cropped.positions()[n], shifted);
                    }
                }
                visible.push(cropped.visible());
            }
            // Visibility grows with the FoV; 360 is the whole image.
            assert!(visible.windows(2).all(|w| w[0] < w[1]), "{visible:?}");
            assert_eq!(visible[3], table.visible());
            assert_eq!(table.crop_fov(2.0 * PI).unwrap(), table);
        }
    }
}

#[test]
fn crops_of_raw_views_and_bad_fovs_are_refused() {
    let grid = CartesianGrid::paper(0.8).unwrap();
    let raw = ProjectionTable::for_grid(&grid, 0, &View::from(posed_pal_view().0)).unwrap();
    assert_eq!(raw.crop_fov(PI / 2.0), Err(LiftError::NotEquirect));
    let er = ProjectionTable::for_grid(
        &grid,
        0,
        &er_view(Equirect::full_sphere(1022, 512).unwrap()),
    )
    .unwrap();
    assert!(matches!(er.crop_fov(PI / 2.0), Err(LiftError::Crop(_))));
}
