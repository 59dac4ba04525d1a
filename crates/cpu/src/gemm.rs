//! GEMM through faer with a fused, cache-hot epilogue (bias + activation), and dense
//! convolutions as blocked im2col + GEMM. Work is split over threads in row blocks; each block
//! runs one sequential kernel and its epilogue while the block is still in cache
//! ([`gemm_seq`]: faer's kernel, or register tiles where they beat its packing).

use core::cell::RefCell;

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use nn2d::Activation;
use rayon::prelude::*;
use tensor::AlignedF32;

use crate::kernels::{self, ConvGeom};
use crate::simd::{self, Isa};

/// Rows per GEMM block: small enough for the block's output to stay in L2, large enough for
/// faer's kernel.
const BLOCK_ROWS: usize = 256;

thread_local! {
    /// Per-thread scratch (im2col patches, expert hidden layers): grows to the largest need,
    /// then is reused, so steady-state calls do not allocate.
    static SCRATCH: RefCell<AlignedF32> = const { RefCell::new(AlignedF32::new()) };
}

/// Runs `f` with this thread's scratch of at least `len` elements (contents unspecified).
pub fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    SCRATCH.with(|s| {
        let mut s = s.borrow_mut();
        if s.len() < len {
            s.resize(len, 0.0);
        }
        f(&mut s[..len])
    })
}

/// Widest `w` that [`gemm_seq`] multiplies in [`kernels::gemm_tile`] on AVX2. On 256-row
/// blocks (one thread, best of 7) the tiles took 0.60-0.78 of faer's time at `m` = 16 and 32
/// for every `k` from 16 to 256, but 1.02-1.16 at `m` = 48 and 0.95-1.03 at `m` = 64 (and no
/// less from there on): faer's packing costs only where the output is narrow. AVX-512's
/// tiles (up to 24 accumulators, the last 8 columns then in an AVX2 vector) took 0.61-0.86 of
/// faer's time at `m` = 24, 0.87-0.97 at 40 to 56 and 0.92-0.99 from 64 to 1056 (one thread
/// of a Zen 5, best of 7, 2048 to 131072 rows): they take every width there.
const TILE_MAX_M_AVX2: usize = 32;
/// Longest `k` of [`kernels::gemm_tile`]: faer's kernel, whose bits the tiles reproduce,
/// sums `k` in one run up to here (tested; 480 too, 672 is split).
const TILE_MAX_K: usize = 256;

/// Whether [`kernels::gemm_tile`] multiplies a `w [k, m]` on `isa`: a vector ISA, a `k` that
/// faer sums in one run, and a `w` whose width is a multiple of the tiles' (on AVX2, a narrow
/// one).
fn tiles_fit(isa: Isa, k: usize, m: usize) -> bool {
    k <= TILE_MAX_K && width_fits(isa, m)
}

/// Whether the register tiles of `isa` beat faer at an output width `m` (a multiple of
/// theirs; on AVX2, a narrow one).
fn width_fits(isa: Isa, m: usize) -> bool {
    m.is_multiple_of(kernels::tile_width(isa))
        && match isa {
            Isa::Avx512 => true,
            Isa::Avx2 => m <= TILE_MAX_M_AVX2,
            Isa::Scalar => false,
        }
}

/// `out[r, :] = act(x[r, :] w + bias) + resid[r, :]` (row-major `x [rows, k]`, `w [k, m]`,
/// `out` and `resid [rows, m]`), one thread: in register tiles without packing, the bias (and,
/// with no activation, the residual) added on the registers ([`kernels::gemm_tile`], where
/// [`tiles_fit`]), else faer's kernel; then the rest of the epilogue while the block is in
/// cache. Bit for bit the same either way.
#[allow(clippy::too_many_arguments)]
pub fn gemm_seq(
    isa: Isa,
    x: &[f32],
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    a: Activation,
    resid: Option<&[f32]>,
    out: &mut [f32],
) {
    let identity = a == Activation::Identity;
    let (shift, resid) = if tiles_fit(isa, k, m) {
        // the residual on the tiles' registers where no activation comes between
        kernels::gemm_tile(isa, x, k, w, m, bias, resid.filter(|_| identity), out);
        (None, resid.filter(|_| !identity))
    } else if identity
        && (2..NARROW_M).contains(&m)
        && tiles_fit(isa, k, m.next_multiple_of(kernels::tile_width(isa)))
    {
        gemm_tile_padded(isa, x, k, w, m, bias, out);
        (None, resid)
    } else {
        matmul_faer_seq(x, k, w, m, out);
        (bias, resid)
    };
    if shift.is_some() || !identity {
        kernels::bias_act_in_place(isa, out, m, shift, a);
    }
    if let Some(r) = resid {
        for (v, &rv) in out.iter_mut().zip(r) {
            *v += rv;
        }
    }
}

/// Outputs narrower than this that no tile width divides (a head's classes) go through
/// [`gemm_tile_padded`] when no activation follows: faer packs for them and ran the
/// paper-size head (64 -> 11) at a quarter of the GEMM peak. (One column stays with faer, whose
/// product there is a GEMV that sums in another order; an activation after the tiles would run
/// over the block as one row, its lanes grouped unlike the bias pass's narrow rows.)
const NARROW_M: usize = 16;

