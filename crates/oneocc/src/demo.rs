//! `oneocc demo`: the geometric main job until the network lands. Builds a synthetic PAL,
//! renders a calibration pattern through it, unwarps the annulus to an ER panorama, checks the
//! camera model's round trips and writes the PNGs and the PAL's `calib_results.txt`.

use std::f64::consts::PI;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Args;
use image::RgbImage;
use ocam::glam::DVec3;
use ocam::{Equirect, Precision, SyntheticPal, SyntheticPalParams, UnwarpMap};

use crate::io::write_png;

#[derive(Args, Debug)]
pub struct DemoArgs {
    /// Output folder (created if missing).
    #[arg(long, default_value = "oneocc-demo")]
    out: PathBuf,
    /// Annulus image size (square), pixels.
    #[arg(long, default_value_t = 1024)]
    size: u32,
    /// Panorama width, pixels.
    #[arg(long, default_value_t = 1440)]
    er_width: u32,
    /// Panorama height, pixels.
    #[arg(long, default_value_t = 240)]
    er_height: u32,
}

/// The pattern seen all around: sky above the horizon, a checkerboard of 15 deg x 5 deg cells
/// below, tinted by compass direction, with a red marker straight ahead.
fn world_colour(d: DVec3) -> [u8; 3] {
    let az = (-d.y).atan2(d.x).to_degrees(); // right of forward
    let el = d.z.atan2(d.x.hypot(d.y)).to_degrees();
    if az.abs() < 2.0 && el.abs() < 8.0 {
        return [230, 30, 30];
    }
    if el > 0.0 {
        let t = (el / 10.0).min(1.0);
        return [(150.0 - 60.0 * t) as u8, (190.0 - 50.0 * t) as u8, 240];
    }
    let hue = (az + 180.0) / 360.0;
    let tint = [
        0.55 + 0.45 * (2.0 * PI * hue).cos(),
        0.55 + 0.45 * (2.0 * PI * (hue - 1.0 / 3.0)).cos(),
        0.55 + 0.45 * (2.0 * PI * (hue + 1.0 / 3.0)).cos(),
    ];
    let checker = ((az / 15.0).floor() as i64 + (el / 5.0).floor() as i64).rem_euclid(2) == 0;
    let level = if checker { 235.0 } else { 70.0 };
    tint.map(|t| (level * t) as u8)
}

pub fn run(args: &DemoArgs) -> Result<()> {
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create folder", args.out.display()))?;
    let half = f64::from(args.size) / 2.0;
    let params = SyntheticPalParams {
        width: args.size,
        height: args.size,
        r_inner: 0.3125 * half,
        r_outer: 0.9765625 * half,
        ..SyntheticPalParams::default()
    };
    let t = Instant::now();
    let pal = SyntheticPal::new(params).context("cannot build the synthetic PAL")?;
    let build_ms = t.elapsed().as_secs_f64() * 1e3;
    println!(
        "synthetic PAL {}x{}: elevation {:.0}..{:.0} deg on radii {:.0}..{:.0} px, invpol degree {} good to {:.1e} px ({build_ms:.1} ms)",
        params.width,
        params.height,
        params.el_min.to_degrees(),
        params.el_max.to_degrees(),
        params.r_inner,
        params.r_outer,
        pal.model.invpol().len() - 1,
        pal.invpol_error_px
    );

    // Round trip over the whole annulus: pixel -> ray -> pixel, invpol and exact.
    let (mut worst_invpol, mut worst_exact, mut n) = (0.0f64, 0.0f64, 0usize);
    for row in (0..params.height).step_by(3) {
        for col in (0..params.width).step_by(3) {
            let (r, c) = (f64::from(row), f64::from(col));
            if !pal.in_annulus(r, c) {
                continue;
            }
            let ray = pal.model.cam2world(r, c);
            let d = |p: [f64; 2]| (p[0] - r).hypot(p[1] - c);
            worst_invpol = worst_invpol.max(d(pal.model.world2cam(ray)));
            worst_exact = worst_exact.max(d(pal
                .model
                .world2cam_exact(ray)
                .context("ray outside the lens")?));
            n += 1;
        }
    }
    println!(
        "round trip pixel -> ray -> pixel over {n} annulus pixels: max {worst_invpol:.2e} px (invpol), {worst_exact:.2e} px (exact solver)"
    );

    let raw = RgbImage::from_raw(params.width, params.height, pal.render_rgb8(world_colour))
        .context("render size")?;
    let er = Equirect::panorama(
        args.er_width,
        args.er_height,
        [params.el_min, params.el_max],
    )?;
    let t = Instant::now();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c))?;
    let table_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let pano = map.remap_image(&raw)?;
    let remap_ms = t.elapsed().as_secs_f64() * 1e3;
    let valid = map.valid().iter().filter(|&&v| v).count();
    println!(
        "unwarp {}x{} -> {}x{}: table {table_ms:.1} ms (once per camera), remap {remap_ms:.2} ms per frame, {:.1}% valid",
        params.width,
        params.height,
        er.width(),
        er.height(),
        100.0 * valid as f64 / map.valid().len() as f64
    );

    let annulus_png = args.out.join("pal_annulus.png");
    let pano_png = args.out.join("er_panorama.png");
    let calib = args.out.join("pal_calib_results.txt");
    write_png(&annulus_png, &raw)?;
    write_png(&pano_png, &pano)?;
    pal.model.save(&calib, Precision::RoundTrip)?;
    println!(
        "wrote {}, {} and {}",
        annulus_png.display(),
        pano_png.display(),
        calib.display()
    );
    println!(
        "unwarp it yourself: oneocc unwarp --calib {} --in {} --out er.png --width {} --height {} --annulus {},{}",
        calib.display(),
        annulus_png.display(),
        er.width(),
        er.height(),
        params.r_inner,
        params.r_outer
    );
    Ok(())
}
