//! CPU relighting: sparse lighting times sparse transport.
//!
//! Each transport block is independent (rayon across blocks). Within a block, for each lighting term
//! `(i, rgb)` in index order, the kernel streams column `i`'s entries once, run by run (consecutive
//! receivers), and adds `rgb ⊙ value` into a block-local accumulator (three channels of at most
//! 65,536 floats, cache resident). The work and the bytes read are proportional to the entries of
//! the lit columns only. The same kernel evaluates scalar matrices (one value per entry, for every
//! channel) and RGB ones (a value per channel), so a file's indirect matrix is a second pass over
//! the same block into the same accumulator.

use protocol::{LightingError, SparseLighting};
use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport, TransportBlock, TransportFile, MAX_BLOCK};

/// Why a frame could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RelightError {
    /// The lighting message is invalid for this transport.
    #[error(transparent)]
    Lighting(#[from] LightingError),
    /// `tints` does not have one entry per receiver.
    #[error("{tints} tints for {receivers} receivers")]
    Tints { tints: usize, receivers: usize },
    /// The matrices do not fit together.
    #[error("transport: {0}")]
    Matrices(&'static str),
}

/// Radiance of every receiver of a transport file (RGB, the lighting's units) under `lighting`:
/// `out_r = tint_r ⊙ Σ_i T_ri L_i + Σ_i B_ri ⊙ L_i` (see [`scenes::transport`]).
pub fn relight(
    file: &TransportFile,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    relight_transport(
        &file.transport,
        &file.tints,
        file.indirect.as_ref(),
        lighting,
    )
}

/// [`relight`] on the parts of a file: the scalar `direct` matrix with its `tints`, and the RGB
/// `indirect` matrix if any (blocks matching `direct`'s). Validates the lighting against the
/// transport's basis first.
pub fn relight_transport(
    direct: &SparseTransport,
    tints: &[[f32; 3]],
    indirect: Option<&SparseTransport>,
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    lighting.validate_for(direct.layout.resolution())?;
    if tints.len() != direct.receivers as usize {
        return Err(RelightError::Tints {
            tints: tints.len(),
            receivers: direct.receivers as usize,
        });
    }
    if direct.channels() != 1 {
        return Err(RelightError::Matrices("the direct matrix must be scalar"));
    }
    if let Some(b) = indirect {
        if b.layout != direct.layout || !b.has_blocks_of(direct) {
            return Err(RelightError::Matrices(
                "the indirect matrix's basis or blocks differ from the direct matrix's",
            ));
        }
    }
    let mut terms = lighting.terms.clone();
    terms.sort_unstable_by_key(|t| t.index);
    let mut out = vec![[0f32; 3]; direct.receivers as usize];
    let mut slices: Vec<&mut [[f32; 3]]> = Vec::with_capacity(direct.blocks.len());
    let mut rest = out.as_mut_slice();
    for b in &direct.blocks {
        let (head, tail) = rest.split_at_mut(b.receivers as usize);
        slices.push(head);
        rest = tail;
    }
    direct
        .blocks
        .par_iter()
        .enumerate()
        .zip(slices)
        .for_each(|((b, block), out)| {
            ACCUMULATOR.with_borrow_mut(|acc| {
                let n = block.receivers as usize;
                acc.reset(n);
                relight_block(block, &terms, acc);
                let tints = &tints[block.first_receiver as usize..][..out.len()];
                for (k, (o, t)) in out.iter_mut().zip(tints).enumerate() {
                    *o = std::array::from_fn(|c| acc.rgb[c][k] * t[c]);
                }
                if let Some(indirect) = indirect {
                    acc.reset(n);
                    relight_block(&indirect.blocks[b], &terms, acc);
                    for (k, o) in out.iter_mut().enumerate() {
                        for (c, v) in o.iter_mut().enumerate() {
                            *v += acc.rgb[c][k];
                        }
                    }
                }
            })
        });
    Ok(out)
}

thread_local! {
    /// Each rayon worker keeps its accumulator across frames (allocated once per thread).
    static ACCUMULATOR: std::cell::RefCell<BlockAccumulator> = std::cell::RefCell::new(BlockAccumulator::new());
}

/// One worker's accumulator: one array per colour channel with room for the largest block, so that
/// a run along consecutive receivers is a plain vector multiply-add per channel. 768 KiB per
/// worker; only a block's prefix is touched.
pub struct BlockAccumulator {
    /// Red, green, blue radiance per receiver of the block (before tints).
    pub rgb: [Box<[f32]>; 3],
}

impl BlockAccumulator {
    /// A zeroed accumulator.
    pub fn new() -> Self {
        Self {
            rgb: std::array::from_fn(|_| vec![0f32; MAX_BLOCK as usize].into_boxed_slice()),
        }
    }

    /// Zeroes the first `receivers` entries of each channel.
    pub fn reset(&mut self, receivers: usize) {
        for c in &mut self.rgb {
            c[..receivers].fill(0.0);
        }
    }
}

impl Default for BlockAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

/// Accumulates one block's radiance (before tints) for sorted, validated `terms`. Entries past the
/// block's receivers are never touched. Uses AVX2 and FMA where the CPU has them (the same sums in
/// the same order; fused multiply-adds round once, so results may differ from the portable path in
/// the last bit).
pub fn relight_block(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU supports AVX2 and FMA, checked just above.
        unsafe { relight_block_avx2(block, terms, acc) };
        return;
    }
    relight_block_portable(block, terms, acc);
}

