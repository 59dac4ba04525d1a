//! `cargo xtask bench ocam`: batch world2cam throughput and the unwarp remap of a 1220x370 RGB
//! frame, each beside a NumPy implementation of the same formulas run in the same command
//! (`xtask/bench/ocam_numpy.py`), which also checks that both compute the same numbers.

use std::path::Path;
use std::process::Command;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use ocam::glam::DVec3;
use ocam::{Equirect, OcamModel, Precision, SyntheticPal, SyntheticPalParams, UnwarpMap};

const POINTS: usize = 2_000_000;
const ER_SIZE: (u32, u32) = (1220, 370);

pub fn run(what: &str, rest: &[String]) -> Result<()> {
    match what {
        "ops" => crate::bench_ops::run(rest),
        "ocam" => bench_ocam(),
        "voxel" => crate::bench_voxel::run(),
        "sim" => crate::cargo(&[
            "test",
            "-p",
            "oneocc-sim",
            "--release",
            "--test",
            "bench",
            "--",
            "--ignored",
            "--nocapture",
        ]),
        "all" => bench_ocam().and_then(|()| crate::bench_voxel::run()),
        other => bail!("unknown benchmark {other:?} (have: ocam, voxel, ops, sim, all)"),
    }
}

/// Median wall time in ms of `runs` calls after one warm-up call.
pub fn median_ms(runs: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut t: Vec<f64> = (0..runs)
        .map(|_| {
            let start = Instant::now();
            f();
            start.elapsed().as_secs_f64() * 1e3
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[runs / 2]
}

/// A deterministic point cloud seen by `model`: rays of random valid pixels at random depths.
fn points(model: &OcamModel, n: usize) -> Vec<DVec3> {
    let mut state = 0x9e37_79b9_7f4a_7c15u64;
    let mut unit = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        let (row, col) = (
            unit() * f64::from(model.height()),
            unit() * f64::from(model.width()),
        );
        if model.is_valid_pixel(row, col) {
            out.push(model.cam2world(row, col) * (0.5 + 20.0 * unit()));
        }
    }
    out
}

pub fn write_npy(path: &Path, descr: &str, shape: &[usize], data: &[u8]) -> Result<()> {
    let shape_text = match shape {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            shape
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_text}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
    bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    std::fs::write(path, bytes).with_context(|| format!("{}: cannot write", path.display()))
}

pub fn f64_bytes(v: impl IntoIterator<Item = f64>) -> Vec<u8> {
    v.into_iter().flat_map(f64::to_le_bytes).collect()
}

fn bench_ocam() -> Result<()> {
    let root = crate::root();
    let dir = root.join("target/bench-ocam");
    std::fs::create_dir_all(&dir)?;
    let calib_path = root.join("tests/data/ocam/fisheye_1920x1208.txt");
    let model = OcamModel::load(&calib_path)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());

    // world2cam
    let pts = points(&model, POINTS);
    let mut out = vec![[0.0; 2]; pts.len()];
    let w2c_1t = median_ms(9, || model.world2cam_batch(&pts, &mut out));
    let w2c_par = median_ms(9, || model.world2cam_batch_par(&pts, &mut out));
    let mut scalar_libm = vec![[0.0; 2]; pts.len()];
    let w2c_scalar = median_ms(5, || {
        for (p, o) in pts.iter().zip(scalar_libm.iter_mut()) {
            *o = toolbox_world2cam_libm(&model, *p);
        }
    });
    write_npy(
        &dir.join("points.npy"),
        "<f8",
        &[POINTS, 3],
        &f64_bytes(pts.iter().flat_map(|p| p.to_array())),
    )?;
    write_npy(
        &dir.join("w2c_rust.npy"),
        "<f8",
        &[POINTS, 2],
        &f64_bytes(out.iter().flatten().copied()),
    )?;

    // unwarp remap of a 1220x370 frame from a synthetic 1024x1024 PAL annulus
    let pal = SyntheticPal::new(SyntheticPalParams::default())?;
    let pal_calib = dir.join("pal_calib.txt");
    pal.model.save(&pal_calib, Precision::RoundTrip)?;
    let raw = pal.render_rgb8(|d| {
        let az = (-d.y).atan2(d.x);
        let el = d.z.atan2(d.x.hypot(d.y));
        [
            (128.0 + 127.0 * (7.0 * az).sin()) as u8,
            (128.0 + 127.0 * (23.0 * el).cos()) as u8,
            (128.0 + 100.0 * (3.0 * az + 11.0 * el).sin()) as u8,
        ]
    });
    let p = pal.params;
    let er = Equirect::panorama(ER_SIZE.0, ER_SIZE.1, [p.el_min, p.el_max])?;
    let t = Instant::now();
    let map = UnwarpMap::build(&er, &pal.model, pal.rotation, |r, c| pal.in_annulus(r, c))?;
    let table_ms = t.elapsed().as_secs_f64() * 1e3;
    let mut pano = vec![0u8; (ER_SIZE.0 * ER_SIZE.1 * 3) as usize];
    let remap = median_ms(31, || map.remap_rgb8(&raw, &mut pano).expect("sizes match"));
    write_npy(
        &dir.join("pal_raw.npy"),
        "|u1",
        &[p.height as usize, p.width as usize, 3],
        &raw,
    )?;
    write_npy(
        &dir.join("er_rust.npy"),
        "|u1",
        &[ER_SIZE.1 as usize, ER_SIZE.0 as usize, 3],
        &pano,
    )?;

    // The peer: NumPy, same formulas, same data, same machine, same run.
    let script = root.join("xtask/bench/ocam_numpy.py");
    let mut args = vec![
        dir.display().to_string(),
        calib_path.display().to_string(),
        pal_calib.display().to_string(),
    ];
    args.extend([p.el_min, p.el_max, p.r_inner, p.r_outer].map(|v| v.to_string()));
    let peer = Peer::run(&script, &args)?;
    let field = |key: &str| peer.field(key);
    let (np_w2c, np_remap) = (field("world2cam_ms")?, field("remap_ms")?);
    let (w2c_diff, img_diff, img_equal) = (
        field("world2cam_max_diff_px")?,
        field("remap_max_diff")?,
        field("remap_equal_fraction")?,
    );

    let mpts = |ms: f64| POINTS as f64 / (ms * 1e3);
    println!(
        "ocam benchmark ({threads} cores; median of runs; NumPy peer run in the same command)"
    );
    println!(
        "{:<48} {:>10} {:>12} {:>9}",
        "case", "ms", "Mpoints/s", "vs NumPy"
    );
    let row = |name: &str, ms: f64, peer_ms: f64, rate: Option<f64>| {
        let rate = rate.map_or(String::from("-"), |r| format!("{r:.1}"));
        println!("{name:<48} {ms:>10.2} {rate:>12} {:>8.1}x", peer_ms / ms);
    };
    row(
        "world2cam NumPy (2M points, 13-term invpol)",
        np_w2c,
        np_w2c,
        Some(mpts(np_w2c)),
    );
    row(
        "world2cam scalar toolbox loop (libm atan)",
        w2c_scalar,
        np_w2c,
        Some(mpts(w2c_scalar)),
    );
    row(
        "world2cam_batch, 1 thread",
        w2c_1t,
        np_w2c,
        Some(mpts(w2c_1t)),
    );
    row(
        &format!("world2cam_batch_par, {threads} threads"),
        w2c_par,
        np_w2c,
        Some(mpts(w2c_par)),
    );
    row(
        "remap NumPy bilinear (1220x370 RGB8)",
        np_remap,
        np_remap,
        None,
    );
    row(
        &format!("remap_rgb8 (1220x370 RGB8, {threads} threads)"),
        remap,
        np_remap,
        None,
    );
    println!("unwarp table build (once per camera): {table_ms:.1} ms");
    println!(
        "agreement: world2cam max |Rust - NumPy| = {w2c_diff:.2e} px; remap max diff {img_diff} (8-bit levels), {:.4}% of values equal",
        100.0 * img_equal
    );
    if w2c_diff > 1e-6 || img_diff > 1.0 {
        bail!(
            "Rust and NumPy disagree beyond rounding: the benchmark compares different functions"
        );
    }
    Ok(())
}

