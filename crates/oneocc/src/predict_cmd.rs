//! `oneocc predict`: an ER panorama and/or a PAL's raw annulus with its calibration ->
//! occupancy `.npy` (+ picture), for one frame or a folder of frames, on the CPU or the
//! Vulkan backend. With `--raw --calib` and no `--er`, the ER view is computed from the raw
//! frame ([`oneocc::strip::StripUnwarp`], the pixels `oneocc unwarp` writes); an ER image of another aspect
//! ratio than the model's is refused, never stretched.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Args;
use image::RgbImage;
use model::{ModelConfig, StageTimes, Tables, ViewName};
use staging::Staged;
use voxel::LabelVolume;
use voxel::temporal::{PosedProbabilities, average_by_pose, softmax_in_place};

use oneocc::infer::{
    AnyNet, BackendArg, ModelChoice, TINY, TINY_QUADOCC, check_er_aspect, input_of, median_times,
};
use oneocc::strip::{Views, check_calib_size};

use crate::eval_cmd::PROBS_SUFFIX;
use crate::io::{fit_image, image_size, raw_camera, read_rgb, stage_json, stage_png, stage_volume};
use crate::picture::prediction_picture;
use crate::poses::FramePoses;
use crate::progress::Progress;
use crate::unwarp_cmd::parse_list;

