//! `cargo xtask no-std`: each crate declared no_std is linked into a `#![no_std]` staticlib
//! that defines its own `#[panic_handler]` and global allocator, built with the crate's real
//! default-off feature set. If std reaches the crate graph through any dependency or feature,
//! rustc rejects the duplicate `panic_impl` lang item. A negative control builds the same probe
//! with the crate's `std` feature and requires exactly that failure, so the check itself is
//! known to bite.

use std::path::Path;
use std::process::Command;

use anyhow::{Context, Result, bail};

/// A no_std crate and a snippet that exercises its API (so its code is really linked).
struct NoStdCrate {
    name: &'static str,
    path: &'static str,
    /// Other workspace crates the usage snippet names (linked with their defaults off too).
    probe_deps: &'static [&'static str],
    usage: &'static str,
}

const CRATES: &[NoStdCrate] = &[
    NoStdCrate {
        name: "ocam",
        path: "crates/ocam",
        probe_deps: &[],
        usage: r##"
    let text = "#\n\n2 -100.0 0.0\n\n#\n\n2 100.0 60.0\n\n#\n\n4.5 5.5\n\n#\n\n1.0 0.0 0.0\n\n#\n\n10 12\n\n";
    let Ok(model) = ocam::OcamModel::parse(text) else { return -1.0 };
    let px = model.world2cam(ocam::glam::DVec3::new(x, 0.2, -1.0));
    let exact = model.world2cam_exact(ocam::glam::DVec3::new(x, 0.2, -1.0)).unwrap_or([0.0; 2]);
    let Ok(er) = ocam::Equirect::full_sphere(8, 4) else { return -2.0 };
    let uv = er.pixel(er.direction(ocam::glam::DVec2::new(1.5, 2.5))).unwrap_or_default();
    let Ok(map) = ocam::UnwarpMap::build(&er, &model, ocam::mount_forward(), |_, _| true) else { return -3.0 };
    let fit = model.fit_invpol(3).map(|f| f.max_error_px).unwrap_or(0.0);
    let s = model.to_calib_string(ocam::Precision::RoundTrip);
    px[0] + exact[1] + uv.x + map.valid().len() as f64 + fit + s.len() as f64 + ocam::atan_fast(x)
"##,
    },
    NoStdCrate {
        name: "voxel",
        path: "crates/voxel",
        probe_deps: &[],
        usage: r##"
    let Ok(grid) = voxel::CartesianGrid::paper(0.4) else { return -1.0 };
    let Ok(polar) = voxel::CylindricalGrid::for_cartesian(&grid) else { return -2.0 };
    let j = polar.cross_index(&grid);
    let ijk = grid.index(ocam_free_point(x)).unwrap_or([0; 3]);
    let vol = voxel::LabelVolume::filled(grid.dims(), 1);
    let bytes = voxel::npy::write_label_volume(&vol);
    let back = voxel::npy::read_label_volume(&bytes).map(|v| v.dims()[2]).unwrap_or(0);
    let mut c = voxel::metrics::Confusion::new(11);
    let _ = c.add(vol.as_slice(), vol.as_slice(), None);
    let gate = alloc::vec![false; grid.len()];
    let refined = voxel::gt::ModeFilter::default().apply(&vol, &gate).map(|v| v.as_slice()[0]).unwrap_or(0);
    j.as_slice()[7] as f64 + ijk[0] as f64 + back as f64 + c.scores().iou.unwrap_or(0.0) + f64::from(refined)
}

fn ocam_free_point(x: f64) -> glam::DVec3 {
    glam::DVec3::new(x, 0.5, 0.0)
"##,
    },
    NoStdCrate {
        name: "lift",
        path: "crates/lift",
        probe_deps: &["ocam", "voxel", "tensor"],
        usage: r##"
    let Ok(er) = ocam::Equirect::full_sphere(64, 32) else { return -1.0 };
    let view = lift::View::from(lift::ErView::new(er));
    let Ok(grid) = voxel::CartesianGrid::paper(1.6) else { return -2.0 };
    let Ok(tables) = lift::for_levels(&grid, 1, &view, &[4, 8]) else { return -3.0 };
    let Ok(noise) = lift::CalibrationNoise::new(lift::NoiseMode::Both, 0.02, 7) else { return -4.0 };
    let noisy = noise.apply(&tables[0].table, 3);
    let crop = tables[0].table.crop_fov(core::f64::consts::PI).map(|t| t.visible()).unwrap_or(0);
    noisy.positions()[0].x + tables[0].samples[1].positions[0][0] as f64 + crop as f64 + x
"##,
    },
    NoStdCrate {
        name: "tensor",
        path: "crates/tensor",
        probe_deps: &[],
        usage: r##"
    use tensor::Backend;
    let mut b = tensor::Reference;
    let Ok(shape) = tensor::Shape::new(&[2, 3]) else { return -1.0 };
    let Ok(t) = b.upload_f32(shape, &[x as f32, 1.0, 2.0, 3.0, 4.0, 5.0]) else { return -2.0 };
    b.to_vec_f32(&t).map(|v| f64::from(v[0])).unwrap_or(-3.0)
"##,
    },
    NoStdCrate {
        name: "nn2d",
        path: "crates/nn2d",
        probe_deps: &["tensor"],
        usage: r##"
    // The op's shape rule and its reference (running ops on a backend is decoder::Op's).
    let (Ok(xs), Ok(ws)) = (tensor::Shape::new(&[2, 2, 3]), tensor::Shape::new(&[3, 2])) else { return -1.0 };
    let p = nn2d::PointwiseParams { act: nn2d::Activation::Gelu };
    let Ok(os) = p.output_shape(xs, ws, None) else { return -3.0 };
    let mut out = [0.0f32; 8];
    if os.len() != out.len() { return -4.0 }
    nn2d::reference::matmul_bias_act(&[x as f32; 12], 3, &[0.5; 6], 2, None, p.act, &mut out);
    f64::from(out[0])
"##,
    },
    NoStdCrate {
        name: "decoder",
        path: "crates/decoder",
        probe_deps: &["tensor", "nn2d"],
        usage: r##"
    use tensor::Backend;
    let mut b = tensor::Reference;
    let (Ok(xs), Ok(ws)) = (tensor::Shape::new(&[3, 3, 3, 2]), tensor::Shape::new(&[3, 3, 3, 2])) else { return -1.0 };
    let (Ok(xt), Ok(wt)) = (b.upload_f32(xs, &[x as f32; 54]), b.upload_f32(ws, &[0.1; 54])) else { return -2.0 };
    let p = decoder::DepthwiseConv3dParams { kernel: 3, stride: 1, padding: 1, act: nn2d::Activation::Identity };
    let op = decoder::Op::DepthwiseConv3d(p, false);
    let Ok((os, dt)) = op.output(&[(xs, tensor::DType::F32), (ws, tensor::DType::F32)]) else { return -3.0 };
    let Ok(mut out) = b.alloc(dt, os) else { return -4.0 };
    if op.run(&mut b, &[&xt, &wt], &mut out).is_err() { return -5.0 }
    b.to_vec_f32(&out).map(|v| f64::from(v[13])).unwrap_or(-6.0)
"##,
    },
];

