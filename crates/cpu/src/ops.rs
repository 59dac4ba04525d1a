//! The op traits for [`Cpu`]: the kernels on the backend's thread pool. Operands arrive checked
//! (`decoder::Op::run`, [`Checked`] params), so nothing here checks shapes again.

use decoder::flosp::reference::ScaleData;
use decoder::flosp::{FlospParams, FlospScale, LiftOps, Sampling, ScaleFusionParams, ScaleReduce};
use decoder::{
    ArgmaxParams, CbamChannelParams, CbamParams, CbamSpatialParams, Conv3dParams,
    DepthwiseConv3dParams, DepthwisePointwise3dParams, ExpertMixtureParams, GateParams,
    GatherConcatPointwiseParams, GatherParams, GatherPointwiseParams, GradEnergyParams, Op, Ops3d,
    Routing,
};
use nn2d::{
    Activation, AddParams, BatchNormParams, BiasActParams, ConcatConv, ConcatConvParams,
    ConcatParams, Conv2dParams, DepthwiseConv2dParams, ExpandDepthwise2dParams, GlobalPoolParams,
    GroupNormParams, LinearParams, MbConv2dParams, Mlp, Ops2d, PointwiseParams, PoolKind,
    SqueezeExciteParams, SqueezeExciteProjectParams, UpsampleParams,
};
use rayon::prelude::*;
use tensor::{Checked, HostTensor, Result, Shape};

use crate::Cpu;
use crate::gemm::{self, Experts};
use crate::kernels::{self, ConvGeom, Source};

/// Dense convs with `cin * cout` up to this go through the depthwise kernel.
const SMALL_CONV: usize = 16;

fn dims3(s: Shape) -> [usize; 3] {
    [s.dims()[0], s.dims()[1], s.dims()[2]]
}

/// Splits `out` (rows of `row_len`) into about 8 tasks per thread and runs
/// `f(first_row, rows)` on each.
fn par_rows(threads: usize, out: &mut [f32], row_len: usize, f: impl Fn(usize, &mut [f32]) + Sync) {
    let rows = out.len() / row_len.max(1);
    let per = rows.div_ceil(threads * 8).max(1);
    out.par_chunks_mut(per * row_len.max(1))
        .enumerate()
        .for_each(|(i, o)| f(i * per, o));
}

/// The positions of one pooling row of `shape` ([`Cpu::reduce_channels`]' order): a 2D map's
/// row (`[H, W, C]`: `W`, so that an op that pools a map as it makes its rows adds in the same
/// order); any other tensor's positions in rows of `kernels::POOL_RUN`.
fn pool_row(shape: Shape) -> usize {
    match shape.dims() {
        [_, w, _] => *w,
        _ => kernels::POOL_RUN,
    }
}

/// The run sums [`Cpu::reduce_channels`] takes of a tensor of `shape` (runs times channels).
fn runs_len(shape: Shape) -> usize {
    kernels::runs_of(shape.positions(), pool_row(shape)) * shape.channels()
}

/// Zeros after the small conv's padded planes: a run rounded up to whole vectors reads at
/// most one vector's lanes past the last plane.
const PLANES_TAIL: usize = 16;

/// [`Cpu::conv_small`] for stride 1 and "same" padding, one output x-plane per task: for each
/// tap `(ci, dx, dy, dz)` the whole plane accumulates `acc[oy * SZ + oz] += w * plane_ci[ox + dx,
/// oy + dy, oz + dz]`, one contiguous run of `(Y - 1) * SZ + Z` values (rounded up to whole
/// vectors) over the padded Z length `SZ = Z + 2p` (the columns `oz >= Z` and the values
/// past the run are computed and dropped), so the loop is long, has no scalar tail and
/// vectorises (`kernels::tap_run_sum`, FMA where the CPU has it) even when `Z` is 2 to 8.
/// Where `Z` is a multiple of the vector width the plane goes row by row instead
/// (`kernels::tap_row_sum`: `acc[oy * Z + oz]`, every output an FMA, no padding column
/// computed; 8 of 14 columns at tiny's level 0). The taps are summed in the row path's order.
/// `taps` (reused storage) gets every `(co, ci)`'s tap list once, offsets relative to the
/// task's x-plane.
#[allow(clippy::too_many_arguments)]
fn conv_small_planes(
    pool: &rayon::ThreadPool,
    isa: crate::Isa,
    g: &ConvGeom,
    planes: &[f32],
    w: &[f32],
    cout: usize,
    bias: Option<&[f32]>,
    a: Activation,
    taps: &mut Vec<(usize, f32)>,
    out: &mut [f32],
) {
    let cin = g.c;
    let [sx, sy, sz] = g.padded();
    let [kx, ky, kz] = g.kernel;
    let [_, yo, zo] = g.output;
    let (plane, per) = (sx * sy * sz, g.taps());
    let run = (yo - 1) * sz + zo;
    taps.clear();
    for co in 0..cout {
        for ci in 0..cin {
            for dx in 0..kx {
                for dy in 0..ky {
                    for dz in 0..kz {
                        let wv = w[(((dx * ky + dy) * kz + dz) * cin + ci) * cout + co];
                        taps.push(((dx * sy + dy) * sz + dz, wv));
                    }
                }
            }
        }
    }
    let taps = &taps[..];
    // rows of whole vectors skip the padding columns; otherwise one run over them, rounded up
    // to whole vectors (the planes end in `PLANES_TAIL` zeros for the last one's reach)
    let by_rows = zo.is_multiple_of(isa.lanes());
    let (len, acc_row) = if by_rows {
        (yo * zo, zo)
    } else {
        (run.next_multiple_of(isa.lanes()), sz)
    };
    pool.install(|| {
        out.par_chunks_mut(yo * zo * cout)
            .enumerate()
            .for_each(|(ox, o)| {
                gemm::with_scratch(len, |acc| {
                    for co in 0..cout {
                        acc.fill(bias.map_or(0.0, |b| b[co]));
                        for ci in 0..cin {
                            let from = ci * plane + ox * sy * sz;
                            let p = &planes[from..];
                            let list = &taps[(co * cin + ci) * per..][..per];
                            if by_rows {
                                kernels::tap_row_sum(isa, p, list, sz, zo, acc);
                            } else {
                                kernels::tap_run_sum(isa, p, list, acc);
                            }
                        }
                        kernels::act1_in_place(isa, a, acc);
                        for oy in 0..yo {
                            for oz in 0..zo {
                                o[(oy * zo + oz) * cout + co] = acc[oy * acc_row + oz];
                            }
                        }
                    }
                });
            });
    });
}

