//! `cargo xtask bench voxel`: the bi-grid geometry beside NumPy/SciPy peers run in the same
//! command (`xtask/bench/voxel_numpy.py`), on the same data, with agreement checks: the gated
//! mode filter and connected-component cleanup on 128x128x16, the projection tables of all
//! three levels of both grids at 3 scales into a 1024x512 ER view, and metrics over 1,000
//! 64x64x8 volumes.

use anyhow::Result;
use lift::{FEATURE_SCALES, View};
use ocam::Equirect;
use voxel::gt::{self, ModeFilter};
use voxel::metrics::Confusion;
use voxel::{LabelVolume, UNKNOWN, npy};

use crate::bench::{Peer, median_ms, write_npy};

/// A deterministic xorshift stream.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: u64) -> u64 {
        self.next() % n
    }
}

/// A street-like 128x128x16 scene: road and sidewalk on the ground, buildings, cars, poles.
fn scene(rng: &mut Rng) -> LabelVolume {
    let dims = [128, 128, 16];
    let mut v = LabelVolume::filled(dims, 0);
    for i in 0..128 {
        for j in 0..128 {
            v.set([i, j, 0], if (48..80).contains(&j) { 1 } else { 2 });
        }
    }
    for _ in 0..40 {
        let (label, size) = match rng.below(4) {
            0 => (3, [12, 10, 14]),
            1 => (5, [9, 4, 3]),
            2 => (4, [5, 5, 8]),
            _ => (10, [1, 1, 12]),
        };
        let (i0, j0) = (rng.below(128) as usize, rng.below(128) as usize);
        for i in i0..(i0 + size[0]).min(128) {
            for j in j0..(j0 + size[1]).min(128) {
                for k in 1..(1 + size[2]).min(16) {
                    v.set([i, j, k], label);
                }
            }
        }
    }
    v
}

