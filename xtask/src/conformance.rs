//! `cargo xtask conformance [--backend NAME] [--op NAME]`: every op of the seam on random
//! non-zero inputs (`cpu::suite::cases`) through the reference and each registered backend,
//! compared under the op's named tolerance; prints a table (op, shape, backend, max abs err,
//! max rel err, pass) and fails on any miss. The `network` rows run every golden model of the
//! PyTorch reference (`tests/data/net`, `model::golden`) end to end on each backend. A backend that cannot be constructed here (no
//! Vulkan device) is reported as skipped with its reason.

use anyhow::{Result, bail};
use cpu::suite::{self, Case, Errors, Output, Seam};
use cpu::{Cpu, Isa};

/// Something done with each registered backend (conformance, benchmarks).
pub trait Visit {
    /// Called once per backend with its name and constructor.
    fn visit<B: Seam>(&mut self, name: &'static str, ctor: impl FnOnce() -> tensor::Result<B>);
}

fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// THE backend registry, shared by `conformance` and `bench ops`: add a backend with one line.
pub fn for_each_backend(v: &mut impl Visit) {
    v.visit("cpu", Cpu::new);
    v.visit("cpu-avx2", || Cpu::with_isa(threads(), Isa::Avx2));
    v.visit("cpu-scalar", || Cpu::with_isa(threads(), Isa::Scalar));
    v.visit("vulkan", gpu_vk::Vulkan::new);
    v.visit("vulkan-f16", gpu_vk::Vulkan::f16);
}

/// The registered backend names.
pub fn backend_names() -> Vec<&'static str> {
    struct Names(Vec<&'static str>);
    impl Visit for Names {
        fn visit<B: Seam>(&mut self, name: &'static str, _: impl FnOnce() -> tensor::Result<B>) {
            self.0.push(name);
        }
    }
    let mut n = Names(Vec::new());
    for_each_backend(&mut n);
    n.0
}

/// Runs the selected cases on every selected backend and prints the rows.
struct Conformance<'a> {
    only: Option<&'a str>,
    cases: &'a [&'a Case],
    want: &'a [Output],
    /// The golden models of the whole network (`tests/data/net`), by name.
    nets: &'a [(String, model::golden::Golden)],
    rows: usize,
    misses: usize,
    skipped: Vec<String>,
}

impl Visit for Conformance<'_> {
    fn visit<B: Seam>(&mut self, name: &'static str, ctor: impl FnOnce() -> tensor::Result<B>) {
        if self.only.is_some_and(|b| b != name) {
            return;
        }
        let mut b = match ctor() {
            Ok(b) => b,
            Err(e) => {
                self.skipped.push(format!("{name}: skipped ({e})"));
                return;
            }
        };
        for (case, want) in self.cases.iter().zip(self.want) {
            self.rows += 1;
            match suite::run(&mut b, case) {
                Ok(got) => {
                    let tol = case.tolerance.with_storage_roundoff(b.storage_roundoff());
                    let e: Errors = suite::compare(&got, want, tol);
                    if !e.pass {
                        self.misses += 1;
                    }
                    println!(
                        "{:<18} {:<58} {:<11} {:>11.3e} {:>11.3e} {:>5}",
                        case.op,
                        case.label,
                        name,
                        e.max_abs,
                        e.max_rel,
                        if e.pass { "ok" } else { "MISS" }
                    );
                }
                Err(why) => {
                    self.misses += 1;
                    println!(
                        "{:<18} {:<58} {:<11} error: {why}",
                        case.op, case.label, name
                    );
                }
            }
        }
        for (model, golden) in self.nets {
            self.rows += 1;
            let label = format!("golden {model}: worst stage, labels");
            match golden.check(b) {
                Ok((r, back)) => {
                    b = back;
                    if !r.pass() {
                        self.misses += 1;
                    }
                    let (stage, e) = r.worst();
                    println!(
                        "{:<18} {:<58} {:<11} {:>11} {:>11.3e} {:>5}",
                        "network",
                        format!("{label} {:.3}% ({stage})", 100.0 * r.agreement),
                        name,
                        "-",
                        e,
                        if r.pass() { "ok" } else { "MISS" }
                    );
                    for m in &r.mismatched {
                        println!("    stage {m}: missing or mis-shaped");
                    }
                }
                Err(why) => {
                    // The backend went down with the network: the later nets are not run.
                    self.misses += 1;
                    println!("{:<18} {:<58} {:<11} error: {why}", "network", label, name);
                    return;
                }
            }
        }
    }
}

