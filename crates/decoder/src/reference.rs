//! The oracle: every [`Ops3d`] op as plain loops on row-major slices, accumulating in `f64`,
//! rounding to `f32` once at the end; and [`Ops3d`] for [`tensor::Reference`].

use alloc::vec;
use alloc::vec::Vec;

use nn2d::reference::{matmul_bias_act, mlp, pool, sigmoid, upsample_linear, upsample_linear_add};
use nn2d::{Activation, Mlp, UpsampleParams};
use tensor::{Checked, HostTensor, Reference, Result};

use crate::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams, Ops3d,
    Routing,
};

/// Geometry of a cubic convolution over `[X, Y, Z, .]`.
#[derive(Clone, Copy, Debug)]
pub struct Conv3dGeometry {
    /// Input spatial dims.
    pub input: [usize; 3],
    /// Output spatial dims.
    pub output: [usize; 3],
    /// Kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding.
    pub padding: usize,
}

impl Conv3dGeometry {
    /// The geometry of a convolution of `x [X, Y, Z, .]` into `out [Xo, Yo, Zo, .]`.
    pub fn of(
        x: tensor::Shape,
        out: tensor::Shape,
        kernel: usize,
        stride: usize,
        padding: usize,
    ) -> Self {
        Self {
            input: dims3(x),
            output: dims3(out),
            kernel,
            stride,
            padding,
        }
    }

    /// For each output voxel (C order) and each tap `t` (C order over `[K, K, K]`), the
    /// linear input voxel, or `None` in the padding.
    pub fn source(&self, out_voxel: usize, tap: usize) -> Option<usize> {
        let [_, oy, oz] = self.output;
        let o = [out_voxel / (oy * oz), out_voxel / oz % oy, out_voxel % oz];
        let k = self.kernel;
        let t = [tap / (k * k), tap / k % k, tap % k];
        let mut lin = 0;
        for a in 0..3 {
            let i = (o[a] * self.stride + t[a]) as isize - self.padding as isize;
            if i < 0 || i >= self.input[a] as isize {
                return None;
            }
            lin = lin * self.input[a] + i as usize;
        }
        Some(lin)
    }

    /// Number of output voxels.
    pub fn out_voxels(&self) -> usize {
        self.output.iter().product()
    }
}

/// Depthwise conv3d: `out[v, c] = act(bias[c] + sum_t x[src(v, t), c] w[t, c])`.
pub fn depthwise_conv3d(
    x: &[f32],
    c: usize,
    w: &[f32],
    bias: Option<&[f32]>,
    g: &Conv3dGeometry,
    act: Activation,
    out: &mut [f32],
) {
    let taps = g.kernel.pow(3);
    for v in 0..g.out_voxels() {
        for ch in 0..c {
            let mut acc = bias.map_or(0.0, |b| f64::from(b[ch]));
            for t in 0..taps {
                if let Some(s) = g.source(v, t) {
                    acc += f64::from(x[s * c + ch]) * f64::from(w[t * c + ch]);
                }
            }
            out[v * c + ch] = act.apply(acc) as f32;
        }
    }
}

/// Depthwise conv3d, then the pointwise conv, then `+ x` when `residual`, in `f64`
/// throughout: `h[v, c] = act(b_dw[c] + sum_t x[src(v, t), c] w_dw[t, c])`,
/// `out[v, o] = b_pw[o] + sum_c h[v, c] w_pw[c, o] (+ x[v, o])`.
#[allow(clippy::too_many_arguments)]
pub fn depthwise_pointwise3d(
    x: &[f32],
    c: usize,
    w_dw: &[f32],
    b_dw: &[f32],
    w_pw: &[f32],
    b_pw: &[f32],
    residual: bool,
    g: &Conv3dGeometry,
    act: Activation,
    out: &mut [f32],
) {
    let (taps, cout) = (g.kernel.pow(3), b_pw.len());
    let mut h = vec![0.0f64; c];
    for v in 0..g.out_voxels() {
        for (ch, hc) in h.iter_mut().enumerate() {
            let mut acc = f64::from(b_dw[ch]);
            for t in 0..taps {
                if let Some(s) = g.source(v, t) {
                    acc += f64::from(x[s * c + ch]) * f64::from(w_dw[t * c + ch]);
                }
            }
            *hc = act.apply(acc);
        }
        for o in 0..cout {
            let mut acc = f64::from(b_pw[o]);
            for (ch, &hc) in h.iter().enumerate() {
                acc += hc * f64::from(w_pw[ch * cout + o]);
            }
            if residual {
                acc += f64::from(x[v * c + o]);
            }
            out[v * cout + o] = acc as f32;
        }
    }
}

