//! `cargo xtask fuzz [--seconds N] [--target NAME]`: each cargo-fuzz target of `fuzz/` (one
//! per parser of `oneocc_integration::parsers`) for N seconds (default 60), its corpus seeded
//! from the parser's files in `tests/data`, under libFuzzer's memory limits (a parser asking
//! for more than 512 MB on one malloc, or holding more than 1 GB, is a finding). Needs a
//! nightly toolchain and `cargo install cargo-fuzz`; prints per target the executions and
//! the outcome, and fails if any target found a crash (the input is kept under
//! `fuzz/artifacts/`).

use std::process::Command;

use anyhow::{Context, Result, bail};
use oneocc_integration::parsers::{PARSERS, seed_corpus};

/// What one target's run did.
struct Outcome {
    target: &'static str,
    executions: u64,
    finding: Option<String>,
}

/// `-print_final_stats=1`'s `stat::number_of_executed_units: N`.
fn executions(stderr: &str) -> u64 {
    stderr
        .lines()
        .find_map(|l| l.strip_prefix("stat::number_of_executed_units:"))
        .and_then(|n| n.trim().parse().ok())
        .unwrap_or(0)
}

/// libFuzzer's one-line verdict on a failed run (`==N== ERROR: libFuzzer: ...`, a panic
/// message, or the artifact it wrote).
fn finding(stderr: &str) -> String {
    let pick = |needle: &str| stderr.lines().find(|l| l.contains(needle)).map(str::trim);
    pick("ERROR: libFuzzer")
        .or_else(|| pick("panicked at"))
        .or_else(|| pick("Test unit written to"))
        .unwrap_or("the fuzzer failed (no verdict line)")
        .to_string()
}

fn check_tools() -> Result<()> {
    let nightly = Command::new("cargo")
        .args(["+nightly", "--version"])
        .output();
    if !nightly.is_ok_and(|o| o.status.success()) {
        bail!("cargo fuzz needs a nightly toolchain: rustup toolchain install nightly");
    }
    let fuzz = Command::new("cargo")
        .args(["+nightly", "fuzz", "--version"])
        .output();
    if !fuzz.is_ok_and(|o| o.status.success()) {
        bail!("cargo-fuzz is not installed: cargo install cargo-fuzz");
    }
    Ok(())
}

pub fn run(args: &[String]) -> Result<()> {
    let mut seconds = 60u64;
    let mut only: Option<String> = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--seconds" => {
                let v = it.next().context("--seconds needs a value")?;
                seconds = v.parse().with_context(|| format!("--seconds {v:?}"))?;
            }
            "--target" => only = Some(it.next().context("--target needs a name")?.clone()),
            other => bail!("unknown argument {other:?} (--seconds N, --target NAME)"),
        }
    }
    let targets: Vec<_> = PARSERS
        .iter()
        .filter(|p| only.as_deref().is_none_or(|o| o == p.name))
        .collect();
    if targets.is_empty() {
        let names: Vec<_> = PARSERS.iter().map(|p| p.name).collect();
        bail!("no fuzz target {only:?}; targets: {}", names.join(", "));
    }
    check_tools()?;
    let fuzz_dir = crate::root().join("fuzz");
    let mut outcomes = Vec::new();
    for parser in targets {
        let corpus = fuzz_dir.join("corpus").join(parser.name);
        std::fs::create_dir_all(&corpus)
            .with_context(|| format!("{}: cannot create", corpus.display()))?;
        for (path, bytes) in seed_corpus(parser) {
            let name = path.file_name().context("seed file name")?;
            std::fs::write(corpus.join(name), bytes)
                .with_context(|| format!("{}: cannot write", corpus.display()))?;
        }
        eprintln!("fuzz {}: {seconds} s", parser.name);
        let out = Command::new("cargo")
            .args(["+nightly", "fuzz", "run", "--release", parser.name])
            .arg(&corpus)
            .args([
                "--",
                &format!("-max_total_time={seconds}"),
                "-print_final_stats=1",
                "-malloc_limit_mb=512",
                "-rss_limit_mb=1024",
            ])
            .current_dir(&fuzz_dir)
            .output()
            .context("cannot run cargo fuzz")?;
        let stderr = String::from_utf8_lossy(&out.stderr);
        outcomes.push(Outcome {
            target: parser.name,
            executions: executions(&stderr),
            finding: (!out.status.success()).then(|| finding(&stderr)),
        });
    }
    println!("{:<16} {:>12}  outcome", "target", "executions");
    for o in &outcomes {
        let verdict = o.finding.as_deref().unwrap_or("no finding");
        println!("{:<16} {:>12}  {verdict}", o.target, o.executions);
    }
    let found = outcomes.iter().filter(|o| o.finding.is_some()).count();
    if found > 0 {
        bail!("{found} target(s) found a crash; inputs under fuzz/artifacts/");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_libfuzzers_final_stats_and_verdict() {
        let log = "INFO: Seed: 1\n#1024 pulse\nDone 5000 runs in 2 second(s)\nstat::number_of_executed_units: 5012\nstat::peak_rss_mb: 40\n";
        assert_eq!(executions(log), 5012);
        assert_eq!(executions("nothing"), 0);
        let crash = "thread '<unnamed>' panicked at src/npy.rs:10:5:\nboom\n==7== ERROR: libFuzzer: deadly signal\nTest unit written to fuzz/artifacts/npy/crash-1\n";
        assert_eq!(finding(crash), "==7== ERROR: libFuzzer: deadly signal");
        assert_eq!(
            finding("x\nTest unit written to a/b\n"),
            "Test unit written to a/b"
        );
    }
}