/// Rows of the output [`gemm_tile_padded`] makes at a time on the stack.
const PADDED_ROWS: usize = 48;

/// [`kernels::gemm_tile`] for `m < NARROW_M` outputs no tile width divides: `w` and the bias
/// padded with zero columns to the next tile width on the stack, [`PADDED_ROWS`] rows at a
/// time into a stack block, whose first `m` columns are copied out. Each output is the one a
/// tile of the unpadded width would make (a column's sum does not depend on the others).
#[allow(clippy::too_many_arguments)]
fn gemm_tile_padded(
    isa: Isa,
    x: &[f32],
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    out: &mut [f32],
) {
    let mp = m.next_multiple_of(kernels::tile_width(isa));
    assert!(mp <= NARROW_M && k <= TILE_MAX_K);
    let mut wp = [0.0f32; TILE_MAX_K * NARROW_M];
    for (row, wr) in wp.chunks_exact_mut(mp).zip(w.chunks_exact(m)) {
        row[..m].copy_from_slice(wr);
    }
    let mut bp = [0.0f32; NARROW_M];
    if let Some(b) = bias {
        bp[..m].copy_from_slice(&b[..m]);
    }
    let mut block = [0.0f32; PADDED_ROWS * NARROW_M];
    for (xs, os) in x
        .chunks(PADDED_ROWS * k)
        .zip(out.chunks_mut(PADDED_ROWS * m))
    {
        let rows = os.len() / m;
        let bo = &mut block[..rows * mp];
        let b = bias.map(|_| &bp[..mp]);
        kernels::gemm_tile(isa, &xs[..rows * k], k, &wp[..k * mp], mp, b, None, bo);
        for (o, r) in os.chunks_exact_mut(m).zip(bo.chunks_exact(mp)) {
            o.copy_from_slice(&r[..m]);
        }
    }
}

/// `out = x w` by faer's sequential kernel (the yardstick of [`kernels::gemm_tile`]).
pub fn matmul_faer_seq(x: &[f32], k: usize, w: &[f32], m: usize, out: &mut [f32]) {
    faer_product(x, k, w, m, out, Par::Seq);
}

/// faer's own multi-threaded GEMM `out = x w` on the current rayon pool (the benchmark's
/// yardstick for this crate's blocked GEMM).
pub fn matmul_faer_par(x: &[f32], k: usize, w: &[f32], m: usize, out: &mut [f32]) {
    faer_product(x, k, w, m, out, Par::rayon(0));
}

/// `out = x w` (row-major `x [rows, k]`, `w [k, m]`, `out [rows, m]`) by faer, on `par`.
fn faer_product(x: &[f32], k: usize, w: &[f32], m: usize, out: &mut [f32], par: Par) {
    let rows = out.len() / m;
    let lhs = MatRef::from_row_major_slice(&x[..rows * k], rows, k);
    let rhs = MatRef::from_row_major_slice(w, k, m);
    let dst = MatMut::from_row_major_slice_mut(out, rows, m);
    matmul(dst, Accum::Replace, lhs, rhs, 1.0, par);
}

/// `out = act(x w + bias)` for row-major `x [rows, k]`, `w [k, m]`, in parallel row blocks.
#[allow(clippy::too_many_arguments)]
pub fn gemm_bias_act(
    isa: Isa,
    x: &[f32],
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    a: Activation,
    out: &mut [f32],
) {
    out.par_chunks_mut(BLOCK_ROWS * m)
        .enumerate()
        .for_each(|(b, o)| {
            let r0 = b * BLOCK_ROWS;
            let rows = o.len() / m;
            gemm_seq(isa, &x[r0 * k..(r0 + rows) * k], k, w, m, bias, a, None, o);
        });
}

/// `out = act(A w + bias) (+ resid)` for an `A [positions, k]` that is never stored: each
/// block of `block` output positions (the last one shorter) has its rows of `A` made by
/// `pack(p0, a)` (first position `p0`) into the thread's scratch and multiplied while in
/// cache, the epilogue and the residual added by [`gemm_seq`] (on the registers where it can).
#[allow(clippy::too_many_arguments)]
fn packed_gemm(
    isa: Isa,
    block: usize,
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    a: Activation,
    resid: Option<&[f32]>,
    out: &mut [f32],
    pack: impl Fn(usize, &mut [f32]) + Sync,
) {
    out.par_chunks_mut(block * m)
        .enumerate()
        .for_each(|(b, o)| {
            let (p0, rows) = (b * block, o.len() / m);
            let r = resid.map(|r| &r[p0 * m..(p0 + rows) * m]);
            with_scratch(rows * k, |packed| {
                pack(p0, packed);
                gemm_seq(isa, packed, k, w, m, bias, a, r, o);
            });
        });
}

/// `out = act(G w + bias)` for the rows `G[n] = src[index[n]]` of `src [.., k]` (the zero row
/// where `index[n]` is out of range): each block of [`BLOCK_ROWS`] rows is gathered into the
/// thread's scratch and multiplied while in cache, so the gathered tensor never reaches
/// memory; the results equal the gather, then [`gemm_bias_act`], bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn gather_gemm(
    isa: Isa,
    src: &[f32],
    index: &[u32],
    k: usize,
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    a: Activation,
    out: &mut [f32],
) {
    packed_gemm(isa, BLOCK_ROWS, k, w, m, bias, a, None, out, |p0, rows| {
        kernels::gather_rows(src, k, &index[p0..], rows)
    });
}

