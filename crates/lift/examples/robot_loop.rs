//! A robot loop with the geometry crates only (`ocam`, `voxel`, `lift`): each frame, the
//! camera's pose on a walking robot changes (gait pitch and bob), and the projection table of
//! the paper's voxel grid into the raw camera is rebuilt for it: where every voxel centroid
//! lands and whether the camera sees it.
//!
//! `cargo run --release -p oneocc-lift --example robot_loop [-- calib_results.txt]`
//! (default: the workspace's real 640 x 400 omnidirectional calibration).

use std::time::Instant;

use ocam::glam::{DAffine3, DMat3, DVec3};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let calib = std::env::args().nth(1).unwrap_or_else(|| {
        concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../tests/data/ocam/omni_640x400.txt"
        )
        .into()
    });
    let camera = ocam::OcamModel::load(&calib)?;
    let grid = voxel::CartesianGrid::paper(0.4)?;
    let sign = DVec3::new(2.0, 0.0, 1.0); // a sign 2 m ahead, 1 m above the camera
    println!(
        "{calib}: {}x{}, grid {:?}",
        camera.width(),
        camera.height(),
        grid.dims()
    );
    for frame in 0..10 {
        let t = f64::from(frame) / 10.0; // 10 Hz
        // The camera looks up (a PAL on a quadruped); the gait pitches it by +-2 degrees
        // and bobs it by +-2 cm at 2 Hz.
        let phase = std::f64::consts::TAU * 2.0 * t;
        let pitch = 2f64.to_radians() * phase.sin();
        let rotation = DMat3::from_rotation_y(pitch) * ocam::mount_up();
        let pose = DAffine3 {
            matrix3: rotation,
            translation: DVec3::new(0.0, 0.0, 0.02 * phase.cos()),
        };
        let start = Instant::now();
        let view = lift::View::from(lift::RawView::new(camera.clone(), pose, None)?);
        let table = lift::ProjectionTable::for_grid(&grid, 0, &view)?;
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let seen = view.project(sign);
        let uv = seen.uv.filter(|_| seen.in_fov).map(|p| (p.x, p.y));
        println!(
            "t = {t:.1} s: pitch {:+.2} deg, {} of {} voxels seen, the sign at (u, v) = {uv:.1?} ({ms:.1} ms)",
            pitch.to_degrees(),
            table.visible(),
            table.len()
        );
    }
    Ok(())
}
