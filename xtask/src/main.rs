//! `cargo xtask`: the project's automation (matklad's xtask pattern). CI calls only these, so
//! what CI checks is what a developer can run.
//!
//! - `cargo xtask test`: the whole test suite in release (doctests included), the no_std
//!   check, the cross-backend conformance (reference vs CPU vs Vulkan; Vulkan on lavapipe in
//!   CI), the GPU report of `tiny` for one frame, the docs with warnings as errors, and the
//!   packaging of every library crate.
//! - `cargo xtask docs`: `cargo doc --workspace --no-deps` with `RUSTDOCFLAGS=-D warnings`.
//! - `cargo xtask package`: `cargo package` of every published crate, each verified by
//!   building it from its packaged sources against the others' packages.
//! - `cargo xtask no-std`: links every no_std crate into a `#![no_std]` staticlib with its own
//!   `#[panic_handler]`; std sneaking in fails with a duplicate `panic_impl`.
//! - `cargo xtask conformance [--backend NAME] [--op NAME]`: every op of the backend seam
//!   against the reference, per backend.
//! - `cargo xtask gpu-report [--config LIST] [--runs N]`: the network per Table 10 stage on
//!   the Vulkan device (timestamp queries) beside the paper's figures, labels checked against
//!   the CPU backend.
//! - `cargo xtask bench [ocam | voxel | ops | sim | all]`: throughput beside NumPy/SciPy (ops:
//!   onnxruntime / PyTorch) peers run in the same command, with ratios.
//! - `cargo xtask fuzz [--seconds N] [--target NAME]`: the cargo-fuzz target of every file
//!   parser (nightly + cargo-fuzz), seeded from `tests/data`.
//! - `cargo xtask msrv`: the workspace checked with the toolchain its `rust-version` names.

mod bench;
mod bench_ops;
mod bench_voxel;
mod conformance;
mod fuzz;
mod gpu_report;
mod msrv;
mod nostd;

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result, bail};

fn main() {
    if let Err(e) = run() {
        eprintln!("xtask: error: {e:#}");
        std::process::exit(1);
    }
}

const USAGE: &str = "usage: cargo xtask <test | no-std | docs | package | conformance [--backend NAME] [--op NAME] | gpu-report [--config LIST] [--runs N] | bench [ocam | voxel | ops | sim | all] | fuzz [--seconds N] [--target NAME] | msrv>";

fn run() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("test") => {
            cargo(&["test", "--workspace", "--release"])?;
            nostd::check_all()?;
            conformance::run(&[])?;
            gpu_report::in_tests()?;
            docs()?;
            package()
        }
        Some("no-std") => nostd::check_all(),
        Some("docs") => docs(),
        Some("package") => package(),
        Some("conformance") => conformance::run(&args[1..]),
        Some("gpu-report") => gpu_report::run(&args[1..]),
        Some("fuzz") => fuzz::run(&args[1..]),
        Some("msrv") => msrv::run(),
        Some("bench") => bench::run(
            args.get(1).map(String::as_str).unwrap_or("ocam"),
            args.get(2..).unwrap_or_default(),
        ),
        _ => bail!("{USAGE}"),
    }
}

/// The API docs of every crate, rustdoc warnings (broken or private links) as errors.
fn docs() -> Result<()> {
    cargo_with(
        &["doc", "--workspace", "--no-deps"],
        &[("RUSTDOCFLAGS", "-D warnings")],
    )
}

/// The crates that are not published (`publish = false`), left out of `cargo package`.
const UNPUBLISHED: [&str; 2] = ["xtask", "oneocc-integration"];

/// `cargo package` of every published crate: each is packaged and then built from its
/// packaged sources (a crate that reads a file outside itself, or a dependency without a
/// version, fails here). `--allow-dirty` so that it checks the working tree as it is.
fn package() -> Result<()> {
    forget_packaged_sources()?;
    let mut args = vec!["package", "--workspace", "--allow-dirty"];
    for name in UNPUBLISHED {
        args.extend(["--exclude", name]);
    }
    // The verification builds only need to compile: no debug info makes them faster.
    cargo_with(&args, &[("CARGO_PROFILE_DEV_DEBUG", "0")])
}

/// Removes the sources that an earlier `cargo package` unpacked from its overlay registry
/// (`$CARGO_HOME/registry/src/-HASH/oneocc-*`, the hash named by the workspace path). Cargo
/// reuses such a folder when it exists, so without this a verification build of one crate
/// compiles its workspace dependencies as an earlier run packaged them: every version here
/// stays 0.1.0 while the code changes.
fn forget_packaged_sources() -> Result<()> {
    let home = match std::env::var_os("CARGO_HOME") {
        Some(home) => PathBuf::from(home),
        None => match std::env::var_os("HOME") {
            Some(home) => Path::new(&home).join(".cargo"),
            None => return Ok(()),
        },
    };
    let Ok(registries) = std::fs::read_dir(home.join("registry/src")) else {
        return Ok(());
    };
    for registry in registries.flatten() {
        // Overlay registries are unnamed (`-HASH`); crates.io's folder is `index.crates.io-HASH`.
        if !registry.file_name().to_string_lossy().starts_with('-') {
            continue;
        }
        for unpacked in std::fs::read_dir(registry.path())?.flatten() {
            if unpacked
                .file_name()
                .to_string_lossy()
                .starts_with("oneocc-")
            {
                std::fs::remove_dir_all(unpacked.path())
                    .with_context(|| format!("cannot remove {}", unpacked.path().display()))?;
            }
        }
    }
    Ok(())
}

/// The workspace root (xtask lives one folder below it).
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("xtask is inside the workspace")
        .to_path_buf()
}

/// Runs `cargo ARGS` in the workspace root, failing on a non-zero exit.
pub fn cargo(args: &[&str]) -> Result<()> {
    cargo_with(args, &[])
}

/// [`cargo`] with the environment variables `env` set for it.
fn cargo_with(args: &[&str], env: &[(&str, &str)]) -> Result<()> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(&cargo)
        .args(args)
        .envs(env.iter().copied())
        .current_dir(root())
        .status()
        .with_context(|| format!("cannot run {cargo}"))?;
    if !status.success() {
        let env: String = env.iter().map(|(k, v)| format!("{k}={v:?} ")).collect();
        bail!("`{env}cargo {}` failed ({status})", args.join(" "));
    }
    Ok(())
}
