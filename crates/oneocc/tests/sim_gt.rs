//! `oneocc sim`, `oneocc gt h3o`, `oneocc gt quadocc` and `oneocc eval` end to end, bad data
//! (one-line errors naming the file, nothing half-written) and determinism.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

mod common;
use common::{entries, temp_dir};

fn oneocc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_oneocc"))
        .args(args)
        .output()
        .expect("spawn oneocc")
}

fn ok(args: &[&str]) -> String {
    let out = oneocc(args);
    assert!(
        out.status.success(),
        "oneocc {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Every file under `dir`, relative path -> bytes.
fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(
                    p.strip_prefix(dir).unwrap().display().to_string(),
                    std::fs::read(&p).unwrap(),
                );
            }
        }
    }
    out
}

/// FNV-1a (64 bit) over every file of a [`tree`]: its path, its length and its bytes, in path
/// order.
fn digest(tree: &BTreeMap<String, Vec<u8>>) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for (k, v) in tree {
        let len = (v.len() as u64).to_le_bytes();
        for &b in k.as_bytes().iter().chain(&len).chain(v) {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    h
}

/// The digest of the seed-9 datasets of [`the_same_seed_gives_byte_identical_files`] (both
/// presets with their ground truth), recorded before the world generator was split into one
/// function per kind of feature: a refactor that moves a random draw changes it.
const SEED9_DIGEST: u64 = 0x79f8_c7c9_b755_1fe0;

fn sim_h3o(dir: &Path, seed: &str) {
    ok(&[
        "sim",
        "--out",
        s(dir),
        "--preset",
        "h3o",
        "--sequences",
        "2",
        "--frames",
        "6",
        "--seed",
        seed,
        "--size",
        "256x128",
    ]);
}

fn sim_quadocc(dir: &Path, seed: &str) {
    ok(&[
        "sim",
        "--out",
        s(dir),
        "--preset",
        "quadocc",
        "--frames",
        "4",
        "--seed",
        seed,
        "--size",
        "360x60",
        "--raw",
        "256",
        "--lidar-points",
        "3000",
        "--pcd",
        "ascii",
    ]);
}

fn iou_of(table: &str) -> f64 {
    // Header "| P | R | IoU | ..." then the separator and the values.
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with('|')).collect();
    let cells = |l: &str| {
        l.split('|')
            .map(|c| c.trim().to_string())
            .collect::<Vec<_>>()
    };
    let (head, vals) = (cells(rows[0]), cells(rows[2]));
    let i = head.iter().position(|c| c == "IoU").unwrap();
    vals[i].parse().unwrap()
}

