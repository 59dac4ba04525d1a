//! `oneocc demo --preset quadocc`: the PAL robot end to end. From nothing: simulates a fresh
//! QuadOcc scene (a seed the shipped model never saw: PAL annulus, its unwrap, LiDAR scans),
//! builds its LiDAR-derived ground truth (supplementary Sec. 4, the pipeline of `oneocc gt
//! quadocc`), runs the shipped `tiny-quadocc` model on each raw annulus and its calibration
//! exactly as `oneocc predict --raw --calib` does (the ER strip unwarped from the raw frame,
//! the raw view resized with its calibration), and reports as the H3O demo does, with pictures
//! of the prediction on the raw annulus and on the unwarped strip above the ground truth.

use std::path::Path;
use std::time::Instant;

use anyhow::{Result, bail};
use model::{Classes, ModelConfig, Tables, ViewName};
use sim::gt_quadocc::{QuadOccGtConfig, QuadOccSequence, frame_result, load_sequence};
use sim::sequence::write_quadocc_sequence;
use sim::{Preset, TimeOfDay, Weather, World};
use voxel::LabelVolume;

use crate::demo::{
    DemoArgs, SceneInfo, Tally, conclude, fresh_sequence_folder, par_frames, scored_frames,
    simulate, stack, write_volumes,
};
use crate::io::{raw_camera, read_rgb, write_png, write_sidecar, write_volume};
use crate::picture::{PalFrame, pal_picture};
use crate::predict_cmd::FrameViews;
use oneocc::infer::{AnyNet, BackendArg, TINY_QUADOCC};

/// Simulates the QuadOcc scene (day, or night in rain with `--heter`: the held-out look) into
/// `seq_dir`.
fn simulate_quadocc(args: &DemoArgs, seq_dir: &Path) -> Result<World> {
    simulate(
        args,
        seq_dir,
        Preset::QuadOcc,
        [
            (&[TimeOfDay::Day], &[Weather::Clear]),
            (&[TimeOfDay::Night], &[Weather::Rain]),
        ],
        write_quadocc_sequence,
        |o| format!("a {r}x{r} PAL annulus + LiDAR", r = o.raw_size),
    )
}

/// The sequence in `seq_dir` and the QuadOcc ground truth `V_ref` (255 = unobserved) of its
/// scored frames, written to `seq_dir/labels/` as `oneocc gt quadocc` writes it.
fn ground_truth(
    args: &DemoArgs,
    seq_dir: &Path,
    config: &ModelConfig,
) -> Result<(QuadOccSequence, Vec<(usize, LabelVolume)>)> {
    let t0 = Instant::now();
    let seq = load_sequence(seq_dir)?;
    let grid = seq.meta.grid;
    if grid != config.cartesian_grid()? {
        bail!(
            "the simulated grid {:?} is not config `{}`'s {:?}",
            grid.dims(),
            config.name,
            config.cartesian_grid()?.dims()
        );
    }
    let cfg = QuadOccGtConfig::default();
    let frames = scored_frames(args.frames, args.every);
    let gts = par_frames(&frames, "ground truth", |f| {
        Ok(frame_result(&seq, f, &grid, &cfg)?.v_ref)
    })?;
    write_volumes(&seq.dir.join("labels"), &gts)?;
    eprintln!(
        "demo: LiDAR ground truth of {} frames (window [t-{n}, t+{n}]) in {:.1} s",
        gts.len(),
        t0.elapsed().as_secs_f64(),
        n = cfg.half_window
    );
    Ok((seq, gts))
}

/// The picture of one frame: prediction above ground truth, each on the raw annulus and on
/// the sequence's unwarped strip.
fn frame_picture(
    seq: &QuadOccSequence,
    frame: usize,
    config: &ModelConfig,
    prediction: &LabelVolume,
    gt: &LabelVolume,
) -> Result<image::RgbImage> {
    let name = format!("{frame:06}.png");
    let raw = read_rgb(&seq.dir.join("images_raw").join(&name))?;
    let strip = read_rgb(&seq.dir.join("images_unfold").join(&name))?;
    let view = PalFrame {
        raw: &raw,
        model: &seq.rig.model,
        rotation: seq.rig.r_grid_cam,
        annulus: seq.rig.annulus,
        strip: &strip,
        er: &seq.rig.er,
    };
    let (grid, classes) = (config.cartesian_grid()?, config.classes.set());
    let picture = |v: &LabelVolume, title: &str| {
        pal_picture(&view, v, &grid, classes, title)
            .map_err(|e| anyhow::anyhow!("{}: {e}", seq.dir.join("calib_results.txt").display()))
    };
    Ok(stack(
        &picture(prediction, "PREDICTION")?,
        &picture(gt, "GROUND TRUTH")?,
    ))
}

pub fn run(args: &DemoArgs) -> Result<()> {
    let start = Instant::now();
    let (config, weights) = args.model(TINY_QUADOCC)?;
    if config.classes != Classes::Quadocc {
        bail!(
            "the QuadOcc demo scores QuadOcc classes; config `{}` has {} classes",
            config.name,
            config.classes.set().name
        );
    }
    let out = args.out_dir();
    let seq_dir = fresh_sequence_folder(args, "sequences/00")?;
    let world = simulate_quadocc(args, &seq_dir)?;
    let calib = seq_dir.join("calib_results.txt");
    // The camera as `predict --raw FRAME --calib calib_results.txt` sees it.
    let camera = raw_camera(Some(&calib), None)?.expect("a calibration");
    let views = FrameViews::new(&config, false, Some((&calib, &camera)))?;
    let lifted = config.views().contains(&ViewName::Raw).then_some(&camera);
    let tables = Tables::build(&config, lifted)?;
    let mut cpu = AnyNet::new(BackendArg::Cpu, &config, &weights, &tables)?;
    let (seq, gts) = ground_truth(args, &seq_dir, &config)?;

    let (pred_dir, pic_dir) = (out.join("pred"), out.join("pictures"));
    let mut tally = Tally::new(config.classes.set());
    let grid_info = oneocc::GridInfo::of(&config, oneocc::DEFAULT_FRAME_ID)?;
    for (f, gt) in &gts {
        let raw_path = seq_dir.join("images_raw").join(format!("{f:06}.png"));
        let images = views.images(None, Some(&raw_path), &mut false)?;
        let volume = tally.frame(&mut cpu, &config, images, gt)?;
        write_volume(&pred_dir.join(format!("{f:06}.npy")), &volume)?;
        write_sidecar(
            &pred_dir.join(format!("{f:06}.json")),
            &grid_info,
            &raw_path,
        )?;
        let pic = frame_picture(&seq, *f, &config, &volume, gt)?;
        write_png(&pic_dir.join(format!("{f:06}.png")), &pic)?;
    }
    let scene = SceneInfo::new(args.seed, &world.look, &gts);
    let model = (&config, &weights, &tables);
    let title = "OneOcc QuadOcc demo: the PAL model";
    let path = conclude(&out, title, args.backend, model, &scene, &tally, &cpu)?;
    println!(
        "\nwrote {} (prediction above ground truth, on the raw annulus and the unwarped strip), {}, {}, {} in {:.0} s",
        pic_dir.display(),
        pred_dir.display(),
        seq_dir.join("labels").display(),
        path.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