/// `out = (x diag(scale)) w + bias (+ resid)` for row-major `x [rows, k]`, `scale [k]`,
/// `w [k, m]`, `resid [rows, m]`: squeeze-excite's scaling and the projection after it. Each
/// row block of `x` is scaled into the thread's scratch and multiplied while in cache, so the
/// scaled tensor never reaches memory; the results equal the scaling pass, then
/// [`gemm_bias_act`], then the residual sum, bit for bit. Where the register tiles take the
/// product (`k` up to [`TILE_MAX_K`], a block of at most 256 KiB), the next block's rows of
/// `x` and `resid` are asked into L2 before this block's product, so that their reads from
/// memory overlap its FMAs (faer's longer `k` would lose its packed weights to them).
#[allow(clippy::too_many_arguments)]
pub fn gemm_scaled_rows(
    isa: Isa,
    x: &[f32],
    k: usize,
    scale: &[f32],
    w: &[f32],
    m: usize,
    bias: &[f32],
    resid: Option<&[f32]>,
    out: &mut [f32],
) {
    let id = Activation::Identity;
    let ahead = tiles_fit(isa, k, m);
    packed_gemm(
        isa,
        BLOCK_ROWS,
        k,
        w,
        m,
        Some(bias),
        id,
        resid,
        out,
        |r0, scaled| {
            let xb = &x[r0 * k..r0 * k + scaled.len()];
            kernels::affine(isa, xb, k, Some(scale), None, id, scaled);
            if ahead {
                let rows = scaled.len() / k;
                prefetch_rows_l2(x, k, r0 + rows, rows);
                if let Some(r) = resid {
                    prefetch_rows_l2(r, m, r0 + rows, rows);
                }
            }
        },
    );
}

/// Asks L2 for the lines of rows `r0 .. r0 + n` of a row-major `x [.., k]` (those inside it).
fn prefetch_rows_l2(x: &[f32], k: usize, r0: usize, n: usize) {
    let rows = &x[(r0 * k).min(x.len())..((r0 + n) * k).min(x.len())];
    for line in rows.chunks(16) {
        simd::prefetch_l2(line.as_ptr());
    }
}

/// `out = act(dw(x) + b_dw) w_pw + b_pw (+ resid)`: a depthwise conv (`g`, weights `w_dw`)
/// and the pointwise conv `w_pw [C, m]` after it. Each block of output rows (`(ox, oy)`
/// lines of `Zo` positions, about [`BLOCK_ROWS`] positions) is convolved into the thread's
/// scratch and multiplied while in cache, so the depthwise output never reaches memory; the
/// results equal the depthwise conv, then [`gemm_bias_act`], then the residual sum, bit for
/// bit (a row of faer's product does not depend on the block's height).
#[allow(clippy::too_many_arguments)]
pub fn depthwise_gemm(
    isa: Isa,
    g: &ConvGeom,
    x: &[f32],
    w_dw: &[f32],
    b_dw: &[f32],
    act: Activation,
    w_pw: &[f32],
    m: usize,
    b_pw: &[f32],
    resid: Option<&[f32]>,
    out: &mut [f32],
) {
    let oz = g.output[2];
    let block = (BLOCK_ROWS / oz).max(1) * oz;
    let id = Activation::Identity;
    packed_gemm(
        isa,
        block,
        g.c,
        w_pw,
        m,
        Some(b_pw),
        id,
        resid,
        out,
        |p0, h| {
            // rows paired: their strips read the input columns once for both
            let (b, row0) = (Some(b_dw), p0 / oz);
            kernels::depthwise(isa, g, x, w_dw, b, act, row0, h, None, false, true);
        },
    );
}

/// Pooled depthwise outputs of at least this many bytes are streamed to memory
/// ([`kernels::depthwise`]); smaller ones stay in the caches for the projection. On a
/// Zen 5 with 32 MiB of L3, alternating in one process, an MBConv block with a 1.8 MB output
/// took 20% longer streamed, one with 6.3 MB 1.5% less, one with 31.5 MB 2-4% less.
const STREAM_BYTES: usize = 4 << 20;

/// Whether a pooled depthwise output `out` is streamed to memory ([`STREAM_BYTES`]).
fn streamed(out: &[f32]) -> bool {
    4 * out.len() >= STREAM_BYTES
}

/// Bytes of expanded rows one thread of [`expand_depthwise`] keeps at once: a quarter of a
/// small L3.
const WINDOW_BYTES: usize = 2 << 20;

