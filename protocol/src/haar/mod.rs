//! The orthonormal 2D non-standard Haar basis on each cubemap face, and its coefficient index.
//!
//! # Transform
//! One level of the non-standard decomposition maps each 2×2 block of a `2m × 2m` image,
//!
//! ```text
//!   p00 p10        (p_xy: x = column, y = row, rows top to bottom)
//!   p01 p11
//! ```
//!
//! to one scaling value and three wavelet coefficients,
//!
//! ```text
//!   scaling    = (p00 + p10 + p01 + p11) / 2
//!   horizontal = (p00 − p10 + p01 − p11) / 2   (varies along x: left minus right)
//!   vertical   = (p00 + p10 − p01 − p11) / 2   (varies along y: top minus bottom)
//!   diagonal   = (p00 − p10 − p01 + p11) / 2
//! ```
//!
//! and recurses on the `m × m` image of scaling values until one value is left. The 4×4 matrix is
//! orthogonal, so the transform is orthonormal with respect to the plain texel sum: Parseval holds,
//! `Σ_texel x_t y_t = Σ_i x̂_i ŷ_i`. The basis function of a wavelet of level `l` (`0` coarsest) is
//! `±2^l / N` on its support of `(N/2^l)²` texels; the face's scaling function is `1/N` on the face.
//!
//! # Coefficient index (`u32`)
//! `index = face · N² + local`, with `local` within the face:
//!
//! * `local = 0`: the face's scaling function;
//! * `local = 4^l + 3 · (y · 2^l + x) + k` for the wavelet of level `l` (`0 ≤ l < log2 N`) at position
//!   `(x, y)` (`0 ≤ x, y < 2^l`, column and row of its support block) of kind `k` (0 horizontal,
//!   1 vertical, 2 diagonal).
//!
//! Level `l` occupies the locals `4^l .. 4^(l+1)`, so indices are dense: `0 .. 6 N²`.

pub mod triple;

use crate::cubemap::{CubeFace, CubemapLayout};

/// Which of the three 2D Haar wavelets (or the scaling function).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum HaarKind {
    /// The face's constant scaling function.
    Scaling,
    /// Left minus right.
    Horizontal,
    /// Top minus bottom.
    Vertical,
    /// Checkerboard.
    Diagonal,
}

/// A decoded coefficient index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct BasisFunction {
    /// Face the function lives on.
    pub face: CubeFace,
    /// Scaling or wavelet kind.
    pub kind: HaarKind,
    /// Level, 0 coarsest (`0` also for the scaling function).
    pub level: u32,
    /// Column of the support block at this level.
    pub x: u32,
    /// Row of the support block at this level.
    pub y: u32,
}

impl BasisFunction {
    /// Decodes `index` for a cubemap `layout`; `None` when out of range.
    pub fn from_index(layout: CubemapLayout, index: u32) -> Option<Self> {
        let per_face = layout.face_texels() as u32;
        if index as usize >= layout.texel_count() {
            return None;
        }
        let face = CubeFace::from_index((index / per_face) as usize);
        let local = index % per_face;
        if local == 0 {
            return Some(Self {
                face,
                kind: HaarKind::Scaling,
                level: 0,
                x: 0,
                y: 0,
            });
        }
        let level = (31 - local.leading_zeros()) / 2; // floor(log4(local))
        let rem = local - (1 << (2 * level));
        let pos = rem / 3;
        let kind =
            [HaarKind::Horizontal, HaarKind::Vertical, HaarKind::Diagonal][(rem % 3) as usize];
        let side = 1 << level;
        Some(Self {
            face,
            kind,
            level,
            x: pos % side,
            y: pos / side,
        })
    }

    /// The coefficient index of this function in `layout`.
    pub fn index(self, layout: CubemapLayout) -> u32 {
        let base = self.face as u32 * layout.face_texels() as u32;
        let k = match self.kind {
            HaarKind::Scaling => return base,
            HaarKind::Horizontal => 0,
            HaarKind::Vertical => 1,
            HaarKind::Diagonal => 2,
        };
        base + (1 << (2 * self.level)) + 3 * ((self.y << self.level) + self.x) + k
    }

    /// Fraction of its face covered by the function's support: `1` for the scaling function,
    /// `4^−l` for a wavelet of level `l`. This is the weight of area-weighted selection.
    pub fn support_fraction(self) -> f32 {
        match self.kind {
            HaarKind::Scaling => 1.0,
            _ => 1.0 / (1u64 << (2 * self.level)) as f32,
        }
    }
}

/// Support fractions ([`BasisFunction::support_fraction`]) of every index of a layout, in index order.
pub fn support_fractions(layout: CubemapLayout) -> Vec<f32> {
    (0..layout.texel_count() as u32)
        .map(|i| {
            BasisFunction::from_index(layout, i)
                .unwrap()
                .support_fraction()
        })
        .collect()
}

