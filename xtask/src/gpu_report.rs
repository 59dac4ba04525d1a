//! `cargo xtask gpu-report [--config tiny,paper-h3o] [--runs N]`: the network on the Vulkan
//! device per paper Table 10 stage, GPU time from timestamp queries (the sum of the stage's
//! commands, each stage flushed on its own) and wall time, median of `--runs` frames after a
//! warm-up (which compiles the pipelines), beside the paper's figures; then the labels
//! against the CPU backend's on the same input (at least 99.9% must agree, else an error).
//! Random weights, a deterministic input. On lavapipe (CI) it checks correctness; its times
//! mean something only on a GPU.

use anyhow::{Context, Result, bail};
use model::{ModelConfig, Network, Tables, ViewName, Weights, Work};
use tensor::Backend;

/// The paper's Table 10 (supplementary): Jetson AGX Orin 64 GB, 2D network INT8 (TensorRT),
/// the rest FP16, 1 x 3 x 370 x 1220 QuadOcc input, batch 1, ms per stage and total.
const PAPER_ORIN: [f64; 5] = [53.86, 2.48, 2.40, 14.57, 73.32];
/// The paper's RTX 4090 figure: the H3O network end to end, FP32, batch 1, ms.
const PAPER_RTX4090_TOTAL: f64 = 69.93;
/// Labels that must agree with the CPU backend.
const MIN_AGREEMENT: f64 = 0.999;

/// Runs the report.
pub fn run(args: &[String]) -> Result<()> {
    let (mut configs, mut runs) = (vec!["tiny".to_string(), "paper-h3o".to_string()], 5usize);
    for pair in args.chunks(2) {
        let value = pair
            .get(1)
            .with_context(|| format!("{} needs a value", pair[0]))?;
        match pair[0].as_str() {
            "--config" => configs = value.split(',').map(str::to_string).collect(),
            "--runs" => runs = value.parse().context("--runs: not a count")?,
            a => bail!("gpu-report: unknown argument {a} (--config LIST, --runs N)"),
        }
    }
    if runs == 0 {
        bail!("--runs must be at least 1");
    }
    for name in &configs {
        report(&ModelConfig::from_arg(name)?, runs)?;
    }
    Ok(())
}

/// The report of `tiny` for one frame, as `cargo xtask test` runs it (lavapipe in CI: the
/// correctness of the staged run and of the labels); skipped with a line when no Vulkan
/// device opens, as conformance skips a missing backend.
pub fn in_tests() -> Result<()> {
    if let Err(e) = gpu_vk::Vulkan::new() {
        eprintln!("gpu-report: skipped, no Vulkan device ({e})");
        return Ok(());
    }
    let args = ["--config", "tiny", "--runs", "1"].map(String::from);
    run(&args)
}

/// A deterministic, non-constant normalised input of `n` values.
fn input(n: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * 7919) % 2001) as f32 / 1000.0 - 1.0)
        .collect()
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// One configuration's report.
fn report(config: &ModelConfig, runs: usize) -> Result<()> {
    if config.image_size(ViewName::Raw).is_some() {
        bail!(
            "config `{}`: gpu-report runs ER-only configs (a raw view needs a camera)",
            config.name
        );
    }
    let [w, h] = config.image_size(ViewName::Er).context("an ER view")?;
    let er = input(w as usize * h as usize * 3);
    let weights = Weights::random(config, 7);
    let tables = Tables::build(config, None)?;
    let vk = gpu_vk::Vulkan::new().context("gpu-report needs a Vulkan device")?;
    let device = vk.gpu().info().clone();
    let mut net = Network::new(vk, config, &weights, &tables)?;
    net.run(&er, None)?;
    let (mut gpu, mut wall) = (vec![[0.0; 5]; runs], vec![[0.0; 5]; runs]);
    for (g, t) in gpu.iter_mut().zip(&mut wall) {
        let start = std::time::Instant::now();
        let mut mark = start;
        net.run_stages(&er, None, |b, stage| {
            b.flush()?;
            let now = std::time::Instant::now();
            g[stage] += b.gpu().last_timings().iter().map(|t| t.gpu_ns).sum::<f64>() / 1e6;
            t[stage] += (now - mark).as_secs_f64() * 1e3;
            mark = now;
            Ok(())
        })?;
        g[4] = g[..4].iter().sum();
        t[4] = start.elapsed().as_secs_f64() * 1e3;
    }
    let labels = net.labels()?;
    let mut cpu = Network::new(cpu::Cpu::new()?, config, &weights, &tables)?;
    let want = cpu.run(&er, None)?;
    let same = labels.iter().zip(&want).filter(|(a, b)| a == b).count();
    let agreement = same as f64 / want.len().max(1) as f64;
    let mut present = want.clone();
    present.sort_unstable();
    present.dedup();

    let timestamps = device.timestamp_period_ns.is_some();
    println!(
        "\ngpu-report: config {} on {} ({:?}, Vulkan {}), median of {runs} frames, ms",
        config.name, device.name, device.kind, device.api_version
    );
    println!(
        "{:<12} {:>10} {:>10} {:>22}",
        "stage", "GPU", "wall", "paper: Jetson AGX Orin"
    );
    let labels_of = Work::STAGES.iter().copied().chain(["total"]);
    for (i, label) in labels_of.enumerate() {
        let g = median(&mut gpu.iter().map(|r| r[i]).collect::<Vec<_>>());
        let t = median(&mut wall.iter().map(|r| r[i]).collect::<Vec<_>>());
        let g = if timestamps {
            format!("{g:.2}")
        } else {
            "-".into()
        };
        println!("{label:<12} {g:>10} {t:>10.2} {:>22.2}", PAPER_ORIN[i]);
    }
    println!(
        "  paper: Jetson AGX Orin = Table 10 (2D INT8 TensorRT, rest FP16, 370x1220 QuadOcc input); \
         RTX 4090 FP32 H3O end to end {PAPER_RTX4090_TOTAL} ms; no H100 figure in the paper"
    );
    println!(
        "  labels against the CPU backend: {:.3}% agree ({same} of {}, {} labels present)",
        100.0 * agreement,
        want.len(),
        present.len()
    );
    if present.len() < 2 {
        bail!(
            "config `{}`: the CPU labels are one class, so agreement says nothing",
            config.name
        );
    }
    if agreement < MIN_AGREEMENT {
        bail!(
            "config `{}`: Vulkan labels agree with the CPU backend's on {:.3}% of voxels, below {:.1}%",
            config.name,
            100.0 * agreement,
            100.0 * MIN_AGREEMENT
        );
    }
    Ok(())
}