/// The kernel with its runs added by [`add_run`] (AVX2 and FMA, 8 receivers per instruction).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn relight_block_avx2(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    relight_block_with::<true>(block, terms, acc);
}

/// The kernel in portable Rust (what the compiler vectorizes for the target it was built for).
pub fn relight_block_portable(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    relight_block_with::<false>(block, terms, acc);
}

#[inline(always)]
fn relight_block_with<const SIMD: bool>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    match (&block.values, block.channels) {
        (BlockValues::F32(values), 1) => {
            accumulate::<_, false, SIMD>(block, terms, acc, values, |_| 1.0)
        }
        (BlockValues::F32(values), _) => {
            accumulate::<_, true, SIMD>(block, terms, acc, values, |_| 1.0)
        }
        // The column scale is folded into the lighting value once per column.
        (BlockValues::I16 { scales, codes }, 1) => {
            accumulate::<_, false, SIMD>(block, terms, acc, codes, |i| scales[i])
        }
        (BlockValues::I16 { scales, codes }, _) => {
            accumulate::<_, true, SIMD>(block, terms, acc, codes, |k| scales[k])
        }
    }
}

/// A stored transport value (f32, or an i16 code).
trait StoredValue: Copy + Into<f32> {
    /// Eight consecutive values from `p` as f32 lanes.
    ///
    /// # Safety
    /// `p .. p + 8` must be readable and the CPU must support AVX2.
    #[cfg(target_arch = "x86_64")]
    unsafe fn load8(p: *const Self) -> std::arch::x86_64::__m256;
}

impl StoredValue for f32 {
    #[cfg(target_arch = "x86_64")]
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn load8(p: *const f32) -> std::arch::x86_64::__m256 {
        std::arch::x86_64::_mm256_loadu_ps(p)
    }
}

impl StoredValue for i16 {
    #[cfg(target_arch = "x86_64")]
    #[inline]
    #[target_feature(enable = "avx2")]
    unsafe fn load8(p: *const i16) -> std::arch::x86_64::__m256 {
        use std::arch::x86_64::*;
        _mm256_cvtepi32_ps(_mm256_cvtepi16_epi32(_mm_loadu_si128(p as *const __m128i)))
    }
}