#[derive(Args, Debug)]
pub struct PredictArgs {
    /// A ROS 2 bag (MCAP) to read frames from instead of --er / --raw: every
    /// `sensor_msgs/msg/CompressedImage` (PNG, JPEG) or `sensor_msgs/msg/Image` (rgb8, bgr8)
    /// on --topic; --out is then the output bag (a `PointCloud2` of the occupied voxel
    /// centres with a `label` field on /oneocc/occupancy and a picture on /oneocc/picture per
    /// frame, stamped as the input). With --calib the frames are the PAL's raw annulus.
    #[arg(long, requires = "topic")]
    pub mcap: Option<PathBuf>,
    /// The image topic of --mcap.
    #[arg(long, requires = "mcap")]
    pub topic: Option<String>,
    /// The model: `tiny` (shipped: H3O, a full-sphere 2:1 ER panorama), `tiny-quadocc`
    /// (shipped: QuadOcc, a PAL's raw annulus + its ER strip over -50..+10 deg) or a folder
    /// with config.json and weights.safetensors. Default: `tiny-quadocc` with --raw, `tiny`
    /// with --er alone.
    #[arg(long)]
    pub model: Option<String>,
    /// Network configuration: a JSON file or a preset name (default: the default model's).
    #[arg(long)]
    pub config: Option<String>,
    /// Weights (safetensors, exported by the PyTorch reference); default: the shipped
    /// weights of the configuration.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// The equirectangular panorama (PNG or JPEG), or a folder of them. Its aspect ratio
    /// must be the model's within 1%: another size of that aspect is resized (triangle
    /// filter), another aspect is refused, never stretched. With a dual model it replaces the
    /// strip computed from --raw.
    #[arg(long)]
    pub er: Option<PathBuf>,
    /// The raw camera image (PNG or JPEG, the calibration's size), or a folder of them (file
    /// names as in --er): the raw view, resized to the model's raw size with the
    /// calibration, and, without --er, the source of the ER view (unwarped at the model's ER
    /// size and elevation band from the full-resolution image, as `oneocc unwarp` does).
    #[arg(long)]
    pub raw: Option<PathBuf>,
    /// The raw camera's `calib_results.txt` (needed with --raw).
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Use only the annulus R_INNER,R_OUTER of the raw camera (sensor radius in the
    /// calibration's pixels), in the raw view and in the computed ER strip.
    #[arg(long, value_parser = parse_list::<2>)]
    pub annulus: Option<[f64; 2]>,
    /// Output `.npy` (u8 [X, Y, Z], 0 empty), or a folder when the input is a folder. Beside
    /// every volume `NAME.npy` a sidecar `NAME.json` gives its grid (frame id, min, max,
    /// voxel size, dims), the class names and the source image.
    #[arg(long)]
    pub out: PathBuf,
    /// Also write every voxel's class probabilities beside its volume: `NAME.probs.npy`,
    /// float32 `[X, Y, Z, L]` channels last (L labels, index = label, 0 empty), the softmax
    /// of the network's logits (with --temporal, the pose-warped average), summing to 1 per
    /// voxel; the volume is its argmax.
    #[arg(long)]
    pub probs: bool,
    /// The frame id the sidecars name for the grid (X forward, Y left, Z up at the camera).
    #[arg(long, default_value = oneocc::DEFAULT_FRAME_ID)]
    pub frame_id: String,
    /// Picture (PNG): bird's-eye class map and voxels projected onto the ER view; a folder
    /// when the input is a folder.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Backend.
    #[arg(long, value_enum, default_value = "auto")]
    pub backend: BackendArg,
    /// Print the paper's Table 10 stage breakdown (median over the frames after a warm-up).
    #[arg(long)]
    pub timings: bool,
    /// Calibration-noise protocol (supplementary Sec. 1.6): perturb every frame's sample positions
    /// (intrinsic = global pixel scaling, extrinsic = per-point offsets, both).
    #[arg(long, value_enum, requires = "noise_ratio")]
    pub calib_noise: Option<NoiseArg>,
    /// The noise ratio p (0.01, 0.02, 0.05 in the paper).
    #[arg(long)]
    noise_ratio: Option<f64>,
    /// The noise seed; frame ids are the frames' file numbers (000123.png -> 123).
    #[arg(long, default_value_t = 0)]
    noise_seed: u64,
    /// FoV robustness (supplementary Sec. 1.2): the network sees only the forward-centred
    /// DEG degrees of the ER panorama (90, 180, 270 in the paper; the same weights, the
    /// crop's columns only, voxels outside it lift to zeros). Score it inside the crop with
    /// `oneocc eval --fov DEG`. ER-only models.
    #[arg(long)]
    pub fov: Option<f64>,
    /// Temporal aggregation (supplementary Table 7, "temporal average by GT pose"): the class
    /// probabilities of this frame and the K - 1 frames before it in the folder, warped into
    /// this frame's grid with the frames' poses and averaged (a voxel no earlier grid holds
    /// keeps this frame's). Needs a folder; poses from --poses.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u8).range(1..=16))]
    pub temporal: u8,
    /// The frames' poses for --temporal: a `poses.txt` (T_world<-grid per frame id) or a
    /// `ground_truth/` folder (T_world<-cam per %06d.json). Default: the one beside the
    /// input folder (DIR/../poses.txt, else DIR/../ground_truth).
    #[arg(long)]
    pub poses: Option<PathBuf>,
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

/// The image files of `dir` (`.png`, `.jpg`, `.jpeg`, any case), sorted.
fn images_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot read folder", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                ["png", "jpg", "jpeg"]
                    .iter()
                    .any(|x| e.eq_ignore_ascii_case(x))
            })
        })
        .collect();
    v.sort();
    if v.is_empty() {
        bail!("{}: no .png, .jpg or .jpeg files", dir.display());
    }
    Ok(v)
}

/// The frames of the arguments: one, or every image of the --er (else --raw) folder, paired
/// by file name with the other folder.
fn frames(args: &PredictArgs) -> Result<Vec<Frame>> {
    let lead = args.er.as_ref().or(args.raw.as_ref()).expect("checked");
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
    let mut list: Vec<Frame> = Vec::new();
    for file in images_in(lead)? {
        let name = file.file_name().expect("a file").to_owned();
        let out = args.out.join(Path::new(&name).with_extension("npy"));
        if let Some(twin) = list.iter().find(|f| f.out == out) {
            let twin = twin.er.as_ref().or(twin.raw.as_ref()).expect("an input");
            bail!(
                "{}: {} would write the same {} as it",
                file.display(),
                twin.display(),
                out.display()
            );
        }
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
            out,
            png: args.png.as_ref().map(|d| d.join(&name)),
        });
    }
    Ok(list)
}

