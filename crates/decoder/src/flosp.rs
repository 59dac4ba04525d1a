//! FLoSP lifting and scale fusion: the sampling ops of the backend seam ([`LiftOps`]), their
//! params, and their reference implementations ([`reference`](mod@reference)).
//!
//! Lifting gathers, for every voxel of a level, bilinear (or nearest-pixel, MonoScene's
//! baseline) samples of each feature scale at the voxel's table position (the `lift` crate's
//! projection tables make them: pixel `(u, v)` at feature stride `s` is index space
//! `(u / s - 0.5, v / s - 0.5)`) plus that scale's GDC offset `(dx, dy)`: zeros outside the
//! feature map (`grid_sample(align_corners=False, padding_mode='zeros')`), horizontal wrap for
//! full-turn ER views, zeros for voxels outside the FoV mask.
//!
//! Tensors (channels last; `tensor` crate docs): features `[h, w, C]`, positions `[N, 2]`
//! (`[x, y]` index space, `f32`), offsets `[2]` (`[dx, dy]`, `f32`, on the device since GDC
//! computes them), mask `[N]` of `u32` (0 = masked), output `[X, Y, Z, ...]` with
//! `N = X * Y * Z` in C order.

use alloc::format;
use alloc::vec::Vec;

use tensor::{Backend, BackendError, Checked, HostTensor, Reference, Result, Shape, expect_shape};

/// Most feature scales of one lifting or scale-fusion call.
pub const MAX_SCALES: usize = 8;

/// One feature scale of a lifting call.
#[derive(Debug)]
pub struct FlospScale<'a, T> {
    /// The feature map `[h, w, C]`.
    pub features: &'a T,
    /// Index-space sample positions `[N, 2]` (`[x, y]`) of this scale.
    pub positions: &'a T,
    /// GDC offset `[2]` (`[dx, dy]`, feature pixels) added to every position; `None` = 0.
    pub offset: Option<&'a T>,
}

impl<T> Clone for FlospScale<'_, T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for FlospScale<'_, T> {}

/// How a position is sampled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sampling {
    /// Bilinear between the four neighbours `floor(p)`, `floor(p) + 1` (OneOcc).
    Bilinear,
    /// The pixel `floor(p + 0.5)` (MonoScene's nearest FLoSP; halves round up, where
    /// `grid_sample(mode='nearest')` rounds them to even).
    Nearest,
}

/// How the scales are combined in the output.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScaleReduce {
    /// Stacked along channels: output `[X, Y, Z, S * C]`, scale `s` in channels
    /// `s * C .. (s + 1) * C` (input of [`LiftOps::scale_fusion`]).
    Stack,
    /// Summed over scales: output `[X, Y, Z, C]` (MonoScene baseline).
    Sum,
}

/// FLoSP lifting of one grid level from several scales.
///
/// For voxel `n` with `mask[n] != 0` and scale `s`, the sample point is
/// `p = positions_s[n] + offset_s`, formed in `f32` (every backend rounds it the same way);
/// each tap `(x, y)` reads `features_s[y, x, :]` when `0 <= y < h` and either `0 <= x < w` or
/// `wrap` (then `x` is taken modulo `w`), and zero otherwise. Masked voxels are zero.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FlospParams {
    /// Spatial dims `[X, Y, Z]` of the level (`N = X * Y * Z`).
    pub dims: [usize; 3],
    /// Bilinear or nearest.
    pub sampling: Sampling,
    /// Horizontal wrap (a full-turn ER view, whose columns 0 and `w - 1` are neighbours).
    pub wrap: bool,
    /// Stack or sum the scales.
    pub reduce: ScaleReduce,
}

