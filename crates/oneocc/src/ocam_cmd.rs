//! `oneocc ocam world2cam | cam2world | fit-invpol`.

use std::io::{BufRead, BufWriter, Write};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Subcommand;
use ocam::Precision;
use ocam::glam::DVec3;

use crate::io::load_calib;

#[derive(Subcommand)]
pub enum OcamCommand {
    /// Lines `x y z` (toolbox camera frame) on stdin -> lines `row col` on stdout.
    World2cam {
        /// The `calib_results.txt`.
        #[arg(long)]
        calib: PathBuf,
        /// Solve the direct polynomial instead of using invpol (rays outside the lens fail).
        #[arg(long)]
        exact: bool,
    },
    /// Lines `row col` on stdin -> lines `x y z` (unit ray, toolbox camera frame) on stdout.
    Cam2world {
        /// The `calib_results.txt`.
        #[arg(long)]
        calib: PathBuf,
    },
    /// Refit the inverse polynomial and write a new calibration file.
    FitInvpol {
        /// The `calib_results.txt` to refit.
        #[arg(long)]
        calib: PathBuf,
        /// Degree of the new inverse polynomial.
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=40))]
        degree: u32,
        /// Where to write the refitted calibration.
        #[arg(long)]
        out: PathBuf,
        /// Write the toolbox's 6-digit format instead of full round-trip precision.
        #[arg(long)]
        toolbox_precision: bool,
    },
}

pub fn run(command: OcamCommand) -> Result<()> {
    match command {
        OcamCommand::World2cam { calib, exact } => {
            let model = load_calib(&calib)?;
            map_lines::<3>(|[x, y, z], out| {
                let p = DVec3::new(x, y, z);
                if !p.length_squared().is_finite() {
                    bail!("the point's norm overflows (|p|^2 is not finite)");
                }
                let px = if exact {
                    model
                        .world2cam_exact(p)
                        .context("the ray is outside the lens's valid range")?
                } else {
                    model.world2cam(p)
                };
                Ok(writeln!(out, "{} {}", px[0], px[1])?)
            })
        }
        OcamCommand::Cam2world { calib } => {
            let model = load_calib(&calib)?;
            map_lines::<2>(|[row, col], out| {
                let r = model.cam2world(row, col);
                if !r.is_finite() {
                    bail!("pixel ({row:?}, {col:?}) gives no finite ray");
                }
                Ok(writeln!(out, "{} {} {}", r.x, r.y, r.z)?)
            })
        }
        OcamCommand::FitInvpol {
            calib,
            degree,
            out,
            toolbox_precision,
        } => {
            let model = load_calib(&calib)?;
            let fit = model
                .fit_invpol(degree as usize)
                .with_context(|| format!("{}: invpol fit failed", calib.display()))?;
            let precision = if toolbox_precision {
                Precision::Toolbox
            } else {
                Precision::RoundTrip
            };
            fit.model.save(&out, precision)?;
            let [t0, t1] = fit.theta_range;
            eprintln!(
                "fitted degree {degree} over theta {:.2}..{:.2} deg (sensor radius 0..{:.1} px): max error {:.3e} px (was {:.3e} px with the file's invpol)",
                t0.to_degrees(),
                t1.to_degrees(),
                model.valid_radius(),
                fit.max_error_px,
                model.invpol_error_px(),
            );
            Ok(())
        }
    }
}

/// Applies `f` to every non-blank, non-`#` stdin line of exactly `N` numbers; a bad line is an
/// error naming its line number.
fn map_lines<const N: usize>(f: impl Fn([f64; N], &mut dyn Write) -> Result<()>) -> Result<()> {
    let stdin = std::io::stdin().lock();
    let mut out = BufWriter::new(std::io::stdout().lock());
    for (i, line) in stdin.lines().enumerate() {
        let line_no = i + 1;
        let line = line.with_context(|| format!("stdin line {line_no}: cannot read"))?;
        let content = line.trim();
        if content.is_empty() || content.starts_with('#') {
            continue;
        }
        let values =
            parse_numbers::<N>(content).with_context(|| format!("stdin line {line_no}"))?;
        f(values, &mut out).with_context(|| format!("stdin line {line_no}"))?;
    }
    out.flush()?;
    Ok(())
}

fn parse_numbers<const N: usize>(line: &str) -> Result<[f64; N]> {
    let tokens: Vec<&str> = line.split_whitespace().collect();
    if tokens.len() != N {
        bail!("expected {N} numbers, found {}", tokens.len());
    }
    let mut values = [0.0; N];
    for (v, t) in values.iter_mut().zip(&tokens) {
        *v = t
            .parse()
            .ok()
            .filter(|v: &f64| v.is_finite())
            .with_context(|| format!("{} is not a finite number", crate::limits::shorten(t)))?;
    }
    Ok(values)
}
