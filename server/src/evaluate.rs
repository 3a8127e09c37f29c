//! CPU relighting: sparse lighting times sparse transport.
//!
//! Each transport block is independent (rayon across blocks). Within a block, for each lighting term
//! `(i, rgb)` in index order, the kernel streams column `i`'s entries once, run by run (consecutive
//! receivers), and adds `rgb · value` into a block-local accumulator (three channels of at most
//! 65,536 floats, cache resident). The work and the bytes read are proportional to the entries of
//! the lit columns only.

use protocol::{LightingError, SparseLighting};
use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport, TransportBlock, MAX_BLOCK};

/// Why a frame could not be evaluated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RelightError {
    /// The lighting message is invalid for this transport.
    #[error(transparent)]
    Lighting(#[from] LightingError),
    /// `tints` does not have one entry per receiver.
    #[error("{tints} tints for {receivers} receivers")]
    Tints { tints: usize, receivers: usize },
}

/// Radiance of every receiver (RGB, the lighting's units) under `lighting`:
/// `out_r = tint_r · Σ_i T_ri L_i`. Validates the lighting against the transport's basis first.
pub fn relight(
    transport: &SparseTransport,
    tints: &[[f32; 3]],
    lighting: &SparseLighting,
) -> Result<Vec<[f32; 3]>, RelightError> {
    lighting.validate_for(transport.layout.resolution())?;
    if tints.len() != transport.receivers as usize {
        return Err(RelightError::Tints {
            tints: tints.len(),
            receivers: transport.receivers as usize,
        });
    }
    let mut terms = lighting.terms.clone();
    terms.sort_unstable_by_key(|t| t.index);
    let mut out = vec![[0f32; 3]; transport.receivers as usize];
    let mut slices: Vec<&mut [[f32; 3]]> = Vec::with_capacity(transport.blocks.len());
    let mut rest = out.as_mut_slice();
    for b in &transport.blocks {
        let (head, tail) = rest.split_at_mut(b.receivers as usize);
        slices.push(head);
        rest = tail;
    }
    transport
        .blocks
        .par_iter()
        .zip(slices)
        .for_each(|(block, out)| {
            ACCUMULATOR.with_borrow_mut(|acc| {
                let n = block.receivers as usize;
                acc.reset(n);
                relight_block(block, &terms, acc);
                let tints = &tints[block.first_receiver as usize..][..out.len()];
                for (k, (o, t)) in out.iter_mut().zip(tints).enumerate() {
                    *o = std::array::from_fn(|c| acc.rgb[c][k] * t[c]);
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
/// block's receivers are never touched. Uses AVX2 where the CPU has it (the same operations in the
/// same order, so the same results).
pub fn relight_block(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU supports AVX2, checked just above.
        unsafe { relight_block_avx2(block, terms, acc) };
        return;
    }
    relight_block_portable(block, terms, acc);
}

/// [`relight_block_portable`] compiled for AVX2 (8-wide vectors for the run loops).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn relight_block_avx2(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    relight_block_portable(block, terms, acc);
}

#[inline(always)]
fn relight_block_portable(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
) {
    match &block.values {
        BlockValues::F32(values) => accumulate(block, terms, acc, values, |_| 1.0),
        // The column scale is folded into the lighting value once per column.
        BlockValues::I16 { scales, codes } => accumulate(block, terms, acc, codes, |i| scales[i]),
    }
}

/// The one kernel, for every value encoding: for each term, add `rgb · scale · value` over the
/// column's entries, one run of consecutive receivers at a time: no row index is read inside a run,
/// and each channel's update is a contiguous multiply-add the compiler vectorizes. Columns of mostly
/// isolated entries are scattered by row index instead.
#[inline(always)]
fn accumulate<V: Copy + Into<f32>>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut BlockAccumulator,
    values: &[V],
    column_scale: impl Fn(usize) -> f32,
) {
    let [acc_r, acc_g, acc_b] = &mut acc.rgb;
    for t in terms {
        let i = t.index as usize;
        let (s, e) = (
            block.column_offsets[i] as usize,
            block.column_offsets[i + 1] as usize,
        );
        let scale = column_scale(i);
        let [r, g, b] = t.rgb.map(|c| c * scale);
        if block.column_is_scattered(i) {
            // Mostly isolated entries: per-entry row indices beat per-run set-up.
            for (&row, &v) in block.rows[s..e].iter().zip(&values[s..e]) {
                let row = row as usize;
                let v: f32 = v.into();
                acc_r[row] += r * v;
                acc_g[row] += g * v;
                acc_b[row] += b * v;
            }
            continue;
        }
        let mut values = &values[s..e];
        for (first, len) in block.runs.column(i) {
            let (run, rest) = values.split_at(len);
            let (x, y, z) = (
                &mut acc_r[first..first + len],
                &mut acc_g[first..first + len],
                &mut acc_b[first..first + len],
            );
            // Equal lengths, known to the compiler: no bounds checks, 8-wide with AVX2.
            for k in 0..len {
                let v: f32 = run[k].into();
                x[k] += r * v;
                y[k] += g * v;
                z[k] += b * v;
            }
            values = rest;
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
        // path), and bands of 20 consecutive receivers (medium runs).
        let layout = CubemapLayout::new(8).unwrap();
        let (n, c) = (3_000usize, layout.texel_count());
        let mut rng = rand_pcg::Pcg64::seed_from_u64(9);
        let rows: Vec<Vec<(u32, f32)>> = (0..n)
            .map(|r| {
                let mut row = Vec::new();
                for i in 0..c {
                    let present = match i % 3 {
                        0 => true,
                        1 => rng.gen_bool(0.1),
                        _ => r % 100 < 20,
                    };
                    if present {
                        row.push((i as u32, rng.gen_range(-1.0..1.0)));
                    }
                }
                row
            })
            .collect();
        let t = SparseTransport::from_rows(layout, &rows, 1_024, Quantization::F32);
        let kinds: Vec<bool> = (0..c).map(|i| t.blocks[0].column_is_scattered(i)).collect();
        assert!(kinds.iter().any(|&k| k) && kinds.iter().any(|&k| !k));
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
        let got = relight(&t, &tints, &lighting).unwrap();
        for (r, row) in rows.iter().enumerate() {
            let mut want = [0f64; 3];
            for &(i, v) in row {
                if let Some(l) = lighting.terms.iter().find(|l| l.index == i) {
                    for k in 0..3 {
                        want[k] += l.rgb[k] as f64 * v as f64;
                    }
                }
            }
            for k in 0..3 {
                let w = want[k] * tints[r][k] as f64;
                assert!(
                    (got[r][k] as f64 - w).abs() < 1e-4 * w.abs().max(1.0),
                    "receiver {r}"
                );
            }
        }
    }
}
