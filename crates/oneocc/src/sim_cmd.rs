//! `oneocc sim`: simulate a synthetic H3O or QuadOcc dataset (README, "Synthetic datasets").

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use sim::pcd::PcdEncoding;
use sim::sequence::{SimOptions, sequence_seed, write_h3o_sequence, write_quadocc_sequence};
use sim::{Preset, SceneConfig, World};

use crate::progress::Progress;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PresetArg {
    /// Human360Occ layout: ER RGB, depth, semantics, ground_truth JSON per frame.
    H3o,
    /// QuadOcc layout: PAL annulus, its unwrap, semantics + confidence, LiDAR PCD.
    Quadocc,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PcdArg {
    /// Text records.
    Ascii,
    /// Packed little-endian records.
    Binary,
}

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Output dataset root (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Dataset layout and sensor rig.
    #[arg(long, value_enum)]
    preset: PresetArg,
    /// Number of sequences.
    #[arg(long, default_value_t = 1)]
    sequences: usize,
    /// Frames per sequence.
    #[arg(long, default_value_t = 50)]
    frames: usize,
    /// Dataset seed (each sequence derives its own).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// ER image size WxH (default 1024x512 for h3o, the 1440x240 unwrap for quadocc).
    #[arg(long, value_parser = parse_size)]
    size: Option<[u32; 2]>,
    /// QuadOcc raw annulus side, pixels.
    #[arg(long, default_value_t = 1024)]
    raw: u32,
    /// QuadOcc LiDAR rays per scan.
    #[arg(long, default_value_t = 20_000)]
    lidar_points: usize,
    /// QuadOcc LiDAR PCD encoding.
    #[arg(long, value_enum, default_value = "binary")]
    pcd: PcdArg,
    /// Simulation tick rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    tick_rate: f64,
    /// Leave out moving vehicles and people.
    #[arg(long)]
    no_moving: bool,
    /// Leave out parked vehicles and standing people.
    #[arg(long)]
    no_parked: bool,
}

fn parse_size(text: &str) -> Result<[u32; 2], String> {
    let bad = || format!("{text:?} is not WxH with positive integers");
    let (w, h) = text.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok([w, h])
}

pub fn run(args: &SimArgs) -> Result<()> {
    if args.frames == 0 || args.sequences == 0 {
        bail!("--frames and --sequences must be positive");
    }
    if !(args.tick_rate.is_finite() && args.tick_rate > 0.0) {
        bail!("--tick-rate must be a positive number");
    }
    if args.raw < 16 {
        bail!("--raw {} is too small (at least 16 pixels)", args.raw);
    }
    let preset = match args.preset {
        PresetArg::H3o => Preset::H3o,
        PresetArg::Quadocc => Preset::QuadOcc,
    };
    let mut opts = SimOptions::new(preset, args.frames);
    if let Some(size) = args.size {
        opts.size = size;
    }
    opts.raw_size = args.raw;
    opts.tick_rate = args.tick_rate;
    opts.lidar.points = args.lidar_points;
    opts.pcd = match args.pcd {
        PcdArg::Ascii => PcdEncoding::Ascii,
        PcdArg::Binary => PcdEncoding::Binary,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create folder", args.out.display()))?;
    let start = Instant::now();
    let mut progress = Progress::new("sim", args.sequences * args.frames);
    for k in 0..args.sequences {
        let mut config = SceneConfig::new(preset, args.frames as f64 / args.tick_rate);
        config.moving_actors = !args.no_moving;
        config.parked_actors = !args.no_parked;
        let world = World::generate(sequence_seed(args.seed, k), &config);
        let mut tick = || progress.tick();
        match preset {
            Preset::H3o => {
                let dir = args.out.join(format!("seq_{k:04}"));
                write_h3o_sequence(&dir, &world, k, &opts, &mut tick)?;
            }
            Preset::QuadOcc => {
                let dir = args.out.join("sequences").join(format!("{k:02}"));
                write_quadocc_sequence(&dir, &world, k, &opts, &mut tick)?;
            }
        }
        eprintln!(
            "sequence {k}: scene {}, {} / {}, {} actors",
            world.scene_id,
            world.look.time.name(),
            world.look.weather.name(),
            world.actors.len()
        );
    }
    let secs = start.elapsed().as_secs_f64();
    let frames = args.sequences * args.frames;
    println!(
        "wrote {} {} sequence(s), {frames} frames of {}x{} into {} in {secs:.1} s ({:.2} frames/s including PNG/NPY encoding)",
        args.sequences,
        preset.name(),
        opts.size[0],
        opts.size[1],
        args.out.display(),
        frames as f64 / secs
    );
    Ok(())
}