impl Cpu {
    /// `self.vecs[..c] = sigmoid(mlp(avg) [+ mlp(max)])` as `f32`: the channel attention of
    /// squeeze-excite (average only) and CBAM (both), from the pooled `self.sums` over `n`
    /// positions and `self.maxes`, through the `f64` MLP (small: host code) in `self.host`.
    fn pooled_attention(
        &mut self,
        c: usize,
        n: f64,
        with_max: bool,
        m: &Mlp<'_, [f32]>,
        a: Activation,
    ) {
        let h = m.b1.len();
        self.host.resize(self.host.len().max(4 * c + h), 0.0);
        let (avg, rest) = self.host.split_at_mut(c);
        let (max, rest) = rest.split_at_mut(c);
        let (hidden, rest) = rest.split_at_mut(h);
        let (from_avg, from_max) = rest[..2 * c].split_at_mut(c);
        for (v, s) in avg.iter_mut().zip(&self.sums[..c]) {
            *v = s / n;
        }
        nn2d::reference::mlp_into(avg, *m, a, hidden, from_avg);
        if with_max {
            for (v, &mx) in max.iter_mut().zip(&self.maxes[..c]) {
                *v = f64::from(mx);
            }
            nn2d::reference::mlp_into(max, *m, a, hidden, from_max);
        }
        self.vecs.clear();
        self.vecs
            .extend(from_avg.iter().zip(from_max.iter()).map(|(&fa, &fm)| {
                nn2d::reference::sigmoid(if with_max { fa + fm } else { fa }) as f32
            }));
    }

    /// Channel sums (`f64`) and maxima of `x` (of `shape`) in `self.sums[..C]`,
    /// `self.maxes[..C]`. The sums in one order whatever the threads: per row of the map
    /// ([`pool_row`] positions), runs of `kernels::POOL_RUN` positions added in `f32`, the runs
    /// added in `f64` in order ([`kernels::channel_runs`], [`kernels::fold_runs`]).
    fn reduce_channels(&mut self, x: &[f32], shape: Shape) {
        let (c, row) = (shape.channels(), pool_row(shape));
        let rows = (x.len() / c.max(1)).div_ceil(row.max(1));
        let per = rows.div_ceil(self.threads()).max(1);
        let chunks = rows.div_ceil(per).max(1);
        let run_row = kernels::runs_per_row(row) * c;
        let isa = self.isa;
        let Self {
            pool, runs, maxes, ..
        } = self;
        runs.resize(rows * run_row, 0.0);
        maxes.clear();
        maxes.resize(chunks * c, f32::NEG_INFINITY);
        pool.install(|| {
            x.par_chunks((per * row * c).max(1))
                .zip(runs.par_chunks_mut((per * run_row).max(1)))
                .zip(maxes.par_chunks_mut(c))
                .for_each(|((xc, r), m)| kernels::channel_runs(isa, xc, c, row, r, Some(m)));
        });
        for i in 1..chunks {
            for ch in 0..c {
                maxes[ch] = maxes[ch].max(maxes[i * c + ch]);
            }
        }
        self.channel_totals(c, runs_len(shape));
    }