/// The network's views of a frame from its input files ([`Views`]), with the checks a
/// folder gets before its first output and the ER resize warning.
pub struct FrameViews(Views);

impl FrameViews {
    /// [`Views::new`].
    pub fn new(
        config: &ModelConfig,
        er_given: bool,
        raw: Option<(&Path, &model::RawCamera)>,
    ) -> Result<Self> {
        Ok(Self(Views::new(config, er_given, raw)?))
    }

    /// Checks a frame's files from their headers only (size and aspect), so that a folder
    /// is refused before the first output is written.
    fn check(&self, frame: &Frame) -> Result<()> {
        if let Some(p) = &frame.er {
            check_er_aspect(p, image_size(p)?, self.0.config())?;
        }
        if let (Some(p), Some((calib, size))) = (&frame.raw, self.0.calib()) {
            check_calib_size(p, image_size(p)?, calib, size)?;
        }
        Ok(())
    }

    /// The network's ER and raw images of one frame (files `er`, `raw`); `warned` makes the
    /// ER resize warning appear once per run.
    pub fn images(
        &self,
        er: Option<&Path>,
        raw: Option<&Path>,
        warned: &mut bool,
    ) -> Result<(Option<RgbImage>, Option<RgbImage>)> {
        let raw = match raw {
            Some(p) => Some((p, read_rgb(p)?)),
            None => None,
        };
        let er = match er {
            Some(p) => {
                let img = read_rgb(p)?;
                let config = self.0.config();
                check_er_aspect(p, [img.width(), img.height()], config)?;
                let size = config.image_size(ViewName::Er).expect("an ER view");
                Some((p, fit_image(img, size, p, warned)))
            }
            None => None,
        };
        self.0.prepare(er, raw)
    }
}

/// Refuses arguments that do not give `config` its views (or give it views it does not lift).
fn check_views(args: &PredictArgs, config: &ModelConfig) -> Result<()> {
    let views = config.views();
    let (needs_er, needs_raw) = (
        views.contains(&ViewName::Er),
        views.contains(&ViewName::Raw),
    );
    let name = &config.name;
    if needs_raw && args.raw.is_none() {
        bail!(
            "config `{name}` ({:?} projection) needs --raw and --calib",
            config.projection
        );
    }
    if needs_er && args.er.is_none() && args.raw.is_none() {
        bail!(
            "config `{name}` needs --er (an ER panorama), or --raw and --calib (the ER strip is computed)"
        );
    }
    if !needs_er && args.er.is_some() {
        bail!("config `{name}` lifts no ER view: drop --er");
    }
    if !needs_raw && args.raw.is_some() && args.er.is_some() {
        bail!("config `{name}` lifts no raw view: drop --raw");
    }
    Ok(())
}

/// The calibration-noise protocol of the arguments, if asked for.
fn noise_of(args: &PredictArgs) -> Result<Option<lift::CalibrationNoise>> {
    match (args.calib_noise, args.noise_ratio) {
        (Some(mode), Some(p)) => {
            let mode = match mode {
                NoiseArg::Intrinsic => lift::NoiseMode::Intrinsic,
                NoiseArg::Extrinsic => lift::NoiseMode::Extrinsic,
                NoiseArg::Both => lift::NoiseMode::Both,
            };
            let noise = lift::CalibrationNoise::new(mode, p, args.noise_seed)
                .map_err(|e| anyhow::anyhow!("--noise-ratio {p}: {e}"))?;
            Ok(Some(noise))
        }
        (None, Some(_)) => bail!("--noise-ratio needs --calib-noise intrinsic|extrinsic|both"),
        _ => Ok(None),
    }
}

