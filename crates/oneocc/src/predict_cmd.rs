//! `oneocc predict`: panorama (+ raw annulus and calibration) -> occupancy `.npy` (+ picture),
//! for one frame or a folder of frames, on the CPU or the Vulkan backend.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::Args;
use model::{ModelConfig, ProjectionKind, StageTimes, Tables, ViewName};
use voxel::LabelVolume;

use crate::infer::{
    AnyNet, BackendArg, fit_image, input_of, load_config, load_weights, median_times,
};
use crate::io::{raw_camera, read_rgb, write_png, write_volume};
use crate::picture::prediction_picture;
use crate::progress::Progress;
use crate::unwarp_cmd::parse_list;

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// Network configuration: a JSON file or a preset name (default: the shipped model's).
    #[arg(long)]
    config: Option<String>,
    /// Weights (safetensors, exported by the PyTorch reference); default: the shipped model.
    #[arg(long)]
    weights: Option<PathBuf>,
    /// The equirectangular panorama (PNG), or a folder of them.
    #[arg(long)]
    er: Option<PathBuf>,
    /// The raw annulus image (PNG) or a folder of them (file names as in --er), for the
    /// `raw` and `dual` projections.
    #[arg(long)]
    raw: Option<PathBuf>,
    /// The raw camera's `calib_results.txt` (needed with --raw).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Mask the raw view to the annulus R_INNER,R_OUTER (sensor radius, pixels).
    #[arg(long, value_parser = parse_list::<2>)]
    annulus: Option<[f64; 2]>,
    /// Output `.npy` (u8 [X, Y, Z], 0 empty), or a folder when --er is a folder.
    #[arg(long)]
    out: PathBuf,
    /// Picture (PNG): bird's-eye class map and voxels projected onto the panorama; a folder
    /// when --er is a folder.
    #[arg(long)]
    png: Option<PathBuf>,
    /// Backend.
    #[arg(long, value_enum, default_value = "auto")]
    backend: BackendArg,
    /// Print the paper's Table 10 stage breakdown (median over the frames after a warm-up).
    #[arg(long)]
    timings: bool,
    /// Calibration-noise protocol (SPEC section 4): perturb every frame's sample positions
    /// (intrinsic = global pixel scaling, extrinsic = per-point offsets, both).
    #[arg(long, value_enum, requires = "noise_ratio")]
    calib_noise: Option<NoiseArg>,
    /// The noise ratio p (0.01, 0.02, 0.05 in the paper).
    #[arg(long)]
    noise_ratio: Option<f64>,
    /// The noise seed; frame ids are the frames' file numbers (000123.png -> 123).
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
}

/// `--calib-noise`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NoiseArg {
    /// Global pixel scaling about the image centre.
    Intrinsic,
    /// Per-point pixel offsets.
    Extrinsic,
    /// Both.
    Both,
}

/// `base` with every level table perturbed by `noise` for frame `frame` (FoV masks updated,
/// sample positions refreshed at the config's scales).
fn noisy_tables(
    base: &Tables,
    noise: &lift::CalibrationNoise,
    frame: u64,
    scales: &[u32],
) -> Result<Tables> {
    let mut t = base.clone();
    for view in &mut t.views {
        for (_, levels) in &mut view.grids {
            for lt in levels.iter_mut() {
                *lt =
                    lift::LevelTables::from_table(lt.level, noise.apply(&lt.table, frame), scales)
                        .map_err(|e| anyhow::anyhow!("calibration noise: {e}"))?;
            }
        }
    }
    Ok(t)
}

/// The frame id of `path`: the number its file stem is (`000123.png` -> 123), else `index`.
fn frame_id(path: Option<&PathBuf>, index: usize) -> u64 {
    path.and_then(|p| p.file_stem()?.to_str()?.parse().ok())
        .unwrap_or(index as u64)
}

/// One frame to predict: its input files and output paths.
struct Frame {
    er: Option<PathBuf>,
    raw: Option<PathBuf>,
    out: PathBuf,
    png: Option<PathBuf>,
}

fn pngs_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot read folder", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("png")))
        .collect();
    v.sort();
    if v.is_empty() {
        bail!("{}: no .png files", dir.display());
    }
    Ok(v)
}

/// The frames of the arguments: one, or every PNG of the --er (else --raw) folder.
fn frames(args: &PredictArgs, config: &ModelConfig) -> Result<Vec<Frame>> {
    let views = config.views();
    let needs_er = views.contains(&ViewName::Er);
    let needs_raw = views.contains(&ViewName::Raw);
    match (needs_er, &args.er) {
        (true, None) => bail!("config `{}` needs --er (an ER panorama)", config.name),
        (false, Some(_)) => bail!("config `{}` lifts no ER view: drop --er", config.name),
        _ => {}
    }
    match (needs_raw, &args.raw) {
        (true, None) => bail!(
            "config `{}` ({:?} projection) needs --raw and --calib",
            config.name,
            config.projection
        ),
        (false, Some(_)) => bail!("config `{}` lifts no raw view: drop --raw", config.name),
        _ => {}
    }
    if args.raw.is_some() && args.calib.is_none() {
        bail!("a raw view needs its calibration: pass --calib calib_results.txt");
    }
    let lead = args.er.as_ref().or(args.raw.as_ref()).expect("one view");
    if !lead.is_dir() {
        return Ok(vec![Frame {
            er: args.er.clone(),
            raw: args.raw.clone(),
            out: args.out.clone(),
            png: args.png.clone(),
        }]);
    }
    if args.out.extension().is_some_and(|e| e == "npy") {
        bail!(
            "{}: with a folder of inputs, --out is a folder",
            args.out.display()
        );
    }
    let mut list = Vec::new();
    for file in pngs_in(lead)? {
        let name = file.file_name().expect("a file").to_owned();
        let stem = Path::new(&name).with_extension("npy");
        let other = |dir: &Option<PathBuf>| -> Result<Option<PathBuf>> {
            match dir {
                Some(d) if d != lead => {
                    let p = d.join(&name);
                    if !p.is_file() {
                        bail!("{}: missing (paired with {})", p.display(), file.display());
                    }
                    Ok(Some(p))
                }
                Some(_) => Ok(Some(file.clone())),
                None => Ok(None),
            }
        };
        list.push(Frame {
            er: other(&args.er)?,
            raw: other(&args.raw)?,
            out: args.out.join(&stem),
            png: args.png.as_ref().map(|d| d.join(&name)),
        });
    }
    Ok(list)
}