/// The output of a Python peer script: `key value` lines.
pub struct Peer {
    text: String,
}

impl Peer {
    /// Runs `python3 SCRIPT ARGS` (`$PYTHON` overrides the interpreter).
    pub fn run(script: &Path, args: &[String]) -> Result<Self> {
        let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
        let out = Command::new(&python)
            .arg(script)
            .args(args)
            .output()
            .with_context(|| format!("cannot run {python}"))?;
        if !out.status.success() {
            bail!(
                "the NumPy peer {} failed (it needs numpy and scipy: `pip install numpy scipy`):\n{}",
                script.display(),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        Ok(Self {
            text: String::from_utf8_lossy(&out.stdout).into_owned(),
        })
    }

    /// The number printed after `key`.
    pub fn field(&self, key: &str) -> Result<f64> {
        self.text
            .lines()
            .find_map(|l| {
                l.strip_prefix(key)
                    .and_then(|v| v.strip_prefix(' '))
                    .and_then(|v| v.trim().parse().ok())
            })
            .with_context(|| format!("peer output lacks {key}:\n{}", self.text))
    }
}

/// The toolbox's C `world2cam` literally (libm `atan`, power-sum polynomial): the scalar
/// baseline that the batch form is measured against.
fn toolbox_world2cam_libm(m: &OcamModel, p: DVec3) -> [f64; 2] {
    let norm = (p.x * p.x + p.y * p.y).sqrt();
    if norm == 0.0 {
        return m.centre();
    }
    let theta = (p.z / norm).atan();
    let (mut rho, mut t_i) = (m.invpol()[0], 1.0);
    for &c in &m.invpol()[1..] {
        t_i *= theta;
        rho += t_i * c;
    }
    let inv_norm = 1.0 / norm;
    m.apply_affine(p.x * inv_norm * rho, p.y * inv_norm * rho)
}
