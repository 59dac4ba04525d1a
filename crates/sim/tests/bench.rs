//! The benchmark (ignored by default; `cargo test -p sim --release --test bench --
//! --ignored --nocapture`): ER rendering frames/s at 1024x512 and H3O ground-truth seconds
//! per frame with T = 50 at 1024x512, on this machine's cores.

mod common;

use std::time::Instant;

use ocam::Equirect;
use sim::gt_h3o::{self, H3oGtConfig};
use sim::{ErCamera, Preset, SceneConfig, World};

#[test]
#[ignore = "benchmark: run with --ignored"]
fn render_and_gt_speed() {
    let world = World::generate(3, &SceneConfig::new(Preset::H3o, 10.0));
    let camera = ErCamera::new(Equirect::full_sphere(1024, 512).unwrap());
    let frames = 20;
    let start = Instant::now();
    for i in 0..frames {
        let t = i as f64 / 10.0;
        let snap = world.snapshot(t);
        let img = camera.render(
            &snap,
            &world.ego.state(t).0,
            &world.look,
            &world.lights,
            world.seed,
            i,
        );
        assert_eq!(img.depth.len(), 1024 * 512);
    }
    let fps = f64::from(frames) / start.elapsed().as_secs_f64();
    println!(
        "render 1024x512 ER (RGB + depth + semantics): {fps:.2} frames/s on {} threads",
        sim::parallel::threads()
    );

    let dir = common::temp_dir("bench");
    let n = 60;
    common::h3o_sequence(&dir, 3, n, [1024, 512], true, true);
    let cfg = H3oGtConfig::default();
    let start = Instant::now();
    let seq = gt_h3o::load_sequence(&dir, &cfg).unwrap();
    let load = start.elapsed().as_secs_f64();
    let grids: Vec<_> = gt_h3o::grids(&seq.meta.grid, cfg.resolution, "")
        .unwrap()
        .into_iter()
        .map(|g| g.0)
        .collect();
    let start = Instant::now();
    let refs = [5usize, 30, 55];
    for &tau in &refs {
        gt_h3o::reference_volumes(&seq, tau, &grids, &cfg).unwrap();
    }
    let per = start.elapsed().as_secs_f64() / refs.len() as f64;
    println!(
        "gt h3o T=50, 1024x512, both resolutions: load {load:.2} s for {n} frames ({:.3} s/frame), {per:.3} s per reference frame on one thread",
        load / n as f64
    );
    let start = Instant::now();
    let staged = sim::dataset::Staged::new();
    let done = gt_h3o::run_sequence(&dir, &cfg, &|| {}, &staged).unwrap();
    staged.commit().unwrap();
    let secs = start.elapsed().as_secs_f64();
    println!(
        "gt h3o run_sequence: {done} frames in {secs:.2} s = {:.3} s per frame (load + votes + writes, all threads)",
        secs / done as f64
    );
    let _ = std::fs::remove_dir_all(&dir);
}
