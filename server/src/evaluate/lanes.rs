//! The vector instructions the CPU kernel is written against, one implementation per instruction
//! set: [`Portable`] (one lane, plain Rust the compiler may vectorize), and on x86-64 [`Avx2`]
//! (8 lanes, AVX2 and FMA) and [`Avx512`] (16 lanes, AVX-512F). The kernel is generic over
//! [`Lanes`]; [`super::InstructionSet`] picks an implementation at run time.
//!
//! Every method is `unsafe`: the caller guarantees that the CPU supports the implementation's
//! instruction set (checked once, by [`super::InstructionSet::supported`]) and that pointers are
//! valid for the lanes they touch. The methods are `#[inline(always)]`-inlined into kernels compiled
//! with the same target features.

/// `N` f32 lanes and the operations on them.
pub trait Lanes: Copy {
    /// Lanes per vector.
    const N: usize;
    /// Columns that cover a whole block summed in one pass over the accumulators, 4 or 8: as many
    /// as the vector registers hold beside the accumulators (three lighting splats per column).
    const FULL_COLUMNS: usize;
    /// `N` f32 values.
    type F: Copy;
    /// Which of the `N` lanes a partial operation touches.
    type Mask: Copy;

    /// Every lane `x`.
    unsafe fn splat(x: f32) -> Self::F;
    /// `N` consecutive f32 from `p`.
    unsafe fn load(p: *const f32) -> Self::F;
    /// Writes `N` consecutive f32 to `p`.
    unsafe fn store(p: *mut f32, v: Self::F);
    /// `N` consecutive i16 from `p`, as f32.
    unsafe fn load_i16(p: *const i16) -> Self::F;
    /// `a · b + c`, fused where the instruction set has it.
    unsafe fn mul_add(a: Self::F, b: Self::F, c: Self::F) -> Self::F;
    /// Lanes `j` with `lo ≤ j < hi` (either bound may lie outside `0..N`).
    unsafe fn range(lo: isize, hi: isize) -> Self::Mask;
    /// `v` in the masked lanes, zero in the others.
    unsafe fn select(m: Self::Mask, v: Self::F) -> Self::F;
    /// `v`'s first lanes, in order, moved to the lanes whose bit is set in `bits` (bit `j`: lane
    /// `j`, below `2^N`); the other lanes zero.
    unsafe fn expand(bits: u32, v: Self::F) -> Self::F;
}

/// A stored transport value (f32, or an i16 code), loaded `N` at a time.
pub trait StoredValue: Copy + Into<f32> {
    /// `L::N` consecutive values from `p`, as f32.
    unsafe fn load<L: Lanes>(p: *const Self) -> L::F;
}

impl StoredValue for f32 {
    #[inline(always)]
    unsafe fn load<L: Lanes>(p: *const f32) -> L::F {
        L::load(p)
    }
}

impl StoredValue for i16 {
    #[inline(always)]
    unsafe fn load<L: Lanes>(p: *const i16) -> L::F {
        L::load_i16(p)
    }
}

/// One lane of plain Rust: with it the kernel is the reference loop, for any CPU.
#[derive(Clone, Copy, Debug)]
pub struct Portable;

impl Lanes for Portable {
    const N: usize = 1;
    const FULL_COLUMNS: usize = 4;
    type F = f32;
    type Mask = bool;

    #[inline(always)]
    unsafe fn splat(x: f32) -> f32 {
        x
    }
    #[inline(always)]
    unsafe fn load(p: *const f32) -> f32 {
        *p
    }
    #[inline(always)]
    unsafe fn store(p: *mut f32, v: f32) {
        *p = v
    }
    #[inline(always)]
    unsafe fn load_i16(p: *const i16) -> f32 {
        *p as f32
    }
    #[inline(always)]
    unsafe fn mul_add(a: f32, b: f32, c: f32) -> f32 {
        a * b + c
    }
    #[inline(always)]
    unsafe fn range(lo: isize, hi: isize) -> bool {
        lo <= 0 && 0 < hi
    }
    #[inline(always)]
    unsafe fn select(m: bool, v: f32) -> f32 {
        if m {
            v
        } else {
            0.0
        }
    }
    #[inline(always)]
    unsafe fn expand(bits: u32, v: f32) -> f32 {
        Self::select(bits & 1 != 0, v)
    }
}

