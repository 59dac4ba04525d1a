//! `oneocc bench`: the network's stage breakdown (the paper's Table 10) per backend, median of
//! `--runs` frames after a warm-up, beside the same network exported from the PyTorch
//! reference and run in onnxruntime and in PyTorch on the CPU, in the same command.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};
use clap::Args;
use model::{ModelConfig, RawCamera, StageTimes, Tables, ViewName, Weights, Work, Workspace};

use oneocc::infer::{AnyNet, BackendArg, input_of, median_times};

use crate::io::read_rgb;

#[derive(Args, Debug)]
pub struct BenchArgs {
    /// Network configuration: a preset name (tiny, paper-h3o, paper-quadocc) or a JSON file.
    #[arg(long, default_value = "tiny")]
    config: String,
    /// Timed frames per backend (after 3 warm-up frames).
    #[arg(long, default_value_t = 20)]
    runs: usize,
    /// Backends to time (comma list of cpu, vulkan, auto): `auto` is Vulkan on a hardware GPU
    /// and is skipped otherwise; `vulkan` forces any device (lavapipe takes tens of seconds
    /// per frame of the tiny preset).
    #[arg(long, default_value = "cpu,auto", value_delimiter = ',')]
    backend: Vec<BackendArg>,
    /// Python interpreter with torch, onnx and onnxruntime for the peers (default: $PYTHON,
    /// else `python3`); `none` skips them.
    #[arg(long)]
    python: Option<String>,
    /// Threads for the peers (onnxruntime intra-op, torch).
    #[arg(long, default_value_t = 2)]
    peer_threads: usize,
    /// Also print where each backend's frame goes, op by op per stage (the mean over the
    /// timed frames, each step flushed and timed alone).
    #[arg(long)]
    ops: bool,
    /// Also write the results as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Weights to time (safetensors for `--config`, as `oneocc predict --weights` takes them,
    /// for example a shipped model's `weights.safetensors`); default: random weights (seed 7).
    /// The peers run the same weights. Trained weights can take a little longer than random
    /// ones where a kernel's cost depends on the values (GELU's lower tail, below -2.5).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// An ER panorama (PNG or JPEG) as the ER input, resized to the config's size as `oneocc
    /// predict` resizes it; default: a deterministic synthetic input.
    #[arg(long)]
    er: Option<PathBuf>,
}

/// The raw camera of a benchmark: the synthetic PAL at the config's raw size.
fn bench_camera(config: &ModelConfig) -> Result<Option<RawCamera>> {
    let Some([w, h]) = config.image_size(ViewName::Raw) else {
        return Ok(None);
    };
    if w != h {
        bail!(
            "config `{}`: the benchmark's synthetic PAL needs a square raw view",
            config.name
        );
    }
    let pal = sim::sequence::quadocc_pal(w)
        .map_err(|e| anyhow::anyhow!("synthetic PAL for the raw view: {e}"))?;
    Ok(Some(RawCamera {
        annulus: Some([pal.params.r_inner, pal.params.r_outer]),
        model: pal.model,
    }))
}

/// A deterministic, non-constant input of `n` normalised values.
fn test_input(n: usize, seed: u32) -> Vec<f32> {
    (0..n)
        .map(|i| {
            let h = (i as u32 ^ seed)
                .wrapping_mul(2_654_435_761)
                .rotate_left(13);
            (h % 2001) as f32 / 1000.0 - 1.0
        })
        .collect()
}

fn times_json(t: &StageTimes) -> serde_json::Value {
    serde_json::json!({
        "enc2d_ms": t.enc2d, "lift2cart_ms": t.lift2cart, "cart2polar_ms": t.cart2polar,
        "decoder3d_ms": t.decoder3d, "total_ms": t.total,
    })
}

