// The in–out mode's view step (server/src/inout/gpu.rs): per vertex, the eye direction in the
// vertex's local frame, and Σ_k h_k(ω_o) ⊙ C_k(v) over its material's factors, as
// crate::inout::ViewFactors::reflect does on the CPU:
//
// - h_k(ω_o) = lerp of the factor's two radial cells around u = √(1 − cos θ_o), times cos mφ or
//   sin mφ, made by the angle-addition recurrence from (x, y)/r (φ = 0 at the pole);
// - a material's factors are listed by ascending frequency (crate::inout::ViewFactors::order), so
//   the recurrence only steps forward; each names its plane k of the factor light (its place in
//   the material's factorization).

struct Params {
    eye: vec4<f32>,
    vertices: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

struct Material {
    // Where the material's cells start in `cells`: [(cell · K_m + j) · 3 + c], j in the order of
    // its factors in `modes`.
    cells: u32,
    // K_m.
    factors: u32,
    // Where its factors start in `modes`.
    modes: u32,
    _pad: u32,
}

// RADIAL_CELLS and MIN_VIEW_COS are prepended from the Rust constants (gpu.rs, exit_source).

@group(0) @binding(0) var<uniform> params: Params;
// Per vertex: position, tangent, bitangent, normal (world space).
@group(0) @binding(1) var<storage, read> frames: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> vertex_material: array<u32>;
@group(0) @binding(3) var<storage, read> materials: array<Material>;
// Per factor: plane k (bits 0-15), frequency m (16-30), sine (31).
@group(0) @binding(4) var<storage, read> modes: array<u32>;
@group(0) @binding(5) var<storage, read> cells: array<f32>;
// Factor-major: [k · V + v].
@group(0) @binding(6) var<storage, read> light: array<vec4<f32>>;
@group(0) @binding(7) var<storage, read_write> radiance: array<vec4<f32>>;

fn cell(i: u32) -> vec3<f32> {
    return vec3<f32>(cells[i], cells[i + 1u], cells[i + 2u]);
}

@compute @workgroup_size(64)
fn exit(@builtin(global_invocation_id) id: vec3<u32>) {
    let v = id.x;
    let n = params.vertices;
    if v >= n {
        return;
    }
    let p = frames[4u * v].xyz;
    let t = frames[4u * v + 1u].xyz;
    let b = frames[4u * v + 2u].xyz;
    let nrm = frames[4u * v + 3u].xyz;
    let d = params.eye.xyz - p;
    var local = vec3<f32>(dot(d, t), dot(d, b), dot(d, nrm)) * inverseSqrt(dot(d, d));
    // scenes::brdf::view_above_horizon with n = +Z: a view below MIN_VIEW_COS is raised to it at
    // its azimuth (straight behind: the azimuth of +Y, glam's Vec3::Z.any_orthonormal_vector()).
    if local.z < MIN_VIEW_COS {
        let r2 = dot(local.xy, local.xy);
        var along = vec2<f32>(0.0, 1.0);
        if r2 > 1e-10 {
            along = local.xy * inverseSqrt(r2);
        }
        local = vec3<f32>(along * sqrt(1.0 - MIN_VIEW_COS * MIN_VIEW_COS), MIN_VIEW_COS);
    }
    let mat = materials[vertex_material[v]];
    if mat.factors == 0u {
        radiance[v] = vec4<f32>(0.0);
        return;
    }
    // crate::brdf::factor::radial_position
    let u = sqrt(max(1.0 - local.z, 0.0));
    let x = clamp(u * f32(RADIAL_CELLS) - 0.5, 0.0, f32(RADIAL_CELLS - 1u));
    let i = min(u32(x), RADIAL_CELLS - 2u);
    let w = x - f32(i);
    // crate::brdf::factor::fill_azimuths
    let r = sqrt(local.x * local.x + local.y * local.y);
    var step = vec2<f32>(1.0, 0.0);
    if r > 1e-12 {
        step = local.xy / r;
    }
    var cs = vec2<f32>(1.0, 0.0);
    var frequency = 0u;
    let k = mat.factors;
    let row = k * 3u;
    var acc = vec3<f32>(0.0);
    for (var j = 0u; j < k; j++) {
        let e = modes[mat.modes + j];
        let plane = e & 0xffffu;
        let m = (e >> 16u) & 0x7fffu;
        for (; frequency < m; frequency++) {
            cs = vec2<f32>(cs.x * step.x - cs.y * step.y, cs.y * step.x + cs.x * step.y);
        }
        let azimuth = select(cs.x, cs.y, (e >> 31u) != 0u);
        let lo = mat.cells + i * row + j * 3u;
        let a = cell(lo);
        let h = a + w * (cell(lo + row) - a);
        acc += h * azimuth * light[plane * n + v].xyz;
    }
    radiance[v] = vec4<f32>(acc, 0.0);
}
