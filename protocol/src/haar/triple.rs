//! Triple products in the Haar basis: the tripling coefficients and the lazy sparse triple product
//! (Ng, Ramamoorthi and Hanrahan 2004, "Triple product wavelet integrals").
//!
//! # Tripling coefficients
//! With [`super`]'s normalization (orthonormal under the plain texel sum), the tripling coefficient of
//! three basis functions is the texel sum `C_abc = Σ_t Ψ_a(t) Ψ_b(t) Ψ_c(t)`, so that for any three
//! signals with coefficients `x̂, ŷ, ẑ`, `Σ_t x_t y_t z_t = Σ_abc C_abc x̂_a ŷ_b ẑ_c`. On a face of
//! `N × N` texels it is non-zero in exactly three cases (functions on different faces never meet):
//!
//! 1. all three are the face's scaling function: `C = N² · (1/N)³ = 1/N`;
//! 2. all three are wavelets of the same support square, of three different kinds (horizontal,
//!    vertical, diagonal; the product of their signs is +1 everywhere): `C = 2^l / N` at level `l`;
//! 3. two are the same wavelet `ψ` and the third, `f`, is strictly coarser (a wavelet of a lower
//!    level whose support contains `ψ`'s, or the scaling function): `f` is constant on `ψ`'s support
//!    and `Σ ψ² = 1`, so `C = f(supp ψ)`, which is `±2^l' / N` for a wavelet of level `l'` (the sign of
//!    the quadrant `ψ` lies in) and `1/N` for the scaling function.
//!
//! Every other triple is zero: a wavelet finer than the other two sums to zero where they are
//! constant; two different kinds on one square are orthogonal, and their product is the third kind
//! (times `2^l / N`), which sums to zero against anything coarser; `ψ³` has balanced signs.
//! [`tripling_coefficient`] states this and the tests hold it to the texel sum for every triple of a
//! face.
//!
//! # The triple product
//! Grouping the cases by support square `S` (level `l`) gives, for three signals,
//!
//! ```text
//! Σ_t x y z = Σ_faces x_φ y_φ z_φ / N
//!           + Σ_S Σ_k (x_Sk y_Sk z̄(S) + x_Sk z_Sk ȳ(S) + y_Sk z_Sk x̄(S))
//!           + Σ_S 2^l/N Σ_{σ ∈ permutations of the kinds} x_Sσ₀ y_Sσ₁ z_Sσ₂
//! ```
//!
//! where `x̄(S)` is the value on `S` of `x` rebuilt from its coefficients coarser than `S` (the
//! scaling function and the wavelets of `S`'s ancestors): `x̄(S) = Σ_{f ⊃ S} x̂_f f(S)`, which is also
//! `x`'s mean over the texels of `S`. Only squares where at least two of the signals
//! have coefficients contribute, so [`triple_product`] visits only those: its time is proportional to
//! the coefficients present (times the `log N` ancestors a mean needs), not to `6N²`. This is the
//! paper's lazy form.

use super::{quadrant_sign, BasisFunction, HaarKind};
use crate::cubemap::CubemapLayout;

/// The value of basis function `f` on a support square of level `level` at `(x, y)`, where the square
/// is finer than `f` (for a wavelet: `level > f.level`), so that `f` is constant on it; zero when `f`
/// does not contain the square. Scaling functions contain every square of their face.
fn value_on_square(n: u32, f: BasisFunction, level: u32, x: u32, y: u32) -> f64 {
    if f.kind == HaarKind::Scaling {
        return 1.0 / n as f64;
    }
    debug_assert!(level > f.level);
    let shift = level - f.level;
    if x >> shift != f.x || y >> shift != f.y {
        return 0.0;
    }
    // The quadrant of f's support that holds the square.
    let left = (x >> (shift - 1)) & 1 == 0;
    let top = (y >> (shift - 1)) & 1 == 0;
    quadrant_sign(f.kind, left, top) * (1u64 << f.level) as f64 / n as f64
}

