//! SIMD kernels, generic over [`Simd`] and compiled per instruction set with [`simd_fn!`].
//! Each works on one slice of rows (the caller splits the work over threads); channels are
//! the vector axis, the channel tail goes through the same code with [`Simd::Half`] (AVX2's
//! 8 lanes on AVX-512), then [`Scalar`].

use decoder::Routing;
use decoder::flosp::reference::ScaleData;
use nn2d::Activation;
use tensor::Shape;

use crate::simd::{self, Interleaved, Isa, Scalar, Simd, Unfused, simd_fn};

/// `act(x)` on a vector.
#[inline(always)]
pub fn act<S: Simd>(s: S, a: Activation, x: S::V) -> S::V {
    match a {
        Activation::Identity => x,
        Activation::Relu => s.max(x, s.splat(0.0)),
        Activation::LeakyRelu(slope) => s.select_nonneg(x, x, s.mul(x, s.splat(slope))),
        Activation::Silu => simd::silu(s, x),
        Activation::Gelu => s.mul(x, simd::phi(s, x)),
        Activation::Sigmoid => simd::sigmoid(s, x),
    }
}

/// `act(x)` on one value, with the vector code (so every lane rounds alike).
#[inline(always)]
pub fn act1(a: Activation, x: f32) -> f32 {
    act(Scalar, a, x)
}

/// Channels `[0, main)` go in vectors of `S`, `[main, c)` in narrower ones and scalars.
#[inline(always)]
fn split<S: Simd>(c: usize) -> usize {
    c - c % S::LANES
}

/// Channels `[split, half_end)` go in vectors of [`Simd::Half`] (AVX2's 8 lanes on AVX-512,
/// so a row of 24 or 40 channels runs no scalar code there), `[half_end, c)` in scalars.
#[inline(always)]
fn half_end<S: Simd>(c: usize) -> usize {
    c - c % S::LANES % <S::Half as Simd>::LANES
}

/// Where a row's channels go from `start` on: `[start, main)` in vectors of `S`, `[main,
/// half)` in vectors of [`Simd::Half`], `[half, end)` in scalars. Computed once per call.
#[derive(Clone, Copy)]
struct Widths {
    start: usize,
    main: usize,
    half: usize,
    end: usize,
}

impl Widths {
    /// The widths of a row of `c` channels on `S` ([`split`], [`half_end`]).
    #[inline(always)]
    fn of<S: Simd>(c: usize) -> Self {
        let (main, half) = (split::<S>(c), half_end::<S>(c));
        Self {
            start: 0,
            main,
            half,
            end: c,
        }
    }

    /// The same widths from channel `start` (`<= main`) on.
    #[inline(always)]
    fn from(self, start: usize) -> Self {
        Self { start, ..self }
    }
}

/// `$body` once per part of a row ([`Widths`] `$w`), in order: `$t` is the instruction set
/// of the part (`$s`, its [`Simd::Half`], then [`Scalar`]) and `$c0..$c1` its channels.
macro_rules! each_width {
    ($s:expr, $w:expr, |$t:ident, $c0:ident, $c1:ident| $body:expr) => {{
        let (s, w): (_, Widths) = ($s, $w);
        {
            let ($t, $c0, $c1) = (s, w.start, w.main);
            $body;
        }
        {
            let ($t, $c0, $c1) = (s.half(), w.main, w.half);
            $body;
        }
        {
            let ($t, $c0, $c1) = (Scalar, w.half, w.end);
            $body;
        }
    }};
}

/// Vectors whose activation is computed side by side ([`Interleaved`]): the activations are
/// long dependent chains (a polynomial, a division), and four of them at once keep the FP
/// units busy. GELU over rows of 32 channels on AVX2: 4.55 ms a million values on one
/// vector, 3.85 on two, 3.21 on four, 5.0 on eight (registers spill).
const ACT_CHAINS: usize = 4;

/// Channels `[0, main_wide)` go [`ACT_CHAINS`] vectors at a time.
#[inline(always)]
fn split_wide<S: Simd>(c: usize) -> usize {
    split::<Interleaved<S, ACT_CHAINS>>(c)
}

/// `act` on every vector of `v`, `U` at a time side by side ([`Interleaved`]), the last ones
/// alone: the same arithmetic per lane either way.
#[inline(always)]
fn act_side_by_side<S: Simd, const U: usize>(s: S, a: Activation, v: &mut [S::V]) {
    let wide = Interleaved::<S, U>(s);
    let mut groups = v.chunks_exact_mut(U);
    for g in &mut groups {
        let group = core::array::from_fn(|u| g[u]);
        g.copy_from_slice(&act(wide, a, group));
    }
    for v in groups.into_remainder() {
        *v = act(s, a, *v);
    }
}

/// `dst.copy_from_slice(src)`, runs of up to 32 values in fixed-size blocks (8 values, the
/// last block overlapping the one before it; 4 for shorter runs), which compile to vector
/// moves where a `memcpy` call would cost more than the copy.
#[inline(always)]
pub fn copy_run(dst: &mut [f32], src: &[f32]) {
    let n = dst.len();
    assert_eq!(n, src.len());
    if n > 32 {
        dst.copy_from_slice(src);
    } else if n >= 8 {
        for i in (0..n - 7).step_by(8) {
            dst[i..i + 8].copy_from_slice(&src[i..i + 8]);
        }
        dst[n - 8..].copy_from_slice(&src[n - 8..]);
    } else if n >= 4 {
        dst[..4].copy_from_slice(&src[..4]);
        dst[n - 4..].copy_from_slice(&src[n - 4..]);
    } else {
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = v;
        }
    }
}

/// `out[r] = src[index[r]]` for the rows `r` of `out` (rows of `c`), the zero row where the
/// index is past `src`'s rows (`u32::MAX` marks none): the gather op's rows, and the blocks
/// the gathered GEMM packs.
pub fn gather_rows(src: &[f32], c: usize, index: &[u32], out: &mut [f32]) {
    let n_src = src.len() / c;
    for (row, &i) in out.chunks_exact_mut(c).zip(index) {
        let i = i as usize;
        if i < n_src {
            copy_run(row, &src[i * c..(i + 1) * c]);
        } else {
            row.fill(0.0);
        }
    }
}

/// Values whose one-value activation runs side by side ([`Interleaved`] scalar lanes).
const ACT1_LANES: usize = 8;

#[inline(always)]
fn act1_rows<S: Simd>(_: S, a: Activation, buf: &mut [f32]) {
    if a != Activation::Identity {
        act_side_by_side::<Scalar, ACT1_LANES>(Scalar, a, buf);
    }
}

simd_fn!(
    /// `buf[i] = act1(a, buf[i])`, bit for bit, [`ACT1_LANES`] values side by side (so the
    /// compiler vectorises the one-value code for the CPU's instruction set).
    pub fn act1_in_place(a: Activation, buf: &mut [f32]) => act1_rows
);

/// `out = act(x * scale[c] + shift[c])` over rows of `c` channels (`None`: 1 and 0).
#[inline(always)]
fn affine_rows<S: Simd>(
    s: S,
    x: &[f32],
    c: usize,
    scale: Option<&[f32]>,
    shift: Option<&[f32]>,
    a: Activation,
    out: &mut [f32],
) {
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn block<S: Simd>(
        s: S,
        xr: &[f32],
        or: &mut [f32],
        c0: usize,
        c1: usize,
        scale: Option<&[f32]>,
        shift: Option<&[f32]>,
        a: Activation,
    ) {
        let mut ch = c0;
        while ch < c1 {
            // SAFETY: `ch + LANES <= c1 <= row length` and the scale / shift vectors have `c`.
            unsafe {
                let mut v = s.load(xr.as_ptr().add(ch));
                if let Some(sc) = scale {
                    v = s.mul(v, s.load(sc.as_ptr().add(ch)));
                }
                if let Some(sh) = shift {
                    v = s.add(v, s.load(sh.as_ptr().add(ch)));
                }
                s.store(or.as_mut_ptr().add(ch), act(s, a, v));
            }
            ch += S::LANES;
        }
    }
    let wide = Interleaved::<S, ACT_CHAINS>(s);
    let main_wide = split_wide::<S>(c);
    let widths = Widths::of::<S>(c).from(main_wide);
    for (xr, or) in x.chunks_exact(c).zip(out.chunks_exact_mut(c)) {
        block(wide, xr, or, 0, main_wide, scale, shift, a);
        each_width!(s, widths, |t, c0, c1| block(
            t, xr, or, c0, c1, scale, shift, a
        ));
    }
}

#[inline(always)]
fn affine_rows_in_place<S: Simd>(
    s: S,
    buf: &mut [f32],
    c: usize,
    shift: Option<&[f32]>,
    a: Activation,
) {
    #[inline(always)]
    fn block<S: Simd>(
        s: S,
        r: &mut [f32],
        c0: usize,
        c1: usize,
        shift: Option<&[f32]>,
        a: Activation,
    ) {
        let mut ch = c0;
        while ch < c1 {
            // SAFETY: `ch + LANES <= c1 <= c`; the shift vector has `c`.
            unsafe {
                let mut v = s.load(r.as_ptr().add(ch));
                if let Some(sh) = shift {
                    v = s.add(v, s.load(sh.as_ptr().add(ch)));
                }
                s.store(r.as_mut_ptr().add(ch), act(s, a, v));
            }
            ch += S::LANES;
        }
    }
    // Without a shift the activation is elementwise: the whole buffer is one row, so that
    // rows narrower than ACT_CHAINS vectors still run side by side.
    let c = if shift.is_none() { buf.len() } else { c };
    if c == 0 {
        return;
    }
    let wide = Interleaved::<S, ACT_CHAINS>(s);
    let main_wide = split_wide::<S>(c);
    let widths = Widths::of::<S>(c).from(main_wide);
    for r in buf.chunks_exact_mut(c) {
        block(wide, r, 0, main_wide, shift, a);
        each_width!(s, widths, |t, c0, c1| block(t, r, c0, c1, shift, a));
    }
}

simd_fn!(
    /// `buf = act(buf + shift[c])` in place over rows of `c` channels (GEMM epilogue).
    pub fn bias_act_in_place(buf: &mut [f32], c: usize, shift: Option<&[f32]>, a: Activation) => affine_rows_in_place
);

simd_fn!(
    /// `out = act(x * scale[c] + shift[c])` over rows of `c` channels.
    pub fn affine(x: &[f32], c: usize, scale: Option<&[f32]>, shift: Option<&[f32]>, a: Activation, out: &mut [f32]) => affine_rows
);

#[inline(always)]
fn add_flat<S: Simd>(s: S, x: &[f32], y: &[f32], a: Activation, out: &mut [f32]) {
    let n = out.len().min(x.len()).min(y.len());
    let main = split::<S>(n);
    let mut i = 0;
    while i < main {
        // SAFETY: `i + LANES <= n`.
        unsafe {
            let v = s.add(s.load(x.as_ptr().add(i)), s.load(y.as_ptr().add(i)));
            s.store(out.as_mut_ptr().add(i), act(s, a, v));
        }
        i += S::LANES;
    }
    for j in main..n {
        out[j] = act1(a, x[j] + y[j]);
    }
}

simd_fn!(
    /// `out = act(x + y)`, elementwise.
    pub fn add(x: &[f32], y: &[f32], a: Activation, out: &mut [f32]) => add_flat
);

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn add_gated_rows<S: Simd>(
    s: S,
    e: &[f32],
    c: usize,
    gates: &[f32],
    k: usize,
    j: usize,
    out: &mut [f32],
) {
    #[inline(always)]
    fn span<S: Simd>(s: S, g: f32, er: &[f32], o: &mut [f32], c0: usize, c1: usize) {
        let gv = s.splat(g);
        let mut ch = c0;
        while ch < c1 {
            // SAFETY: `ch + LANES <= c1 <= c`, the length of both rows.
            unsafe {
                let v = s.add(
                    s.load(o.as_ptr().add(ch)),
                    s.mul(gv, s.load(er.as_ptr().add(ch))),
                );
                s.store(o.as_mut_ptr().add(ch), v);
            }
            ch += S::LANES;
        }
    }
    let widths = Widths::of::<S>(c);
    for (r, (o, er)) in out.chunks_exact_mut(c).zip(e.chunks_exact(c)).enumerate() {
        let g = gates[r * k + j];
        if g == 0.0 {
            continue;
        }
        each_width!(s, widths, |t, c0, c1| span(t, g, er, o, c0, c1));
    }
}

simd_fn!(
    /// `out[r, :] += g[r, j] * e[r, :]` over rows of `c` (gates `g [rows, k]`), rows whose gate
    /// is 0 left alone; a multiply, then an add (no FMA): an expert's share of the mixture.
    pub fn add_gated(e: &[f32], c: usize, gates: &[f32], k: usize, j: usize, out: &mut [f32]) => add_gated_rows
);

/// Positions of one row of a map that a channel sum adds in `f32` before its `f64` total
/// takes them: a row's runs of this many (its last run shorter), error ~64 ulp at worst.
pub const POOL_RUN: usize = 64;

#[inline(always)]
fn run_sums_rows<S: Simd>(
    s: S,
    x: &[f32],
    c: usize,
    row: usize,
    sums: &mut [f32],
    mut max: Option<&mut [f32]>,
) {
    /// Channels `ch .. ch + U LANES` of one run: `U` independent sums (and maxima) side by
    /// side, so the adds do not wait on each other; each channel's sum in position order.
    #[inline(always)]
    fn vectors<S: Simd, const U: usize>(
        s: S,
        run: &[f32],
        c: usize,
        ch: usize,
        sum: &mut [f32],
        max: Option<&mut [f32]>,
    ) {
        let l = S::LANES;
        // SAFETY (loads and stores): `ch + U LANES <= c` within each position of `run`; `sum`
        // and `max` hold `c`.
        unsafe {
            let mut acc = [s.splat(0.0); U];
            for r in run.chunks_exact(c) {
                for (u, a) in acc.iter_mut().enumerate() {
                    *a = s.add(*a, s.load(r.as_ptr().add(ch + u * l)));
                }
            }
            for (u, a) in acc.iter().enumerate() {
                s.store(sum.as_mut_ptr().add(ch + u * l), *a);
            }
            if let Some(max) = max {
                let mut mx: [S::V; U] =
                    core::array::from_fn(|u| s.load(max.as_ptr().add(ch + u * l)));
                for r in run.chunks_exact(c) {
                    for (u, m) in mx.iter_mut().enumerate() {
                        *m = s.max(*m, s.load(r.as_ptr().add(ch + u * l)));
                    }
                }
                for (u, m) in mx.iter().enumerate() {
                    s.store(max.as_mut_ptr().add(ch + u * l), *m);
                }
            }
        }
    }
    #[inline(always)]
    fn run<S: Simd>(
        s: S,
        run: &[f32],
        c: usize,
        c0: usize,
        c1: usize,
        sum: &mut [f32],
        mut max: Option<&mut [f32]>,
    ) {
        const U: usize = 4;
        let mut ch = c0;
        while ch + U * S::LANES <= c1 {
            vectors::<S, U>(s, run, c, ch, sum, max.as_deref_mut());
            ch += U * S::LANES;
        }
        while ch < c1 {
            vectors::<S, 1>(s, run, c, ch, sum, max.as_deref_mut());
            ch += S::LANES;
        }
    }
    let widths = Widths::of::<S>(c);
    let runs = x
        .chunks(row * c)
        .flat_map(|r| r.chunks(POOL_RUN * c))
        .zip(sums.chunks_exact_mut(c));
    for (positions, sum) in runs {
        each_width!(s, widths, |t, c0, c1| run(
            t,
            positions,
            c,
            c0,
            c1,
            sum,
            max.as_deref_mut()
        ));
    }
}

simd_fn!(
    /// The channel sums of `x` (rows of `row` positions of `c`) over each row's runs of
    /// [`POOL_RUN`] positions into `sums` (`c` per run, runs in order), added in `f32` from
    /// zero in position order; folds each channel's maximum into `max` when given. The
    /// reductions' one order: [`fold_runs`] adds the runs in `f64`.
    pub fn channel_runs(x: &[f32], c: usize, row: usize, sums: &mut [f32], max: Option<&mut [f32]>) => run_sums_rows
);

/// The runs of rows of `row` positions (`row.div_ceil(POOL_RUN)` a row).
pub fn runs_per_row(row: usize) -> usize {
    row.div_ceil(POOL_RUN)
}

/// The runs of `n` positions in rows of `row` (the last row may be shorter).
pub fn runs_of(n: usize, row: usize) -> usize {
    n / row * runs_per_row(row) + runs_per_row(n % row)
}

/// `sums[ch] = sum_r runs[r, ch]` in `f64`, the runs in order: the channel totals of
/// [`channel_runs`]' run sums.
pub fn fold_runs(runs: &[f32], c: usize, sums: &mut [f64]) {
    sums[..c].fill(0.0);
    for r in runs.chunks_exact(c) {
        for (t, &v) in sums.iter_mut().zip(r) {
            *t += f64::from(v);
        }
    }
}

#[inline(always)]
fn sq_dev_rows<S: Simd>(s: S, x: &[f32], c: usize, mean: &[f32], acc: &mut [f64]) {
    const BLOCK: usize = 64;
    let main = split::<S>(c);
    for rows in x.chunks(BLOCK * c) {
        let mut ch = 0;
        while ch < main {
            // SAFETY: `ch + LANES <= c`.
            unsafe {
                let m = s.load(mean.as_ptr().add(ch));
                let mut a = s.splat(0.0);
                for r in rows.chunks_exact(c) {
                    let d = s.sub(s.load(r.as_ptr().add(ch)), m);
                    a = s.fma(d, d, a);
                }
                let mut lanes = [0.0f32; 16];
                s.store(lanes.as_mut_ptr(), a);
                for (l, v) in lanes[..S::LANES].iter().enumerate() {
                    acc[ch + l] += f64::from(*v);
                }
            }
            ch += S::LANES;
        }
        for ch in main..c {
            let d: f32 = rows
                .chunks_exact(c)
                .map(|r| (r[ch] - mean[ch]) * (r[ch] - mean[ch]))
                .sum();
            acc[ch] += f64::from(d);
        }
    }
}

