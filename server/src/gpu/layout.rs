//! The GPU layout of a sparse transport: tiles of [`TILE_RECEIVERS`] receivers, each tile column
//! indexed by a bitmask of the receivers it has entries for, grouped into chunks that each fit one
//! storage-buffer binding.
//!
//! The CPU blocks ([`scenes::transport::TransportBlock`]) hold up to 65,536 receivers with a `u16`
//! row index per entry. On the GPU one thread owns one receiver, so an entry needs no row index at
//! all: for tile `t` and coefficient `i` a [`RECORD_WORDS`]-word record holds
//!
//! - words 0..8: the mask, bit `r % 32` of word `r / 32` set when receiver `r` of the tile has an
//!   entry in column `i`;
//! - words 8, 9: `prefix[w]`, the entries in mask words `0..w`, as bytes (word 8: `w` = 0..4, word 9:
//!   `w` = 4..8; at most 224, so a byte holds it);
//! - word 10: `base`, where the tile column's values start in the chunk's `values`;
//! - word 11: `count`, the tile column's entries.
//!
//! The values follow in row order, so receiver `r`'s value is number
//! `base + prefix[r / 32] + popcount(mask[r / 32] & ((1 << r % 32) − 1))`, and the 32 threads of a
//! warp read consecutive values. Quantized values are `i16` codes, two per `u32` word (code `k` in
//! the low half of word `k / 2` when `k` is even), scaled by the block's per-column scale in
//! `scales[t.scale_base + i]`; f32 values are one word each and `scales` is the single value 1.
//!
//! An RGB matrix ([`scenes::wavelet::WaveletTransportFile::indirect`]) has three values per entry: entry
//! `k`'s channel `c` is value `3k + c`, with scale `scales[t.scale_base + 3i + c]`. Its kernel adds
//! into the radiance the scalar matrix's kernel wrote (no tint).

use rayon::prelude::*;
use scenes::transport::{BlockValues, SparseTransport};

/// Receivers per tile: one workgroup, one thread per receiver (`TILE` in relight.wgsl).
pub const TILE_RECEIVERS: u32 = 256;

/// Mask words per record.
const MASK_WORDS: usize = TILE_RECEIVERS as usize / 32;

/// Words per (tile, column) record: the mask, two words of prefix bytes, base and count.
pub const RECORD_WORDS: usize = MASK_WORDS + 4;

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
    /// The tile's record for column 0 in its chunk's `records`, in records; column `i`'s is
    /// `record_base + i`.
    pub record_base: u32,
    /// Where the tile's block's column scales start in `scales` (0 for f32 transport).
    pub scale_base: u32,
}

/// Consecutive tiles whose records and values each fit one binding: one dispatch.
#[derive(Clone, Debug, PartialEq)]
pub struct TileChunk {
    /// The chunk's tiles, in receiver order.
    pub tiles: Vec<TileDesc>,
    /// Per tile, per column: [`RECORD_WORDS`] words (see the module documentation).
    pub records: Vec<u32>,
    /// Values, in words (two i16 codes or one f32 each).
    pub values: Vec<u32>,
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
    /// 1 for quantized values (i16 codes), 2 for f32 values (the kernel's `entry_words` flag).
    pub entry_words: u32,
    /// Values per entry: 1 (scalar matrix) or 3 (RGB matrix; the kernel's `CHANNELS`).
    pub channels: u32,
    /// Chunks covering the receivers in order.
    pub chunks: Vec<TileChunk>,
    /// Per block, per column: the value of code 1 (quantized); `[1.0]` for f32.
    pub scales: Vec<f32>,
}

/// One tile before it is placed in a chunk: records with tile-relative bases, and its values.
struct BuiltTile {
    desc: TileDesc,
    records: Vec<u32>,
    /// i16 codes or f32 bits, `channels` per entry.
    values: Vec<u32>,
}

