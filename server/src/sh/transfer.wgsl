// The SH mode's evaluation: one thread per receiver, the dot product of its dense transfer vector
// with the frame's SH lighting (scenes::sh::transfer has the layout). Blocks of `block_size`
// receivers hold their values coefficient-major, so the threads of a workgroup read consecutive
// words of each coefficient's run: coalesced loads, one lighting value broadcast to all.

struct Params {
    // First receiver of the chunk (a block boundary), receivers in it, terms, receivers per block.
    first: u32,
    receivers: u32,
    terms: u32,
    block_size: u32,
    // 1 when `indirect` holds the chunk's RGB transfer of bounced light.
    indirect: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// RGB lighting per coefficient (w unused).
@group(0) @binding(1) var<storage, read> lighting: array<vec4<f32>>;
// The chunk's scalar transfer values.
@group(0) @binding(2) var<storage, read> transfer: array<f32>;
// The chunk's RGB transfer values, channel-planar per block (one word when there is none).
@group(0) @binding(3) var<storage, read> indirect: array<f32>;
// Per receiver of the scene: its tint (w unused).
@group(0) @binding(4) var<storage, read> tints: array<vec4<f32>>;
// Per receiver of the scene: exit radiance (w 0), what the rasterizer and display stages read.
@group(0) @binding(5) var<storage, read_write> radiance: array<vec4<f32>>;

@compute @workgroup_size(64)
fn evaluate(@builtin(global_invocation_id) id: vec3<u32>) {
    let local = id.x;
    if (local >= params.receivers) {
        return;
    }
    let block_first = local / params.block_size * params.block_size;
    let count = min(params.block_size, params.receivers - block_first);
    let r = local - block_first;
    let t = params.terms;
    let base = block_first * t;
    var acc = vec3<f32>(0.0);
    for (var i = 0u; i < t; i = i + 1u) {
        acc = acc + lighting[i].xyz * transfer[base + i * count + r];
    }
    let g = params.first + local;
    var out = tints[g].xyz * acc;
    if (params.indirect != 0u) {
        let base3 = block_first * t * 3u;
        var bounced = vec3<f32>(0.0);
        for (var i = 0u; i < t; i = i + 1u) {
            let l = lighting[i].xyz;
            bounced.x = bounced.x + l.x * indirect[base3 + i * count + r];
            bounced.y = bounced.y + l.y * indirect[base3 + (t + i) * count + r];
            bounced.z = bounced.z + l.z * indirect[base3 + (2u * t + i) * count + r];
        }
        out = out + bounced;
    }
    radiance[g] = vec4<f32>(out, 0.0);
}
