//! Unwarp lookup tables (supplementary Eq. 1-2): for every pixel of an ER target, where to
//! sample a camera image, and bilinear remaps of RGB8 and f32 images through the table.
//!
//! Built once per camera, applied to many frames. Sampling is in OCam coordinates (integer =
//! pixel centre), bilinear with zeros outside the source image (like `grid_sample` with
//! `align_corners=False` and zero padding, expressed in the toolbox's pixel convention).

use alloc::vec::Vec;
use core::fmt;

use glam::DMat3;

use crate::equirect::Equirect;
use crate::math::floor;
use crate::model::OcamModel;

/// The four bilinear taps of one target pixel: a top-left source pixel index and weights for
/// it, its right, lower and lower-right neighbours (weights of taps outside the source are 0).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Taps {
    base: u32,
    weights: [f32; 4],
}

/// A remap that cannot run.
#[derive(Clone, Debug, PartialEq)]
pub enum RemapError {
    /// The source image is smaller than 2 x 2 pixels.
    SourceTooSmall,
    /// A buffer's length does not match the table.
    BadLength {
        /// Which buffer.
        what: &'static str,
        /// Expected length.
        expected: usize,
        /// Given length.
        found: usize,
    },
}

impl fmt::Display for RemapError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::SourceTooSmall => write!(f, "the source image must be at least 2 x 2 pixels"),
            Self::BadLength {
                what,
                expected,
                found,
            } => {
                write!(f, "{what} has {found} values, expected {expected}")
            }
        }
    }
}

impl core::error::Error for RemapError {}

/// Per-pixel source positions of an ER target in a camera image, and the bilinear remap.
#[derive(Clone, Debug)]
pub struct UnwarpMap {
    target: Equirect,
    source_size: [u32; 2],
    source: Vec<[f32; 2]>,
    valid: Vec<bool>,
    taps: Vec<Taps>,
}

impl UnwarpMap {
    /// Table for ER target `er` sampled from `model`'s image, the camera rotated by
    /// `R_grid<-cam` (directions only: a translation does not change a direction map).
    /// A target pixel is valid when its ray lies in the model's valid range, lands inside the
    /// source image and `mask(row, col)` accepts the source position (e.g. the PAL annulus).
    pub fn build(
        er: &Equirect,
        model: &OcamModel,
        rotation: DMat3,
        mask: impl Fn(f64, f64) -> bool,
    ) -> Result<Self, RemapError> {
        let (sh, sw) = (model.height(), model.width());
        if sh < 2 || sw < 2 {
            return Err(RemapError::SourceTooSmall);
        }
        let to_cam = rotation.transpose();
        let n = er.width() as usize * er.height() as usize;
        let (mut source, mut valid, mut taps) = (
            Vec::with_capacity(n),
            Vec::with_capacity(n),
            Vec::with_capacity(n),
        );
        let (hmax, wmax) = (f64::from(sh) - 0.5, f64::from(sw) - 0.5);
        for r in 0..er.height() {
            for c in 0..er.width() {
                let dir = to_cam * er.direction(Equirect::pixel_centre(c, r));
                let hit = model
                    .world2cam_exact(dir)
                    .map(|_| model.world2cam(dir))
                    .filter(|&[row, col]| {
                        (-0.5..=hmax).contains(&row)
                            && (-0.5..=wmax).contains(&col)
                            && mask(row, col)
                    });
                match hit {
                    Some([row, col]) => {
                        source.push([row as f32, col as f32]);
                        valid.push(true);
                        taps.push(bilinear_taps(row, col, sh, sw));
                    }
                    None => {
                        source.push([f32::NAN; 2]);
                        valid.push(false);
                        taps.push(Taps::default());
                    }
                }
            }
        }
        Ok(Self {
            target: *er,
            source_size: [sh, sw],
            source,
            valid,
            taps,
        })
    }

    /// The ER target geometry.
    pub fn target(&self) -> &Equirect {
        &self.target
    }
    /// Source image size `[height, width]`.
    pub fn source_size(&self) -> [u32; 2] {
        self.source_size
    }
    /// Source `[row, col]` (OCam coordinates) of every target pixel, row-major; NaN where invalid.
    pub fn source_positions(&self) -> &[[f32; 2]] {
        &self.source
    }
    /// Validity of every target pixel, row-major.
    pub fn valid(&self) -> &[bool] {
        &self.valid
    }

    fn check(&self, what: &'static str, expected: usize, found: usize) -> Result<(), RemapError> {
        if expected == found {
            Ok(())
        } else {
            Err(RemapError::BadLength {
                what,
                expected,
                found,
            })
        }
    }

