//! A small SIMD abstraction: kernels are written once, generic over [`Simd`], and compiled
//! three times by [`simd_fn!`]: AVX-512F, AVX2 + FMA, and a portable scalar fallback, picked at
//! run time ([`Isa::detect`]). Lanes that do not fill a vector (channel counts that are not a
//! multiple of the width) go through the same generic code with [`Simd::Half`]'s narrower
//! vectors (AVX2's on AVX-512), then with [`Scalar`].

#[cfg(target_arch = "x86_64")]
use core::arch::x86_64::*;

/// The instruction set the kernels run with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Isa {
    /// AVX-512F (16 lanes).
    Avx512,
    /// AVX2 + FMA (8 lanes).
    Avx2,
    /// Portable scalar code.
    Scalar,
}

impl Isa {
    /// The best instruction set of this CPU; `ONEOCC_CPU_ISA=avx512|avx2|scalar` caps it.
    pub fn detect() -> Self {
        let best = Self::best();
        match std::env::var("ONEOCC_CPU_ISA").as_deref() {
            Ok("scalar") => Self::Scalar,
            Ok("avx2") if best != Self::Scalar => Self::Avx2,
            _ => best,
        }
    }

    /// Every kernel path this CPU runs, best first: [`Isa::detect`]'s, AVX2 where that is
    /// AVX-512, and the portable one.
    pub fn available() -> Vec<Self> {
        let best = Self::detect();
        let mut isas = vec![best];
        if best == Self::Avx512 {
            isas.push(Self::Avx2);
        }
        if best != Self::Scalar {
            isas.push(Self::Scalar);
        }
        isas
    }

    fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            // AVX-512 kernels also run AVX2 code (half-width tails).
            let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
            if avx2 && is_x86_feature_detected!("avx512f") {
                return Self::Avx512;
            }
            if avx2 {
                return Self::Avx2;
            }
        }
        Self::Scalar
    }

    /// Lanes of one vector.
    pub fn lanes(self) -> usize {
        match self {
            Self::Avx512 => 16,
            Self::Avx2 => 8,
            Self::Scalar => 1,
        }
    }

    /// Name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Self::Avx512 => "avx512",
            Self::Avx2 => "avx2+fma",
            Self::Scalar => "scalar",
        }
    }
}