pub fn run(args: &PredictArgs) -> Result<()> {
    let config = load_config(args.config.as_deref())?;
    let frames = frames(args, &config)?;
    let weights = load_weights(args.weights.as_deref(), &config)?;
    let raw_camera = raw_camera(args.calib.as_deref(), args.annulus)?;
    if raw_camera.is_some()
        && !matches!(
            config.projection,
            ProjectionKind::Raw | ProjectionKind::Dual
        )
    {
        bail!("config `{}` lifts no raw view: drop --calib", config.name);
    }
    let tables = Tables::build(&config, raw_camera.as_ref())
        .with_context(|| format!("projection tables of config `{}`", config.name))?;
    let noise = match (args.calib_noise, args.noise_ratio) {
        (Some(mode), Some(p)) => {
            let mode = match mode {
                NoiseArg::Intrinsic => lift::NoiseMode::Intrinsic,
                NoiseArg::Extrinsic => lift::NoiseMode::Extrinsic,
                NoiseArg::Both => lift::NoiseMode::Both,
            };
            Some(
                lift::CalibrationNoise::new(mode, p, args.noise_seed)
                    .map_err(|e| anyhow::anyhow!("--noise-ratio {p}: {e}"))?,
            )
        }
        (None, Some(_)) => bail!("--noise-ratio needs --calib-noise intrinsic|extrinsic|both"),
        _ => None,
    };
    let mut net = AnyNet::new(args.backend, &config, &weights, &tables)?;
    eprintln!(
        "predict: config {}, backend {}",
        config.name,
        net.describe()
    );
    for dir in [Some(&args.out), args.png.as_ref()].into_iter().flatten() {
        if frames.len() > 1
            || args
                .er
                .as_ref()
                .or(args.raw.as_ref())
                .is_some_and(|p| p.is_dir())
        {
            std::fs::create_dir_all(dir)
                .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        }
    }
    let grid = config.cartesian_grid()?;
    let dims = grid.dims();
    let er_model = equirect_of(&config)?;
    let mut warned = [false; 2];
    let mut times: Vec<StageTimes> = Vec::new();
    let mut progress = Progress::new("predict", frames.len());
    for (n, f) in frames.iter().enumerate() {
        let mut load =
            |path: &Option<PathBuf>, view: ViewName| -> Result<Option<image::RgbImage>> {
                let Some(p) = path else { return Ok(None) };
                let size = config.image_size(view).expect("a view of the config");
                let warned = &mut warned[usize::from(view == ViewName::Raw)];
                Ok(Some(fit_image(read_rgb(p)?, size, p, warned)))
            };
        let er_img = load(&f.er, ViewName::Er)?;
        let raw_img = load(&f.raw, ViewName::Raw)?;
        if let Some(noise) = &noise {
            let id = frame_id(f.er.as_ref().or(f.raw.as_ref()), n);
            let t = noisy_tables(&tables, noise, id, &config.scales)?;
            net = AnyNet::new(args.backend, &config, &weights, &t)?;
        }
        let er_in = er_img
            .as_ref()
            .map(|i| input_of(&config, i))
            .unwrap_or_default();
        let raw_in = raw_img.as_ref().map(|i| input_of(&config, i));
        let labels = if args.timings {
            if n == 0 {
                net.run(&er_in, raw_in.as_deref())?;
            }
            let (labels, t) = net.run_timed(&er_in, raw_in.as_deref())?;
            times.push(t);
            labels
        } else {
            net.run(&er_in, raw_in.as_deref())?
        };
        let volume = LabelVolume::from_vec(dims, labels).context("network output size")?;
        write_volume(&f.out, &volume)?;
        if let Some(png) = &f.png {
            // The voxels are projected onto the ER panorama; a raw-only set-up shows the map.
            let pic = match &er_img {
                Some(pano) => prediction_picture(
                    pano,
                    &volume,
                    &grid,
                    &er_model,
                    config.classes.set(),
                    "PREDICTION",
                ),
                None => crate::picture::bev(&volume, &grid, config.classes.set().palette),
            };
            write_png(png, &pic)?;
        }
        progress.tick();
    }
    if frames.len() == 1 {
        eprintln!("wrote {}", frames[0].out.display());
    } else {
        eprintln!("wrote {} volumes into {}", frames.len(), args.out.display());
    }
    if args.timings {
        println!("{}", median_times(&times));
    }
    Ok(())
}

/// The ER camera of `config` (the full azimuth turn over its elevation band), as the tables
/// build it.
pub fn equirect_of(config: &ModelConfig) -> Result<ocam::Equirect> {
    let [e0, e1] = config.er.elevation_deg.map(f64::to_radians);
    ocam::Equirect::panorama(config.er.width, config.er.height, [e0, e1])
        .with_context(|| format!("config `{}`: er view", config.name))
}