#[cfg(target_arch = "x86_64")]
pub use x86::{Avx2, Avx512};

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::Lanes;
    use std::arch::x86_64::*;

    /// Eight lanes: AVX2 and FMA (`vfmadd231ps`).
    #[derive(Clone, Copy, Debug)]
    pub struct Avx2;

    impl Lanes for Avx2 {
        const N: usize = 8;
        // Sixteen ymm registers: eight columns' splats would spill.
        const FULL_COLUMNS: usize = 4;
        type F = __m256;
        type Mask = __m256i;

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
        unsafe fn load_i16(p: *const i16) -> __m256 {
            _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm_loadu_si128(p as *const __m128i)))
        }
        #[inline(always)]
        unsafe fn mul_add(a: __m256, b: __m256, c: __m256) -> __m256 {
            _mm256_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn range(lo: isize, hi: isize) -> __m256i {
            let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
            let (lo, hi) = (lo.clamp(-1, 8) as i32, hi.clamp(0, 8) as i32);
            _mm256_and_si256(
                _mm256_cmpgt_epi32(lanes, _mm256_set1_epi32(lo - 1)),
                _mm256_cmpgt_epi32(_mm256_set1_epi32(hi), lanes),
            )
        }
        #[inline(always)]
        unsafe fn select(m: __m256i, v: __m256) -> __m256 {
            _mm256_and_ps(v, _mm256_castsi256_ps(m))
        }
        #[inline(always)]
        unsafe fn expand(bits: u32, v: __m256) -> __m256 {
            // AVX2 has no expand: permute by the table's source lanes (`vpermps` reads an index's
            // low three bits only), then zero the lanes whose entry has its sign bit set.
            let from = _mm256_loadu_si256(EXPAND_SOURCE[bits as usize].as_ptr() as *const __m256i);
            let unset = _mm256_castsi256_ps(_mm256_srai_epi32::<31>(from));
            _mm256_andnot_ps(unset, _mm256_permutevar8x32_ps(v, from))
        }
    }

    /// For each 8-bit mask, each lane's entry in [`Avx2::expand`]: its source lane (the number of
    /// set bits below it) where its bit is set, and `i32::MIN` (sign bit set, source lane 0) where
    /// it is not.
    static EXPAND_SOURCE: [[i32; 8]; 256] = {
        let mut table = [[0i32; 8]; 256];
        let mut m = 0;
        while m < 256 {
            let mut lane = 0;
            while lane < 8 {
                table[m][lane] = if m & (1 << lane) != 0 {
                    (m & ((1 << lane) - 1)).count_ones() as i32
                } else {
                    i32::MIN
                };
                lane += 1;
            }
            m += 1;
        }
        table
    };

    /// Sixteen lanes: AVX-512F (`vfmadd231ps` on zmm registers, mask registers for partial lanes,
    /// `vexpandps`).
    #[derive(Clone, Copy, Debug)]
    pub struct Avx512;

    impl Lanes for Avx512 {
        const N: usize = 16;
        // Thirty-two zmm registers: 24 splats, 3 accumulators and the loaded values.
        const FULL_COLUMNS: usize = 8;
        type F = __m512;
        type Mask = __mmask16;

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
        unsafe fn load_i16(p: *const i16) -> __m512 {
            _mm512_cvtepi32_ps(_mm512_cvtepi16_epi32(_mm256_loadu_si256(
                p as *const __m256i,
            )))
        }
        #[inline(always)]
        unsafe fn mul_add(a: __m512, b: __m512, c: __m512) -> __m512 {
            _mm512_fmadd_ps(a, b, c)
        }
        #[inline(always)]
        unsafe fn range(lo: isize, hi: isize) -> __mmask16 {
            let below = |n: isize| (1u32 << n.clamp(0, 16)) - 1;
            (below(hi) & !below(lo)) as __mmask16
        }
        #[inline(always)]
        unsafe fn select(m: __mmask16, v: __m512) -> __m512 {
            _mm512_maskz_mov_ps(m, v)
        }
        #[inline(always)]
        unsafe fn expand(bits: u32, v: __m512) -> __m512 {
            _mm512_maskz_expand_ps(bits as __mmask16, v)
        }
    }
}
