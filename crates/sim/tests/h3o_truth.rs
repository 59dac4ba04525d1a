//! The H3O pipeline against the simulator's true geometry: static scenes, moving actors
//! (no ghost trails) and a hand-built two-plane scene.

mod common;

use common::*;
use glam::{DVec3, Vec3};
use ocam::Equirect;
use serde_json::json;
use sim::dataset::{self, FrameTruth, frame_name, grid_json};
use sim::geom::Shape;
use sim::gt_h3o::{H3oGtConfig, grid_from_world};
use sim::truth::{TruthConfig, visible_surface_volume};
use sim::world::{Ground, Road};
use sim::{ErCamera, Pose, SimClass, Snapshot, Taxonomy, flip_y};
use voxel::CartesianGrid;
use voxel::gt::Obb;

#[test]
fn static_scenes_match_the_true_surfaces() {
    for seed in [11u64, 14] {
        let dir = temp_dir(&format!("static-{seed}"));
        let frames = 20;
        let world = h3o_sequence(&dir, seed, frames, [768, 384], false, false);
        let cfg = H3oGtConfig {
            window: frames,
            ..H3oGtConfig::default()
        };
        let tau = frames / 2;
        let (seq, gt) = native_gt(&dir, tau, &cfg);
        let t = tau as f64 / 10.0;
        let pose = world.ego.state(t).0;
        let cams: Vec<Vec3> = (0..frames)
            .step_by(3)
            .map(|i| world.ego.state(i as f64 / 10.0).0.position.as_vec3())
            .collect();
        let truth = visible_surface_volume(
            &world.snapshot(t),
            &seq.meta.grid,
            &pose.affine(),
            &cams,
            &TruthConfig::default(),
        );
        let buildings = truth.as_slice().iter().filter(|&&l| l == 3).count();
        assert!(
            buildings > 100,
            "seed {seed}: a scene with buildings in range ({buildings})"
        );
        let (iou, agree, n) = compare(&gt, &truth, &xy_mask(&seq.meta.grid, 12.8));
        println!(
            "static scene seed {seed}: occupied IoU {:.2}%, semantic agreement {:.2}% over {n} voxels",
            100.0 * iou,
            100.0 * agree
        );
        assert!(iou >= 0.90, "IoU {iou}");
        assert!(agree >= 0.95, "agreement {agree}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}

/// Dynamic-class voxels of `gt` outside every scaled OBB of the reference frame, and all
/// dynamic-class voxels.
fn ghosts(
    seq: &sim::gt_h3o::H3oSequence,
    tau: usize,
    gt: &voxel::LabelVolume,
    cfg: &H3oGtConfig,
) -> (usize, usize) {
    let truth = &seq.frames[tau].truth;
    let g = grid_from_world(truth);
    let grid = seq.meta.grid;
    let (s, m) = cfg.transport_roi;
    let boxes: Vec<Obb> = truth
        .actors
        .iter()
        .map(|a| Obb {
            pose: g * a.t_world_box,
            half_extent: a.extent,
        })
        .collect();
    let (mut outside, mut dynamic) = (0, 0);
    for (n, &l) in gt.as_slice().iter().enumerate() {
        if Taxonomy::H3o.is_dynamic(l) {
            dynamic += 1;
            let c = grid.centroid(grid.unlinear(n));
            if !boxes.iter().any(|b| b.contains_scaled(c, s, m)) {
                outside += 1;
            }
        }
    }
    (outside, dynamic)
}

#[test]
fn obb_transport_leaves_no_ghost_trails() {
    let dir = temp_dir("ghosts");
    let frames = 30;
    h3o_sequence(&dir, 21, frames, [512, 256], true, true);
    let mut cfg = H3oGtConfig {
        window: frames,
        ..H3oGtConfig::default()
    };
    let (mut with, mut without) = ((0, 0), (0, 0));
    for tau in [5, 15, 25] {
        cfg.transport = true;
        let (seq, gt) = native_gt(&dir, tau, &cfg);
        let g = ghosts(&seq, tau, &gt, &cfg);
        with = (with.0 + g.0, with.1 + g.1);
        cfg.transport = false;
        let (seq, gt) = native_gt(&dir, tau, &cfg);
        let g = ghosts(&seq, tau, &gt, &cfg);
        without = (without.0 + g.0, without.1 + g.1);
    }
    let ratio = |g: (usize, usize)| g.0 as f64 / g.1.max(1) as f64;
    println!(
        "moving actors: dynamic voxels outside the scaled OBBs {}/{} = {:.2}% with OBB transport, {}/{} = {:.2}% without",
        with.0,
        with.1,
        100.0 * ratio(with),
        without.0,
        without.1,
        100.0 * ratio(without)
    );
    assert!(with.1 > 50, "the scene has dynamic voxels ({})", with.1);
    assert!(ratio(with) < 0.01);
    assert!(
        ratio(without) > 0.05,
        "without transport the trails show (the test has teeth)"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn two_planes_give_exactly_the_expected_voxels() {
    // Ground z = 0 (all road), a wall whose face is at x = 6.01 m; camera at 1.19 m, still.
    let dir = temp_dir("two-planes");
    let ground = Ground {
        roads: vec![Road {
            along_x: true,
            centre: 0.0,
            half_width: 1e6,
        }],
        sidewalk: 0.0,
    };
    let wall = Shape::Box {
        centre: Vec3::new(7.01, 0.0, 5.0),
        cos: 1.0,
        sin: 0.0,
        half: Vec3::new(1.0, 60.0, 5.0),
    };
    let snap = Snapshot::from_shapes(vec![(wall, SimClass::Building)], ground);
    let (w, h) = (1024, 512);
    let camera = ErCamera::new(Equirect::full_sphere(w, h).unwrap());
    let pose = Pose {
        position: DVec3::new(0.0, 0.0, 1.19),
        yaw: 0.0,
    };
    let look = sim::Look {
        time: sim::TimeOfDay::Day,
        weather: sim::Weather::Clear,
        fog_density: 0.0,
        rain_intensity: 0.0,
    };
    let img = camera.render(&snap, &pose, &look, &[], 0, 0);
    let staged = dataset::Staged::new();
    dataset::write_png_u8(
        &staged,
        &dir.join("semantic").join(frame_name(0, "png")),
        [w, h],
        1,
        &img.labels(Taxonomy::H3o),
    )
    .unwrap();
    dataset::write_f32_map(
        &staged,
        &dir.join("depth").join(frame_name(0, "npy")),
        w,
        h,
        &img.depth,
    )
    .unwrap();
    let truth = FrameTruth {
        frame: 0,
        time: 0.0,
        t_world_cam: pose.affine() * flip_y(),
        actors: vec![],
        ego_speed: 0.0,
    };
    dataset::write_file(
        &staged,
        &dir.join("ground_truth").join(frame_name(0, "json")),
        truth.to_json().as_bytes(),
    )
    .unwrap();
    let grid =
        CartesianGrid::new(DVec3::new(-6.4, -6.4, -2.0), DVec3::new(6.4, 6.4, 1.2), 0.4).unwrap();
    let meta = json!({"preset": "h3o", "frames": 1, "image_size": [w, h], "elevation_deg": [-90.0, 90.0], "grid": grid_json(&grid), "tick_rate_hz": 10.0});
    dataset::write_file(
        &staged,
        &dir.join("sequence_meta.json"),
        meta.to_string().as_bytes(),
    )
    .unwrap();
    staged.commit().unwrap();
    let cfg = H3oGtConfig {
        window: 1,
        ..H3oGtConfig::default()
    };
    let (_, gt) = native_gt(&dir, 0, &cfg);
    let mut expected = voxel::LabelVolume::filled(grid.dims(), 0);
    for i in 0..32 {
        for j in 0..32 {
            if i < 31 {
                expected.set([i, j, 2], 1);
            } else {
                for k in 2..8 {
                    expected.set([i, j, k], 3);
                }
            }
        }
    }
    let wrong: Vec<([usize; 3], u8, u8)> = (0..grid.len())
        .filter(|&n| gt.as_slice()[n] != expected.as_slice()[n])
        .map(|n| (grid.unlinear(n), gt.as_slice()[n], expected.as_slice()[n]))
        .collect();
    assert!(
        wrong.is_empty(),
        "{} voxels differ, e.g. {:?}",
        wrong.len(),
        &wrong[..wrong.len().min(8)]
    );
    let _ = std::fs::remove_dir_all(&dir);
}