    /// `self.sums[..c]`: the `f64` totals of the first `len` run sums in `self.runs`
    /// ([`kernels::fold_runs`]).
    fn channel_totals(&mut self, c: usize, len: usize) {
        self.sums.resize(c, 0.0);
        kernels::fold_runs(&self.runs[..len], c, &mut self.sums);
    }

    /// `out = act(x * scale + shift)` with `scale`, `shift` at `self.vecs[..c]`,
    /// `self.vecs[c..2c]` (when `with_scale` / `with_shift`).
    fn affine_from_vecs(
        &mut self,
        x: &[f32],
        c: usize,
        with_shift: bool,
        a: Activation,
        out: &mut [f32],
    ) {
        let (isa, t) = (self.isa, self.threads());
        let scale = Some(&self.vecs[..c]);
        let shift = with_shift.then(|| &self.vecs[c..2 * c]);
        self.pool.install(|| {
            par_rows(t, out, c, |r0, o| {
                kernels::affine(isa, &x[r0 * c..r0 * c + o.len()], c, scale, shift, a, o);
            });
        });
    }

    /// CBAM's channel attention of `x` (of `shape`), `sigmoid(MLP(GAP(x)) + MLP(GMP(x)))`, in
    /// `self.vecs[..C]`.
    fn channel_attention(&mut self, xs: &[f32], shape: Shape, m: &Mlp<'_, [f32]>, a: Activation) {
        let c = shape.channels();
        self.reduce_channels(xs, shape);
        self.pooled_attention(c, (xs.len() / c) as f64, true, m, a);
    }

    /// CBAM's spatial attention of `y = x * channel[c]` (`x` without `channel`) of `shape`:
    /// `out = y * sigmoid(conv(mean_max(y), w) + b)` with the `kernel^3` conv, each `y`
    /// computed where it is read, so the results equal the scaling pass then the attention.
    #[allow(clippy::too_many_arguments)]
    fn spatial_attention(
        &mut self,
        xs: &[f32],
        channel: Option<&[f32]>,
        ws: &[f32],
        bs: &[f32],
        shape: Shape,
        kernel: usize,
        out: &mut [f32],
    ) {
        let (c, dims, n) = (shape.channels(), dims3(shape), shape.positions());
        let (isa, t) = (self.isa, self.threads());
        // the pooled map `[n, 2]`, then the attention `[n]`
        let mut maps = core::mem::take(&mut self.att);
        maps.clear();
        maps.resize(3 * n, 0.0);
        let (pooled, att) = maps.split_at_mut(2 * n);
        let g = ConvGeom {
            input: dims,
            output: dims,
            kernel: [kernel; 3],
            stride: [1; 3],
            padding: [kernel / 2; 3],
            c: 2,
        };
        self.pool.install(|| {
            par_rows(t, pooled, 2, |r0, pm| {
                let rows = &xs[r0 * c..(r0 + pm.len() / 2) * c];
                kernels::mean_max(isa, rows, c, channel, pm)
            });
        });
        self.conv_small(&g, pooled, ws, 1, Some(bs), Activation::Sigmoid, att);
        let att = &*att;
        self.pool.install(|| {
            par_rows(t, out, c, |r0, o| {
                let rows = o.len() / c;
                let x = &xs[r0 * c..(r0 + rows) * c];
                kernels::scale_rows(isa, x, c, channel, &att[r0..r0 + rows], o);
            });
        });
        self.att = maps;
    }

    fn affine_direct(
        &self,
        x: &[f32],
        c: usize,
        scale: Option<&[f32]>,
        shift: Option<&[f32]>,
        a: Activation,
        out: &mut [f32],
    ) {
        let (isa, t) = (self.isa, self.threads());
        self.pool.install(|| {
            par_rows(t, out, c, |r0, o| {
                kernels::affine(isa, &x[r0 * c..r0 * c + o.len()], c, scale, shift, a, o);
            });
        });
    }

    fn depthwise(
        &self,
        g: &ConvGeom,
        x: &[f32],
        w: &[f32],
        bias: Option<&[f32]>,
        a: Activation,
        out: &mut [f32],
    ) {
        let (isa, t) = (self.isa, self.threads());
        let row_len = g.output[2] * g.c;
        self.pool.install(|| {
            par_rows(t, out, row_len, |r0, o| {
                kernels::depthwise(isa, g, x, w, bias, a, r0, o, None, false, false)
            });
        });
    }

