//! The GPU layout of a sparse transport: tiles of [`TILE_RECEIVERS`] receivers, column-major within
//! a tile, grouped into chunks that each fit one storage-buffer binding.
//!
//! The CPU blocks ([`scenes::transport::TransportBlock`]) hold up to 65,536 receivers, too many for
//! one workgroup's shared accumulator. Here each block is cut into tiles; for tile `t` and coefficient
//! `i`, `offsets[t.offset_base + i] .. offsets[t.offset_base + i + 1]` are the tile's entries of column
//! `i`, consecutive in `entries`, so that a workgroup reads them with one coalesced load per thread.
//! Rows within a tile column are distinct (a receiver has at most one entry per coefficient): the
//! kernel relies on it to update its accumulator without atomics.
//!
//! Entry words: quantized transport packs one entry per `u32` (`row | (i16 code as u16) << 16`, with
//! the block's per-column scale in `scales[t.scale_base + i]`); f32 transport uses two words
//! (`row`, `value.to_bits()`), and `scales` is the single value 1.

use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport};

/// Receivers per tile: one workgroup's accumulator (16 bytes each in shared memory).
pub const TILE_RECEIVERS: u32 = 512;

/// Threads per relight workgroup; each handles `TILE_RECEIVERS / WORKGROUP_SIZE` rows of a column.
pub const WORKGROUP_SIZE: u32 = 256;

/// Most workgroups one dispatch may launch in x (the WebGPU minimum limit).
const MAX_WORKGROUPS: usize = 65_535;

/// One tile's descriptor, as the shader reads it (`struct Tile` in relight.wgsl).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct TileDesc {
    /// Global index of the tile's first receiver.
    pub first_receiver: u32,
    /// Receivers in the tile (at most [`TILE_RECEIVERS`]).
    pub receivers: u32,
    /// Where the tile's `columns + 1` offsets start in its chunk's `offsets`.
    pub offset_base: u32,
    /// Where the tile's block's column scales start in `scales` (0 for f32 transport).
    pub scale_base: u32,
}

/// Consecutive tiles whose entries fit one binding: one dispatch.
#[derive(Clone, Debug, PartialEq)]
pub struct TileChunk {
    /// The chunk's tiles, in receiver order.
    pub tiles: Vec<TileDesc>,
    /// Per tile, `columns + 1` entry offsets relative to this chunk's `entries`.
    pub offsets: Vec<u32>,
    /// Entry words (see the module documentation).
    pub entries: Vec<u32>,
}

/// Why a transport cannot be laid out for a device.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LayoutError {
    /// One tile alone exceeds the device's largest storage binding.
    #[error("a tile of the transport needs {needed} bytes, more than the device's largest storage binding ({limit} bytes)")]
    TileTooLarge { needed: u64, limit: u64 },
}

/// A transport laid out for the relight kernel.
#[derive(Clone, Debug, PartialEq)]
pub struct TiledTransport {
    /// Coefficients (`6N²`).
    pub columns: u32,
    /// Receivers.
    pub receivers: u32,
    /// 1 for quantized entries, 2 for f32 entries.
    pub entry_words: u32,
    /// Chunks covering the receivers in order.
    pub chunks: Vec<TileChunk>,
    /// Per block, per column: the value of code 1 (quantized); `[1.0]` for f32.
    pub scales: Vec<f32>,
}

/// One tile before it is placed in a chunk.
struct BuiltTile {
    desc: TileDesc,
    offsets: Vec<u32>,
    entries: Vec<u32>,
}