impl FlospParams {
    /// Checks every scale (`features [h, w, C]` with one `C` for all, `positions [N, 2]`,
    /// `offset [2]`) and `mask [N]`, reading shapes through `shape`; the output
    /// `[X, Y, Z, S * C]` (stack) or `[X, Y, Z, C]` (sum).
    pub fn output_shape<T>(
        &self,
        scales: &[FlospScale<'_, T>],
        mask: &T,
        shape: impl Fn(&T) -> Shape,
    ) -> Result<Shape> {
        const OP: &str = "flosp";
        let [x, y, z] = self.dims;
        let n = x * y * z;
        expect_shape(OP, "mask", shape(mask), Shape::from([n]))?;
        let Some(first) = scales.first() else {
            return Err(BackendError::shape(OP, "no scales"));
        };
        if scales.len() > MAX_SCALES {
            return Err(BackendError::shape(
                OP,
                format!("{} scales, at most {MAX_SCALES}", scales.len()),
            ));
        }
        let c = shape(first.features).channels();
        for s in scales {
            let f = shape(s.features);
            if f.rank() != 3 || f.channels() != c {
                return Err(BackendError::shape(
                    OP,
                    format!("features {f}: need [h, w, {c}]"),
                ));
            }
            expect_shape(OP, "positions", shape(s.positions), Shape::from([n, 2]))?;
            if let Some(o) = s.offset {
                expect_shape(OP, "offset", shape(o), Shape::from([2]))?;
            }
        }
        let channels = match self.reduce {
            ScaleReduce::Stack => scales.len() * c,
            ScaleReduce::Sum => c,
        };
        Ok(Shape::xyzc(x, y, z, channels))
    }
}

/// Per-voxel softmax fusion of stacked scales: `logit_s = b[s] + sum_c V_s[c] w[s, c]` (a
/// 1x1x1 conv `C -> 1` per scale; equal rows for one shared conv), `alpha = softmax_s(logit)`,
/// `out[c] = sum_s alpha_s V_s[c]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ScaleFusionParams {
    /// Number of scales `S`.
    pub scales: usize,
}

impl ScaleFusionParams {
    /// Checks `stacked [..., S * C]`, `w [S, C]`, `b [S]`; the output `[..., C]`.
    pub fn output_shape(&self, stacked: Shape, w: Shape, b: Shape) -> Result<Shape> {
        const OP: &str = "scale_fusion";
        let s = self.scales;
        if s == 0 || s > MAX_SCALES || !stacked.channels().is_multiple_of(s) {
            return Err(BackendError::shape(
                OP,
                format!(
                    "{} channels are not {s} scales (1 to {MAX_SCALES})",
                    stacked.channels()
                ),
            ));
        }
        let c = stacked.channels() / s;
        expect_shape(OP, "w", w, Shape::from([s, c]))?;
        expect_shape(OP, "b", b, Shape::from([s]))?;
        Ok(stacked.with_channels(c))
    }
}

/// The FoV mask of a table as the `u32` words [`LiftOps::flosp`] reads (1 = visible).
pub fn mask_words(mask: &[bool]) -> Vec<u32> {
    mask.iter().map(|&m| u32::from(m)).collect()
}