    /// Dense conv with few channels (`cin * cout <= SMALL_CONV`: the AMoE gate `1 -> K`,
    /// CBAM's `2 -> 1` with a 7x7x7 kernel): the input is copied once into zero-padded planes
    /// `[cin, X + 2p, Y + 2p, Z + 2p]`, then every output row `(ox, oy)` accumulates
    /// `out[oz] += w[t, ci, co] * plane_ci[ox*s + dx, oy*s + dy, oz*s + dz]` with the `oz` loop
    /// innermost and contiguous (stride 1), so it vectorises along `Z` without bounds checks;
    /// im2col + GEMM would waste its time on a 1- to 16-wide GEMM.
    #[allow(clippy::too_many_arguments)]
    fn conv_small(
        &mut self,
        g: &ConvGeom,
        x: &[f32],
        w: &[f32],
        cout: usize,
        bias: Option<&[f32]>,
        a: Activation,
        out: &mut [f32],
    ) {
        let cin = g.c;
        let [nx, ny, nz] = g.input;
        let [px, py, pz] = g.padding;
        let [sx, sy, sz] = g.padded();
        let [kx, ky, kz] = g.kernel;
        let [tx, ty, tz] = g.stride;
        let [_, yo, zo] = g.output;
        let t = self.threads();
        let Self {
            pool,
            rep,
            isa,
            taps,
            ..
        } = self;
        // each padded x-slab `(ci, i)` of the planes in parallel, zeros and all
        let plane = sx * sy * sz;
        rep.resize(cin * plane + PLANES_TAIL, 0.0);
        rep[cin * plane..].fill(0.0);
        pool.install(|| {
            rep[..cin * plane]
                .par_chunks_mut(sy * sz)
                .enumerate()
                .for_each(|(n, slab)| {
                    slab.fill(0.0);
                    let (ci, i) = (n / sx, n % sx);
                    if !(px..px + nx).contains(&i) {
                        return;
                    }
                    let xi = &x[(i - px) * ny * nz * cin..][..ny * nz * cin];
                    for (j, xj) in xi.chunks_exact(nz * cin).enumerate() {
                        let line = &mut slab[(j + py) * sz + pz..][..nz];
                        for (v, e) in line.iter_mut().zip(xj.chunks_exact(cin)) {
                            *v = e[ci];
                        }
                    }
                });
        });
        let planes = &rep[..cin * plane + PLANES_TAIL];
        let row_len = zo * cout;
        if g.is_same_stride1() {
            return conv_small_planes(pool, *isa, g, planes, w, cout, bias, a, taps, out);
        }
        pool.install(|| {
            par_rows(t, out, row_len, |r0, o| {
                gemm::with_scratch(zo, |acc| {
                    for (r, orow) in o.chunks_exact_mut(row_len).enumerate() {
                        let (ox, oy) = ((r0 + r) / yo, (r0 + r) % yo);
                        for co in 0..cout {
                            acc.fill(bias.map_or(0.0, |b| b[co]));
                            for ci in 0..cin {
                                let plane = &planes[ci * sx * sy * sz..(ci + 1) * sx * sy * sz];
                                for dx in 0..kx {
                                    for dy in 0..ky {
                                        let line = ((ox * tx + dx) * sy + oy * ty + dy) * sz;
                                        for dz in 0..kz {
                                            let wv = w[(((dx * ky + dy) * kz + dz) * cin + ci)
                                                * cout
                                                + co];
                                            if tz == 1 {
                                                let src = &plane[line + dz..line + dz + zo];
                                                for (av, &xv) in acc.iter_mut().zip(src) {
                                                    *av += wv * xv;
                                                }
                                            } else {
                                                for (oz, av) in acc.iter_mut().enumerate() {
                                                    *av += wv * plane[line + oz * tz + dz];
                                                }
                                            }
                                        }
                                    }
                                }
                            }
                            for (oz, &v) in acc.iter().enumerate() {
                                orow[oz * cout + co] = kernels::act1(a, v);
                            }
                        }
                    }
                });
            });
        });
    }

    /// Multilinear upsampling of `x` into `out`, plus `skip` where given.
    fn upsample(
        &mut self,
        x: &HostTensor,
        skip: Option<&HostTensor>,
        out: &mut HostTensor,
        p: &UpsampleParams,
    ) -> Result<()> {
        let spatial = x.shape().rank() - 1;
        let c = out.shape().channels();
        let xshape = x.shape();
        let d = xshape.spatial();
        let dims = if spatial == 2 {
            [1, d[0], d[1]]
        } else {
            [d[0], d[1], d[2]]
        };
        let f = p.factor;
        self.sources.clear();
        for (axis, &n) in dims.iter().enumerate() {
            let len = if spatial == 2 && axis == 0 { 1 } else { n * f };
            let fa = if spatial == 2 && axis == 0 { 1 } else { f };
            self.sources.extend((0..len).map(|o| Source::new(o, n, fa)));
        }
        let ox = if spatial == 2 { 1 } else { dims[0] * f };
        let (sx, rest) = self.sources.split_at(ox);
        let (sy, sz) = rest.split_at(dims[1] * f);
        let (isa, t) = (self.isa, self.threads());
        let xs = x.f32("upsample")?;
        let skip = HostTensor::opt_f32(skip, "upsample")?;
        let o = out.f32_mut("upsample")?;
        self.pool.install(|| {
            par_rows(t, o, sz.len() * c, |r0, o| {
                kernels::upsample(isa, xs, dims, c, sx, sy, sz, skip, r0, o)
            });
        });
        Ok(())
    }
}

