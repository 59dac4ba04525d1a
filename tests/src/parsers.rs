//! Every file parser of the workspace behind one signature, `fn(&[u8])`, with its seed corpus:
//! the list the hostile-bytes property test (`tests/tests/hostile_bytes.rs`) and the cargo-fuzz
//! targets (`fuzz/`, `cargo xtask fuzz`) both run. A parser may refuse any input; it must never
//! panic, abort, or allocate what a header merely claims.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// One parser: its name (the fuzz target's), the call, and its seed files under `tests/data`.
pub struct Parser {
    /// The fuzz target's name.
    pub name: &'static str,
    /// Parses the bytes, discarding the result.
    pub parse: fn(&[u8]),
    /// Well-formed example files, relative to `tests/data`.
    pub seeds: &'static [&'static str],
}

/// The `tests/data` folder.
pub fn data_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("data")
}

/// The configuration the weights parser checks against (`tests/data/net/tiny`).
fn tiny_config() -> &'static model::ModelConfig {
    static CONFIG: OnceLock<model::ModelConfig> = OnceLock::new();
    CONFIG.get_or_init(|| {
        model::ModelConfig::from_json(include_str!("../data/net/tiny/config.json"), "tiny")
            .expect("tests/data/net/tiny/config.json")
    })
}

fn npy(bytes: &[u8]) {
    let _ = voxel::npy::read_label_volume(bytes);
    let _ = voxel::npy::read_f32_2d(bytes);
    let _ = voxel::npy::read_u16_2d(bytes);
}

fn calibration(bytes: &[u8]) {
    let _ = ocam::OcamModel::parse_bytes(bytes);
}

fn config(bytes: &[u8]) {
    if let Ok(text) = std::str::from_utf8(bytes) {
        let _ = model::ModelConfig::from_json(text, "fuzz");
    }
}

fn weights(bytes: &[u8]) {
    let _ = model::Weights::from_bytes(bytes, "fuzz", tiny_config());
}

fn sequence_meta(bytes: &[u8]) {
    let _ = sim::dataset::SequenceMeta::parse(bytes, Path::new("sequence_meta.json"));
}

fn ground_truth(bytes: &[u8]) {
    if let Ok(text) = std::str::from_utf8(bytes) {
        let _ = sim::dataset::FrameTruth::parse(text, Path::new("ground_truth.json"));
    }
}

fn pcd(bytes: &[u8]) {
    let _ = sim::pcd::read_xyzi(bytes);
}

fn lidar_to_camera(bytes: &[u8]) {
    let _ = sim::gt_quadocc::parse_extrinsics(bytes, Path::new("lidar_to_camera.json"));
}

fn poses(bytes: &[u8]) {
    let _ = sim::dataset::parse_poses(bytes, Path::new("poses.txt"));
}

fn ros2_message(bytes: &[u8]) {
    let _ = oneocc::ros::decode_image(oneocc::ros::IMAGE, bytes);
    let _ = oneocc::ros::decode_image(oneocc::ros::COMPRESSED_IMAGE, bytes);
    let _ = oneocc::ros::decode_point_cloud(bytes);
}

/// Every parser, each with its seeds.
pub const PARSERS: &[Parser] = &[
    Parser {
        name: "npy",
        parse: npy,
        seeds: &[
            "voxel/label_64x64x8.npy",
            "voxel/label_v2_4x5x6.npy",
            "voxel/depth_f4_3x4.npy",
            "voxel/depth_u2_3x4.npy",
            "voxel/fortran_4x5x6.npy",
        ],
    },
    Parser {
        name: "calibration",
        parse: calibration,
        seeds: &[
            "ocam/fisheye_640x480.txt",
            "ocam/fisheye_1920x1208.txt",
            "ocam/omni_640x400.txt",
        ],
    },
    Parser {
        name: "config",
        parse: config,
        seeds: &[
            "net/tiny/config.json",
            "net/dual/config.json",
            "net/q0/config.json",
        ],
    },
    Parser {
        name: "weights",
        parse: weights,
        seeds: &["net/tiny/weights.safetensors"],
    },
    Parser {
        name: "sequence_meta",
        parse: sequence_meta,
        seeds: &[
            "hostile/h3o_sequence_meta.json",
            "hostile/quadocc_sequence_meta.json",
        ],
    },
    Parser {
        name: "ground_truth",
        parse: ground_truth,
        seeds: &["hostile/ground_truth.json"],
    },
    Parser {
        name: "pcd",
        parse: pcd,
        seeds: &["hostile/lidar_ascii.pcd", "hostile/lidar_binary.pcd"],
    },
    Parser {
        name: "lidar_to_camera",
        parse: lidar_to_camera,
        seeds: &["hostile/lidar_to_camera.json"],
    },
    Parser {
        name: "poses",
        parse: poses,
        seeds: &["hostile/poses.txt"],
    },
    Parser {
        name: "ros2_message",
        parse: ros2_message,
        seeds: &[
            "ros2/image_bgr8.cdr",
            "ros2/compressed_png.cdr",
            "ros2/point_cloud2.cdr",
        ],
    },
];

/// The parser named `name`.
pub fn parser(name: &str) -> &'static Parser {
    PARSERS
        .iter()
        .find(|p| p.name == name)
        .unwrap_or_else(|| panic!("no parser named {name}"))
}

/// The seed files of `parser`, read.
pub fn seed_corpus(parser: &Parser) -> Vec<(PathBuf, Vec<u8>)> {
    parser
        .seeds
        .iter()
        .map(|rel| {
            let path = data_dir().join(rel);
            let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            (path, bytes)
        })
        .collect()
}