/// `out = act_d(dw(act_e(x w_e + b_e)) + b_d)`: the expand conv `w_e [cin, C]` of an MBConv
/// block, then the depthwise conv `g` on its output (a 2D conv as `[1, H, W]`: kernel, stride
/// and padding on the last two axes). Each thread takes one band of output rows and goes down
/// it in steps of a few rows, keeping in its scratch the window of expanded rows a step reads:
/// rows shared with the previous step move to the window's front, the new ones come from
/// faer's GEMM and the epilogue in blocks of [`BLOCK_ROWS`] positions, then the step's output
/// rows are convolved from the window. The expanded tensor never reaches memory, the threads
/// meet once a call (only the `k - stride` input rows at a band's top are expanded twice), and
/// the results equal [`gemm_bias_act`] then the depthwise conv, bit for bit. With `runs`, the
/// output's channel run sums too ([`kernels::depthwise`], a large output streamed to
/// memory).
#[allow(clippy::too_many_arguments)]
pub fn expand_depthwise(
    isa: Isa,
    g: &ConvGeom,
    x: &[f32],
    cin: usize,
    w_e: &[f32],
    b_e: &[f32],
    act_e: Activation,
    w_d: &[f32],
    b_d: &[f32],
    act_d: Activation,
    out: &mut [f32],
    runs: Option<&mut [f32]>,
) {
    let c = g.c;
    let [_, h, w] = g.input;
    let [_, ho, wo] = g.output;
    let (k, s, pad) = (g.kernel[1], g.stride[1], g.padding[1]);
    let (row, out_row) = (w * c, wo * c);
    // Output rows `oy .. oy + n` read input rows `first(oy) .. end(oy, n)` (clipped to the map).
    let first = |oy: usize| (oy * s).saturating_sub(pad);
    let end = |oy: usize, n: usize| ((oy + n - 1) * s + k).saturating_sub(pad).min(h);
    let band = ho.div_ceil(rayon::current_num_threads());
    // The most output rows a step whose `(step - 1) s + k` input rows fit the window, >= 1.
    let step = ((WINDOW_BYTES / (4 * row)).saturating_sub(k) / s + 1).clamp(1, band);
    let window = ((step - 1) * s + k).min(h) * row;
    let run_row = kernels::runs_per_row(wo) * c;
    let stream = streamed(out);
    let band_of = |b: usize, o: &mut [f32], mut r: Option<&mut [f32]>| {
        with_scratch(window, |win| {
            let (mut lo, mut hi) = (0, 0);
            for (i, o_step) in o.chunks_mut(step * out_row).enumerate() {
                let (oy, n) = (b * band + i * step, o_step.len() / out_row);
                let (new_lo, new_hi) = (first(oy), end(oy, n));
                let kept = if (lo..hi).contains(&new_lo) {
                    win.copy_within((new_lo - lo) * row..(hi - lo) * row, 0);
                    hi
                } else {
                    new_lo
                };
                (lo, hi) = (new_lo, new_hi);
                let made = &mut win[(kept - lo) * row..(hi - lo) * row];
                let src = &x[kept * w * cin..hi * w * cin];
                for (eb, xb) in made
                    .chunks_mut(BLOCK_ROWS * c)
                    .zip(src.chunks(BLOCK_ROWS * cin))
                {
                    gemm_seq(isa, xb, cin, w_e, c, Some(b_e), act_e, None, eb);
                }
                // The window as a map of its own: its row 0 is input row `lo`.
                let local = ConvGeom {
                    input: [1, hi - lo, w],
                    output: [1, n, wo],
                    padding: [0, pad + lo - oy * s, g.padding[2]],
                    ..*g
                };
                let e = &win[..(hi - lo) * row];
                let r_step = r
                    .as_deref_mut()
                    .map(|r| &mut r[i * step * run_row..][..n * run_row]);
                let (bd, ad) = (Some(b_d), act_d);
                // rows paired: the window's rows come from L2 or L3 twice, not three times
                kernels::depthwise(isa, &local, e, w_d, bd, ad, 0, o_step, r_step, stream, true);
            }
        });
    };
    par_bands(out, out_row, runs, run_row, band, band_of);
}

/// `f(i, out_band, runs_band)` for each band `i` of `band` rows of `out` (rows of `out_row`)
/// on the threads, with the same rows of `runs` (rows of `run_row`) when given.
fn par_bands(
    out: &mut [f32],
    out_row: usize,
    runs: Option<&mut [f32]>,
    run_row: usize,
    band: usize,
    f: impl Fn(usize, &mut [f32], Option<&mut [f32]>) + Sync,
) {
    let bands = out.par_chunks_mut(band * out_row).enumerate();
    match runs {
        Some(r) => bands
            .zip(r.par_chunks_mut(band * run_row))
            .for_each(|((i, o), r)| f(i, o, Some(r))),
        None => bands.for_each(|(i, o)| f(i, o, None)),
    }
}

/// The depthwise conv `g` of a whole map into `out` and its channel run sums into `runs` (a
/// map row's `kernels::runs_per_row` runs of `C` after another), in bands of rows over the
/// threads ([`kernels::depthwise`]).
#[allow(clippy::too_many_arguments)]
pub fn depthwise_with_runs(
    isa: Isa,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    act: Activation,
    out: &mut [f32],
    runs: &mut [f32],
) {
    let (ho, wo, c) = (g.output[1], g.output[2], g.c);
    let band = ho.div_ceil(4 * rayon::current_num_threads()).max(1);
    let run_row = kernels::runs_per_row(wo) * c;
    let stream = streamed(out);
    par_bands(out, wo * c, Some(runs), run_row, band, |i, o, r| {
        // row by row: paired rows read a map in memory slower (`kernels::depthwise`)
        kernels::depthwise(isa, g, x, w, Some(b), act, i * band, o, r, stream, false)
    });
}

