//! `oneocc tables`: a network configuration (+ raw camera calibration) -> the projection-table
//! file the PyTorch reference samples with (`docs/network.md` section 4).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use model::{ModelConfig, Tables};

use crate::io::raw_camera;
use crate::unwarp_cmd::parse_list;

#[derive(Args, Debug)]
pub struct TablesArgs {
    /// A configuration file, or a preset name (tiny, paper-h3o, paper-quadocc).
    #[arg(long)]
    config: String,
    /// The raw camera's `calib_results.txt` (projections `raw` and `dual`).
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Mask the raw view to the annulus R_INNER,R_OUTER (sensor radius in pixels), e.g. a PAL's ring.
    #[arg(long, value_parser = parse_list::<2>)]
    annulus: Option<[f64; 2]>,
    /// The tables file to write (safetensors).
    #[arg(long)]
    out: PathBuf,
}

pub fn run(args: &TablesArgs) -> Result<()> {
    let config = ModelConfig::from_arg(&args.config)?;
    let raw = raw_camera(args.calib.as_deref(), args.annulus)?;
    let tables = Tables::build(&config, raw.as_ref()).with_context(|| match &args.calib {
        Some(p) => format!("config {}, calibration {}", config.name, p.display()),
        None => format!("config {}", config.name),
    })?;
    tables.write(&args.out)?;
    let voxels: usize = tables.cart_dims.first().map_or(0, |d| d.iter().product());
    eprintln!(
        "wrote {} ({} views, {} Cartesian voxels at level 0)",
        args.out.display(),
        tables.views.len(),
        voxels
    );
    Ok(())
}