pub fn run() -> Result<()> {
    let root = crate::root();
    let dir = root.join("target/bench-voxel");
    std::fs::create_dir_all(&dir)?;
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let mut rng = Rng(0x2545_f491_4f6c_dd1d);

    // Gated mode filter: V_agg with 40% of the voxels unvoted (U), gate M_q = unvoted.
    let mut v_agg = scene(&mut rng);
    for l in v_agg.as_mut_slice() {
        if rng.below(10) < 4 {
            *l = UNKNOWN;
        }
    }
    let gate: Vec<bool> = v_agg.as_slice().iter().map(|&l| l == UNKNOWN).collect();
    let filter = ModeFilter::default();
    let mut refined = v_agg.clone();
    let mode_ms = median_ms(9, || {
        refined = filter.apply(&v_agg, &gate).expect("gate sized")
    });
    std::fs::write(dir.join("mode_in.npy"), npy::write_label_volume(&v_agg))?;
    std::fs::write(dir.join("mode_rust.npy"), npy::write_label_volume(&refined))?;

    // Small-component cleanup: the scene with 3% salt noise, components < 8 voxels removed.
    let mut noisy = scene(&mut rng);
    for l in noisy.as_mut_slice() {
        if rng.below(100) < 3 {
            *l = 1 + rng.below(10) as u8;
        }
    }
    let mut cleaned = noisy.clone();
    let cc_ms = median_ms(9, || {
        cleaned = noisy.clone();
        gt::remove_small_components(&mut cleaned, 8, 0);
    });
    std::fs::write(dir.join("cc_in.npy"), npy::write_label_volume(&noisy))?;
    std::fs::write(dir.join("cc_rust.npy"), npy::write_label_volume(&cleaned))?;

    // Metrics over 1,000 64x64x8 frames (H3O labels, 5% ignored, 70% correct).
    let (frames, n) = (1000usize, 64 * 64 * 8);
    let gt_all: Vec<u8> = (0..frames * n)
        .map(|_| {
            if rng.below(20) == 0 {
                UNKNOWN
            } else {
                rng.below(11) as u8
            }
        })
        .collect();
    let pred_all: Vec<u8> = gt_all
        .iter()
        .map(|&g| {
            if g != UNKNOWN && rng.below(10) < 7 {
                g
            } else {
                rng.below(11) as u8
            }
        })
        .collect();
    let mut confusion = Confusion::new(11);
    let metrics_1t = median_ms(5, || {
        confusion = Confusion::new(11);
        for (p, g) in pred_all.chunks_exact(n).zip(gt_all.chunks_exact(n)) {
            confusion.add(p, g, None).expect("valid labels");
        }
    });
    let metrics_par = median_ms(5, || {
        let per_thread = frames.div_ceil(threads) * n;
        let parts: Vec<Confusion> = std::thread::scope(|s| {
            let handles: Vec<_> = pred_all
                .chunks(per_thread)
                .zip(gt_all.chunks(per_thread))
                .map(|(p, g)| {
                    s.spawn(move || {
                        let mut c = Confusion::new(11);
                        for (p, g) in p.chunks_exact(n).zip(g.chunks_exact(n)) {
                            c.add(p, g, None).expect("valid labels");
                        }
                        c
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().expect("metrics thread"))
                .collect()
        });
        confusion = Confusion::new(11);
        parts.iter().for_each(|c| confusion.merge(c));
    });
    write_npy(
        &dir.join("metrics_gt.npy"),
        "|u1",
        &[frames, 64, 64, 8],
        &gt_all,
    )?;
    write_npy(
        &dir.join("metrics_pred.npy"),
        "|u1",
        &[frames, 64, 64, 8],
        &pred_all,
    )?;
    let scores = confusion.scores();

    // Projection tables: levels 0..3 of the 64x64x8 Cartesian and 32x128x8 polar grids into a
    // full-sphere 1024x512 ER view, sample positions at scales 4, 8, 16.
    let view = View::from(lift::ErView::new(Equirect::full_sphere(1024, 512)?));
    let cart = voxel::CartesianGrid::paper(0.4)?;
    let polar = voxel::CylindricalGrid::for_cartesian(&cart)?;
    let mut first = Vec::new();
    let tables_ms = median_ms(9, || {
        let c = lift::for_levels(&cart, 3, &view, &FEATURE_SCALES).expect("valid levels");
        let p = lift::for_levels(&polar, 3, &view, &FEATURE_SCALES).expect("valid levels");
        first = c[0].samples[0].positions.clone();
        std::hint::black_box(p);
    });
    let first_bytes: Vec<u8> = first
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    write_npy(
        &dir.join("tables_rust.npy"),
        "<f4",
        &[first.len(), 2],
        &first_bytes,
    )?;

    let peer = Peer::run(
        &root.join("xtask/bench/voxel_numpy.py"),
        &[dir.display().to_string()],
    )?;
    println!(
        "voxel benchmark ({threads} cores; median of runs; NumPy/SciPy peer run in the same command)"
    );
    println!(
        "{:<58} {:>10} {:>10} {:>9}",
        "case", "Rust ms", "peer ms", "ratio"
    );
    let row = |name: &str, ms: f64, peer_ms: f64| {
        println!(
            "{name:<58} {ms:>10.2} {peer_ms:>10.2} {:>8.1}x",
            peer_ms / ms
        )
    };
    row(
        "gated mode filter 128x128x16, k=5, r_max=5",
        mode_ms,
        peer.field("mode_ms")?,
    );
    row(
        "small-component cleanup 128x128x16 (6-conn, < 8)",
        cc_ms,
        peer.field("cc_ms")?,
    );
    row(
        "projection tables, 3 levels x 2 grids x 3 scales, ER 1024x512",
        tables_ms,
        peer.field("tables_ms")?,
    );
    row(
        "metrics, 1000 x 64x64x8 frames, 1 thread",
        metrics_1t,
        peer.field("metrics_ms")?,
    );
    row(
        &format!("metrics, 1000 x 64x64x8 frames, {threads} threads"),
        metrics_par,
        peer.field("metrics_ms")?,
    );
    println!(
        "agreement: mode filter {:.4}% of voxels equal (ties among equidistant fallback neighbours may differ), cleanup {:.4}% equal, tables max |Rust - NumPy| {:.1e} feature px, mIoU Rust {:.6} vs NumPy {:.6}",
        100.0 * peer.field("mode_equal_fraction")?,
        100.0 * peer.field("cc_equal_fraction")?,
        peer.field("tables_max_diff")?,
        scores.miou.unwrap_or(f64::NAN),
        peer.field("metrics_miou")?,
    );
    if peer.field("cc_equal_fraction")? < 1.0
        || peer.field("tables_max_diff")? > 1e-3
        || (scores.miou.unwrap_or(0.0) - peer.field("metrics_miou")?).abs() > 1e-9
    {
        anyhow::bail!("Rust and the peer disagree: the benchmark compares different functions");
    }
    Ok(())
}