impl Ops2d for Cpu {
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
        let cin = x.shape().channels();
        let g = ConvGeom::planar(x.shape(), want, p.kernel, p.stride, p.padding, cin);
        let (xs, ws, b) = (x.f32(OP)?, w.f32(OP)?, HostTensor::opt_f32(bias, OP)?);
        let o = out.f32_mut(OP)?;
        let isa = self.isa;
        self.pool.install(|| {
            if p.kernel == 1 && p.stride == 1 && p.padding == 0 {
                gemm::gemm_bias_act(isa, xs, cin, ws, want.channels(), b, p.act, o);
            } else {
                gemm::conv_dense(isa, &g, xs, ws, want.channels(), b, p.act, o);
            }
        });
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
        let want = out.shape();
        let (ca, cb, m) = (a.shape().channels(), b.shape().channels(), want.channels());
        let (sa, sb) = ((a.f32(OP)?, ca), (b.f32(OP)?, cb));
        let (ws, bs, o) = (w.f32(OP)?, HostTensor::opt_f32(bias, OP)?, out.f32_mut(OP)?);
        let isa = self.isa;
        let (g, act) = match p.conv {
            ConcatConv::Pointwise(pw) => (None, pw.act),
            ConcatConv::Conv2d(cv) => {
                let (k, st, pad) = (cv.kernel, cv.stride, cv.padding);
                let g = ConvGeom::planar(a.shape(), want, k, st, pad, ca + cb);
                (Some(g), cv.act)
            }
        };
        self.pool
            .install(|| gemm::gemm_concat(isa, g.as_ref(), sa, sb, ws, m, bs, act, o));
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
        let want = out.shape();
        let c = x.shape().channels();
        let g = ConvGeom::planar(x.shape(), want, p.kernel, p.stride, p.padding, c);
        self.depthwise(
            &g,
            x.f32(OP)?,
            w.f32(OP)?,
            HostTensor::opt_f32(bias, OP)?,
            p.act,
            out.f32_mut(OP)?,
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
        let want = out.shape();
        let (d, cin, c) = (p.dw, x.shape().channels(), want.channels());
        let g = ConvGeom::planar(x.shape(), want, d.kernel, d.stride, d.padding, c);
        let (xs, we, be) = (x.f32(OP)?, w_e.f32(OP)?, b_e.f32(OP)?);
        let (wdw, bdw, o) = (w_d.f32(OP)?, b_d.f32(OP)?, out.f32_mut(OP)?);
        let (isa, ea) = (self.isa, p.expand.act);
        self.pool.install(|| {
            gemm::expand_depthwise(isa, &g, xs, cin, we, be, ea, wdw, bdw, d.act, o, None);
        });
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
        let (xs, ws, b) = (x.f32(OP)?, w.f32(OP)?, HostTensor::opt_f32(bias, OP)?);
        let o = out.f32_mut(OP)?;
        let (isa, k) = (self.isa, x.shape().channels());
        self.pool
            .install(|| gemm::gemm_bias_act(isa, xs, k, ws, want.channels(), b, p.act, o));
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
        let (xs, ws, b) = (x.f32(OP)?, w.f32(OP)?, HostTensor::opt_f32(bias, OP)?);
        let o = out.f32_mut(OP)?;
        let (isa, k) = (self.isa, x.shape().channels());
        self.pool
            .install(|| gemm::gemm_bias_act(isa, xs, k, ws, want.channels(), b, p.act, o));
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
        self.affine_direct(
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
        self.affine_direct(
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
        let (xs, gm, bt) = (x.f32(OP)?, gamma.f32(OP)?, beta.f32(OP)?);
        let c = want.channels();
        let (groups, cg) = (p.groups, c / p.groups);
        let count = (xs.len() / c * cg) as f64;
        self.reduce_channels(xs, x.shape());
        // Group means (f64), broadcast per channel as f32 for the deviation pass.
        self.host.resize(self.host.len().max(groups), 0.0);
        for (g, mean) in self.host[..groups].iter_mut().enumerate() {
            *mean = self.sums[g * cg..(g + 1) * cg].iter().sum::<f64>() / count;
        }
        self.vecs.clear();
        self.vecs.extend((0..c).map(|ch| self.host[ch / cg] as f32));
        let n = xs.len() / c;
        let per = n.div_ceil(self.threads()).max(1);
        let chunks = n.div_ceil(per).max(1);
        let isa = self.isa;
        {
            let Self {
                pool, sums, vecs, ..
            } = self;
            sums.clear();
            sums.resize(chunks * c, 0.0);
            let mean = &vecs[..c];
            pool.install(|| {
                xs.par_chunks(per * c)
                    .zip(sums.par_chunks_mut(c))
                    .for_each(|(xc, s)| kernels::channel_sq_dev(isa, xc, c, mean, s));
            });
            for i in 1..chunks {
                for ch in 0..c {
                    sums[ch] += sums[i * c + ch];
                }
            }
        }
        for g in 0..groups {
            let mean = self.host[g];
            // Deviations were taken from the f32-rounded mean: correct the variance for it.
            let m32 = f64::from(self.vecs[g * cg]);
            let dm = m32 - mean;
            let var =
                (self.sums[g * cg..(g + 1) * cg].iter().sum::<f64>() / count - dm * dm).max(0.0);
            let inv = 1.0 / (var + f64::from(p.eps)).sqrt();
            for ch in g * cg..(g + 1) * cg {
                let a = f64::from(gm[ch]) * inv;
                self.vecs.push((f64::from(bt[ch]) - mean * a) as f32);
                self.vecs[ch] = a as f32;
            }
        }
        self.affine_from_vecs(xs, c, true, p.act, out.f32_mut(OP)?);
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
        let (xs, ms) = (x.f32(OP)?, m.slices(OP)?);
        let c = want.channels();
        let n = (xs.len() / c) as f64;
        self.reduce_channels(xs, x.shape());
        self.pooled_attention(c, n, false, &ms, p.act);
        self.affine_from_vecs(xs, c, false, Activation::Identity, out.f32_mut(OP)?);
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
        let (xs, ms) = (x.f32(OP)?, m.slices(OP)?);
        let (ws, bs, rs) = (wp.f32(OP)?, bias.f32(OP)?, HostTensor::opt_f32(resid, OP)?);
        let (c, cout) = (x.shape().channels(), out.shape().channels());
        let n = (xs.len() / c) as f64;
        self.reduce_channels(xs, x.shape());
        self.pooled_attention(c, n, false, &ms, p.act);
        let (isa, scale, o) = (self.isa, &self.vecs[..c], out.f32_mut(OP)?);
        self.pool
            .install(|| gemm::gemm_scaled_rows(isa, xs, c, scale, ws, cout, bs, rs, o));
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
        let (xs, ms, wdw, bdw) = (x.f32(OP)?, m.slices(OP)?, w_d.f32(OP)?, b_d.f32(OP)?);
        let (ws, bs, expand) = (wp.f32(OP)?, bias.f32(OP)?, nn2d::expand_slices(expand, OP)?);
        let (cin, c, cout) = (x.shape().channels(), bdw.len(), out.shape().channels());
        let d_shape = out.shape().with_channels(c);
        let (dw, isa) = (p.dw, self.isa);
        let g = ConvGeom::planar(x.shape(), d_shape, dw.kernel, dw.stride, dw.padding, c);
        // The depthwise output, pooled as it is made (in the order of `reduce_channels`), then
        // scaled and projected: its one round trip through memory, as squeeze-excite must
        // see every position before the projection starts.
        let mut block = core::mem::take(&mut self.block);
        if block.len() < d_shape.len() {
            block.resize(d_shape.len(), 0.0);
        }
        let d = &mut block[..d_shape.len()];
        let n_runs = runs_len(d_shape);
        self.runs.resize(n_runs, 0.0);
        let runs = &mut self.runs;
        self.pool.install(|| match (expand, p.expand) {
            (Some([we, be]), Some(e)) => {
                let (ea, da) = (e.act, dw.act);
                gemm::expand_depthwise(isa, &g, xs, cin, we, be, ea, wdw, bdw, da, d, Some(runs));
            }
            _ => gemm::depthwise_with_runs(isa, &g, xs, wdw, bdw, dw.act, d, runs),
        });
        self.channel_totals(c, n_runs);
        self.pooled_attention(c, d_shape.positions() as f64, false, &ms, p.se.act);
        let (scale, o) = (&self.vecs[..c], out.f32_mut(OP)?);
        let resid = p.residual.then_some(xs);
        self.pool
            .install(|| gemm::gemm_scaled_rows(isa, d, c, scale, ws, cout, bs, resid, o));
        self.block = block;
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
        let xs = x.f32(OP)?;
        let c = want.channels();
        let n = (xs.len() / c) as f64;
        self.reduce_channels(xs, x.shape());
        let o = out.f32_mut(OP)?;
        for (ch, ov) in o.iter_mut().enumerate() {
            *ov = match p.kind {
                PoolKind::Avg => (self.sums[ch] / n) as f32,
                PoolKind::Max => self.maxes[ch],
            };
        }
        Ok(())
    }

    fn upsample_bilinear(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, None, out, p)
    }

    fn concat(
        &mut self,
        inputs: &[&HostTensor],
        out: &mut HostTensor,
        _p: &Checked<ConcatParams>,
    ) -> Result<()> {
        const OP: &str = "concat";
        let want = out.shape();
        let mut parts: [(&[f32], usize); Op::MAX_CONCAT] = [(&[], 0); Op::MAX_CONCAT];
        for (pt, t) in parts.iter_mut().zip(inputs) {
            *pt = (t.f32(OP)?, t.shape().channels());
        }
        let parts = &parts[..inputs.len()];
        let total = want.channels();
        let t = self.threads();
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, total, |r0, o| {
                for (r, orow) in o.chunks_exact_mut(total).enumerate() {
                    let mut at = 0;
                    for &(x, c) in parts {
                        let i = r0 + r;
                        kernels::copy_run(&mut orow[at..at + c], &x[i * c..(i + 1) * c]);
                        at += c;
                    }
                }
            });
        });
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
        let (xa, xb) = (a.f32(OP)?, b.f32(OP)?);
        let (isa, t) = (self.isa, self.threads());
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, 1024, |r0, o| {
                let s = r0 * 1024;
                kernels::add(isa, &xa[s..s + o.len()], &xb[s..s + o.len()], p.act, o);
            });
        });
        Ok(())
    }
}