#[test]
fn h3o_sim_gt_eval_end_to_end() {
    let dir = temp_dir("h3o");
    sim_h3o(&dir, "3");
    let seq = dir.join("seq_0000");
    for sub in [
        "panorama_rgb/000005.png",
        "depth/000005.npy",
        "semantic/000005.png",
        "ground_truth/000005.json",
        "sequence_meta.json",
    ] {
        assert!(seq.join(sub).is_file(), "{sub}");
    }
    let out = ok(&[
        "gt",
        "h3o",
        "--data",
        s(&dir),
        "--window",
        "6",
        "--pcd",
        "ascii",
    ]);
    assert!(out.contains("gt h3o: 2 sequence(s), 12 frames"), "{out}");
    for sub in [
        "occupancy_gt/000000.npy",
        "occupancy_gt_128x128x16/000005.npy",
        "occupancy_pcd/000003.pcd",
    ] {
        assert!(seq.join(sub).is_file(), "{sub}");
    }
    let pcd = std::fs::read_to_string(seq.join("occupancy_pcd/000003.pcd")).unwrap();
    assert!(pcd.contains("FIELDS x y z rgb") && pcd.contains("DATA ascii"));
    let gt = seq.join("occupancy_gt");
    let same = ok(&["eval", "--pred", s(&gt), "--gt", s(&gt), "--classes", "h3o"]);
    assert_eq!(iou_of(&same), 100.0, "{same}");
    // A degraded copy: a one-frame window into occupancy_gt_t1/.
    ok(&[
        "gt",
        "h3o",
        "--data",
        s(&seq),
        "--window",
        "1",
        "--res",
        "64",
        "--tag",
        "_t1",
    ]);
    let degraded = ok(&[
        "eval",
        "--pred",
        s(&seq.join("occupancy_gt_t1")),
        "--gt",
        s(&gt),
        "--classes",
        "h3o",
    ]);
    let iou = iou_of(&degraded);
    println!("eval GT(T=6) vs GT(T=1): IoU {iou}");
    assert!(iou < 100.0 && iou > 30.0, "{degraded}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn quadocc_sim_gt_eval_end_to_end() {
    let dir = temp_dir("quadocc");
    sim_quadocc(&dir, "4");
    let seq = dir.join("sequences/00");
    for sub in [
        "images_raw/000003.png",
        "images_unfold/000003.png",
        "lidar/000003.pcd",
        "semantic/000003.png",
        "confidence/000003.npy",
        "calib_results.txt",
        "lidar_to_camera.json",
        "poses.txt",
    ] {
        assert!(seq.join(sub).is_file(), "{sub}");
    }
    let pcd = std::fs::read_to_string(seq.join("lidar/000000.pcd")).unwrap();
    assert!(pcd.contains("FIELDS x y z intensity\n") && pcd.contains("DATA ascii\n"));
    ok(&["gt", "quadocc", "--data", s(&dir), "--half-window", "1"]);
    assert!(seq.join("labels/000003.npy").is_file() && seq.join("review/000003.json").is_file());
    let labels = seq.join("labels");
    let review = std::fs::read_to_string(seq.join("review/000002.json")).unwrap();
    assert!(review.contains("\"voxels\""), "{review}");
    // GT against itself (unobserved voxels as empty in the prediction copy; 255 is ignored in
    // the GT) and against a degraded single-frame copy.
    ok(&[
        "gt",
        "quadocc",
        "--data",
        s(&seq),
        "--half-window",
        "1",
        "--unknown-as-empty",
        "--tag",
        "_pred",
    ]);
    let same = ok(&[
        "eval",
        "--pred",
        s(&seq.join("labels_pred")),
        "--gt",
        s(&labels),
        "--classes",
        "quadocc",
    ]);
    assert_eq!(iou_of(&same), 100.0, "{same}");
    ok(&[
        "gt",
        "quadocc",
        "--data",
        s(&seq),
        "--half-window",
        "0",
        "--unknown-as-empty",
        "--tag",
        "_w0",
    ]);
    let degraded = ok(&[
        "eval",
        "--pred",
        s(&seq.join("labels_w0")),
        "--gt",
        s(&labels),
        "--classes",
        "quadocc",
    ]);
    let iou = iou_of(&degraded);
    println!("eval QuadOcc GT(n=1) vs GT(n=0): IoU {iou}");
    assert!(iou < 100.0 && iou > 30.0, "{degraded}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_same_seed_gives_byte_identical_files() {
    let (a, b) = (temp_dir("det-a"), temp_dir("det-b"));
    for d in [&a, &b] {
        let (h3o, quadocc) = (d.join("h3o"), d.join("quadocc"));
        sim_h3o(&h3o, "9");
        sim_quadocc(&quadocc, "9");
        ok(&[
            "gt",
            "h3o",
            "--data",
            s(&h3o),
            "--window",
            "4",
            "--pcd",
            "binary",
        ]);
        ok(&["gt", "quadocc", "--data", s(&quadocc), "--half-window", "1"]);
    }
    let (ta, tb) = (tree(&a), tree(&b));
    assert!(ta.len() > 50, "{} files", ta.len());
    assert_eq!(ta.keys().collect::<Vec<_>>(), tb.keys().collect::<Vec<_>>());
    for (k, v) in &ta {
        assert!(tb[k] == *v, "{k} differs");
    }
    assert_eq!(digest(&ta), SEED9_DIGEST, "digest {:#018x}", digest(&ta));
    let c = temp_dir("det-c");
    sim_h3o(&c, "10");
    assert_ne!(
        tree(&c)["seq_0000/depth/000000.npy"],
        ta["h3o/seq_0000/depth/000000.npy"]
    );
    for d in [a, b, c] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// Runs `gt h3o` on a copy of `src` broken by `breakage` and checks the one-line error and
/// that no output folder appeared.
fn expect_bad(src: &Path, name: &str, breakage: impl Fn(&Path), names: &str) {
    let dir = temp_dir(name);
    for (rel, bytes) in tree(src) {
        let p = dir.join(rel);
        std::fs::create_dir_all(p.parent().unwrap()).unwrap();
        std::fs::write(p, bytes).unwrap();
    }
    breakage(&dir);
    let out = oneocc(&["gt", "h3o", "--data", s(&dir), "--window", "3"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{name}: should fail");
    let last = err.lines().last().unwrap_or_default();
    assert!(
        last.starts_with("error: ") && last.contains(names),
        "{name}: {err}"
    );
    assert!(
        !dir.join("occupancy_gt").exists() && !dir.join("occupancy_gt_128x128x16").exists(),
        "{name}: partial output"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_data_stops_with_the_file_named_and_no_output() {
    let src = temp_dir("bad-src");
    ok(&[
        "sim",
        "--out",
        s(&src),
        "--preset",
        "h3o",
        "--frames",
        "4",
        "--seed",
        "5",
        "--size",
        "128x64",
    ]);
    let seq = src.join("seq_0000");
    expect_bad(
        &seq,
        "missing",
        |d| std::fs::remove_file(d.join("depth/000002.npy")).unwrap(),
        "depth/000002.npy",
    );
    expect_bad(
        &seq,
        "size",
        |d| {
            let img = image::GrayImage::new(64, 32);
            img.save(d.join("semantic/000001.png")).unwrap();
        },
        "semantic/000001.png: image is 64x32",
    );
    expect_bad(
        &seq,
        "nan",
        |d| {
            let p = d.join("ground_truth/000003.json");
            let text = std::fs::read_to_string(&p).unwrap();
            let i = text.find("\"T_world_cam\":[[").unwrap() + 16;
            let j = i + text[i..].find(',').unwrap();
            std::fs::write(&p, format!("{}NaN{}", &text[..i], &text[j..])).unwrap();
        },
        "ground_truth/000003.json: not valid JSON",
    );
    expect_bad(
        &seq,
        "png",
        |d| std::fs::write(d.join("semantic/000000.png"), b"not a png").unwrap(),
        "semantic/000000.png: not a readable PNG",
    );
    let _ = std::fs::remove_dir_all(&src);
}

#[test]
fn a_failed_gt_leaves_every_sequence_as_it_found_it() {
    let root = temp_dir("gt-atomic");
    ok(&[
        "sim",
        "--out",
        s(&root),
        "--preset",
        "h3o",
        "--sequences",
        "2",
        "--frames",
        "2",
        "--seed",
        "9",
        "--size",
        "64x32",
    ]);
    std::fs::remove_file(root.join("seq_0001/depth/000001.npy")).unwrap();
    let (files, folders) = (tree(&root), entries(&root));
    let out = oneocc(&[
        "gt",
        "h3o",
        "--data",
        s(&root),
        "--window",
        "1",
        "--res",
        "both",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "gt should fail");
    assert!(
        err.lines()
            .last()
            .unwrap_or_default()
            .contains("seq_0001/depth/000001.npy"),
        "{err}"
    );
    // seq_0000 was done before seq_0001 failed: its volumes were staged, never landed.
    assert_eq!(entries(&root), folders);
    assert!(tree(&root) == files);
    let _ = std::fs::remove_dir_all(&root);
}
