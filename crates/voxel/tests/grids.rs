//! Cartesian and cylindrical grids, levels and the cross-grid index J.

use std::f64::consts::PI;

use glam::DVec3;
use proptest::prelude::*;
use voxel::{CartesianGrid, CylindricalGrid, GridError};

fn paper64() -> CartesianGrid {
    CartesianGrid::paper(0.4).unwrap()
}

#[test]
fn paper_grids_have_the_spec_dims() {
    assert_eq!(paper64().dims(), [64, 64, 8]);
    assert_eq!(CartesianGrid::paper(0.2).unwrap().dims(), [128, 128, 16]);
    let levels: Vec<[usize; 3]> = (0..3).map(|l| paper64().level(l).unwrap().dims()).collect();
    assert_eq!(levels, [[64, 64, 8], [32, 32, 4], [16, 16, 2]]);
    assert_eq!(paper64().level(2).unwrap().voxel_size(), 1.6);
    assert!(matches!(
        paper64().level(4),
        Err(GridError::LevelNotDivisible { .. })
    ));
    let polar = CylindricalGrid::for_cartesian(&paper64()).unwrap();
    assert_eq!(polar.dims(), [32, 128, 8]);
    assert!((polar.rho_max() - 12.8 * 2f64.sqrt()).abs() < 1e-12);
    assert_eq!(polar.z_range(), [-2.0, 1.2000000000000002]);
}

#[test]
fn hand_computed_indices_and_centroids() {
    let g = paper64();
    // Eq. 16: floor((p - min) / d); (0.1, -0.1, 0.0) -> (32, 31, 5).
    assert_eq!(g.index(DVec3::new(0.1, -0.1, 0.0)), Some([32, 31, 5]));
    assert_eq!(g.index(DVec3::new(-12.8, -12.8, -2.0)), Some([0, 0, 0]));
    assert_eq!(g.index(DVec3::new(12.8, 0.0, 0.0)), None);
    assert_eq!(g.index(DVec3::new(0.0, 0.0, -2.0001)), None);
    assert!((g.centroid([0, 0, 0]) - DVec3::new(-12.6, -12.6, -1.8)).length() < 1e-12);
    assert_eq!(g.linear([1, 2, 3]), (64 + 2) * 8 + 3);
    // Polar: a point straight ahead at 1 m, height 0 -> rho bin 1 (d_rho = 0.5657), phi bin 64.
    let p = CylindricalGrid::for_cartesian(&g).unwrap();
    assert_eq!(p.index(DVec3::new(1.0, 0.0, 0.0)), Some([1, 64, 5]));
    // Straight behind (phi = pi) belongs to the first phi bin ([-pi, pi)).
    assert_eq!(p.index(DVec3::new(-1.0, 0.0, 0.0)).unwrap()[1], 0);
    assert_eq!(p.index(DVec3::new(20.0, 0.0, 0.0)), None);
}

#[test]
fn bad_grids_are_refused() {
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::ONE, 0.0),
        Err(GridError::BadVoxelSize(0.0))
    );
    assert_eq!(
        CartesianGrid::new(DVec3::ONE, DVec3::ZERO, 0.1),
        Err(GridError::EmptyBounds)
    );
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::ONE, 2.0),
        Err(GridError::ZeroDims)
    );
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::splat(f64::NAN), 0.1),
        Err(GridError::NonFinite)
    );
    assert_eq!(
        CylindricalGrid::new(0.0, [0.0, 1.0], [1, 1, 1]),
        Err(GridError::BadPolar)
    );
    assert_eq!(
        CylindricalGrid::new(1.0, [0.0, 1.0], [1, 0, 1]),
        Err(GridError::BadPolar)
    );
    // Sizes that parse but are absurd: refused before a count becomes an integer.
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::splat(1.0), 1e-6),
        Err(GridError::TooManyVoxels(1e18))
    );
    let e = CartesianGrid::new(DVec3::splat(-2e4), DVec3::splat(2e4), 1e-300).unwrap_err();
    assert!(
        matches!(e, GridError::TooManyVoxels(n) if n.is_infinite()),
        "{e:?}"
    );
    assert_eq!(
        CylindricalGrid::new(1.0, [0.0, 1.0], [1 << 20, 1 << 20, 8]),
        Err(GridError::TooManyVoxels(8.0 * (1u64 << 40) as f64))
    );
    // The limit itself is a grid: 2^26 voxels exactly, and one row more is not.
    let n = (1usize << 26) / (512 * 256);
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::new(n as f64, 512.0, 256.0), 1.0)
            .unwrap()
            .len(),
        voxel::MAX_VOXELS
    );
    assert_eq!(
        CartesianGrid::new(DVec3::ZERO, DVec3::new(n as f64 + 1.0, 512.0, 256.0), 1.0)
            .unwrap_err()
            .to_string(),
        "the grid holds 6.724e7 voxels, above the limit 67108864"
    );
}