impl Ops3d for Cpu {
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
        let g = ConvGeom::cubic(x.shape(), want, p.kernel, p.stride, p.padding);
        self.depthwise(
            &g,
            x.f32(OP)?,
            w.f32(OP)?,
            HostTensor::opt_f32(bias, OP)?,
            p.act,
            out.f32_mut(OP)?,
        );
        Ok(())
    }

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
        let want = out.shape();
        let d = p.dw;
        let g = ConvGeom::cubic(x.shape(), want, d.kernel, d.stride, d.padding);
        let xs = x.f32(OP)?;
        let (wd, bd, wp, bp) = (w_dw.f32(OP)?, b_dw.f32(OP)?, w_pw.f32(OP)?, b_pw.f32(OP)?);
        let (isa, m, resid) = (self.isa, want.channels(), residual.then_some(xs));
        let o = out.f32_mut(OP)?;
        self.pool
            .install(|| gemm::depthwise_gemm(isa, &g, xs, wd, bd, d.act, wp, m, bp, resid, o));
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
        let g = ConvGeom::cubic(x.shape(), want, p.kernel, p.stride, p.padding);
        let (xs, ws, b) = (x.f32(OP)?, w.f32(OP)?, HostTensor::opt_f32(bias, OP)?);
        let o = out.f32_mut(OP)?;
        let (isa, cout) = (self.isa, want.channels());
        if g.c * cout <= SMALL_CONV {
            self.conv_small(&g, xs, ws, cout, b, p.act, o);
        } else {
            self.pool
                .install(|| gemm::conv_dense(isa, &g, xs, ws, cout, b, p.act, o));
        }
        Ok(())
    }

    fn upsample_trilinear(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, None, out, p)
    }

    fn upsample_add(
        &mut self,
        x: &HostTensor,
        skip: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<UpsampleParams>,
    ) -> Result<()> {
        self.upsample(x, Some(skip), out, p)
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
        let (xs, idx) = (src.f32(OP)?, index.u32(OP)?);
        let c = want.channels();
        let t = self.threads();
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, c, |r0, o| kernels::gather_rows(xs, c, &idx[r0..], o));
        });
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
        let (xs, idx, ws) = (src.f32(OP)?, index.u32(OP)?, w.f32(OP)?);
        let b = HostTensor::opt_f32(bias, OP)?;
        let (isa, k, m) = (self.isa, src.shape().channels(), out.shape().channels());
        let act = p.pointwise.act;
        let o = out.f32_mut(OP)?;
        self.pool
            .install(|| gemm::gather_gemm(isa, xs, idx, k, ws, m, b, act, o));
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
        let (ca, cs) = (a.shape().channels(), src.shape().channels());
        let (sa, ss, idx) = ((a.f32(OP)?, ca), (src.f32(OP)?, cs), index.u32(OP)?);
        let (ws, b) = (w.f32(OP)?, HostTensor::opt_f32(bias, OP)?);
        let (isa, m, act) = (self.isa, out.shape().channels(), p.pointwise.act);
        let o = out.f32_mut(OP)?;
        self.pool
            .install(|| gemm::gather_concat_gemm(isa, sa, ss, idx, ws, m, b, act, o));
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
        let (xs, ms) = (x.f32(OP)?, m.slices(OP)?);
        self.channel_attention(xs, x.shape(), &ms, p.act);
        let c = x.shape().channels();
        self.affine_from_vecs(xs, c, false, Activation::Identity, out.f32_mut(OP)?);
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
        let (xs, ws, bs) = (x.f32(OP)?, w.f32(OP)?, b.f32(OP)?);
        let want = out.shape();
        self.spatial_attention(xs, None, ws, bs, want, p.kernel, out.f32_mut(OP)?);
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
        let (xs, ms, ws, bs) = (x.f32(OP)?, m.slices(OP)?, w.f32(OP)?, b.f32(OP)?);
        let c = want.channels();
        self.channel_attention(xs, x.shape(), &ms, p.channel.act);
        // the channel attention scales each value as the spatial attention reads it
        let channel = core::mem::take(&mut self.vecs);
        let o = out.f32_mut(OP)?;
        self.spatial_attention(xs, Some(&channel[..c]), ws, bs, want, p.spatial.kernel, o);
        self.vecs = channel;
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
        let xs = x.f32(OP)?;
        let dims = dims3(want);
        let c = x.shape().channels();
        let (isa, t) = (self.isa, self.threads());
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, dims[2], |r0, o| {
                kernels::grad_energy(isa, xs, dims, c, r0, o)
            })
        });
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
        let ls = logits.f32(OP)?;
        let k = want.channels();
        let (isa, t) = (self.isa, self.threads());
        let o = out.f32_mut(OP)?;
        let routing = p.routing;
        self.pool.install(|| {
            par_rows(t, o, k, |r0, o| {
                let l = &ls[r0 * k..r0 * k + o.len()];
                if routing == Routing::Softmax {
                    kernels::gate_softmax(isa, l, k, o);
                } else {
                    for (lr, orow) in l.chunks_exact(k).zip(o.chunks_exact_mut(k)) {
                        kernels::gate_row(lr, routing, orow);
                    }
                }
            });
        });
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
        let es = e.slices(OP)?;
        let experts = Experts {
            w1: es.w1,
            b1: es.b1,
            w2: es.w2,
            b2: es.b2,
            k: gates.shape().channels(),
            h: e.w1.shape().channels(),
        };
        let (ys, gs) = (y.f32(OP)?, gates.f32(OP)?);
        let o = out.f32_mut(OP)?;
        let isa = self.isa;
        self.pool
            .install(|| gemm::expert_mixture(isa, ys, want.channels(), gs, &experts, p.act, o));
        Ok(())
    }

    fn argmax(
        &mut self,
        x: &HostTensor,
        out: &mut HostTensor,
        _p: &Checked<ArgmaxParams>,
    ) -> Result<()> {
        const OP: &str = "argmax";
        let xs = x.f32(OP)?;
        let c = x.shape().channels();
        let o = out.u8_mut(OP)?;
        self.pool.install(|| {
            o.par_chunks_mut(4096).enumerate().for_each(|(b, o)| {
                for (r, ov) in o.iter_mut().enumerate() {
                    let v = &xs[(b * 4096 + r) * c..(b * 4096 + r + 1) * c];
                    // the first of the largest (the best value kept in a register)
                    let (mut best, mut top) = (0, v[0]);
                    for (i, &a) in v.iter().enumerate().skip(1) {
                        if a > top {
                            (best, top) = (i, a);
                        }
                    }
                    *ov = best as u8;
                }
            });
        });
        Ok(())
    }
}