/// Dense conv3d: `out[v, o] = act(bias[o] + sum_{t, c} x[src(v, t), c] w[t, c, o])`, in `f64`
/// (the output before rounding, for callers that keep going).
pub fn conv3d_f64(
    x: &[f32],
    cin: usize,
    w: &[f32],
    cout: usize,
    bias: Option<&[f32]>,
    g: &Conv3dGeometry,
    act: Activation,
) -> Vec<f64> {
    let taps = g.kernel.pow(3);
    let mut out = vec![0.0; g.out_voxels() * cout];
    for v in 0..g.out_voxels() {
        for o in 0..cout {
            let mut acc = bias.map_or(0.0, |b| f64::from(b[o]));
            for t in 0..taps {
                if let Some(s) = g.source(v, t) {
                    for ci in 0..cin {
                        acc += f64::from(x[s * cin + ci]) * f64::from(w[(t * cin + ci) * cout + o]);
                    }
                }
            }
            out[v * cout + o] = act.apply(acc);
        }
    }
    out
}

/// Gather: `out[n] = src[index[n]]`, zeros for out-of-range indices (`u32::MAX` included).
pub fn gather(src: &[f32], c: usize, index: &[u32], out: &mut [f32]) {
    let n_src = src.len() / c;
    for (o, &i) in out.chunks_mut(c).zip(index) {
        let i = i as usize;
        if i < n_src {
            o.copy_from_slice(&src[i * c..(i + 1) * c]);
        } else {
            o.fill(0.0);
        }
    }
}

/// CBAM channel attention of `x [..., c]`.
pub fn cbam_channel(x: &[f32], c: usize, m: Mlp<'_, [f32]>, act: Activation, out: &mut [f32]) {
    let (avg, max) = pool(x, c);
    let (ma, mm) = (mlp(&avg, m, act), mlp(&max, m, act));
    let a: Vec<f64> = ma.iter().zip(&mm).map(|(p, q)| sigmoid(p + q)).collect();
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        *o = (f64::from(v) * a[i % c]) as f32;
    }
}

/// CBAM spatial attention of `x [d..., c]` with `w [k, k, k, 2, 1]`, `b [1]`.
pub fn cbam_spatial(
    x: &[f32],
    dims: [usize; 3],
    c: usize,
    w: &[f32],
    b: f32,
    kernel: usize,
    out: &mut [f32],
) {
    // The pooled map is rounded to f32, as every backend stores it.
    let pooled: Vec<f32> = x
        .chunks(c)
        .flat_map(|v| {
            let mean = v.iter().map(|&a| f64::from(a)).sum::<f64>() / c as f64;
            let max = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            [mean as f32, max]
        })
        .collect();
    let g = Conv3dGeometry {
        input: dims,
        output: dims,
        kernel,
        stride: 1,
        padding: kernel / 2,
    };
    let a = conv3d_f64(&pooled, 2, w, 1, Some(&[b]), &g, Activation::Sigmoid);
    for (i, (o, &v)) in out.iter_mut().zip(x).enumerate() {
        *o = (f64::from(v) * a[i / c]) as f32;
    }
}

