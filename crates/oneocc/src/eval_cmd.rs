//! `oneocc eval`: prediction and ground-truth folders of `.npy` volumes -> the paper's metrics
//! table and JSON (MonoScene's IoU / mIoU).

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use ocam::glam::DVec3;
use serde_json::json;
use voxel::metrics::{self, Confusion, Range, Scores};
use voxel::{CartesianGrid, ClassSet, npy};

use crate::progress::Progress;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Classes {
    /// Human360Occ: road, sidewalk, building, vegetation, car, truck, bus, two-wheeler, person, pole.
    H3o,
    /// QuadOcc: vehicle, pedestrian, road, building, vegetation, terrain.
    Quadocc,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum RangeArg {
    /// |x|, |y| <= 3.2 m.
    Near,
    /// |x|, |y| <= 6.4 m.
    Mid,
    /// |x|, |y| <= 12.8 m.
    Far,
    /// The whole grid.
    All,
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Folder of predicted volumes (`*.npy`, u8 [Nx, Ny, Nz]).
    #[arg(long)]
    pred: PathBuf,
    /// Folder of ground-truth volumes with the same file names (255 = ignored).
    #[arg(long)]
    gt: PathBuf,
    /// Class set.
    #[arg(long, value_enum)]
    classes: Classes,
    /// Range-wise protocol: XY-centred crop.
    #[arg(long, value_enum, default_value = "all")]
    range: RangeArg,
    /// Forward-centred horizontal field of view in degrees (e.g. 90, 180, 270, 360).
    #[arg(long, default_value_t = 360.0)]
    fov: f64,
    /// Grid dimensions NXxNYxNZ.
    #[arg(long, default_value = "64x64x8", value_parser = parse_dims)]
    grid: [usize; 3],
    /// Grid bounds xmin,ymin,zmin,xmax,ymax,zmax in metres.
    #[arg(long, default_value = "-12.8,-12.8,-2.0,12.8,12.8,1.2", allow_hyphen_values = true,
          value_parser = crate::unwarp_cmd::parse_list::<6>)]
    bounds: [f64; 6],
    /// Frames per second of the method, to report AET = mIoU x FPS.
    #[arg(long)]
    fps: Option<f64>,
    /// Also write the numbers as JSON here.
    #[arg(long)]
    json: Option<PathBuf>,
}

fn parse_dims(text: &str) -> Result<[usize; 3], String> {
    let dims: Vec<usize> = text
        .split('x')
        .map(|t| t.parse().ok().filter(|&n| n > 0))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("{text:?} is not NXxNYxNZ"))?;
    dims.try_into()
        .map_err(|_| format!("{text:?} is not NXxNYxNZ"))
}

/// The `.npy` volume names in `dir` (the `*.probs.npy` class probabilities `predict --probs`
/// writes beside them are not volumes).
fn npy_names(dir: &Path) -> Result<BTreeSet<String>> {
    let entries = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list the folder", dir.display()))?;
    let mut names = BTreeSet::new();
    for entry in entries {
        let entry = entry.with_context(|| format!("{}: cannot list the folder", dir.display()))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.ends_with(".npy") && !name.ends_with(PROBS_SUFFIX) && entry.path().is_file() {
            names.insert(name);
        }
    }
    Ok(names)
}

/// The file name ending of `predict --probs`'s per-class probabilities.
pub const PROBS_SUFFIX: &str = ".probs.npy";

