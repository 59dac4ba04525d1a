//! Shared helpers of the `model` tests: small configurations, seeded inputs, the relative
//! error of SPEC section 6 and the argmax agreement.
#![allow(dead_code)]

use model::{ModelConfig, RawCamera};
use ocam::{SyntheticPal, SyntheticPalParams};

/// The tiny preset shrunk for fast tests: a 64 x 32 panorama, 0.8 m voxels (32 x 32 x 4),
/// a 16 x 64 polar grid, narrow widths; `edit` changes the JSON before parsing.
pub fn small_config(edit: impl FnOnce(&mut serde_json::Value)) -> ModelConfig {
    let mut v: serde_json::Value =
        serde_json::from_str(&ModelConfig::preset("tiny").unwrap().to_json()).unwrap();
    v["name"] = "small".into();
    v["er"]["width"] = 64.into();
    v["er"]["height"] = 32.into();
    v["grid"]["voxel"] = 0.8.into();
    v["polar"] = serde_json::json!({"rho_bins": 16, "phi_bins": 64});
    v["encoder"] = serde_json::json!({
        "stem": 8,
        "stages": [
            {"expand": 1, "kernel": 3, "stride": 1, "channels": 8, "repeats": 1},
            {"expand": 4, "kernel": 3, "stride": 2, "channels": 12, "repeats": 2},
            {"expand": 4, "kernel": 5, "stride": 2, "channels": 16, "repeats": 1},
            {"expand": 4, "kernel": 3, "stride": 2, "channels": 24, "repeats": 2}
        ],
        "se_ratio": 0.25,
        "decoder": [24, 16, 12]
    });
    v["features"] = 8.into();
    v["gn_groups"] = 4.into();
    v["decoder3d"] = serde_json::json!([8, 12, 16]);
    v["amoe"]["hidden"] = 16.into();
    edit(&mut v);
    ModelConfig::from_json(&v.to_string(), "small test config").unwrap()
}

/// A small synthetic PAL (64 x 64, annulus 8..30 px) for raw / dual configs.
pub fn small_pal() -> RawCamera {
    let pal = SyntheticPal::new(SyntheticPalParams {
        width: 64,
        height: 64,
        r_inner: 8.0,
        r_outer: 30.0,
        ..SyntheticPalParams::default()
    })
    .unwrap();
    RawCamera {
        model: pal.model,
        annulus: Some([pal.params.r_inner, pal.params.r_outer]),
    }
}

/// `n` seeded values in `[-2, 2)` (a normalised image's range, never all zero).
pub fn random_input(n: usize, seed: u64) -> Vec<f32> {
    let mut rng = lift::SplitMix64::new(seed);
    (0..n).map(|_| 2.0 * rng.next_signed() as f32).collect()
}

#[allow(
    unused_imports,
    reason = "each test binary uses its own subset of the helpers"
)]
pub use model::golden::max_rel;

/// Fraction of voxels whose labels agree, counting as agreeing the voxels whose two best
/// reference logits are within `tie` (relative to the logits' rms) of each other.
pub fn agreement(got: &[u8], want: &[u8], logits: &[f32], classes: usize, tie: f64) -> f64 {
    let rms =
        (logits.iter().map(|&v| f64::from(v).powi(2)).sum::<f64>() / logits.len() as f64).sqrt();
    let ok = got
        .iter()
        .zip(want)
        .zip(logits.chunks(classes))
        .filter(|((g, w), l)| {
            if g == w {
                return true;
            }
            let mut s: Vec<f64> = l.iter().map(|&v| f64::from(v)).collect();
            s.sort_by(|a, b| b.total_cmp(a));
            s[0] - s[1] <= tie * rms
        })
        .count();
    ok as f64 / want.len() as f64
}