/// The lifting ops of the seam, called through [`crate::Op::run`]. Every method follows the
/// contract of [`tensor::Backend`]: operands by reference (checked), a caller-allocated `out`
/// of the op's output shape, fully overwritten.
pub trait LiftOps: Backend {
    /// FLoSP lifting of one level from `scales` (see [`FlospParams`]); `mask` is `u32`.
    fn flosp(
        &mut self,
        scales: &[FlospScale<'_, Self::Tensor>],
        mask: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<FlospParams>,
    ) -> Result<()>;

    /// Softmax scale fusion of a stacked lifting output (see [`ScaleFusionParams`]).
    fn scale_fusion(
        &mut self,
        stacked: &Self::Tensor,
        w: &Self::Tensor,
        b: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<ScaleFusionParams>,
    ) -> Result<()>;

    /// FLoSP lifting with the scales stacked (`p.reduce` is [`ScaleReduce::Stack`]), then
    /// their softmax fusion with `w [S, C]`, `b [S]` ([`ScaleFusionParams`]), per voxel,
    /// without the stacked volume in memory: the output `[X, Y, Z, C]`.
    fn flosp_softmax(
        &mut self,
        scales: &[FlospScale<'_, Self::Tensor>],
        mask: &Self::Tensor,
        w: &Self::Tensor,
        b: &Self::Tensor,
        out: &mut Self::Tensor,
        p: &Checked<FlospParams>,
    ) -> Result<()>;
}

/// The oracle: plain loops on slices, `f64` arithmetic after the `f32` sample point.
pub mod reference {
    use super::{FlospParams, Sampling, ScaleFusionParams, ScaleReduce};
    use alloc::vec;
    use alloc::vec::Vec;

    /// One scale's data for [`flosp`] (and the CPU kernels): features `[h, w, C]` row-major,
    /// positions `[N, 2]`, offset `[dx, dy]`.
    #[derive(Clone, Copy, Debug, Default)]
    pub struct ScaleData<'a> {
        /// Feature elements.
        pub features: &'a [f32],
        /// `[h, w]`.
        pub size: [usize; 2],
        /// Positions, `2 N` elements.
        pub positions: &'a [f32],
        /// GDC offset.
        pub offset: [f32; 2],
    }

    /// The taps `(x, y, weight)` of sample point `(px, py)` in an `h x w` map, out-of-map taps
    /// dropped, `x` wrapped when `wrap`.
    pub fn taps(
        px: f32,
        py: f32,
        [h, w]: [usize; 2],
        sampling: Sampling,
        wrap: bool,
    ) -> Vec<(usize, usize, f64)> {
        let (px, py) = (f64::from(px), f64::from(py));
        let cand: Vec<(f64, f64, f64)> = match sampling {
            Sampling::Bilinear => {
                let (x0, y0) = (libm::floor(px), libm::floor(py));
                let (fx, fy) = (px - x0, py - y0);
                vec![
                    (x0, y0, (1.0 - fx) * (1.0 - fy)),
                    (x0 + 1.0, y0, fx * (1.0 - fy)),
                    (x0, y0 + 1.0, (1.0 - fx) * fy),
                    (x0 + 1.0, y0 + 1.0, fx * fy),
                ]
            }
            Sampling::Nearest => vec![(libm::floor(px + 0.5), libm::floor(py + 0.5), 1.0)],
        };
        cand.into_iter()
            .filter_map(|(x, y, wt)| {
                if !(0.0..h as f64).contains(&y) {
                    return None;
                }
                let x = if wrap {
                    if !x.is_finite() {
                        return None;
                    }
                    {
                        let r = libm::fmod(x, w as f64);
                        if r < 0.0 { r + w as f64 } else { r }
                    }
                } else if (0.0..w as f64).contains(&x) {
                    x
                } else {
                    return None;
                };
                Some((x as usize, y as usize, wt))
            })
            .collect()
    }

    /// FLoSP lifting (see [`FlospParams`]) into `out` (`N * S * C` or `N * C` elements).
    pub fn flosp(
        scales: &[ScaleData<'_>],
        c: usize,
        mask: &[u32],
        out: &mut [f32],
        p: &FlospParams,
    ) {
        let s_count = scales.len();
        let oc = match p.reduce {
            ScaleReduce::Stack => s_count * c,
            ScaleReduce::Sum => c,
        };
        for (n, &m) in mask.iter().enumerate() {
            let acc = voxel(scales, c, n, m, oc, p);
            for (o, a) in out[n * oc..(n + 1) * oc].iter_mut().zip(acc) {
                *o = a as f32;
            }
        }
    }

    /// Voxel `n`'s lifted features in `f64` (`oc` of them, zeros where `m` is 0).
    fn voxel(
        scales: &[ScaleData<'_>],
        c: usize,
        n: usize,
        m: u32,
        oc: usize,
        p: &FlospParams,
    ) -> Vec<f64> {
        let mut acc = vec![0.0f64; oc];
        if m != 0 {
            for (s, sd) in scales.iter().enumerate() {
                let px = sd.positions[2 * n] + sd.offset[0];
                let py = sd.positions[2 * n + 1] + sd.offset[1];
                let base = match p.reduce {
                    ScaleReduce::Stack => s * c,
                    ScaleReduce::Sum => 0,
                };
                for (x, y, wt) in taps(px, py, sd.size, p.sampling, p.wrap) {
                    let at = (y * sd.size[1] + x) * c;
                    for ch in 0..c {
                        acc[base + ch] += wt * f64::from(sd.features[at + ch]);
                    }
                }
            }
        }
        acc
    }

    /// `alpha = softmax_s(b[s] + sum_c v[s, c] w[s, c])`, `out[c] = sum_s alpha_s v[s, c]`
    /// of one voxel's stacked `v` (`S * C`).
    fn fuse(v: &[f64], w: &[f32], b: &[f32], out: &mut [f32]) {
        let s_count = b.len();
        let c = w.len() / s_count;
        let logits: Vec<f64> = (0..s_count)
            .map(|s| {
                f64::from(b[s])
                    + (0..c)
                        .map(|ch| v[s * c + ch] * f64::from(w[s * c + ch]))
                        .sum::<f64>()
            })
            .collect();
        let max = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = logits.iter().map(|&l| libm::exp(l - max)).collect();
        let z: f64 = e.iter().sum();
        for (ch, oc) in out.iter_mut().enumerate() {
            *oc = ((0..s_count).map(|s| e[s] * v[s * c + ch]).sum::<f64>() / z) as f32;
        }
    }

    /// FLoSP with stacked scales, then the softmax fusion with `w [S, C]`, `b [S]`, in `f64`
    /// throughout (the stacked features are not rounded to `f32`), into `out` (`N * C`).
    pub fn flosp_softmax(
        scales: &[ScaleData<'_>],
        c: usize,
        mask: &[u32],
        w: &[f32],
        b: &[f32],
        out: &mut [f32],
        p: &FlospParams,
    ) {
        let oc = scales.len() * c;
        for (n, &m) in mask.iter().enumerate() {
            let v = voxel(scales, c, n, m, oc, p);
            fuse(&v, w, b, &mut out[n * c..(n + 1) * c]);
        }
    }

    /// Scale fusion (see [`ScaleFusionParams`]) of `stacked` (`N * S * C`) into `out`
    /// (`N * C`), `w` `[S, C]`, `b` `[S]`.
    pub fn scale_fusion(
        stacked: &[f32],
        w: &[f32],
        b: &[f32],
        out: &mut [f32],
        p: &ScaleFusionParams,
    ) {
        let c = w.len() / p.scales;
        for (v, o) in stacked.chunks(p.scales * c).zip(out.chunks_mut(c)) {
            let v: Vec<f64> = v.iter().map(|&x| f64::from(x)).collect();
            fuse(&v, w, b, o);
        }
    }
}

impl<'a> reference::ScaleData<'a> {
    /// The slices of one scale of host tensors (`op` names the caller in an error).
    ///
    /// # Errors
    /// A dtype error where a tensor is not `f32`.
    pub fn of(s: &FlospScale<'a, HostTensor>, op: &'static str) -> Result<Self> {
        let f = s.features.shape();
        let offset = match s.offset {
            Some(o) => {
                let o = o.f32(op)?;
                [o[0], o[1]]
            }
            None => [0.0; 2],
        };
        Ok(Self {
            features: s.features.f32(op)?,
            size: [f.dims()[0], f.dims()[1]],
            positions: s.positions.f32(op)?,
            offset,
        })
    }

    /// [`Self::of`] for each of `scales` (at most [`MAX_SCALES`]), in the first entries.
    ///
    /// # Errors
    /// A dtype error where a tensor is not `f32`.
    pub fn of_each(
        scales: &[FlospScale<'a, HostTensor>],
        op: &'static str,
    ) -> Result<[Self; MAX_SCALES]> {
        let mut each = [Self::default(); MAX_SCALES];
        for (d, s) in each.iter_mut().zip(scales) {
            *d = Self::of(s, op)?;
        }
        Ok(each)
    }
}

impl LiftOps for Reference {
    fn flosp(
        &mut self,
        scales: &[FlospScale<'_, HostTensor>],
        mask: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<FlospParams>,
    ) -> Result<()> {
        const OP: &str = "flosp";
        let c = scales[0].features.shape().channels();
        let data = reference::ScaleData::of_each(scales, OP)?;
        let mask = mask.u32(OP)?;
        reference::flosp(&data[..scales.len()], c, mask, out.f32_mut(OP)?, p);
        Ok(())
    }

    fn scale_fusion(
        &mut self,
        stacked: &HostTensor,
        w: &HostTensor,
        b: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<ScaleFusionParams>,
    ) -> Result<()> {
        const OP: &str = "scale_fusion";
        reference::scale_fusion(
            stacked.f32(OP)?,
            w.f32(OP)?,
            b.f32(OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn flosp_softmax(
        &mut self,
        scales: &[FlospScale<'_, HostTensor>],
        mask: &HostTensor,
        w: &HostTensor,
        b: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<FlospParams>,
    ) -> Result<()> {
        const OP: &str = "flosp_softmax";
        let c = scales[0].features.shape().channels();
        let data = reference::ScaleData::of_each(scales, OP)?;
        let (mask, w, b) = (mask.u32(OP)?, w.f32(OP)?, b.f32(OP)?);
        reference::flosp_softmax(&data[..scales.len()], c, mask, w, b, out.f32_mut(OP)?, p);
        Ok(())
    }
}