fn probe_source(usage: &str) -> String {
    format!(
        r#"#![no_std]
extern crate alloc;

use core::alloc::{{GlobalAlloc, Layout}};

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {{
    loop {{}}
}}

struct NoHeap;
// SAFETY: never hands out memory; allocation failure is reported as null.
unsafe impl GlobalAlloc for NoHeap {{
    unsafe fn alloc(&self, _: Layout) -> *mut u8 {{
        core::ptr::null_mut()
    }}
    unsafe fn dealloc(&self, _: *mut u8, _: Layout) {{}}
}}

#[global_allocator]
static HEAP: NoHeap = NoHeap;

#[unsafe(no_mangle)]
pub extern "C" fn probe(x: f64) -> f64 {{
{usage}
}}
"#
    )
}

/// Builds the probe for `krate` with `features`; returns (success, stderr).
fn build_probe(krate: &NoStdCrate, features: &[&str], tag: &str) -> Result<(bool, String)> {
    let root = crate::root();
    let dir = root
        .join("target/no-std-check")
        .join(format!("{}-{tag}", krate.name));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let features = features
        .iter()
        .map(|f| format!("{f:?}"))
        .collect::<Vec<_>>()
        .join(", ");
    let manifest = format!(
        r#"[package]
name = "no-std-probe-{name}"
version = "0.0.0"
edition = "2024"
publish = false

[lib]
crate-type = ["staticlib"]
path = "lib.rs"

[dependencies]
{name} = {{ package = "oneocc-{name}", path = {path:?}, default-features = false, features = [{features}] }}
glam = {{ version = "0.30", default-features = false, features = ["libm"] }}
{probe_deps}

[profile.dev]
panic = "abort"

[profile.release]
panic = "abort"

[workspace]
"#,
        name = krate.name,
        path = root.join(krate.path),
        probe_deps = krate
            .probe_deps
            .iter()
            .map(|d| format!(
                "{d} = {{ package = \"oneocc-{d}\", path = {:?}, default-features = false }}\n",
                root.join("crates").join(d)
            ))
            .collect::<String>(),
    );
    write_if_changed(&dir.join("Cargo.toml"), &manifest)?;
    write_if_changed(&dir.join("lib.rs"), &probe_source(krate.usage))?;
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let lockfile = root.join("Cargo.lock");
    let _ = std::fs::copy(&lockfile, dir.join("Cargo.lock"));
    let out = Command::new(cargo)
        .args(["build", "--quiet", "--target-dir"])
        .arg(root.join("target/no-std-check/target"))
        .current_dir(&dir)
        .output()
        .context("cannot run cargo")?;
    Ok((
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

fn write_if_changed(path: &Path, text: &str) -> Result<()> {
    if std::fs::read_to_string(path).ok().as_deref() != Some(text) {
        std::fs::write(path, text).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}

pub fn check_all() -> Result<()> {
    let mut failed = Vec::new();
    for krate in CRATES {
        let (ok, stderr) = build_probe(krate, &[], "no-std")?;
        if ok {
            println!(
                "no-std: {:<10} ok (linked into a #![no_std] staticlib with its own panic handler)",
                krate.name
            );
        } else {
            println!("no-std: {:<10} FAILED\n{stderr}", krate.name);
            failed.push(krate.name);
            continue;
        }
        // Negative control: with std on, the same probe must fail on the duplicate lang item.
        let (ok, stderr) = build_probe(krate, &["std"], "with-std")?;
        if ok || !stderr.contains("panic_impl") {
            println!(
                "no-std: {:<10} negative control did not fail on a duplicate panic_impl:\n{stderr}",
                krate.name
            );
            failed.push(krate.name);
        } else {
            println!(
                "no-std: {:<10} negative control ok (features = [\"std\"] fails: duplicate panic_impl)",
                krate.name
            );
        }
    }
    if !failed.is_empty() {
        bail!("no_std check failed for: {}", failed.join(", "));
    }
    Ok(())
}