/// One run: `acc[c][k] += rgb[c] · values[c][k]` for `k < len`, eight receivers per step. The last,
/// partial step masks the accumulators and reads values past the run (the next run's, never past
/// `values[c]`; where fewer than eight remain it finishes one by one). With `RGB` false the three
/// value slices are the same plane.
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn add_run<V: StoredValue, const RGB: bool>(
    acc: [&mut [f32]; 3],
    values: [&[V]; 3],
    len: usize,
    rgb: [f32; 3],
) {
    use std::arch::x86_64::*;
    assert!((0..3).all(|c| len <= acc[c].len() && len <= values[c].len()));
    let [ar, ag, ab] = acc.map(|a| a.as_mut_ptr());
    let [sr, sg, sb] = values.map(|v| v.as_ptr());
    let [lr, lg, lb] = rgb.map(|l| _mm256_set1_ps(l));
    // The channels' values at `k` (one load when scalar).
    let load = |k: usize| {
        let r = V::load8(sr.add(k));
        if RGB {
            (r, V::load8(sg.add(k)), V::load8(sb.add(k)))
        } else {
            (r, r, r)
        }
    };
    let mut k = 0;
    while k + 8 <= len {
        let (vr, vg, vb) = load(k);
        _mm256_storeu_ps(
            ar.add(k),
            _mm256_fmadd_ps(lr, vr, _mm256_loadu_ps(ar.add(k))),
        );
        _mm256_storeu_ps(
            ag.add(k),
            _mm256_fmadd_ps(lg, vg, _mm256_loadu_ps(ag.add(k))),
        );
        _mm256_storeu_ps(
            ab.add(k),
            _mm256_fmadd_ps(lb, vb, _mm256_loadu_ps(ab.add(k))),
        );
        k += 8;
    }
    if k == len {
        return;
    }
    if (0..3).all(|c| k + 8 <= values[c].len()) {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((len - k) as i32), lanes);
        let (vr, vg, vb) = load(k);
        for (p, l, v) in [(ar, lr, vr), (ag, lg, vg), (ab, lb, vb)] {
            let a = _mm256_maskload_ps(p.add(k), mask);
            _mm256_maskstore_ps(p.add(k), mask, _mm256_fmadd_ps(l, v, a));
        }
    } else {
        for j in k..len {
            let v = |s: *const V| -> f32 { (*s.add(j)).into() };
            *ar.add(j) += rgb[0] * v(sr);
            *ag.add(j) += rgb[1] * v(if RGB { sg } else { sr });
            *ab.add(j) += rgb[2] * v(if RGB { sb } else { sr });
        }
    }
}