/// GradEnergy3D of `x [d..., c]` into `out [d..., 1]`.
pub fn grad_energy(x: &[f32], dims: [usize; 3], c: usize, out: &mut [f32]) {
    let [nx, ny, nz] = dims;
    let at =
        |i: usize, j: usize, k: usize, ch: usize| f64::from(x[((i * ny + j) * nz + k) * c + ch]);
    for i in 0..nx {
        for j in 0..ny {
            for k in 0..nz {
                let mut e = 0.0;
                for ch in 0..c {
                    let dx = (at((i + 1).min(nx - 1), j, k, ch)
                        - at(i.saturating_sub(1), j, k, ch))
                        / 2.0;
                    let dy = (at(i, (j + 1).min(ny - 1), k, ch)
                        - at(i, j.saturating_sub(1), k, ch))
                        / 2.0;
                    let dz = (at(i, j, (k + 1).min(nz - 1), ch)
                        - at(i, j, k.saturating_sub(1), ch))
                        / 2.0;
                    e += dx * dx + dy * dy + dz * dz;
                }
                out[(i * ny + j) * nz + k] = (e / c as f64) as f32;
            }
        }
    }
}

/// Gate weights of one voxel's logits.
pub fn gate_weights(logits: &[f32], routing: Routing) -> Vec<f64> {
    let k = logits.len();
    let softmax = |keep: &[bool]| {
        let max = (0..k)
            .filter(|&i| keep[i])
            .map(|i| f64::from(logits[i]))
            .fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = (0..k)
            .map(|i| {
                if keep[i] {
                    libm::exp(f64::from(logits[i]) - max)
                } else {
                    0.0
                }
            })
            .collect();
        let z: f64 = e.iter().sum();
        e.into_iter().map(|v| v / z).collect::<Vec<f64>>()
    };
    match routing {
        Routing::Softmax => softmax(&vec![true; k]),
        Routing::Uniform => vec![1.0 / k as f64; k],
        Routing::TopK(top) => {
            // Rank of each expert: how many beat it (greater, or equal with a lower index).
            let keep: Vec<bool> = (0..k)
                .map(|i| {
                    (0..k)
                        .filter(|&j| logits[j] > logits[i] || (logits[j] == logits[i] && j < i))
                        .count()
                        < top
                })
                .collect();
            softmax(&keep)
        }
    }
}

/// Expert mixture of `y [..., c]` with `gates [..., k]` and stacked expert weights.
pub fn expert_mixture(
    y: &[f32],
    c: usize,
    gates: &[f32],
    k: usize,
    e: Mlp<'_, [f32]>,
    act: Activation,
    out: &mut [f32],
) {
    let Mlp { w1, b1, w2, b2 } = e;
    let h = b1.len() / k;
    for ((yv, g), o) in y.chunks(c).zip(gates.chunks(k)).zip(out.chunks_mut(c)) {
        let v: Vec<f64> = yv.iter().map(|&a| f64::from(a)).collect();
        let mut acc = v.clone();
        for e in 0..k {
            let expert = Mlp {
                w1: &w1[e * c * h..(e + 1) * c * h],
                b1: &b1[e * h..(e + 1) * h],
                w2: &w2[e * h * c..(e + 1) * h * c],
                b2: &b2[e * c..(e + 1) * c],
            };
            let m = mlp(&v, expert, act);
            for (a, mv) in acc.iter_mut().zip(m) {
                *a += f64::from(g[e]) * mv;
            }
        }
        for (oc, a) in o.iter_mut().zip(acc) {
            *oc = a as f32;
        }
    }
}

/// Argmax over channels (first maximum wins).
pub fn argmax(x: &[f32], c: usize, out: &mut [u8]) {
    for (v, o) in x.chunks(c).zip(out) {
        let mut best = 0;
        for (i, &a) in v.iter().enumerate() {
            if a > v[best] {
                best = i;
            }
        }
        *o = best as u8;
    }
}

