//! `cargo xtask gpu-report [--config tiny,paper-h3o] [--runs N]`: the network on the Vulkan
//! device per paper Table 10 stage, GPU time from timestamp queries (the sum of the stage's
//! commands, each stage flushed on its own) and wall time, median of `--runs` frames after a
//! warm-up (which compiles the pipelines), beside the paper's figures, with f32 storage and,
//! where the device supports it, f16 storage of the activations; then the labels against the
//! CPU backend's on the same input (at least 99.9% must agree with f32 storage, 99.5% with
//! f16, else an error).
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
/// Labels that must agree with the CPU backend with f16 activations (the golden check's
/// `model::golden::F16_MIN_AGREEMENT`).
const MIN_AGREEMENT_F16: f64 = model::golden::F16_MIN_AGREEMENT;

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

/// Per-stage medians (GPU, wall; the last entry the total) and the labels of `runs` frames on
/// the Vulkan device with activations stored as `storage`.
struct Measured {
    gpu: [f64; 5],
    wall: [f64; 5],
    labels: Vec<u8>,
    /// The device it ran on.
    device: gpu_vk::DeviceInfo,
}

fn measure(
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
    er: &[f32],
    runs: usize,
    storage: gpu_vk::Storage,
) -> Result<Measured> {
    let vk = gpu_vk::Vulkan::with_options(gpu_vk::Options {
        storage,
        ..gpu_vk::Options::from_env()
    })
    .context("gpu-report needs a Vulkan device")?;
    let device = vk.gpu().info().clone();
    let mut net = Network::new(vk, config, weights, tables)?;
    net.run(er, None)?;
    let (mut gpu, mut wall) = (vec![[0.0; 5]; runs], vec![[0.0; 5]; runs]);
    for (g, t) in gpu.iter_mut().zip(&mut wall) {
        let start = std::time::Instant::now();
        let mut mark = start;
        net.run_stages(er, None, |b, stage| {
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
    let per_stage = |rows: &[[f64; 5]]| {
        std::array::from_fn(|i| median(&mut rows.iter().map(|r| r[i]).collect::<Vec<_>>()))
    };
    Ok(Measured {
        gpu: per_stage(&gpu),
        wall: per_stage(&wall),
        labels: net.labels()?,
        device,
    })
}

/// One configuration's report: f32 storage, then f16 where the device supports it.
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
    let mut measured = vec![measure(
        config,
        &weights,
        &tables,
        &er,
        runs,
        gpu_vk::Storage::F32,
    )?];
    let device = measured[0].device.clone();
    let mut storages = vec![gpu_vk::Storage::F32];
    if device.f16_storage {
        storages.push(gpu_vk::Storage::F16);
        measured.push(measure(
            config,
            &weights,
            &tables,
            &er,
            runs,
            gpu_vk::Storage::F16,
        )?);
    }
    let mut cpu = Network::new(cpu::Cpu::new()?, config, &weights, &tables)?;
    let want = cpu.run(&er, None)?;
    let mut present = want.clone();
    present.sort_unstable();
    present.dedup();

    let timestamps = device.timestamp_period_ns.is_some();
    println!(
        "\ngpu-report: config {} on {} ({:?}, Vulkan {}), median of {runs} frames, ms",
        config.name, device.name, device.kind, device.api_version
    );
    let mut head = format!("{:<12}", "stage");
    for s in &storages {
        let s = format!("{s:?}").to_lowercase();
        head += &format!(" {:>10} {:>10}", format!("GPU {s}"), format!("wall {s}"));
    }
    println!("{head} {:>22}", "paper: Jetson AGX Orin");
    let labels_of = Work::STAGES.iter().copied().chain(["total"]);
    for (i, label) in labels_of.enumerate() {
        let mut row = format!("{label:<12}");
        for m in &measured {
            let g = if timestamps {
                format!("{:.2}", m.gpu[i])
            } else {
                "-".into()
            };
            row += &format!(" {g:>10} {:>10.2}", m.wall[i]);
        }
        println!("{row} {:>22.2}", PAPER_ORIN[i]);
    }
    println!(
        "  paper: Jetson AGX Orin = Table 10 (2D INT8 TensorRT, rest FP16, 370x1220 QuadOcc input); \
         RTX 4090 FP32 H3O end to end {PAPER_RTX4090_TOTAL} ms; no H100 figure in the paper"
    );
    if !device.f16_storage {
        println!(
            "  f16 storage: not supported by this device (shaderFloat16, storageBuffer16BitAccess)"
        );
    }
    if present.len() < 2 {
        bail!(
            "config `{}`: the CPU labels are one class, so agreement says nothing",
            config.name
        );
    }
    for (storage, m) in storages.iter().zip(&measured) {
        let same = m.labels.iter().zip(&want).filter(|(a, b)| a == b).count();
        let agreement = same as f64 / want.len().max(1) as f64;
        let least = match storage {
            gpu_vk::Storage::F32 => MIN_AGREEMENT,
            gpu_vk::Storage::F16 => MIN_AGREEMENT_F16,
        };
        println!(
            "  labels, {storage:?} storage, against the CPU backend: {:.3}% agree ({same} of {}, {} labels present; at least {:.1}% required)",
            100.0 * agreement,
            want.len(),
            present.len(),
            100.0 * least
        );
        if agreement < least {
            bail!(
                "config `{}`: Vulkan labels ({storage:?} storage) agree with the CPU backend's on {:.3}% of voxels, below {:.1}%",
                config.name,
                100.0 * agreement,
                100.0 * least
            );
        }
    }
    Ok(())
}
