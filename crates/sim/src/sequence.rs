//! Simulating whole sequences into the H3O and QuadOcc layouts ([`crate::dataset`]).

use std::path::Path;

use glam::DAffine3;
use ocam::{Equirect, Precision, SyntheticPal, SyntheticPalParams, UnwarpMap};
use serde_json::json;
use voxel::CartesianGrid;

use crate::class::Taxonomy;
use crate::dataset::{
    self, ActorBox, DatasetError, FrameTruth, Staged, err, frame_name, grid_json, mat4_json,
    mat4_of,
};
use crate::pcd::{self, PcdEncoding};
use crate::render::{self, ErCamera, LidarConfig};
use crate::rng::mix64;
use crate::world::{Preset, World, flip_y};

/// How to simulate a sequence.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SimOptions {
    /// Frames to write.
    pub frames: usize,
    /// ER size `[W, H]`: the H3O full-sphere panorama, or the QuadOcc unwrap.
    pub size: [u32; 2],
    /// Simulation tick rate, Hz.
    pub tick_rate: f64,
    /// QuadOcc raw annulus side, pixels.
    pub raw_size: u32,
    /// QuadOcc LiDAR `.pcd` encoding.
    pub pcd: PcdEncoding,
    /// The LiDAR.
    pub lidar: LidarConfig,
    /// The native occupancy grid recorded in `sequence_meta.json`.
    pub grid: CartesianGrid,
}

impl SimOptions {
    /// Defaults for `preset` with `frames` frames: H3O 1024x512 full sphere; QuadOcc 1440x240
    /// unwrap (-50..+10 deg) of a 1024x1024 annulus; 10 Hz; binary PCD.
    pub fn new(preset: Preset, frames: usize) -> Self {
        Self {
            frames,
            size: match preset {
                Preset::H3o => [1024, 512],
                Preset::QuadOcc => [1440, 240],
            },
            tick_rate: 10.0,
            raw_size: 1024,
            pcd: PcdEncoding::Binary,
            lidar: LidarConfig::default(),
            grid: CartesianGrid::paper(0.4).expect("the paper grid is valid"),
        }
    }
}

/// The seed of sequence `index` of a dataset seeded with `seed`.
pub fn sequence_seed(seed: u64, index: usize) -> u64 {
    mix64(seed ^ mix64(index as u64 + 1))
}

/// The QuadOcc unwrap band: elevation -50..+10 deg (the public QuadOcc unwrap).
pub const UNFOLD_ELEVATION_DEG: [f64; 2] = [-50.0, 10.0];

fn common_meta(
    world: &World,
    preset: Preset,
    index: usize,
    opts: &SimOptions,
    elevation_deg: [f64; 2],
    taxonomy: Taxonomy,
) -> serde_json::Value {
    let look = world.look;
    let bob = world.ego.bob;
    json!({
        "preset": preset.name(),
        "scene_id": world.scene_id,
        "seed": world.seed,
        "sequence": index,
        "frames": opts.frames,
        "tick_rate_hz": opts.tick_rate,
        "time_of_day": look.time.name(),
        "weather": {"type": look.weather.name(), "fog_density": look.fog_density, "rain_intensity": look.rain_intensity},
        "image_size": opts.size,
        "elevation_deg": elevation_deg,
        "grid": grid_json(&opts.grid),
        "classes": taxonomy.class_set().name,
        "class_names": taxonomy.class_set().names,
        "camera_height_m": bob.z0,
        "gait_bob": {"amplitude_m": bob.amplitude, "frequency_hz": bob.frequency, "speed_mps": bob.speed, "phase_rad": bob.phase},
        "ego": {"mean_speed_mps": world.ego.v_mean, "lane_y_m": world.ego.lane_y},
    })
}

fn actor_boxes(world: &World, t: f64) -> Vec<ActorBox> {
    world
        .actors
        .iter()
        .map(|a| ActorBox {
            id: a.id,
            class: a.class.h3o_id(),
            t_world_box: a.pose(t).affine(),
            extent: a.half_extent,
        })
        .collect()
}

