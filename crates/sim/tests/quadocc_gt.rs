//! The QuadOcc pipeline: label transfer through the PAL model and the gated mode filter.

mod common;

use common::temp_dir;
use sim::dataset::{self, frame_name};
use sim::gt_quadocc::{QuadOccGtConfig, frame_result, load_sequence};
use sim::render::lidar_scan;
use sim::sequence::{SimOptions, write_quadocc_sequence};
use sim::{Preset, SceneConfig, SimClass, World};
use voxel::UNKNOWN;

fn small_sequence(name: &str, seed: u64, frames: usize) -> (std::path::PathBuf, World, SimOptions) {
    let dir = temp_dir(name);
    let world = World::generate(
        seed,
        &SceneConfig::new(Preset::QuadOcc, frames as f64 / 10.0),
    );
    let mut opts = SimOptions::new(Preset::QuadOcc, frames);
    opts.size = [720, 120];
    opts.raw_size = 512;
    opts.lidar.points = 6000;
    let staged = dataset::Staged::new();
    write_quadocc_sequence(&staged, &dir, &world, 0, &opts, &mut || {}).unwrap();
    staged.commit().unwrap();
    (dir, world, opts)
}

#[test]
fn labels_transferred_through_the_pal_agree_with_the_rendered_semantics() {
    let (dir, world, opts) = small_sequence("transfer", 5, 3);
    let seq = load_sequence(&dir).unwrap();
    let [w, h] = opts.size;
    let (mut agree, mut total) = (0usize, 0usize);
    for i in 0..3 {
        let sem =
            dataset::read_png_labels(&dir.join("semantic").join(frame_name(i, "png")), w, h, 6)
                .unwrap();
        let conf = dataset::read_f32_map(&dir.join("confidence").join(frame_name(i, "npy")), w, h)
            .unwrap();
        let t = i as f64 / 10.0;
        let scan = lidar_scan(
            &world.snapshot(t),
            &world.ego.state(t).0,
            &opts.lidar,
            world.seed,
            i as u64,
        );
        for p in &scan {
            let Some(class) = SimClass::from_code(p.class) else {
                continue;
            };
            if let Some((label, _)) = seq.rig.transfer(p.position.as_dvec3(), &sem, &conf) {
                total += 1;
                agree += usize::from(label == class.quadocc_id());
            }
        }
    }
    let rate = agree as f64 / total.max(1) as f64;
    println!(
        "QuadOcc label transfer: {agree}/{total} = {:.2}% of LiDAR points in the PAL view agree with the rendered semantics",
        100.0 * rate
    );
    assert!(total > 3000, "enough points in view ({total})");
    assert!(rate >= 0.98, "{rate}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_mode_filter_fills_holes_without_changing_voted_voxels() {
    let (dir, _, _) = small_sequence("mode", 6, 5);
    let seq = load_sequence(&dir).unwrap();
    let cfg = QuadOccGtConfig {
        half_window: 2,
        ..QuadOccGtConfig::default()
    };
    let r = frame_result(&seq, 2, &seq.meta.grid, &cfg).unwrap();
    let (mut holes, mut filled, mut changed) = (0, 0, 0);
    for ((&a, &b), &gate) in r
        .v_agg
        .as_slice()
        .iter()
        .zip(r.v_ref.as_slice())
        .zip(&r.gate)
    {
        if gate {
            holes += 1;
            filled += usize::from(b != UNKNOWN);
        } else if a != b {
            changed += 1;
        }
    }
    let voted = r.gate.iter().filter(|g| !**g).count();
    println!(
        "QuadOcc mode filter: {filled} of {holes} unobserved voxels filled, {changed} of {voted} observed voxels changed, {} flagged for review",
        r.flagged.len()
    );
    assert_eq!(changed, 0);
    assert!(filled > 0 && holes > 0);
    // Observed classes and empty space are both there.
    assert!(
        r.v_agg.as_slice().contains(&0) && r.v_agg.as_slice().iter().any(|&l| (1..=6).contains(&l))
    );
    let _ = std::fs::remove_dir_all(&dir);
}