impl LiftOps for Cpu {
    fn flosp(
        &mut self,
        scales: &[FlospScale<'_, HostTensor>],
        mask: &HostTensor,
        out: &mut HostTensor,
        p: &Checked<FlospParams>,
    ) -> Result<()> {
        const OP: &str = "flosp";
        let want = out.shape();
        let refs = ScaleData::of_each(scales, OP)?;
        let refs = &refs[..scales.len()];
        let c = scales[0].features.shape().channels();
        let m = mask.u32(OP)?;
        let (bilinear, stack) = (
            p.sampling == Sampling::Bilinear,
            p.reduce == ScaleReduce::Stack,
        );
        let oc = want.channels();
        let (isa, t) = (self.isa, self.threads());
        let wrap = p.wrap;
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, oc, |n0, o| {
                kernels::flosp(isa, refs, c, m, bilinear, wrap, stack, n0, o)
            })
        });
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
        let refs = ScaleData::of_each(scales, OP)?;
        let refs = &refs[..scales.len()];
        let c = scales[0].features.shape().channels();
        let (m, ws, bs) = (mask.u32(OP)?, w.f32(OP)?, b.f32(OP)?);
        let bilinear = p.sampling == Sampling::Bilinear;
        let (isa, t, wrap) = (self.isa, self.threads(), p.wrap);
        let stacked_len = kernels::FUSE_VOXELS * refs.len() * c;
        let o = out.f32_mut(OP)?;
        self.pool.install(|| {
            par_rows(t, o, c, |n0, o| {
                gemm::with_scratch(stacked_len, |stacked| {
                    kernels::flosp_softmax(isa, refs, c, m, bilinear, wrap, ws, bs, n0, stacked, o)
                })
            })
        });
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
        let want = out.shape();
        let (xs, ws, bs) = (stacked.f32(OP)?, w.f32(OP)?, b.f32(OP)?);
        let c = want.channels();
        let (isa, t) = (self.isa, self.threads());
        let o = out.f32_mut(OP)?;
        let sc = p.scales;
        self.pool.install(|| {
            par_rows(t, o, c, |r0, o| {
                let rows = o.len() / c;
                kernels::scale_fusion(isa, &xs[r0 * sc * c..(r0 + rows) * sc * c], ws, bs, c, o);
            });
        });
        Ok(())
    }
}
