//! The oracle: every [`Ops2d`] op as plain loops on row-major slices, accumulating in `f64`,
//! rounding to `f32` once at the end; and [`Ops2d`] for [`tensor::Reference`].

use alloc::vec;
use alloc::vec::Vec;

use tensor::{Checked, HostTensor, Reference, Result};

use crate::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams,
    ConcatParams, Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, Mlp, Ops2d, PointwiseParams, PoolKind,
    SqueezeExciteParams, SqueezeExciteProjectParams, UpsampleParams,
};

/// `[H, W, C]` of a rank-3 map (the op checked the rank).
fn dims3(s: tensor::Shape) -> [usize; 3] {
    let d = s.dims();
    [d[0], d[1], d[2]]
}

fn bias_at(bias: Option<&[f32]>, o: usize) -> f64 {
    bias.map_or(0.0, |b| f64::from(b[o]))
}

/// `bias[o] + sum_c x[c] w[c, o]` in `f64`, for one row `x` and `w [x.len(), cout]`.
fn affine_at(x: &[f32], w: &[f32], cout: usize, bias: Option<&[f32]>, o: usize) -> f64 {
    bias_at(bias, o)
        + x.iter()
            .enumerate()
            .map(|(c, &v)| f64::from(v) * f64::from(w[c * cout + o]))
            .sum::<f64>()
}

/// Dense conv2d of `x [h, w, cin]` with `w [k, k, cin, cout]` into `out [ho, wo, cout]`.
pub fn conv2d(
    x: &[f32],
    [h, wd, cin]: [usize; 3],
    w: &[f32],
    cout: usize,
    bias: Option<&[f32]>,
    out: &mut [f32],
    p: &Conv2dParams,
) {
    let (k, s, pad) = (p.kernel, p.stride, p.padding as isize);
    let wo = (wd + 2 * p.padding - k) / s + 1;
    for (oi, o_px) in out.chunks_mut(cout).enumerate() {
        let (oy, ox) = (oi / wo, oi % wo);
        for (o, ov) in o_px.iter_mut().enumerate() {
            let mut acc = bias_at(bias, o);
            for i in 0..k {
                for j in 0..k {
                    let y = (oy * s + i) as isize - pad;
                    let xx = (ox * s + j) as isize - pad;
                    if y < 0 || xx < 0 || y >= h as isize || xx >= wd as isize {
                        continue;
                    }
                    let at = (y as usize * wd + xx as usize) * cin;
                    for c in 0..cin {
                        acc +=
                            f64::from(x[at + c]) * f64::from(w[((i * k + j) * cin + c) * cout + o]);
                    }
                }
            }
            *ov = p.act.apply(acc) as f32;
        }
    }
}

/// Depthwise conv2d of `x [h, w, c]` with `w [k, k, c]` into `out [ho, wo, c]`.
pub fn depthwise_conv2d(
    x: &[f32],
    dims: [usize; 3],
    w: &[f32],
    bias: Option<&[f32]>,
    out: &mut [f32],
    p: &DepthwiseConv2dParams,
) {
    depthwise_of(|i| f64::from(x[i]), dims, w, bias, out, p);
}

/// [`depthwise_conv2d`] of the map whose element `i` is `x(i)`.
fn depthwise_of(
    x: impl Fn(usize) -> f64,
    [h, wd, c]: [usize; 3],
    w: &[f32],
    bias: Option<&[f32]>,
    out: &mut [f32],
    p: &DepthwiseConv2dParams,
) {
    let (k, s, pad) = (p.kernel, p.stride, p.padding as isize);
    let wo = (wd + 2 * p.padding - k) / s + 1;
    for (oi, o_px) in out.chunks_mut(c).enumerate() {
        let (oy, ox) = (oi / wo, oi % wo);
        for (ch, ov) in o_px.iter_mut().enumerate() {
            let mut acc = bias_at(bias, ch);
            for i in 0..k {
                for j in 0..k {
                    let y = (oy * s + i) as isize - pad;
                    let xx = (ox * s + j) as isize - pad;
                    if y < 0 || xx < 0 || y >= h as isize || xx >= wd as isize {
                        continue;
                    }
                    acc += x((y as usize * wd + xx as usize) * c + ch)
                        * f64::from(w[(i * k + j) * c + ch]);
                }
            }
            *ov = p.act.apply(acc) as f32;
        }
    }
}

