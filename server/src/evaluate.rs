//! CPU relighting: sparse lighting times sparse transport.
//!
//! Each transport block is independent (rayon across blocks). Within a block, for each lighting term
//! `(i, rgb)` in index order, the kernel streams column `i`'s entries once and scatters
//! `rgb · value` into a block-local accumulator (at most 65,536 RGB floats, cache resident). The work
//! and the bytes read are proportional to the entries of the lit columns only.

use protocol::{LightingError, SparseLighting};
use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport, TransportBlock};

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
        .for_each(|(block, acc)| {
            relight_block(block, &terms, acc);
            let first = block.first_receiver as usize;
            for (k, a) in acc.iter_mut().enumerate() {
                let t = tints[first + k];
                *a = [a[0] * t[0], a[1] * t[1], a[2] * t[2]];
            }
        });
    Ok(out)
}

/// Accumulates one block's radiance (before tints) for sorted, validated `terms`.
pub fn relight_block(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut [[f32; 3]],
) {
    match &block.values {
        BlockValues::F32(values) => accumulate(block, terms, acc, |k, _| values[k]),
        BlockValues::I16 { scales, codes } => {
            // Fold the column scale into the lighting value once per column.
            accumulate_scaled(block, terms, acc, scales, codes)
        }
    }
}

/// The one kernel: for each term, scatter `rgb · value(entry)` over the column's entries.
#[inline(always)]
fn accumulate(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut [[f32; 3]],
    value: impl Fn(usize, usize) -> f32,
) {
    for t in terms {
        let i = t.index as usize;
        let (s, e) = (
            block.column_offsets[i] as usize,
            block.column_offsets[i + 1] as usize,
        );
        let rgb = t.rgb;
        for k in s..e {
            let v = value(k, i);
            let a = &mut acc[block.rows[k] as usize];
            a[0] += rgb[0] * v;
            a[1] += rgb[1] * v;
            a[2] += rgb[2] * v;
        }
    }
}

fn accumulate_scaled(
    block: &TransportBlock,
    terms: &[protocol::LightingTerm],
    acc: &mut [[f32; 3]],
    scales: &[f32],
    codes: &[i16],
) {
    let scaled: Vec<protocol::LightingTerm> = terms
        .iter()
        .map(|t| {
            let s = scales[t.index as usize];
            protocol::LightingTerm {
                index: t.index,
                rgb: t.rgb.map(|c| c * s),
            }
        })
        .collect();
    accumulate(block, &scaled, acc, |k, _| codes[k] as f32);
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