/// Fills `patch` (rows of `taps * c`) with the im2col rows of output positions
/// `p0 .. p0 + patch.len() / (taps * c)` (zeros in the padding) of the input that is the
/// channel concatenation of `sources` (each a tensor and its channels, summing to `c`). The
/// `kz` taps of one `(dx, dy)` read consecutive input positions along `z`, so the ones inside
/// the map are one copy from a single source.
fn im2col(g: &ConvGeom, sources: &[(&[f32], usize)], p0: usize, patch: &mut [f32]) {
    match (sources, g.kernel, g.input[0]) {
        ([(x, _)], [1, _, _], 1) => im2col_planar(g, x, p0, patch),
        _ => im2col_any(g, sources, p0, patch),
    }
}

/// [`im2col`] of any geometry and any sources, one tap line at a time.
fn im2col_any(g: &ConvGeom, sources: &[(&[f32], usize)], p0: usize, patch: &mut [f32]) {
    let c = g.c;
    let [_, ky, kz] = g.kernel;
    let [nx, ny, nz] = g.input;
    let [_, oy, oz] = g.output;
    let row_len = g.taps() * c;
    // the input coordinate of tap 0 on axis `a` of output `o` (negative in the padding)
    let first = |a: usize, o: usize| (o * g.stride[a]) as isize - g.padding[a] as isize;
    let mut o = [p0 / (oy * oz), p0 / oz % oy, p0 % oz];
    for row in patch.chunks_exact_mut(row_len) {
        let [x0, y0, z0] = [0, 1, 2].map(|a| first(a, o[a]));
        // the taps `dz` in `lo..hi` are inside the map along `z`
        let lo = (-z0).clamp(0, kz as isize) as usize;
        let hi = (nz as isize - z0).clamp(lo as isize, kz as isize) as usize;
        for (dx, plane) in row.chunks_exact_mut(ky * kz * c).enumerate() {
            for (dy, taps) in plane.chunks_exact_mut(kz * c).enumerate() {
                let (ix, iy) = (x0 + dx as isize, y0 + dy as isize);
                if !(0..nx as isize).contains(&ix) || !(0..ny as isize).contains(&iy) || lo == hi {
                    taps.fill(0.0);
                    continue;
                }
                let at = (((ix as usize * ny + iy as usize) * nz) as isize + z0) as usize + lo;
                taps[..lo * c].fill(0.0);
                let inside = &mut taps[lo * c..hi * c];
                if let [(x, _)] = sources {
                    kernels::copy_run(inside, &x[at * c..][..(hi - lo) * c]);
                } else {
                    for (j, t) in inside.chunks_exact_mut(c).enumerate() {
                        let mut off = 0;
                        for &(x, cx) in sources {
                            kernels::copy_run(&mut t[off..off + cx], &x[(at + j) * cx..][..cx]);
                            off += cx;
                        }
                    }
                }
                taps[hi * c..].fill(0.0);
            }
        }
        o[2] += 1;
        if o[2] == oz {
            o[2] = 0;
            o[1] += 1;
            if o[1] == oy {
                o[1] = 0;
                o[0] += 1;
            }
        }
    }
}

/// [`im2col`] of one source for a 2D conv (`[1, H, W]`, kernel `[1, ky, kx]`): the positions
/// of one output row in the block go tap row by tap row, each a copy of `kx * c` consecutive
/// inputs from one input row (the stem's nine floats), the bounds tested once per output row
/// and tap row. The same patch as the general loop's.
fn im2col_planar(g: &ConvGeom, x: &[f32], p0: usize, patch: &mut [f32]) {
    let c = g.c;
    let [_, ky, kx] = g.kernel;
    let [_, h, w] = g.input;
    let wo = g.output[2];
    let (sy, sx) = (g.stride[1], g.stride[2]);
    let (py, px) = (g.padding[1] as isize, g.padding[2] as isize);
    let (tap_row, row_len) = (kx * c, ky * kx * c);
    let n = patch.len() / row_len;
    let mut p = 0;
    while p < n {
        let (oy, ox0) = ((p0 + p) / wo, (p0 + p) % wo);
        let run = (wo - ox0).min(n - p);
        let rows = &mut patch[p * row_len..(p + run) * row_len];
        for dy in 0..ky {
            let iy = (oy * sy + dy) as isize - py;
            let taps = rows
                .chunks_exact_mut(row_len)
                .map(|r| &mut r[dy * tap_row..(dy + 1) * tap_row]);
            if iy < 0 || iy >= h as isize {
                taps.for_each(|t| t.fill(0.0));
                continue;
            }
            let x_row = &x[iy as usize * w * c..(iy as usize + 1) * w * c];
            for (j, t) in taps.enumerate() {
                let x0 = ((ox0 + j) * sx) as isize - px;
                if x0 >= 0 && x0 as usize + kx <= w {
                    kernels::copy_run(t, &x_row[x0 as usize * c..][..tap_row]);
                    continue;
                }
                let lo = (-x0).clamp(0, kx as isize) as usize;
                let hi = (w as isize - x0).clamp(lo as isize, kx as isize) as usize;
                t[..lo * c].fill(0.0);
                if lo < hi {
                    let at = (x0 + lo as isize) as usize * c;
                    kernels::copy_run(&mut t[lo * c..hi * c], &x_row[at..at + (hi - lo) * c]);
                }
                t[hi * c..].fill(0.0);
            }
        }
        p += run;
    }
}