/// The expand conv `e = act_e(x w_e + b_e)` of `x [h, w, cin]` (`w_e [cin, c]`), then the
/// depthwise conv of `e` with `w_d [k, k, c]` and `b_d` into `out [ho, wo, c]`, all in `f64`
/// (`e` is not rounded to `f32`).
#[allow(clippy::too_many_arguments)]
pub fn expand_depthwise2d(
    x: &[f32],
    [h, wd, cin]: [usize; 3],
    w_e: &[f32],
    b_e: &[f32],
    w_d: &[f32],
    b_d: &[f32],
    out: &mut [f32],
    p: &ExpandDepthwise2dParams,
) {
    let c = b_e.len();
    let e: Vec<f64> = x
        .chunks(cin)
        .flat_map(|xr| (0..c).map(move |o| affine_at(xr, w_e, c, Some(b_e), o)))
        .map(|v| p.expand.act.apply(v))
        .collect();
    depthwise_of(|i| e[i], [h, wd, c], w_d, Some(b_d), out, &p.dw);
}

/// `out[n, o] = act(bias[o] + sum_c x[n, c] w[c, o])` (pointwise and linear).
pub fn matmul_bias_act(
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    bias: Option<&[f32]>,
    act: Activation,
    out: &mut [f32],
) {
    for (xr, or) in x.chunks(cin).zip(out.chunks_mut(cout)) {
        for (o, ov) in or.iter_mut().enumerate() {
            *ov = act.apply(affine_at(xr, w, cout, bias, o)) as f32;
        }
    }
}

/// `out = act(x * scale[c] + shift[c])` on `[..., c]` (bias_act: `scale = 1`; batch_norm).
pub fn affine_act(
    x: &[f32],
    c: usize,
    scale: Option<&[f32]>,
    shift: Option<&[f32]>,
    act: Activation,
    out: &mut [f32],
) {
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        let ch = i % c;
        let s = scale.map_or(1.0, |s| f64::from(s[ch]));
        *o = act.apply(f64::from(v) * s + bias_at(shift, ch)) as f32;
    }
}

/// GroupNorm of `x [..., c]` (two passes in `f64`).
pub fn group_norm(
    x: &[f32],
    c: usize,
    gamma: &[f32],
    beta: &[f32],
    out: &mut [f32],
    p: &GroupNormParams,
) {
    let cg = c / p.groups;
    let n = x.len() / c;
    for g in 0..p.groups {
        let vals =
            || (0..n).flat_map(move |i| (0..cg).map(move |j| f64::from(x[i * c + g * cg + j])));
        let count = (n * cg) as f64;
        let mean = vals().sum::<f64>() / count;
        let var = vals().map(|v| (v - mean) * (v - mean)).sum::<f64>() / count;
        let inv = 1.0 / libm::sqrt(var + f64::from(p.eps));
        for i in 0..n {
            for j in 0..cg {
                let ch = g * cg + j;
                let xh = (f64::from(x[i * c + ch]) - mean) * inv;
                out[i * c + ch] =
                    p.act.apply(xh * f64::from(gamma[ch]) + f64::from(beta[ch])) as f32;
            }
        }
    }
}

/// Global average and maximum of `x [..., c]` per channel, in `f64`.
pub fn pool(x: &[f32], c: usize) -> (Vec<f64>, Vec<f64>) {
    let n = x.len() / c;
    let mut sum = vec![0.0f64; c];
    let mut max = vec![f64::NEG_INFINITY; c];
    for px in x.chunks(c) {
        for ch in 0..c {
            let v = f64::from(px[ch]);
            sum[ch] += v;
            max[ch] = max[ch].max(v);
        }
    }
    (sum.into_iter().map(|s| s / n as f64).collect(), max)
}

/// The two-layer MLP `w2 act(w1 v + b1) + b2` on one vector, in `f64` (`w1 [c, h]`,
/// `w2 [h, c]`).
pub fn mlp(v: &[f64], m: Mlp<'_, [f32]>, act: Activation) -> Vec<f64> {
    let (mut hidden, mut out) = (vec![0.0; m.b1.len()], vec![0.0; v.len()]);
    mlp_into(v, m, act, &mut hidden, &mut out);
    out
}

