//! `cargo xtask bench ops [--op NAME] [--backend NAME] [--json FILE]`: median time per op and
//! shape on each registered backend (the same registry as `conformance`), with GFLOP/s or GB/s,
//! beside onnxruntime (CPU, same thread count; one-op graphs built with the `onnx` package by
//! `xtask/bench/ops_peers.py`, pip-installed on demand) and PyTorch where importable, run in the
//! same command; the ratio is theirs / ours (above 1: we are faster). The three targets
//! are checked and printed at the end.

use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use cpu::suite::{self, Case, Data, Op, Rng, Seam, Tolerance};
use decoder::flosp::{FlospParams, Sampling, ScaleFusionParams, ScaleReduce};
use decoder::{
    CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams, DepthwiseConv3dParams,
    DepthwisePointwise3dParams, ExpertMixtureParams, GradEnergyParams,
};
use nn2d::{
    Activation, AddParams, ConcatConv, ConcatConvParams, Conv2dParams, DepthwiseConv2dParams,
    GroupNormParams, MbConv2dParams, PointwiseParams, SqueezeExciteProjectParams, UpsampleParams,
};
use serde_json::json;
use tensor::Shape;

use crate::bench::write_npy;
use crate::conformance::{Visit, backend_names, for_each_backend};

/// How a row's rate is counted.
#[derive(Clone, Copy, Debug)]
enum Work {
    /// Floating-point operations (multiply-add = 2).
    Flop(f64),
    /// Bytes moved (inputs read once, output written once).
    Bytes(f64),
}

/// One benchmark: a suite case (inputs at full size), its work, and its peer spec for the
/// Python script (`None`: no peer).
struct Bench {
    id: &'static str,
    case: Case,
    work: Work,
    peer: Option<serde_json::Value>,
}

fn input(rng: &mut Rng, dims: &[usize], scale: f32) -> (Shape, Data) {
    let s = Shape::new(dims).expect("bench shapes have rank 1..=6");
    (s, Data::F32(rng.nonzero(s.len(), scale)))
}

fn case(label: &str, inputs: Vec<(Shape, Data)>, op: Op) -> Case {
    Case {
        op,
        label: label.into(),
        inputs,
        tolerance: Tolerance::Rel(1e-5),
    }
}

/// The FLoSP tables of level 0 of `grid` in a 1024x512 full-sphere ER view, at scales 4, 8, 16:
/// (positions per scale, feature size per scale, mask).
type Tables = (Vec<Vec<f32>>, Vec<[usize; 2]>, Vec<u32>, bool);

fn flosp_tables(grid: &impl lift::VoxelGrid) -> Result<Tables> {
    let er = ocam::Equirect::full_sphere(1024, 512)?;
    let view = lift::View::Er(lift::ErView::new(er));
    let table = lift::ProjectionTable::for_grid(grid, 0, &view)?;
    let lt = lift::LevelTables::from_table(0, table, &lift::FEATURE_SCALES)?;
    let pos = lt
        .samples
        .iter()
        .map(|s| s.positions.as_flattened().to_vec())
        .collect();
    let sizes = lt
        .samples
        .iter()
        .map(|s| [s.feature_size[0] as usize, s.feature_size[1] as usize])
        .collect();
    Ok((
        pos,
        sizes,
        decoder::flosp::mask_words(lt.table.mask()),
        view.wraps(),
    ))
}

