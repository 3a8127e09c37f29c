// Sparse lighting × tiled sparse transport (see server/src/gpu/layout.rs for the layout).
//
// One workgroup per tile of TILE receivers. For each lit coefficient i (in ascending index order, as
// on the CPU), the workgroup reads the tile's entries of column i: consecutive words, one per thread,
// so the reads coalesce. The rows of one column are distinct, so the threads' accumulator updates
// never collide within a term; a barrier separates terms.

const TILE: u32 = 512u;
const WORKGROUP: u32 = 256u;

struct FrameParams {
    term_count: u32,
    entry_words: u32, // 1: row | i16 code << 16; 2: row, f32 bits
    change_count: u32,
    _pad: u32,
}

struct Tile {
    first_receiver: u32,
    receivers: u32,
    offset_base: u32, // this tile's column offsets start here in `offsets`
    scale_base: u32,  // this tile's block's column scales start here in `scales`
}

@group(0) @binding(0) var<uniform> params: FrameParams;
@group(0) @binding(1) var<storage, read> tiles: array<Tile>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> entries: array<u32>;
@group(0) @binding(4) var<storage, read> scales: array<f32>;
@group(0) @binding(5) var<storage, read> terms: array<u32>;
@group(0) @binding(6) var<storage, read> lighting: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> tints: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> radiance: array<vec4<f32>>;

var<workgroup> acc: array<vec4<f32>, TILE>;

@compute @workgroup_size(WORKGROUP)
fn relight(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let tile = tiles[wg.x];
    for (var r = lid; r < TILE; r += WORKGROUP) {
        acc[r] = vec4<f32>(0.0);
    }
    workgroupBarrier();
    let quantized = params.entry_words == 1u;
    for (var t = 0u; t < params.term_count; t++) {
        let i = terms[t];
        let start = offsets[tile.offset_base + i];
        let end = offsets[tile.offset_base + i + 1u];
        var l = lighting[i];
        if quantized {
            l = l * scales[tile.scale_base + i];
        }
        // At most TILE / WORKGROUP iterations: a column holds each row of the tile at most once.
        for (var e = start + lid; e < end; e += WORKGROUP) {
            if quantized {
                let w = entries[e];
                let v = f32(bitcast<i32>(w) >> 16u);
                acc[w & 0xffffu] += l * v;
            } else {
                let row = entries[2u * e];
                let v = bitcast<f32>(entries[2u * e + 1u]);
                acc[row] += l * v;
            }
        }
        workgroupBarrier();
    }
    for (var r = lid; r < tile.receivers; r += WORKGROUP) {
        let g = tile.first_receiver + r;
        radiance[g] = vec4<f32>(acc[r].xyz * tints[g].xyz, 0.0);
    }
}
