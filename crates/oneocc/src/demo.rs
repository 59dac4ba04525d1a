//! `oneocc demo`: the README's main job. From nothing: simulates a fresh H3O-style scene (a
//! seed the shipped model never saw), builds its ground truth (supplementary Sec. 5), runs the
//! shipped network on the CPU backend (and on a Vulkan GPU where there is one), and prints the
//! metrics (P, R, IoU, per-class IoU, mIoU), the stage timings and where the pictures are.

use std::path::PathBuf;
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use image::{Rgb, RgbImage};
use model::{StageTimes, Tables, ViewName};
use sim::gt_h3o::{H3oGtConfig, Resolution, load_sequence, reference_volumes};
use sim::sequence::{SimOptions, sequence_seed, write_h3o_sequence};
use sim::{LookChoices, Preset, SceneConfig, TimeOfDay, Weather, World};
use voxel::LabelVolume;
use voxel::metrics::Confusion;

use crate::eval_cmd::scores_table;
use crate::infer::{
    AnyNet, BackendArg, fit_image, input_of, load_config, load_weights, median_times,
};
use crate::io::{read_rgb, write_png, write_volume};
use crate::picture::prediction_picture;
use crate::predict_cmd::equirect_of;
use crate::progress::Progress;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created if missing): the simulated sequence, its ground truth, the
    /// predictions, the pictures and `metrics.json`.
    #[arg(long, default_value = "oneocc-demo")]
    out: PathBuf,
    /// Scene seed (the shipped model was trained on seeds 1001, 2002 and 3003).
    #[arg(long, default_value_t = 777)]
    seed: u64,
    /// Frames to simulate (10 Hz); the ground truth of a frame uses up to 50 around it.
    #[arg(long, default_value_t = 40)]
    frames: usize,
    /// Evaluate every N-th frame (skipping the first and last few, whose windows are short).
    #[arg(long, default_value_t = 4)]
    every: usize,
    /// Unseen conditions (night, fog or rain: the held-out split's) instead of day/dusk clear.
    #[arg(long)]
    heter: bool,
    /// Backend beside the CPU: `auto` adds Vulkan on a hardware GPU, `vulkan` forces it (a
    /// software device such as lavapipe takes tens of seconds per frame), `cpu` skips it.
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
    /// Network configuration (default: the shipped model's).
    #[arg(long)]
    config: Option<String>,
    /// Weights (default: the shipped model).
    #[arg(long)]
    weights: Option<PathBuf>,
}

/// The frames scored: every `every`-th, away from both ends of the sequence.
fn scored_frames(frames: usize, every: usize) -> Vec<usize> {
    let margin = (frames / 8).min(5);
    (margin..frames.saturating_sub(margin))
        .filter(|f| (f - margin) % every.max(1) == 0)
        .collect()
}

/// `top` above `bottom`, centred, on the picture strip colour.
fn stack(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
    let w = top.width().max(bottom.width());
    let mut out = RgbImage::from_pixel(w, top.height() + bottom.height() + 4, Rgb([60, 60, 64]));
    image::imageops::replace(&mut out, top, i64::from((w - top.width()) / 2), 0);
    image::imageops::replace(
        &mut out,
        bottom,
        i64::from((w - bottom.width()) / 2),
        i64::from(top.height() + 4),
    );
    out
}

