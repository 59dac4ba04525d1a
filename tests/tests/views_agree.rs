//! Cross-crate geometry: the same voxel seen through a synthetic PAL's raw annulus and through
//! the ER panorama unwarped from it lands on the same scene point, so `ocam`'s unwarp map and
//! `lift`'s two views share one set of conventions.

use glam::DVec2;
use lift::{ErView, ProjectionTable, RawView, View};
use ocam::{Equirect, SyntheticPal, SyntheticPalParams, UnwarpMap};
use voxel::{CartesianGrid, CylindricalGrid};

#[test]
fn raw_and_unwarped_er_tables_describe_the_same_pixels() {
    let pal = SyntheticPal::new(SyntheticPalParams::default()).unwrap();
    let p = pal.params;
    // A panorama of exactly the lens's band, 4 px per degree.
    let er = Equirect::panorama(1440, 240, [p.el_min, p.el_max]).unwrap();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c)).unwrap();
    let raw_view = View::from(RawView::from_pal(&pal));
    let er_view = View::from(ErView::new(er));
    let grid = CartesianGrid::paper(0.4).unwrap();
    let polar = CylindricalGrid::for_cartesian(&grid).unwrap();
    let mut checked = 0;
    for (raw, pano) in [
        (
            ProjectionTable::for_grid(&grid, 0, &raw_view).unwrap(),
            ProjectionTable::for_grid(&grid, 0, &er_view).unwrap(),
        ),
        (
            ProjectionTable::for_grid(&polar, 0, &raw_view).unwrap(),
            ProjectionTable::for_grid(&polar, 0, &er_view).unwrap(),
        ),
    ] {
        for i in 0..raw.len() {
            // The lens sees exactly the band: a voxel is visible in both views or in neither.
            assert_eq!(raw.mask()[i], pano.mask()[i], "voxel {i}");
            if !pano.mask()[i] {
                continue;
            }
            // Where the unwarp map says ER pixel (c, r) samples the annulus is where the raw
            // view puts the voxel, up to the sub-pixel offset inside the ER pixel.
            let uv = pano.positions()[i];
            let (c, r) = (
                (uv.x.floor() as usize).min(1439),
                (uv.y.floor() as usize).min(239),
            );
            let src = map.source_positions()[r * 1440 + c];
            let from_map = DVec2::new(f64::from(src[1]) + 0.5, f64::from(src[0]) + 0.5);
            // Half an ER pixel is 0.125 deg: ~1.1 px of arc at the outer radius (500 px) and
            // up to ~1.7 px radially where the lens stretches most.
            assert!(
                (from_map - raw.positions()[i]).length() < 2.0,
                "voxel {i}: {from_map} vs {}",
                raw.positions()[i]
            );
            // Exactly: the ER position's direction seen through the lens is the raw position.
            let through_lens = pal
                .pixel(er.direction(uv))
                .map(ocam::ocam_to_continuous)
                .unwrap();
            assert!(
                (through_lens - raw.positions()[i]).length() < 1e-6,
                "voxel {i}"
            );
            checked += 1;
        }
    }
    assert!(checked > 1000, "{checked}");
}