/// The one kernel, for every value encoding and both channel counts: for each term, add
/// `rgb ⊙ scale ⊙ value` over the column's entries, one run of consecutive receivers at a time: no
/// row index is read inside a run, and each channel's update is a contiguous multiply-add the
/// compiler vectorizes. Columns of mostly isolated entries are scattered by row index instead.
///
/// `values` holds the block's channel planes ([`BlockValues`]); with `RGB` false there is one
/// plane, shared by the three channels. `scale(c · 6N² + i)` is channel `c`'s scale of column `i`
/// (only `c` = 0 when scalar).
#[inline(always)]
fn accumulate<V: StoredValue, const RGB: bool, const SIMD: bool>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
    values: &[V],
    scale: impl Fn(usize) -> f32,
) {
    let [acc_r, acc_g, acc_b] = &mut acc.rgb;
    let (entries, coeffs) = (block.entries(), block.column_offsets.len() - 1);
    // Channel c's plane starts at plane[c]; a scalar block's three channels share plane 0.
    let plane = if RGB {
        [0, entries, 2 * entries]
    } else {
        [0; 3]
    };
    let receivers = block.receivers as usize;
    // Columns that cover every receiver of the block, gathered four at a time (SIMD, scalar
    // matrices): the accumulators are then loaded and stored once per four terms.
    let mut full = [(0usize, [0f32; 3]); 4];
    let mut gathered = 0;
    for t in terms {
        let i = t.index as usize;
        let column = block.column(i);
        let [r, g, b] = if RGB {
            std::array::from_fn(|c| t.rgb[c] * scale(c * coeffs + i))
        } else {
            let s = scale(i);
            t.rgb.map(|c| c * s)
        };
        #[cfg(target_arch = "x86_64")]
        if SIMD && column.len() == receivers {
            full[gathered] = (column.start, [r, g, b]);
            gathered += 1;
            if gathered == 4 {
                // SAFETY: SIMD is set only by relight_block_avx2, which needs AVX2 and FMA.
                unsafe {
                    add_full_columns::<V, RGB>(
                        [&mut acc_r[..], &mut acc_g[..], &mut acc_b[..]],
                        full.map(|(start, _)| plane.map(|p| &values[p + start..])),
                        receivers,
                        full.map(|(_, rgb)| rgb),
                    )
                };
                gathered = 0;
            }
            continue;
        }
        let (s, e) = (column.start, column.end);
        let (vr, vg, vb) = (
            &values[plane[0] + s..plane[0] + e],
            &values[plane[1] + s..plane[1] + e],
            &values[plane[2] + s..plane[2] + e],
        );
        if block.column_is_scattered(i) {
            // Mostly isolated entries: per-entry row indices beat per-run set-up.
            let rows = &block.rows[s..e];
            let mut add = |row: u16, x: f32, y: f32, z: f32| {
                let row = row as usize;
                acc_r[row] += r * x;
                acc_g[row] += g * y;
                acc_b[row] += b * z;
            };
            if RGB {
                for ((&row, &x), (&y, &z)) in rows.iter().zip(vr).zip(vg.iter().zip(vb)) {
                    add(row, x.into(), y.into(), z.into());
                }
            } else {
                for (&row, &x) in rows.iter().zip(vr) {
                    let x: f32 = x.into();
                    add(row, x, x, x);
                }
            }
            continue;
        }
        let mut at = 0;
        #[cfg(target_arch = "x86_64")]
        if SIMD {
            for (first, len) in block.runs.column(i) {
                // Each channel's values from the run on, to the end of the block's values.
                let from = |c: usize| &values[plane[c] + s + at..];
                // SAFETY: SIMD is set only by relight_block_avx2, which needs AVX2 and FMA.
                unsafe {
                    add_run::<V, RGB>(
                        [
                            &mut acc_r[first..],
                            &mut acc_g[first..],
                            &mut acc_b[first..],
                        ],
                        [from(0), from(1), from(2)],
                        len,
                        [r, g, b],
                    )
                };
                at += len;
            }
            continue;
        }
        for (first, len) in block.runs.column(i) {
            let (x, y, z) = (
                &mut acc_r[first..first + len],
                &mut acc_g[first..first + len],
                &mut acc_b[first..first + len],
            );
            let pr = &vr[at..at + len];
            let (pg, pb) = if RGB {
                (&vg[at..at + len], &vb[at..at + len])
            } else {
                (pr, pr)
            };
            // Equal lengths, known to the compiler: no bounds checks, 8-wide with AVX2.
            for k in 0..len {
                let u: f32 = pr[k].into();
                let (v, w): (f32, f32) = if RGB {
                    (pg[k].into(), pb[k].into())
                } else {
                    (u, u)
                };
                x[k] += r * u;
                y[k] += g * v;
                z[k] += b * w;
            }
            at += len;
        }
    }
    // The last full columns, fewer than four, one by one.
    #[cfg(target_arch = "x86_64")]
    for &(start, rgb) in &full[..gathered] {
        // SAFETY: as above (`gathered` is only non-zero with SIMD).
        unsafe {
            add_run::<V, RGB>(
                [&mut acc_r[..], &mut acc_g[..], &mut acc_b[..]],
                plane.map(|p| &values[p + start..]),
                receivers,
                rgb,
            )
        };
    }
}

