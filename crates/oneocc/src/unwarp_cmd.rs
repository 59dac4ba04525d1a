//! `oneocc unwarp`: camera image + calibration -> equirectangular panorama.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use ocam::glam::DMat3;
use ocam::{Equirect, UnwarpMap};

use crate::io::{load_calib, read_rgb, write_png};

/// How the camera sits in the grid frame (X forward, Y left, Z up).
#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum Mount {
    /// Optical axis up (+Z), image top facing forward: a PAL on a legged robot.
    Up,
    /// Optical axis forward (+X), image top up: an ordinary fisheye.
    Forward,
}

/// Camera pose flags shared by the commands that place a camera in the grid frame.
#[derive(Args, Debug, Clone)]
pub struct PoseArgs {
    /// Base orientation of the camera.
    #[arg(long, value_enum, default_value = "up")]
    pub mount: Mount,
    /// Extra rotation on top of the mount: yaw,pitch,roll in degrees (grid frame,
    /// R = Rz(yaw) Ry(pitch) Rx(roll) R_mount).
    #[arg(long, value_parser = parse_list::<3>, allow_hyphen_values = true, default_value = "0,0,0")]
    pub ypr: [f64; 3],
}

impl PoseArgs {
    /// `R_grid<-cam`.
    pub fn rotation(&self) -> DMat3 {
        let mount = match self.mount {
            Mount::Up => ocam::mount_up(),
            Mount::Forward => ocam::mount_forward(),
        };
        let [y, p, r] = self.ypr.map(f64::to_radians);
        ocam::ypr_rotation(y, p, r) * mount
    }
}

#[derive(Args, Debug)]
pub struct UnwarpArgs {
    /// The camera's `calib_results.txt`.
    #[arg(long)]
    calib: PathBuf,
    /// The camera image (PNG), of the calibration's size.
    #[arg(long = "in")]
    input: PathBuf,
    /// The equirectangular panorama to write (PNG).
    #[arg(long)]
    out: PathBuf,
    /// Panorama width in pixels (covers azimuth -180..180 deg).
    #[arg(long)]
    width: u32,
    /// Panorama height in pixels (covers el-min..el-max).
    #[arg(long)]
    height: u32,
    /// Lowest elevation, degrees.
    #[arg(long, default_value_t = -50.0, allow_negative_numbers = true)]
    el_min: f64,
    /// Highest elevation, degrees.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    el_max: f64,
    /// Only sample the annulus R_INNER,R_OUTER (sensor radius in pixels), e.g. a PAL's ring.
    #[arg(long, value_parser = parse_list::<2>)]
    annulus: Option<[f64; 2]>,
    #[command(flatten)]
    pose: PoseArgs,
}

pub fn run(args: &UnwarpArgs) -> Result<()> {
    let model = load_calib(&args.calib)?;
    let img = read_rgb(&args.input)?;
    if (img.width(), img.height()) != (model.width(), model.height()) {
        bail!(
            "{}: image is {}x{} but the calibration {} is for {}x{}",
            args.input.display(),
            img.width(),
            img.height(),
            args.calib.display(),
            model.width(),
            model.height()
        );
    }
    let er = Equirect::panorama(
        args.width,
        args.height,
        [args.el_min.to_radians(), args.el_max.to_radians()],
    )
    .context("bad panorama geometry")?;
    let annulus = match args.annulus {
        Some([lo, hi]) if lo >= 0.0 && lo < hi => Some((lo, hi)),
        Some(_) => bail!("--annulus must be R_INNER,R_OUTER with 0 <= R_INNER < R_OUTER"),
        None => None,
    };
    let map = UnwarpMap::build(&er, &model, args.pose.rotation(), |row, col| {
        annulus.is_none_or(|(lo, hi)| (lo..=hi).contains(&model.sensor_radius(row, col)))
    })?;
    let valid = map.valid().iter().filter(|&&v| v).count();
    let out = map.remap_image(&img)?;
    write_png(&args.out, &out)?;
    eprintln!(
        "wrote {} ({}x{}, {:.1}% of pixels see the image)",
        args.out.display(),
        er.width(),
        er.height(),
        100.0 * valid as f64 / map.valid().len() as f64
    );
    Ok(())
}

/// Parses `N` comma-separated finite numbers, e.g. `160,500`.
pub fn parse_list<const N: usize>(text: &str) -> Result<[f64; N], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("{text:?} is not a list of numbers"))?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("expected {N} comma-separated numbers, found {}", v.len()))
}