/// The golden models under `tests/data/net` (every folder with a `golden.safetensors`).
fn golden_nets() -> Result<Vec<(String, model::golden::Golden)>> {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/net");
    let mut dirs: Vec<_> = std::fs::read_dir(&root)
        .map_err(|e| anyhow::anyhow!("{}: {e}", root.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("golden.safetensors").is_file())
        .collect();
    dirs.sort();
    dirs.iter()
        .map(|d| {
            let name = d
                .file_name()
                .unwrap_or_default()
                .to_string_lossy()
                .into_owned();
            Ok((name, model::golden::Golden::load(d)?))
        })
        .collect()
}

/// `cargo xtask conformance ARGS`.
pub fn run(args: &[String]) -> Result<()> {
    let (mut backend, mut op) = (None, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--backend" => backend = it.next().cloned(),
            "--op" => op = it.next().cloned(),
            other => bail!(
                "usage: cargo xtask conformance [--backend NAME] [--op NAME] (unknown {other:?})"
            ),
        }
    }
    let names = backend_names();
    if let Some(b) = &backend
        && !names.contains(&b.as_str())
    {
        bail!("unknown backend {b:?} (have: {})", names.join(", "));
    }
    if let Some(o) = &op
        && o != "network"
        && !suite::Op::NAMES.contains(&o.as_str())
    {
        bail!("unknown op {o:?} (have: {})", suite::Op::NAMES.join(", "));
    }
    let all = suite::cases();
    let cases: Vec<&Case> = all
        .iter()
        .filter(|c| op.as_deref().is_none_or(|o| c.op.name() == o))
        .collect();
    let want = cases
        .iter()
        .map(|c| suite::run(&mut tensor::Reference, c))
        .collect::<tensor::Result<Vec<_>>>()?;

    println!(
        "{:<18} {:<58} {:<11} {:>11} {:>11} {:>5}",
        "op", "shape", "backend", "max abs", "max rel", "pass"
    );
    let nets = match op.as_deref() {
        None | Some("network") => golden_nets()?,
        Some(_) => Vec::new(),
    };
    let mut c = Conformance {
        only: backend.as_deref(),
        cases: &cases,
        want: &want,
        nets: &nets,
        rows: 0,
        misses: 0,
        skipped: Vec::new(),
    };
    for_each_backend(&mut c);
    let (rows, misses, skipped) = (c.rows, c.misses, c.skipped);
    for s in &skipped {
        println!("{s}");
    }
    let f16 = model::golden::EndToEnd::for_roundoff(gpu_vk::Storage::F16.unit_roundoff());
    println!(
        "conformance: {} passed, {misses} failed ({} op cases, tolerance: f32 max rel err 1e-5 vs the f64 reference, copies and labels exact; {} golden networks, every stage max rel err 1e-4 vs PyTorch, labels >= 99.99%; f16 storage: {} more roundings of 2^-11 per op, networks on relative RMS error {:.0e}, labels >= {:.1}%)",
        rows - misses,
        cases.len(),
        nets.len(),
        suite::STORAGE_ROUNDINGS,
        f16.stage_tolerance,
        100.0 * f16.min_agreement
    );
    if misses > 0 {
        bail!("{misses} conformance misses");
    }
    Ok(())
}
