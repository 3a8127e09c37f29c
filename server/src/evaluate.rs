//! CPU relighting: sparse lighting times sparse transport.
//!
//! Each transport block is independent (rayon across blocks). Within a block, for each lighting term
//! `(i, rgb)` in index order, the kernel streams column `i`'s entries once and scatters
//! `rgb · value` into a block-local accumulator (at most 65,536 RGB floats, cache resident). The work
//! and the bytes read are proportional to the entries of the lit columns only.

use glam::Vec4;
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
                let acc = acc.reset(block.receivers as usize);
                relight_block(block, &terms, acc);
                let tints = &tints[block.first_receiver as usize..][..out.len()];
                for ((o, a), t) in out.iter_mut().zip(acc.iter()).zip(tints) {
                    *o = [a.x * t[0], a.y * t[1], a.z * t[2]];
                }
            })
        });
    Ok(out)
}

thread_local! {
    /// Each rayon worker keeps its accumulator across frames (allocated once per thread).
    static ACCUMULATOR: std::cell::RefCell<BlockAccumulator> = std::cell::RefCell::new(BlockAccumulator::new());
}

/// One worker's accumulator: room for the largest block, so that the kernel's `u16` receiver
/// indices address it without bounds checks. 1 MiB per worker; only a block's prefix is touched.
pub struct BlockAccumulator(Box<[Vec4; MAX_BLOCK as usize]>);

impl BlockAccumulator {
    /// A zeroed accumulator.
    pub fn new() -> Self {
        let v = vec![Vec4::ZERO; MAX_BLOCK as usize].into_boxed_slice();
        Self(v.try_into().expect("length is MAX_BLOCK"))
    }

    /// Zeroes the first `receivers` entries and hands out the whole array.
    pub fn reset(&mut self, receivers: usize) -> &mut [Vec4; MAX_BLOCK as usize] {
        self.0[..receivers].fill(Vec4::ZERO);
        &mut self.0
    }
}

impl Default for BlockAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

/// Accumulates one block's radiance (before tints; RGB in `xyz`, `w` unused) for sorted, validated
/// `terms`. Entries past the block's receivers are never touched.
pub fn relight_block(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut [Vec4; MAX_BLOCK as usize],
) {
    match &block.values {
        BlockValues::F32(values) => accumulate(block, terms, acc, values, |_| 1.0),
        // The column scale is folded into the lighting value once per column.
        BlockValues::I16 { scales, codes } => accumulate(block, terms, acc, codes, |i| scales[i]),
    }
}

/// The one kernel, for every value encoding: for each term, scatter `rgb · scale · value` over the
/// column's entries. Accumulators are 16-byte `Vec4`s, so each entry is one SIMD multiply-add.
#[inline(always)]
fn accumulate<V: Copy + Into<f32>>(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut [Vec4; MAX_BLOCK as usize],
    values: &[V],
    column_scale: impl Fn(usize) -> f32,
) {
    for t in terms {
        let i = t.index as usize;
        let (s, e) = (
            block.column_offsets[i] as usize,
            block.column_offsets[i + 1] as usize,
        );
        let rgb = Vec4::new(t.rgb[0], t.rgb[1], t.rgb[2], 0.0) * column_scale(i);
        for (&r, &v) in block.rows[s..e].iter().zip(&values[s..e]) {
            // A u16 index into a 65,536-entry array needs no bounds check.
            acc[r as usize] += rgb * v.into();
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