/// Four columns that each cover every receiver of the block:
/// `acc[c][k] += Σ_j rgb[j][c] · columns[j][c][k]` for `k < len` (`columns[j][c]`: column `j`'s
/// channel-`c` values, the same plane thrice when `RGB` is false), eight receivers per step, the
/// accumulators loaded and stored once per step; a partial last step is masked as in [`add_run`].
///
/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn add_full_columns<V: StoredValue, const RGB: bool>(
    acc: [&mut [f32]; 3],
    columns: [[&[V]; 3]; 4],
    len: usize,
    rgb: [[f32; 3]; 4],
) {
    use std::arch::x86_64::*;
    let planes = || columns.iter().flatten();
    assert!(acc.iter().all(|a| len <= a.len()) && planes().all(|c| len <= c.len()));
    let [ar, ag, ab] = acc.map(|a| a.as_mut_ptr());
    let src = columns.map(|c| c.map(|p| p.as_ptr()));
    let l = rgb.map(|t| t.map(|x| _mm256_set1_ps(x)));
    // acc ← acc + Σ_j l[j] v_j for the eight receivers from `k`, through `$load`/`$store`.
    macro_rules! step {
        ($k:expr, $load:expr, $store:expr) => {{
            let k = $k;
            let (mut r, mut g, mut b) = ($load(ar.add(k)), $load(ag.add(k)), $load(ab.add(k)));
            for j in 0..4 {
                let vr = V::load8(src[j][0].add(k));
                let (vg, vb) = if RGB {
                    (V::load8(src[j][1].add(k)), V::load8(src[j][2].add(k)))
                } else {
                    (vr, vr)
                };
                r = _mm256_fmadd_ps(l[j][0], vr, r);
                g = _mm256_fmadd_ps(l[j][1], vg, g);
                b = _mm256_fmadd_ps(l[j][2], vb, b);
            }
            $store(ar.add(k), r);
            $store(ag.add(k), g);
            $store(ab.add(k), b);
        }};
    }
    let mut k = 0;
    while k + 8 <= len {
        step!(k, |p| _mm256_loadu_ps(p), |p, v| _mm256_storeu_ps(p, v));
        k += 8;
    }
    if k == len {
        return;
    }
    if planes().all(|c| k + 8 <= c.len()) {
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
        let mask = _mm256_cmpgt_epi32(_mm256_set1_epi32((len - k) as i32), lanes);
        step!(k, |p| _mm256_maskload_ps(p, mask), |p, v| {
            _mm256_maskstore_ps(p, mask, v)
        });
    } else {
        for (j, [cr, cg, cb]) in columns.iter().enumerate() {
            for i in k..len {
                *ar.add(i) += rgb[j][0] * cr[i].into();
                *ag.add(i) += rgb[j][1] * cg[i].into();
                *ab.add(i) += rgb[j][2] * cb[i].into();
            }
        }
    }
}

