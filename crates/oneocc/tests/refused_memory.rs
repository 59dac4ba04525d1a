//! The memory half of the hostile-input target: a refused input costs at most twice the peak
//! memory of a legitimate input of the same command. Each command runs once on a legitimate
//! input and once per hostile one; the peak is the child's own resident high-water mark
//! (`ru_maxrss` from `wait4`, so tests running beside it do not count). A refused run must also
//! exit 1 with one error line and leave its output folder as it found it.
//!
//! `cargo test --release -p oneocc --test refused_memory -- --nocapture` prints the table.
#![cfg(target_os = "linux")]

use std::io::{Read, Write};
use std::path::Path;
use std::process::Stdio;

mod common;
use common::{entries, spawn_oneocc, temp_dir};

const FISHEYE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../../tests/data/ocam/fisheye_640x480.txt"
);
const TINY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/net/tiny");

/// One finished child: its exit code, its stderr and its peak resident memory in KiB.
struct Measured {
    code: Option<i32>,
    stderr: String,
    peak_kib: i64,
}

/// Runs `oneocc ARGS` with `stdin`, waits with `wait4` and returns its own peak RSS.
#[allow(clippy::zombie_processes)] // reaped by `wait4`, which std's `wait` cannot replace
fn measured(args: &[&str], stdin: &str) -> Measured {
    let mut child = spawn_oneocc(args, stdin, Stdio::null());
    let mut stderr = String::new();
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    let pid = child.id() as libc::pid_t;
    let mut status = 0;
    // SAFETY: an all-zero rusage is a valid value, and `wait4` writes both out-parameters
    // for our own child, which `child` has not reaped.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
    assert_eq!(r, pid, "wait4: {}", std::io::Error::last_os_error());
    let code = libc::WIFEXITED(status).then(|| libc::WEXITSTATUS(status));
    Measured {
        code,
        stderr,
        peak_kib: usage.ru_maxrss,
    }
}

/// A file of `len` bytes that starts with `head`: sparse, so it costs no disk.
fn sparse_file(path: &Path, head: &[u8], len: u64) {
    let mut f = std::fs::File::create(path).unwrap();
    f.write_all(head).unwrap();
    f.set_len(len).unwrap();
}

/// The `.npy` bytes of a u8 `[64, 64, 8]` label volume holding `fill` everywhere.
fn npy_64x64x8(fill: u8) -> Vec<u8> {
    let volume = voxel::LabelVolume::from_vec([64, 64, 8], vec![fill; 64 * 64 * 8]).unwrap();
    voxel::npy::write_label_volume(&volume)
}

const GIB3: u64 = 3 << 30;

/// One command: its legitimate run and its hostile ones, each with a phrase its error must hold.
struct Case<'a> {
    command: &'a str,
    legit: (Vec<String>, String),
    hostile: Vec<(&'a str, Vec<String>, &'a str)>,
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

