//! `oneocc gt h3o` / `oneocc gt quadocc`: the two ground-truth pipelines over dataset folders
//! (supplementary Sec. 5.2-5.5 and 4.3-4.6; README, "Synthetic datasets").

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Instant;

use anyhow::{Result, bail};
use clap::{Args, Subcommand, ValueEnum};
use sim::dataset::{DatasetError, SequenceMeta, Staged, sequence_dirs_of};
use sim::gt_h3o::{H3oGtConfig, Resolution};
use sim::gt_quadocc::QuadOccGtConfig;
use sim::pcd::PcdEncoding;

use crate::progress::Progress;
use crate::sim_cmd::PcdArg;

#[derive(Subcommand, Debug)]
pub enum GtCommand {
    /// H3O: depth + semantics + poses -> windowed, OBB-compensated majority volumes.
    H3o(H3oArgs),
    /// QuadOcc: LiDAR + PAL semantics -> weighted vote, temporal aggregation, gated mode filter.
    Quadocc(QuadoccArgs),
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum ResArg {
    /// The native grid (64x64x8).
    #[value(name = "64")]
    Native,
    /// Half the voxel size (128x128x16).
    #[value(name = "128")]
    Fine,
    /// Both.
    Both,
}

#[derive(Args, Debug)]
pub struct H3oArgs {
    /// A dataset root of sequence folders, or one sequence folder.
    #[arg(long)]
    data: PathBuf,
    /// Window T in frames, centred at each frame (clipped at the sequence ends).
    #[arg(long, default_value_t = 50)]
    window: usize,
    /// Resolutions to write.
    #[arg(long, value_enum, default_value = "both")]
    res: ResArg,
    /// N_min of Eq. 18.
    #[arg(long, default_value_t = 4)]
    n_min: usize,
    /// Optional density floor rho_min of Eq. 18, points per m^3.
    #[arg(long)]
    rho_min: Option<f64>,
    /// Also write coloured voxel-centre PCDs (occupancy_pcd/).
    #[arg(long, value_enum)]
    pcd: Option<PcdArg>,
    /// Suffix for the output folders (e.g. `_t1` for a degraded copy).
    #[arg(long, default_value = "")]
    tag: String,
    /// Turn off the OBB transport of dynamic actors (for comparisons).
    #[arg(long)]
    no_transport: bool,
}

#[derive(Args, Debug)]
pub struct QuadoccArgs {
    /// A dataset root (with sequences/), or one sequence folder.
    #[arg(long)]
    data: PathBuf,
    /// n of the temporal window [t-n, t+n].
    #[arg(long, default_value_t = 5)]
    half_window: usize,
    /// Eq. 4 confidence below which a voxel is flagged for review.
    #[arg(long, default_value_t = 0.6)]
    conf_threshold: f32,
    /// Temporal agreement below which a voxel is flagged for review.
    #[arg(long, default_value_t = 0.6)]
    agreement_threshold: f32,
    /// Write still-unobserved voxels as empty (0) instead of 255: a prediction-style copy
    /// that `oneocc eval --pred` accepts (use with --tag).
    #[arg(long)]
    unknown_as_empty: bool,
    /// Suffix for the output folders.
    #[arg(long, default_value = "")]
    tag: String,
}

fn check_tag(tag: &str) -> Result<()> {
    if !tag
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
    {
        bail!("--tag {tag:?} may only hold letters, digits, '_' and '-'");
    }
    Ok(())
}

pub fn run(command: GtCommand) -> Result<()> {
    match command {
        GtCommand::H3o(args) => run_h3o(&args),
        GtCommand::Quadocc(args) => run_quadocc(&args),
    }
}

fn total_frames(dirs: &[PathBuf]) -> Result<usize> {
    let mut total = 0;
    for d in dirs {
        total += SequenceMeta::load(d)?.frames;
    }
    Ok(total)
}

fn run_h3o(args: &H3oArgs) -> Result<()> {
    check_tag(&args.tag)?;
    if args.window == 0 {
        bail!("--window must be at least 1");
    }
    if args.rho_min.is_some_and(|r| !(r.is_finite() && r >= 0.0)) {
        bail!("--rho-min must be a non-negative number");
    }
    let cfg = H3oGtConfig {
        window: args.window,
        resolution: match args.res {
            ResArg::Native => Resolution::Native,
            ResArg::Fine => Resolution::Fine,
            ResArg::Both => Resolution::Both,
        },
        n_min: args.n_min,
        rho_min: args.rho_min,
        transport: !args.no_transport,
        pcd: args.pcd.map(|p| match p {
            PcdArg::Ascii => PcdEncoding::Ascii,
            PcdArg::Binary => PcdEncoding::Binary,
        }),
        tag: args.tag.clone(),
        ..H3oGtConfig::default()
    };
    let window = format!("window T = {}", args.window);
    every_sequence(
        &args.data,
        "h3o",
        "gt h3o",
        &window,
        &|dir, tick, staged| sim::gt_h3o::run_sequence(dir, &cfg, tick, staged),
    )
}

/// One sequence's ground truth: `(folder, progress tick, staging) -> frames`.
type SequenceRun<'a> =
    dyn Fn(&Path, &(dyn Fn() + Sync), &Staged) -> Result<usize, DatasetError> + 'a;

/// Runs `run` over every sequence of the `layout` dataset at `data` with one progress bar
/// called `label`, commits what they staged (until then a failed run has written nothing)
/// and prints the summary line (`label: N sequence(s), F frames, {window}, in S s`).
fn every_sequence(
    data: &Path,
    layout: &str,
    label: &'static str,
    window: &str,
    run: &SequenceRun<'_>,
) -> Result<()> {
    let dirs = sequence_dirs_of(data, layout)?;
    let progress = Mutex::new(Progress::new(label, total_frames(&dirs)?));
    let tick = || progress.lock().unwrap_or_else(|p| p.into_inner()).tick();
    let start = Instant::now();
    let staged = Staged::new();
    let mut frames = 0;
    for dir in &dirs {
        frames += run(dir, &tick, &staged)?;
    }
    crate::io::commit(staged)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{label}: {} sequence(s), {frames} frames, {window}, in {secs:.1} s ({:.3} s per frame)",
        dirs.len(),
        secs / frames.max(1) as f64
    );
    Ok(())
}

fn run_quadocc(args: &QuadoccArgs) -> Result<()> {
    check_tag(&args.tag)?;
    for (flag, t) in [
        ("--conf-threshold", args.conf_threshold),
        ("--agreement-threshold", args.agreement_threshold),
    ] {
        if !(0.0..=1.0).contains(&t) {
            bail!("{flag} {t} is not in [0, 1]");
        }
    }
    let cfg = QuadOccGtConfig {
        half_window: args.half_window,
        conf_threshold: args.conf_threshold,
        agreement_threshold: args.agreement_threshold,
        unknown_label: if args.unknown_as_empty {
            0
        } else {
            voxel::UNKNOWN
        },
        tag: args.tag.clone(),
        ..QuadOccGtConfig::default()
    };
    let n = args.half_window;
    let window = format!("window [t-{n}, t+{n}]");
    every_sequence(
        &args.data,
        "quadocc",
        "gt quadocc",
        &window,
        &|dir, tick, staged| sim::gt_quadocc::run_sequence(dir, &cfg, tick, staged),
    )
}