fn dims3(s: tensor::Shape) -> [usize; 3] {
    [s.dims()[0], s.dims()[1], s.dims()[2]]
}

impl Ops3d for Reference {
    fn depthwise_pointwise3d(
        &mut self,
        x: &HostTensor,
        w_dw: &HostTensor,
        b_dw: &HostTensor,
        w_pw: &HostTensor,
        b_pw: &HostTensor,
        residual: bool,
        out: &mut HostTensor,
        p: &Checked<DepthwisePointwise3dParams>,
    ) -> Result<()> {
        const OP: &str = "depthwise_pointwise3d";
        let d = p.dw;
        let g = Conv3dGeometry::of(x.shape(), out.shape(), d.kernel, d.stride, d.padding);
        depthwise_pointwise3d(
            x.f32(OP)?,
            x.shape().channels(),
            w_dw.f32(OP)?,
            b_dw.f32(OP)?,
            w_pw.f32(OP)?,
            b_pw.f32(OP)?,
            residual,
            &g,
            d.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn depthwise_conv3d(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<DepthwiseConv3dParams>,
    ) -> Result<()> {
        const OP: &str = "depthwise_conv3d";
        let want = out.shape();
        let g = Conv3dGeometry::of(x.shape(), want, p.kernel, p.stride, p.padding);
        let bias = HostTensor::opt_f32(bias, OP)?;
        depthwise_conv3d(
            x.f32(OP)?,
            want.channels(),
            w.f32(OP)?,
            bias,
            &g,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn conv3d(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<Conv3dParams>,
    ) -> Result<()> {
        const OP: &str = "conv3d";
        let want = out.shape();
        let g = Conv3dGeometry::of(x.shape(), want, p.kernel, p.stride, p.padding);
        let bias = HostTensor::opt_f32(bias, OP)?;
        let r = conv3d_f64(
            x.f32(OP)?,
            x.shape().channels(),
            w.f32(OP)?,
            want.channels(),
            bias,
            &g,
            p.act,
        );
        for (o, v) in out.f32_mut(OP)?.iter_mut().zip(r) {
            *o = v as f32;
        }
        Ok(())
    }

    fn upsample_trilinear(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        const OP: &str = "upsample_trilinear";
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

    fn upsample_add(
        &mut self,
        x: &HostTensor,
        skip: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        const OP: &str = "upsample_add";
        let want = out.shape();
        upsample_linear_add(
            x.f32(OP)?,
            x.shape().spatial(),
            want.channels(),
            p.factor,
            Some(skip.f32(OP)?),
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn gather(
        &mut self,
        src: &HostTensor,
        index: &HostTensor,
        out: &mut HostTensor,
        _p: &Checked<GatherParams>,
    ) -> Result<()> {
        const OP: &str = "gather";
        let want = out.shape();
        gather(
            src.f32(OP)?,
            want.channels(),
            index.u32(OP)?,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn gather_pointwise(
        &mut self,
        src: &HostTensor,
        index: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<GatherPointwiseParams>,
    ) -> Result<()> {
        const OP: &str = "gather_pointwise";
        let (c, idx) = (src.shape().channels(), index.u32(OP)?);
        // the gather copies: the rows the pointwise conv reads are exact
        let mut rows = vec![0.0f32; idx.len() * c];
        gather(src.f32(OP)?, c, idx, &mut rows);
        let cout = out.shape().channels();
        let b = HostTensor::opt_f32(bias, OP)?;
        matmul_bias_act(
            &rows,
            c,
            w.f32(OP)?,
            cout,
            b,
            p.pointwise.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn gather_concat_pointwise(
        &mut self,
        a: &HostTensor,
        src: &HostTensor,
        index: &HostTensor,
        w: &HostTensor,
        bias: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &Checked<GatherConcatPointwiseParams>,
    ) -> Result<()> {
        const OP: &str = "gather_concat_pointwise";
        let (ca, cs, idx) = (a.shape().channels(), src.shape().channels(), index.u32(OP)?);
        // the concatenation and the gather copy: the rows the pointwise conv reads are exact
        let (k, xs) = (ca + cs, src.f32(OP)?);
        let mut rows = vec![0.0f32; idx.len() * k];
        let rows_of_a = a.f32(OP)?.chunks_exact(ca);
        for ((row, ar), i) in rows.chunks_exact_mut(k).zip(rows_of_a).zip(idx.chunks(1)) {
            row[..ca].copy_from_slice(ar);
            gather(xs, cs, i, &mut row[ca..]);
        }
        let cout = out.shape().channels();
        let b = HostTensor::opt_f32(bias, OP)?;
        matmul_bias_act(
            &rows,
            k,
            w.f32(OP)?,
            cout,
            b,
            p.pointwise.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn cbam_channel(
        &mut self,
        x: &HostTensor,
        m: Mlp<'_, HostTensor>,
        out: &mut HostTensor,
        p: &Checked<CbamChannelParams>,
    ) -> Result<()> {
        const OP: &str = "cbam_channel";
        let want = out.shape();
        cbam_channel(
            x.f32(OP)?,
            want.channels(),
            m.slices(OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn cbam_spatial(
        &mut self,
        x: &HostTensor,
        w: &HostTensor,
        b: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<CbamSpatialParams>,
    ) -> Result<()> {
        const OP: &str = "cbam_spatial";
        let want = out.shape();
        cbam_spatial(
            x.f32(OP)?,
            dims3(want),
            want.channels(),
            w.f32(OP)?,
            b.f32(OP)?[0],
            p.kernel,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn cbam(
        &mut self,
        x: &HostTensor,
        m: Mlp<'_, HostTensor>,
        w: &HostTensor,
        b: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<CbamParams>,
    ) -> Result<()> {
        const OP: &str = "cbam";
        let want = out.shape();
        let (xs, c) = (x.f32(OP)?, want.channels());
        // the channel-attended volume rounded to f32, as the two ops store it
        let mut attended = vec![0.0f32; xs.len()];
        cbam_channel(xs, c, m.slices(OP)?, p.channel.act, &mut attended);
        let (k, o) = (p.spatial.kernel, out.f32_mut(OP)?);
        cbam_spatial(&attended, dims3(want), c, w.f32(OP)?, b.f32(OP)?[0], k, o);
        Ok(())
    }

    fn grad_energy(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        _p: &Checked<GradEnergyParams>,
    ) -> Result<()> {
        const OP: &str = "grad_energy";
        let want = out.shape();
        grad_energy(
            x.f32(OP)?,
            dims3(want),
            x.shape().channels(),
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn gate(
        &mut self,
        logits: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<GateParams>,
    ) -> Result<()> {
        const OP: &str = "gate";
        let want = out.shape();
        let k = want.channels();
        for (l, o) in logits
            .f32(OP)?
            .chunks(k)
            .zip(out.f32_mut(OP)?.chunks_mut(k))
        {
            for (oc, g) in o.iter_mut().zip(gate_weights(l, p.routing)) {
                *oc = g as f32;
            }
        }
        Ok(())
    }

    fn expert_mixture(
        &mut self,
        y: &HostTensor,
        gates: &HostTensor,
        e: Mlp<'_, HostTensor>,
        out: &mut HostTensor,
        p: &Checked<ExpertMixtureParams>,
    ) -> Result<()> {
        const OP: &str = "expert_mixture";
        let want = out.shape();
        let (c, k) = (want.channels(), gates.shape().channels());
        expert_mixture(
            y.f32(OP)?,
            c,
            gates.f32(OP)?,
            k,
            e.slices(OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

    fn argmax(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        _p: &Checked<ArgmaxParams>,
    ) -> Result<()> {
        const OP: &str = "argmax";
        argmax(x.f32(OP)?, x.shape().channels(), out.u8_mut(OP)?);
        Ok(())
    }
}