#[test]
fn a_refused_input_costs_at_most_twice_a_legitimate_one() {
    let dir = temp_dir("refused-memory");
    let p = |name: &str| dir.join(name).to_str().unwrap().to_owned();

    // eval: a scored pair, and a 3 GiB prediction whose header declares 64x64x8.
    for folder in ["pred", "gt", "bigpred"] {
        std::fs::create_dir_all(dir.join(folder)).unwrap();
    }
    std::fs::write(dir.join("pred/000000.npy"), npy_64x64x8(1)).unwrap();
    std::fs::write(dir.join("gt/000000.npy"), npy_64x64x8(1)).unwrap();
    sparse_file(&dir.join("bigpred/000000.npy"), &npy_64x64x8(1), GIB3);
    let eval = |pred: &str, extra: &[&str]| {
        let mut a = strings(&["eval", "--pred", pred, "--gt", &p("gt"), "--classes", "h3o"]);
        a.extend(strings(extra));
        a
    };

    // predict and tables: the tiny test model; one copy with a 3 GiB weights file, one config
    // whose stage repeats 1e9 times.
    let model = dir.join("model");
    std::fs::create_dir_all(&model).unwrap();
    let config = std::fs::read_to_string(format!("{TINY}/config.json")).unwrap();
    std::fs::write(model.join("config.json"), &config).unwrap();
    std::fs::copy(
        format!("{TINY}/weights.safetensors"),
        model.join("weights.safetensors"),
    )
    .unwrap();
    let big = dir.join("bigmodel");
    std::fs::create_dir_all(&big).unwrap();
    std::fs::write(big.join("config.json"), &config).unwrap();
    let weights = std::fs::read(format!("{TINY}/weights.safetensors")).unwrap();
    sparse_file(&big.join("weights.safetensors"), &weights, GIB3);
    let mut absurd: serde_json::Value = serde_json::from_str(&config).unwrap();
    absurd["encoder"]["stages"][0]["repeats"] = 1_000_000_000.into();
    std::fs::write(dir.join("repeats.json"), absurd.to_string()).unwrap();
    let v: serde_json::Value = serde_json::from_str(&config).unwrap();
    let (w, h) = (
        v["er"]["width"].as_u64().unwrap() as u32,
        v["er"]["height"].as_u64().unwrap() as u32,
    );
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb([(x * 7) as u8, (y * 13) as u8, 90]))
        .save(dir.join("pano.png"))
        .unwrap();
    let predict = |model_args: &[&str]| {
        let mut a = strings(&["predict", "--backend", "cpu"]);
        a.extend(strings(model_args));
        a.extend(strings(&["--er", &p("pano.png"), "--out", &p("out.npy")]));
        a
    };

    // gt h3o: a small simulated sequence, and a copy whose grid holds 2e21 voxels.
    for (name, voxel) in [("seq", None), ("badseq", Some(1e-6))] {
        let r = measured(
            &[
                "sim",
                "--out",
                &p(name),
                "--preset",
                "h3o",
                "--frames",
                "2",
                "--size",
                "64x32",
            ],
            "",
        );
        assert_eq!(r.code, Some(0), "sim: {}", r.stderr);
        if let Some(voxel) = voxel {
            let meta = dir.join(name).join("seq_0000/sequence_meta.json");
            let mut m: serde_json::Value =
                serde_json::from_slice(&std::fs::read(&meta).unwrap()).unwrap();
            m["grid"]["voxel"] = voxel.into();
            std::fs::write(&meta, m.to_string()).unwrap();
        }
    }

    let cases = [
        Case {
            command: "eval",
            legit: (eval(&p("pred"), &[]), String::new()),
            hostile: vec![
                (
                    "a 3 GiB volume whose header declares 64x64x8",
                    eval(&p("bigpred"), &[]),
                    "000000.npy",
                ),
                (
                    "--grid 100000x100000x1000",
                    eval(
                        &p("pred"),
                        &[
                            "--grid",
                            "100000x100000x1000",
                            "--bounds",
                            "0,0,0,1000,1000,10",
                        ],
                    ),
                    "above the limit",
                ),
            ],
        },
        Case {
            command: "predict",
            legit: (predict(&["--model", &p("model")]), String::new()),
            hostile: vec![
                (
                    "a 3 GiB weights file of a small model",
                    predict(&["--model", &p("bigmodel")]),
                    "weights.safetensors",
                ),
                (
                    "\"repeats\": 1e9 in the config",
                    predict(&["--config", &p("repeats.json")]),
                    "exceeds the limit",
                ),
            ],
        },
        Case {
            command: "gt h3o",
            legit: (strings(&["gt", "h3o", "--data", &p("seq")]), String::new()),
            hostile: vec![(
                "a sequence_meta.json grid of 2e21 voxels",
                strings(&["gt", "h3o", "--data", &p("badseq")]),
                "above the limit",
            )],
        },
        Case {
            command: "tables",
            legit: (
                strings(&[
                    "tables",
                    "--config",
                    &format!("{TINY}/config.json"),
                    "--out",
                    &p("tables.safetensors"),
                ]),
                String::new(),
            ),
            hostile: vec![(
                "\"repeats\": 1e9",
                strings(&[
                    "tables",
                    "--config",
                    &p("repeats.json"),
                    "--out",
                    &p("tables2.safetensors"),
                ]),
                "exceeds the limit",
            )],
        },
        Case {
            command: "ocam cam2world",
            legit: (
                strings(&["ocam", "cam2world", "--calib", FISHEYE]),
                "240 320\n".to_owned(),
            ),
            hostile: vec![(
                "--calib /dev/zero",
                strings(&["ocam", "cam2world", "--calib", "/dev/zero"]),
                "/dev/zero",
            )],
        },
        Case {
            command: "sim",
            legit: (
                strings(&[
                    "sim",
                    "--out",
                    &p("sim1"),
                    "--preset",
                    "h3o",
                    "--frames",
                    "1",
                    "--size",
                    "64x32",
                ]),
                String::new(),
            ),
            hostile: vec![(
                "--size 100000x100000",
                strings(&[
                    "sim",
                    "--out",
                    &p("sim2"),
                    "--preset",
                    "h3o",
                    "--size",
                    "100000x100000",
                ]),
                "exceeds the limit",
            )],
        },
    ];

    let mut worst = 0.0f64;
    println!("| command | hostile input | refused peak (KiB) | legitimate peak (KiB) | ratio |");
    println!("| --- | --- | --- | --- | --- |");
    for case in &cases {
        let args: Vec<&str> = case.legit.0.iter().map(String::as_str).collect();
        let legit = measured(&args, &case.legit.1);
        assert_eq!(legit.code, Some(0), "{args:?}: {}", legit.stderr);
        for (what, hostile, phrase) in &case.hostile {
            let args: Vec<&str> = hostile.iter().map(String::as_str).collect();
            let before = entries(&dir);
            let r = measured(&args, "");
            assert_eq!(r.code, Some(1), "{args:?}: {}", r.stderr);
            assert_eq!(r.stderr.lines().count(), 1, "{args:?}: {}", r.stderr);
            assert!(
                r.stderr.contains(phrase),
                "{args:?}: {phrase:?} not in {}",
                r.stderr
            );
            assert_eq!(entries(&dir), before, "{args:?} left files behind");
            let ratio = r.peak_kib as f64 / legit.peak_kib as f64;
            worst = worst.max(ratio);
            println!(
                "| {} | {what} | {} | {} | {ratio:.2} |",
                case.command, r.peak_kib, legit.peak_kib
            );
            assert!(
                r.peak_kib <= 2 * legit.peak_kib,
                "{args:?}: refused at a peak of {} KiB, over twice the legitimate {} KiB",
                r.peak_kib,
                legit.peak_kib
            );
        }
    }
    println!("worst ratio {worst:.2} (the target: at most 2)");
}