    /// Bilinear remap of an interleaved `f32` image of `channels` channels (source
    /// `H x W x C` -> target `h x w x C`); invalid target pixels are 0.
    pub fn remap_f32(
        &self,
        src: &[f32],
        channels: usize,
        out: &mut [f32],
    ) -> Result<(), RemapError> {
        let [sh, sw] = self.source_size.map(|v| v as usize);
        self.check("source image", sh * sw * channels, src.len())?;
        self.check("output image", self.taps.len() * channels, out.len())?;
        let offsets = [0, channels, sw * channels, (sw + 1) * channels];
        self.for_rows(out, channels, |taps, dst| {
            for (t, px) in taps.iter().zip(dst.chunks_exact_mut(channels)) {
                let base = t.base as usize * channels;
                for (ch, o) in px.iter_mut().enumerate() {
                    *o = (0..4)
                        .map(|k| t.weights[k] * src[base + offsets[k] + ch])
                        .sum();
                }
            }
        });
        Ok(())
    }

    /// Bilinear remap of an interleaved RGB8 image, rounded to nearest; invalid pixels black.
    pub fn remap_rgb8(&self, src: &[u8], out: &mut [u8]) -> Result<(), RemapError> {
        let [sh, sw] = self.source_size.map(|v| v as usize);
        self.check("source image", sh * sw * 3, src.len())?;
        self.check("output image", self.taps.len() * 3, out.len())?;
        let offsets = [0, 3, sw * 3, (sw + 1) * 3];
        self.for_rows(out, 3, |taps, dst| {
            for (t, px) in taps.iter().zip(dst.chunks_exact_mut(3)) {
                let base = t.base as usize * 3;
                let mut acc = [0.5f32; 3];
                for k in 0..4 {
                    let s = &src[base + offsets[k]..base + offsets[k] + 3];
                    for ch in 0..3 {
                        acc[ch] += t.weights[k] * f32::from(s[ch]);
                    }
                }
                for ch in 0..3 {
                    px[ch] = acc[ch] as u8;
                }
            }
        });
        Ok(())
    }

    /// Runs `kernel(taps of some rows, their output)` over all rows, in parallel with `std`.
    fn for_rows<T: Send>(
        &self,
        out: &mut [T],
        channels: usize,
        kernel: impl Fn(&[Taps], &mut [T]) + Sync,
    ) {
        let row = self.target.width() as usize;
        let run = |first_row: usize, dst: &mut [T]| {
            let start = first_row * row;
            kernel(&self.taps[start..start + dst.len() / channels], dst);
        };
        #[cfg(feature = "std")]
        crate::host::par_rows(out, row * channels, run);
        #[cfg(not(feature = "std"))]
        run(0, out);
    }

    /// Remaps an [`image::RgbImage`] of the source size into a new ER image.
    #[cfg(feature = "image")]
    #[cfg_attr(docsrs, doc(cfg(feature = "image")))]
    pub fn remap_image(&self, src: &image::RgbImage) -> Result<image::RgbImage, RemapError> {
        let (w, h) = (self.target.width(), self.target.height());
        let mut out = alloc::vec![0u8; w as usize * h as usize * 3];
        self.remap_rgb8(src.as_raw(), &mut out)?;
        Ok(image::RgbImage::from_raw(w, h, out).expect("buffer sized for the target"))
    }
}

/// Bilinear taps at OCam `(row, col)` in an `h x w` image, the 2 x 2 window clamped into the
/// image and the weight of any tap outside the image moved to zero.
fn bilinear_taps(row: f64, col: f64, h: u32, w: u32) -> Taps {
    let axis = |x: f64, n: u32| -> (u32, [f32; 2]) {
        let x0 = floor(x);
        let f = x - x0;
        let x0 = x0 as i64;
        // Weights of pixels x0 and x0 + 1; pixel p contributes only if 0 <= p < n.
        let start = x0.clamp(0, i64::from(n) - 2);
        let weight_of = |p: i64| -> f64 {
            let w = if p == x0 {
                1.0 - f
            } else if p == x0 + 1 {
                f
            } else {
                0.0
            };
            if (0..i64::from(n)).contains(&p) {
                w
            } else {
                0.0
            }
        };
        (
            start as u32,
            [weight_of(start) as f32, weight_of(start + 1) as f32],
        )
    };
    let (r0, wr) = axis(row, h);
    let (c0, wc) = axis(col, w);
    Taps {
        base: r0 * w + c0,
        weights: [wr[0] * wc[0], wr[0] * wc[1], wr[1] * wc[0], wr[1] * wc[1]],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn taps_inside_and_at_borders() {
        let t = bilinear_taps(1.25, 2.5, 4, 5);
        assert_eq!(t.base, 5 + 2);
        assert_eq!(t.weights, [0.75 * 0.5, 0.75 * 0.5, 0.25 * 0.5, 0.25 * 0.5]);
        // Left of the first column: the tap at col -1 reads zero, col 0 gets weight 0.75.
        let t = bilinear_taps(0.0, -0.25, 4, 5);
        assert_eq!(t.base, 0);
        assert_eq!(t.weights, [0.75, 0.0, 0.0, 0.0]);
        // Past the last row: row 3 gets 0.75 (tap 2 of the window starting at row 2).
        let t = bilinear_taps(3.25, 4.0, 4, 5);
        assert_eq!(t.base, 2 * 5 + 3);
        assert_eq!(t.weights, [0.0, 0.0, 0.0, 0.75]);
    }
}