/// The wavelet kinds in their index order (0 horizontal, 1 vertical, 2 diagonal).
const KINDS: [HaarKind; 3] = [HaarKind::Horizontal, HaarKind::Vertical, HaarKind::Diagonal];

/// The tripling coefficient `C_abc = Σ_t Ψ_a(t) Ψ_b(t) Ψ_c(t)` of three coefficient indices of
/// `layout`, from the three cases of the module documentation. Symmetric in its arguments.
///
/// # Panics
/// When an index is out of range.
pub fn tripling_coefficient(layout: CubemapLayout, a: u32, b: u32, c: u32) -> f64 {
    let decode = |i| BasisFunction::from_index(layout, i).expect("index in range");
    let n = layout.resolution();
    let mut f = [(a, decode(a)), (b, decode(b)), (c, decode(c))];
    if f[0].1.face != f[1].1.face || f[0].1.face != f[2].1.face {
        return 0.0;
    }
    // Order coarsest first: the scaling function, then by level.
    let rank = |g: &BasisFunction| match g.kind {
        HaarKind::Scaling => 0,
        _ => g.level + 1,
    };
    f.sort_by_key(|(_, g)| rank(g));
    let [(_, coarse), (i1, mid), (i2, fine)] = f;
    if fine.kind == HaarKind::Scaling {
        return 1.0 / n as f64; // case 1
    }
    if i1 == i2 {
        // Case 3 when the third is strictly coarser; ψ³ (all three the same) sums to zero.
        return if rank(&coarse) < rank(&fine) {
            value_on_square(n, coarse, fine.level, fine.x, fine.y)
        } else {
            0.0
        };
    }
    let same_square = |g: &BasisFunction| {
        g.kind != HaarKind::Scaling && (g.level, g.x, g.y) == (fine.level, fine.x, fine.y)
    };
    if same_square(&coarse)
        && same_square(&mid)
        && coarse.kind != mid.kind
        && mid.kind != fine.kind
        && coarse.kind != fine.kind
    {
        return (1u64 << fine.level) as f64 / n as f64; // case 2
    }
    0.0
}

/// A sparse signal on the cubemap: Haar coefficients by index, **ascending and unique**.
pub type SparseRow<'a> = &'a [(u32, f32)];

fn lookup(row: SparseRow, index: u32) -> f64 {
    row.binary_search_by_key(&index, |e| e.0)
        .map_or(0.0, |k| row[k].1 as f64)
}

/// `x̄(S)`: the value on square `(level, sx, sy)` of face `face` of the part of `row` coarser than
/// the square (its scaling function and its wavelets on the square's ancestors).
fn coarse_value(
    layout: CubemapLayout,
    row: SparseRow,
    face: u32,
    level: u32,
    sx: u32,
    sy: u32,
) -> f64 {
    let n = layout.resolution();
    let base = face * layout.face_texels() as u32;
    let mut value = lookup(row, base) / n as f64;
    for l in 0..level {
        let shift = level - l;
        let (ax, ay) = (sx >> shift, sy >> shift);
        let (qx, qy) = ((sx >> (shift - 1)) & 1, (sy >> (shift - 1)) & 1);
        let first = base + (1 << (2 * l)) + 3 * ((ay << l) + ax);
        let magnitude = (1u64 << l) as f64 / n as f64;
        for k in 0..3 {
            let c = lookup(row, first + k as u32);
            if c != 0.0 {
                value += c * quadrant_sign(KINDS[k], qx == 0, qy == 0) * magnitude;
            }
        }
    }
    value
}

