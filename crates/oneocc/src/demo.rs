//! `oneocc demo`: the README's main job. From nothing: simulates a fresh H3O-style scene (a
//! seed the shipped model never saw), builds its ground truth (supplementary Sec. 5), runs the
//! shipped network on the CPU backend (and on a Vulkan GPU where there is one), and prints the
//! metrics (P, R, IoU, per-class IoU, mIoU), the stage timings and where the pictures are.
//! `--preset quadocc` does the same for a quadruped's PAL ([`crate::demo_quadocc`]); the
//! helpers here (frame choice, the parallel ground truth, the Vulkan check, the report) serve
//! both.

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use image::{Rgb, RgbImage};
use model::{ModelConfig, StageTimes, Tables, ViewName, Weights};
use sim::gt_h3o::{H3oGtConfig, Resolution, load_sequence, reference_volumes};
use sim::sequence::{SimOptions, sequence_seed, write_h3o_sequence};
use sim::{LookChoices, Preset, SceneConfig, TimeOfDay, Weather, World};
use voxel::metrics::{Confusion, Scores};
use voxel::{ClassSet, LabelVolume};

use oneocc::infer::{AnyNet, BackendArg, ModelChoice, TINY, input_of, median_times};

use crate::eval_cmd::scores_table;
use crate::io::{fit_image, read_rgb, write_json, write_png, write_sidecar, write_volume};
use crate::picture::prediction_picture;
use crate::predict_cmd::{equirect_of, infer_frame};
use crate::progress::Progress;