/// A sample type the transform works on: `f32`, `f64`, or an RGB triple.
pub trait HaarSample: Copy + Default {
    /// `(a + b + c + d) / 2` and friends, in one place for every sample type.
    fn combine(a: Self, b: Self, c: Self, d: Self, sb: f32, sc: f32, sd: f32) -> Self;
}

impl HaarSample for f32 {
    #[inline]
    fn combine(a: f32, b: f32, c: f32, d: f32, sb: f32, sc: f32, sd: f32) -> f32 {
        0.5 * (a + sb * b + sc * c + sd * d)
    }
}

impl HaarSample for f64 {
    #[inline]
    fn combine(a: f64, b: f64, c: f64, d: f64, sb: f32, sc: f32, sd: f32) -> f64 {
        0.5 * (a + sb as f64 * b + sc as f64 * c + sd as f64 * d)
    }
}

impl HaarSample for [f32; 3] {
    #[inline]
    fn combine(a: Self, b: Self, c: Self, d: Self, sb: f32, sc: f32, sd: f32) -> Self {
        // Written out, not `array::from_fn`: a crate that calls the transform from several codegen
        // units without LTO kept the closure as a call per channel (2026-12-20).
        [
            f32::combine(a[0], b[0], c[0], d[0], sb, sc, sd),
            f32::combine(a[1], b[1], c[1], d[1], sb, sc, sd),
            f32::combine(a[2], b[2], c[2], d[2], sb, sc, sd),
        ]
    }
}

impl HaarSample for [f32; 4] {
    /// Four lanes (RGB and a spare one) in one vector operation.
    #[inline]
    fn combine(a: Self, b: Self, c: Self, d: Self, sb: f32, sc: f32, sd: f32) -> Self {
        [
            f32::combine(a[0], b[0], c[0], d[0], sb, sc, sd),
            f32::combine(a[1], b[1], c[1], d[1], sb, sc, sd),
            f32::combine(a[2], b[2], c[2], d[2], sb, sc, sd),
            f32::combine(a[3], b[3], c[3], d[3], sb, sc, sd),
        ]
    }
}

/// Signs (b, c, d) of the four outputs of one 2×2 step: scaling, horizontal, vertical, diagonal.
const STEP_SIGNS: [(f32, f32, f32); 4] = [
    (1.0, 1.0, 1.0),
    (-1.0, 1.0, -1.0),
    (1.0, -1.0, -1.0),
    (-1.0, -1.0, 1.0),
];

/// Forward transform of one face: `texels` (N×N, row-major, rows top to bottom) to `coeffs` in local
/// index order. `scratch` must hold N² samples.
///
/// No level copies its input: the first reads `texels`, and the scaling images of later levels
/// alternate between the two halves of `scratch`. (A 16 KiB `copy_from_slice` between buffers whose
/// addresses differ by a few bytes modulo 4 KiB ran at 2 GB/s on an AMD EPYC through glibc's
/// `rep movsb`, eight times the transform's own arithmetic, 2026-12-20.)
///
/// Always inlined, as are [`inverse_face`] and the levels: a caller compiled for a wider
/// instruction set than the build's (the triple mode's products, for AVX2) then runs the
/// transform in it.
#[inline(always)]
pub fn forward_face<T: HaarSample>(n: usize, texels: &[T], coeffs: &mut [T], scratch: &mut [T]) {
    assert!(n.is_power_of_two() && texels.len() == n * n && coeffs.len() == n * n);
    assert!(scratch.len() >= n * n);
    if n == 1 {
        coeffs[0] = texels[0];
        return;
    }
    let (mut even, mut odd) = scratch[..n * n / 2].split_at_mut(n * n / 4);
    forward_level(n, texels, coeffs, even);
    let mut size = n / 2;
    while size > 1 {
        forward_level(size, even, coeffs, odd);
        std::mem::swap(&mut even, &mut odd);
        size /= 2;
    }
    coeffs[0] = even[0];
}

/// One level of the forward transform: the `size × size` scaling image `image` (row-major) to the
/// level's wavelet coefficients in `coeffs` and the next level's `size/2 × size/2` image in `next`.
#[inline(always)]
fn forward_level<T: HaarSample>(size: usize, image: &[T], coeffs: &mut [T], next: &mut [T]) {
    let half = size / 2;
    let level_base = half * half; // 4^l with 2^l = half
    for y in 0..half {
        for x in 0..half {
            let p00 = image[(2 * y) * size + 2 * x];
            let p10 = image[(2 * y) * size + 2 * x + 1];
            let p01 = image[(2 * y + 1) * size + 2 * x];
            let p11 = image[(2 * y + 1) * size + 2 * x + 1];
            let out = level_base + 3 * (y * half + x);
            for (k, &(sb, sc, sd)) in STEP_SIGNS[1..].iter().enumerate() {
                coeffs[out + k] = T::combine(p00, p10, p01, p11, sb, sc, sd);
            }
            let (sb, sc, sd) = STEP_SIGNS[0];
            next[y * half + x] = T::combine(p00, p10, p01, p11, sb, sc, sd);
        }
    }
}