/// `Σ_t x_t y_t z_t` of three sparse signals, from their Haar coefficients, visiting only the support
/// squares where at least two of them have coefficients (the lazy form of the module documentation).
/// Accumulates in f64.
pub fn triple_product(layout: CubemapLayout, x: SparseRow, y: SparseRow, z: SparseRow) -> f64 {
    let per_face = layout.face_texels() as u32;
    let n = layout.resolution();
    // Per square (keyed by the index of its first wavelet; the scaling function by its own index),
    // the three signals' coefficients of the three kinds, and which signals are present.
    let mut squares: std::collections::BTreeMap<u32, ([[f64; 3]; 3], u8)> = Default::default();
    for (s, row) in [x, y, z].into_iter().enumerate() {
        for &(index, value) in row {
            let local = index % per_face;
            let (key, kind) = if local == 0 {
                (index, 0)
            } else {
                let level = (31 - local.leading_zeros()) / 2;
                let rem = local - (1 << (2 * level));
                (index - rem % 3, (rem % 3) as usize)
            };
            let entry = squares.entry(key).or_insert(([[0.0; 3]; 3], 0));
            entry.0[s][kind] = value as f64;
            entry.1 |= 1 << s;
        }
    }
    let mut sum = 0.0;
    for (&key, &(c, present)) in &squares {
        if present.count_ones() < 2 {
            continue;
        }
        let face = key / per_face;
        let local = key % per_face;
        if local == 0 {
            if present == 0b111 {
                sum += c[0][0] * c[1][0] * c[2][0] / n as f64; // case 1
            }
            continue;
        }
        let level = (31 - local.leading_zeros()) / 2;
        let pos = (local - (1 << (2 * level))) / 3;
        let (sx, sy) = (pos % (1 << level), pos / (1 << level));
        let pair = |a: usize, b: usize| (0..3).map(|k| c[a][k] * c[b][k]).sum::<f64>();
        // Case 3: two signals share a wavelet, the third's coarser part is constant on it.
        for (a, b, third) in [(0, 1, z), (0, 2, y), (1, 2, x)] {
            if present & (1 << a) != 0 && present & (1 << b) != 0 {
                let p = pair(a, b);
                if p != 0.0 {
                    sum += p * coarse_value(layout, third, face, level, sx, sy);
                }
            }
        }
        // Case 2: three different kinds on the square.
        if present == 0b111 {
            const PERMUTATIONS: [[usize; 3]; 6] = [
                [0, 1, 2],
                [0, 2, 1],
                [1, 0, 2],
                [1, 2, 0],
                [2, 0, 1],
                [2, 1, 0],
            ];
            let p: f64 = PERMUTATIONS
                .iter()
                .map(|s| c[0][s[0]] * c[1][s[1]] * c[2][s[2]])
                .sum();
            sum += p * (1u64 << level) as f64 / n as f64;
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::super::{basis_value, forward_cubemap};
    use super::*;

    fn layout(n: u32) -> CubemapLayout {
        CubemapLayout::new(n).unwrap()
    }

    /// Every triple of basis functions of one face (and, for a sample, across faces) against the
    /// texel sum of their product, with the case each non-zero one falls under counted.
    #[test]
    fn tripling_coefficients_equal_the_texel_sum_in_every_case() {
        let layout = layout(8);
        let per_face = layout.face_texels() as u32;
        let face = 2u32; // +Y: any face will do, they are the same up to the offset
        let texels: Vec<usize> = (0..layout.texel_count())
            .filter(|&t| t as u32 / per_face == face)
            .collect();
        let functions: Vec<u32> = (face * per_face..(face + 1) * per_face).collect();
        let values: Vec<Vec<f64>> = functions
            .iter()
            .map(|&i| texels.iter().map(|&t| basis_value(layout, i, t)).collect())
            .collect();
        let mut cases = [0usize; 3];
        for (ia, &a) in functions.iter().enumerate() {
            for (ib, &b) in functions.iter().enumerate() {
                for (ic, &c) in functions.iter().enumerate() {
                    let brute: f64 = (0..texels.len())
                        .map(|t| values[ia][t] * values[ib][t] * values[ic][t])
                        .sum();
                    let analytic = tripling_coefficient(layout, a, b, c);
                    assert!(
                        (brute - analytic).abs() < 1e-12,
                        "C({a}, {b}, {c}) = {analytic}, texel sum {brute}"
                    );
                    if brute.abs() > 1e-12 {
                        let f = [a, b, c].map(|i| BasisFunction::from_index(layout, i).unwrap());
                        let scalings = f.iter().filter(|g| g.kind == HaarKind::Scaling).count();
                        let case = if scalings == 3 {
                            0
                        } else if a == b || b == c || a == c {
                            2
                        } else {
                            1
                        };
                        cases[case] += 1;
                    }
                }
            }
        }
        // One φφφ; 3! orderings of the three kinds on each of 1 + 4 + 16 squares; and for each
        // wavelet ψ (63), 3 orderings of (ψ, ψ, f) for each strictly coarser f containing it: the
        // scaling function and 3 kinds per ancestor (level l has l ancestors).
        assert_eq!(cases[0], 1);
        assert_eq!(cases[1], 6 * 21);
        let case3: usize = (0..3usize)
            .map(|l| 3 * (1 << (2 * l)) * 3 * (1 + 3 * l))
            .sum();
        assert_eq!(cases[2], case3);
        // Across faces: zero.
        for (a, b, c) in [
            (0, per_face, 0),
            (5, 5, 2 * per_face + 5),
            (0, 0, 3 * per_face),
        ] {
            assert_eq!(tripling_coefficient(layout, a, b, c), 0.0);
        }
    }

    fn pseudo_random(n: usize, seed: u64) -> Vec<f64> {
        let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..n)
            .map(|_| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                (x >> 11) as f64 / (1u64 << 53) as f64 - 0.3
            })
            .collect()
    }

    fn sparse(coeffs: &[f64], keep: impl Fn(usize) -> bool) -> Vec<(u32, f32)> {
        coeffs
            .iter()
            .enumerate()
            .filter(|&(i, _)| keep(i))
            .map(|(i, &v)| (i as u32, v as f32))
            .collect()
    }

    /// With every coefficient, the lazy product equals the texel-domain product; with sparse rows,
    /// it equals the texel-domain product of the signals the rows represent.
    #[test]
    fn triple_product_equals_the_texel_domain_product() {
        for n in [8u32, 32] {
            let layout = layout(n);
            let count = layout.texel_count();
            let texels: Vec<Vec<f64>> =
                (0..3).map(|s| pseudo_random(count, n as u64 + s)).collect();
            let coeffs: Vec<Vec<f64>> = texels.iter().map(|t| forward_cubemap(layout, t)).collect();
            let check = |rows: [Vec<(u32, f32)>; 3]| {
                let dense: Vec<Vec<f64>> = rows
                    .iter()
                    .map(|r| {
                        let mut c = vec![0.0f64; count];
                        for &(i, v) in r {
                            c[i as usize] = v as f64;
                        }
                        super::super::inverse_cubemap(layout, &c)
                    })
                    .collect();
                let brute: f64 = (0..count)
                    .map(|t| dense[0][t] * dense[1][t] * dense[2][t])
                    .sum();
                let lazy = triple_product(layout, &rows[0], &rows[1], &rows[2]);
                let scale: f64 = (0..count)
                    .map(|t| (dense[0][t] * dense[1][t] * dense[2][t]).abs())
                    .sum();
                assert!(
                    (lazy - brute).abs() <= 1e-9 * scale,
                    "n={n}: lazy {lazy}, texel sum {brute} (scale {scale})"
                );
            };
            let all = |s: usize| sparse(&coeffs[s], |_| true);
            check([all(0), all(1), all(2)]);
            // Sparse and overlapping in every pattern: each signal keeps a different subset.
            let keep = |s: usize| {
                let c = coeffs[s].clone();
                sparse(&c, move |i| (i * 7 + s * 3) % (5 + s) < 2)
            };
            check([keep(0), keep(1), keep(2)]);
            check([all(0), keep(1), keep(2)]);
            check([keep(0), all(1), sparse(&coeffs[2], |i| i % 97 == 0)]);
            check([vec![], all(1), all(2)]);
        }
    }
}
