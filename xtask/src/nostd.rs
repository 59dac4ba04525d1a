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
    usage: &'static str,
}

const CRATES: &[NoStdCrate] = &[NoStdCrate {
    name: "ocam",
    path: "crates/ocam",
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
}];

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
{name} = {{ path = {path:?}, default-features = false, features = [{features}] }}

[profile.dev]
panic = "abort"

[profile.release]
panic = "abort"

[workspace]
"#,
        name = krate.name,
        path = root.join(krate.path),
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