impl TiledTransport {
    /// Lays out `transport` in tiles, each chunk's `records` and `values` at most
    /// `max_binding_bytes`.
    pub fn new(transport: &SparseTransport, max_binding_bytes: u64) -> Result<Self, LayoutError> {
        let columns = transport.layout.texel_count();
        let quantized = transport
            .blocks
            .first()
            .is_none_or(|b| matches!(b.values, BlockValues::I16 { .. }));
        let channels = transport.channels() as usize;
        let mut scales = Vec::new();
        let mut jobs = Vec::new();
        for (b, block) in transport.blocks.iter().enumerate() {
            if let BlockValues::I16 { scales: s, .. } = &block.values {
                // The CPU's channel planes become per-column channel triples.
                scales.extend(
                    (0..columns * channels).map(|k| s[(k % channels) * columns + k / channels]),
                );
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
                let entries = block.entries();
                let end = (start + TILE_RECEIVERS).min(block.receivers);
                let mut records = Vec::with_capacity(columns * RECORD_WORDS);
                let mut values = Vec::new();
                for i in 0..columns {
                    let (s, e) = (
                        block.column_offsets[i] as usize,
                        block.column_offsets[i + 1] as usize,
                    );
                    let rows = &block.rows[s..e];
                    // Rows ascend within a column: the tile's entries are one subrange, in row order.
                    let lo = s + rows.partition_point(|&r| (r as u32) < start);
                    let hi = s + rows.partition_point(|&r| (r as u32) < end);
                    let mut mask = [0u32; MASK_WORDS];
                    for k in lo..hi {
                        let r = block.rows[k] as u32 - start;
                        mask[r as usize / 32] |= 1 << (r % 32);
                        for c in 0..channels {
                            let k = c * entries + k;
                            values.push(match &block.values {
                                BlockValues::I16 { codes, .. } => codes[k] as u16 as u32,
                                BlockValues::F32(v) => v[k].to_bits(),
                            });
                        }
                    }
                    let mut prefix = [0u32; 2];
                    let mut seen = 0u32;
                    for (w, m) in mask.iter().enumerate() {
                        prefix[w / 4] |= seen << (8 * (w % 4));
                        seen += m.count_ones();
                    }
                    records.extend_from_slice(&mask);
                    records.extend_from_slice(&prefix);
                    records.push((values.len() / channels - (hi - lo)) as u32);
                    records.push((hi - lo) as u32);
                }
                BuiltTile {
                    desc: TileDesc {
                        first_receiver: block.first_receiver + start,
                        receivers: end - start,
                        record_base: 0,
                        scale_base: if quantized {
                            (b * columns * channels) as u32
                        } else {
                            0
                        },
                    },
                    records,
                    values,
                }
            })
            .collect();
        let limit_words = (max_binding_bytes / 4) as usize;
        // Values per word: two i16 codes, or one f32.
        let per_word = if quantized { 2 } else { 1 };
        let mut chunks: Vec<TileChunk> = Vec::new();
        // Values (not words) in the last chunk so far.
        let mut chunk_values = 0usize;
        for tile in built {
            // A tile's values start on a word boundary only if the chunk's count is even: round
            // up when placing, so word counts below are exact upper bounds.
            let words = tile.values.len().div_ceil(per_word) + 1;
            let needed = words.max(tile.records.len());
            if needed > limit_words {
                return Err(LayoutError::TileTooLarge {
                    needed: needed as u64 * 4,
                    limit: max_binding_bytes,
                });
            }
            let fits = chunks.last().is_some_and(|c| {
                chunk_values.div_ceil(per_word) + words <= limit_words
                    && c.records.len() + tile.records.len() <= limit_words
                    && c.tiles.len() < MAX_WORKGROUPS
            });
            if !fits {
                chunks.push(TileChunk {
                    tiles: Vec::new(),
                    records: Vec::new(),
                    values: Vec::new(),
                });
                chunk_values = 0;
            }
            let chunk = chunks.last_mut().expect("a chunk was just pushed");
            let mut desc = tile.desc;
            desc.record_base = (chunk.records.len() / RECORD_WORDS) as u32;
            chunk.tiles.push(desc);
            // Records count entries; a chunk holds `channels` values per entry.
            let base = (chunk_values / channels) as u32;
            chunk
                .records
                .extend(tile.records.chunks_exact(RECORD_WORDS).flat_map(|r| {
                    let mut r: [u32; RECORD_WORDS] = r.try_into().expect("record length");
                    r[MASK_WORDS + 2] += base;
                    r
                }));
            for v in tile.values {
                if per_word == 2 {
                    if chunk_values.is_multiple_of(2) {
                        chunk.values.push(v);
                    } else {
                        *chunk.values.last_mut().expect("odd count has a word") |= v << 16;
                    }
                } else {
                    chunk.values.push(v);
                }
                chunk_values += 1;
            }
        }
        Ok(Self {
            columns: columns as u32,
            receivers: transport.receivers,
            entry_words: if quantized { 1 } else { 2 },
            channels: channels as u32,
            chunks,
            scales,
        })
    }