/// Bytes of transport a frame with these lighting indices reads (entries, offsets), for benchmarks.
pub fn bytes_read(transport: &SparseTransport, lighting: &SparseLighting) -> usize {
    transport
        .blocks
        .iter()
        .map(|b| {
            lighting
                .terms
                .iter()
                .map(|t| b.column_bytes(t.index as usize))
                .sum::<usize>()
        })
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CubemapLayout, LightingTerm};
    use rand::{Rng, SeedableRng};
    use scenes::transport::Quantization;

    #[test]
    fn run_and_scatter_columns_both_match_a_plain_sum() {
        // Columns of three shapes: every receiver (one long run), scattered receivers (scatter
        // path), and bands of 20 consecutive receivers (medium runs); a scalar direct matrix with
        // tints plus an RGB indirect one, f32 and i16.
        let layout = CubemapLayout::new(8).unwrap();
        let (n, c) = (3_000usize, layout.texel_count());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
        let mut pattern = |r: usize| -> Vec<(u32, [f32; 3])> {
            let mut row = Vec::new();
            for i in 0..c {
                let present = match i % 3 {
                    0 => true,
                    1 => rng.gen_bool(0.1),
                    _ => r % 100 < 20,
                };
                if present {
                    row.push((i as u32, std::array::from_fn(|_| rng.gen_range(-1.0..1.0))));
                }
            }
            row
        };
        let rgb_rows: Vec<Vec<(u32, [f32; 3])>> = (0..n).map(&mut pattern).collect();
        let rows: Vec<Vec<(u32, f32)>> = (0..n)
            .map(|r| pattern(r).into_iter().map(|(i, v)| (i, v[0])).collect())
            .collect();
        let lighting = SparseLighting {
            resolution: 8,
            terms: (0..c as u32)
                .step_by(2)
                .map(|index| LightingTerm {
                    index,
                    rgb: [1.0, -0.5, 0.25 + index as f32 * 1e-3],
                })
                .collect(),
        };
        let tints: Vec<[f32; 3]> = (0..n)
            .map(|r| [1.0, 0.5 + (r % 5) as f32 * 0.1, 2.0])
            .collect();
        let light = |i: u32| lighting.terms.iter().find(|l| l.index == i).map(|l| l.rgb);
        for (q, tolerance) in [(Quantization::F32, 1e-4), (Quantization::I16, 2e-3)] {
            let t = SparseTransport::from_rows(layout, &rows, 1_024, q);
            let b = SparseTransport::from_rows(layout, &rgb_rows, 1_024, q);
            assert_eq!((t.channels(), b.channels()), (1, 3));
            for m in [&t, &b] {
                let kinds: Vec<bool> = (0..c).map(|i| m.blocks[0].column_is_scattered(i)).collect();
                assert!(kinds.iter().any(|&k| k) && kinds.iter().any(|&k| !k));
            }
            let got = relight_transport(&t, &tints, Some(&b), &lighting).unwrap();
            let direct_only = relight_transport(&t, &tints, None, &lighting).unwrap();
            for r in 0..n {
                let (mut want, mut direct) = ([0f64; 3], [0f64; 3]);
                for &(i, v) in &rows[r] {
                    if let Some(l) = light(i) {
                        for k in 0..3 {
                            direct[k] += (l[k] * v * tints[r][k]) as f64;
                        }
                    }
                }
                for (i, v) in &rgb_rows[r] {
                    if let Some(l) = light(*i) {
                        for k in 0..3 {
                            want[k] += (l[k] * v[k]) as f64;
                        }
                    }
                }
                for k in 0..3 {
                    let w = want[k] + direct[k];
                    let close =
                        |a: f32, b: f64| (a as f64 - b).abs() < tolerance * b.abs().max(1.0);
                    assert!(
                        close(got[r][k], w),
                        "{q:?} receiver {r}: {} vs {w}",
                        got[r][k]
                    );
                    assert!(close(direct_only[r][k], direct[k]), "{q:?} receiver {r}");
                }
            }
            // The run-time-selected kernel (AVX2 and FMA here, with masked tails) and the portable
            // one agree on every block, every column lit, the last column's last run included.
            let all: Vec<LightingTerm> = (0..c as u32)
                .map(|index| LightingTerm {
                    index,
                    rgb: [0.5, -1.0, 0.25],
                })
                .collect();
            for m in [&t, &b] {
                for block in &m.blocks {
                    let (mut fast, mut portable) =
                        (BlockAccumulator::new(), BlockAccumulator::new());
                    relight_block(block, &all, &mut fast);
                    relight_block_portable(block, &all, &mut portable);
                    for ch in 0..3 {
                        for (x, y) in fast.rgb[ch].iter().zip(&*portable.rgb[ch]) {
                            assert!((x - y).abs() <= 1e-5 * y.abs().max(1.0), "{x} vs {y}");
                        }
                    }
                }
            }
            // Every column full and a receiver count that is not a multiple of eight: the last
            // columns' tails run into the end of the values (the one-by-one fallback).
            let dense: Vec<Vec<(u32, [f32; 3])>> = (0..1_003)
                .map(|r| {
                    (0..c as u32)
                        .map(|i| (i, [1.0 + r as f32 * 1e-3, -0.5, i as f32 * 1e-2]))
                        .collect()
                })
                .collect();
            let dense_scalar: Vec<Vec<(u32, f32)>> = dense
                .iter()
                .map(|row| row.iter().map(|&(i, v)| (i, v[0])).collect())
                .collect();
            let d3 = SparseTransport::from_rows(layout, &dense, 1_024, q);
            let d1 = SparseTransport::from_rows(layout, &dense_scalar, 1_024, q);
            for m in [&d1, &d3] {
                let (mut fast, mut portable) = (BlockAccumulator::new(), BlockAccumulator::new());
                relight_block(&m.blocks[0], &all, &mut fast);
                relight_block_portable(&m.blocks[0], &all, &mut portable);
                // 384 terms summed in another order (four full columns at a time, fused
                // multiply-adds): agreement to f32 rounding of the sum.
                for ch in 0..3 {
                    for (x, y) in fast.rgb[ch].iter().zip(&*portable.rgb[ch]) {
                        assert!((x - y).abs() <= 1e-4 * y.abs().max(1.0), "{x} vs {y}");
                    }
                }
            }
            // Matrices that do not fit together are refused.
            let other = SparseTransport::from_rows(layout, &rgb_rows, 512, q);
            assert!(matches!(
                relight_transport(&t, &tints, Some(&other), &lighting),
                Err(RelightError::Matrices(_))
            ));
            assert!(matches!(
                relight_transport(&b, &tints, None, &lighting),
                Err(RelightError::Matrices(_))
            ));
        }
    }
}