pub fn run(args: &BenchArgs) -> Result<()> {
    if args.runs == 0 {
        bail!("--runs must be at least 1");
    }
    let config = ModelConfig::from_arg(&args.config)?;
    let weights = match &args.weights {
        Some(path) => Weights::load(path, &config)?,
        None => Weights::random(&config, 7),
    };
    let camera = bench_camera(&config)?;
    let tables = Tables::build(&config, camera.as_ref())?;
    let er_size = config.image_size(ViewName::Er);
    let er_in = match (&args.er, er_size) {
        (Some(path), Some(size)) => {
            let img = crate::io::fit_image(read_rgb(path)?, size, path, &mut false);
            input_of(&config, &img)
        }
        (Some(path), None) => bail!(
            "--er {}: config `{}` has no ER view",
            path.display(),
            config.name
        ),
        (None, Some([w, h])) => test_input(w as usize * h as usize * 3, 1),
        (None, None) => Vec::new(),
    };
    let raw_in = config
        .image_size(ViewName::Raw)
        .map(|[w, h]| test_input(w as usize * h as usize * 3, 2));
    let mut rows: Vec<(String, StageTimes, Workspace)> = Vec::new();
    let mut cpu_work = None;
    for &which in &args.backend {
        let mut net = match AnyNet::new(which, &config, &weights, &tables) {
            Ok(n) => n,
            Err(e) => {
                eprintln!("bench: {which:?} skipped: {e:#}");
                continue;
            }
        };
        if which == BackendArg::Auto && !net.on_gpu() {
            eprintln!(
                "bench: auto: no hardware Vulkan GPU, skipped (`--backend vulkan` forces a software device)"
            );
            continue;
        }
        let name = net.describe();
        // the roofline's first measurement, the second comes after the frames
        let peaks_before = (which == BackendArg::Cpu)
            .then(Peaks::measure)
            .transpose()?;
        eprintln!("bench: {name}: 3 warm-up + {} timed frames", args.runs);
        for _ in 0..3 {
            net.run(&er_in, raw_in.as_deref())?;
        }
        let mut times = Vec::with_capacity(args.runs);
        for _ in 0..args.runs {
            times.push(net.run_timed(&er_in, raw_in.as_deref())?.1);
        }
        if args.ops {
            print_op_profile(
                &name,
                &net.op_profile(&er_in, raw_in.as_deref(), args.runs)?,
            );
        }
        if let Some(before) = peaks_before {
            cpu_work = Some((name.clone(), median_times(&times), net.work(), before));
        }
        rows.push((name, median_times(&times), net.workspace()));
    }
    let roofline = match cpu_work {
        Some((name, times, work, before)) => {
            let peaks = before.best(Peaks::measure()?);
            Some(Roofline::new(name, times, work, peaks))
        }
        None => None,
    };
    let peers = run_peers(args, &config, &weights, &tables)?;
    println!("{}\n", model::ParamCounts::of(&config));
    let shown = |p: &Option<PathBuf>, default: &str| {
        p.as_ref()
            .map_or_else(|| default.to_string(), |p| p.display().to_string())
    };
    println!(
        "weights: {}; ER input: {}",
        shown(&args.weights, "random (seed 7)"),
        shown(&args.er, "synthetic")
    );
    print_table(&config, &rows, peers.as_ref());
    if let Some(r) = &roofline {
        r.print();
    }
    for (name, _, workspace) in &rows {
        println!("\n{name}:\n{}", crate::memory::report(workspace));
    }
    if let Some(path) = &args.json {
        let doc = serde_json::json!({
            "config": config.name,
            "runs": args.runs,
            "backends": rows.iter().map(|(n, t, w)| serde_json::json!({"backend": n, "median": times_json(t), "memory": crate::memory::json(w)})).collect::<Vec<_>>(),
            "peers": peers,
            "roofline": roofline.as_ref().map(Roofline::json),
        });
        staging::write_atomic(path, serde_json::to_string_pretty(&doc)?.as_bytes())
            .with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}

/// The op profile of one backend: stage, op, calls and ms per frame, share of the frame.
fn print_op_profile(name: &str, rows: &[model::OpTime]) {
    let total: f64 = rows.iter().map(|r| r.ms).sum();
    println!("\n{name}: ops, each step flushed and timed alone (mean ms per frame)");
    println!(
        "{:<12} {:<20} {:>6} {:>9} {:>7} {:>8}",
        "stage", "op", "calls", "ms", "share", "GFLOP/s"
    );
    for r in rows {
        let gflops = if r.flops == 0 {
            "-".to_string()
        } else {
            format!("{:.1}", r.flops as f64 / (r.ms * 1e6))
        };
        println!(
            "{:<12} {:<20} {:>6} {:>9.3} {:>6.1}% {gflops:>8}",
            r.stage,
            r.op,
            r.calls,
            r.ms,
            100.0 * r.ms / total.max(f64::MIN_POSITIVE)
        );
    }
    println!("{:<12} {:<20} {:>6} {total:>9.3}", "total", "", "");
}

/// Runs `python -m oneocc_ref.bench_peer` on the same weights and tables; `None` when the
/// peers are skipped (with the reason on stderr).
fn run_peers(
    args: &BenchArgs,
    config: &ModelConfig,
    weights: &Weights,
    tables: &Tables,
) -> Result<Option<serde_json::Value>> {
    let python = args
        .python
        .clone()
        .or_else(|| std::env::var("PYTHON").ok())
        .unwrap_or_else(|| "python3".into());
    if python == "none" {
        return Ok(None);
    }
    let package = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../python");
    let dir = std::env::temp_dir().join(format!("oneocc-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create", dir.display()))?;
    let result = (|| -> Result<Option<serde_json::Value>> {
        let cfg = dir.join("config.json");
        std::fs::write(&cfg, config.to_json())?;
        std::fs::write(dir.join("weights.safetensors"), weights.to_safetensors()?)?;
        tables.write(dir.join("tables.safetensors"))?;
        let out = dir.join("peer.json");
        eprintln!("bench: peers (PyTorch, onnxruntime) via {python}");
        let status = Command::new(&python)
            .env("PYTHONPATH", &package)
            .args(["-m", "oneocc_ref.bench_peer", "--config"])
            .arg(&cfg)
            .arg("--weights")
            .arg(dir.join("weights.safetensors"))
            .arg("--tables")
            .arg(dir.join("tables.safetensors"))
            .args([
                "--runs",
                &args.runs.to_string(),
                "--threads",
                &args.peer_threads.to_string(),
            ])
            .arg("--json")
            .arg(&out)
            .status();
        match status {
            Ok(s) if s.success() => {
                let text = std::fs::read_to_string(&out)?;
                Ok(Some(serde_json::from_str(&text)?))
            }
            Ok(s) => {
                eprintln!(
                    "bench: peers skipped ({python} exited with {s}; needs torch, onnx, onnxruntime, safetensors: pip install -r python/requirements.txt)"
                );
                Ok(None)
            }
            Err(e) => {
                eprintln!("bench: peers skipped (cannot run {python}: {e})");
                Ok(None)
            }
        }
    })();
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn peer_ms(peers: Option<&serde_json::Value>, who: &str, what: &str) -> Option<f64> {
    peers?.get(who)?.get(what)?.as_f64()
}

fn print_table(
    config: &ModelConfig,
    rows: &[(String, StageTimes, Workspace)],
    peers: Option<&serde_json::Value>,
) {
    println!("oneocc bench, config {} (median ms per frame)", config.name);
    print!("{:<14}", "stage");
    for (name, ..) in rows {
        print!(" {:>22}", name);
    }
    println!(" {:>12} {:>12}", "pytorch", "onnxruntime");
    let lift3d = |t: &StageTimes| t.lift2cart + t.cart2polar + t.decoder3d;
    /// A row: its label, its value of a breakdown, and the peers' JSON key.
    type Row<'a> = (&'a str, fn(&StageTimes) -> f64, Option<&'a str>);
    let stages: [Row<'_>; 6] = [
        ("2D enc+dec", |t| t.enc2d, Some("enc2d_ms")),
        ("Lift2Cart", |t| t.lift2cart, None),
        ("Cart2Polar", |t| t.cart2polar, None),
        ("3D decoder", |t| t.decoder3d, None),
        ("lift+3D", lift3d, Some("lift3d_ms")),
        ("total", |t| t.total, Some("total_ms")),
    ];
    let cell = |v: Option<f64>| v.map_or_else(|| format!("{:>12}", "-"), |v| format!("{v:>12.2}"));
    for (label, f, key) in stages {
        print!("{label:<14}");
        for (_, t, _) in rows {
            print!(" {:>22.2}", f(t));
        }
        let key = key.unwrap_or("");
        println!(
            " {} {}",
            cell(peer_ms(peers, "torch", key)),
            cell(peer_ms(peers, "onnxruntime", key))
        );
    }
    for (name, t, _) in rows {
        println!("{name}: {:.1} frames/s", 1e3 / t.total);
        for (who, key, ours) in [
            ("onnxruntime", "total_ms", t.total),
            ("onnxruntime", "enc2d_ms", t.enc2d),
            ("onnxruntime", "lift3d_ms", lift3d(t)),
            ("torch", "total_ms", t.total),
            ("torch", "enc2d_ms", t.enc2d),
            ("torch", "lift3d_ms", lift3d(t)),
        ] {
            if let Some(p) = peer_ms(peers, who, key) {
                let what = match key {
                    "total_ms" => "end to end",
                    "enc2d_ms" => "2D encoder + decoder",
                    _ => "lifting + 3D decoder",
                };
                if p >= ours {
                    println!("  {:.2}x faster than {who} ({what})", p / ours);
                } else {
                    println!("  {:.2}x slower than {who} ({what})", ours / p);
                }
            }
        }
    }
}

/// This machine's f32 GEMM peak (GFLOP/s) and copy bandwidth (GB/s) on the CPU backend's
/// threads ([`cpu::peak`]).
#[derive(Clone, Copy)]
struct Peaks {
    gemm_gflops: f64,
    copy_gbs: f64,
}

impl Peaks {
    fn measure() -> Result<Self> {
        let cpu = cpu::Cpu::new().context("CPU backend for the roofline")?;
        Ok(Self {
            gemm_gflops: cpu::peak::gemm_gflops(&cpu),
            copy_gbs: cpu::peak::copy_gbs(&cpu),
        })
    }

    /// The higher of two measurements of each bound. Measured before and after the frames, so
    /// that a slow spell of a shared machine during one measurement does not lower the bound
    /// the frames are held to (a stage's fraction of it stays a lower estimate).
    fn best(self, other: Self) -> Self {
        Self {
            gemm_gflops: self.gemm_gflops.max(other.gemm_gflops),
            copy_gbs: self.copy_gbs.max(other.copy_gbs),
        }
    }
}

/// The CPU backend's stages against this machine's roofline, measured in the same run
/// ([`Peaks`], the best of a measurement before the timed frames and one after).
struct Roofline {
    backend: String,
    times: StageTimes,
    work: Work,
    gemm_gflops: f64,
    copy_gbs: f64,
}

/// A roofline row: label, FLOPs, bytes, ms.
type RooflineRow = (&'static str, u64, u64, f64);

impl Roofline {
    fn new(backend: String, times: StageTimes, work: Work, peaks: Peaks) -> Self {
        Self {
            backend,
            times,
            work,
            gemm_gflops: peaks.gemm_gflops,
            copy_gbs: peaks.copy_gbs,
        }
    }

    /// The four stages, then lifting + 3D decoder and the whole frame.
    fn rows(&self) -> Vec<RooflineRow> {
        let (f, b, t) = (self.work.flops, self.work.bytes, &self.times);
        let ms = [t.enc2d, t.lift2cart, t.cart2polar, t.decoder3d];
        let mut rows: Vec<RooflineRow> = (0..4)
            .map(|i| (Work::STAGES[i], f[i], b[i], ms[i]))
            .collect();
        let sum = |v: &[u64]| v.iter().sum::<u64>();
        rows.push(("lift+3D", sum(&f[1..]), sum(&b[1..]), ms[1..].iter().sum()));
        rows.push(("total", sum(&f), sum(&b), t.total));
        rows
    }

    /// The time the roofline allows a row: its FLOPs at the GEMM peak or its bytes at the copy
    /// bandwidth, whichever takes longer, in ms.
    fn bound_ms(&self, flops: u64, bytes: u64) -> f64 {
        (flops as f64 / (self.gemm_gflops * 1e6)).max(bytes as f64 / (self.copy_gbs * 1e6))
    }

    fn print(&self) {
        println!(
            "\n{}: roofline (this machine, best of a measurement before and after the frames: f32 GEMM peak {:.1} GFLOP/s, copy bandwidth {:.1} GB/s)",
            self.backend, self.gemm_gflops, self.copy_gbs
        );
        println!(
            "{:<12} {:>8} {:>9} {:>8} {:>8} {:>8} {:>7} {:>9} {:>9}",
            "stage",
            "GFLOP",
            "MB moved",
            "ms",
            "GFLOP/s",
            "of peak",
            "GB/s",
            "bound ms",
            "of bound"
        );
        for (label, flops, bytes, ms) in self.rows() {
            let gflops = flops as f64 / (ms * 1e6);
            let bound = self.bound_ms(flops, bytes);
            println!(
                "{label:<12} {:>8.3} {:>9.1} {ms:>8.2} {gflops:>8.1} {:>7.1}% {:>7.1} {bound:>9.2} {:>8.1}%",
                flops as f64 / 1e9,
                bytes as f64 / 1e6,
                100.0 * gflops / self.gemm_gflops,
                bytes as f64 / (ms * 1e6),
                100.0 * bound / ms,
            );
        }
        println!(
            "  FLOPs as PyTorch's FLOP counter counts them; bytes: every operand read once, every output written once"
        );
    }

    fn json(&self) -> serde_json::Value {
        let stages: Vec<_> = self
            .rows()
            .into_iter()
            .map(|(label, flops, bytes, ms)| {
                serde_json::json!({"stage": label, "flops": flops, "bytes": bytes, "ms": ms,
                    "bound_ms": self.bound_ms(flops, bytes)})
            })
            .collect();
        serde_json::json!({"backend": self.backend, "gemm_gflops": self.gemm_gflops,
            "copy_gbs": self.copy_gbs, "stages": stages})
    }
}