/// [`mlp`] into caller storage, allocating nothing: `hidden` holds `h` values, `out` `c`.
/// Each layer's sums go through the weights row by row, every output summed in input order.
pub fn mlp_into(
    v: &[f64],
    m: Mlp<'_, [f32]>,
    act: Activation,
    hidden: &mut [f64],
    out: &mut [f64],
) {
    let Mlp { w1, b1, w2, b2 } = m;
    let (c, h) = (v.len(), b1.len());
    let hidden = &mut hidden[..h];
    dot_rows(v, w1, hidden);
    for (hj, &b) in hidden.iter_mut().zip(b1) {
        *hj = act.apply(f64::from(b) + *hj);
    }
    let out = &mut out[..c];
    dot_rows(hidden, w2, out);
    for (o, &b) in out.iter_mut().zip(b2) {
        *o += f64::from(b);
    }
}

/// `acc[j] = sum_i x[i] w[i n + j]` (`n = acc.len()`) in `f64`, each sum from `-0.0` (the
/// neutral of `Iterator::sum`) in the order of `i`: the row `i` of `w` is added to every
/// sum before the next, so the loop over `j` runs in vectors.
fn dot_rows(x: &[f64], w: &[f32], acc: &mut [f64]) {
    acc.fill(-0.0);
    if acc.is_empty() {
        return;
    }
    for (&xi, row) in x.iter().zip(w.chunks_exact(acc.len())) {
        for (a, &wv) in acc.iter_mut().zip(row) {
            *a += xi * f64::from(wv);
        }
    }
}

/// `1 / (1 + exp(-x))` in `f64`.
pub fn sigmoid(x: f64) -> f64 {
    Activation::Sigmoid.apply(x)
}

/// Squeeze-excite of `x [..., c]`.
pub fn squeeze_excite(
    x: &[f32],
    c: usize,
    m: Mlp<'_, [f32]>,
    out: &mut [f32],
    p: &SqueezeExciteParams,
) {
    let (avg, _) = pool(x, c);
    let s: Vec<f64> = mlp(&avg, m, p.act).into_iter().map(sigmoid).collect();
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        *o = (f64::from(v) * s[i % c]) as f32;
    }
}

/// Squeeze-excite of `x [..., c]`, then the projection `wp [c, cout]` with `bias` and the
/// residual `resid [..., cout]` when given, all in `f64`:
/// `out[n, o] = bias[o] + sum_c x[n, c] s[c] wp[c, o] (+ resid[n, o])`.
#[allow(clippy::too_many_arguments)]
pub fn squeeze_excite_project(
    x: &[f32],
    c: usize,
    m: Mlp<'_, [f32]>,
    wp: &[f32],
    bias: &[f32],
    resid: Option<&[f32]>,
    out: &mut [f32],
    p: &SqueezeExciteProjectParams,
) {
    let cout = bias.len();
    let (avg, _) = pool(x, c);
    let s: Vec<f64> = mlp(&avg, m, p.act).into_iter().map(sigmoid).collect();
    for (n, (xr, or)) in x.chunks(c).zip(out.chunks_mut(cout)).enumerate() {
        for (o, ov) in or.iter_mut().enumerate() {
            let acc = f64::from(bias[o])
                + (0..c)
                    .map(|ch| f64::from(xr[ch]) * s[ch] * f64::from(wp[ch * cout + o]))
                    .sum::<f64>()
                + resid.map_or(0.0, |r| f64::from(r[n * cout + o]));
            *ov = acc as f32;
        }
    }
}

/// The MBConv block of `x [h, w, cin]` ([`MbConv2dParams`]): the depthwise output `d [ho, wo,
/// c]` by [`expand_depthwise2d`] (or [`depthwise_conv2d`]), rounded to `f32` as the backends
/// store it, then [`squeeze_excite_project`] with `x` as the residual when the params add it.
#[allow(clippy::too_many_arguments)]
pub fn mbconv2d(
    x: &[f32],
    dims: [usize; 3],
    expand: Option<[&[f32]; 2]>,
    w_d: &[f32],
    b_d: &[f32],
    m: Mlp<'_, [f32]>,
    wp: &[f32],
    bias: &[f32],
    out: &mut [f32],
    p: &MbConv2dParams,
) {
    let (c, cout) = (b_d.len(), bias.len());
    let mut d = vec![0.0f32; out.len() / cout * c];
    match (p.expand, expand) {
        (Some(e), Some([w_e, b_e])) => {
            let ed = ExpandDepthwise2dParams {
                expand: e,
                dw: p.dw,
            };
            expand_depthwise2d(x, dims, w_e, b_e, w_d, b_d, &mut d, &ed);
        }
        _ => depthwise_conv2d(x, dims, w_d, Some(b_d), &mut d, &p.dw),
    }
    let resid = p.residual.then_some(x);
    squeeze_excite_project(&d, c, m, wp, bias, resid, out, &p.se);
}