impl TiledTransport {
    /// Lays out `transport` in tiles, each chunk's `offsets` and `entries` at most
    /// `max_binding_bytes`.
    pub fn new(transport: &SparseTransport, max_binding_bytes: u64) -> Result<Self, LayoutError> {
        let columns = transport.layout.texel_count();
        let quantized = transport
            .blocks
            .first()
            .is_none_or(|b| matches!(b.values, BlockValues::I16 { .. }));
        let entry_words: u32 = if quantized { 1 } else { 2 };
        let mut scales = Vec::new();
        let mut jobs = Vec::new();
        for (b, block) in transport.blocks.iter().enumerate() {
            if let BlockValues::I16 { scales: s, .. } = &block.values {
                scales.extend_from_slice(s);
            }
            for start in (0..block.receivers).step_by(TILE_RECEIVERS as usize) {
                jobs.push((b, start));
            }
        }
        if !quantized {
            scales = vec![1.0];
        }
        let built: Vec<BuiltTile> = jobs
            .par_iter()
            .map(|&(b, start)| {
                let block = &transport.blocks[b];
                let end = (start + TILE_RECEIVERS).min(block.receivers);
                let mut offsets = Vec::with_capacity(columns + 1);
                let mut entries = Vec::new();
                offsets.push(0);
                for i in 0..columns {
                    let (s, e) = (
                        block.column_offsets[i] as usize,
                        block.column_offsets[i + 1] as usize,
                    );
                    let rows = &block.rows[s..e];
                    // Rows ascend within a column: the tile's entries are one subrange.
                    let lo = s + rows.partition_point(|&r| (r as u32) < start);
                    let hi = s + rows.partition_point(|&r| (r as u32) < end);
                    for k in lo..hi {
                        let row = block.rows[k] as u32 - start;
                        match &block.values {
                            BlockValues::I16 { codes, .. } => {
                                entries.push(row | ((codes[k] as u16 as u32) << 16));
                            }
                            BlockValues::F32(values) => {
                                entries.push(row);
                                entries.push(values[k].to_bits());
                            }
                        }
                    }
                    offsets.push((entries.len() / entry_words as usize) as u32);
                }
                BuiltTile {
                    desc: TileDesc {
                        first_receiver: block.first_receiver + start,
                        receivers: end - start,
                        offset_base: 0,
                        scale_base: if quantized { (b * columns) as u32 } else { 0 },
                    },
                    offsets,
                    entries,
                }
            })
            .collect();
        let limit_words = (max_binding_bytes / 4) as usize;
        let mut chunks: Vec<TileChunk> = Vec::new();
        for tile in built {
            let needed = tile.entries.len().max(tile.offsets.len());
            if needed > limit_words {
                return Err(LayoutError::TileTooLarge {
                    needed: needed as u64 * 4,
                    limit: max_binding_bytes,
                });
            }
            let fits = chunks.last().is_some_and(|c| {
                c.entries.len() + tile.entries.len() <= limit_words
                    && c.offsets.len() + tile.offsets.len() <= limit_words
                    && c.tiles.len() < MAX_WORKGROUPS
            });
            if !fits {
                chunks.push(TileChunk {
                    tiles: Vec::new(),
                    offsets: Vec::new(),
                    entries: Vec::new(),
                });
            }
            let chunk = chunks.last_mut().expect("a chunk was just pushed");
            let base = (chunk.entries.len() / entry_words as usize) as u32;
            let mut desc = tile.desc;
            desc.offset_base = chunk.offsets.len() as u32;
            chunk.tiles.push(desc);
            chunk.offsets.extend(tile.offsets.iter().map(|o| o + base));
            chunk.entries.extend_from_slice(&tile.entries);
        }
        Ok(Self {
            columns: columns as u32,
            receivers: transport.receivers,
            entry_words,
            chunks,
            scales,
        })
    }

    /// Bytes the layout occupies on the device (tiles, offsets, entries, scales).
    pub fn bytes(&self) -> u64 {
        let chunks: usize = self
            .chunks
            .iter()
            .map(|c| c.tiles.len() * 16 + (c.offsets.len() + c.entries.len()) * 4)
            .sum();
        (chunks + self.scales.len() * 4) as u64
    }

    /// Relights on the CPU from this layout, exactly as the kernel does (same order of operations):
    /// the reference that pins the layout down independently of any device.
    pub fn relight_reference(
        &self,
        tints: &[[f32; 3]],
        lighting: &protocol::SparseLighting,
    ) -> Vec<[f32; 3]> {
        let mut dense = vec![[0f32; 3]; self.columns as usize];
        let mut terms: Vec<u32> = lighting.terms.iter().map(|t| t.index).collect();
        terms.sort_unstable();
        for t in &lighting.terms {
            dense[t.index as usize] = t.rgb;
        }
        let mut out = vec![[0f32; 3]; self.receivers as usize];
        for chunk in &self.chunks {
            for tile in &chunk.tiles {
                let mut acc = vec![[0f32; 3]; TILE_RECEIVERS as usize];
                for &i in &terms {
                    let i = i as usize;
                    let o = tile.offset_base as usize + i;
                    let (s, e) = (chunk.offsets[o] as usize, chunk.offsets[o + 1] as usize);
                    let scale = if self.entry_words == 1 {
                        self.scales[tile.scale_base as usize + i]
                    } else {
                        1.0
                    };
                    let l = dense[i].map(|c| c * scale);
                    for k in s..e {
                        let (row, v) = if self.entry_words == 1 {
                            let w = chunk.entries[k];
                            ((w & 0xffff) as usize, ((w as i32) >> 16) as f32)
                        } else {
                            (
                                chunk.entries[2 * k] as usize,
                                f32::from_bits(chunk.entries[2 * k + 1]),
                            )
                        };
                        for c in 0..3 {
                            acc[row][c] += l[c] * v;
                        }
                    }
                }
                for r in 0..tile.receivers as usize {
                    let g = tile.first_receiver as usize + r;
                    out[g] = std::array::from_fn(|c| acc[r][c] * tints[g][c]);
                }
            }
        }
        out
    }
}

