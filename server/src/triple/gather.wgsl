// The triple-product mode's gather on the GPU: the kernel of `relight` in server/src/triple/mod.rs,
// with the same arithmetic in the same order, so that the two agree to rounding.
//
// One thread per vertex. The vertex walks its sparse visibility row (row-major: its entries are
// consecutive in `entries`) and, at each coefficient i, reads the dense lighting L̂_i and the four
// lighting × BRDF products P̂_{r,i} of the table rows around its reflection direction (slots of
// `products`, each a whole dense Haar vector, chosen and uploaded by the CPU for this lighting). It
// accumulates the diffuse sum Σ x L̂_i and the specular sum Σ x Σ_k w_k P̂_{r_k,i} in registers: no
// shared memory, no barriers, no atomics.
//
// The visibility is split into chunks of whole rows, one binding and one dispatch each, so that a
// transport larger than the device's largest storage binding still fits (lavapipe: 128 MiB). For the
// same reason the product slots span up to four bindings, `slots_per_binding` slots each; on GPUs
// whose bindings hold the whole pool, every read takes the first (a uniform branch).

struct Params {
    first_vertex: u32, // the chunk's first vertex
    vertices: u32,     // vertices in the chunk
    texels: u32,       // coefficients per product slot (6N²)
    slots_per_binding: u32,
}

// A vertex's row in its chunk's `entries`.
struct Row {
    start: u32,
    end: u32,
    scale: f32, // value (sr) of code 1
    _pad: u32,
}

// What a vertex reads for the current view (`VertexLobe` on the CPU, with slots for table rows),
// and which vertex it is. The lobes of a chunk come in the gather's order, not the mesh's: grouped
// by the cell of the reflection grid the lobe falls in, so that neighbouring threads read the same
// four products, and the vertices without a lobe (those a view does not face) last, in whole
// workgroups that end at once. Thread t of a chunk takes lobe `first_vertex + t`.
struct Lobe {
    slots: vec4<u32>,
    weights: vec4<f32>,
    lobe_scale: vec4<f32>, // s(μ_o), RGB
    diffuse: vec3<f32>,    // d(μ_o), RGB, sr⁻¹
    vertex: u32,           // the vertex (an index into `radiance`; `rows` from the chunk's first)
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> rows: array<Row>;
// Per entry: the coefficient index in the low 16 bits, the i16 code in the high 16 bits.
@group(0) @binding(2) var<storage, read> entries: array<u32>;
@group(0) @binding(3) var<storage, read> lobes: array<Lobe>;
@group(0) @binding(4) var<storage, read> lighting: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> radiance: array<vec4<f32>>;
@group(0) @binding(6) var<storage, read> products0: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read> products1: array<vec4<f32>>;
@group(0) @binding(8) var<storage, read> products2: array<vec4<f32>>;
@group(0) @binding(9) var<storage, read> products3: array<vec4<f32>>;

// Element `j` of product binding `b`.
fn product(b: u32, j: u32) -> vec4<f32> {
    switch b {
        case 0u: { return products0[j]; }
        case 1u: { return products1[j]; }
        case 2u: { return products2[j]; }
        default: { return products3[j]; }
    }
}

@compute @workgroup_size(64)
fn gather(@builtin(global_invocation_id) id: vec3<u32>) {
    if id.x >= params.vertices {
        return;
    }
    let lobe = lobes[params.first_vertex + id.x];
    let v = lobe.vertex;
    let row = rows[v - params.first_vertex];
    let w = lobe.weights;
    var diffuse = vec4<f32>(0.0);
    var spec = vec4<f32>(0.0);
    if any(lobe.lobe_scale.xyz != vec3<f32>(0.0)) {
        let b = lobe.slots / params.slots_per_binding;
        let base = (lobe.slots - b * params.slots_per_binding) * params.texels;
        for (var k = row.start; k < row.end; k++) {
            let e = entries[k];
            let i = e & 0xffffu;
            let x = f32(bitcast<i32>(e) >> 16u);
            diffuse += x * lighting[i];
            spec += x * (w.x * product(b.x, base.x + i) + w.y * product(b.y, base.y + i)
                + w.z * product(b.z, base.z + i) + w.w * product(b.w, base.w + i));
        }
    } else if any(lobe.diffuse != vec3<f32>(0.0)) {
        for (var k = row.start; k < row.end; k++) {
            let e = entries[k];
            diffuse += f32(bitcast<i32>(e) >> 16u) * lighting[e & 0xffffu];
        }
    }
    radiance[v] = vec4<f32>(row.scale * (lobe.lobe_scale.xyz * spec.xyz + lobe.diffuse * diffuse.xyz), 0.0);
}