/// Simulates `world` into an H3O sequence folder `dir` (module docs of [`crate::dataset`]);
/// `progress` is called after each frame. `sequence_meta.json` is written last.
pub fn write_h3o_sequence(
    out: &Staged,
    dir: &Path,
    world: &World,
    index: usize,
    opts: &SimOptions,
    progress: &mut dyn FnMut(),
) -> Result<(), DatasetError> {
    let [w, h] = opts.size;
    let er = Equirect::full_sphere(w, h).map_err(|e| err(dir, format!("bad image size: {e}")))?;
    let camera = ErCamera::new(er);
    for i in 0..opts.frames {
        let t = i as f64 / opts.tick_rate;
        let snap = world.snapshot(t);
        let (pose, speed) = world.ego.state(t);
        let img = camera.render(
            &snap,
            &pose,
            &world.look,
            &world.lights,
            world.seed,
            i as u32,
        );
        dataset::write_png_u8(
            out,
            &dir.join("panorama_rgb").join(frame_name(i, "png")),
            [w, h],
            3,
            &img.rgb,
        )?;
        dataset::write_f32_map(
            out,
            &dir.join("depth").join(frame_name(i, "npy")),
            w,
            h,
            &img.depth,
        )?;
        dataset::write_png_u8(
            out,
            &dir.join("semantic").join(frame_name(i, "png")),
            [w, h],
            1,
            &img.labels(Taxonomy::H3o),
        )?;
        let truth = FrameTruth {
            frame: i,
            time: t,
            t_world_cam: pose.affine() * flip_y(),
            actors: actor_boxes(world, t),
            ego_speed: speed,
        };
        dataset::write_file(
            out,
            &dir.join("ground_truth").join(frame_name(i, "json")),
            truth.to_json().as_bytes(),
        )?;
        progress();
    }
    let meta = common_meta(
        world,
        Preset::H3o,
        index,
        opts,
        [-90.0, 90.0],
        Taxonomy::H3o,
    );
    let text = serde_json::to_string_pretty(&meta).unwrap_or_default() + "\n";
    dataset::write_file(out, &dir.join("sequence_meta.json"), text.as_bytes())
}

/// The synthetic PAL of a QuadOcc sequence with an annulus of side `raw` pixels.
pub fn quadocc_pal(raw: u32) -> Result<SyntheticPal, String> {
    let side = f64::from(raw);
    SyntheticPal::new(SyntheticPalParams {
        width: raw,
        height: raw,
        el_min: UNFOLD_ELEVATION_DEG[0].to_radians(),
        el_max: UNFOLD_ELEVATION_DEG[1].to_radians(),
        r_inner: 0.156 * side,
        r_outer: 0.488 * side,
        invpol_tolerance_px: 1e-4,
    })
    .map_err(|e| e.to_string())
}