/// A vector of `f32` lanes. Loads and stores are unaligned and read / write exactly
/// [`Simd::LANES`] elements.
///
/// # Safety
/// Implementations may only be used on CPUs with their instruction set (the [`simd_fn!`]
/// dispatcher guarantees it); pointer arguments must be valid for `LANES` elements.
pub unsafe trait Simd: Copy {
    /// Lanes per vector.
    const LANES: usize;
    /// The vector type.
    type V: Copy;
    /// The narrower vectors a row's remainder takes before [`Scalar`]: AVX2's 8 lanes on
    /// AVX-512 (whose CPUs run AVX2 code), [`Scalar`] otherwise.
    type Half: Simd;
    /// This instruction set's [`Simd::Half`].
    fn half(self) -> Self::Half;
    /// All lanes `x`.
    fn splat(self, x: f32) -> Self::V;
    /// Loads `LANES` elements.
    ///
    /// # Safety
    /// `p` valid for `LANES` reads.
    unsafe fn load(self, p: *const f32) -> Self::V;
    /// Stores `LANES` elements.
    ///
    /// # Safety
    /// `p` valid for `LANES` writes.
    unsafe fn store(self, p: *mut f32, v: Self::V);
    /// Stores `LANES` elements past the caches (a non-temporal store, where the instruction
    /// set has one): for outputs read again only after they would have left the caches,
    /// whose lines then need not be read first. A thread ends its streamed stores with
    /// [`stream_fence`] before others read them.
    ///
    /// # Safety
    /// `p` valid for `LANES` writes and aligned to `4 LANES` bytes.
    #[inline(always)]
    unsafe fn stream(self, p: *mut f32, v: Self::V) {
        // SAFETY: the caller's contract.
        unsafe { self.store(p, v) }
    }
    /// `a * b + c`.
    fn fma(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V;
    /// `a + b`.
    fn add(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a - b`.
    fn sub(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a * b`.
    fn mul(self, a: Self::V, b: Self::V) -> Self::V;
    /// `a / b`.
    fn div(self, a: Self::V, b: Self::V) -> Self::V;
    /// Lane-wise maximum.
    fn max(self, a: Self::V, b: Self::V) -> Self::V;
    /// Lane-wise minimum.
    fn min(self, a: Self::V, b: Self::V) -> Self::V;
    /// Round to nearest integer (ties to even).
    fn round(self, a: Self::V) -> Self::V;
    /// `a 2^n` for integral `n` in `[-126, 127]`: a product by a power of two, rounded only
    /// where it falls below the normal range.
    fn mul_pow2i(self, a: Self::V, n: Self::V) -> Self::V;
    /// `a` where `m >= 0`, `b` elsewhere.
    fn select_nonneg(self, m: Self::V, a: Self::V, b: Self::V) -> Self::V;
    /// Sum of the lanes.
    fn reduce_add(self, a: Self::V) -> f32;
    /// `out[l] = reduce_add(v[l])` for the first `LANES` vectors of `v`, bit for bit: the same
    /// lanes added pairwise in the same order, the vectors side by side (a transpose of
    /// shuffles and adds on AVX2 and AVX-512 instead of one dependent chain per vector).
    /// Panics unless `v` and `out` hold `LANES` each.
    fn reduce_add_each(self, v: &[Self::V], out: &mut [f32]) {
        assert!(v.len() >= Self::LANES && out.len() >= Self::LANES);
        for (o, &x) in out.iter_mut().zip(v).take(Self::LANES) {
            *o = self.reduce_add(x);
        }
    }
    /// Maximum of the lanes.
    fn reduce_max(self, a: Self::V) -> f32;
    /// Whether any lane has `a < b` (a compare and a mask test: cheap enough per vector).
    fn any_lt(self, a: Self::V, b: Self::V) -> bool;
    /// Stores the lanes truncated to `i32` (lanes in `(-2^31, 2^31)`; others are unspecified).
    ///
    /// # Safety
    /// `p` valid for `LANES` writes.
    unsafe fn store_i32(self, p: *mut i32, v: Self::V);
    /// Lanes `[0, LANES / 2)` of `lo` and `[LANES / 2, LANES)` of `hi` (through memory here;
    /// one blend on AVX-512).
    fn blend_halves(self, lo: Self::V, hi: Self::V) -> Self::V {
        let (mut a, mut b) = ([0.0f32; MAX_LANES], [0.0f32; MAX_LANES]);
        // SAFETY: `LANES <= MAX_LANES` values each.
        unsafe {
            self.store(a.as_mut_ptr(), lo);
            self.store(b.as_mut_ptr(), hi);
            self.load_halves(a.as_ptr(), b.as_ptr().add(Self::LANES / 2))
        }
    }
    /// The `LANES / 2` values at `p` in both halves of a vector.
    ///
    /// # Safety
    /// `p` valid for `LANES / 2` reads.
    unsafe fn load_half_twice(self, p: *const f32) -> Self::V {
        // SAFETY: the caller's contract.
        unsafe { self.load_halves(p, p) }
    }
    /// The `LANES / 2` values at `lo`, then `LANES - LANES / 2` at `hi`.
    ///
    /// # Safety
    /// `lo` and `hi` valid for that many reads.
    unsafe fn load_halves(self, lo: *const f32, hi: *const f32) -> Self::V {
        let half = Self::LANES / 2;
        let mut t = [0.0f32; MAX_LANES];
        // SAFETY: the caller's contract; `LANES <= MAX_LANES`.
        unsafe {
            core::ptr::copy_nonoverlapping(lo, t.as_mut_ptr(), half);
            core::ptr::copy_nonoverlapping(hi, t.as_mut_ptr().add(half), Self::LANES - half);
            self.load(t.as_ptr())
        }
    }
    /// Lanes `[0, LANES / 2)` to `lo`, the others to `hi`.
    ///
    /// # Safety
    /// `lo` and `hi` valid for that many writes.
    unsafe fn store_halves(self, lo: *mut f32, hi: *mut f32, v: Self::V) {
        let half = Self::LANES / 2;
        let mut t = [0.0f32; MAX_LANES];
        // SAFETY: the caller's contract; `LANES <= MAX_LANES`.
        unsafe {
            self.store(t.as_mut_ptr(), v);
            core::ptr::copy_nonoverlapping(t.as_ptr(), lo, half);
            core::ptr::copy_nonoverlapping(t.as_ptr().add(half), hi, Self::LANES - half);
        }
    }
    /// The `LANES` pairs at `p` (`[x0, y0, x1, y1, ...]`) as the vectors of their first and
    /// of their second values (`[x0, x1, ...]`, `[y0, y1, ...]`; through memory here, two
    /// loads and two permutes on AVX2 and AVX-512).
    ///
    /// # Safety
    /// `p` valid for `2 LANES` reads.
    unsafe fn load_pairs(self, p: *const f32) -> (Self::V, Self::V) {
        let (mut x, mut y) = ([0.0f32; MAX_LANES], [0.0f32; MAX_LANES]);
        for l in 0..Self::LANES {
            // SAFETY: the caller's contract.
            unsafe { (x[l], y[l]) = (*p.add(2 * l), *p.add(2 * l + 1)) };
        }
        // SAFETY: `LANES <= MAX_LANES` values each.
        unsafe { (self.load(x.as_ptr()), self.load(y.as_ptr())) }
    }
    /// Whether every lane has `lo <= a < hi` (a NaN lane has not).
    fn all_in(self, a: Self::V, lo: Self::V, hi: Self::V) -> bool {
        let (mut v, mut l, mut h) = (
            [0.0f32; MAX_LANES],
            [0.0f32; MAX_LANES],
            [0.0f32; MAX_LANES],
        );
        // SAFETY: `LANES <= MAX_LANES` values each.
        unsafe {
            self.store(v.as_mut_ptr(), a);
            self.store(l.as_mut_ptr(), lo);
            self.store(h.as_mut_ptr(), hi);
        }
        (0..Self::LANES).all(|i| l[i] <= v[i] && v[i] < h[i])
    }
}

/// Orders this thread's [`Simd::stream`] stores before its later stores (`sfence`; a no-op
/// off x86-64), so that a thread that sees the later stores sees the streamed values too.
#[inline(always)]
pub fn stream_fence() {
    // SAFETY: a fence has no operands.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        _mm_sfence()
    };
}

/// Asks for the cache line holding `p` (into L1) ahead of its use: a hint, which never
/// faults, so `p` may be any address (a no-op off x86-64).
#[inline(always)]
pub fn prefetch(p: *const f32) {
    prefetch_into::<false>(p);
}

/// [`prefetch`] into L2 only: for lines wanted after the work in hand, which they should not
/// push out of L1.
#[inline(always)]
pub fn prefetch_l2(p: *const f32) {
    prefetch_into::<true>(p);
}

#[inline(always)]
fn prefetch_into<const L2: bool>(p: *const f32) {
    // SAFETY: a prefetch reads nothing architecturally and does not fault.
    #[cfg(target_arch = "x86_64")]
    unsafe {
        if L2 {
            _mm_prefetch::<_MM_HINT_T1>(p.cast())
        } else {
            _mm_prefetch::<_MM_HINT_T0>(p.cast())
        }
    };
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// The most lanes of any [`Simd`] (four AVX-512 vectors side by side, [`Interleaved`]).
const MAX_LANES: usize = 64;

/// One lane, plain Rust: the portable fallback and the channel tail.
#[derive(Clone, Copy, Debug)]
pub struct Scalar;

// SAFETY: plain Rust; pointer contracts are the caller's.
unsafe impl Simd for Scalar {
    const LANES: usize = 1;
    type V = f32;
    type Half = Scalar;
    #[inline(always)]
    fn half(self) -> Scalar {
        Scalar
    }
    #[inline(always)]
    fn splat(self, x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> f32 {
        // SAFETY: the caller's contract.
        unsafe { *p }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: f32) {
        // SAFETY: the caller's contract.
        unsafe { *p = v }
    }
    /// `a * b + c`, rounded twice: `f32::mul_add` is a software call without the `fma`
    /// target feature (the scalar lanes and loop tails run outside `#[target_feature]`).
    #[inline(always)]
    fn fma(self, a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
    #[inline(always)]
    fn add(self, a: f32, b: f32) -> f32 {
        a + b
    }
    #[inline(always)]
    fn sub(self, a: f32, b: f32) -> f32 {
        a - b
    }
    #[inline(always)]
    fn mul(self, a: f32, b: f32) -> f32 {
        a * b
    }
    #[inline(always)]
    fn div(self, a: f32, b: f32) -> f32 {
        a / b
    }
    #[inline(always)]
    fn max(self, a: f32, b: f32) -> f32 {
        a.max(b)
    }
    #[inline(always)]
    fn min(self, a: f32, b: f32) -> f32 {
        a.min(b)
    }
    #[inline(always)]
    fn round(self, a: f32) -> f32 {
        a.round_ties_even()
    }
    #[inline(always)]
    fn mul_pow2i(self, a: f32, n: f32) -> f32 {
        a * f32::from_bits(((n as i32 + 127) as u32) << 23)
    }
    #[inline(always)]
    fn select_nonneg(self, m: f32, a: f32, b: f32) -> f32 {
        if m >= 0.0 { a } else { b }
    }
    #[inline(always)]
    fn reduce_add(self, a: f32) -> f32 {
        a
    }
    #[inline(always)]
    fn reduce_max(self, a: f32) -> f32 {
        a
    }
    #[inline(always)]
    fn any_lt(self, a: f32, b: f32) -> bool {
        a < b
    }
    #[inline(always)]
    unsafe fn store_i32(self, p: *mut i32, v: f32) {
        unsafe { *p = v as i32 }
    }
}

/// AVX2 + FMA, 8 lanes.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub struct Avx2;

#[cfg(target_arch = "x86_64")]
// SAFETY: only reached through `simd_fn!` after detecting AVX2 and FMA.
unsafe impl Simd for Avx2 {
    const LANES: usize = 8;
    type V = __m256;
    type Half = Scalar;
    #[inline(always)]
    fn half(self) -> Scalar {
        Scalar
    }
    #[inline(always)]
    fn splat(self, x: f32) -> __m256 {
        unsafe { _mm256_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> __m256 {
        unsafe { _mm256_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: __m256) {
        unsafe { _mm256_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn stream(self, p: *mut f32, v: __m256) {
        unsafe { _mm256_stream_ps(p, v) }
    }
    #[inline(always)]
    fn fma(self, a: __m256, b: __m256, c: __m256) -> __m256 {
        unsafe { _mm256_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    fn add(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_add_ps(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_sub_ps(a, b) }
    }
    #[inline(always)]
    fn mul(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_mul_ps(a, b) }
    }
    #[inline(always)]
    fn div(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_div_ps(a, b) }
    }
    #[inline(always)]
    fn max(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_max_ps(a, b) }
    }
    #[inline(always)]
    fn min(self, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_min_ps(a, b) }
    }
    #[inline(always)]
    fn round(self, a: __m256) -> __m256 {
        unsafe { _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
    }
    #[inline(always)]
    fn mul_pow2i(self, a: __m256, n: __m256) -> __m256 {
        unsafe {
            let i = _mm256_add_epi32(_mm256_cvtps_epi32(n), _mm256_set1_epi32(127));
            _mm256_mul_ps(a, _mm256_castsi256_ps(_mm256_slli_epi32::<23>(i)))
        }
    }
    #[inline(always)]
    fn select_nonneg(self, m: __m256, a: __m256, b: __m256) -> __m256 {
        unsafe { _mm256_blendv_ps(a, b, _mm256_cmp_ps::<_CMP_LT_OQ>(m, _mm256_setzero_ps())) }
    }
    #[inline(always)]
    fn reduce_add(self, a: __m256) -> f32 {
        unsafe {
            let s = _mm_add_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps::<1>(a));
            let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
            _mm_cvtss_f32(_mm_add_ss(s, _mm_movehdup_ps(s)))
        }
    }
    #[inline(always)]
    fn reduce_add_each(self, v: &[__m256], out: &mut [f32]) {
        assert!(v.len() >= 8 && out.len() >= 8);
        // SAFETY: AVX2 (the dispatcher's guarantee); `out` holds 8 values (asserted).
        unsafe {
            // `reduce_add`'s pairs: lane `i` with `i + 4`, then `i + 2`, then `i + 1`
            // (no closures: they would not inherit the target features)
            let mut s = [_mm256_setzero_ps(); 4];
            for (j, sj) in s.iter_mut().enumerate() {
                let (a, b) = (v[2 * j], v[2 * j + 1]);
                let lo = _mm256_permute2f128_ps::<0x20>(a, b);
                *sj = _mm256_add_ps(lo, _mm256_permute2f128_ps::<0x31>(a, b));
            }
            let mut u = [_mm256_setzero_ps(); 2];
            for (j, uj) in u.iter_mut().enumerate() {
                let (a, b) = (s[2 * j], s[2 * j + 1]);
                *uj = _mm256_add_ps(
                    _mm256_shuffle_ps::<0x44>(a, b),
                    _mm256_shuffle_ps::<0xEE>(a, b),
                );
            }
            let (a, b) = (u[0], u[1]);
            let r = _mm256_add_ps(
                _mm256_shuffle_ps::<0x88>(a, b),
                _mm256_shuffle_ps::<0xDD>(a, b),
            );
            // lane `4 k + m` holds vector `k + 2 m`
            let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
            _mm256_storeu_ps(out.as_mut_ptr(), _mm256_permutevar8x32_ps(r, order));
        }
    }
    #[inline(always)]
    fn reduce_max(self, a: __m256) -> f32 {
        unsafe {
            let s = _mm_max_ps(_mm256_castps256_ps128(a), _mm256_extractf128_ps::<1>(a));
            let s = _mm_max_ps(s, _mm_movehl_ps(s, s));
            _mm_cvtss_f32(_mm_max_ss(s, _mm_movehdup_ps(s)))
        }
    }
    #[inline(always)]
    fn any_lt(self, a: __m256, b: __m256) -> bool {
        unsafe { _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(a, b)) != 0 }
    }
    #[inline(always)]
    unsafe fn store_i32(self, p: *mut i32, v: __m256) {
        unsafe { _mm256_storeu_si256(p.cast(), _mm256_cvttps_epi32(v)) }
    }
    #[inline(always)]
    unsafe fn load_pairs(self, p: *const f32) -> (__m256, __m256) {
        unsafe {
            let (a, b) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
            // per 128-bit lane [a0 a2 b0 b2 | a4 a6 b4 b6], then its 64-bit pairs 0, 2, 1, 3
            let even = _mm256_castps_pd(_mm256_shuffle_ps::<0b10_00_10_00>(a, b));
            let odd = _mm256_castps_pd(_mm256_shuffle_ps::<0b11_01_11_01>(a, b));
            (
                _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(even)),
                _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(odd)),
            )
        }
    }
    #[inline(always)]
    fn all_in(self, a: __m256, lo: __m256, hi: __m256) -> bool {
        unsafe {
            let inside = _mm256_and_ps(
                _mm256_cmp_ps::<_CMP_LE_OQ>(lo, a),
                _mm256_cmp_ps::<_CMP_LT_OQ>(a, hi),
            );
            _mm256_movemask_ps(inside) == 0xff
        }
    }
}

/// `fn op(self, a, b)` of [`Interleaved`] as `S::op` on each of its `U` vectors.
macro_rules! lanewise_binary {
    ($($op:ident),*) => {$(
        #[inline(always)]
        fn $op(self, a: Self::V, b: Self::V) -> Self::V {
            core::array::from_fn(|u| self.0.$op(a[u], b[u]))
        }
    )*};
}

/// `U` vectors of `S` side by side, one operation on all `U` before the next: a long
/// dependent chain (a polynomial, a division) runs `U` chains at once, so the FP scheduler
/// holds independent work instead of waiting on one chain. Every lane computes exactly what
/// `S` computes, so results are bit-identical to `S` (reductions go vector by vector).
#[derive(Clone, Copy, Debug)]
pub struct Interleaved<S, const U: usize>(pub S);

// SAFETY: every operation is `S`'s, on `U` vectors `S::LANES` apart.
unsafe impl<S: Simd, const U: usize> Simd for Interleaved<S, U> {
    const LANES: usize = S::LANES * U;
    type V = [S::V; U];
    type Half = Scalar;
    #[inline(always)]
    fn half(self) -> Scalar {
        Scalar
    }
    #[inline(always)]
    fn splat(self, x: f32) -> Self::V {
        [self.0.splat(x); U]
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> Self::V {
        // SAFETY: `p` is valid for `U * S::LANES` reads.
        core::array::from_fn(|u| unsafe { self.0.load(p.add(u * S::LANES)) })
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: Self::V) {
        for (u, v) in v.into_iter().enumerate() {
            // SAFETY: `p` is valid for `U * S::LANES` writes.
            unsafe { self.0.store(p.add(u * S::LANES), v) }
        }
    }
    #[inline(always)]
    fn fma(self, a: Self::V, b: Self::V, c: Self::V) -> Self::V {
        core::array::from_fn(|u| self.0.fma(a[u], b[u], c[u]))
    }
    lanewise_binary!(add, sub, mul, div, max, min);
    #[inline(always)]
    fn round(self, a: Self::V) -> Self::V {
        core::array::from_fn(|u| self.0.round(a[u]))
    }
    #[inline(always)]
    fn mul_pow2i(self, a: Self::V, n: Self::V) -> Self::V {
        core::array::from_fn(|u| self.0.mul_pow2i(a[u], n[u]))
    }
    #[inline(always)]
    fn select_nonneg(self, m: Self::V, a: Self::V, b: Self::V) -> Self::V {
        core::array::from_fn(|u| self.0.select_nonneg(m[u], a[u], b[u]))
    }
    #[inline(always)]
    fn reduce_add(self, a: Self::V) -> f32 {
        a.into_iter().fold(0.0, |acc, v| acc + self.0.reduce_add(v))
    }
    #[inline(always)]
    fn reduce_max(self, a: Self::V) -> f32 {
        a.into_iter()
            .fold(f32::NEG_INFINITY, |acc, v| acc.max(self.0.reduce_max(v)))
    }
    #[inline(always)]
    fn any_lt(self, a: Self::V, b: Self::V) -> bool {
        (0..U).any(|u| self.0.any_lt(a[u], b[u]))
    }
    #[inline(always)]
    unsafe fn store_i32(self, p: *mut i32, v: Self::V) {
        for (u, &vu) in v.iter().enumerate() {
            // SAFETY: `p` is valid for `U * S::LANES` writes.
            unsafe { self.0.store_i32(p.add(u * S::LANES), vu) }
        }
    }
}

/// `fn op(self, a, b)` of [`Unfused`] as `S::op`.
macro_rules! delegate_binary {
    ($($op:ident),*) => {$(
        #[inline(always)]
        fn $op(self, a: S::V, b: S::V) -> S::V {
            self.0.$op(a, b)
        }
    )*};
}

/// `S`'s vectors with [`Scalar`]'s arithmetic: `fma` is a multiply, then an add (two
/// roundings), and every other operation is IEEE-exact in both, so each lane computes
/// exactly what the one-value code computes: scalar chains (a per-voxel softmax) run
/// `S::LANES` at a time with the scalar code's bits.
#[derive(Clone, Copy, Debug)]
pub struct Unfused<S>(pub S);

// SAFETY: every operation is `S`'s.
unsafe impl<S: Simd> Simd for Unfused<S> {
    const LANES: usize = S::LANES;
    type V = S::V;
    type Half = Scalar;
    #[inline(always)]
    fn half(self) -> Scalar {
        Scalar
    }
    #[inline(always)]
    fn splat(self, x: f32) -> S::V {
        self.0.splat(x)
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> S::V {
        // SAFETY: the caller's contract.
        unsafe { self.0.load(p) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: S::V) {
        // SAFETY: the caller's contract.
        unsafe { self.0.store(p, v) }
    }
    #[inline(always)]
    fn fma(self, a: S::V, b: S::V, c: S::V) -> S::V {
        self.0.add(self.0.mul(a, b), c)
    }
    delegate_binary!(add, sub, mul, div, max, min);
    #[inline(always)]
    fn round(self, a: S::V) -> S::V {
        self.0.round(a)
    }
    #[inline(always)]
    fn mul_pow2i(self, a: S::V, n: S::V) -> S::V {
        self.0.mul_pow2i(a, n)
    }
    #[inline(always)]
    fn select_nonneg(self, m: S::V, a: S::V, b: S::V) -> S::V {
        self.0.select_nonneg(m, a, b)
    }
    #[inline(always)]
    fn reduce_add(self, a: S::V) -> f32 {
        self.0.reduce_add(a)
    }
    #[inline(always)]
    fn reduce_max(self, a: S::V) -> f32 {
        self.0.reduce_max(a)
    }
    #[inline(always)]
    fn any_lt(self, a: S::V, b: S::V) -> bool {
        self.0.any_lt(a, b)
    }
    #[inline(always)]
    unsafe fn store_i32(self, p: *mut i32, v: S::V) {
        // SAFETY: the caller's contract.
        unsafe { self.0.store_i32(p, v) }
    }
}

/// AVX-512F, 16 lanes.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
pub struct Avx512;

#[cfg(target_arch = "x86_64")]
// SAFETY: only reached through `simd_fn!` after detecting AVX-512F.
unsafe impl Simd for Avx512 {
    const LANES: usize = 16;
    type V = __m512;
    type Half = Avx2;
    #[inline(always)]
    fn half(self) -> Avx2 {
        Avx2
    }
    #[inline(always)]
    fn splat(self, x: f32) -> __m512 {
        unsafe { _mm512_set1_ps(x) }
    }
    #[inline(always)]
    unsafe fn load(self, p: *const f32) -> __m512 {
        unsafe { _mm512_loadu_ps(p) }
    }
    #[inline(always)]
    unsafe fn store(self, p: *mut f32, v: __m512) {
        unsafe { _mm512_storeu_ps(p, v) }
    }
    #[inline(always)]
    unsafe fn stream(self, p: *mut f32, v: __m512) {
        unsafe { _mm512_stream_ps(p, v) }
    }
    #[inline(always)]
    fn fma(self, a: __m512, b: __m512, c: __m512) -> __m512 {
        unsafe { _mm512_fmadd_ps(a, b, c) }
    }
    #[inline(always)]
    fn add(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_add_ps(a, b) }
    }
    #[inline(always)]
    fn sub(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_sub_ps(a, b) }
    }
    #[inline(always)]
    fn mul(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_mul_ps(a, b) }
    }
    #[inline(always)]
    fn div(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_div_ps(a, b) }
    }
    #[inline(always)]
    fn max(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_max_ps(a, b) }
    }
    #[inline(always)]
    fn min(self, a: __m512, b: __m512) -> __m512 {
        unsafe { _mm512_min_ps(a, b) }
    }
    #[inline(always)]
    fn round(self, a: __m512) -> __m512 {
        unsafe { _mm512_roundscale_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(a) }
    }
    #[inline(always)]
    fn mul_pow2i(self, a: __m512, n: __m512) -> __m512 {
        // one `vscalefps` (`a 2^floor(n)`, rounded as the product is): the bits of the product
        // by `2^n` built in the exponent field
        unsafe { _mm512_scalef_ps(a, n) }
    }
    #[inline(always)]
    fn select_nonneg(self, m: __m512, a: __m512, b: __m512) -> __m512 {
        unsafe {
            let neg = _mm512_cmp_ps_mask::<_CMP_LT_OQ>(m, _mm512_setzero_ps());
            _mm512_mask_blend_ps(neg, a, b)
        }
    }
    #[inline(always)]
    fn reduce_add(self, a: __m512) -> f32 {
        unsafe { _mm512_reduce_add_ps(a) }
    }
    #[inline(always)]
    fn reduce_add_each(self, v: &[__m512], out: &mut [f32]) {
        assert!(v.len() >= 16 && out.len() >= 16);
        // SAFETY: AVX-512F (the dispatcher's guarantee); `out` holds 16 values (asserted).
        unsafe {
            // `reduce_add`'s pairs: lane `i` with `i + 8`, then `i + 4`, `i + 2`, `i + 1`
            // (no closures: they would not inherit the target features)
            let mut s = [_mm512_setzero_ps(); 8];
            for (j, sj) in s.iter_mut().enumerate() {
                let (a, b) = (v[2 * j], v[2 * j + 1]);
                let lo = _mm512_shuffle_f32x4::<0b01_00_01_00>(a, b);
                *sj = _mm512_add_ps(lo, _mm512_shuffle_f32x4::<0b11_10_11_10>(a, b));
            }
            let mut t = [_mm512_setzero_ps(); 4];
            for (j, tj) in t.iter_mut().enumerate() {
                let (a, b) = (s[2 * j], s[2 * j + 1]);
                let lo = _mm512_shuffle_f32x4::<0b10_00_10_00>(a, b);
                *tj = _mm512_add_ps(lo, _mm512_shuffle_f32x4::<0b11_01_11_01>(a, b));
            }
            let mut u = [_mm512_setzero_ps(); 2];
            for (j, uj) in u.iter_mut().enumerate() {
                let (a, b) = (t[2 * j], t[2 * j + 1]);
                *uj = _mm512_add_ps(
                    _mm512_shuffle_ps::<0x44>(a, b),
                    _mm512_shuffle_ps::<0xEE>(a, b),
                );
            }
            let (a, b) = (u[0], u[1]);
            let r = _mm512_add_ps(
                _mm512_shuffle_ps::<0x88>(a, b),
                _mm512_shuffle_ps::<0xDD>(a, b),
            );
            // lane `4 k + m` holds vector `k + 4 m`
            let order = _mm512_setr_epi32(0, 4, 8, 12, 1, 5, 9, 13, 2, 6, 10, 14, 3, 7, 11, 15);
            _mm512_storeu_ps(out.as_mut_ptr(), _mm512_permutexvar_ps(order, r));
        }
    }
    #[inline(always)]
    fn reduce_max(self, a: __m512) -> f32 {
        unsafe { _mm512_reduce_max_ps(a) }
    }
    #[inline(always)]
    fn any_lt(self, a: __m512, b: __m512) -> bool {
        unsafe { _mm512_cmp_ps_mask::<_CMP_LT_OQ>(a, b) != 0 }
    }
    #[inline(always)]
    unsafe fn store_i32(self, p: *mut i32, v: __m512) {
        unsafe { _mm512_storeu_si512(p.cast(), _mm512_cvttps_epi32(v)) }
    }
    #[inline(always)]
    fn blend_halves(self, lo: __m512, hi: __m512) -> __m512 {
        unsafe { _mm512_mask_blend_ps(0xff00, lo, hi) }
    }
    #[inline(always)]
    unsafe fn load_half_twice(self, p: *const f32) -> __m512 {
        // one load broadcast to both 256-bit halves (`vbroadcastf64x4`, AVX-512F)
        unsafe { _mm512_castpd_ps(_mm512_broadcast_f64x4(_mm256_loadu_pd(p.cast()))) }
    }
    #[inline(always)]
    unsafe fn load_halves(self, lo: *const f32, hi: *const f32) -> __m512 {
        unsafe {
            let low = _mm512_castpd256_pd512(_mm256_loadu_pd(lo.cast()));
            _mm512_castpd_ps(_mm512_insertf64x4::<1>(low, _mm256_loadu_pd(hi.cast())))
        }
    }
    #[inline(always)]
    unsafe fn store_halves(self, lo: *mut f32, hi: *mut f32, v: __m512) {
        unsafe {
            let v = _mm512_castps_pd(v);
            _mm256_storeu_pd(lo.cast(), _mm512_castpd512_pd256(v));
            _mm256_storeu_pd(hi.cast(), _mm512_extractf64x4_pd::<1>(v));
        }
    }
    #[inline(always)]
    unsafe fn load_pairs(self, p: *const f32) -> (__m512, __m512) {
        unsafe {
            let (a, b) = (_mm512_loadu_ps(p), _mm512_loadu_ps(p.add(16)));
            // indices 0..16 pick from `a`, 16..32 from `b`
            let even = _mm512_setr_epi32(0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30);
            let odd = _mm512_setr_epi32(1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31);
            (
                _mm512_permutex2var_ps(a, even, b),
                _mm512_permutex2var_ps(a, odd, b),
            )
        }
    }
    #[inline(always)]
    fn all_in(self, a: __m512, lo: __m512, hi: __m512) -> bool {
        unsafe {
            let above = _mm512_cmp_ps_mask::<_CMP_LE_OQ>(lo, a);
            _mm512_mask_cmp_ps_mask::<_CMP_LT_OQ>(above, a, hi) == 0xffff
        }
    }
}

/// Compiles a generic kernel `fn $generic<S: Simd>(s: S, args...)` for each [`Isa`] and
/// defines `fn $name(isa: Isa, args...)` that runs the right one.
macro_rules! simd_fn {
    ($(#[$m:meta])* $vis:vis fn $name:ident($($a:ident: $t:ty),* $(,)?) => $generic:ident) => {
        $(#[$m])*
        #[allow(clippy::too_many_arguments)]
        $vis fn $name(isa: $crate::simd::Isa, $($a: $t),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f,avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v4($($a: $t),*) {
                    $generic($crate::simd::Avx512, $($a),*)
                }
                #[target_feature(enable = "avx2,fma")]
                #[allow(clippy::too_many_arguments)]
                fn v3($($a: $t),*) {
                    $generic($crate::simd::Avx2, $($a),*)
                }
                match isa {
                    // SAFETY: `Isa::detect` saw AVX-512F on this CPU.
                    $crate::simd::Isa::Avx512 => return unsafe { v4($($a),*) },
                    // SAFETY: `Isa::detect` saw AVX2 and FMA on this CPU.
                    $crate::simd::Isa::Avx2 => return unsafe { v3($($a),*) },
                    $crate::simd::Isa::Scalar => {}
                }
            }
            $generic($crate::simd::Scalar, $($a),*)
        }
    };
}
pub(crate) use simd_fn;

/// `exp(x) = 2^n p(r)`: `n = round(x log2 e)`, `r = x - n ln 2` in about `[-ln 2 / 2, ln 2 / 2]`
/// (Cody and Waite's reduction, `ln 2` in two parts whose first has few bits, so `n ln2_hi` is
/// exact even where `fma` is a product, then a sum), `p` the degree-5 minimax polynomial of
/// `e^r` (relative error 7.6e-8 before rounding); inputs clamped to `[-87.3, 88.3]`. Relative
/// error below 2.3e-7 over that range, with or without fused multiply-adds (an `f32` emulation
/// against `math.exp`): seven FMAs, one product and the scaling by `2^n`.
#[inline(always)]
pub fn exp<S: Simd>(s: S, x: S::V) -> S::V {
    exp_signed::<S, false>(s, x)
}

/// [`exp`] of `-x` (`NEG`) or of `x`, the sign folded into the constants: the same `n`, `r`
/// negated and the polynomial's odd coefficients with it, every rounding mirrored, so
/// `exp_signed::<true>(x)` has the bits of `exp(-x)` without the negation.
#[inline(always)]
pub(crate) fn exp_signed<S: Simd, const NEG: bool>(s: S, x: S::V) -> S::V {
    let (sign, lo, hi) = if NEG {
        (-1.0, -88.3, 87.3)
    } else {
        (1.0, -87.3, 88.3)
    };
    let x = s.min(s.max(x, s.splat(lo)), s.splat(hi));
    let n = s.round(s.mul(x, s.splat(sign * core::f32::consts::LOG2_E)));
    let r = s.fma(n, s.splat(sign * -0.693_359_4), x);
    let r = s.fma(n, s.splat(sign * 2.121_944_4e-4), r);
    let mut p = s.splat(sign * 8.297_449e-3);
    for (k, c) in [
        4.191_681e-2,
        1.666_758_5e-1,
        4.999_888_2e-1,
        9.999_997e-1,
        1.000_000_1,
    ]
    .into_iter()
    .enumerate()
    {
        // the coefficient of `r^(4 - k)`
        let odd = k % 2 == 1;
        p = s.fma(p, r, s.splat(if NEG && odd { -c } else { c }));
    }
    s.mul_pow2i(p, n)
}

/// `erf(x)` as the odd rational `x P(x^2) / Q(x^2)` of degrees 13 / 8 on `x` clamped to
/// `[-4, 4]` (outside it `erf` is `+-1` in `f32`); the coefficients of Eigen's and XLA's
/// `f32` erf. Absolute error below 5e-7 (4.2e-7 at most over `[-8, 8]` in an `f32` emulation
/// against `math.erf`), no `exp`: 10 FMAs, two multiplies and one division.
#[inline(always)]
pub fn erf<S: Simd>(s: S, x: S::V) -> S::V {
    let x = s.min(s.max(x, s.splat(-4.0)), s.splat(4.0));
    let x2 = s.mul(x, x);
    let mut p = s.splat(-2.726_142_3e-10);
    for c in [
        2.770_681_4e-8,
        -2.101_024e-6,
        -5.692_506_4e-5,
        -7.349_906_3e-4,
        -2.954_6e-3,
        -1.609_603_3e-2,
    ] {
        p = s.fma(p, x2, s.splat(c));
    }
    let mut q = s.splat(-1.456_607_2e-5);
    for c in [
        -2.133_740_6e-4,
        -1.682_827e-3,
        -7.373_329e-3,
        -1.426_473_9e-2,
    ] {
        q = s.fma(q, x2, s.splat(c));
    }
    s.div(s.mul(x, p), q)
}

/// The standard normal CDF `Phi(x) = (1 + erf(x / sqrt 2)) / 2` through [`erf`] (absolute
/// error below 2.5e-7 from `x = -2.5` up). Below `x = -2.5` the sum `1 + erf` cancels, so a
/// vector with a lane there takes [`phi_lower_tail`] for those lanes, keeping `x Phi(x)`
/// (GELU) within 4e-7 of its value in every range.
#[inline(always)]
pub fn phi<S: Simd>(s: S, x: S::V) -> S::V {
    let e = erf(s, s.mul(x, s.splat(core::f32::consts::FRAC_1_SQRT_2)));
    let central = s.fma(e, s.splat(0.5), s.splat(0.5));
    if s.any_lt(x, s.splat(-2.5)) {
        s.select_nonneg(s.add(x, s.splat(2.5)), central, phi_lower_tail(s, x))
    } else {
        central
    }
}

/// `Phi(x)` for `x` in `[-6, -2.5]` as a degree-11 polynomial in `t = (x + 4.25) / 1.75`
/// (fitted to minimise `|x| |p - Phi|`, so that `x p(x)` stays within 2e-8 of GELU), and 0
/// below `-6`, where `|x Phi(x)| < 6e-9`. Twelve FMAs: no `exp` and no division, as the
/// tail of trained activations is common (a lane below -2.5 in most vectors).
#[inline(always)]
fn phi_lower_tail<S: Simd>(s: S, x: S::V) -> S::V {
    let t = s.fma(x, s.splat(0.571_428_6), s.splat(2.428_571_5));
    let mut p = s.splat(-4.074_333_6e-5);
    for c in [
        -9.656_203_5e-5,
        2.566_213_7e-5,
        3.962_752_5e-4,
        8.725_055e-4,
        1.288_055_3e-3,
        1.435_858_4e-3,
        1.195_994_8e-3,
        7.280_755_7e-4,
        3.103_832e-4,
        8.347_546e-5,
        1.069_037_2e-5,
    ] {
        p = s.fma(p, t, s.splat(c));
    }
    s.select_nonneg(s.add(x, s.splat(6.0)), p, s.splat(0.0))
}

/// `1 + exp(-x)`: the denominator of the sigmoid.
#[inline(always)]
fn one_plus_exp_neg<S: Simd>(s: S, x: S::V) -> S::V {
    s.add(s.splat(1.0), exp_signed::<S, true>(s, x))
}

/// `1 / (1 + exp(-x))`.
#[inline(always)]
pub fn sigmoid<S: Simd>(s: S, x: S::V) -> S::V {
    s.div(s.splat(1.0), one_plus_exp_neg(s, x))
}

/// SiLU `x sigmoid(x)` as `x / (1 + exp(-x))`: the quotient rounded once, no product after it.
#[inline(always)]
pub fn silu<S: Simd>(s: S, x: S::V) -> S::V {
    s.div(x, one_plus_exp_neg(s, x))
}
