//! The whole pipeline over a folder of frames through the library entry point
//! ([`oneocc::Predictor`]): each image in, a labelled voxel grid out, with the count of
//! occupied voxels per class and the stage timings.
//!
//! ```sh
//! # ER panoramas (the shipped H3O model):
//! cargo run --release -p oneocc --example predict_folder -- tiny DIR
//! # a PAL's raw annulus frames with their calibration (the shipped QuadOcc model):
//! cargo run --release -p oneocc --example predict_folder -- tiny-quadocc DIR calib_results.txt
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use oneocc::{Backend, Predictor};

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (model, dir) = match &args[..] {
        [m, d, ..] => (m.as_str(), PathBuf::from(d)),
        _ => bail!("usage: predict_folder MODEL DIR [CALIB]"),
    };
    let calib = args.get(2).map(PathBuf::from);
    let mut predictor = Predictor::new(model, Backend::Auto, calib.as_deref(), None)?;
    let grid = predictor.grid().clone();
    println!(
        "model {model} on {}: grid {:?} of {} m voxels in `{}`",
        predictor.backend(),
        grid.dims,
        grid.voxel_size,
        grid.frame_id
    );
    let mut frames: Vec<PathBuf> = std::fs::read_dir(&dir)
        .with_context(|| format!("{}: cannot read folder", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "png" || e == "jpg"))
        .collect();
    frames.sort();
    for path in &frames {
        let image = image::open(path)
            .with_context(|| format!("{}: cannot read", path.display()))?
            .into_rgb8();
        let name = path.display().to_string();
        let prediction = match calib {
            Some(_) => predictor.predict_raw(&image, &name, false)?,
            None => predictor.predict_er(&image, &name, false)?,
        };
        let mut counts = vec![0usize; grid.classes.len()];
        for &label in prediction.labels.as_slice() {
            counts[usize::from(label)] += 1;
        }
        let occupied: Vec<String> = counts
            .iter()
            .zip(&grid.classes)
            .skip(1)
            .filter(|(n, _)| **n > 0)
            .map(|(n, c)| format!("{c} {n}"))
            .collect();
        println!(
            "{}: {} ({:.1} ms)",
            path.display(),
            occupied.join(", "),
            prediction.times.total
        );
    }
    Ok(())
}