/// The longest kernel side [`conv_rows`] takes (the ring's slots are counted on the stack).
const RING_ROWS: usize = 32;

/// Shortest run of taps (`kx * c` values) [`conv_rows`] takes: the stem's runs of nine (a 3 x 3
/// kernel on RGB) were 10% faster through im2col.
const MIN_RUN: usize = 32;

/// Whether [`conv_rows`] runs the conv `g` into `m` outputs on `isa`: a 2D geometry
/// (`[1, H, W]`) with outputs, a kernel of at most [`RING_ROWS`] rows, runs of [`MIN_RUN`] or
/// more, and a width the register tiles take. (With faer's kernel at AVX2's wide outputs, im2col stays:
/// AVX2's tiles took 1.6-1.9 times as long on paper-h3o's decoder convs.)
fn rows_fit(isa: Isa, g: &ConvGeom, m: usize) -> bool {
    g.input[0] == 1
        && g.kernel[0] == 1
        && g.output[1] * g.output[2] > 0
        && g.kernel[1] <= RING_ROWS
        && g.kernel[2] * g.c >= MIN_RUN
        && width_fits(isa, m)
}

/// `out [positions, m] = act(im2col(x) w + bias)` of a 2D conv (`[1, H, W]`) without im2col:
/// each thread takes a band of output rows and keeps a ring of the `ky` zero-padded input
/// rows the current output row reads (the channels of `sources` side by side, each input row
/// copied once a band); the register tiles read every output position's `ky` runs of `kx * c`
/// taps from the ring ([`kernels::gemm_runs`]). The padding is stored zeros, so the FMAs and
/// their order are those of the tiles on the im2col rows, bit for bit.
#[allow(clippy::too_many_arguments)]
fn conv_rows(
    isa: Isa,
    g: &ConvGeom,
    sources: &[(&[f32], usize)],
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    act: Activation,
    out: &mut [f32],
) {
    let c = g.c;
    let [_, h, wd] = g.input;
    let [_, ho, wo] = g.output;
    let [_, ky, kx] = g.kernel;
    let [_, sy, sx] = g.stride;
    let [_, py, px] = g.padding;
    // padded columns `0 .. pw` hold inputs `-px .. pw - px`
    let pw = (wo - 1) * sx + kx;
    let line = pw * c;
    let fill = |dst: &mut [f32], iy: Option<usize>| {
        let Some(iy) = iy else {
            dst.fill(0.0);
            return;
        };
        // padded columns `px .. px + n` hold the inputs `0 .. n`, the rest zeros
        let n = wd.min(pw.saturating_sub(px));
        let (left, rest) = dst.split_at_mut(px.min(pw) * c);
        let (inside, right) = rest.split_at_mut(n * c);
        left.fill(0.0);
        right.fill(0.0);
        if let [(x, _)] = sources {
            kernels::copy_run(inside, &x[iy * wd * c..][..n * c]);
            return;
        }
        for (ix, d) in inside.chunks_exact_mut(c).enumerate() {
            let mut off = 0;
            for &(x, cx) in sources {
                let at = (iy * wd + ix) * cx;
                kernels::copy_run(&mut d[off..off + cx], &x[at..at + cx]);
                off += cx;
            }
        }
    };
    let band = ho.div_ceil(rayon::current_num_threads());
    out.par_chunks_mut(band * wo * m)
        .enumerate()
        .for_each(|(b, o)| {
            with_scratch(ky * line, |ring| {
                // the padded input row (`iy + py`) each slot holds
                let mut held = [usize::MAX; RING_ROWS];
                let mut runs = [0usize; RING_ROWS];
                for (j, row) in o.chunks_exact_mut(wo * m).enumerate() {
                    let oy = b * band + j;
                    for (dy, run) in runs.iter_mut().enumerate().take(ky) {
                        let padded = oy * sy + dy;
                        let slot = padded % ky;
                        if held[slot] != padded {
                            let iy = padded.checked_sub(py).filter(|&iy| iy < h);
                            fill(&mut ring[slot * line..(slot + 1) * line], iy);
                            held[slot] = padded;
                        }
                        *run = slot * line;
                    }
                    kernels::gemm_runs(isa, ring, sx * c, &runs[..ky], kx * c, w, m, bias, row);
                    if act != Activation::Identity {
                        kernels::bias_act_in_place(isa, row, m, None, act);
                    }
                }
            });
        });
}

/// Dense convolution `out [positions, m] = act(im2col(x) w + bias)`, `w [taps * c, m]`.
#[allow(clippy::too_many_arguments)]
pub fn conv_dense(
    isa: Isa,
    g: &ConvGeom,
    x: &[f32],
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    a: Activation,
    out: &mut [f32],
) {
    if rows_fit(isa, g, m) {
        return conv_rows(isa, g, &[(x, g.c)], w, m, bias, a, out);
    }
    let k = g.taps() * g.c;
    packed_gemm(isa, BLOCK_ROWS, k, w, m, bias, a, None, out, |p0, patch| {
        im2col(g, &[(x, g.c)], p0, patch)
    });
}