/// Inverse transform of one face: `coeffs` in local index order to `texels` (N×N, row-major).
/// `scratch` must hold N² samples.
///
/// The scaling images grow level by level in `texels` and `scratch` by turns, so that the last
/// level lands in `texels` and none is copied (see [`forward_face`]).
#[inline(always)]
pub fn inverse_face<T: HaarSample>(n: usize, coeffs: &[T], texels: &mut [T], scratch: &mut [T]) {
    assert!(n.is_power_of_two() && texels.len() == n * n && coeffs.len() == n * n);
    assert!(scratch.len() >= n * n);
    let levels = n.trailing_zeros();
    // The image before level `l` lives in `texels` when `levels − l` is even.
    let in_texels = |l: u32| (levels - l).is_multiple_of(2);
    if in_texels(0) {
        texels[0] = coeffs[0];
    } else {
        scratch[0] = coeffs[0];
    }
    let mut size = 1;
    for l in 0..levels {
        let (image, next): (&[T], &mut [T]) = if in_texels(l) {
            (&*texels, &mut *scratch)
        } else {
            (&*scratch, &mut *texels)
        };
        inverse_level(size, coeffs, image, next);
        size *= 2;
    }
}

/// One level of the inverse transform: the `size × size` scaling image `image` and the level's
/// wavelet coefficients in `coeffs` to the `2·size × 2·size` image in `next`.
#[inline(always)]
fn inverse_level<T: HaarSample>(size: usize, coeffs: &[T], image: &[T], next: &mut [T]) {
    let level_base = size * size;
    let wide = 2 * size;
    for y in 0..size {
        for x in 0..size {
            let s = image[y * size + x];
            let c = level_base + 3 * (y * size + x);
            let (h, v, d) = (coeffs[c], coeffs[c + 1], coeffs[c + 2]);
            // The 4×4 step matrix is symmetric and orthogonal: its inverse is itself.
            // Output k is texel (k & 1, k >> 1) of the block: p00, p10, p01, p11.
            for (k, &(sb, sc, sd)) in STEP_SIGNS.iter().enumerate() {
                let (px, py) = (k & 1, k >> 1);
                next[(2 * y + py) * wide + 2 * x + px] = T::combine(s, h, v, d, sb, sc, sd);
            }
        }
    }
}

/// Forward transform of a whole cubemap: `texels` in texel order to coefficients in index order.
pub fn forward_cubemap<T: HaarSample>(layout: CubemapLayout, texels: &[T]) -> Vec<T> {
    let n = layout.resolution() as usize;
    let per_face = n * n;
    assert_eq!(texels.len(), 6 * per_face);
    let mut coeffs = vec![T::default(); 6 * per_face];
    let mut scratch = vec![T::default(); per_face];
    for f in 0..6 {
        let range = f * per_face..(f + 1) * per_face;
        forward_face(n, &texels[range.clone()], &mut coeffs[range], &mut scratch);
    }
    coeffs
}

/// Inverse transform of a whole cubemap: coefficients in index order to texels in texel order.
pub fn inverse_cubemap<T: HaarSample>(layout: CubemapLayout, coeffs: &[T]) -> Vec<T> {
    let n = layout.resolution() as usize;
    let per_face = n * n;
    assert_eq!(coeffs.len(), 6 * per_face);
    let mut texels = vec![T::default(); 6 * per_face];
    let mut scratch = vec![T::default(); per_face];
    for f in 0..6 {
        let range = f * per_face..(f + 1) * per_face;
        inverse_face(n, &coeffs[range.clone()], &mut texels[range], &mut scratch);
    }
    texels
}

/// Value of basis function `index` at texel `texel` (brute-force definition, for tests and checks).
pub fn basis_value(layout: CubemapLayout, index: u32, texel: usize) -> f64 {
    let f = BasisFunction::from_index(layout, index).expect("index in range");
    let (face, s, t) = layout.texel_coords(texel);
    if face != f.face {
        return 0.0;
    }
    let n = layout.resolution();
    if f.kind == HaarKind::Scaling {
        return 1.0 / n as f64;
    }
    let block = n >> f.level; // texels per support side
    if s / block != f.x || t / block != f.y {
        return 0.0;
    }
    let left = (s % block) < block / 2;
    let top = (t % block) < block / 2;
    quadrant_sign(f.kind, left, top) * (1u64 << f.level) as f64 / n as f64
}

