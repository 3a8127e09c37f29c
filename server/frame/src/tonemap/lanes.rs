//! The display kernels, written once against [`Lanes`] and compiled for each x86-64 instruction
//! set: [`Sse2`] (4 lanes, every x86-64 CPU), [`Avx2`] (8) and [`Avx512`] (16, AVX-512F).
//! [`InstructionSet::best`] picks one at run time.
//!
//! * [`codes_row`]: display codes of a run of pixels, the served arithmetic of
//!   [`super::Display::codes`] in the same order, lane by lane, so that every instruction set
//!   gives the scalar code bit for bit (no fused multiply-adds).
//! * [`key_sums`]: the auto-exposure key's coverage-weighted sums of `log2` luminance
//!   ([`super::frame_key`]), in f32 lanes summed into f64 every [`KEY_BATCH`] vectors.
//!
//! Every `Lanes` method is `unsafe`: the caller guarantees that the CPU has the instruction set
//! (checked once, by [`InstructionSet::best`]) and that pointers are valid for `N` values. The
//! methods are `#[inline(always)]`-inlined into the kernels, which are compiled with the same
//! target features.

use std::arch::x86_64::*;

use super::{AGX_INSET, AGX_MAX_EV, AGX_MIN_EV, AGX_SIGMOID, LOG2_MANTISSA, LUMINANCE};

/// `N` f32 lanes, their i32 bits, and the operations the kernels need.
pub(super) trait Lanes: Copy {
    /// Lanes per vector (at most [`MAX_LANES`]).
    const N: usize;
    /// `N` f32 values.
    type F: Copy;
    /// `N` i32 values.
    type I: Copy;

    unsafe fn splat(x: f32) -> Self::F;
    unsafe fn load(p: *const f32) -> Self::F;
    unsafe fn store(p: *mut f32, v: Self::F);
    unsafe fn add(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn sub(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn mul(a: Self::F, b: Self::F) -> Self::F;
    unsafe fn div(a: Self::F, b: Self::F) -> Self::F;
    /// `max(a, b)`, `b` where either is NaN (x86's rule, which is `f32::max`'s for a NaN `a`).
    unsafe fn max(a: Self::F, b: Self::F) -> Self::F;
    /// `min(a, b)`, `b` where either is NaN.
    unsafe fn min(a: Self::F, b: Self::F) -> Self::F;
    /// `v` where `lo < hi` (false for NaN), zero elsewhere.
    unsafe fn where_less(lo: Self::F, hi: Self::F, v: Self::F) -> Self::F;
    unsafe fn bits(v: Self::F) -> Self::I;
    unsafe fn from_bits(v: Self::I) -> Self::F;
    unsafe fn splat_i(x: i32) -> Self::I;
    unsafe fn and_i(a: Self::I, b: Self::I) -> Self::I;
    unsafe fn or_i(a: Self::I, b: Self::I) -> Self::I;
    unsafe fn sub_i(a: Self::I, b: Self::I) -> Self::I;
    /// Logical shift right by 23 bits (a float's exponent to the low bits).
    unsafe fn shr_23(a: Self::I) -> Self::I;
    /// Rounds towards zero (as `f32 as i32` for values in range).
    unsafe fn truncate(v: Self::F) -> Self::I;
    unsafe fn to_f32(v: Self::I) -> Self::F;
    unsafe fn store_i(p: *mut i32, v: Self::I);

    /// The red, green and blue lanes of `N` consecutive RGB pixels from `p` (`3 · N` f32).
    #[inline(always)]
    unsafe fn load_rgb(p: *const f32) -> [Self::F; 3] {
        let mut soa = [[0f32; MAX_LANES]; 3];
        for k in 0..Self::N {
            for (c, lane) in soa.iter_mut().enumerate() {
                lane[k] = *p.add(3 * k + c);
            }
        }
        [
            Self::load(soa[0].as_ptr()),
            Self::load(soa[1].as_ptr()),
            Self::load(soa[2].as_ptr()),
        ]
    }
}

/// The widest [`Lanes::N`].
pub(super) const MAX_LANES: usize = 16;

/// Pixels whose table indices [`codes_row`] finds before it looks them up (a multiple of every
/// [`Lanes::N`]): 12 KiB of indices, well within the first-level cache.
const CODES_BLOCK: usize = 1024;

/// Vectors of the key's sums kept in f32 lanes before they are added into f64: up to 1,024
/// pixels a lane-sum, whose rounding (about 1e-7 of the sum) is far below what an exposure shows.
pub(super) const KEY_BATCH: usize = 64;

/// Which instruction set the display kernels run on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum InstructionSet {
    Sse2,
    Avx2,
    Avx512,
}

impl InstructionSet {
    /// The widest this CPU has (detected once).
    pub(super) fn best() -> Self {
        static BEST: std::sync::OnceLock<InstructionSet> = std::sync::OnceLock::new();
        *BEST.get_or_init(|| {
            if std::arch::is_x86_feature_detected!("avx512f") {
                Self::Avx512
            } else if std::arch::is_x86_feature_detected!("avx2") {
                Self::Avx2
            } else {
                Self::Sse2
            }
        })
    }

