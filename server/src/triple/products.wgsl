// The triple-product mode's lighting × BRDF-row products on the GPU: `lighting_times_row` of
// server/src/triple/mod.rs, from a lobe table on the device into the gather's product pool.
//
// One workgroup per job, a job being one face of one table row's product: the row's coefficients
// on the face are scattered into a dense face (workgroup memory), synthesized to texels, multiplied
// by the lighting's texels (RGB and a zero lane), and the product analysed back to Haar
// coefficients (protocol::haar's non-standard transform, the same combine in the same order), each
// written once to its slot. A face the row has no coefficient on is zero, and its job writes zeros.
//
// Faces up to 32² (four workgroup arrays of 13 KiB in all, within WebGPU's guaranteed 16 KiB).

struct Params {
    n: u32,       // face resolution N, a power of two in 8..=32
    levels: u32,  // log2 N
    texels: u32,  // coefficients per product slot (6N²)
    slots_per_binding: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
// Per job: the table row, the pool slot, the face, and 1 when the row has coefficients on it.
@group(0) @binding(1) var<storage, read> jobs: array<vec4<u32>>;
// The lobe table: row e's entries are offsets[e] .. offsets[e + 1]; each entry its coefficient
// index and the bits of its value (sr⁻¹).
@group(0) @binding(2) var<storage, read> offsets: array<u32>;
@group(0) @binding(3) var<storage, read> entries: array<vec2<u32>>;
// The lighting in the texel domain, in texel order (RGB and a zero lane).
@group(0) @binding(4) var<storage, read> texels: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> products0: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read_write> products1: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> products2: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read_write> products3: array<vec4<f32>>;

const THREADS: u32 = 256u;

// The row's face, dense (local coefficient order), then its texels (row-major).
var<workgroup> coefficients: array<f32, 1024>;
var<workgroup> lobe: array<f32, 1024>;
// The product's scaling images, level by level: 16², 8², 4², 2², 1² at N = 32.
var<workgroup> even: array<vec4<f32>, 256>;
var<workgroup> odd: array<vec4<f32>, 64>;
var<workgroup> job_kind: u32;

// Writes coefficient `j` (index in the cubemap) of the product in pool slot `slot`.
fn store(slot: u32, j: u32, value: vec4<f32>) {
    let b = slot / params.slots_per_binding;
    let at = (slot - b * params.slots_per_binding) * params.texels + j;
    switch b {
        case 0u: { products0[at] = value; }
        case 1u: { products1[at] = value; }
        case 2u: { products2[at] = value; }
        default: { products3[at] = value; }
    }
}

// One 2×2 step (protocol::haar's `combine`): 0.5 (a + sb b + sc c + sd d).
fn combine(a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, d: vec4<f32>, s: vec3<f32>) -> vec4<f32> {
    return 0.5 * (a + s.x * b + s.y * c + s.z * d);
}

// The three wavelets of the block whose corners are p00 p10 / p01 p11, at `out` .. `out + 2`
// (horizontal, vertical, diagonal), and its scaling value returned.
fn analyse(slot: u32, out: u32, p00: vec4<f32>, p10: vec4<f32>, p01: vec4<f32>, p11: vec4<f32>) -> vec4<f32> {
    store(slot, out, combine(p00, p10, p01, p11, vec3<f32>(-1.0, 1.0, -1.0)));
    store(slot, out + 1u, combine(p00, p10, p01, p11, vec3<f32>(1.0, -1.0, -1.0)));
    store(slot, out + 2u, combine(p00, p10, p01, p11, vec3<f32>(-1.0, -1.0, 1.0)));
    return combine(p00, p10, p01, p11, vec3<f32>(1.0, 1.0, 1.0));
}

@compute @workgroup_size(256)
fn products(@builtin(workgroup_id) group: vec3<u32>, @builtin(local_invocation_index) t: u32) {
    let job = jobs[group.x];
    let row = job.x;
    let slot = job.y;
    let face = job.z;
    let n = params.n;
    let per_face = n * n;
    let first = face * per_face;
    if t == 0u {
        job_kind = job.w;
    }
    if workgroupUniformLoad(&job_kind) == 0u {
        for (var i = t; i < per_face; i += THREADS) {
            store(slot, first + i, vec4<f32>(0.0));
        }
        return;
    }
    for (var i = t; i < per_face; i += THREADS) {
        coefficients[i] = 0.0;
    }
    workgroupBarrier();
    for (var k = offsets[row] + t; k < offsets[row + 1u]; k += THREADS) {
        let e = entries[k];
        if e.x >= first && e.x < first + per_face {
            coefficients[e.x - first] = bitcast<f32>(e.y);
        }
    }
    workgroupBarrier();
    // Synthesis, texel by texel: the scaling function's 1/N, and at each level l the one block of
    // size N/2^l holding the texel, whose three wavelets are ±2^l/N there (the horizontal one
    // negative on the block's right half, the vertical one on its bottom half, the diagonal their
    // product).
    let scale = 1.0 / f32(n);
    for (var i = t; i < per_face; i += THREADS) {
        let x = i % n;
        let y = i / n;
        var value = coefficients[0] * scale;
        for (var l = 0u; l < params.levels; l++) {
            let shift = params.levels - l;
            let side = 1u << l;
            let c = side * side + 3u * ((y >> shift) * side + (x >> shift));
            let sh = select(1.0, -1.0, ((x >> (shift - 1u)) & 1u) == 1u);
            let sv = select(1.0, -1.0, ((y >> (shift - 1u)) & 1u) == 1u);
            value += f32(side) * scale
                * (sh * coefficients[c] + sv * coefficients[c + 1u] + sh * sv * coefficients[c + 2u]);
        }
        lobe[i] = value;
    }
    workgroupBarrier();
    // Analysis of the product, finest level first: each thread one 2×2 block.
    var half = n / 2u;
    for (var b = t; b < half * half; b += THREADS) {
        let bx = b % half;
        let by = b / half;
        let p = first + 2u * by * n + 2u * bx;
        let q = 2u * by * n + 2u * bx;
        even[b] = analyse(
            slot,
            first + half * half + 3u * b,
            texels[p] * lobe[q],
            texels[p + 1u] * lobe[q + 1u],
            texels[p + n] * lobe[q + n],
            texels[p + n + 1u] * lobe[q + n + 1u],
        );
    }
    var in_even = true;
    loop {
        if half <= 1u {
            break;
        }
        workgroupBarrier();
        let size = half;
        half = size / 2u;
        for (var b = t; b < half * half; b += THREADS) {
            let q = 2u * (b / half) * size + 2u * (b % half);
            let out = first + half * half + 3u * b;
            if in_even {
                odd[b] = analyse(slot, out, even[q], even[q + 1u], even[q + size], even[q + size + 1u]);
            } else {
                even[b] = analyse(slot, out, odd[q], odd[q + 1u], odd[q + size], odd[q + size + 1u]);
            }
        }
        in_even = !in_even;
    }
    workgroupBarrier();
    if t == 0u {
        store(slot, first, select(odd[0], even[0], in_even));
    }
}
