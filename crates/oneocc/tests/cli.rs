//! The `oneocc` binary as a user runs it: outputs, exit codes, one-line errors, no partial files.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

const FISHEYE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/ocam/fisheye_640x480.txt"
);
const HAND_VALUES: &str = include_str!("../../../tests/data/ocam/hand_values.txt");

fn oneocc(args: &[&str], stdin: &str) -> Output {
    let mut child = Command::new(env!("CARGO_BIN_EXE_oneocc"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn oneocc");
    // A command that fails before reading stdin (e.g. on a bad calibration) closes the pipe.
    match child.stdin.take().unwrap().write_all(stdin.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => panic!("stdin: {e}"),
        _ => {}
    }
    child.wait_with_output().unwrap()
}

/// A fresh folder for one test (unique per process, test and call).
fn temp_dir(name: &str) -> PathBuf {
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = CALLS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let dir = std::env::temp_dir().join(format!("oneocc-cli-{name}-{}-{n}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    dir
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn hand_values(kind: &str) -> Vec<Vec<f64>> {
    HAND_VALUES
        .lines()
        .filter(|l| l.starts_with(kind))
        .map(|l| {
            l.split_whitespace()
                .skip(1)
                .map(|t| t.parse().unwrap())
                .collect()
        })
        .collect()
}

#[test]
fn world2cam_and_cam2world_match_the_hand_values() {
    let cases = hand_values("world2cam");
    let input: String = cases
        .iter()
        .map(|v| format!("{} {} {}\n", v[0], v[1], v[2]))
        .collect();
    let out = oneocc(
        &["ocam", "world2cam", "--calib", FISHEYE],
        &format!("# comment\n\n{input}"),
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let lines: Vec<Vec<f64>> = String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| l.split_whitespace().map(|t| t.parse().unwrap()).collect())
        .collect();
    assert_eq!(lines.len(), cases.len());
    for (got, want) in lines.iter().zip(&cases) {
        assert!(
            (got[0] - want[3]).abs() < 1e-10 && (got[1] - want[4]).abs() < 1e-10,
            "{got:?} {want:?}"
        );
    }
    let cases = hand_values("cam2world");
    let input: String = cases
        .iter()
        .map(|v| format!("{} {}\n", v[0], v[1]))
        .collect();
    let out = oneocc(&["ocam", "cam2world", "--calib", FISHEYE], &input);
    assert!(out.status.success(), "{}", stderr(&out));
    for (line, want) in String::from_utf8(out.stdout).unwrap().lines().zip(&cases) {
        let got: Vec<f64> = line
            .split_whitespace()
            .map(|t| t.parse().unwrap())
            .collect();
        for k in 0..3 {
            assert!((got[k] - want[2 + k]).abs() < 1e-14, "{line} vs {want:?}");
        }
    }
}

#[test]
fn output_is_full_precision() {
    // Shortest round-trip formatting: the printed text parses back to the exact f64.
    let out = oneocc(&["ocam", "cam2world", "--calib", FISHEYE], "12.5 600.25\n");
    let text = String::from_utf8(out.stdout).unwrap();
    let model = ocam::OcamModel::load(FISHEYE).unwrap();
    let ray = model.cam2world(12.5, 600.25);
    assert_eq!(text.trim(), format!("{} {} {}", ray.x, ray.y, ray.z));
}

#[test]
fn a_bad_stdin_line_names_its_number() {
    let out = oneocc(
        &["ocam", "world2cam", "--calib", FISHEYE],
        "0 0 -1\n\n1 2\n3 4 5\n",
    );
    assert!(!out.status.success());
    assert_eq!(
        stderr(&out).trim(),
        "error: stdin line 3: expected 3 numbers, found 2"
    );
    let out = oneocc(&["ocam", "cam2world", "--calib", FISHEYE], "1 nan\n");
    assert_eq!(
        stderr(&out).trim(),
        "error: stdin line 1: \"nan\" is not a finite number"
    );
    let out = oneocc(
        &["ocam", "world2cam", "--exact", "--calib", FISHEYE],
        "0 0 1\n",
    );
    assert!(
        stderr(&out).contains("stdin line 1: the ray is outside"),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_bad_calibration_is_one_line_naming_file_and_line() {
    let dir = temp_dir("badcalib");
    let calib = dir.join("calib.txt");
    let text = std::fs::read_to_string(FISHEYE)
        .unwrap()
        .replace("1.001968 0.001400 0.000113", "1.0 2.0 0.5");
    std::fs::write(&calib, text).unwrap();
    let out = oneocc(
        &["ocam", "world2cam", "--calib", calib.to_str().unwrap()],
        "0 0 -1\n",
    );
    assert!(!out.status.success());
    let err = stderr(&out);
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("calib.txt: line 15: singular affine: c - d*e = 0"),
        "{err}"
    );
    let missing = oneocc(
        &["ocam", "cam2world", "--calib", "/nonexistent/calib.txt"],
        "",
    );
    assert!(
        stderr(&missing).starts_with("error: /nonexistent/calib.txt: "),
        "{}",
        stderr(&missing)
    );
}

#[test]
fn fit_invpol_writes_a_better_calibration() {
    let dir = temp_dir("fit");
    let out_path = dir.join("refit.txt");
    let out = oneocc(
        &[
            "ocam",
            "fit-invpol",
            "--calib",
            FISHEYE,
            "--degree",
            "16",
            "--out",
            out_path.to_str().unwrap(),
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let refit = ocam::OcamModel::load(&out_path).unwrap();
    assert_eq!(refit.invpol().len(), 17);
    assert!(refit.invpol_error_px() < 1e-3);
    assert!(stderr(&out).contains("max error"), "{}", stderr(&out));
}

fn file_count(dir: &Path) -> usize {
    std::fs::read_dir(dir).unwrap().count()
}

#[test]
fn unwarp_of_the_simulated_annulus_is_the_simulated_panorama() {
    let dir = temp_dir("unwarp");
    let d = dir.to_str().unwrap();
    let out = oneocc(
        &[
            "sim",
            "--out",
            d,
            "--preset",
            "quadocc",
            "--frames",
            "1",
            "--raw",
            "256",
            "--size",
            "360x60",
            "--lidar-points",
            "100",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let seq = dir.join("sequences/00");
    let er = dir.join("er.png");
    let (calib, raw) = (
        seq.join("calib_results.txt"),
        seq.join("images_raw/000000.png"),
    );
    // The simulator's annulus is 0.156 / 0.488 of the side (crates/sim, `quadocc_pal`).
    let args = [
        "unwarp",
        "--calib",
        calib.to_str().unwrap(),
        "--in",
        raw.to_str().unwrap(),
        "--out",
        er.to_str().unwrap(),
        "--width",
        "360",
        "--height",
        "60",
        "--annulus",
        "39.936,124.928",
    ];
    let out = oneocc(&args, "");
    assert!(out.status.success(), "{}", stderr(&out));
    let a = image::open(&er).unwrap().into_rgb8();
    let b = image::open(seq.join("images_unfold/000000.png"))
        .unwrap()
        .into_rgb8();
    assert_eq!(a.dimensions(), (360, 60));
    assert!(
        a == b,
        "unwarp of the simulated annulus differs from the simulator's unwrap"
    );
}

/// A tiny H3O sequence: `DIR/seq_0000/panorama_rgb/00000{0,1}.png`.
fn h3o_frames(dir: &Path) -> PathBuf {
    let out = oneocc(
        &[
            "sim",
            "--out",
            dir.to_str().unwrap(),
            "--preset",
            "h3o",
            "--frames",
            "2",
            "--size",
            "512x256",
            "--seed",
            "3",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    dir.join("seq_0000/panorama_rgb")
}

#[test]
fn predict_writes_volumes_and_pictures_for_a_frame_and_a_folder() {
    let dir = temp_dir("predict");
    let pano = h3o_frames(&dir);
    let one = dir.join("one.npy");
    let pic = dir.join("one.png");
    let frame = pano.join("000000.png");
    let out = oneocc(
        &[
            "predict",
            "--er",
            frame.to_str().unwrap(),
            "--out",
            one.to_str().unwrap(),
            "--png",
            pic.to_str().unwrap(),
            "--backend",
            "cpu",
            "--timings",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(
        stderr(&out).contains("resized to the config's 384x192"),
        "{}",
        stderr(&out)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    for stage in [
        "2D enc+dec",
        "Lift2Cart",
        "Cart2Polar",
        "3D decoder",
        "total",
    ] {
        assert!(stdout.contains(stage), "{stdout}");
    }
    let bytes = std::fs::read(&one).unwrap();
    let volume = voxel::npy::read_label_volume(&bytes).unwrap();
    assert_eq!(volume.dims(), [64, 64, 8]);
    assert!(volume.as_slice().iter().all(|&l| l < 11));
    let picture = image::open(&pic).unwrap().into_rgb8();
    assert!(picture.width() > picture.height());
    // The folder form gives the same volume for the same frame.
    let folder = dir.join("pred");
    let out = oneocc(
        &[
            "predict",
            "--er",
            pano.to_str().unwrap(),
            "--out",
            folder.to_str().unwrap(),
            "--backend",
            "cpu",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::read(folder.join("000000.npy")).unwrap(), bytes);
    assert!(folder.join("000001.npy").is_file());
}

#[test]
fn predict_refuses_bad_inputs_and_leaves_nothing() {
    let dir = temp_dir("predict-bad");
    let pano = h3o_frames(&dir).join("000000.png");
    let npy = dir.join("p.npy");
    let (p, n) = (pano.to_str().unwrap(), npy.to_str().unwrap());
    let net = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/net");
    let dual_cfg = format!("{net}/dual/config.json");
    let q0_w = format!("{net}/q0/weights.safetensors");
    let cases: [(Vec<&str>, &str); 4] = [
        (
            vec!["--er", FISHEYE],
            "fisheye_640x480.txt: not a readable image",
        ),
        (
            vec!["--er", p, "--weights", &q0_w],
            "weights were exported for config `golden-q0`",
        ),
        (
            vec!["--config", &dual_cfg, "--er", p, "--weights", &q0_w],
            "needs --raw and --calib",
        ),
        (vec!["--er", p, "--raw", p], "lifts no raw view"),
    ];
    for (args, message) in cases {
        let mut all = vec!["predict", "--out", n, "--backend", "cpu"];
        all.extend(args);
        let out = oneocc(&all, "");
        assert!(!out.status.success(), "{all:?} succeeded");
        let err = stderr(&out);
        assert!(err.contains(message), "{all:?}: {err}");
        let errors = err.lines().filter(|l| l.starts_with("error")).count();
        assert_eq!(errors, 1, "one error line: {err}");
        assert!(!npy.exists(), "{all:?} left {n}");
    }
}

#[test]
fn demo_simulates_predicts_and_scores_an_unseen_scene() {
    let dir = temp_dir("demo");
    let out = oneocc(
        &[
            "demo",
            "--out",
            dir.to_str().unwrap(),
            "--frames",
            "12",
            "--every",
            "5",
            "--backend",
            "cpu",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for word in [" P |", " R |", "mIoU |", "road", "3D decoder", "frames/s"] {
        assert!(stdout.contains(word), "{word}: {stdout}");
    }
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap();
    let frames = metrics["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 2, "{metrics}");
    // The shipped model on an unseen day scene (docs/results.md: Homo IoU 71.2).
    let iou = metrics["iou"].as_f64().unwrap();
    assert!(iou > 50.0 && iou <= 100.0, "{metrics}");
    for f in frames {
        let name = format!("{:06}", f.as_u64().unwrap());
        assert!(dir.join(format!("pictures/{name}.png")).is_file());
        assert!(dir.join(format!("pred/{name}.npy")).is_file());
        assert!(
            dir.join(format!("seq_0000/occupancy_gt/{name}.npy"))
                .is_file()
        );
    }
}

#[test]
fn failed_unwarp_leaves_no_output() {
    let dir = temp_dir("nopartial");
    let er = dir.join("er.png");
    let wrong_size = dir.join("small.png");
    image::RgbImage::new(8, 8).save(&wrong_size).unwrap();
    let before = file_count(&dir);
    let out = oneocc(
        &[
            "unwarp",
            "--calib",
            FISHEYE,
            "--in",
            wrong_size.to_str().unwrap(),
            "--out",
            er.to_str().unwrap(),
            "--width",
            "64",
            "--height",
            "32",
        ],
        "",
    );
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("small.png: image is 8x8 but the calibration"),
        "{}",
        stderr(&out)
    );
    assert_eq!(file_count(&dir), before);
    let out = oneocc(
        &[
            "unwarp",
            "--calib",
            FISHEYE,
            "--in",
            FISHEYE,
            "--out",
            er.to_str().unwrap(),
            "--width",
            "64",
            "--height",
            "32",
        ],
        "",
    );
    assert!(
        stderr(&out).contains("fisheye_640x480.txt: not a readable image"),
        "{}",
        stderr(&out)
    );
    // An output folder that does not exist: the error names the output file.
    let out = oneocc(
        &[
            "unwarp",
            "--calib",
            FISHEYE,
            "--in",
            dir.join("x.png").to_str().unwrap(),
            "--out",
            "/nonexistent/er.png",
            "--width",
            "64",
            "--height",
            "32",
        ],
        "",
    );
    assert!(!out.status.success());
    assert_eq!(file_count(&dir), before);
}

fn write_volume(path: &Path, dims: [usize; 3], data: Vec<u8>) {
    let v = voxel::LabelVolume::from_vec(dims, data).unwrap();
    std::fs::write(path, voxel::npy::write_label_volume(&v)).unwrap();
}

/// Runs a successful `oneocc eval --classes h3o` with `extra` flags; the JSON and stdout.
fn eval_json(dir: &Path, pred: &Path, gt: &Path, extra: &[&str]) -> (serde_json::Value, String) {
    let json = dir.join("m.json");
    let mut args = vec![
        "eval",
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
    ];
    args.extend(["--classes", "h3o", "--json", json.to_str().unwrap()]);
    args.extend(extra);
    let out = oneocc(&args, "");
    assert!(out.status.success(), "{}", stderr(&out));
    let doc = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    (doc, String::from_utf8_lossy(&out.stdout).into_owned())
}

#[test]
fn eval_scores_folders_and_writes_json() {
    let dir = temp_dir("eval");
    let (pred, gt) = (dir.join("pred"), dir.join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    // Frame a: perfect road (1) everywhere but one voxel predicted car (5) where gt is road.
    // Frame b: gt all ignored except one empty voxel that is predicted empty.
    let n = 64 * 64 * 8;
    let mut a_pred = vec![1u8; n];
    a_pred[0] = 5;
    write_volume(&pred.join("a.npy"), [64, 64, 8], a_pred);
    write_volume(&gt.join("a.npy"), [64, 64, 8], vec![1; n]);
    let mut b_gt = vec![255u8; n];
    b_gt[7] = 0;
    write_volume(&pred.join("b.npy"), [64, 64, 8], vec![0; n]);
    write_volume(&gt.join("b.npy"), [64, 64, 8], b_gt);
    let (doc, stdout) = eval_json(&dir, &pred, &gt, &[]);
    // The table: header P, R, IoU, the ten H3O classes, mIoU; row P = R = IoU = 100 (car
    // counts as occupied), car 0, absent classes "-", mIoU 50.
    let cells = |line: &str| -> Vec<String> {
        line.split('|')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .map(String::from)
            .collect()
    };
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(cells(lines[1])[..4], ["P", "R", "IoU", "road"], "{stdout}");
    assert_eq!(cells(lines[1]).last().map(String::as_str), Some("mIoU"));
    let row = cells(lines[3]);
    assert_eq!(row.len(), 14, "{stdout}");
    assert_eq!(row[..3], ["100.00", "100.00", "100.00"]);
    assert_eq!(
        (row[7].as_str(), row[4].as_str(), row[13].as_str()),
        ("0.00", "-", "50.00")
    );
    assert_eq!(doc["precision"], 100.0);
    assert_eq!(doc["iou"], 100.0);
    // Road: TP n-1, FN 1 -> IoU = (n-1)/n; car: TP 0, FP 1 -> 0; other classes undefined.
    let road = doc["per_class_iou"]["road"].as_f64().unwrap();
    assert!((road - 100.0 * (n - 1) as f64 / n as f64).abs() < 1e-9);
    assert_eq!(doc["per_class_iou"]["car"], 0.0);
    assert!(doc["per_class_iou"]["pole"].is_null());
    assert!((doc["miou"].as_f64().unwrap() - road / 2.0).abs() < 1e-9);
    assert_eq!(doc["frames"], 2);
    // The near range keeps only |x|, |y| <= 3.2 m: voxel 0 (a corner) drops out -> road 100.
    let (doc, _) = eval_json(&dir, &pred, &gt, &["--range", "near"]);
    assert_eq!(doc["per_class_iou"]["road"], 100.0);
}

#[test]
fn eval_names_the_missing_partner_and_bad_files() {
    let dir = temp_dir("eval-bad");
    let (pred, gt) = (dir.join("pred"), dir.join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    write_volume(&gt.join("000001.npy"), [64, 64, 8], vec![0; 64 * 64 * 8]);
    let json = dir.join("m.json");
    let args = [
        "eval",
        "--pred",
        pred.to_str().unwrap(),
        "--gt",
        gt.to_str().unwrap(),
        "--classes",
        "quadocc",
        "--json",
        json.to_str().unwrap(),
    ];
    let out = oneocc(&args, "");
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains("gt/000001.npy: no prediction for this ground truth"),
        "{}",
        stderr(&out)
    );
    write_volume(&pred.join("000001.npy"), [32, 32, 4], vec![0; 32 * 32 * 4]);
    let out = oneocc(&args, "");
    assert!(
        stderr(&out).contains("pred/000001.npy: volume is [32, 32, 4], the grid is [64, 64, 8]"),
        "{}",
        stderr(&out)
    );
    std::fs::write(
        pred.join("000001.npy"),
        b"\x93NUMPY\x01\x00\x40\x00{'descr': '|u1',",
    )
    .unwrap();
    let out = oneocc(&args, "");
    assert!(
        stderr(&out).contains("pred/000001.npy: file ends inside the .npy header"),
        "{}",
        stderr(&out)
    );
    // QuadOcc has 7 labels: a label 9 in a prediction is an error naming both files.
    let mut bad = vec![0u8; 64 * 64 * 8];
    bad[3] = 9;
    write_volume(&pred.join("000001.npy"), [64, 64, 8], bad);
    let out = oneocc(&args, "");
    assert!(
        stderr(&out).contains("prediction holds label 9"),
        "{}",
        stderr(&out)
    );
    assert!(!json.exists(), "no JSON after a failed evaluation");
}