    /// The best one and every narrower one (the tests run each; the variants are declared
    /// narrowest first).
    #[cfg(test)]
    pub(super) fn supported() -> Vec<Self> {
        [Self::Sse2, Self::Avx2, Self::Avx512]
            .into_iter()
            .filter(|&s| s as u8 <= Self::best() as u8)
            .collect()
    }
}

/// How codes come from exposed radiance: the table and the value that indexes it.
#[derive(Clone, Copy)]
pub(super) enum Curve<'a> {
    /// AgX, then [`super::display_lut`]: the index is the outset value times the last index.
    Filmic(&'a [u8]),
    /// [`super::srgb_lut`]: the index is the exposed value times the last index.
    Clamp(&'a [u8]),
}

/// A run of a frame's pixels.
#[derive(Clone, Copy)]
pub(super) struct Pixels<'a> {
    /// Linear radiance, premultiplied by coverage.
    pub rgb: &'a [[f32; 3]],
    /// Coverage, at least as many.
    pub alpha: &'a [f32],
    /// Whether codes are of the straight colour (`rgb / alpha`, zero where `alpha` is not
    /// positive) rather than of `rgb`.
    pub straight: bool,
}

/// The display codes of the first of `pixels`, their radiance scaled by `scale`, into `out` at
/// `channels` bytes a pixel (the first three written). Returns the pixels done, a multiple of the
/// instruction set's lanes; the caller does the rest.
pub(super) fn codes_row(
    set: InstructionSet,
    curve: Curve,
    scale: f32,
    pixels: Pixels,
    out: &mut [u8],
    channels: usize,
) -> usize {
    let Pixels { rgb, alpha, .. } = pixels;
    assert!(alpha.len() >= rgb.len() && out.len() >= rgb.len() * channels && channels >= 3);
    // SAFETY: the lengths are checked above; the instruction set is one the CPU has
    // (`InstructionSet::best`).
    unsafe {
        match set {
            InstructionSet::Sse2 => codes_sse2(curve, scale, pixels, out, channels),
            InstructionSet::Avx2 => codes_avx2(curve, scale, pixels, out, channels),
            InstructionSet::Avx512 => codes_avx512(curve, scale, pixels, out, channels),
        }
    }
}

unsafe fn codes_sse2(
    curve: Curve,
    scale: f32,
    pixels: Pixels,
    out: &mut [u8],
    channels: usize,
) -> usize {
    codes::<Sse2>(curve, scale, pixels, out, channels)
}

#[target_feature(enable = "avx2")]
unsafe fn codes_avx2(
    curve: Curve,
    scale: f32,
    pixels: Pixels,
    out: &mut [u8],
    channels: usize,
) -> usize {
    codes::<Avx2>(curve, scale, pixels, out, channels)
}

#[target_feature(enable = "avx512f,avx2")]
unsafe fn codes_avx512(
    curve: Curve,
    scale: f32,
    pixels: Pixels,
    out: &mut [u8],
    channels: usize,
) -> usize {
    codes::<Avx512>(curve, scale, pixels, out, channels)
}

/// [`codes_row`] on `L`.
#[inline(always)]
unsafe fn codes<L: Lanes>(
    curve: Curve,
    scale: f32,
    pixels: Pixels,
    out: &mut [u8],
    channels: usize,
) -> usize {
    let Pixels {
        rgb,
        alpha,
        straight,
    } = pixels;
    let n = L::N;
    let runs = rgb.len() / n;
    let (lut, last, step) = match curve {
        Curve::Filmic(lut) => {
            let last = (lut.len() - 1) as f32;
            (lut, last, last)
        }
        // The clamp curve's index is the exposed value times the last index, rounded: the scale
        // is folded into the step, as the scalar code does.
        Curve::Clamp(lut) => {
            let last = (lut.len() - 1) as f32;
            (lut, last, scale * last)
        }
    };
    let outset = super::agx_outset();
    // In blocks of runs: first every run's table indices (vector code only, so that the
    // out-of-order core overlaps the runs' long dependency chains), then the lookups, one lane at
    // a time (gathers measured no faster on Zen 5).
    let mut indices = [[0i32; CODES_BLOCK]; 3];
    let runs_a_block = CODES_BLOCK / n;
    for first in (0..runs).step_by(runs_a_block) {
        let block = runs_a_block.min(runs - first);
        for r in 0..block {
            let run = first + r;
            // No closures here: they would not inherit the caller's target features.
            let mut v = L::load_rgb(rgb.as_ptr().add(run * n).cast());
            if straight {
                let a = L::load(alpha.as_ptr().add(run * n));
                let zero = L::splat(0.0);
                for x in &mut v {
                    *x = L::where_less(zero, a, L::div(*x, a));
                }
            }
            if let Curve::Filmic(_) = curve {
                let k = L::splat(scale);
                for x in &mut v {
                    *x = L::mul(*x, k);
                }
                let mut inset = matrix::<L>(&AGX_INSET, &v);
                for x in &mut inset {
                    *x = agx_sigmoid::<L>(*x);
                }
                v = matrix::<L>(&outset, &inset);
            }
            // The table index, rounded and clamped to the table.
            for (c, plane) in indices.iter_mut().enumerate() {
                let x = L::add(L::mul(v[c], L::splat(step)), L::splat(0.5));
                let x = L::min(L::max(x, L::splat(0.0)), L::splat(last));
                L::store_i(plane.as_mut_ptr().add(r * n), L::truncate(x));
            }
        }
        let out = out.as_mut_ptr().add(first * n * channels);
        for k in 0..block * n {
            for (c, plane) in indices.iter().enumerate() {
                // In range: the index is clamped to the table's last entry.
                *out.add(k * channels + c) = *lut.get_unchecked(plane[k] as usize);
            }
        }
    }
    runs * n
}

/// `m · v` for rows `m`, summed left to right as [`super::mul`] does.
#[inline(always)]
unsafe fn matrix<L: Lanes>(m: &[[f32; 3]; 3], v: &[L::F; 3]) -> [L::F; 3] {
    [dot::<L>(&m[0], v), dot::<L>(&m[1], v), dot::<L>(&m[2], v)]
}

/// `w · v`, summed left to right.
#[inline(always)]
unsafe fn dot<L: Lanes>(w: &[f32; 3], v: &[L::F; 3]) -> L::F {
    L::add(
        L::add(L::mul(L::splat(w[0]), v[0]), L::mul(L::splat(w[1]), v[1])),
        L::mul(L::splat(w[2]), v[2]),
    )
}

/// The sum of `v`'s lanes, in f64.
#[inline(always)]
unsafe fn lane_sum<L: Lanes>(v: L::F) -> f64 {
    let mut lanes = [0f32; MAX_LANES];
    L::store(lanes.as_mut_ptr(), v);
    let mut sum = 0f64;
    for &x in &lanes[..L::N] {
        sum += x as f64;
    }
    sum
}

/// [`super::log2_polynomial`] of positive normal values.
#[inline(always)]
unsafe fn log2<L: Lanes>(x: L::F) -> L::F {
    let bits = L::bits(x);
    let exponent = L::sub_i(L::and_i(L::shr_23(bits), L::splat_i(0xff)), L::splat_i(127));
    let mantissa = L::or_i(
        L::and_i(bits, L::splat_i(0x7f_ffff)),
        L::splat_i(0x3f80_0000),
    );
    let t = L::sub(L::from_bits(mantissa), L::splat(1.0));
    let c = LOG2_MANTISSA;
    let mut p = L::splat(c[5]);
    for &c in c[..5].iter().rev() {
        p = L::add(L::mul(p, t), L::splat(c));
    }
    L::add(L::to_f32(exponent), L::mul(p, t))
}

/// [`super::agx_sigmoid_served`] lane by lane.
#[inline(always)]
unsafe fn agx_sigmoid<L: Lanes>(x: L::F) -> L::F {
    let x = L::max(x, L::splat(1e-10));
    let t = L::mul(
        L::sub(log2::<L>(x), L::splat(AGX_MIN_EV)),
        L::splat(1.0 / (AGX_MAX_EV - AGX_MIN_EV)),
    );
    let t = L::min(L::max(t, L::splat(0.0)), L::splat(1.0));
    let s = AGX_SIGMOID;
    let mut p = L::splat(s[0]);
    for &c in &s[1..] {
        p = L::add(L::mul(p, t), L::splat(c));
    }
    p
}

/// The key's sums over the first pixels of `rgb` and `alpha` (premultiplied radiance and
/// coverage): `(Σ a, Σ a · log2(Y / a))` over the pixels with `a > 0` and a finite `Y > 0`, and
/// the pixels done (a multiple of the lanes; the caller sums the rest).
pub(super) fn key_sums(set: InstructionSet, rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64, usize) {
    assert!(alpha.len() >= rgb.len());
    // SAFETY: as `codes_row`.
    unsafe {
        match set {
            InstructionSet::Sse2 => key_sse2(rgb, alpha),
            InstructionSet::Avx2 => key_avx2(rgb, alpha),
            InstructionSet::Avx512 => key_avx512(rgb, alpha),
        }
    }
}

unsafe fn key_sse2(rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64, usize) {
    key::<Sse2>(rgb, alpha)
}

#[target_feature(enable = "avx2")]
unsafe fn key_avx2(rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64, usize) {
    key::<Avx2>(rgb, alpha)
}

#[target_feature(enable = "avx512f,avx2")]
unsafe fn key_avx512(rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64, usize) {
    key::<Avx512>(rgb, alpha)
}

/// [`key_sums`] on `L`.
#[inline(always)]
unsafe fn key<L: Lanes>(rgb: &[[f32; 3]], alpha: &[f32]) -> (f64, f64, usize) {
    let n = L::N;
    let runs = rgb.len() / n;
    let (mut weight, mut sum) = (0f64, 0f64);
    let zero = L::splat(0.0);
    let infinity = L::splat(f32::INFINITY);
    let mut batch = 0;
    let (mut w_acc, mut s_acc) = (zero, zero);
    for run in 0..runs {
        let v = L::load_rgb(rgb.as_ptr().add(run * n).cast());
        let a = L::load(alpha.as_ptr().add(run * n));
        let y = dot::<L>(&LUMINANCE, &v);
        // Coverage where a > 0 and 0 < Y < ∞ (NaN fails both), zero elsewhere.
        let w = L::where_less(
            zero,
            a,
            L::where_less(zero, y, L::where_less(y, infinity, a)),
        );
        // A NaN ratio is MIN_POSITIVE by the max's rule, and the logarithm of any bits is
        // finite, so where the weight is zero the term is zero.
        let ratio = L::max(L::div(y, a), L::splat(f32::MIN_POSITIVE));
        let term = L::mul(w, log2::<L>(ratio));
        w_acc = L::add(w_acc, w);
        s_acc = L::add(s_acc, term);
        batch += 1;
        if batch == KEY_BATCH {
            weight += lane_sum::<L>(w_acc);
            sum += lane_sum::<L>(s_acc);
            (w_acc, s_acc, batch) = (zero, zero, 0);
        }
    }
    weight += lane_sum::<L>(w_acc);
    sum += lane_sum::<L>(s_acc);
    (weight, sum, runs * n)
}

/// Four lanes of SSE2.
#[derive(Clone, Copy)]
pub(super) struct Sse2;

/// Eight lanes of AVX2.
#[derive(Clone, Copy)]
pub(super) struct Avx2;

/// Sixteen lanes of AVX-512F.
#[derive(Clone, Copy)]
pub(super) struct Avx512;

impl Lanes for Sse2 {
    const N: usize = 4;
    type F = __m128;
    type I = __m128i;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m128 {
        _mm_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m128 {
        _mm_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m128) {
        _mm_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m128, b: __m128) -> __m128 {
        _mm_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m128, b: __m128) -> __m128 {
        _mm_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m128, b: __m128) -> __m128 {
        _mm_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m128, b: __m128) -> __m128 {
        _mm_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: __m128, b: __m128) -> __m128 {
        _mm_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn min(a: __m128, b: __m128) -> __m128 {
        _mm_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn where_less(lo: __m128, hi: __m128, v: __m128) -> __m128 {
        _mm_and_ps(_mm_cmplt_ps(lo, hi), v)
    }
    #[inline(always)]
    unsafe fn bits(v: __m128) -> __m128i {
        _mm_castps_si128(v)
    }
    #[inline(always)]
    unsafe fn from_bits(v: __m128i) -> __m128 {
        _mm_castsi128_ps(v)
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> __m128i {
        _mm_set1_epi32(x)
    }
    #[inline(always)]
    unsafe fn and_i(a: __m128i, b: __m128i) -> __m128i {
        _mm_and_si128(a, b)
    }
    #[inline(always)]
    unsafe fn or_i(a: __m128i, b: __m128i) -> __m128i {
        _mm_or_si128(a, b)
    }
    #[inline(always)]
    unsafe fn sub_i(a: __m128i, b: __m128i) -> __m128i {
        _mm_sub_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn shr_23(a: __m128i) -> __m128i {
        _mm_srli_epi32::<23>(a)
    }
    #[inline(always)]
    unsafe fn truncate(v: __m128) -> __m128i {
        _mm_cvttps_epi32(v)
    }
    #[inline(always)]
    unsafe fn to_f32(v: __m128i) -> __m128 {
        _mm_cvtepi32_ps(v)
    }
    #[inline(always)]
    unsafe fn store_i(p: *mut i32, v: __m128i) {
        _mm_storeu_si128(p.cast(), v)
    }
}

impl Lanes for Avx2 {
    const N: usize = 8;
    type F = __m256;
    type I = __m256i;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m256 {
        _mm256_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m256 {
        _mm256_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m256) {
        _mm256_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m256, b: __m256) -> __m256 {
        _mm256_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m256, b: __m256) -> __m256 {
        _mm256_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m256, b: __m256) -> __m256 {
        _mm256_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m256, b: __m256) -> __m256 {
        _mm256_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: __m256, b: __m256) -> __m256 {
        _mm256_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn min(a: __m256, b: __m256) -> __m256 {
        _mm256_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn where_less(lo: __m256, hi: __m256, v: __m256) -> __m256 {
        _mm256_and_ps(_mm256_cmp_ps::<_CMP_LT_OQ>(lo, hi), v)
    }
    #[inline(always)]
    unsafe fn bits(v: __m256) -> __m256i {
        _mm256_castps_si256(v)
    }
    #[inline(always)]
    unsafe fn from_bits(v: __m256i) -> __m256 {
        _mm256_castsi256_ps(v)
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> __m256i {
        _mm256_set1_epi32(x)
    }
    #[inline(always)]
    unsafe fn and_i(a: __m256i, b: __m256i) -> __m256i {
        _mm256_and_si256(a, b)
    }
    #[inline(always)]
    unsafe fn or_i(a: __m256i, b: __m256i) -> __m256i {
        _mm256_or_si256(a, b)
    }
    #[inline(always)]
    unsafe fn sub_i(a: __m256i, b: __m256i) -> __m256i {
        _mm256_sub_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn shr_23(a: __m256i) -> __m256i {
        _mm256_srli_epi32::<23>(a)
    }
    #[inline(always)]
    unsafe fn truncate(v: __m256) -> __m256i {
        _mm256_cvttps_epi32(v)
    }
    #[inline(always)]
    unsafe fn to_f32(v: __m256i) -> __m256 {
        _mm256_cvtepi32_ps(v)
    }
    #[inline(always)]
    unsafe fn store_i(p: *mut i32, v: __m256i) {
        _mm256_storeu_si256(p.cast(), v)
    }
}

impl Lanes for Avx512 {
    const N: usize = 16;
    type F = __m512;
    type I = __m512i;

    #[inline(always)]
    unsafe fn splat(x: f32) -> __m512 {
        _mm512_set1_ps(x)
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> __m512 {
        _mm512_loadu_ps(p)
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: __m512) {
        _mm512_storeu_ps(p, v)
    }
    #[inline(always)]
    unsafe fn add(a: __m512, b: __m512) -> __m512 {
        _mm512_add_ps(a, b)
    }
    #[inline(always)]
    unsafe fn sub(a: __m512, b: __m512) -> __m512 {
        _mm512_sub_ps(a, b)
    }
    #[inline(always)]
    unsafe fn mul(a: __m512, b: __m512) -> __m512 {
        _mm512_mul_ps(a, b)
    }
    #[inline(always)]
    unsafe fn div(a: __m512, b: __m512) -> __m512 {
        _mm512_div_ps(a, b)
    }
    #[inline(always)]
    unsafe fn max(a: __m512, b: __m512) -> __m512 {
        _mm512_max_ps(a, b)
    }
    #[inline(always)]
    unsafe fn min(a: __m512, b: __m512) -> __m512 {
        _mm512_min_ps(a, b)
    }
    #[inline(always)]
    unsafe fn where_less(lo: __m512, hi: __m512, v: __m512) -> __m512 {
        _mm512_maskz_mov_ps(_mm512_cmp_ps_mask::<_CMP_LT_OQ>(lo, hi), v)
    }
    #[inline(always)]
    unsafe fn bits(v: __m512) -> __m512i {
        _mm512_castps_si512(v)
    }
    #[inline(always)]
    unsafe fn from_bits(v: __m512i) -> __m512 {
        _mm512_castsi512_ps(v)
    }
    #[inline(always)]
    unsafe fn splat_i(x: i32) -> __m512i {
        _mm512_set1_epi32(x)
    }
    #[inline(always)]
    unsafe fn and_i(a: __m512i, b: __m512i) -> __m512i {
        _mm512_and_si512(a, b)
    }
    #[inline(always)]
    unsafe fn or_i(a: __m512i, b: __m512i) -> __m512i {
        _mm512_or_si512(a, b)
    }
    #[inline(always)]
    unsafe fn sub_i(a: __m512i, b: __m512i) -> __m512i {
        _mm512_sub_epi32(a, b)
    }
    #[inline(always)]
    unsafe fn shr_23(a: __m512i) -> __m512i {
        _mm512_srli_epi32::<23>(a)
    }
    #[inline(always)]
    unsafe fn truncate(v: __m512) -> __m512i {
        _mm512_cvttps_epi32(v)
    }
    #[inline(always)]
    unsafe fn to_f32(v: __m512i) -> __m512 {
        _mm512_cvtepi32_ps(v)
    }
    #[inline(always)]
    unsafe fn store_i(p: *mut i32, v: __m512i) {
        _mm512_storeu_si512(p.cast(), v)
    }
    #[inline(always)]
    unsafe fn load_rgb(p: *const f32) -> [__m512; 3] {
        let (a, b, c) = (
            _mm512_loadu_ps(p),
            _mm512_loadu_ps(p.add(16)),
            _mm512_loadu_ps(p.add(32)),
        );
        // Channel `ch` of pixel k is float 3k + ch of the 48: from a and b where that is below
        // 32, then from c (indices 16 and up of the second permute) for the rest.
        let channel = |ch: i32| {
            let first: [i32; 16] = std::array::from_fn(|k| (3 * k as i32 + ch) & 31);
            let second: [i32; 16] = std::array::from_fn(|k| match 3 * k as i32 + ch {
                i if i < 32 => k as i32,
                i => 16 + i - 32,
            });
            (first, second)
        };
        let mut out = [a; 3];
        for (ch, o) in out.iter_mut().enumerate() {
            let (first, second) = channel(ch as i32);
            let ab = _mm512_permutex2var_ps(a, _mm512_loadu_si512(first.as_ptr().cast()), b);
            *o = _mm512_permutex2var_ps(ab, _mm512_loadu_si512(second.as_ptr().cast()), c);
        }
        out
    }
}