/// Runs the network on one frame's images; with `times`, the Table 10 breakdown is recorded
/// (after one warm-up run on the first frame).
pub fn infer_frame(
    net: &mut AnyNet,
    config: &ModelConfig,
    er: Option<&RgbImage>,
    raw: Option<&RgbImage>,
    times: Option<&mut Vec<StageTimes>>,
) -> Result<LabelVolume> {
    let er_in = er.map(|i| input_of(config, i)).unwrap_or_default();
    let raw_in = raw.map(|i| input_of(config, i));
    let labels = match times {
        Some(times) => {
            if times.is_empty() {
                net.run(&er_in, raw_in.as_deref())?;
            }
            let (labels, t) = net.run_timed(&er_in, raw_in.as_deref())?;
            times.push(t);
            labels
        }
        None => net.run(&er_in, raw_in.as_deref())?,
    };
    LabelVolume::from_vec(config.cartesian_grid()?.dims(), labels).context("network output size")
}

/// The picture of a predicted `volume`: projected onto the ER view `er` when there is one,
/// else the bird's-eye map alone.
fn picture(config: &ModelConfig, er: Option<&RgbImage>, volume: &LabelVolume) -> Result<RgbImage> {
    let grid = config.cartesian_grid()?;
    let classes = config.classes.set();
    Ok(match er {
        Some(pano) => prediction_picture(
            pano,
            volume,
            &grid,
            &equirect_of(config)?,
            classes,
            "PREDICTION",
        ),
        None => crate::picture::bev(volume, &grid, classes.palette),
    })
}

/// The model of the arguments: `--model`, or `--config`/`--weights`, defaulting to
/// `tiny-quadocc` for raw frames and `tiny` for ER panoramas.
fn model_of(args: &PredictArgs) -> ModelChoice<'_> {
    ModelChoice {
        model: args.model.as_deref(),
        config: args.config.as_deref(),
        weights: args.weights.as_deref(),
        default: if args.raw.is_some() {
            TINY_QUADOCC
        } else {
            TINY
        },
    }
}

/// Refuses flags that need others.
fn check_flags(args: &PredictArgs) -> Result<()> {
    if args.er.is_none() && args.raw.is_none() {
        bail!("give --er PANORAMA and/or --raw ANNULUS --calib calib_results.txt");
    }
    if args.model.is_some() && (args.config.is_some() || args.weights.is_some()) {
        bail!("--model names both a configuration and weights: drop --config and --weights");
    }
    match (&args.raw, &args.calib) {
        (Some(_), None) => {
            bail!("a raw view needs its calibration: pass --calib calib_results.txt")
        }
        (None, Some(_)) => bail!("--calib is the raw camera's calibration: pass --raw too"),
        _ => {}
    }
    if args.annulus.is_some() && args.calib.is_none() {
        bail!("--annulus is the raw camera's: pass --raw and --calib too");
    }
    if args.temporal > 1 && !lead_is_dir(args) {
        bail!(
            "--temporal {} averages consecutive frames: pass a folder of frames",
            args.temporal
        );
    }
    if args.poses.is_some() && args.temporal == 1 {
        bail!("--poses is for --temporal K (K > 1)");
    }
    Ok(())
}

/// The configuration the network runs: `config`, or with `--fov` its forward-centred crop
/// and the first panorama column the crop keeps.
fn cropped(args: &PredictArgs, config: &ModelConfig) -> Result<(ModelConfig, Option<u32>)> {
    let Some(fov) = args.fov else {
        return Ok((config.clone(), None));
    };
    if config.views() != [ViewName::Er] {
        bail!(
            "--fov crops an ER panorama; model `{}` ({:?} projection) lifts the raw view",
            config.name,
            config.projection
        );
    }
    let (crop, first) = config.crop_fov(fov)?;
    Ok((crop, Some(first)))
}

/// The temporal window of `predict --temporal K`: the last `K - 1` frames' probabilities and
/// poses, and the time the aggregation takes per frame.
struct Window {
    poses: FramePoses,
    size: usize,
    grid: voxel::CartesianGrid,
    classes: usize,
    past: VecDeque<(Vec<f32>, glam::DAffine3)>,
    ms: Vec<f64>,
}