/// Bytes the relight kernel reads for `lighting` on `transport`'s tiled layout: the lit columns'
/// entry words, two offsets (and a scale) per tile and term, and the term list and lighting entries
/// once (every tile reads the same ones, from cache). For benchmarks.
pub fn bytes_read(transport: &SparseTransport, lighting: &protocol::SparseLighting) -> u64 {
    let mut per_tile_term = 0u64;
    let mut entry_bytes = 0u64;
    for b in &transport.blocks {
        let tiles = b.receivers.div_ceil(TILE_RECEIVERS) as u64;
        // Two offsets per tile and term, and the column scale for quantized entries.
        let (per, tile_term) = match b.values {
            BlockValues::I16 { .. } => (4, 12),
            BlockValues::F32(_) => (8, 8),
        };
        per_tile_term += tiles * tile_term;
        for t in &lighting.terms {
            let i = t.index as usize;
            entry_bytes += (b.column_offsets[i + 1] - b.column_offsets[i]) as u64 * per;
        }
    }
    let terms = lighting.terms.len() as u64;
    entry_bytes + per_tile_term * terms + terms * (4 + 16)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CubemapLayout, LightingTerm, SparseLighting};
    use rand::{Rng, SeedableRng};
    use scenes::transport::Quantization;

    /// A random sparse transport: `receivers` rows over a 6×8×8 basis, about 30% dense.
    fn random_transport(receivers: usize, block: u32, q: Quantization) -> SparseTransport {
        let layout = CubemapLayout::new(8).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let rows: Vec<Vec<(u32, f32)>> = (0..receivers)
            .map(|_| {
                let mut row = Vec::new();
                for i in 0..layout.texel_count() as u32 {
                    if rng.gen_bool(0.3) {
                        row.push((i, rng.gen_range(-1.0..1.0)));
                    }
                }
                row
            })
            .collect();
        SparseTransport::from_rows(layout, &rows, block, q)
    }

    fn random_lighting(columns: usize, terms: usize) -> SparseLighting {
        let mut rng = rand_pcg::Pcg64::seed_from_u64(11);
        let mut idx: Vec<u32> = (0..columns as u32).collect();
        for k in 0..terms {
            let j = rng.gen_range(k..idx.len());
            idx.swap(k, j);
        }
        SparseLighting {
            resolution: 8,
            terms: idx[..terms]
                .iter()
                .map(|&index| LightingTerm {
                    index,
                    rgb: [rng.gen(), rng.gen(), rng.gen()],
                })
                .collect(),
        }
    }

    #[test]
    fn tiled_layout_relights_like_the_cpu_kernel() {
        // Blocks of 1,000 receivers: tiles do not align with blocks, and the last tile is partial.
        for q in [Quantization::F32, Quantization::I16] {
            let t = random_transport(2_300, 1_000, q);
            let tints: Vec<[f32; 3]> = (0..2_300)
                .map(|r| [1.0, 0.5, 0.25 + r as f32 * 1e-4])
                .collect();
            let lighting = random_lighting(t.layout.texel_count(), 100);
            let expected = crate::relight(&t, &tints, &lighting).unwrap();
            // A small binding forces several chunks.
            let tiled = TiledTransport::new(&t, 1 << 20).unwrap();
            assert!(tiled.chunks.len() > 1, "{} chunks", tiled.chunks.len());
            let got = tiled.relight_reference(&tints, &lighting);
            for (g, e) in got.iter().zip(&expected) {
                for c in 0..3 {
                    assert!(
                        (g[c] - e[c]).abs() <= 1e-5 * e[c].abs().max(1.0),
                        "{g:?} vs {e:?}"
                    );
                }
            }
            let tiles: u32 = tiled
                .chunks
                .iter()
                .flat_map(|c| &c.tiles)
                .map(|t| t.receivers)
                .sum();
            assert_eq!(tiles, 2_300);
        }
    }

    #[test]
    fn a_tile_larger_than_the_binding_is_refused() {
        let t = random_transport(600, 1_000, Quantization::I16);
        assert!(matches!(
            TiledTransport::new(&t, 1024),
            Err(LayoutError::TileTooLarge { .. })
        ));
    }
}
