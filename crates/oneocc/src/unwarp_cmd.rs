//! `oneocc unwarp`: camera image + calibration -> equirectangular panorama.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use ocam::Equirect;
use ocam::glam::DMat3;
use oneocc::strip::StripUnwarp;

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
    /// `R_grid<-cam = Rz(yaw) Ry(pitch) Rx(roll) R_mount`; exactly `R_mount` (the matrix a
    /// model config's `raw_mount` gives) when the extra rotation is zero, so that
    /// `unwarp --mount up` and `predict --raw` sample at bit-identical positions.
    pub fn rotation(&self) -> DMat3 {
        let mount = match self.mount {
            Mount::Up => ocam::mount_up(),
            Mount::Forward => ocam::mount_forward(),
        };
        if self.ypr == [0.0; 3] {
            return mount;
        }
        let [y, p, r] = self.ypr.map(f64::to_radians);
        ocam::ypr_rotation(y, p, r) * mount
    }
}

#[derive(Args, Debug)]
pub struct UnwarpArgs {
    /// The camera's `calib_results.txt`.
    #[arg(long)]
    calib: PathBuf,
    /// The camera image (PNG or JPEG), of the calibration's size.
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
    crate::limits::at_most("--width", args.width, crate::limits::IMAGE_SIDE)?;
    crate::limits::at_most("--height", args.height, crate::limits::IMAGE_SIDE)?;
    let model = load_calib(&args.calib)?;
    let img = read_rgb(&args.input)?;
    let er = Equirect::panorama(
        args.width,
        args.height,
        [args.el_min.to_radians(), args.el_max.to_radians()],
    )
    .context("bad panorama geometry")?;
    let strip = StripUnwarp::new(&args.calib, &model, &er, args.pose.rotation(), args.annulus)?;
    let out = strip.apply(&args.input, &img)?;
    write_png(&args.out, &out)?;
    eprintln!(
        "wrote {} ({}x{}, {:.1}% of pixels see the image)",
        args.out.display(),
        er.width(),
        er.height(),
        100.0 * strip.seen_fraction()
    );
    Ok(())
}

/// Parses `N` comma-separated finite numbers, e.g. `160,500`.
pub fn parse_list<const N: usize>(text: &str) -> Result<[f64; N], String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|t| t.trim().parse::<f64>().ok().filter(|v| v.is_finite()))
        .collect::<Option<_>>()
        .ok_or_else(|| format!("{} is not a list of numbers", crate::limits::shorten(text)))?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("expected {N} comma-separated numbers, found {}", v.len()))
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::parse_list;

    #[test]
    fn number_lists_parse_exactly_n_finite_numbers() {
        assert_eq!(parse_list::<2>("0.5, -3e2").unwrap(), [0.5, -300.0]);
        for bad in ["1", "1,2,3", "1,nan", "1,inf", "1,,2", "", "1;2"] {
            assert!(parse_list::<2>(bad).is_err(), "{bad}");
        }
        // A long token is echoed shortened: the error stays one short line.
        let e = parse_list::<2>(&"9".repeat(10_000)).unwrap_err();
        assert!(e.len() < 120 && e.contains("(10000 bytes)"), "{e}");
    }

    proptest! {
        #[test]
        fn any_text_is_a_list_or_a_short_error(text in ".{0,200}") {
            match parse_list::<3>(&text) {
                Ok(v) => prop_assert!(v.iter().all(|x| x.is_finite())),
                Err(e) => prop_assert!(e.len() < 400, "{}", e),
            }
        }
    }
}
