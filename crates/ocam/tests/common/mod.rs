//! Shared test data: the real calibrations in `tests/data/ocam/`.
#![allow(dead_code, missing_docs)]

use ocam::OcamModel;

pub const REAL_FILES: [(&str, &str); 3] = [
    (
        "fisheye_1920x1208.txt",
        include_str!("../../../../tests/data/ocam/fisheye_1920x1208.txt"),
    ),
    (
        "fisheye_640x480.txt",
        include_str!("../../../../tests/data/ocam/fisheye_640x480.txt"),
    ),
    (
        "omni_640x400.txt",
        include_str!("../../../../tests/data/ocam/omni_640x400.txt"),
    ),
];

pub const HAND_VALUES: &str = include_str!("../../../../tests/data/ocam/hand_values.txt");

pub fn real_models() -> Vec<(&'static str, OcamModel)> {
    REAL_FILES
        .iter()
        .map(|(name, text)| (*name, OcamModel::parse(text).expect(name)))
        .collect()
}

/// Pixel distance.
pub fn dist(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}