#[test]
fn cross_index_of_every_level_points_at_the_holding_voxel() {
    let g = paper64();
    let p = CylindricalGrid::for_cartesian(&g).unwrap();
    let js = p.cross_indices(&g, 3).unwrap();
    for (l, j) in js.iter().enumerate() {
        let (gl, pl) = (g.level(l as u32).unwrap(), p.level(l as u32).unwrap());
        assert_eq!(j.cart_dims(), gl.dims());
        assert_eq!(j.polar_dims(), pl.dims());
        for n in 0..gl.len() {
            let c = gl.centroid(gl.unlinear(n));
            // rho_max = 12.8 sqrt 2 covers the whole square: every centroid has a polar voxel.
            let polar = j
                .get(n)
                .unwrap_or_else(|| panic!("level {l} voxel {n} has no polar voxel"));
            assert_eq!(Some(pl.unlinear(polar)), pl.index(c));
        }
    }
    // A polar grid smaller than the square leaves the corners without a partner.
    let small = CylindricalGrid::new(5.0, [-2.0, 1.2], [10, 64, 8])
        .unwrap()
        .cross_index(&g);
    assert_eq!(small.get(0), None);
    assert_eq!(small.as_slice()[0], voxel::CrossIndex::NONE);
}

fn any_grid() -> impl Strategy<Value = CartesianGrid> {
    (
        -20.0f64..0.0,
        -20.0f64..0.0,
        -3.0f64..0.0,
        0.05f64..1.0,
        1usize..40,
        1usize..40,
        1usize..12,
    )
        .prop_map(|(x, y, z, d, nx, ny, nz)| {
            let min = DVec3::new(x, y, z);
            CartesianGrid::new(
                min,
                min + d * DVec3::new(nx as f64, ny as f64, nz as f64),
                d,
            )
            .unwrap()
        })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    #[test]
    fn every_in_bounds_point_lies_in_its_voxel(g in any_grid(), f in prop::array::uniform3(0.0f64..1.0)) {
        let [nx, ny, nz] = g.dims();
        let extent = g.voxel_size() * DVec3::new(nx as f64, ny as f64, nz as f64);
        let p = g.min() + DVec3::from(f) * extent;
        if let Some(ijk) = g.index(p) {
            let lo = g.centroid(ijk) - 0.5 * g.voxel_size();
            let hi = lo + g.voxel_size();
            prop_assert!(p.cmpge(lo - 1e-9).all() && p.cmplt(hi + 1e-9).all(), "{p} not in [{lo}, {hi})");
        } else {
            // Only the far faces may fall outside after rounding.
            prop_assert!(f.iter().any(|&v| v > 1.0 - 1e-9));
        }
    }

    #[test]
    fn centroid_to_index_is_the_identity(g in any_grid(), n in any::<prop::sample::Index>()) {
        let ijk = g.unlinear(n.index(g.len()));
        prop_assert_eq!(g.index(g.centroid(ijk)), Some(ijk));
        prop_assert_eq!(g.unlinear(g.linear(ijk)), ijk);
    }

    #[test]
    fn polar_centroid_to_index_is_the_identity(nr in 1usize..40, na in 1usize..200, nz in 1usize..16, rho in 0.5f64..30.0, n in any::<prop::sample::Index>()) {
        let p = CylindricalGrid::new(rho, [-2.0, 1.2], [nr, na, nz]).unwrap();
        let v = p.unlinear(n.index(p.len()));
        prop_assert_eq!(p.index(p.centroid(v)), Some(v));
    }

    #[test]
    fn polar_index_contains_the_point(x in -15.0f64..15.0, y in -15.0f64..15.0, z in -2.0f64..1.2) {
        let p = CylindricalGrid::for_cartesian(&paper64()).unwrap();
        let q = DVec3::new(x, y, z);
        if let Some([r, a, k]) = p.index(q) {
            let [dr, da, dz] = p.steps();
            let rho = x.hypot(y);
            let phi = y.atan2(x);
            let phi = if phi >= PI { phi - 2.0 * PI } else { phi };
            prop_assert!(rho >= r as f64 * dr - 1e-9 && rho < (r + 1) as f64 * dr + 1e-9);
            prop_assert!(phi >= -PI + a as f64 * da - 1e-9 && phi < -PI + (a + 1) as f64 * da + 1e-9);
            prop_assert!(z >= -2.0 + k as f64 * dz - 1e-9 && z < -2.0 + (k + 1) as f64 * dz + 1e-9);
        } else {
            prop_assert!(x.hypot(y) >= p.rho_max());
        }
    }
}

#[test]
fn centroid_lists_follow_linear_order() {
    let g = CartesianGrid::paper(0.8).unwrap();
    let list = g.centroids();
    assert_eq!(list.len(), g.len());
    for (n, c) in list.iter().enumerate() {
        assert!(
            (*c - g.centroid(g.unlinear(n))).length() < 1e-12,
            "voxel {n}"
        );
    }
    let p = CylindricalGrid::for_cartesian(&g).unwrap();
    for (n, c) in p.centroids().iter().enumerate() {
        assert!(
            (*c - p.centroid(p.unlinear(n))).length() < 1e-12,
            "polar voxel {n}"
        );
    }
}