simd_fn!(
    /// Adds each channel's sum of squared deviations from `mean[c]` to `acc`.
    pub fn channel_sq_dev(x: &[f32], c: usize, mean: &[f32], acc: &mut [f64]) => sq_dev_rows
);

/// Geometry of a convolution over `[X, Y, Z, C]` (2D maps are `[1, H, W, C]`).
#[derive(Clone, Copy, Debug)]
pub struct ConvGeom {
    /// Input spatial dims.
    pub input: [usize; 3],
    /// Output spatial dims.
    pub output: [usize; 3],
    /// Kernel per axis.
    pub kernel: [usize; 3],
    /// Stride per axis.
    pub stride: [usize; 3],
    /// Zero padding per axis.
    pub padding: [usize; 3],
    /// Input channels (depthwise: also the output channels).
    pub c: usize,
}

impl ConvGeom {
    /// A cubic 3D convolution of `x [X, Y, Z, C]` into `out [Xo, Yo, Zo, .]`: `kernel`,
    /// `stride` and zero `padding` on every axis.
    pub fn cubic(x: Shape, out: Shape, kernel: usize, stride: usize, padding: usize) -> Self {
        let dims = |s: Shape| [s.dims()[0], s.dims()[1], s.dims()[2]];
        Self {
            input: dims(x),
            output: dims(out),
            kernel: [kernel; 3],
            stride: [stride; 3],
            padding: [padding; 3],
            c: x.channels(),
        }
    }

    /// A square 2D convolution of `x [H, W, .]` into `out [Ho, Wo, .]` over `c` channels, as
    /// the 3D geometry `[1, H, W]`: `kernel`, `stride` and zero `padding` on both axes.
    pub fn planar(
        x: Shape,
        out: Shape,
        kernel: usize,
        stride: usize,
        padding: usize,
        c: usize,
    ) -> Self {
        let (x, out) = (x.dims(), out.dims());
        Self {
            input: [1, x[0], x[1]],
            output: [1, out[0], out[1]],
            kernel: [1, kernel, kernel],
            stride: [1, stride, stride],
            padding: [0, padding, padding],
            c,
        }
    }

    /// Number of taps.
    pub fn taps(&self) -> usize {
        self.kernel.iter().product()
    }

    /// The input position (`(x ny + y) nz + z`) that tap `d` of output `o` reads, `None` in
    /// the zero padding: `i = o stride + d - padding` per axis, inside `[0, input)`.
    #[inline(always)]
    pub fn input_at(&self, o: [usize; 3], d: [usize; 3]) -> Option<usize> {
        let mut i = [0; 3];
        for a in 0..3 {
            i[a] = (o[a] * self.stride[a] + d[a]).checked_sub(self.padding[a])?;
            if i[a] >= self.input[a] {
                return None;
            }
        }
        Some((i[0] * self.input[1] + i[1]) * self.input[2] + i[2])
    }

    /// Spatial dims of the zero-padded input: `input + 2 padding` per axis.
    pub fn padded(&self) -> [usize; 3] {
        core::array::from_fn(|a| self.input[a] + 2 * self.padding[a])
    }

    /// Stride 1 and every output axis as long as the padded input allows a full kernel
    /// (`output + kernel - 1 = padded`): "same" convolutions.
    pub fn is_same_stride1(&self) -> bool {
        let padded = self.padded();
        self.stride == [1; 3] && (0..3).all(|a| self.output[a] + self.kernel[a] - 1 == padded[a])
    }
}

/// The largest input span of one strip: `(ZB - 1) * SZ + KZ` for ZB <= 8, SZ <= 2, KZ <= 7.
const SPAN: usize = 24;

/// `inp[t] = x[z_start + t]` for the taps inside the column of `nz` voxels (`at` points at
/// tap 0, taps `c` apart), 0 for the others. With `EDGES` only the first and last taps are
/// tested (a strip at most one tap past either end), a constant once unrolled: a single
/// loop for both kinds of strip kept a flag per tap on the stack, and a test and a branch
/// before each load.
///
/// # Safety
/// Every tap inside the column is a valid load of `LANES` values.
#[inline(always)]
unsafe fn load_column<S: Simd, const EDGES: bool>(
    s: S,
    mut at: *const f32,
    c: usize,
    z_start: isize,
    nz: usize,
    inp: &mut [S::V],
) {
    let last = inp.len() - 1;
    for (t, v) in inp.iter_mut().enumerate() {
        let tested = !EDGES || t == 0 || t == last;
        if !tested || (0..nz as isize).contains(&(z_start + t as isize)) {
            // SAFETY: tap `t` is inside the column (the caller's guarantee).
            *v = unsafe { s.load(at) };
        }
        at = at.wrapping_add(c);
    }
}

/// One strip of `ZB` outputs along z in each of the `NY` output rows `(ox, oy + o)` (`NY` > 1
/// only at stride 1 along y), channels `[c0, c0 + LANES)`, kernel `KZ` and stride `SZ` along
/// z: each input column is loaded once per strip (zeros in the padding) and reused by every
/// output row, output and tap that reads it. Each output's FMAs are those of a strip of its
/// row alone, in `(dx, dy, dz)` order.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn dw_strip<S: Simd, const ZB: usize, const SZ: usize, const KZ: usize, const NY: usize>(
    s: S,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    a: Activation,
    [ox, oy]: [usize; 2],
    oz0: usize,
    ch: usize,
    out_rows: [&mut [f32]; NY],
    runs: [Option<&mut [f32]>; NY],
    stream: bool,
) {
    let c = g.c;
    let [_, ny, nz] = g.input;
    // paired rows only under a kernel of 3 along y as well ([`pairs_rows`]): their loop over
    // input rows of known length, unrolled
    let [kx, ky] = [g.kernel[0], if NY > 1 { 3 } else { g.kernel[1] }];
    debug_assert!(NY == 1 || (g.stride[1] == 1 && g.kernel[1] == 3));
    // SAFETY: the bias has `c` entries, `ch + LANES <= c`.
    let b = bias.map_or(s.splat(0.0), |b| unsafe { s.load(b.as_ptr().add(ch)) });
    let mut acc = [[b; ZB]; NY];
    let span = (ZB - 1) * SZ + KZ;
    let z_start = (oz0 * SZ) as isize - g.padding[2] as isize;
    // at most the strip's first and last taps outside the column (a padding of 1, or none):
    // the taps between them are read without a test
    let end = z_start + span as isize;
    let inner = z_start >= -1 && end <= nz as isize + 1;
    for dx in 0..kx {
        let ix = (ox * g.stride[0] + dx) as isize - g.padding[0] as isize;
        if ix < 0 || ix >= g.input[0] as isize {
            continue;
        }
        // input row `oy sy + jy - py`: tap `dy = jy - o` of output row `o`
        for jy in 0..ky + NY - 1 {
            let iy = (oy * g.stride[1] + jy) as isize - g.padding[1] as isize;
            if iy < 0 || iy >= ny as isize {
                continue;
            }
            let col = (ix as usize * ny + iy as usize) * nz;
            let mut inp = [s.splat(0.0); SPAN];
            // input `z_start + t` at `at + t c`, one pointer stepped by `c` (an offset per
            // `t` from one base spilled the offsets: a reload before every load)
            let at = x
                .as_ptr()
                .wrapping_offset((col as isize + z_start) * c as isize + ch as isize);
            // SAFETY: the column's voxels `(ix, iy, 0..nz)` are inside `x`, `ch + LANES <= c`.
            unsafe {
                if inner {
                    load_column::<S, true>(s, at, c, z_start, nz, &mut inp[..span]);
                } else {
                    load_column::<S, false>(s, at, c, z_start, nz, &mut inp[..span]);
                }
            }
            for (o, acc) in acc.iter_mut().enumerate() {
                let Some(dy) = jy.checked_sub(o).filter(|&dy| dy < ky) else {
                    continue;
                };
                let wbase = (dx * ky + dy) * KZ;
                for dz in 0..KZ {
                    // SAFETY: tap `(dx, dy, dz)` of `w [kx, ky, KZ, c]`.
                    let wv = unsafe { s.load(w.as_ptr().add((wbase + dz) * c + ch)) };
                    for (j, acc) in acc.iter_mut().enumerate() {
                        *acc = s.fma(inp[j * SZ + dz], wv, *acc);
                    }
                }
            }
        }
    }
    for ((mut acc, out_row), runs) in acc.into_iter().zip(out_rows).zip(runs) {
        act_side_by_side::<S, ACT_CHAINS>(s, a, &mut acc);
        if let Some(runs) = runs {
            // The strip's outputs added to their run's sum in position order, as
            // `channel_runs` adds them: a strip starts a run or continues it (runs of
            // `POOL_RUN`, a multiple of `ZB`, from the row's first position).
            // SAFETY: run `oz0 / POOL_RUN` of this row has `c` sums, `ch + LANES <= c`.
            unsafe {
                let at = runs.as_mut_ptr().add(oz0 / POOL_RUN * c + ch);
                let mut sum = if oz0.is_multiple_of(POOL_RUN) {
                    s.splat(0.0)
                } else {
                    s.load(at)
                };
                for v in &acc {
                    sum = s.add(sum, *v);
                }
                s.store(at, sum);
            }
        }
        for (j, v) in acc.into_iter().enumerate() {
            // SAFETY: output `oz0 + j < Zo` of this row, channel block inside `c`.
            unsafe {
                let at = out_row.as_mut_ptr().add((oz0 + j) * c + ch);
                if stream {
                    s.stream(at, v)
                } else {
                    s.store(at, v)
                }
            };
        }
    }
}

/// Whether [`dw_rows`] convolves output rows `(ox, oy)` and `(ox, oy + 1)` in shared strips
/// ([`dw_strip`] with `NY = 2`) for a caller that asks for it: AVX-512's 32 registers (the
/// strip's 16 accumulators, its input column and weights), whole vectors of channels, stride
/// 1 along y and z and a 3x3 kernel on those axes. Each input row then comes from L2 or L3
/// twice, not three times. On 2 cores of a Zen 5 (alternating in one process, 25th
/// percentiles): an MBConv block of 240 channels at 128x256 (the depthwise conv on the
/// expand window) 7.82 -> 7.37 ms (8.12 -> 6.98 in an earlier round), the 3D decoder's
/// `depthwise_pointwise3d` (64 channels, 64x64x8) 1.73 -> 1.61 ms; but a depthwise conv2d
/// reading a 64-channel map from memory 0.39-0.41 -> 0.50-0.56 ms (two rounds) and a
/// 24-channel block with its AVX2 tail paired 2.93 -> 3.13 ms, so those go row by row.
fn pairs_rows<S: Simd>(g: &ConvGeom) -> bool {
    S::LANES >= 16
        && g.c.is_multiple_of(S::LANES)
        && g.stride[1..] == [1, 1]
        && g.kernel[1..] == [3, 3]
}

/// `NY` whole output rows `(ox, oy + o)`: strips of 8 / 4 / 1 along z, every channel block of
/// a strip before the next strip (the strip's input columns are contiguous over the
/// channels).
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn dw_row_fixed<S: Simd, const SZ: usize, const KZ: usize, const NY: usize>(
    s: S,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    a: Activation,
    at: [usize; 2],
    mut out_rows: [&mut [f32]; NY],
    mut runs: [Option<&mut [f32]>; NY],
    stream: bool,
) {
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn blocks<S: Simd, const SZ: usize, const KZ: usize, const NY: usize>(
        s: S,
        wide: bool,
        g: &ConvGeom,
        x: &[f32],
        w: &[f32],
        bias: Option<&[f32]>,
        a: Activation,
        at: [usize; 2],
        c0: usize,
        c1: usize,
        out_rows: &mut [&mut [f32]; NY],
        runs: &mut [Option<&mut [f32]>; NY],
        stream: bool,
    ) {
        let zo = g.output[2];
        let mut oz = 0;
        while oz < zo {
            let rem = zo - oz;
            let zb = if wide && rem >= 8 {
                8
            } else if rem >= 4 {
                4
            } else {
                1
            };
            let mut ch = c0;
            while ch < c1 {
                // the rows and their run sums reborrowed for this strip
                let (mut rows, mut sums) = (out_rows.iter_mut(), runs.iter_mut());
                let o: [&mut [f32]; NY] = core::array::from_fn(|_| &mut **rows.next().unwrap());
                let r: [Option<&mut [f32]>; NY] =
                    core::array::from_fn(|_| sums.next().unwrap().as_deref_mut());
                let st = stream;
                match zb {
                    8 => dw_strip::<S, 8, SZ, KZ, NY>(s, g, x, w, bias, a, at, oz, ch, o, r, st),
                    4 => dw_strip::<S, 4, SZ, KZ, NY>(s, g, x, w, bias, a, at, oz, ch, o, r, st),
                    _ => dw_strip::<S, 1, SZ, KZ, NY>(s, g, x, w, bias, a, at, oz, ch, o, r, st),
                }
                ch += S::LANES;
            }
            oz += zb;
        }
    }
    // Strips of 8 where there are AVX-512's 32 registers: in its AVX2 tail too.
    let wide = S::LANES >= 16;
    each_width!(s, Widths::of::<S>(g.c), |t, c0, c1| {
        let (o, r) = (&mut out_rows, &mut runs);
        blocks::<_, SZ, KZ, NY>(t, wide, g, x, w, bias, a, at, c0, c1, o, r, stream)
    });
}

