//! The `oneocc` binary as a user runs it: outputs, exit codes, one-line errors, no partial files.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

mod common;
use common::{entries, spawn_oneocc, temp_dir};

const FISHEYE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/ocam/fisheye_640x480.txt"
);
const HAND_VALUES: &str = include_str!("../../../tests/data/ocam/hand_values.txt");

fn oneocc(args: &[&str], stdin: &str) -> Output {
    spawn_oneocc(args, stdin, Stdio::piped())
        .wait_with_output()
        .unwrap()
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

/// `oneocc ocam world2cam` into a pipe whose reader has gone (`... | head -0`): killed quietly by
/// SIGPIPE (the shell's 141), nothing on stderr, no panic (exit 101).
#[cfg(unix)]
#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    use std::os::unix::process::ExitStatusExt;
    let mut child = Command::new(env!("CARGO_BIN_EXE_oneocc"))
        .args(["ocam", "world2cam", "--calib", FISHEYE])
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn oneocc");
    drop(child.stdout.take());
    let lines = "0.1 0.2 1.0\n".repeat(200_000);
    let _ = child.stdin.take().unwrap().write_all(lines.as_bytes());
    let out = child.wait_with_output().unwrap();
    const SIGPIPE: i32 = 13; // Linux and the BSDs
    assert_eq!(
        out.status.signal(),
        Some(SIGPIPE),
        "{:?} {}",
        out.status,
        stderr(&out)
    );
    assert!(out.stderr.is_empty(), "{}", stderr(&out));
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
    // `/dev/zero` used to grow to 4 GB: at most 1 MiB + 1 byte is read.
    let zero = oneocc(&["ocam", "cam2world", "--calib", "/dev/zero"], "");
    assert_eq!(zero.status.code(), Some(1));
    assert!(
        stderr(&zero)
            .trim_end()
            .ends_with("larger than the limit of 1048576 bytes for a calibration"),
        "{}",
        stderr(&zero)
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

/// `oneocc bench` on given weights (the shipped model's) and a real panorama: it says what it
/// timed and times it; weights exported for another config are refused, naming the file.
#[test]
fn bench_times_given_weights_on_a_given_panorama() {
    let dir = temp_dir("bench");
    let frame = h3o_frames(&dir).join("000000.png");
    let frame = frame.to_str().unwrap();
    let shipped = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/tiny/weights.safetensors"
    );
    let base = [
        "bench",
        "--config",
        "tiny",
        "--runs",
        "1",
        "--python",
        "none",
        "--backend",
        "cpu",
    ];
    let out = oneocc(
        &[&base[..], &["--weights", shipped, "--er", frame]].concat(),
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&format!("weights: {shipped}; ER input: {frame}")),
        "{text}"
    );
    assert!(text.contains("frames/s"), "{text}");
    let other = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/models/tiny-quadocc/weights.safetensors"
    );
    let out = oneocc(&[&base[..], &["--weights", other]].concat(), "");
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains(other) && err.contains("differs from `tiny`"),
        "{err}"
    );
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
            "--probs",
            "--frame-id",
            "base_link",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::read(folder.join("000000.npy")).unwrap(), bytes);
    assert!(folder.join("000001.npy").is_file());
    // Beside every volume: its grid as JSON, and with --probs the class probabilities whose
    // argmax it is.
    let sidecar: serde_json::Value =
        serde_json::from_slice(&std::fs::read(folder.join("000000.json")).unwrap()).unwrap();
    assert_eq!(sidecar["frame_id"], "base_link");
    assert_eq!(sidecar["dims"], serde_json::json!([64, 64, 8]));
    assert_eq!(sidecar["min"], serde_json::json!([-12.8, -12.8, -2.0]));
    assert_eq!(sidecar["voxel_size"], 0.4);
    assert_eq!(sidecar["classes"][0], "empty");
    assert_eq!(sidecar["classes"].as_array().unwrap().len(), 11);
    assert!(sidecar["source"].as_str().unwrap().ends_with("000000.png"));
    let probs = std::fs::read(folder.join("000000.probs.npy")).unwrap();
    let (header, data) = voxel::npy::parse(&probs).unwrap();
    assert_eq!(
        (header.descr.as_str(), &header.shape[..]),
        ("<f4", &[64, 64, 8, 11][..])
    );
    let p: Vec<f32> = data
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    for (v, &label) in p.chunks_exact(11).zip(volume.as_slice()) {
        assert!((v.iter().sum::<f32>() - 1.0).abs() < 1e-4);
        let best = (0..11).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
        assert!(
            v[best] - v[usize::from(label)] < 1e-6,
            "the label is the argmax"
        );
    }
    // eval reads the volumes only: the sidecars and probabilities beside them are skipped.
    let out = oneocc(
        &[
            "eval",
            "--pred",
            folder.to_str().unwrap(),
            "--gt",
            folder.to_str().unwrap(),
            "--classes",
            "h3o",
        ],
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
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
        (
            vec!["--model", "tiny", "--er", p, "--raw", p, "--calib", FISHEYE],
            "lifts no raw view",
        ),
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
fn a_predict_that_fails_midway_writes_nothing() {
    let dir = temp_dir("predict-atomic");
    let pano = h3o_frames(&dir);
    // A third frame whose header reads (so every input check passes) but whose pixels do
    // not: the failure comes after two frames were done.
    let bytes = std::fs::read(pano.join("000001.png")).unwrap();
    std::fs::write(pano.join("000002.png"), &bytes[..200]).unwrap();
    let folder = dir.join("out/pred");
    let before = entries(&dir);
    let out = predict(&[
        "--er",
        pano.to_str().unwrap(),
        "--out",
        folder.to_str().unwrap(),
        "--png",
        dir.join("out/pics").to_str().unwrap(),
    ]);
    let err = stderr(&out);
    assert!(!out.status.success(), "{err}");
    assert!(err.contains("000002.png"), "{err}");
    assert_eq!(entries(&dir), before, "the folders it made are gone too");
    // Into an existing folder: the old volume stays as it was.
    std::fs::create_dir_all(&folder).unwrap();
    std::fs::write(folder.join("000000.npy"), b"old").unwrap();
    let out = predict(&[
        "--er",
        pano.to_str().unwrap(),
        "--out",
        folder.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    assert_eq!(entries(&folder), ["000000.npy"]);
    assert_eq!(std::fs::read(folder.join("000000.npy")).unwrap(), b"old");
    // One frame whose picture cannot be written (a folder has its name): no volume either.
    let (one, pic) = (dir.join("one.npy"), dir.join("taken.png"));
    std::fs::create_dir_all(&pic).unwrap();
    let out = predict(&[
        "--er",
        pano.join("000000.png").to_str().unwrap(),
        "--out",
        one.to_str().unwrap(),
        "--png",
        pic.to_str().unwrap(),
    ]);
    let err = stderr(&out);
    assert!(!out.status.success() && err.contains("taken.png"), "{err}");
    assert!(!one.exists());
    let _ = std::fs::remove_dir_all(&dir);
}

/// One simulated QuadOcc frame with a `raw` x `raw` annulus: (the annulus, its calibration).
fn quadocc_frame(dir: &Path, raw: &str) -> (PathBuf, PathBuf) {
    let args = ["--preset", "quadocc", "--frames", "1", "--raw", raw];
    let mut all = vec!["sim", "--out", dir.to_str().unwrap()];
    all.extend(args);
    all.extend(["--size", "384x64", "--lidar-points", "100", "--seed", "5"]);
    let out = oneocc(&all, "");
    assert!(out.status.success(), "{}", stderr(&out));
    let seq = dir.join("sequences/00");
    (
        seq.join("images_raw/000000.png"),
        seq.join("calib_results.txt"),
    )
}

/// `oneocc predict ARGS --backend cpu`, which must succeed.
/// A model whose planned buffers exceed `--max-memory` is refused before anything is built or
/// written; the same frame under a fitting limit runs.
#[test]
fn predict_refuses_a_model_above_the_memory_limit_and_writes_nothing() {
    let dir = temp_dir("max-memory");
    let frames = h3o_frames(&dir);
    let frame = frames.join("000000.png");
    let out = dir.join("out.npy");
    let o = oneocc(
        &[
            "predict",
            "--backend",
            "cpu",
            "--er",
            frame.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--max-memory",
            "1M",
        ],
        "",
    );
    assert!(!o.status.success());
    let e = stderr(&o);
    assert_eq!(e.lines().count(), 1, "{e}");
    assert!(
        e.contains("config `tiny` needs") && e.contains("more than the memory limit of 1.0 MiB"),
        "{e}"
    );
    assert!(!out.exists(), "{}", out.display());
    let o = oneocc(
        &[
            "predict",
            "--max-memory",
            "many",
            "--er",
            "x.png",
            "--out",
            "y",
        ],
        "",
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("is not a size"), "{}", stderr(&o));
    predict_ok(&[
        "--er",
        frame.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--max-memory",
        "4G",
    ]);
    assert!(out.is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

fn predict_ok(args: &[&str]) -> Output {
    let out = predict(args);
    assert!(out.status.success(), "{args:?}: {}", stderr(&out));
    out
}

/// `oneocc predict --backend cpu ARGS`, whatever its outcome.
fn predict(args: &[&str]) -> Output {
    let mut all = vec!["predict", "--backend", "cpu"];
    all.extend(args);
    oneocc(&all, "")
}

/// `oneocc predict ARGS --backend cpu`, which must fail with one error line holding every
/// one of `messages`.
fn predict_fails(args: &[&str], messages: &[&str]) {
    let out = predict(args);
    assert!(!out.status.success(), "{args:?} succeeded");
    let err = stderr(&out);
    assert_eq!(err.lines().count(), 1, "one line: {err}");
    for m in messages {
        assert!(err.contains(m), "{args:?}: {m:?} not in {err}");
    }
}

fn read_npy(path: &Path) -> voxel::LabelVolume {
    voxel::npy::read_label_volume(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn predict_from_a_raw_annulus_feeds_the_pixels_unwarp_writes() {
    let dir = temp_dir("predict-raw");
    // A 320x320 annulus: the raw view is resized to the model's 256x256 with its calibration.
    let (raw, calib) = quadocc_frame(&dir, "320");
    let (r, c) = (raw.to_str().unwrap(), calib.to_str().unwrap());
    let path = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let (a, a_png) = (path("a.npy"), path("a.png"));
    let out = predict_ok(&["--raw", r, "--calib", c, "--out", &a, "--png", &a_png]);
    assert!(
        stderr(&out).contains("model tiny-quadocc"),
        "{}",
        stderr(&out)
    );
    let volume = read_npy(Path::new(&a));
    assert_eq!(volume.dims(), [64, 64, 8]);
    assert!(volume.as_slice().iter().all(|&l| l < 7));
    // The training side's strip: `oneocc unwarp` at the model's ER geometry.
    let unwarp = |out: &str, el_max: &str| {
        let args = ["unwarp", "--calib", c, "--in", r, "--out", out];
        let mut all = args.to_vec();
        all.extend(["--width", "384", "--height", "64", "--el-min", "-50"]);
        all.extend(["--el-max", el_max, "--mount", "up"]);
        let o = oneocc(&all, "");
        assert!(o.status.success(), "{}", stderr(&o));
    };
    let strip = path("strip.png");
    unwarp(&strip, "10");
    let (b, b_png) = (path("b.npy"), path("b.png"));
    predict_ok(&[
        "--er", &strip, "--raw", r, "--calib", c, "--out", &b, "--png", &b_png,
    ]);
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    // The picture shows the ER input under the voxels: the same pixels, byte for byte ...
    assert!(std::fs::read(&a_png).unwrap() == std::fs::read(&b_png).unwrap());
    // ... and a strip over another band is seen to differ.
    let other = path("other.png");
    unwarp(&other, "11");
    let c_png = path("c.png");
    predict_ok(&[
        "--er",
        &other,
        "--raw",
        r,
        "--calib",
        c,
        "--out",
        &path("c.npy"),
        "--png",
        &c_png,
    ]);
    assert!(std::fs::read(&a_png).unwrap() != std::fs::read(&c_png).unwrap());
    // A strip of another aspect is refused with the command that makes a fitting one.
    let narrow = dir.join("narrow.png");
    image::RgbImage::new(720, 100).save(&narrow).unwrap();
    let n = path("n.npy");
    let unwarp_line = "`oneocc unwarp --calib calib_results.txt --in RAW.png --out ER.png \
                       --width 384 --height 64 --el-min -50 --el-max 10 --mount up`";
    predict_fails(
        &[
            "--er",
            narrow.to_str().unwrap(),
            "--raw",
            r,
            "--calib",
            c,
            "--out",
            &n,
        ],
        &[
            "narrow.png: 720x100 (36:5) does not fit model `tiny-quadocc`",
            "384x64",
            unwarp_line,
        ],
    );
    assert!(!Path::new(&n).exists());
}

#[test]
fn predict_takes_a_real_ocamcalib_camera_in_png_or_jpeg() {
    let dir = temp_dir("predict-fisheye");
    let img = image::RgbImage::from_fn(640, 480, |x, y| image::Rgb([x as u8, y as u8, 90]));
    let (png, jpg) = (dir.join("fish.png"), dir.join("fish.jpg"));
    img.save(&png).unwrap();
    img.save(&jpg).unwrap();
    for input in [&png, &jpg] {
        let npy = dir.join("fish.npy");
        let args = ["--raw", input.to_str().unwrap(), "--calib", FISHEYE];
        predict_ok(&[&args[..], &["--out", npy.to_str().unwrap()]].concat());
        let volume = read_npy(&npy);
        assert_eq!(volume.dims(), [64, 64, 8]);
        assert!(volume.as_slice().iter().all(|&l| l < 7));
        std::fs::remove_file(&npy).unwrap();
    }
    // An image of another size than the calibration's is refused, and nothing written.
    let turned = dir.join("turned.png");
    image::RgbImage::new(480, 640).save(&turned).unwrap();
    let npy = dir.join("turned.npy");
    predict_fails(
        &[
            "--raw",
            turned.to_str().unwrap(),
            "--calib",
            FISHEYE,
            "--out",
            npy.to_str().unwrap(),
        ],
        &[
            "turned.png: image is 480x640 but the calibration",
            "fisheye_640x480.txt is for 640x480",
        ],
    );
    assert!(!npy.exists());
}

#[test]
fn er_images_of_another_aspect_are_refused_before_anything_is_written() {
    let dir = temp_dir("predict-aspect");
    let pano = image::open(h3o_frames(&dir).join("000000.png"))
        .unwrap()
        .into_rgb8();
    let folder = dir.join("frames");
    std::fs::create_dir_all(&folder).unwrap();
    pano.save(folder.join("a.png")).unwrap();
    pano.save(folder.join("b.jpg")).unwrap();
    // Sorted last, so that writing as it goes would already have written a.npy and b.npy.
    let strip = folder.join("zz.png");
    image::RgbImage::new(1440, 240).save(&strip).unwrap();
    let out = dir.join("pred");
    let full_sphere = "it takes a full-sphere equirectangular panorama";
    let messages = [
        "zz.png: 1440x240 (6:1) does not fit model `tiny`",
        full_sphere,
        "384x192, 2:1",
    ];
    predict_fails(
        &[
            "--er",
            folder.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ],
        &messages,
    );
    assert!(!out.exists(), "a refused folder leaves no output folder");
    let one = dir.join("zz.npy");
    predict_fails(
        &[
            "--er",
            strip.to_str().unwrap(),
            "--out",
            one.to_str().unwrap(),
        ],
        &messages,
    );
    assert!(!one.exists());
    // Without it the folder runs, JPEG included; 512x256 is 2:1, so it is resized.
    std::fs::remove_file(&strip).unwrap();
    predict_ok(&[
        "--er",
        folder.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    for name in ["a.npy", "b.npy"] {
        assert_eq!(read_npy(&out.join(name)).dims(), [64, 64, 8]);
    }
}

#[test]
fn demo_quadocc_scores_the_lidar_ground_truth_through_predict_and_gt() {
    let dir = temp_dir("demo-quadocc");
    let d = dir.to_str().unwrap();
    let args = ["demo", "--preset", "quadocc", "--out", d, "--frames", "12"];
    let out = oneocc(
        &[&args[..], &["--every", "5", "--backend", "cpu"]].concat(),
        "",
    );
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    for word in [
        " IoU |",
        "vehicle",
        "terrain",
        "mIoU |",
        "3D decoder",
        "frames/s",
    ] {
        assert!(stdout.contains(word), "{word}: {stdout}");
    }
    let metrics: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("metrics.json")).unwrap()).unwrap();
    let frames: Vec<String> = metrics["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| format!("{:06}", f.as_u64().unwrap()))
        .collect();
    assert_eq!(frames.len(), 2, "{metrics}");
    let seq = dir.join("sequences/00");
    // The ground truth is `oneocc gt quadocc`'s, the prediction `oneocc predict --raw`'s.
    let gt = oneocc(
        &[
            "gt",
            "quadocc",
            "--data",
            seq.to_str().unwrap(),
            "--tag",
            "_cli",
        ],
        "",
    );
    assert!(gt.status.success(), "{}", stderr(&gt));
    let calib = seq.join("calib_results.txt");
    for f in &frames {
        assert!(dir.join(format!("pictures/{f}.png")).is_file());
        let labels = std::fs::read(seq.join(format!("labels/{f}.npy"))).unwrap();
        assert!(labels == std::fs::read(seq.join(format!("labels_cli/{f}.npy"))).unwrap());
        let volume = voxel::npy::read_label_volume(&labels).unwrap();
        assert!(
            volume.as_slice().contains(&3),
            "road in the LiDAR ground truth"
        );
        let raw = seq.join(format!("images_raw/{f}.png"));
        let npy = dir.join("predicted.npy");
        let r = raw.to_str().unwrap();
        predict_ok(&[
            "--raw",
            r,
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            npy.to_str().unwrap(),
        ]);
        let want = std::fs::read(dir.join(format!("pred/{f}.npy"))).unwrap();
        assert!(std::fs::read(&npy).unwrap() == want, "frame {f}");
    }
    // The printed metrics are `oneocc eval`'s over the written volumes.
    let json = dir.join("eval.json");
    let pred = dir.join("pred");
    let eval = oneocc(
        &[
            "eval",
            "--pred",
            pred.to_str().unwrap(),
            "--gt",
            seq.join("labels").to_str().unwrap(),
            "--classes",
            "quadocc",
            "--json",
            json.to_str().unwrap(),
        ],
        "",
    );
    assert!(eval.status.success(), "{}", stderr(&eval));
    let doc: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    for key in ["precision", "recall", "iou"] {
        assert!(metrics[key].is_f64(), "{key}: {metrics}");
        assert_eq!(metrics[key], doc[key], "{key}");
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
    // MonoScene's mIoU (absent classes 0) beside the present-classes mean, in both outputs.
    let (miou, present) = (&metrics["miou"], &metrics["miou_present"]);
    assert!(
        miou.as_f64().unwrap() <= present.as_f64().unwrap(),
        "{metrics}"
    );
    assert!(metrics["absent_classes"].is_array() && stdout.contains("mIoU present |"));
    for f in frames {
        let name = format!("{:06}", f.as_u64().unwrap());
        assert!(dir.join(format!("pictures/{name}.png")).is_file());
        assert!(dir.join(format!("pred/{name}.npy")).is_file());
        let sidecar: serde_json::Value =
            serde_json::from_slice(&std::fs::read(dir.join(format!("pred/{name}.json"))).unwrap())
                .unwrap();
        assert_eq!(sidecar["dims"], serde_json::json!([64, 64, 8]));
        assert!(
            sidecar["source"]
                .as_str()
                .unwrap()
                .ends_with(&format!("{name}.png"))
        );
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
    // The table: header P, R, IoU, the ten H3O classes, mIoU, mIoU present; row P = R = IoU =
    // 100 (car counts as occupied), car 0, absent classes "0.00*", mIoU (MonoScene's, over all
    // ten classes) 10, mIoU present 50; a line under the table explains the star.
    let cells = |line: &str| -> Vec<String> {
        line.split('|')
            .map(str::trim)
            .filter(|c| !c.is_empty())
            .map(String::from)
            .collect()
    };
    let lines: Vec<&str> = stdout.lines().collect();
    assert_eq!(cells(lines[1])[..4], ["P", "R", "IoU", "road"], "{stdout}");
    assert_eq!(cells(lines[1])[12..], ["pole", "mIoU", "mIoU present"]);
    let row = cells(lines[3]);
    assert_eq!(row.len(), 15, "{stdout}");
    assert_eq!(row[..3], ["100.00", "100.00", "100.00"]);
    assert_eq!(
        (row[3].as_str(), row[7].as_str(), row[4].as_str()),
        ("100.00", "0.00", "0.00*")
    );
    assert_eq!((row[13].as_str(), row[14].as_str()), ("10.00", "50.00"));
    assert!(
        lines[4].starts_with("* absent from both prediction and ground truth: 0")
            && lines[4].contains("all 10 classes")
            && lines[4].contains("other 2"),
        "{stdout}"
    );
    assert_eq!(doc["precision"], 100.0);
    assert_eq!(doc["iou"], 100.0);
    // Road: TP n-1, FN 1 -> IoU = (n-1)/(n+1e-5); car: TP 0, FP 1 -> 0; the other eight
    // classes are absent: 0 (numeric, as MonoScene), listed in `absent_classes`.
    let road = doc["per_class_iou"]["road"].as_f64().unwrap();
    assert!((road - 100.0 * (n - 1) as f64 / (n as f64 + 1e-5)).abs() < 1e-9);
    assert_eq!(doc["per_class_iou"]["car"], 0.0);
    assert_eq!(doc["per_class_iou"]["pole"], 0.0);
    let absent: Vec<&str> = doc["absent_classes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(absent.len(), 8);
    assert!(absent.contains(&"pole") && !absent.contains(&"car") && !absent.contains(&"road"));
    assert!((doc["miou"].as_f64().unwrap() - road / 10.0).abs() < 1e-9);
    assert!((doc["miou_present"].as_f64().unwrap() - road / 2.0).abs() < 1e-9);
    assert_eq!(doc["frames"], 2);
    // The near range keeps only |x|, |y| <= 3.2 m: voxel 0 (a corner) drops out -> road 100.
    let (doc, _) = eval_json(&dir, &pred, &gt, &["--range", "near"]);
    let road = doc["per_class_iou"]["road"].as_f64().unwrap();
    assert!(road < 100.0 && road > 100.0 - 1e-6, "{doc}");
}

/// `oneocc eval` on the frames of `tests/data/voxel` (5 frames of 8x8x4 with 255 voxels and
/// classes 9, 10 absent) equals the golden written by the NumPy transcription of MonoScene's
/// sscMetrics (`tests/data/voxel/sscmetrics.py`) to 1e-9 points (the target is 1e-3).
#[test]
fn eval_equals_monoscene_sscmetrics() {
    let dir = temp_dir("eval-ssc");
    let (pred, gt) = (dir.join("pred"), dir.join("gt"));
    std::fs::create_dir_all(&pred).unwrap();
    std::fs::create_dir_all(&gt).unwrap();
    let stacked = |bytes: &[u8]| {
        let (header, data) = voxel::npy::parse(bytes).unwrap();
        assert_eq!(header.shape, [5, 8, 8, 4]);
        data.to_vec()
    };
    let p = stacked(include_bytes!("../../../tests/data/voxel/metrics_pred.npy"));
    let g = stacked(include_bytes!("../../../tests/data/voxel/metrics_gt.npy"));
    for f in 0..5 {
        let r = f * 256..(f + 1) * 256;
        let name = format!("{f:06}.npy");
        write_volume(&pred.join(&name), [8, 8, 4], p[r.clone()].to_vec());
        write_volume(&gt.join(&name), [8, 8, 4], g[r].to_vec());
    }
    let grid = ["--grid", "8x8x4", "--bounds", "0,0,0,3.2,3.2,1.6"];
    let (doc, stdout) = eval_json(&dir, &pred, &gt, &grid);
    let names = &voxel::H3O.names;
    let close = |key: &serde_json::Value, v: f64| (key.as_f64().unwrap() - v).abs() < 1e-9;
    let mut absent = vec![];
    for line in include_str!("../../../tests/data/voxel/metrics_expected.txt")
        .lines()
        .filter(|l| !l.starts_with('#'))
    {
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts[..] {
            [
                key @ ("precision" | "recall" | "iou" | "miou" | "miou_present"),
                v,
            ] => {
                assert!(close(&doc[key], v.parse().unwrap()), "{line}: {doc}")
            }
            ["class", c, v] => {
                let name = names[c.parse::<usize>().unwrap()];
                assert!(
                    close(&doc["per_class_iou"][name], v.parse().unwrap()),
                    "{line}: {doc}"
                );
            }
            ["absent", ..] => {
                absent = parts[1..]
                    .iter()
                    .map(|c| names[c.parse::<usize>().unwrap()])
                    .collect()
            }
            _ => panic!("unexpected fixture line {line}"),
        }
    }
    assert_eq!(absent, ["person", "pole"]);
    assert_eq!(doc["absent_classes"], serde_json::json!(absent));
    // The table shows the same mIoU, rounded, beside the present-classes mean.
    let row: Vec<&str> = stdout
        .lines()
        .nth(3)
        .unwrap()
        .split('|')
        .map(str::trim)
        .collect();
    let n = row.len();
    let fmt = |key: &str| format!("{:.2}", doc[key].as_f64().unwrap());
    assert_eq!(
        row[n - 3..n - 1],
        [fmt("miou"), fmt("miou_present")],
        "{stdout}"
    );
    assert_eq!(row[n - 5..n - 3], ["0.00*", "0.00*"], "{stdout}");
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

/// The value of the `--timings` line starting with `label` (its last number).
fn timing(stdout: &str, label: &str) -> f64 {
    let line = stdout
        .lines()
        .find(|l| l.trim_start().starts_with(label))
        .unwrap_or_else(|| panic!("no {label:?} in {stdout}"));
    line.split_whitespace().last().unwrap().parse().unwrap()
}

#[test]
fn predict_fov_shows_the_network_only_the_forward_crop() {
    let dir = temp_dir("predict-fov");
    let frame = h3o_frames(&dir).join("000000.png");
    let (f, full, crop) = (
        frame.to_str().unwrap(),
        dir.join("full.npy"),
        dir.join("crop.npy"),
    );
    let base = predict_ok(&["--er", f, "--out", full.to_str().unwrap(), "--timings"]);
    let out = predict_ok(&[
        "--er",
        f,
        "--out",
        crop.to_str().unwrap(),
        "--fov",
        "90",
        "--timings",
    ]);
    // 90 of 360 degrees of the 384 columns, centred on forward (column 192).
    assert!(
        stderr(&out).contains("the network sees ER columns 144..240 of 384"),
        "{}",
        stderr(&out)
    );
    let (a, b) = (
        String::from_utf8_lossy(&base.stdout),
        String::from_utf8_lossy(&out.stdout),
    );
    // The 2D encoder's buffers scale with the columns it sees; the 3D ones do not.
    let (enc_full, enc_crop) = (
        timing(&a, "written by 2D enc+dec"),
        timing(&b, "written by 2D enc+dec"),
    );
    assert!(
        (enc_crop / enc_full - 0.25).abs() < 0.02,
        "{enc_crop} vs {enc_full}"
    );
    assert_eq!(
        timing(&a, "written by 3D decoder"),
        timing(&b, "written by 3D decoder")
    );
    let peak = b
        .lines()
        .find(|l| l.starts_with("peak resident memory (process):"))
        .unwrap_or_else(|| panic!("{b}"));
    let mib: f64 = peak
        .split_whitespace()
        .rev()
        .nth(1)
        .unwrap()
        .parse()
        .unwrap();
    assert!(mib > enc_crop, "{peak}");
    assert_eq!(read_npy(&crop).dims(), [64, 64, 8]);
    // Crops that are not whole, forward-centred sets of columns, and raw views, are refused.
    let bad = dir.join("bad.npy");
    let b_ = bad.to_str().unwrap();
    predict_fails(
        &["--er", f, "--out", b_, "--fov", "100"],
        &["--fov 100", "not a whole number of columns"],
    );
    predict_fails(
        &["--er", f, "--out", b_, "--fov", "22.5"],
        &["not a multiple of 16"],
    );
    let (annulus, calib) = quadocc_frame(&dir.join("q"), "256");
    predict_fails(
        &[
            "--raw",
            annulus.to_str().unwrap(),
            "--calib",
            calib.to_str().unwrap(),
            "--out",
            b_,
            "--fov",
            "90",
        ],
        &["--fov crops an ER panorama", "lifts the raw view"],
    );
    assert!(!bad.exists());
}

#[test]
fn predict_temporal_averages_the_posed_probabilities_of_a_window() {
    let dir = temp_dir("predict-temporal");
    let pano = h3o_frames(&dir);
    let p = pano.to_str().unwrap();
    let labels = |sub: &str, extra: &[&str]| -> [voxel::LabelVolume; 2] {
        let out = dir.join(sub);
        let mut args = vec!["--er", p, "--out", out.to_str().unwrap()];
        args.extend(extra);
        predict_ok(&args);
        ["000000.npy", "000001.npy"].map(|n| read_npy(&out.join(n)))
    };
    let plain = labels("plain", &[]);
    assert_eq!(labels("k1", &["--temporal", "1"]), plain);
    // Two poses 100 m apart: no voxel of frame 1 lies in frame 0's grid.
    let far = dir.join("far.txt");
    std::fs::write(
        &far,
        "# frame T_world_grid\n000000 1 0 0 0 0 1 0 0 0 0 1 0\n000001 1 0 0 100 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let apart = labels(
        "far",
        &["--temporal", "2", "--poses", far.to_str().unwrap()],
    );
    assert_eq!(apart, plain);
    // One pose for both: frame 1 averages the two frames voxel by voxel. Where both frames
    // predict one class, so does the average; elsewhere the past frame shows.
    let same = dir.join("same.txt");
    std::fs::write(
        &same,
        "000000 1 0 0 0 0 1 0 0 0 0 1 0\n000001 1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let avg = labels(
        "same",
        &["--temporal", "3", "--poses", same.to_str().unwrap()],
    );
    assert_eq!(avg[0], plain[0], "the first frame has no past");
    let (a, b, t) = (plain[0].as_slice(), plain[1].as_slice(), avg[1].as_slice());
    let mut changed = 0;
    for n in 0..t.len() {
        if a[n] == b[n] {
            assert_eq!(t[n], a[n], "voxel {n}");
        } else if t[n] != b[n] {
            changed += 1;
        }
    }
    assert!(changed > 0, "the past frame changed no voxel");
    // The H3O layout's ground_truth/ beside the folder is the default pose source.
    let out = predict_ok(&[
        "--er",
        p,
        "--out",
        dir.join("gt").to_str().unwrap(),
        "--temporal",
        "2",
        "--timings",
    ]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("temporal K=2"));
    // A single frame, or a folder without poses, is refused.
    let one = pano.join("000000.png");
    predict_fails(
        &[
            "--er",
            one.to_str().unwrap(),
            "--out",
            dir.join("x.npy").to_str().unwrap(),
            "--temporal",
            "3",
        ],
        &["pass a folder of frames"],
    );
    let lone = dir.join("lone/panorama_rgb");
    std::fs::create_dir_all(&lone).unwrap();
    std::fs::copy(&one, lone.join("000000.png")).unwrap();
    predict_fails(
        &[
            "--er",
            lone.to_str().unwrap(),
            "--out",
            dir.join("y").to_str().unwrap(),
            "--temporal",
            "3",
        ],
        &["poses.txt", "ground_truth", "--poses"],
    );
}

/// Sizes that parse but are absurd (the hostile-input survey: each used to allocate gigabytes,
/// abort, or loop for hours): exit 1 at once, one line naming the flag, the value and the
/// limit, and no output folder or file created.
#[test]
fn absurd_sizes_on_the_command_line_are_refused_before_anything_is_written() {
    let dir = temp_dir("absurd");
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let sim = |extra: &[&'static str]| {
        let mut a = vec!["sim", "--out", o, "--preset", "h3o"];
        a.extend_from_slice(extra);
        a
    };
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            sim(&["--size", "100000x100000"]),
            "error: --size width 100000 exceeds the limit 16384",
        ),
        (
            sim(&["--raw", "100000"]),
            "error: --raw 100000 exceeds the limit 16384",
        ),
        (
            sim(&["--lidar-points", "1000000000000"]),
            "error: --lidar-points 1000000000000 exceeds the limit 10000000",
        ),
        (
            sim(&["--frames", "1000000000"]),
            "error: --frames 1000000000 exceeds the limit 100000",
        ),
        (
            sim(&["--tick-rate", "1e-300"]),
            "error: --tick-rate 1e-300 is outside [0.1, 1000] Hz",
        ),
        (
            sim(&["--sequences", "4294967296", "--frames", "4294967296"]),
            "error: --frames 4294967296 exceeds the limit 100000",
        ),
        (
            sim(&["--sequences", "5000", "--frames", "5000"]),
            "error: --sequences x --frames 25000000 exceeds the limit 1000000",
        ),
        (
            vec!["demo", "--out", o, "--frames", "1000000000"],
            "error: --frames 1000000000 exceeds the limit 100000",
        ),
        (
            vec![
                "unwarp", "--calib", FISHEYE, "--in", "x.png", "--out", o, "--width", "100000",
                "--height", "100000",
            ],
            "error: --width 100000 exceeds the limit 16384",
        ),
        (
            vec![
                "eval",
                "--pred",
                o,
                "--gt",
                o,
                "--classes",
                "h3o",
                "--grid",
                "100000x100000x1000",
                "--bounds",
                "0,0,0,1000,1000,10",
            ],
            "error: bad --bounds [0.0, 0.0, 0.0, 1000.0, 1000.0, 10.0]: the grid holds 1.000e13 \
             voxels, above the limit 67108864",
        ),
    ];
    for (args, want) in cases {
        let r = oneocc(&args, "");
        let err = stderr(&r);
        assert_eq!(r.status.code(), Some(1), "{args:?}: {err}");
        assert_eq!(err.trim_end(), want, "{args:?}");
        assert!(!out.exists(), "{args:?} created {}", out.display());
    }
}

/// A `sequence_meta.json` whose grid is absurd (`voxel: 1e-6`, 2e21 voxels) is one error naming
/// the file; it used to panic in a `gt h3o` worker thread. No ground truth is written.
#[test]
fn an_absurd_dataset_grid_is_refused_naming_the_file() {
    let dir = temp_dir("absurd-meta");
    let d = dir.to_str().unwrap();
    let sim = oneocc(
        &[
            "sim", "--out", d, "--preset", "h3o", "--frames", "2", "--size", "64x32",
        ],
        "",
    );
    assert!(sim.status.success(), "{}", stderr(&sim));
    let meta = dir.join("seq_0000/sequence_meta.json");
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
    v["grid"]["voxel"] = 1e-6.into();
    std::fs::write(&meta, v.to_string()).unwrap();
    let r = oneocc(&["gt", "h3o", "--data", d], "");
    assert_eq!(r.status.code(), Some(1), "{}", stderr(&r));
    assert_eq!(
        stderr(&r).trim_end(),
        format!(
            "error: {}: bad grid: the grid holds 2.097e21 voxels, above the limit 67108864",
            meta.display()
        )
    );
    assert!(!dir.join("seq_0000/occupancy_gt").exists());
}

/// Meaning, not only syntax: a pixel with no finite ray (`1e154 1e154` used to print
/// `NaN NaN NaN`) and a point whose norm overflows (it used to map to the centre) are errors
/// naming the stdin line, and a NaN or out-of-range `gt quadocc` threshold is refused; exit 1.
#[test]
fn non_finite_geometry_on_stdin_is_an_error() {
    let ray = oneocc(
        &["ocam", "cam2world", "--calib", FISHEYE],
        "240 320\n1e154 1e154\n",
    );
    assert_eq!(ray.status.code(), Some(1));
    assert_eq!(
        stderr(&ray).trim_end(),
        "error: stdin line 2: pixel (1e154, 1e154) gives no finite ray"
    );
    for (flag, value, shown) in [
        ("--conf-threshold", "nan", "NaN"),
        ("--agreement-threshold", "1.5", "1.5"),
    ] {
        let r = oneocc(
            &["gt", "quadocc", "--data", "/nonexistent", flag, value],
            "",
        );
        assert_eq!(r.status.code(), Some(1));
        assert_eq!(
            stderr(&r).trim_end(),
            format!("error: {flag} {shown} is not in [0, 1]")
        );
    }
    let far = oneocc(
        &["ocam", "world2cam", "--calib", FISHEYE],
        "1e200 1e200 1e200\n",
    );
    assert_eq!(far.status.code(), Some(1));
    assert_eq!(
        stderr(&far).trim_end(),
        "error: stdin line 1: the point's norm overflows (|p|^2 is not finite)"
    );
}

/// Degenerate rigs are refused naming the file: a zero rotation in `T_cam_lidar` (accepted
/// before, every point then projected to one pixel) and `tick_rate_hz: 0` in
/// `sequence_meta.json`; no labels are written.
#[test]
fn degenerate_poses_and_tick_rates_are_refused() {
    for (file, edit, want) in [
        (
            "lidar_to_camera.json",
            "rotation",
            "T_cam_lidar is not a rigid transform (its 3x3 block is not orthonormal with det +1)",
        ),
        (
            "sequence_meta.json",
            "tick",
            "tick_rate_hz 0 must be positive",
        ),
        (
            "poses.txt",
            "scale",
            "line 3: the pose is not a rigid transform (its 3x3 block is not orthonormal with det +1)",
        ),
    ] {
        let dir = temp_dir("degenerate");
        let d = dir.to_str().unwrap();
        let sim = oneocc(
            &[
                "sim",
                "--out",
                d,
                "--preset",
                "quadocc",
                "--frames",
                "2",
                "--raw",
                "256",
                "--lidar-points",
                "2000",
            ],
            "",
        );
        assert!(sim.status.success(), "{}", stderr(&sim));
        let path = dir.join("sequences/00").join(file);
        if edit == "scale" {
            let text = std::fs::read_to_string(&path).unwrap();
            let scaled: Vec<String> = text
                .lines()
                .map(|l| match l.strip_prefix("000001 ") {
                    Some(_) => "000001 2 0 0 0 0 2 0 0 0 0 2 0".to_string(),
                    None => l.to_string(),
                })
                .collect();
            std::fs::write(&path, scaled.join("\n") + "\n").unwrap();
        }
        let mut v: serde_json::Value = match edit {
            "scale" => serde_json::Value::Null,
            _ => serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap(),
        };
        if edit == "rotation" {
            for r in 0..3 {
                for c in 0..3 {
                    v["T_cam_lidar"][r][c] = 0.0.into();
                }
            }
        } else if edit == "tick" {
            v["tick_rate_hz"] = 0.into();
        }
        if !v.is_null() {
            std::fs::write(&path, v.to_string()).unwrap();
        }
        let r = oneocc(&["gt", "quadocc", "--data", d], "");
        assert_eq!(r.status.code(), Some(1), "{}", stderr(&r));
        assert_eq!(
            stderr(&r).trim_end(),
            format!("error: {}: {want}", path.display())
        );
        assert!(!dir.join("sequences/00/labels").exists());
    }
}

/// Config files whose sizes parse but are absurd (each one of the reported aborts or panics:
/// 4 GB of repeats, a capacity overflow from the kernel, 2e21 voxels) are one error line
/// naming the file and the field through `tables` and `predict --config`; nothing is written.
#[test]
fn absurd_configs_are_refused_naming_the_file_and_the_field() {
    let dir = temp_dir("absurd-config");
    let tiny = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/data/net/tiny/config.json"
    ))
    .unwrap();
    let base: serde_json::Value = serde_json::from_str(&tiny).unwrap();
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit, &str); 6] = [
        (
            "repeats",
            |v| v["encoder"]["stages"][0]["repeats"] = 1_000_000_000.into(),
            "repeats = 1000000000 exceeds the limit",
        ),
        (
            "kernel",
            |v| v["encoder"]["stages"][0]["kernel"] = 999_999_999.into(),
            "kernel = 999999999 exceeds the limit",
        ),
        (
            "se",
            |v| v["encoder"]["se_ratio"] = 1e300.into(),
            "se_ratio",
        ),
        (
            "voxel",
            |v| v["grid"]["voxel"] = 1e-6.into(),
            "voxels, above the limit",
        ),
        (
            "rho",
            |v| v["polar"]["rho_bins"] = 1_000_000_000.into(),
            "exceeds the limit",
        ),
        (
            "bounds",
            |v| {
                for axis in 0..2 {
                    v["grid"]["min"][axis] = (-20000.0).into();
                    v["grid"]["max"][axis] = 20000.0.into();
                }
            },
            "above the limit",
        ),
    ];
    for (name, edit, want) in cases {
        let mut v = base.clone();
        edit(&mut v);
        let config = dir.join(format!("{name}.json"));
        std::fs::write(&config, v.to_string()).unwrap();
        let (c, out) = (config.to_str().unwrap(), dir.join(format!("{name}.out")));
        let o = out.to_str().unwrap();
        for args in [
            vec!["tables", "--config", c, "--out", o],
            vec!["predict", "--config", c, "--er", FISHEYE, "--out", o],
        ] {
            let r = oneocc(&args, "");
            let err = stderr(&r);
            assert_eq!(r.status.code(), Some(1), "{args:?}: {err}");
            assert_eq!(err.lines().count(), 1, "{args:?}: {err}");
            assert!(
                err.contains(&format!("{name}.json")) && err.contains(want),
                "{args:?}: {err}"
            );
            assert!(!out.exists(), "{args:?} wrote {o}");
        }
    }
    assert_eq!(file_count(&dir), 6, "only the six configs");
}

#[test]
fn the_library_predictor_gives_the_volumes_and_probabilities_predict_writes() {
    // The library entry point and the command run the same model on the same pixels: a PAL
    // frame with its calibration (the ER strip computed), and an ER panorama.
    let dir = temp_dir("library");
    let (raw, calib) = quadocc_frame(&dir.join("q"), "256");
    let out = dir.join("q.npy");
    predict_ok(&[
        "--raw",
        raw.to_str().unwrap(),
        "--calib",
        calib.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--probs",
    ]);
    let mut pal =
        oneocc::Predictor::new("tiny-quadocc", oneocc::Backend::Cpu, Some(&calib), None).unwrap();
    let frame = image::open(&raw).unwrap().into_rgb8();
    let got = pal.predict_raw(&frame, "frame", true).unwrap();
    assert_eq!(got.labels, read_npy(&out));
    let probs = std::fs::read(dir.join("q.probs.npy")).unwrap();
    let want = voxel::npy::write_f32(&[64, 64, 8, 7], got.probabilities.as_ref().unwrap());
    assert_eq!(want.unwrap(), probs);
    // Its grid is the sidecar's.
    let sidecar: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("q.json")).unwrap()).unwrap();
    assert_eq!(
        pal.grid().sidecar(sidecar["source"].as_str(), None),
        sidecar
    );
    // An ER model refuses raw frames without a calibration, a PAL model ER panoramas.
    let err = pal.predict_er(&frame, "frame.png", false).unwrap_err();
    assert!(err.to_string().contains("predict_raw"), "{err}");
    let pano = h3o_frames(&dir.join("h")).join("000000.png");
    let one = dir.join("h.npy");
    predict_ok(&[
        "--er",
        pano.to_str().unwrap(),
        "--out",
        one.to_str().unwrap(),
    ]);
    let mut er = oneocc::Predictor::new("tiny", oneocc::Backend::Cpu, None, None).unwrap();
    let image = image::open(&pano).unwrap().into_rgb8();
    assert_eq!(
        er.predict_er(&image, "p", false).unwrap().labels,
        read_npy(&one)
    );
    let err = er.predict_raw(&image, "p", false).unwrap_err();
    assert!(err.to_string().contains("without a calibration"), "{err}");
}

const BAG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/mcap/h3o_frames.mcap"
);

/// The messages of `topic` in the MCAP file `path`: (schema name, log time, data).
fn bag_messages(path: &Path, topic: &str) -> Vec<(String, u64, Vec<u8>)> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == topic)
        .map(|m| {
            let schema = m.channel.schema.as_ref().unwrap().name.clone();
            (schema, m.log_time, m.data.into_owned())
        })
        .collect()
}

#[test]
fn a_ros2_bag_from_another_writer_runs_through_the_model() {
    // tests/data/mcap/h3o_frames.mcap was written by Foxglove's Python mcap-ros2 writer
    // (zstd chunks): two CompressedImage PNGs and the first frame again as a bgr8 Image.
    let dir = temp_dir("mcap");
    let out = dir.join("out.mcap");
    let run = |topic: &str, out: &Path| {
        predict_ok(&[
            "--mcap",
            BAG,
            "--topic",
            topic,
            "--out",
            out.to_str().unwrap(),
            "--frame-id",
            "base_link",
        ])
    };
    run("/camera/image/compressed", &out);
    let clouds = bag_messages(&out, "/oneocc/occupancy");
    let pictures = bag_messages(&out, "/oneocc/picture");
    assert_eq!((clouds.len(), pictures.len()), (2, 2));
    let mut er = oneocc::Predictor::new("tiny", oneocc::Backend::Cpu, None, None).unwrap();
    er.set_frame_id("base_link");
    for (i, (schema, log_time, data)) in clouds.iter().enumerate() {
        assert_eq!(schema, "sensor_msgs/msg/PointCloud2");
        assert_eq!(
            *log_time,
            (1_700_000_000 + i as u64) * 1_000_000_000 + 250_000_000
        );
        let (header, points) = oneocc::ros::decode_point_cloud(data).unwrap();
        assert_eq!(
            (header.sec, header.nanosec),
            (1_700_000_000 + i as i32, 250_000_000)
        );
        assert_eq!(header.frame_id, "base_link");
        // The cloud is exactly the occupied voxels the library predicts for the same frame.
        let frame = dir.join(format!("f{i}.png"));
        std::fs::copy(
            Path::new(BAG).with_file_name(format!("frame{i}.png")),
            &frame,
        )
        .unwrap();
        let image = image::open(&frame).unwrap().into_rgb8();
        let labels = er.predict_er(&image, "frame", false).unwrap().labels;
        let grid = er.grid();
        let occupied = labels.as_slice().iter().filter(|&&l| l != 0).count();
        assert_eq!(points.len(), occupied);
        assert!(occupied > 1000, "a street scene fills voxels");
        for p in &points {
            let ijk =
                [0, 1, 2].map(|a| ((f64::from(p.xyz[a]) - grid.min[a]) / grid.voxel_size) as usize);
            let n = (ijk[0] * grid.dims[1] + ijk[1]) * grid.dims[2] + ijk[2];
            assert_eq!(labels.as_slice()[n], p.label);
        }
        let (schema, _, picture) = &pictures[i];
        assert_eq!(schema, "sensor_msgs/msg/CompressedImage");
        let (_, img) = oneocc::ros::decode_image(schema, picture).unwrap();
        assert!(img.width() > 0);
    }
    // The bgr8 Image of the first frame gives the first frame's cloud.
    let raw_out = dir.join("raw.mcap");
    run("/camera/image_raw", &raw_out);
    let raw = bag_messages(&raw_out, "/oneocc/occupancy");
    assert_eq!(raw.len(), 1);
    assert_eq!(raw[0].2, clouds[0].2);
    // A topic the bag lacks is one line naming the topics it has, and writes nothing.
    let none = dir.join("none.mcap");
    let out = predict(&[
        "--mcap",
        BAG,
        "--topic",
        "/nope",
        "--out",
        none.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("/camera/image/compressed, /camera/image_raw"),
        "{err}"
    );
    assert!(!none.exists());
}

#[test]
fn a_bag_this_crate_writes_runs_through_the_model_too() {
    // A bag written with the mcap crate and this crate's CDR encoder: one rgb8 Image.
    let dir = temp_dir("mcap-own");
    let input = dir.join("in.mcap");
    let pano = h3o_frames(&dir.join("h")).join("000000.png");
    let image = image::open(&pano).unwrap().into_rgb8();
    let header = oneocc::ros::Header {
        sec: 42,
        nanosec: 7,
        frame_id: "cam".into(),
    };
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(&input).unwrap(),
    ))
    .unwrap();
    let schema = w.add_schema(oneocc::ros::IMAGE, "ros2msg", b"").unwrap();
    let channel = w
        .add_channel(schema, "/pano", "cdr", &Default::default())
        .unwrap();
    let data = oneocc::ros::encode_image(&header, &image).unwrap();
    let mh = mcap::records::MessageHeader {
        channel_id: channel,
        sequence: 0,
        log_time: 42_000_000_007,
        publish_time: 42_000_000_007,
    };
    w.write_to_known_channel(&mh, &data).unwrap();
    w.finish().unwrap();
    drop(w);
    let out = dir.join("out.mcap");
    predict_ok(&[
        "--mcap",
        input.to_str().unwrap(),
        "--topic",
        "/pano",
        "--out",
        out.to_str().unwrap(),
    ]);
    let clouds = bag_messages(&out, "/oneocc/occupancy");
    let (h, points) = oneocc::ros::decode_point_cloud(&clouds[0].2).unwrap();
    assert_eq!(
        (h.sec, h.nanosec, h.frame_id.as_str()),
        (42, 7, oneocc::DEFAULT_FRAME_ID)
    );
    let npy = dir.join("p.npy");
    predict_ok(&[
        "--er",
        pano.to_str().unwrap(),
        "--out",
        npy.to_str().unwrap(),
    ]);
    let occupied = read_npy(&npy)
        .as_slice()
        .iter()
        .filter(|&&l| l != 0)
        .count();
    assert_eq!(points.len(), occupied);
}