fn grid_of(args: &EvalArgs) -> Result<CartesianGrid> {
    let [x0, y0, z0, x1, y1, z1] = args.bounds;
    let voxel = (x1 - x0) / args.grid[0] as f64;
    let grid = CartesianGrid::new(DVec3::new(x0, y0, z0), DVec3::new(x1, y1, z1), voxel)
        .with_context(|| format!("bad --bounds {:?}", args.bounds))?;
    if grid.dims() != args.grid {
        bail!(
            "--grid {:?} does not give cubic voxels over --bounds {:?} (voxel {voxel} m gives {:?})",
            args.grid,
            args.bounds,
            grid.dims()
        );
    }
    Ok(grid)
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let classes: &ClassSet = match args.classes {
        Classes::H3o => &voxel::H3O,
        Classes::Quadocc => &voxel::QUADOCC,
    };
    if !(args.fov > 0.0 && args.fov <= 360.0) {
        bail!("--fov {} must be in (0, 360] degrees", args.fov);
    }
    if args.fps.is_some_and(|f| !(f.is_finite() && f > 0.0)) {
        bail!("--fps must be a positive number");
    }
    let grid = grid_of(args)?;
    let (pred_names, gt_names) = (npy_names(&args.pred)?, npy_names(&args.gt)?);
    if let Some(name) = gt_names.difference(&pred_names).next() {
        bail!(
            "{}: no prediction for this ground truth (expected {})",
            args.gt.join(name).display(),
            args.pred.join(name).display()
        );
    }
    if let Some(name) = pred_names.difference(&gt_names).next() {
        bail!(
            "{}: no ground truth for this prediction (expected {})",
            args.pred.join(name).display(),
            args.gt.join(name).display()
        );
    }
    if gt_names.is_empty() {
        bail!("{}: no .npy volumes to evaluate", args.gt.display());
    }
    let range = match args.range {
        RangeArg::Near => Range::Near,
        RangeArg::Mid => Range::Mid,
        RangeArg::Far => Range::Far,
        RangeArg::All => Range::All,
    };
    let mut mask = metrics::fov_mask(&grid, args.fov.to_radians());
    if let Some(half) = range.half_width() {
        mask = metrics::and_masks(&mask, &metrics::range_mask(&grid, half));
    }
    let mut confusion = Confusion::new(classes.len());
    let mut progress = Progress::new("eval", gt_names.len());
    for name in &gt_names {
        let (pred_path, gt_path) = (args.pred.join(name), args.gt.join(name));
        let pred = npy::load(&pred_path, npy::read_label_volume)?;
        let gt = npy::load(&gt_path, npy::read_label_volume)?;
        for (path, dims) in [(&pred_path, pred.dims()), (&gt_path, gt.dims())] {
            if dims != grid.dims() {
                bail!(
                    "{}: volume is {dims:?}, the grid is {:?} (--grid)",
                    path.display(),
                    grid.dims()
                );
            }
        }
        confusion
            .add(pred.as_slice(), gt.as_slice(), Some(&mask))
            .with_context(|| format!("{} vs {}", pred_path.display(), gt_path.display()))?;
        progress.tick();
    }
    let scores = confusion.scores();
    print_table(classes, &scores, gt_names.len(), args);
    if let Some(path) = &args.json {
        let per_class: serde_json::Map<String, serde_json::Value> = classes.names[1..]
            .iter()
            .zip(&scores.per_class_iou)
            .map(|(n, v)| (n.to_string(), json!(v)))
            .collect();
        let mut doc = json!({
            "precision": scores.precision,
            "recall": scores.recall,
            "iou": scores.iou,
            "miou": scores.miou,
            "miou_present": scores.miou_present,
            "per_class_iou": per_class,
            "absent_classes": absent_classes(classes, &scores),
            "frames": gt_names.len(),
            "classes": classes.name,
            "range": format!("{:?}", args.range).to_lowercase(),
            "fov_deg": args.fov,
            "grid": grid.dims(),
        });
        if let (Some(fps), Some(miou)) = (args.fps, scores.miou) {
            doc["fps"] = json!(fps);
            doc["aet"] = json!(metrics::aet(miou, fps));
        }
        crate::io::write_json(path, &doc)?;
    }
    Ok(())
}

/// The names of the classes absent from both prediction and ground truth (scored 0).
pub fn absent_classes<'a>(classes: &'a ClassSet, s: &Scores) -> Vec<&'a str> {
    classes.names[1..]
        .iter()
        .zip(&s.present)
        .filter(|(_, p)| !**p)
        .map(|(n, _)| *n)
        .collect()
}

/// The metrics as a Markdown table: P, R, IoU, per-class IoU, MonoScene's mIoU and the
/// present-classes mean, in %. A class absent from both prediction and ground truth shows
/// `0.00*` (the 0 MonoScene scores it, which counts in the mIoU), explained by a line under
/// the table.
pub fn scores_table(classes: &ClassSet, s: &Scores) -> String {
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let mut head = vec!["P".to_string(), "R".into(), "IoU".into()];
    head.extend(classes.names[1..].iter().map(|n| n.to_string()));
    head.push("mIoU".into());
    head.push("mIoU present".into());
    let mut row = vec![fmt(s.precision), fmt(s.recall), fmt(s.iou)];
    row.extend(s.per_class_iou.iter().zip(&s.present).map(|(v, p)| {
        let v = fmt(Some(*v));
        if *p { v } else { v + "*" }
    }));
    row.push(fmt(s.miou));
    row.push(fmt(s.miou_present));
    let widths: Vec<usize> = head
        .iter()
        .zip(&row)
        .map(|(h, r)| h.len().max(r.len()))
        .collect();
    let line = |cells: &[String]| {
        let cells: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:>w$}"))
            .collect();
        format!("| {} |\n", cells.join(" | "))
    };
    let rule = widths
        .iter()
        .map(|w| "-".repeat(w + 2))
        .collect::<Vec<_>>()
        .join("|");
    let mut table = format!("{}|{rule}|\n{}", line(&head), line(&row));
    let n_absent = absent_classes(classes, s).len();
    if n_absent > 0 {
        let n = s.per_class_iou.len();
        table += &format!(
            "* absent from both prediction and ground truth: 0, as MonoScene scores it; mIoU is \
             the mean over all {n} classes (MonoScene's), mIoU present over the other {}\n",
            n - n_absent
        );
    }
    table
}

fn print_table(classes: &ClassSet, s: &Scores, frames: usize, args: &EvalArgs) {
    println!(
        "{} frames, {} classes, range {:?}, FoV {} deg, grid {} (all values in %)",
        frames,
        classes.name,
        args.range,
        args.fov,
        args.grid.map(|n| n.to_string()).join("x")
    );
    print!("{}", scores_table(classes, s));
    if let (Some(fps), Some(miou)) = (args.fps, s.miou) {
        println!(
            "AET = mIoU x FPS = {miou:.2} x {fps} = {:.1}",
            metrics::aet(miou, fps)
        );
    }
}