/// Any kernel and stride: one output at a time with bounds checks.
#[allow(clippy::too_many_arguments)]
fn dw_row_any(
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    a: Activation,
    ox: usize,
    oy: usize,
    out_row: &mut [f32],
) {
    let c = g.c;
    let [kx, ky, kz] = g.kernel;
    for (oz, o) in out_row.chunks_exact_mut(c).enumerate() {
        for (ch, ov) in o.iter_mut().enumerate() {
            let mut acc = bias.map_or(0.0, |b| b[ch]);
            for dx in 0..kx {
                for dy in 0..ky {
                    for dz in 0..kz {
                        if let Some(at) = g.input_at([ox, oy, oz], [dx, dy, dz]) {
                            acc += x[at * c + ch] * w[((dx * ky + dy) * kz + dz) * c + ch];
                        }
                    }
                }
            }
            *ov = act1(a, acc);
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn dw_rows<S: Simd>(
    s: S,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    bias: Option<&[f32]>,
    a: Activation,
    row0: usize,
    out: &mut [f32],
    runs: Option<&mut [f32]>,
    stream: bool,
    pair_rows: bool,
) {
    let (zo, c) = (g.output[2], g.c);
    let run_row = runs_per_row(zo) * c;
    // streamed only where every store is a whole aligned vector
    let stream = stream
        && c.is_multiple_of(S::LANES)
        && (out.as_ptr() as usize).is_multiple_of(4 * S::LANES);
    let pairs = pair_rows && pairs_rows::<S>(g);
    let mut outs = out.chunks_exact_mut(zo * c);
    let mut sums = runs.map(|r| r.chunks_exact_mut(run_row));
    let mut next_sums = || sums.as_mut().and_then(Iterator::next);
    let mut row = row0;
    while let Some(first) = outs.next() {
        let at @ [ox, oy] = [row / g.output[1], row % g.output[1]];
        // this row and the next of the same `ox` in shared strips where they take them
        if pairs && outs.len() > 0 && oy + 1 < g.output[1] {
            let o = [first, outs.next().unwrap()];
            let rr = [next_sums(), next_sums()];
            dw_row_fixed::<S, 1, 3, 2>(s, g, x, w, bias, a, at, o, rr, stream);
            row += 2;
            continue;
        }
        let (o, rr) = ([first], [next_sums()]);
        match (g.stride[2], g.kernel[2]) {
            (1, 3) => dw_row_fixed::<S, 1, 3, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            (2, 3) => dw_row_fixed::<S, 2, 3, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            (1, 5) => dw_row_fixed::<S, 1, 5, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            (2, 5) => dw_row_fixed::<S, 2, 5, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            (1, 7) => dw_row_fixed::<S, 1, 7, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            (1, 1) => dw_row_fixed::<S, 1, 1, 1>(s, g, x, w, bias, a, at, o, rr, stream),
            _ => {
                let ([out_row], [rr]) = (o, rr);
                dw_row_any(g, x, w, bias, a, ox, oy, out_row);
                if let Some(rr) = rr {
                    run_sums_rows(s, out_row, c, zo, rr, None);
                }
            }
        }
        row += 1;
    }
    if stream {
        simd::stream_fence();
    }
}

simd_fn!(
    /// Depthwise conv of output rows `row0..` (a row is one `(ox, oy)`, `Zo * C` values).
    /// With `runs`, each output row's channel run sums too ([`runs_per_row`]`(Zo) * C` a
    /// row), bit for bit those of [`channel_runs`] on its output, added from the registers
    /// before the outputs are stored. With `stream`, for a reader after the whole map, the
    /// outputs are streamed past the caches ([`Simd::stream`]) where their vectors are whole
    /// and aligned. With `pair_rows`, for an input in cache, two rows of one `ox` go in shared
    /// strips where the geometry and the ISA take them ([`pairs_rows`]); the bits are the same.
    pub fn depthwise(g: &ConvGeom, x: &[f32], w: &[f32], bias: Option<&[f32]>, a: Activation, row0: usize, out: &mut [f32], runs: Option<&mut [f32]>, stream: bool, pair_rows: bool) => dw_rows
);

/// `acc[i] += w_t * p[at_t + i]` for every tap `(at_t, w_t)` in order, `i < acc.len()`.
/// The accumulators stay in registers: tiles of [`TAP_TILE`] vectors of `acc` take every tap
/// before they are stored, so each FMA costs one load (not a load and a store of `acc`);
/// every element still sums its taps in order, with the same FMAs.
#[inline(always)]
fn tap_runs<S: Simd>(s: S, p: &[f32], taps: &[(usize, f32)], acc: &mut [f32]) {
    let n = acc.len();
    let main = split::<S>(n);
    let reach = taps.iter().map(|&(at, _)| at + n).max().unwrap_or(0);
    assert!(reach <= p.len(), "a tap reads past its plane");
    let mut i = 0;
    while i + TAP_TILE * S::LANES <= main {
        tap_tile::<S, TAP_TILE>(s, p, taps, acc, i);
        i += TAP_TILE * S::LANES;
    }
    // the last vectors in tiles of 4, 2, 1: one vector alone waits on its FMA's latency
    if i + 4 * S::LANES <= main {
        tap_tile::<S, 4>(s, p, taps, acc, i);
        i += 4 * S::LANES;
    }
    if i + 2 * S::LANES <= main {
        tap_tile::<S, 2>(s, p, taps, acc, i);
        i += 2 * S::LANES;
    }
    if i < main {
        tap_tile::<S, 1>(s, p, taps, acc, i);
    }
    for (k, a) in acc.iter_mut().enumerate().skip(main) {
        for &(at, wt) in taps {
            *a = Scalar.fma(p[at + k], wt, *a);
        }
    }
}

/// Vectors of `acc` that [`tap_runs`] keeps in registers at once.
const TAP_TILE: usize = 8;

/// `T` vectors of `acc` from element `i` through every tap (callers check the reach).
#[inline(always)]
fn tap_tile<S: Simd, const T: usize>(
    s: S,
    p: &[f32],
    taps: &[(usize, f32)],
    acc: &mut [f32],
    i: usize,
) {
    // SAFETY: `i + T * LANES <= acc.len()`, and every tap's `at + acc.len() <= p.len()`.
    unsafe {
        let mut a = [s.splat(0.0); T];
        for (j, v) in a.iter_mut().enumerate() {
            *v = s.load(acc.as_ptr().add(i + j * S::LANES));
        }
        for &(at, wt) in taps {
            let (wv, src) = (s.splat(wt), p.as_ptr().add(at + i));
            for (j, v) in a.iter_mut().enumerate() {
                *v = s.fma(s.load(src.add(j * S::LANES)), wv, *v);
            }
        }
        for (j, v) in a.iter().enumerate() {
            s.store(acc.as_mut_ptr().add(i + j * S::LANES), *v);
        }
    }
}

simd_fn!(
    /// `acc[i] += w_t * p[at_t + i]` over the taps, in order: the contiguous runs of the
    /// small-channel stride-1 conv (`Cpu::conv_small`).
    pub fn tap_run_sum(p: &[f32], taps: &[(usize, f32)], acc: &mut [f32]) => tap_runs
);

/// `acc[r n + i] += w_t * p[at_t + r stride + i]` for every tap `(at_t, w_t)` in order, rows
/// `r < acc.len() / n`, `i < n`, `n` a multiple of `LANES`: the runs of [`tap_runs`] cut into
/// rows of `n` so that the `stride - n` padding columns between them are not computed. Tiles
/// of [`TAP_TILE`] vectors stay in registers through every tap, as in [`tap_runs`].
#[inline(always)]
fn tap_rows<S: Simd>(
    s: S,
    p: &[f32],
    taps: &[(usize, f32)],
    stride: usize,
    n: usize,
    acc: &mut [f32],
) {
    let per_row = n / S::LANES;
    assert!(n.is_multiple_of(S::LANES) && n > 0 && acc.len().is_multiple_of(n));
    let rows = acc.len() / n;
    if rows == 0 {
        return;
    }
    let vectors = rows * per_row;
    let reach = taps.iter().map(|&(at, _)| at).max().unwrap_or(0) + (rows - 1) * stride + n;
    assert!(
        taps.is_empty() || reach <= p.len(),
        "a tap reads past its plane"
    );
    // vector `v`: row `v / per_row`, lanes from `v % per_row * LANES`
    let at = |v: usize| (v / per_row * stride + v % per_row * S::LANES, v * S::LANES);
    let mut v = 0;
    while v + TAP_TILE <= vectors {
        tap_rows_tile::<S, TAP_TILE>(s, p, taps, acc, core::array::from_fn(|j| at(v + j)));
        v += TAP_TILE;
    }
    while v < vectors {
        tap_rows_tile::<S, 1>(s, p, taps, acc, [at(v)]);
        v += 1;
    }
}

/// `T` vectors of `acc` (each `(offset in p past the tap, offset in acc)`) through every tap.
#[inline(always)]
fn tap_rows_tile<S: Simd, const T: usize>(
    s: S,
    p: &[f32],
    taps: &[(usize, f32)],
    acc: &mut [f32],
    at: [(usize, usize); T],
) {
    // SAFETY: every `at[j].1 + LANES <= acc.len()`, and every tap's `at + at[j].0 + LANES <=
    // p.len()` (the reach [`tap_rows`] checks).
    unsafe {
        let mut a: [S::V; T] = core::array::from_fn(|j| s.load(acc.as_ptr().add(at[j].1)));
        for &(t, wt) in taps {
            let (wv, src) = (s.splat(wt), p.as_ptr().add(t));
            for (v, &(from, _)) in a.iter_mut().zip(&at) {
                *v = s.fma(s.load(src.add(from)), wv, *v);
            }
        }
        for (v, &(_, to)) in a.iter().zip(&at) {
            s.store(acc.as_mut_ptr().add(to), *v);
        }
    }
}

simd_fn!(
    /// `acc[r n + i] += w_t * p[at_t + r stride + i]` over the taps, in order, for `n` a
    /// multiple of the ISA's lanes: the rows of the small-channel stride-1 conv
    /// (`Cpu::conv_small`) without their padding columns.
    pub fn tap_row_sum(p: &[f32], taps: &[(usize, f32)], stride: usize, n: usize, acc: &mut [f32]) => tap_rows
);

/// The element offset of tap `(x, y)` (integral floats, exact) in an `h x w x c` map and its
/// weight; `(0, 0)` outside the map (so every tap can be read without a branch). `x` is taken
/// modulo `w` when wrapping (one add or subtract for the usual `-1` and `w`).
#[inline(always)]
fn tap(x: f32, y: f32, wt: f32, [h, w]: [usize; 2], c: usize, wrap: bool) -> (usize, f32) {
    if !(0.0..h as f32).contains(&y) || !x.is_finite() {
        return (0, 0.0);
    }
    let (mut xi, wi) = (x as i64, w as i64);
    if wrap {
        if xi < 0 {
            xi += wi;
        } else if xi >= wi {
            xi -= wi;
        }
        if !(0..wi).contains(&xi) {
            xi = xi.rem_euclid(wi);
        }
    } else if !(0..wi).contains(&xi) {
        return (0, 0.0);
    }
    ((y as usize * w + xi as usize) * c, wt)
}

/// Each tap's weight in all lanes (in a loop: a closure would not inherit the target
/// features, and its splats would be calls).
#[inline(always)]
fn splat_weights<S: Simd, const T: usize>(s: S, taps: &[(usize, f32); T]) -> [S::V; T] {
    let mut wv = [s.splat(0.0); T];
    for (v, &(_, wt)) in wv.iter_mut().zip(taps) {
        *v = s.splat(wt);
    }
    wv
}

/// `out[c0..c1] (+)= sum_t wt_t * f[off_t + c]` over the `T` taps, accumulated in registers.
#[inline(always)]
fn blend<S: Simd, const T: usize>(
    s: S,
    f: &[f32],
    taps: &[(usize, f32); T],
    add: bool,
    out: &mut [f32],
    c0: usize,
    c1: usize,
) {
    let wv = splat_weights(s, taps);
    let mut ch = c0;
    while ch < c1 {
        // SAFETY: every offset is a pixel of `f` (`off + c <= f.len()`), `ch + LANES <= c1`,
        // and `out` holds `c1` elements.
        unsafe {
            let mut v = if add {
                s.load(out.as_ptr().add(ch))
            } else {
                s.splat(0.0)
            };
            for t in 0..T {
                v = s.fma(s.load(f.as_ptr().add(taps[t].0 + ch)), wv[t], v);
            }
            s.store(out.as_mut_ptr().add(ch), v);
        }
        ch += S::LANES;
    }
}

/// The taps of one sample point, as [`tap`] gives them: bilinear fills all four, nearest the
/// first (the others stay `(0, 0.0)`).
type Taps = [(usize, f32); 4];

/// The [`Taps`] of up to 16 voxels' sample points, tap by tap across the voxels: offsets and
/// weights as the vector code stores them, read where they are used.
struct TapLanes {
    at: [[usize; 16]; 4],
    wt: [[f32; 16]; 4],
}

impl TapLanes {
    const NONE: Self = Self {
        at: [[0; 16]; 4],
        wt: [[0.0; 16]; 4],
    };

    /// The taps of voxel `l`.
    #[inline(always)]
    fn lane(&self, l: usize) -> Taps {
        core::array::from_fn(|t| (self.at[t][l], self.wt[t][l]))
    }

    /// The first tap of voxel `l` (nearest sampling's only one).
    #[inline(always)]
    fn first(&self, l: usize) -> [(usize, f32); 1] {
        [(self.at[0][l], self.wt[0][l])]
    }
}

/// The taps of sample point `(px, py)` one at a time through [`tap`]: the path for points
/// [`taps_lanes`] does not take.
#[inline(always)]
fn taps_one(px: f32, py: f32, size: [usize; 2], c: usize, bilinear: bool, wrap: bool) -> Taps {
    if bilinear {
        let (x0, y0) = (px.floor(), py.floor());
        let (fx, fy) = (px - x0, py - y0);
        [
            tap(x0, y0, (1.0 - fx) * (1.0 - fy), size, c, wrap),
            tap(x0 + 1.0, y0, fx * (1.0 - fy), size, c, wrap),
            tap(x0, y0 + 1.0, (1.0 - fx) * fy, size, c, wrap),
            tap(x0 + 1.0, y0 + 1.0, fx * fy, size, c, wrap),
        ]
    } else {
        let mut t = [(0, 0.0); 4];
        t[0] = tap((px + 0.5).floor(), (py + 0.5).floor(), 1.0, size, c, wrap);
        t
    }
}

/// Sample points of one vector of voxels this far or farther out of the map (or not finite)
/// go through [`taps_one`]: inside `[-TAP_REACH, TAP_REACH)` every coordinate is an exact
/// integer in `f32` and one add or subtract of `w` wraps `x`.
const TAP_REACH: f32 = 1_048_576.0;

/// Floats of sample positions [`taps_lanes`] asks the cache for ahead of their use (2 KiB,
/// 16 vectors of 16 voxels): the stream of positions, read between the gathers, missed the
/// caches (`bench ops flosp_softmax` 2-11% faster with the prefetch, alternating in one
/// process).
const POSITIONS_AHEAD: usize = 512;

/// `floor(x)` for `|x| < 2^23`: the nearest integer, less one where it rounds up.
#[inline(always)]
fn floor_v<S: Simd>(s: S, x: S::V) -> S::V {
    let r = s.round(x);
    s.select_nonneg(s.sub(x, r), r, s.sub(r, s.splat(1.0)))
}

/// One tap at integral `(tx, ty)` of an `h x w` map in vectors: its pixel `ty w + tx` (`tx`
/// wrapped once) and weight `wt`, both 0 outside the map.
#[inline(always)]
fn tap_lanes<S: Simd>(
    s: S,
    tx: S::V,
    ty: S::V,
    wt: S::V,
    [h, w]: [S::V; 2],
    wrap: bool,
) -> (S::V, S::V) {
    let (zero, one) = (s.splat(0.0), s.splat(1.0));
    let below_top = s.sub(s.sub(h, one), ty);
    let (tx, left_of_right) = if wrap {
        let tx = s.select_nonneg(tx, tx, s.add(tx, w));
        let over = s.sub(tx, w);
        (s.select_nonneg(over, over, tx), zero)
    } else {
        (tx, s.sub(s.sub(w, one), tx))
    };
    let (mut at, mut wt) = (s.fma(ty, w, tx), wt);
    // kept where every margin is `>= 0`, else 0
    for margin in [left_of_right, tx, below_top, ty] {
        at = s.select_nonneg(margin, at, zero);
        wt = s.select_nonneg(margin, wt, zero);
    }
    (at, wt)
}

/// The taps of the sample points of voxels `n .. n + LANES` of one scale, computed across the
/// voxels in vectors: equal to [`taps_one`] on each (the same `f32` operations on the same
/// values; integer tests done as exact `f32` comparisons), which takes any vector with a
/// point at or beyond [`TAP_REACH`] (or, when wrapping, more than one map width out). The
/// points' `[x, y]` pairs are loaded and split in vectors ([`Simd::load_pairs`]).
#[inline(always)]
fn taps_lanes<S: Simd>(
    s: S,
    sc: &ScaleData<'_>,
    c: usize,
    bilinear: bool,
    wrap: bool,
    n: usize,
    taps: &mut TapLanes,
) {
    let lanes = S::LANES;
    let [h, w] = sc.size;
    let (hf, wf) = (h as f32, w as f32);
    assert!(2 * (n + lanes) <= sc.positions.len());
    // the two lines of positions `POSITIONS_AHEAD` floats on (past the end: a hint only)
    let ahead = sc.positions.as_ptr().wrapping_add(2 * n + POSITIONS_AHEAD);
    simd::prefetch(ahead);
    simd::prefetch(ahead.wrapping_add(16));
    // SAFETY: `2 (n + LANES)` positions (asserted above).
    let (x, y) = unsafe { s.load_pairs(sc.positions.as_ptr().add(2 * n)) };
    let (x, y) = (
        s.add(x, s.splat(sc.offset[0])),
        s.add(y, s.splat(sc.offset[1])),
    );
    let reach = [s.splat(-TAP_REACH), s.splat(TAP_REACH)];
    let [x_lo, x_hi] = if wrap {
        [s.splat(-wf), s.splat(2.0 * wf - 2.0)]
    } else {
        reach
    };
    // offsets `< h w c < 2^24`: exact in `f32` and `i32`
    let near = h * w * c < 1 << 24 && s.all_in(y, reach[0], reach[1]) && s.all_in(x, x_lo, x_hi);
    if !near {
        let (mut xs, mut ys) = ([0.0f32; 16], [0.0f32; 16]);
        // SAFETY: `xs` and `ys` hold 16 >= LANES values.
        unsafe {
            s.store(xs.as_mut_ptr(), x);
            s.store(ys.as_mut_ptr(), y);
        }
        for l in 0..lanes {
            let one = taps_one(xs[l], ys[l], sc.size, c, bilinear, wrap);
            for (t, (at, wt)) in one.into_iter().enumerate() {
                (taps.at[t][l], taps.wt[t][l]) = (at, wt);
            }
        }
        return;
    }
    let (zero, one) = (s.splat(0.0), s.splat(1.0));
    let map = [s.splat(hf), s.splat(wf)];
    let mut out = [(zero, zero); 4];
    if bilinear {
        let (x0, y0) = (floor_v(s, x), floor_v(s, y));
        let (fx, fy) = (s.sub(x, x0), s.sub(y, y0));
        let (gx, gy) = (s.sub(one, fx), s.sub(one, fy));
        let (x1, y1) = (s.add(x0, one), s.add(y0, one));
        out = [
            tap_lanes(s, x0, y0, s.mul(gx, gy), map, wrap),
            tap_lanes(s, x1, y0, s.mul(fx, gy), map, wrap),
            tap_lanes(s, x0, y1, s.mul(gx, fy), map, wrap),
            tap_lanes(s, x1, y1, s.mul(fx, fy), map, wrap),
        ];
    } else {
        let half = s.splat(0.5);
        out[0] = tap_lanes(
            s,
            floor_v(s, s.add(x, half)),
            floor_v(s, s.add(y, half)),
            one,
            map,
            wrap,
        );
    }
    // offsets `pixel c < h w c < 2^24`: exact in `f32` and `i32`, converted in vectors
    let cf = s.splat(c as f32);
    let mut at = [[0i32; 16]; 4];
    for (t, (a, b)) in out.into_iter().enumerate() {
        // SAFETY: each row holds 16 >= LANES values.
        unsafe {
            s.store_i32(at[t].as_mut_ptr(), s.mul(a, cf));
            s.store(taps.wt[t].as_mut_ptr(), b);
        }
    }
    for (dst, src) in taps.at.iter_mut().zip(&at) {
        for (d, &v) in dst.iter_mut().zip(src).take(lanes) {
            *d = v as usize;
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn flosp_rows<S: Simd>(
    s: S,
    scales: &[ScaleData<'_>],
    c: usize,
    mask: &[u32],
    bilinear: bool,
    wrap: bool,
    stack: bool,
    n0: usize,
    out: &mut [f32],
) {
    let oc = if stack { scales.len() * c } else { c };
    let rows = out.len() / oc;
    let widths = Widths::of::<S>(c);
    let mut taps = TapLanes::NONE;
    let mut v0 = 0;
    while v0 < rows {
        // a vector of voxels, the last ones one at a time
        let lanes = if v0 + S::LANES <= rows { S::LANES } else { 1 };
        for (si, sc) in scales.iter().enumerate() {
            if lanes == S::LANES {
                taps_lanes(s, sc, c, bilinear, wrap, n0 + v0, &mut taps);
            } else {
                taps_lanes(Scalar, sc, c, bilinear, wrap, n0 + v0, &mut taps);
            }
            for l in 0..lanes {
                let (i, n) = (v0 + l, n0 + v0 + l);
                if mask[n] == 0 {
                    continue;
                }
                let o = &mut out[i * oc..(i + 1) * oc];
                let (acc, add) = if stack {
                    (&mut o[si * c..(si + 1) * c], false)
                } else {
                    (&mut o[..], si > 0)
                };
                let f = sc.features;
                if bilinear {
                    let tl = taps.lane(l);
                    each_width!(s, widths, |t, c0, c1| blend(t, f, &tl, add, acc, c0, c1));
                } else {
                    let t1 = taps.first(l);
                    each_width!(s, widths, |t, c0, c1| blend(t, f, &t1, add, acc, c0, c1));
                }
            }
        }
        for l in 0..lanes {
            if mask[n0 + v0 + l] == 0 {
                out[(v0 + l) * oc..(v0 + l + 1) * oc].fill(0.0);
            }
        }
        v0 += lanes;
    }
}

simd_fn!(
    /// FLoSP lifting of voxels `n0..` into `out` (rows of `S * C` or `C`).
    pub fn flosp(scales: &[ScaleData<'_>], c: usize, mask: &[u32], bilinear: bool, wrap: bool, stack: bool, n0: usize, out: &mut [f32]) => flosp_rows
);

#[inline(always)]
fn dot<S: Simd>(s: S, a: &[f32], b: &[f32]) -> f32 {
    let n = a.len().min(b.len());
    let main = split::<S>(n);
    let mut acc = s.splat(0.0);
    let mut i = 0;
    while i < main {
        // SAFETY: `i + LANES <= n`.
        unsafe { acc = s.fma(s.load(a.as_ptr().add(i)), s.load(b.as_ptr().add(i)), acc) };
        i += S::LANES;
    }
    let mut r = s.reduce_add(acc);
    for j in main..n {
        r += a[j] * b[j];
    }
    r
}

/// The softmax over scales of a vector of voxels' logits, `alpha[s][l] = exp(a_s - m) /
/// sum_k exp(a_k - m)` (`m` the voxel's largest), in place: the voxels side by side in the
/// scalar code's arithmetic ([`Unfused`]), so each voxel's weights are the one-value code's,
/// bit for bit.
#[inline(always)]
fn softmax_lanes<S: Simd>(s: S, alpha: &mut [[f32; 16]]) {
    let wide = Unfused(s);
    // SAFETY: each row of `alpha` holds 16 >= LANES values.
    unsafe {
        let mut max = wide.splat(f32::NEG_INFINITY);
        for a in alpha.iter() {
            max = wide.max(max, wide.load(a.as_ptr()));
        }
        let mut e = [wide.splat(0.0); decoder::flosp::MAX_SCALES];
        let mut z = wide.splat(0.0);
        for (ei, a) in e.iter_mut().zip(alpha.iter()) {
            *ei = simd::exp(wide, wide.sub(wide.load(a.as_ptr()), max));
            z = wide.add(z, *ei);
        }
        for (a, &ei) in alpha.iter_mut().zip(&e) {
            wide.store(a.as_mut_ptr(), wide.div(ei, z));
        }
    }
}

#[inline(always)]
fn fusion_rows<S: Simd>(s: S, stacked: &[f32], w: &[f32], b: &[f32], c: usize, out: &mut [f32]) {
    let ns = b.len();
    let widths = Widths::of::<S>(c);
    let g = S::LANES;
    for (v, o) in stacked.chunks(g * ns * c).zip(out.chunks_mut(g * c)) {
        let mut alpha = [[0.0f32; 16]; decoder::flosp::MAX_SCALES];
        for (l, vl) in v.chunks_exact(ns * c).enumerate() {
            for si in 0..ns {
                let f = &vl[si * c..(si + 1) * c];
                alpha[si][l] = b[si] + dot(s, f, &w[si * c..(si + 1) * c]);
            }
        }
        softmax_lanes(s, &mut alpha[..ns]);
        for (l, (vl, ol)) in v
            .chunks_exact(ns * c)
            .zip(o.chunks_exact_mut(c))
            .enumerate()
        {
            let a: [f32; decoder::flosp::MAX_SCALES] = core::array::from_fn(|si| alpha[si][l]);
            fuse_scales(s, vl, &a, ns, c, widths, ol);
        }
    }
}

/// `out = sum_s alpha[s] row[s C .. (s + 1) C]` over the `ns <= MAX_SCALES` scales in order,
/// through [`sum_taps`] with the scales' count as a constant (its loop unrolled).
#[inline(always)]
fn fuse_scales<S: Simd>(
    s: S,
    row: &[f32],
    alpha: &[f32; decoder::flosp::MAX_SCALES],
    ns: usize,
    c: usize,
    widths: Widths,
    out: &mut [f32],
) {
    macro_rules! fuse {
        ($($n:literal)*) => {
            match ns {
                $($n => {
                    let taps: [(usize, f32); $n] = core::array::from_fn(|si| (si * c, alpha[si]));
                    each_width!(s, widths, |t, c0, c1| sum_taps(t, row, &taps, out, c0, c1));
                })*
                _ => unreachable!("{ns} scales: at most flosp::MAX_SCALES"),
            }
        };
    }
    fuse!(1 2 3 4 5 6 7 8);
}

/// `out[c0..c1] = sum_t wt_t * f[at_t + c0 .. at_t + c1]` over the taps in order, summed from
/// zero in registers: the FMAs of zeroing `out` then adding `wt_t * f_t` tap by tap.
#[inline(always)]
fn sum_taps<S: Simd, const N: usize>(
    s: S,
    f: &[f32],
    taps: &[(usize, f32); N],
    out: &mut [f32],
    c0: usize,
    c1: usize,
) {
    assert!(c1 <= out.len() && taps.iter().all(|&(at, _)| at + c1 <= f.len()));
    let wv = splat_weights(s, taps);
    let mut ch = c0;
    while ch < c1 {
        let mut v = s.splat(0.0);
        for t in 0..N {
            // SAFETY: `at + ch + LANES <= at + c1 <= f.len()` (asserted above).
            v = s.fma(unsafe { s.load(f.as_ptr().add(taps[t].0 + ch)) }, wv[t], v);
        }
        // SAFETY: `ch + LANES <= c1 <= out.len()`.
        unsafe { s.store(out.as_mut_ptr().add(ch), v) };
        ch += S::LANES;
    }
}

simd_fn!(
    /// Softmax scale fusion of rows of `S * C` into rows of `C` (`S <= flosp::MAX_SCALES`).
    pub fn scale_fusion(stacked: &[f32], w: &[f32], b: &[f32], c: usize, out: &mut [f32]) => fusion_rows
);

/// One scale of `N` voxels, each blended into its row from zero as [`blend`] makes it, and
/// the products of its full vectors with `w` summed lane-wise as [`dot`] sums them (their
/// `reduce_add` and tails left to [`logit_of`]). The voxels' chains go side by side, so that
/// one voxel's tap loads and FMAs wait while the other's run.
#[inline(always)]
fn blend_products<S: Simd, const T: usize, const N: usize>(
    s: S,
    f: &[f32],
    taps: [[(usize, f32); T]; N],
    w: &[f32],
    widths: Widths,
    mut rows: [&mut [f32]; N],
) -> [S::V; N] {
    let end = widths.end;
    assert!(rows.iter().all(|r| r.len() >= end) && w.len() >= end);
    let mut wv = [[s.splat(0.0); T]; N];
    for (v, t) in wv.iter_mut().zip(&taps) {
        *v = splat_weights(s, t);
    }
    let mut acc = [s.splat(0.0); N];
    let mut ch = 0;
    while ch < widths.main {
        // SAFETY: `ch + LANES <= main <= end`, within every row and `w` (asserted above);
        // every offset is a pixel of `f` (`off + c <= f.len()`), as for `blend`: `tap` and
        // `tap_lanes` give 0 for any point off the map.
        unsafe {
            let wc = s.load(w.as_ptr().add(ch));
            for p in 0..N {
                let mut v = s.splat(0.0);
                for t in 0..T {
                    v = s.fma(s.load(f.as_ptr().add(taps[p][t].0 + ch)), wv[p][t], v);
                }
                s.store(rows[p].as_mut_ptr().add(ch), v);
                acc[p] = s.fma(v, wc, acc[p]);
            }
        }
        ch += S::LANES;
    }
    for (t, row) in taps.iter().zip(&mut rows) {
        blend(s.half(), f, t, false, row, widths.main, widths.half);
        blend(Scalar, f, t, false, row, widths.half, end);
    }
    acc
}

/// The fusion logit `b + row . w` from the lane sum of [`blend_products`]' vector: the
/// tail's products added in order, as [`dot`] adds them.
#[inline(always)]
fn logit_of(sum: f32, row: &[f32], w: &[f32], widths: Widths, b: f32) -> f32 {
    let mut r = sum;
    for j in widths.main..widths.end {
        r += row[j] * w[j];
    }
    b + r
}

/// `N` lifted voxels from `l` blended bilinearly side by side, every scale.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn blend_group<S: Simd, const N: usize>(
    s: S,
    scales: &[ScaleData<'_>],
    taps: &[TapLanes; decoder::flosp::MAX_SCALES],
    w: &[f32],
    c: usize,
    widths: Widths,
    l: usize,
    row: usize,
    stacked: &mut [f32],
    products: &mut [[S::V; 16]; decoder::flosp::MAX_SCALES],
) {
    let group = &mut stacked[l * row..(l + N) * row];
    for (si, sc) in scales.iter().enumerate() {
        let ws = &w[si * c..(si + 1) * c];
        let mut it = group.chunks_exact_mut(row);
        let rows: [&mut [f32]; N] = core::array::from_fn(|_| {
            let r = it.next().unwrap();
            &mut r[si * c..(si + 1) * c]
        });
        let lanes: [Taps; N] = core::array::from_fn(|p| taps[si].lane(l + p));
        let got = blend_products(s, sc.features, lanes, ws, widths, rows);
        products[si][l..l + N].copy_from_slice(&got);
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn flosp_softmax_rows<S: Simd>(
    s: S,
    scales: &[ScaleData<'_>],
    c: usize,
    mask: &[u32],
    bilinear: bool,
    wrap: bool,
    w: &[f32],
    b: &[f32],
    n0: usize,
    stacked: &mut [f32],
    out: &mut [f32],
) {
    let ns = scales.len();
    let (row, rows) = (ns * c, out.len() / c);
    let widths = Widths::of::<S>(c);
    let mut taps = [const { TapLanes::NONE }; decoder::flosp::MAX_SCALES];
    // each voxel's logit products per scale, summed for the vector of voxels side by side
    let mut products = [[s.splat(0.0); 16]; decoder::flosp::MAX_SCALES];
    let mut v0 = 0;
    while v0 < rows {
        // a vector of voxels, the last ones one at a time
        let lanes = if v0 + S::LANES <= rows { S::LANES } else { 1 };
        for (sc, ts) in scales.iter().zip(&mut taps) {
            if lanes == S::LANES {
                taps_lanes(s, sc, c, bilinear, wrap, n0 + v0, ts);
            } else {
                taps_lanes(Scalar, sc, c, bilinear, wrap, n0 + v0, ts);
            }
        }
        let mut alpha = [[0.0f32; 16]; decoder::flosp::MAX_SCALES];
        let lifted = |l: usize| mask[n0 + v0 + l] != 0;
        let mut l = 0;
        while l < lanes {
            if bilinear && lifted(l) {
                // two voxels side by side where the next one is lifted too
                let pair = l + 1 < lanes && lifted(l + 1);
                let (t, p) = (&taps, &mut products);
                if pair {
                    blend_group::<S, 2>(s, scales, t, w, c, widths, l, row, stacked, p);
                } else {
                    blend_group::<S, 1>(s, scales, t, w, c, widths, l, row, stacked, p);
                }
                l += 1 + usize::from(pair);
                continue;
            }
            let st = &mut stacked[l * row..(l + 1) * row];
            for (si, sc) in scales.iter().enumerate() {
                let (ws, rs) = (&w[si * c..(si + 1) * c], &mut st[si * c..(si + 1) * c]);
                products[si][l] = if lifted(l) {
                    // nearest sampling's one tap
                    let first = [taps[si].first(l)];
                    blend_products(s, sc.features, first, ws, widths, [rs])[0]
                } else {
                    rs.fill(0.0);
                    s.splat(0.0)
                };
            }
            l += 1;
        }
        for (si, (a, p)) in alpha.iter_mut().zip(&products).take(ns).enumerate() {
            let mut sums = [0.0f32; 16];
            s.reduce_add_each(&p[..S::LANES], &mut sums);
            let ws = &w[si * c..(si + 1) * c];
            for (l, st) in stacked.chunks_exact(row).take(lanes).enumerate() {
                a[l] = logit_of(sums[l], &st[si * c..(si + 1) * c], ws, widths, b[si]);
            }
        }
        softmax_lanes(s, &mut alpha[..ns]);
        for (l, (st, ol)) in stacked
            .chunks_exact(row)
            .zip(out[v0 * c..].chunks_exact_mut(c))
            .take(lanes)
            .enumerate()
        {
            let a: [f32; decoder::flosp::MAX_SCALES] = core::array::from_fn(|si| alpha[si][l]);
            fuse_scales(s, st, &a, ns, c, widths, ol);
        }
        v0 += lanes;
    }
}

/// Voxels lifted into the stacked scratch before they are fused: one vector of them
/// (`FUSE_VOXELS * S * C` floats, 12 KiB for 3 scales of 64 channels, in L1).
pub const FUSE_VOXELS: usize = 16;

simd_fn!(
    /// FLoSP lifting of voxels `n0..` with the scales stacked into `stacked` ([`FUSE_VOXELS`]
    /// voxels of `S * C`, in cache) and fused by softmax into `out` (rows of `C`): the stacked
    /// volume never reaches memory, and each row equals [`flosp`] then [`scale_fusion`] bit
    /// for bit.
    pub fn flosp_softmax(scales: &[ScaleData<'_>], c: usize, mask: &[u32], bilinear: bool, wrap: bool, w: &[f32], b: &[f32], n0: usize, stacked: &mut [f32], out: &mut [f32]) => flosp_softmax_rows
);

/// The AMoE gate of one voxel from its logits `l`: `out[j] = exp(l[j] - m) / sum_i exp(l[i] -
/// m)` over the chosen experts (every one under softmax routing, the `t` largest under top-`t`,
/// ties to the lower index; `m` their largest logit), 0 for the others, the sum in expert
/// order, `exp` as [`simd::exp`] computes it; `1 / K` each under uniform routing.
pub fn gate_row(l: &[f32], routing: Routing, out: &mut [f32]) {
    let k = l.len();
    let top = match routing {
        Routing::Uniform => return out.fill(1.0 / k as f32),
        Routing::Softmax => k,
        Routing::TopK(t) => t,
    };
    // 1 for the chosen experts: those fewer than `top` others beat
    for (i, o) in out.iter_mut().enumerate() {
        let beaten = if top >= k {
            0
        } else {
            (0..k)
                .filter(|&j| l[j] > l[i] || (l[j] == l[i] && j < i))
                .count()
        };
        *o = if beaten < top { 1.0 } else { 0.0 };
    }
    let max = l
        .iter()
        .zip(out.iter())
        .filter(|(_, k)| **k > 0.0)
        .map(|(v, _)| *v)
        .fold(f32::NEG_INFINITY, f32::max);
    let mut z = 0.0;
    for (o, &v) in out.iter_mut().zip(l) {
        if *o > 0.0 {
            *o = simd::exp(Scalar, v - max);
            z += *o;
        }
    }
    for o in out.iter_mut() {
        *o /= z;
    }
}

#[inline(always)]
fn gate_softmax_rows<S: Simd>(s: S, logits: &[f32], k: usize, out: &mut [f32]) {
    // a vector of voxels side by side, one lane each, in the scalar code's arithmetic: each
    // voxel's gate is [`gate_row`]'s, bit for bit
    let (g, wide) = (S::LANES, Unfused(s));
    for (l, o) in logits.chunks(g * k).zip(out.chunks_mut(g * k)) {
        let n = o.len() / k;
        let column = |v: &[f32], j: usize| -> [f32; 16] {
            core::array::from_fn(|r| if r < n { v[r * k + j] } else { 0.0 })
        };
        // SAFETY: every lane array holds 16 >= LANES values.
        unsafe {
            let mut max = wide.splat(f32::NEG_INFINITY);
            for j in 0..k {
                max = wide.max(max, wide.load(column(l, j).as_ptr()));
            }
            let mut z = wide.splat(0.0);
            let mut e = [0.0f32; 16];
            for j in 0..k {
                let ej = simd::exp(wide, wide.sub(wide.load(column(l, j).as_ptr()), max));
                z = wide.add(z, ej);
                wide.store(e.as_mut_ptr(), ej);
                for (r, &er) in e.iter().enumerate().take(n) {
                    o[r * k + j] = er;
                }
            }
            for j in 0..k {
                wide.store(
                    e.as_mut_ptr(),
                    wide.div(wide.load(column(o, j).as_ptr()), z),
                );
                for (r, &er) in e.iter().enumerate().take(n) {
                    o[r * k + j] = er;
                }
            }
        }
    }
}

simd_fn!(
    /// [`gate_row`] under softmax routing for every row of `k` logits, a vector of voxels side
    /// by side (bit for bit `gate_row`'s, compiled for the CPU's instruction set).
    pub fn gate_softmax(logits: &[f32], k: usize, out: &mut [f32]) => gate_softmax_rows
);

#[inline(always)]
fn grad_rows<S: Simd>(s: S, x: &[f32], dims: [usize; 3], c: usize, row0: usize, out: &mut [f32]) {
    let [nx, ny, nz] = dims;
    let main = split::<S>(c);
    let half = s.splat(0.5);
    let at = |i: usize, j: usize, k: usize| ((i * ny + j) * nz + k) * c;
    for (r, o_row) in out.chunks_exact_mut(nz).enumerate() {
        let row = row0 + r;
        let (i, j) = (row / ny, row % ny);
        let (ip, im) = ((i + 1).min(nx - 1), i.saturating_sub(1));
        let (jp, jm) = ((j + 1).min(ny - 1), j.saturating_sub(1));
        for (k, o) in o_row.iter_mut().enumerate() {
            let (kp, km) = ((k + 1).min(nz - 1), k.saturating_sub(1));
            let pairs = [
                (at(ip, j, k), at(im, j, k)),
                (at(i, jp, k), at(i, jm, k)),
                (at(i, j, kp), at(i, j, km)),
            ];
            let mut acc = s.splat(0.0);
            let mut tail = 0.0f32;
            for (p, m) in pairs {
                let mut ch = 0;
                while ch < main {
                    // SAFETY: both voxels are inside `x`, `ch + LANES <= c`.
                    unsafe {
                        let d = s.mul(
                            s.sub(
                                s.load(x.as_ptr().add(p + ch)),
                                s.load(x.as_ptr().add(m + ch)),
                            ),
                            half,
                        );
                        acc = s.fma(d, d, acc);
                    }
                    ch += S::LANES;
                }
                for ch in main..c {
                    let d = (x[p + ch] - x[m + ch]) * 0.5;
                    tail += d * d;
                }
            }
            *o = (s.reduce_add(acc) + tail) / c as f32;
        }
    }
}

simd_fn!(
    /// GradEnergy3D of the `(i, j)` rows `row0..` (each `Z` outputs).
    pub fn grad_energy(x: &[f32], dims: [usize; 3], c: usize, row0: usize, out: &mut [f32]) => grad_rows
);

/// Per-axis `align_corners=False` sources of one output coordinate: `(i0, i1, frac)`.
#[derive(Clone, Copy, Debug, Default)]
pub struct Source {
    /// Lower input index.
    pub i0: usize,
    /// Upper input index (clamped).
    pub i1: usize,
    /// Weight of the upper one.
    pub f: f32,
}

impl Source {
    /// The sources of output `o` of an axis of `n` inputs upsampled by `factor`.
    pub fn new(o: usize, n: usize, factor: usize) -> Self {
        let src = ((o as f32 + 0.5) / factor as f32 - 0.5).max(0.0);
        let i0 = (src as usize).min(n - 1);
        Self {
            i0,
            i1: (i0 + 1).min(n - 1),
            f: src - i0 as f32,
        }
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn up_rows<S: Simd>(
    s: S,
    x: &[f32],
    dims: [usize; 3],
    c: usize,
    sx: &[Source],
    sy: &[Source],
    sz: &[Source],
    skip: Option<&[f32]>,
    row0: usize,
    out: &mut [f32],
) {
    let [nx, ny, nz] = dims;
    // every tap below reads a whole row of `x`: sources inside the axes, `x` of the dims
    assert!(x.len() >= nx * ny * nz * c);
    for (axis, n) in [(sx, nx), (sy, ny), (sz, nz)] {
        assert!(
            axis.iter().all(|a| a.i0 < n && a.i1 < n),
            "a source past its axis"
        );
    }
    let widths = Widths::of::<S>(c);
    let oz = sz.len();
    for (r, o_row) in out.chunks_exact_mut(oz * c).enumerate() {
        let row = row0 + r;
        let skip_row = skip.map(|sk| &sk[row * oz * c..(row + 1) * oz * c]);
        let (a, b) = (sx[row / sy.len()], sy[row % sy.len()]);
        // the row's four `(x, y)` sources: their column and `wi * wj`, once for its voxels
        let mut columns = [(0, 0.0f32); 4];
        for (n, (i, wi)) in [(a.i0, 1.0 - a.f), (a.i1, a.f)].into_iter().enumerate() {
            for (m, (j, wj)) in [(b.i0, 1.0 - b.f), (b.i1, b.f)].into_iter().enumerate() {
                columns[2 * n + m] = ((i * ny + j) * nz, wi * wj);
            }
        }
        for (k, o) in o_row.chunks_exact_mut(c).enumerate() {
            let z = sz[k];
            let (mut taps, mut n) = ([(0, 0.0); 8], 0);
            for &(col, wij) in &columns {
                for (l, wl) in [(z.i0, 1.0 - z.f), (z.i1, z.f)] {
                    // `wi * wj * wl`, as the weight's product is written
                    let wt = wij * wl;
                    if wt != 0.0 {
                        taps[n] = ((col + l) * c, wt);
                        n += 1;
                    }
                }
            }
            let sk = skip_row.map(|sk| &sk[k * c..(k + 1) * c]);
            // SAFETY: each tap is the row of an input voxel inside the axes (asserted above).
            unsafe {
                // inside a volume (eight taps) or a map (four): a count known to the loop
                if n == 8 {
                    each_width!(s, widths, |t, c0, c1| sum_taps_plus::<_, 8>(
                        t, x, &taps, sk, o, c0, c1
                    ));
                } else if n == 4 {
                    each_width!(s, widths, |t, c0, c1| sum_taps_plus::<_, 4>(
                        t, x, &taps, sk, o, c0, c1
                    ));
                } else {
                    let taps = &taps[..n];
                    each_width!(s, widths, |t, c0, c1| sum_taps_plus::<_, 0>(
                        t, x, taps, sk, o, c0, c1
                    ));
                }
            }
        }
    }
}

/// [`sum_taps`], plus `y[c0..c1]` before the store where given (`sum + y`, as [`add`] sums
/// them); `N > 0`: the first `N` taps, a count the loop knows.
///
/// # Safety
/// Every tap's `at + c1 <= f.len()` (the caller's proof, once for all its taps: a test here
/// reloads the taps just written, a stall per voxel).
#[inline(always)]
unsafe fn sum_taps_plus<S: Simd, const N: usize>(
    s: S,
    f: &[f32],
    taps: &[(usize, f32)],
    y: Option<&[f32]>,
    out: &mut [f32],
    c0: usize,
    c1: usize,
) {
    let taps = if N > 0 { &taps[..N] } else { taps };
    assert!(c1 <= out.len() && y.is_none_or(|y| c1 <= y.len()));
    /// `T` vectors from channel `ch` side by side: each its own chain of the taps in order.
    #[inline(always)]
    unsafe fn tile<S: Simd, const T: usize>(
        s: S,
        f: &[f32],
        taps: &[(usize, f32)],
        y: Option<&[f32]>,
        out: &mut [f32],
        ch: usize,
    ) {
        let mut v = [s.splat(0.0); T];
        // SAFETY: `ch + T LANES <= c1`, within `out` and `y` (asserted by the caller) and
        // every tap's row (its contract).
        unsafe {
            for &(at, wt) in taps {
                let (src, wv) = (f.as_ptr().add(at + ch), s.splat(wt));
                for (j, vj) in v.iter_mut().enumerate() {
                    *vj = s.fma(s.load(src.add(j * S::LANES)), wv, *vj);
                }
            }
            for (j, vj) in v.iter_mut().enumerate() {
                if let Some(y) = y {
                    *vj = s.add(*vj, s.load(y.as_ptr().add(ch + j * S::LANES)));
                }
                s.store(out.as_mut_ptr().add(ch + j * S::LANES), *vj);
            }
        }
    }
    let mut ch = c0;
    // SAFETY (each tile): inside `c1` by the loop bounds; the taps by the contract.
    unsafe {
        while ch + 4 * S::LANES <= c1 {
            tile::<S, 4>(s, f, taps, y, out, ch);
            ch += 4 * S::LANES;
        }
        if ch + 2 * S::LANES <= c1 {
            tile::<S, 2>(s, f, taps, y, out, ch);
            ch += 2 * S::LANES;
        }
        while ch < c1 {
            tile::<S, 1>(s, f, taps, y, out, ch);
            ch += S::LANES;
        }
    }
}

simd_fn!(
    /// Multilinear upsampling of output rows `row0..` (a row is one `(ox, oy)`), plus `skip`
    /// (the whole output's shape) where given, as [`add`] then sums it; 2D maps are `[1, H, W,
    /// C]` with a one-entry `sx`.
    pub fn upsample(x: &[f32], dims: [usize; 3], c: usize, sx: &[Source], sy: &[Source], sz: &[Source], skip: Option<&[f32]>, row0: usize, out: &mut [f32]) => up_rows
);

#[inline(always)]
fn scale_rows_by<S: Simd>(
    s: S,
    x: &[f32],
    c: usize,
    per_channel: Option<&[f32]>,
    per_row: &[f32],
    out: &mut [f32],
) {
    #[inline(always)]
    fn span<S: Simd>(
        s: S,
        xr: &[f32],
        pc: Option<&[f32]>,
        m: f32,
        or: &mut [f32],
        c0: usize,
        c1: usize,
    ) {
        let mv = s.splat(m);
        let mut ch = c0;
        while ch < c1 {
            // SAFETY: `ch + LANES <= c1 <= c`, the length of both rows and of `pc`.
            unsafe {
                let mut v = s.load(xr.as_ptr().add(ch));
                if let Some(pc) = pc {
                    v = s.mul(v, s.load(pc.as_ptr().add(ch)));
                }
                s.store(or.as_mut_ptr().add(ch), s.mul(v, mv));
            };
            ch += S::LANES;
        }
    }
    assert!(per_channel.is_none_or(|pc| pc.len() >= c));
    let widths = Widths::of::<S>(c);
    for ((xr, or), &m) in x.chunks_exact(c).zip(out.chunks_exact_mut(c)).zip(per_row) {
        each_width!(s, widths, |t, c0, c1| span(
            t,
            xr,
            per_channel,
            m,
            or,
            c0,
            c1
        ));
    }
}

simd_fn!(
    /// `out[n, c] = (x[n, c] * per_channel[c]) * per_row[n]` (without `per_channel`: `x[n, c]
    /// * per_row[n]`), each product rounded as the two scalings done one pass after the other.
    pub fn scale_rows(x: &[f32], c: usize, per_channel: Option<&[f32]>, per_row: &[f32], out: &mut [f32]) => scale_rows_by
);

#[inline(always)]
fn mean_max_rows<S: Simd>(s: S, x: &[f32], c: usize, per_channel: Option<&[f32]>, out: &mut [f32]) {
    let main = split::<S>(c);
    assert!(per_channel.is_none_or(|pc| pc.len() >= c));
    for (xr, o) in x.chunks_exact(c).zip(out.chunks_exact_mut(2)) {
        let (mut sum, mut mx) = (s.splat(0.0), s.splat(f32::NEG_INFINITY));
        let mut ch = 0;
        while ch < main {
            // SAFETY: `ch + LANES <= c`, the length of `xr` and of `pc`.
            let v = unsafe {
                let v = s.load(xr.as_ptr().add(ch));
                match per_channel {
                    Some(pc) => s.mul(v, s.load(pc.as_ptr().add(ch))),
                    None => v,
                }
            };
            sum = s.add(sum, v);
            mx = s.max(mx, v);
            ch += S::LANES;
        }
        let (mut total, mut m) = (
            s.reduce_add(sum),
            if main > 0 {
                s.reduce_max(mx)
            } else {
                f32::NEG_INFINITY
            },
        );
        for (j, &v) in xr.iter().enumerate().skip(main) {
            let v = per_channel.map_or(v, |pc| v * pc[j]);
            total += v;
            m = m.max(v);
        }
        o[0] = total / c as f32;
        o[1] = m;
    }
}

simd_fn!(
    /// `out[n] = [mean_c y[n, c], max_c y[n, c]]` for `y[n, c] = x[n, c] * per_channel[c]`
    /// (`x` without `per_channel`), each `y` rounded as a scaling pass stores it: CBAM's
    /// pooled map.
    pub fn mean_max(x: &[f32], c: usize, per_channel: Option<&[f32]>, out: &mut [f32]) => mean_max_rows
);

/// The widths [`gemm_tile`] multiplies on `isa` are multiples of this: two AVX2 vectors, or
/// half an AVX-512 vector (its last 8 columns of two rows share one vector).
pub fn tile_width(isa: Isa) -> usize {
    if isa == Isa::Avx512 { 8 } else { 16 }
}

/// `N` consecutive vectors from `p`.
///
/// # Safety
/// `p` valid for `N * LANES` reads.
#[inline(always)]
unsafe fn load_vectors<S: Simd, const N: usize>(s: S, p: *const f32) -> [S::V; N] {
    // SAFETY: `j * LANES + LANES <= N * LANES` elements from `p`.
    core::array::from_fn(|j| unsafe { s.load(p.add(j * S::LANES)) })
}

/// The operands of one tile call: the rows of `x`, `w [k, m]`, `bias [m]`, `resid [rows, m]`.
/// Row `r` of the left matrix is the concatenation of the runs `x[r * stride + run ..][..run_len]`
/// for each `run` in `runs`, in order, `k = runs.len() * run_len` values (a row-major
/// `x [rows, k]` is one run of `k` at stride `k`; a conv's row is its taps' input lines).
#[derive(Clone, Copy)]
struct Product<'a> {
    x: &'a [f32],
    stride: usize,
    runs: &'a [usize],
    run_len: usize,
    w: &'a [f32],
    m: usize,
    bias: Option<&'a [f32]>,
    resid: Option<&'a [f32]>,
}

impl Product<'_> {
    /// Checks that every row of an `out [rows, m]` reads inside `x`, `w`, `bias` and `resid`.
    fn check(&self, rows: usize) {
        let k = self.runs.len() * self.run_len;
        let last = self.runs.iter().max().map_or(0, |&r| r + self.run_len);
        assert!(rows == 0 || (rows - 1) * self.stride + last <= self.x.len());
        assert!(self.m.is_multiple_of(8) && k * self.m <= self.w.len());
        assert!(self.bias.is_none_or(|b| b.len() >= self.m));
        assert!(self.resid.is_none_or(|r| r.len() >= rows * self.m));
    }
}

/// `out[r, c0 .. c0 + NR L + NH L/2] = (x[r .. r + MR, :] w[:, c0 ..] + bias[c0 ..]) +
/// resid[r .., c0 ..]` for one tile of `MR` rows by `NR` vectors of `L` columns and `NH`
/// half-width vectors (AVX-512's last 8 columns: of two rows in one vector in a tile of even
/// `MR`, else in an AVX2 vector), accumulated in registers over the part `k0 .. k1` of `k` in
/// order: from zero for the first part, else from the partial sums a call before stored in
/// `out`; after the last part (`k1 = k`) the bias and then the residual added on the
/// registers.
#[inline(always)]
fn gemm_tile_at<S: Simd, const NR: usize, const NH: usize, const MR: usize>(
    s: S,
    p: Product<'_>,
    out: &mut [f32],
    r: usize,
    c0: usize,
    [k0, k1]: [usize; 2],
) {
    let Product {
        x,
        stride,
        runs,
        run_len,
        w,
        m,
        bias,
        resid,
    } = p;
    let h = s.half();
    let c_half = c0 + NR * S::LANES;
    debug_assert!((r + MR) * m <= out.len());
    debug_assert!(c_half + NH * <S::Half as Simd>::LANES <= m);
    // On AVX-512 the half-width columns of rows `2j` and `2j + 1` share one vector (low and
    // high lanes): one FMA of a blend of the two rows' broadcasts by the weights loaded into
    // both halves, where two AVX2 FMAs took two slots. Each lane's FMAs are the same.
    let paired = NH == 1 && S::LANES >= 16 && MR.is_multiple_of(2);
    let mut acc = [[s.splat(0.0); NR]; MR];
    let mut acc_h = [[h.splat(0.0); NH]; MR];
    // rows `2j, 2j + 1` in `acc_p[j]` (the first `MR / 2`) when `paired`
    let mut acc_p = [s.splat(0.0); MR];
    let pairs = if paired { MR / 2 } else { 0 };
    if k0 > 0 {
        // the partial sums of `k < k0`, stored by the call before
        for (i, (acc_row, acc_row_h)) in acc.iter_mut().zip(&mut acc_h).enumerate() {
            // SAFETY: row `r + i < rows` of `out [rows, m]`, the columns the stores below
            // write: `c0 .. c_half + NH LANES / 2 <= m`.
            unsafe {
                let o = out.as_ptr().add((r + i) * m);
                *acc_row = load_vectors(s, o.add(c0));
                if !paired {
                    *acc_row_h = load_vectors(h, o.add(c_half));
                }
            }
        }
        for (j, v) in acc_p[..pairs].iter_mut().enumerate() {
            // SAFETY: rows `r + 2j, r + 2j + 1 < rows`, columns `c_half .. + LANES / 2 <= m`.
            *v = unsafe {
                let at = out.as_ptr().add((r + 2 * j) * m + c_half);
                s.load_halves(at, at.add(m))
            };
        }
    }
    let last = k1 == runs.len() * run_len;
    let mut w_row = w.as_ptr().wrapping_add(k0 * m);
    for (ri, &run) in runs.iter().enumerate() {
        let first = r * stride + run;
        let (t0, t1) = (
            k0.saturating_sub(ri * run_len).min(run_len),
            k1.saturating_sub(ri * run_len).min(run_len),
        );
        for t in t0..t1 {
            // SAFETY: `w_row` is row `kk < k` of `w [k, m]` (`Product::check`),
            // `c0 + NR LANES = c_half <= c_half + NH LANES / 2 <= m`: the loads inside it.
            let wv: [S::V; NR] = unsafe { load_vectors(s, w_row.add(c0)) };
            let (wh, wp): ([<S::Half as Simd>::V; NH], S::V) = if paired {
                ([h.splat(0.0); NH], unsafe {
                    s.load_half_twice(w_row.add(c_half))
                })
            } else {
                (unsafe { load_vectors(h, w_row.add(c_half)) }, s.splat(0.0))
            };
            w_row = w_row.wrapping_add(m);
            let mut above = s.splat(0.0);
            for i in 0..MR {
                // SAFETY: row `r + i < rows`, `t < run_len`: inside `x` (`Product::check`).
                let xv = unsafe { *x.get_unchecked(first + i * stride + t) };
                let a = s.splat(xv);
                for (av, &wj) in acc[i].iter_mut().zip(&wv) {
                    *av = s.fma(a, wj, *av);
                }
                if paired {
                    if i % 2 == 1 {
                        acc_p[i / 2] = s.fma(s.blend_halves(above, a), wp, acc_p[i / 2]);
                    }
                    above = a;
                } else if NH > 0 {
                    let a = h.splat(xv);
                    for (av, &wj) in acc_h[i].iter_mut().zip(&wh) {
                        *av = h.fma(a, wj, *av);
                    }
                }
            }
        }
    }
    if let (true, Some(b)) = (last, bias) {
        // SAFETY: `c_half + NH LANES / 2 <= m <= b.len()` (checked by the caller).
        let bv: [S::V; NR] = unsafe { load_vectors(s, b.as_ptr().add(c0)) };
        for acc_row in &mut acc {
            for (v, &bj) in acc_row.iter_mut().zip(&bv) {
                *v = s.add(*v, bj);
            }
        }
        if paired {
            // SAFETY: as for `bv`, columns `c_half .. + LANES / 2 <= m`.
            let bp = unsafe { s.load_half_twice(b.as_ptr().add(c_half)) };
            for v in &mut acc_p[..pairs] {
                *v = s.add(*v, bp);
            }
        } else {
            // SAFETY: as for `bv`.
            let bh: [<S::Half as Simd>::V; NH] = unsafe { load_vectors(h, b.as_ptr().add(c_half)) };
            for acc_row_h in &mut acc_h {
                for (v, &bj) in acc_row_h.iter_mut().zip(&bh) {
                    *v = h.add(*v, bj);
                }
            }
        }
    }
    if let (true, Some(res)) = (last, resid) {
        for (i, (acc_row, acc_row_h)) in acc.iter_mut().zip(&mut acc_h).enumerate() {
            // SAFETY: row `r + i < rows`, columns `c0 .. c_half + NH LANES / 2 <= m`, inside
            // `resid [rows, m]` (checked by the caller).
            let rv: [S::V; NR] = unsafe { load_vectors(s, res.as_ptr().add((r + i) * m + c0)) };
            for (v, &rj) in acc_row.iter_mut().zip(&rv) {
                *v = s.add(*v, rj);
            }
            if !paired {
                // SAFETY: as for `rv`.
                let rh: [<S::Half as Simd>::V; NH] =
                    unsafe { load_vectors(h, res.as_ptr().add((r + i) * m + c_half)) };
                for (v, &rj) in acc_row_h.iter_mut().zip(&rh) {
                    *v = h.add(*v, rj);
                }
            }
        }
        for (j, v) in acc_p[..pairs].iter_mut().enumerate() {
            // SAFETY: rows `r + 2j, r + 2j + 1 < rows`, columns as above.
            let rp = unsafe {
                let at = res.as_ptr().add((r + 2 * j) * m + c_half);
                s.load_halves(at, at.add(m))
            };
            *v = s.add(*v, rp);
        }
    }
    for (i, (acc_row, acc_row_h)) in acc.iter().zip(&acc_h).enumerate() {
        // SAFETY: row `r + i < rows` starts inside `out [rows, m]`.
        let o = unsafe { out.as_mut_ptr().add((r + i) * m) };
        for (j, &v) in acc_row.iter().enumerate() {
            // SAFETY: row `r + i < rows`, columns `c0 + j LANES .. + LANES <= m`.
            unsafe { s.store(o.add(c0 + j * S::LANES), v) };
        }
        if !paired {
            for (j, &v) in acc_row_h.iter().enumerate() {
                // SAFETY: row `r + i < rows`, columns up to `c_half + NH LANES / 2 <= m`.
                unsafe { h.store(o.add(c_half + j * <S::Half as Simd>::LANES), v) };
            }
        }
    }
    for (j, &v) in acc_p[..pairs].iter().enumerate() {
        // SAFETY: rows `r + 2j, r + 2j + 1 < rows`, columns `c_half .. + LANES / 2 <= m`.
        unsafe {
            let at = out.as_mut_ptr().add((r + 2 * j) * m + c_half);
            s.store_halves(at, at.add(m), v);
        }
    }
}

/// Every tile of `NR` vectors and `NH` half vectors of columns from each `c0` in `columns`:
/// `MR` rows at a time, the rows left in tiles of 6, 4, 2 and 1 (a lone row waits on its
/// FMAs' latency).
#[inline(always)]
fn gemm_tiles<S: Simd, const NR: usize, const NH: usize, const MR: usize>(
    s: S,
    p: Product<'_>,
    out: &mut [f32],
    columns: impl Iterator<Item = usize>,
    ks: [usize; 2],
) {
    let rows = out.len() / p.m;
    for c0 in columns {
        let mut r = 0;
        while r + MR <= rows {
            gemm_tile_at::<S, NR, NH, MR>(s, p, out, r, c0, ks);
            r += MR;
        }
        if MR > 6 && r + 6 <= rows {
            gemm_tile_at::<S, NR, NH, 6>(s, p, out, r, c0, ks);
            r += 6;
        }
        if MR > 4 && r + 4 <= rows {
            gemm_tile_at::<S, NR, NH, 4>(s, p, out, r, c0, ks);
            r += 4;
        }
        if r + 2 <= rows {
            gemm_tile_at::<S, NR, NH, 2>(s, p, out, r, c0, ks);
            r += 2;
        }
        if r < rows {
            gemm_tile_at::<S, NR, NH, 1>(s, p, out, r, c0, ks);
        }
    }
}

/// Longest part of `k` a pass of [`product_tiles`] takes over every tile before the next:
/// a dense conv's `k = ky kx C` (1512 to 2880 in paper-h3o's 2D decoder) goes in even parts
/// of at most this, so that a part's weights (128 KiB a panel of 64 columns) and input runs
/// stay in L2 while every tile of rows reads them; in one pass they came from L3 for each
/// tile. On 2 cores of a Zen 5 (alternating in one process, 25th percentiles): a 3x3 conv of
/// 256 + 64 -> 128 channels at 64x128 16.19 -> 14.17 ms and 16.01 -> 13.95 (two rounds), one
/// of 176 -> 256 at 32x64 4.08 -> 3.96, one of 128 + 40 -> 64 at 128x256 (its weights in L2
/// already) 14.72 -> 14.84. Fixed parts of 1024 did as well as 512, of 256 and 128 worse.
const K_PART: usize = 512;

/// Every tile of `out [rows, p.m]`, in passes over even parts of `k` of at most [`K_PART`]:
/// each tile's partial sums stored after a part and loaded before the next, so every
/// product has the FMAs of one pass in the same order, bit for bit.
#[inline(always)]
fn product_tiles<S: Simd>(s: S, p: Product<'_>, out: &mut [f32]) {
    p.check(out.len() / p.m);
    let k = p.runs.len() * p.run_len;
    let part = k.div_ceil(k.div_ceil(K_PART).max(1)).max(1);
    let mut k0 = 0;
    loop {
        let k1 = (k0 + part).min(k);
        product_tiles_k(s, p, out, [k0, k1]);
        if k1 == k {
            break;
        }
        k0 = k1;
    }
}

/// The tiles of `out [rows, p.m]` over `k` in `[k0, k1)` ([`gemm_tile_at`]).
#[inline(always)]
fn product_tiles_k<S: Simd>(s: S, p: Product<'_>, out: &mut [f32], ks: [usize; 2]) {
    let m = p.m;
    if S::LANES >= 16 {
        // AVX-512's 32 registers: tiles of up to 24 accumulators, the weights and the
        // broadcasts. Panels of 64 columns in 6 rows (10 loads a `k` for 24 FMAs, against 14
        // in 12 rows of 32) and at most one of 32, the last (up to 56) in one tile wide.
        let last = if m.is_multiple_of(64) {
            m
        } else if m <= 56 {
            0
        } else {
            m - 32 - m % 32
        };
        let wide = last - last % 64;
        gemm_tiles::<S, 4, 0, 6>(s, p, out, (0..wide).step_by(64), ks);
        if wide < last {
            gemm_tiles::<S, 2, 0, 12>(s, p, out, core::iter::once(wide), ks);
        }
        let one = core::iter::once(last);
        match m - last {
            0 => {}
            8 => gemm_tiles::<S, 0, 1, 12>(s, p, out, one, ks),
            16 => gemm_tiles::<S, 1, 0, 12>(s, p, out, one, ks),
            24 => gemm_tiles::<S, 1, 1, 12>(s, p, out, one, ks),
            32 => gemm_tiles::<S, 2, 0, 12>(s, p, out, one, ks),
            40 => gemm_tiles::<S, 2, 1, 8>(s, p, out, one, ks),
            48 => gemm_tiles::<S, 3, 0, 8>(s, p, out, one, ks),
            _ => gemm_tiles::<S, 3, 1, 6>(s, p, out, one, ks),
        }
    } else {
        // AVX2's 16: 6 rows of two vectors, the two weight vectors and the broadcast
        assert!(m.is_multiple_of(2 * S::LANES));
        gemm_tiles::<S, 2, 0, 6>(s, p, out, (0..m).step_by(2 * S::LANES), ks);
    }
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_tile_rows<S: Simd>(
    s: S,
    x: &[f32],
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    resid: Option<&[f32]>,
    out: &mut [f32],
) {
    // a stored `x [rows, k]`: one run of `k` values at stride `k`
    let p = Product {
        x,
        stride: k,
        runs: &[0],
        run_len: k,
        w,
        m,
        bias,
        resid,
    };
    product_tiles(s, p, out);
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn gemm_runs_rows<S: Simd>(
    s: S,
    x: &[f32],
    stride: usize,
    runs: &[usize],
    run_len: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    out: &mut [f32],
) {
    let p = Product {
        x,
        stride,
        runs,
        run_len,
        w,
        m,
        bias,
        resid: None,
    };
    product_tiles(s, p, out);
}

simd_fn!(
    /// [`gemm_tile`] of a left matrix that is never stored: row `r` of `x` is the runs
    /// `x[r * stride + run ..][..run_len]`, `run` in `runs` in order, `k = runs.len() *
    /// run_len` values (a 2D conv's rows: one run per kernel row, the `kx * c` taps of a
    /// zero-padded input row, the next output position `stride_x * c` further on). The same
    /// FMAs in the same order as [`gemm_tile`] of those rows stored.
    pub fn gemm_runs(x: &[f32], stride: usize, runs: &[usize], run_len: usize, w: &[f32], m: usize, bias: Option<&[f32]>, out: &mut [f32]) => gemm_runs_rows
);

simd_fn!(
    /// `out = (x w + bias) + resid` for row-major `x [rows, k]`, `w [k, m]`, `out [rows, m]`
    /// (and `resid` its shape) with `m` a multiple of [`tile_width`], in register tiles (AVX2:
    /// 6 rows by 2 vectors; AVX-512: panels of 64 columns in 6 rows by 4 vectors and at most
    /// one of 32 in 12 rows by 2, the last panel, up to 56 wide, in one tile of up to 24
    /// accumulators, its last 8 columns of two rows in one vector), the weights read from
    /// cache, nothing packed, the bias and the residual
    /// added before the tile is stored. Each product is
    /// `fma(x[r, k-1], w[k-1, c], ... fma(x[r, 0], w[0, c], 0))`, the order of faer's kernel
    /// while it does not split `k`. (An activation applied on the registers as well was 2-15%
    /// slower than a pass of its own over the stored tile: it spills.)
    pub fn gemm_tile(x: &[f32], k: usize, w: &[f32], m: usize, bias: Option<&[f32]>, resid: Option<&[f32]>, out: &mut [f32]) => gemm_tile_rows
);

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Isa;

    #[inline(always)]
    fn unfused_exp_rows<S: Simd>(s: S, x: &[f32], exp: &mut [f32], sigmoid: &mut [f32]) {
        let u = Unfused(s);
        for (i, xc) in x.chunks_exact(S::LANES).enumerate() {
            // SAFETY: `x`, `exp` and `sigmoid` have the same length, a multiple of `LANES`.
            unsafe {
                let v = u.load(xc.as_ptr());
                u.store(exp.as_mut_ptr().add(i * S::LANES), simd::exp(u, v));
                u.store(sigmoid.as_mut_ptr().add(i * S::LANES), simd::sigmoid(u, v));
            }
        }
    }

    simd_fn!(fn unfused_exp(x: &[f32], exp: &mut [f32], sigmoid: &mut [f32]) => unfused_exp_rows);

    /// `exp(x)` and `exp_signed::<true>(x)` on `S`'s own vectors.
    #[inline(always)]
    fn fused_exp_rows<S: Simd>(s: S, x: &[f32], exp: &mut [f32], exp_neg: &mut [f32]) {
        let rows = exp
            .chunks_exact_mut(S::LANES)
            .zip(exp_neg.chunks_exact_mut(S::LANES));
        for (xc, (ec, nc)) in x.chunks_exact(S::LANES).zip(rows) {
            // SAFETY: `xc`, `ec` and `nc` hold `LANES` values each.
            unsafe {
                let v = s.load(xc.as_ptr());
                s.store(ec.as_mut_ptr(), simd::exp(s, v));
                s.store(nc.as_mut_ptr(), simd::exp_signed::<S, true>(s, v));
            }
        }
    }

    simd_fn!(fn fused_exp(x: &[f32], exp: &mut [f32], exp_neg: &mut [f32]) => fused_exp_rows);

    /// The sigmoid's `exp(-x)` with the sign folded into the constants has the bits of `exp`
    /// of the negated input, on every path, over `[-100, 100]` and at the clamps.
    #[test]
    fn exp_of_the_negation_folded_equals_exp_of_minus_x_bit_for_bit() {
        let x: Vec<f32> = (0..16 * 8192)
            .map(|i| (i as f32 / (16.0 * 8192.0) - 0.5) * 200.0 + (i % 5) as f32 * 1e-3)
            .chain([-88.3, 88.3, -87.3, 87.3, 0.0, -0.0].repeat(16))
            .collect();
        let minus: Vec<f32> = x.iter().map(|v| -v).collect();
        for isa in Isa::available() {
            let (mut folded, mut want, mut unused) =
                (vec![0.0; x.len()], vec![0.0; x.len()], vec![0.0; x.len()]);
            fused_exp(isa, &x, &mut unused, &mut folded);
            fused_exp(isa, &minus, &mut want, &mut unused);
            for (i, (f, w)) in folded.iter().zip(&want).enumerate() {
                assert_eq!(f.to_bits(), w.to_bits(), "{isa:?} exp(-{})", x[i]);
            }
        }
    }

    /// `each`: [`Simd::reduce_add_each`] of every `LANES` vectors of `x`; `alone`: their
    /// `reduce_add` one by one.
    #[inline(always)]
    fn sums_each_and_one_by_one<S: Simd>(s: S, x: &[f32], each: &mut [f32], alone: &mut [f32]) {
        let n = S::LANES * S::LANES;
        for ((x, e), a) in x
            .chunks_exact(n)
            .zip(each.chunks_exact_mut(S::LANES))
            .zip(alone.chunks_exact_mut(S::LANES))
        {
            // SAFETY: `LANES` vectors of `LANES` values in `x`.
            let v: Vec<S::V> = (0..S::LANES)
                .map(|l| unsafe { s.load(x.as_ptr().add(l * S::LANES)) })
                .collect();
            s.reduce_add_each(&v, e);
            for (ai, &vi) in a.iter_mut().zip(&v) {
                *ai = s.reduce_add(vi);
            }
        }
    }

    simd_fn!(fn sums_each(x: &[f32], each: &mut [f32], alone: &mut [f32]) => sums_each_and_one_by_one);

    /// The vectors' sums side by side are `reduce_add`'s, bit for bit, on every path, on
    /// values of mixed signs and magnitudes that make the order of the adds matter (a lane
    /// sum taken left to right differs from `reduce_add`'s in at least one vector in eight).
    #[test]
    fn sums_side_by_side_equal_reduce_add_bit_for_bit() {
        let n = 16 * 16 * 64;
        let x: Vec<f32> = (0..n)
            .map(|i| ((i * 7919 % 1013) as f32 - 506.0) * 10f32.powi((i % 9) as i32 - 4))
            .collect();
        for isa in Isa::available() {
            let (mut each, mut alone) = (vec![f32::NAN; n], vec![f32::NAN; n]);
            sums_each(isa, &x, &mut each, &mut alone);
            let lanes = match isa {
                Isa::Avx512 => 16,
                Isa::Avx2 => 8,
                Isa::Scalar => 1,
            };
            let mut order_matters = 0;
            for (i, v) in x.chunks_exact(lanes).enumerate() {
                assert_eq!(each[i].to_bits(), alone[i].to_bits(), "{isa:?} vector {i}");
                let serial = v.iter().fold(0.0f32, |a, &b| a + b);
                order_matters += usize::from(serial.to_bits() != alone[i].to_bits());
            }
            let vectors = n / lanes;
            assert!(
                lanes == 1 || order_matters * 8 > vectors,
                "{isa:?}: the order matters in {order_matters} of {vectors} vectors only"
            );
        }
    }

    /// [`Unfused`] vectors compute the one-value code's bits (the scale softmax relies on it):
    /// `exp` and `sigmoid` over `[-100, 100]`, at its clamps (the smallest results, near -87.3)
    /// and signed zeros.
    #[test]
    fn unfused_vectors_equal_the_scalar_code_bit_for_bit() {
        let x: Vec<f32> = (0..16 * 4096)
            .map(|i| (i as f32 / (16.0 * 4096.0) - 0.5) * 200.0 + (i % 7) as f32 * 1e-3)
            .chain([-87.3, -87.29, -86.9, 88.3, 88.29, 0.0, -0.0, 1e-30, -1e-30].repeat(16))
            .collect();
        for isa in Isa::available() {
            let (mut e, mut sg) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            unfused_exp(isa, &x, &mut e, &mut sg);
            for (i, &xi) in x.iter().enumerate() {
                let (we, ws) = (simd::exp(Scalar, xi), simd::sigmoid(Scalar, xi));
                assert_eq!(e[i].to_bits(), we.to_bits(), "{isa:?} exp({xi})");
                assert_eq!(sg[i].to_bits(), ws.to_bits(), "{isa:?} sigmoid({xi})");
            }
        }
    }

    /// `exp` within the error its doc states (2.3e-7 relative) of `f64`'s over its unclamped
    /// range `[-87.3, 88.3]`, on a dense sweep and at both ends: with fused multiply-adds
    /// (the kernels' vectors) and without (the scalar code and [`Unfused`] vectors).
    #[test]
    fn exp_is_within_its_stated_error_of_f64() {
        let n = 16 * 65536;
        let x: Vec<f32> = (0..n)
            .map(|i| -87.3 + 175.6 * i as f32 / (n - 1) as f32)
            .chain([-87.3, 88.3, 0.0, -0.0, 0.5, -0.5, 0.346_573_6].repeat(16))
            .map(|v: f32| v.clamp(-87.3, 88.3))
            .collect();
        for isa in Isa::available() {
            let (mut e, mut sg) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            let mut fused = vec![0.0; x.len()];
            unfused_exp(isa, &x, &mut e, &mut sg);
            fused_exp(isa, &x, &mut fused, &mut sg);
            for (path, e) in [("unfused", &e), ("fused", &fused)] {
                let (mut worst, mut at) = (0.0f64, 0.0f32);
                for (&xi, &ei) in x.iter().zip(e) {
                    let want = f64::from(xi).exp();
                    let err = (f64::from(ei) - want).abs() / want;
                    if err > worst {
                        (worst, at) = (err, xi);
                    }
                }
                assert!(
                    worst <= 2.3e-7,
                    "{isa:?} {path}: exp error {worst:e} at x = {at}"
                );
            }
        }
    }

    /// `act(x + shift)` one vector at a time: what the kernels computed before [`Interleaved`].
    #[inline(always)]
    fn shift_act_per_vector<S: Simd>(
        s: S,
        buf: &mut [f32],
        c: usize,
        shift: &[f32],
        a: Activation,
    ) {
        #[inline(always)]
        fn span<S: Simd>(s: S, r: &mut [f32], shift: &[f32], a: Activation, c0: usize, c1: usize) {
            for ch in (c0..c1).step_by(S::LANES) {
                // SAFETY: `ch + LANES <= c1 <= c`; `shift` has `c`.
                unsafe {
                    let v = s.add(s.load(r.as_ptr().add(ch)), s.load(shift.as_ptr().add(ch)));
                    s.store(r.as_mut_ptr().add(ch), act(s, a, v));
                }
            }
        }
        let widths = Widths::of::<S>(c);
        for r in buf.chunks_exact_mut(c) {
            each_width!(s, widths, |t, c0, c1| span(t, r, shift, a, c0, c1));
        }
    }

    simd_fn!(fn bias_act_per_vector(buf: &mut [f32], c: usize, shift: &[f32], a: Activation) => shift_act_per_vector);

    /// The side-by-side chains change the schedule, not the arithmetic: every activation,
    /// over widths that reach the interleaved, the single-vector and the scalar parts of a row
    /// and values across GELU's lower tail and the exp clamps, equals one vector at a time.
    #[test]
    fn interleaved_activations_equal_one_vector_at_a_time_bit_for_bit() {
        for isa in Isa::available() {
            for a in crate::suite::ACTIVATIONS {
                for c in [1, 5, 8, 24, 32, 37, 64, 100] {
                    let rows = 7;
                    let x: Vec<f32> = (0..rows * c)
                        .map(|i| ((i * 7919 % 4001) as f32 / 4000.0 - 0.5) * 24.0)
                        .collect();
                    let shift: Vec<f32> = (0..c).map(|i| i as f32 * 0.03 - 0.4).collect();
                    let (mut fast, mut slow) = (x.clone(), x.clone());
                    bias_act_in_place(isa, &mut fast, c, Some(&shift), a);
                    bias_act_per_vector(isa, &mut slow, c, &shift, a);
                    let mut mapped = vec![0.0; x.len()];
                    affine(isa, &x, c, None, Some(&shift), a, &mut mapped);
                    for (i, ((f, s), m)) in fast.iter().zip(&slow).zip(&mapped).enumerate() {
                        assert_eq!(
                            f.to_bits(),
                            s.to_bits(),
                            "{isa:?} {a:?} c {c} at {i}: {f} vs {s}"
                        );
                        assert_eq!(
                            m.to_bits(),
                            s.to_bits(),
                            "affine {isa:?} {a:?} c {c} at {i}"
                        );
                    }
                }
            }
        }
    }

    #[inline(always)]
    fn taps_by_lanes<S: Simd>(
        s: S,
        sc: &ScaleData<'_>,
        c: usize,
        bilinear: bool,
        wrap: bool,
        out: &mut [Taps],
    ) {
        for n in (0..out.len()).step_by(S::LANES) {
            let mut taps = TapLanes::NONE;
            taps_lanes(s, sc, c, bilinear, wrap, n, &mut taps);
            for (l, o) in out[n..].iter_mut().take(S::LANES).enumerate() {
                *o = taps.lane(l);
            }
        }
    }

    simd_fn!(fn taps_all(sc: &ScaleData<'_>, c: usize, bilinear: bool, wrap: bool, out: &mut [Taps]) => taps_by_lanes);

    /// The vector taps are [`taps_one`]'s, bit for bit, on the points that test each branch:
    /// both map edges and one width beyond (the wrap limits), integers and halves (floor and
    /// nearest rounding), signed zeros, points at, inside and past [`TAP_REACH`], infinities
    /// and NaN.
    #[test]
    fn taps_across_voxels_equal_taps_one_at_a_time() {
        for size in [[1, 1], [3, 5], [6, 7]] {
            let [h, w] = size.map(|v| v as f32);
            let mut special = vec![0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 1e7, -1e7, 2.5e6];
            for r in [TAP_REACH, -TAP_REACH] {
                special.extend([r, r.next_down(), r.next_up()]);
            }
            special.extend([f32::INFINITY, f32::NEG_INFINITY, f32::NAN]);
            for edge in [w, h] {
                for k in -9..=9 {
                    special.push(edge * (k as f32) * 0.5);
                    special.push(edge * (k as f32) * 0.5 - 0.25);
                    special.push((edge * (k as f32) * 0.5 - 1.0).next_down());
                }
            }
            let mut points: Vec<f32> = special
                .iter()
                .flat_map(|&x| special.iter().flat_map(move |&y| [x, y]))
                .collect();
            points.resize(points.len().next_multiple_of(32), 0.0);
            let features = vec![0.0; size[0] * size[1] * 3];
            let sc = ScaleData {
                features: &features,
                size,
                positions: &points,
                offset: [0.0, 0.0],
            };
            for isa in &Isa::available() {
                for bilinear in [true, false] {
                    for wrap in [true, false] {
                        let mut got = vec![[(0, 0.0); 4]; points.len() / 2];
                        taps_all(*isa, &sc, 3, bilinear, wrap, &mut got);
                        for (i, g) in got.iter().enumerate() {
                            let (px, py) = (points[2 * i], points[2 * i + 1]);
                            let want = taps_one(px, py, size, 3, bilinear, wrap);
                            let same = g
                                .iter()
                                .zip(&want)
                                .all(|(a, b)| a.0 == b.0 && a.1.to_bits() == b.1.to_bits());
                            assert!(
                                same,
                                "{isa:?} {size:?} bilinear {bilinear} wrap {wrap} at ({px}, {py}): {g:?} vs {want:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    /// The run form of the small conv's tap sums equals the taps summed one element at a time
    /// in order, bit for bit (FMA in vectors, two roundings in the scalar tail), for runs that
    /// end in every mix of 8-, 4-, 2- and 1-vector tiles and scalar lanes.
    #[test]
    fn tap_runs_equal_taps_summed_in_order() {
        let p: Vec<f32> = (0..6000)
            .map(|i| ((i * 7919 % 997) as f32 - 498.0) / 97.0)
            .collect();
        let taps: Vec<(usize, f32)> = (0..343)
            .map(|t| ((t * 31) % 700, ((t * 13 % 17) as f32 - 8.0) / 7.0))
            .collect();
        for isa in Isa::available() {
            let l = isa.lanes();
            for n in [
                1,
                3,
                l,
                2 * l + 1,
                3 * l,
                7 * l + 5,
                8 * l,
                15 * l + 3,
                23 * l,
            ] {
                let init: Vec<f32> = (0..n).map(|i| i as f32 * 0.25).collect();
                let mut got = init.clone();
                tap_run_sum(isa, &p, &taps, &mut got);
                let main = n - n % l;
                for (i, (&g, &a0)) in got.iter().zip(&init).enumerate() {
                    let want = taps.iter().fold(a0, |a, &(at, w)| {
                        let x = p[at + i];
                        if isa == Isa::Scalar || i >= main {
                            x * w + a
                        } else {
                            x.mul_add(w, a)
                        }
                    });
                    assert_eq!(g.to_bits(), want.to_bits(), "{isa:?} n {n} element {i}");
                }
            }
        }
    }

    /// The row form of the small conv's tap sums equals the taps summed one element at a time
    /// in order, bit for bit (FMA on the vector ISAs, two roundings on `Scalar`): rows of one
    /// and several vectors, row counts that fill and leave part of a tile, strides past the
    /// row (the padding columns it skips) and no taps.
    #[test]
    fn tap_rows_equal_taps_summed_in_order() {
        let p: Vec<f32> = (0..4000)
            .map(|i| ((i * 7919 % 997) as f32 - 498.0) / 97.0)
            .collect();
        for isa in Isa::available() {
            let l = isa.lanes();
            for (n, stride, rows, ntaps) in [
                (l, l + 6, 64, 343),
                (2 * l, 2 * l + 2, 7, 27),
                (l, l, 9, 5),
                (l, l + 1, 1, 0),
            ] {
                let taps: Vec<(usize, f32)> = (0..ntaps)
                    .map(|t| ((t * 31) % 200, ((t * 13 % 17) as f32 - 8.0) / 7.0))
                    .collect();
                let init: Vec<f32> = (0..rows * n).map(|i| i as f32 * 0.25).collect();
                let mut got = init.clone();
                tap_row_sum(isa, &p, &taps, stride, n, &mut got);
                for (e, (&g, &a0)) in got.iter().zip(&init).enumerate() {
                    let (r, i) = (e / n, e % n);
                    let want = taps.iter().fold(a0, |a, &(at, w)| {
                        let x = p[at + r * stride + i];
                        if isa == Isa::Scalar {
                            x * w + a
                        } else {
                            x.mul_add(w, a)
                        }
                    });
                    assert_eq!(
                        g.to_bits(),
                        want.to_bits(),
                        "{isa:?} n {n} stride {stride} element {e}"
                    );
                }
            }
        }
    }

    /// The register tiles, then the activation pass, and `gemm::gemm_seq` (tiles or faer by
    /// shape) equal faer's sequential kernel then [`bias_act_in_place`] bit for bit on every
    /// vector ISA (the ones `gemm_seq` gives tiles; `Scalar`'s `fma` rounds twice): full and
    /// partial row tiles of every size, widths of one to fourteen AVX-512 vectors (panels of
    /// 64 and of 32 columns before the last tile, alone or together) and narrow ones
    /// no tile width divides (`gemm_seq` pads them), `k` from 1 to 256, values of both signs
    /// and magnitudes apart (so any change of summation order shows), every activation with a
    /// bias and none without, each with and without a residual added after it.
    #[test]
    fn register_tiles_equal_faer_bit_for_bit() {
        let mut state = 0x2545_f491_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let u = (state >> 8) as f32 / (1 << 24) as f32 - 0.5;
            u * [1.0, 1e-3, 1e3][(state % 3) as usize]
        };
        for isa in Isa::available().into_iter().filter(|&i| i != Isa::Scalar) {
            for rows in [1, 5, 6, 7, 12, 13, 25, 49, 256] {
                for k in [1, 2, 16, 31, 64, 256] {
                    for m in [
                        1, 2, 3, 7, 8, 11, 13, 16, 24, 32, 40, 48, 56, 64, 72, 88, 96, 120, 128,
                        136, 176, 224,
                    ] {
                        let x: Vec<f32> = (0..rows * k).map(|_| next()).collect();
                        let w: Vec<f32> = (0..k * m).map(|_| next()).collect();
                        let bias: Vec<f32> = (0..m).map(|_| next().clamp(-3.0, 3.0)).collect();
                        let resid: Vec<f32> = (0..rows * m).map(|_| next()).collect();
                        let mut product = vec![0.0; rows * m];
                        crate::gemm::matmul_faer_seq(&x, k, &w, m, &mut product);
                        let epilogues = crate::suite::ACTIVATIONS.map(|a| (Some(&bias[..]), a));
                        let epilogues = [(None, Activation::Identity)].into_iter().chain(epilogues);
                        for ((b, a), r) in
                            epilogues.flat_map(|e| [(e, None), (e, Some(&resid[..]))])
                        {
                            let mut want = product.clone();
                            bias_act_in_place(isa, &mut want, m, b, a);
                            for (v, &rv) in want.iter_mut().zip(r.unwrap_or_default()) {
                                *v += rv;
                            }
                            let mut seq = vec![0.0; rows * m];
                            crate::gemm::gemm_seq(isa, &x, k, &w, m, b, a, r, &mut seq);
                            let mut paths = vec![(seq, "gemm_seq")];
                            // the tiles themselves where their ISA takes this width (the
                            // residual on their registers with no activation after them)
                            if m.is_multiple_of(tile_width(isa))
                                && (r.is_none() || a == Activation::Identity)
                            {
                                let mut tiles = vec![0.0; rows * m];
                                gemm_tile(isa, &x, k, &w, m, b, r, &mut tiles);
                                bias_act_in_place(isa, &mut tiles, m, None, a);
                                paths.push((tiles, "tiles"));
                            }
                            for (got, path) in &paths {
                                let first = got
                                    .iter()
                                    .zip(&want)
                                    .position(|(p, q)| p.to_bits() != q.to_bits());
                                assert!(
                                    first.is_none(),
                                    "{path} {isa:?} rows {rows} k {k} m {m} {a:?} resid {}: output {first:?} differs",
                                    r.is_some()
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// Past [`K_PART`] the tiles take `k` in parts, each tile's partial sums stored and loaded
    /// between them: every output is still one FMA chain over `k` in order from zero, then
    /// the bias, then the residual, bit for bit on every vector ISA. Stored rows and rows of
    /// runs (a conv's taps, runs overlapping from row to row), parts that end inside a run
    /// and on a run's end, `k` of one part, two and four, every tile shape of AVX-512's
    /// panels and AVX2's.
    #[test]
    fn tiles_over_parts_of_k_equal_one_fma_chain() {
        let value = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) / 97.0 * [1.0, 1e-3, 1e2][i % 3];
        let mut tested = 0;
        for isa in Isa::available().into_iter().filter(|&i| i != Isa::Scalar) {
            // (runs, run_len, stride): k = runs.len() run_len
            let shapes: [(&[usize], usize, usize); 5] = [
                (&[0], 512, 512),
                (&[0], 1000, 1000),
                (&[0, 300, 600], 300, 32),
                (&[0, 512, 1024], 512, 48),
                (&[0, 700, 1400, 2100], 397, 64),
            ];
            for &(runs, run_len, stride) in &shapes {
                let k = runs.len() * run_len;
                for rows in [1usize, 7, 13, 30] {
                    for m in [16usize, 32, 48, 64, 96, 120, 128, 200] {
                        if !m.is_multiple_of(tile_width(isa)) || (isa == Isa::Avx2 && m > 32) {
                            continue;
                        }
                        let last = runs.iter().max().unwrap() + run_len;
                        let x: Vec<f32> = (0..(rows - 1) * stride + last).map(value).collect();
                        let w: Vec<f32> = (0..k * m).map(|i| value(i + 5) / 64.0).collect();
                        let bias: Vec<f32> = (0..m).map(|i| value(i + 9)).collect();
                        let resid: Vec<f32> = (0..rows * m).map(|i| value(i + 13)).collect();
                        let mut got = vec![f32::NAN; rows * m];
                        if runs.len() == 1 {
                            let (b, r) = (Some(&bias[..]), Some(&resid[..]));
                            gemm_tile(isa, &x[..rows * k], k, &w, m, b, r, &mut got);
                        } else {
                            let b = Some(&bias[..]);
                            gemm_runs(isa, &x, stride, runs, run_len, &w, m, b, &mut got);
                        }
                        for (o, &gv) in got.iter().enumerate() {
                            let (r, col) = (o / m, o % m);
                            let mut acc = 0.0f32;
                            for (ri, &run) in runs.iter().enumerate() {
                                for t in 0..run_len {
                                    let wv = w[(ri * run_len + t) * m + col];
                                    acc = x[r * stride + run + t].mul_add(wv, acc);
                                }
                            }
                            acc += bias[col];
                            if runs.len() == 1 {
                                acc += resid[o];
                            }
                            assert_eq!(
                                gv.to_bits(),
                                acc.to_bits(),
                                "{isa:?} k {k} in runs of {run_len}, rows {rows}, m {m}: ({r}, {col})"
                            );
                        }
                        tested += 1;
                    }
                }
            }
        }
        assert!(tested >= 40, "{tested} products");
    }

    /// The depthwise strips read each tap as a loop over the kernel does, tap by tap in
    /// `(dx, dy, dz)` order with the zero padding multiplied in: bit for bit on every ISA, for
    /// columns of 1 to 17 voxels (strips of 8, 4 and 1 whose first, last, both or no taps
    /// fall outside), kernels 3 and 5, paddings 0 to 2, strides 1 and 2, volumes and planar
    /// maps (2D convs) whose rows go in pairs of shared strips and, at an odd height or the
    /// end of an `ox`, alone.
    #[test]
    fn depthwise_strips_equal_the_tap_loop() {
        let value = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) / 97.0;
        let c = 32;
        let mut tested = 0;
        for isa in Isa::available() {
            let fma = |a: f32, b: f32, acc: f32| {
                if isa == Isa::Scalar {
                    a * b + acc
                } else {
                    a.mul_add(b, acc)
                }
            };
            // volumes, and planar maps (`[1, H, W]`, a 2D conv) of odd and even heights
            for (nx, ny, planar) in [(3usize, 4usize, false), (1, 5, true), (1, 6, true)] {
                for nz in [1usize, 2, 3, 4, 5, 8, 9, 12, 17] {
                    for (k, pad) in [(3usize, 1usize), (3, 0), (5, 2), (5, 1)] {
                        for st in [1usize, 2] {
                            if nz + 2 * pad < k || ny + 2 * pad < k {
                                continue;
                            }
                            let (kx, sx, px) = if planar { (1, 1, 0) } else { (k, st, pad) };
                            let out = |n: usize| (n + 2 * pad - k) / st + 1;
                            let g = ConvGeom {
                                input: [nx, ny, nz],
                                output: [(nx + 2 * px - kx) / sx + 1, out(ny), out(nz)],
                                kernel: [kx, k, k],
                                stride: [sx, st, st],
                                padding: [px, pad, pad],
                                c,
                            };
                            let [ox_n, oy_n, oz_n] = g.output;
                            let x: Vec<f32> = (0..nx * ny * nz * c).map(value).collect();
                            let w: Vec<f32> =
                                (0..kx * k * k * c).map(|i| value(i + 7) / 8.0).collect();
                            let b: Vec<f32> = (0..c).map(|i| value(i + 3)).collect();
                            // row by row, and rows paired where the geometry takes it
                            let mut got = vec![f32::NAN; 2 * ox_n * oy_n * oz_n * c];
                            let id = Activation::Identity;
                            let (alone, paired) = got.split_at_mut(ox_n * oy_n * oz_n * c);
                            depthwise(isa, &g, &x, &w, Some(&b), id, 0, alone, None, false, false);
                            depthwise(isa, &g, &x, &w, Some(&b), id, 0, paired, None, false, true);
                            let inside = |i: isize, n: usize| (0..n as isize).contains(&i);
                            for (o, &gv) in got.iter().enumerate() {
                                let (pair, o) =
                                    (o >= ox_n * oy_n * oz_n * c, o % (ox_n * oy_n * oz_n * c));
                                let (ch, v) = (o % c, o / c);
                                let (oz, oy, ox) = (v % oz_n, v / oz_n % oy_n, v / oz_n / oy_n);
                                let at = |o: usize, d: usize| (o * st + d) as isize - pad as isize;
                                let mut acc = b[ch];
                                for dx in 0..kx {
                                    for dy in 0..k {
                                        let ix = (ox * sx + dx) as isize - px as isize;
                                        let iy = at(oy, dy);
                                        if !inside(ix, nx) || !inside(iy, ny) {
                                            continue;
                                        }
                                        for dz in 0..k {
                                            let iz = at(oz, dz);
                                            let xv = if inside(iz, nz) {
                                                let vox = (ix as usize * ny + iy as usize) * nz;
                                                x[(vox + iz as usize) * c + ch]
                                            } else {
                                                0.0
                                            };
                                            let wv = w[((dx * k + dy) * k + dz) * c + ch];
                                            acc = fma(xv, wv, acc);
                                        }
                                    }
                                }
                                assert_eq!(
                                    gv.to_bits(),
                                    acc.to_bits(),
                                    "{isa:?} {nx}x{ny}x{nz} k {kx}x{k}x{k} pad {pad} s {st} paired {pair} at ({ox}, {oy}, {oz}) ch {ch}"
                                );
                            }
                            tested += 1;
                        }
                    }
                }
            }
        }
        assert!(tested >= 120, "{tested} geometries");
    }

    /// The depthwise conv with run sums stores the plain conv's outputs and sums them as
    /// `channel_runs` does, bit for bit on every ISA: maps whose rows end inside a run, on a
    /// run's end, or past several (strips of 8, 4 and 1 in one run), channel counts that
    /// leave AVX-512 a tail of AVX2 vectors or scalars, strides 1 and 2, kernels 3 and 5, and
    /// outputs aligned and streamed (where every vector is whole) or one value off and stored.
    #[test]
    fn depthwise_run_sums_equal_channel_runs() {
        let value = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) / 97.0;
        let mut streamed = 0;
        for isa in Isa::available() {
            for c in [8usize, 13, 24, 32, 48] {
                for (h, w) in [(3usize, 5usize), (4, 64), (3, 70), (2, 133)] {
                    for (k, pad, st) in [(3usize, 1usize, 1usize), (3, 1, 2), (5, 2, 1)] {
                        let out_n = |n: usize| (n + 2 * pad - k) / st + 1;
                        let (ho, wo) = (out_n(h), out_n(w));
                        let g = ConvGeom {
                            input: [1, h, w],
                            output: [1, ho, wo],
                            kernel: [1, k, k],
                            stride: [1, st, st],
                            padding: [0, pad, pad],
                            c,
                        };
                        let x: Vec<f32> = (0..h * w * c).map(value).collect();
                        let wt: Vec<f32> = (0..k * k * c).map(|i| value(i + 7) / 8.0).collect();
                        let b: Vec<f32> = (0..c).map(|i| value(i + 3)).collect();
                        let (n, n_runs) = (ho * wo * c, ho * runs_per_row(wo) * c);
                        let a = Activation::Silu;
                        let mut want = vec![f32::NAN; n];
                        let mut want_runs = vec![f32::NAN; n_runs];
                        depthwise(
                            isa,
                            &g,
                            &x,
                            &wt,
                            Some(&b),
                            a,
                            0,
                            &mut want,
                            None,
                            false,
                            false,
                        );
                        channel_runs(isa, &want, c, wo, &mut want_runs, None);
                        for offset in [0usize, 1] {
                            let mut buf = tensor::AlignedF32::new();
                            buf.resize(n + offset, f32::NAN);
                            let got = &mut buf[offset..];
                            let mut runs = vec![f32::NAN; n_runs];
                            let stream = offset == 0;
                            let r = Some(&mut runs[..]);
                            // rows paired where they can be (3x3 at stride 1), as the
                            // expand window asks
                            depthwise(isa, &g, &x, &wt, Some(&b), a, 0, got, r, stream, true);
                            let case = format!("{isa:?} c {c} {h}x{w} k {k} s {st} +{offset}");
                            let bits =
                                |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                            assert_eq!(bits(got), bits(&want), "outputs, {case}");
                            assert_eq!(bits(&runs), bits(&want_runs), "runs, {case}");
                            let aligned = (got.as_ptr() as usize).is_multiple_of(64);
                            streamed += usize::from(isa != Isa::Scalar && aligned && c % 16 == 0);
                        }
                    }
                }
            }
        }
        assert!(streamed >= 12, "{streamed} streamed cases");
    }

    /// On AVX-512 the channels past its last full vector run in AVX2's vectors, then scalars:
    /// rows of 8, 24 and 40 channels (a tail of 8) give AVX2's bits exactly, and rows of 13 and
    /// 29 (8 + 5) the scalar lanes' bits for the last 5, through the activation epilogue
    /// (GELU, the longest chain), the depthwise conv, the gated sum and the row scaling.
    #[test]
    fn avx512_tails_run_avx2_then_scalar_lanes() {
        if Isa::detect() != Isa::Avx512 {
            return;
        }
        let value = |i: usize| ((i * 7919 % 1009) as f32 - 504.0) / 97.0;
        for c in [8, 13, 24, 29, 40] {
            let rows = 37;
            let x: Vec<f32> = (0..rows * c).map(value).collect();
            let shift: Vec<f32> = (0..c).map(|i| value(i + 3) / 4.0).collect();
            let per_row: Vec<f32> = (0..rows).map(|i| value(i + 5)).collect();
            let g = ConvGeom {
                input: [5, 1, rows / 5],
                output: [5, 1, rows / 5],
                kernel: [3, 1, 3],
                stride: [1, 1, 1],
                padding: [1, 0, 1],
                c,
            };
            let w: Vec<f32> = (0..9 * c).map(|i| value(i + 11) / 8.0).collect();
            let gates: Vec<f32> = (0..rows * 2).map(|i| value(i) / 10.0).collect();
            let run = |isa: Isa| {
                let mut act = x.clone();
                bias_act_in_place(isa, &mut act, c, Some(&shift), Activation::Gelu);
                let mut dw = vec![0.0; 5 * (rows / 5) * c];
                let silu = Activation::Silu;
                depthwise(
                    isa,
                    &g,
                    &x,
                    &w,
                    Some(&shift),
                    silu,
                    0,
                    &mut dw,
                    None,
                    false,
                    false,
                );
                let mut gated = x.clone();
                add_gated(isa, &act, c, &gates, 2, 1, &mut gated);
                let mut scaled = vec![0.0; rows * c];
                scale_rows(isa, &x, c, None, &per_row, &mut scaled);
                [act, dw, gated, scaled]
            };
            let [wide, narrow, scalar] = [Isa::Avx512, Isa::Avx2, Isa::Scalar].map(run);
            let tail = c % 8;
            for (k, name) in ["GELU epilogue", "depthwise", "gated sum", "row scaling"]
                .into_iter()
                .enumerate()
            {
                let n = wide[k].len() / c;
                for e in 0..n * c {
                    let want = if e % c >= c - tail { &scalar } else { &narrow };
                    assert_eq!(
                        wide[k][e].to_bits(),
                        want[k][e].to_bits(),
                        "{name}, {c} channels, channel {}",
                        e % c
                    );
                }
            }
        }
    }

    /// The side-by-side gate equals [`gate_row`] bit for bit, voxel by voxel, on each ISA:
    /// one to six experts, row counts that fill and leave part of a group, logits far apart
    /// (so a lost max subtraction overflows) and ties.
    #[test]
    fn gate_softmax_equals_gate_row() {
        for isa in Isa::available() {
            for k in 1..=6 {
                for rows in [1, 7, 8, 9, 16, 17, 35] {
                    let l: Vec<f32> = (0..rows * k)
                        .map(|i| [((i * 7919 % 97) as f32 - 48.0) / 5.0, 90.0, -3.0][i % 5 % 3])
                        .collect();
                    let mut got = vec![f32::NAN; rows * k];
                    gate_softmax(isa, &l, k, &mut got);
                    for (r, (lr, gr)) in l.chunks(k).zip(got.chunks(k)).enumerate() {
                        let mut want = vec![0.0; k];
                        gate_row(lr, Routing::Softmax, &mut want);
                        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(gr), bits(&want), "{isa:?} k {k} row {r} of {rows}");
                        assert!((gr.iter().sum::<f32>() - 1.0).abs() < 1e-5);
                    }
                }
            }
        }
    }

    /// An expert's gated share equals the one-value sum `o += g * e` (a multiply, then an add)
    /// bit for bit on each ISA, rows with a zero gate untouched even where the expert's row is
    /// not finite; channel counts with and without a tail.
    #[test]
    fn add_gated_equals_one_value_sums() {
        let (k, rows) = (3, 11);
        for isa in Isa::available() {
            for c in [1, 8, 16, 37] {
                let e: Vec<f32> = (0..rows * c)
                    .map(|i| {
                        if i % 29 == 5 {
                            f32::INFINITY
                        } else {
                            (i % 17) as f32 / 3.0 - 2.0
                        }
                    })
                    .collect();
                let g: Vec<f32> = (0..rows * k)
                    .map(|i| {
                        if i % 29 == 5 / c.min(5) {
                            0.0
                        } else {
                            0.1 + (i % 7) as f32 * 0.13
                        }
                    })
                    .collect();
                for j in 0..k {
                    let init: Vec<f32> =
                        (0..rows * c).map(|i| (i % 5) as f32 * 0.7 - 1.0).collect();
                    let mut got = init.clone();
                    add_gated(isa, &e, c, &g, k, j, &mut got);
                    for (i, (&gv, &iv)) in got.iter().zip(&init).enumerate() {
                        let gate = g[i / c * k + j];
                        let want = if gate == 0.0 { iv } else { iv + gate * e[i] };
                        assert_eq!(
                            gv.to_bits(),
                            want.to_bits(),
                            "{isa:?} c {c} expert {j} value {i}"
                        );
                    }
                }
            }
        }
    }

    /// The side-by-side one-value activation equals [`act1`] value by value, bit for bit, for
    /// every activation on each ISA: values deep in GELU's lower tail among central ones (its
    /// group-wide branch), a length that leaves a remainder.
    #[test]
    fn act1_in_place_equals_act1() {
        let x: Vec<f32> = (0..45)
            .map(|i| ((i * 37 % 23) as f32 - 14.0) * 0.45)
            .collect();
        for isa in Isa::available() {
            for a in crate::suite::ACTIVATIONS
                .into_iter()
                .chain([Activation::Identity])
            {
                let mut got = x.clone();
                act1_in_place(isa, a, &mut got);
                for (i, (&g, &v)) in got.iter().zip(&x).enumerate() {
                    assert_eq!(g.to_bits(), act1(a, v).to_bits(), "{isa:?} {a:?} value {i}");
                }
            }
        }
    }

    /// The block copy equals `copy_from_slice` for every length from 0 to 40 (each of its
    /// paths: one value at a time, two overlapping 4-blocks, 8-blocks with an overlapping last
    /// one, `memcpy`), and leaves the values around the run alone.
    #[test]
    fn copy_run_copies_every_length() {
        let src: Vec<f32> = (0..40).map(|i| i as f32 + 0.5).collect();
        for n in 0..=40 {
            let mut dst = vec![-1.0f32; n + 2];
            copy_run(&mut dst[1..n + 1], &src[..n]);
            assert_eq!(dst[0], -1.0, "length {n}");
            assert_eq!(dst[n + 1], -1.0, "length {n}");
            assert_eq!(&dst[1..n + 1], &src[..n], "length {n}");
        }
    }

    /// Channel-block accumulate `acc[c0..c1] += wt * f[c0..c1]`.
    #[inline(always)]
    fn axpy<S: Simd>(s: S, wt: f32, f: &[f32], acc: &mut [f32], c0: usize, c1: usize) {
        let wv = s.splat(wt);
        let mut ch = c0;
        while ch < c1 {
            // SAFETY: `ch + LANES <= c1 <= len` of both slices.
            unsafe {
                let v = s.fma(s.load(f.as_ptr().add(ch)), wv, s.load(acc.as_ptr().add(ch)));
                s.store(acc.as_mut_ptr().add(ch), v);
            }
            ch += S::LANES;
        }
    }

    /// The scale softmax of one voxel at a time, as it was before the side-by-side chains.
    #[inline(always)]
    fn fusion_one_at_a_time<S: Simd>(
        s: S,
        stacked: &[f32],
        w: &[f32],
        b: &[f32],
        c: usize,
        out: &mut [f32],
    ) {
        let ns = b.len();
        let widths = Widths::of::<S>(c);
        let mut alpha = [0.0f32; decoder::flosp::MAX_SCALES];
        for (v, o) in stacked.chunks_exact(ns * c).zip(out.chunks_exact_mut(c)) {
            let mut max = f32::NEG_INFINITY;
            for si in 0..ns {
                alpha[si] = b[si] + dot(s, &v[si * c..(si + 1) * c], &w[si * c..(si + 1) * c]);
                max = max.max(alpha[si]);
            }
            let mut z = 0.0;
            for a in &mut alpha[..ns] {
                *a = simd::exp(Scalar, *a - max);
                z += *a;
            }
            o.fill(0.0);
            for si in 0..ns {
                let f = &v[si * c..(si + 1) * c];
                let wt = alpha[si] / z;
                each_width!(s, widths, |t, c0, c1| axpy(t, wt, f, o, c0, c1));
            }
        }
    }

    simd_fn!(fn fusion_reference(stacked: &[f32], w: &[f32], b: &[f32], c: usize, out: &mut [f32]) => fusion_one_at_a_time);

    /// Eight voxels' softmax side by side is each voxel's softmax: equal bits for row counts
    /// that fill, half fill and overrun a group, over one to three scales and logits wide
    /// enough to reach the `exp` clamps.
    #[test]
    fn scale_softmax_side_by_side_equals_one_voxel_at_a_time() {
        for isa in Isa::available() {
            for ns in 1..=3 {
                for (rows, c) in [(1, 3), (8, 16), (13, 16), (21, 19)] {
                    let stacked: Vec<f32> = (0..rows * ns * c)
                        .map(|i| ((i * 7919 % 1001) as f32 / 1000.0 - 0.5) * 8.0)
                        .collect();
                    let w: Vec<f32> = (0..ns * c).map(|i| (i % 5) as f32 - 2.0).collect();
                    let b: Vec<f32> = (0..ns).map(|i| i as f32 * 30.0 - 20.0).collect();
                    let (mut got, mut want) = (vec![0.0; rows * c], vec![0.0; rows * c]);
                    scale_fusion(isa, &stacked, &w, &b, c, &mut got);
                    fusion_reference(isa, &stacked, &w, &b, c, &mut want);
                    let same = got
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(same, "{isa:?} {ns} scales, {rows} rows of {c}");
                }
            }
        }
    }
}