fn benches(dir: &Path) -> Result<Vec<Bench>> {
    let mut rng = Rng::new(11);
    let r = &mut rng;
    let mut v = Vec::new();
    let (x, y, z, c) = (64usize, 64usize, 8usize, 32usize);
    let n = x * y * z;

    for stride in [1usize, 2] {
        let p = DepthwiseConv3dParams {
            kernel: 3,
            stride,
            padding: 1,
            act: Activation::Identity,
        };
        let inputs = vec![
            input(r, &[x, y, z, c], 1.0),
            input(r, &[3, 3, 3, c], 0.3),
            input(r, &[c], 0.5),
        ];
        let out = n / stride.pow(3);
        v.push(Bench {
            id: if stride == 1 {
                "dwconv3d_s1"
            } else {
                "dwconv3d_s2"
            },
            case: case(
                &format!("64x64x8x32 3x3x3 s{stride}"),
                inputs,
                Op::DepthwiseConv3d(p, true),
            ),
            work: Work::Flop(2.0 * 27.0 * (out * c) as f64),
            peer: Some(
                json!({"kind": "dwconv3d", "dims": [x, y, z], "c": c, "k": 3, "stride": stride}),
            ),
        });
    }

    let (pos, sizes, mask, wrap) = flosp_tables(&voxel::CartesianGrid::paper(0.4)?)?;
    let mut inputs = Vec::new();
    let mut files = Vec::new();
    let mut gathered = 0.0;
    for (s, (p, &[h, w])) in pos.iter().zip(&sizes).enumerate() {
        inputs.push(input(r, &[h, w, c], 1.0));
        inputs.push((Shape::from([n, 2]), Data::F32(p.clone())));
        let file = dir.join(format!("flosp_pos{s}.npy"));
        write_npy(
            &file,
            "<f4",
            &[n, 2],
            &p.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<_>>(),
        )?;
        files.push(file.display().to_string());
        gathered += (n * 4 * c * 4) as f64;
    }
    let mask_all = mask.clone();
    inputs.push((Shape::from([n]), Data::U32(mask)));
    let p = FlospParams {
        dims: [x, y, z],
        sampling: Sampling::Bilinear,
        wrap,
        reduce: ScaleReduce::Stack,
    };
    v.push(Bench {
        id: "flosp",
        case: case(
            "64x64x8 from 3 scales x32 (ER 1024x512)",
            inputs,
            Op::Flosp(p, 3, false),
        ),
        work: Work::Bytes(gathered + (n * 3 * c * 4) as f64),
        peer: Some(json!({"kind": "gridsample", "c": c, "sizes": sizes, "positions": files})),
    });

    // A DWLite3D block of paper-h3o's level 0: depthwise 3x3x3 + GELU, pointwise, residual.
    let dc = 64;
    let dp = DepthwisePointwise3dParams {
        dw: DepthwiseConv3dParams {
            kernel: 3,
            stride: 1,
            padding: 1,
            act: Activation::Gelu,
        },
    };
    let inputs = vec![
        input(r, &[x, y, z, dc], 1.0),
        input(r, &[3, 3, 3, dc], 0.3),
        input(r, &[dc], 0.5),
        input(r, &[dc, dc], 0.2),
        input(r, &[dc], 0.5),
    ];
    v.push(Bench {
        id: "depthwise_pointwise3d",
        case: case(
            "64x64x8x64 3x3x3 GELU -> 64 +residual",
            inputs,
            Op::DepthwisePointwise3d(dp, true),
        ),
        work: Work::Flop(2.0 * (27 + dc) as f64 * (n * dc) as f64),
        peer: None,
    });

    // The network's liftings (paper-h3o level 0): 64 channels, GDC offsets, softmax fusion,
    // into the Cartesian grid and into paper-h3o's polar one (32 x 128 x 8).
    let fc = 64;
    let polar = model::ModelConfig::preset("paper-h3o")?.polar_grid()?;
    let grids = [
        ("flosp_softmax", "64x64x8", [x, y, z], (pos, mask_all)),
        ("flosp_softmax_polar", "polar 32x128x8", polar.dims(), {
            let (pp, _, pm, _) = flosp_tables(&polar)?;
            (pp, pm)
        }),
    ];
    for (id, grid, dims, (gpos, gmask)) in grids {
        let gn = dims.iter().product::<usize>();
        let mut inputs = Vec::new();
        for (p, &[h, w]) in gpos.iter().zip(&sizes) {
            inputs.push(input(r, &[h, w, fc], 1.0));
            inputs.push((Shape::from([gn, 2]), Data::F32(p.clone())));
            inputs.push((Shape::from([2]), Data::F32(vec![0.25, -0.25])));
        }
        inputs.push((Shape::from([gn]), Data::U32(gmask)));
        inputs.push(input(r, &[3, fc], 0.1));
        inputs.push(input(r, &[3], 0.5));
        let p = FlospParams { dims, ..p };
        v.push(Bench {
            id,
            case: case(
                &format!("{grid} from 3 scales x64 +GDC (ER 1024x512)"),
                inputs,
                Op::FlospSoftmax(p, 3, true),
            ),
            work: Work::Bytes(3.0 * (gn * 4 * fc * 4) as f64 + (gn * fc * 4) as f64),
            peer: None,
        });
    }

    let (cin, cout) = (32usize, 64usize);
    let inputs = vec![
        input(r, &[x, y, z, cin], 1.0),
        input(r, &[cin, cout], 0.2),
        input(r, &[cout], 0.5),
    ];
    v.push(Bench {
        id: "pointwise",
        case: case(
            "64x64x8 32->64 +bias",
            inputs,
            Op::Pointwise(PointwiseParams::default(), true),
        ),
        work: Work::Flop(2.0 * (n * cin * cout) as f64),
        peer: Some(json!({"kind": "pointwise3d", "dims": [x, y, z], "cin": cin, "cout": cout})),
    });

    let (h, w) = (128usize, 256usize);
    let p = Conv2dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let inputs = vec![
        input(r, &[h, w, 32], 1.0),
        input(r, &[3, 3, 32, 32], 0.1),
        input(r, &[32], 0.5),
    ];
    v.push(Bench {
        id: "conv2d",
        case: case("128x256x32 3x3 -> 32", inputs, Op::Conv2d(p, true)),
        work: Work::Flop(2.0 * (h * w * 9 * 32 * 32) as f64),
        peer: Some(
            json!({"kind": "conv2d", "hw": [h, w], "cin": 32, "cout": 32, "k": 3, "stride": 1}),
        ),
    });
    let p = DepthwiseConv2dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let inputs = vec![
        input(r, &[h, w, 64], 1.0),
        input(r, &[3, 3, 64], 0.3),
        input(r, &[64], 0.5),
    ];
    v.push(Bench {
        id: "dwconv2d",
        case: case("128x256x64 3x3", inputs, Op::DepthwiseConv2d(p, true)),
        work: Work::Flop(2.0 * (h * w * 9 * 64) as f64),
        peer: Some(json!({"kind": "dwconv2d", "hw": [h, w], "c": 64, "k": 3, "stride": 1})),
    });
    // The paper-h3o 2D decoder's last 3x3 conv: `[up2(d8), e4]` (128 + 40 channels) -> 64.
    let (ca, cb, m) = (128usize, 40usize, 64usize);
    let conv = ConcatConv::Conv2d(Conv2dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Silu,
    });
    let inputs = vec![
        input(r, &[h, w, ca], 1.0),
        input(r, &[h, w, cb], 1.0),
        input(r, &[3, 3, ca + cb, m], 0.05),
        input(r, &[m], 0.5),
    ];
    v.push(Bench {
        id: "concat_conv",
        case: case(
            "128x256 128+40 3x3 SiLU -> 64",
            inputs,
            Op::ConcatConv(ConcatConvParams { conv }, true),
        ),
        work: Work::Flop(2.0 * (h * w * 9 * (ca + cb) * m) as f64),
        peer: None,
    });
    // paper-h3o's MBConv blocks of stage 0 (three, no expand conv, bound by memory), stage 1
    // (five, the 2D encoder's largest share) and stage 4 (seven, the most FLOPs): expand
    // SiLU (where `ce != cin`), depthwise SiLU, squeeze-excite (hidden `cin / 4`),
    // projection, `+ x`.
    let blocks = [
        ("mbconv2d_stage0", 256, 512, 24usize, 24usize, 3usize),
        ("mbconv2d", h, w, 40, 240, 3),
        ("mbconv2d_stage4", 32, 64, 176, 1056, 5),
    ];
    for (id, h, w, cin, ce, k) in blocks {
        let (hid, expand) = (cin / 4, ce != cin);
        let silu = Activation::Silu;
        let p = MbConv2dParams {
            expand: expand.then_some(PointwiseParams { act: silu }),
            dw: DepthwiseConv2dParams {
                kernel: k,
                stride: 1,
                padding: k / 2,
                act: silu,
            },
            se: SqueezeExciteProjectParams { act: silu },
            residual: true,
        };
        let mut inputs = vec![input(r, &[h, w, cin], 1.0)];
        if expand {
            inputs.extend([input(r, &[cin, ce], 0.15), input(r, &[ce], 0.5)]);
        }
        inputs.extend([
            input(r, &[k, k, ce], 0.3),
            input(r, &[ce], 0.5),
            input(r, &[ce, hid], 0.06),
            input(r, &[hid], 0.5),
            input(r, &[hid, ce], 0.3),
            input(r, &[ce], 0.5),
            input(r, &[ce, cin], 0.06),
            input(r, &[cin], 0.5),
        ]);
        let head = if expand {
            format!(" -> {ce}")
        } else {
            String::new()
        };
        let expand_k = if expand { cin } else { 0 };
        v.push(Bench {
            id,
            case: case(
                &format!("{h}x{w}x{cin}{head} {k}x{k} SE -> {cin} + x"),
                inputs,
                Op::MbConv2d(p),
            ),
            work: Work::Flop(2.0 * (h * w * ce * (expand_k + cin + k * k) + 2 * ce * hid) as f64),
            peer: None,
        });
    }
    let p = GroupNormParams {
        groups: 8,
        eps: 1e-5,
        act: Activation::Identity,
    };
    let inputs = vec![
        input(r, &[x, y, z, c], 1.0),
        input(r, &[c], 1.0),
        input(r, &[c], 1.0),
    ];
    v.push(Bench {
        id: "group_norm",
        case: case("64x64x8x32 g8", inputs, Op::GroupNorm(p)),
        work: Work::Bytes((2 * n * c * 4) as f64),
        peer: Some(json!({"kind": "groupnorm", "dims": [x, y, z], "c": c, "groups": 8})),
    });
    let inputs = vec![input(r, &[32, 32, 4, c], 1.0)];
    v.push(Bench {
        id: "upsample3d",
        case: case(
            "32x32x4x32 x2",
            inputs,
            Op::UpsampleTrilinear(UpsampleParams { factor: 2 }),
        ),
        work: Work::Bytes((n * c * 4 + n / 8 * c * 4) as f64),
        peer: Some(json!({"kind": "upsample3d", "dims": [32, 32, 4], "c": c})),
    });
    let p = Conv3dParams {
        kernel: 3,
        stride: 1,
        padding: 1,
        act: Activation::Identity,
    };
    let inputs = vec![
        input(r, &[x, y, z, 1], 1.0),
        input(r, &[3, 3, 3, 1, 4], 0.3),
        input(r, &[4], 0.5),
    ];
    v.push(Bench {
        id: "conv3d_gate",
        case: case("64x64x8x1 3x3x3 -> 4", inputs, Op::Conv3d(p, true)),
        work: Work::Flop(2.0 * (n * 27 * 4) as f64),
        peer: Some(
            json!({"kind": "conv3d", "dims": [x, y, z], "cin": 1, "cout": 4, "k": 3, "stride": 1}),
        ),
    });
    let inputs = vec![
        input(r, &[x, y, z, c], 1.0),
        input(r, &[7, 7, 7, 2, 1], 0.05),
        input(r, &[1], 0.5),
    ];
    v.push(Bench {
        id: "cbam_spatial",
        case: case(
            "64x64x8x32 7x7x7",
            inputs,
            Op::CbamSpatial(CbamSpatialParams { kernel: 7 }),
        ),
        work: Work::Flop(2.0 * (n * 343 * 2) as f64),
        peer: None,
    });
    // the whole CBAM block at paper-h3o level 0's width
    let (cc, ch) = (64usize, 16usize);
    let inputs = vec![
        input(r, &[x, y, z, cc], 1.0),
        input(r, &[cc, ch], 0.2),
        input(r, &[ch], 0.5),
        input(r, &[ch, cc], 0.2),
        input(r, &[cc], 0.5),
        input(r, &[7, 7, 7, 2, 1], 0.05),
        input(r, &[1], 0.5),
    ];
    let cbam = CbamParams {
        channel: CbamChannelParams {
            act: Activation::Relu,
        },
        spatial: CbamSpatialParams { kernel: 7 },
    };
    v.push(Bench {
        id: "cbam",
        case: case("64x64x8x64 hidden 16 7x7x7", inputs, Op::Cbam(cbam)),
        work: Work::Flop(2.0 * (2 * 2 * cc * ch + n * 343 * 2) as f64),
        peer: None,
    });
    // AMoE's four dense experts at paper-h3o level 0 (64 -> 128 -> 64, GELU), softmax gates.
    let (ec, eh, ek) = (64usize, 128usize, 4usize);
    let gates: Vec<f32> = (0..n)
        .flat_map(|_| {
            let g: Vec<f32> = (0..ek).map(|_| r.range(0.05, 1.0)).collect();
            let sum: f32 = g.iter().sum();
            g.into_iter().map(move |v| v / sum)
        })
        .collect();
    let inputs = vec![
        input(r, &[x, y, z, ec], 1.0),
        (Shape::xyzc(x, y, z, ek), Data::F32(gates)),
        input(r, &[ek, ec, eh], 0.125),
        input(r, &[ek, eh], 0.5),
        input(r, &[ek, eh, ec], 0.09),
        input(r, &[ek, ec], 0.5),
    ];
    let em = ExpertMixtureParams {
        act: Activation::Gelu,
    };
    v.push(Bench {
        id: "expert_mixture",
        case: case("64x64x8x64 K4 H128 GELU", inputs, Op::ExpertMixture(em)),
        work: Work::Flop(2.0 * (n * ek * 2 * ec * eh) as f64),
        peer: None,
    });
    let inputs = vec![input(r, &[x, y, z, c], 1.0), input(r, &[x, y, z, c], 1.0)];
    v.push(Bench {
        id: "add",
        case: case("64x64x8x32", inputs, Op::Add(AddParams::default())),
        work: Work::Bytes((3 * n * c * 4) as f64),
        peer: Some(json!({"kind": "add", "n": n * c})),
    });
    let inputs = vec![input(r, &[x, y, z, c], 1.0)];
    v.push(Bench {
        id: "grad_energy",
        case: case("64x64x8x32", inputs, Op::GradEnergy(GradEnergyParams)),
        work: Work::Bytes((n * c * 4 + n * 4) as f64),
        peer: None,
    });
    let inputs = vec![
        input(r, &[x, y, z, 3 * c], 1.0),
        input(r, &[3, c], 0.2),
        input(r, &[3], 0.5),
    ];
    v.push(Bench {
        id: "scale_fusion",
        case: case(
            "64x64x8 3x32",
            inputs,
            Op::ScaleFusion(ScaleFusionParams { scales: 3 }),
        ),
        work: Work::Bytes((n * 4 * c * 4) as f64),
        peer: None,
    });
    Ok(v)
}