/// Simulates `world` into a QuadOcc sequence folder `dir` (module docs of
/// [`crate::dataset`]); `progress` is called after each frame. `sequence_meta.json` is
/// written last.
pub fn write_quadocc_sequence(
    out: &Staged,
    dir: &Path,
    world: &World,
    index: usize,
    opts: &SimOptions,
    progress: &mut dyn FnMut(),
) -> Result<(), DatasetError> {
    let [w, h] = opts.size;
    let band = UNFOLD_ELEVATION_DEG.map(f64::to_radians);
    let er =
        Equirect::panorama(w, h, band).map_err(|e| err(dir, format!("bad image size: {e}")))?;
    let pal = quadocc_pal(opts.raw_size)
        .map_err(|e| err(dir, format!("bad raw size {}: {e}", opts.raw_size)))?;
    let unwarp = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c))
        .map_err(|e| err(dir, e.to_string()))?;
    let camera = ErCamera::new(er);
    let calib = dir.join("calib_results.txt");
    dataset::write_file(
        out,
        &calib,
        pal.model.to_calib_string(Precision::RoundTrip).as_bytes(),
    )?;
    let t_grid_cam = DAffine3::from_mat3(pal.rotation);
    let t_cam_lidar = t_grid_cam.inverse() * opts.lidar.mount;
    let extrinsics = json!({
        "T_cam_lidar": mat4_json(mat4_of(t_cam_lidar)),
        "T_grid_cam": mat4_json(mat4_of(t_grid_cam)),
        "note": "T_cam_lidar: LiDAR frame to the OCam toolbox camera frame of calib_results.txt; T_grid_cam: that camera frame to the body/grid frame (X forward, Y left, Z up) at the camera centre",
    });
    dataset::write_file(
        out,
        &dir.join("lidar_to_camera.json"),
        (serde_json::to_string_pretty(&extrinsics).unwrap_or_default() + "\n").as_bytes(),
    )?;
    let mut poses = Vec::with_capacity(opts.frames);
    let raw = opts.raw_size;
    for i in 0..opts.frames {
        let t = i as f64 / opts.tick_rate;
        let snap = world.snapshot(t);
        let (pose, _) = world.ego.state(t);
        let annulus = render::render_pal(
            &snap,
            &pal,
            &pose,
            &world.look,
            &world.lights,
            world.seed,
            i as u32,
        );
        dataset::write_png_u8(
            out,
            &dir.join("images_raw").join(frame_name(i, "png")),
            [raw, raw],
            3,
            &annulus,
        )?;
        let mut unfold = vec![0u8; w as usize * h as usize * 3];
        unwarp
            .remap_rgb8(&annulus, &mut unfold)
            .map_err(|e| err(dir, e.to_string()))?;
        dataset::write_png_u8(
            out,
            &dir.join("images_unfold").join(frame_name(i, "png")),
            [w, h],
            3,
            &unfold,
        )?;
        let seg = camera.render(
            &snap,
            &pose,
            &world.look,
            &world.lights,
            world.seed,
            i as u32,
        );
        dataset::write_png_u8(
            out,
            &dir.join("semantic").join(frame_name(i, "png")),
            [w, h],
            1,
            &seg.labels(Taxonomy::QuadOcc),
        )?;
        let q = render::confidence_map(
            &seg.labels(Taxonomy::QuadOcc),
            w as usize,
            h as usize,
            true,
            &world.look,
            world.seed,
            i as u32,
        );
        dataset::write_f32_map(
            out,
            &dir.join("confidence").join(frame_name(i, "npy")),
            w,
            h,
            &q,
        )?;
        let scan = render::lidar_scan(&snap, &pose, &opts.lidar, world.seed, i as u64);
        let records: Vec<[f32; 4]> = scan
            .iter()
            .map(|p| [p.position.x, p.position.y, p.position.z, p.intensity])
            .collect();
        dataset::write_file(
            out,
            &dir.join("lidar").join(frame_name(i, "pcd")),
            &pcd::write_xyzi(&records, opts.pcd),
        )?;
        poses.push(pose.affine());
        progress();
    }
    dataset::write_file(
        out,
        &dir.join("poses.txt"),
        dataset::poses_text(&poses).as_bytes(),
    )?;
    let mut meta = common_meta(
        world,
        Preset::QuadOcc,
        index,
        opts,
        UNFOLD_ELEVATION_DEG,
        Taxonomy::QuadOcc,
    );
    meta["raw_size"] = json!([raw, raw]);
    meta["annulus_px"] = json!([pal.params.r_inner, pal.params.r_outer]);
    let l = opts.lidar;
    meta["lidar"] = json!({
        "model": "Livox Mid-360-like (R2 low-discrepancy, non-repetitive)",
        "points_per_scan": l.points,
        "elevation_deg": [l.elevation[0].to_degrees(), l.elevation[1].to_degrees()],
        "range_m": [l.min_range, l.max_range],
        "noise_sigma_m": l.noise_sigma,
    });
    let text = serde_json::to_string_pretty(&meta).unwrap_or_default() + "\n";
    dataset::write_file(out, &dir.join("sequence_meta.json"), text.as_bytes())
}