    /// Bytes the layout occupies on the device (tiles, records, values, scales).
    pub fn bytes(&self) -> u64 {
        let chunks: usize = self
            .chunks
            .iter()
            .map(|c| c.tiles.len() * 16 + (c.records.len() + c.values.len()) * 4)
            .sum();
        (chunks + self.scales.len() * 4) as u64
    }

    /// Relights on the CPU from this layout, exactly as the kernel does (same indexing, same order
    /// of operations): the reference that pins the layout down independently of any device.
    /// `tints` apply to a scalar matrix; an RGB matrix's result is untinted (`tints` unused).
    pub fn relight_reference(
        &self,
        tints: &[[f32; 3]],
        lighting: &protocol::SparseLighting,
    ) -> Vec<[f32; 3]> {
        let channels = self.channels as usize;
        let mut dense = vec![[0f32; 3]; self.columns as usize];
        let mut terms: Vec<u32> = lighting.terms.iter().map(|t| t.index).collect();
        terms.sort_unstable();
        for t in &lighting.terms {
            dense[t.index as usize] = t.rgb;
        }
        let mut out = vec![[0f32; 3]; self.receivers as usize];
        for chunk in &self.chunks {
            for tile in &chunk.tiles {
                for lid in 0..tile.receivers as usize {
                    let (word, bit) = (lid / 32, 1u32 << (lid % 32));
                    let mut acc = [0f32; 3];
                    for &i in &terms {
                        let r = (tile.record_base as usize + i as usize) * RECORD_WORDS;
                        let rec = &chunk.records[r..r + RECORD_WORDS];
                        let mask = rec[word];
                        if mask & bit == 0 {
                            continue;
                        }
                        let prefix = (rec[MASK_WORDS + word / 4] >> (8 * (word % 4))) & 0xff;
                        let entry = (rec[MASK_WORDS + 2] + prefix + (mask & (bit - 1)).count_ones())
                            as usize;
                        let value = |c: usize| {
                            let k = entry * channels + c;
                            if self.entry_words == 1 {
                                let w = chunk.values[k / 2];
                                let code = if k.is_multiple_of(2) {
                                    w as u16
                                } else {
                                    (w >> 16) as u16
                                };
                                let s = tile.scale_base as usize + i as usize * channels + c;
                                (self.scales[s], code as i16 as f32)
                            } else {
                                (1.0, f32::from_bits(chunk.values[k]))
                            }
                        };
                        for c in 0..3 {
                            let (scale, v) = value(if channels == 3 { c } else { 0 });
                            acc[c] += dense[i as usize][c] * scale * v;
                        }
                    }
                    let g = tile.first_receiver as usize + lid;
                    out[g] = if channels == 3 {
                        acc
                    } else {
                        std::array::from_fn(|c| acc[c] * tints[g][c])
                    };
                }
            }
        }
        out
    }
}

