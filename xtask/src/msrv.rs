//! `cargo xtask msrv`: checks the whole workspace (every target) with the toolchain the
//! workspace's `rust-version` names, so that the number is true. Needs that toolchain
//! (`rustup toolchain install 1.89 --profile minimal`); builds into `target/msrv`.

use std::process::Command;

use anyhow::{Context, Result, bail};

/// The `rust-version = "X.Y"` of the workspace manifest.
fn rust_version(manifest: &str) -> Option<&str> {
    manifest
        .lines()
        .find_map(|l| l.trim().strip_prefix("rust-version = "))
        .map(|v| v.trim_matches('"'))
}

pub fn run() -> Result<()> {
    let root = crate::root();
    let manifest = std::fs::read_to_string(root.join("Cargo.toml")).context("Cargo.toml")?;
    let version = rust_version(&manifest).context("Cargo.toml has no rust-version")?;
    let toolchain = format!("+{version}");
    let status = Command::new("cargo")
        .args([&toolchain, "check", "--workspace", "--all-targets"])
        .env("CARGO_TARGET_DIR", root.join("target").join("msrv"))
        .current_dir(&root)
        .status()
        .context("cannot run cargo")?;
    if !status.success() {
        bail!(
            "`cargo {toolchain} check --workspace --all-targets` failed: rust-version {version} is not true (or the toolchain is missing: rustup toolchain install {version} --profile minimal)"
        );
    }
    eprintln!("msrv: the workspace builds with Rust {version}");
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn reads_the_workspace_rust_version() {
        let m = "[workspace.package]\nversion = \"0.1.0\"\nrust-version = \"1.89\"\n";
        assert_eq!(super::rust_version(m), Some("1.89"));
        assert_eq!(super::rust_version("[package]\n"), None);
    }
}