impl Window {
    fn new(args: &PredictArgs, config: &ModelConfig) -> Result<Option<Self>> {
        if args.temporal == 1 {
            return Ok(None);
        }
        let lead = args.er.as_ref().or(args.raw.as_ref()).expect("checked");
        let poses = match &args.poses {
            Some(p) => FramePoses::load(p)?,
            None => FramePoses::beside(lead)?,
        };
        Ok(Some(Self {
            poses,
            size: usize::from(args.temporal),
            grid: config.cartesian_grid()?,
            classes: config.n_classes(),
            past: VecDeque::new(),
            ms: Vec::new(),
        }))
    }

    /// The labels of the frame the network just ran (`id`, file `path`) and the class
    /// probabilities they are the argmax of: its probabilities averaged with the window's,
    /// then the window moved on.
    fn labels(
        &mut self,
        net: &mut AnyNet,
        id: u64,
        path: &Path,
    ) -> Result<(LabelVolume, Vec<f32>)> {
        let start = Instant::now();
        let pose = self.poses.get(id, path)?;
        let mut probs = net.logits()?;
        softmax_in_place(&mut probs, self.classes);
        let past: Vec<PosedProbabilities> = self
            .past
            .iter()
            .map(|(p, t)| PosedProbabilities {
                probs: p,
                t_world_grid: *t,
            })
            .collect();
        let mut avg = vec![0.0; probs.len()];
        let current = PosedProbabilities {
            probs: &probs,
            t_world_grid: pose,
        };
        average_by_pose(&self.grid, self.classes, current, &past, &mut avg)
            .map_err(|e| anyhow::anyhow!("temporal aggregation: {e}"))?;
        self.past.push_front((probs, pose));
        self.past.truncate(self.size - 1);
        let mut labels = vec![0; self.grid.len()];
        decoder::reference::argmax(&avg, self.classes, &mut labels);
        self.ms.push(start.elapsed().as_secs_f64() * 1e3);
        let volume =
            LabelVolume::from_vec(self.grid.dims(), labels).context("aggregated labels")?;
        Ok((volume, avg))
    }
}

/// Whether the input (--er, else --raw) is a folder of frames.
fn lead_is_dir(args: &PredictArgs) -> bool {
    args.er
        .as_ref()
        .or(args.raw.as_ref())
        .is_some_and(|p| p.is_dir())
}

/// Creates the --out and --png folders of a folder of inputs (removed again by a rollback of
/// `staged` if they were missing).
fn create_output_folders(args: &PredictArgs, staged: &Staged) -> Result<()> {
    for dir in [Some(&args.out), args.png.as_ref()].into_iter().flatten() {
        if lead_is_dir(args) {
            staged
                .create_dir_all(dir)
                .with_context(|| format!("{}: cannot create folder", dir.display()))?;
        }
    }
    Ok(())
}