/// Which demo `--preset` runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum DemoPreset {
    /// A street scene seen by a full-sphere ER camera, the shipped `tiny` model.
    H3o,
    /// A quadruped's PAL: raw annulus + LiDAR ground truth, the shipped `tiny-quadocc` model
    /// through `predict --raw --calib`'s code path.
    Quadocc,
}

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Which scene and model: `h3o` (a full-sphere ER panorama, `tiny`) or `quadocc` (a PAL
    /// annulus with LiDAR ground truth, `tiny-quadocc`).
    #[arg(long, value_enum, default_value = "h3o")]
    pub preset: DemoPreset,
    /// Output folder (created if missing): the simulated sequence, its ground truth, the
    /// predictions, the pictures and `metrics.json` [default: oneocc-demo, or
    /// oneocc-demo-quadocc with --preset quadocc].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Scene seed (the shipped models were trained on seeds 1001, 2002 and 3003).
    #[arg(long, default_value_t = 777)]
    pub seed: u64,
    /// Frames to simulate (10 Hz); the ground truth of a frame uses up to 50 (H3O) or 11
    /// (QuadOcc) around it.
    #[arg(long, default_value_t = 40)]
    pub frames: usize,
    /// Evaluate every N-th frame (skipping the first and last few, whose windows are short).
    #[arg(long, default_value_t = 4)]
    pub every: usize,
    /// Unseen conditions instead of day / dusk clear: night, fog or rain (H3O's held-out
    /// split), night in rain (QuadOcc's held-out split).
    #[arg(long)]
    pub heter: bool,
    /// Backend beside the CPU: `auto` adds Vulkan on a hardware GPU, `vulkan` forces it (a
    /// software device such as lavapipe takes tens of seconds per frame), `cpu` skips it.
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendArg,
    /// Network configuration (default: the preset's shipped model's).
    #[arg(long)]
    pub config: Option<String>,
    /// Weights (default: the shipped model).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

impl DemoArgs {
    /// The model of `--config` / `--weights`, defaulting to the shipped model `default`.
    pub fn model(&self, default: &str) -> Result<(ModelConfig, Weights)> {
        ModelChoice {
            model: None,
            config: self.config.as_deref(),
            weights: self.weights.as_deref(),
            default,
        }
        .load()
    }

    /// The output folder: `--out`, or the preset's default.
    pub fn out_dir(&self) -> PathBuf {
        self.out.clone().unwrap_or_else(|| {
            PathBuf::from(match self.preset {
                DemoPreset::H3o => "oneocc-demo",
                DemoPreset::Quadocc => "oneocc-demo-quadocc",
            })
        })
    }

    /// The scene's looks (times of day, weathers): `heter` with `--heter`, else `homo`.
    pub fn looks(
        &self,
        homo: (&[TimeOfDay], &[Weather]),
        heter: (&[TimeOfDay], &[Weather]),
    ) -> LookChoices {
        let (times, weathers) = if self.heter { heter } else { homo };
        LookChoices::new(times, weathers).expect("non-empty lists")
    }
}

/// The frames scored: every `every`-th, away from both ends of the sequence.
pub fn scored_frames(frames: usize, every: usize) -> Vec<usize> {
    let margin = (frames / 8).min(5);
    (margin..frames.saturating_sub(margin))
        .filter(|f| (f - margin).is_multiple_of(every.max(1)))
        .collect()
}

/// `top` above `bottom`, centred, on the picture strip colour.
pub fn stack(top: &RgbImage, bottom: &RgbImage) -> RgbImage {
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

/// `OUT/seq` as an empty folder (the previous demo's sequence removed), with `OUT/pred/` and
/// `OUT/pictures/` created.
pub fn fresh_sequence_folder(args: &DemoArgs, seq: &str) -> Result<PathBuf> {
    let out = args.out_dir();
    let seq_dir = out.join(seq);
    if seq_dir.exists() {
        std::fs::remove_dir_all(&seq_dir)
            .with_context(|| format!("{}: cannot clear the previous demo", seq_dir.display()))?;
    }
    for dir in [out.join("pred"), out.join("pictures")] {
        std::fs::create_dir_all(&dir)
            .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    }
    Ok(seq_dir)
}

/// `job(frame)` for every frame of `frames` on the cores of the current rayon pool
/// (`sim::parallel::par_frames`), with a progress bar `label`; the results in frame order, or
/// the first error (after which no worker starts a frame).
pub fn par_frames<T: Send>(
    frames: &[usize],
    label: &'static str,
    job: impl Fn(usize) -> Result<T> + Sync,
) -> Result<Vec<(usize, T)>> {
    let progress = Mutex::new(Progress::new(label, frames.len()));
    let tick = || progress.lock().expect("lock").tick();
    let done = sim::parallel::par_frames(frames.len(), |i| job(frames[i]), &tick)?;
    let mut done: Vec<(usize, T)> = frames.iter().copied().zip(done).collect();
    done.sort_by_key(|(f, _)| *f);
    Ok(done)
}

/// Writes the ground-truth volumes as `dir/%06d.npy`.
pub fn write_volumes(dir: &Path, volumes: &[(usize, LabelVolume)]) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create folder", dir.display()))?;
    for (f, v) in volumes {
        write_volume(&dir.join(format!("{f:06}.npy")), v)?;
    }
    Ok(())
}

/// What the network did on the scored frames.
pub struct Tally {
    /// Prediction against ground truth, summed over the frames.
    pub confusion: Confusion,
    /// The CPU backend's stage times per frame.
    pub times: Vec<StageTimes>,
    /// The network's (ER, raw) images per frame, for the Vulkan check.
    pub images: Vec<(Option<RgbImage>, Option<RgbImage>)>,
    /// The CPU backend's labels per frame.
    pub labels: Vec<LabelVolume>,
}

impl Tally {
    /// An empty tally over `classes`.
    pub fn new(classes: &ClassSet) -> Self {
        Self {
            confusion: Confusion::new(classes.len()),
            times: Vec::new(),
            images: Vec::new(),
            labels: Vec::new(),
        }
    }

    /// Runs `net` on one frame's images (timed), scores it against `gt` and keeps it; the
    /// prediction.
    pub fn frame(
        &mut self,
        net: &mut AnyNet,
        config: &ModelConfig,
        images: (Option<RgbImage>, Option<RgbImage>),
        gt: &LabelVolume,
    ) -> Result<LabelVolume> {
        let (er, raw) = &images;
        let volume = infer_frame(
            net,
            config,
            er.as_ref(),
            raw.as_ref(),
            Some(&mut self.times),
        )?;
        self.confusion.add(volume.as_slice(), gt.as_slice(), None)?;
        self.images.push(images);
        self.labels.push(volume.clone());
        Ok(volume)
    }
}

/// The demo's scene, for the report.
pub struct SceneInfo {
    /// The seed.
    pub seed: u64,
    /// Time of day and weather names.
    pub look: [&'static str; 2],
    /// The scored frames.
    pub frames: Vec<usize>,
}

impl SceneInfo {
    /// The scene of seed `seed` with its look, scored on the frames of `gts`.
    pub fn new<T>(seed: u64, look: &sim::world::Look, gts: &[(usize, T)]) -> Self {
        Self {
            seed,
            look: [look.time.name(), look.weather.name()],
            frames: gts.iter().map(|(f, _)| *f).collect(),
        }
    }
}

/// The end of a demo: the Vulkan comparison when `which` asks for it ([`vulkan_check`]),
/// then [`report`]; returns the path of `metrics.json`.
pub fn conclude(
    out: &Path,
    title: &str,
    which: BackendArg,
    (config, weights, tables): (&ModelConfig, &Weights, &Tables),
    scene: &SceneInfo,
    tally: &Tally,
    cpu: &AnyNet,
) -> Result<PathBuf> {
    let vulkan = vulkan_check(which, config, weights, tables, tally)?;
    report(out, title, config, scene, tally, cpu, vulkan.as_ref())
}

/// Prints the metrics table, the stage timings (and the Vulkan comparison) under `title`,
/// and writes `out/metrics.json`: seed, look, frames, P, R, IoU, mIoU, per-class IoU, the
/// CPU stage medians and the Vulkan agreement.
fn report(
    out: &Path,
    title: &str,
    config: &ModelConfig,
    scene: &SceneInfo,
    tally: &Tally,
    cpu: &AnyNet,
    vulkan: Option<&(String, StageTimes, f64)>,
) -> Result<PathBuf> {
    let class_set = config.classes.set();
    let scores: Scores = tally.confusion.scores();
    println!(
        "\n{title} `{}` on an unseen scene (seed {}, {} / {}), {} frames, {} classes (all values in %)",
        config.name,
        scene.seed,
        scene.look[0],
        scene.look[1],
        scene.frames.len(),
        class_set.name
    );
    print!("{}", scores_table(class_set, &scores));
    let med = median_times(&tally.times);
    println!(
        "\nstage timings, {} (median of {} frames, ms):",
        cpu.describe(),
        tally.times.len()
    );
    println!("{med}");
    if let Some((name, t, agree)) = vulkan {
        println!("\n{name} (ms):\n{t}");
        println!(
            "vulkan vs cpu labels: {:.3}% of voxels agree",
            agree * 100.0
        );
    }
    let doc = serde_json::json!({
        "seed": scene.seed,
        "look": {"time": scene.look[0], "weather": scene.look[1]},
        "frames": scene.frames,
        "precision": scores.precision, "recall": scores.recall, "iou": scores.iou, "miou": scores.miou,
        "miou_present": scores.miou_present,
        "absent_classes": crate::eval_cmd::absent_classes(class_set, &scores),
        "per_class_iou": class_set.names[1..].iter().zip(&scores.per_class_iou)
            .map(|(n, v)| (n.to_string(), serde_json::json!(v))).collect::<serde_json::Map<_, _>>(),
        "cpu_ms": {"enc2d": med.enc2d, "lift2cart": med.lift2cart, "cart2polar": med.cart2polar,
                   "decoder3d": med.decoder3d, "total": med.total},
        "vulkan_agreement": vulkan.map(|v| v.2),
    });
    let path = out.join("metrics.json");
    write_json(&path, &doc)?;
    Ok(path)
}

pub fn run(args: &DemoArgs) -> Result<()> {
    if args.frames < 8 {
        bail!("--frames {} is too few (at least 8)", args.frames);
    }
    crate::limits::at_most("--frames", args.frames, crate::limits::FRAMES)?;
    match args.preset {
        DemoPreset::H3o => run_h3o(args),
        DemoPreset::Quadocc => crate::demo_quadocc::run(args),
    }
}

/// The signature of `sim`'s sequence writers (`write_h3o_sequence`, `write_quadocc_sequence`).
pub type SequenceWriter = fn(
    &sim::dataset::Staged,
    &Path,
    &World,
    usize,
    &SimOptions,
    &mut dyn FnMut(),
) -> Result<(), sim::dataset::DatasetError>;

/// Simulates one sequence of `preset` into `seq_dir` with `write`, its look drawn from `homo`
/// (or `heter` with `--heter`), and says what it made (`frames`: what one frame is).
pub fn simulate(
    args: &DemoArgs,
    seq_dir: &Path,
    preset: Preset,
    looks: [(&[TimeOfDay], &[Weather]); 2],
    write: SequenceWriter,
    frames: impl Fn(&SimOptions) -> String,
) -> Result<World> {
    let opts = SimOptions::new(preset, args.frames);
    let mut scene = SceneConfig::new(preset, args.frames as f64 / opts.tick_rate);
    scene.look_choices = args.looks(looks[0], looks[1]);
    let world = World::generate(sequence_seed(args.seed, 0), &scene);
    let t0 = Instant::now();
    let mut progress = Progress::new("sim", args.frames);
    let staged = sim::dataset::Staged::new();
    write(&staged, seq_dir, &world, 0, &opts, &mut || progress.tick())?;
    crate::io::commit(staged)?;
    eprintln!(
        "demo: scene {} (seed {}), {} / {}, {} actors, {} frames of {} in {:.1} s",
        world.scene_id,
        args.seed,
        world.look.time.name(),
        world.look.weather.name(),
        world.actors.len(),
        args.frames,
        frames(&opts),
        t0.elapsed().as_secs_f64()
    );
    Ok(world)
}

/// Simulates the H3O scene into `seq_dir` (day / dusk clear, or night / dusk in fog or rain).
fn simulate_h3o(args: &DemoArgs, seq_dir: &Path) -> Result<World> {
    let heter: (&[TimeOfDay], &[Weather]) = (
        &[TimeOfDay::Night, TimeOfDay::Dusk],
        &[Weather::Fog, Weather::Rain],
    );
    simulate(
        args,
        seq_dir,
        Preset::H3o,
        [
            (&[TimeOfDay::Day, TimeOfDay::Dusk], &[Weather::Clear]),
            heter,
        ],
        write_h3o_sequence,
        |o| format!("{}x{}", o.size[0], o.size[1]),
    )
}

/// The H3O ground truth of the scored frames (written to `seq_dir/occupancy_gt/`).
fn h3o_ground_truth(
    args: &DemoArgs,
    seq_dir: &Path,
    config: &ModelConfig,
) -> Result<Vec<(usize, LabelVolume)>> {
    let t0 = Instant::now();
    let gt_cfg = H3oGtConfig {
        resolution: Resolution::Native,
        ..H3oGtConfig::default()
    };
    let seq = load_sequence(seq_dir, &gt_cfg)?;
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
    let gts = par_frames(&frames, "ground truth", |f| {
        Ok(reference_volumes(&seq, f, &[grid], &gt_cfg)?.remove(0))
    })?;
    write_volumes(&seq_dir.join("occupancy_gt"), &gts)?;
    eprintln!(
        "demo: ground truth of {} frames (T = {}) in {:.1} s",
        gts.len(),
        gt_cfg.window,
        t0.elapsed().as_secs_f64()
    );
    Ok(gts)
}

fn run_h3o(args: &DemoArgs) -> Result<()> {
    let start = Instant::now();
    let (config, weights) = args.model(TINY)?;
    if config.views() != [ViewName::Er] {
        bail!(
            "the demo simulates an ER panorama only; config `{}` needs a raw view",
            config.name
        );
    }
    let tables = Tables::build(&config, None)?;
    let mut cpu = AnyNet::new(BackendArg::Cpu, &config, &weights, &tables)?;
    let seq_dir = fresh_sequence_folder(args, "seq_0000")?;
    let world = simulate_h3o(args, &seq_dir)?;
    let gts = h3o_ground_truth(args, &seq_dir, &config)?;

    let er_size = config.image_size(ViewName::Er).expect("an ER view");
    let er_model = equirect_of(&config)?;
    let (grid, class_set) = (config.cartesian_grid()?, config.classes.set());
    let out = args.out_dir();
    let (pred_dir, pic_dir) = (out.join("pred"), out.join("pictures"));
    let mut tally = Tally::new(class_set);
    let mut warned = true; // the simulator renders 1024x512 by design: no warning
    let grid_info = oneocc::GridInfo::of(&config, oneocc::DEFAULT_FRAME_ID)?;
    for (f, gt) in &gts {
        let pano_path = seq_dir.join("panorama_rgb").join(format!("{f:06}.png"));
        let pano = read_rgb(&pano_path)?;
        let input = fit_image(pano.clone(), er_size, &pano_path, &mut warned);
        let volume = tally.frame(&mut cpu, &config, (Some(input), None), gt)?;
        write_volume(&pred_dir.join(format!("{f:06}.npy")), &volume)?;
        write_sidecar(
            &pred_dir.join(format!("{f:06}.json")),
            &grid_info,
            &pano_path,
        )?;
        let pic = stack(
            &prediction_picture(&pano, &volume, &grid, &er_model, class_set, "PREDICTION"),
            &prediction_picture(&pano, gt, &grid, &er_model, class_set, "GROUND TRUTH"),
        );
        write_png(&pic_dir.join(format!("{f:06}.png")), &pic)?;
    }
    let scene = SceneInfo::new(args.seed, &world.look, &gts);
    let model = (&config, &weights, &tables);
    let title = "OneOcc demo: shipped model";
    let path = conclude(&out, title, args.backend, model, &scene, &tally, &cpu)?;
    println!(
        "\nwrote {} (pictures: prediction above ground truth), {}, {} in {:.0} s",
        pic_dir.display(),
        pred_dir.display(),
        path.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}

/// Runs the tallied frames on Vulkan when `which` asks for it (or `auto` finds a hardware
/// GPU) and compares the labels with the CPU backend's: `(device, timings, agreement)`.
fn vulkan_check(
    which: BackendArg,
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
    tally: &Tally,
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
    let n = if software { 1 } else { tally.images.len() };
    eprintln!("demo: {} on {n} frame(s)", net.describe());
    let (mut same, mut total) = (0usize, 0usize);
    let mut times = Vec::new();
    for ((er, raw), want) in tally.images.iter().zip(&tally.labels).take(n) {
        let er_in = er.as_ref().map(|i| input_of(config, i)).unwrap_or_default();
        let raw_in = raw.as_ref().map(|i| input_of(config, i));
        if times.is_empty() && !software {
            net.run(&er_in, raw_in.as_deref())?;
        }
        let (labels, t) = net.run_timed(&er_in, raw_in.as_deref())?;
        times.push(t);
        same += labels
            .iter()
            .zip(want.as_slice())
            .filter(|(a, b)| a == b)
            .count();
        total += labels.len();
    }
    Ok(Some((
        net.describe(),
        median_times(&times),
        same as f64 / total.max(1) as f64,
    )))
}

#[cfg(test)]
mod tests {
    use super::par_frames;

    #[test]
    fn frames_come_back_in_order_and_the_first_error_wins() {
        let frames: Vec<usize> = (0..1000).collect();
        let result = par_frames(&frames, "test", |f| {
            anyhow::ensure!(f != 0, "frame {f} failed");
            std::thread::sleep(std::time::Duration::from_millis(2));
            Ok(f)
        });
        assert_eq!(result.unwrap_err().to_string(), "frame 0 failed");
        let some = [4, 9, 2];
        let all = par_frames(&some, "test", |f| Ok(f * 2)).unwrap();
        assert_eq!(all, vec![(2, 4), (4, 8), (9, 18)]);
    }
}