/// The conv of the channel concatenation `[a, b]` (`a [.., ca]`, `b [.., cb]`), never stored:
/// with a geometry `g` (`g.c = ca + cb`), [`conv_dense`] whose im2col reads each position's
/// channels from the two; without, the pointwise `act(concat[a, b] w + bias)`, each block of
/// rows concatenated into the thread's scratch (a row's two copies, no per-tap work). The
/// results equal the concatenation, then [`conv_dense`] or [`gemm_bias_act`], bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn gemm_concat(
    isa: Isa,
    g: Option<&ConvGeom>,
    (a, ca): (&[f32], usize),
    (b, cb): (&[f32], usize),
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    act: Activation,
    out: &mut [f32],
) {
    let Some(g) = g else {
        let k = ca + cb;
        let concat_rows = |r0: usize, block: &mut [f32]| {
            let (a, b) = (&a[r0 * ca..], &b[r0 * cb..]);
            for (i, row) in block.chunks_exact_mut(k).enumerate() {
                kernels::copy_run(&mut row[..ca], &a[i * ca..(i + 1) * ca]);
                kernels::copy_run(&mut row[ca..], &b[i * cb..(i + 1) * cb]);
            }
        };
        return packed_gemm(isa, BLOCK_ROWS, k, w, m, bias, act, None, out, concat_rows);
    };
    if rows_fit(isa, g, m) {
        return conv_rows(isa, g, &[(a, ca), (b, cb)], w, m, bias, act, out);
    }
    let taps = |p0: usize, patch: &mut [f32]| im2col(g, &[(a, ca), (b, cb)], p0, patch);
    let k = g.taps() * g.c;
    packed_gemm(isa, BLOCK_ROWS, k, w, m, bias, act, None, out, taps);
}

/// `out = act([a, G] w + bias)` for `a [rows, ca]` and the rows `G[n] = src[index[n]]` of
/// `src [.., cs]` (the zero row where `index[n]` is out of range): each block of
/// [`BLOCK_ROWS`] rows is concatenated and gathered into the thread's scratch and multiplied
/// while in cache, so neither the gathered tensor nor the concatenation reaches memory; the
/// results equal the gather, then [`gemm_concat`], bit for bit.
#[allow(clippy::too_many_arguments)]
pub fn gather_concat_gemm(
    isa: Isa,
    (a, ca): (&[f32], usize),
    (src, cs): (&[f32], usize),
    index: &[u32],
    w: &[f32],
    m: usize,
    bias: Option<&[f32]>,
    act: Activation,
    out: &mut [f32],
) {
    let (k, n_src) = (ca + cs, src.len() / cs);
    let concat_rows = |r0: usize, block: &mut [f32]| {
        let (a, index) = (&a[r0 * ca..], &index[r0..]);
        for ((row, ar), &i) in block.chunks_exact_mut(k).zip(a.chunks_exact(ca)).zip(index) {
            let (ra, rs) = row.split_at_mut(ca);
            kernels::copy_run(ra, ar);
            let i = i as usize;
            if i < n_src {
                kernels::copy_run(rs, &src[i * cs..(i + 1) * cs]);
            } else {
                rs.fill(0.0);
            }
        }
    };
    packed_gemm(isa, BLOCK_ROWS, k, w, m, bias, act, None, out, concat_rows);
}

/// The stacked expert weights of a mixture, as slices.
#[derive(Clone, Copy, Debug)]
pub struct Experts<'a> {
    /// `[K, C, H]`.
    pub w1: &'a [f32],
    /// `[K, H]`.
    pub b1: &'a [f32],
    /// `[K, H, C]`.
    pub w2: &'a [f32],
    /// `[K, C]`.
    pub b2: &'a [f32],
    /// Experts `K`.
    pub k: usize,
    /// Hidden width `H`.
    pub h: usize,
}