/// The sign (±1) of a wavelet of `kind` on the quadrant of its support that is `left` (or right)
/// and `top` (or bottom).
pub(crate) fn quadrant_sign(kind: HaarKind, left: bool, top: bool) -> f64 {
    let positive = match kind {
        HaarKind::Horizontal => left,
        HaarKind::Vertical => top,
        HaarKind::Diagonal => left == top,
        HaarKind::Scaling => unreachable!("the scaling function has no quadrants"),
    };
    if positive {
        1.0
    } else {
        -1.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (0..n)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((x >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 0.5
            })
            .collect()
    }

    #[test]
    fn index_round_trip_is_dense() {
        let layout = CubemapLayout::new(16).unwrap();
        for i in 0..layout.texel_count() as u32 {
            let f = BasisFunction::from_index(layout, i).unwrap();
            assert_eq!(f.index(layout), i);
        }
        assert!(BasisFunction::from_index(layout, layout.texel_count() as u32).is_none());
    }

    #[test]
    fn forward_matches_brute_force_projection() {
        let layout = CubemapLayout::new(8).unwrap();
        let x = pseudo_random(layout.texel_count(), 7);
        let fast = forward_cubemap(layout, &x);
        for i in 0..layout.texel_count() {
            let brute: f64 = (0..layout.texel_count())
                .map(|t| basis_value(layout, i as u32, t) * x[t])
                .sum();
            assert!(
                (brute - fast[i]).abs() < 1e-12,
                "index {i}: {brute} vs {}",
                fast[i]
            );
        }
    }

    #[test]
    fn round_trip_and_parseval() {
        for n in [8u32, 32, 128] {
            let layout = CubemapLayout::new(n).unwrap();
            let x: Vec<f32> = pseudo_random(layout.texel_count(), n as u64)
                .iter()
                .map(|&v| v as f32)
                .collect();
            let c = forward_cubemap(layout, &x);
            let y = inverse_cubemap(layout, &c);
            let norm: f64 = x.iter().map(|&v| (v as f64).powi(2)).sum();
            let cnorm: f64 = c.iter().map(|&v| (v as f64).powi(2)).sum();
            let err: f64 = x
                .iter()
                .zip(&y)
                .map(|(&a, &b)| ((a - b) as f64).powi(2))
                .sum();
            assert!(
                (err / norm).sqrt() < 1e-5,
                "n={n} round trip {}",
                (err / norm).sqrt()
            );
            assert!(
                (cnorm / norm - 1.0).abs() < 1e-5,
                "n={n} parseval {}",
                cnorm / norm
            );
        }
    }

    #[test]
    fn rgb_matches_scalar_channels() {
        let layout = CubemapLayout::new(8).unwrap();
        let r = pseudo_random(layout.texel_count(), 1);
        let rgb: Vec<[f32; 3]> = r
            .iter()
            .map(|&v| [v as f32, 2.0 * v as f32, -(v as f32)])
            .collect();
        let scalar = forward_cubemap(layout, &r.iter().map(|&v| v as f32).collect::<Vec<_>>());
        let c = forward_cubemap(layout, &rgb);
        for (a, b) in c.iter().zip(&scalar) {
            assert!((a[0] - b).abs() < 1e-6 && (a[1] - 2.0 * b).abs() < 1e-5);
        }
    }

    /// Each of the four lanes transforms exactly as that channel alone does, both ways.
    #[test]
    fn four_lanes_are_four_scalar_transforms() {
        let layout = CubemapLayout::new(8).unwrap();
        let lanes: [Vec<f32>; 4] = std::array::from_fn(|k| {
            pseudo_random(layout.texel_count(), k as u64 + 3)
                .iter()
                .map(|&v| v as f32)
                .collect()
        });
        let packed: Vec<[f32; 4]> = (0..layout.texel_count())
            .map(|t| std::array::from_fn(|k| lanes[k][t]))
            .collect();
        let forward = forward_cubemap(layout, &packed);
        let inverse = inverse_cubemap(layout, &forward);
        for (k, lane) in lanes.iter().enumerate() {
            let scalar = forward_cubemap(layout, lane);
            assert!(
                forward.iter().zip(&scalar).all(|(p, s)| p[k] == *s),
                "lane {k}"
            );
            let back = inverse_cubemap(layout, &scalar);
            assert!(
                inverse.iter().zip(&back).all(|(p, s)| p[k] == *s),
                "lane {k}"
            );
        }
    }
}