pub fn run(args: &PredictArgs) -> Result<()> {
    if let (Some(bag), Some(topic)) = (&args.mcap, &args.topic) {
        return crate::mcap_cmd::run(args, bag, topic);
    }
    check_flags(args)?;
    let choice = model_of(args);
    let config = choice.config()?;
    check_views(args, &config)?;
    let (net_config, crop) = cropped(args, &config)?;
    let mut window = Window::new(args, &config)?;
    let raw_camera = raw_camera(args.calib.as_deref(), args.annulus)?;
    let raw_input = args.calib.as_deref().zip(raw_camera.as_ref());
    let views = FrameViews::new(&config, args.er.is_some(), raw_input)?;
    let frames = frames(args)?;
    for f in &frames {
        views.check(f)?;
    }
    let weights = match crop {
        Some(_) => choice.weights(&config)?.for_crop(&net_config)?,
        None => choice.weights(&config)?,
    };
    let lifted_raw = raw_camera.filter(|_| config.views().contains(&ViewName::Raw));
    let tables = Tables::build(&net_config, lifted_raw.as_ref())
        .with_context(|| format!("projection tables of config `{}`", config.name))?;
    let noise = noise_of(args)?;
    let mut net = AnyNet::new(args.backend, &net_config, &weights, &tables)?;
    eprintln!("predict: model {}, backend {}", config.name, net.describe());
    if let (Some(first), Some(fov)) = (crop.filter(|_| net_config != config), args.fov) {
        eprintln!(
            "predict: --fov {fov}: the network sees ER columns {first}..{} of {}",
            first + net_config.er.width,
            config.er.width
        );
    }
    let grid = oneocc::GridInfo::of(&net_config, &args.frame_id)?;
    // Every output is staged and lands after the last frame: a failed run writes nothing.
    let staged = Staged::new();
    create_output_folders(args, &staged)?;
    let mut warned = false;
    let mut times: Vec<StageTimes> = Vec::new();
    let mut progress = Progress::new("predict", frames.len());
    for (n, f) in frames.iter().enumerate() {
        let (er_img, raw_img) = views.images(f.er.as_deref(), f.raw.as_deref(), &mut warned)?;
        let er_img = match (er_img, crop) {
            (Some(img), Some(first)) => Some(
                image::imageops::crop_imm(&img, first, 0, net_config.er.width, img.height())
                    .to_image(),
            ),
            (img, _) => img,
        };
        let input = f.er.as_ref().or(f.raw.as_ref());
        let id = frame_id(input, n);
        if let Some(noise) = &noise {
            let t = noisy_tables(&tables, noise, id, &config.scales)?;
            net = net.with_tables(&net_config, &weights, &t)?;
        }
        let timed = args.timings.then_some(&mut times);
        let mut volume = infer_frame(
            &mut net,
            &net_config,
            er_img.as_ref(),
            raw_img.as_ref(),
            timed,
        )?;
        let mut probs = None;
        if let (Some(w), Some(path)) = (&mut window, input) {
            let (labels, averaged) = w.labels(&mut net, id, path)?;
            volume = labels;
            probs = Some(averaged);
        }
        stage_volume(&staged, &f.out, &volume)?;
        let source = input.map(|p| p.display().to_string());
        stage_json(
            &staged,
            &f.out.with_extension("json"),
            &grid.sidecar(source.as_deref(), None),
        )?;
        if args.probs {
            let probs = match probs {
                Some(p) => p,
                None => {
                    let mut p = net.logits()?;
                    softmax_in_place(&mut p, grid.classes.len());
                    p
                }
            };
            let [x, y, z] = grid.dims;
            let bytes = voxel::npy::write_f32(&[x, y, z, grid.classes.len()], &probs)
                .map_err(|e| anyhow::anyhow!("class probabilities: {e}"))?;
            let path = f.out.with_extension(&PROBS_SUFFIX[1..]);
            staged
                .write(&path, &bytes)
                .with_context(|| format!("{}: cannot write", path.display()))?;
        }
        if let Some(png) = &f.png {
            stage_png(
                &staged,
                png,
                &picture(&net_config, er_img.as_ref(), &volume)?,
            )?;
        }
        progress.tick();
    }
    crate::io::commit(staged)?;
    if frames.len() == 1 {
        eprintln!("wrote {}", frames[0].out.display());
    } else {
        eprintln!("wrote {} volumes into {}", frames.len(), args.out.display());
    }
    if args.timings {
        println!("{}", median_times(&times));
        if let Some(w) = &window {
            let mut ms = w.ms.clone();
            ms.sort_by(f64::total_cmp);
            println!(
                "temporal K={}      {:>9.2} ms per frame (median; logits download, softmax, warp, argmax)",
                w.size,
                ms[ms.len() / 2]
            );
        }
        println!("{}", crate::memory::report(&net.workspace()));
    }
    Ok(())
}

/// The ER camera of `config` (its azimuth and elevation bands), as the tables build it.
pub fn equirect_of(config: &ModelConfig) -> Result<ocam::Equirect> {
    config
        .er
        .equirect()
        .with_context(|| format!("config `{}`", config.name))
}