/// Median wall time in ms of `runs` executions after one warm-up (op + flush).
fn time_case<B: Seam>(b: &mut B, case: &Case, runs: usize) -> tensor::Result<f64> {
    let mut p = suite::prepare(b, case)?;
    suite::exec(b, case, &mut p)?;
    b.flush()?;
    let mut t = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        suite::exec(b, case, &mut p)?;
        b.flush()?;
        t.push(start.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    Ok(t[runs / 2])
}

/// Our timings: `(bench id, backend, ms)`, and skipped backends.
struct Timer<'a> {
    only: Option<&'a str>,
    benches: &'a [Bench],
    runs: usize,
    rows: Vec<(&'static str, &'static str, f64)>,
    skipped: Vec<String>,
}

impl Visit for Timer<'_> {
    fn visit<B: Seam>(&mut self, name: &'static str, ctor: impl FnOnce() -> tensor::Result<B>) {
        // The ISA-capped CPU variants are for conformance; bench them only when asked.
        let wanted = self.only.map_or(!name.starts_with("cpu-"), |o| o == name);
        if !wanted {
            return;
        }
        let mut b = match ctor() {
            Ok(b) => b,
            Err(e) => return self.skipped.push(format!("{name}: skipped ({e})")),
        };
        for bench in self.benches {
            match time_case(&mut b, &bench.case, self.runs) {
                Ok(ms) => self.rows.push((bench.id, name, ms)),
                Err(e) => self.skipped.push(format!("{name} {}: {e}", bench.id)),
            }
        }
    }
}