pub fn run(args: &DemoArgs) -> Result<()> {
    if args.frames < 8 {
        bail!("--frames {} is too few (at least 8)", args.frames);
    }
    let start = Instant::now();
    let config = load_config(args.config.as_deref())?;
    if config.views() != [ViewName::Er] {
        bail!(
            "the demo simulates an ER panorama only; config `{}` needs a raw view",
            config.name
        );
    }
    let weights = load_weights(args.weights.as_deref(), &config)?;
    let tables = Tables::build(&config, None)?;
    let mut cpu = AnyNet::new(BackendArg::Cpu, &config, &weights, &tables)?;

    // 1. A fresh scene.
    let seq_dir = args.out.join("seq_0000");
    if seq_dir.exists() {
        std::fs::remove_dir_all(&seq_dir)
            .with_context(|| format!("{}: cannot clear the previous demo", seq_dir.display()))?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create folder", args.out.display()))?;
    let (times, weathers): (&[TimeOfDay], &[Weather]) = if args.heter {
        (
            &[TimeOfDay::Night, TimeOfDay::Dusk],
            &[Weather::Fog, Weather::Rain],
        )
    } else {
        (&[TimeOfDay::Day, TimeOfDay::Dusk], &[Weather::Clear])
    };
    let opts = SimOptions::new(Preset::H3o, args.frames);
    let mut scene = SceneConfig::new(Preset::H3o, args.frames as f64 / opts.tick_rate);
    scene.look_choices = LookChoices::new(times, weathers).expect("non-empty lists");
    let world = World::generate(sequence_seed(args.seed, 0), &scene);
    let t0 = Instant::now();
    let mut progress = Progress::new("sim", args.frames);
    write_h3o_sequence(&seq_dir, &world, 0, &opts, &mut || progress.tick())?;
    eprintln!(
        "demo: scene {} (seed {}), {} / {}, {} actors, {} frames of {}x{} in {:.1} s",
        world.scene_id,
        args.seed,
        world.look.time.name(),
        world.look.weather.name(),
        world.actors.len(),
        args.frames,
        opts.size[0],
        opts.size[1],
        t0.elapsed().as_secs_f64()
    );

    // 2. Its ground truth at the scored frames.
    let t0 = Instant::now();
    let gt_cfg = H3oGtConfig {
        resolution: Resolution::Native,
        ..H3oGtConfig::default()
    };
    let seq = load_sequence(&seq_dir, &gt_cfg)?;
    let grid = seq.meta.grid;
    if grid != config.cartesian_grid()? {
        bail!(
            "the simulated grid {:?} is not config `{}`'s {:?}",
            grid.dims(),
            config.name,
            config.cartesian_grid()?.dims()
        );
    }
    let frames = scored_frames(args.frames, args.every);
    let gts: Mutex<Vec<(usize, LabelVolume)>> = Mutex::new(Vec::new());
    let next = std::sync::atomic::AtomicUsize::new(0);
    let failure: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let progress = Mutex::new(Progress::new("ground truth", frames.len()));
    let workers = std::thread::available_parallelism()
        .map_or(2, |n| n.get())
        .min(frames.len());
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    if i >= frames.len() {
                        break;
                    }
                    match reference_volumes(&seq, frames[i], &[grid], &gt_cfg) {
                        Ok(mut v) => gts.lock().expect("lock").push((frames[i], v.remove(0))),
                        Err(e) => {
                            *failure.lock().expect("lock") = Some(e.into());
                            break;
                        }
                    }
                    progress.lock().expect("lock").tick();
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().expect("lock") {
        return Err(e);
    }
    let mut gts = gts.into_inner().expect("lock");
    gts.sort_by_key(|(f, _)| *f);
    let gt_dir = seq_dir.join("occupancy_gt");
    std::fs::create_dir_all(&gt_dir)
        .with_context(|| format!("{}: cannot create folder", gt_dir.display()))?;
    for (f, v) in &gts {
        write_volume(&gt_dir.join(format!("{f:06}.npy")), v)?;
    }
    eprintln!(
        "demo: ground truth of {} frames (T = {}) in {:.1} s",
        gts.len(),
        gt_cfg.window,
        t0.elapsed().as_secs_f64()
    );

    // 3. The network on the CPU backend (and Vulkan where asked / available).
    let er_size = config.image_size(ViewName::Er).expect("an ER view");
    let er_model = equirect_of(&config)?;
    let class_set = config.classes.set();
    let pred_dir = args.out.join("pred");
    let pic_dir = args.out.join("pictures");
    std::fs::create_dir_all(&pred_dir)?;
    std::fs::create_dir_all(&pic_dir)?;
    let mut confusion = Confusion::new(class_set.len());
    let mut cpu_times: Vec<StageTimes> = Vec::new();
    let mut inputs = Vec::new();
    let mut cpu_labels = Vec::new();
    let mut warned = true; // the simulator renders 1024x512 by design: no warning
    for (f, gt) in &gts {
        let pano_path = seq_dir.join("panorama_rgb").join(format!("{f:06}.png"));
        let pano = read_rgb(&pano_path)?;
        let input = input_of(
            &config,
            &fit_image(pano.clone(), er_size, &pano_path, &mut warned),
        );
        if cpu_times.is_empty() {
            cpu.run(&input, None)?;
        }
        let (labels, t) = cpu.run_timed(&input, None)?;
        cpu_times.push(t);
        let volume = LabelVolume::from_vec(grid.dims(), labels.clone()).context("output size")?;
        confusion.add(volume.as_slice(), gt.as_slice(), None)?;
        write_volume(&pred_dir.join(format!("{f:06}.npy")), &volume)?;
        let pic = stack(
            &prediction_picture(&pano, &volume, &grid, &er_model, class_set, "PREDICTION"),
            &prediction_picture(&pano, gt, &grid, &er_model, class_set, "GROUND TRUTH"),
        );
        write_png(&pic_dir.join(format!("{f:06}.png")), &pic)?;
        inputs.push(input);
        cpu_labels.push(labels);
    }
    let vulkan = vulkan_check(
        args.backend,
        &config,
        &weights,
        &tables,
        &inputs,
        &cpu_labels,
    )?;

    // 4. The report.
    let scores = confusion.scores();
    println!(
        "\nOneOcc demo: shipped model `{}` on an unseen scene (seed {}, {} / {}), {} frames, \
         {} classes (all values in %)",
        config.name,
        args.seed,
        world.look.time.name(),
        world.look.weather.name(),
        gts.len(),
        class_set.name
    );
    print!("{}", scores_table(class_set, &scores));
    let med = median_times(&cpu_times);
    println!(
        "\nstage timings, {} (median of {} frames, ms):",
        cpu.describe(),
        cpu_times.len()
    );
    println!("{med}");
    if let Some((name, t, agree)) = &vulkan {
        println!("\n{name} (ms):\n{t}");
        println!(
            "vulkan vs cpu labels: {:.3}% of voxels agree",
            agree * 100.0
        );
    }
    let doc = serde_json::json!({
        "seed": args.seed,
        "look": {"time": world.look.time.name(), "weather": world.look.weather.name()},
        "frames": frames,
        "precision": scores.precision, "recall": scores.recall, "iou": scores.iou, "miou": scores.miou,
        "per_class_iou": class_set.names[1..].iter().zip(&scores.per_class_iou)
            .map(|(n, v)| (n.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        "cpu_ms": {"enc2d": med.enc2d, "lift2cart": med.lift2cart, "cart2polar": med.cart2polar,
                   "decoder3d": med.decoder3d, "total": med.total},
        "vulkan_agreement": vulkan.as_ref().map(|v| v.2),
    });
    let path = args.out.join("metrics.json");
    ocam::write_atomic(
        &path,
        (serde_json::to_string_pretty(&doc)? + "\n").as_bytes(),
    )
    .with_context(|| format!("{}: cannot write", path.display()))?;
    println!(
        "\nwrote {} (pictures: prediction above ground truth), {}, {} in {:.0} s",
        pic_dir.display(),
        pred_dir.display(),
        path.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Runs the frames on Vulkan when `which` asks for it (or `auto` finds a hardware GPU) and
/// compares the labels with the CPU backend's: `(device, timings, agreement)`.
fn vulkan_check(
    which: BackendArg,
    config: &model::ModelConfig,
    weights: &model::Weights,
    tables: &Tables,
    inputs: &[Vec<f32>],
    cpu_labels: &[Vec<u8>],
) -> Result<Option<(String, StageTimes, f64)>> {
    if which == BackendArg::Cpu {
        return Ok(None);
    }
    let mut net = match AnyNet::new(which, config, weights, tables) {
        Ok(n @ AnyNet::Vulkan(_)) => n,
        Ok(_) => {
            eprintln!(
                "demo: no hardware Vulkan GPU, so the CPU backend only (`--backend vulkan` runs a software device too)"
            );
            return Ok(None);
        }
        Err(e) => {
            eprintln!("demo: Vulkan skipped: {e:#}");
            return Ok(None);
        }
    };
    let software = !net.on_gpu();
    let n = if software { 1 } else { inputs.len() };
    eprintln!("demo: {} on {n} frame(s)", net.describe());
    let (mut same, mut total) = (0usize, 0usize);
    let mut times = Vec::new();
    for (input, want) in inputs.iter().zip(cpu_labels).take(n) {
        if times.is_empty() && !software {
            net.run(input, None)?;
        }
        let (labels, t) = net.run_timed(input, None)?;
        times.push(t);
        same += labels.iter().zip(want).filter(|(a, b)| a == b).count();
        total += labels.len();
    }
    Ok(Some((
        net.describe(),
        median_times(&times),
        same as f64 / total.max(1) as f64,
    )))
}