/// Bytes the relight kernel reads for `lighting` on `transport`'s tiled layout: per tile and lit
/// column its record (and its column scale for quantized values), the lit columns' values, and the
/// term list and lighting entries once (every tile reads the same ones, from cache). For
/// benchmarks.
pub fn bytes_read(transport: &SparseTransport, lighting: &protocol::SparseLighting) -> u64 {
    let mut per_tile_term = 0u64;
    let mut value_bytes = 0u64;
    for b in &transport.blocks {
        let tiles = b.receivers.div_ceil(TILE_RECEIVERS) as u64;
        let ch = b.channels as u64;
        let (per, tile_term) = match b.values {
            BlockValues::I16 { .. } => (2 * ch, RECORD_WORDS as u64 * 4 + 4 * ch),
            BlockValues::F32(_) => (4 * ch, RECORD_WORDS as u64 * 4),
        };
        per_tile_term += tiles * tile_term;
        for t in &lighting.terms {
            let i = t.index as usize;
            value_bytes += (b.column_offsets[i + 1] - b.column_offsets[i]) as u64 * per;
        }
    }
    let terms = lighting.terms.len() as u64;
    value_bytes + per_tile_term * terms + terms * (4 + 16)
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{CubemapLayout, LightingTerm, SparseLighting};
    use rand::{Rng, SeedableRng};
    use scenes::transport::Quantization;

    /// A random sparse transport: `receivers` rows over a 6×8×8 basis, about 30% dense; RGB with
    /// `rgb`.
    fn random_transport(
        receivers: usize,
        block: u32,
        q: Quantization,
        rgb: bool,
    ) -> SparseTransport {
        let layout = CubemapLayout::new(8).unwrap();
        let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
        let rows: Vec<Vec<(u32, [f32; 3])>> = (0..receivers)
            .map(|_| {
                let mut row = Vec::new();
                for i in 0..layout.texel_count() as u32 {
                    if rng.gen_bool(0.3) {
                        row.push((i, std::array::from_fn(|_| rng.gen_range(-1.0..1.0))));
                    }
                }
                row
            })
            .collect();
        if rgb {
            SparseTransport::from_rows(layout, &rows, block, q)
        } else {
            let scalar: Vec<Vec<(u32, f32)>> = rows
                .iter()
                .map(|r| r.iter().map(|&(i, v)| (i, v[0])).collect())
                .collect();
            SparseTransport::from_rows(layout, &scalar, block, q)
        }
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
        // Scalar and RGB matrices alike; the RGB one's result is checked as the indirect part of a
        // file whose direct part is zero.
        for (q, rgb) in [
            (Quantization::F32, false),
            (Quantization::I16, false),
            (Quantization::F32, true),
            (Quantization::I16, true),
        ] {
            let t = random_transport(2_300, 1_000, q, rgb);
            let tints: Vec<[f32; 3]> = (0..2_300)
                .map(|r| [1.0, 0.5, 0.25 + r as f32 * 1e-4])
                .collect();
            let lighting = random_lighting(t.layout.texel_count(), 100);
            let expected = if rgb {
                let none: Vec<Vec<(u32, f32)>> = vec![Vec::new(); 2_300];
                let zero = SparseTransport::from_rows(t.layout, &none, 1_000, q);
                crate::evaluate::relight_transport(&zero, &tints, Some(&t), &lighting)
            } else {
                crate::evaluate::relight_transport(&t, &tints, None, &lighting)
            }
            .unwrap();
            // A small binding forces several chunks.
            let tiled = TiledTransport::new(&t, if rgb { 1 << 20 } else { 256 << 10 }).unwrap();
            assert_eq!(tiled.channels, if rgb { 3 } else { 1 });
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
        let t = random_transport(600, 1_000, Quantization::I16, false);
        assert!(matches!(
            TiledTransport::new(&t, 1024),
            Err(LayoutError::TileTooLarge { .. })
        ));
    }
}