/// `out = y + sum_k g[:, k] (act(y W1_k + b1_k) W2_k + b2_k)` in parallel row blocks.
#[allow(clippy::too_many_arguments)]
pub fn expert_mixture(
    isa: Isa,
    y: &[f32],
    c: usize,
    gates: &[f32],
    e: &Experts<'_>,
    a: Activation,
    out: &mut [f32],
) {
    let (k, h) = (e.k, e.h);
    out.par_chunks_mut(BLOCK_ROWS * c)
        .enumerate()
        .for_each(|(b, o)| {
            let r0 = b * BLOCK_ROWS;
            let rows = o.len() / c;
            let yb = &y[r0 * c..(r0 + rows) * c];
            o.copy_from_slice(yb);
            with_scratch(rows * (h + c), |buf| {
                let (hid, ex) = buf.split_at_mut(rows * h);
                for j in 0..k {
                    let (w1, b1) = (&e.w1[j * c * h..(j + 1) * c * h], &e.b1[j * h..(j + 1) * h]);
                    gemm_seq(isa, yb, c, w1, h, Some(b1), a, None, hid);
                    let (w2, b2) = (&e.w2[j * h * c..(j + 1) * h * c], &e.b2[j * c..(j + 1) * c]);
                    gemm_seq(isa, hid, h, w2, c, Some(b2), Activation::Identity, None, ex);
                    let g = &gates[r0 * k..(r0 + rows) * k];
                    kernels::add_gated(isa, ex, c, g, k, j, o);
                }
            });
        });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 2D conv through the ring of padded rows gives the bits of the register tiles on the
    /// im2col rows (and of the activation pass after them), on every ISA whose tiles take the
    /// width: kernels 1 to 5, strides 1 and 2, paddings 0 to 2, one and two sources, `k` up to
    /// 1000 (past faer's one run), maps of one row and of bands of several, input columns no
    /// tap reads.
    #[test]
    fn conv_rows_are_the_tiles_on_im2col_rows_bit_for_bit() {
        // (h, w, ca, cb, k, stride, pad, m)
        let cases = [
            (
                9usize, 13usize, 16usize, 0usize, 3usize, 1usize, 1usize, 16usize,
            ),
            (7, 11, 24, 16, 3, 1, 1, 32),
            (10, 6, 12, 8, 5, 2, 2, 48),
            (5, 17, 40, 0, 3, 2, 1, 64),
            (1, 9, 32, 0, 1, 1, 0, 16),
            (6, 8, 72, 40, 3, 1, 0, 24),
            (4, 4, 8, 8, 5, 1, 2, 32),
            // the last input column read by no tap
            (5, 8, 32, 0, 3, 2, 0, 16),
        ];
        let mut tested = 0;
        for isa in Isa::available() {
            for &(h, w, ca, cb, k, st, pad, m) in &cases {
                let c = ca + cb;
                let g = planar_geom(h, w, c, k, st, pad);
                let [_, ho, wo] = g.output;
                if !rows_fit(isa, &g, m) {
                    continue;
                }
                let val = |i: usize, f: f32| ((i * 7919 % 263) as f32 - 131.0) * f;
                let a: Vec<f32> = (0..h * w * ca).map(|i| val(i, 0.01)).collect();
                let b: Vec<f32> = (0..h * w * cb).map(|i| val(i + 5, 0.02)).collect();
                let kk = g.taps() * c;
                let wt: Vec<f32> = (0..kk * m).map(|i| val(i + 11, 1e-3)).collect();
                let bias: Vec<f32> = (0..m).map(|i| val(i, 0.1)).collect();
                let sources: Vec<(&[f32], usize)> = if cb == 0 {
                    vec![(&a, ca)]
                } else {
                    vec![(&a, ca), (&b, cb)]
                };
                for act in [Activation::Identity, Activation::Silu] {
                    let n = ho * wo;
                    let mut rows = vec![f32::NAN; n * m];
                    conv_rows(isa, &g, &sources, &wt, m, Some(&bias), act, &mut rows);
                    let mut patch = vec![f32::NAN; n * kk];
                    im2col_any(&g, &sources, 0, &mut patch);
                    let mut tiles = vec![f32::NAN; n * m];
                    kernels::gemm_tile(isa, &patch, kk, &wt, m, Some(&bias), None, &mut tiles);
                    if act != Activation::Identity {
                        kernels::bias_act_in_place(isa, &mut tiles, m, None, act);
                    }
                    let same = rows
                        .iter()
                        .zip(&tiles)
                        .all(|(x, y)| x.to_bits() == y.to_bits());
                    assert!(
                        same,
                        "{isa:?} h {h} w {w} c {ca}+{cb} k {k} s {st} pad {pad} m {m}"
                    );
                    tested += 1;
                }
            }
        }
        // a CPU without AVX2 runs no case: its convs all take im2col
        if Isa::detect() != Isa::Scalar {
            assert!(tested >= 8, "the rows path ran {tested} cases");
        }
    }

    /// The geometry of a 2D conv (`[1, h, w]`, `c` channels) with a square kernel `k`, stride
    /// `s` and padding `pad` on both axes.
    fn planar_geom(h: usize, w: usize, c: usize, k: usize, s: usize, pad: usize) -> ConvGeom {
        let (ho, wo) = ((h + 2 * pad - k) / s + 1, (w + 2 * pad - k) / s + 1);
        ConvGeom {
            input: [1, h, w],
            output: [1, ho, wo],
            kernel: [1, k, k],
            stride: [1, s, s],
            padding: [0, pad, pad],
            c,
        }
    }

    /// The 2D path fills the patch the general loop fills, bit for bit: kernels 1, 3 and 5,
    /// strides 1 and 2, paddings 0 to 2, 1 to 7 channels, blocks that start inside an output
    /// row and span several.
    #[test]
    fn planar_im2col_is_the_general_loop() {
        for &(h, w, c, k, s, pad) in &[
            (9usize, 13usize, 3usize, 3usize, 2usize, 1usize),
            (7, 11, 1, 3, 1, 1),
            (10, 6, 7, 5, 2, 2),
            (5, 17, 2, 5, 1, 0),
            (4, 4, 3, 1, 1, 0),
        ] {
            let x: Vec<f32> = (0..h * w * c).map(|i| i as f32 + 0.25).collect();
            let g = planar_geom(h, w, c, k, s, pad);
            let [_, ho, wo] = g.output;
            let row = k * k * c;
            let all = ho * wo;
            for (p0, n) in [
                (0, all),
                (wo / 2 + 1, (2 * wo + 1).min(all - wo / 2 - 1)),
                (all - 3, 3),
            ] {
                let (mut fast, mut slow) = (vec![f32::NAN; n * row], vec![f32::NAN; n * row]);
                im2col_planar(&g, &x, p0, &mut fast);
                im2col_any(&g, &[(&x, c)], p0, &mut slow);
                let same = fast
                    .iter()
                    .zip(&slow)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "h {h} w {w} c {c} k {k} s {s} pad {pad} p0 {p0}");
            }
        }
    }
}