/// The two source indices and the weight of the upper one, for output index `o` of an
/// `align_corners=False` linear upsampling by `factor` of an axis of length `n`.
pub fn linear_source(o: usize, n: usize, factor: usize) -> (usize, usize, f64) {
    let src = ((o as f64 + 0.5) / factor as f64 - 0.5).max(0.0);
    let i0 = (libm::floor(src) as usize).min(n - 1);
    let i1 = (i0 + 1).min(n - 1);
    (i0, i1, src - i0 as f64)
}

/// Multilinear `align_corners=False` upsampling by `factor` of `x [spatial..., c]` (bilinear
/// for 2 spatial axes, trilinear for 3) into `out`.
pub fn upsample_linear(x: &[f32], spatial: &[usize], c: usize, factor: usize, out: &mut [f32]) {
    upsample_linear_add(x, spatial, c, factor, None, out);
}

/// [`upsample_linear`], plus `skip` (of `out`'s shape) where given: `out = up(x) + skip`,
/// summed in `f64` and rounded once.
pub fn upsample_linear_add(
    x: &[f32],
    spatial: &[usize],
    c: usize,
    factor: usize,
    skip: Option<&[f32]>,
    out: &mut [f32],
) {
    let d = spatial.len();
    let out_dims: Vec<usize> = spatial.iter().map(|&n| n * factor).collect();
    let npos: usize = out_dims.iter().product();
    for pos in 0..npos {
        // Output multi-index (C order), then each axis's two sources.
        let mut rem = pos;
        let mut src = vec![(0usize, 0usize, 0.0f64); d];
        for a in (0..d).rev() {
            let o = rem % out_dims[a];
            rem /= out_dims[a];
            src[a] = linear_source(o, spatial[a], factor);
        }
        for ch in 0..c {
            let mut acc = 0.0f64;
            for corner in 0..(1usize << d) {
                let mut wt = 1.0;
                let mut lin = 0;
                for (a, &(i0, i1, f)) in src.iter().enumerate() {
                    let upper = corner >> (d - 1 - a) & 1 == 1;
                    wt *= if upper { f } else { 1.0 - f };
                    lin = lin * spatial[a] + if upper { i1 } else { i0 };
                }
                acc += wt * f64::from(x[lin * c + ch]);
            }
            if let Some(skip) = skip {
                acc += f64::from(skip[pos * c + ch]);
            }
            out[pos * c + ch] = acc as f32;
        }
    }
}

/// Channel concatenation of `inputs` (each `[n, c_i]` row-major) into `out`.
pub fn concat(inputs: &[(&[f32], usize)], out: &mut [f32]) {
    let total: usize = inputs.iter().map(|&(_, c)| c).sum();
    for (i, o) in out.chunks_mut(total).enumerate() {
        let mut at = 0;
        for &(x, c) in inputs {
            o[at..at + c].copy_from_slice(&x[i * c..(i + 1) * c]);
            at += c;
        }
    }
}

/// The conv of `concat[a, b]` ([`ConcatConvParams`]): the concatenation, then
/// [`matmul_bias_act`] or [`conv2d`] on it (`a_dims` are `a`'s `[h, w, ca]` for a conv2d).
#[allow(clippy::too_many_arguments)]
pub fn concat_conv(
    (a, ca): (&[f32], usize),
    (b, cb): (&[f32], usize),
    a_dims: &[usize],
    w: &[f32],
    bias: Option<&[f32]>,
    out: &mut [f32],
    p: &ConcatConvParams,
) {
    let mut cat = vec![0.0f32; a.len() / ca.max(1) * (ca + cb)];
    concat(&[(a, ca), (b, cb)], &mut cat);
    match p.conv {
        ConcatConv::Pointwise(pw) => {
            let cout = w.len() / (ca + cb).max(1);
            matmul_bias_act(&cat, ca + cb, w, cout, bias, pw.act, out);
        }
        ConcatConv::Conv2d(cv) => {
            let cout = w.len() / (cv.kernel * cv.kernel * (ca + cb)).max(1);
            let dims = [a_dims[0], a_dims[1], ca + cb];
            conv2d(&cat, dims, w, cout, bias, out, &cv);
        }
    }
}

