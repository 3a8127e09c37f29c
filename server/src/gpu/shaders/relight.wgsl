// Sparse lighting × tiled, bitmask-indexed sparse transport (layout: server/src/gpu/layout.rs).
//
// One workgroup per tile of TILE receivers, one thread per receiver; warp-sized groups of 32
// receivers share one mask word. For each lit coefficient i (ascending, as on the CPU), thread r
// tests bit r of the tile-column's mask; if set, its value sits at `base + prefix[word] +
// popcount(mask bits below r)` among the tile-column's values, which are stored in row order, so the
// threads of a warp read consecutive values. Each thread accumulates its own receiver in registers:
// no shared memory, no barriers, no atomics.
//
// The same kernel evaluates a scalar matrix (CHANNELS = 1: one value per entry for every channel;
// the result is tinted, unless TINTED is off, and written) and an RGB matrix (CHANNELS = 3: entry k's channel c is value
// 3k + c; the result is added, untinted, to what the scalar matrix's dispatch wrote).

const TILE: u32 = 256u;

struct FrameParams {
    term_count: u32,
    entry_words: u32, // 1: i16 codes, two per word; 2: f32 values (QUANTIZED says the same)
    change_count: u32,
    _pad: u32,
}

struct Tile {
    first_receiver: u32,
    receivers: u32,
    record_base: u32, // the tile's column-0 record, in records of 3 vec4s
    scale_base: u32,  // the tile's block's column scales start here in `scales`
}

@group(0) @binding(0) var<uniform> params: FrameParams;
@group(0) @binding(1) var<storage, read> tiles: array<Tile>;
// Per (tile, column): masks[0..8], prefix bytes (words 0-3, 4-7), base, count.
@group(0) @binding(2) var<storage, read> records: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read> values: array<u32>;
@group(0) @binding(4) var<storage, read> scales: array<f32>;
@group(0) @binding(5) var<storage, read> terms: array<u32>;
@group(0) @binding(6) var<storage, read> lighting: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> tints: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> radiance: array<vec4<f32>>;

// Quantized (i16 codes, two per word) or f32 values, scalar or RGB: pipeline constants, so that
// each variant compiles without the others' branches.
override QUANTIZED: bool = true;
override CHANNELS: u32 = 1u;
// Whether a scalar matrix's result is tinted: off for rows that are factors of a receiver's
// radiance rather than the radiance (the in–out mode), which then bind a placeholder for `tints`.
override TINTED: bool = true;

// Value k of the chunk, before its scale.
fn value(k: u32) -> f32 {
    if QUANTIZED {
        // Code k is the low half of word k/2 when k is even: shift it to the top, then shift back
        // arithmetically to sign-extend.
        let w = values[k / 2u];
        return f32(bitcast<i32>(w << (16u * (1u - (k & 1u)))) >> 16u);
    }
    return bitcast<f32>(values[k]);
}

// Coefficient i's contribution to receiver `lid` of `tile` (zero when the tile column has no entry
// for it). Branch-free, so that the loads of several terms can be in flight together: an absent
// entry reads value 0 of the chunk (cached) and discards it.
fn contribution(i: u32, tile: Tile, word: u32, bit: u32) -> vec4<f32> {
    let r = (tile.record_base + i) * 3u;
    let mask = records[r + word / 4u][word % 4u];
    let info = records[r + 2u];
    let present = (mask & bit) != 0u;
    let prefix = (select(info.x, info.y, word >= 4u) >> (8u * (word % 4u))) & 0xffu;
    let k = select(0u, info.z + prefix + countOneBits(mask & (bit - 1u)), present);
    var l = lighting[i];
    if CHANNELS == 1u {
        if QUANTIZED {
            l = l * scales[tile.scale_base + i];
        }
        return select(vec4<f32>(0.0), l * value(k), present);
    }
    let k3 = k * 3u;
    var v = vec3<f32>(value(k3), value(k3 + 1u), value(k3 + 2u));
    if QUANTIZED {
        let s = tile.scale_base + i * 3u;
        v = v * vec3<f32>(scales[s], scales[s + 1u], scales[s + 2u]);
    }
    return select(vec4<f32>(0.0), vec4<f32>(l.xyz * v, 0.0), present);
}

@compute @workgroup_size(TILE)
fn relight(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = tiles[wg.x];
    let word = lid / 32u;
    let bit = 1u << (lid % 32u);
    let n = params.term_count;
    var acc = vec4<f32>(0.0);
    var t = 0u;
    // Four terms per iteration: their loads are independent, so they overlap in memory. The sums
    // stay in term order, as on the CPU.
    for (; t + 4u <= n; t += 4u) {
        let c0 = contribution(terms[t], tile, word, bit);
        let c1 = contribution(terms[t + 1u], tile, word, bit);
        let c2 = contribution(terms[t + 2u], tile, word, bit);
        let c3 = contribution(terms[t + 3u], tile, word, bit);
        acc += c0;
        acc += c1;
        acc += c2;
        acc += c3;
    }
    for (; t < n; t++) {
        acc += contribution(terms[t], tile, word, bit);
    }
    if lid < tile.receivers {
        let g = tile.first_receiver + lid;
        if CHANNELS == 1u {
            var c = acc.xyz;
            if TINTED {
                c = c * tints[g].xyz;
            }
            radiance[g] = vec4<f32>(c, 0.0);
        } else {
            radiance[g] = radiance[g] + vec4<f32>(acc.xyz, 0.0);
        }
    }
}