/// faer's own multi-threaded GEMM at the pointwise target's shape (no bias), in ms.
fn faer_gemm_ms(runs: usize) -> Result<f64> {
    let cpu = cpu::Cpu::new()?;
    let (rows, k, m) = (64 * 64 * 8, 32, 64);
    let mut rng = Rng::new(3);
    let (x, w) = (rng.nonzero(rows * k, 1.0), rng.nonzero(k * m, 0.2));
    let mut out = vec![0.0f32; rows * m];
    let mut t: Vec<f64> = (0..=runs)
        .map(|_| {
            let start = Instant::now();
            cpu.install(|| cpu::matmul_faer_par(&x, k, &w, m, &mut out));
            start.elapsed().as_secs_f64() * 1e3
        })
        .skip(1)
        .collect();
    t.sort_by(f64::total_cmp);
    Ok(t[runs / 2])
}

/// The peer's timings, `(bench id, peer, ms)`, and its notes (e.g. torch not importable).
type PeerRows = (Vec<(String, String, f64)>, Vec<String>);

/// Runs the Python peer.
fn run_peers(dir: &Path, benches: &[Bench], threads: usize, runs: usize) -> Result<PeerRows> {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let have = |modules: &str| {
        Command::new(&python)
            .args(["-c", &format!("import {modules}")])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if !have("onnx, onnxruntime, numpy") {
        eprintln!(
            "bench ops: installing the peers: {python} -m pip install onnx onnxruntime numpy"
        );
        let st = Command::new(&python)
            .args([
                "-m",
                "pip",
                "install",
                "--quiet",
                "onnx",
                "onnxruntime",
                "numpy",
            ])
            .status()
            .with_context(|| format!("cannot run {python}"))?;
        if !st.success() || !have("onnx, onnxruntime, numpy") {
            bail!("cannot install onnx + onnxruntime with pip (the bench's peers)");
        }
    }
    let cases: Vec<serde_json::Value> = benches
        .iter()
        .filter_map(|b| {
            b.peer.clone().map(|mut p| {
                p["id"] = json!(b.id);
                p
            })
        })
        .collect();
    let spec = dir.join("ops_peers.json");
    std::fs::write(
        &spec,
        serde_json::to_string_pretty(&json!({"threads": threads, "runs": runs, "cases": cases}))?,
    )?;
    let script = crate::root().join("xtask/bench/ops_peers.py");
    let out = Command::new(&python)
        .arg(&script)
        .arg(&spec)
        .output()
        .with_context(|| format!("cannot run {python}"))?;
    if !out.status.success() {
        bail!(
            "the peer {} failed:\n{}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let (mut rows, mut notes) = (Vec::new(), Vec::new());
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let f: Vec<&str> = line.splitn(3, ' ').collect();
        match f.as_slice() {
            ["note", rest @ ..] => notes.push(rest.join(" ")),
            [id, peer, ms] => rows.push((
                (*id).into(),
                (*peer).into(),
                ms.parse()
                    .with_context(|| format!("bad peer line {line:?}"))?,
            )),
            _ => bail!("bad peer line {line:?}"),
        }
    }
    Ok((rows, notes))
}

/// `cargo xtask bench ops ARGS`.
pub fn run(args: &[String]) -> Result<()> {
    let (mut op, mut backend, mut json_path) = (None, None, None);
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--op" => op = it.next().cloned(),
            "--backend" => backend = it.next().cloned(),
            "--json" => json_path = it.next().cloned(),
            other => bail!(
                "usage: cargo xtask bench ops [--op NAME] [--backend NAME] [--json FILE] (unknown {other:?})"
            ),
        }
    }
    if let Some(b) = &backend
        && !backend_names().contains(&b.as_str())
    {
        bail!(
            "unknown backend {b:?} (have: {})",
            backend_names().join(", ")
        );
    }
    let dir = crate::root().join("target/bench-ops");
    std::fs::create_dir_all(&dir)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let runs = 21;
    let all = benches(&dir)?;
    let benches: Vec<Bench> = all
        .into_iter()
        .filter(|b| {
            op.as_deref()
                .is_none_or(|o| o == b.case.op.name() || o == b.id)
        })
        .collect();
    if benches.is_empty() {
        bail!("no benchmark for op {op:?}");
    }
    let mut timer = Timer {
        only: backend.as_deref(),
        benches: &benches,
        runs,
        rows: Vec::new(),
        skipped: Vec::new(),
    };
    for_each_backend(&mut timer);
    let (peers, notes) = run_peers(&dir, &benches, threads, runs)?;
    let faer_ms = if benches.iter().any(|b| b.id == "pointwise") {
        Some(faer_gemm_ms(runs)?)
    } else {
        None
    };

    println!(
        "ops benchmark ({threads} threads everywhere; median of {runs} runs; peers run in the same command; ratio = peer / ours)"
    );
    println!(
        "{:<17} {:<42} {:<8} {:>9} {:>12} {:<12} {:>9} {:>7}",
        "op", "shape", "backend", "ms", "rate", "peer", "peer ms", "ratio"
    );
    let mut json_rows = Vec::new();
    for &(id, be, ms) in &timer.rows {
        let bench = benches
            .iter()
            .find(|b| b.id == id)
            .expect("timed benches exist");
        let rate = match bench.work {
            Work::Flop(f) => format!("{:.1} GFLOP/s", f / ms / 1e6),
            Work::Bytes(b) => format!("{:.1} GB/s", b / ms / 1e6),
        };
        let mut ps: Vec<(String, f64)> = peers
            .iter()
            .filter(|(i, _, _)| i == id)
            .map(|(_, p, m)| (p.clone(), *m))
            .collect();
        if id == "pointwise"
            && let Some(f) = faer_ms
        {
            ps.push(("faer-gemm".into(), f));
        }
        let mut line = format!(
            "{:<17} {:<42} {:<8} {:>9.3} {:>12}",
            bench.case.op, bench.case.label, be, ms, rate
        );
        if ps.is_empty() {
            json_rows.push(json!({"op": bench.case.op.name(), "shape": bench.case.label, "backend": be, "median_ms": ms, "rate": rate, "peer": null, "peer_median_ms": null}));
        }
        for (i, (peer, pms)) in ps.iter().enumerate() {
            if i > 0 {
                line.push_str(&format!(
                    "\n{:<17} {:<42} {:<8} {:>9} {:>12}",
                    "", "", "", "", ""
                ));
            }
            let _ = write!(line, " {peer:<12} {pms:>9.3} {:>6.2}x", pms / ms);
            json_rows.push(json!({"op": bench.case.op.name(), "shape": bench.case.label, "backend": be, "median_ms": ms, "rate": rate, "peer": peer, "peer_median_ms": pms, "ratio": pms / ms}));
        }
        println!("{line}");
    }
    for s in timer.skipped.iter().chain(&notes) {
        println!("{s}");
    }

    // The targets (CPU backend).
    let ours = |id: &str| {
        timer
            .rows
            .iter()
            .find(|(i, b, _)| *i == id && *b == "cpu")
            .map(|r| r.2)
    };
    let peer = |id: &str, p: &str| {
        peers
            .iter()
            .find(|(i, q, _)| i == id && q == p)
            .map(|r| r.2)
    };
    let target = |what: &str, ratio: Option<f64>, need: f64| match ratio {
        Some(r) => println!(
            "target {what}: {r:.2}x (need >= {need}x) {}",
            if r >= need { "MET" } else { "NOT MET" }
        ),
        None => println!("target {what}: not measured here"),
    };
    target(
        "dwconv3d s1 vs onnxruntime",
        ours("dwconv3d_s1")
            .zip(peer("dwconv3d_s1", "onnxruntime"))
            .map(|(o, p)| p / o),
        3.0,
    );
    target(
        "dwconv3d s1 vs torch",
        ours("dwconv3d_s1")
            .zip(peer("dwconv3d_s1", "torch"))
            .map(|(o, p)| p / o),
        5.0,
    );
    target(
        "flosp vs onnxruntime GridSample",
        ours("flosp")
            .zip(peer("flosp", "onnxruntime"))
            .map(|(o, p)| p / o),
        2.0,
    );
    target(
        "pointwise vs faer GEMM throughput",
        ours("pointwise").zip(faer_ms).map(|(o, f)| f / o),
        0.7,
    );

    if let Some(path) = json_path {
        std::fs::write(&path, serde_json::to_string_pretty(&json_rows)?)
            .with_context(|| format!("cannot write {path}"))?;
        println!("wrote {path}");
    }
    Ok(())
}
