//! Helpers shared by the sim integration tests (included with `mod common;`).
#![allow(dead_code)]

use std::path::PathBuf;

use sim::gt_h3o::{self, H3oGtConfig};
use sim::sequence::{SimOptions, write_h3o_sequence};
use sim::{Preset, SceneConfig, World};
use voxel::{CartesianGrid, LabelVolume};

/// A fresh temporary folder for a test.
pub fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("sim-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Simulates an H3O sequence of `frames` frames of `size` into `dir`.
pub fn h3o_sequence(
    dir: &std::path::Path,
    seed: u64,
    frames: usize,
    size: [u32; 2],
    moving: bool,
    parked: bool,
) -> World {
    let mut config = SceneConfig::new(Preset::H3o, frames as f64 / 10.0);
    config.moving_actors = moving;
    config.parked_actors = parked;
    let world = World::generate(seed, &config);
    let mut opts = SimOptions::new(Preset::H3o, frames);
    opts.size = size;
    let staged = sim::dataset::Staged::new();
    write_h3o_sequence(&staged, dir, &world, 0, &opts, &mut || {}).unwrap();
    staged.commit().unwrap();
    world
}

/// IoU of occupied voxels and semantic agreement on voxels both call occupied, within `mask`.
pub fn compare(a: &LabelVolume, b: &LabelVolume, mask: &[bool]) -> (f64, f64, usize) {
    let (mut inter, mut union, mut agree) = (0usize, 0usize, 0usize);
    for ((&x, &y), &m) in a.as_slice().iter().zip(b.as_slice()).zip(mask) {
        if !m {
            continue;
        }
        let (ox, oy) = (x != 0, y != 0);
        if ox || oy {
            union += 1;
        }
        if ox && oy {
            inter += 1;
            if x == y {
                agree += 1;
            }
        }
    }
    (
        inter as f64 / union.max(1) as f64,
        agree as f64 / inter.max(1) as f64,
        union,
    )
}

/// `|x|, |y| <= half` on the centroids of `grid`.
pub fn xy_mask(grid: &CartesianGrid, half: f64) -> Vec<bool> {
    grid.centroids()
        .iter()
        .map(|c| c.x.abs() <= half && c.y.abs() <= half)
        .collect()
}

/// Loads a simulated sequence and builds the native volume of reference frame `tau`.
pub fn native_gt(
    dir: &std::path::Path,
    tau: usize,
    cfg: &H3oGtConfig,
) -> (gt_h3o::H3oSequence, LabelVolume) {
    let seq = gt_h3o::load_sequence(dir, cfg).unwrap();
    let v = gt_h3o::reference_volumes(&seq, tau, &[seq.meta.grid], cfg).unwrap();
    (seq, v.into_iter().next().unwrap())
}