impl Ops2d for Reference {
    fn conv2d(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<Conv2dParams>,
    ) -> Result<()> {
        const OP: &str = "conv2d";
        let want = out.shape();
        conv2d(
            x.f32(OP)?,
            dims3(x.shape()),
            w.f32(OP)?,
            want.channels(),
            HostTensor::opt_f32(bias, OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn depthwise_conv2d(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<DepthwiseConv2dParams>,
    ) -> Result<()> {
        const OP: &str = "depthwise_conv2d";
        depthwise_conv2d(
            x.f32(OP)?,
            dims3(x.shape()),
            w.f32(OP)?,
            HostTensor::opt_f32(bias, OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn expand_depthwise2d(
        &mut self,
        x: &HostTensor,
        w_e: &HostTensor,
        b_e: &HostTensor,
        w_d: &HostTensor,
        b_d: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<ExpandDepthwise2dParams>,
    ) -> Result<()> {
        const OP: &str = "expand_depthwise2d";
        expand_depthwise2d(
            x.f32(OP)?,
            dims3(x.shape()),
            w_e.f32(OP)?,
            b_e.f32(OP)?,
            w_d.f32(OP)?,
            b_d.f32(OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn pointwise(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<PointwiseParams>,
    ) -> Result<()> {
        const OP: &str = "pointwise";
        let want = out.shape();
        matmul_bias_act(
            x.f32(OP)?,
            x.shape().channels(),
            w.f32(OP)?,
            want.channels(),
            HostTensor::opt_f32(bias, OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn linear(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<LinearParams>,
    ) -> Result<()> {
        const OP: &str = "linear";
        let want = out.shape();
        matmul_bias_act(
            x.f32(OP)?,
            x.shape().channels(),
            w.f32(OP)?,
            want.channels(),
            HostTensor::opt_f32(bias, OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn bias_act(
        &mut self,
        x: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<BiasActParams>,
    ) -> Result<()> {
        const OP: &str = "bias_act";
        let want = out.shape();
        affine_act(
            x.f32(OP)?,
            want.channels(),
            None,
            HostTensor::opt_f32(bias, OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn batch_norm(
        &mut self,
        x: &HostTensor,
        scale: &HostTensor,
        shift: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<BatchNormParams>,
    ) -> Result<()> {
        const OP: &str = "batch_norm";
        let want = out.shape();
        affine_act(
            x.f32(OP)?,
            want.channels(),
            Some(scale.f32(OP)?),
            Some(shift.f32(OP)?),
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn group_norm(
        &mut self,
        x: &HostTensor,
        gamma: &HostTensor,
        beta: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<GroupNormParams>,
    ) -> Result<()> {
        const OP: &str = "group_norm";
        let want = out.shape();
        group_norm(
            x.f32(OP)?,
            want.channels(),
            gamma.f32(OP)?,
            beta.f32(OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn squeeze_excite(
        &mut self,
        x: &HostTensor,
        m: Mlp<'_, HostTensor>,
        out: &mut HostTensor,
        p: &Checked<SqueezeExciteParams>,
    ) -> Result<()> {
        const OP: &str = "squeeze_excite";
        let want = out.shape();
        squeeze_excite(
            x.f32(OP)?,
            want.channels(),
            m.slices(OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn squeeze_excite_project(
        &mut self,
        x: &HostTensor,
        m: Mlp<'_, HostTensor>,
        wp: &HostTensor,
        bias: &HostTensor,
        resid: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<SqueezeExciteProjectParams>,
    ) -> Result<()> {
        const OP: &str = "squeeze_excite_project";
        squeeze_excite_project(
            x.f32(OP)?,
            x.shape().channels(),
            m.slices(OP)?,
            wp.f32(OP)?,
            bias.f32(OP)?,
            HostTensor::opt_f32(resid, OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn concat_conv(
        &mut self,
        a: &HostTensor,
        b: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<ConcatConvParams>,
    ) -> Result<()> {
        const OP: &str = "concat_conv";
        let (ca, cb) = (a.shape().channels(), b.shape().channels());
        concat_conv(
            (a.f32(OP)?, ca),
            (b.f32(OP)?, cb),
            a.shape().dims(),
            w.f32(OP)?,
            HostTensor::opt_f32(bias, OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn mbconv2d(
        &mut self,
        x: &HostTensor,
        expand: Option<[&HostTensor; 2]>,
        w_d: &HostTensor,
        b_d: &HostTensor,
        m: Mlp<'_, HostTensor>,
        wp: &HostTensor,
        bias: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<MbConv2dParams>,
    ) -> Result<()> {
        const OP: &str = "mbconv2d";
        mbconv2d(
            x.f32(OP)?,
            dims3(x.shape()),
            crate::expand_slices(expand, OP)?,
            w_d.f32(OP)?,
            b_d.f32(OP)?,
            m.slices(OP)?,
            wp.f32(OP)?,
            bias.f32(OP)?,
            out.f32_mut(OP)?,
            p,
        );
        Ok(())
    }

    fn global_pool(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<GlobalPoolParams>,
    ) -> Result<()> {
        const OP: &str = "global_pool";
        let want = out.shape();
        let (avg, max) = pool(x.f32(OP)?, want.channels());
        let v = match p.kind {
            PoolKind::Avg => avg,
            PoolKind::Max => max,
        };
        for (o, v) in out.f32_mut(OP)?.iter_mut().zip(v) {
            *o = v as f32;
        }
        Ok(())
    }

    fn upsample_bilinear(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        const OP: &str = "upsample_bilinear";
        let want = out.shape();
        upsample_linear(
            x.f32(OP)?,
            x.shape().spatial(),
            want.channels(),
            p.factor,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn concat(
        &mut self,
        inputs: &[&HostTensor],
        out: &mut HostTensor,
        _p: &Checked<ConcatParams>,
    ) -> Result<()> {
        const OP: &str = "concat";
        let parts = inputs
            .iter()
            .map(|t| Ok((t.f32(OP)?, t.shape().channels())))
            .collect::<Result<Vec<_>>>()?;
        concat(&parts, out.f32_mut(OP)?);
        Ok(())
    }

    fn add(
        &mut self,
        a: &HostTensor,
        b: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<AddParams>,
    ) -> Result<()> {
        const OP: &str = "add";
        for ((o, &x), &y) in out.f32_mut(OP)?.iter_mut().zip(a.f32(OP)?).zip(b.f32(OP)?) {
            *o = p.act.apply(f64::from(x) + f64::from(y)) as f32;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// [`mlp_into`]'s sums, row by row, have the bits of each output's dot product summed by
    /// `Iterator::sum` in input order (`b + sum`), for inputs of both signs and magnitudes
    /// apart, exact zeros and negative zeros included, and with no hidden units or channels.
    #[test]
    fn mlp_rows_sum_like_the_dot_products() {
        let mut state = 0x9e37_79b9_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let u = (state >> 8) as f32 / (1 << 24) as f32 - 0.5;
            match state % 5 {
                0 => 0.0,
                1 => -0.0,
                k => u * [1.0, 1e-4, 1e4][k as usize - 2],
            }
        };
        for (c, h) in [
            (1, 1),
            (3, 1),
            (24, 6),
            (40, 10),
            (176, 44),
            (64, 16),
            (5, 0),
            (0, 3),
        ] {
            for act in [Activation::Silu, Activation::Relu, Activation::Identity] {
                let w1: Vec<f32> = (0..c * h).map(|_| next()).collect();
                let b1: Vec<f32> = (0..h).map(|_| next()).collect();
                let w2: Vec<f32> = (0..h * c).map(|_| next()).collect();
                let b2: Vec<f32> = (0..c).map(|_| next()).collect();
                let m = Mlp::<'_, [f32]> {
                    w1: &w1,
                    b1: &b1,
                    w2: &w2,
                    b2: &b2,
                };
                for v in [
                    (0..c).map(|_| f64::from(next())).collect::<Vec<_>>(),
                    vec![-0.0; c],
                ] {
                    let hidden: Vec<f64> = (0..h)
                        .map(|j| {
                            let dot = (0..c).map(|i| v[i] * f64::from(w1[i * h + j])).sum::<f64>();
                            act.apply(f64::from(b1[j]) + dot)
                        })
                        .collect();
                    let want: Vec<u64> = (0..c)
                        .map(|o| {
                            let dot = (0..h)
                                .map(|j| hidden[j] * f64::from(w2[j * c + o]))
                                .sum::<f64>();
                            (f64::from(b2[o]) + dot).to_bits()
                        })
                        .collect();
                    let got: Vec<u64> = mlp(&v, m, act).iter().map(|x| x.to_bits()).collect();
                    assert_eq!(got, want, "c {c} h {h} {act:?}");
                }
            }
        }
    }
}
