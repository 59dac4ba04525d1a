//! The calibration-noise protocol (OneOcc supplementary Sec. 1.6): deterministic
//! per-frame perturbations of a projection table's pixel positions.
//!
//! With ratio `p`, image `W x H` and centre `c = (W/2, H/2)`, a visible point at `uv` moves to
//!
//! - intrinsic (a global pixel scaling about the image centre):
//!   `uv' = c + k (uv - c)`, `k = 1 + p r`, one `r` in `[-1, 1)` per frame;
//! - extrinsic (per-point pixel offsets): `uv' = uv + p (a_i W, b_i H)`, `a_i, b_i` in
//!   `[-1, 1)` per point `i` (the table's point order);
//! - both: the scaling, then the offset.
//!
//! `uv'` is computed as `uv + (uv - c) p r + ...`, so `p = 0` leaves every position exactly as
//! it was. Then the FoV mask is updated: a visible point whose `uv'` leaves the image domain
//! ([`View::in_image`]: the rectangle `[0, W] x [0, H]`, a PAL's annulus) becomes masked;
//! masked points stay masked and are left where they are (noise moves where a voxel samples,
//! never which voxels the camera sees). Finally `uv'` is clipped into the image
//! ([`View::clip`]); a full-turn ER image wraps `u` into `[0, W)` instead, and a horizontal
//! move never masks a point there. Apply noise to a clean table (after any FoV crop, so that
//! `W` and `c` are the crop's).
//!
//! Random numbers: [`SplitMix64`]. Frame `f` with seed `s` uses two streams, keyed
//! `mix(mix(s ^ T) + f)` with `T` = [`INTRINSIC_STREAM`] or [`EXTRINSIC_STREAM`] (`mix` the
//! splitmix64 finaliser): `r` is the intrinsic stream's first draw; `a_i, b_i` are the
//! extrinsic stream's draws `2i` and `2i + 1`, drawn for every point, masked or not. A draw
//! `x` becomes `2 (x >> 11) 2^-53 - 1` in `[-1, 1)`. So the numbers depend only on
//! `(seed, frame id)` (and the point index), and "both" uses exactly the numbers of the two
//! single modes.
//!
//! [`View::in_image`]: crate::View::in_image
//! [`View::clip`]: crate::View::clip

use alloc::vec::Vec;

use glam::DVec2;

use crate::error::LiftError;
use crate::tables::ProjectionTable;

/// Stream tag of the intrinsic draw.
pub const INTRINSIC_STREAM: u64 = 0x696e_7472_696e_7331;
/// Stream tag of the extrinsic draws.
pub const EXTRINSIC_STREAM: u64 = 0x6578_7472_696e_7332;

const GOLDEN_GAMMA: u64 = 0x9e37_79b9_7f4a_7c15;

/// The splitmix64 finaliser (Steele, Lea and Flood 2014).
#[inline]
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// splitmix64: `state += 0x9e3779b97f4a7c15`, output `mix(state)`. Small, fast, and the
/// same on every platform.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator starting at `state`.
    pub fn new(state: u64) -> Self {
        Self { state }
    }

    /// The stream of `(seed, frame_id)` tagged `tag` (see the module docs).
    pub fn for_frame(seed: u64, frame_id: u64, tag: u64) -> Self {
        Self::new(mix64(mix64(seed ^ tag).wrapping_add(frame_id)))
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// Next number in `[-1, 1)`: `2 (x >> 11) 2^-53 - 1`.
    #[inline]
    pub fn next_signed(&mut self) -> f64 {
        const INV_2_53: f64 = 1.0 / (1u64 << 53) as f64;
        2.0 * ((self.next_u64() >> 11) as f64 * INV_2_53) - 1.0
    }
}

/// Which calibration errors to simulate.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseMode {
    /// Global pixel scaling about the image centre.
    Intrinsic,
    /// Per-point pixel offsets.
    Extrinsic,
    /// Both: the scaling, then the offsets.
    Both,
}

impl NoiseMode {
    fn intrinsic(self) -> bool {
        matches!(self, Self::Intrinsic | Self::Both)
    }
    fn extrinsic(self) -> bool {
        matches!(self, Self::Extrinsic | Self::Both)
    }
}

/// A calibration-noise setting: mode, ratio `p` (0.01, 0.02, 0.05 in the paper) and seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationNoise {
    mode: NoiseMode,
    ratio: f64,
    seed: u64,
}

impl CalibrationNoise {
    /// Noise of `mode` with ratio `p` in `[0, 1)` and `seed`.
    pub fn new(mode: NoiseMode, ratio: f64, seed: u64) -> Result<Self, LiftError> {
        if !(0.0..1.0).contains(&ratio) {
            return Err(LiftError::BadNoiseRatio(ratio));
        }
        Ok(Self { mode, ratio, seed })
    }

    /// The mode.
    pub fn mode(&self) -> NoiseMode {
        self.mode
    }
    /// The ratio `p`.
    pub fn ratio(&self) -> f64 {
        self.ratio
    }
    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The frame's intrinsic scale factor `k = 1 + p r` (exactly 1 without intrinsic noise).
    pub fn intrinsic_factor(&self, frame_id: u64) -> f64 {
        1.0 + self.intrinsic_step(frame_id)
    }

    /// `p r`, or 0 without intrinsic noise.
    fn intrinsic_step(&self, frame_id: u64) -> f64 {
        if !self.mode.intrinsic() {
            return 0.0;
        }
        let r = SplitMix64::for_frame(self.seed, frame_id, INTRINSIC_STREAM).next_signed();
        self.ratio * r
    }

    /// The perturbed copy of `table` for frame `frame_id` (see the module docs).
    pub fn apply(&self, table: &ProjectionTable, frame_id: u64) -> ProjectionTable {
        let view = table.view();
        let (w, h) = (f64::from(view.width()), f64::from(view.height()));
        let centre = DVec2::new(0.5 * w, 0.5 * h);
        let step = self.intrinsic_step(frame_id);
        let mut rng = SplitMix64::for_frame(self.seed, frame_id, EXTRINSIC_STREAM);
        let extent = DVec2::new(w, h) * self.ratio;
        let (positions, mask): (Vec<DVec2>, Vec<bool>) = table
            .positions()
            .iter()
            .zip(table.mask())
            .map(|(&uv, &visible)| {
                let offset = if self.mode.extrinsic() {
                    let a = rng.next_signed();
                    let b = rng.next_signed();
                    DVec2::new(a, b) * extent
                } else {
                    DVec2::ZERO
                };
                if !visible {
                    return (uv, false);
                }
                let q = uv + (uv - centre) * step + offset;
                (view.clip(q), view.in_image(q))
            })
            .unzip();
        ProjectionTable::from_parts(view.clone(), table.dims(), positions, mask)
    }
}
